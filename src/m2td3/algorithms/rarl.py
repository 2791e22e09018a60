"""RARL (Pinto et al., 2017) in the ω setting, with off-policy learners (DDPG, TD3).

A protagonist μ(s) and an adversary ν(s) act together at every step: the adversary's action
a_ν ∈ [-1, 1]^d selects ω = l + (a_ν + 1)/2 · (u - l) ∈ Ω for that step. Both are TD3 (or DDPG)
learners built from the shared skeleton: the protagonist's critic is Q_p(s, a_p) on reward r, the
adversary's is Q_ν(s, a_ν) on reward -r (zero-sum). As in RARL they learn alternately: phases of
``rarl_phase_steps`` environment steps in which only the protagonist updates, then only the
adversary, and so on (protagonist first). Both learn from the one replay buffer, whose rows carry
the per-step ω and hence a_ν.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.base import Algorithm, EnvSpec, Hyperparameters, LearnerState
from m2td3.algorithms.omega_maps import OmegaBox, action_to_omega, omega_to_action  # re-exported
from m2td3.algorithms.td3 import make_td3_learner


def make_rarl(
    name: str,
    spec: EnvSpec,
    hp: Hyperparameters,
    total_steps: int,
    frozen_protagonist: bool = False,
) -> Algorithm:
    """``frozen_protagonist``: only the adversary ever learns (a worst-case attack on a trained
    protagonist whose parameters are put into the initial state)."""
    protagonist = make_td3_learner(name, spec, hp, total_steps)
    adversary_spec = dataclasses.replace(spec, action_dim=spec.omega_dim, max_action=1.0)
    adversary = make_td3_learner(f"{name}-adversary", adversary_spec, hp, total_steps)
    # Ω in float32 for the jitted row mapping (length rounded from float64, as it always was).
    box = OmegaBox(
        jnp.asarray(spec.omega_low, jnp.float32), jnp.asarray(spec.omega_length, jnp.float32)
    )
    obs_dim, act_dim = spec.obs_dim, spec.action_dim

    def init(key: jax.Array) -> LearnerState:
        k_p, k_a = jax.random.split(key)
        return protagonist.init(k_p).replace(adversary=adversary.init(k_a))

    def adversary_rows(rows: jax.Array) -> jax.Array:
        """(s, a_p, r, s', h, ω) -> (s, a_ν, -r, s', h, ω) in the adversary's row layout."""
        obs = rows[:, :obs_dim]
        rest = rows[:, obs_dim + act_dim :]
        reward, tail = rest[:, :1], rest[:, 1:]
        omega = rows[:, -spec.omega_dim :]
        return jnp.concatenate([obs, omega_to_action(box, omega), -reward, tail], axis=1)

    def update(state: LearnerState, rows, step, last_episode_length):
        def protagonist_phase(state):
            learned, _ = protagonist.update(
                state.replace(adversary=None), rows, step, last_episode_length
            )
            return learned.replace(adversary=state.adversary)

        def adversary_phase(state):
            learned, _ = adversary.update(
                state.adversary, adversary_rows(rows), step, last_episode_length
            )
            return state.replace(adversary=learned)

        phase = jnp.ones((), jnp.int32) if frozen_protagonist else (step - 1) // hp.rarl_phase_steps
        state = jax.lax.cond(phase % 2 == 0, protagonist_phase, adversary_phase, state)
        metrics = {
            "critic_loss": state.critic_loss,
            "actor_loss": state.actor_loss,
            "adversary_critic_loss": state.adversary.critic_loss,
            "adversary_actor_loss": state.adversary.actor_loss,
            "adversary_phase": (phase % 2).astype(jnp.int32),
        }
        return state, metrics

    def step_omega(
        state: LearnerState, obs: np.ndarray, rng: np.random.Generator, step: int
    ) -> np.ndarray:
        """The adversary's ω for the next step: uniform during warm-up, else ν(s) + noise."""
        if step <= hp.start_steps:
            return rng.uniform(spec.omega_low, spec.omega_high)
        action = np.asarray(adversary.act(state.adversary.nets.actor, obs[None]))[0]
        action = action + rng.normal(0.0, hp.action_noise, size=action.shape)
        return action_to_omega(spec, action)

    return dataclasses.replace(
        protagonist,
        name=name,
        init=jax.jit(init),
        update=jax.jit(update, donate_argnums=0),
        step_omega=step_omega,
        adversary_params=lambda state: adversary.actor_params(state.adversary),
    )


def make_rarl_td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_rarl("rarl-td3", spec, hp, total_steps)


def make_td3_attack(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """A fresh TD3 adversary trained against a fixed protagonist (Appendix J's worst case)."""
    return make_rarl("td3-attack", spec, hp, total_steps, frozen_protagonist=True)


def make_rarl_ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_rarl("rarl-ddpg", spec, hp, total_steps)
