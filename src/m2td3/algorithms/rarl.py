"""RARL (Pinto et al., 2017) in the ω setting, with off-policy learners (DDPG, TD3).

A protagonist μ(s) and an adversary ν(s) act together at every step: the adversary's action
a_ν ∈ [-1, 1]^d selects ω = l + (a_ν + 1)/2 · (u - l) ∈ Ω for that step. Both are TD3 (or DDPG)
learners (td3.update): the protagonist's critic is Q_p(s, a_p) on reward r, the
adversary's is Q_ν(s, a_ν) on reward -r (zero-sum). As in RARL they learn alternately: phases of
``rarl_phase_steps`` environment steps in which only the protagonist updates, then only the
adversary, and so on (protagonist first). Both learn from the one replay buffer, whose rows carry
the per-step ω and hence a_ν.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms import td3
from m2td3.algorithms.base import Algorithm, EnvSpec, Hyperparameters, LearnerState
from m2td3.algorithms.omega_maps import OmegaBox, action_to_omega, omega_to_action  # re-exported
from m2td3.algorithms.td3 import Learner, compiled_policy, make_learner, reference_omega


def update(
    protagonist: Learner,
    adversary: Learner,
    frozen_protagonist: bool,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """One TD3 (or DDPG) update of the protagonist or of the adversary, by the phase of ``step``
    (the adversary only, with ``frozen_protagonist``)."""
    hp = protagonist.hp
    phase = jnp.ones((), jnp.int32) if frozen_protagonist else (step - 1) // hp.rarl_phase_steps
    state = jax.lax.cond(
        phase % 2 == 0,
        partial(protagonist_phase, protagonist),
        partial(adversary_phase, protagonist, adversary),
        state,
        rows,
        step,
        last_episode_length,
    )
    metrics = {
        "critic_loss": state.critic_loss,
        "actor_loss": state.actor_loss,
        "adversary_critic_loss": state.adversary_learner.critic_loss,
        "adversary_actor_loss": state.adversary_learner.actor_loss,
        "adversary_phase": (phase % 2).astype(jnp.int32),
    }
    return state, metrics


def protagonist_phase(
    protagonist: Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """The protagonist's TD3 update on reward r; the adversary's learner is left as it is."""
    learned, _ = td3.update(
        protagonist, state.replace(adversary=None), rows, step, last_episode_length
    )
    return learned.replace(adversary=state.adversary)


def adversary_phase(
    protagonist: Learner,
    adversary: Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """The adversary's TD3 update on its own rows (a_ν for the action, -r for the reward)."""
    own_rows = adversary_rows(protagonist.spec, rows)
    learned, _ = td3.update(adversary, state.adversary_learner, own_rows, step, last_episode_length)
    return state.replace(adversary=learned)


def adversary_rows(spec: EnvSpec, rows: jax.Array) -> jax.Array:
    """(s, a_p, r, s', h, ω) -> (s, a_ν, -r, s', h, ω) in the adversary's row layout."""
    # Ω in float32 for the jitted row mapping (length rounded from float64, as it always was).
    box = OmegaBox(
        jnp.asarray(spec.omega_low, jnp.float32), jnp.asarray(spec.omega_length, jnp.float32)
    )
    obs = rows[:, : spec.obs_dim]
    rest = rows[:, spec.obs_dim + spec.action_dim :]
    reward, tail = rest[:, :1], rest[:, 1:]
    omega = rows[:, -spec.omega_dim :]
    return jnp.concatenate([obs, omega_to_action(box, omega), -reward, tail], axis=1)


def init(protagonist: Learner, adversary: Learner, key: jax.Array) -> LearnerState:
    k_p, k_a = jax.random.split(key)
    return td3.init(protagonist, k_p).replace(adversary=td3.init(adversary, k_a))


def step_omega(
    adversary: Learner,
    state: LearnerState,
    obs: np.ndarray,
    rng: np.random.Generator,
    step: int,
) -> np.ndarray:
    """The adversary's ω for the next step: uniform during warm-up, else ν(s) + noise."""
    hp, spec = adversary.hp, adversary.spec
    if step <= hp.start_steps:
        return rng.uniform(spec.omega_low, spec.omega_high)
    own = state.adversary_learner
    action = np.asarray(compiled_policy(adversary, own.nets.actor, obs[None]))[0]
    action = action + rng.normal(0.0, hp.action_noise, size=action.shape)
    return action_to_omega(spec, action)


def adversary_params(adversary: Learner, state: LearnerState) -> Any:
    return td3.actor_params(adversary, state.adversary_learner)


def make_rarl(
    name: str,
    spec: EnvSpec,
    hp: Hyperparameters,
    total_steps: int,
    frozen_protagonist: bool = False,
) -> Algorithm:
    """``frozen_protagonist``: only the adversary ever learns (a worst-case attack on a trained
    protagonist whose parameters are put into the initial state)."""
    protagonist = make_learner(spec, hp, total_steps, critic_takes_omega=False)
    adversary_spec = dataclasses.replace(spec, action_dim=spec.omega_dim, max_action=1.0)
    adversary = make_learner(adversary_spec, hp, total_steps, critic_takes_omega=False)
    algorithm = td3.algorithm_record(
        name,
        protagonist,
        init=partial(init, protagonist, adversary),
        update=partial(update, protagonist, adversary, frozen_protagonist),
        episode_omega=reference_omega,
    )
    return dataclasses.replace(
        algorithm,
        step_omega=partial(step_omega, adversary),
        adversary_params=partial(adversary_params, adversary),
    )


def make_rarl_td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_rarl("rarl-td3", spec, hp, total_steps)


def make_td3_attack(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """A fresh TD3 adversary trained against a fixed protagonist (Appendix J's worst case)."""
    return make_rarl("td3-attack", spec, hp, total_steps, frozen_protagonist=True)


def make_rarl_ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_rarl("rarl-ddpg", spec, hp, total_steps)
