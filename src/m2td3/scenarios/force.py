"""The adversarial external-force setting of the seed's Appendix J (after RARL's gym-adv).

Each step an adversary may push one body (the torso; the pole of InvertedPendulum) with a force
bounded by ``max_force`` per component. Only components that can move the robot are exposed:
x and z on the planar robots (a world-y force does nothing there) and x and y on Swimmer (it
swims in the horizontal plane, so z does nothing). The force is given with :meth:`set_force` and
acts during the next step only; it is zero without one and cleared on reset.

So that the learners and the loop treat it like ω, the env also exposes the force box as its
``uncertainty_set`` (reference: zero force) and ``set_omega`` as an alias of ``set_force``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.uncertainty import UncertaintySet

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class ForceScenario:
    name: str
    base_env_id: str
    body: str
    axes: tuple[str, ...]
    max_force: float = 5.0  # gym-adv's value for HalfCheetahAdv; configurable per env

    @property
    def gym_id(self) -> str:
        return f"m2td3/{self.name}-v0"

    @property
    def dim(self) -> int:
        return len(self.axes)

    #: Seed Appendix J: 2e6 training steps; the protagonist's return recorded every 1e5.
    budget_steps: ClassVar[int] = 2_000_000
    checkpoint_interval: ClassVar[int] = 100_000

    @property
    def uncertainty_set(self) -> UncertaintySet:
        return self.force_set()

    def describe(self) -> str:
        return (
            f"{self.name} on {self.base_env_id}: adversarial force on body {self.body!r}, "
            f"components {', '.join(self.axes)}, each within ±{self.max_force:g}."
        )

    def force_set(self, max_force: float | None = None) -> UncertaintySet:
        bound = self.max_force if max_force is None else float(max_force)
        if not bound > 0:
            raise M2TD3Error(f"max_force must be > 0, got {bound}")
        return UncertaintySet(
            names=tuple(f"force {a}" for a in self.axes),
            low=np.full(self.dim, -bound),
            high=np.full(self.dim, bound),
            reference=np.zeros(self.dim),
        )


FORCE_SCENARIOS: dict[str, ForceScenario] = {
    s.name: s
    for s in [
        ForceScenario("HalfCheetahAdv", "HalfCheetah-v5", "torso", ("x", "z")),
        ForceScenario("HopperAdv", "Hopper-v5", "torso", ("x", "z")),
        ForceScenario("InvertedPendulumAdv", "InvertedPendulum-v5", "pole", ("x", "z")),
        ForceScenario("SwimmerAdv", "Swimmer-v5", "torso", ("x", "y")),
        ForceScenario("Walker2dAdv", "Walker2d-v5", "torso", ("x", "z")),
    ]
}


class ForceEnv(gym.Env):
    """A MuJoCo v5 environment with a bounded adversarial force on one body."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]
    }

    def __init__(
        self,
        scenario: str | ForceScenario,
        max_force: float | None = None,
        render_mode: str | None = None,
        **base_kwargs: Any,
    ):
        if isinstance(scenario, str):
            name = scenario.removeprefix("m2td3/").removesuffix("-v0")
            if name not in FORCE_SCENARIOS:
                raise M2TD3Error(
                    f"unknown force scenario {scenario!r}; choose one of: "
                    + ", ".join(FORCE_SCENARIOS)
                )
            scenario = FORCE_SCENARIOS[name]
        self.scenario = scenario
        spec = gym.spec(scenario.base_env_id)
        creator = gym.envs.registration.load_env_creator(spec.entry_point)
        self.base = creator(**{**spec.kwargs, **base_kwargs, "render_mode": render_mode})
        self.model = self.base.unwrapped.model
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, scenario.body)
        self.columns = np.array([AXES[a] for a in scenario.axes])
        self.uncertainty_set = scenario.force_set(max_force)
        self.force_space = gym.spaces.Box(
            self.uncertainty_set.low.astype(np.float32),
            self.uncertainty_set.high.astype(np.float32),
        )
        self.observation_space = self.base.observation_space
        self.action_space = self.base.action_space
        self.metadata = self.base.metadata
        self.render_mode = render_mode
        self._force = np.zeros(scenario.dim)

    @property
    def data(self) -> mujoco.MjData:
        return self.base.unwrapped.data

    @property
    def omega(self) -> np.ndarray:
        return self._force.copy()

    def set_force(self, force: Any) -> None:
        """The force for the next step; shape (dim,), each component within ±max_force."""
        self._force = self.uncertainty_set.validate(force)

    set_omega = set_force

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._force = np.zeros(self.scenario.dim)
        self.data.xfrc_applied[:] = 0.0
        obs, info = self.base.reset(seed=seed, options=options)
        info["force"] = self.omega
        return obs, info

    def step(self, action: Any):
        self.data.xfrc_applied[self.body, self.columns] = self._force
        obs, reward, terminated, truncated, info = self.base.step(action)
        info["force"] = self.omega
        self.data.xfrc_applied[self.body, :] = 0.0  # a force acts for one step only
        self._force = np.zeros(self.scenario.dim)
        return obs, reward, terminated, truncated, info

    def render(self) -> Any:
        return self.base.render()

    def close(self) -> None:
        self.base.close()
