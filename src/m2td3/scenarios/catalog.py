"""The scenario table of the seed (Table 4), as Python data (docs/scenarios.md).

Every scenario is a Gymnasium MuJoCo **v5** environment class plus an ordered tuple of
:class:`~m2td3.scenarios.uncertainty.Parameter`. Reference values are not written here: they are
read from the loaded model (``Scenario.uncertainty_set``).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from m2td3.errors import M2TD3Error, did_you_mean
from m2td3.scenarios.force import FORCE_SCENARIOS, ForceScenario
from m2td3.scenarios.model_fields import resolve_parameters
from m2td3.scenarios.models import make_base_env
from m2td3.scenarios.uncertainty import ALL_GEOMS, FLOOR, Parameter, UncertaintySet

#: Training budget and policy-checkpoint interval by dimension of Ω (the official code's).
BUDGET_BY_DIM = {1: 2_000_000, 2: 4_000_000, 3: 5_000_000}
CHECKPOINT_INTERVAL_BY_DIM = {1: 100_000, 2: 200_000, 3: 250_000}
#: Beyond 3-D (no scenario of the paper's, docs/scenarios.md): the official code's last step,
#: 1M more steps for each dimension past the third, and, as at every dimension above,
#: 20 checkpoints a budget.
BUDGET_PER_EXTRA_DIM = 1_000_000
CHECKPOINTS_PER_BUDGET = 20
MAX_EPISODE_STEPS = 1000


def budget_for_dim(dim: int) -> int:
    """Training steps for a ``dim``-D Ω: 2M, 4M, 5M (the official code's), then 5M plus 1M a
    dimension past the third (6M for 4-D)."""
    if dim in BUDGET_BY_DIM:
        return BUDGET_BY_DIM[dim]
    return BUDGET_BY_DIM[3] + BUDGET_PER_EXTRA_DIM * (dim - 3)


def checkpoint_interval_for(budget: int) -> int:
    """A twentieth of the budget (1e5 of 2M, 2e5 of 4M, 2.5e5 of 5M: the official code's)."""
    return max(budget // CHECKPOINTS_PER_BUDGET, 1)


#: Gymnasium ships the pre-v5 Walker model (right foot friction 0.9, left foot 1.9, as in the
#: paper's model); the v5 default file gives both feet 1.9.
WALKER_V4_MODEL = "walker2d.xml"

#: What a scenario's name may hold: it names run folders and the id ``m2td3/<name>-v0``.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")

FRICTION_MAX_NOTE = (
    "MuJoCo combines the sliding friction of two touching geoms with an element-wise max, and only "
    "the floor geom is written here: a floor friction below a body geom's own value leaves that "
    "geom's contacts unchanged."
)


@dataclass(frozen=True)
class Scenario:
    """A base environment with an ordered set of uncertain parameters.

    Users may build their own (any base environment, any named body mass or geom friction)
    and pass it to :class:`~m2td3.scenarios.env.UncertainEnv` or
    ``gymnasium.make("m2td3/Uncertain-v0", scenario=...)``, or register it
    (``m2td3.register_scenario``) and train and evaluate on it like ours: a run records its
    definition (:mod:`m2td3.scenarios.registry`), so later processes need no user code.
    """

    name: str
    base_env_id: str
    parameters: tuple[Parameter, ...]
    base_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    note: str = ""
    #: Training steps of a run on it; None: the rule by dimension (:func:`budget_for_dim`).
    budget: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise M2TD3Error(
                f"scenario name must be letters, digits, '_', '-' or '.' (it names run folders "
                f"and the Gymnasium id m2td3/<name>-v0), got {self.name!r}"
            )
        if not isinstance(self.base_env_id, str) or not self.base_env_id:
            raise M2TD3Error(
                f"scenario {self.name!r}: base_env_id must be a Gymnasium id such as "
                f"'Hopper-v5', got {self.base_env_id!r}"
            )
        if ":" in self.base_env_id:  # Gymnasium would import MODULE of "MODULE:Id"
            raise M2TD3Error(
                f"scenario {self.name!r}: base_env_id {self.base_env_id!r} names a module to "
                "import; a scenario is data (a run folder's config.json never names code): give "
                "the registered id, after importing the module that registers it"
            )
        if not isinstance(self.parameters, tuple) or not all(
            isinstance(p, Parameter) for p in self.parameters
        ):
            raise M2TD3Error(
                f"scenario {self.name!r}: parameters must be a tuple of m2td3.scenarios.Parameter"
            )
        if not self.parameters:
            raise M2TD3Error(f"scenario {self.name!r} needs at least one parameter")
        labels = [p.label for p in self.parameters]
        repeated = sorted({label for label in labels if labels.count(label) > 1})
        if repeated:  # a parameter's label names its axis of Ω (worst_omega, the figures)
            raise M2TD3Error(
                f"scenario {self.name!r}: parameter label {repeated[0]!r} is given twice; "
                "each parameter needs a label of its own"
            )
        if self.budget is not None and (
            isinstance(self.budget, bool) or not isinstance(self.budget, int) or self.budget < 1
        ):
            raise M2TD3Error(
                f"scenario {self.name!r}: budget must be a whole number of steps >= 1 (or None: "
                f"the rule by dimension), got {self.budget!r}"
            )

    @property
    def dim(self) -> int:
        return len(self.parameters)

    @property
    def gym_id(self) -> str:
        return f"m2td3/{self.name}-v0"

    @property
    def budget_steps(self) -> int:
        """Training steps: the scenario's own ``budget``, else the official code's 2M for 1-D Ω,
        4M for 2-D, 5M for 3-D, and 1M more for each dimension past the third."""
        return budget_for_dim(self.dim) if self.budget is None else self.budget

    @property
    def checkpoint_interval(self) -> int:
        """A twentieth of the budget (the official code's 1e5 / 2e5 / 2.5e5)."""
        if self.budget is None and self.dim in CHECKPOINT_INTERVAL_BY_DIM:
            return CHECKPOINT_INTERVAL_BY_DIM[self.dim]
        return checkpoint_interval_for(self.budget_steps)

    def make_base(self, **kwargs: Any) -> gym.Env:
        """The bare v5 environment class (no TimeLimit), built as ``gymnasium.make`` would."""
        return make_base_env(self.base_env_id, **{**self.base_kwargs, **kwargs})

    @property
    def uncertainty_set(self) -> UncertaintySet:
        return _uncertainty_set(self)

    def describe(self) -> str:
        omega = self.uncertainty_set
        parts = [
            f"{p.label} in [{p.low:g}, {p.high:g}] (reference {r:.4g})"
            for p, r in zip(self.parameters, omega.reference)
        ]
        text = f"{self.name} on {self.base_env_id}: " + "; ".join(parts)
        text += (
            f". Budget {self.budget_steps:,} steps, checkpoints every {self.checkpoint_interval:,}."
        )
        return text + (f" {self.note}" if self.note else "")


@functools.cache
def _uncertainty_set(scenario: Scenario) -> UncertaintySet:
    base = scenario.make_base()
    try:
        if not hasattr(base.unwrapped, "model"):
            raise M2TD3Error(
                f"scenario {scenario.name!r}: base_env_id {scenario.base_env_id!r} is not a "
                "MuJoCo environment (it has no model whose masses and frictions ω could set)"
            )
        writers = resolve_parameters(base.unwrapped.model, scenario.parameters)
        reference = np.array([w.read() for w in writers])
    finally:
        base.close()
    return UncertaintySet(
        names=tuple(p.label for p in scenario.parameters),
        low=np.array([p.low for p in scenario.parameters]),
        high=np.array([p.high for p in scenario.parameters]),
        reference=reference,
    )


def _mass(label: str, body: str | int, low: float, high: float) -> Parameter:
    return Parameter(label, "mass", body, low, high)


def _friction(target: str, low: float, high: float) -> Parameter:
    return Parameter("world friction", "friction", target, low, high)


def _nested(name: str, base: str, params: list[Parameter], **extra: Any) -> list[Scenario]:
    """Scenarios ``name-1..k`` whose parameters are the first 1..k entries of ``params``."""
    return [
        Scenario(f"{name}-{k}", base, tuple(params[:k]), **extra) for k in range(1, len(params) + 1)
    ]


_HOPPER_NOTE = (
    FRICTION_MAX_NOTE + " Hopper's foot has friction 2.0 and its other geoms 0.9, so floor "
    "friction below 0.9 changes nothing and between 0.9 and 2.0 changes only non-foot contacts "
    "(faithful to the paper)."
)
_WALKER_NOTE = (
    FRICTION_MAX_NOTE + " Walker's geoms have friction 0.9 (left foot 1.9), so floor friction "
    "below 0.9 changes nothing (faithful to the paper). Uses Gymnasium's pre-v5 model file "
    f"{WALKER_V4_MODEL} through the v5 class."
)
_ANT3_NOTE = (
    "'front right leg mass' is body index 4 (the official code's index; an unnamed body of the "
    "front-left limb with nominal mass ≈0.07, matching the seed's reference 0.06)."
)

_ANT = _nested(
    "Ant",
    "Ant-v5",
    [
        _mass("torso mass", "torso", 0.1, 3.0),
        _mass("front left leg mass", 2, 0.01, 3.0),
        _mass("front right leg mass", 4, 0.01, 3.0),
    ],
)
_ANT[2] = Scenario(_ANT[2].name, "Ant-v5", _ANT[2].parameters, note=_ANT3_NOTE)

_HUMANOID_STANDUP = [
    Scenario("HumanoidStandup-1", "HumanoidStandup-v5", (_mass("torso mass", "torso", 0.1, 16.0),)),
    Scenario(
        "HumanoidStandup-2",
        "HumanoidStandup-v5",
        (_mass("torso mass", "torso", 0.1, 16.0), _mass("right foot mass", "right_foot", 0.1, 8.0)),
    ),
    # Table 4 narrows the right-foot bound to 5 in the 3-D scenario.
    Scenario(
        "HumanoidStandup-3",
        "HumanoidStandup-v5",
        (
            _mass("torso mass", "torso", 0.1, 16.0),
            _mass("right foot mass", "right_foot", 0.1, 5.0),
            _mass("left thigh mass", "left_thigh", 0.1, 8.0),
        ),
    ),
]

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        *_ANT,
        *_nested(
            "HalfCheetah",
            "HalfCheetah-v5",
            [
                _friction(ALL_GEOMS, 0.1, 4.0),
                _mass("torso mass", "torso", 0.1, 7.0),
                _mass("back thigh mass", "bthigh", 0.1, 3.0),
            ],
        ),
        *_nested(
            "Hopper",
            "Hopper-v5",
            [
                _friction(FLOOR, 0.1, 3.0),
                _mass("torso mass", "torso", 0.1, 3.0),
                _mass("thigh mass", "thigh", 0.1, 4.0),
            ],
            note=_HOPPER_NOTE,
        ),
        *_HUMANOID_STANDUP,
        *_nested(
            "InvertedPendulum",
            "InvertedPendulum-v5",
            [_mass("pole mass", "pole", 1.0, 31.0), _mass("cart mass", "cart", 1.0, 11.0)],
        ),
        *_nested(
            "Walker",
            "Walker2d-v5",
            [
                _friction(FLOOR, 0.1, 4.0),
                _mass("torso mass", "torso", 0.1, 5.0),
                _mass("thigh mass", "thigh", 0.1, 6.0),
            ],
            base_kwargs={"xml_file": WALKER_V4_MODEL},
            note=_WALKER_NOTE,
        ),
        Scenario("SmallHalfCheetah-1", "HalfCheetah-v5", (_friction(ALL_GEOMS, 0.1, 3.0),)),
        Scenario("SmallHopper-1", "Hopper-v5", (_friction(FLOOR, 0.1, 2.0),), note=_HOPPER_NOTE),
    ]
}


#: User scenarios known to this process, by name: registered (``m2td3.register_scenario``) or
#: rebuilt from a run's config.json, whose recorded definition makes a later process (a resume,
#: an evaluation worker, the report) know the scenario without importing the user's code.
USER_SCENARIOS: dict[str, Scenario] = {}


def is_built_in(name: str) -> bool:
    """Whether ``name`` is one of the package's scenarios (the paper's, the Small variants,
    the force envs)."""
    return name in SCENARIOS or name in FORCE_SCENARIOS


def get_scenario(scenario: str | Scenario | ForceScenario) -> Scenario | ForceScenario:
    """Look a scenario up by name (``"Hopper-2"``, or its Gymnasium id ``"m2td3/Hopper-2-v0"``);
    the force scenarios of Appendix J (``"HopperAdv"``) and the user scenarios this process
    knows (registered, or recorded in a run's config) are found too."""
    if isinstance(scenario, Scenario | ForceScenario):
        return scenario
    name = str(scenario).removeprefix("m2td3/").removesuffix("-v0")
    if name in FORCE_SCENARIOS:
        return FORCE_SCENARIOS[name]
    if name in SCENARIOS:
        return SCENARIOS[name]
    if name in USER_SCENARIOS:
        return USER_SCENARIOS[name]
    names = ", ".join([*SCENARIOS, *FORCE_SCENARIOS])
    mine = f"; registered here: {', '.join(USER_SCENARIOS)}" if USER_SCENARIOS else ""
    hint = did_you_mean(name, [*SCENARIOS, *FORCE_SCENARIOS, *USER_SCENARIOS])
    raise M2TD3Error(
        f"unknown scenario {scenario!r}; choose one of: {names}{mine}; or your own "
        "(m2td3.register_scenario, a scenario file FILE.json, or MODULE:NAME; docs/scenarios.md)"
        f"{hint}"
    )
