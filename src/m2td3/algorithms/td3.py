"""TD3 (trained at the reference ω) and domain randomisation DR (ω ~ U(Ω) per episode).

Both use a critic on (s, a) (seed Appendix C) and TD3's actor step: ascent on
mean_i Q_φ1(s_i, μ_θ(s_i)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.base import Algorithm, EnvSpec, Hyperparameters
from m2td3.algorithms.learner import Parts, assemble


def td3_actor_step(parts: Parts):
    def step(nets, candidates, batch, key, last_episode_length):
        def loss_fn(actor_params):
            action = parts.policy(actor_params, batch.obs)
            return -jnp.mean(parts.q1(nets.critic, batch.obs, action, batch.omega))

        loss, grads = jax.value_and_grad(loss_fn)(nets.actor)
        actor, actor_opt = parts.apply_actor_grads(nets, grads)
        return actor, actor_opt, candidates, loss

    return step


def make_td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    parts = Parts(spec, hp, total_steps, use_omega=False)
    return assemble(
        "td3",
        parts,
        td3_actor_step(parts),
        lambda key: None,
        episode_omega=lambda state, rng, step: None,
    )


def uniform_omega(spec: EnvSpec, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(spec.omega_low, spec.omega_high)


def make_dr(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    parts = Parts(spec, hp, total_steps, use_omega=False)
    return assemble(
        "dr",
        parts,
        td3_actor_step(parts),
        lambda key: None,
        episode_omega=lambda state, rng, step: uniform_omega(spec, rng),
    )
