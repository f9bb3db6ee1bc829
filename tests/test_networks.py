"""Networks: the LSTM encoder against a numpy LSTM, resets, and step/sequence agreement."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_picker._validate import ConfigError
from mjx_picker.agents import networks
from mjx_picker.agents.base import window_features


def test_mlp_shapes():
    mlp = networks.MLP((32, 32, 4))
    params = mlp.init(jax.random.key(0), jnp.zeros((5, 7)))
    assert mlp.apply(params, jnp.ones((5, 7))).shape == (5, 4)


def _numpy_lstm(params, x, reset):
    p = params["params"]
    w_x, b, w_h = (np.asarray(p["input_proj"]["kernel"]), np.asarray(p["input_proj"]["bias"]),
                   np.asarray(p["w_h"]))
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))
    T, B, _ = x.shape
    H = w_h.shape[0]
    c, h = np.zeros((B, H)), np.zeros((B, H))
    out = []
    for t in range(T):
        c[reset[t]], h[reset[t]] = 0.0, 0.0
        z = x[t] @ w_x + b + h @ w_h
        i, f, g, o = np.split(z, 4, axis=-1)
        c = sig(f) * c + sig(i) * np.tanh(g)
        h = sig(o) * np.tanh(c)
        out.append(h.copy())
    return np.stack(out)


def test_lstm_matches_numpy_and_resets():
    T, B, F, H = 6, 3, 4, 8
    enc = networks.Encoder(H)
    x = np.asarray(jax.random.normal(jax.random.key(1), (T, B, F)))
    reset = np.zeros((T, B), bool)
    reset[3, 1] = True
    carry0 = networks.zero_carry(B, H)
    params = enc.init(jax.random.key(2), carry0, x, reset, method="sequence")
    _, out = enc.apply(params, carry0, x, reset, method="sequence")
    np.testing.assert_allclose(out, _numpy_lstm(params, x, reset), atol=1e-5)
    # Row 1 from step 3 on equals a fresh run over x[3:]; other rows are unaffected.
    _, fresh = enc.apply(params, networks.zero_carry(B, H), x[3:], np.zeros((T - 3, B), bool), method="sequence")
    np.testing.assert_allclose(out[3:, 1], fresh[:, 1], atol=1e-6)
    _, no_reset = enc.apply(params, carry0, x, np.zeros((T, B), bool), method="sequence")
    np.testing.assert_allclose(out[:, 0], no_reset[:, 0], atol=1e-6)
    assert float(jnp.abs(out[3:, 1] - no_reset[3:, 1]).max()) > 1e-4
    # Step-by-step calls give the same outputs.
    carry = carry0
    for t in range(T):
        carry, y = enc.apply(params, carry, x[t], reset[t], method="step")
        np.testing.assert_allclose(y, out[t], atol=1e-6)


def test_lstm_unroll_changes_the_program_not_the_numbers():
    T, B, F, H = 7, 3, 4, 8
    x = np.asarray(jax.random.normal(jax.random.key(3), (T, B, F)))
    reset = np.zeros((T, B), bool)
    reset[4, 2] = True
    carry0 = networks.zero_carry(B, H)
    params = networks.Encoder(H).init(jax.random.key(4), carry0, x, reset, method="sequence")
    reference = _numpy_lstm(params, x, reset)

    def loss(p, unroll):
        _, h = networks.Encoder(H, unroll=unroll).apply(p, carry0, x, reset, method="sequence")
        return jnp.sum(h ** 2), h
    grads = {}
    for unroll in (1, 3, T):  # 3 leaves a remainder of the 7 steps
        (_, out), grads[unroll] = jax.value_and_grad(loss, has_aux=True)(params, unroll)
        np.testing.assert_allclose(out, reference, atol=1e-5)
    # The setting reaches the scan (else the equality above would hold trivially).
    assert "unroll=3" in str(jax.make_jaxpr(lambda p: loss(p, 3)[0])(params))
    for unroll in (3, T):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), grads[1], grads[unroll])
    with pytest.raises(ConfigError, match="Encoder.unroll"):
        networks.Encoder(H, unroll=0).init(jax.random.key(4), carry0, x, reset, method="sequence")


def test_window_features_burn_in_only_warms_the_carry():
    T, B, F, H, burn = 7, 2, 3, 5, 3
    enc = networks.Encoder(H)
    k1, k2 = jax.random.split(jax.random.key(3))
    obs = jax.random.normal(k1, (T, B, F))
    next_obs = jax.random.normal(k2, (T, B, F))
    first = jnp.zeros((T, B), bool)
    carry0 = networks.zero_carry(B, H)
    params = enc.init(jax.random.key(4), carry0, obs, first, method="sequence")
    feats, next_feats = window_features(enc, params, carry0, obs, next_obs, first, burn)
    carries, full = enc.apply(params, carry0, obs, first, method="sequence")
    np.testing.assert_allclose(feats, full[burn:], atol=1e-6)
    # Next features continue the carry that consumed obs[t] with next_obs[t].
    for t in range(burn, T):
        c_t = jax.tree.map(lambda c: c[t], carries)
        _, expect = enc.apply(params, c_t, next_obs[t], method="step")
        np.testing.assert_allclose(next_feats[t - burn], expect, atol=1e-6)
    # No gradient reaches the burn-in observations.
    g = jax.grad(lambda o: jnp.sum(window_features(enc, params, carry0, o, next_obs, first, burn)[0]))(obs)
    assert float(jnp.abs(g[:burn]).max()) == 0.0
    assert float(jnp.abs(g[burn:]).max()) > 0.0


def test_identity_encoder_without_lstm():
    enc = networks.Encoder(0)
    x = jnp.ones((2, 3, 4))
    carry, y = enc.apply({}, (), x, jnp.zeros((2, 3), bool), method="sequence")
    assert carry == () and y is x


def test_actor_final_scale_starts_the_policy_at_zero():
    obs = jnp.ones((4, 3))
    for stochastic in (False, True):
        actor = networks.Actor(2, (8,), stochastic=stochastic, final_scale=0.0)
        carry = ()
        params = actor.init(jax.random.key(0), carry, obs[None], jnp.zeros((1, 4), bool))
        _, feats = actor.apply(params, carry, obs, None, method="step")
        out = actor.apply(params, feats, method="head_out")
        mean = out[0] if stochastic else out
        np.testing.assert_array_equal(mean, 0.0)  # zero kernel, zero bias
    # Only the output layer's initial kernel is scaled.
    init = lambda scale: networks.Actor(2, (8,), stochastic=False, final_scale=scale).init(  # noqa: E731
        jax.random.key(0), (), obs[None], jnp.zeros((1, 4), bool))["params"]["head"]
    p1, p2 = init(1.0), init(0.5)
    np.testing.assert_allclose(p2["Dense_1"]["kernel"], 0.5 * p1["Dense_1"]["kernel"], rtol=1e-6)
    np.testing.assert_array_equal(p2["Dense_0"]["kernel"], p1["Dense_0"]["kernel"])


def test_layer_norm_mlp_matches_numpy():
    mlp = networks.MLP((6, 3), layer_norm=True)
    x = np.asarray(jax.random.normal(jax.random.key(1), (4, 5)))
    params = mlp.init(jax.random.key(0), jnp.zeros((4, 5)))
    p = params["params"]
    ln = p["LayerNorm_0"]
    assert set(ln) == {"scale", "bias"}
    ln = {"scale": np.asarray(ln["scale"]) * 1.5, "bias": np.asarray(ln["bias"]) + 0.25}  # not the identity
    params = {"params": {**p, "LayerNorm_0": ln}}
    h = x @ np.asarray(p["Dense_0"]["kernel"]) + np.asarray(p["Dense_0"]["bias"])
    h = (h - h.mean(-1, keepdims=True)) / np.sqrt(h.var(-1, keepdims=True) + 1e-6) * ln["scale"] + ln["bias"]
    y = np.maximum(h, 0.0) @ np.asarray(p["Dense_1"]["kernel"]) + np.asarray(p["Dense_1"]["bias"])
    np.testing.assert_allclose(np.asarray(mlp.apply(params, x)), y, rtol=1e-5, atol=1e-5)


def test_critic_hidden_and_layer_norm_shape_the_critics_only():
    from mjx_picker.agents import make_ddpg, make_dqn, make_sac
    from mjx_picker.agents.base import LearnerConfig

    cfg = LearnerConfig(hidden=(8,), critic_hidden=(32, 16), critic_layer_norm=True)
    sac = make_sac(5, 2, cfg).init(jax.random.key(0))
    assert sac.actor["params"]["head"]["Dense_0"]["kernel"].shape == (5, 8)  # the actor keeps ``hidden``
    head = sac.critic["params"]["head"]  # two critics on axis 0, input obs + action
    assert head["Dense_0"]["kernel"].shape == (2, 7, 32) and head["Dense_1"]["kernel"].shape == (2, 32, 16)
    assert head["LayerNorm_1"]["scale"].shape == (2, 16) and "LayerNorm_2" not in head
    ddpg = make_ddpg(5, 2, cfg).init(jax.random.key(0))
    assert ddpg.critic["params"]["head"]["LayerNorm_0"]["scale"].shape == (32,)
    dqn = make_dqn(5, 3, cfg).init(jax.random.key(0))
    assert jax.tree.leaves(dqn)  # builds with the same fields
    plain = make_sac(5, 2, LearnerConfig(hidden=(8,))).init(jax.random.key(0))
    assert "LayerNorm_0" not in plain.critic["params"]["head"]
    assert plain.critic["params"]["head"]["Dense_0"]["kernel"].shape == (2, 7, 8)
