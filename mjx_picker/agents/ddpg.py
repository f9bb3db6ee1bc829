"""Deep deterministic policy gradient, MLP or LSTM (paper A's DDPG / LSTM-DDPG, paper B's DDPG).

Equations (Lillicrap et al., 2016, Algorithm 1):
- critic: ``L = E[ (Q(s, a) - y)^2 ]``, ``y = r + gamma (1 - terminal) Q'(s', mu'(s'))``
  with target actor ``mu'`` and target critic ``Q'``;
- actor (deterministic policy gradient): ``J = -E[ Q(s, mu(s)) ]``;
- targets: ``theta' <- tau theta + (1 - tau) theta'``;
- exploration: ``a = clip(mu(s) + N(0, sigma^2), -1, 1)`` (Gaussian instead of the
  paper's Ornstein-Uhlenbeck noise, as in Fujimoto et al., 2018).

Two options of TD3 (Fujimoto et al., 2018, Algorithm 1), off by default:
- ``twin_critics``, clipped double Q: critics ``Q_1, Q_2``, each trained on
  ``y = r + gamma (1 - terminal) min_j Q'_j(s', a')``, the actor on ``Q_1``;
- ``target_noise``, target policy smoothing: ``a' = clip(mu'(s') + clip(eps, -c, c), -1, 1)``,
  ``eps ~ N(0, target_noise^2)``, ``c = target_noise_clip``.
(TD3's delayed actor updates are not taken: every update steps both.)

Both losses come from one forward/backward pass; ``stop_gradient`` keeps each
gradient to its own parameters. LSTM windows: see ``agents.base``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjx_picker import parallel
from mjx_picker.agents import base
from mjx_picker.agents.networks import zero_carry


@struct.dataclass
class DDPGState:
    actor: object
    critic: object
    target_actor: object
    target_critic: object
    actor_opt: object
    critic_opt: object
    updates: jax.Array


def make_ddpg(obs_size: int, action_size: int, config: base.LearnerConfig,
              axis_name: str | None = None) -> base.Agent:
    """DDPG (``lstm_size == 0``) or LSTM-DDPG for continuous actions in [-1, 1]^action_size.

    ``axis_name``: the mesh axis the batches are split over (gradients and metrics are
    averaged over it; see ``mjx_picker.parallel``); None on one device.
    """
    cfg = config
    actor, critic, actor_tx, critic_tx = base.actor_critic(action_size, cfg, stochastic=False)
    burn_in = cfg.burn_in
    num_critics = 2 if cfg.twin_critics else 1
    # One critic stays unstacked, as before twin critics existed (the same operations).
    critic_q, critic_features, critic_step = (base.critic_ensemble if cfg.twin_critics else base.single_critic)(
        critic, cfg)

    def first_critic(params):
        """The critic the actor climbs (TD3: ``Q_1``)."""
        return jax.tree.map(lambda x: x[0], params) if cfg.twin_critics else params

    def critic_loss_of(td, weights):
        if not cfg.twin_critics:
            return base.weighted_mean(td[0] ** 2, weights)
        return jnp.sum(jax.vmap(lambda d: base.weighted_mean(d ** 2, weights))(td))

    def initial_carry(n):
        """Rollout carry: the actor's and every critic's encoder carry (all stored, R2D2)."""
        if not cfg.lstm_size:
            return ()
        critics = zero_carry((n, num_critics), cfg.lstm_size) if cfg.twin_critics else zero_carry(n, cfg.lstm_size)
        return zero_carry(n, cfg.lstm_size), critics

    def init(key):
        k_actor, k_critic = jax.random.split(key)
        carry, obs, first, act = base.example_inputs(obs_size, action_size, cfg.lstm_size)
        actor_params = actor.init(k_actor, carry, obs, first)
        critic_params = (base.ensemble_init(critic, k_critic, num_critics, carry, obs, first, act)
                         if cfg.twin_critics else critic.init(k_critic, carry, obs, first, act))
        return DDPGState(actor=actor_params, critic=critic_params, target_actor=actor_params,
                         target_critic=critic_params, actor_opt=actor_tx.init(actor_params),
                         critic_opt=critic_tx.init(critic_params), updates=jnp.zeros((), jnp.int32))

    def policy(actor_params, carry, obs, first):
        carry, feats = actor.apply(actor_params, carry, obs, first, method="step")
        return actor.apply(actor_params, feats, method="head_out"), carry

    def act(state, carry, obs, first, key, deterministic=False):
        actor_carry, critic_carry = carry if cfg.lstm_size else ((), ())
        action, actor_carry = policy(state.actor, actor_carry, obs, first)
        if not deterministic:
            noise = cfg.exploration_noise * parallel.draw(jax.random.normal, key, action.shape, axis_name)
            action = jnp.clip(action + noise, -1.0, 1.0)
        if not cfg.lstm_size:
            return action, ()
        return action, (actor_carry, critic_step(state.critic, critic_carry, obs, first))

    def target_action(target_actor, next_feats, key):
        """``mu'(s')``, smoothed with clipped noise where ``target_noise`` is set (TD3)."""
        a_next = actor.apply(target_actor, next_feats, method="head_out")
        if not cfg.target_noise:
            return a_next
        noise = cfg.target_noise * parallel.draw(jax.random.normal, key, a_next.shape, axis_name, batch_axis=1)
        return jnp.clip(a_next + jnp.clip(noise, -cfg.target_noise_clip, cfg.target_noise_clip), -1.0, 1.0)

    def loss_fn(actor_params, critic_params, state: DDPGState, batch, weights, key):
        batch, discount = base.td_window(batch, cfg.gamma, cfg.n_step)
        b = base.time_major(batch)
        discount = discount.T[cfg.burn_in:]
        actor_c0, critic_c0 = jax.tree.map(lambda c: c[0], b.carry) if cfg.lstm_size else ((), ())
        reward, action = b.reward[burn_in:], b.action[burn_in:]

        _, target_actor_next_feats = base.window_features(actor, state.target_actor, actor_c0, b.obs, b.next_obs,
                                                          b.first, burn_in)
        a_next = target_action(state.target_actor, target_actor_next_feats, key)
        _, target_next_feats = critic_features(state.target_critic, critic_c0, b.obs, b.next_obs, b.first)
        q_next = jnp.min(critic_q(state.target_critic, target_next_feats, a_next), axis=0)
        y = jax.lax.stop_gradient(reward + discount * q_next)

        critic_obs_feats, _ = critic_features(critic_params, critic_c0, b.obs, b.next_obs, b.first)
        q = critic_q(critic_params, critic_obs_feats, action)                        # (critics, T, B)
        td = q - y[None]
        critic_loss = critic_loss_of(td, weights)

        actor_feats, _ = base.window_features(actor, actor_params, actor_c0, b.obs, b.next_obs, b.first, burn_in)
        a_pi = actor.apply(actor_params, actor_feats, method="head_out")
        q_pi = critic.apply(first_critic(jax.lax.stop_gradient(critic_params)),
                            jax.lax.stop_gradient(critic_obs_feats[0]), a_pi, method="q")
        actor_loss = -base.weighted_mean(q_pi, weights)
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "q": jnp.mean(q)}
        return critic_loss + actor_loss, (metrics, jnp.mean(jnp.abs(td), axis=0))

    grad_fn = jax.grad(loss_fn, argnums=(0, 1), has_aux=True)

    def update(state: DDPGState, batch: base.Transition, weights: jax.Array, key: jax.Array):
        (g_actor, g_critic), (metrics, td_abs) = grad_fn(state.actor, state.critic, state, batch, weights, key)
        (g_actor, g_critic), metrics = parallel.pmean(((g_actor, g_critic), metrics), axis_name)
        actor_params, actor_opt = base.optimizer_step(actor_tx, state.actor, g_actor, state.actor_opt)
        critic_params, critic_opt = base.optimizer_step(critic_tx, state.critic, g_critic, state.critic_opt)
        new = state.replace(actor=actor_params, critic=critic_params,
                            target_actor=base.polyak(state.target_actor, actor_params, cfg.tau),
                            target_critic=base.polyak(state.target_critic, critic_params, cfg.tau),
                            actor_opt=actor_opt, critic_opt=critic_opt, updates=state.updates + 1)
        return new, metrics, base.sequence_priority(td_abs, cfg.priority_eta)

    return base.Agent(
        name="lstm_ddpg" if cfg.lstm_size else "ddpg", init=init, act=act, update=update,
        initial_carry=initial_carry, policy_carry=lambda n: zero_carry(n, cfg.lstm_size),
        policy_params=lambda s: s.actor,
        policy=policy, sequence_length=cfg.window_length, burn_in=cfg.burn_in, discrete=False)
