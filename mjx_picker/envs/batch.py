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

_SAMPLERS: dict = {}


class EqualByConfig:
    """Mixin: envs of one type, name and config are equal (and hash alike), so the
    compiled functions cached here for one are reused for another."""

    def __eq__(self, other):
        return type(other) is type(self) and (other.name, other.config) == (self.name, self.config)

    def __hash__(self):
        return hash((type(self), self.name, self.config))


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


def sample_states(env, keys: jax.Array, chunk_size: int = 4096):
    """``(scenes, start states)`` for every key, sampled in fixed-size chunks (the last
    padded) so that any number of keys reuses one compiled program."""
    total = keys.shape[0]
    size = min(chunk_size, total)
    padded = -(-total // size) * size
    keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], padded - total, axis=0)])
    sample, reset = scene_sampler(env), batch_reset(env)
    parts = []
    for i in range(0, padded, size):
        scene = sample(keys[i:i + size])
        parts.append((scene, reset(scene)))
    out = parts[0] if len(parts) == 1 else jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)
    return jax.tree.map(lambda x: x[:total], out)
