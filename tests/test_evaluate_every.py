"""``train(..., evaluate_every=...)`` (``m2td3 train --evaluate-every N``): checkpoints are
evaluated in a background process as they are written, logged as ``eval`` records at their
steps, and kept as ordinary cached evaluations that a later ``evaluate`` reuses bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.evaluation.runs import evaluate_run
from m2td3.run_folder import RunFolder, TrainConfig, read_metrics
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.training.background import EvaluateEvery
from m2td3.training.loop import train
from m2td3.workflows import JOB_MODULE

SMALL = {"hidden": (8, 8), "start_steps": 50, "batch_size": 16}


@pytest.mark.long
def test_background_evaluations_equal_a_later_evaluate(tmp_path):
    config = TrainConfig.create(
        "InvertedPendulum-1",
        "td3",
        seed=0,
        steps=300,
        checkpoint_interval=100,
        log_interval=100,
        overrides=SMALL,
    )
    run_dir = tmp_path / "run"
    train(config, run_dir, evaluate_every=EvaluateEvery(200, points=2, episodes=2, job=JOB_MODULE))
    run = RunFolder(run_dir)
    records = {r["step"]: r for r in read_metrics(run, "eval")}
    assert sorted(records) == [200, 300]  # every 200th step and the last one, not 100
    assert not run.grid(100).with_suffix(".npz").exists()
    before = {s: GridEvaluation.load(run.grid(s)).returns for s in (200, 300)}
    notices: list[str] = []
    summary = evaluate_run(
        run_dir,
        EvaluationRequest.build(checkpoints="all", points=2, episodes=2, workers=1),
        notice=notices.append,
    )
    by_step = {c.step: c for c in summary.checkpoints}
    for step in (200, 300):
        assert by_step[step].worst == records[step]["R_worst"]
        assert by_step[step].average == records[step]["R_average"]
        assert by_step[step].reference == records[step]["R_ref"]
        np.testing.assert_array_equal(GridEvaluation.load(run.grid(step)).returns, before[step])


@pytest.mark.parametrize(
    "kwargs", [{"every": 0}, {"every": 100, "points": 0}, {"every": 100, "episodes": True}]
)
def test_bad_settings_are_one_line_errors(kwargs):
    with pytest.raises(M2TD3Error, match=r"evaluate-every \w+ must be an integer >= 1"):
        EvaluateEvery(**kwargs, job=JOB_MODULE)


@pytest.mark.long
def test_the_final_rate_leaves_out_the_wait_for_the_evaluation_queue(tmp_path, monkeypatch):
    """Issue 31, item 7: the env-steps/s a training reports is its own, not the background
    queue's: a 2 s wait at the end (standing in for the last evaluations) is not in it."""
    import time

    from m2td3.training.background import BackgroundEvaluator

    real_poll = BackgroundEvaluator.poll

    def slow_end(self, wait=False):
        if wait:
            time.sleep(2.0)
        return real_poll(self, wait)

    monkeypatch.setattr(BackgroundEvaluator, "poll", slow_end)
    config = TrainConfig.create(
        "InvertedPendulum-1", "td3", seed=0, steps=200, checkpoint_interval=100,
        log_interval=100, overrides=SMALL,
    )  # fmt: skip
    started = time.perf_counter()
    every = EvaluateEvery(100, 2, 1, job=JOB_MODULE)
    result = train(config, tmp_path / "run", evaluate_every=every)
    wall = time.perf_counter() - started
    assert result.steps_per_second > 200 / (wall - 1.9)  # the 2 s are not in the rate
