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

import jax
import jax.numpy as jnp
import numpy as np
import optax

from m2td3.algorithms.base import (
    AdversaryPolicy,
    Algorithm,
    EnvSpec,
    Hyperparameters,
    LearnerState,
)
from m2td3.algorithms.flat import Flattener
from m2td3.algorithms.learner import Parts, assemble
from m2td3.algorithms.networks import Actor
from m2td3.algorithms.omega_maps import action_to_omega


class Adversary:
    def __init__(self, parts: Parts):
        spec, hp = parts.spec, parts.hp
        self.parts = parts
        self.actor = Actor(spec.omega_dim, 1.0, tuple(hp.hidden))
        self.flat = Flattener(
            jax.eval_shape(self.actor.init, jax.random.PRNGKey(0), jnp.zeros((1, spec.obs_dim)))
        )
        self.tx = optax.adam(hp.lr_actor)

    def init(self, key: jax.Array) -> AdversaryPolicy:
        actor = self.flat.ravel(self.actor.init(key, jnp.zeros((1, self.parts.spec.obs_dim))))
        return AdversaryPolicy(actor, jnp.copy(actor), self.tx.init(actor))

    def act(self, actor: jax.Array, obs: jax.Array) -> jax.Array:
        return self.actor.apply(self.flat.unravel(actor), obs)

    def force(self, action: jax.Array) -> jax.Array:
        """The force ξ's action selects, in float32 (Ω's bounds as the critic sees them)."""
        return action_to_omega(self.parts, action)

    def target_omega(self, parts, nets, batch, next_action, key, step, extra: AdversaryPolicy):
        """ξ'(s') with TD3's target smoothing on the adversary's action."""
        hp = parts.hp
        noise = jnp.clip(
            jax.random.normal(key, batch.omega.shape) * hp.target_action_noise,
            -hp.target_action_clip,
            hp.target_action_clip,
        )
        return self.force(self.act(extra.actor_target, batch.next_obs) + noise)

    def actor_step(self, nets, adversary: AdversaryPolicy, batch, key, last_episode_length):
        parts = self.parts

        def objective(theta_p, theta_a):
            action = parts.policy(theta_p, batch.obs)
            force = self.force(self.act(theta_a, batch.obs))
            return jnp.mean(parts.q1(nets.critic, batch.obs, action, force))

        value, (grad_p, grad_a) = jax.value_and_grad(objective, argnums=(0, 1))(
            nets.actor, adversary.actor
        )
        actor, actor_opt = parts.apply_actor_grads(nets, -grad_p)  # ascent (eq. 17)
        updates, adv_opt = self.tx.update(grad_a, adversary.actor_opt, adversary.actor)
        adv_actor = optax.apply_updates(adversary.actor, updates)  # descent, simultaneously
        tau = parts.hp.tau
        adversary = AdversaryPolicy(
            adv_actor, (1.0 - tau) * adversary.actor_target + tau * adv_actor, adv_opt
        )
        return actor, actor_opt, adversary, -value


def _make(name: str, spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    parts = Parts(spec, hp, total_steps, use_omega=True)
    adversary = Adversary(parts)
    parts.omega_target = adversary.target_omega  # the critic's target force is ξ'(s')
    act_adversary = jax.jit(adversary.act)

    def step_omega(
        state: LearnerState, obs: np.ndarray, rng: np.random.Generator, step: int
    ) -> np.ndarray:
        if step <= hp.start_steps:
            return rng.uniform(spec.omega_low, spec.omega_high)
        action = np.asarray(act_adversary(state.adversary.actor, obs[None]))[0]
        return action_to_omega(spec, action + rng.normal(0.0, hp.action_noise, action.shape))

    algorithm = assemble(
        name,
        parts,
        adversary.actor_step,
        adversary.init,
        episode_omega=lambda state, rng, step: None,
        own_slot="adversary",
    )
    return dataclasses.replace(
        algorithm,
        step_omega=step_omega,
        adversary_params=lambda state: adversary.flat.unravel(state.adversary.actor),
    )


def make_m2td3_adversarial(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return _make("m2td3-adv", spec, hp, total_steps)


def make_m2ddpg_adversarial(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return _make("m2ddpg-adv", spec, hp, total_steps)
