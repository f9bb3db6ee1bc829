"""``make_buffer(config) -> Buffer``: one replay interface, uniform or prioritised.

The shape of flashbax's ``make_prioritised_trajectory_buffer``: the settings (capacity,
batch size, window length, priority exponent) are fixed once, with
``functools.partial``, and the buffer is a frozen dataclass of pure functions over its
state. A trainer calls ``init``, ``add``, ``sample``, ``can_sample``,
``set_priorities``, ``num_items`` and ``ring`` (the stored rows) and never asks which
kind it holds:

* uniform (``replay.uniform``): ``sample`` draws window starts uniformly,
  ``probabilities`` are ``1 / M`` (M valid starts), ``set_priorities`` returns the state
  unchanged;
* prioritised (``replay.prioritized``): proportional to ``(|TD| + eps)^alpha``.

On a device mesh (``make_buffer(config, axis_name)``), each device holds the ring of its
own environments and ``batch_size`` is its part of the batch: uniform draws equal the
unsharded ones (``replay.uniform``); prioritised draws are proportional within each
device's shard (one SumTree per shard, each shard drawing ``batch_size``), so an item's
probability is ``p_i / (d * P_k)`` for ``d`` shards and ``P_k`` its shard's total, and
the importance weights below use that probability and the batch minimum over the mesh.
``split_shards`` / ``merge_shards`` move a state between the one-ring layout and the
per-shard layout (leaves stacked on a leading shard axis), e.g. to resume a checkpoint
on another number of devices.

Importance-sampling weights come from the probabilities alone
(``importance_weights``): ``w_i = (M P(i))^-beta / max_j (M P(j))^-beta =
(P(i) / min_j P(j))^-beta`` over the batch (Schaul et al., 2016, Alg. 1), so ``M``
cancels; for a uniform draw every weight is exactly 1.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import parallel
from mjx_picker._validate import check_int_range, check_range, coerce_fields
from mjx_picker.replay import prioritized, sum_tree, uniform


@dataclasses.dataclass(frozen=True)
class BufferConfig:
    """Settings fixed when a buffer is made.

    Attributes:
      capacity: rows of the ring (a row holds one step of every environment).
      batch_size: windows per ``sample``.
      sequence_length: consecutive steps per window (1: single transitions).
      prioritized: sample by priority instead of uniformly.
      alpha: priority exponent, ``p = (|TD| + eps)^alpha``.
      eps: keeps every priority above 0.
    """

    capacity: int
    batch_size: int
    sequence_length: int = 1
    prioritized: bool = False
    alpha: float = 0.6
    eps: float = 1e-6

    def __post_init__(self):
        coerce_fields(self)
        check_int_range("capacity", self.capacity, 1, 2 ** 31 - 1)
        check_int_range("batch_size", self.batch_size, 1, 2 ** 24)
        check_int_range("sequence_length", self.sequence_length, 1, self.capacity)
        check_range("alpha", self.alpha, 0.0, 1.0)
        check_range("eps", self.eps, 0.0, 1.0, low_inclusive=False)


@struct.dataclass
class BufferSample:
    """Windows ``(B, L, ...)``, their ``(rows, envs)`` starts, and the probability each was drawn with."""

    experience: Any
    indices: tuple[jax.Array, jax.Array]
    probabilities: jax.Array


class InitFn(Protocol):
    def __call__(self, example_row: Any) -> Any:
        """An empty buffer for rows shaped like ``example_row`` (leaves ``(num_envs, ...)``)."""


class AddFn(Protocol):
    def __call__(self, state: Any, rows: Any) -> Any:
        """The state with a block of rows (leaves ``(T, num_envs, ...)``) appended."""


class SampleFn(Protocol):
    def __call__(self, state: Any, key: jax.Array) -> BufferSample:
        """``batch_size`` windows."""


class ShardFn(Protocol):
    def __call__(self, state: Any, shards: int) -> Any:
        """The one-ring state as ``shards`` per-shard states (leaves stacked on a leading axis)."""


class MergeFn(Protocol):
    def __call__(self, state: Any) -> Any:
        """The per-shard states (leaves stacked on a leading axis) as one ring."""


class SetPrioritiesFn(Protocol):
    def __call__(self, state: Any, indices: tuple[jax.Array, jax.Array], priorities: jax.Array) -> Any:
        """The state with new priorities (|TD| errors) at sampled starts."""


class RingFn(Protocol):
    def __call__(self, state: Any) -> uniform.ReplayState:
        """The stored rows (the time-major ring), whichever kind of buffer holds them."""


class CountFn(Protocol):
    def __call__(self, state: Any) -> jax.Array:
        """A scalar read from the state."""


@dataclasses.dataclass(frozen=True)
class Buffer:
    """A replay buffer's pure functions (see the module docstring)."""

    config: BufferConfig
    init: InitFn
    add: AddFn
    sample: SampleFn
    can_sample: CountFn
    set_priorities: SetPrioritiesFn
    num_items: CountFn
    ring: RingFn
    split_shards: ShardFn
    merge_shards: MergeFn


def importance_weights(probabilities: jax.Array, beta: float | jax.Array, axis_name: str | None = None) -> jax.Array:
    """``(P(i) / min_j P(j))^-beta`` over a batch; 0 where a probability is 0.

    ``axis_name``: the batch is split over this mesh axis; the minimum is the whole batch's.
    """
    drawn = probabilities > 0
    smallest = parallel.pmin(jnp.min(jnp.where(drawn, probabilities, jnp.inf)), axis_name)
    ratio = jnp.where(drawn, probabilities / jnp.where(drawn, smallest, 1.0), 1.0)
    return jnp.where(drawn, ratio ** (-beta), 0.0)


# ----- uniform --------------------------------------------------------------------------
def _uniform_sample(state: uniform.ReplayState, key: jax.Array, batch_size: int,
                    sequence_length: int, axis_name: str | None = None) -> BufferSample:
    rows, envs = uniform.sample_indices(state, key, batch_size, sequence_length, axis_name)
    experience = uniform.gather(state, rows, envs, sequence_length, time_axis=True)
    starts = jnp.maximum(state.filled_rows - sequence_length + 1, 1) * state.num_envs * parallel.size(axis_name)
    probability = jnp.full((batch_size,), 1.0, jnp.float32) / starts.astype(jnp.float32)
    return BufferSample(experience=experience, indices=(rows, envs), probabilities=probability)


def _unchanged(state, indices, priorities):
    del indices, priorities
    return state


def _split_ring(ring: uniform.ReplayState, shards: int) -> uniform.ReplayState:
    n = ring.num_envs
    if n % shards:
        raise ValueError(f"{n} environments do not split into {shards} shards")

    def split(x):  # (cap, n, ...) -> (shards, cap, n / shards, ...)
        return jnp.moveaxis(x.reshape((x.shape[0], shards, n // shards) + x.shape[2:]), 1, 0)
    stack = lambda x: jnp.broadcast_to(x, (shards,) + x.shape)  # noqa: E731
    return uniform.ReplayState(data=jax.tree.map(split, ring.data), write_row=stack(ring.write_row),
                               filled_rows=stack(ring.filled_rows), capacity=ring.capacity, num_envs=n // shards)


def _merge_ring(ring: uniform.ReplayState) -> uniform.ReplayState:
    shards = ring.write_row.shape[0]

    def merge(x):  # (shards, cap, n_l, ...) -> (cap, shards * n_l, ...)
        x = jnp.moveaxis(x, 0, 1)
        return x.reshape((x.shape[0], shards * x.shape[2]) + x.shape[3:])
    return uniform.ReplayState(data=jax.tree.map(merge, ring.data), write_row=ring.write_row[0],
                               filled_rows=ring.filled_rows[0], capacity=ring.capacity,
                               num_envs=ring.num_envs * shards)


def _split_prioritized(state: prioritized.PrioritizedState, shards: int) -> prioritized.PrioritizedState:
    ring = state.ring
    n_l = ring.num_envs // shards
    grid = sum_tree.leaves(state.tree).reshape(ring.capacity, shards, n_l)        # leaf row * n + env
    trees = jax.vmap(sum_tree.from_leaves)(jnp.moveaxis(grid, 1, 0).reshape(shards, -1))
    invalid = jnp.zeros((shards,), jnp.int32).at[0].set(state.tree.invalid_updates)
    return state.replace(ring=_split_ring(ring, shards), tree=trees.replace(invalid_updates=invalid),
                         max_priority=jnp.broadcast_to(state.max_priority, (shards,)))


def _merge_prioritized(state: prioritized.PrioritizedState) -> prioritized.PrioritizedState:
    ring = _merge_ring(state.ring)
    shards = state.max_priority.shape[0]
    p, cap = state.tree.num_leaves_padded, state.tree.capacity
    grid = state.tree.nodes[:, p:p + cap].reshape(shards, ring.capacity, -1)    # shard k: leaf row * n_l + env
    tree = sum_tree.from_leaves(jnp.moveaxis(grid, 0, 1).reshape(-1))
    return state.replace(ring=ring, tree=tree.replace(invalid_updates=jnp.sum(state.tree.invalid_updates)),
                         max_priority=jnp.max(state.max_priority))


# ----- prioritised ----------------------------------------------------------------------
def _prioritized_sample(state: prioritized.PrioritizedState, key: jax.Array, batch_size: int,
                        axis_name: str | None = None) -> BufferSample:
    if axis_name is not None:  # each shard its own draws, and its share 1 / d of the batch
        key = jax.random.fold_in(key, parallel.index(axis_name))
    leaf, probability = sum_tree.sample(state.tree, key, batch_size)
    probability = probability / parallel.size(axis_name)
    n = state.ring.num_envs
    rows, envs = leaf // n, leaf % n
    experience = uniform.gather(state.ring, rows, envs, state.sequence_length, time_axis=True)
    return BufferSample(experience=experience, indices=(rows, envs), probabilities=probability)


def make_buffer(config: BufferConfig, axis_name: str | None = None) -> Buffer:
    """The buffer of ``config``, its settings fixed.

    ``axis_name``: the buffer is one shard of a device mesh (module docstring); its
    ``batch_size`` and the environments of its rows are the shard's. ``num_items``
    stays the shard's count.
    """
    seq = config.sequence_length
    if config.prioritized:
        return Buffer(
            config=config,
            init=functools.partial(prioritized.init, capacity=config.capacity, sequence_length=seq,
                                   alpha=config.alpha, eps=config.eps),
            add=prioritized.add,
            sample=functools.partial(_prioritized_sample, batch_size=config.batch_size, axis_name=axis_name),
            can_sample=functools.partial(prioritized.can_sample, sequence_length=seq),
            set_priorities=functools.partial(prioritized.update_priorities, axis_name=axis_name),
            num_items=prioritized.num_items,
            ring=lambda state: state.ring,
            split_shards=_split_prioritized, merge_shards=_merge_prioritized)
    return Buffer(
        config=config,
        init=functools.partial(uniform.init, capacity=config.capacity),
        add=uniform.add,
        sample=functools.partial(_uniform_sample, batch_size=config.batch_size, sequence_length=seq,
                                 axis_name=axis_name),
        can_sample=functools.partial(uniform.can_sample, sequence_length=seq),
        set_priorities=_unchanged,
        num_items=uniform.num_items,
        ring=lambda state: state,
        split_shards=_split_ring, merge_shards=_merge_ring)
