"""benchmarks/learning_check.py's worst-case learning curves: mean ± s.e. per step over seeds,
only at steps every seed has evaluated (values computed by hand)."""

from __future__ import annotations

from pathlib import Path

import pytest

from m2td3.run_folder.summary import CurvePoint, EvaluationSummary

learning_check = pytest.importorskip("benchmarks.learning_check")


def _summary(run: Path, seed: int, curve: dict[int, tuple[float, float]]) -> None:
    points = tuple(
        CurvePoint(
            step,
            {"worst": worst, "average": average, "reference": average + 1.0},
            (0.1,),
            "HalfCheetah-1",
            "0" * 64,
            10,
            10,
            0,
        )
        for step, (worst, average) in sorted(curve.items())
    )
    summary = EvaluationSummary("HalfCheetah-1", "m2td3", seed, "paper", points, points[-1])
    (run / "evaluation").mkdir(parents=True)
    summary.write(run / "evaluation" / "summary.json")


def test_curve_tables_average_seeds_at_their_common_steps(tmp_path):
    variant = learning_check.Variant.parse("m2td3")
    runs = [tmp_path / "s0", tmp_path / "s1"]
    _summary(runs[0], 0, {10: (100.0, 300.0), 20: (200.0, 500.0), 30: (9.0, 9.0)})
    _summary(runs[1], 1, {10: (300.0, 500.0), 20: (400.0, 900.0)})  # no step 30

    text, curves = learning_check.curve_tables([variant], {variant.label: runs})

    # step 10: worst (100, 300) -> mean 200, s.e. = std(ddof=1)/sqrt(2) = 141.42/1.414 = 100
    assert curves["m2td3"]["steps"] == [10, 20]
    assert curves["m2td3"]["worst"] == [
        pytest.approx((200.0, 100.0)),
        pytest.approx((300.0, 100.0)),
    ]
    assert curves["m2td3"]["average"] == [
        pytest.approx((400.0, 100.0)),
        pytest.approx((700.0, 200.0)),
    ]
    assert "| 10 | 200 ± 100 |" in text and "| 20 | 700 ± 200 |" in text
    assert "| 30 |" not in text  # only one seed reached it
