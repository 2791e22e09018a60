"""The ω-parameterised environment: a Gymnasium env that composes a stock MuJoCo v5 env.

ω is written into the compiled model only (``body_mass`` or the sliding column of
``geom_friction``): no inertia rescaling and no ``mj_setConst``, as in the official code.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.catalog import Scenario, get_scenario
from m2td3.scenarios.force import ForceScenario
from m2td3.scenarios.model_fields import resolve_parameters
from m2td3.scenarios.omega_env import OmegaEnv


class UncertainEnv(OmegaEnv):
    """A MuJoCo v5 environment whose model constants ω are set per episode (or per step).

    ω is set by ``reset(options={"omega": ω})`` or :meth:`set_omega`; it persists across resets
    until changed. It starts at the model's reference value. ``info["omega"]`` reports it.
    """

    def __init__(
        self,
        scenario: str | Scenario | ForceScenario,
        render_mode: str | None = None,
        **base_kwargs: Any,
    ) -> None:
        scenario = get_scenario(scenario)
        if not isinstance(scenario, Scenario):
            raise M2TD3Error(
                f"{scenario.name} is an adversarial-force scenario; build it with "
                f"gymnasium.make({scenario.gym_id!r}) (m2td3.scenarios.force.ForceEnv)"
            )
        self.scenario = scenario
        base = scenario.make_base(render_mode=render_mode, **base_kwargs)
        super().__init__(base, scenario.uncertainty_set, render_mode)
        self._fields = resolve_parameters(self.model, scenario.parameters)
        self._omega = np.array([f.read() for f in self._fields])
        self._model_values = [f.read_all() for f in self._fields]  # the file's own, exactly

    @property
    def omega(self) -> np.ndarray:
        return self._omega.copy()

    def set_omega(self, omega: Any) -> None:
        """Write ω into the model at once; it lasts until changed, across resets."""
        value = self.uncertainty_set.validate(omega)
        for model_field, v in zip(self._fields, value):
            model_field.write(v)
        self._omega = value

    def hold_omega(self, omega: np.ndarray | str) -> None:
        if isinstance(omega, str):  # "model": the model file's values, bit for bit
            for model_field, values in zip(self._fields, self._model_values):
                model_field.write_all(values)
            self._omega = np.array([f.read() for f in self._fields])
        else:
            self.set_omega(omega)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        omega, base_options = self.split_reset_options(options)
        self.prepare_reset(omega)
        obs, info = self.base.reset(seed=seed, options=base_options)
        info["omega"] = self.omega
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.base.step(action)
        info["omega"] = self.omega
        return obs, reward, terminated, truncated, info
