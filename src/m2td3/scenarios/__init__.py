"""Uncertain MuJoCo scenarios as a plain Gymnasium package.

``import m2td3`` registers every scenario as ``m2td3/<name>-v0`` (e.g. ``m2td3/Hopper-2-v0``) and
a generic ``m2td3/Uncertain-v0`` that takes a user-defined ``scenario=Scenario(...)``. Every id
works with ``gymnasium.make``, and ``gymnasium.make_vec(id, n)`` returns the scenario's own vector
env, :class:`~m2td3.scenarios.vector.OmegaVectorEnv` (one ω per sub-env, native MuJoCo stepping;
see :mod:`m2td3.scenarios.vector`).
"""

from __future__ import annotations

import gymnasium as gym

from m2td3.scenarios.catalog import (
    FRICTION_MAX_NOTE,
    MAX_EPISODE_STEPS,
    SCENARIOS,
    Scenario,
    get_scenario,
)
from m2td3.scenarios.env import UncertainEnv
from m2td3.scenarios.force import FORCE_SCENARIOS, ForceEnv, ForceScenario
from m2td3.scenarios.omega_env import OmegaEnv
from m2td3.scenarios.randomization import RandomOmega
from m2td3.scenarios.uncertainty import ALL_GEOMS, FLOOR, Parameter, UncertaintySet
from m2td3.scenarios.vector import OmegaVectorEnv

_ENTRY_POINT = "m2td3.scenarios.env:UncertainEnv"
_VECTOR_ENTRY_POINT = "m2td3.scenarios.vector:OmegaVectorEnv"


def register_scenario(scenario: Scenario) -> str:
    """Register a scenario with Gymnasium (idempotent) and return its id."""
    if scenario.gym_id not in gym.registry:
        gym.register(
            id=scenario.gym_id,
            entry_point=_ENTRY_POINT,
            vector_entry_point=_VECTOR_ENTRY_POINT,
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"scenario": scenario},
        )
    return scenario.gym_id


def _register_all() -> None:
    for scenario in SCENARIOS.values():
        register_scenario(scenario)
    for force in FORCE_SCENARIOS.values():
        if force.gym_id not in gym.registry:
            gym.register(
                id=force.gym_id,
                entry_point="m2td3.scenarios.force:ForceEnv",
                vector_entry_point=_VECTOR_ENTRY_POINT,
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs={"scenario": force.name},
            )
    if "m2td3/Uncertain-v0" not in gym.registry:
        gym.register(
            id="m2td3/Uncertain-v0",
            entry_point=_ENTRY_POINT,
            vector_entry_point=_VECTOR_ENTRY_POINT,
            max_episode_steps=MAX_EPISODE_STEPS,
        )


_register_all()

__all__ = [
    "ALL_GEOMS",
    "FLOOR",
    "FORCE_SCENARIOS",
    "FRICTION_MAX_NOTE",
    "MAX_EPISODE_STEPS",
    "SCENARIOS",
    "ForceEnv",
    "ForceScenario",
    "OmegaEnv",
    "OmegaVectorEnv",
    "Parameter",
    "RandomOmega",
    "Scenario",
    "UncertainEnv",
    "UncertaintySet",
    "get_scenario",
    "register_scenario",
]
