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


def _stack(params, biases):
    """Constant critics (``_constant``), one per bias, stacked on axis 0 (an ensemble)."""
    return jax.tree.map(lambda *x: jnp.stack(x), *[_constant(jax.tree.map(lambda v: v[i], params), c)
                                                    for i, c in enumerate(biases)])


def test_td3_twin_critics_train_on_the_minimum_target_and_the_actor_on_the_first():
    agent = make_ddpg(F, A, LearnerConfig(hidden=(4,), gamma=GAMMA, twin_critics=True))
    state = agent.init(jax.random.key(0))
    assert jax.tree.leaves(state.critic)[0].shape[0] == 2
    state = state.replace(critic=_stack(state.critic, (0.5, 0.8)), target_critic=_stack(state.target_critic, (2.0, 1.2)))
    b = _batch()
    _, m, prio = agent.update(state, b, WEIGHTS, jax.random.key(1))
    y = b.reward[:, 0] + GAMMA * (1 - b.terminal[:, 0]) * 1.2          # min over the target critics
    np.testing.assert_allclose(m["critic_loss"], sum(np.mean(WEIGHTS * (c - y) ** 2) for c in (0.5, 0.8)),
                               rtol=1e-5)
    np.testing.assert_allclose(m["actor_loss"], -np.mean(WEIGHTS * 0.5), rtol=1e-5)   # Q_1, not the min
    np.testing.assert_allclose(prio, (np.abs(0.5 - y) + np.abs(0.8 - y)) / 2, rtol=1e-5)


def _linear_in_action_critic(params):
    """A critic with ``Q(s, a) = sum_j a_j + 2 A``: the head's first layer passes the action
    components through units ``0..A-1`` (bias 2 keeps them in ReLU's linear part), the last
    layer sums those units."""
    params = jax.tree.map(jnp.zeros_like, params)
    head = params["params"]["head"]
    k0 = np.zeros(head["Dense_0"]["kernel"].shape, np.float32)
    k0[F + np.arange(A), np.arange(A)] = 1.0
    k1 = np.zeros(head["Dense_1"]["kernel"].shape, np.float32)
    k1[:A, 0] = 1.0
    head = {"Dense_0": {"kernel": jnp.asarray(k0), "bias": jnp.full(head["Dense_0"]["bias"].shape, 2.0)},
            "Dense_1": {"kernel": jnp.asarray(k1), "bias": jnp.zeros(head["Dense_1"]["bias"].shape)}}
    return {"params": {**params["params"], "head": head}}


def test_td3_target_policy_smoothing_adds_clipped_noise_to_the_target_action():
    sigma, clip = 0.5, 0.3
    agent = make_ddpg(F, A, LearnerConfig(hidden=(4,), gamma=GAMMA, target_noise=sigma, target_noise_clip=clip))
    state = agent.init(jax.random.key(0))
    critic = _linear_in_action_critic(state.critic)
    np.testing.assert_allclose(jax.tree.leaves(critic)[0].shape, jax.tree.leaves(state.critic)[0].shape)
    state = state.replace(critic=critic, target_critic=critic, target_actor=_constant(state.target_actor, 0.2))
    b = _batch()
    key = jax.random.key(1)
    _, m, _ = agent.update(state, b, WEIGHTS, key)
    noise = sigma * np.asarray(jax.random.normal(key, (1, B, A)))[0]
    assert np.any(np.abs(noise) > clip) and np.any(np.abs(noise) < clip)      # both sides of the clip
    a_next = np.clip(np.tanh(0.2) + np.clip(noise, -clip, clip), -1.0, 1.0)
    y = b.reward[:, 0] + GAMMA * (1 - b.terminal[:, 0]) * (a_next.sum(-1) + 2 * A)
    q = b.action[:, 0].sum(-1) + 2 * A
    np.testing.assert_allclose(m["critic_loss"], np.mean(WEIGHTS * (q - y) ** 2), rtol=1e-5)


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
    state = state.replace(actor=_constant(state.actor, 0.0), critic=_stack(state.critic, (0.5, 0.8)),
                          target_critic=_stack(state.target_critic, (1.0, 1.5)))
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


def _reference_n_step(reward, terminal, first, gamma):
    """A plain loop: sum until the episode of the first step ends, then bootstrap or not."""
    out = []
    for r, t, f in zip(reward, terminal, first):
        ret, k = 0.0, 0
        while True:
            ret += gamma ** k * r[k]
            if t[k] or k + 1 == len(r) or f[k + 1]:
                break
            k += 1
        out.append((ret, 0.0 if t[k] else gamma ** (k + 1), k))
    return out


def test_n_step_targets_stop_at_terminations_and_bootstrap_at_time_limits():
    from mjx_picker.agents.base import n_step_targets

    reward = np.array([[1.0, 2.0, 3.0, 4.0]] * 4, np.float32)
    # 0: no end inside; 1: terminal at step 1; 2: a time limit at step 1 (the next
    # transition starts an episode, not terminal); 3: an episode starts at step 3 only.
    terminal = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], np.float32)
    first = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], bool)
    ret, discount, last = map(np.asarray, n_step_targets(jnp.asarray(reward), jnp.asarray(terminal),
                                                         jnp.asarray(first), GAMMA))
    g = GAMMA
    np.testing.assert_allclose(ret, [1 + 2 * g + 3 * g ** 2 + 4 * g ** 3, 1 + 2 * g, 1 + 2 * g, 1 + 2 * g + 3 * g ** 2],
                               rtol=1e-6)
    np.testing.assert_allclose(discount, [g ** 4, 0.0, g ** 2, g ** 3], rtol=1e-6)
    np.testing.assert_array_equal(last, [3, 1, 1, 2])
    rng = np.random.default_rng(3)
    reward = rng.normal(size=(64, 5)).astype(np.float32)
    terminal = (rng.random((64, 5)) < 0.2).astype(np.float32)
    first = rng.random((64, 5)) < 0.2
    first[:, 1:] |= terminal[:, :-1] > 0  # a termination is followed by a new episode
    ret, discount, last = map(np.asarray, n_step_targets(jnp.asarray(reward), jnp.asarray(terminal),
                                                         jnp.asarray(first), GAMMA))
    ref = _reference_n_step(reward, terminal, first, GAMMA)
    np.testing.assert_allclose(ret, [r[0] for r in ref], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(discount, [r[1] for r in ref], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(last, [r[2] for r in ref])


def test_n_step_ddpg_loss_bootstraps_from_the_window_cut():
    cfg = LearnerConfig(hidden=(4,), gamma=GAMMA, n_step=3)
    agent = make_ddpg(F, A, cfg)
    assert agent.sequence_length == 3
    state = agent.init(jax.random.key(0))
    state = state.replace(critic=_constant(state.critic, 0.5), target_critic=_constant(state.target_critic, 2.0))
    rng = np.random.default_rng(1)
    terminal = np.zeros((B, 3), np.float32)
    terminal[:2, 1] = 1.0
    first = np.zeros((B, 3), bool)
    first[:2, 2] = True
    b = Transition(obs=rng.normal(size=(B, 3, F)).astype(np.float32),
                   action=rng.uniform(-1, 1, (B, 3, A)).astype(np.float32),
                   reward=rng.normal(size=(B, 3)).astype(np.float32), terminal=terminal,
                   next_obs=rng.normal(size=(B, 3, F)).astype(np.float32), first=first, carry=())
    _, m, prio = agent.update(state, b, WEIGHTS, jax.random.key(1))
    ref = _reference_n_step(b.reward, b.terminal, b.first, GAMMA)
    y = np.array([r[0] + r[1] * 2.0 for r in ref])
    np.testing.assert_allclose(m["critic_loss"], np.mean(WEIGHTS * (0.5 - y) ** 2), rtol=1e-5)
    np.testing.assert_allclose(prio, np.abs(0.5 - y), rtol=1e-5)


def test_n_step_is_refused_where_it_cannot_hold():
    import pytest

    from mjx_picker import ConfigError
    from mjx_picker.training import preset, train

    with pytest.raises(ConfigError, match="n_step must be 1 for the LSTM agents"):
        LearnerConfig(lstm_size=8, sequence_length=4, n_step=3)
    with pytest.raises(ConfigError, match="n_step must be between|n_step"):
        LearnerConfig(n_step=0)
    with pytest.raises(ConfigError, match="n_step must be <= the episode limit"):
        train(preset("sac", "probe_credit", learner={"n_step": 3}), progress_fn=lambda row: None)


def test_value_bias_reads_the_critic_the_actor_climbs_and_the_minimum_of_the_pair():
    # benchmarks/value_bias.py's core number, on constant twin critics (Q_1 = 0.9, Q_2 = 0.3)
    # and on one constant critic (0.4): every observation's value is the constant.
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import value_bias

    from mjx_picker.training import preset

    class Env:
        action_size = A

    obs = jnp.asarray(np.random.default_rng(0).normal(size=(5, F)), jnp.float32)
    for learner, biases, expect in (({"twin_critics": True}, (0.9, 0.3), (0.9, 0.3)), ({}, (0.4,), (0.4, 0.4))):
        config = preset("ddpg", "probe_bandit", learner={"hidden": (4,), **learner})
        state = make_ddpg(F, A, config.learner).init(jax.random.key(0))
        critic = _stack(state.critic, biases) if len(biases) == 2 else _constant(state.critic, biases[0])
        q, q_min, action = value_bias.critic_values(config, Env(), state.replace(critic=critic), obs)
        np.testing.assert_allclose(q, expect[0], rtol=1e-6)
        np.testing.assert_allclose(q_min, expect[1], rtol=1e-6)
        assert action.shape == (5, 2) and np.all(np.abs(action) <= 1)


def test_lstm_unroll_leaves_every_lstm_update_as_it_was():
    # lstm_unroll changes the scan's program only: the same batch, parameters and key give
    # the same update for LSTM-SAC, LSTM-DDPG and LSTM-DQN (5 steps, 2 per loop iteration:
    # a remainder step too).
    import pytest

    from mjx_picker import ConfigError

    L, H = 5, 6
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(B, L, F)).astype(np.float32)
    first = np.zeros((B, L), bool)
    first[:3, 2] = True
    for make, discrete in ((make_sac, False), (make_ddpg, False), (make_dqn, True)):
        updates = []
        for unroll in (1, 2):
            cfg = LearnerConfig(hidden=(4,), lstm_size=H, sequence_length=L, burn_in=1, lstm_unroll=unroll)
            agent = make(F, 3 if discrete else A, cfg)
            batch = Transition(
                obs=obs, action=(np.zeros((B, L), np.int32) if discrete else np.zeros((B, L, A), np.float32)),
                reward=np.linspace(-1, 1, B * L, dtype=np.float32).reshape(B, L),
                terminal=np.zeros((B, L), np.float32), next_obs=np.ones((B, L, F), np.float32), first=first,
                carry=jax.tree.map(lambda c: jnp.broadcast_to(c[:, None], (B, L) + c.shape[1:]),
                                   agent.initial_carry(B)))
            update = lambda s, agent=agent, batch=batch: agent.update(s, batch, WEIGHTS, jax.random.key(1))
            state = agent.init(jax.random.key(0))
            assert ("unroll=2" in str(jax.make_jaxpr(update)(state))) == (unroll == 2)  # the setting reaches it
            updates.append(update(state))
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), updates[0], updates[1])
    with pytest.raises(ConfigError, match="learner.lstm_unroll"):
        LearnerConfig(lstm_size=8, sequence_length=4, lstm_unroll=5)
    with pytest.raises(ConfigError, match="learner.lstm_unroll"):
        LearnerConfig(lstm_unroll=0)
