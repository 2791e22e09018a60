"""M3DDPG in the ω setting (seed §C, Table 6): Q(s, a, ω) with an adversarial inner minimum.

The target is ``y = r + γ(1 - h) Q'(s', μ'(s'), ω')`` with ``ω' ≈ argmin_ω' Q'(s', μ'(s'), ω')``
approximated, as the M3DDPG paper approximates its inner minimisation, by one normalised gradient
step from the stored ω: ``ω' = Π_Ω(ω - ε·len ⊙ d/‖d‖)`` with ``d = len ⊙ ∇_ω Q'`` (the gradient in
unit-box coordinates) and ``ε = adversary_step``. The actor ascends
``mean_i Q(s_i, μ(s_i), ω_i')`` with ω_i' the same one-step adversary at the current policy.
Episodes draw ω ~ U(Ω) as DR does. One critic, no target smoothing, no delay (presets.DDPG).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from m2td3.algorithms.base import Algorithm, Batch, EnvSpec, Hyperparameters, Networks
from m2td3.algorithms.learner import Parts, assemble
from m2td3.algorithms.td3 import uniform_omega


def adversarial_omega(
    parts: Parts, critic_flat: jax.Array, obs: jax.Array, action: jax.Array, omega: jax.Array
) -> jax.Array:
    """One normalised descent step of Q_φ1(s, a, ·) from ω, projected onto Ω (per sample)."""
    grads = jax.grad(lambda w: parts.q1(critic_flat, obs, action, w).sum())(omega)
    direction = grads * parts.omega_length  # ∂Q/∂u in the unit box u = (ω - l) / len
    norm = jnp.linalg.norm(direction, axis=-1, keepdims=True)
    unit = jnp.where(norm > 0, direction / jnp.maximum(norm, 1e-12), 0.0)
    step = parts.hp.adversary_step * parts.omega_length * unit
    return jnp.clip(omega - step, parts.omega_low, parts.omega_high)


def _target_omega(parts: Parts, nets: Networks, batch: Batch, next_action, key, step, extra):
    return jax.lax.stop_gradient(
        adversarial_omega(parts, nets.critic_target, batch.next_obs, next_action, batch.omega)
    )


def make_m3ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    parts = Parts(spec, hp, total_steps, use_omega=True, omega_target=_target_omega)

    def actor_step(nets, own, batch, key, last_episode_length):
        action = parts.policy(nets.actor, batch.obs)
        worst = jax.lax.stop_gradient(
            adversarial_omega(parts, nets.critic, batch.obs, action, batch.omega)
        )

        def loss_fn(actor_params):
            return -jnp.mean(
                parts.q1(nets.critic, batch.obs, parts.policy(actor_params, batch.obs), worst)
            )

        loss, grads = jax.value_and_grad(loss_fn)(nets.actor)
        actor, actor_opt = parts.apply_actor_grads(nets, grads)
        return actor, actor_opt, own, loss  # no state of its own (None)

    algorithm = assemble(
        "m3ddpg",
        parts,
        actor_step,
        lambda key: None,
        episode_omega=lambda state, rng, step: uniform_omega(spec, rng),
    )
    if hp.omega_per_step:  # the force setting: random forces while acting, as DR's
        algorithm = dataclasses.replace(
            algorithm, step_omega=lambda state, obs, rng, step: uniform_omega(spec, rng)
        )
    return algorithm
