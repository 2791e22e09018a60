"""What a learner needs to know of a scenario env (shapes, action bound, Ω), read on the env side.

The learners receive an :class:`EnvSpec` and never an environment (docs/architecture.md); this
module is where one is made, from a scenario env, a vector env or a scenario name. (Importing
any ``m2td3`` module runs ``m2td3/__init__.py``, which registers the Gymnasium ids and so loads
Gymnasium and MuJoCo; the learners take only the record, never an environment.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error


@dataclass(frozen=True)
class EnvSpec:
    """What a learner needs to know of an environment: shapes, action bound, Ω."""

    obs_dim: int
    action_dim: int
    max_action: float
    omega_low: np.ndarray
    omega_high: np.ndarray
    omega_reference: np.ndarray

    @property
    def omega_dim(self) -> int:
        return int(np.size(self.omega_low))

    @property
    def omega_length(self) -> np.ndarray:
        return np.asarray(self.omega_high) - np.asarray(self.omega_low)


def env_spec(env: Any) -> EnvSpec:
    """The spec of a scenario env (``gymnasium.make``'s, wrappers included) or of an
    :class:`~m2td3.scenarios.vector.OmegaVectorEnv` (its single spaces)."""
    observation_space = getattr(env, "single_observation_space", env.observation_space)
    space = getattr(env, "single_action_space", env.action_space)
    omega = getattr(env, "uncertainty_set", None) or env.unwrapped.uncertainty_set
    if not (np.all(space.high == space.high.flat[0]) and np.all(space.low == -space.high)):
        raise M2TD3Error("the action space must be a symmetric box with one bound for every entry")
    return EnvSpec(
        obs_dim=int(np.prod(observation_space.shape)),
        action_dim=int(np.prod(space.shape)),
        max_action=float(space.high.flat[0]),
        omega_low=omega.low,
        omega_high=omega.high,
        omega_reference=omega.reference,
    )


def scenario_spec(scenario: Any) -> EnvSpec:
    """The spec of a scenario, by name or as a (user-built) scenario object."""
    from m2td3.scenarios.vector import make_omega_env, scenario_of

    env = make_omega_env(scenario_of(scenario))
    try:
        return env_spec(env)
    finally:
        env.close()
