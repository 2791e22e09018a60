"""One run at a glance, as ``m2td3 show RUN`` prints it: its settings, its status (steps done,
checkpoints, evaluations, the process holding it), how it was made (each training session's and
each evaluation's provenance), its tags and its tracked run (docs/run-folder.md)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig, read_config, read_json, read_metrics
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.lock import holder_pid, is_locked
from m2td3.run_folder.provenance import read_provenance, version_differences
from m2td3.run_folder.statistics import statistics_text
from m2td3.run_folder.summary import EvaluationSummary


def show(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Everything ``m2td3 show`` prints, as plain data: ``settings``, ``status``,
    ``evaluations``, ``provenance`` (the record of ``provenance.json``) and ``tags``."""
    run = RunFolder(Path(run_dir))
    if not run.is_run():
        raise M2TD3Error(f"no run folder at {run_dir} (no config.json)")
    config = read_config(run)
    record = read_provenance(run.root)
    return {
        "run_dir": str(run.root),
        "settings": settings(config),
        "status": status(run, config),
        "evaluations": evaluations(run),
        "provenance": record["sessions"],
        "tags": record["tags"],
        "tracking": record.get("tracking"),
    }


def settings(config: TrainConfig) -> dict[str, Any]:
    """The run's settings, with the hyperparameters that differ from its preset's."""
    default = TrainConfig.create(config.scenario, config.algorithm, preset=config.preset)
    changed = [
        name.removeprefix("hyperparameters.")
        for name in default.differences(config)
        if name.startswith("hyperparameters.")
    ]
    hp = config.to_json()["hyperparameters"]
    return {
        "scenario": config.scenario,
        "algorithm": config.algorithm,
        "preset": config.preset,
        "seed": config.seed,
        "steps": config.steps,
        "checkpoint_interval": config.checkpoint_interval,
        "state_interval": config.state_interval,
        "log_interval": config.log_interval,
        "hyperparameters_changed": {name: hp[name] for name in changed},
        "command": config.command_line(),
    }


def status(run: RunFolder, config: TrainConfig) -> dict[str, Any]:
    """Steps done, the checkpoints, the latest full state and who holds the folder."""
    try:
        records = read_metrics(run) if run.metrics.is_file() else []
    except M2TD3Error:
        records = []
    logged = [r["step"] for r in records if r.get("kind") in ("train", "episode")]
    steps_done = max(logged, default=0)
    if run.finished():
        summary = read_json(run.summary, "run summary")
        if isinstance(summary, dict) and isinstance(summary.get("steps"), int):
            steps_done = summary["steps"]
    state_step = None
    try:
        latest = run.latest_state_dir()
        if latest is not None:
            loop = json.loads((latest / "loop.json").read_text())
            state_step = loop.get("step") if isinstance(loop, dict) else None
    except (M2TD3Error, OSError, ValueError):
        state_step = None
    return {
        "finished": run.finished(),
        "steps_done": steps_done,
        "steps": config.steps,
        "resumable_from": state_step,
        "checkpoints": run.policy_steps(),
        "training_held_by": _holder(run.lock_file),
        "evaluation_held_by": _holder(run.evaluation_lock),
    }


def _holder(lock_file: Path) -> int | None:
    """The PID of the live process holding a lock (None: nobody)."""
    try:
        return holder_pid(lock_file) if lock_file.exists() and is_locked(lock_file) else None
    except OSError:
        return None


def evaluations(run: RunFolder) -> list[dict[str, Any]]:
    """Each evaluated checkpoint of the learning curve, with the provenance of the process that
    computed its grid (None for grids made before it was recorded)."""
    if not run.evaluation_summary.is_file():
        return []
    summary = EvaluationSummary.read(run.evaluation_summary)
    rows = []
    for point in summary.checkpoints:
        made_by = None
        with contextlib.suppress(M2TD3Error):  # a damaged grid: the curve point still shows
            made_by = GridEvaluation.load(run.grid(point.step)).meta.get("provenance")
        rows.append({
            "step": point.step,
            **point.statistics,
            "points_per_dim": point.points_per_dim,
            "episodes": point.episodes,
            "seed": point.seed,
            "adaptive": point.adaptive is not None,
            "provenance": made_by,
        })  # fmt: skip
    return rows


def _versions(entry: dict[str, Any]) -> str:
    versions = entry.get("versions") or {}
    return ", ".join(f"{k} {v}" for k, v in versions.items() if v is not None)


def _made(entry: dict[str, Any]) -> str:
    how = entry.get("invocation") or {}
    if "api" in how:
        arguments = ", ".join(f"{k}={v!r}" for k, v in (how.get("arguments") or {}).items())
        return f"{how['api']}({arguments})"
    return " ".join(how.get("argv") or ["?"])


def _checkout(entry: dict[str, Any]) -> str:
    git = entry.get("git")
    if not git:
        return "not a git checkout"
    dirty = " (uncommitted changes)" if git.get("dirty") else ""
    return f"git {git.get('commit', '?')[:12]}{dirty}"


def provenance_lines(entry: dict[str, Any], indent: str = "    ") -> list[str]:
    """One session's or one grid's provenance, as ``show`` prints it."""
    return [
        f"{indent}made by: {_made(entry)}",
        f"{indent}at {entry.get('time', '?')}, {_checkout(entry)}",
        f"{indent}versions: {_versions(entry)}; Python {entry.get('python', '?')}",
        f"{indent}machine: {entry.get('processor', '?')}; {entry.get('platform', '?')}"
        + (f"; {entry['accelerator']}" if entry.get("accelerator") else ""),
        *(f"{indent}differs here: {line}" for line in version_differences(entry)),
    ]


def show_lines(run_dir: str | os.PathLike[str]) -> list[str]:
    """:func:`show` as ``m2td3 show RUN`` prints it."""
    shown = show(run_dir)
    s, st = shown["settings"], shown["status"]
    lines = [f"run {shown['run_dir']}"]
    lines.append(
        f"settings: {s['algorithm']} on {s['scenario']}, preset {s['preset']}, seed {s['seed']}, "
        f"{s['steps']:,} steps (checkpoint every {s['checkpoint_interval']:,}, state every "
        f"{s['state_interval']:,}, log every {s['log_interval']:,})"
    )
    if s["hyperparameters_changed"]:
        changed = ", ".join(f"{k}={v}" for k, v in s["hyperparameters_changed"].items())
        lines.append(f"  hyperparameters changed from the preset: {changed}")
    state = "finished" if st["finished"] else "not finished"
    lines.append(
        f"status: {state}, {st['steps_done']:,} of {st['steps']:,} steps done"
        + ("" if st["resumable_from"] is None or st["finished"]
           else f" (resumable from step {st['resumable_from']:,})")
    )  # fmt: skip
    steps = st["checkpoints"]
    lines.append(
        f"  checkpoints ({len(steps)}): {', '.join(f'{x:,}' for x in steps) if steps else 'none'}"
    )
    holders = (("training", st["training_held_by"]), ("evaluation", st["evaluation_held_by"]))
    for what, pid in holders:
        if pid is not None:
            lines.append(f"  {what} in progress: the folder is held by process {pid}")
    if not st["training_held_by"] and not st["evaluation_held_by"]:
        lines.append("  no process holds the folder")
    lines.append(f"tags: {', '.join(shown['tags']) if shown['tags'] else 'none'}")
    tracking = shown["tracking"]
    if tracking:
        where = tracking.get("uri") or "the run folder's wandb/"
        lines.append(
            f"tracked: {tracking['kind']} run {tracking.get('run_id')} "
            f"(project {tracking.get('project')}, {where})"
        )
    evaluated = shown["evaluations"]
    lines.append(f"evaluations ({len(evaluated)}):" if evaluated else "evaluations: none")
    for row in evaluated:
        lines.append(
            f"  step {row['step']:,}: {statistics_text(row)} ({row['points_per_dim']} points × "
            f"{row['episodes']} episodes, seed {row['seed']}"
            f"{', adaptive' if row['adaptive'] else ''})"
        )
        if row["provenance"]:
            lines += provenance_lines(row["provenance"])
    sessions = shown["provenance"]
    lines.append(f"provenance ({len(sessions)} sessions):" if sessions else
                 "provenance: not recorded (a run made before m2td3 recorded it)")  # fmt: skip
    for number, session in enumerate(sessions, 1):
        extra = (
            f", extended from {session['extended_from']:,} to {session['steps']:,} steps"
            if session.get("extended_from") else ""
        )  # fmt: skip
        lines.append(f"  {number}. {session.get('event', '?')}{extra}")
        lines += provenance_lines(session)
    return lines
