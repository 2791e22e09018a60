"""What ``tensorboard --logdir runs`` shows of a run: TensorBoard's own reader
(``EventMultiplexer``, what its server loads) finds the run's training and evaluation scalars,
at the steps and values of metrics.jsonl."""

from __future__ import annotations

import pytest

import m2td3


def test_tensorboard_reads_a_runs_training_and_evaluation_scalars(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    run = m2td3.train("InvertedPendulum-1", "td3", steps=200, run_dir=tmp_path / "runs" / "ip",
                      checkpoint_interval=100, log_interval=100, hidden=(8, 8), start_steps=50,
                      batch_size=16)  # fmt: skip
    run.evaluate(points=2, episodes=1, workers=1, checkpoints="all")
    board = EventMultiplexer().AddRunsFromDirectory(str(tmp_path / "runs"))
    board.Reload()
    [name] = board.Runs()  # one TensorBoard run: the run folder's tensorboard/ directory
    tags = board.Runs()[name]["scalars"]

    def series(tag: str) -> list[tuple[int, float]]:
        return [(event.step, event.value) for event in board.Scalars(name, tag)]

    evaluations = run.metrics("eval")
    assert [step for step, _ in series("eval/R_worst")] == [100, 200]
    for tag, key in (("eval/R_worst", "R_worst"), ("eval/R_average", "R_average")):
        expected = [(r["step"], r[key]) for r in evaluations]
        assert series(tag) == [(s, pytest.approx(v, rel=1e-6)) for s, v in expected]  # float32
    trained = run.metrics("train")
    assert trained and any(tag.startswith("train/") for tag in tags)
    some = next(tag for tag in tags if tag.startswith("train/"))
    assert [step for step, _ in series(some)] == [r["step"] for r in trained]
