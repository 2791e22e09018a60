"""One evaluation request: what an evaluation computes, built and checked once at either door
(``m2td3 evaluate``'s flags, the keyword arguments of ``m2td3.evaluate`` and ``Run.evaluate``)
and carried unchanged to the engines. The evaluation's counterpart of the training's
``TrainConfig``: frozen, checked on creation (one :class:`~m2td3.errors.BadSetting` line naming
the API's word for the setting; the command line names its flag), and recorded in every grid and
curve point it produces (``protocol.settings()``, ``adaptive``, ``backend``).

How it is shown (a progress bar, where notes go) and the doors' gates (``yes``, ``oversubscribe``)
are not part of it: they change nothing an evaluation computes.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any, TypeGuard

from m2td3.errors import BadSetting, NamesOptions
from m2td3.run_folder.layout import Checkpoints
from m2td3.scenarios.backends import REFERENCE_BACKEND, evaluation_backends, get_backend
from m2td3.scenarios.protocol import PAPER, Protocol, as_int, as_real

#: The default δ of the adaptive evaluation: the chance, under its assumptions, that any bound
#: fails (docs/evaluation.md).
DEFAULT_DELTA = 0.01
#: How the adaptive evaluation estimates a point's spread (``m2td3.evaluation.adaptive``): pooled
#: over its grid neighbourhood (the default), or from its own returns alone.
BOUNDS = ("neighbours", "own")
DEFAULT_BOUND = "neighbours"
#: The worst-case search's default budget (ω evaluations).
DEFAULT_SEARCH_BUDGET = 60


def check_delta(delta: object) -> float:
    """δ as a Python float when it is a number in (0, 1) (a NumPy one too), else one line."""
    value = as_real(delta)
    if value is None or not 0 < value < 1:
        raise BadSetting("delta", f"must be a number in (0, 1), got {delta!r}")
    return value


def check_bound(bound: object) -> str:
    if bound not in BOUNDS:
        raise BadSetting("bound", f"must be one of {', '.join(BOUNDS)}, got {bound!r}")
    return str(bound)


def check_checkpoints(checkpoints: object) -> Checkpoints:
    """``"last"``, ``"all"``, a step or a non-empty list of steps (integers >= 0, NumPy ones
    too, taken as Python ints)."""

    def is_step(value: object) -> TypeGuard[numbers.Integral]:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            return False
        return int(value) >= 0

    if checkpoints == "last" or checkpoints == "all":
        return checkpoints
    if is_step(checkpoints):
        return int(checkpoints)
    if isinstance(checkpoints, list | tuple) and checkpoints and all(map(is_step, checkpoints)):
        return [int(step) for step in checkpoints]
    raise BadSetting(
        "checkpoints",
        f"takes last, all, a step or a non-empty list of steps (integers >= 0), got "
        f"{checkpoints!r}",
    )


def parse_checkpoints(text: str) -> Checkpoints:
    """Checkpoints as text (the command line's): ``last``, ``all`` or comma-separated steps such
    as ``100000,200000``."""
    if text == "last":
        return "last"
    if text == "all":
        return "all"
    parts = [part.strip() for part in text.split(",")]
    if not parts or not all(part.isdigit() for part in parts):
        raise BadSetting("checkpoints", f"takes last, all or comma-separated steps, got {text!r}")
    return [int(part) for part in parts]


@dataclass(frozen=True)
class Adaptive:
    """The adaptive worst-case evaluation's settings (docs/evaluation.md)."""

    delta: float = DEFAULT_DELTA
    bound: str = DEFAULT_BOUND

    def __post_init__(self) -> None:
        object.__setattr__(self, "delta", check_delta(self.delta))
        object.__setattr__(self, "bound", check_bound(self.bound))


@dataclass(frozen=True)
class EvaluationRequest:
    """What one evaluation computes: the protocol, which checkpoints, the backend, the adaptive
    evaluation (None: every episode), the worker processes and episodes per wave (None: the
    engine's defaults; the returns are the same bits for any), and the worst-case search."""

    protocol: Protocol = PAPER
    checkpoints: Checkpoints = "last"
    backend: str = REFERENCE_BACKEND
    adaptive: Adaptive | None = None
    workers: int | None = None
    wave_size: int | None = None
    search: bool = False
    search_budget: int = DEFAULT_SEARCH_BUDGET

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.protocol, Protocol):
            raise BadSetting("protocol", f"must be a Protocol, got {self.protocol!r}")
        set_(self, "checkpoints", check_checkpoints(self.checkpoints))
        backends = evaluation_backends()  # the registry's (native; mjx, approximate)
        if self.backend not in backends:
            raise BadSetting("backend", f"takes {' or '.join(backends)}, got {self.backend!r}")
        if self.adaptive is not None and not isinstance(self.adaptive, Adaptive):
            raise BadSetting("adaptive", f"must be an Adaptive or None, got {self.adaptive!r}")
        for name in ("workers", "wave_size"):
            value = getattr(self, name)
            if value is not None:
                hint = " (or left out: one per core)" if name == "workers" else ""
                set_(self, name, as_int(name, value, 1, hint=hint))
        if not isinstance(self.search, bool):
            raise BadSetting("search", f"must be True or False, got {self.search!r}")
        set_(self, "search_budget", as_int("search_budget", self.search_budget, 1))
        if not get_backend(self.backend).adaptive and (self.search or self.adaptive is not None):
            raise NamesOptions(
                "{backend} " + self.backend + " runs the full grid only: leave out {search} and "
                "{adaptive} (they run on the " + REFERENCE_BACKEND + " backend)"
            )

    @classmethod
    def build(
        cls,
        *,
        points: int = PAPER.points_per_dim,
        episodes: int = PAPER.episodes,
        seed: int = PAPER.seed,
        checkpoints: Checkpoints = "last",
        backend: str = REFERENCE_BACKEND,
        adaptive: bool | float | None = False,
        workers: int | None = None,
        wave_size: int | None = None,
        search: bool = False,
        search_budget: int = DEFAULT_SEARCH_BUDGET,
    ) -> EvaluationRequest:
        """The request from the doors' words: ``points`` per dimension; ``adaptive`` False (or
        None) for every episode, True for the default δ, or a δ in (0, 1)."""
        return cls(
            protocol=Protocol(points, episodes, seed),
            checkpoints=checkpoints,
            backend=backend,
            adaptive=as_adaptive(adaptive),
            workers=workers,
            wave_size=wave_size,
            search=search,
            search_budget=search_budget,
        )

    @property
    def points_per_dim(self) -> int:
        return self.protocol.points_per_dim

    @property
    def episodes(self) -> int:
        return self.protocol.episodes

    @property
    def seed(self) -> int:
        return self.protocol.seed

    @property
    def delta(self) -> float | None:
        """The adaptive evaluation's δ (None: every episode)."""
        return None if self.adaptive is None else self.adaptive.delta

    def settings(self) -> dict[str, int]:
        """The protocol's keys, as every grid and curve point records them."""
        return self.protocol.settings()

    def to_json(self) -> dict[str, Any]:
        """The request as plain JSON values (a job spec): :meth:`from_json` reads it back."""
        return {
            **self.settings(),
            "checkpoints": self.checkpoints,
            "backend": self.backend,
            "adaptive": None if self.adaptive is None else
            {"delta": self.adaptive.delta, "bound": self.adaptive.bound},
            "workers": self.workers,
            "wave_size": self.wave_size,
            "search": self.search,
            "search_budget": self.search_budget,
        }  # fmt: skip

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EvaluationRequest:
        adaptive = data.get("adaptive")
        return cls(
            protocol=Protocol.from_settings(data),
            checkpoints=data.get("checkpoints", "last"),
            backend=data.get("backend", REFERENCE_BACKEND),
            adaptive=None if adaptive is None else Adaptive(**adaptive),
            workers=data.get("workers"),
            wave_size=data.get("wave_size"),
            search=data.get("search", False),
            search_budget=data.get("search_budget", DEFAULT_SEARCH_BUDGET),
        )


def answered_by(recorded: dict[str, Any] | None, adaptive: Adaptive | None) -> bool:
    """Whether a result recorded with ``recorded`` (a grid's or a curve point's adaptive record;
    None: the full protocol) answers a request for ``adaptive``: a full one answers any request,
    an adaptive one only an adaptive request with its δ and bound (one recorded before the bound
    was used each point's own spread)."""
    if recorded is None:
        return True
    return (
        adaptive is not None
        and recorded.get("delta") == adaptive.delta
        and recorded.get("bound", "own") == adaptive.bound
    )


def as_adaptive(adaptive: bool | float | Adaptive | None) -> Adaptive | None:
    """``adaptive=`` as the doors take it: False or None → None (the full protocol), True → the
    default δ, a number → that δ (a NumPy one too)."""
    if isinstance(adaptive, Adaptive) or adaptive is None:
        return adaptive
    if adaptive is False or adaptive is True:
        return Adaptive() if adaptive else None
    if type(adaptive).__name__ == "bool_":  # NumPy's booleans are booleans
        return Adaptive() if bool(adaptive) else None
    return Adaptive(delta=check_delta(adaptive))
