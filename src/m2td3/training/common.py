"""What both training loops share: opening a run folder, checkpoints that are never non-finite,
the finished-run summary, episode seeds and the result record."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.run_folder import (
    RunFolder,
    TrainConfig,
    clean_interrupted_writes,
    read_config,
    read_json,
    read_metrics,
    save_pytree,
    write_json,
)
from m2td3.run_folder.files import all_finite


@dataclass
class TrainResult:
    run_dir: Path
    state: Any
    algorithm: Any
    steps: int
    episodes: int
    steps_per_second: float
    episode_returns: list[float]


def episode_seed(seed: int, episode: int, reset_seed: str = "per_episode") -> int:
    """Each episode's env reset seed, derived so a resumed run needs no env RNG state; with
    ``reset_seed="run_seed"`` (official code, D9: ``env.seed(seed)`` before every episode) it is
    the run seed itself, so every episode starts from the same state."""
    if reset_seed == "run_seed":
        return seed
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def check_new_run_folder(run: RunFolder) -> None:
    """A new run goes into a folder that does not exist yet, or is empty."""
    if run.root.exists() and not run.root.is_dir():
        raise M2TD3Error(f"--run-dir {run.root} is a file; give a folder")
    if run.is_run():
        raise M2TD3Error(f"{run.root} already holds a run; use --resume or another folder")
    if run.root.is_dir() and any(p != run.lock_file for p in run.root.iterdir()):
        raise M2TD3Error(f"{run.root} is not empty and holds no run; give an empty or new folder")


def open_run(run: RunFolder, config: TrainConfig, resume: bool) -> bool:
    """Check a resume against the saved config (and clean what a kill mid-write left), or
    create the folder of a new run. True when the run to resume has already finished: then
    nothing in its folder may change."""
    if resume:
        if not run.is_run():
            raise M2TD3Error(f"nothing to resume: {run.root} holds no run (no config)")
        differing = read_config(run).differences(config)
        if differing:
            raise M2TD3Error(
                f"refusing to resume {run.root}: the config differs in {', '.join(differing)}"
            )
        if run.finished():
            return True
        clean_interrupted_writes(run)
    else:
        check_new_run_folder(run)
        write_json(run.config, config.to_json())
        run.record([])  # the config's hash, from the start: a run killed early is protected too
    return False


def finished_result(run: RunFolder, state: Any, algorithm: Any) -> TrainResult:
    """The result of a run that had already finished (its summary and log, untouched)."""
    summary = read_json(run.summary, "run summary")
    steps = summary.get("steps") if isinstance(summary, dict) else None
    episodes = summary.get("episodes") if isinstance(summary, dict) else None
    if not isinstance(steps, int) or not isinstance(episodes, int):
        raise M2TD3Error(f"corrupt run summary {run.summary}: steps and episodes are required")
    returns = [float(e["return"]) for e in read_metrics(run, "episode") if "return" in e]
    return TrainResult(run.root, state, algorithm, steps, episodes, 0.0, returns)


def last_finite_checkpoint(run: RunFolder) -> str:
    steps = run.policy_steps()
    return (
        f"the last finite checkpoint is {run.policy(steps[-1])}"
        if steps
        else "no checkpoint was written"
    )


def stop_if_not_finite(values: dict[str, Any], step: int, run: RunFolder) -> None:
    """Stop with one line when a loss is NaN or infinite (before anything else is written)."""
    for name in ("critic_loss", "actor_loss"):
        value = float(values[name])
        if not math.isfinite(value):
            raise M2TD3Error(
                f"{name} is {value} at step {step}; stopped ({last_finite_checkpoint(run)})"
            )


def save_checkpoint(run: RunFolder, path: Path, params: Any, step: int, what: str) -> None:
    """A policy/adversary checkpoint, recorded in the manifest; never one with NaN or inf."""
    if not all_finite(params):
        raise M2TD3Error(
            f"the {what} has non-finite parameters at step {step}; stopped without saving it "
            f"({last_finite_checkpoint(run)})"
        )
    save_pytree(path, params)
    run.record([path])


def write_summary(run: RunFolder, **fields: Any) -> None:
    """``summary.json`` of a finished run; its last returns come from the log, so a run that
    was resumed near its end reports them too."""
    episodes = read_metrics(run, "episode") if run.metrics.exists() else []
    returns = [float(e["return"]) for e in episodes if "return" in e][-10:]
    write_json(run.summary, {**fields, "last_episode_returns": returns})
