"""Where each uncertain parameter lives in a compiled ``mujoco.MjModel``.

Shared by the scenario table (which reads the reference values) and the environment (which writes
ω), so neither has to import the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.uncertainty import ALL_GEOMS, Parameter


@dataclass(frozen=True)
class ModelField:
    """Where one parameter lives: ``array[index]`` of the compiled ``mujoco.MjModel``."""

    model: mujoco.MjModel
    kind: str
    index: np.ndarray  # body id (mass) or geom ids (friction)

    def read(self) -> float:
        if self.kind == "mass":
            return float(self.model.body_mass[self.index[0]])
        return float(self.model.geom_friction[self.index[0], 0])

    def read_all(self) -> np.ndarray:
        """Every entry this field writes (several geoms may differ in the model file)."""
        if self.kind == "mass":
            return self.model.body_mass[self.index].copy()
        return self.model.geom_friction[self.index, 0].copy()

    def write_all(self, values: np.ndarray) -> None:
        if self.kind == "mass":
            self.model.body_mass[self.index] = values
        else:
            self.model.geom_friction[self.index, 0] = values

    def write(self, value: float) -> None:
        if self.kind == "mass":
            self.model.body_mass[self.index[0]] = value
        else:
            self.model.geom_friction[self.index, 0] = value


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or f"#{i}" for i in range(count)]


def resolve_parameters(
    model: mujoco.MjModel, parameters: tuple[Parameter, ...]
) -> list[ModelField]:
    """Map each parameter to its model field, by name where a name exists (else by index)."""
    fields = []
    for p in parameters:
        if p.kind == "mass":
            names = _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)
            if isinstance(p.target, int):
                if not 1 <= p.target < model.nbody:
                    raise M2TD3Error(
                        f"parameter {p.label!r}: body index {p.target} is out of range "
                        f"1..{model.nbody - 1}"
                    )
                body = p.target
            else:
                body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.target)
                if body < 1:
                    raise M2TD3Error(
                        f"parameter {p.label!r}: no body named {p.target!r}; bodies: "
                        + ", ".join(names[1:])
                    )
            fields.append(ModelField(model, "mass", np.array([body])))
        else:
            if p.target == ALL_GEOMS:
                geoms = np.arange(model.ngeom)
            else:
                geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, str(p.target))
                if geom < 0:
                    names = _names(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom)
                    raise M2TD3Error(
                        f"parameter {p.label!r}: no geom named {p.target!r}; use '*' (all geoms) "
                        "or one of: " + ", ".join(names)
                    )
                geoms = np.array([geom])
            fields.append(ModelField(model, "friction", geoms))
    _refuse_shared_fields(model, parameters, fields)
    return fields


def _refuse_shared_fields(
    model: mujoco.MjModel, parameters: tuple[Parameter, ...], fields: list[ModelField]
) -> None:
    """Two parameters writing one model entry (a body's mass named once by name and once by
    index, or a geom's friction under both "floor" and "*") leave one axis of Ω without any
    effect: the later write wins. Refused, on the resolved indices, where aliases show."""
    first: dict[tuple[str, int], str] = {}
    for p, model_field in zip(parameters, fields):
        for index in model_field.index:
            key = (model_field.kind, int(index))
            if key in first:
                obj, what = (
                    (mujoco.mjtObj.mjOBJ_BODY, "the mass of body")
                    if model_field.kind == "mass"
                    else (mujoco.mjtObj.mjOBJ_GEOM, "the friction of geom")
                )
                name = mujoco.mj_id2name(model, obj, int(index)) or f"#{int(index)}"
                raise M2TD3Error(
                    f"parameters {first[key]!r} and {p.label!r} both write {what} {name!r}; "
                    "each model field may be uncertain in one parameter only"
                )
            first[key] = p.label
