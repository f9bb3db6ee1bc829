"""What every learner shares: its config, the stored transition, the agent interface.

An ``Agent`` is a bundle of pure functions over an explicit state pytree (no
classes holding arrays): ``init(key) -> state``, ``act(state, carry, obs, first,
key, deterministic) -> (action, carry)`` (the rollout carry: every encoder's),
``policy(params, carry, obs, first) -> (action, carry)`` (deterministic, the actor's
carry only, usable without the learner) and ``update(state, batch, weights, key) ->
(state, metrics, priorities)``. Agents know nothing of environments: they see
observation and action sizes, and batches of ``Transition`` windows.

Batches are windows of ``sequence_length`` consecutive transitions of one
environment, leaves ``(B, L, ...)`` as the replay returns them; the MLP agents use
``L = 1``. The LSTM agents follow R2D2 (Kapturowski et al., 2019): actor and critics
run ``burn_in`` steps under ``stop_gradient`` before the steps that carry a
loss, and the reset mask (``first``) zeroes the carry at episode starts inside the
window. Each window starts from the encoder carries stored at rollout time, for the
actor and for every critic: the critic encoders see observations only, so ``act``
advances them for one LSTM step each, and a window that starts mid-episode still
knows what the episode showed before it (a zero start would blind the critic to a
goal shown earlier, which is what the memory probe tests). Target networks start from
the online networks' stored carries, as in R2D2; burn-in absorbs the mismatch and the
staleness of carries stored by older parameters.

Next-observation features are exact: ``Encoder.step(carry_after[t], next_obs[t])``
continues the carry that consumed ``obs[t]`` with the true next observation of the
same episode, also where the episode ended at ``t`` (time-limit bootstraps).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_picker._validate import ConfigError, check_int_range, check_range, coerce_fields
from mjx_picker.agents.networks import Actor, Critic, zero_carry


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Hyper-parameters of the learners (fields a family does not use are ignored).

    Attributes:
      hidden: hidden layer sizes of every MLP head (the actor's; the critic's too unless
        ``critic_hidden`` is given).
      critic_hidden: hidden layer sizes of the critic (Q-network) head; ``()`` = ``hidden``.
      critic_layer_norm: LayerNorm after every hidden layer of the critic head.
      lstm_size: LSTM width of actor and critic encoders (0 = MLP agent).
      sequence_length: transitions per training window (1 for MLP agents).
      burn_in: leading steps of a window that only warm the LSTM carry.
      lstm_unroll: LSTM time steps per iteration of the scan over a window (actor and
        critics alike; ``jax.lax.scan(unroll=...)``). The same numbers for any value, a
        different program: fewer loop iterations, a longer body. 1 = a loop of
        ``sequence_length`` iterations; ``sequence_length`` = no loop.
      actor_lr, critic_lr, alpha_lr: Adam learning rates (DQN uses critic_lr).
      gamma: discount.
      n_step: MLP agents: bootstrap after up to ``n_step`` rewards (windows of ``n_step``
        transitions from the replay); the sum stops at an episode's end, with no bootstrap
        after a termination and a bootstrap from the last observation after a time limit.
        1 = one-step targets. LSTM agents train on their own windows and need 1.
      tau: Polyak rate of the target networks.
      grad_clip: global gradient-norm clip (0 = none).
      init_alpha: SAC's initial entropy temperature.
      target_entropy_scale: SAC's target entropy is ``-scale * action_size``.
      exploration_noise: DDPG's Gaussian action noise (std, actions in [-1, 1]).
      twin_critics: DDPG with clipped double Q (TD3, Fujimoto et al., 2018): two critics,
        each trained on the target ``r + gamma min_j Q'_j(s', a')``, the actor on the
        first. SAC always has two; DQN is double DQN.
      target_noise, target_noise_clip: DDPG's target policy smoothing (TD3): the target
        action is ``clip(mu'(s') + clip(N(0, target_noise^2), -clip, clip), -1, 1)``;
        0 = none.
      epsilon_start, epsilon_end, epsilon_decay_updates: DQN's linear epsilon schedule,
        over gradient updates (epsilon_start until learning starts).
      priority_eta: sequence priority ``eta * max + (1 - eta) * mean`` of |TD| (R2D2).
      normalize_observations: feed the networks observations normalised by their running
        mean and variance, kept in the learner state (``agents.normalization``).
      actor_final_scale: multiplies the initial weights of the actor's output layer. A
        small value starts the policy near zero, which is what a residual policy (one
        whose action is added to a prior, as with the APF action prior) wants.
    """

    hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = ()
    critic_layer_norm: bool = False
    lstm_size: int = 0
    sequence_length: int = 1
    burn_in: int = 0
    lstm_unroll: int = 1
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    n_step: int = 1
    tau: float = 0.005
    grad_clip: float = 0.0
    init_alpha: float = 1.0
    target_entropy_scale: float = 1.0
    exploration_noise: float = 0.1
    twin_critics: bool = False
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_updates: int = 10_000
    priority_eta: float = 0.9
    actor_final_scale: float = 1.0
    normalize_observations: bool = False

    def __post_init__(self):
        # Messages say "learner.<field>", the name a TrainConfig override uses.
        coerce_fields(self, "learner.")
        if not self.hidden:
            raise ConfigError("learner.hidden must list at least one layer size, got ()")
        for i, h in enumerate(self.hidden):
            check_int_range(f"learner.hidden[{i}]", h, 1, 65_536)
        for i, h in enumerate(self.critic_hidden):
            check_int_range(f"learner.critic_hidden[{i}]", h, 1, 65_536)
        check_int_range("learner.lstm_size", self.lstm_size, 0, 8192)
        check_int_range("learner.sequence_length", self.sequence_length, 1, 4096)
        check_int_range("learner.burn_in", self.burn_in, 0, 4095)
        check_int_range("learner.lstm_unroll", self.lstm_unroll, 1, self.sequence_length)
        if self.burn_in >= self.sequence_length:
            raise ConfigError(f"learner.burn_in must be < learner.sequence_length ({self.sequence_length}), "
                              f"got {self.burn_in}")
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            check_range(f"learner.{name}", getattr(self, name), 0.0, 1.0, low_inclusive=False)
        check_range("learner.gamma", self.gamma, 0.0, 1.0, high_inclusive=False)
        check_int_range("learner.n_step", self.n_step, 1, 256)
        if self.n_step > 1 and self.lstm_size:
            raise ConfigError(f"learner.n_step must be 1 for the LSTM agents (lstm_size={self.lstm_size}), "
                              f"got {self.n_step}")
        check_range("learner.tau", self.tau, 0.0, 1.0, low_inclusive=False)
        check_range("learner.grad_clip", self.grad_clip, 0.0, 1e6)
        check_range("learner.init_alpha", self.init_alpha, 0.0, 1e3, low_inclusive=False)
        check_range("learner.target_entropy_scale", self.target_entropy_scale, -10.0, 10.0)
        check_range("learner.exploration_noise", self.exploration_noise, 0.0, 2.0)
        check_range("learner.target_noise", self.target_noise, 0.0, 2.0)
        check_range("learner.target_noise_clip", self.target_noise_clip, 0.0, 2.0, low_inclusive=False)
        check_range("learner.epsilon_start", self.epsilon_start, 0.0, 1.0)
        check_range("learner.epsilon_end", self.epsilon_end, 0.0, 1.0)
        check_int_range("learner.epsilon_decay_updates", self.epsilon_decay_updates, 1, 10**12)
        check_range("learner.priority_eta", self.priority_eta, 0.0, 1.0)
        check_range("learner.actor_final_scale", self.actor_final_scale, 0.0, 10.0)

    @property
    def window_length(self) -> int:
        """Transitions per replay window: ``sequence_length`` (LSTM) or ``n_step`` (MLP)."""
        return self.sequence_length if self.lstm_size else self.n_step


@struct.dataclass
class Transition:
    """One stored step of one environment (leaves ``(...)``; rows add ``(T, N)``).

    Attributes:
      obs: observation before the action.
      action: the action taken (float vector, or int32 index for discrete envs).
      reward: reward of the step.
      terminal: 1.0 where the episode ended by success or collision (no bootstrap);
        a time-limit end is not terminal.
      next_obs: observation after the action, before any reset.
      first: True where ``obs`` is the first observation of its episode.
      carry: the agent's rollout carry before this step (``()`` for MLP agents).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminal: jax.Array
    next_obs: jax.Array
    first: jax.Array
    carry: Any = ()


# ----- the agent's functions, as protocols (the shape of optax's ``TransformInitFn``) -----
class InitFn(Protocol):
    def __call__(self, key: jax.Array) -> Any:
        """A fresh learner state."""


class ActFn(Protocol):
    def __call__(self, state: Any, carry: Any, obs: jax.Array, first: jax.Array, key: jax.Array,
                 deterministic: bool = False) -> tuple[jax.Array, Any]:
        """Actions for a batch of observations ``(N, F)`` and the next rollout carry."""


class UpdateFn(Protocol):
    def __call__(self, state: Any, batch: Transition, weights: jax.Array,
                 key: jax.Array) -> tuple[Any, dict[str, jax.Array], jax.Array]:
        """One gradient step on a batch of windows: (new state, metrics, per-window priorities)."""


class PolicyFn(Protocol):
    def __call__(self, params: Any, carry: Any, obs: jax.Array, first: jax.Array) -> tuple[jax.Array, Any]:
        """The deterministic policy from its parameters alone: (actions, next policy carry)."""


class CarryFn(Protocol):
    def __call__(self, num: int) -> Any:
        """The recurrent carry of ``num`` fresh episodes (``()`` without an LSTM)."""


class ParamsFn(Protocol):
    def __call__(self, state: Any) -> Any:
        """The policy's parameters inside a learner state."""


class ObserveFn(Protocol):
    def __call__(self, state: Any, obs: jax.Array) -> Any:
        """The learner state after seeing a batch of rollout observations ``(..., F)``."""


def unchanged(state: Any, obs: jax.Array) -> Any:
    """An ``ObserveFn`` for learners that keep no observation statistics."""
    return state


@dataclasses.dataclass(frozen=True)
class Agent:
    """The pure functions of one learner, and the static facts a trainer needs.

    Attributes:
      name: the algorithm's name.
      init: a fresh learner state from a key.
      act: the rollout policy (stochastic unless ``deterministic``); advances every
        encoder's carry (actor and critics: R2D2 stores them all).
      update: one gradient step on a batch of windows.
      initial_carry: the rollout carry of fresh episodes.
      policy_carry: the policy's own carry of fresh episodes (the actor's only).
      policy_params: the policy's parameters inside a learner state.
      policy: the deterministic policy, usable without the learner.
      sequence_length: transitions per training window (1 for MLP agents).
      burn_in: leading window steps that only warm the LSTM carry.
      discrete: whether actions are indices.
      observe: folds training rollout observations into the state (running
        normalisation); the identity for most learners.
    """

    name: str
    init: InitFn
    act: ActFn
    update: UpdateFn
    initial_carry: CarryFn
    policy_carry: CarryFn
    policy_params: ParamsFn
    policy: PolicyFn
    sequence_length: int
    burn_in: int
    discrete: bool
    observe: ObserveFn = unchanged


def critic_head_sizes(config: LearnerConfig) -> tuple[int, ...]:
    """The critic's hidden sizes: ``critic_hidden``, or ``hidden`` when that is empty."""
    return tuple(config.critic_hidden) or tuple(config.hidden)


def actor_critic(action_size: int, config: LearnerConfig, stochastic: bool):
    """``(actor, critic, actor optimiser, critic optimiser)`` of an actor-critic learner."""
    actor = Actor(action_size, config.hidden, config.lstm_size, stochastic=stochastic,
                  final_scale=config.actor_final_scale, unroll=config.lstm_unroll)
    critic = Critic(critic_head_sizes(config), config.lstm_size, layer_norm=config.critic_layer_norm,
                    unroll=config.lstm_unroll)
    return actor, critic, adam(config.actor_lr, config.grad_clip), adam(config.critic_lr, config.grad_clip)


def adam(lr: float, grad_clip: float) -> optax.GradientTransformation:
    if grad_clip > 0:
        return optax.chain(optax.clip_by_global_norm(grad_clip), optax.adam(lr))
    return optax.adam(lr)


def optimizer_step(tx: optax.GradientTransformation, params, grads, opt_state):
    """One step of ``tx``: ``(new params, new optimiser state)``.

    The one place where gradients become parameters (as brax's ``gradient_update_fn``,
    without the loss: each learner takes all its gradients in one pass and steps every
    parameter set with its own optimiser through this).
    """
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def polyak(target, online, tau: float):
    """``target <- (1 - tau) target + tau online`` (Lillicrap et al., 2016, Alg. 1)."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def n_step_targets(reward: jax.Array, terminal: jax.Array, first: jax.Array, gamma: float):
    """n-step returns over windows ``(B, n)`` of consecutive transitions of one environment.

    A window's return sums ``gamma^k r_k`` over the steps still in the episode of its first
    transition (step ``k > 0`` is in it unless ``first`` is set at some step in ``1..k``).
    With ``m`` such steps, the target is ``return + discount * V(next_obs[m - 1])`` with
    ``discount = gamma^m (1 - terminal[m - 1])``: no bootstrap after a termination, a
    bootstrap after a time limit (not terminal) or a window cut.

    Returns ``(return (B,), discount (B,), last (B,))``, ``last = m - 1``.
    """
    reward, terminal, first = jnp.asarray(reward), jnp.asarray(terminal), jnp.asarray(first)
    n = reward.shape[1]
    later_start = first.at[:, 0].set(False)
    inside = jnp.cumsum(later_start.astype(jnp.int32), axis=1) == 0
    powers = gamma ** jnp.arange(n, dtype=reward.dtype)
    ret = jnp.sum(jnp.where(inside, powers * reward, 0.0), axis=1)
    steps = jnp.sum(inside, axis=1)
    last = steps - 1
    terminal_last = jnp.take_along_axis(terminal, last[:, None], axis=1)[:, 0]
    return ret, gamma ** steps.astype(reward.dtype) * (1.0 - terminal_last), last


def td_window(batch: Transition, gamma: float, n_step: int) -> tuple[Transition, jax.Array]:
    """The windows a loss trains on and the discount of each step's bootstrap, ``(B, L)``.

    ``n_step == 1``: the batch as sampled, discount ``gamma (1 - terminal)``. Otherwise
    the ``(B, n)`` windows become one-step windows ``(B, 1)``: the first transition's
    observation and action, the n-step return as reward, the observation to bootstrap
    from as ``next_obs`` (see ``n_step_targets``).
    """
    if n_step == 1:
        return batch, gamma * (1.0 - batch.terminal)
    ret, discount, last = n_step_targets(batch.reward, batch.terminal, batch.first, gamma)
    pick = lambda x: jnp.take_along_axis(x, last.reshape((-1, 1) + (1,) * (x.ndim - 2)), axis=1)  # noqa: E731
    window = Transition(obs=batch.obs[:, :1], action=batch.action[:, :1], reward=ret[:, None],
                        terminal=jnp.zeros_like(ret)[:, None], next_obs=pick(batch.next_obs),
                        first=batch.first[:, :1], carry=batch.carry)
    return window, discount[:, None]


def time_major(batch: Transition) -> Transition:
    """``(B, L, ...)`` -> ``(L, B, ...)`` on every leaf."""
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), batch)


def window_features(module, params, carry0, obs, next_obs, first, burn_in: int):
    """Encoder features of the loss steps of a window and of their next observations.

    ``obs``/``next_obs``: ``(L, B, F)``; ``first``: ``(L, B)``. Returns features
    ``(L - burn_in, B, H)`` for ``obs[burn_in:]`` and for ``next_obs[burn_in:]``. The
    burn-in part only produces the starting carry, under ``stop_gradient``.
    """
    if burn_in:
        carries, _ = module.apply(params, carry0, obs[:burn_in], first[:burn_in], method="sequence")
        carry0 = jax.lax.stop_gradient(jax.tree.map(lambda c: c[-1], carries))
    carries, feats = module.apply(params, carry0, obs[burn_in:], first[burn_in:], method="sequence")
    _, next_feats = module.apply(params, carries, next_obs[burn_in:], method="step")
    return feats, next_feats


def example_inputs(obs_size: int, action_size: int, lstm_size: int):
    """(carry, obs, first, action) of one step of one environment, for ``Module.init``."""
    return (zero_carry(1, lstm_size), jnp.zeros((1, 1, obs_size)), jnp.zeros((1, 1), bool),
            jnp.zeros((1, 1, action_size)))


def ensemble_init(module, key: jax.Array, num: int, *args):
    """Parameters of ``num`` independent copies of ``module``, stacked on a leading axis."""
    return jax.vmap(lambda k: module.init(k, *args))(jax.random.split(key, num))


class CriticEnsemble(NamedTuple):
    """A critic module applied to a stack of parameters (axis 0; LSTM carries on axis 1).

    ``q(params, feats, action) -> (N, ...)``; ``features(params, carry0, obs, next_obs,
    first) -> (feats, next_feats)`` of every critic (``window_features``);
    ``step(params, carry, obs, first) -> carry`` (a rollout step of every encoder).
    """

    q: Callable
    features: Callable
    step: Callable


def critic_ensemble(critic, config: LearnerConfig) -> CriticEnsemble:
    """The ensemble functions of ``critic``: parameters stacked on axis 0, carries
    ``(B, N, H)`` (the critic axis after the batch's)."""
    carry_axis = 1 if config.lstm_size else None
    q = jax.vmap(lambda p, f, a: critic.apply(p, f, a, method="q"), in_axes=(0, 0, None))
    features = jax.vmap(lambda p, c0, o, o_next, first: window_features(critic, p, c0, o, o_next, first,
                                                                          config.burn_in),
                        in_axes=(0, carry_axis, None, None, None))
    step = jax.vmap(lambda p, c, o, first: critic.apply(p, c, o, first, method="step")[0],
                    in_axes=(0, carry_axis, None, None), out_axes=carry_axis)
    return CriticEnsemble(q=q, features=features, step=step)


def single_critic(critic, config: LearnerConfig) -> CriticEnsemble:
    """The ensemble functions of one unstacked critic (parameters and carry as ``init``
    makes them): the same operations as the critic alone, the outputs of ``q`` and
    ``features`` with a leading critic axis of 1 (what ``critic_ensemble`` gives for N)."""
    def q(params, feats, action):
        return critic.apply(params, feats[0], action, method="q")[None]

    def features(params, carry0, obs, next_obs, first):
        feats, next_feats = window_features(critic, params, carry0, obs, next_obs, first, config.burn_in)
        return feats[None], next_feats[None]

    def step(params, carry, obs, first):
        return critic.apply(params, carry, obs, first, method="step")[0]
    return CriticEnsemble(q=q, features=features, step=step)


def sequence_priority(td_abs: jax.Array, eta: float) -> jax.Array:
    """Priority of each window from ``|TD|`` of shape ``(T, B)`` (R2D2's eta-mix)."""
    return eta * jnp.max(td_abs, axis=0) + (1.0 - eta) * jnp.mean(td_abs, axis=0)


def weighted_mean(x: jax.Array, weights: jax.Array) -> jax.Array:
    """Mean over ``(T, B)`` with per-window importance weights ``(B,)``."""
    return jnp.mean(x * weights[None, :])

