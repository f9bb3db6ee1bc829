"""Measuring environment throughput: env steps per second under jit + vmap.

For one environment and batch sizes 2^k, the batch is built with brax's
``VmapWrapper`` and ``AutoResetWrapper`` (what brax's trainers use); a jitted
``lax.scan`` of ``num_steps`` steps with uniformly random actions, drawn inside the
scan, is timed with the state donated. Each figure is the median of ``repeats``
timed calls after one warm-up call (which compiles). Growing the batch stops at the
first out-of-memory error.

``profile`` times the pieces of a step at one batch size (MJX kinematics alone,
kinematics plus the clearance geometry) so a report can say where time goes.
"""

from __future__ import annotations

import json
import os
import platform
import re
import statistics
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import jax
import jax.numpy as jnp
from brax.envs.wrappers.training import AutoResetWrapper, VmapWrapper

from mjx_picker import acting
from mjx_picker.config_utils import parse_assignments
from mjx_picker.envs import batch as env_batch
from mjx_picker.envs import make_env

def versions() -> dict:
    """Versions of the packages that decide the figures."""
    import brax
    import mjx_picker
    import flax
    import jaxlib
    import mujoco

    try:
        from importlib.metadata import version

        mjx_version = version("mujoco-mjx")
    except Exception:  # pragma: no cover
        mjx_version = "unknown"
    return {"python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "mujoco": mujoco.__version__, "mujoco_mjx": mjx_version, "brax": brax.__version__,
            "flax": flax.__version__, "mjx_picker": mjx_picker.__version__}


def device_info() -> dict:
    """The first JAX device, the device count and the XLA flags in force."""
    dev = jax.devices()[0]
    kind = dev.device_kind if dev.platform != "cpu" else f"cpu-{os.cpu_count()}cores"
    return {"platform": dev.platform, "device_kind": kind, "device_count": jax.device_count(),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def device_slug(info: dict) -> str:
    """A file-name-safe name of the device: ``cpu`` or e.g. ``nvidia_h100_80gb_hbm3``."""
    if info["platform"] == "cpu":
        return "cpu"
    return re.sub(r"[^A-Za-z0-9]+", "_", info["device_kind"]).strip("_").lower()


def write_result(path, result: dict, table: str) -> None:
    """A benchmark's JSON at ``path`` and its Markdown table beside it (``.md``)."""
    path = Path(path)
    path.write_text(json.dumps(result, indent=1))
    path.with_suffix(".md").write_text(table)


def median_time(fn, state, repeats: int):
    """Median wall time of ``state = fn(state)`` over ``repeats`` calls after a warm-up.

    Returns (seconds, final state); ``fn`` may donate its argument.
    """
    state = fn(state)  # warm-up (compiles)
    jax.block_until_ready(state)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = fn(state)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), state


def make_rollout(env, num_steps: int):
    """A jitted, state-donating ``acting.unroll`` of ``num_steps`` random-action steps of a batched,
    auto-resetting env: ``rollout((states, key)) -> (states, key)``."""
    discrete = env.discrete

    def random_actions(params, carry, obs, first, key):
        batch = obs.shape[0]
        if discrete:
            return jax.random.randint(key, (batch,), 0, env.action_size), carry
        return jax.random.uniform(key, (batch, env.action_size), minval=-1.0, maxval=1.0), carry

    def rollout(carry):
        state, key = carry
        end, _ = acting.unroll(env.step, random_actions, (), acting.start(state, (), key), num_steps,
                               stop_at_done=False)
        return end.state, end.key

    return jax.jit(rollout, donate_argnums=0)


def is_oom(err: Exception) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def env_throughput(name: str, log2s: Iterable[int], num_steps: int = 20, repeats: int = 3, seed: int = 0,
                   log: Callable[[str], None] = print, reset_chunk: int = 2 ** 14) -> list[dict]:
    """Rows of ``env, num_envs, steps_per_second`` for each batch size 2^k in ``log2s``.

    ``name`` is an env name, optionally with config overrides after ``@``, joined by
    ``+``: ``citrus_a@obs_rays=16+ray_range=0.4``. The environments of the largest
    batch are reset once (in chunks of ``reset_chunk``, each with its own scene);
    smaller batches take its first rows.
    """
    base, _, sets = name.partition("@")
    env = make_env(base, **parse_assignments([x for x in sets.split("+") if x]))
    batched = AutoResetWrapper(VmapWrapper(env))
    rollout = make_rollout(batched, num_steps)
    log2s = sorted(log2s)
    max_n = 2 ** log2s[-1]
    chunk = min(reset_chunk, max_n)
    t0 = time.perf_counter()
    all_states = env_batch.map_in_chunks(jax.jit(batched.reset), jax.random.split(jax.random.key(seed), max_n), chunk)
    jax.block_until_ready(all_states)
    reset_s = time.perf_counter() - t0
    log(f"{name:>20s}  reset of 2^{log2s[-1]} envs (incl. compile): {reset_s:.1f} s")
    rows = []
    for k in log2s:
        n = 2 ** k
        try:
            # A slice copies, except the full batch (the last, as sizes ascend), which
            # the donating rollout may then consume.
            state = jax.tree.map(lambda x: x[:n], all_states)
            seconds, _ = median_time(rollout, (state, jax.random.key(seed + 1)), repeats)
        except Exception as err:  # noqa: BLE001
            if is_oom(err):
                log(f"{name}: 2^{k} envs ran out of memory; stopping here")
                break
            raise
        sps = n * num_steps / seconds
        rows.append({"env": name, "num_envs": n, "steps_per_second": sps, "seconds_per_call": seconds,
                     "steps_per_call": num_steps, "reset_seconds_largest_batch": reset_s})
        log(f"{name:>20s}  2^{k:<2d} envs  {sps:12.4g} steps/s  ({seconds * 1e3:8.2f} ms per {num_steps} steps)")
        del state
    return rows


def profile(name: str, n: int, num_steps: int = 20, repeats: int = 3, seed: int = 0,
            log: Callable[[str], None] = print) -> dict:
    """Times kinematics alone, kinematics + geometry, and the full step at batch n."""
    env = make_env(name)
    robot = env.robot
    scene = env_batch.map_in_chunks(env_batch.scene_sampler(env), jax.random.split(jax.random.key(seed), n),
                                     min(n, 2 ** 14))

    def scan_of(per_env):
        def run(carry, scene):
            q, key = carry

            def one(c, _):
                q, k = c
                k, ka = jax.random.split(k)
                dq = jax.random.uniform(ka, q.shape, minval=-0.05, maxval=0.05)
                q = q + dq
                out = jax.vmap(per_env)(q, scene)
                return (q, k), out

            (q, key), outs = jax.lax.scan(one, (q, key), None, length=num_steps)
            return q + 0.0 * jnp.sum(outs), key

        # The scenes are an argument, not a constant baked into the program.
        jitted = jax.jit(run, donate_argnums=0)
        return lambda carry: jitted(carry, scene)

    def kin_only(q, s):
        return robot.fk(q)[-1, 0]

    def kin_geom(q, s):
        return env.sense(q, s)[1].distance.min()

    out = {}
    for label, fn in (("kinematics", kin_only), ("kinematics+clearance", kin_geom)):
        seconds, _ = median_time(scan_of(fn), (scene.start_q + 0.0, jax.random.key(1)), repeats)
        out[label] = n * num_steps / seconds
        log(f"  profile {label:>22s}: {out[label]:.4g} evals/s")
    return out


