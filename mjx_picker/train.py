"""``train(config)`` and ``train_many(config, seeds)``: the one place that wires env + agent + replay.

Shape of a run (everything below "chunk" is one jitted, donated call):

```
run    = num_evals x chunk                       (host loop: progress_fn, checkpoints, NaN check)
chunk  = lax.scan(iteration, iters_per_eval) + evaluate
iteration = lax.scan(env_step, rollout_length)    (num_envs environments, vmapped)
          + replay.add
          + lax.scan(update, updates_per_iteration)   (skipped until learning_starts)
```

The whole run is also available as one pure function (``make_train(config)`` returns
``init(key)`` and ``run(state)``, a ``lax.scan`` over chunks) so it can be jitted or
vmapped in one piece; ``train`` drives the same chunk function from the host so that
it can report progress, checkpoint and stop on a NaN between chunks.

Episodes restart in a fresh scene: every environment slot draws a random entry of a
pool of ``scene_pool`` pre-sampled start states when its episode ends (sampling a
scene runs IK, far too slow to do on every step). Evaluation runs the deterministic
policy on ``eval_episodes`` held-out scenes (their own key) for one episode each.

Update-to-data ratio: ``update_to_data`` is the number of transitions the updates
consume per transition collected; an iteration collects ``num_envs * rollout_length``
transitions and runs ``round(update_to_data * num_envs * rollout_length /
(batch_size * (sequence_length - burn_in)))`` updates (at least one).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_picker import agents
from mjx_picker._validate import ConfigError, check_choice, check_int_range, check_range
from mjx_picker.agents.base import LearnerConfig, Transition
from mjx_picker.config_utils import apply_overrides, merge_nested
from mjx_picker.envs import batch as env_batch
from mjx_picker.envs import make_env
from mjx_picker.replay import prioritized, uniform

ALGORITHMS = tuple(agents.ALGORITHMS)


@dataclasses.dataclass(frozen=True)
class PERConfig:
    """Proportional prioritised replay (Schaul et al., 2016), used when ``prioritized``.

    Attributes:
      alpha: priority exponent, ``p = (|TD| + eps)^alpha``.
      beta0: initial importance-sampling exponent, annealed linearly to 1.
      beta_steps: environment steps over which beta reaches 1 (0: the whole run).
      eps: keeps every priority above 0.
    """

    alpha: float = 0.6
    beta0: float = 0.4
    beta_steps: int = 0
    eps: float = 1e-6

    def __post_init__(self):
        check_range("per.alpha", self.alpha, 0.0, 1.0)
        check_range("per.beta0", self.beta0, 0.0, 1.0)
        check_int_range("per.beta_steps", self.beta_steps, 0, 2 ** 31 - 1)
        check_range("per.eps", self.eps, 0.0, 1.0, low_inclusive=False)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run (validated on construction; see ``preset`` for tuned values).

    Attributes:
      algorithm: "sac", "lstm_sac", "ddpg", "lstm_ddpg" or "dqn".
      env: a name from ``mjx_picker.list_envs(probes=True)``.
      env_overrides: fields of the environment's config to override (nested dicts or dotted keys).
      learner: the learner's hyper-parameters.
      num_envs: environments stepped in parallel.
      total_steps: environment steps of the run (all environments together).
      rollout_length: steps per environment between rounds of updates.
      batch_size: windows (transitions for MLP agents) per gradient update.
      update_to_data: transitions consumed by updates per transition collected.
      buffer_size: replay capacity in transitions.
      learning_starts: transitions collected before the first update.
      eval_interval: environment steps between evaluations (rounded to whole iterations).
      eval_episodes: held-out scenes per evaluation.
      scene_pool: pre-sampled scenes episodes restart from.
      seed: the run's random seed.
      checkpoint_dir: where orbax checkpoints go at every evaluation (None: no checkpoints).
      prioritized: sample windows by TD-error priority (``per``) instead of uniformly.
      per: the prioritised replay's settings.
    """

    algorithm: str = "lstm_sac"
    env: str = "citrus_a"
    env_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    learner: LearnerConfig = LearnerConfig()
    num_envs: int = 256
    total_steps: int = 1_000_000
    rollout_length: int = 1
    batch_size: int = 256
    update_to_data: float = 0.25
    buffer_size: int = 1_000_000
    learning_starts: int = 10_000
    eval_interval: int = 50_000
    eval_episodes: int = 128
    scene_pool: int = 1024
    seed: int = 0
    checkpoint_dir: str | None = None
    prioritized: bool = False
    per: PERConfig = PERConfig()

    def __post_init__(self):
        check_choice("algorithm", self.algorithm, ALGORITHMS)
        if not isinstance(self.learner, LearnerConfig):
            raise ConfigError(f"learner must be a LearnerConfig, got {type(self.learner).__name__}")
        check_int_range("num_envs", self.num_envs, 1, 2 ** 24)
        check_int_range("total_steps", self.total_steps, 1, 2 ** 31 - 1)
        check_int_range("rollout_length", self.rollout_length, 1, 100_000)
        check_int_range("batch_size", self.batch_size, 1, 2 ** 24)
        check_range("update_to_data", self.update_to_data, 0.0, 1e4, low_inclusive=False)
        check_int_range("buffer_size", self.buffer_size, 1, 2 ** 31 - 1)
        check_int_range("learning_starts", self.learning_starts, 0, 2 ** 31 - 1)
        check_int_range("eval_interval", self.eval_interval, 1, 2 ** 31 - 1)
        check_int_range("eval_episodes", self.eval_episodes, 1, 2 ** 20)
        check_int_range("scene_pool", self.scene_pool, 1, 2 ** 22)
        check_int_range("seed", self.seed, 0, 2 ** 31 - 1)
        recurrent = self.algorithm in agents.RECURRENT
        if recurrent and self.learner.lstm_size == 0:
            raise ConfigError(f"learner.lstm_size must be >= 1 for algorithm {self.algorithm!r}, got 0")
        if not recurrent and self.learner.lstm_size:
            raise ConfigError(f"learner.lstm_size must be 0 for algorithm {self.algorithm!r} "
                              f"(use lstm_sac or lstm_ddpg), got {self.learner.lstm_size}")
        if not recurrent and self.learner.sequence_length != 1:
            raise ConfigError(f"learner.sequence_length must be 1 for algorithm {self.algorithm!r}, "
                              f"got {self.learner.sequence_length}")
        rows = self.buffer_rows
        if rows < self.learner.sequence_length + self.rollout_length:
            raise ConfigError(
                f"buffer_size must hold at least (sequence_length + rollout_length) = "
                f"{self.learner.sequence_length + self.rollout_length} steps of each of the {self.num_envs} "
                f"environments, i.e. >= {(self.learner.sequence_length + self.rollout_length) * self.num_envs}, "
                f"got {self.buffer_size}")
        if self.batch_size > self.buffer_size:
            raise ConfigError(f"batch_size must be <= buffer_size ({self.buffer_size}), got {self.batch_size}")
        if self.learning_starts > rows * self.num_envs:
            raise ConfigError(f"learning_starts must be <= buffer_size ({rows * self.num_envs}), "
                              f"got {self.learning_starts}")
        if not isinstance(self.per, PERConfig):
            raise ConfigError(f"per must be a PERConfig, got {type(self.per).__name__}")

    # ----- derived sizes ------------------------------------------------------
    @property
    def buffer_rows(self) -> int:
        return self.buffer_size // self.num_envs

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.rollout_length

    @property
    def iterations_per_eval(self) -> int:
        return max(1, self.eval_interval // self.steps_per_iteration)

    @property
    def steps_per_eval(self) -> int:
        return self.iterations_per_eval * self.steps_per_iteration

    @property
    def num_evals(self) -> int:
        return max(1, math.ceil(self.total_steps / self.steps_per_eval))

    @property
    def updates_per_iteration(self) -> int:
        per_update = self.batch_size * (self.learner.sequence_length - self.learner.burn_in)
        return max(1, round(self.update_to_data * self.steps_per_iteration / per_update))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_overrides"] = _jsonable(dict(self.env_overrides))
        return d


def _jsonable(x):
    if dataclasses.is_dataclass(x):
        return _jsonable(dataclasses.asdict(x))
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


# ----- presets ---------------------------------------------------------------------
_LSTM = dict(lstm_size=128, sequence_length=16, burn_in=4)
# SAC's temperature starts at 0.01 and learns at 1e-3: the step rewards are about 0.1, and
# with alpha = 1 the entropy bonus (up to 6 ln 2 for 6 joints) drowned them for the first
# ~15k updates (measured on citrus_a, 2 CPU cores, 64 envs, 1 update per iteration: success
# 0.8 % -> 25 % at 1.05M env steps when alpha started at 0.01 instead of 1).
_SAC_ALPHA = dict(init_alpha=0.01, alpha_lr=1e-3)
_PRESETS: dict[str, dict] = {
    "sac": dict(learner=dict(hidden=(256, 256), **_SAC_ALPHA)),
    # The LSTM update is latency-bound on a GPU (a 20-step scan of small products): 256
    # windows cost about what 64 do (482 vs 484 updates/s on an H100), so take the bigger batch.
    "lstm_sac": dict(learner=dict(hidden=(256,), **_LSTM, **_SAC_ALPHA), batch_size=256),
    "ddpg": dict(learner=dict(hidden=(256, 256), actor_lr=1e-4, critic_lr=1e-3)),
    "lstm_ddpg": dict(learner=dict(hidden=(256,), actor_lr=1e-4, critic_lr=1e-3, **_LSTM), batch_size=256),
    # DQN: epsilon decays over 1,500 updates (the default full run makes ~3,900, a 150k-step
    # CPU run with 64 envs ~2,300); 20,000 left it exploring to the end of either.
    "dqn": dict(learner=dict(hidden=(256, 256), critic_lr=1e-4, epsilon_decay_updates=1_500)),
}
_PROBE_PRESET = dict(num_envs=16, total_steps=6_000, batch_size=64, update_to_data=2.0, buffer_size=4_096,
                     learning_starts=256, eval_interval=1_000, eval_episodes=32, scene_pool=64)
_PROBE_LEARNER = dict(hidden=(32, 32), actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.05,
                      epsilon_decay_updates=500)
_PROBE_LSTM = dict(lstm_size=32, sequence_length=8, burn_in=0)


_PRIOR_OBSERVED = {"observe_prior": True}
_PRIOR_ACTION = {"observe_prior": True, "reward": {"apf": "reward+prior", "prior_weight": 1.0}}
_RESIDUAL_ALGORITHMS = ("sac", "lstm_sac", "ddpg", "lstm_ddpg")
_RESIDUAL_ACTOR_SCALE = 0.01

# name -> (algorithm, fields, default env)
PRESET_ALIASES = {"per_ddpg": ("ddpg", {"prioritized": True}, "grid_ur10")}


def preset(algorithm: str = "lstm_sac", env: str | None = None, **overrides) -> TrainConfig:
    """The tuned config of ``algorithm`` on ``env``, with fields overridden by keyword.

    ``algorithm`` may also be ``"per_ddpg"``: DDPG with prioritised replay, paper B's
    method, on paper B's ``grid_ur10`` unless ``env`` says otherwise. ``env`` defaults
    to ``citrus_a`` for the other algorithms.

    ``env_overrides`` given here are merged (nested mappings key by key) into the
    preset's: on every picking env the APF prior is observed; on the citrus trees the
    continuous learners' action is also a residual added to it (``reward.apf =
    "reward+prior"``, ``prior_weight = 1``, ``learner.actor_final_scale = 0.01``).

    Example: ``preset("sac", "citrus_b", num_envs=1024, learner={"critic_lr": 1e-3})``.
    """
    if algorithm in PRESET_ALIASES:
        base, extra, default_env = PRESET_ALIASES[algorithm]
        return preset(base, env or default_env, **{**extra, **overrides})
    env = env or "citrus_a"
    check_choice("algorithm", algorithm, ALGORITHMS + tuple(PRESET_ALIASES))
    fields = {"algorithm": algorithm, "env": env}
    if env.startswith("probe_"):
        learner = dict(_PROBE_LEARNER, **(_PROBE_LSTM if algorithm in agents.RECURRENT else {}))
        fields.update(_PROBE_PRESET, learner=LearnerConfig(**learner))
        if env.startswith("probe_memory") or env.startswith("probe_credit"):
            fields["learner"] = dataclasses.replace(fields["learner"], gamma=0.9)
    else:
        spec = dict(_PRESETS[algorithm])
        # DRL combined with the APF: the APF joint-space prior is part of the observation
        # (every picking env), and on paper A's citrus trees the continuous learners' action
        # is a residual added to it (``reward.apf="reward+prior"``, weight 1), with the
        # actor's output layer initialised near zero so that learning starts from the
        # prior. See README "Presets" for the measurements behind both.
        residual = env.startswith("citrus") and algorithm in _RESIDUAL_ALGORITHMS
        fields["env_overrides"] = dict(_PRIOR_ACTION if residual else _PRIOR_OBSERVED)
        if residual:
            spec["learner"] = {**spec["learner"], "actor_final_scale": _RESIDUAL_ACTOR_SCALE}
        fields["learner"] = LearnerConfig(**spec.pop("learner"))
        fields.update(spec)
    config = TrainConfig(**fields)
    if "env_overrides" in overrides:  # merged into the preset's, not replacing them
        overrides = {**overrides, "env_overrides": merge_nested(config.env_overrides, overrides["env_overrides"])}
    return apply_overrides(config, overrides)


# ----- state ---------------------------------------------------------------------
@struct.dataclass
class RunnerState:
    """Everything a run carries from one iteration to the next (a checkpoint is this)."""

    agent: Any
    replay: uniform.ReplayState
    env_state: Any
    carry: Any
    first: jax.Array
    episode_return: jax.Array
    key: jax.Array
    env_steps: jax.Array


@dataclasses.dataclass
class TrainResult:
    """What ``train`` returns.

    Attributes:
      config: the run's config.
      params: the policy parameters (the actor's, or the Q-network's for DQN).
      agent_state: the full learner state (critics, targets, optimisers).
      policy: ``policy(obs, carry=None, first=None) -> (action, carry)`` on a batch of
        observations, deterministic, jitted; ``carry`` is the LSTM state (None: fresh).
      metrics: one dict per evaluation (see ``history``).
    """

    config: TrainConfig
    params: Any
    agent_state: Any
    policy: Callable[..., tuple[jax.Array, Any]]
    metrics: list[dict]

    def history(self, key: str) -> np.ndarray:
        """One metric over the evaluations, e.g. ``history("eval_success")``."""
        return np.array([m.get(key, np.nan) for m in self.metrics])


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; ``step`` is the environment step of the first bad update."""

    def __init__(self, message: str, step: int, checkpoint_step: int | None):
        super().__init__(message)
        self.step = step
        self.checkpoint_step = checkpoint_step


# ----- the pure pieces --------------------------------------------------------------
def make_agent(config: TrainConfig, env) -> agents.Agent:
    if env.discrete and config.algorithm not in agents.DISCRETE:
        raise ConfigError(f"algorithm {config.algorithm!r} needs continuous actions but env {config.env!r} "
                          f"is discrete; use dqn, or the env without '_discrete'")
    if not env.discrete and config.algorithm in agents.DISCRETE:
        raise ConfigError(f"algorithm 'dqn' needs discrete actions; use env {config.env + '_discrete'!r}")
    return _agent(config.algorithm, env.observation_size, env.action_size, config.learner)


@functools.lru_cache(maxsize=64)
def _agent(algorithm: str, observation_size: int, action_size: int, learner: LearnerConfig) -> agents.Agent:
    # One Agent (its pure functions) per setting, so that functions compiled over it
    # (an evaluation rollout, say) are reused across seeds and runs.
    return agents.ALGORITHMS[algorithm](observation_size, action_size, learner)


def _tree_where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)


def _example_transition(env, agent, num_envs: int) -> Transition:
    action = (jnp.zeros((num_envs,), jnp.int32) if env.discrete
              else jnp.zeros((num_envs, env.action_size)))
    obs = jnp.zeros((num_envs, env.observation_size))
    zeros = jnp.zeros((num_envs,))
    return Transition(obs=obs, action=action, reward=zeros, terminal=zeros, next_obs=obs,
                      first=jnp.zeros((num_envs,), bool), carry=agent.initial_carry(num_envs))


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


def check_memory(config: TrainConfig, env, agent, runs: int = 1) -> None:
    """Raises ConfigError naming buffer_size when the replay cannot fit in device memory."""
    need = estimate_bytes(config, env, agent) * runs
    have = _device_memory()
    if have is not None and need > 0.8 * have:
        raise ConfigError(
            f"buffer_size={config.buffer_size} needs {need / 2 ** 30:.2f} GiB of replay ({runs} run(s)) on "
            f"{jax.devices()[0].platform}, more than 80% of the {have / 2 ** 30:.2f} GiB of device memory; "
            f"lower buffer_size (or num_envs, lstm_size)")


def make_chunk(config: TrainConfig, env, agent: agents.Agent):
    """``init(key, pool) -> RunnerState`` and ``chunk(state, pool, eval_states) -> (state, metrics)``."""
    n = config.num_envs
    seq = agent.sequence_length
    vstep = jax.vmap(env.step)
    buffer = prioritized if config.prioritized else uniform
    beta_steps = config.per.beta_steps or config.num_evals * config.steps_per_eval

    def init(key, pool):
        k_agent, k_start, k_run = jax.random.split(key, 3)
        idx = jax.random.randint(k_start, (n,), 0, jax.tree.leaves(pool)[0].shape[0])
        env_state = jax.tree.map(lambda x: x[idx], pool)
        example = _example_transition(env, agent, n)
        if config.prioritized:
            replay = prioritized.init(example, config.buffer_rows, seq, config.per.alpha, config.per.eps)
        else:
            replay = uniform.init(example, config.buffer_rows)
        return RunnerState(agent=agent.init(k_agent), replay=replay, env_state=env_state,
                           carry=agent.initial_carry(n), first=jnp.ones((n,), bool),
                           episode_return=jnp.zeros((n,)), key=k_run, env_steps=jnp.zeros((), jnp.int32))

    def env_step(runner: RunnerState, pool):
        key, k_act, k_reset = jax.random.split(runner.key, 3)
        state = runner.env_state
        action, carry = agent.act(runner.agent, runner.carry, state.obs, runner.first, k_act)
        nxt = vstep(state, action)
        done = nxt.done > 0
        terminal = nxt.done * (1.0 - nxt.info["truncation"])
        transition = Transition(obs=state.obs, action=action, reward=nxt.reward, terminal=terminal,
                                next_obs=nxt.obs, first=runner.first, carry=runner.carry)
        idx = jax.random.randint(k_reset, (n,), 0, jax.tree.leaves(pool)[0].shape[0])
        fresh = jax.tree.map(lambda x: x[idx], pool)
        ret = runner.episode_return + nxt.reward
        stats = {"episodes": jnp.sum(done), "return_sum": jnp.sum(jnp.where(done, ret, 0.0)),
                 "success_sum": jnp.sum(jnp.where(done, nxt.info["success"], 0.0)),
                 "collision_sum": jnp.sum(jnp.where(done, nxt.info["collision"], 0.0))}
        runner = runner.replace(env_state=_tree_where(done, fresh, nxt), carry=carry, first=done,
                                episode_return=jnp.where(done, 0.0, ret), key=key,
                                env_steps=runner.env_steps + n)
        return runner, (transition, stats)

    def updates(agent_state, replay, env_steps, key):
        beta = config.per.beta0 + (1.0 - config.per.beta0) * jnp.minimum(env_steps / beta_steps, 1.0)

        def one(carry, k):
            agent_state, replay = carry
            k_sample, k_update = jax.random.split(k)
            batch, indices, weights = buffer.sample_batch(replay, k_sample, config.batch_size, seq, beta)
            agent_state, metrics, priorities = agent.update(agent_state, batch, weights, k_update)
            replay = buffer.update_priorities(replay, indices, priorities)
            return (agent_state, replay), metrics
        (agent_state, replay), metrics = jax.lax.scan(one, (agent_state, replay),
                                                      jax.random.split(key, config.updates_per_iteration))
        return agent_state, replay, jax.tree.map(jnp.mean, metrics)

    def iteration(runner: RunnerState, pool):
        runner, (transitions, stats) = jax.lax.scan(lambda r, _: env_step(r, pool), runner, None,
                                                    length=config.rollout_length)
        replay = buffer.add(runner.replay, transitions)
        key, k_update = jax.random.split(runner.key)
        ready = (buffer.num_items(replay) >= config.learning_starts) & buffer.can_sample(replay, seq)
        args = (runner.agent, replay, runner.env_steps, k_update)
        metric_shapes = jax.eval_shape(updates, *args)[2]

        def skip(agent_state, replay, env_steps, key):
            return agent_state, replay, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), metric_shapes)

        agent_state, replay, metrics = jax.lax.cond(ready, updates, skip, *args)
        runner = runner.replace(agent=agent_state, replay=replay, key=key)
        stats = jax.tree.map(jnp.sum, stats)
        return runner, {"losses": metrics, "updated": ready, **stats}

    def evaluate(agent_state, eval_states):
        num = jax.tree.leaves(eval_states)[0].shape[0]

        def step(c, _):
            state, carry, first, alive, ret, length = c
            action, carry = agent.act(agent_state, carry, state.obs, first, jax.random.PRNGKey(0), True)
            nxt = vstep(state, action)
            alive_f = alive.astype(jnp.float32)
            ret = ret + alive_f * nxt.reward
            length = length + alive_f
            out = (alive_f * nxt.done * nxt.info["success"], alive_f * nxt.done * nxt.info["collision"])
            alive = alive & (nxt.done == 0)
            return (nxt, carry, jnp.zeros((num,), bool), alive, ret, length), out

        init = (eval_states, agent.initial_carry(num), jnp.ones((num,), bool), jnp.ones((num,), bool),
                jnp.zeros((num,)), jnp.zeros((num,)))
        (_, _, _, _, ret, length), (succ, coll) = jax.lax.scan(step, init, None, length=env.max_episode_steps)
        return {"eval_return": jnp.mean(ret), "eval_success": jnp.mean(jnp.sum(succ, 0)),
                "eval_collision": jnp.mean(jnp.sum(coll, 0)), "eval_length": jnp.mean(length)}

    def chunk(runner: RunnerState, pool, eval_states):
        runner, per_iter = jax.lax.scan(lambda r, _: iteration(r, pool), runner, None,
                                        length=config.iterations_per_eval)
        return runner, {"iterations": per_iter, "eval": evaluate(runner.agent, eval_states)}

    return init, chunk


def make_pools(config: TrainConfig, env, key: jax.Array, chunk_size: int = 4096):
    """Start states of the training scene pool and of the held-out evaluation scenes.

    Both come from the env's one compiled sampler (``envs.batch``) over fixed-size
    chunks of keys, so scene generation compiles once per process whatever the sizes,
    seeds or algorithms.
    """
    k_pool, k_eval = jax.random.split(key)
    keys = jnp.concatenate([jax.random.split(k_pool, config.scene_pool),
                            jax.random.split(k_eval, config.eval_episodes)])
    _, states = env_batch.sample_states(env, keys, chunk_size)
    pool = jax.tree.map(lambda x: x[:config.scene_pool], states)
    eval_states = jax.tree.map(lambda x: x[config.scene_pool:], states)
    return pool, eval_states


def _initial(config: TrainConfig, env, init_runner, seed_key: jax.Array):
    """(runner state, (pool, eval states)) of one run from its seed's key."""
    pool, eval_states = make_pools(config, env, jax.random.fold_in(seed_key, 1))
    return init_runner(jax.random.fold_in(seed_key, 2), pool), (pool, eval_states)


def make_train(config: TrainConfig):
    """The whole run as pure functions: ``init(seed_key) -> (state, pools)``, ``run(state, pools) -> (state, metrics)``.

    ``run`` is one ``lax.scan`` over the evaluation chunks; ``jax.jit(run)`` compiles
    the entire training run, and ``jax.vmap`` over stacked states trains several seeds
    at once. ``init(jax.random.PRNGKey(config.seed))`` starts the same run as ``train``.
    """
    env = make_env(config.env, **config.env_overrides)
    agent = make_agent(config, env)
    init_runner, chunk = make_chunk(config, env, agent)

    def init(seed_key):
        return _initial(config, env, init_runner, seed_key)

    def run(state, pools):
        pool, eval_states = pools
        return jax.lax.scan(lambda s, _: chunk(s, pool, eval_states), state, None, length=config.num_evals)

    return init, run


# ----- the host loop ---------------------------------------------------------------
def _row(config: TrainConfig, out, env_steps: int, wall: float, chunk_seconds: float, seed_axis: bool):
    """Host-side metrics of one chunk (means over seeds when ``seed_axis``)."""
    out = jax.tree.map(np.asarray, out)
    it = out["iterations"]
    runs = np.size(it["updated"]) // config.iterations_per_eval
    episodes = np.sum(it["episodes"])
    updates = float(np.sum(it["updated"])) / runs * config.updates_per_iteration
    row = {"env_steps": env_steps, "wall_time": wall,
           "steps_per_second": config.steps_per_eval / chunk_seconds,
           "updates_per_second": updates / chunk_seconds,
           "train_episodes": int(episodes),
           "train_return": float(np.sum(it["return_sum"]) / episodes) if episodes else float("nan"),
           "train_success": float(np.sum(it["success_sum"]) / episodes) if episodes else float("nan"),
           "train_collision": float(np.sum(it["collision_sum"]) / episodes) if episodes else float("nan")}
    for k, v in out["eval"].items():
        row[k] = float(np.mean(v))
    for k, v in it["losses"].items():
        row[k] = float(np.nanmean(v)) if np.any(~np.isnan(v)) else float("nan")
    if seed_axis:
        row["per_seed"] = {k: np.asarray(v).tolist() for k, v in out["eval"].items()}
    return row


def _first_bad_iteration(losses: Mapping[str, np.ndarray], updated: np.ndarray) -> int | None:
    """Index of the first iteration whose losses are NaN or infinite (skipped iterations hold NaN)."""
    bad = np.zeros(updated.shape, bool)
    for v in losses.values():
        bad |= ~np.isfinite(v) & updated
    if not bad.any():
        return None
    if bad.ndim > 1:  # (seeds, iterations)
        bad = bad.any(axis=0)
    return int(np.argmax(bad))


def default_progress(total: int) -> Callable[[dict], None]:
    """A tqdm bar when interactive, else one line per evaluation."""
    if sys.stderr.isatty() or "ipykernel" in sys.modules:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True)

        def update(row):
            bar.update(row["env_steps"] - bar.n)
            bar.set_postfix(success=f"{row['eval_success']:.2f}", ret=f"{row['eval_return']:.2f}",
                            sps=f"{row['steps_per_second']:.3g}")
            if row["env_steps"] >= total:
                bar.close()
        return update

    def line(row):
        print(f"steps {row['env_steps']:>10d}  t {row['wall_time']:7.1f}s  eval success {row['eval_success']:.3f}  "
              f"collision {row['eval_collision']:.3f}  return {row['eval_return']:8.3f}  "
              f"{row['steps_per_second']:.3g} steps/s", flush=True)
    return line


class _Checkpoints:
    """Orbax checkpoints of the runner state plus the metrics history and the config."""

    def __init__(self, directory: str, config: TrainConfig):
        import orbax.checkpoint as ocp
        self._ocp = ocp
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True))
        self.config = config.to_dict()

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state, history: list[dict]):
        ocp = self._ocp
        meta = {"config": self.config, "history": history}
        self.manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                        meta=ocp.args.JsonSave(meta)))
        self.manager.wait_until_finished()

    def restore(self, step: int, abstract_state):
        ocp = self._ocp
        out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state),
                                                                 meta=ocp.args.JsonRestore()))
        if _jsonable(out["meta"]["config"]) != _jsonable(self.config):
            raise ConfigError(f"checkpoint_dir {self.directory} holds a run with a different config; "
                              f"use a new directory or resume=False")
        return out["state"], out["meta"]["history"]

    def clear(self):
        for step in self.manager.all_steps():
            self.manager.delete(step)


def _run(config: TrainConfig, seeds: Sequence[int] | None, progress_fn, resume: bool):
    env = make_env(config.env, **config.env_overrides)
    agent = make_agent(config, env)
    check_memory(config, env, agent, runs=len(seeds) if seeds is not None else 1)
    init_runner, chunk = make_chunk(config, env, agent)
    batched = seeds is not None
    seed_list = list(seeds) if batched else [config.seed]
    init_jit = jax.jit(init_runner)
    starts = [_initial(config, env, init_jit, jax.random.PRNGKey(s)) for s in seed_list]
    if batched:
        runner, (pool, eval_states) = jax.tree.map(lambda *xs: jnp.stack(xs), *starts)
        chunk_fn = jax.jit(jax.vmap(chunk), donate_argnums=0)
    else:
        runner, (pool, eval_states) = starts[0]
        chunk_fn = jax.jit(chunk, donate_argnums=0)

    ckpt = _Checkpoints(config.checkpoint_dir, config) if config.checkpoint_dir else None
    history: list[dict] = []
    start = 0
    if ckpt is not None:
        latest = ckpt.latest()
        if resume and latest is not None:
            runner, history = ckpt.restore(latest, jax.tree.map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), runner))
            start = latest
        elif latest is not None:
            ckpt.clear()
    if progress_fn is None:
        progress_fn = default_progress(config.num_evals * config.steps_per_eval)
    wall0 = time.perf_counter() - (history[-1]["wall_time"] if history else 0.0)
    for i in range(start, config.num_evals):
        t0 = time.perf_counter()
        runner, out = chunk_fn(runner, pool, eval_states)
        out = jax.device_get(out)
        dt = time.perf_counter() - t0
        env_steps = (i + 1) * config.steps_per_eval
        losses = {k: np.asarray(v) for k, v in out["iterations"]["losses"].items()}
        bad = _first_bad_iteration(losses, np.asarray(out["iterations"]["updated"]))
        if bad is not None:
            step = i * config.steps_per_eval + (bad + 1) * config.steps_per_iteration
            kept = ckpt.latest() if ckpt else None
            raise TrainingDiverged(
                f"a loss became NaN or infinite in the updates after environment step {step} "
                f"(evaluation chunk {i}); " + (f"the last good checkpoint is step {kept} in {ckpt.directory}"
                                                if kept is not None else "no checkpoint was kept"),
                step=step, checkpoint_step=kept)
        row = _row(config, out, env_steps, time.perf_counter() - wall0, dt, batched)
        history.append(row)
        if ckpt is not None:
            ckpt.save(i + 1, runner, history)
        if progress_fn(row) is True:
            break
    return env, agent, runner, history, chunk_fn


def _policy_fn(agent: agents.Agent, params):
    apply = jax.jit(agent.policy)

    def policy(obs, carry=None, first=None):
        obs = jnp.asarray(obs)
        squeeze = obs.ndim == 1
        obs = obs[None] if squeeze else obs
        n = obs.shape[0]
        carry = agent.policy_carry(n) if carry is None else carry
        first = jnp.zeros((n,), bool) if first is None else jnp.asarray(first, bool).reshape(n)
        action, carry = apply(params, carry, obs, first)
        return (action[0] if squeeze else action), carry
    return policy


def train(config: TrainConfig | None = None, progress_fn: Callable[[dict], None] | None = None,
          resume: bool = False) -> TrainResult:
    """Trains one run; see the module docstring for its structure.

    Args:
      config: the run (default: ``preset("lstm_sac", "citrus_a")``).
      progress_fn: called with the metrics dict after every evaluation (default: a
        progress bar when interactive, else a line per evaluation); returning True
        stops the run there (e.g. once ``row["eval_success"] >= 0.95``).
      resume: continue from the latest checkpoint in ``config.checkpoint_dir`` (a run
        with the same config); otherwise an existing checkpoint there is replaced.

    Raises:
      ConfigError: a config that cannot run (checked before anything is allocated).
      TrainingDiverged: a loss became NaN or infinite (the last good checkpoint is kept).
    """
    config = preset() if config is None else config
    _, agent, runner, history, _ = _run(config, None, progress_fn, resume)
    params = agent.policy_params(runner.agent)
    return TrainResult(config=config, params=params, agent_state=runner.agent,
                       policy=_policy_fn(agent, params), metrics=history)


def train_many(config: TrainConfig, seeds: Sequence[int], progress_fn: Callable[[dict], None] | None = None,
               resume: bool = False) -> list[TrainResult]:
    """Trains one run per seed at once (``vmap`` over the whole run on one device).

    Each seed's run equals ``train(replace(config, seed=s))`` up to floating-point
    reassociation. The metrics rows hold means over seeds and ``per_seed`` values.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("seeds must list at least one seed")
    for s in seeds:
        check_int_range("seeds[i]", s, 0, 2 ** 31 - 1)
    _, agent, runner, history, _ = _run(config, seeds, progress_fn, resume)
    results = []
    for i, s in enumerate(seeds):
        agent_state = jax.tree.map(lambda x: x[i], runner.agent)
        params = agent.policy_params(agent_state)
        rows = [{**{k: v for k, v in row.items() if k != "per_seed"},
                 **{k: v[i] for k, v in row.get("per_seed", {}).items()}} for row in history]
        results.append(TrainResult(config=dataclasses.replace(config, seed=s), params=params,
                                   agent_state=agent_state, policy=_policy_fn(agent, params), metrics=rows))
    return results


def save_history(result: TrainResult, path: str) -> None:
    """Writes the config and metrics history as JSON."""
    with open(path, "w") as f:
        json.dump({"config": result.config.to_dict(), "metrics": result.metrics}, f, indent=1)
