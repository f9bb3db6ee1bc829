"""Flax Linen networks of the learners: MLPs, a resettable LSTM, actors and critics.

Linen fits the pure ``(params, apply)`` style the learners use: parameters are a
pytree in the learner state, ``apply`` is a pure function, and brax's network
factories follow the same shape.

Every actor and critic has an *encoder* in front of its MLP head. With
``lstm_size == 0`` the encoder is the identity and the carry is the empty tuple,
so the MLP agents and the LSTM agents (paper A, Fig. 9: the LSTM sits in both the
actor and the critic) share one code path. Sequences are time-major ``(T, B, F)``
with a ``reset`` mask ``(T, B)``: where ``reset[t, b]`` is True the carry of row
``b`` is zeroed *before* step ``t``, so a window may span episode boundaries.

The LSTM hoists the input projection out of the time loop: ``x @ W_x + b`` is one
matrix product over all ``T * B`` rows, and the scan only carries ``h @ W_h``
(``flax.linen.OptimizedLSTMCell`` does both products inside every step); see
``benchmarks/lstm_update.py`` for the measured difference.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_picker._validate import check_int_range

LSTMCarry = tuple[jax.Array, jax.Array]


class MLP(nn.Module):
    """Dense layers with an activation between them (none after the last)."""

    layer_sizes: Sequence[int]
    activation: Callable[[jax.Array], jax.Array] = nn.relu
    activate_final: bool = False
    final_scale: float = 1.0  # multiplies the last layer's initial kernel
    layer_norm: bool = False  # LayerNorm after every hidden Dense, before the activation

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        base_init = nn.initializers.lecun_uniform()
        last = len(self.layer_sizes) - 1
        for i, size in enumerate(self.layer_sizes):
            init = base_init
            if i == last and self.final_scale != 1.0:
                init = lambda key, shape, dtype=jnp.float32, s=self.final_scale: s * base_init(key, shape, dtype)  # noqa: E731
            x = nn.Dense(size, kernel_init=init)(x)
            if i < last and self.layer_norm:
                x = nn.LayerNorm()(x)
            if i < last or self.activate_final:
                x = self.activation(x)
        return x


def zero_carry(batch_shape: int | tuple[int, ...], hidden_size: int):
    """The encoder carry at the start of an episode (``()`` without an LSTM)."""
    if hidden_size == 0:
        return ()
    shape = (batch_shape,) if isinstance(batch_shape, int) else tuple(batch_shape)
    zeros = jnp.zeros(shape + (hidden_size,))
    return zeros, zeros


def _mask_carry(carry, reset: jax.Array):
    return jax.tree.map(lambda c: jnp.where(reset[..., None], 0.0, c), carry)


def _lstm_cell(w_h: jax.Array, carry: LSTMCarry, z_x: jax.Array) -> LSTMCarry:
    """One LSTM step given the precomputed input projection ``z_x``; gates i, f, g, o."""
    c, h = carry
    z = z_x + h @ w_h
    i, f, g, o = jnp.split(z, 4, axis=-1)
    c = nn.sigmoid(f) * c + nn.sigmoid(i) * jnp.tanh(g)
    h = nn.sigmoid(o) * jnp.tanh(c)
    return c, h


class Encoder(nn.Module):
    """Identity (``lstm_size == 0``) or an LSTM whose carry resets on episode starts.

    ``unroll``: time steps per iteration of the scan's loop (``jax.lax.scan(unroll=...)``);
    the same numbers for any value, a different program (fewer loop iterations, a longer
    body). ``benchmarks/lstm_update.py`` times it.
    """

    lstm_size: int = 0
    unroll: int = 1

    def setup(self):
        check_int_range("Encoder.unroll", self.unroll, 1, 4096)
        if self.lstm_size:
            h = self.lstm_size
            # Forget-gate bias 1 (Jozefowicz et al., 2015); recurrent kernel orthogonal.
            bias_init = lambda key, shape, dtype=jnp.float32: jnp.zeros(shape, dtype).at[h:2 * h].set(1.0)
            self.input_proj = nn.Dense(4 * h, kernel_init=nn.initializers.lecun_uniform(), bias_init=bias_init)
            self.w_h = self.param("w_h", nn.initializers.orthogonal(), (h, 4 * h))

    def sequence(self, carry, x: jax.Array, reset: jax.Array):
        """Runs over ``(T, B, F)``; returns (carry after every step, features ``(T, B, H)``).

        ``carry_after[t]`` is the carry once ``x[t]`` has been consumed, so that
        ``step(carry_after[t], next_obs[t])`` gives the features of the next
        observation of the same episode.
        """
        if not self.lstm_size:
            return (), x
        z_x = self.input_proj(x)
        w_h = self.w_h

        def body(carry, inputs):
            z, r = inputs
            carry = _lstm_cell(w_h, _mask_carry(carry, r), z)
            return carry, carry

        _, carries = jax.lax.scan(body, carry, (z_x, reset), unroll=self.unroll)
        return carries, carries[1]

    def step(self, carry, x: jax.Array, reset: jax.Array | None = None):
        """One step on ``(..., F)`` inputs; returns (new carry, features)."""
        if not self.lstm_size:
            return (), x
        if reset is not None:
            carry = _mask_carry(carry, reset)
        carry = _lstm_cell(self.w_h, carry, self.input_proj(x))
        return carry, carry[1]


class Actor(nn.Module):
    """Encoder + MLP head. ``stochastic``: outputs (mean, log_std); else a tanh action."""

    action_size: int
    hidden: Sequence[int]
    lstm_size: int = 0
    stochastic: bool = True
    log_std_range: tuple[float, float] = (-5.0, 2.0)
    final_scale: float = 1.0
    unroll: int = 1  # the encoder's scan (Encoder.unroll)

    def setup(self):
        self.encoder = Encoder(self.lstm_size, self.unroll)
        out = 2 * self.action_size if self.stochastic else self.action_size
        self.head = MLP(tuple(self.hidden) + (out,), activation=nn.relu, final_scale=self.final_scale)

    def _out(self, feats):
        y = self.head(feats)
        if not self.stochastic:
            return jnp.tanh(y)
        mean, log_std = jnp.split(y, 2, axis=-1)
        lo, hi = self.log_std_range
        return mean, lo + 0.5 * (hi - lo) * (jnp.tanh(log_std) + 1.0)

    def sequence(self, carry, obs, reset):
        carries, feats = self.encoder.sequence(carry, obs, reset)
        return carries, feats

    def step(self, carry, obs, reset=None):
        return self.encoder.step(carry, obs, reset)

    def head_out(self, feats):
        return self._out(feats)

    def __call__(self, carry, obs, reset):
        """Initialises every parameter: a sequence pass plus the head."""
        carries, feats = self.sequence(carry, obs, reset)
        return carries, self._out(feats)


class Critic(nn.Module):
    """Encoder over observations + MLP head over (features, action) -> Q (or Q per action)."""

    hidden: Sequence[int]
    lstm_size: int = 0
    num_outputs: int = 1
    layer_norm: bool = False
    unroll: int = 1  # the encoder's scan (Encoder.unroll)

    def setup(self):
        self.encoder = Encoder(self.lstm_size, self.unroll)
        self.head = MLP(tuple(self.hidden) + (self.num_outputs,), activation=nn.relu, layer_norm=self.layer_norm)

    def sequence(self, carry, obs, reset):
        return self.encoder.sequence(carry, obs, reset)

    def step(self, carry, obs, reset=None):
        return self.encoder.step(carry, obs, reset)

    def q(self, feats, action=None):
        x = feats if action is None else jnp.concatenate([feats, action], axis=-1)
        y = self.head(x)
        return y[..., 0] if self.num_outputs == 1 else y

    def __call__(self, carry, obs, reset, action=None):
        _, feats = self.sequence(carry, obs, reset)
        return self.q(feats, action)
