"""Proportional prioritised replay (Schaul et al., 2016) over the time-major ring.

The data live in the same ring as ``replay.uniform`` (rows of ``num_envs``
environments); a ``sum_tree`` holds one priority per *window start* ``(row, env)``,
leaf ``row * num_envs + env``. Sampling draws window starts in proportion to their
priority ``p_i`` and returns importance weights ``w_i = (M P(i))^-beta / max_j w_j``
(the max over the batch, Schaul et al. Alg. 1), ``M`` the number of valid starts.
``update_priorities`` stores ``p = (|TD| + eps)^alpha`` and keeps the running max, so
that new items enter at the largest priority seen.

Window validity is kept in the tree itself: a start whose ``sequence_length`` window
would run past the newest row (the ``L - 1`` newest rows) has priority 0 and is
never drawn; each ``add`` gives the starts whose windows it completes the max
priority, and zeroes the starts it makes incomplete (overwritten rows included), so
a window never crosses the write position. For ``L = 1`` every written item is valid.

The functions mirror ``replay.uniform`` (``init``, ``add``, ``sample_batch``,
``update_priorities``, ``can_sample``), so a learner takes either.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import parallel
from mjx_picker.replay import sum_tree, uniform


@struct.dataclass
class PrioritizedState:
    """Attributes:
      ring: the stored rows (``uniform.ReplayState``).
      tree: one priority per window start.
      max_priority: the largest priority stored so far (new items get it).
      sequence_length: window length the priorities refer to (static).
      alpha: priority exponent (static).
      eps: added to |TD| so no item falls to priority 0 (static).
    """

    ring: uniform.ReplayState
    tree: sum_tree.SumTreeState
    max_priority: jax.Array
    sequence_length: int = struct.field(pytree_node=False)
    alpha: float = struct.field(pytree_node=False)
    eps: float = struct.field(pytree_node=False)


def init(example_row: object, capacity: int, sequence_length: int = 1, alpha: float = 0.6,
         eps: float = 1e-6) -> PrioritizedState:
    """An empty buffer of ``capacity`` rows shaped like ``example_row`` (leaves ``(num_envs, ...)``)."""
    ring = uniform.init(example_row, capacity)
    if sequence_length < 1 or sequence_length > capacity:
        raise ValueError(f"sequence_length must be in [1, capacity={capacity}], got {sequence_length}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    if not eps > 0.0:
        raise ValueError(f"eps must be > 0, got {eps}")
    return PrioritizedState(ring=ring, tree=sum_tree.init(capacity * ring.num_envs),
                            max_priority=jnp.ones((), jnp.float32), sequence_length=sequence_length,
                            alpha=alpha, eps=eps)


def _row_leaves(rows: jax.Array, num_envs: int) -> jax.Array:
    return (rows[:, None] * num_envs + jnp.arange(num_envs)[None, :]).reshape(-1)


def add(state: PrioritizedState, rows: object) -> PrioritizedState:
    """Appends a block of rows (leaves ``(T, num_envs, ...)``) and refreshes the affected starts."""
    num_rows = jax.tree.leaves(rows)[0].shape[0]
    cap, n, L = state.ring.capacity, state.ring.num_envs, state.sequence_length
    if num_rows > cap:
        raise ValueError(f"a block of {num_rows} rows does not fit a buffer of {cap} rows")
    old_write = state.ring.write_row
    ring = uniform.add(state.ring, rows)
    # Starts whose status may change: the L - 1 rows before the old write position and the new rows.
    touched = (old_write - (L - 1) + jnp.arange(num_rows + L - 1)) % cap
    age = (ring.write_row - touched - 1) % cap + 1        # newest row has age 1
    valid = (age >= L) & (age <= ring.filled_rows)
    prio = jnp.where(valid, state.max_priority, 0.0)
    tree = sum_tree.update(state.tree, _row_leaves(touched, n), jnp.repeat(prio, n))
    return state.replace(ring=ring, tree=tree)


def num_valid(state: PrioritizedState) -> jax.Array:
    """Window starts that can be drawn."""
    return jnp.maximum(state.ring.filled_rows - state.sequence_length + 1, 0) * state.ring.num_envs


def sample_batch(state: PrioritizedState, key: jax.Array, batch_size: int, sequence_length: int = 1,
                 beta: float | jax.Array = 1.0):
    """Windows ``(B, L, ...)``, their (rows, envs), and normalised importance weights.

    Draws are with replacement, so a batch larger than the number of valid starts
    repeats items. With no valid start stored (``sum_tree.total == 0``) the weights are
    all 0, so a loss weighted by them is 0: a masked, never a silently biased, batch
    (the trainer does not update before ``can_sample``).
    """
    if sequence_length != state.sequence_length:
        raise ValueError(f"this buffer's priorities are for windows of {state.sequence_length}, "
                         f"not {sequence_length}")
    leaf, prob = sum_tree.sample(state.tree, key, batch_size)
    n = state.ring.num_envs
    rows, envs = leaf // n, leaf % n
    items = uniform.gather(state.ring, rows, envs, sequence_length, time_axis=True)
    m = jnp.maximum(num_valid(state), 1).astype(jnp.float32)
    w = jnp.where(prob > 0, (m * jnp.maximum(prob, 1e-30)) ** (-beta), 0.0)
    weights = w / jnp.maximum(jnp.max(w), 1e-30)
    return items, (rows, envs), weights


def update_priorities(state: PrioritizedState, indices: tuple[jax.Array, jax.Array],
                      priorities: jax.Array, axis_name: str | None = None) -> PrioritizedState:
    """Stores ``(|priorities| + eps)^alpha`` at the sampled starts (last duplicate wins).

    A NaN priority is stored as 0 and counted in ``tree.invalid_updates`` (see
    ``sum_tree.update``); the trainer stops on the NaN loss that produced it. With
    ``axis_name`` (one shard of a mesh), the running max is the max over the mesh, so
    every shard gives new items the same priority.
    """
    rows, envs = indices
    p = (jnp.abs(priorities) + state.eps) ** state.alpha
    tree = sum_tree.update(state.tree, rows * state.ring.num_envs + envs, p)
    finite_max = jnp.max(jnp.where(jnp.isfinite(p), p, 0.0))
    return state.replace(tree=tree, max_priority=jnp.maximum(state.max_priority, parallel.pmax(finite_max, axis_name)))


def num_items(state: PrioritizedState) -> jax.Array:
    """Transitions stored (as ``uniform.num_items``)."""
    return uniform.num_items(state.ring)


def can_sample(state: PrioritizedState, sequence_length: int = 1) -> jax.Array:
    """Whether at least one full window is stored."""
    return uniform.can_sample(state.ring, sequence_length)
