"""Shared fixtures: compiled batched reset/step per environment, built once per session.

The suite keeps compiled programs in ``<clone>/.jax_cache`` (JAX's persistent
compilation cache, ignored by git): a rerun of the suite, or of one file, skips most of
XLA's compilation. Each clone has its own; delete the folder for a cold run, or set
``MJX_PICKER_COMPILE_CACHE=0``. The environment variables are exported, so the CLI
and benchmark processes that tests start use the same folder.
"""

import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)
from mjx_picker import _xla

# The suite is mostly XLA compiling small programs, for which LLVM's optimisation passes
# cost more than they save: at level 0 compiling takes about half as long on the CPU.
# Set before any computation starts XLA's backend; exported, so the processes that tests
# start get it too; a level the user set wins.
_xla.add_flag(_xla.SUITE_OPT_FLAG)

import functools  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

from mjx_picker import _compile_cache  # noqa: E402
from mjx_picker.envs import batch as env_batch  # noqa: E402
from mjx_picker.envs import make_env  # noqa: E402

if not _compile_cache.switched_off():  # MJX_PICKER_COMPILE_CACHE=0: a cold run, nothing kept
    _compile_cache.enable(Path(__file__).resolve().parents[1] / ".jax_cache")


@functools.lru_cache(maxsize=None)
def compiled(name: str):
    """(env, jit(vmap(reset)), jit(vmap(step))) for a named environment."""
    env = make_env(name)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@functools.lru_cache(maxsize=None)
def batch_reset(name: str, num: int = 32, seed: int = 0):
    """A reset batch of ``num`` environments, cached across tests: ``reset`` of the same
    keys, through the env's shared sampler and reset programs (``envs.batch``) rather than
    a program of its own."""
    env = make_env(name)
    return env_batch.sample_states(env, jax.random.split(jax.random.key(seed), num))[1]


@pytest.fixture(scope="session")
def citrus_a():
    return compiled("citrus_a")


# The files that take longest go first: ``--dist loadfile --no-loadscope-reorder`` hands files
# to the two workers in collection order, one file ahead of each worker's current one, so the
# longest-first order keeps both busy to the end (xdist's default reorder puts files with fewer
# tests, such as the notebooks, last, where the longest then runs alone). The order is by their
# seconds in a cold run on 2 cores (test_train 280 s, ... test_robots 23 s), but for the
# notebooks (95 s), which follow the files whose programs they load from the cache (the scene
# sampler, the planners' rollouts: about 20 s less than compiling them); files not named here
# (each under ~25 s) follow in alphabetical order.
_LONGEST_FIRST = ("test_train.py", "test_reproduce.py", "test_evaluate.py", "test_cli_and_bench.py",
                  "test_notebooks.py", "test_data_parallel.py", "test_checkpoints.py", "test_envs.py",
                  "test_hard_tier.py", "test_demonstrations.py", "test_prioritized.py", "test_scenes.py", "test_sum_tree.py",
                  "test_robots.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
