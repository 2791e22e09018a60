"""Learning curves while a run trains (issue 23): `evaluate` takes a lock of its own on the
run's evaluation folder, evaluates only the checkpoints the training has finished (listed in the
manifest), and a report shows a run in training as running. A training is stood in for by
another process holding the run folder's lock: deterministic, no sleeps."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from helpers import lock_held_by_another_process

from m2td3.errors import M2TD3Error
from m2td3.evaluation.runs import evaluate_run
from m2td3.reporting.report import write_report
from m2td3.run_folder import RunFolder, TrainConfig, clean_interrupted_writes
from m2td3.run_folder.request import EvaluationRequest
from m2td3.training.loop import train

TINY = {"start_steps": 100, "hidden": (16, 16), "buffer_size": 2000, "batch_size": 32}


def tiny(seed=1) -> TrainConfig:
    return TrainConfig.create(
        "InvertedPendulum-1", "m2td3", seed=seed, steps=400, checkpoint_interval=200,
        state_interval=150, log_interval=50, overrides=TINY,
    )  # fmt: skip


@pytest.fixture(scope="module")
def half_run(tmp_path_factory) -> Path:
    """A run stopped at step 200 of 400 (its checkpoint at 200 written and recorded)."""
    run_dir = tmp_path_factory.mktemp("half") / "run"
    train(tiny(), run_dir, stop_after=200)
    return run_dir


def _copy(run_dir: Path, to: Path) -> Path:
    shutil.copytree(run_dir, to)
    return to


def test_a_run_in_training_is_evaluated_at_its_finished_checkpoints_only(half_run, tmp_path):
    run_dir = _copy(half_run, tmp_path / "run")
    run = RunFolder(run_dir)
    run.policy(300).write_bytes(b"half-written")  # a checkpoint the training is writing
    notices: list[str] = []
    with lock_held_by_another_process(run.lock_file):
        during = evaluate_run(
            run_dir,
            EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1),
            notice=notices.append,
        )
        assert [c.step for c in during.checkpoints] == [200]
        assert notices == [
            f"skipped step 300 of {run_dir}: not yet written by the training in progress"
        ]
        with pytest.raises(M2TD3Error, match="is training and step 300 is not written yet"):
            evaluate_run(
                run_dir, EvaluationRequest.build(checkpoints=[300], points=2, episodes=1, workers=1)
            )
    run.policy(300).unlink()
    train(tiny(), run_dir, resume=True)  # the training finishes
    after = evaluate_run(
        _copy(run_dir, tmp_path / "after"),
        EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1),
    )
    by_step = {c.step: c for c in after.checkpoints}
    for name in ("worst", "average", "reference", "worst_omega", "policy_sha256"):
        assert getattr(by_step[200], name) == getattr(during.last, name)
    notices.clear()
    cached = evaluate_run(
        run_dir,
        EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1),
        notice=notices.append,
    )
    assert cached.checkpoints == after.checkpoints and notices == []


def test_two_evaluators_of_one_run_exclude_each_other(half_run, tmp_path):
    run_dir = _copy(half_run, tmp_path / "run")
    lock = RunFolder(run_dir).evaluation_lock
    with (
        lock_held_by_another_process(lock) as holder,
        pytest.raises(M2TD3Error, match=f"in use by process {holder.pid}"),
    ):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )


def test_a_resume_never_removes_the_files_of_an_evaluation_beside_it(half_run, tmp_path):
    run = RunFolder(_copy(half_run, tmp_path / "run"))
    run.evaluation.mkdir(exist_ok=True)
    writing = run.evaluation / ".grid_000000200.npz.abc.tmp"
    writing.write_bytes(b"an evaluator is writing this")
    with lock_held_by_another_process(run.evaluation_lock):
        clean_interrupted_writes(run)
        assert writing.exists()
    clean_interrupted_writes(run)  # no evaluator: it is a leftover of a killed one
    assert not writing.exists()


def test_a_report_shows_a_run_in_training_as_running_never_as_finished(half_run, tmp_path):
    run_dir = _copy(half_run, tmp_path / "run")
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    )
    with lock_held_by_another_process(RunFolder(run_dir).lock_file):
        with pytest.raises(M2TD3Error, match="running: training at step 200 of 400, evaluated"):
            write_report([run_dir], tmp_path / "report")
        [row] = write_report([run_dir], tmp_path / "r2", include_unfinished=True)["rows"]
        assert "running, step 200 of 400" in row["algorithm"]
    with pytest.raises(M2TD3Error, match="unfinished: trained to step 200 of 400"):
        write_report([run_dir], tmp_path / "r3")  # the training was killed: not running
