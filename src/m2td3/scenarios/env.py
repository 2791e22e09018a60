"""The ω-parameterised environment: a Gymnasium env that composes a stock MuJoCo v5 env.

ω is written into the compiled model only (``body_mass`` or the sliding column of
``geom_friction``): no inertia rescaling and no ``mj_setConst``, as in the official code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.catalog import Scenario, get_scenario
from m2td3.scenarios.uncertainty import ALL_GEOMS, Parameter, UncertaintySet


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
    return fields


class UncertainEnv(gym.Env):
    """A MuJoCo v5 environment whose model constants ω are set per episode (or per step).

    ω is set by ``reset(options={"omega": ω})`` or :meth:`set_omega`; it persists across resets
    until changed. It starts at the model's reference value. ``info["omega"]`` reports it.
    """

    # The MuJoCo envs' render modes (checked by gymnasium.make before construction); the
    # instance takes the base env's full metadata, render_fps included.
    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]
    }

    def __init__(
        self, scenario: str | Scenario, render_mode: str | None = None, **base_kwargs: Any
    ) -> None:
        self.scenario = get_scenario(scenario)
        self.base = self.scenario.make_base(render_mode=render_mode, **base_kwargs)
        self.model: mujoco.MjModel = self.base.unwrapped.model
        self._fields = resolve_parameters(self.model, self.scenario.parameters)
        self.uncertainty_set: UncertaintySet = self.scenario.uncertainty_set
        self.observation_space = self.base.observation_space
        self.action_space = self.base.action_space
        self.metadata = self.base.metadata
        self.render_mode = render_mode
        self._omega = np.array([f.read() for f in self._fields])

    @property
    def data(self) -> mujoco.MjData:
        return self.base.unwrapped.data

    @property
    def omega(self) -> np.ndarray:
        return self._omega.copy()

    def set_omega(self, omega: Any) -> None:
        """Write ω into the model; raises on wrong length, NaN/inf or a value outside Ω."""
        value = self.uncertainty_set.validate(omega)
        for model_field, v in zip(self._fields, value):
            model_field.write(v)
        self._omega = value

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        if "omega" in options:
            self.set_omega(options.pop("omega"))
        obs, info = self.base.reset(seed=seed, options=options or None)
        info["omega"] = self.omega
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.base.step(action)
        info["omega"] = self.omega
        return obs, reward, terminated, truncated, info

    def render(self) -> Any:
        return self.base.render()

    def close(self) -> None:
        self.base.close()
