"""Hindsight goals (``TrainConfig.her_ratio``): relabelled steps, future rows, the trainer's wiring.

The reference for a relabelled step is the environment itself: the same pose and action
stepped in the scene with its target moved to the new goal.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import batch_reset, compiled

from mjx_picker._validate import ConfigError
from mjx_picker.agents.base import Transition
from mjx_picker.replay import BufferSample, make_buffer, uniform
from mjx_picker.training import preset
from mjx_picker.training.loop import make_relabel


def _steps(env, step, num_steps=6, seed=3, name="citrus_a"):
    """A short random rollout of 32 envs: (states before, actions, states after) per step."""
    state = batch_reset(name)
    out, key = [], jax.random.key(seed)
    for _ in range(num_steps):
        key, k = jax.random.split(key)
        action = jax.random.uniform(k, (32, env.action_size), minval=-1, maxval=1)
        nxt = step(state, action)
        out.append((state, action, nxt))
        state = nxt
    return out


@pytest.mark.parametrize("name", ["citrus_a", "grid_ur10"])
def test_a_step_relabelled_equals_the_env_stepped_towards_that_goal(name):
    env, _, step = compiled(name)
    assert env.relabels_goals
    relabel = jax.jit(jax.vmap(env.relabel))
    reset_to = jax.jit(jax.vmap(env.reset_to))
    rollout = _steps(env, step, name=name)
    state, action, nxt = rollout[2]
    # Goals: the step's own (no change), the pose it reached (success), one reached later, a random point.
    own = state.obs[:, env._block("goal_pos")]
    reached = env.achieved_goal(nxt.obs)
    later = env.achieved_goal(rollout[-1][2].obs)
    random = own + jax.random.normal(jax.random.key(1), own.shape) * 0.05
    for goal in (own, reached, later, random):
        obs, next_obs, reward, terminal = relabel(state.obs, nxt.obs, nxt.reward, goal)
        scene = state.info["scene"]
        moved = reset_to(scene.replace(target=goal, start_q=state.pipeline_state.q))
        ref = step(moved, action)
        np.testing.assert_allclose(obs, moved.obs, atol=1e-6)
        np.testing.assert_allclose(next_obs, ref.obs, atol=1e-6)
        np.testing.assert_allclose(reward, ref.reward, atol=1e-5)
        ref_terminal = np.maximum(np.asarray(ref.info["success"]), np.asarray(ref.info["collision"]))
        np.testing.assert_array_equal(terminal, ref_terminal)
    # The reached pose is within the tolerance of itself: a success (unless the step collided).
    _, _, _, terminal = relabel(state.obs, nxt.obs, nxt.reward, reached)
    assert bool(jnp.all(terminal == 1.0))


def _brute_future(first, write_row, filled, capacity, row, env, horizon):
    """Rows of the same episode at or after ``row`` (plain loops)."""
    newest = (write_row - 1) % capacity
    out = [row]
    r = row
    for _ in range(horizon - 1):
        if r == newest:
            break
        r = (r + 1) % capacity
        if first[r, env]:
            break
        out.append(r)
    return out


@pytest.mark.parametrize("write_row, filled", [(9, 9), (5, 12)])  # partly filled; wrapped around
def test_future_rows_stay_in_the_episode_and_are_uniform(write_row, filled):
    capacity, envs, horizon = 12, 3, 6
    first = np.random.default_rng(0).random((capacity, envs)) < 0.25
    state = uniform.ReplayState(data=None, write_row=jnp.int32(write_row), filled_rows=jnp.int32(filled),
                                capacity=capacity, num_envs=envs)
    valid = [r for r in range(capacity) if filled == capacity or r < write_row]
    rows = np.repeat(np.array(valid, np.int32), envs)
    env_ids = np.tile(np.arange(envs, dtype=np.int32), len(valid))
    draw = jax.jit(lambda k: uniform.future_rows(state, k, jnp.asarray(rows), jnp.asarray(env_ids),
                                                 jnp.asarray(first), horizon))
    counts = [dict() for _ in rows]
    draws = 400
    for i in range(draws):
        for j, r in enumerate(np.asarray(draw(jax.random.key(i)))):
            counts[j][int(r)] = counts[j].get(int(r), 0) + 1
    for j, (row, env) in enumerate(zip(rows, env_ids)):
        allowed = _brute_future(first, write_row, filled, capacity, int(row), int(env), horizon)
        assert set(counts[j]) == set(allowed), (row, env, counts[j], allowed)
        # Uniform over the allowed rows: every count within 5 standard deviations.
        p = 1.0 / len(allowed)
        for c in counts[j].values():
            assert abs(c - draws * p) <= 5 * np.sqrt(draws * p * (1 - p)) + 1


def test_the_trainer_relabels_windows_with_goals_of_their_own_episode(citrus_a):
    env, _, step = citrus_a
    rollout = _steps(env, step, num_steps=8)
    zeros = jnp.zeros((32,))
    rows = [Transition(obs=s.obs, action=a, reward=n.reward, terminal=zeros, next_obs=n.obs,
                       first=jnp.full((32,), t == 0), carry=()) for t, (s, a, n) in enumerate(rollout)]
    ring = uniform.add(uniform.init(rows[0], capacity=16), jax.tree.map(lambda *x: jnp.stack(x), *rows))
    config = preset("sac", "citrus_a", "paper", num_envs=32, batch_size=64, buffer_size=512, learning_starts=64,
                    her_ratio=0.5)
    relabel = jax.jit(make_relabel(config, env, make_buffer(config.buffer_config)))
    start_rows = jnp.arange(64, dtype=jnp.int32) % 8
    envs = jnp.arange(64, dtype=jnp.int32) % 32
    sample = BufferSample(experience=jax.tree.map(lambda x: x[start_rows, envs][:, None], ring.data),
                          indices=(start_rows, envs), probabilities=jnp.ones((64,)))
    out = relabel(ring, sample, jax.random.key(0))
    goals = np.asarray(out.obs[:, 0, env._block("goal_pos")])
    own = np.asarray(sample.experience.obs[:, 0, env._block("goal_pos")])
    achieved = np.asarray(env.achieved_goal(ring.data.next_obs))       # (rows, envs, 3)
    changed = ~np.all(goals == own, axis=1)
    assert 16 < changed.sum() < 48  # about half of 64
    for b in np.nonzero(changed)[0]:
        r, e = int(start_rows[b]), int(envs[b])
        later = [achieved[t, e] for t in range(r, 8)]  # one episode: no reset in the rollout
        assert any(np.array_equal(goals[b], g) for g in later)
    np.testing.assert_array_equal(np.asarray(out.reward)[~changed], np.asarray(sample.experience.reward)[~changed])


@pytest.mark.parametrize("overrides, match", [
    (dict(algorithm="lstm_sac"), "her_ratio must be 0 for algorithm 'lstm_sac'"),
    (dict(mode="residual"), "her_ratio must be 0 with the APF prior observed"),
    (dict(env="probe_bandit", mode=None), "her_ratio must be 0 on env 'probe_bandit'"),
    (dict(her_ratio=1.5), r"her_ratio must be in \[0(\.0)?, 1(\.0)?\]"),
])
def test_hindsight_where_it_cannot_hold_is_refused(overrides, match):
    args = dict(algorithm="sac", env="citrus_a", mode="paper", her_ratio=0.5)
    args.update(overrides)
    with pytest.raises(ConfigError, match=match):
        preset(args.pop("algorithm"), args.pop("env"), args.pop("mode"), **args)
