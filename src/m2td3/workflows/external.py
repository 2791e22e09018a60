"""The worst case of anyone's policy, as ``m2td3 evaluate --policy`` and ``m2td3.evaluate`` run
it: a ``MODULE:ATTR`` policy into a results folder of its own, or a Python function, evaluated
in memory. Both make the checks of every evaluation first (settings, worker cap, cost gate) and
call the policy once on a dummy batch, so a broken policy fails before any work."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import BadSetting, M2TD3Error, NamesOptions
from m2td3.evaluation.external import checked, evaluate_external, parse_steps
from m2td3.evaluation.grid import evaluate_request
from m2td3.run_folder import scenario_spec
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios import Scenario, scenario_from_text, use_scenario
from m2td3.scenarios.backends import REFERENCE_BACKEND
from m2td3.workflows.evaluate import capped, check_cost, stderr


def spec_request(
    run_dirs: Iterable[object] | None,
    scenario: str | None,
    backend: str,
    step: str | None,
    **settings: Any,
) -> tuple[str, EvaluationRequest]:
    """The scenario and the request of ``m2td3 evaluate --policy``: one policy on native
    physics, so a scenario is given and no run folder or other backend; ``step`` (text like
    ``10000,20000``, or None: the policy once) chooses its checkpoints; ``settings`` are the
    request's other settings (points, episodes, seed, workers, search, adaptive)."""
    if run_dirs or scenario is None or backend != REFERENCE_BACKEND:
        raise NamesOptions("{policy} evaluates one policy on native: give {scenario} and no run "
                           "folder or {backend}")  # fmt: skip
    steps = parse_steps(step)
    return scenario, EvaluationRequest.build(
        **settings, checkpoints="last" if steps is None else steps
    )


def evaluate_spec(
    spec: str,
    scenario: str | Scenario,
    request: EvaluationRequest,
    out: str | os.PathLike[str] | None = None,
    label: str | None = None,
    *,
    train_seed: int = 0,
    progress: bool = False,
    overwrite: bool = False,
    clip_actions: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
) -> tuple[EvaluationSummary, Path]:
    """Evaluate the policy ``spec`` (``MODULE:ATTR`` or ``path/to/file.py:ATTR``: a function
    ``act(obs_batch) -> action_batch`` or a factory returning one) on ``scenario``; the results
    go to ``out`` (default ``runs/external/S__LABEL__sN``). Returns the summary and the folder.
    ``request.checkpoints``: ``"last"`` (the policy once, a level), or a step or a list of them:
    a factory with a ``step`` parameter is called with each, one learning-curve point each,
    added to the folder's earlier points (docs/evaluation.md)."""
    if request.checkpoints == "all":
        raise BadSetting(
            "checkpoints", "of a policy are the steps to evaluate it at (a step or a list of "
            "them), or last for the policy once; all is a run folder's",
        )  # fmt: skip
    request = capped(request, oversubscribe, notice)
    # a name, FILE.json or MODULE:NAME (the CLI's --scenario), or a scenario value
    scenario = (
        scenario_from_text(scenario) if isinstance(scenario, str) else use_scenario(scenario)
    ).name
    check_cost([], scenario, request, yes, notice)
    return evaluate_external(
        spec, scenario, request, None if out is None else Path(out), label,
        train_seed=train_seed, progress=progress, overwrite=overwrite,
        clip_actions=clip_actions, notice=notice,
    )  # fmt: skip


def evaluate_function(
    policy_fn: Callable[[np.ndarray], np.ndarray],
    scenario: str | Scenario,
    request: EvaluationRequest,
    *,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    notice: Callable[[str], None] = stderr,
) -> GridEvaluation:
    """The grid evaluation the request asks for of the function ``policy_fn(obs_batch) ->
    action_batch`` on ``scenario``, in memory (nothing is written)."""
    if not callable(policy_fn):
        raise M2TD3Error(
            f"evaluate: the policy must be a function obs -> action, got {policy_fn!r}"
        )
    request = capped(request, oversubscribe, notice)
    info = use_scenario(scenario)  # a name, or a scenario value (a user one registered here)
    check_cost([], info.name, request, yes, notice)
    name = getattr(policy_fn, "__qualname__", None) or repr(policy_fn)
    act = checked(policy_fn, name, info.name, may_clip=False)
    act(np.zeros((2, scenario_spec(info.name).obs_dim), np.float32))  # fail before any work
    return evaluate_request(act, info.name, request, progress)
