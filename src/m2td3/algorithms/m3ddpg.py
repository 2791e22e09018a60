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
from functools import partial

import jax
import jax.numpy as jnp

from m2td3.algorithms.base import Algorithm, Batch, EnvSpec, Hyperparameters, LearnerState
from m2td3.algorithms.td3 import (
    Learner,
    adam_step,
    algorithm_record,
    critic_step,
    make_learner,
    no_delayed_update,
    policy,
    polyak,
    q1,
    smoothed_action,
    uniform_episode_omega,
    uniform_step_omega,
)
from m2td3.algorithms.td3 import init as td3_init


def update(
    learner: Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """The learning of one environment step: the critic's target at the one-step adversarial ω',
    then every T_freq steps the actor's ascent at it and the targets."""
    batch = Batch.from_rows(rows, learner.spec)
    key, k_critic, k_actor = jax.random.split(state.key, 3)
    k_action, _ = jax.random.split(k_critic)  # the second key: M2TD3's ω noise, none here
    next_action = smoothed_action(learner, state.nets.actor_target, batch.next_obs, k_action)
    next_omega = jax.lax.stop_gradient(
        adversarial_omega(
            learner, state.nets.critic_target, batch.next_obs, next_action, batch.omega
        )
    )
    nets, critic_loss = critic_step(learner, state.nets, batch, next_action, next_omega)
    state = state.replace(nets=nets, key=key, critic_loss=critic_loss)
    state = jax.lax.cond(
        step % learner.hp.policy_delay == 0,
        partial(delayed_update, learner),
        no_delayed_update,
        state,
        batch,
        k_actor,
        last_episode_length,
    )
    return state, {"critic_loss": state.critic_loss, "actor_loss": state.actor_loss}


def delayed_update(
    learner: Learner,
    state: LearnerState,
    batch: Batch,
    key: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """θ ascends mean_i Q_φ1(s_i, μ_θ(s_i), ω_i') at the current policy's adversarial ω'; then
    the targets."""
    nets = state.nets
    action = policy(learner, nets.actor, batch.obs)
    worst = jax.lax.stop_gradient(
        adversarial_omega(learner, nets.critic, batch.obs, action, batch.omega)
    )

    def loss_fn(theta: jax.Array) -> jax.Array:
        return -jnp.mean(
            q1(learner, nets.critic, batch.obs, policy(learner, theta, batch.obs), worst)
        )

    loss, grads = jax.value_and_grad(loss_fn)(nets.actor)
    actor, actor_opt = adam_step(learner.hp.lr_actor, nets.actor, grads, nets.actor_opt)
    nets = polyak(nets.replace(actor=actor, actor_opt=actor_opt), learner.hp.tau)
    return state.replace(nets=nets, actor_loss=loss)


def adversarial_omega(
    learner: Learner, critic_flat: jax.Array, obs: jax.Array, action: jax.Array, omega: jax.Array
) -> jax.Array:
    """One normalised descent step of Q_φ1(s, a, ·) from ω, projected onto Ω (per sample)."""
    grads = jax.grad(lambda w: q1(learner, critic_flat, obs, action, w).sum())(omega)
    direction = grads * learner.omega_length  # ∂Q/∂u in the unit box u = (ω - l) / len
    norm = jnp.linalg.norm(direction, axis=-1, keepdims=True)
    unit = jnp.where(norm > 0, direction / jnp.maximum(norm, 1e-12), 0.0)
    step = learner.hp.adversary_step * learner.omega_length * unit
    return jnp.clip(omega - step, learner.omega_low, learner.omega_high)


def make_m3ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    learner = make_learner(spec, hp, total_steps, critic_takes_omega=True)
    algorithm = algorithm_record(
        "m3ddpg",
        learner,
        init=partial(td3_init, learner),  # no state of its own
        update=partial(update, learner),
        episode_omega=partial(uniform_episode_omega, spec),
    )
    if hp.omega_per_step:  # the force setting: random forces while acting, as DR's
        algorithm = dataclasses.replace(algorithm, step_omega=partial(uniform_step_omega, spec))
    return algorithm
