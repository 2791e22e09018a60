"""The worst-case evaluation protocol (SPEC §5): R(μ, ω) on a grid of Ω, R_worst, R_average, R_ref.

Per-episode returns are stored with the ω grid, so any aggregate can be recomputed without
rerunning a single episode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import Policy, check_wave_size, rollout_seed, run_episodes
from m2td3.run_folder.files import atomic_write, load_npz, read_json_object, write_json
from m2td3.scenarios import Scenario, get_scenario

#: Point index used to seed the reference-parameter episodes (grid points use 0..P-1).
REFERENCE_POINT = 1_000_000
#: Bytes held per episode while a grid is evaluated (a reference to its ω, its seed, its return
#: and length), for the memory estimate made before any work.
BYTES_PER_EPISODE = 64
#: An evaluation estimated to run longer than this needs ``--yes``; one longer than
#: ``NOTICE_SECONDS`` prints its cost first.
CONFIRM_SECONDS = 24 * 3600
NOTICE_SECONDS = 3600


def _size(count: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if count < 1024 or unit == "EiB":
            return f"{count:,.2f} {unit}" if unit != "B" else f"{count:,.0f} B"
        count /= 1024
    raise AssertionError


def grid_cost(scenario: str | Scenario, points_per_dim: int, episodes: int,
              checkpoints: int = 1) -> dict[str, Any]:  # fmt: skip
    """What evaluating ``checkpoints`` policies on the grid costs at most: episodes, env-steps
    (every episode at its time limit), seconds at the measured rate, and the memory of one."""
    from m2td3.experiments.sweep import MEASURED_EVAL_RATE
    from m2td3.scenarios.catalog import MAX_EPISODE_STEPS

    info = get_scenario(scenario)
    points = int(points_per_dim) ** info.dim
    per_checkpoint = (points + 1) * int(episodes)
    env_steps = per_checkpoint * checkpoints * MAX_EPISODE_STEPS
    return {
        "points": points,
        "episodes": per_checkpoint * checkpoints,
        "env_steps": env_steps,
        "seconds": env_steps / MEASURED_EVAL_RATE,
        "rate": MEASURED_EVAL_RATE,
        "memory": per_checkpoint * BYTES_PER_EPISODE + points * info.dim * 8,
    }


def check_grid_size(scenario: str | Scenario, points_per_dim: int, episodes: int) -> None:
    """One line, before anything is allocated, when one grid cannot fit in memory."""
    from m2td3.run_folder.config import machine_memory

    info = get_scenario(scenario)
    cost = grid_cost(info, points_per_dim, episodes)
    have = machine_memory()
    if have and cost["memory"] > have:
        raise M2TD3Error(
            f"--points {points_per_dim} on the {info.dim}-D scenario {info.name} is "
            f"{cost['points']:.3g} grid points × {episodes} episodes: about "
            f"{_size(cost['memory'])} of memory, and this machine has {_size(have)}; lower "
            "--points or --episodes"
        )


def describe_duration(seconds: float) -> str:
    """An estimated duration as a person reads it: ``under a minute``, ``about 7 min``,
    ``about 5.1 h`` or ``about 49.9 days``."""
    if seconds < 60:
        return "under a minute"
    if seconds < 3600:
        return f"about {seconds / 60:.0f} min"
    if seconds < 86400:
        return f"about {seconds / 3600:.1f} h"
    return f"about {seconds / 86400:,.1f} days"


def cost_line(cost: dict[str, Any]) -> str:
    return (
        f"up to {cost['episodes']:,} episodes ({cost['env_steps']:,} env-steps), "
        f"{describe_duration(cost['seconds'])} at the {cost['rate']:,.0f} env-steps/s measured "
        "on a 2-core CPU"
    )


@dataclass
class GridEvaluation:
    """Returns of a policy on the evaluation grid of a scenario, plus at its reference ω."""

    scenario: str
    omegas: np.ndarray  # (P, d), uncertainty_set.grid order
    returns: np.ndarray  # (P, E) undiscounted episode returns
    lengths: np.ndarray  # (P, E)
    reference_returns: np.ndarray  # (E,)
    reference_lengths: np.ndarray  # (E,)
    points_per_dim: int
    seed: int
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def point_means(self) -> np.ndarray:
        """R(μ, ω) at each grid point: the mean over its episodes."""
        return self.returns.mean(axis=1)

    @property
    def worst_index(self) -> int:
        return int(np.argmin(self.point_means))

    @property
    def worst_omega(self) -> np.ndarray:
        return self.omegas[self.worst_index]

    @property
    def worst(self) -> float:
        """R_worst = min over the grid of R(μ, ω)."""
        return float(self.point_means.min())

    @property
    def average(self) -> float:
        """R_average = mean over the grid of R(μ, ω)."""
        return float(self.point_means.mean())

    @property
    def reference(self) -> float:
        """R_ref = R(μ, ω_ref), ω_ref the model's nominal parameters."""
        return float(self.reference_returns.mean())

    @property
    def episodes(self) -> int:
        return int(self.returns.shape[1])

    def summary(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "worst": self.worst,
            "average": self.average,
            "reference": self.reference,
            "worst_omega": self.worst_omega.tolist(),
            "points_per_dim": self.points_per_dim,
            "episodes": self.episodes,
            "seed": self.seed,
            **self.meta,
        }

    def save(self, path: Path) -> None:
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
    def load(cls, path: Path) -> GridEvaluation:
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
            "worst",
            "average",
            "reference",
            "worst_omega",
            "points_per_dim",
            "episodes",
            "seed",
        }
        loaded = cls(
            scenario=summary["scenario"],
            points_per_dim=summary["points_per_dim"],
            seed=summary["seed"],
            meta={k: v for k, v in summary.items() if k not in known},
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
        for name in ("worst", "average", "reference")
    )
    if not agree:
        raise M2TD3Error(
            f"the evaluation summary {path.with_suffix('.json')} does not describe the arrays "
            f"in {path.with_suffix('.npz')} (an interrupted write); delete both to recompute them"
        )


def evaluate_policy(
    act: Policy,
    scenario: str | Scenario,
    points_per_dim: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = False,
    wave_size: int | None = None,
    backend: str | None = None,
) -> GridEvaluation:
    """Evaluate ``act(obs_batch) -> action_batch`` on the scenario's grid (SPEC §5).

    Every (grid point × episode) episode and the reference-parameter episodes run in lockstep,
    deterministic (no exploration noise), up to the 1000-step time limit, ``wave_size`` episodes
    per worker at a time (``None``: the engine's measured default), on the vector env's
    ``backend`` (``None``: the fastest exact one); the returns are the same bits for any wave
    size, number of workers and backend.
    """
    info = get_scenario(scenario)
    if int(episodes) != episodes or episodes < 1:
        raise M2TD3Error(f"episodes must be an integer >= 1, got {episodes}")
    check_grid_size(info, points_per_dim, episodes)
    wave_size = check_wave_size(wave_size)  # before a progress bar starts
    grid = info.uncertainty_set.grid(points_per_dim)
    omegas: list[np.ndarray | None] = []
    seeds: list[int] = []
    for p, omega in enumerate(grid):
        for e in range(episodes):
            omegas.append(omega)
            seeds.append(rollout_seed(seed, p, e))
    for e in range(episodes):
        omegas.append(None)
        seeds.append(rollout_seed(seed, REFERENCE_POINT, e))
    bar = _bar(len(omegas), info.name) if progress else None
    returns, lengths = run_episodes(act, info, omegas, seeds, workers, bar, wave_size, backend)
    n_grid = len(grid) * episodes
    return GridEvaluation(
        scenario=info.name,
        omegas=grid,
        returns=returns[:n_grid].reshape(len(grid), episodes),
        lengths=lengths[:n_grid].reshape(len(grid), episodes),
        reference_returns=returns[n_grid:],
        reference_lengths=lengths[n_grid:],
        points_per_dim=int(points_per_dim),
        seed=int(seed),
    )


def _bar(total: int, name: str):
    """A progress callback backed by a rich progress bar that closes itself at the end."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    bar = Progress(
        TextColumn(f"evaluating on {name}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes"),
    )
    task = bar.add_task("eval", total=total)
    bar.start()

    def update(finished: int, n: int) -> None:
        bar.update(task, completed=finished)
        if finished == n:
            bar.stop()

    return update
