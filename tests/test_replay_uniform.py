"""Uniform ring replay against a sequential numpy reference."""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_picker.replay import uniform


def _rows(t0, num_rows, num_envs):
    """Rows whose value encodes (time, env): 1000 * t + env."""
    t = np.arange(t0, t0 + num_rows)[:, None]
    e = np.arange(num_envs)[None, :]
    v = (1000 * t + e).astype(np.float32)
    return {"x": jnp.asarray(v), "y": jnp.asarray(np.stack([v, -v], -1))}


def _x_rows(t0, num_rows, num_envs):
    return {"x": _rows(t0, num_rows, num_envs)["x"]}


@pytest.mark.parametrize("capacity,block", [(7, 3), (8, 8), (5, 12), (1, 2)])
def test_wraparound_matches_a_deque(capacity, block):
    num_envs = 3
    state = uniform.init({"x": jnp.zeros(num_envs), "y": jnp.zeros((num_envs, 2))}, capacity)
    add = jax.jit(uniform.add, donate_argnums=0)
    ref = collections.deque(maxlen=capacity)
    t = 0
    for _ in range(6):
        rows = _rows(t, block, num_envs)
        state = add(state, rows)
        for i in range(block):
            ref.append(np.asarray(rows["x"][i]))
        t += block
        assert int(state.filled_rows) == len(ref)
        oldest = 0 if len(ref) < capacity else int(state.write_row)
        stored = [np.asarray(state.data["x"][(oldest + i) % capacity]) for i in range(len(ref))]
        np.testing.assert_array_equal(np.stack(stored), np.stack(list(ref)))
        np.testing.assert_array_equal(state.data["y"][..., 1], -state.data["y"][..., 0])


def test_sequences_are_contiguous_and_never_cross_the_write_position():
    num_envs, capacity, length = 4, 10, 4
    state = uniform.init({"x": jnp.zeros(num_envs)}, capacity)
    state = uniform.add(state, _x_rows(0, 23, num_envs))  # wrapped: rows hold t = 13..22
    seq = jax.jit(uniform.sample, static_argnums=(2, 3))(state, jax.random.key(0), 512, length)["x"]
    seq = np.asarray(seq)
    t = seq // 1000
    env = seq % 1000
    assert seq.shape == (512, length)
    np.testing.assert_array_equal(np.diff(t, axis=1), 1)  # consecutive steps
    assert np.all(env == env[:, :1])  # one environment per window
    assert t.min() >= 13 and t.max() <= 22
    # Every valid start (13..19) is drawn.
    assert set(t[:, 0].tolist()) == set(range(13, 20))


def test_uniform_frequencies():
    num_envs, capacity = 2, 6
    state = uniform.init({"x": jnp.zeros(num_envs)}, capacity)
    state = uniform.add(state, _x_rows(0, 4, num_envs))  # partly filled: 8 items
    x = np.asarray(uniform.sample(state, jax.random.key(1), 80000)["x"])
    values, counts = np.unique(x, return_counts=True)
    assert len(values) == 8
    expected = 80000 / 8
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 24.3  # 7 degrees of freedom, p = 0.001


def test_bad_inputs():
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        uniform.init({"x": jnp.zeros(2)}, 0)
    with pytest.raises(ValueError, match="same leading num_envs"):
        uniform.init({"x": jnp.zeros(2), "y": jnp.zeros(3)}, 4)
    state = uniform.init({"x": jnp.zeros(2)}, 4)
    assert not bool(uniform.can_sample(state))
    state = uniform.add(state, _x_rows(0, 2, 2))
    assert bool(uniform.can_sample(state, 2)) and not bool(uniform.can_sample(state, 3))
