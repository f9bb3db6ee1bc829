"""The pure training loop: runner state, the chunk function, the whole run as one function.

Shape of a run (everything below "chunk" is one jitted, donated call):

```
run    = num_evals x chunk                       (host loop: progress_fn, checkpoints, non-finite check)
chunk  = lax.scan(iteration, iters_per_eval) + evaluate
iteration = lax.scan(env_step, rollout_length)    (num_envs environments, vmapped)
          + buffer.add
          + lax.scan(update, updates_per_iteration)   (skipped until learning_starts)
```

Episodes restart in a fresh scene: every environment slot draws a random entry of a
pool of ``scene_pool`` pre-sampled start states when its episode ends (sampling a
scene runs IK, far too slow to do on every step). Evaluation runs the deterministic
policy on ``eval_episodes`` held-out scenes (their own key) for one episode each,
through the shared rollout (``acting.unroll_until_done``).

``build(config)`` is the one place that puts env, agent, buffer and chunk together;
``make_train``, the host driver and ``load`` all start from it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_picker import acting, agents, parallel
from mjx_picker._validate import ConfigError
from mjx_picker.agents import normalization
from mjx_picker.agents.base import LearnerConfig, Transition
from mjx_picker.envs import batch as env_batch
from mjx_picker.envs import make_env
from mjx_picker.replay import Buffer, importance_weights, make_buffer, uniform
from mjx_picker.training import demonstrations
from mjx_picker.training.config import TrainConfig


@struct.dataclass
class RunnerState:
    """Everything a run carries from one iteration to the next (a checkpoint is this)."""

    agent: Any
    replay: Any
    env_state: Any
    carry: Any
    first: jax.Array
    episode_return: jax.Array
    key: jax.Array
    env_steps: jax.Array
    demo: jax.Array  # (envs,) the demonstration each env follows, -1 where the policy acts


# ----- agents ------------------------------------------------------------------------
def make_agent(config: TrainConfig, env, axis_name: str | None = None) -> agents.Agent:
    """The learner of ``config`` for ``env`` (checks that the action kinds match); ``axis_name``:
    the mesh axis its batches are split over (None: one device)."""
    if env.discrete and config.algorithm not in agents.DISCRETE:
        raise ConfigError(f"algorithm {config.algorithm!r} needs continuous actions but env {config.env!r} "
                          f"is discrete; use dqn, or the env without '_discrete'")
    if not env.discrete and config.algorithm in agents.DISCRETE:
        raise ConfigError(f"algorithm 'dqn' needs discrete actions; use env {config.env + '_discrete'!r}")
    if config.learner.n_step > env.max_episode_steps:
        raise ConfigError(f"learner.n_step must be <= the episode limit of {config.env!r} "
                          f"({env.max_episode_steps} steps), got {config.learner.n_step}")
    return _agent(config.algorithm, env.observation_size, env.action_size, config.learner, axis_name)


@functools.lru_cache(maxsize=64)
def _agent(algorithm: str, observation_size: int, action_size: int, learner: LearnerConfig,
           axis_name: str | None = None) -> agents.Agent:
    # One Agent (its pure functions) per setting, so that functions compiled over it
    # (an evaluation rollout, say) are reused across seeds and runs.
    agent = agents.MAKERS[algorithm](observation_size, action_size, learner, axis_name=axis_name)
    if learner.normalize_observations:
        agent = normalization.normalize_observations(agent, observation_size, axis_name)
    return agent


def _float_leaves(tree) -> list[tuple[str, Any]]:
    return [(jax.tree_util.keystr(path), x) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]
            if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]


def all_finite(tree) -> jax.Array:
    """Whether every floating-point entry of ``tree`` is finite (one fused check, cheap to compile)."""
    leaves = [jnp.ravel(x) for _, x in _float_leaves(tree)]
    return jnp.all(jnp.isfinite(jnp.concatenate(leaves))) if leaves else jnp.ones((), bool)


def nonfinite_leaf_names(tree) -> list[str]:
    """The key paths of the leaves of ``tree`` that hold a NaN or an infinity (on the host)."""
    return [name for name, x in _float_leaves(tree) if not np.isfinite(np.asarray(x)).all()]


def _tree_where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)


def _example_transition(env, agent, num_envs: int) -> Transition:
    action = (jnp.zeros((num_envs,), jnp.int32) if env.discrete
              else jnp.zeros((num_envs, env.action_size)))
    obs = jnp.zeros((num_envs, env.observation_size))
    zeros = jnp.zeros((num_envs,))
    return Transition(obs=obs, action=action, reward=zeros, terminal=zeros, next_obs=obs,
                      first=jnp.zeros((num_envs,), bool), carry=agent.initial_carry(num_envs))


def make_relabel(config: TrainConfig, env, buffer: Buffer, axis_name: str | None = None):
    """Hindsight goals (``her_ratio``): ``relabel(replay, sample, key) -> experience``, or None.

    Each sampled window is relabelled, with probability ``her_ratio``, with the end-effector
    position its own episode reached at a step drawn uniformly from the window's first
    step to the episode's end (HER's "future" goals, Andrychowicz et al., 2017): every step
    of the window gets that goal in both observations, its reward changes by the goal
    terms and it is terminal where it reaches the goal (``env.relabel``).
    """
    if not config.her_ratio:
        return None
    horizon = env.max_episode_steps
    step = jax.vmap(jax.vmap(env.relabel, in_axes=(0, 0, 0, None)))     # (B, L, ...), one goal per window

    def relabel(replay, sample, key):
        ring = buffer.ring(replay)
        rows, envs = sample.indices
        k_row, k_use = jax.random.split(key)
        future = uniform.future_rows(ring, k_row, rows, envs, ring.data.first, horizon, axis_name)
        goal = env.achieved_goal(ring.data.next_obs[future, envs])
        use = parallel.draw(jax.random.uniform, k_use, rows.shape, axis_name) < config.her_ratio
        exp = sample.experience
        obs, next_obs, reward, terminal = step(exp.obs, exp.next_obs, exp.reward, goal)

        def pick(new, old):
            return jnp.where(use.reshape(use.shape + (1,) * (old.ndim - 1)), new, old)
        return exp.replace(obs=pick(obs, exp.obs), next_obs=pick(next_obs, exp.next_obs),
                           reward=pick(reward, exp.reward), terminal=pick(terminal, exp.terminal))
    return relabel


# ----- memory ------------------------------------------------------------------------
def estimate_bytes(config: TrainConfig, env, agent) -> int:
    """Device bytes of the replay buffer, from shapes only (nothing is allocated)."""
    example = jax.eval_shape(lambda: _example_transition(env, agent, 1))
    per_item = sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(example))
    return per_item * config.buffer_rows * config.num_envs


def _device_memory() -> int | None:
    device = jax.devices()[0]
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001 - some backends do not report
        stats = None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(config: TrainConfig, env, agent, runs: int = 1, shards: int = 1) -> None:
    """Raises ConfigError naming buffer_size when the replay cannot fit in device memory
    (a device's share of it, on a mesh of ``shards`` devices)."""
    need = estimate_bytes(config, env, agent) * runs // shards
    have = _device_memory()
    if have is not None and need > 0.8 * have:
        raise ConfigError(
            f"buffer_size={config.buffer_size} needs {need / 2 ** 30:.2f} GiB of replay ({runs} run(s)) on "
            f"{jax.devices()[0].platform}, more than 80% of the {have / 2 ** 30:.2f} GiB of device memory; "
            f"lower buffer_size (or num_envs, lstm_size)")


def make_evaluate(env, agent: agents.Agent, axis_name: str | None = None):
    """``evaluate(agent_state, eval_states) -> metrics``: the deterministic policy for one
    episode from each held-out start state (``eval_return``, ``eval_success``,
    ``eval_collision``, ``eval_length``, means over the states; with ``axis_name``, over
    the states of every shard of the mesh, each holding as many)."""
    vstep = jax.vmap(env.step)

    def deterministic(agent_state, carry, obs, first, key):
        return agent.act(agent_state, carry, obs, first, key, True)

    def record(before: acting.Rollout, after, action):
        alive = before.alive.astype(jnp.float32)
        done = after.done
        return {"reward": alive * after.reward, "success": alive * done * after.info["success"],
                "collision": alive * done * after.info["collision"]}

    def evaluate(agent_state, eval_states):
        num = jax.tree.leaves(eval_states)[0].shape[0]
        start = acting.start(eval_states, agent.initial_carry(num))
        end, records, _ = acting.unroll_until_done(vstep, deterministic, agent_state, start,
                                                   env.max_episode_steps, record)
        totals = jax.tree.map(lambda x: jnp.sum(x, 0), records)
        return parallel.pmean({"eval_return": jnp.mean(totals["reward"]), "eval_success": jnp.mean(totals["success"]),
                               "eval_collision": jnp.mean(totals["collision"]),
                               "eval_length": jnp.mean(end.steps.astype(jnp.float32))}, axis_name)

    return evaluate


# ----- the chunk -----------------------------------------------------------------------
def make_chunk(config: TrainConfig, env, agent: agents.Agent, buffer: Buffer, axis_name: str | None = None,
               shards: int = 1):
    """``init(key, pool) -> RunnerState`` and ``chunk(state, pool, eval_states) -> (state, metrics)``.

    With ``axis_name``, these are one shard's functions of a run split over ``shards``
    devices (``build`` maps them over the mesh): the shard steps ``num_envs / shards``
    environments, and ``agent`` and ``buffer`` are the shard's (made with the same axis).
    Every random draw is the unsplit run's (``parallel.draw``), so the shards together
    run the one-device program, up to the order of floating-point sums.
    """
    n = config.num_envs // shards
    vstep = jax.vmap(env.step)
    demos = (demonstrations.load(config.demonstrations, env, config.env)[0] if config.demo_fraction else None)
    num_demo_envs = round(config.demo_fraction * config.num_envs)

    def pool_indices(key, pool):
        size = jax.tree.leaves(pool)[0].shape[0]
        return parallel.draw(lambda k, s: jax.random.randint(k, s, 0, size), key, (n,), axis_name)

    def demo_envs():
        """Which of this shard's envs follow demonstrations: the run's first ``num_demo_envs``."""
        first = 0 if axis_name is None else parallel.index(axis_name) * n
        return first + jnp.arange(n) < num_demo_envs

    def demo_starts(key, states, demo):
        """``states`` and ``demo`` with the demonstration envs (re)started in scenes drawn from the set."""
        drawn = pool_indices(key, demos.states)
        following = demo_envs()
        return (_tree_where(following, jax.tree.map(lambda x: x[drawn], demos.states), states),
                jnp.where(following, drawn, demo))

    def init(key, pool):
        k_agent, k_start, k_run = jax.random.split(key, 3)
        idx = pool_indices(k_start, pool)
        env_state = jax.tree.map(lambda x: x[idx], pool)
        demo = jnp.full((n,), -1, jnp.int32)
        if demos is not None:
            env_state, demo = demo_starts(jax.random.fold_in(k_start, 1), env_state, demo)
        return RunnerState(agent=agent.init(k_agent), replay=buffer.init(_example_transition(env, agent, n)),
                           env_state=env_state, carry=agent.initial_carry(n), first=jnp.ones((n,), bool),
                           episode_return=jnp.zeros((n,)), key=k_run, env_steps=jnp.zeros((), jnp.int32), demo=demo)

    def demo_actions(runner: RunnerState, action):
        """The policy's actions with the demonstration envs' replaced by their paths' next steps."""
        follow = demonstrations.follow_env(env, demos, jnp.maximum(runner.demo, 0), runner.env_state.pipeline_state)
        return jnp.where((runner.demo >= 0)[:, None], follow, action)

    def env_step(runner: RunnerState, pool):
        key, k_act, k_reset = jax.random.split(runner.key, 3)
        state = runner.env_state
        action, carry = agent.act(runner.agent, runner.carry, state.obs, runner.first, k_act)
        if demos is not None:
            action = demo_actions(runner, action)
        nxt = vstep(state, action)
        done = nxt.done > 0
        terminal = nxt.done * (1.0 - nxt.info["truncation"])
        transition = Transition(obs=state.obs, action=action, reward=nxt.reward, terminal=terminal,
                                next_obs=nxt.obs, first=runner.first, carry=runner.carry)
        fresh, demo = jax.tree.map(lambda x: x[pool_indices(k_reset, pool)], pool), runner.demo
        if demos is not None:
            fresh, demo = demo_starts(jax.random.fold_in(k_reset, 1), fresh, demo)
        ret = runner.episode_return + nxt.reward
        counted = done if demos is None else done & (runner.demo < 0)  # the policy's own episodes
        stats = {"episodes": jnp.sum(counted), "return_sum": jnp.sum(jnp.where(counted, ret, 0.0)),
                 "success_sum": jnp.sum(jnp.where(counted, nxt.info["success"], 0.0)),
                 "collision_sum": jnp.sum(jnp.where(counted, nxt.info["collision"], 0.0))}
        runner = runner.replace(env_state=_tree_where(done, fresh, nxt), carry=carry, first=done,
                                episode_return=jnp.where(done, 0.0, ret), key=key,
                                env_steps=runner.env_steps + config.num_envs, demo=jnp.where(done, demo, runner.demo))
        return runner, (transition, stats)

    relabel = make_relabel(config, env, buffer, axis_name)

    def updates(agent_state, replay, env_steps, key):
        per = config.per
        # Uniform replay's weights are 1 whatever beta is; its programs do not read the schedule.
        beta = (per.beta0 + (1.0 - per.beta0) * jnp.minimum(env_steps / config.beta_steps, 1.0)
                if config.prioritized else 1.0)

        def one(carry, k):
            agent_state, replay = carry
            k_sample, k_update, k_relabel = jax.random.split(k, 3)
            sample = buffer.sample(replay, k_sample)
            weights = importance_weights(sample.probabilities, beta, axis_name)
            experience = sample.experience if relabel is None else relabel(replay, sample, k_relabel)
            agent_state, metrics, priorities = agent.update(agent_state, experience, weights, k_update)
            replay = buffer.set_priorities(replay, sample.indices, priorities)
            return (agent_state, replay), metrics
        (agent_state, replay), metrics = jax.lax.scan(one, (agent_state, replay),
                                                      jax.random.split(key, config.updates_per_iteration))
        return agent_state, replay, jax.tree.map(jnp.mean, metrics)

    def iteration(runner: RunnerState, pool):
        runner, (transitions, stats) = jax.lax.scan(lambda r, _: env_step(r, pool), runner, None,
                                                    length=config.rollout_length)
        replay = buffer.add(runner.replay, transitions)
        runner = runner.replace(agent=agent.observe(runner.agent, transitions.obs))
        key, k_update = jax.random.split(runner.key)
        ready = (parallel.psum(buffer.num_items(replay), axis_name) >= config.learning_starts) & buffer.can_sample(replay)
        args = (runner.agent, replay, runner.env_steps, k_update)
        metric_shapes = jax.eval_shape(updates, *args)[2]

        def skip(agent_state, replay, env_steps, key):
            return agent_state, replay, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), metric_shapes)

        agent_state, replay, metrics = jax.lax.cond(ready, updates, skip, *args)
        runner = runner.replace(agent=agent_state, replay=replay, key=key)
        stats = parallel.psum(jax.tree.map(jnp.sum, stats), axis_name)
        return runner, {"losses": metrics, "updated": ready, "state_finite": all_finite(agent_state), **stats}

    evaluate = make_evaluate(env, agent, axis_name)

    def chunk(runner: RunnerState, pool, eval_states):
        runner, per_iter = jax.lax.scan(lambda r, _: iteration(r, pool), runner, None,
                                        length=config.iterations_per_eval)
        return runner, {"iterations": per_iter, "eval": evaluate(runner.agent, eval_states)}

    return init, chunk


def make_pools(config: TrainConfig, env, key: jax.Array, chunk_size: int = 4096):
    """Start states of the training scene pool and of the held-out evaluation scenes.

    Both come from the env's one compiled sampler (``envs.batch.sample_states``) over
    chunks of keys of two fixed sizes, so scene generation compiles at most twice per
    process whatever the sizes, seeds or algorithms.
    """
    k_pool, k_eval = jax.random.split(key)
    keys = jnp.concatenate([jax.random.split(k_pool, config.scene_pool),
                            jax.random.split(k_eval, config.eval_episodes)])
    _, states = env_batch.sample_states(env, keys, chunk_size)
    pool = jax.tree.map(lambda x: x[:config.scene_pool], states)
    eval_states = jax.tree.map(lambda x: x[config.scene_pool:], states)
    return pool, eval_states


def pool_shapes(config: TrainConfig, env, key: jax.Array | jax.ShapeDtypeStruct):
    """The shapes of ``make_pools(config, env, key)``, traced, never run (the sampler's and
    the reset's traces are kept: a later ``make_pools`` in this process runs them)."""
    return jax.eval_shape(lambda k: make_pools(config, env, k), key)


# ----- assembly ------------------------------------------------------------------------
def make_mesh(config: TrainConfig) -> jax.sharding.Mesh | None:
    """The ``("data",)`` mesh of ``config.devices`` (None: no mesh, one device).

    Raises ConfigError when more devices are asked for than exist, or when the run does
    not split evenly over them.
    """
    if config.devices is None:
        return None
    available = jax.devices()
    count = len(available) if config.devices == "all" else config.devices
    if count > len(available):
        raise ConfigError(f"devices={count} but only {len(available)} {available[0].platform} device(s) exist; "
                          f"use devices <= {len(available)} or 'all'")
    config.check_shards(count)
    return jax.sharding.Mesh(np.array(available[:count]), (parallel.AXIS,))


def runner_specs(mesh_axis: str = parallel.AXIS) -> RunnerState:
    """How a sharded run lays its runner state over the mesh (a prefix of ``RunnerState``).

    Environments (their states, carries, episode returns) are split along their leading
    axis; every replay leaf holds one shard per device on a leading shard axis (each
    device's ring of its own environments, and for prioritised replay its own SumTree);
    the learner state and the key are replicated.
    """
    data, rep = jax.sharding.PartitionSpec(mesh_axis), jax.sharding.PartitionSpec()
    return RunnerState(agent=rep, replay=data, env_state=data, carry=data, first=data, episode_return=data,
                       key=rep, env_steps=rep, demo=data)


@dataclasses.dataclass(frozen=True)
class Setup:
    """Env, agent, buffer and the chunk's pure functions of one config.

    Attributes:
      config: the run's config.
      env: the training environment.
      agent: the learner.
      buffer: the replay buffer (a shard's, on a mesh).
      init_runner: ``init_runner(key, pool) -> RunnerState``.
      chunk: ``chunk(state, pool, eval_states) -> (state, metrics)``.
      evaluate: ``evaluate(agent_state, eval_states) -> metrics``, the chunk's evaluation
        alone (e.g. of the initial policy, at step 0).
      mesh: the device mesh (None: one device); then the functions above are mapped
        over it (``jax.shard_map``) and take and return global arrays.
    """

    config: TrainConfig
    env: Any
    agent: agents.Agent
    buffer: Buffer
    init_runner: Callable
    chunk: Callable
    evaluate: Callable
    mesh: jax.sharding.Mesh | None = None

    @property
    def shards(self) -> int | None:
        """Devices the run is split over (None: no mesh)."""
        return None if self.mesh is None else self.mesh.size

    def sharding(self, spec) -> Any:
        """The ``NamedSharding``s of a spec tree on this mesh (None without one)."""
        if self.mesh is None:
            return None
        return jax.tree.map(lambda p: jax.sharding.NamedSharding(self.mesh, p), spec,
                            is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec))

    def initial(self, seed_key: jax.Array, init_runner: Callable | None = None):
        """(runner state, (pool, eval states)) of one run from its seed's key."""
        pool, eval_states = make_pools(self.config, self.env, jax.random.fold_in(seed_key, 1))
        if self.mesh is not None:  # the same values on every process: laid out over the (multi-host) mesh
            pool = parallel.place(pool, self.sharding(jax.sharding.PartitionSpec()))
            eval_states = parallel.place(eval_states, self.sharding(jax.sharding.PartitionSpec(parallel.AXIS)))
        init_runner = init_runner or self.init_runner
        return init_runner(jax.random.fold_in(seed_key, 2), pool), (pool, eval_states)


def _parts(config: TrainConfig, axis_name: str | None, shards: int):
    env = make_env(config.env, **config.env_overrides)
    agent = make_agent(config, env, axis_name)
    buffer = make_buffer(dataclasses.replace(config.buffer_config, batch_size=config.batch_size // shards), axis_name)
    init_runner, chunk = make_chunk(config, env, agent, buffer, axis_name, shards)
    return env, agent, buffer, init_runner, chunk, make_evaluate(env, agent, axis_name)


def _stacked(init_runner, chunk):
    """A shard's functions over its replay with the leading shard axis of the global layout (length 1 here)."""
    squeeze = lambda r: r.replace(replay=jax.tree.map(lambda x: x[0], r.replay))  # noqa: E731
    stack = lambda r: r.replace(replay=jax.tree.map(lambda x: x[None], r.replay))  # noqa: E731

    def init(key, pool):
        return stack(init_runner(key, pool))

    def step(runner, pool, eval_states):
        runner, metrics = chunk(squeeze(runner), pool, eval_states)
        return stack(runner), metrics
    return init, step


def setting(config: TrainConfig) -> str:
    """The config as the built functions read it (JSON), the key of ``build``'s setups.

    Left out: ``seed`` (a run's keys are its data, not part of a function),
    ``checkpoint_dir`` and ``eval_at_start`` (the driver's alone), and ``total_steps``
    (the driver's loop over chunks) for the one thing the functions read of it: PER's
    beta schedule (``config.beta_steps``; None for uniform replay, which reads none).
    """
    fields = config.to_dict()
    for name in ("seed", "checkpoint_dir", "eval_at_start", "total_steps"):
        del fields[name]
    fields["beta_steps"] = config.beta_steps if config.prioritized else None
    return json.dumps(fields, sort_keys=True)


# Setups built in this process, by program-relevant config and mesh, most recent last.
_BUILT: dict[tuple, Setup] = {}
_BUILT_MAX = 8


def build(config: TrainConfig, mesh: jax.sharding.Mesh | None | str = "config") -> Setup:
    """The one place that builds env + agent + buffer + chunk from a config.

    ``mesh``: the device mesh; by default ``make_mesh(config)`` (None when
    ``config.devices`` is None).

    A process builds each setting once: a config equal to one of the last ``_BUILT_MAX``
    built here in every field the functions read (``setting``) gets the same functions
    back, with its own config. JAX keeps traced and compiled programs on the functions, so
    a second run of a setting (a resume, another seed, another directory or length, a rerun
    in a notebook) starts without tracing, lowering or compiling its chunk again.
    """
    mesh = make_mesh(config) if isinstance(mesh, str) else mesh
    key = (setting(config), mesh)
    setup = _BUILT.pop(key, None) or _build(config, mesh)
    _BUILT[key] = setup
    while len(_BUILT) > _BUILT_MAX:
        del _BUILT[next(iter(_BUILT))]
    return dataclasses.replace(setup, config=config)


def _build(config: TrainConfig, mesh: jax.sharding.Mesh | None) -> Setup:
    if mesh is None:
        env, agent, buffer, init_runner, chunk, evaluate = _parts(config, None, 1)
        return Setup(config=config, env=env, agent=agent, buffer=buffer, init_runner=init_runner, chunk=chunk,
                     evaluate=evaluate)
    env, agent, buffer, init_runner, chunk, evaluate = _parts(config, parallel.AXIS, mesh.size)
    init_runner, chunk = _stacked(init_runner, chunk)
    specs, data, rep = runner_specs(), jax.sharding.PartitionSpec(parallel.AXIS), jax.sharding.PartitionSpec()
    # check_vma=False: the replicated outputs (learner state, metrics) are equal on every
    # device by construction (averaged gradients, summed counts), not by type.
    shard = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)
    return Setup(config=config, env=env, agent=agent, buffer=buffer, mesh=mesh,
                 init_runner=shard(init_runner, in_specs=(rep, rep), out_specs=specs),
                 chunk=shard(chunk, in_specs=(specs, rep, data), out_specs=(specs, rep)),
                 evaluate=shard(evaluate, in_specs=(rep, data), out_specs=rep))


def runner_shapes(config: TrainConfig, shards: int | None) -> RunnerState:
    """The global shapes of a run's runner state when split over ``shards`` devices
    (None: no mesh), whatever devices exist here: what a checkpoint written by such a
    run holds. The shard program is traced under ``vmap`` (its collectives over a
    named vmap axis), never run."""
    key = jax.random.PRNGKey(config.seed)
    pool = pool_shapes(config, make_env(config.env, **config.env_overrides), key)[0]
    if shards is None:
        init_runner = _parts(config, None, 1)[3]
        return jax.eval_shape(init_runner, key, pool)
    init_runner = _stacked(*_parts(config, parallel.AXIS, shards)[3:5])[0]
    per = jax.eval_shape(jax.vmap(init_runner, in_axes=None, axis_size=shards, axis_name=parallel.AXIS),
                         key, pool)
    strip = lambda t: jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), t)  # noqa: E731
    join = lambda t: jax.tree.map(  # noqa: E731
        lambda x: jax.ShapeDtypeStruct((x.shape[0] * x.shape[1],) + x.shape[2:], x.dtype), t)
    return per.replace(agent=strip(per.agent), key=strip(per.key), env_steps=strip(per.env_steps),
                       replay=join(per.replay), env_state=join(per.env_state), carry=join(per.carry),
                       first=join(per.first), episode_return=join(per.episode_return), demo=join(per.demo))


def reshard_replay(setup: Setup, replay, saved_shards: int | None):
    """A replay state saved by a run over ``saved_shards`` devices, in ``setup``'s layout."""
    if saved_shards == setup.shards:
        return replay
    if saved_shards is not None:
        replay = setup.buffer.merge_shards(replay)
    if setup.shards is not None:
        replay = setup.buffer.split_shards(replay, setup.shards)
    return replay


def make_train(config: TrainConfig):
    """The whole run as pure functions: ``init(seed_key) -> (state, pools)``, ``run(state, pools) -> (state, metrics)``.

    ``run`` is one ``lax.scan`` over the evaluation chunks; ``jax.jit(run)`` compiles
    the entire training run, and ``jax.vmap`` over stacked states trains several seeds
    at once. ``init(jax.random.PRNGKey(config.seed))`` starts the same run as ``train``.
    """
    setup = build(config)

    def run(state, pools):
        pool, eval_states = pools
        return jax.lax.scan(lambda s, _: setup.chunk(s, pool, eval_states), state, None, length=config.num_evals)

    return setup.initial, run
