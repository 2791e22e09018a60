"""A policy's returns on a scenario's grid of Ω and the ``.npz`` file that holds them
(docs/run-folder.md): written by the evaluation, read by training's background evaluator, the
report, the figures and the API, so it lives in the run folder's floor, below all of them."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import atomic_write, load_npz, read_json_object, write_json
from m2td3.run_folder.statistics import NAMES, GridReturns, compute_all, statistic


@dataclass
class GridEvaluation:
    """Returns of a policy on the evaluation grid of a scenario, plus at its reference ω.

    An adaptive evaluation (``m2td3.evaluation.adaptive``) leaves the episodes it did not run
    NaN (length -1) and records how it ran in ``adaptive``; R_worst is then the minimum over the
    points that ran every episode, and R_average the mean of each point's mean over the
    episodes it ran."""

    scenario: str
    omegas: np.ndarray  # (P, d), uncertainty_set.grid order
    returns: np.ndarray  # (P, E) undiscounted episode returns
    lengths: np.ndarray  # (P, E)
    reference_returns: np.ndarray  # (E,)
    reference_lengths: np.ndarray  # (E,)
    points_per_dim: int
    seed: int
    meta: dict[str, Any] = field(default_factory=dict)
    #: How an adaptive evaluation ran (δ, episodes run, points in play by round); None: full.
    adaptive: dict[str, Any] | None = None

    @property
    def complete(self) -> np.ndarray:
        """Which grid points ran every episode (all of them, for a full evaluation)."""
        return ~np.isnan(self.returns).any(axis=1)

    @property
    def point_means(self) -> np.ndarray:
        """R(μ, ω) at each grid point: the mean over its episodes (those it ran)."""
        means = self.returns.mean(axis=1)
        partial = ~self.complete
        if partial.any():
            means[partial] = np.nanmean(self.returns[partial], axis=1)
        return means

    @property
    def worst_index(self) -> int:
        means = self.point_means
        return int(np.flatnonzero(self.complete)[np.argmin(means[self.complete])])

    @property
    def worst_omega(self) -> np.ndarray:
        return self.omegas[self.worst_index]

    def grid_returns(self) -> GridReturns:
        """What the statistics are computed from (run_folder/statistics.py)."""
        return GridReturns(self.point_means, self.complete, self.reference_returns)

    def statistics(self) -> dict[str, float]:
        """Every grid statistic (R_worst, R_average, R_ref, …) by name, in table order."""
        return compute_all(self.grid_returns())

    @property
    def worst(self) -> float:
        """R_worst = min over the grid of R(μ, ω)."""
        return statistic("worst").compute(self.grid_returns())

    @property
    def average(self) -> float:
        """R_average = mean over the grid of R(μ, ω)."""
        return statistic("average").compute(self.grid_returns())

    @property
    def reference(self) -> float:
        """R_ref = R(μ, ω_ref), ω_ref the model's nominal parameters."""
        return statistic("reference").compute(self.grid_returns())

    @property
    def episodes(self) -> int:
        return int(self.returns.shape[1])

    def summary(self) -> dict[str, Any]:
        if self.adaptive is not None:
            return {**self._summary(), "adaptive": self.adaptive}
        return self._summary()

    def _summary(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            **self.statistics(),
            "worst_omega": self.worst_omega.tolist(),
            "points_per_dim": self.points_per_dim,
            "episodes": self.episodes,
            "seed": self.seed,
            **self.meta,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """``path.npz``: the arrays and, inside the same file, the summary that keys the cache
        (one atomic rename: a kill or a failed write can never pair new arrays with an old
        key); then ``path.json``, a copy of the summary for people and plots."""
        path = Path(path)
        summary = self.summary()
        atomic_write(
            path.with_suffix(".npz"),
            lambda f: np.savez(
                f,
                omegas=self.omegas,
                returns=self.returns,
                lengths=self.lengths,
                reference_returns=self.reference_returns,
                reference_lengths=self.reference_lengths,
                summary_json=np.array(json.dumps(summary, default=_plain)),
            ),
        )
        write_json(path.with_suffix(".json"), summary)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GridEvaluation:
        """The evaluation saved by :meth:`save`, keyed by the summary inside its ``.npz``. An
        array file from before the summary moved inside it is keyed by its ``.json`` only when
        every number of that summary agrees with the arrays."""
        path = Path(path)
        names = ("omegas", "returns", "lengths", "reference_returns", "reference_lengths")
        arrays_path = path.with_suffix(".npz")
        arrays = load_npz(arrays_path, "evaluation arrays", names)
        embedded = _embedded_summary(arrays_path)
        if embedded is None:
            summary = read_json_object(
                path.with_suffix(".json"),
                "evaluation summary",
                {"scenario": str, "points_per_dim": int, "seed": int},
            )
        else:
            summary = embedded
        for name, kind in (("scenario", str), ("points_per_dim", int), ("seed", int)):
            if not isinstance(summary.get(name), kind) or isinstance(summary.get(name), bool):
                raise M2TD3Error(f"corrupt evaluation arrays {arrays_path}: its key lacks {name}")
        known = {
            "scenario",
            *NAMES,
            "worst_omega",
            "points_per_dim",
            "episodes",
            "seed",
            "adaptive",
        }
        adaptive = summary.get("adaptive")
        loaded = cls(
            scenario=summary["scenario"],
            points_per_dim=summary["points_per_dim"],
            seed=summary["seed"],
            meta={k: v for k, v in summary.items() if k not in known},
            adaptive=adaptive if isinstance(adaptive, dict) else None,
            **arrays,
        )
        if embedded is None:
            _check_legacy_key(loaded, summary, path)
        return loaded


def _plain(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _embedded_summary(path: Path) -> dict[str, Any] | None:
    """The summary stored inside a grid's ``.npz`` (None: a file written before it was)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "summary_json" not in data.files:
                return None
            text = str(data["summary_json"])
        summary = json.loads(text)
    except (ValueError, OSError) as error:
        raise M2TD3Error(
            f"corrupt evaluation arrays {path} ({type(error).__name__}); delete it to recompute it"
        ) from None
    if not isinstance(summary, dict):
        raise M2TD3Error(f"corrupt evaluation arrays {path}: its key is not an object")
    return summary


def _check_legacy_key(loaded: GridEvaluation, summary: dict[str, Any], path: Path) -> None:
    """An old ``.npz`` + ``.json`` pair is trusted only when the key describes these arrays."""
    derived = loaded.summary()
    points, dim = loaded.omegas.shape if loaded.omegas.ndim == 2 else (0, 0)
    agree = points == loaded.points_per_dim**dim and all(
        summary.get(name) == derived[name] for name in ("episodes", "worst_omega")
    )
    agree = agree and all(
        isinstance(summary.get(name), int | float)
        and np.isclose(summary[name], derived[name], rtol=1e-12, atol=0)
        for name in NAMES
    )
    if not agree:
        raise M2TD3Error(
            f"the evaluation summary {path.with_suffix('.json')} does not describe the arrays "
            f"in {path.with_suffix('.npz')} (an interrupted write); delete both to recompute them"
        )
