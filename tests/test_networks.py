"""The LSTM torso: resets equal fresh starts, and a sequential reference matches."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_picker.agents import networks


def test_mlp_shapes():
    mlp = networks.MLP((32, 32, 4))
    params = mlp.init(jax.random.key(0), jnp.zeros((5, 7)))
    assert mlp.apply(params, jnp.ones((5, 7))).shape == (5, 4)


def test_reset_equals_a_fresh_carry_and_matches_stepwise_calls():
    T, B, F, H = 6, 3, 4, 8
    lstm = networks.ResetLSTM(H)
    x = jax.random.normal(jax.random.key(1), (T, B, F))
    reset = jnp.zeros((T, B), bool).at[3, 1].set(True)
    carry0 = networks.zero_carry(B, H)
    params = lstm.init(jax.random.key(2), carry0, x, reset)
    _, out = lstm.apply(params, carry0, x, reset)
    # Row 1 from step 3 on equals a fresh run over x[3:].
    _, fresh = lstm.apply(params, networks.zero_carry(B, H), x[3:], jnp.zeros((T - 3, B), bool))
    np.testing.assert_allclose(out[3:, 1], fresh[:, 1], atol=1e-6)
    # Other rows are unaffected by row 1's reset.
    _, no_reset = lstm.apply(params, carry0, x, jnp.zeros((T, B), bool))
    np.testing.assert_allclose(out[:, 0], no_reset[:, 0], atol=1e-6)
    assert float(jnp.abs(out[3:, 1] - no_reset[3:, 1]).max()) > 1e-4
    # Step-by-step calls with the carry threaded through give the same outputs.
    carry = carry0
    for t in range(T):
        carry, y = lstm.apply(params, carry, x[t:t + 1], reset[t:t + 1])
        np.testing.assert_allclose(y[0], out[t], atol=1e-6)
