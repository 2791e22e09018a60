"""Evaluation of a training run's checkpoints: learning curves of R_worst / R_average / R_ref.

Results go to the run's evaluation folder (``RunFolder.grid``, ``.search``,
``.evaluation_summary``). Every cached result is keyed by the scenario, the checkpoint step and
the SHA-256 of the policy file it was computed from, plus the evaluation settings: a cached grid
is reused only when all of them match, so a swapped or retrained policy is always re-evaluated
(and the reason is reported through ``notice``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.grid import evaluate_request
from m2td3.evaluation.search import search_worst_case
from m2td3.run_folder import RunFolder, atomic_write, exclusive, load_policy, read_config
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.layout import Checkpoints
from m2td3.run_folder.logs import append_evaluation_records, log_evaluation
from m2td3.run_folder.provenance import describe_process
from m2td3.run_folder.request import Adaptive, EvaluationRequest, answered_by
from m2td3.run_folder.summary import SETTINGS, CurvePoint, EvaluationSummary, readable_points
from m2td3.scenarios import get_scenario
from m2td3.scenarios.backends import REFERENCE_BACKEND, get_backend
from m2td3.scenarios.protocol import Protocol


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def cache_key(scenario: str, step: int, policy_sha256: str, settings: dict[str, int]) -> dict:
    """What a cached evaluation must match to be reused."""
    return {"scenario": scenario, "step": step, "policy_sha256": policy_sha256, **settings}


def _load_cached(
    run: RunFolder, step: int, key: dict[str, Any], notice: Callable[[str], None]
) -> GridEvaluation | None:
    path = run.grid(step)
    if not path.with_suffix(".npz").exists():  # the key lives inside the array file
        return None
    try:
        cached = GridEvaluation.load(path)
    except M2TD3Error as error:
        notice(f"re-evaluating step {step}: the cached grid is unreadable ({error})")
        return None
    found = {**cached.summary(), **cached.meta}
    differing = [name for name, value in key.items() if found.get(name) != value]
    if not differing:
        return cached
    if not set(differing) & set(SETTINGS):  # the same request, but another policy or scenario
        notice(
            f"re-evaluating step {step} of {run.root}: the cached grid differs in "
            f"{', '.join(differing)}"
        )
    return None


def check_evaluation_settings(
    points_per_dim: int, episodes: int, seed: int, workers: int | None, search_budget: int = 1
) -> None:
    """One line for any evaluation setting out of range, before any work, for the jobs that
    evaluate without an :class:`EvaluationRequest` of their own (training's background
    evaluation, the demo, the attacks): the request's own checks."""
    EvaluationRequest(Protocol(points_per_dim, episodes, seed), workers=workers,
                      search_budget=search_budget)  # fmt: skip


def evaluate_run(
    run_dir: Path,
    request: EvaluationRequest,
    progress: bool = False,
    notice: Callable[[str], None] = _stderr,
) -> EvaluationSummary:
    """Evaluate the checkpoints a request chooses of a run; returns (and writes) the summary.

    ``request.backend``: the physics (:mod:`m2td3.scenarios.backends`); ``mjx`` runs each wave
    as one compiled program (:mod:`m2td3.evaluation.mjx_grid`), its results in the run's
    ``evaluation-mjx/`` folder, apart from the native ones.

    ``request.adaptive``: the adaptive worst-case evaluation (:mod:`m2td3.evaluation.adaptive`).
    A cached full evaluation answers an adaptive request (it is exact) and is never replaced by
    an adaptive one; a cached adaptive one answers only an adaptive request with the same δ and
    bound. The request was checked when it was made; only what needs the run is checked here."""
    run = RunFolder(run_dir).on_backend(request.backend)
    config = read_config(run)
    check_backend_request(request.backend, config.scenario)
    # evaluation/ has a lock of its own: a run may be evaluated while it trains (two
    # evaluators of one run still exclude each other).
    with exclusive(run.evaluation_lock, "evaluation folder"):
        steps = _finished_checkpoints(run, request.checkpoints, notice)
        _clean_evaluation_tmp(run)
        return _evaluate(run, config, steps, request, progress, notice)


def _finished_checkpoints(
    run: RunFolder, checkpoints: Checkpoints, notice: Callable[[str], None]
) -> list[int]:
    """The chosen checkpoint steps. While a training holds the run, only the checkpoints it has
    finished writing (listed in the manifest) count: ``last``/``all`` skip the others, saying
    so in one line; a step asked for by number that is not written yet is refused."""
    steps = run.resolve_checkpoints(checkpoints)
    if not run.in_use():
        return steps  # every file must be in the manifest (a stray one is refused on loading)
    recorded = set(run.recorded_policy_steps())
    pending = [s for s in (run.policy_steps() if checkpoints in ("last", "all") else steps)
               if s not in recorded]  # fmt: skip
    if checkpoints in ("last", "all"):
        available = [s for s in run.policy_steps() if s in recorded]
        if not available:
            raise M2TD3Error(f"run {run.root} is training and has no finished checkpoint yet")
        steps = available if checkpoints == "all" else available[-1:]
        if pending:
            notice(
                f"skipped step {', '.join(f'{s:,}' for s in pending)} of {run.root}: not yet "
                "written by the training in progress"
            )
    elif pending:
        raise M2TD3Error(
            f"run {run.root} is training and step {', '.join(f'{s:,}' for s in pending)} is not "
            "written yet; evaluate it once its checkpoint is complete"
        )
    return steps


def _clean_evaluation_tmp(run: RunFolder) -> None:
    """Temporary files an evaluator killed mid-write left (under the evaluation lock, so they
    are never another live evaluator's)."""
    if run.evaluation.is_dir():
        for tmp in run.evaluation.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def check_backend_request(backend: str, scenario: str) -> None:
    """One line for a backend a run's scenario cannot use, before any work: an exact backend
    (``native``) runs every scenario (on the fastest exact physics that covers it); another
    (``mjx``, approximate) the scenarios it covers, with its package installed (the request
    itself refuses the search and the adaptive evaluation where the backend has none)."""
    chosen = get_backend(backend)
    if not chosen.exact:
        chosen.check(get_scenario(scenario))


def _grid_on_mjx(
    run: RunFolder, config, step: int, request: EvaluationRequest
) -> GridEvaluation:
    """The checkpoint's actor (its Flax module and parameters) evaluated in one compiled loop
    per wave on MJX physics."""
    from m2td3.evaluation.mjx_grid import evaluate_policy_mjx
    from m2td3.run_folder.policy import checkpoint_actor

    actor, params = checkpoint_actor(run, config, step)
    return evaluate_policy_mjx(
        actor, params, config.scenario, request.points_per_dim, request.episodes, request.seed,
        request.wave_size,
    )  # fmt: skip


#: Backends whose grid runs as a compiled program of the whole wave (the policy and the physics
#: in one jitted loop), by name; any other backend's grid is stepped through the vector env on
#: that backend (``evaluate_request``), which needs nothing here.
COMPILED_GRIDS: dict[str, Callable[[RunFolder, Any, int, EvaluationRequest], GridEvaluation]] = {
    "mjx": _grid_on_mjx,
}


def _evaluate(
    run: RunFolder,
    config,
    steps: list[int],
    request: EvaluationRequest,
    progress: bool,
    notice: Callable[[str], None],
) -> EvaluationSummary:
    """The work of :func:`evaluate_run`, under the folder's lock."""
    settings = request.settings()
    run.evaluation.mkdir(parents=True, exist_ok=True)
    _check_writable(run.evaluation)
    results: dict[int, GridEvaluation] = {}
    keys: dict[int, dict[str, Any]] = {}
    for step in steps:
        policy = load_policy(run, step)
        key = keys[step] = cache_key(config.scenario, step, policy.sha256, settings)
        if request.backend != REFERENCE_BACKEND:
            key["backend"] = request.backend  # the cached grid's meta records it
        cached = _load_cached(run, step, key, notice)
        if cached is not None and answers(cached, request.adaptive):
            results[step] = cached
            continue
        compiled = COMPILED_GRIDS.get(request.backend)
        if compiled is not None:
            evaluation = compiled(run, config, step, request)
        else:
            evaluation = evaluate_request(policy, config.scenario, request, progress)
        evaluation.meta = {
            **evaluation.meta,
            "step": step,
            "policy_sha256": policy.sha256,
            "algorithm": config.algorithm,
            "train_seed": config.seed,
            "provenance": describe_process(),  # who made this grid (docs/run-folder.md)
        }
        evaluation.save(run.grid(step))
        results[step] = evaluation

    previous, old_search = readable_points(run.evaluation_summary, config.scenario)
    current = _verified_policies(run, config.steps)
    curve = {  # earlier points stay only while their policy file is unchanged
        c.step: c
        for c in previous
        if c.settings() == settings
        and c.scenario == config.scenario
        and c.policy_sha256 == current.get(c.step)
        and c.backend == request.backend
    }
    # A full request's curve holds full points only; an adaptive one's also the points of its
    # own δ and bound. The grids left out stay cached: an adaptive request reuses them.
    mixed = sorted(
        step
        for step, point in curve.items()
        if step not in results and not answered_by(point.adaptive, request.adaptive)
    )
    for step in mixed:
        del curve[step]
    if mixed:
        notice(
            f"{run.root}: step {', '.join(f'{s:,}' for s in mixed)} left out of the curve: "
            f"evaluated {'adaptively' if request.adaptive is None else 'with another δ or bound'}"
            ", not as this request asks (its grid is kept; evaluate the step again to add it)"
        )
    for step, evaluation in results.items():
        curve[step] = curve_point(evaluation, keys[step])
    last_step = steps[-1]
    keep_search = isinstance(old_search, dict) and old_search.get("key") == keys[last_step]
    found = None
    if request.search:
        last = results[last_step]
        result = search_worst_case(
            load_policy(run, last_step),
            config.scenario,
            last.worst_omega,
            last.worst,
            request.episodes,
            request.search_budget,
            request.seed,
            request.workers,
        )
        found = {"step": last_step, "key": keys[last_step], **result.summary()}
        atomic_write(
            run.search(last_step),
            lambda f: np.savez(f, omegas=result.evaluated_omegas, values=result.evaluated_values),
        )
    summary = EvaluationSummary(
        scenario=config.scenario,
        algorithm=config.algorithm,
        seed=config.seed,
        preset=config.preset,
        checkpoints=tuple(curve[s] for s in sorted(curve)),
        last=curve[last_step],
        search=found if request.search else (old_search if keep_search else None),
    )
    summary.write(run.evaluation_summary)
    log_evaluation(run, summary.checkpoints)  # eval/R_worst, … per checkpoint in TensorBoard
    append_evaluation_records(run, [curve[step] for step in sorted(results)])  # metrics.jsonl
    return summary


def answers(cached: GridEvaluation, adaptive: Adaptive | None) -> bool:
    """Whether a cached grid answers a request (:func:`answered_by`)."""
    return answered_by(cached.adaptive, adaptive)


def _verified_policies(run: RunFolder, steps: int) -> dict[int, str]:
    """SHA-256 of each policy file that verifies (within the run's steps); a stray or damaged
    file of another step only drops that step's earlier curve point."""
    current = {}
    for step in run.policy_steps():
        if step <= steps:
            try:
                current[step] = run.verify(run.policy(step), "policy checkpoint")
            except M2TD3Error:
                continue
    return current


def curve_point(evaluation: GridEvaluation, key: dict[str, Any]) -> CurvePoint:
    """One learning-curve entry of an evaluation summary: the statistics and the cache key."""
    return CurvePoint(
        step=key["step"],
        statistics=evaluation.statistics(),
        worst_omega=tuple(float(w) for w in evaluation.worst_omega),
        scenario=key["scenario"],
        policy_sha256=key["policy_sha256"],
        **{name: key[name] for name in SETTINGS},
        adaptive=None if evaluation.adaptive is None else adaptive_record(evaluation.adaptive),
        backend=key.get("backend", REFERENCE_BACKEND),
    )


def adaptive_record(adaptive: dict[str, Any]) -> dict[str, Any]:
    """What a curve point keeps of an adaptive evaluation: δ, the bound, episodes run of the
    full count, the share saved and R_average's standard error."""
    keys = ("delta", "bound", "episodes_run", "episodes_full", "saved", "average_se")
    return {key: adaptive[key] for key in keys if key in adaptive}


def _check_writable(folder: Path) -> None:
    """Fail before a long evaluation, not after it, when results cannot be written."""
    probe = folder / ".write-probe"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise M2TD3Error(
            f"cannot write evaluation results into {folder}: {error.strerror}"
        ) from None


def read_evaluation_summary(run: RunFolder) -> EvaluationSummary:
    """The evaluation summary of a run, validated (a one-line error names what is wrong)."""
    return EvaluationSummary.read(run.evaluation_summary)
