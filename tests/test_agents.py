"""Losses against hand-computed values on tiny fixed batches, and the tanh-Gaussian density.

Networks are set to constants (every weight 0, the last layer's bias c), so each
loss reduces to a formula in the batch alone, computed here with numpy.
"""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker.agents import LearnerConfig, Transition, make_ddpg, make_dqn, make_sac
from mjx_picker.agents.sac import tanh_gaussian_sample

B, F, A, GAMMA = 8, 3, 2, 0.9


def _constant(params, bias):
    """Every leaf 0 except the head's last bias, set to ``bias`` (broadcast)."""
    zeros = jax.tree.map(jnp.zeros_like, params)
    head = zeros["params"]["head"]
    last = sorted(head, key=lambda k: int(k.split("_")[1]))[-1]
    new_bias = jnp.broadcast_to(jnp.asarray(bias, jnp.float32), head[last]["bias"].shape)
    head = {**head, last: {**head[last], "bias": new_bias}}
    return {"params": {**zeros["params"], "head": head}}


def _batch(discrete=False, num_actions=3):
    rng = np.random.default_rng(0)
    action = (rng.integers(0, num_actions, (B, 1)).astype(np.int32) if discrete
              else rng.uniform(-1, 1, (B, 1, A)).astype(np.float32))
    return Transition(obs=rng.normal(size=(B, 1, F)).astype(np.float32), action=action,
                      reward=rng.normal(size=(B, 1)).astype(np.float32),
                      terminal=(rng.random((B, 1)) < 0.4).astype(np.float32),
                      next_obs=rng.normal(size=(B, 1, F)).astype(np.float32), first=np.zeros((B, 1), bool),
                      carry=())


WEIGHTS = np.linspace(0.5, 1.0, B).astype(np.float32)
CFG = LearnerConfig(hidden=(4,), gamma=GAMMA, init_alpha=0.3)


def test_ddpg_losses():
    agent = make_ddpg(F, A, CFG)
    state = agent.init(jax.random.key(0))
    state = state.replace(critic=_constant(state.critic, 0.5), target_critic=_constant(state.target_critic, 2.0))
    b = _batch()
    _, m, prio = agent.update(state, b, WEIGHTS, jax.random.key(1))
    y = b.reward[:, 0] + GAMMA * (1 - b.terminal[:, 0]) * 2.0
    np.testing.assert_allclose(m["critic_loss"], np.mean(WEIGHTS * (0.5 - y) ** 2), rtol=1e-5)
    np.testing.assert_allclose(m["actor_loss"], -np.mean(WEIGHTS * 0.5), rtol=1e-5)
    np.testing.assert_allclose(prio, np.abs(0.5 - y), rtol=1e-5)


def test_double_dqn_loss_uses_the_online_argmax_and_the_target_value():
    agent = make_dqn(F, 3, CFG)
    state = agent.init(jax.random.key(0))
    online, target = np.array([0.1, 0.7, 0.3]), np.array([1.0, 2.0, 3.0])
    state = state.replace(q=_constant(state.q, online), target_q=_constant(state.target_q, target))
    b = _batch(discrete=True)
    _, m, _ = agent.update(state, b, WEIGHTS, jax.random.key(1))
    q = online[b.action[:, 0]]
    y = b.reward[:, 0] + GAMMA * (1 - b.terminal[:, 0]) * target[1]   # argmax online = 1, not max target
    d = np.abs(q - y)
    huber = np.where(d <= 1.0, 0.5 * d ** 2, d - 0.5)
    np.testing.assert_allclose(m["critic_loss"], np.mean(WEIGHTS * huber), rtol=1e-5)


def test_sac_losses():
    agent = make_sac(F, A, CFG)
    state = agent.init(jax.random.key(0))
    stack = lambda p, c: jax.tree.map(lambda *x: jnp.stack(x), *[_constant(jax.tree.map(lambda v: v[i], p), c[i])
                                                                  for i in range(2)])
    state = state.replace(actor=_constant(state.actor, 0.0), critic=stack(state.critic, (0.5, 0.8)),
                          target_critic=stack(state.target_critic, (1.0, 1.5)))
    b = _batch()
    key = jax.random.key(1)
    _, m, _ = agent.update(state, b, WEIGHTS, key)
    k_next, k_pi = jax.random.split(key)
    log_std = -1.5  # the midpoint of log_std_range (-5, 2) for a zero head output
    mean = jnp.zeros((1, B, A))
    _, logp_next = tanh_gaussian_sample(mean, mean + log_std, k_next)
    _, logp = tanh_gaussian_sample(mean, mean + log_std, k_pi)
    alpha = 0.3
    y = b.reward[:, 0] + GAMMA * (1 - b.terminal[:, 0]) * (1.0 - alpha * np.asarray(logp_next[0]))
    expect = sum(np.mean(WEIGHTS * 0.5 * (c - y) ** 2) for c in (0.5, 0.8))
    np.testing.assert_allclose(m["critic_loss"], expect, rtol=1e-5)
    np.testing.assert_allclose(m["actor_loss"], np.mean(WEIGHTS * (alpha * np.asarray(logp[0]) - 0.5)), rtol=1e-5)
    np.testing.assert_allclose(m["alpha"], alpha, rtol=1e-6)


def test_tanh_gaussian_log_prob_matches_the_change_of_variables():
    mean = jnp.array([[0.3, -1.0]])
    log_std = jnp.array([[-0.5, 0.2]])
    a, logp = tanh_gaussian_sample(mean, log_std, jax.random.key(5))
    u = np.arctanh(np.asarray(a, np.float64))
    s = np.exp(np.asarray(log_std, np.float64))
    density = np.exp(-0.5 * ((u - np.asarray(mean)) / s) ** 2) / (s * np.sqrt(2 * np.pi)) / (1 - np.tanh(u) ** 2)
    np.testing.assert_allclose(logp, np.sum(np.log(density), axis=-1), rtol=1e-4)
