"""Worst-case evaluation of run folders, as ``m2td3 evaluate RUN…`` and ``Run.evaluate`` run it,
and the checks every evaluation makes before any work, from either door: the settings, worker
processes capped at the cores (unless asked otherwise), the cost gate (a day or more needs
``yes``) and one rule for finding runs (at any depth, as the report finds them)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from m2td3.errors import M2TD3Error
from m2td3.evaluation.cost import (
    CONFIRM_SECONDS,
    NOTICE_SECONDS,
    check_grid_size,
    cost_line,
    grid_cost,
)
from m2td3.evaluation.runs import check_backend_request, check_evaluation_settings, evaluate_run
from m2td3.run_folder import RunFolder, read_config, run_folders
from m2td3.run_folder.layout import Checkpoints
from m2td3.run_folder.summary import EvaluationSummary


def stderr(message: str) -> None:
    """Where a workflow's notes go unless the caller says otherwise."""
    print(message, file=sys.stderr)


def parse_checkpoints(text: str) -> Checkpoints:
    """``last``, ``all`` or comma-separated steps such as ``100000,200000``."""
    if text in ("last", "all"):
        return text
    parts = [part.strip() for part in text.split(",")]
    if not parts or not all(part.isdigit() for part in parts):
        raise M2TD3Error(f"--checkpoints takes last, all or comma-separated steps, got {text!r}")
    return [int(part) for part in parts]


def check_checkpoints(checkpoints: object) -> Checkpoints:
    """``"last"``, ``"all"``, a step or a non-empty list of steps (integers >= 0)."""

    def is_step(value: object) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    if checkpoints in ("last", "all") or is_step(checkpoints):
        return checkpoints  # type: ignore[return-value]
    if isinstance(checkpoints, list) and checkpoints and all(map(is_step, checkpoints)):
        return checkpoints
    raise M2TD3Error(
        "checkpoints takes last, all, a step or a non-empty list of steps (integers >= 0), "
        f"got {checkpoints!r}"
    )


def not_a_run(path: Path) -> str | None:
    """Why ``path`` holds no run folder to evaluate (None when it holds one)."""
    folder = RunFolder(path)
    if folder.is_run():
        return None
    if not path.exists():
        return "no such folder"
    if not path.is_dir():
        return "a file, not a run folder"
    if folder.is_external():
        return "an external policy's evaluation (`m2td3 evaluate --policy`), not a run"
    if any(found.is_external() for found in run_folders([path])):
        return "a folder of external policies' evaluations (`m2td3 evaluate --policy`), not runs"
    return "not a run folder (no config.json)"


def runs_among(
    paths: Iterable[str | os.PathLike[str]], notice: Callable[[str], None] = stderr
) -> list[Path]:
    """The run folders among and under ``paths`` (at any depth, as ``m2td3 report`` finds them:
    ``runs/`` finds ``runs/sweep/<run>``), each once; a path holding none is skipped with one
    line saying why (``m2td3 evaluate runs/*/`` meets runs/external/ and other folders), and
    none at all is an error."""
    runs: list[Path] = []
    seen: set[Path] = set()
    skipped = []
    for path in map(Path, paths):
        found = []
        if path.is_dir():
            found = [f.root for f in run_folders([path]) if f.is_run()]
        if not found:
            skipped.append(f"{path}: {not_a_run(path)}")
        for run in found:
            if run.resolve() not in seen:
                seen.add(run.resolve())
                runs.append(run)
    if not runs:
        raise M2TD3Error(f"no run folder to evaluate: {'; '.join(skipped)}")
    for line in skipped:
        notice(f"skipped {line}")
    return runs


def available_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def cap_workers(
    workers: int | None, oversubscribe: bool, notice: Callable[[str], None] = stderr
) -> int | None:
    """More worker processes than cores only slow each other down: cap them, and say so."""
    cores = available_cores()
    if workers is not None and workers > cores and not oversubscribe:
        notice(
            f"note: --workers {workers} is more than the {cores} cores available: using {cores} "
            f"(give --oversubscribe to start {workers})"
        )
        return cores
    return workers


def check_cost(
    run_dirs: Iterable[str | os.PathLike[str]],
    scenario: str | None,
    checkpoints: Checkpoints,
    points: int,
    episodes: int,
    yes: bool,
    notice: Callable[[str], None] = stderr,
) -> None:
    """The evaluation's size before any work: too large for memory is refused; one estimated
    to take over a day needs ``yes``; one over an hour prints its cost."""
    plans = []  # (scenario, checkpoints)
    if scenario is not None:  # an external policy: once, or at each of its steps
        plans.append((scenario, len(checkpoints) if isinstance(checkpoints, list) else 1))
    for run_dir in run_dirs:
        run = RunFolder(Path(run_dir))
        if not run.is_run():
            continue  # the evaluation itself says what is wrong
        count = (
            len(run.policy_steps())
            if checkpoints == "all"
            else 1
            if checkpoints == "last" or isinstance(checkpoints, int)
            else len(checkpoints)
        )
        plans.append((read_config(run).scenario, max(count, 1)))
    if not plans:
        return
    total = {"episodes": 0, "env_steps": 0, "seconds": 0.0}
    for name, count in plans:
        check_grid_size(name, points, episodes)
        cost = grid_cost(name, points, episodes, count)
        for key in total:
            total[key] += cost[key]
    total["rate"] = cost["rate"]
    if total["seconds"] > CONFIRM_SECONDS and not yes:
        raise M2TD3Error(
            f"this evaluation runs {cost_line(total)}; give --yes to start it, or lower --points "
            "or --episodes"
        )
    if total["seconds"] > NOTICE_SECONDS:
        notice(f"note: this evaluation runs {cost_line(total)}")


def checked_workers(
    points: int,
    episodes: int,
    seed: int,
    workers: int | None,
    search_budget: int,
    oversubscribe: bool,
    notice: Callable[[str], None] = stderr,
) -> int | None:
    """Every evaluation's settings checked, and the worker count it will use."""
    check_evaluation_settings(points, episodes, seed, workers, search_budget)
    return cap_workers(workers, oversubscribe, notice)


def evaluate_runs(
    run_dirs: Iterable[str | os.PathLike[str]],
    checkpoints: Checkpoints = "last",
    *,
    points: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    search: bool = False,
    search_budget: int = 60,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
    adaptive: float | None = None,
    backend: str = "native",
) -> list[EvaluationSummary]:
    """Evaluate the chosen checkpoints of every run among and under ``run_dirs`` on the grid of
    Ω (results cached in each run's ``evaluation/`` folder); returns each run's summary.
    ``adaptive=δ``: the adaptive worst-case evaluation (docs/evaluation.md). ``backend="mjx"``:
    on MJX physics, results in each run's ``evaluation-mjx/`` (docs/scenarios.md)."""
    checkpoints = check_checkpoints(checkpoints)
    workers = checked_workers(points, episodes, seed, workers, search_budget, oversubscribe, notice)
    runs = runs_among(run_dirs, notice)
    for run in runs:  # every run's scenario on the backend, before the first one's work
        check_backend_request(backend, read_config(run).scenario, search, adaptive)
    check_cost(runs, None, checkpoints, points, episodes, yes, notice)
    request = (points, episodes, seed, workers, search, search_budget, progress, notice, adaptive)
    return [evaluate_run(run, checkpoints, *request, backend=backend) for run in runs]
