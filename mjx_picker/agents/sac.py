"""Soft actor-critic with automatic entropy tuning, MLP or LSTM (paper A's SAC / LSTM-SAC).

Equations (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and Applications"):
- critic, Eq. 5-6: ``J_Q = E[ 1/2 (Q_i(s, a) - y)^2 ]`` for each of the twin critics,
  ``y = r + gamma (1 - terminal) (min_j Q'_j(s', a') - alpha log pi(a'|s'))``,
  ``a' ~ pi(.|s')``, with Polyak-averaged target critics ``Q'``;
- actor, Eq. 7 with the reparameterisation of Eq. 11-13 (tanh-squashed Gaussian):
  ``J_pi = E[ alpha log pi(a|s) - min_j Q_j(s, a) ]``;
- temperature, Eq. 18: ``J(alpha) = E[ -alpha (log pi(a|s) + target_entropy) ]``,
  learned as ``log alpha``, target entropy ``-scale * action_size``.

All three losses come from one forward/backward pass; ``stop_gradient`` keeps each
gradient to its own parameters (the actor loss sees the critics' pre-update
parameters, as in Haarnoja et al.'s reference implementation). For the LSTM
variant the same losses are averaged over the loss steps of each window (see
``agents.base`` for burn-in and carries). Importance weights (prioritised replay)
scale every per-window term.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_picker import parallel
from mjx_picker.agents import base
from mjx_picker.agents.networks import zero_carry

NUM_CRITICS = 2


@struct.dataclass
class SACState:
    actor: object
    critic: object
    target_critic: object
    log_alpha: jax.Array
    actor_opt: object
    critic_opt: object
    alpha_opt: object
    updates: jax.Array


def tanh_gaussian_sample(mean, log_std, key, axis_name: str | None = None, batch_axis: int = 0):
    """A reparameterised tanh-Gaussian action and its log-probability (SAC, Eq. 26).

    ``axis_name``/``batch_axis``: the batch axis of ``mean`` split over a device mesh
    (``parallel.draw``: the noise is the unsplit batch's).
    """
    std = jnp.exp(log_std)
    u = mean + std * parallel.draw(jax.random.normal, key, mean.shape, axis_name, batch_axis)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(log_normal - log_det, axis=-1)


def make_sac(obs_size: int, action_size: int, config: base.LearnerConfig,
             axis_name: str | None = None) -> base.Agent:
    """SAC (``lstm_size == 0``) or LSTM-SAC for continuous actions in [-1, 1]^action_size.

    ``axis_name``: the mesh axis the batches are split over (gradients and metrics are
    averaged over it; see ``mjx_picker.parallel``); None on one device.
    """
    cfg = config
    actor, critic, actor_tx, critic_tx = base.actor_critic(action_size, cfg, stochastic=True)
    alpha_tx = optax.adam(cfg.alpha_lr)
    target_entropy = -cfg.target_entropy_scale * action_size
    # Critic ensembles: parameters on axis 0, carries (..., NUM_CRITICS, H) on axis -2.
    critic_q, critic_feats, critic_step = base.critic_ensemble(critic, cfg)

    def initial_carry(n):
        """Rollout carry: the actor's and every critic's encoder carry (critics stored too, R2D2)."""
        if not cfg.lstm_size:
            return ()
        return zero_carry(n, cfg.lstm_size), zero_carry((n, NUM_CRITICS), cfg.lstm_size)

    def init(key):
        k_actor, k_critic = jax.random.split(key)
        carry, obs, first, act = base.example_inputs(obs_size, action_size, cfg.lstm_size)
        actor_params = actor.init(k_actor, carry, obs, first)
        critic_params = base.ensemble_init(critic, k_critic, NUM_CRITICS, carry, obs, first, act)
        log_alpha = jnp.log(jnp.asarray(cfg.init_alpha, jnp.float32))
        return SACState(actor=actor_params, critic=critic_params, target_critic=critic_params,
                        log_alpha=log_alpha, actor_opt=actor_tx.init(actor_params),
                        critic_opt=critic_tx.init(critic_params), alpha_opt=alpha_tx.init(log_alpha),
                        updates=jnp.zeros((), jnp.int32))

    def policy(actor_params, carry, obs, first, key=None):
        """Action for ``obs`` (N, F): the tanh of the mean, or a sample when ``key`` is given."""
        carry, feats = actor.apply(actor_params, carry, obs, first, method="step")
        mean, log_std = actor.apply(actor_params, feats, method="head_out")
        if key is None:
            return jnp.tanh(mean), carry
        return tanh_gaussian_sample(mean, log_std, key, axis_name)[0], carry

    def act(state, carry, obs, first, key, deterministic=False):
        actor_carry, critic_carry = carry if cfg.lstm_size else ((), ())
        action, actor_carry = policy(state.actor, actor_carry, obs, first, None if deterministic else key)
        if not cfg.lstm_size:
            return action, ()
        return action, (actor_carry, critic_step(state.critic, critic_carry, obs, first))

    def loss_fn(actor_params, critic_params, log_alpha, target_critic, batch, weights, key):
        batch, discount = base.td_window(batch, cfg.gamma, cfg.n_step)
        b = base.time_major(batch)
        discount = discount.T[cfg.burn_in:]
        k_next, k_pi = jax.random.split(key)
        actor_c0, critic_c0 = jax.tree.map(lambda c: c[0], b.carry) if cfg.lstm_size else ((), ())
        burn_in = cfg.burn_in
        reward, action = b.reward[burn_in:], b.action[burn_in:]
        alpha = jnp.exp(log_alpha)

        actor_feats, actor_next_feats = base.window_features(actor, actor_params, actor_c0, b.obs, b.next_obs,
                                                             b.first, burn_in)
        mean_next, log_std_next = actor.apply(actor_params, jax.lax.stop_gradient(actor_next_feats),
                                              method="head_out")
        a_next, logp_next = tanh_gaussian_sample(mean_next, log_std_next, k_next, axis_name, batch_axis=1)
        _, target_next_feats = critic_feats(target_critic, critic_c0, b.obs, b.next_obs, b.first)
        q_next = jnp.min(critic_q(target_critic, target_next_feats, a_next), axis=0)
        y = reward + discount * (q_next - alpha * logp_next)
        y = jax.lax.stop_gradient(y)

        critic_obs_feats, _ = critic_feats(critic_params, critic_c0, b.obs, b.next_obs, b.first)
        q = critic_q(critic_params, critic_obs_feats, action)                       # (2, T, B)
        td = q - y[None]
        critic_loss = jnp.sum(jax.vmap(lambda d: base.weighted_mean(0.5 * d ** 2, weights))(td))

        mean, log_std = actor.apply(actor_params, actor_feats, method="head_out")
        a_pi, logp = tanh_gaussian_sample(mean, log_std, k_pi, axis_name, batch_axis=1)
        q_pi = jnp.min(critic_q(jax.lax.stop_gradient(critic_params), jax.lax.stop_gradient(critic_obs_feats),
                                a_pi), axis=0)
        actor_loss = base.weighted_mean(jax.lax.stop_gradient(alpha) * logp - q_pi, weights)
        alpha_loss = -jnp.mean(log_alpha * jax.lax.stop_gradient(logp + target_entropy))

        td_abs = jnp.mean(jnp.abs(td), axis=0)
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
                   "alpha": alpha, "entropy": -jnp.mean(logp), "q": jnp.mean(q)}
        return critic_loss + actor_loss + alpha_loss, (metrics, td_abs)

    grad_fn = jax.grad(loss_fn, argnums=(0, 1, 2), has_aux=True)

    def update(state: SACState, batch: base.Transition, weights: jax.Array, key: jax.Array):
        (g_actor, g_critic, g_alpha), (metrics, td_abs) = grad_fn(
            state.actor, state.critic, state.log_alpha, state.target_critic, batch, weights, key)
        (g_actor, g_critic, g_alpha), metrics = parallel.pmean(((g_actor, g_critic, g_alpha), metrics), axis_name)
        actor_params, actor_opt = base.optimizer_step(actor_tx, state.actor, g_actor, state.actor_opt)
        critic_params, critic_opt = base.optimizer_step(critic_tx, state.critic, g_critic, state.critic_opt)
        log_alpha, alpha_opt = base.optimizer_step(alpha_tx, state.log_alpha, g_alpha, state.alpha_opt)
        new = state.replace(actor=actor_params, critic=critic_params,
                            target_critic=base.polyak(state.target_critic, critic_params, cfg.tau),
                            log_alpha=log_alpha, actor_opt=actor_opt, critic_opt=critic_opt,
                            alpha_opt=alpha_opt, updates=state.updates + 1)
        return new, metrics, base.sequence_priority(td_abs, cfg.priority_eta)

    return base.Agent(
        name="lstm_sac" if cfg.lstm_size else "sac", init=init, act=act, update=update,
        initial_carry=initial_carry, policy_carry=lambda n: zero_carry(n, cfg.lstm_size),
        policy_params=lambda s: s.actor, policy=policy,
        sequence_length=cfg.window_length, burn_in=cfg.burn_in, discrete=False)
