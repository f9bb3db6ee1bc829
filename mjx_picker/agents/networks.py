"""Flax Linen networks shared by the learners: MLPs and an LSTM torso with resets.

Linen fits the pure ``(params, apply)`` style the learners use: parameters are a
pytree in the learner state, ``apply`` is a pure function, and brax's network
factories follow the same shape.

The LSTM torso runs over a time-major sequence ``(T, B, features)`` with a
``reset`` mask ``(T, B)``: where ``reset[t, b]`` is True the carry of row b is
zeroed *before* step t, so a sequence may span episode boundaries (paper A, Fig. 9,
puts the LSTM in both the actor and the critic).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LSTMCarry = tuple[jax.Array, jax.Array]


class MLP(nn.Module):
    """Dense layers with an activation between them (none after the last)."""

    layer_sizes: Sequence[int]
    activation: Callable[[jax.Array], jax.Array] = nn.relu
    activate_final: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, size in enumerate(self.layer_sizes):
            x = nn.Dense(size, kernel_init=nn.initializers.lecun_uniform())(x)
            if i < len(self.layer_sizes) - 1 or self.activate_final:
                x = self.activation(x)
        return x


class ResetLSTM(nn.Module):
    """An LSTM over ``(T, B, F)`` inputs whose carry is zeroed where ``reset`` is True."""

    hidden_size: int

    @nn.compact
    def __call__(self, carry: LSTMCarry, inputs: jax.Array, reset: jax.Array) -> tuple[LSTMCarry, jax.Array]:
        cell = nn.OptimizedLSTMCell(self.hidden_size)

        def step(cell, carry, xs):
            x, r = xs
            carry = jax.tree.map(lambda c: jnp.where(r[:, None], 0.0, c), carry)
            return cell(carry, x)

        scan = nn.scan(step, variable_broadcast="params", split_rngs={"params": False}, in_axes=0, out_axes=0)
        return scan(cell, carry, (inputs, reset))


def zero_carry(batch_size: int, hidden_size: int) -> LSTMCarry:
    """The LSTM carry at the start of an episode."""
    zeros = jnp.zeros((batch_size, hidden_size))
    return zeros, zeros
