"""``RUN/evaluation/summary.json`` as one typed record: written by the evaluation (of a run or of
an external policy), read by the report, the figures, the API and the CLI.

The file's JSON is unchanged from earlier versions (the same keys), so older summaries load; a
curve point without ``scenario`` (written before it was recorded) takes the summary's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import finite_number, read_json, write_json
from m2td3.run_folder.statistics import NAMES, NamedStatistics
from m2td3.scenarios.backends import REFERENCE_BACKEND

#: The grid statistics a curve point records (run_folder/statistics.py), by name.
METRICS = NAMES
#: The evaluation settings a curve point records (with the policy's digest, its cache key).
SETTINGS = ("points_per_dim", "episodes", "seed")


class CorruptSummary(M2TD3Error):
    """A summary that is not what the evaluation writes (its message is one line)."""


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class CurvePoint(NamedStatistics):
    """One evaluated checkpoint: the grid's statistics (``statistics``, by name; ``worst``,
    ``average`` and ``reference`` read them), its worst ω, and the cache key it was computed
    under (scenario, step, policy digest, evaluation settings)."""

    step: int
    #: Every grid statistic of run_folder/statistics.py by name (in its JSON: a key each).
    statistics: Mapping[str, float] = field(hash=False)
    worst_omega: tuple[float, ...]
    scenario: str
    policy_sha256: str
    points_per_dim: int
    episodes: int
    seed: int  # the evaluation's seed (the training seed is the summary's)
    #: An adaptive evaluation's record (δ, episodes run of the full count, the share saved,
    #: R_average's standard error); None: the full protocol (the key is then left out).
    adaptive: dict[str, Any] | None = None
    #: The physics backend the episodes ran on; the reference (``native``) is left out of the
    #: JSON.
    backend: str = REFERENCE_BACKEND

    def settings(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in SETTINGS}

    def to_json(self) -> dict[str, Any]:
        numbers = {name: self.statistics[name] for name in METRICS}
        data = {"step": self.step, **numbers, **dataclasses.asdict(self)}
        del data["statistics"]  # a key per statistic, after the step, as the file always had
        data["worst_omega"] = list(self.worst_omega)
        if self.adaptive is None:
            del data["adaptive"]
        if self.backend == REFERENCE_BACKEND:
            del data["backend"]
        return data

    @classmethod
    def from_json(cls, data: Any, scenario: str, where: str) -> CurvePoint:
        """A point from its JSON (``scenario``: the summary's, for points without one)."""
        if not isinstance(data, dict):
            raise CorruptSummary(f"{where} is not an object")
        bad = [m for m in METRICS if not finite_number(data.get(m))]
        if bad:
            raise CorruptSummary(f"{where}: {', '.join(map(repr, bad))} must be finite numbers")
        omega = data.get("worst_omega")
        if not isinstance(omega, list) or not all(finite_number(v) for v in omega):
            raise CorruptSummary(f"{where}: 'worst_omega' is not a vector of numbers")
        missing = [n for n in ("step", *SETTINGS) if not _integer(data.get(n))]
        if missing or data["step"] < 0:
            raise CorruptSummary(f"{where}: {', '.join(map(repr, missing or ['step']))} invalid")
        scenario = data.get("scenario", scenario)
        digest, backend = data.get("policy_sha256"), data.get("backend", REFERENCE_BACKEND)
        if not isinstance(backend, str):
            raise CorruptSummary(f"{where}: 'backend' must be a string")
        if not isinstance(scenario, str) or not isinstance(digest, str):
            raise CorruptSummary(f"{where}: 'scenario' and 'policy_sha256' must be strings")
        return cls(
            step=data["step"],
            statistics={name: float(data[name]) for name in METRICS},
            worst_omega=tuple(float(v) for v in omega),
            scenario=scenario,
            policy_sha256=digest,
            **{n: data[n] for n in SETTINGS},
            adaptive=data["adaptive"] if isinstance(data.get("adaptive"), dict) else None,
            backend=backend,
        )


@dataclass(frozen=True)
class EvaluationSummary:
    """What ``m2td3 evaluate`` wrote for one run (or external policy): every evaluated
    checkpoint in step order, the one the call chose last, and the worst-case search, if any
    (its own record: method, start and best ω and values, number of evaluations)."""

    scenario: str
    algorithm: str  # the label, for an external policy
    seed: int  # the training seed
    preset: str | None  # "external" for an external policy
    checkpoints: tuple[CurvePoint, ...]
    last: CurvePoint
    search: dict[str, Any] | None = None

    def point(self, step: int) -> CurvePoint | None:
        return next((c for c in self.checkpoints if c.step == step), None)

    def with_last(self, point: CurvePoint) -> EvaluationSummary:
        return dataclasses.replace(self, last=point)

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "algorithm": self.algorithm,
            "seed": self.seed,
            "preset": self.preset,
            "checkpoints": [c.to_json() for c in self.checkpoints],
            "last": self.last.to_json(),
            "search": self.search,
        }

    def write(self, path: Path) -> None:
        write_json(path, self.to_json())

    @classmethod
    def from_json(cls, data: Any, path: Path) -> EvaluationSummary:
        """The record, or a one-line :class:`CorruptSummary` naming the file and the field."""
        prefix = f"corrupt evaluation summary {path}"
        if not isinstance(data, dict):
            raise CorruptSummary(f"{prefix}: not a JSON object; run `m2td3 evaluate` again")
        scenario, algorithm = data.get("scenario"), data.get("algorithm")
        if not isinstance(scenario, str) or not isinstance(algorithm, str):
            raise CorruptSummary(f"{prefix}: 'scenario' and 'algorithm' must be strings")
        if not _integer(data.get("seed")):
            raise CorruptSummary(f"{prefix}: 'seed' must be an integer")
        preset, search = data.get("preset"), data.get("search")
        if preset is not None and not isinstance(preset, str):
            raise CorruptSummary(f"{prefix}: 'preset' must be a string")
        if search is not None and not isinstance(search, dict):
            raise CorruptSummary(f"{prefix}: 'search' must be an object")
        if "last" not in data:
            raise CorruptSummary(f"{prefix}: 'last' is missing; run `m2td3 evaluate` again")
        checkpoints = data.get("checkpoints", [])
        if not isinstance(checkpoints, list):
            raise CorruptSummary(f"{prefix}: 'checkpoints' must be a list")
        try:
            last = CurvePoint.from_json(data["last"], scenario, "'last'")
            points = tuple(
                CurvePoint.from_json(c, scenario, f"checkpoint {i}")
                for i, c in enumerate(checkpoints)
            )
        except CorruptSummary as error:
            raise CorruptSummary(f"{prefix}: {error}; run `m2td3 evaluate` again") from None
        return cls(scenario, algorithm, data["seed"], preset, points, last, search)

    @classmethod
    def read(cls, path: Path) -> EvaluationSummary:
        data = read_json(path, "evaluation summary (run `m2td3 evaluate` first)")
        return cls.from_json(data, path)


def readable_points(path: Path, scenario: str) -> tuple[list[CurvePoint], Any]:
    """The curve points of an earlier summary that still parse, and its raw ``search`` entry:
    what a new evaluation keeps (a damaged file or point is dropped, its grids recomputed)."""
    if not path.exists():
        return [], None
    try:
        data = read_json(path, "evaluation summary")
    except M2TD3Error:
        return [], None
    if not isinstance(data, dict):
        return [], None
    points = []
    for i, c in enumerate(data.get("checkpoints") or []):
        try:
            points.append(CurvePoint.from_json(c, scenario, f"checkpoint {i}"))
        except CorruptSummary:
            continue
    return points, data.get("search")
