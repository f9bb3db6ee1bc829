"""Array-based uniform replay over a time-major ring of vectorised rollouts.

The buffer stores what ``num_envs`` parallel environments produce, one row per
rollout step: every leaf of the item pytree has shape ``(capacity, num_envs, ...)``
and row ``t`` holds step ``t`` of all environments. Writing a block of ``T`` rows
wraps around the ring. Sampling draws ``batch_size`` (row, env) pairs: rows
uniformly, environments stratified (draw ``j`` takes an environment uniformly from
``[j, j + 1) * num_envs / batch_size``, so every stored item is equally likely and every
environment is drawn about equally often), and returns either single items (``sequence_length == 1``, transitions for the MLP
agents) or windows of ``sequence_length`` consecutive rows of one environment (for
the LSTM agents), never crossing the write position, so a window holds one
contiguous stretch of experience.

The stratification is what lets the ring be split over a device mesh along the
environment axis (``mjx_picker.parallel``): device ``k`` of ``d`` holds environments
``[k, k + 1) * num_envs / d`` and draws the batch entries ``[k, k + 1) * batch_size / d``,
which fall in exactly those environments, with the random numbers of the unsplit batch;
the sharded draw equals the unsharded one.

Pure functions over a ``ReplayState``; sizes are static (``pytree_node=False``), so
``init`` / ``add`` / ``sample`` all jit, and ``add`` is meant to be donated.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import parallel


@struct.dataclass
class ReplayState:
    """Ring buffer state.

    Attributes:
      data: the stored pytree, every leaf ``(capacity, num_envs, ...)``.
      write_row: next row to write.
      filled_rows: rows holding data, at most ``capacity``.
      capacity: rows in the ring (static).
      num_envs: environments per row (static).
    """

    data: object
    write_row: jax.Array
    filled_rows: jax.Array
    capacity: int = struct.field(pytree_node=False)
    num_envs: int = struct.field(pytree_node=False)


def init(example_row: object, capacity: int) -> ReplayState:
    """An empty buffer for rows shaped like ``example_row`` (leaves ``(num_envs, ...)``)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    leaves = jax.tree.leaves(example_row)
    if not leaves:
        raise ValueError("example_row has no arrays")
    num_envs = leaves[0].shape[0]
    for leaf in leaves:
        if leaf.ndim < 1 or leaf.shape[0] != num_envs:
            raise ValueError("every leaf of example_row must have the same leading num_envs axis")
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), example_row)
    return ReplayState(data=data, write_row=jnp.zeros((), jnp.int32), filled_rows=jnp.zeros((), jnp.int32),
                       capacity=capacity, num_envs=num_envs)


def add(state: ReplayState, rows: object) -> ReplayState:
    """Appends a block of rows (leaves ``(T, num_envs, ...)``), wrapping around.

    A block longer than the capacity keeps its last ``capacity`` rows.
    """
    num_rows = jax.tree.leaves(rows)[0].shape[0]
    if num_rows > state.capacity:
        rows = jax.tree.map(lambda x: x[-state.capacity:], rows)
        skipped = num_rows - state.capacity
        num_rows = state.capacity
    else:
        skipped = 0
    start = (state.write_row + skipped) % state.capacity
    idx = (start + jnp.arange(num_rows)) % state.capacity
    data = jax.tree.map(lambda buf, x: buf.at[idx].set(x), state.data, rows)
    return state.replace(
        data=data,
        write_row=(start + num_rows) % state.capacity,
        filled_rows=jnp.minimum(state.filled_rows + num_rows + skipped, state.capacity))


def sample_indices(state: ReplayState, key: jax.Array, batch_size: int, sequence_length: int = 1,
                   axis_name: str | None = None) -> tuple[jax.Array, jax.Array]:
    """Uniform (first row, env) pairs of windows that lie inside the written data.

    The oldest valid first row is the oldest stored row; the newest is the one
    ``sequence_length - 1`` rows before the newest written. With fewer than
    ``sequence_length`` rows filled, the draws are clamped to the filled rows (check
    ``can_sample`` first). Environments are stratified over the batch (module
    docstring). With ``axis_name``, this is one device's part of a batch split over the
    mesh: ``batch_size`` and the ring's environments are this device's.
    """
    k_row, k_env = jax.random.split(key)
    num_starts = jnp.maximum(state.filled_rows - sequence_length + 1, 1)
    oldest = jnp.where(state.filled_rows < state.capacity, 0, state.write_row)
    offset = parallel.draw(lambda k, s: jax.random.randint(k, s, 0, num_starts), k_row, (batch_size,), axis_name)
    rows = (oldest + offset) % state.capacity
    u = parallel.draw(jax.random.uniform, k_env, (batch_size,), axis_name)
    position = (jnp.arange(batch_size, dtype=jnp.float32) + u) * (state.num_envs / batch_size)
    envs = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, state.num_envs - 1)
    return rows, envs


def gather(state: ReplayState, rows: jax.Array, envs: jax.Array, sequence_length: int = 1,
           time_axis: bool = False) -> object:
    """Items at (rows, envs): leaves ``(B, ...)``, or ``(B, L, ...)`` for L > 1 or ``time_axis``."""
    if sequence_length == 1 and not time_axis:
        return jax.tree.map(lambda buf: buf[rows, envs], state.data)
    window = (rows[:, None] + jnp.arange(sequence_length)[None, :]) % state.capacity
    return jax.tree.map(lambda buf: buf[window, envs[:, None]], state.data)


def future_rows(state: ReplayState, key: jax.Array, rows: jax.Array, envs: jax.Array, starts: jax.Array,
                horizon: int, axis_name: str | None = None) -> jax.Array:
    """For every (row, env), a row drawn uniformly from the steps of the same episode at or after it.

    ``starts``: the ring's ``(capacity, num_envs)`` flags of rows whose step begins an
    episode (``Transition.first``); row ``r + j`` belongs to the episode of row ``r``
    when no row ``r + 1 .. r + j`` begins one and it has been written (it is at most
    the newest row). ``horizon``: the longest an episode can be (rows looked ahead).
    Used to relabel a step with a goal its own episode reached later (hindsight).
    """
    newest = (state.write_row - 1) % state.capacity
    written = (newest - rows) % state.capacity + 1                     # rows r .. newest
    ahead = jnp.arange(horizon)
    later = (rows[:, None] + ahead[None, :]) % state.capacity            # (B, horizon)
    begins = starts[later, envs[:, None]] & (ahead[None, :] > 0)
    same = (jnp.cumsum(begins, axis=1) == 0) & (ahead[None, :] < written[:, None])
    length = jnp.maximum(jnp.sum(same, axis=1), 1)
    u = parallel.draw(jax.random.uniform, key, rows.shape, axis_name)
    offset = jnp.minimum(jnp.floor(u * length).astype(jnp.int32), length - 1)
    return (rows + offset) % state.capacity


def sample(state: ReplayState, key: jax.Array, batch_size: int, sequence_length: int = 1) -> object:
    """Uniformly sampled items (see ``sample_indices`` and ``gather``)."""
    rows, envs = sample_indices(state, key, batch_size, sequence_length)
    return gather(state, rows, envs, sequence_length)


def num_items(state: ReplayState) -> jax.Array:
    """Transitions stored (rows filled times environments)."""
    return state.filled_rows * state.num_envs


def can_sample(state: ReplayState, sequence_length: int = 1) -> jax.Array:
    """Whether at least one full window is stored."""
    return state.filled_rows >= sequence_length
