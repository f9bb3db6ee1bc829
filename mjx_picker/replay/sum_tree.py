"""An array-based SumTree for proportional prioritised sampling, inside jit and vmap.

Layout: a binary heap in one flat array. For ``capacity`` N the leaves are padded to
``P = 2^ceil(log2 N)`` (any N >= 1 works; padded leaves hold priority 0 and are never
sampled). ``nodes[1]`` is the root, node ``i`` has children ``2i`` and ``2i + 1``,
leaf ``j`` lives at ``nodes[P + j]``; ``nodes[0]`` is unused.

Cost: ``update`` of a batch of B leaves touches B nodes per level, O(B log N), or, where
the tree has at most ``REBUILD_LEAVES_PER_DRAW`` padded leaves per draw, recomputes every
internal node in dense slices, O(N), which is cheaper there (on 2 CPU cores at 2^20
leaves the two crossed near 256 leaves per draw; ``benchmarks/sumtree.py --parts`` times
the write); ``sample`` descends the tree once per draw, O(B log N).

Float32 drift: ``update`` never adds deltas. It writes the new leaves, then
recomputes every ancestor of a changed leaf (or every internal node) as the sum of
its two children, level by level. Each internal node is therefore always exactly the
float32 sum of its children, and the root differs from the true sum of the leaves only
by the rounding of ``log2 P`` additions (relative error about ``log2(P) * 6e-8``),
however many updates ran; no periodic rebuild is needed (the tests check 1e-5 after thousands of
random batches).

Duplicates in one ``update`` batch: the last occurrence in the batch wins, exactly as
if the updates were applied one after another. Two exact ways find it, chosen by the
static shapes: a scatter-max of batch positions over a scratch array of one slot per
leaf, O(N + B), where N <= ``SCATTER_LEAVES_PER_DRAW`` * B; else a stable sort of the
batch, O(B log B). The scatter's cost is mostly the scratch's fill, the sort's grows with
B; on 2 CPU cores at 2^20 leaves they crossed near 1,024 leaves per draw, where the bound
sits.

Invalid priorities (negative, NaN or infinite) are never stored: such a leaf is set
to 0 (so it is never sampled) and counted in ``state.invalid_updates``, so a caller
can assert on it; under ``jax.experimental.checkify.checkify`` the same condition
raises, via ``checkify.debug_check``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct
from jax.experimental import checkify


@struct.dataclass
class SumTreeState:
    """SumTree state.

    Attributes:
      nodes: (2P,) float32 heap of partial sums; leaves at ``nodes[P:P + capacity]``.
      invalid_updates: number of negative / NaN / infinite priorities received.
      capacity: number of leaves N (static).
      num_leaves_padded: P, the next power of two >= N (static).
    """

    nodes: jax.Array
    invalid_updates: jax.Array
    capacity: int = struct.field(pytree_node=False)
    num_leaves_padded: int = struct.field(pytree_node=False)

    @property
    def depth(self) -> int:
        return int(math.log2(self.num_leaves_padded))


def init(capacity: int) -> SumTreeState:
    """A tree of ``capacity`` leaves, all of priority 0."""
    if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
        raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
    padded = 1 << (capacity - 1).bit_length()
    return SumTreeState(nodes=jnp.zeros((2 * padded,), jnp.float32), invalid_updates=jnp.zeros((), jnp.int32),
                        capacity=capacity, num_leaves_padded=padded)


def total(state: SumTreeState) -> jax.Array:
    """The sum of all priorities (the root)."""
    return state.nodes[1]


def leaves(state: SumTreeState) -> jax.Array:
    """The (capacity,) priorities."""
    p = state.num_leaves_padded
    return state.nodes[p:p + state.capacity]


def get(state: SumTreeState, indices: jax.Array) -> jax.Array:
    """Priorities of the given leaves."""
    return state.nodes[state.num_leaves_padded + indices]


SCATTER_LEAVES_PER_DRAW = 1024
REBUILD_LEAVES_PER_DRAW = 128


def _last_occurrence(indices: jax.Array, capacity: int, by_scatter: bool | None = None) -> jax.Array:
    """Mask of the positions that hold the last occurrence of their index among those in
    [0, ``capacity``) (an out-of-range position's entry is unspecified: the caller masks it).
    ``by_scatter``: None chooses by the shapes (see the module's notes)."""
    b = indices.shape[0]
    if by_scatter is None:
        by_scatter = capacity <= SCATTER_LEAVES_PER_DRAW * b
    if by_scatter:
        position = jnp.arange(b, dtype=jnp.int32)
        slot = jnp.where((indices >= 0) & (indices < capacity), indices, capacity)  # slot N: out of range
        winner = jnp.full((capacity + 1,), -1, jnp.int32).at[slot].max(position)
        return winner[slot] == position
    order = jnp.argsort(indices, stable=True)
    sorted_idx = indices[order]
    is_last_sorted = jnp.concatenate([sorted_idx[1:] != sorted_idx[:-1], jnp.ones((1,), bool)])
    return jnp.zeros(indices.shape, bool).at[order].set(is_last_sorted)


def update(state: SumTreeState, indices: jax.Array, priorities: jax.Array) -> SumTreeState:
    """Sets the priorities of a batch of leaves; the last duplicate wins.

    Args:
      state: the tree.
      indices: (B,) int leaf indices in [0, capacity); out-of-range ones are ignored.
      priorities: (B,) new priorities, >= 0 and finite.
    """
    return _update(state, indices, priorities)


def _update(state: SumTreeState, indices: jax.Array, priorities: jax.Array,
            by_rebuild: bool | None = None) -> SumTreeState:
    """``update``; ``by_rebuild``: recompute every internal node from the leaves (O(N), dense
    slices) instead of the changed leaves' ancestors level by level (O(B log N), a gather and a
    scatter a level). Both give the same nodes bit for bit (each node is the float32 sum of
    its two children either way); None chooses the rebuild where the padded leaves number at
    most ``REBUILD_LEAVES_PER_DRAW`` * B."""
    indices = jnp.asarray(indices, jnp.int32).reshape(-1)
    priorities = jnp.asarray(priorities, jnp.float32).reshape(-1)
    if indices.shape != priorities.shape:
        raise ValueError(f"indices {indices.shape} and priorities {priorities.shape} must have the same size")
    valid = jnp.isfinite(priorities) & (priorities >= 0.0)
    checkify.debug_check(jnp.all(valid), "sum_tree.update: priorities must be finite and >= 0")
    in_range = (indices >= 0) & (indices < state.capacity)
    p = state.num_leaves_padded
    write = _last_occurrence(indices, state.capacity) & in_range
    node = jnp.where(write, p + indices, 2 * p)  # 2P is out of bounds: dropped
    nodes = state.nodes.at[node].set(jnp.where(valid, priorities, 0.0), mode="drop")
    if by_rebuild is None:
        by_rebuild = p <= REBUILD_LEAVES_PER_DRAW * indices.shape[0]
    if by_rebuild:
        nodes = _sums_from_leaves(nodes, p)
    else:
        for _ in range(state.depth):
            node = jnp.where(write, node // 2, 2 * p)
            safe = jnp.minimum(node, p - 1)
            # nodes viewed as (P, 2): row i holds the children 2i and 2i + 1 of node i.
            sums = nodes.reshape(p, 2)[safe].sum(-1)
            # Siblings in the batch write the same parent with the same value.
            nodes = nodes.at[node].set(sums, mode="drop")
    invalid = state.invalid_updates + jnp.sum(~valid & in_range).astype(jnp.int32)
    return state.replace(nodes=nodes, invalid_updates=invalid)


def sample(state: SumTreeState, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional sampling: draw i lands in [i, i + 1) * total / B.

    Returns:
      (indices (B,) int32, probabilities (B,) = priority / total). Leaves of priority
      0 are never returned while ``total > 0``; with ``total == 0`` all
      probabilities are 0 (check ``total`` first).
    """
    tot = total(state)
    u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * tot
    u = jnp.minimum(u, tot)
    node = jnp.ones((batch_size,), jnp.int32)
    children = state.nodes.reshape(state.num_leaves_padded, 2)  # row i: children of node i
    for _ in range(state.depth):
        pair = children[node]
        left, right = pair[:, 0], pair[:, 1]
        # Never enter an empty subtree, even when rounding puts u at an edge.
        go_right = jnp.where(left <= 0.0, True, jnp.where(right <= 0.0, False, u >= left))
        u = jnp.where(go_right, u - left, u)
        node = 2 * node + go_right.astype(jnp.int32)
    index = node - state.num_leaves_padded
    prob = jnp.where(tot > 0, state.nodes[node] / jnp.where(tot > 0, tot, 1.0), 0.0)
    return index, prob


def from_leaves(priorities: jax.Array) -> SumTreeState:
    """A tree whose leaves are ``priorities`` (``(capacity,)``, >= 0), every sum computed (O(N))."""
    priorities = jnp.asarray(priorities, jnp.float32)
    state = init(int(priorities.shape[0]))
    p = state.num_leaves_padded
    return rebuild(state.replace(nodes=state.nodes.at[p:p + state.capacity].set(priorities)))


def _sums_from_leaves(nodes: jax.Array, p: int) -> jax.Array:
    """``nodes`` with every internal node recomputed from the leaves ``nodes[p:2p]``."""
    level = nodes[p:2 * p]
    start = p
    while start > 1:
        level = level[0::2] + level[1::2]
        start //= 2
        nodes = nodes.at[start:2 * start].set(level)
    return nodes


def rebuild(state: SumTreeState) -> SumTreeState:
    """Recomputes every internal node from the leaves (O(N)); ``update`` keeps the tree
    exact already, so this only serves trees whose leaves were edited directly."""
    return state.replace(nodes=_sums_from_leaves(state.nodes, state.num_leaves_padded))
