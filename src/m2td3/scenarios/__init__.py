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
    USER_SCENARIOS,
    Scenario,
    get_scenario,
)
from m2td3.scenarios.env import UncertainEnv
from m2td3.scenarios.force import FORCE_SCENARIOS, ForceEnv, ForceScenario
from m2td3.scenarios.omega_env import OmegaEnv
from m2td3.scenarios.randomization import RandomOmega
from m2td3.scenarios.registry import (
    ENTRY_POINT,
    GENERIC_NAME,
    VECTOR_ENTRY_POINT,
    gym_register,
    load_scenario_file,
    register_scenario,
    scenario_definition,
    scenario_from_definition,
    scenario_from_text,
    use_scenario,
)
from m2td3.scenarios.uncertainty import ALL_GEOMS, FLOOR, Parameter, UncertaintySet
from m2td3.scenarios.vector import OmegaVectorEnv


def _register_all() -> None:
    for scenario in SCENARIOS.values():
        if scenario.gym_id not in gym.registry:
            gym_register(scenario)
    for force in FORCE_SCENARIOS.values():
        if force.gym_id not in gym.registry:
            gym.register(
                id=force.gym_id,
                entry_point="m2td3.scenarios.force:ForceEnv",
                vector_entry_point=VECTOR_ENTRY_POINT,
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs={"scenario": force.name},
            )
    if f"m2td3/{GENERIC_NAME}-v0" not in gym.registry:
        gym.register(
            id=f"m2td3/{GENERIC_NAME}-v0",
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            max_episode_steps=MAX_EPISODE_STEPS,
        )


_register_all()


def registered_scenarios() -> dict[str, Scenario]:
    """The user scenarios this process knows (registered, or recorded in a run read here),
    by name; the package's own are :data:`SCENARIOS` and :data:`FORCE_SCENARIOS`."""
    return dict(USER_SCENARIOS)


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
    "load_scenario_file",
    "register_scenario",
    "registered_scenarios",
    "scenario_definition",
    "scenario_from_definition",
    "scenario_from_text",
    "use_scenario",
]
