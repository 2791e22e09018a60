"""The protocol of both kinds of scenario environment, written down once.

:class:`~m2td3.scenarios.env.UncertainEnv` (model constants) and
:class:`~m2td3.scenarios.force.ForceEnv` (an external force) are both an :class:`OmegaEnv`: the
training loop, the evaluations and the learners rely on exactly this, through ``env.unwrapped``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, cast

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.uncertainty import UncertaintySet

#: The reset options a scenario env understands (anything else is refused, not ignored).
RESET_OPTIONS = ("omega", "model_omega")


class OmegaEnv(gym.Env, ABC):
    """A stock MuJoCo environment (``base``) with an uncertain quantity ω ∈ Ω.

    - ``uncertainty_set``: Ω, its box and reference point;
    - ``omega``: the ω the next step runs under;
    - ``set_omega(ω)``: set it (validated, never clipped; how long it lasts depends on the kind);
    - ``reset(options={"omega": ω})``: the ω the env runs under from this reset on, until changed;
      ``reset(options={"model_omega": True})``: back to the model file's own value (the reference,
      which may lie outside Ω). One ω per sub-env of a batch: :class:`OmegaVectorEnv`
      (``gymnasium.make_vec(id, n)``);
    - ``info["omega"]`` on every reset and step: the ω of that step.

    The base env's spaces, metadata, render mode, ``model`` and ``data`` are exposed as they are.
    """

    # The MuJoCo envs' render modes (checked by gymnasium.make before construction); the
    # instance takes the base env's full metadata, render_fps included (gymnasium.Env declares
    # metadata an instance attribute: no ClassVar).
    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]
    }

    def __init__(
        self, base: gym.Env, uncertainty_set: UncertaintySet, render_mode: str | None
    ) -> None:
        self.base = base
        # A MuJoCo env (gymnasium's MujocoEnv or a user's): its model and data, untyped in Env.
        self.model: mujoco.MjModel = cast(Any, base.unwrapped).model
        self.uncertainty_set = uncertainty_set
        self.observation_space = base.observation_space
        self.action_space = base.action_space
        self.metadata = base.metadata
        self.render_mode = render_mode

    @property
    @abstractmethod
    def omega(self) -> np.ndarray:
        """The ω the next step runs under (a copy)."""

    @abstractmethod
    def set_omega(self, omega: Any) -> None:
        """Set ω; raises :class:`~m2td3.errors.M2TD3Error` on a wrong length, NaN/inf or a value
        outside Ω."""

    @property
    def data(self) -> mujoco.MjData:
        return cast(Any, self.base.unwrapped).data

    def split_reset_options(
        self, options: dict[str, Any] | None
    ) -> tuple[np.ndarray | str | None, dict[str, Any] | None]:
        """This env's ω from the reset options (a validated ω, ``"model"`` for the model file's
        own value, or None: unchanged) and the options left for the base env (none: the v5
        envs take no options, so an unknown key is refused rather than silently ignored)."""
        rest = dict(options or {})
        unknown = sorted(set(rest) - set(RESET_OPTIONS))
        if unknown:
            raise M2TD3Error(
                f"unknown reset option(s) {', '.join(map(repr, unknown))}; a scenario env takes "
                f"{' and '.join(map(repr, RESET_OPTIONS))}"
            )
        if rest.get("model_omega"):
            if "omega" in rest:
                raise M2TD3Error("give either options['omega'] or options['model_omega'], not both")
            return "model", None
        if "omega" not in rest:
            return None, None
        omega = rest.pop("omega")
        try:
            rows = np.ndim(omega) == 2
        except ValueError:  # a ragged nesting: validate refuses it in its one line
            rows = False
        if rows:
            raise M2TD3Error(
                f"omega has shape {np.shape(omega)}: one row per sub-environment is for the "
                "scenario's vector env, gymnasium.make_vec(id, num_envs) (its default mode); "
                "give this env one ω of shape (d,)"
            )
        return self.uncertainty_set.validate(omega), None

    @abstractmethod
    def hold_omega(self, omega: np.ndarray | str) -> None:
        """The ω of a reset (validated, or ``"model"``), held from then on."""

    def prepare_reset(self, omega: np.ndarray | str | None) -> None:
        """The ω side of a reset (None: ω unchanged), before the base env's reset."""
        if omega is not None:
            self.hold_omega(omega)

    def render(self) -> Any:
        return self.base.render()

    def close(self) -> None:
        self.base.close()
