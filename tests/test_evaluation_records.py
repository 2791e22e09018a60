"""Nothing lost while a run is evaluated (issue 31, item 4): every evaluation, from any door,
writes the same ``eval`` records to metrics.jsonl (and TensorBoard); the background evaluator
of ``train --evaluate-every`` waits, with one line, when the evaluation folder is in use (a user's
``m2td3 evaluate RUN`` beside the training), tries again, and names the command for a checkpoint
it could not evaluate in the time it waits. The folder's owner is stood in for by another process
holding its lock: deterministic."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import lock_held_by_another_process

from m2td3.errors import EXIT_IN_USE
from m2td3.evaluation.runs import evaluate_run
from m2td3.run_folder import RunFolder, TrainConfig, read_metrics
from m2td3.run_folder.request import EvaluationRequest
from m2td3.training import background
from m2td3.training.background import BackgroundEvaluator, EvaluateEvery
from m2td3.training.loop import train
from m2td3.workflows import JOB_MODULE

TINY = {"start_steps": 100, "hidden": (16, 16), "buffer_size": 2000, "batch_size": 32}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("records") / "run"
    config = TrainConfig.create(
        "InvertedPendulum-1", "td3", seed=1, steps=400, checkpoint_interval=200,
        log_interval=100, overrides=TINY,
    )  # fmt: skip
    train(config, run_dir)
    return run_dir


def copy(run_dir: Path, to: Path) -> Path:
    shutil.copytree(run_dir, to)
    return to


def eval_steps(run_dir: Path) -> list[int]:
    return [record["step"] for record in read_metrics(run_dir, "eval")]


def test_a_manual_evaluation_writes_the_eval_records_once(trained, tmp_path):
    run_dir = copy(trained, tmp_path / "run")
    assert eval_steps(run_dir) == []
    summary = evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1)
    )
    records = read_metrics(run_dir, "eval")
    assert [r["step"] for r in records] == [200, 400]
    for record, point in zip(records, summary.checkpoints, strict=True):
        assert (record["R_worst"], record["R_average"], record["R_ref"]) == (
            point.worst, point.average, point.reference,
        )  # fmt: skip
        assert record["worst_omega"] == list(point.worst_omega)
        assert (record["points_per_dim"], record["episodes"], record["seed"]) == (2, 1, 0)
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1)
    )  # cached: the same records, not repeated
    assert eval_steps(run_dir) == [200, 400]
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=2, workers=1)
    )  # other settings: a record of their own
    assert eval_steps(run_dir) == [200, 400, 400]
    assert read_metrics(run_dir, "eval")[-1]["episodes"] == 2


def test_a_folder_in_use_exits_with_its_own_status(trained, tmp_path):
    run_dir = copy(trained, tmp_path / "run")
    with lock_held_by_another_process(RunFolder(run_dir).evaluation_lock) as holder:
        done = subprocess.run(
            [sys.executable, "-m", "m2td3.cli", "evaluate", str(run_dir), "--points", "2",
             "--episodes", "1", "--no-progress"],
            capture_output=True, text=True,
        )  # fmt: skip
    assert done.returncode == EXIT_IN_USE
    assert f"in use by process {holder.pid}" in done.stderr


@pytest.mark.long
def test_the_background_evaluator_waits_for_a_busy_folder_and_loses_nothing(
    trained, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(background, "RETRY_SECONDS", 0.2)
    run_dir = copy(trained, tmp_path / "run")
    every = EvaluateEvery(200, 2, 1, job=JOB_MODULE)
    evaluator = BackgroundEvaluator(RunFolder(run_dir), every, 400)
    with lock_held_by_another_process(RunFolder(run_dir).evaluation_lock):
        evaluator.checkpoint_written(200)
        evaluator.checkpoint_written(400)
        deadline = time.monotonic() + 120
        while not evaluator.busy_noted:  # the first try found the folder in use
            assert time.monotonic() < deadline
            evaluator.poll()
            time.sleep(0.1)
        assert list(evaluator.queue)[:1] == [200]  # back at the head of the queue
    assert evaluator.poll(wait=True) == [200, 400]  # the folder is free: both are evaluated
    assert eval_steps(run_dir) == [200, 400]
    err = capsys.readouterr().err
    assert err.count("background evaluation of step 200 waits: evaluation folder") == 1, err
    assert "failed" not in err


def test_a_checkpoint_the_end_of_training_could_not_wait_for_is_named_with_its_command(
    trained, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(background, "RETRY_SECONDS", 0.2)
    monkeypatch.setattr(background, "BUSY_LIMIT_SECONDS", 1.0)
    run_dir = copy(trained, tmp_path / "run")
    every = EvaluateEvery(200, 2, 1, job=JOB_MODULE)
    evaluator = BackgroundEvaluator(RunFolder(run_dir), every, 400)
    with lock_held_by_another_process(RunFolder(run_dir).evaluation_lock):
        evaluator.checkpoint_written(400)
        assert evaluator.poll(wait=True) == []
    err = capsys.readouterr().err
    command = f"m2td3 evaluate {run_dir} --checkpoints 400 --points 2 --episodes 1 --seed 0"
    assert "background evaluation of step 400 not done" in err and command in err, err
    assert eval_steps(run_dir) == []
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints=[400], points=2, episodes=1, workers=1)
    )  # the command's work: the record is written
    assert eval_steps(run_dir) == [400]
