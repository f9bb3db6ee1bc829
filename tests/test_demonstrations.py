"""Demonstrations: training envs that follow known free joint paths (training.demonstrations)."""

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_picker import planners
from mjx_picker._validate import ConfigError
from mjx_picker.envs import make_env
from mjx_picker.train import preset
from mjx_picker.training import build, demonstrations

ROOT = Path(__file__).resolve().parents[1]
# The committed certified evaluation set of the hard tier: scenes with a free RRT-Connect
# path each, densified at 0.05 rad (the env's max_joint_step). Here only as a file of paths.
CERTIFIED = ROOT / "benchmarks" / "results" / "certified" / "citrus_dense_seed0_200.npz"
TINY = dict(num_envs=4, batch_size=8, total_steps=64, eval_interval=32, learning_starts=16, buffer_size=512,
            scene_pool=4, eval_episodes=2, update_to_data=1.0)


@functools.lru_cache(maxsize=None)
def dense():
    env = make_env("citrus_dense")
    return env, *demonstrations.load(str(CERTIFIED), env, "citrus_dense")


def test_a_set_keeps_the_paths_that_fit_an_episode_padded_with_their_last_waypoint():
    env, demos, summary = dense()
    with np.load(CERTIFIED) as data:
        lengths = np.asarray(data["path_lengths"])
        paths = np.split(np.asarray(data["paths"]), np.cumsum(lengths)[:-1])
    fits = np.flatnonzero(lengths - 1 <= env.config.max_steps)
    assert summary["paths"] == len(lengths) and summary["kept"] == len(fits) == len(demos)
    assert 0 < len(fits) < len(lengths)  # some raw RRT-Connect paths are longer than an episode
    np.testing.assert_array_equal(np.asarray(demos.lengths), lengths[fits])
    for row, i in [(0, fits[0]), (len(fits) - 1, fits[-1])]:
        n = lengths[i]
        np.testing.assert_allclose(np.asarray(demos.paths[row, :n]), paths[i], atol=1e-6)
        np.testing.assert_allclose(np.asarray(demos.paths[row, n:]), np.repeat(paths[i][-1:], demos.paths.shape[1] - n, 0),
                                   atol=1e-6)
        np.testing.assert_allclose(np.asarray(demos.states.pipeline_state.q[row]), paths[i][0], atol=1e-5)


def test_following_a_demonstration_steps_along_its_path_to_the_target_without_collision():
    env, demos, _ = dense()
    pick = jnp.arange(4)
    horizon = int(np.max(np.asarray(demos.lengths[pick]))) - 1

    def step(state, _):
        core = state.pipeline_state
        action = demonstrations.follow(demos, pick, core.q, core.steps, env.config.max_joint_step)
        nxt = jax.vmap(env.step)(state, action)
        return nxt, (nxt.pipeline_state.q, nxt.done, nxt.info["success"], nxt.info["collision"])
    start = jax.tree.map(lambda x: x[pick], demos.states)
    _, (q, done, success, collision) = jax.lax.scan(step, start, None, length=horizon)
    q, done, success, collision = map(np.asarray, (q, done, success, collision))
    for j in range(len(pick)):
        end = int(np.argmax(done[:, j] > 0))
        assert done[end, j] > 0 and success[end, j] and not collision[: end + 1, j].any()
        # Each step reaches the next waypoint (one full action spans at most max_joint_step).
        np.testing.assert_allclose(q[: end + 1, j], np.asarray(demos.paths[j, 1: end + 2]), atol=2e-5)


def test_a_run_with_demonstrations_moves_its_demonstration_envs_along_their_paths():
    config = preset("sac", "citrus_dense", **TINY, demonstrations=str(CERTIFIED), demo_fraction=0.5)
    setup = build(config)
    _, demos, _ = dense()
    key = jax.random.PRNGKey(0)
    runner, (pool, eval_states) = setup.initial(key)
    runner, metrics = jax.jit(setup.chunk)(runner, pool, eval_states)
    demo = np.asarray(runner.demo)
    assert (demo[:2] >= 0).all() and (demo[2:] == -1).all()
    core = runner.env_state.pipeline_state
    steps = np.asarray(core.steps)
    assert steps[:2].max() > 0  # the demonstration envs are on their way (their paths are longer than a chunk)
    expected = np.asarray(demos.paths)[demo[:2], steps[:2]]
    np.testing.assert_allclose(np.asarray(core.q[:2]), expected, atol=2e-5)
    assert np.isfinite(np.asarray(metrics["eval"]["eval_return"]))


def test_shortcut_demonstrations_are_free_followable_and_no_longer_than_their_paths():
    cert = planners.load_certified(str(CERTIFIED))
    few = planners.CertifiedQueries(queries=planners.ev.subset(cert.queries, [0, 1]), kept=cert.kept[:2],
                                    candidates=2, paths=cert.paths[:2], time_limit_s=cert.time_limit_s,
                                    resolution=cert.resolution)
    short = planners.shortcut_demonstrations(few)
    step = make_env("citrus_dense").config.max_joint_step
    for before, after in zip(few.paths, short.paths):
        assert len(after) <= len(before)
        np.testing.assert_allclose(after[0], before[0], atol=1e-6)
        np.testing.assert_allclose(after[-1], before[-1], atol=1e-6)
        assert np.max(np.abs(np.diff(after, axis=0))) <= step + 1e-9
    assert short.resolution == step


@pytest.mark.parametrize("fields, message", [
    (dict(demo_fraction=0.25), "demo_fraction must be 0 without demonstrations"),
    (dict(demonstrations="x.npz"), r"demo_fraction must be in \(0, 1\)"),
    (dict(demonstrations="x.npz", demo_fraction=1.0), "demo_fraction must be"),
    (dict(demonstrations="x.npz", demo_fraction=0.01), "at least one env of each kind"),
])
def test_demonstration_settings_that_cannot_run_are_refused_by_name(fields, message):
    with pytest.raises(ConfigError, match=message):
        preset("sac", "citrus_dense", **{**TINY, "num_envs": 16}, **fields)
    with pytest.raises(ConfigError, match="demonstrations must be None"):
        preset("dqn", "citrus_a_discrete", demonstrations="x.npz", demo_fraction=0.5)


def test_a_file_of_another_env_or_without_paths_is_refused_when_read(tmp_path):
    env = make_env("citrus_a")
    with pytest.raises(ConfigError, match="demonstrations: .* holds scenes of env 'citrus_dense'"):
        demonstrations.load(str(CERTIFIED), env, "citrus_a")
    with np.load(CERTIFIED) as data:
        plain = {k: data[k] for k in data.files if k not in ("path_lengths", "paths", "kept")}
    np.savez(tmp_path / "plain.npz", **plain)
    with pytest.raises(ConfigError, match="holds no paths"):
        demonstrations.load(str(tmp_path / "plain.npz"), make_env("citrus_dense"), "citrus_dense")
    with pytest.raises(ConfigError, match="cannot read"):
        demonstrations.load(str(tmp_path / "missing.npz"), env, "citrus_a")
    meta = json.loads(str(plain["meta"]))
    assert meta["env"] == "citrus_dense"


@pytest.mark.parametrize("name", ["citrus_dense", "grid_ur10_dense"])
def test_the_committed_demonstrations_are_free_paths_of_training_scenes_that_fit_an_episode(name):
    """The set the hard-tier learner stage trains with: drawn from seed 1 (not the held-out
    queries' seed 0), every path re-checked free and reaching the target with the env's own
    collision model, every path within an episode."""
    from mjx_picker import evaluate as ev

    path = ROOT / "benchmarks" / "results" / "certified" / f"{name}_demos_seed1_512.npz"
    cert = planners.load_certified(str(path))
    held_out = planners.load_certified(str(ROOT / "benchmarks" / "results" / "certified" / f"{name}_seed0_200.npz"))
    assert cert.queries.seed == 1 and held_out.queries.seed == 0 and cert.candidates == 512
    targets, others = np.asarray(cert.queries.scenes.target), np.asarray(held_out.queries.scenes.target)
    assert np.min(np.linalg.norm(targets[:, None] - others[None], axis=-1)) > 1e-4  # no held-out scene among them
    env = make_env(name)
    assert max(len(p) - 1 for p in cert.paths) <= env.config.max_steps
    assert cert.resolution == env.config.max_joint_step
    checked = ev.path_metrics(env, cert.queries.scenes, cert.paths, found=np.ones(len(cert.paths), bool))
    assert bool(np.all(checked["success"]))


@pytest.mark.skipif(not planners.available(), reason="OMPL is not installed")
def test_a_demonstration_set_is_written_and_read_back_for_training(tmp_path):
    with pytest.raises(ConfigError, match="seed must be"):
        planners.demonstration_set("citrus_dense", 2, tmp_path / "held_out.npz", seed=0)
    path = tmp_path / "demos.npz"
    made = planners.demonstration_set("citrus_dense", 2, path, seed=3, time_limit_s=5.0)
    env = make_env("citrus_dense")
    demos, summary = demonstrations.load(str(path), env, "citrus_dense")
    assert summary["paths"] == len(made.kept) == len(demos) >= 1  # these two candidates are certified
    for i, p in enumerate(made.paths):
        np.testing.assert_allclose(np.asarray(demos.paths[i, : len(p)]), p, atol=1e-6)
