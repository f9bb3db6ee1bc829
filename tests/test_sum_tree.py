"""SumTree against sequential and float64 references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import checkify

from mjx_picker.replay import sum_tree


def sequential_reference(capacity, batches):
    """Leaves after applying each (index, priority) one at a time, in order."""
    leaves = np.zeros(capacity, np.float64)
    for idx, pri in batches:
        for i, p in zip(idx, pri):
            if 0 <= i < capacity:
                leaves[i] = p if np.isfinite(p) and p >= 0 else 0.0
    return leaves


def check_internal_nodes(state):
    nodes = np.asarray(state.nodes, np.float64)
    p = state.num_leaves_padded
    for i in range(1, p):
        assert nodes[i] == pytest.approx(nodes[2 * i] + nodes[2 * i + 1], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("capacity", [1, 2, 5, 8, 37, 1000])
def test_batched_update_equals_sequential(capacity):
    rng = np.random.default_rng(capacity)
    state = sum_tree.init(capacity)
    update = jax.jit(sum_tree.update)
    batches = []
    for _ in range(20):
        b = int(rng.integers(1, 3 * capacity + 2))
        idx = rng.integers(0, capacity, b)  # many duplicates
        pri = rng.uniform(0, 10, b).astype(np.float32)
        batches.append((idx, pri))
        state = update(state, idx, pri)
    ref = sequential_reference(capacity, batches)
    np.testing.assert_allclose(np.asarray(sum_tree.leaves(state)), ref, rtol=1e-6)
    assert float(sum_tree.total(state)) == pytest.approx(ref.sum(), rel=1e-5)
    check_internal_nodes(state)


@pytest.mark.parametrize("by_scatter", [True, False])
@pytest.mark.parametrize("capacity, batch", [(1, 5), (10, 40), (1000, 64)])
def test_last_occurrence_both_ways_against_a_python_scan(capacity, batch, by_scatter):
    rng = np.random.default_rng(capacity + batch)
    idx = rng.integers(-2, capacity + 2, batch)  # duplicates and out-of-range ones
    idx[rng.integers(0, batch)] = idx[0]
    last = {}
    for position, i in enumerate(idx):
        last[int(i)] = position
    expected = np.array([0 <= i < capacity and last[int(i)] == position for position, i in enumerate(idx)])
    got = np.asarray(jax.jit(sum_tree._last_occurrence, static_argnums=(1, 2))(jnp.asarray(idx, jnp.int32), capacity,
                                                                                 by_scatter))
    in_range = (idx >= 0) & (idx < capacity)
    np.testing.assert_array_equal(got & in_range, expected)


@pytest.mark.parametrize("capacity", [1, 5, 300])
def test_an_update_by_rebuild_and_by_ancestors_give_the_same_nodes_bit_for_bit(capacity):
    rng = np.random.default_rng(capacity)
    trees = [sum_tree.init(capacity), sum_tree.init(capacity)]
    step = jax.jit(sum_tree._update, static_argnums=3)
    batches = []
    for b in (1, 7, 64):
        idx = rng.integers(-1, capacity + 1, b)  # out-of-range ones too
        pri = (10.0 ** rng.uniform(-3, 3, b)).astype(np.float32)
        batches.append((idx, pri))
        trees = [step(trees[0], idx, pri, True), step(trees[1], idx, pri, False)]
        np.testing.assert_array_equal(np.asarray(trees[0].nodes), np.asarray(trees[1].nodes))
    np.testing.assert_allclose(np.asarray(sum_tree.leaves(trees[0])), sequential_reference(capacity, batches), rtol=1e-6)
    check_internal_nodes(trees[0])


def test_an_update_takes_the_sort_where_the_tree_is_much_larger_than_the_batch():
    capacity, batch = sum_tree.SCATTER_LEAVES_PER_DRAW * 4 + 1, 4
    idx, pri = np.array([7, 3, 7, capacity + 5]), np.array([1.0, 2.0, 3.0, 9.0], np.float32)
    state = sum_tree.update(sum_tree.init(capacity), idx, pri)
    np.testing.assert_allclose(np.asarray(sum_tree.leaves(state)), sequential_reference(capacity, [(idx, pri)]))
    assert float(sum_tree.total(state)) == 5.0 and batch * sum_tree.SCATTER_LEAVES_PER_DRAW < capacity
    check_internal_nodes(state)


def test_total_stays_exact_over_many_updates():
    capacity = 3000
    state = sum_tree.init(capacity)

    def body(state, key):
        k1, k2, k3 = jax.random.split(key, 3)
        idx = jax.random.randint(k1, (256,), 0, capacity)
        # Priorities over 6 orders of magnitude, as TD errors are.
        pri = 10.0 ** jax.random.uniform(k2, (256,), minval=-3, maxval=3)
        return sum_tree.update(state, idx, pri), None

    run = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 2000))[0])
    state = run(state, jax.random.key(1))
    true_sum = np.asarray(sum_tree.leaves(state), np.float64).sum()
    assert abs(float(sum_tree.total(state)) - true_sum) / true_sum < 1e-5


@pytest.mark.parametrize("capacity", [7, 64])
def test_sample_frequencies_match_priorities(capacity):
    rng = np.random.default_rng(3)
    pri = rng.uniform(0.1, 5.0, capacity).astype(np.float32)
    pri[2] = 0.0  # never sampled
    state = sum_tree.update(sum_tree.init(capacity), np.arange(capacity), pri)
    draws = 200_000
    idx, prob = jax.jit(sum_tree.sample, static_argnums=2)(state, jax.random.key(0), draws)
    idx = np.asarray(idx)
    counts = np.bincount(idx, minlength=capacity)
    assert counts[2] == 0
    expected = draws * pri / pri.sum()
    mask = expected > 0
    chi2 = ((counts[mask] - expected[mask]) ** 2 / expected[mask]).sum()
    dof = mask.sum() - 1
    assert chi2 < dof + 5 * np.sqrt(2 * dof)  # far beyond any plausible noise level
    np.testing.assert_allclose(np.asarray(prob), pri[idx] / pri.sum(), rtol=1e-5)


def test_edge_cases():
    # Capacity 1.
    s = sum_tree.update(sum_tree.init(1), jnp.array([0]), jnp.array([2.0]))
    idx, prob = sum_tree.sample(s, jax.random.key(0), 16)
    assert np.all(np.asarray(idx) == 0) and np.allclose(prob, 1.0)
    # Non-power-of-two capacity: padded leaves are never drawn.
    s = sum_tree.update(sum_tree.init(5), jnp.arange(5), jnp.ones(5))
    assert s.num_leaves_padded == 8
    idx, prob = sum_tree.sample(s, jax.random.key(1), 10_000)
    assert np.asarray(idx).max() == 4 and np.allclose(prob, 0.2)
    # All equal priorities: stratified draws are spread exactly evenly.
    s = sum_tree.update(sum_tree.init(16), jnp.arange(16), jnp.full(16, 3.0))
    idx, _ = sum_tree.sample(s, jax.random.key(2), 160)
    np.testing.assert_array_equal(np.bincount(np.asarray(idx), minlength=16), 10)
    # One non-zero leaf.
    s = sum_tree.update(sum_tree.init(100), jnp.array([63]), jnp.array([1e-6]))
    idx, prob = sum_tree.sample(s, jax.random.key(3), 1000)
    assert np.all(np.asarray(idx) == 63) and np.allclose(prob, 1.0)
    # Setting a leaf back to zero removes it from sampling.
    s = sum_tree.update(s, jnp.array([63, 10]), jnp.array([0.0, 1.0]))
    idx, _ = sum_tree.sample(s, jax.random.key(4), 1000)
    assert np.all(np.asarray(idx) == 10)
    # Empty tree: probabilities are zero.
    _, prob = sum_tree.sample(sum_tree.init(4), jax.random.key(5), 8)
    assert np.all(np.asarray(prob) == 0)


def test_vmap_over_trees():
    base = sum_tree.init(10)
    batch = jax.tree.map(lambda x: jnp.stack([x] * 3), base)
    pri = jnp.stack([jnp.arange(10.0), jnp.ones(10), jnp.zeros(10).at[4].set(1.0)])
    batch = jax.vmap(lambda s, p: sum_tree.update(s, jnp.arange(10), p))(batch, pri)
    idx, _ = jax.vmap(lambda s, k: sum_tree.sample(s, k, 64))(batch, jax.random.split(jax.random.key(0), 3))
    assert np.all(np.asarray(idx[2]) == 4) and np.all(np.asarray(idx[0]) != 0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="capacity must be an integer >= 1"):
        sum_tree.init(0)
    with pytest.raises(ValueError, match="same size"):
        sum_tree.update(sum_tree.init(4), jnp.arange(3), jnp.ones(2))
    # Negative and NaN priorities: never stored, counted, and raised under checkify.
    s = sum_tree.update(sum_tree.init(4), jnp.arange(4), jnp.array([1.0, -1.0, jnp.nan, 2.0]))
    np.testing.assert_array_equal(np.asarray(sum_tree.leaves(s)), [1.0, 0.0, 0.0, 2.0])
    assert int(s.invalid_updates) == 2
    checked = jax.jit(checkify.checkify(sum_tree.update, errors=checkify.user_checks))
    err, _ = checked(sum_tree.init(4), jnp.arange(4), jnp.array([1.0, -1.0, 0.0, 2.0]))
    with pytest.raises(checkify.JaxRuntimeError, match="priorities must be finite"):
        err.throw()
    # Rebuild reproduces the tree.
    s2 = sum_tree.rebuild(s)
    np.testing.assert_allclose(np.asarray(s2.nodes), np.asarray(s.nodes))
