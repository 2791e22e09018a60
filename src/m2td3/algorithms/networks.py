"""Policy and critic MLPs (seed Appendix C: two hidden layers of 256, ReLU).

Weights and biases are initialised as PyTorch's ``nn.Linear`` does (uniform in ±1/√fan_in), as in
TD3 and the official code, so learning dynamics match the reference implementations.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def _torch_uniform(fan_in: int):
    bound = 1.0 / jnp.sqrt(fan_in)

    def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class MLP(nn.Module):
    """Dense layers with ReLU between them; PyTorch-style initialisation."""

    features: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            init = _torch_uniform(x.shape[-1])
            x = nn.Dense(width, kernel_init=init, bias_init=init, name=f"dense_{i}")(x)
            if i < len(self.features) - 1:
                x = nn.relu(x)
        return x


class Actor(nn.Module):
    """Deterministic policy μ_θ(s) = max_action · tanh(MLP(s))."""

    action_dim: int
    max_action: float
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.max_action * jnp.tanh(MLP((*self.hidden, self.action_dim))(obs))


class Critic(nn.Module):
    """Q_φ(x) on the concatenated input x = (s, a) or (s, a, ω); output shape (batch,).

    Twin critics are parameter vectors of this module stacked on a leading axis (2 for TD3) and
    applied with ``jax.vmap`` (td3.critics_q), so Q_φ1 alone costs one critic.
    """

    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, inputs: jax.Array) -> jax.Array:
        return MLP((*self.hidden, 1))(inputs)[..., 0]
