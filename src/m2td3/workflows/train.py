"""Training, as ``m2td3 train`` and ``m2td3.train`` run it: every check before any folder exists
(the config, the memory the replay buffer needs, the background evaluation's settings), one
seed or several in one process, resume with the saved config reconciled, and a run that diverges
named with its step and its last finite checkpoint (docs/api.md, docs/run-folder.md)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder import (
    RunFolder,
    TrainConfig,
    default_run_dir,
    read_config,
    read_metrics,
    run_name,
    scenario_spec,
)
from m2td3.run_folder.config import parse_seeds
from m2td3.training import loop
from m2td3.training.background import EvaluateEvery
from m2td3.training.common import TrainResult, last_finite_checkpoint
from m2td3.workflows.evaluate import stderr

#: The loop's hook: ``hook(info) -> "stop" | None`` (``m2td3.api`` turns users' callbacks into it).
Hook = Callable[[Mapping[str, Any]], str | None]


def as_seeds(seeds: str | Iterable[int]) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or a list of distinct non-negative integer seeds."""
    if isinstance(seeds, str):
        return parse_seeds(seeds)
    chosen = list(seeds)
    if not chosen or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in chosen):
        raise M2TD3Error(f"seeds takes distinct integers >= 0 (or '0-9', '0,3,5'), got {seeds!r}")
    return parse_seeds(",".join(str(s) for s in chosen))  # its bounds and repeats checks


def background_evaluation(
    config: TrainConfig, every: int | None, points: int, episodes: int
) -> EvaluateEvery | None:
    """The background evaluation's settings, checked before training starts: ``every`` a
    multiple of the checkpoint interval, the grid settings the evaluation itself accepts."""
    if every is None:
        return None
    from m2td3.evaluation.runs import check_evaluation_settings

    settings = EvaluateEvery(every, points, episodes)
    check_evaluation_settings(points, episodes, settings.seed, 1, 1)
    if every % config.checkpoint_interval:
        raise M2TD3Error(
            f"evaluate-every {every} is not a multiple of the checkpoint interval "
            f"{config.checkpoint_interval:,} (only checkpoints can be evaluated)"
        )
    return settings


def train(
    config: TrainConfig,
    run_dir: str | os.PathLike[str] | None = None,
    *,
    progress: bool = False,
    callbacks: Sequence[Hook] = (),
    evaluate_every: int | None = None,
    eval_points: int = 10,
    eval_episodes: int = 10,
) -> TrainResult:
    """Train one new run of ``config`` into ``run_dir`` (default ``runs/<name>``)."""
    config.check_memory(scenario_spec(config.scenario))  # before any folder exists
    background = background_evaluation(config, evaluate_every, eval_points, eval_episodes)
    folder = (
        Path(run_dir)
        if run_dir is not None
        else default_run_dir(config.scenario, config.algorithm, config.seed)
    )
    return _train_one(config, folder, False, progress, callbacks, background)


def train_several(
    config: TrainConfig,
    seeds: str | Iterable[int],
    run_dir: str | os.PathLike[str] | None = None,
    *,
    progress: bool = False,
) -> list[TrainResult]:
    """Train ``config`` for each of ``seeds`` in one process, their updates batched by vmap:
    one folder per seed, inside ``run_dir`` when given (named as ``m2td3 train`` names them)."""
    chosen = as_seeds(seeds)
    config.check_memory(scenario_spec(config.scenario), len(chosen))  # before any folder
    folders = [
        Path(run_dir) / run_name(config.scenario, config.algorithm, s)
        if run_dir is not None
        else default_run_dir(config.scenario, config.algorithm, s)
        for s in chosen
    ]
    return loop.train_seeds(config, chosen, folders, progress=progress)


def resume(
    run_dir: str | os.PathLike[str],
    *,
    given: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    progress: bool = False,
    callbacks: Sequence[Hook] = (),
    evaluate_every: int | None = None,
    eval_points: int = 10,
    eval_episodes: int = 10,
    notice: Callable[[str], None] = stderr,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its latest full state. Settings given again
    (``given``: scenario, algorithm, seed, steps, preset, intervals; ``overrides``: hyperparameters)
    must agree with the saved config; a difference is refused, naming the fields."""
    folder = Path(run_dir)
    saved = read_config(RunFolder(folder))
    given = dict(given or {})
    if given.get("algorithm") is not None:  # MODULE:NAME means the name it registers
        from m2td3.algorithms.registry import resolve_algorithm

        given["algorithm"] = resolve_algorithm(given["algorithm"])
    changed = [k for k, v in given.items() if v is not None and getattr(saved, k) != v]
    changed += [
        f"hyperparameters.{k}"
        for k, v in (overrides or {}).items()
        if getattr(saved.hyperparameters, k) != v
    ]
    if changed:
        raise M2TD3Error(f"refusing to resume {folder}: the config differs in {', '.join(changed)}")
    background = background_evaluation(saved, evaluate_every, eval_points, eval_episodes)
    if RunFolder(folder).finished():
        notice(f"{folder} is finished ({saved.steps:,} steps): nothing to resume")
    return _train_one(saved, folder, True, progress, callbacks, background)


def _train_one(
    config: TrainConfig,
    folder: Path,
    resuming: bool,
    progress: bool,
    callbacks: Sequence[Hook],
    background: EvaluateEvery | None,
) -> TrainResult:
    try:
        return loop.train(
            config,
            folder,
            resume=resuming,
            progress=progress,
            callbacks=callbacks,
            evaluate_every=background,
        )
    except M2TD3Error as error:
        raise diverged(error, RunFolder(folder)) from None


def diverged(error: M2TD3Error, run: RunFolder) -> M2TD3Error:
    """A non-finite value met while training (an ω, an action, an observation) is the run
    diverging: say so, after which step, and name the last finite checkpoint. Errors that
    already say where the run stopped, and every other error, are returned unchanged."""
    message = str(error)
    if "finite" not in message or "stopped" in message or not run.is_run():
        return error
    try:
        steps = [r["step"] for r in read_metrics(run) if isinstance(r.get("step"), int)]
    except M2TD3Error:
        steps = []
    after = f"after step {max(steps):,} (the last one logged)" if steps else "before step 1"
    return M2TD3Error(
        f"the run diverged {after}: {message}; stopped ({last_finite_checkpoint(run)}); "
        "a learning rate or another --set value may be too large"
    )
