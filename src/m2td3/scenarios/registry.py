"""User scenarios as data: registered in a process, written as a definition (a scenario file, a
run's config.json) and rebuilt from one in any later process (docs/scenarios.md).

A scenario is a value (:class:`~m2td3.scenarios.catalog.Scenario`): its base env id, its
parameters (model field and bounds), its budget; the reference values are read from the model.
A run on a user scenario records the whole definition in its config.json, so a resume, the
background evaluator, the evaluation workers, the report and a sweep's jobs rebuild it without
importing the user's code or registering it again. A definition whose name this process already
knows as another scenario (a built-in one, or a different registration) is refused in one line.
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path
from typing import Any, TypeGuard

import gymnasium as gym
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.catalog import (
    MAX_EPISODE_STEPS,
    SCENARIOS,
    USER_SCENARIOS,
    Scenario,
    get_scenario,
    is_built_in,
)
from m2td3.scenarios.force import FORCE_SCENARIOS, ForceScenario
from m2td3.scenarios.uncertainty import Parameter, is_real_number

ENTRY_POINT = "m2td3.scenarios.env:UncertainEnv"
VECTOR_ENTRY_POINT = "m2td3.scenarios.vector:OmegaVectorEnv"
#: The generic id's name (``m2td3/Uncertain-v0``, any ``scenario=``): not a scenario's name.
GENERIC_NAME = "Uncertain"

#: The fields of a scenario definition: required ones, then optional ones with their defaults.
REQUIRED_FIELDS = ("name", "base_env_id", "parameters")
OPTIONAL_FIELDS: dict[str, Any] = {"base_kwargs": {}, "note": "", "budget": None, "reference": None}
PARAMETER_FIELDS = ("label", "kind", "target", "low", "high")
#: How far a recorded reference value may lie from the model's own (float64 round trip: 0).
REFERENCE_RTOL = 1e-9


def gym_register(scenario: Scenario) -> None:
    gym.register(
        id=scenario.gym_id,
        entry_point=ENTRY_POINT,
        vector_entry_point=VECTOR_ENTRY_POINT,
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs={"scenario": scenario},
    )


def register_scenario(scenario: Scenario) -> str:
    """Register a scenario with Gymnasium as ``m2td3/<name>-v0`` and return that id; from then
    on every door of this process takes its name (``m2td3.train("MyScenario", ...)``).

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
        if not is_built_in(scenario.name):
            USER_SCENARIOS.setdefault(scenario.name, scenario)
        return scenario.gym_id
    builtin = scenario.name in (*SCENARIOS, *FORCE_SCENARIOS, GENERIC_NAME)
    if builtin and SCENARIOS.get(scenario.name) != scenario:
        raise M2TD3Error(
            f"scenario name {scenario.name!r} is a built-in scenario's ({scenario.gym_id}); "
            "a registered scenario needs a name of its own"
        )
    if registered is not None or scenario.name in USER_SCENARIOS:
        raise M2TD3Error(
            f"{scenario.gym_id} is already registered with a different scenario named "
            f"{scenario.name!r}; register this one under another name (registering the "
            "identical scenario again is fine)"
        )
    _ = scenario.uncertainty_set  # resolves every parameter on the model: raises on a bad one
    gym_register(scenario)
    USER_SCENARIOS[scenario.name] = scenario
    return scenario.gym_id


def use_scenario(scenario: str | Scenario | ForceScenario) -> Scenario | ForceScenario:
    """What a door takes as a scenario: a name (built-in or known to this process), or a
    scenario value (a user one is registered here, as :func:`register_scenario` does)."""
    if isinstance(scenario, Scenario) and not is_built_in(scenario.name):
        register_scenario(scenario)
        return scenario
    if isinstance(scenario, ForceScenario) and FORCE_SCENARIOS.get(scenario.name) != scenario:
        raise M2TD3Error(
            f"force scenario {scenario.name!r}: your own force settings are not accepted; "
            f"the force scenarios are {', '.join(FORCE_SCENARIOS)}, and your own uncertainty "
            "set is an m2td3.scenarios.Scenario of model parameters (docs/scenarios.md)"
        )
    if isinstance(scenario, Scenario | ForceScenario):
        known = get_scenario(scenario.name)
        if known != scenario:  # a built-in name with other parameters: not that scenario
            raise M2TD3Error(
                f"scenario name {scenario.name!r} is a built-in scenario's; your own scenario "
                "needs a name of its own"
            )
        return known
    if not isinstance(scenario, str):
        raise M2TD3Error(
            "a scenario is a name such as 'Hopper-2' or an m2td3.scenarios.Scenario, got "
            f"{type(scenario).__name__}"
        )
    return get_scenario(scenario)


def is_user_scenario(scenario: Scenario | ForceScenario) -> TypeGuard[Scenario]:
    return isinstance(scenario, Scenario) and not is_built_in(scenario.name)


# -- a scenario as data -------------------------------------------------------------------------
def scenario_definition(scenario: Scenario) -> dict[str, Any]:
    """The whole scenario as plain JSON values: what a run's config.json records and what a
    scenario file holds. ``reference`` is the model's own value of each parameter (checked when
    the definition is read back: another model file would give other values)."""
    return {
        "name": scenario.name,
        "base_env_id": scenario.base_env_id,
        "parameters": [
            {"label": p.label, "kind": p.kind, "target": p.target, "low": p.low, "high": p.high}
            for p in scenario.parameters
        ],
        "base_kwargs": dict(scenario.base_kwargs),
        "note": scenario.note,
        "budget": scenario.budget,
        "reference": [float(r) for r in scenario.uncertainty_set.reference],
    }


def _field_error(source: str, field: str, text: str) -> M2TD3Error:
    return M2TD3Error(f"{source}: {field} {text}")


def scenario_from_definition(data: Any, source: str = "scenario definition") -> Scenario:
    """The scenario a definition describes, every field checked: one line naming ``source``
    and the field (``parameters[1].low``) for a missing or unknown field or a wrong type. The
    parameters are resolved on the model (a body or geom it lacks, two parameters on one
    field: one line) and a recorded ``reference`` must be the model's own."""
    if not isinstance(data, dict):
        raise M2TD3Error(f"{source}: a scenario is an object with {', '.join(REQUIRED_FIELDS)}")
    allowed = (*REQUIRED_FIELDS, *OPTIONAL_FIELDS)
    for key in data:
        if key not in allowed:
            raise _field_error(source, f"unknown field {key!r};", f"allowed: {', '.join(allowed)}")
    for key in REQUIRED_FIELDS:
        if key not in data:
            raise _field_error(source, f"field {key!r}", "is missing")
    for key in ("name", "base_env_id", "note"):
        if key in data and not isinstance(data[key], str):
            raise _field_error(source, key, f"must be a string, got {data[key]!r}")
    kwargs = data.get("base_kwargs", {})
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise _field_error(source, "base_kwargs", f"must be an object, got {kwargs!r}")
    budget = data.get("budget")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int)):
        raise _field_error(source, "budget", f"must be a whole number of steps, got {budget!r}")
    raw = data["parameters"]
    if not isinstance(raw, list) or not raw:
        raise _field_error(source, "parameters", "must be a non-empty list of parameters")
    parameters = []
    for i, item in enumerate(raw):
        where = f"parameters[{i}]"
        if not isinstance(item, dict):
            raise _field_error(
                source, where, f"must be an object with {', '.join(PARAMETER_FIELDS)}"
            )
        for key in item:
            if key not in PARAMETER_FIELDS:
                raise _field_error(
                    source,
                    f"{where}: unknown field {key!r};",
                    f"allowed: {', '.join(PARAMETER_FIELDS)}",
                )
        for key in PARAMETER_FIELDS:
            if key not in item:
                raise _field_error(source, f"{where}.{key}", "is missing")
        if not isinstance(item["label"], str):
            raise _field_error(source, f"{where}.label", f"must be a string, got {item['label']!r}")
        target = item["target"]
        if isinstance(target, bool) or not isinstance(target, str | int):
            raise _field_error(
                source,
                f"{where}.target",
                f"must be a body or geom name or a body index, got {target!r}",
            )
        for key in ("low", "high"):
            if not is_real_number(item[key]) or not math.isfinite(item[key]):
                raise _field_error(
                    source, f"{where}.{key}", f"must be a finite number, got {item[key]!r}"
                )
        try:
            parameters.append(Parameter(**item))
        except M2TD3Error as error:
            raise M2TD3Error(f"{source}: {where}: {error}") from None
    try:
        scenario = Scenario(
            data["name"], data["base_env_id"], tuple(parameters), dict(kwargs),
            data.get("note", ""), budget,
        )  # fmt: skip
        omega = scenario.uncertainty_set  # every parameter resolved on the model
    except M2TD3Error as error:
        raise M2TD3Error(f"{source}: {error}") from None
    except gym.error.Error as error:  # an id Gymnasium does not know
        raise _field_error(source, "base_env_id", f"{data['base_env_id']!r}: {error}") from None
    reference = data.get("reference")
    if reference is not None:
        if not isinstance(reference, list) or not all(is_real_number(r) for r in reference):
            raise _field_error(source, "reference", f"must be a list of numbers, got {reference!r}")
        if len(reference) != scenario.dim or not np.allclose(
            reference, omega.reference, rtol=REFERENCE_RTOL, atol=0.0
        ):
            raise _field_error(
                source,
                "reference",
                f"{reference} is not what the installed model gives, "
                f"{[float(r) for r in omega.reference]}: another model file or Gymnasium "
                "version; the scenario would not be the one recorded",
            )
    return scenario


def record_scenario(data: Any, source: str) -> Scenario:
    """The user scenario a file recorded (``source``: ``run config RUN/config.json``, an
    external policy's record), known to this process from now on; refused in one line when its
    name already means another scenario here."""
    scenario = scenario_from_definition(data, f"{source}: scenario_definition")
    if is_built_in(scenario.name):
        raise M2TD3Error(
            f"{source}: its scenario {scenario.name!r} is recorded as a user "
            "scenario, but that name is a built-in scenario's in this version of m2td3"
        )
    known = USER_SCENARIOS.get(scenario.name)
    if known is not None and known != scenario:
        raise M2TD3Error(
            f"{source}: its scenario {scenario.name!r} differs from the scenario "
            "registered under that name in this process; register yours under another name"
        )
    try:
        register_scenario(scenario)
    except M2TD3Error as error:
        raise M2TD3Error(f"{source}: {error}") from None
    return scenario


def load_scenario_file(path: str | Path) -> Scenario:
    """The scenario of a scenario file (JSON: the fields of :func:`scenario_definition`),
    registered in this process."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise M2TD3Error(
            f"scenario file {file}: cannot be read ({error.strerror or error})"
        ) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise M2TD3Error(
            f"scenario file {file}: not JSON (line {error.lineno}: {error.msg})"
        ) from None
    scenario = scenario_from_definition(data, f"scenario file {file}")
    try:
        register_scenario(scenario)
    except M2TD3Error as error:
        raise M2TD3Error(f"scenario file {file}: {error}") from None
    return scenario


def scenario_from_text(text: str) -> Scenario | ForceScenario:
    """What ``--scenario TEXT`` names: a scenario's name (built-in or registered), a scenario
    file ``FILE.json``, or ``MODULE:NAME`` (``MODULE`` imported; ``NAME`` a scenario it
    registers, or a module-level :class:`Scenario`, registered then)."""
    if text.endswith(".json"):
        return load_scenario_file(text)
    module_name, colon, name = text.partition(":")
    if not colon:
        return get_scenario(text)
    if not module_name or not name:
        raise M2TD3Error(f"--scenario MODULE:NAME takes a module and a name, got {text!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise M2TD3Error(
            f"--scenario {text}: cannot import module {module_name!r} ({error}); install it or "
            "put its folder on PYTHONPATH"
        ) from None
    value = getattr(module, name, None)
    if isinstance(value, Scenario):
        return use_scenario(value)
    if name in USER_SCENARIOS:
        return USER_SCENARIOS[name]
    raise M2TD3Error(
        f"--scenario {text}: module {module_name} neither registers a scenario {name!r} "
        f"(m2td3.register_scenario) nor defines a Scenario named {name}"
    )
