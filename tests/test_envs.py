"""Environments: brax compatibility, shapes, no NaN, no retracing, terminations, bad input."""

import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import AutoResetWrapper, VmapWrapper
from conftest import batch_reset, compiled

import mjx_picker
from mjx_picker._validate import ConfigError
from mjx_picker.envs import list_envs, make_env

TERMS = ("progress", "repulsion", "collision", "success", "action_cost")


def test_registry_lists_the_paper_environments():
    names = list_envs()
    for n in ("citrus_a", "citrus_b", "citrus_c", "grid_ur10", "citrus_a_discrete", "grid_ur10_discrete"):
        assert n in names


def test_is_a_brax_env_and_shapes(citrus_a):
    env, _, step = citrus_a
    assert isinstance(env, brax.envs.Env)
    s = batch_reset("citrus_a")
    n = env.robot.num_joints
    assert s.obs.shape == (32, env.observation_size)
    assert env.observation_size == sum(size for _, size in env.observation_layout())
    assert env.action_size == n
    a = jnp.zeros((32, n))
    s2 = step(s, a)
    assert s2.obs.shape == s.obs.shape and s2.reward.shape == (32,) and s2.done.shape == (32,)
    for key in ("ee_pos", "goal_pos", "min_distance", "success", "collision", "path_length"):
        assert key in s2.info
    assert s2.info["ee_pos"].shape == (32, 3)
    # Observation blocks hold what the layout says.
    np.testing.assert_allclose(s2.obs[:, :n], s2.pipeline_state.q)
    np.testing.assert_allclose(s2.obs[:, n:n + 3], s2.info["ee_pos"])
    np.testing.assert_allclose(s2.obs[:, n + 3:n + 6], s2.info["goal_pos"])


def test_reward_terms_sum_to_reward(citrus_a):
    env, _, step = citrus_a
    s = batch_reset("citrus_a")
    a = jax.random.uniform(jax.random.key(5), (32, env.action_size), minval=-1, maxval=1)
    s2 = step(s, a)
    total = sum(s2.metrics[k] for k in TERMS)
    np.testing.assert_allclose(total, s2.reward, rtol=1e-6, atol=1e-6)
    assert set(s2.metrics) == set(TERMS)


def _rollout(env, reset_state, num_steps, key, wrap=True):
    batched = AutoResetWrapper(VmapWrapper(env))
    traces = []

    def run(state, key):
        traces.append(1)

        def one(c, _):
            s, k = c
            k, ka, kb = jax.random.split(k, 3)
            if env.discrete:
                a = jax.random.randint(ka, s.done.shape, 0, env.action_size)
            else:
                # Random actions, with some saturated and some NaN entries.
                a = jax.random.uniform(ka, s.done.shape + (env.action_size,), minval=-3, maxval=3)
                a = jnp.where(jax.random.uniform(kb, a.shape) < 0.01, jnp.nan, a)
            s = batched.step(s, a)
            bad = jnp.any(~jnp.isfinite(s.obs)) | jnp.any(~jnp.isfinite(s.reward))
            return (s, k), (bad, s.done.sum(), s.info["collision"].sum(), s.info["success"].sum())

        (s, _), out = jax.lax.scan(one, (state, key), None, length=num_steps)
        return s, out

    run = jax.jit(run)
    state = reset_state
    state.info["first_pipeline_state"] = state.pipeline_state
    state.info["first_obs"] = state.obs
    return run, state, traces


@pytest.mark.parametrize("name", ["citrus_a", "grid_ur10"])
def test_no_nan_over_long_random_rollouts_and_no_retracing(name):
    env, _, _ = compiled(name)
    start = batch_reset(name)
    run, state, traces = _rollout(env, start, 150, jax.random.key(1))
    s, (bad, dones, collisions, successes) = run(state, jax.random.key(1))
    s, (bad2, _, _, _) = run(s, jax.random.key(2))
    assert len(traces) == 1, "the jitted rollout retraced on its second call"
    assert not bool(bad.any()) and not bool(bad2.any())
    assert int(dones.sum()) > 0 and int(collisions.sum()) > 0  # random flailing does collide


def test_jitted_step_does_not_retrace(citrus_a):
    env, _, _ = citrus_a
    count = []

    def step(s, a):
        count.append(1)
        return jax.vmap(env.step)(s, a)

    step = jax.jit(step)
    s = batch_reset("citrus_a")
    a = jnp.zeros((32, env.action_size))
    s = step(s, a)
    s = step(s, a + 0.5)
    assert len(count) == 1


def test_success_collision_and_step_limit_terminate(citrus_a):
    env, _, step = citrus_a
    s = batch_reset("citrus_a")
    scene = s.info["scene"]
    # Success: start one small step away from the goal configuration.
    q_near = scene.goal_q - 0.2 * env.config.max_joint_step
    near = s.replace(pipeline_state=s.pipeline_state.replace(q=q_near))
    s2 = step(near, jnp.full((32, env.action_size), 0.2))
    assert bool(jnp.all(s2.info["success"] == 1.0)) and bool(jnp.all(s2.done == 1.0))
    assert bool(jnp.all(s2.metrics["success"] > 0))
    # Collision: put a sphere obstacle on the end effector's path.
    ee = s.info["ee_pos"]
    centers = scene.obstacles.sphere_center.at[:, 0].set(ee)
    masks = scene.obstacles.sphere_mask.at[:, 0].set(True)
    radii = scene.obstacles.sphere_radius.at[:, 0].set(0.1)
    blocked_scene = scene.replace(obstacles=scene.obstacles.replace(
        sphere_center=centers, sphere_mask=masks, sphere_radius=radii))
    blocked = s.replace(info={**s.info, "scene": blocked_scene})
    s3 = step(blocked, jnp.zeros((32, env.action_size)))
    assert bool(jnp.all(s3.info["collision"] == 1.0)) and bool(jnp.all(s3.done == 1.0))
    assert bool(jnp.all(s3.info["success"] == 0.0))
    assert bool(jnp.all(s3.metrics["collision"] < 0))
    # Step limit: one step before the limit, the next step truncates.
    late = s.replace(pipeline_state=s.pipeline_state.replace(
        steps=jnp.full((32,), env.config.max_steps - 1, jnp.int32)))
    s4 = step(late, jnp.zeros((32, env.action_size)))
    assert bool(jnp.all(s4.done == 1.0))
    ongoing = (s4.info["success"] == 0) & (s4.info["collision"] == 0)
    np.testing.assert_array_equal(s4.info["truncation"], ongoing.astype(jnp.float32))


def test_path_length_is_the_sum_of_end_effector_moves(citrus_a):
    env, _, step = citrus_a
    s = batch_reset("citrus_a")
    ees = [np.asarray(s.info["ee_pos"])]
    for i in range(5):
        a = jnp.full((32, env.action_size), 0.3 * (-1) ** i)
        s = step(s, a)
        ees.append(np.asarray(s.info["ee_pos"]))
    ref = sum(np.linalg.norm(ees[i + 1] - ees[i], axis=-1) for i in range(5))
    np.testing.assert_allclose(s.info["path_length"], ref, rtol=1e-5, atol=1e-6)
    # And the end effector is where numpy says: fk of the state's q.
    ee_ref = jax.vmap(lambda q: env.robot.fk(q)[-1])(s.pipeline_state.q)
    np.testing.assert_allclose(s.info["ee_pos"], ee_ref, atol=1e-6)


def test_discrete_variant_moves_one_joint():
    env = make_env("citrus_a_discrete")
    n = env.robot.num_joints
    assert env.action_size == 2 * n + 1
    s = batch_reset("citrus_a")  # same scene family: states are interchangeable
    step = jax.jit(jax.vmap(env.step))
    actions = jnp.arange(32, dtype=jnp.int32) % (2 * n + 1)
    s2 = step(s, actions)
    for i, a in enumerate(np.asarray(actions)):
        expected = np.zeros(n)
        if a < n:
            expected[a] = env.config.max_joint_step
        elif a < 2 * n:
            expected[a - n] = -env.config.max_joint_step
        q_ref = np.clip(np.asarray(s.pipeline_state.q[i]) + expected, env.robot.joint_lower, env.robot.joint_upper)
        np.testing.assert_allclose(s2.pipeline_state.q[i], q_ref, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(s2.obs)))


def test_apf_prior_moves_towards_the_goal_in_free_space():
    env = make_env("citrus_a", reward={"apf": "reward+prior", "prior_weight": 1.0})
    s = batch_reset("citrus_a")
    # Empty the scenes so only the attractive force acts.
    scene = s.info["scene"]
    empty = scene.replace(obstacles=scene.obstacles.replace(
        capsule_mask=jnp.zeros_like(scene.obstacles.capsule_mask),
        sphere_mask=jnp.zeros_like(scene.obstacles.sphere_mask), ground_z=jnp.full((32,), -10.0)))
    s = jax.vmap(env.reset_to)(empty)
    step = jax.jit(jax.vmap(env.step))
    d0 = s.pipeline_state.distance
    for _ in range(3):
        s = step(s, jnp.zeros((32, env.action_size)))
    assert float((s.pipeline_state.distance < d0).mean()) > 0.95
    assert bool(jnp.all(jnp.abs(s.pipeline_state.prior) <= 1.0 + 1e-6))


def test_resolved_rate_prior_matches_numpy_and_reaches_the_goal_in_free_space():
    from mjx_picker import potential
    rng = np.random.default_rng(0)
    jac, err = rng.normal(size=(3, 6)), rng.normal(size=3) * 0.01
    link_jac, f_rep = rng.normal(size=(6, 3, 6)), rng.normal(size=(6, 3)) * 0.1
    got = potential.resolved_rate_prior(jnp.asarray(jac), jnp.asarray(err), 0.05, 0.05, jnp.asarray(link_jac),
                                        jnp.asarray(f_rep), 0.1)
    dq = jac.T @ np.linalg.solve(jac @ jac.T + 0.05 ** 2 * np.eye(3), err) / 0.05
    tau = dq + 0.1 * np.einsum("lkn,lk->n", link_jac, f_rep)
    np.testing.assert_allclose(got, tau / max(1.0, np.abs(tau).max()), rtol=1e-5, atol=1e-6)
    # Following the prior alone in emptied scenes ends within the goal tolerance.
    env = make_env("citrus_a", reward={"apf": "reward+prior", "prior_weight": 1.0, "prior_mode": "resolved_rate"})
    scene = batch_reset("citrus_a").info["scene"]
    empty = scene.replace(obstacles=scene.obstacles.replace(
        capsule_mask=jnp.zeros_like(scene.obstacles.capsule_mask),
        sphere_mask=jnp.zeros_like(scene.obstacles.sphere_mask), ground_z=jnp.full((32,), -10.0)))
    s = jax.vmap(env.reset_to)(empty)
    step = jax.jit(jax.vmap(env.step))
    reached = np.zeros(32, bool)
    for _ in range(env.config.max_steps):
        s = step(s, jnp.zeros((32, env.action_size)))
        reached |= np.asarray(s.info["success"]) > 0
    assert reached.mean() >= 0.95


def test_brax_training_wrappers_accept_the_env():
    env = make_env("citrus_a", max_steps=10)
    wrapped = brax.envs.training.wrap(env, episode_length=10)
    assert wrapped.observation_size == env.observation_size and wrapped.action_size == env.action_size


def test_bad_inputs_fail_with_the_field_name(citrus_a):
    with pytest.raises(ConfigError, match="unknown environment 'citrus_z'"):
        make_env("citrus_z")
    with pytest.raises(ConfigError, match="unknown config field 'max_step'"):
        make_env("citrus_a", max_step=3)
    with pytest.raises(ConfigError, match="unknown config field 'reward.apf_mode'"):
        make_env("citrus_a", **{"reward.apf_mode": "off"})
    with pytest.raises(ConfigError, match="reward.apf must be one of"):
        make_env("citrus_a", reward={"apf": "on"})
    with pytest.raises(ConfigError, match="max_joint_step must be in"):
        make_env("citrus_a", max_joint_step=-0.1)
    with pytest.raises(ConfigError, match="goal_tolerance"):
        make_env("citrus_a", goal_tolerance=0.0)
    env, _, _ = citrus_a
    s = batch_reset("citrus_a")
    one = jax.tree.map(lambda x: x[0], s)
    with pytest.raises(ValueError, match=r"the action must have shape \(6,\)"):
        env.step(one, jnp.zeros(5))
    discrete = make_env("citrus_a_discrete")
    with pytest.raises(ValueError, match="one integer index"):
        discrete.step(one, jnp.zeros(6, jnp.int32))
    with pytest.raises(ValueError, match="must be an integer"):
        discrete.step(one, jnp.asarray(1.0))


def test_package_exports_make_env():
    assert mjx_picker.make_env is make_env


def test_observe_prior_appends_the_apf_prior():
    env = make_env("citrus_a", observe_prior=True)
    base = make_env("citrus_a")
    assert env.observation_size == base.observation_size + env.robot.num_joints
    assert env.observation_layout()[-1] == ("apf_prior", env.robot.num_joints)
    state = jax.jit(env.reset)(jax.random.key(3))
    prior = state.pipeline_state.prior
    np.testing.assert_allclose(state.obs[-env.robot.num_joints:], prior)
    assert abs(float(jnp.max(jnp.abs(prior))) - 1.0) < 1e-5     # the prior is scaled to the action box


def test_equal_configs_make_equal_envs_that_share_compiled_batches():
    from mjx_picker.envs import batch

    a, a2 = make_env("citrus_a"), make_env("citrus_a")
    assert a == a2 and hash(a) == hash(a2) and a != make_env("citrus_b")
    assert a != make_env("citrus_a", observe_prior=True)
    # The scene sampler depends on the scene generator and the arm only: an env that
    # differs in its observation or reward, or its discrete twin, shares it.
    assert batch.scene_sampler(a) is batch.scene_sampler(make_env("citrus_a", observe_prior=True))
    assert batch.scene_sampler(a) is batch.scene_sampler(make_env("citrus_a_discrete"))
    assert batch.scene_sampler(a) is not batch.scene_sampler(make_env("citrus_b"))
    assert batch.batch_reset(a) is batch.batch_reset(a2)


def test_any_number_of_rows_runs_in_chunks_of_at_most_two_sizes():
    # The sampler and the reset are compiled per chunk size: batches of any size (queries,
    # pools, evaluation sets) must share the large and the small chunk, not add a program.
    from mjx_picker.envs import batch

    assert batch.chunk_sizes(4096) == (4096, batch.SMALL_CHUNK) and batch.chunk_sizes(2) == (2,)
    calls = {}
    for n, expected in [(1, [64]), (64, [64]), (70, [64, 64]), (128, [128]), (300, [128, 128, 64])]:
        seen = calls.setdefault(n, [])
        xs = {"a": np.arange(n * 3, dtype=np.float32).reshape(n, 3), "b": np.arange(n)}
        out = batch.map_in_sizes(lambda t: (seen.append(t["a"].shape[0]), jax.tree.map(lambda x: x * 2, t))[1],
                                 xs, (128, 64))
        np.testing.assert_array_equal(out["a"], xs["a"] * 2)
        np.testing.assert_array_equal(out["b"], xs["b"] * 2)
        assert seen == expected, (n, seen)


def test_sample_states_in_padded_chunks_match_one_reset_per_key():
    from mjx_picker.envs import batch

    env = make_env("citrus_a", observe_prior=True)
    keys = jax.random.split(jax.random.key(5), 5)
    scenes, states = batch.sample_states(env, keys, chunk_size=2)  # chunks 2 + 2 + 1 (padded)
    assert states.obs.shape == (5, env.observation_size)
    reset = jax.jit(env.reset)  # the reference: one unbatched reset per key
    for i in range(5):
        ref = reset(keys[i])
        np.testing.assert_allclose(states.obs[i], ref.obs, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(scenes.target[i], ref.info["scene"].target, rtol=1e-6, atol=1e-6)  # metres: 1 micron
