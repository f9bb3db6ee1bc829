"""A training run's settings: ``TrainConfig`` (validated, frozen) and the tuned ``preset``s.

Update-to-data ratio: ``update_to_data`` is the number of transitions the updates
consume per transition collected; an iteration collects ``num_envs * rollout_length``
transitions and runs ``round(update_to_data * num_envs * rollout_length /
(batch_size * (sequence_length - burn_in)))`` updates (at least one).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from mjx_picker import agents
from mjx_picker._validate import ConfigError, check_choice, check_int_range, check_range, coerce_fields
from mjx_picker.agents.base import LearnerConfig
from mjx_picker.config_utils import apply_overrides, merge_nested
from mjx_picker.envs.picking import relabels_goals
from mjx_picker.envs.registry import env_config
from mjx_picker.replay import BufferConfig

ALGORITHMS = tuple(agents.MAKERS)
# How a picking run uses the APF (see ``preset``): the papers' method, or our extension.
MODES = ("paper", "residual")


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
        coerce_fields(self, "per.")
        check_range("per.alpha", self.alpha, 0.0, 1.0)
        check_range("per.beta0", self.beta0, 0.0, 1.0)
        check_int_range("per.beta_steps", self.beta_steps, 0, 2 ** 31 - 1)
        check_range("per.eps", self.eps, 0.0, 1.0, low_inclusive=False)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run (validated on construction; see ``preset`` for tuned values).

    Values are read as their fields' types (``"false"`` as False, ``"1e-3"`` as 0.001, a
    list as a tuple; see ``_validate.coerce_fields``); ``env`` and ``env_overrides`` are
    checked against the environment's config at construction.

    Attributes:
      algorithm: "sac", "lstm_sac", "ddpg", "lstm_ddpg" or "dqn".
      env: a name from ``mjx_picker.list_envs(probes=True)``.
      env_overrides: fields of the environment's config to override (nested dicts or dotted keys).
      learner: the learner's hyper-parameters.
      num_envs: environments stepped in parallel.
      total_steps: environment steps of the run (all environments together), rounded up to
        whole evaluation chunks (``trained_steps``).
      rollout_length: steps per environment between rounds of updates.
      batch_size: windows (transitions for MLP agents) per gradient update.
      update_to_data: transitions consumed by updates per transition collected.
      buffer_size: replay capacity in transitions.
      learning_starts: transitions collected before the first update.
      eval_interval: environment steps between evaluations (rounded to whole iterations).
      eval_episodes: held-out scenes per evaluation.
      eval_at_start: evaluate the initial policy before any training, as the first
        metrics row (``env_steps`` 0, evaluation keys only), so that every learning
        curve starts where learning starts. The rows after it are one per evaluation
        chunk (``num_evals``).
      scene_pool: pre-sampled scenes episodes restart from.
      seed: the run's random seed.
      checkpoint_dir: where a checkpoint is written at every evaluation (None: no
        checkpoints); see ``training.checkpoints``. Not compared on resume: the same
        run may be resumed from a relative path or after a move.
      prioritized: sample windows by TD-error priority (``per``) instead of uniformly.
      per: the prioritised replay's settings.
      mode: which comparison the run belongs to, recorded in every result: ``"paper"``
        (the papers' method: APF in the reward only, no prior observed or added to the
        action), ``"residual"`` (ours: the APF prior observed, and on the citrus trees the
        action added to it), or None (probes, custom configs). A mode that contradicts
        ``env_overrides`` is refused.
      devices: data parallelism over a 1-D ``("data",)`` device mesh: None (one device,
        no mesh), an int (the first that many devices) or ``"all"`` (every device; on
        several hosts, every host's). Environments, their replay and the batch are split
        evenly over the devices (``num_envs``, ``batch_size`` and ``eval_episodes`` must
        divide by the count), gradients averaged over them; see ``mjx_picker.parallel``.
        Not compared on resume: a run may continue on another device count.
      her_ratio: hindsight goals: the fraction of sampled windows relabelled with a goal
        their own episode reached later (HER's "future" strategy; see
        ``loop.make_relabel``). 0 (the default) relabels nothing. Needs an MLP agent and
        a picking env whose observation holds everything goal-dependent (no APF prior
        observed or added to the action: ``paper`` mode).
      keep_best: return the policy of the run's best training-time evaluation (the
        highest ``eval_success`` on its ``eval_episodes`` scenes, the later one on ties,
        the step-0 evaluation included) instead of the last; per seed in ``train_many``.
        Held-out queries (``evaluate``) never enter the choice. The learner state
        (``agent_state``) is still the last. One device, no checkpoints (``load`` would
        give the last policy).
      demonstrations: a file of scenes of ``env`` with a free joint path each
        (``planners.save_certified``; e.g. ``planners.demonstration_set``), or None.
      demo_fraction: the share of the training envs that follow ``demonstrations``
        instead of the policy (``training.demonstrations``), in [0, 1); at least one env
        of each kind. 0 (the default) without demonstrations. Continuous actions only.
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
    eval_at_start: bool = True
    scene_pool: int = 1024
    seed: int = 0
    checkpoint_dir: str | None = None
    prioritized: bool = False
    per: PERConfig = PERConfig()
    mode: str | None = None
    devices: int | str | None = None
    her_ratio: float = 0.0
    keep_best: bool = False
    demonstrations: str | None = None
    demo_fraction: float = 0.0

    def __post_init__(self):
        coerce_fields(self)
        check_choice("algorithm", self.algorithm, ALGORITHMS)
        env = self._check_env()
        _check_mode(self, env)
        check_range("her_ratio", self.her_ratio, 0.0, 1.0)
        if self.keep_best and self.checkpoint_dir is not None:
            raise ConfigError("keep_best needs checkpoint_dir=None (a checkpoint holds the last policy, not the "
                              f"best), got checkpoint_dir={self.checkpoint_dir!r}")
        if self.keep_best and self.devices is not None:
            raise ConfigError(f"keep_best needs devices=None (one device, no mesh), got devices={self.devices!r}")
        if self.her_ratio:
            _check_her(self, env)
        check_range("demo_fraction", self.demo_fraction, 0.0, 1.0, high_inclusive=False)
        if self.demo_fraction or self.demonstrations is not None:
            _check_demonstrations(self)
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
        if isinstance(self.devices, str) and self.devices.strip().isdigit():
            object.__setattr__(self, "devices", int(self.devices))
        if isinstance(self.devices, str) and self.devices != "all":
            raise ConfigError(f"devices must be None, a positive integer or 'all', got {self.devices!r}")
        if isinstance(self.devices, int):
            check_int_range("devices", self.devices, 1, 2 ** 16)
            self.check_shards(self.devices)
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
        window = self.learner.window_length
        if rows < window + self.rollout_length:
            raise ConfigError(
                f"buffer_size must hold at least (window + rollout_length) = {window + self.rollout_length} "
                f"steps of each of the {self.num_envs} environments (window = sequence_length, or n_step for "
                f"MLP agents), i.e. >= {(window + self.rollout_length) * self.num_envs}, got {self.buffer_size}")
        if self.batch_size > self.buffer_size:
            raise ConfigError(f"batch_size must be <= buffer_size ({self.buffer_size}), got {self.batch_size}")
        if self.learning_starts > rows * self.num_envs:
            raise ConfigError(f"learning_starts must be <= buffer_size ({rows * self.num_envs}), "
                              f"got {self.learning_starts}")

    def _check_env(self):
        """The env config of the name and its overrides (checked now, not at the first step)."""
        try:
            base = env_config(self.env)
        except ConfigError as err:
            raise ConfigError(f"env: {err}") from None
        try:
            return apply_overrides(base, self.env_overrides)
        except ConfigError as err:
            raise ConfigError(f"env_overrides of {self.env!r}: {err}") from None

    def check_shards(self, count: int) -> None:
        """Raises ConfigError unless the run splits evenly over ``count`` devices."""
        for name in ("num_envs", "batch_size", "eval_episodes"):
            value = getattr(self, name)
            if value % count:
                raise ConfigError(f"{name} must be divisible by the number of devices ({count}, "
                                  f"devices={self.devices!r}), got {value}")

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
    def trained_steps(self) -> int:
        """Environment steps the run takes: ``total_steps`` rounded up to whole evaluation chunks."""
        return self.num_evals * self.steps_per_eval

    @property
    def updates_per_iteration(self) -> int:
        per_update = self.batch_size * (self.learner.sequence_length - self.learner.burn_in)
        return max(1, round(self.update_to_data * self.steps_per_iteration / per_update))

    @property
    def buffer_config(self) -> BufferConfig:
        """The replay buffer's settings."""
        return BufferConfig(capacity=self.buffer_rows, batch_size=self.batch_size,
                            sequence_length=self.learner.window_length, prioritized=self.prioritized,
                            alpha=self.per.alpha, eps=self.per.eps)

    @property
    def beta_steps(self) -> int:
        """Environment steps over which the importance exponent reaches 1."""
        return self.per.beta_steps or self.trained_steps

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_overrides"] = _jsonable(dict(self.env_overrides))
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        """The config ``to_dict`` wrote (JSON lists become the tuples the fields hold)."""
        d = dict(d)
        learner = dict(d.pop("learner", {}))
        for name in ("hidden", "critic_hidden"):
            if name in learner:
                learner[name] = tuple(learner[name])
        per = PERConfig(**d.pop("per", {}))
        return cls(**d, learner=LearnerConfig(**learner), per=per)


def _check_her(config: TrainConfig, env) -> None:
    """Raises ConfigError unless the run's steps can be relabelled with other goals."""
    if config.algorithm in agents.RECURRENT:
        raise ConfigError(f"her_ratio must be 0 for algorithm {config.algorithm!r}: a stored LSTM carry saw "
                          f"the episode's own goal (use sac, ddpg or dqn), got {config.her_ratio}")
    if not hasattr(env, "observe_prior"):
        raise ConfigError(f"her_ratio must be 0 on env {config.env!r}: its observation holds no goal to "
                          f"relabel, got {config.her_ratio}")
    if not relabels_goals(env):
        raise ConfigError(f"her_ratio must be 0 with the APF prior observed or added to the action "
                          f"(observe_prior={env.observe_prior}, reward.apf={env.reward.apf!r}; the prior "
                          f"depends on the goal): use mode='paper', got {config.her_ratio}")


def _check_demonstrations(config: TrainConfig) -> None:
    """Raises ConfigError unless ``demonstrations`` and ``demo_fraction`` go together on a
    continuous picking env (the file itself is read when the run is built)."""
    if config.demonstrations is None:
        raise ConfigError(f"demo_fraction must be 0 without demonstrations (a file of paths), "
                          f"got {config.demo_fraction}")
    if not config.demo_fraction:
        raise ConfigError(f"demo_fraction must be in (0, 1) with demonstrations={config.demonstrations!r}, got 0")
    if config.env.startswith("probe_") or config.algorithm in agents.DISCRETE or config.env.endswith("_discrete"):
        raise ConfigError(f"demonstrations must be None for algorithm {config.algorithm!r} on env {config.env!r}: "
                          f"paths are followed with continuous joint steps on a picking env")
    demo = round(config.demo_fraction * config.num_envs)
    if not 1 <= demo < config.num_envs:
        raise ConfigError(f"demo_fraction must leave at least one env of each kind: {config.demo_fraction} of "
                          f"num_envs={config.num_envs} is {demo} demonstration envs")


def _check_mode(config: TrainConfig, env_cfg) -> None:
    if config.mode is None:
        return
    check_choice("mode", config.mode, MODES)
    if config.env.startswith("probe_"):
        raise ConfigError(f"mode must be None on the probe env {config.env!r} (it has no APF), got {config.mode!r}")
    observed, apf = env_cfg.observe_prior, env_cfg.reward.apf
    if config.mode == "paper" and (observed or apf == "reward+prior"):
        raise ConfigError(f"mode='paper' runs the papers' method (APF in the reward only), but env_overrides "
                          f"set observe_prior={observed}, reward.apf={apf!r}; use mode='residual' or mode=None")
    if config.mode == "residual" and not observed:
        raise ConfigError("mode='residual' observes the APF prior, but env_overrides set observe_prior=False; "
                          "use mode='paper' or mode=None")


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
    # windows cost about what 64 do (482 vs 484 updates/s on an H100); _LSTM_RUN takes 1,024.
    "lstm_sac": dict(learner=dict(hidden=(256,), **_LSTM, **_SAC_ALPHA)),
    "ddpg": dict(learner=dict(hidden=(256, 256), actor_lr=1e-4, critic_lr=1e-3)),
    "lstm_ddpg": dict(learner=dict(hidden=(256,), actor_lr=1e-4, critic_lr=1e-3, **_LSTM)),
    # DQN: epsilon decays over 1,500 updates (the default full run makes ~3,900, a 150k-step
    # CPU run with 64 envs ~2,300); 20,000 left it exploring to the end of either.
    "dqn": dict(learner=dict(hidden=(256, 256), critic_lr=1e-4, epsilon_decay_updates=1_500)),
}
# The massively parallel off-policy recipe (the defaults of every picking preset): many
# environments, large batches and several updates per vectorised step. Measured on one
# H100 in paper mode (single seeds, training-time evaluation on 256 held-out scenes), SAC
# on citrus_a went from 4 % success at 256 envs, batch 256 and 1 update per 4 iterations
# to 96.5 % at these sizes in 74 s. 20 evaluations per run; ``update_to_data`` is 8
# updates of 16,384 transitions per 4,096 collected (MLP) and 4 updates of 1,024 windows
# (12 trained steps each) per 2,048 collected (LSTM). These sizes are for one GPU; on a
# CPU use ``CPU_RUN`` (or smaller).
_MLP_RUN = dict(num_envs=4096, batch_size=16384, update_to_data=32.0, total_steps=13_107_200,
                eval_interval=655_360, eval_episodes=256, scene_pool=4096)
_LSTM_RUN = dict(num_envs=2048, batch_size=1024, update_to_data=24.0, total_steps=6_553_600,
                 eval_interval=327_680, eval_episodes=256, scene_pool=4096)
# LSTM-SAC in paper mode on top of _LSTM_RUN: twice the environments and twice the windows an
# update (the same 4 updates an iteration, update_to_data and 6.6M env steps), a critic with
# LayerNorm and observations normalised by their running statistics. Measured on one H100
# (benchmarks/results/paper_a_gpu/learning_normalised, 5 seeds, 200 held-out queries a tree,
# each seed's last policy): 99.6 / 97.0 / 97.2 % on citrus_a / b / c, against 95.3 / 91.1 /
# 88.6 % at _LSTM_RUN alone. Residual mode keeps _LSTM_RUN (measured there at 99.5 % on
# citrus_a); the other learners were not measured with these settings.
_PAPER_MODE = {"lstm_sac": dict(num_envs=4096, batch_size=2048,
                                learner=dict(critic_layer_norm=True, normalize_observations=True))}
# A run sized for 2 CPU cores (minutes): what ``mjx-picker train --quick`` and the notebooks run.
# One update of 256 per iteration of 64 envs, as the presets were before the recipe.
CPU_RUN = dict(num_envs=64, total_steps=30_000, eval_interval=10_000, learning_starts=2_000, batch_size=256,
               update_to_data=4.0, buffer_size=100_000, scene_pool=256, eval_episodes=64)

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


def preset(algorithm: str = "lstm_sac", env: str | None = None, mode: str | None = None,
           **overrides) -> TrainConfig:
    """The tuned config of ``algorithm`` on ``env`` in ``mode``, with fields overridden by keyword.

    ``algorithm`` may also be ``"per_ddpg"``: DDPG with prioritised replay, paper B's
    method, on paper B's ``grid_ur10`` unless ``env`` says otherwise. ``env`` defaults
    to ``citrus_a`` for the other algorithms.

    ``mode`` (picking envs; default ``"paper"``):

    - ``"paper"``: the papers' method. The APF enters the reward only; nothing about the
      prior is observed or added to the action; the actor starts at normal scale.
    - ``"residual"``: our extension. The APF joint-space prior is observed, and on the
      citrus trees the continuous learners' action is added to it (``reward.apf =
      "reward+prior"``, ``prior_weight = 1``, ``learner.actor_final_scale = 0.01``), so
      learning starts from the hand-written controller. Report it as its own rows.

    Sizes are the GPU recipe (``_MLP_RUN`` / ``_LSTM_RUN``: thousands of envs, large
    batches, several updates per step; LSTM-SAC in paper mode adds ``_PAPER_MODE``'s twice
    the envs and windows, LayerNorm critic and observation normalisation); pass
    ``**CPU_RUN`` for a CPU-sized run. Probe
    envs have their own small sizes and no mode.

    ``env_overrides`` given here are merged (nested mappings key by key) into the
    preset's.

    Example: ``preset("sac", "citrus_b", mode="residual", **CPU_RUN, learner={"critic_lr": 1e-3})``.
    """
    if algorithm in PRESET_ALIASES:
        base, extra, default_env = PRESET_ALIASES[algorithm]
        return preset(base, env or default_env, mode, **{**extra, **overrides})
    env = env or "citrus_a"
    check_choice("algorithm", algorithm, ALGORITHMS + tuple(PRESET_ALIASES))
    fields = {"algorithm": algorithm, "env": env}
    if env.startswith("probe_"):
        if mode is not None:
            raise ConfigError(f"mode must be None on the probe env {env!r} (it has no APF), got {mode!r}")
        learner = dict(_PROBE_LEARNER, **(_PROBE_LSTM if algorithm in agents.RECURRENT else {}))
        fields.update(_PROBE_PRESET, learner=LearnerConfig(**learner))
        if env.startswith("probe_memory") or env.startswith("probe_credit"):
            fields["learner"] = dataclasses.replace(fields["learner"], gamma=0.9)
    else:
        mode = "paper" if mode is None else mode
        check_choice("mode", mode, MODES)
        spec = dict(_LSTM_RUN if algorithm in agents.RECURRENT else _MLP_RUN, **_PRESETS[algorithm])
        fields["mode"] = mode
        if mode == "paper" and algorithm in _PAPER_MODE:
            spec = merge_nested(spec, _PAPER_MODE[algorithm])
        if mode == "residual":
            # See README "Presets" for the measurements behind the residual settings.
            action = env.startswith("citrus") and algorithm in _RESIDUAL_ALGORITHMS
            fields["env_overrides"] = dict(_PRIOR_ACTION if action else _PRIOR_OBSERVED)
            if action:
                spec["learner"] = {**spec["learner"], "actor_final_scale": _RESIDUAL_ACTOR_SCALE}
        fields["learner"] = LearnerConfig(**spec.pop("learner"))
        fields.update(spec)
    config = TrainConfig(**fields)
    if "env_overrides" in overrides:  # merged into the preset's, not replacing them
        overrides = {**overrides, "env_overrides": merge_nested(config.env_overrides, overrides["env_overrides"])}
    return apply_overrides(config, overrides)
