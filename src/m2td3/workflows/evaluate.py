"""Worst-case evaluation of run folders, as ``m2td3 evaluate RUN…`` and ``Run.evaluate`` run it,
and the checks every evaluation makes before any work, from either door, on the request the door
built and checked (``m2td3.run_folder.request``): worker processes capped at the cores (unless
asked otherwise), the cost gate (a day or more needs ``yes``) and one rule for finding runs (at
any depth, as the report finds them)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.evaluation.cost import (
    CONFIRM_SECONDS,
    NOTICE_SECONDS,
    check_grid_size,
    cost_line,
    grid_cost,
)
from m2td3.evaluation.runs import check_backend_request, evaluate_run
from m2td3.run_folder import RunFolder, read_config, run_folders
from m2td3.run_folder.layout import Checkpoints
from m2td3.run_folder.request import EvaluationRequest
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios.backends import REFERENCE_BACKEND


def stderr(message: str) -> None:
    """Where a workflow's notes go unless the caller says otherwise."""
    print(message, file=sys.stderr)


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


def capped(
    request: EvaluationRequest, oversubscribe: bool, notice: Callable[[str], None] = stderr
) -> EvaluationRequest:
    """The request with its workers capped at the cores (unless ``oversubscribe``)."""
    workers = cap_workers(request.workers, oversubscribe, notice)
    return request if workers == request.workers else replace(request, workers=workers)


def check_cost(
    run_dirs: Iterable[str | os.PathLike[str]],
    scenario: str | None,
    request: EvaluationRequest,
    yes: bool,
    notice: Callable[[str], None] = stderr,
) -> None:
    """The evaluation's size before any work: too large for memory is refused; one estimated
    to take over a day needs ``yes``; one over an hour prints its cost. ``scenario``: an
    external policy's, evaluated once or at each of the request's checkpoint steps."""
    checkpoints = request.checkpoints
    plans = []  # (scenario, checkpoints)
    if scenario is not None:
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
    points, episodes = request.points_per_dim, request.episodes
    total = {"episodes": 0, "env_steps": 0, "seconds": 0.0}
    for name, count in plans:
        check_grid_size(name, points, episodes)
        cost = grid_cost(name, points, episodes, count)
        for key in total:
            total[key] += cost[key]
    total["rate"] = cost["rate"]
    if total["seconds"] > CONFIRM_SECONDS and not yes:
        raise NamesOptions(
            "this evaluation runs {cost}; give {yes} to start it, or lower {points} or {episodes}",
            cost=cost_line(total),
        )
    if total["seconds"] > NOTICE_SECONDS:
        notice(f"note: this evaluation runs {cost_line(total)}")


def adaptive_setting(adaptive: bool, delta: float | None = None, full_average: bool = False
                     ) -> bool | float:  # fmt: skip
    """The request's ``adaptive`` from ``m2td3 evaluate``'s three options: ``adaptive`` alone
    (the default δ), with ``delta`` (that δ), with ``full_average`` (every episode: the full
    protocol's request, so False). ``delta`` or ``full_average`` without ``adaptive`` is
    refused, naming the options as the door words them."""
    if not adaptive and (unused := [name for name, given in (
            ("delta", delta is not None), ("full_average", full_average)) if given]):
        raise NamesOptions(", ".join("{" + name + "}" for name in unused) + ": with {adaptive} "
                           "only (without it every episode runs); give {adaptive} too, or leave "
                           "it out")  # fmt: skip
    return (True if delta is None else delta) if adaptive and not full_average else False


def run_folders_given(
    run_dirs: Sequence[str | os.PathLike[str]] | None, **policy_only: object
) -> list[str | os.PathLike[str]]:
    """``m2td3 evaluate RUN…``'s checks before its request: run folders given (returned), and
    none of the options that only a policy of one's own takes (``policy_only``, by name: given
    when truthy), as a run folder records its scenario, seed and label, and holds its results."""
    if not run_dirs:
        raise NamesOptions("give run folders to evaluate, or {policy} MODULE:ATTR {scenario} S")
    if unused := [name for name, value in policy_only.items() if value]:
        raise NamesOptions(", ".join("{" + name + "}" for name in unused) + ": for {policy} "
                           "only; a run folder records its own scenario, seed and label, and "
                           "its results go into it")  # fmt: skip
    return list(run_dirs)


def evaluate_runs(
    run_dirs: Iterable[str | os.PathLike[str]],
    request: EvaluationRequest,
    *,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
) -> list[EvaluationSummary]:
    """Evaluate the checkpoints the request chooses of every run among and under ``run_dirs`` on
    the grid of Ω (results cached in each run's ``evaluation/`` folder, or ``evaluation-mjx/``
    for ``backend="mjx"``, docs/scenarios.md); returns each run's summary. The request was
    checked when it was made (docs/evaluation.md)."""
    request = capped(request, oversubscribe, notice)
    runs = runs_among(run_dirs, notice)
    for run in runs:  # every run's scenario on the backend, before the first one's work
        check_backend_request(request.backend, read_config(run).scenario)
    check_cost(runs, None, request, yes, notice)
    return [evaluate_run(run, request, progress, notice) for run in runs]


def evaluate_run_folders(
    run_dirs: Sequence[str | os.PathLike[str]],
    checkpoints: Checkpoints = "last",
    *,
    backend: str = REFERENCE_BACKEND,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
    **settings: Any,
) -> list[tuple[Path, EvaluationSummary]]:
    """:func:`evaluate_runs` of the request built (and checked once) from the ``checkpoints``,
    the ``backend`` and the request's other ``settings`` (points, episodes, seed, workers,
    search, search_budget, adaptive), as both doors ask for it: each run folder found, with its
    summary, in the order they were found."""
    request = EvaluationRequest.build(**settings, checkpoints=checkpoints, backend=backend)
    summaries = evaluate_runs(
        run_dirs, request, progress=progress, yes=yes, oversubscribe=oversubscribe, notice=notice
    )
    found = runs_among(run_dirs, notice=lambda _: None)  # the same runs, in the same order
    return list(zip(found, summaries, strict=True))
