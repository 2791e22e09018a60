"""Evaluation of a training run's checkpoints: learning curves of R_worst / R_average / R_ref.

Results go to ``RUN_DIR/evaluation/``: ``grid_<step>.npz|json`` per checkpoint (skipped when it
exists with the same settings, so an interrupted evaluation resumes), ``search_<step>.json`` for a
worst-case search, and ``summary.json`` with the curves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.grid import GridEvaluation, evaluate_policy
from m2td3.evaluation.search import search_worst_case
from m2td3.training.config import TrainConfig
from m2td3.training.loop import RunFiles
from m2td3.training.policy import load_policy, policy_checkpoints
from m2td3.training.storage import atomic_write, read_json, write_json


def evaluation_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "evaluation"


def grid_path(run_dir: Path, step: int) -> Path:
    return evaluation_dir(run_dir) / f"grid_{step:09d}"


def run_config(run_dir: Path) -> TrainConfig:
    if not Path(run_dir).is_dir():
        raise M2TD3Error(f"no run folder at {run_dir}")
    return TrainConfig.from_json(read_json(RunFiles(run_dir).config, "run config"))


def evaluate_run(
    run_dir: Path,
    checkpoints: Literal["last", "all"] | list[int] = "last",
    points_per_dim: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    search: bool = False,
    search_budget: int = 60,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate the chosen checkpoints of a run; returns (and writes) the summary."""
    run_dir = Path(run_dir)
    config = run_config(run_dir)
    available = policy_checkpoints(run_dir)
    if not available:
        raise M2TD3Error(f"run {run_dir} has no policy checkpoint to evaluate")
    if checkpoints == "last":
        steps = [available[-1]]
    elif checkpoints == "all":
        steps = available
    else:
        missing = sorted(set(checkpoints) - set(available))
        if missing:
            raise M2TD3Error(
                f"run {run_dir} has no checkpoint at {missing}; available: {available}"
            )
        steps = sorted(checkpoints)
    settings = {"points_per_dim": int(points_per_dim), "episodes": int(episodes), "seed": int(seed)}
    results: dict[int, GridEvaluation] = {}
    for step in steps:
        path = grid_path(run_dir, step)
        if path.with_suffix(".json").exists():
            cached = GridEvaluation.load(path)
            if {k: cached.summary()[k] for k in settings} == settings:
                results[step] = cached
                continue
        evaluation = evaluate_policy(
            load_policy(run_dir, step),
            config.scenario,
            points_per_dim,
            episodes,
            seed,
            workers,
            progress,
        )
        evaluation.meta = {"step": step, "algorithm": config.algorithm, "train_seed": config.seed}
        evaluation.save(path)
        results[step] = evaluation

    summary_path = evaluation_dir(run_dir) / "summary.json"
    previous = read_json(summary_path) if summary_path.exists() else {}
    curve = {
        int(c["step"]): c
        for c in previous.get("checkpoints", [])
        if all(c.get(k) == v for k, v in settings.items())
    }
    for step, evaluation in results.items():
        curve[step] = {
            "step": step,
            "worst": evaluation.worst,
            "average": evaluation.average,
            "reference": evaluation.reference,
            "worst_omega": evaluation.worst_omega.tolist(),
            **settings,
        }
    last = results[steps[-1]]
    summary: dict[str, Any] = {
        "scenario": config.scenario,
        "algorithm": config.algorithm,
        "seed": config.seed,
        "preset": config.preset,
        "checkpoints": [curve[s] for s in sorted(curve)],
        "last": curve[steps[-1]],
        "search": previous.get("search"),
    }
    if search:
        result = search_worst_case(
            load_policy(run_dir, steps[-1]),
            config.scenario,
            last.worst_omega,
            last.worst,
            episodes,
            search_budget,
            seed,
            workers,
        )
        summary["search"] = {"step": steps[-1], **result.summary()}
        atomic_write(
            evaluation_dir(run_dir) / f"search_{steps[-1]:09d}.npz",
            lambda f: np.savez(f, omegas=result.evaluated_omegas, values=result.evaluated_values),
        )
    write_json(summary_path, summary)
    return summary
