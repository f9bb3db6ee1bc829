"""Compiled batch functions of an environment, compiled once per process.

Sampling a scene (rejection sampling with IK certification) is the single most
expensive program to compile (about 20 s on a CPU), and training several seeds or
algorithms on one environment, building evaluation queries, or benchmarking used to
compile it again each time. These functions are cached on what they depend on:
``scene_sampler`` on the scene generator and the arm (``env.scene_key``), so envs that
differ only in reward or observation share it; ``batch_reset`` on the whole env
(envs compare equal when their type, name and config do).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker._validate import ConfigError


class EqualByConfig:
    """Mixin: envs of one type, name and config are equal (and hash alike), so the
    compiled functions cached here for one are reused for another."""

    def __eq__(self, other):
        return type(other) is type(self) and (other.name, other.config) == (self.name, self.config)

    def __hash__(self):
        return hash((type(self), self.name, self.config))


_SAMPLERS: dict = {}  # env.scene_key -> compiled sampler (the first env's bound method; its equals share it)


def scene_sampler(env) -> Callable:
    """``sample(keys (N,)) -> scenes (N, ...)``, jitted, one per ``env.scene_key``."""
    key = getattr(env, "scene_key", None)
    if key is None:
        return jax.jit(jax.vmap(env.sample_scene))
    if key not in _SAMPLERS:
        _SAMPLERS[key] = jax.jit(jax.vmap(env.sample_scene))
    return _SAMPLERS[key]


@functools.lru_cache(maxsize=64)
def batch_reset(env) -> Callable:
    """``reset(scenes (N, ...)) -> states (N, ...)``, jitted, one per equal env."""
    return jax.jit(jax.vmap(env.reset_to))


def map_in_chunks(fn: Callable, xs, size: int):
    """``fn`` over the leading axis of the tree ``xs`` in chunks of exactly ``size`` rows
    (the last padded with copies of the last row), concatenated and trimmed: any number
    of rows reuses one compiled program, and working memory is bounded by ``size``."""
    total = jax.tree.leaves(xs)[0].shape[0]
    padded = -(-total // size) * size
    if padded != total:
        xs = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - total, axis=0)]), xs)
    parts = [fn(jax.tree.map(lambda x: x[i:i + size], xs)) for i in range(0, padded, size)]
    out = parts[0] if len(parts) == 1 else jax.tree.map(lambda *ys: jnp.concatenate(ys), *parts)
    return out if padded == total else jax.tree.map(lambda y: y[:total], out)


# Rows per call of the sampler and the reset below ``chunk_size`` rows: queries, test pools and
# evaluation sets of any size share this one program instead of compiling one per size.
SMALL_CHUNK = 64


def map_in_sizes(fn: Callable, xs, sizes: tuple[int, ...]):
    """``fn`` over the leading axis of ``xs`` in chunks whose sizes come from ``sizes``
    (largest first): as many whole chunks of each size as the rows left fill, the rest
    in chunks of the smallest, the last padded (``map_in_chunks``). Any number of rows
    reuses at most ``len(sizes)`` compiled programs and pads fewer than ``min(sizes)``."""
    total = jax.tree.leaves(xs)[0].shape[0]
    parts, start = [], 0
    for k, size in enumerate(sizes):
        stop = total if k == len(sizes) - 1 else start + (total - start) // size * size
        if stop > start:
            parts.append(map_in_chunks(fn, jax.tree.map(lambda x: x[start:stop], xs), size))
        start = stop
    return parts[0] if len(parts) == 1 else jax.tree.map(lambda *ys: jnp.concatenate(ys), *parts)


def chunk_sizes(chunk_size: int = 4096) -> tuple[int, ...]:
    """The chunk sizes of ``sample_scenes`` / ``sample_states``: ``chunk_size``, then
    ``SMALL_CHUNK`` for what is left (where smaller)."""
    return (chunk_size, SMALL_CHUNK) if chunk_size > SMALL_CHUNK else (chunk_size,)


def sample_scenes(env, keys: jax.Array, chunk_size: int = 4096):
    """One scene per key from the env's compiled sampler, in chunks of ``chunk_sizes``."""
    return map_in_sizes(scene_sampler(env), keys, chunk_sizes(chunk_size))


def sample_states(env, keys: jax.Array, chunk_size: int = 4096):
    """``(scenes, start states)`` for every key, in chunks of ``chunk_sizes(chunk_size)``
    (two compiled programs each, whatever the number of keys)."""
    scenes = sample_scenes(env, keys, chunk_size)
    return scenes, map_in_sizes(batch_reset(env), scenes, chunk_sizes(chunk_size))


# ----- scenes and paths as arrays (the files of query sets and demonstrations) ---------
def leaf_names(tree) -> list[str]:
    """The key paths of a pytree's leaves, in ``jax.tree.leaves`` order."""
    return [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def scene_arrays(scenes) -> tuple[dict, list[str]]:
    """A batch of scenes as ``{"leaf<i>": array}`` and the leaves' names (``scenes_from_arrays``)."""
    return {f"leaf{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(scenes))}, leaf_names(scenes)


def scenes_from_arrays(env, data, fields: list[str], path: str = "scenes"):
    """The inverse of ``scene_arrays`` for ``env``; a ``ConfigError`` naming ``path`` where the
    saved leaves are not the env's scene layout."""
    template = jax.eval_shape(env.sample_scene, jax.random.PRNGKey(0))
    if leaf_names(template) != list(fields):
        raise ConfigError(f"{path}: the saved scenes do not match {env.name!r}'s scene layout")
    leaves = [np.asarray(data[f"leaf{i}"]) for i in range(len(fields))]
    return jax.tree.unflatten(jax.tree.structure(template), leaves)


def path_arrays(paths: list, num_joints: int) -> dict:
    """Ragged joint paths as ``{"path_lengths": (N,), "paths": (sum of lengths, n)}`` (``paths_from_arrays``)."""
    lengths = np.array([len(p) for p in paths], np.int64)
    stacked = np.concatenate(paths) if paths else np.zeros((0, num_joints))
    return {"path_lengths": lengths, "paths": stacked}


def paths_from_arrays(data) -> list:
    """The inverse of ``path_arrays``: one ``(length, n)`` array per path."""
    lengths = np.asarray(data["path_lengths"])
    return list(np.split(np.asarray(data["paths"]), np.cumsum(lengths)[:-1])) if len(lengths) else []
