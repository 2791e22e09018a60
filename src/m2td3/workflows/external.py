"""The worst case of anyone's policy, as ``m2td3 evaluate --policy`` and ``m2td3.evaluate`` run
it: a ``MODULE:ATTR`` policy into a results folder of its own, or a Python function, evaluated
in memory. Both make the checks of every evaluation first (settings, worker cap, cost gate) and
call the policy once on a dummy batch, so a broken policy fails before any work."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.external import checked, evaluate_external, parse_steps
from m2td3.evaluation.grid import evaluate_policy
from m2td3.run_folder import scenario_spec
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios import get_scenario
from m2td3.workflows.evaluate import check_cost, checked_workers, stderr


def evaluate_spec(
    spec: str,
    scenario: str,
    out: str | os.PathLike[str] | None = None,
    label: str | None = None,
    *,
    points: int = 10,
    episodes: int = 30,
    seed: int = 0,
    train_seed: int = 0,
    workers: int | None = None,
    search: bool = False,
    search_budget: int = 60,
    progress: bool = False,
    overwrite: bool = False,
    clip_actions: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
    adaptive: float | None = None,
    step: int | Sequence[int] | str | None = None,
) -> tuple[EvaluationSummary, Path]:
    """Evaluate the policy ``spec`` (``MODULE:ATTR`` or ``path/to/file.py:ATTR``: a function
    ``act(obs_batch) -> action_batch`` or a factory returning one) on ``scenario``; the results
    go to ``out`` (default ``runs/external/S__LABEL__sN``). Returns the summary and the folder.
    ``step``: a checkpoint step, a list of them, or text like ``"10000,20000"`` (the CLI's
    ``--step``): a factory with a ``step`` parameter is called with each, one learning-curve
    point each, added to the folder's earlier points (docs/evaluation.md)."""
    workers = checked_workers(points, episodes, seed, workers, search_budget, oversubscribe, notice)
    steps = parse_steps(step)
    check_cost([], scenario, "last" if steps is None else steps, points, episodes, yes, notice)
    return evaluate_external(
        spec, scenario, None if out is None else Path(out), label, points, episodes, seed,
        workers, search, search_budget, progress, overwrite, clip_actions, train_seed, adaptive,
        steps, notice,
    )  # fmt: skip


def evaluate_function(
    policy_fn: Callable[[np.ndarray], np.ndarray],
    scenario: str,
    *,
    points: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
    adaptive: float | None = None,
) -> GridEvaluation:
    """The grid evaluation of the function ``policy_fn(obs_batch) -> action_batch`` on
    ``scenario``, in memory (nothing is written)."""
    if not callable(policy_fn):
        raise M2TD3Error(
            f"evaluate: the policy must be a function obs -> action, got {policy_fn!r}"
        )
    workers = checked_workers(points, episodes, seed, workers, 1, oversubscribe, notice)
    info = get_scenario(scenario)
    check_cost([], info.name, "last", points, episodes, yes, notice)
    name = getattr(policy_fn, "__qualname__", None) or repr(policy_fn)
    act = checked(policy_fn, name, info.name)
    act(np.zeros((2, scenario_spec(info.name).obs_dim), np.float32))  # fail before any work
    return evaluate_policy(act, info.name, points, episodes, seed, workers, progress,
                           adaptive=adaptive)  # fmt: skip
