"""Planning evaluation and the OMPL baselines: metrics on hand-built paths, identical queries."""

import mjx_picker  # noqa: F401

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_picker import ConfigError, evaluate as ev, planners

CERTIFIED = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "certified"


@functools.lru_cache(maxsize=None)
def queries(num=8, observe_prior=True):
    return ev.make_queries("citrus_a", num, seed=3, observe_prior=observe_prior)


def emptied(scenes_):
    obs = scenes_.obstacles
    return scenes_.replace(obstacles=obs.replace(capsule_mask=np.zeros_like(obs.capsule_mask),
                                                 sphere_mask=np.zeros_like(obs.sphere_mask),
                                                 ground_z=np.full_like(obs.ground_z, -10.0)))


def mujoco_ee(robot, q):
    """End-effector position from MuJoCo's own CPU kinematics (independent of MJX)."""
    data = mujoco.MjData(robot.mj_model)
    data.qpos[:] = q
    mujoco.mj_kinematics(robot.mj_model, data)
    return data.xpos[mujoco.mj_name2id(robot.mj_model, mujoco.mjtObj.mjOBJ_BODY, "ee")].copy()


def test_densify_bounds_the_joint_step_and_keeps_the_waypoints():
    path = np.array([[0.0, 0.0], [0.23, -0.1], [0.23, -0.1], [-0.5, 0.4]])
    dense = ev.densify(path, 0.05)
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 0.05 + 1e-12
    for p in path:
        assert np.min(np.max(np.abs(dense - p), axis=1)) < 1e-12
    np.testing.assert_allclose(dense[[0, -1]], path[[0, -1]])


def test_path_length_of_a_base_rotation_matches_mujoco():
    q = queries()
    env = ev.query_env(q)
    scene = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    start = np.asarray(q.scenes.start_q[0], np.float64)
    end = start.copy()
    end[0] += 0.8                                # the base joint only: the end effector draws an arc
    path = ev.densify(np.stack([start, end]), 0.01)
    m = ev.path_metrics(env, scene, [path])
    ee = np.array([mujoco_ee(env.robot, p) for p in path])
    reference = np.sum(np.linalg.norm(np.diff(ee, axis=0), axis=1))
    radius = np.linalg.norm(ee[0, :2])
    np.testing.assert_allclose(m["path_length_m"][0], reference, rtol=1e-4)
    np.testing.assert_allclose(m["path_length_m"][0], radius * 0.8, rtol=1e-3)   # arc length r * theta
    np.testing.assert_allclose(m["joint_path_length"][0], 0.8, rtol=1e-5)
    assert not m["collision"][0]
    np.testing.assert_allclose(m["final_offset_m"][0], np.linalg.norm(ee[-1] - q.scenes.target[0]), atol=1e-5)


def test_reaching_the_goal_configuration_succeeds_and_a_colliding_path_fails():
    q = queries()
    env = ev.query_env(q)
    scene = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    start, goal = np.asarray(q.scenes.start_q[0]), np.asarray(q.scenes.goal_q[0])
    path = ev.densify(np.stack([start, goal]), 0.05)
    m = ev.path_metrics(env, scene, [path])
    assert m["success"][0] and not m["collision"][0] and m["final_offset_m"][0] < env.config.goal_tolerance
    # A sphere on the end effector's route halfway along makes the same path a failure.
    mid = mujoco_ee(env.robot, path[len(path) // 2])
    obs = scene.obstacles
    blocked = scene.replace(obstacles=obs.replace(
        sphere_center=_set(obs.sphere_center, mid),
        sphere_radius=_set1(obs.sphere_radius, 0.03), sphere_mask=_set1(obs.sphere_mask, True)))
    m = ev.path_metrics(env, blocked, [path])
    assert m["collision"][0] and not m["success"][0] and m["min_clearance_m"][0] < 0
    # Not found: a failure, whatever the path.
    m = ev.path_metrics(env, scene, [path], found=np.array([False]))
    assert not m["success"][0]


def test_stop_at_tolerance_scores_a_path_up_to_its_first_waypoint_near_the_target():
    q = queries()
    env = ev.query_env(q)
    scene = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    start, goal = np.asarray(q.scenes.start_q[0]), np.asarray(q.scenes.goal_q[0])
    beyond = goal + 0.3 * (goal - start)  # the path passes through the goal and goes on past it
    path = ev.densify(np.stack([start, goal, beyond]), 0.01)
    full = ev.path_metrics(env, scene, [path])
    cut = ev.path_metrics(env, scene, [path], stop_at_tolerance=True)
    # By hand: the first waypoint whose end effector is within the tolerance ends the path.
    ee = np.array([mujoco_ee(env.robot, p) for p in path])
    inside = np.linalg.norm(ee - np.asarray(q.scenes.target[0]), axis=1) < env.config.goal_tolerance
    first = int(np.argmax(inside))
    assert not inside[-1] and 0 < first < len(path) - 1
    assert cut["waypoints"][0] == first + 1 and full["waypoints"][0] == len(path)
    assert cut["success"][0] and not full["success"][0]  # the same task as a policy's episode
    np.testing.assert_allclose(cut["path_length_m"][0], np.sum(np.linalg.norm(np.diff(ee[:first + 1], axis=0), axis=1)),
                               rtol=1e-4)
    assert cut["path_length_m"][0] < full["path_length_m"][0]
    np.testing.assert_allclose(cut["final_offset_m"][0], np.linalg.norm(ee[first] - q.scenes.target[0]), atol=1e-5)
    # Scoring stops there: an obstacle by the goal pose weighs as on the path cut by hand.
    obs = scene.obstacles
    blocked = scene.replace(obstacles=obs.replace(
        sphere_center=_set(obs.sphere_center, ee[-1] + np.array([0.0, 0.0, 0.05])),
        sphere_radius=_set1(obs.sphere_radius, 0.02), sphere_mask=_set1(obs.sphere_mask, True)))
    assert ev.path_metrics(env, blocked, [path[:first + 1]])["success"][0] == \
        ev.path_metrics(env, blocked, [path], stop_at_tolerance=True)["success"][0]


def _set(centers, point):
    out = np.array(centers)
    out[0, 0] = point
    return out


def _set1(values, value):
    out = np.array(values)
    out[0, 0] = value
    return out


def test_queries_are_seeded_and_round_trip(tmp_path):
    a, b = queries(), ev.make_queries("citrus_a", 8, seed=3, observe_prior=True)
    for x, y in zip(jax.tree.leaves(a.scenes), jax.tree.leaves(b.scenes)):
        np.testing.assert_array_equal(x, y)
    c = ev.make_queries("citrus_a", 8, seed=4, observe_prior=True)
    assert not np.array_equal(a.scenes.target, c.scenes.target)
    path = str(tmp_path / "q.npz")
    ev.save_queries(a, path)
    loaded = ev.load_queries(path)
    assert loaded.env == "citrus_a" and loaded.seed == 3 and dict(loaded.env_overrides) == {"observe_prior": True}
    for x, y in zip(jax.tree.leaves(a.scenes), jax.tree.leaves(loaded.scenes)):
        np.testing.assert_array_equal(x, y)


def test_policy_planner_metrics_agree_with_the_environment():
    q = queries()
    result = ev.evaluate(ev.apf_planner("citrus_a"), "citrus_a", q, latency_queries=2, keep_paths=True)
    env = ev.query_env(q)
    # The same policy stepped through the env directly, episode by episode.
    state = jax.vmap(env.reset_to)(jax.tree.map(jnp.asarray, q.scenes))
    step = jax.jit(jax.vmap(env.step))
    n = env.robot.num_joints
    success = np.zeros(len(q), bool)
    length = np.zeros(len(q))
    alive = np.ones(len(q), bool)
    for _ in range(env.max_episode_steps):
        state = step(state, jnp.clip(state.obs[:, -n:], -1, 1))
        done = np.asarray(state.done) > 0
        newly = alive & done
        success |= newly & (np.asarray(state.info["success"]) > 0)
        length = np.where(newly, np.asarray(state.info["path_length"]), length)
        alive &= ~done
    np.testing.assert_array_equal(result.per_query["success"], success)
    ok = success
    np.testing.assert_allclose(result.per_query["path_length_m"][ok], length[ok], rtol=1e-4, atol=1e-5)
    s = result.summary
    assert s["queries"] == len(q) and s["success_rate_ci"][0] <= s["success_rate"] <= s["success_rate_ci"][1]
    assert s["planning_time_s"] > 0 and s["latency_s"] > 0
    assert all(np.allclose(p[0], q.scenes.start_q[i]) for i, p in enumerate(result.paths))
    # Untimed: the batch once, the same paths and scores, no times.
    untimed = ev.evaluate(ev.apf_planner("citrus_a"), "citrus_a", q, keep_paths=True, timed=False)
    np.testing.assert_array_equal(untimed.per_query["success"], success)
    for a, b in zip(untimed.paths, result.paths):
        np.testing.assert_array_equal(a, b)
    assert "planning_time_s" not in untimed.per_query
    assert not {"latency_s", "batch_wall_s", "compile_s", "planning_time_s"} & set(untimed.summary)
    assert untimed.summary["success_rate"] == s["success_rate"] and untimed.summary["queries"] == len(q)


def test_the_early_exit_rollout_plans_exactly_what_the_full_length_scan_does():
    q = queries()
    planner = ev.apf_planner("citrus_a")
    env = ev.query_env(q, planner)
    scenes_ = jax.tree.map(jnp.asarray, q.scenes)
    (early_paths, early_lengths), (full_paths, full_lengths) = [
        jax.tree.map(np.asarray, ev.make_rollout(env, planner, early_exit=e)(planner.params, scenes_))
        for e in (True, False)]
    # Same steps, same outcomes; the waypoints agree to float32 rounding (XLA compiles the
    # while loop's body and the scan's, or a batch of 8 and of 1, apart: not to the last bit).
    np.testing.assert_array_equal(early_lengths, full_lengths)
    for path, full, length in zip(early_paths, full_paths, early_lengths):
        np.testing.assert_allclose(path[:length], full[:length], rtol=0, atol=1e-5)
    early = ev.path_metrics(env, scenes_, early_paths, lengths=early_lengths)
    full = ev.path_metrics(env, scenes_, full_paths, lengths=full_lengths)
    for key in ("success", "collision", "found", "waypoints"):
        np.testing.assert_array_equal(early[key], full[key], err_msg=key)
    for key in ("path_length_m", "joint_path_length", "final_offset_m", "min_clearance_m"):
        np.testing.assert_allclose(early[key], full[key], rtol=1e-5, atol=1e-6, err_msg=key)
    assert early["success"].any() and early_lengths.max() < full_paths.shape[1]  # episodes end early
    # A single query runs its own episode's steps: the same path as in the batch.
    i = int(np.argmin(early_lengths))
    path, length = jax.tree.map(np.asarray, ev.make_rollout(env, planner)(
        planner.params, jax.tree.map(lambda x: x[i:i + 1], scenes_)))
    assert int(length[0]) == early_lengths[i] <= env.max_episode_steps
    np.testing.assert_allclose(path[0, :length[0]], early_paths[i, :length[0]], rtol=0, atol=1e-5)


def test_confidence_intervals():
    lo, hi = ev.wilson_interval(9, 10)
    np.testing.assert_allclose([lo, hi], [0.5958, 0.9821], atol=1e-3)      # textbook Wilson interval
    assert ev.wilson_interval(0, 20)[0] == 0.0 and ev.wilson_interval(20, 20)[1] == 1.0
    lo, hi = ev.bootstrap_interval(np.arange(100.0))
    assert lo < 49.5 < hi and hi - lo < 2 * 1.96 * np.std(np.arange(100.0)) / 10 * 1.2


def test_bad_inputs_fail_clearly():
    q = queries()
    with pytest.raises(ConfigError, match="empty"):
        ev.evaluate(ev.apf_planner(), "citrus_a",
                    ev.Queries(env="citrus_a", seed=0, scenes=jax.tree.map(lambda x: x[:0], q.scenes)))
    # The planner brings its own observation settings: APF runs on queries made without them.
    assert ev.evaluate(ev.apf_planner(), "citrus_a", queries(observe_prior=False), latency_queries=1).summary
    wrong = dataclasses.replace(ev.apf_planner(), env_overrides={})
    with pytest.raises(ConfigError, match="observations of size"):
        ev.evaluate(wrong, "citrus_a", queries(observe_prior=False))
    with pytest.raises(ConfigError, match="does not match"):
        ev.evaluate(ev.apf_planner(), "citrus_b", q)
    wrong_actions = dataclasses.replace(ev.apf_planner(), action_size=13)
    with pytest.raises(ConfigError, match="actions of size 13"):
        ev.evaluate(wrong_actions, "citrus_a", q)
    with pytest.raises(ConfigError, match="PolicyPlanner"):
        ev.evaluate(lambda obs: obs, "citrus_a", q)
    ur10 = ev.apf_planner("grid_ur10")
    with pytest.raises(ConfigError, match="robot"):
        ev.evaluate(ur10, "citrus_a", q)
    with pytest.raises(ConfigError, match="algorithm"):
        planners.PlannerConfig(algorithm="prm")
    with pytest.raises(ConfigError, match="time_limit_s"):
        planners.PlannerConfig(time_limit_s=0.0)


def test_missing_ompl_names_the_extra(monkeypatch):
    import builtins
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "ompl" or name.startswith("ompl."):
            raise ImportError("No module named 'ompl'")
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ImportError, match=r"mjx_picker\[planners\].*RL rows"):
        planners.import_ompl()
    assert not planners.available()


needs_ompl = pytest.mark.skipif(not planners.available(), reason="OMPL is not installed")


@needs_ompl
@pytest.mark.parametrize("algorithm", ["rrt_connect", "rrt"])
def test_ompl_plans_in_an_empty_scene(algorithm):
    q = queries()
    free = ev.Queries(env=q.env, seed=q.seed, scenes=jax.tree.map(lambda x: x[:2], emptied(q.scenes)),
                      env_overrides=q.env_overrides)
    raw, simplified = planners.evaluate_planner(free, planners.PlannerConfig(algorithm=algorithm, time_limit_s=2.0))
    assert raw.summary["success_rate"] == 1.0 and simplified.summary["success_rate"] == 1.0
    for r in (raw, simplified):
        for i, p in enumerate(r.paths):     # the same queries: from their start to their goal
            np.testing.assert_allclose(p[0], free.scenes.start_q[i], atol=1e-6)
            np.testing.assert_allclose(p[-1], free.scenes.goal_q[i], atol=1e-6)
    assert simplified.summary["path_length_m"] <= raw.summary["path_length_m"] + 1e-6


def _walled(scenes_):
    """The scenes emptied, then a ball around each target that encloses the goal pose."""
    obs = scenes_.obstacles
    return scenes_.replace(obstacles=obs.replace(
        sphere_center=_set(obs.sphere_center, np.asarray(scenes_.target[0])),
        sphere_radius=_set1(obs.sphere_radius, 0.25), sphere_mask=_set1(obs.sphere_mask, True)))


@needs_ompl
def test_certification_keeps_the_solvable_queries_and_their_checked_paths():
    q = queries()
    free = jax.tree.map(lambda x: x[:2], emptied(q.scenes))
    blocked = _walled(jax.tree.map(lambda x: x[2:3], emptied(q.scenes)))
    mixed = ev.Queries(env=q.env, seed=q.seed, env_overrides=q.env_overrides,
                       scenes=jax.tree.map(lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)]), free, blocked))
    cert = planners.certify_queries(mixed, time_limit_s=0.5)
    assert list(cert.kept) == [0, 1] and cert.candidates == 3 and abs(cert.fraction - 2 / 3) < 1e-12
    np.testing.assert_array_equal(cert.queries.scenes.target, mixed.scenes.target[:2])
    check = planners.make_checker(ev.query_env(mixed))
    for i, path in enumerate(cert.paths):  # each certificate re-checked waypoint by waypoint, start to goal
        scene = jax.tree.map(lambda x: jnp.asarray(x[i]), cert.queries.scenes)
        assert np.all(np.asarray(check(jnp.asarray(path, jnp.float32), scene)))
        assert np.max(np.abs(np.diff(path, axis=0))) <= 0.05 + 1e-6
        np.testing.assert_allclose(path[[0, -1]], np.stack([mixed.scenes.start_q[i], mixed.scenes.goal_q[i]]),
                                   atol=1e-6)
    # The straight line to the goal: free in the empty scenes, through the ball in the walled one.
    line = ev.straight_line(mixed)
    assert list(line.per_query["success"]) == [True, True, False] and line.method == "straight line"


@needs_ompl
def test_ompl_fails_when_the_goal_is_walled_off():
    q = queries()
    scenes_ = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    obs = scenes_.obstacles
    walled = scenes_.replace(obstacles=obs.replace(     # a ball around the target encloses the goal pose
        sphere_center=_set(obs.sphere_center, np.asarray(scenes_.target[0])),
        sphere_radius=_set1(obs.sphere_radius, 0.25), sphere_mask=_set1(obs.sphere_mask, True)))
    blocked = ev.Queries(env=q.env, seed=q.seed, scenes=walled, env_overrides=q.env_overrides)
    raw, _ = planners.evaluate_planner(blocked, planners.PlannerConfig(time_limit_s=0.5))
    assert raw.summary["success_rate"] == 0.0 and raw.summary["found_rate"] == 0.0


def test_a_zero_residual_policy_plans_exactly_the_apf_prior_and_seeds_share_one_rollout():
    import types

    from mjx_picker import training
    from mjx_picker.envs import make_env

    config = training.preset("sac", "citrus_a", mode="residual", learner={"actor_final_scale": 0.0})
    assert config.env_overrides["reward"]["apf"] == "reward+prior"
    env = make_env(config.env, **config.env_overrides)
    agent = training.make_agent(config, env)
    fake = lambda seed: types.SimpleNamespace(  # noqa: E731  (the TrainResult fields a planner uses)
        config=config, env=env, agent=agent, params=agent.policy_params(agent.init(jax.random.key(seed))))
    p0, p1 = ev.planner_from_result(fake(0), "a"), ev.planner_from_result(fake(1), "b")
    q = queries()
    env = ev.query_env(q, p0)
    assert ev.make_rollout(env, p0) is ev.make_rollout(env, p1)  # compiled once for both seeds
    apf_env = ev.query_env(q, ev.apf_planner("citrus_a"))
    assert ev.make_rollout(apf_env, ev.apf_planner("citrus_a")) is ev.make_rollout(apf_env, ev.apf_planner("citrus_a"))
    # The actor's output is exactly zero, so the residual env moves along the prior alone.
    residual = ev.evaluate(p0, "citrus_a", q, latency_queries=1, keep_paths=True)
    apf = ev.evaluate(ev.apf_planner("citrus_a"), "citrus_a", q, latency_queries=1, keep_paths=True)
    np.testing.assert_array_equal(residual.per_query["success"], apf.per_query["success"])
    for a, b in zip(residual.paths, apf.paths):
        np.testing.assert_allclose(a, b, atol=1e-6)


def _steps_by_hand(robot, path, target, tol):
    """Policy steps to follow a densified path: its waypoints up to the first one whose end
    effector (MuJoCo's own kinematics) is within the tolerance, less one."""
    inside = [np.linalg.norm(mujoco_ee(robot, p) - target) < tol for p in path]
    return int(np.argmax(inside)) if any(inside) else len(path) - 1


def test_the_shortcut_of_a_detour_in_an_empty_scene_is_the_straight_line_and_its_steps_count_by_hand():
    q = queries()
    env = ev.query_env(q)
    one = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    start, goal = np.asarray(one.start_q[0], np.float64), np.asarray(one.goal_q[0], np.float64)
    lower, upper = np.asarray(env.robot.joint_lower), np.asarray(env.robot.joint_upper)
    detour = np.clip(0.5 * (start + goal) + np.array([0.4, -0.3] + [0.2] * (len(start) - 2)), lower, upper)
    path = ev.densify(np.stack([start, detour, goal]), 0.05)
    short = ev.shortcut(env, jax.tree.map(lambda x: jnp.asarray(x[0]), one), path)
    np.testing.assert_allclose(short, np.stack([start, goal]))  # nothing in the way: one segment
    steps = ev.horizon_steps(ev.Queries(env=q.env, seed=q.seed, env_overrides=q.env_overrides, scenes=one), [path])
    target, tol = np.asarray(one.target[0]), env.config.goal_tolerance
    straight = _steps_by_hand(env.robot, ev.densify(np.stack([start, goal]), env.config.max_joint_step), target, tol)
    assert steps["straight"][0] == straight == steps["shortcut"][0] and steps["shortcut_free"][0]
    assert steps["path"][0] == _steps_by_hand(env.robot, ev.densify(path, env.config.max_joint_step), target, tol)
    assert steps["path"][0] > steps["shortcut"][0]


def test_the_shortcut_of_a_certified_hard_tier_path_stays_free_and_needs_fewer_steps():
    cert = planners.load_certified(str(CERTIFIED / "citrus_dense_seed0_200.npz"))  # committed
    queries_, paths = ev.subset(cert.queries, [0, 1]), cert.paths[:2]
    env = ev.query_env(queries_)
    check = ev.config_checker(env)
    for i, path in enumerate(paths):
        scene = jax.tree.map(lambda x: jnp.asarray(x[i]), queries_.scenes)
        short = ev.shortcut(env, scene, path)
        np.testing.assert_allclose(short[[0, -1]], path[[0, -1]])
        assert 2 <= len(short) < len(path)
        assert np.all(np.asarray(check(jnp.asarray(ev.densify(short, 0.05), jnp.float32), scene)))  # re-checked
    steps = ev.horizon_steps(queries_, paths)
    assert np.all(steps["shortcut_free"])
    assert np.all(steps["straight"] <= steps["shortcut"]) and np.all(steps["shortcut"] < steps["path"])


def test_a_replayed_path_scores_what_stepping_the_env_by_hand_scores():
    q = queries()
    env = ev.query_env(q)
    one = jax.tree.map(lambda x: x[:1], emptied(q.scenes))
    start, goal = np.asarray(one.start_q[0], np.float64), np.asarray(one.goal_q[0], np.float64)
    path = ev.densify(np.stack([start, goal]), env.config.max_joint_step)
    got = ev.replay_returns(env, one, [path], gamma=0.9)
    # By hand: one env.step per waypoint, the action its increment, until the episode ends.
    step = jax.jit(env.step)
    state = env.reset_to(jax.tree.map(lambda x: jnp.asarray(x[0]), one))
    ret, total, t = 0.0, 0.0, 0
    while t + 1 < len(path) and not bool(state.done):
        state = step(state, jnp.asarray((path[t + 1] - path[t]) / env.config.max_joint_step, jnp.float32))
        ret, total, t = ret + 0.9 ** t * float(state.reward), total + float(state.reward), t + 1
    assert bool(state.info["success"]) and got["success"][0] and got["steps"][0] == t
    np.testing.assert_allclose([got["return"][0], got["total_reward"][0]], [ret, total], rtol=1e-5)
    residual = ev.make_env("citrus_a", reward={"apf": "reward+prior"})
    with pytest.raises(ConfigError, match="reward\\+prior"):
        ev.replay_returns(residual, one, [path])
    with pytest.raises(ConfigError, match="discrete env"):
        ev.replay_returns(ev.make_env("citrus_a_discrete"), one, [path])
