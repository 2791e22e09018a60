"""The physics backends: one registry of what each one steps and what its results promise.

A backend steps the sub-envs of :class:`~m2td3.scenarios.vector.OmegaVectorEnv`. It is one
:class:`Backend` entry in :data:`REGISTRY`: its capabilities, and two plain functions of its own
module, ``unsupported(scenario)`` (why it cannot step a scenario, None when it can) and
``dynamics(scenario, envs)`` (the batched reset and step over the sub-envs' models, the
:class:`Dynamics` protocol). Everything above asks this registry: the vector env (which backend,
which settings), the evaluation (which backends evaluate a run, which run the adaptive
evaluation), the run folder (``evaluation/`` for exact results, ``evaluation-<name>/`` for
another physics), the logs (``eval`` or ``eval-<name>``), the tables (a row of its own), the
API's and the command line's choices. Adding a backend is its module and one entry here
(docs/architecture.md).

- ``native``: the sub-envs' ``MjModel``/``MjData`` stepped directly, observations, rewards and
  termination computed over the batch (:mod:`m2td3.scenarios.native`); bit-identical to
  Gymnasium's own stepping. The default wherever it covers the base env.
- ``gymnasium``: every sub-env built by ``gymnasium.make`` and stepped through its wrappers:
  the reference semantics, and the fallback for a user scenario on another base env.
- ``mjx`` (optional, ``m2td3[mjx]``; never the default): the whole batch stepped by one
  vmapped, jitted MuJoCo MJX program (:mod:`m2td3.scenarios.mjx_backend`); float32, close to
  native but never bit-identical, so its results are kept apart.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios import mjx_backend, native

if TYPE_CHECKING:
    from m2td3.scenarios.catalog import Scenario
    from m2td3.scenarios.force import ForceScenario
    from m2td3.scenarios.omega_env import OmegaEnv

    AnyScenario = Scenario | ForceScenario

#: The backend whose evaluations are the reference: results in ``evaluation/``, log kind
#: ``eval``, and the name a record leaves out (every stored record without one is its).
REFERENCE_BACKEND = "native"


class Dynamics(Protocol):
    """Batched reset and step of some of a vector env's sub-envs (their local indices): what a
    backend other than ``gymnasium`` provides. ``before_step(i)`` / ``after_step(i)`` are a
    force env's hooks (its push is written before a step and cleared after it)."""

    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> np.ndarray:
        """Reset the sub-envs ``indices`` (each ω already written to its model); their first
        observations."""
        ...

    def step(
        self,
        indices: Sequence[int],
        actions: np.ndarray,
        before_step: Callable[[int], None] | None = None,
        after_step: Callable[[int], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One env step (``frame_skip`` physics steps) of each sub-env in ``indices`` with its
        row of ``actions``: (observations, rewards, terminated)."""
        ...


@dataclass(frozen=True)
class Backend:
    """One physics backend and what it promises."""

    name: str
    #: One line for help texts.
    summary: str
    #: Same bits as Gymnasium's own stepping: its results are the reference's (one evaluation
    #: folder, one curve). An inexact backend's are kept apart, never averaged with them.
    exact: bool
    #: The float type the physics runs in.
    precision: str
    #: Why it cannot step ``scenario`` (None: it can), including a missing optional install.
    unsupported: Callable[[AnyScenario], str | None]
    #: Its :class:`Dynamics` over the sub-envs; None: each sub-env is stepped through
    #: ``gymnasium.make``'s wrappers.
    dynamics: Callable[[AnyScenario, list[OmegaEnv]], Dynamics] | None = None
    #: The vector env's settings it cannot honour, refused in one line (workers, render_mode).
    check_vector: Callable[[int, str | None], None] | None = None
    #: Offered for a run's grid evaluation (``m2td3 evaluate --backend``, ``Run.evaluate``).
    evaluates: bool = False
    #: Runs the adaptive evaluation and the worst-case search (False: the full grid only).
    adaptive: bool = True
    #: Chosen when none is asked for, wherever it covers the scenario (the first such wins).
    default: bool = False

    def check(self, scenario: AnyScenario) -> None:
        """One line if this backend cannot step ``scenario``."""
        reason = self.unsupported(scenario)
        if reason is not None:
            raise M2TD3Error(reason)


def _native_unsupported(scenario: AnyScenario) -> str | None:
    if native.supports(scenario.base_env_id):
        return None
    return (
        f"backend 'native' covers {', '.join(native.NATIVE_FAMILIES)}; {scenario.name} is "
        f"built on {scenario.base_env_id}: use backend='gymnasium'"
    )


def _covers_all(scenario: AnyScenario) -> str | None:
    return None


def _mjx_unsupported(scenario: AnyScenario) -> str | None:
    reason = mjx_backend.unsupported_reason(scenario)
    if reason is not None:
        return reason
    try:
        mjx_backend.load_mjx()
    except M2TD3Error as missing:  # not installed, or mujoco and mujoco-mjx of two releases
        return str(missing)
    return None


REGISTRY: dict[str, Backend] = {
    backend.name: backend
    for backend in (
        Backend(
            "native",
            "MuJoCo stepped directly over the batch (exact)",
            exact=True,
            precision="float64",
            unsupported=_native_unsupported,
            dynamics=native.make_dynamics,
            evaluates=True,
            default=True,
        ),
        Backend(
            "gymnasium",
            "each sub-env through gymnasium.make's wrappers (exact, the reference semantics)",
            exact=True,
            precision="float64",
            unsupported=_covers_all,
            default=True,
        ),
        Backend(
            "mjx",
            "MuJoCo MJX, one jitted program (approximate: float32, results apart)",
            exact=False,
            precision="float32",
            unsupported=_mjx_unsupported,
            dynamics=mjx_backend.make_dynamics,
            check_vector=mjx_backend.check_vector_settings,
            evaluates=True,
            adaptive=False,
        ),
    )
}


def get_backend(name: Any) -> Backend:
    """The registered backend ``name``, else one line naming them."""
    found = REGISTRY.get(name) if isinstance(name, str) else None
    if found is None:
        raise M2TD3Error(f"backend must be one of {', '.join(REGISTRY)}, got {name!r}")
    return found


def exact_backends() -> tuple[str, ...]:
    """The backends whose results are the same bits (tests/test_vector_env.py steps each)."""
    return tuple(name for name, backend in REGISTRY.items() if backend.exact)


def evaluation_backends() -> tuple[str, ...]:
    """The backends a run's grid evaluation can ask for; the reference first."""
    return tuple(name for name, backend in REGISTRY.items() if backend.evaluates)


def evaluation_choices() -> str:
    """The evaluation backends for a help text: ``native (exact) or mjx (approximate, apart)``."""
    words = [
        f"{name} ({'exact' if REGISTRY[name].exact else 'approximate, apart'})"
        for name in evaluation_backends()
    ]
    return ", ".join(words[:-1]) + f" or {words[-1]}" if len(words) > 1 else words[0]


def results_apart(name: str) -> bool:
    """Whether results computed on backend ``name`` are kept apart from the reference's (their
    own evaluation folder, log kind and table rows). A name this version does not know (a
    folder from another version) is kept apart too."""
    backend = REGISTRY.get(name)
    return backend is None or not backend.exact


def apart_suffix(name: str) -> str:
    """What a backend's results add to their folder and log kind: ``""`` for the reference
    (``evaluation/``, ``eval``), ``"-<name>"`` for results kept apart (``evaluation-mjx/``,
    ``eval-mjx``)."""
    return f"-{name}" if results_apart(name) else ""


def default_backend(scenario: AnyScenario) -> str:
    """The first default backend that covers ``scenario`` (the fastest exact one)."""
    for name, backend in REGISTRY.items():
        if backend.default and backend.unsupported(scenario) is None:
            return name
    raise M2TD3Error(f"no default backend covers {scenario.name}")  # gymnasium covers all


def choose_backend(name: str | None, scenario: AnyScenario) -> Backend:
    """``name`` (None: :func:`default_backend`) checked against ``scenario``, in one line."""
    backend = get_backend(default_backend(scenario) if name is None else name)
    backend.check(scenario)
    return backend
