"""The grid statistics of an evaluation, defined once (docs/architecture.md, "Adding a
statistic"): R_worst, R_average and R_ref, each with its computation from a grid's returns,
its keys in the records and its words in tables, figures and the terminal.

Grid records, evaluation summaries, ``metrics.jsonl`` and TensorBoard, the trackers, the API's
``WorstCase``, the report's tables and figures and the terminal all read :data:`STATISTICS`:
a statistic added to it appears in each of them. It lives in the run folder's floor, below
every one of its readers, and needs nothing but numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridReturns:
    """What a statistic is computed from: one policy's returns on a grid of Ω."""

    #: (P,): R(μ, ω) at each grid point, the mean over the episodes it ran.
    point_means: np.ndarray
    #: (P,) bool: the points that ran every episode (all of them, for a full evaluation; an
    #: adaptive one stops the points that cannot be the minimum early).
    complete: np.ndarray
    #: (E,): the episode returns at the model's reference ω.
    reference_returns: np.ndarray


@dataclass(frozen=True)
class Statistic:
    """One number of a grid evaluation, and every name it goes by."""

    #: Its key in a grid's summary (``.npz``/``.json``), ``evaluation/summary.json``,
    #: ``WorstCase.as_dict()``, table.csv and table_per_seed.csv; also its attribute name.
    name: str
    #: Its name in tables, figures and the terminal (``R_worst``).
    label: str
    #: Its key in a ``metrics.jsonl`` record, and ``eval/KEY`` in TensorBoard and trackers.
    log_key: str
    #: Its value from a grid's returns: a pure function of :class:`GridReturns`.
    compute: Callable[[GridReturns], float]
    #: What it is, as the sentence under table.md and atop captions.md say it.
    definition: str
    #: How one run's value is described in stats.md; None: no bootstrap statistics of it.
    per_run: str | None = None
    #: How a value is printed (a table cell, a terminal line).
    fmt: str = ".1f"

    def text(self, value: float) -> str:
        """``R_worst 12.3``: the statistic and its value, as a line of the terminal shows it."""
        return f"{self.label} {value:{self.fmt}}"


def grid_worst(returns: GridReturns) -> float:
    """The minimum over the grid points that ran every episode (the full protocol's points)."""
    return float(np.min(returns.point_means[returns.complete]))


def grid_average(returns: GridReturns) -> float:
    """The mean over every grid point of its mean return."""
    return float(returns.point_means.mean())


def reference_return(returns: GridReturns) -> float:
    """The mean return at the reference ω."""
    return float(returns.reference_returns.mean())


#: The name of R_worst: the one statistic attained at a grid point (``worst_omega``).
WORST = "worst"

#: Every statistic of a grid evaluation, in the order records, tables and lines give them.
STATISTICS: tuple[Statistic, ...] = (
    Statistic(
        name=WORST,
        label="R_worst",
        log_key="R_worst",
        compute=grid_worst,
        definition=(
            "R_worst: per run (training seed), the lowest R(μ, ω) over the evaluation grid; a "
            "table cell or a curve is the mean over seeds of these per-seed minima"
        ),
        per_run="R_worst of a run: the lowest R(μ, ω) over its evaluation grid, as in table.md. ",
    ),
    Statistic(
        name="average",
        label="R_average",
        log_key="R_average",
        compute=grid_average,
        definition=(
            "R_average: per run, the mean of R(μ, ω) over the grid; then the mean over seeds"
        ),
        per_run="R_average of a run: the mean of R(μ, ω) over its evaluation grid. ",
    ),
    Statistic(
        name="reference",
        label="R_ref",
        log_key="R_ref",
        compute=reference_return,
        definition="R_ref: per run, R(μ, ω) at the model's reference ω; then the mean over seeds",
    ),
)

#: The statistics' names (their record keys), in table order.
NAMES: tuple[str, ...] = tuple(s.name for s in STATISTICS)
#: The statistics stats.md bootstraps (those with a ``per_run`` description).
BOOTSTRAPPED: tuple[Statistic, ...] = tuple(s for s in STATISTICS if s.per_run is not None)


class NamedStatistics:
    """``worst``, ``average`` and ``reference`` read from a record's ``statistics`` mapping:
    the three statistics' attribute names from before the table, shared by the API's
    ``WorstCase`` and the summary's ``CurvePoint``."""

    statistics: Mapping[str, float]

    @property
    def worst(self) -> float:
        return self.statistics["worst"]

    @property
    def average(self) -> float:
        return self.statistics["average"]

    @property
    def reference(self) -> float:
        return self.statistics["reference"]


def statistic(name: str) -> Statistic:
    """The statistic of that name (``worst``) or label (``R_worst``)."""
    for candidate in STATISTICS:
        if name in (candidate.name, candidate.label):
            return candidate
    raise KeyError(f"no grid statistic {name!r}; known: {', '.join(NAMES)}")


def compute_all(returns: GridReturns) -> dict[str, float]:
    """Every statistic's value, by name, in table order."""
    return {s.name: s.compute(returns) for s in STATISTICS}


def log_values(values: Mapping[str, float]) -> dict[str, float]:
    """The statistics by their ``metrics.jsonl`` keys (``R_worst``: value), in table order."""
    return {s.log_key: values[s.name] for s in STATISTICS}


def statistics_text(values: Mapping[str, float], worst_omega: Sequence[float] | None = None) -> str:
    """``R_worst 1.0 at ω = [0.5], R_average 2.0, R_ref 3.0``: the statistics on one line (the
    grid point of R_worst after it, when given)."""
    parts = []
    for s in STATISTICS:
        at = f" at ω = {list(worst_omega)}" if s.name == WORST and worst_omega is not None else ""
        parts.append(s.text(values[s.name]) + at)
    return ", ".join(parts)
