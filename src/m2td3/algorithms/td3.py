"""TD3 (trained at the reference ω) and domain randomisation DR (ω ~ U(Ω) per episode).

Both use a critic on (s, a) (seed Appendix C) and TD3's actor step: ascent on
mean_i Q_φ1(s_i, μ_θ(s_i)).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.base import Algorithm, EnvSpec, Hyperparameters
from m2td3.algorithms.learner import Parts, assemble


def td3_actor_step(parts: Parts):
    def step(nets, own, batch, key, last_episode_length):
        def loss_fn(actor_params):
            action = parts.policy(actor_params, batch.obs)
            return -jnp.mean(parts.q1(nets.critic, batch.obs, action, batch.omega))

        loss, grads = jax.value_and_grad(loss_fn)(nets.actor)
        actor, actor_opt = parts.apply_actor_grads(nets, grads)
        return actor, actor_opt, own, loss  # TD3 keeps no state of its own (None)

    return step


def make_td3_learner(
    name: str,
    spec: EnvSpec,
    hp: Hyperparameters,
    total_steps: int,
    episode_omega=lambda state, rng, step: None,
) -> Algorithm:
    """A TD3 (or, with DDPG's defaults, DDPG) learner with a critic on (s, a)."""
    parts = Parts(spec, hp, total_steps, use_omega=False)
    return assemble(
        name, parts, td3_actor_step(parts), lambda key: None, episode_omega=episode_omega
    )


def make_td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """TD3 at the reference ω (the env keeps its nominal parameters)."""
    return make_td3_learner("td3", spec, hp, total_steps)


def uniform_omega(spec: EnvSpec, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(spec.omega_low, spec.omega_high)


def make_dr(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """Domain randomisation: TD3 with ω ~ U(Ω) drawn for every episode (or every step with
    ``omega_per_step``: random forces in the setting of Appendix J)."""
    algorithm = make_td3_learner(
        "dr", spec, hp, total_steps, episode_omega=lambda state, rng, step: uniform_omega(spec, rng)
    )
    if hp.omega_per_step:
        algorithm = dataclasses.replace(
            algorithm, step_omega=lambda state, obs, rng, step: uniform_omega(spec, rng)
        )
    return algorithm
