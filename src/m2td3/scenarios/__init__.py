"""Uncertain MuJoCo scenarios as a plain Gymnasium package.

``import m2td3`` registers every scenario as ``m2td3/<name>-v0`` (e.g. ``m2td3/Hopper-2-v0``) and
a generic ``m2td3/Uncertain-v0`` that takes a user-defined ``scenario=Scenario(...)``. Every id
works with ``gymnasium.make``, and ``gymnasium.make_vec(id, n)`` returns the scenario's own vector
env, :class:`~m2td3.scenarios.vector.OmegaVectorEnv` (one ω per sub-env, native MuJoCo stepping;
see :mod:`m2td3.scenarios.vector`).
"""

from __future__ import annotations

import gymnasium as gym

from m2td3.errors import M2TD3Error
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


#: The generic id's name (``m2td3/Uncertain-v0``, any ``scenario=``): not a scenario's name.
_GENERIC_NAME = "Uncertain"


def register_scenario(scenario: Scenario) -> str:
    """Register a scenario with Gymnasium as ``m2td3/<name>-v0`` and return that id.

    Registering the same scenario again returns its id (idempotent). A name whose id already
    stands for another scenario (a built-in one, or a different scenario registered earlier)
    is refused: Gymnasium keeps the first registration, so ``gymnasium.make`` would silently
    build that one. The parameters are resolved against the model here, so a missing body or
    geom, or two parameters on one model field, is refused before the first ``make``.
    """
    if not isinstance(scenario, Scenario):
        raise M2TD3Error(
            f"register_scenario takes an m2td3.scenarios.Scenario, got {type(scenario).__name__}"
        )
    registered = gym.registry.get(scenario.gym_id)
    if registered is not None and registered.kwargs.get("scenario") == scenario:
        return scenario.gym_id
    builtin = scenario.name in (*SCENARIOS, *FORCE_SCENARIOS, _GENERIC_NAME)
    if builtin and SCENARIOS.get(scenario.name) != scenario:
        raise M2TD3Error(
            f"scenario name {scenario.name!r} is a built-in scenario's ({scenario.gym_id}); "
            "a registered scenario needs a name of its own"
        )
    if registered is not None:
        raise M2TD3Error(
            f"{scenario.gym_id} is already registered with a different scenario named "
            f"{scenario.name!r}; register this one under another name (registering the "
            "identical scenario again is fine)"
        )
    _ = scenario.uncertainty_set  # resolves every parameter on the model: raises on a bad one
    _register(scenario)
    return scenario.gym_id


def _register(scenario: Scenario) -> None:
    gym.register(
        id=scenario.gym_id,
        entry_point=_ENTRY_POINT,
        vector_entry_point=_VECTOR_ENTRY_POINT,
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs={"scenario": scenario},
    )


def _register_all() -> None:
    for scenario in SCENARIOS.values():
        if scenario.gym_id not in gym.registry:
            _register(scenario)
    for force in FORCE_SCENARIOS.values():
        if force.gym_id not in gym.registry:
            gym.register(
                id=force.gym_id,
                entry_point="m2td3.scenarios.force:ForceEnv",
                vector_entry_point=_VECTOR_ENTRY_POINT,
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs={"scenario": force.name},
            )
    if f"m2td3/{_GENERIC_NAME}-v0" not in gym.registry:
        gym.register(
            id=f"m2td3/{_GENERIC_NAME}-v0",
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
