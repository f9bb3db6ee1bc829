"""Double DQN with a target network and a linear epsilon schedule (paper B's DQN baseline).

Equations: Mnih et al. (2015) with the double-Q target of van Hasselt et al. (2016):
``y = r + gamma (1 - terminal) Q'(s', argmax_a Q(s', a))``, Huber loss
``L = E[ huber(Q(s, a) - y) ]`` (delta 1), Polyak target updates with rate ``tau``
(``tau = 1`` every update is the hard copy of the original), and epsilon-greedy
exploration, epsilon falling linearly from ``epsilon_start`` to ``epsilon_end`` over
``epsilon_decay_updates`` gradient updates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_picker import parallel
from mjx_picker.agents import base
from mjx_picker.agents.networks import Critic, zero_carry


@struct.dataclass
class DQNState:
    q: object
    target_q: object
    opt: object
    updates: jax.Array


def epsilon(config: base.LearnerConfig, updates: jax.Array) -> jax.Array:
    """The exploration rate after ``updates`` gradient updates."""
    frac = jnp.clip(updates / config.epsilon_decay_updates, 0.0, 1.0)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def make_dqn(obs_size: int, num_actions: int, config: base.LearnerConfig,
             axis_name: str | None = None) -> base.Agent:
    """Double DQN over ``num_actions`` discrete actions.

    ``axis_name``: the mesh axis the batches are split over (gradients and metrics are
    averaged over it; see ``mjx_picker.parallel``); None on one device.
    """
    cfg = config
    net = Critic(base.critic_head_sizes(cfg), cfg.lstm_size, num_outputs=num_actions,
                 layer_norm=cfg.critic_layer_norm, unroll=cfg.lstm_unroll)
    tx = base.adam(cfg.critic_lr, cfg.grad_clip)
    burn_in = cfg.burn_in

    def init(key):
        params = net.init(key, zero_carry(1, cfg.lstm_size), jnp.zeros((1, 1, obs_size)), jnp.zeros((1, 1), bool))
        return DQNState(q=params, target_q=params, opt=tx.init(params), updates=jnp.zeros((), jnp.int32))

    def policy(params, carry, obs, first):
        carry, feats = net.apply(params, carry, obs, first, method="step")
        return jnp.argmax(net.apply(params, feats, method="q"), axis=-1).astype(jnp.int32), carry

    def act(state, carry, obs, first, key, deterministic=False):
        greedy, carry = policy(state.q, carry, obs, first)
        if deterministic:
            return greedy, carry
        k_explore, k_action = jax.random.split(key)
        explore = parallel.draw(jax.random.uniform, k_explore, greedy.shape, axis_name) < epsilon(cfg, state.updates)
        random = parallel.draw(lambda k, s: jax.random.randint(k, s, 0, num_actions), k_action, greedy.shape,
                               axis_name)
        return jnp.where(explore, random, greedy).astype(jnp.int32), carry

    def loss_fn(params, target_params, batch, weights):
        batch, discount = base.td_window(batch, cfg.gamma, cfg.n_step)
        b = base.time_major(batch)
        discount = discount.T[cfg.burn_in:]
        carry0 = jax.tree.map(lambda c: c[0], b.carry)
        reward, action = b.reward[burn_in:], b.action[burn_in:]
        feats, next_feats = base.window_features(net, params, carry0, b.obs, b.next_obs, b.first, burn_in)
        _, target_next_feats = base.window_features(net, target_params, carry0, b.obs, b.next_obs, b.first, burn_in)
        q_all = net.apply(params, feats, method="q")
        q = jnp.take_along_axis(q_all, action[..., None].astype(jnp.int32), axis=-1)[..., 0]
        a_star = jnp.argmax(jax.lax.stop_gradient(net.apply(params, next_feats, method="q")), axis=-1)
        q_next = jnp.take_along_axis(net.apply(target_params, target_next_feats, method="q"), a_star[..., None],
                                     axis=-1)[..., 0]
        y = jax.lax.stop_gradient(reward + discount * q_next)
        td = q - y
        loss = base.weighted_mean(optax.huber_loss(q, y, delta=1.0), weights)
        return loss, ({"critic_loss": loss, "q": jnp.mean(q)}, jnp.abs(td))

    grad_fn = jax.grad(loss_fn, has_aux=True)

    def update(state: DQNState, batch: base.Transition, weights: jax.Array, key: jax.Array):
        del key
        grads, (metrics, td_abs) = grad_fn(state.q, state.target_q, batch, weights)
        grads, metrics = parallel.pmean((grads, metrics), axis_name)
        params, opt = base.optimizer_step(tx, state.q, grads, state.opt)
        metrics = {**metrics, "epsilon": epsilon(cfg, state.updates)}
        new = state.replace(q=params, target_q=base.polyak(state.target_q, params, cfg.tau), opt=opt,
                            updates=state.updates + 1)
        return new, metrics, base.sequence_priority(td_abs, cfg.priority_eta)

    return base.Agent(
        name="dqn", init=init, act=act, update=update,
        initial_carry=lambda n: zero_carry(n, cfg.lstm_size), policy_carry=lambda n: zero_carry(n, cfg.lstm_size),
        policy_params=lambda s: s.q,
        policy=policy, sequence_length=cfg.window_length, burn_in=cfg.burn_in, discrete=True)
