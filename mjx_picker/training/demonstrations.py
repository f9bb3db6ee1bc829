"""Demonstrations: known free joint paths that a share of the training envs follow.

On a hard tier the policy's own episodes almost never enter the pocket: exploring
around the APF prior reaches the target in 0-1.6 % of episodes, uniform actions never
(``benchmarks/exploration.py``), so an off-policy learner has almost no successful
transition to learn from. With ``TrainConfig.demonstrations`` (a set of scenes, each
with a free joint path, as ``planners.save_certified`` writes it; e.g.
``planners.demonstration_set``) and ``demo_fraction``, the first
``round(demo_fraction * num_envs)`` training envs start every episode in a scene of the
set drawn uniformly and move along its path instead of acting with the policy. Their
transitions (the env's own rewards, observations and terminations) go to the same replay
as the policy's, so the learner is off-policy on them; a recurrent learner's carry still
runs over their observations. Their episodes are left out of the training-episode
statistics, and evaluation never sees a demonstration.

The path of a scene is a list of joint waypoints at most ``max_joint_step`` apart in
every joint, so that one full action reaches the next: ``follow`` is the action that
moves to waypoint ``t + 1`` at episode step ``t`` (the last waypoint, the goal
configuration, once the path is done). Where the env adds the prior to the action
(``reward.apf = "reward+prior"``), the follower subtracts it first.

This module reads the set (numpy only, no planner); the planner layer writes it.
"""

from __future__ import annotations

import functools
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_picker._validate import ConfigError
from mjx_picker.envs import batch as env_batch


@struct.dataclass
class Demonstrations:
    """Scenes with a free joint path each.

    Attributes:
      states: the env's start states of the scenes (leaves ``(N, ...)``).
      paths: ``(N, T, n)`` waypoints, each path padded with its last.
      lengths: ``(N,)`` waypoints of each path (start and goal included).
    """

    states: Any
    paths: jax.Array
    lengths: jax.Array

    def __len__(self) -> int:
        return int(self.lengths.shape[0])


def load(path: str, env, env_name: str) -> tuple[Demonstrations, dict]:
    """The demonstrations in ``path`` for ``env`` (named ``env_name``) and a summary.

    Keeps the paths that fit in an episode (at most ``max_steps`` steps); the summary
    says how many the file held and how many were kept. ``ConfigError`` (naming the
    field ``demonstrations``) where the file holds another env's scenes, no paths,
    waypoints farther apart than ``max_joint_step``, or no path that fits.
    """
    try:
        data = np.load(path)
    except OSError as err:
        raise ConfigError(f"demonstrations: cannot read {path!r} ({err})") from None
    with data:
        meta = json.loads(str(data["meta"])) if "meta" in data else {}
        if "path_lengths" not in data:
            raise ConfigError(f"demonstrations: {path!r} holds no paths (write it with planners.save_certified)")
        if meta.get("env") != env_name:
            raise ConfigError(f"demonstrations: {path!r} holds scenes of env {meta.get('env')!r}, "
                              f"not of the run's env {env_name!r}")
        scenes = env_batch.scenes_from_arrays(env, data, meta["fields"], path)
        paths = env_batch.paths_from_arrays(data)
        lengths = np.asarray(data["path_lengths"], np.int64)
    step, max_steps = env.config.max_joint_step, env.config.max_steps
    for i, p in enumerate(paths):
        gap = float(np.max(np.abs(np.diff(p, axis=0)))) if len(p) > 1 else 0.0
        if gap > step + 1e-6:
            raise ConfigError(f"demonstrations: path {i} of {path!r} has waypoints {gap:.4f} rad apart, more than "
                              f"the env's max_joint_step {step:g}; densify it at max_joint_step")
    keep = np.flatnonzero((lengths >= 1) & (lengths - 1 <= max_steps))
    if len(keep) == 0:
        raise ConfigError(f"demonstrations: no path of {path!r} fits in an episode of {max_steps} steps")
    longest = int(lengths[keep].max())
    padded = np.stack([np.concatenate([paths[i], np.repeat(paths[i][-1:], longest - len(paths[i]), axis=0)])
                       for i in keep]).astype(np.float32)
    kept_scenes = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[keep]), scenes)
    states = env_batch.batch_reset(env)(kept_scenes)
    demos = Demonstrations(states=states, paths=jnp.asarray(padded), lengths=jnp.asarray(lengths[keep], jnp.int32))
    summary = {"file": str(path), "paths": int(len(lengths)), "kept": int(len(keep)),
               "longest_steps": longest - 1, "max_steps": int(max_steps)}
    return demos, summary


def follow(demos: Demonstrations, index: jax.Array, q: jax.Array, steps: jax.Array,
           max_joint_step: float, prior: jax.Array | None = None, prior_weight: float = 0.0) -> jax.Array:
    """The unit actions ``(B, n)`` that move envs following paths ``index`` (``(B,)``) from
    joints ``q`` at episode step ``steps`` to their next waypoints; ``prior`` (``(B, n)``)
    is subtracted, times ``prior_weight``, for an env that adds it to the action."""
    t = jnp.minimum(steps + 1, demos.lengths[index] - 1)
    target = demos.paths[index, t]
    unit = (target - q) / max_joint_step
    if prior is not None:
        unit = unit - prior_weight * prior
    return jnp.clip(unit, -1.0, 1.0)


def follow_env(env, demos: Demonstrations, index: jax.Array, core) -> jax.Array:
    """``follow`` for envs of ``env`` in the states ``core`` (their ``pipeline_state``):
    the prior subtracted where the env adds it to the action."""
    adds_prior = env.config.reward.apf == "reward+prior"
    return follow(demos, index, core.q, core.steps, env.config.max_joint_step,
                  core.prior if adds_prior else None, env.config.reward.prior_weight)


@struct.dataclass
class Transitions:
    """Every demonstration followed once from its start, step by step (time-major).

    Attributes:
      obs: ``(T, N, F)`` the observation before each step.
      actions: ``(T, N, n)`` the action ``follow`` took there.
      valid: ``(T, N)`` whether the step is one of the path's (before its episode ended).
      success: ``(N,)`` whether the episode ended at the target.
    """

    obs: jax.Array
    actions: jax.Array
    valid: jax.Array
    success: jax.Array


def transitions(env, demos: Demonstrations, noise: float = 0.0, key: jax.Array | None = None) -> Transitions:
    """The env's observations and ``follow``'s actions along every path of ``demos`` (one
    jitted scan of ``env.max_episode_steps`` steps over all of them): what an imitation loss
    or a probe of the observation learns from. A step is valid until the episode ends (its
    first success, collision or the step limit); an env that adds the prior to the action
    gets the prior subtracted, as in training.

    With ``noise`` > 0 the env takes ``follow``'s action plus Gaussian noise of that standard
    deviation (action units, clipped to the box; drawn from ``key``) while ``actions`` keeps
    ``follow``'s own: the follower is pushed off its path and steers back to the next
    waypoint, so the record holds corrections from states near the path (DART's data), and
    ``success`` says how much noise the paths tolerate."""
    if noise < 0:
        raise ConfigError(f"noise: must be >= 0, got {noise}")
    key = jax.random.PRNGKey(0) if key is None else key
    return _transitions_fn(env, noise > 0)(demos, key, jnp.float32(noise))


@functools.lru_cache(maxsize=8)
def _transitions_fn(env, noisy: bool):
    """``transitions``' scan, jitted once per env (and whether it adds noise); the
    demonstrations, the key and the noise are its arguments, not constants of the program."""
    vstep = jax.vmap(env.step)

    def run(demos: Demonstrations, key: jax.Array, noise: jax.Array) -> Transitions:
        index = jnp.arange(demos.lengths.shape[0])

        def body(carry, k):
            state, alive, success = carry
            action = follow_env(env, demos, index, state.pipeline_state)
            taken = jnp.clip(action + noise * jax.random.normal(k, action.shape), -1.0, 1.0) if noisy else action
            nxt = vstep(state, taken)
            ended = nxt.done > 0
            success = success | (alive & ended & (nxt.info["success"] > 0))
            return (nxt, alive & ~ended, success), (state.obs, action, alive)

        n = index.shape[0]
        start = (demos.states, jnp.ones((n,), bool), jnp.zeros((n,), bool))
        keys = jax.random.split(key, env.max_episode_steps)
        (_, _, success), (obs, actions, valid) = jax.lax.scan(body, start, keys)
        return Transitions(obs=obs, actions=actions, valid=valid, success=success)

    return jax.jit(run)
