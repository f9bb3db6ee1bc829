"""Shared fixtures: compiled batched reset/step per environment, built once per session."""

import mjx_picker  # noqa: F401  (first: sets the CPU XLA flag before jax starts)

import functools

import jax
import pytest

from mjx_picker.envs import make_env


@functools.lru_cache(maxsize=None)
def compiled(name: str):
    """(env, jit(vmap(reset)), jit(vmap(step))) for a named environment."""
    env = make_env(name)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@functools.lru_cache(maxsize=None)
def batch_reset(name: str, num: int = 32, seed: int = 0):
    """A reset batch of ``num`` environments, cached across tests."""
    _, reset, _ = compiled(name)
    return reset(jax.random.split(jax.random.key(seed), num))


@pytest.fixture(scope="session")
def citrus_a():
    return compiled("citrus_a")
