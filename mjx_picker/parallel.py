"""Data parallelism over a 1-D device mesh: the collectives a sharded step needs, as no-ops without one.

A sharded training step runs the same program on every device of a ``("data",)`` mesh
(``jax.shard_map``), each on its slice of the environments and of the batch. Code below
the trainer (replay, agents) takes an ``axis_name``: ``None`` for the unsharded program,
where every function here is the identity or the plain draw, or the mesh axis, where they
reduce over it.

Random draws over the batch are the same whatever the device count: ``draw`` makes the
draw of the whole (global) batch from the replicated key and keeps this device's slice,
so a batch split over ``d`` devices sees exactly the numbers the unsplit batch sees. It
costs ``d`` times the draw of a slice, which for the noise of actions and of SAC's
samples is small beside the networks they feed.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

AXIS = "data"


def initialize_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Joins this process to a multi-host run (``jax.distributed.initialize``), before any jax work.

    Every process of the run calls it with the same ``coordinator`` (``host:port`` of
    process 0) and ``num_processes`` and its own ``process_id``; afterwards
    ``jax.devices()`` lists every process's devices, and ``TrainConfig.devices="all"``
    spans them. On CPU the collectives between processes go through gloo.
    """
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id must be in [0, num_processes={num_processes}), got {process_id}")
    if jax.config.jax_platforms in (None, "", "cpu") or "cpu" in str(jax.config.jax_platforms):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def host_value(x):
    """``x`` on the host: a replicated array of a multi-host mesh is read from this process's copy."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return jax.device_get(x.addressable_data(0))
    return jax.device_get(x)


def place(tree, sharding):
    """Host values (the same on every process) as global arrays, every leaf laid out by ``sharding``."""
    def put(x):
        host = jax.device_get(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])
    return jax.tree.map(put, tree)


def size(axis_name: str | None) -> int:
    """Devices along ``axis_name`` (1 without a mesh); a static int inside ``shard_map``."""
    return 1 if axis_name is None else jax.lax.psum(1, axis_name)


def index(axis_name: str | None) -> jax.Array:
    """This device's position along ``axis_name`` (0 without a mesh)."""
    return jnp.zeros((), jnp.int32) if axis_name is None else jax.lax.axis_index(axis_name)


def pmean(tree, axis_name: str | None):
    """The mean over the mesh of every leaf (gradients, losses); ``tree`` itself without one."""
    return tree if axis_name is None else jax.lax.pmean(tree, axis_name)


def psum(tree, axis_name: str | None):
    """The sum over the mesh of every leaf (counts); ``tree`` itself without one."""
    return tree if axis_name is None else jax.lax.psum(tree, axis_name)


def pmax(x, axis_name: str | None):
    return x if axis_name is None else jax.lax.pmax(x, axis_name)


def pmin(x, axis_name: str | None):
    return x if axis_name is None else jax.lax.pmin(x, axis_name)


def draw(sample: Callable[[jax.Array, tuple[int, ...]], jax.Array], key: jax.Array, shape: tuple[int, ...],
         axis_name: str | None, batch_axis: int = 0) -> jax.Array:
    """``sample(key, shape)`` of this device's slice of the global batch.

    Args:
      sample: a draw such as ``jax.random.normal`` (``lambda k, s: jax.random.randint(k, s, 0, n)``).
      key: the key of the whole batch (replicated over the mesh).
      shape: the local shape; ``shape[batch_axis]`` is this device's part of the batch.
      axis_name: the mesh axis (None: the plain draw).
      batch_axis: the axis of ``shape`` that is split over the mesh.
    """
    if axis_name is None:
        return sample(key, tuple(shape))
    d = size(axis_name)
    local = shape[batch_axis]
    full = tuple(s * d if i == batch_axis else s for i, s in enumerate(shape))
    return jax.lax.dynamic_slice_in_dim(sample(key, full), index(axis_name) * local, local, axis=batch_axis)
