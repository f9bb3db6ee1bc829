"""Running observation normalisation, held in the learner state.

``normalize_observations(agent, observation_size)`` wraps any learner: its state becomes
``NormalizedState(inner, obs_stats)``; ``observe`` folds a batch of rollout observations
into the running mean and variance (Chan et al.'s parallel update, exact for any batch
sizes); ``act``, ``update`` and ``policy`` see ``(obs - mean) / sqrt(var + eps)``,
clipped to ``+-clip``. Only ``observe`` changes the statistics, and the trainer calls it
on training rollouts alone: evaluation and planning use them frozen. The replay keeps
raw observations, normalised with the current statistics when a batch is trained on.
The statistics are part of the learner state, so checkpoints hold them, and of the
policy's parameters, so a loaded policy normalises as it did in training.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import parallel
from mjx_picker.agents.base import Agent, Transition

EPS = 1e-8
CLIP = 10.0


@struct.dataclass
class RunningStats:
    """Count, mean and summed squared deviations (``M2``) of the observations seen."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array

    @property
    def var(self) -> jax.Array:
        """Population variance (1 before any observation)."""
        return jnp.where(self.count > 0, self.m2 / jnp.maximum(self.count, 1.0), 1.0)


def init_stats(size: int) -> RunningStats:
    return RunningStats(count=jnp.zeros(()), mean=jnp.zeros((size,)), m2=jnp.zeros((size,)))


def update_stats(stats: RunningStats, x: jax.Array, axis_name: str | None = None) -> RunningStats:
    """``stats`` with the rows of ``x`` (``(..., F)``) folded in; with ``axis_name``, the
    rows of every device of the mesh (``x`` is this device's part)."""
    x = jnp.reshape(x, (-1, stats.mean.shape[0])).astype(jnp.float32)
    n = jnp.asarray(x.shape[0] * parallel.size(axis_name), jnp.float32)
    mean_b = parallel.psum(jnp.sum(x, axis=0), axis_name) / n
    m2_b = parallel.psum(jnp.sum((x - mean_b) ** 2, axis=0), axis_name)
    total = stats.count + n
    delta = mean_b - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.m2 + m2_b + delta ** 2 * stats.count * n / total
    return RunningStats(count=total, mean=mean, m2=m2)


def normalize(stats: RunningStats, x: jax.Array) -> jax.Array:
    """``(x - mean) / sqrt(var + eps)`` clipped to ``+-CLIP``; ``x`` itself before any data."""
    z = jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + EPS), -CLIP, CLIP)
    return jnp.where(stats.count > 0, z, x)


@struct.dataclass
class NormalizedState:
    inner: Any
    obs_stats: RunningStats


def normalize_observations(agent: Agent, observation_size: int, axis_name: str | None = None) -> Agent:
    """``agent`` on normalised observations (see the module docstring); ``axis_name``: the
    mesh axis the rollouts are split over (the statistics are those of all of them)."""

    def init(key):
        return NormalizedState(inner=agent.init(key), obs_stats=init_stats(observation_size))

    def act(state, carry, obs, first, key, deterministic=False):
        return agent.act(state.inner, carry, normalize(state.obs_stats, obs), first, key, deterministic)

    def update(state, batch: Transition, weights, key):
        stats = state.obs_stats  # constants of the update: the gradients are the inner learner's
        batch = batch.replace(obs=normalize(stats, batch.obs), next_obs=normalize(stats, batch.next_obs))
        inner, metrics, priorities = agent.update(state.inner, batch, weights, key)
        return state.replace(inner=inner), metrics, priorities

    def observe(state, obs):
        return state.replace(obs_stats=update_stats(state.obs_stats, obs, axis_name))

    def policy(params, carry, obs, first, *args):
        inner_params, stats = params
        return agent.policy(inner_params, carry, normalize(stats, obs), first, *args)

    return dataclasses.replace(agent, init=init, act=act, update=update, observe=observe, policy=policy,
                               policy_params=lambda state: (agent.policy_params(state.inner), state.obs_stats))
