"""M2TD3 and M2-DDPG in the adversarial external-force setting (seed Appendix J, eqs. 12-17).

One adversary policy ξ_θa(s) replaces the N candidates: its action a_a ∈ [-1, 1]^k sets the force
(``ω = l + (a_a + 1)/2 · (u - l)``, like RARL's adversary). The critic is Q(s, a_p, a_a) (in force
units); its target uses the target policies, y = r + γ(1 - h) min_j Q'_j(s', μ'(s'), ξ'(s')) with
TD3's smoothing on both actions (none for M2-DDPG). Every ``policy_delay`` steps the protagonist
ascends and the adversary descends the same objective mean_i Q_φ1(s_i, μ(s_i), ξ(s_i)),
simultaneously (eq. 17), and both targets follow by Polyak averaging. The adversary policy lives
in ``LearnerState.adversary`` (an :class:`AdversaryPolicy`).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from m2td3.algorithms.base import (
    AdversaryPolicy,
    Algorithm,
    Batch,
    EnvSpec,
    Hyperparameters,
    LearnerState,
)
from m2td3.algorithms.omega_maps import action_to_omega
from m2td3.algorithms.td3 import (
    Learner,
    adam_step,
    algorithm_record,
    compiled_policy,
    critic_step,
    example_inputs,
    init_networks,
    initial_state,
    make_learner,
    no_delayed_update,
    policy,
    polyak,
    polyak_average,
    q1,
    reference_omega,
    smoothed_action,
)


def update(
    learner: Learner,
    adversary: Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """The learning of one environment step: the critic step on ξ'(s'), then every T_freq steps
    the simultaneous step of both policies and the targets (seed Appendix J)."""
    batch = Batch.from_rows(rows, learner.spec)
    key, k_critic, k_actor = jax.random.split(state.key, 3)
    k_action, k_force = jax.random.split(k_critic)
    next_action = smoothed_action(learner, state.nets.actor_target, batch.next_obs, k_action)
    own = state.adversary_policy
    next_force = smoothed_force(learner, adversary, own.actor_target, batch, k_force)
    nets, critic_loss = critic_step(learner, state.nets, batch, next_action, next_force)
    state = state.replace(nets=nets, key=key, critic_loss=critic_loss)
    state = jax.lax.cond(
        step % learner.hp.policy_delay == 0,
        partial(delayed_update, learner, adversary),
        no_delayed_update,
        state,
        batch,
        k_actor,
        last_episode_length,
    )
    return state, {"critic_loss": state.critic_loss, "actor_loss": state.actor_loss}


def smoothed_force(
    learner: Learner, adversary: Learner, actor_target: jax.Array, batch: Batch, key: jax.Array
) -> jax.Array:
    """ξ'(s') with TD3's target smoothing on the adversary's action (in the unit box)."""
    hp = learner.hp
    noise = jnp.clip(
        jax.random.normal(key, batch.omega.shape) * hp.target_action_noise,
        -hp.target_action_clip,
        hp.target_action_clip,
    )
    return action_to_omega(learner, policy(adversary, actor_target, batch.next_obs) + noise)


def delayed_update(
    learner: Learner,
    adversary: Learner,
    state: LearnerState,
    batch: Batch,
    key: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """Eq. (17): θ_p ascends and θ_a descends mean_i Q_φ1(s_i, μ(s_i), ξ(s_i)) at once; then
    both policies' targets and the critics' follow."""
    hp, nets, own = learner.hp, state.nets, state.adversary_policy

    def objective(theta_p: jax.Array, theta_a: jax.Array) -> jax.Array:
        action = policy(learner, theta_p, batch.obs)
        force = action_to_omega(learner, policy(adversary, theta_a, batch.obs))
        return jnp.mean(q1(learner, nets.critic, batch.obs, action, force))

    value, (grad_p, grad_a) = jax.value_and_grad(objective, argnums=(0, 1))(nets.actor, own.actor)
    actor, actor_opt = adam_step(hp.lr_actor, nets.actor, -grad_p, nets.actor_opt)  # ascent
    updates, adv_opt = optax.adam(hp.lr_actor).update(grad_a, own.actor_opt, own.actor)
    adv_actor = optax.apply_updates(own.actor, updates)  # descent, simultaneously
    own = AdversaryPolicy(adv_actor, polyak_average(own.actor_target, adv_actor, hp.tau), adv_opt)
    nets = polyak(nets.replace(actor=actor, actor_opt=actor_opt), hp.tau)
    return state.replace(nets=nets, adversary=own, actor_loss=-value)


def adversary_learner(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Learner:
    """ξ_θa's network: a policy from s to a_a ∈ [-1, 1]^k (its critic is never used: the
    adversary learns on the protagonist's)."""
    adversary_spec = dataclasses.replace(spec, action_dim=spec.omega_dim, max_action=1.0)
    return make_learner(adversary_spec, hp, total_steps, critic_takes_omega=False)


def init_adversary(adversary: Learner, key: jax.Array) -> AdversaryPolicy:
    obs, _ = example_inputs(adversary.spec, critic_takes_omega=False)
    actor = adversary.actor_flat.ravel(adversary.actor.init(key, obs))
    return AdversaryPolicy(actor, jnp.copy(actor), optax.adam(adversary.hp.lr_actor).init(actor))


def init(learner: Learner, adversary: Learner, key: jax.Array) -> LearnerState:
    k_nets, k_adversary, k_state = jax.random.split(key, 3)
    policy_state = init_adversary(adversary, k_adversary)
    return initial_state(init_networks(learner, k_nets), k_state, adversary=policy_state)


def step_omega(
    adversary: Learner,
    state: LearnerState,
    obs: np.ndarray,
    rng: np.random.Generator,
    step: int,
) -> np.ndarray:
    """The force of the next step (host side): U(Ω) during the warm-up, else ξ(s) + noise."""
    hp, spec = adversary.hp, adversary.spec
    if step <= hp.start_steps:
        return rng.uniform(spec.omega_low, spec.omega_high)
    action = np.asarray(compiled_policy(adversary, state.adversary_policy.actor, obs[None]))[0]
    return action_to_omega(spec, action + rng.normal(0.0, hp.action_noise, action.shape))


def adversary_params(adversary: Learner, state: LearnerState) -> Any:
    return adversary.actor_flat.unravel(state.adversary_policy.actor)


def make(name: str, spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    learner = make_learner(spec, hp, total_steps, critic_takes_omega=True)
    adversary = adversary_learner(spec, hp, total_steps)
    algorithm = algorithm_record(
        name,
        learner,
        init=partial(init, learner, adversary),
        update=partial(update, learner, adversary),
        episode_omega=reference_omega,
    )
    return dataclasses.replace(
        algorithm,
        step_omega=partial(step_omega, adversary),
        adversary_params=partial(adversary_params, adversary),
    )


def make_m2td3_adversarial(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make("m2td3-adv", spec, hp, total_steps)


def make_m2ddpg_adversarial(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make("m2ddpg-adv", spec, hp, total_steps)
