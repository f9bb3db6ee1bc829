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


@pytest.mark.parametrize("name, file, clearance", [("citrus_dense", "citrus_dense_demos_seed1_512.npz", 0.0),
                                                   ("citrus_dense", "citrus_dense_demos_clear20mm_seed1_512.npz", 0.02),
                                                   ("grid_ur10_dense", "grid_ur10_dense_demos_seed1_512.npz", 0.0)])
def test_the_committed_demonstrations_are_free_paths_of_training_scenes_that_fit_an_episode(name, file, clearance):
    """The sets the hard-tier learner stage trains with: drawn from seed 1 (not the held-out
    queries' seed 0), every path re-checked free and reaching the target with the env's own
    collision model, every path within an episode, every waypoint of a set planned with a
    clearance that far from every obstacle."""
    from mjx_picker import evaluate as ev

    path = ROOT / "benchmarks" / "results" / "certified" / file
    cert = planners.load_certified(str(path))
    assert cert.clearance == clearance
    held_out = planners.load_certified(str(ROOT / "benchmarks" / "results" / "certified" / f"{name}_seed0_200.npz"))
    assert cert.queries.seed == 1 and held_out.queries.seed == 0 and cert.candidates == 512
    targets, others = np.asarray(cert.queries.scenes.target), np.asarray(held_out.queries.scenes.target)
    assert np.min(np.linalg.norm(targets[:, None] - others[None], axis=-1)) > 1e-4  # no held-out scene among them
    env = make_env(name)
    assert max(len(p) - 1 for p in cert.paths) <= env.config.max_steps
    assert cert.resolution == env.config.max_joint_step
    checked = ev.path_metrics(env, cert.queries.scenes, cert.paths, found=np.ones(len(cert.paths), bool))
    assert bool(np.all(checked["success"]))
    if clearance:
        points, rows = np.concatenate(cert.paths), np.repeat(np.arange(len(cert.paths)), [len(p) for p in cert.paths])
        scenes_ = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[rows]), cert.queries.scenes)
        nearest = jax.jit(jax.vmap(lambda q, scene: jnp.min(env.sense(q, scene)[1].distance)))
        near = nearest(jnp.asarray(points, jnp.float32), scenes_)
        assert float(np.min(np.asarray(near))) >= clearance - 1e-5


@pytest.mark.skipif(not planners.available(), reason="OMPL is not installed")
def test_a_demonstration_set_is_written_and_read_back_for_training(tmp_path):
    """Planned with a clearance: every waypoint keeps it from every obstacle (the env's own
    distances), the set says so, and a certified set of that margin is not the evaluation's."""
    with pytest.raises(ConfigError, match="seed must be"):
        planners.demonstration_set("citrus_dense", 2, tmp_path / "held_out.npz", seed=0)
    path = tmp_path / "demos.npz"
    made = planners.demonstration_set("citrus_dense", 2, path, seed=3, time_limit_s=5.0, clearance=0.01)
    env = make_env("citrus_dense")
    demos, summary = demonstrations.load(str(path), env, "citrus_dense")
    assert summary["paths"] == len(made.kept) == len(demos) >= 1  # these two candidates are certified
    assert planners.load_certified(str(path)).clearance == made.clearance == 0.01
    sense = jax.jit(jax.vmap(lambda q, scene: jnp.min(env.sense(q, scene)[1].distance), in_axes=(0, None)))
    for i, p in enumerate(made.paths):
        np.testing.assert_allclose(np.asarray(demos.paths[i, : len(p)]), p, atol=1e-6)
        scene = jax.tree.map(lambda x, i=i: jnp.asarray(x[i]), made.queries.scenes)
        assert float(np.min(np.asarray(sense(jnp.asarray(p, jnp.float32), scene)))) >= 0.01 - 1e-6
    differs = planners.certified_differences(path, "citrus_dense", 2, seed=3, time_limit_s=5.0)
    assert differs and all("clearance" in d for d in differs)  # only the margin differs
    with pytest.raises(ConfigError, match="clearance"):
        planners.PlannerConfig(clearance=-0.01)


def test_a_clearance_makes_the_checker_refuse_configurations_nearer_than_it():
    env, demos, _ = dense()
    q = demos.paths[0, : int(demos.lengths[0])]
    scene = jax.tree.map(lambda x: x[0], demos.states.info["scene"])
    near = np.asarray(jax.vmap(lambda x: jnp.min(env.sense(x, scene)[1].distance))(q))
    margin = float(np.median(near))  # half the waypoints are nearer than it
    ok = np.asarray(planners.ev.config_checker(env, margin)(jnp.asarray(q), scene))
    np.testing.assert_array_equal(ok, near >= margin)
    assert ok.any() and not ok.all()
    assert np.asarray(planners.ev.config_checker(env)(jnp.asarray(q), scene)).all()  # free at no margin


def test_transitions_are_the_observations_and_actions_of_stepping_each_path_by_hand():
    """``demonstrations.transitions`` against one env stepped in a Python loop with the action
    computed in numpy from the path (the unit step to the next waypoint, clipped)."""
    env, demos, _ = dense()
    pick = np.argsort(np.asarray(demos.lengths))[:2]  # the two shortest paths
    sub = jax.tree.map(lambda x: x[pick], demos)
    data = demonstrations.transitions(env, sub)
    step = jax.jit(env.step)
    for row in range(2):
        state = jax.tree.map(lambda x: x[row], sub.states)
        path, n = np.asarray(sub.paths[row]), int(sub.lengths[row])
        t = 0
        while True:
            q = np.asarray(state.pipeline_state.q)
            action = np.clip((path[min(t + 1, n - 1)] - q) / env.config.max_joint_step, -1.0, 1.0)
            assert bool(data.valid[t, row])
            np.testing.assert_allclose(np.asarray(data.obs[t, row]), np.asarray(state.obs), atol=1e-5)
            np.testing.assert_allclose(np.asarray(data.actions[t, row]), action, atol=1e-5)
            state = step(state, jnp.asarray(action, jnp.float32))
            t += 1
            if float(state.done) > 0:
                break
        assert not np.asarray(data.valid[t:, row]).any()  # nothing after the episode's end
        assert bool(data.success[row]) == (float(state.info["success"]) > 0) and bool(data.success[row])
        assert t <= n - 1  # at most the path's steps: its last waypoint is the goal configuration
    # Under noise the env takes the noisy action, the record keeps the follower's own: the same
    # label at the shared start, then other states (and labels steering back to the path).
    noisy = demonstrations.transitions(env, sub, 0.3, jax.random.PRNGKey(3))
    np.testing.assert_allclose(np.asarray(noisy.actions[0]), np.asarray(data.actions[0]), atol=1e-6)
    assert not np.allclose(np.asarray(noisy.obs[1]), np.asarray(data.obs[1]), atol=1e-4)
    assert np.abs(np.asarray(noisy.actions)).max() <= 1.0
    with pytest.raises(ConfigError, match="noise"):
        demonstrations.transitions(env, sub, -0.1)


def test_behaviour_cloning_fits_a_known_policy_and_its_planner_acts_as_the_fit():
    """benchmarks/imitation.py's ``clone``: a tanh-linear map of standardised inputs is
    recovered, and the planner's ``apply`` is the fitted network on raw observations."""
    import sys
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import imitation

    rng = np.random.default_rng(0)
    obs = rng.normal(3.0, 2.0, (2048, 5)).astype(np.float32)
    w = rng.normal(0.0, 0.5, (5, 3)).astype(np.float32)
    actions = np.tanh(((obs - 3.0) / 2.0) @ w)
    params, losses = imitation.clone(obs, actions, (64,), 1500, 256, 3e-3, seed=0)
    assert losses[-50:].mean() < 0.02 * losses[:10].mean() and losses[-50:].mean() < 1e-3
    apply = imitation._apply((64,), 3)
    pred, carry = apply(params, (), jnp.asarray(obs[:100]), jnp.zeros((100,), bool))
    assert carry == ()
    assert np.mean(np.sum((np.asarray(pred) - actions[:100]) ** 2, -1)) < 2e-3  # the fit's own loss, on raw inputs
    np.testing.assert_allclose(np.asarray(pred), actions[:100], atol=0.1)
    again, _ = imitation.clone(obs, actions, (64,), 1500, 256, 3e-3, seed=0)
    np.testing.assert_array_equal(np.asarray(jax.tree.leaves(again)[0]), np.asarray(jax.tree.leaves(params)[0]))
