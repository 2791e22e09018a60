"""The demo, as ``m2td3 demo`` runs it: train M2TD3 on a small scenario, evaluate every
checkpoint's worst case on the grid, write the report. Its folder must be new or empty, or hold
a finished run of an earlier demo (which is replaced); any other folder is refused, never
deleted."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.runs import evaluate_run
from m2td3.reporting.report import Report, write_report
from m2td3.run_folder import RunFolder, TrainConfig, read_json, scenario_spec, write_json
from m2td3.run_folder.lock import holder_pid, is_locked
from m2td3.run_folder.request import EvaluationRequest
from m2td3.scenarios import get_scenario, scenario_from_text
from m2td3.scenarios.protocol import LEARNING_CURVE, PAPER, Protocol
from m2td3.training.common import TrainResult
from m2td3.training.loop import train

#: What a finished demo run folder may hold; anything else in it is never deleted.
DEMO_ENTRIES = frozenset(
    {".lock", "config.json", "metrics.jsonl", "tensorboard", "checkpoints", "summary.json",
     "evaluation", "report", "demo.json", "provenance.json"}
)  # fmt: skip
#: The demo's grid: the paper's, points per dimension of Ω (its episodes: the learning curve's).
DEMO_POINTS_PER_DIM = PAPER.points_per_dim


@dataclass(frozen=True)
class DemoResult:
    """What the demo made: the training's result, the learned candidates ω̂_k (rows, by
    ``parameter_names``) with their frequencies p_k, and the report (rows and figures)."""

    trained: TrainResult
    parameter_names: tuple[str, ...]
    candidates: np.ndarray
    probabilities: np.ndarray
    report: Report
    episodes: int
    #: The grid: its points in all (``points_per_dim ** dim``), and per dimension of Ω.
    n_points: int
    points_per_dim: int = DEMO_POINTS_PER_DIM


def clear_demo_folder(run_dir: Path) -> None:
    """Make room for a new demo run: nothing to do for a new or empty folder; a finished run
    of an earlier demo (its ``demo.json`` naming this folder and listing every file in it) is
    removed; anything else (a marker without that list included) is refused with one line and
    left untouched."""
    if not run_dir.exists():
        return
    if not run_dir.is_dir():
        raise M2TD3Error(f"--run-dir {run_dir} is a file; give a folder for the demo run")
    entries = {p.name for p in run_dir.iterdir()}
    if not entries - {".lock"}:
        return
    run = RunFolder(run_dir)
    refusal = f"refusing to replace {run_dir}: "
    advice = "; give another --run-dir (or remove it yourself)"
    if not run.demo_marker.is_file():
        raise M2TD3Error(refusal + "it is not a run folder made by `m2td3 demo`" + advice)
    marker = read_json(run.demo_marker, "demo record")
    if not isinstance(marker, dict) or marker.get("run_dir") != str(run_dir.resolve()):
        raise M2TD3Error(refusal + "its demo run was made in another folder" + advice)
    if not run.finished():
        raise M2TD3Error(refusal + "its demo run did not finish" + advice)
    recorded = marker.get("files")
    if not isinstance(recorded, list) or not all(isinstance(f, str) for f in recorded):
        # An earlier version's marker lists no files: nothing tells the demo's files from a
        # user's (report/notes.md, evaluation/mine/...), so the folder is not the demo's.
        raise M2TD3Error(
            refusal + "its demo.json (from an earlier version) does not list the files the demo "
            "wrote, so the demo's files cannot be told from yours" + advice
        )
    extra = set(entries - DEMO_ENTRIES)
    extra |= set(_files(run_dir)) - set(recorded) - {".lock", "demo.json"}  # at any depth
    unexpected = sorted(extra)
    if unexpected:
        shown = ", ".join(unexpected[:5])
        shown += f" and {len(unexpected) - 5} more" if len(unexpected) > 5 else ""
        raise M2TD3Error(refusal + f"it holds files the demo did not write ({shown})" + advice)
    if is_locked(run.lock_file):
        raise M2TD3Error(refusal + f"it is in use by process {holder_pid(run.lock_file)}")
    shutil.rmtree(run_dir)


def _files(folder: Path) -> list[str]:
    """Every file under ``folder``, as paths relative to it (``/``-separated)."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir())


def _write_marker(run_dir: Path) -> None:
    """``demo.json``: this folder is a demo's, and these are the files the demo wrote in it
    (a later demo replaces the folder only while it holds nothing else)."""
    files = [f for f in _files(run_dir) if f not in (".lock", "demo.json")]
    write_json(
        RunFolder(run_dir).demo_marker,
        {"created_by": "m2td3 demo", "run_dir": str(run_dir.resolve()), "files": files},
    )


def demo(
    scenario: str = "InvertedPendulum-1",
    steps: int = 20_000,
    seed: int = 0,
    episodes: int = LEARNING_CURVE.episodes,
    run_dir: str | os.PathLike[str] = "runs/demo",
    progress: bool = True,
) -> DemoResult:
    """Train M2TD3 on ``scenario`` for ``steps`` steps, evaluate every checkpoint on the
    paper's grid of Ω (``episodes`` per point) and write the report into the run's folder."""
    run_dir = Path(run_dir)
    # a name, FILE.json or MODULE:NAME (the CLI's --scenario): a user scenario too
    scenario = scenario_from_text(scenario).name
    # checked before any training
    request = EvaluationRequest(Protocol(DEMO_POINTS_PER_DIM, episodes, 0), checkpoints="all")
    config = TrainConfig.create(
        scenario,
        "m2td3",
        seed=seed,
        steps=steps,
        checkpoint_interval=max(steps // 4, 1),
        # a tenth of the run at most in warm-up, so a short demo still learns
        overrides={"start_steps": min(2_000, max(steps // 10, 1))},
    )
    config.check_memory(scenario_spec(scenario))
    clear_demo_folder(run_dir)
    result = train(config, run_dir, progress=progress)
    _write_marker(run_dir)
    evaluate_run(run_dir, request, progress)
    reported = write_report([run_dir], RunFolder(run_dir).report)
    _write_marker(run_dir)  # with the evaluation's and the report's files
    return DemoResult(
        trained=result,
        parameter_names=tuple(get_scenario(scenario).uncertainty_set.names),
        candidates=np.asarray(result.algorithm.omega_hat(result.state)),
        probabilities=np.asarray(result.state.candidates.probs),
        report=reported,
        episodes=episodes,
        n_points=request.protocol.n_points(get_scenario(scenario).uncertainty_set.dim),
    )
