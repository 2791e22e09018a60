"""`m2td3 report --stats rliable`: IQM / mean intervals and probability of improvement from runs."""

from __future__ import annotations

import csv
import sys

import pytest
from helpers import fake_evaluated_run

from m2td3.cli import main
from m2td3.reporting.report import write_report
from m2td3.run_folder import ReportFolder, TrainConfig


def _runs(root):
    for seed, worst in enumerate([10.0, 20.0, 30.0]):
        cfg = TrainConfig.create("InvertedPendulum-1", "m2td3", seed=seed)
        fake_evaluated_run(root, f"m{seed}", cfg, worst)
    for seed, worst in enumerate([1.0, 2.0, 3.0]):
        cfg = TrainConfig.create("InvertedPendulum-1", "td3", seed=seed)
        fake_evaluated_run(root, f"t{seed}", cfg, worst)


def test_stats_over_seeds_with_known_values(tmp_path):
    _runs(tmp_path)
    result = write_report([tmp_path], tmp_path / "report", stats="rliable", reps=200)
    report = ReportFolder(tmp_path / "report")
    table = report.stats_md.read_text()
    # With 3 runs the IQM trims nothing (floor(3/4) = 0): it is the mean, 20.0 and 2.0 here.
    assert "20.0" in table and "2.0" in table
    assert "P(X > Y)" in table or "probability" in table.lower()
    rows = list(csv.DictReader(report.stats_csv.read_text().splitlines()))

    def value(metric, statistic, algorithm, versus=""):
        [row] = [
            r for r in rows
            if (r["metric"], r["statistic"], r["algorithm"], r["versus"])
            == (metric, statistic, algorithm, versus)
        ]  # fmt: skip
        return float(row["value"])

    assert value("worst", "iqm", "m2td3") == pytest.approx(20.0)
    assert value("average", "mean", "td3") == pytest.approx(3.0)  # worst + 1 in these runs
    assert value("worst", "probability_of_improvement", "m2td3", "td3") == pytest.approx(1.0)
    assert all(path.exists() for path in result["stats"]["figures"])


def test_bad_bounds_are_one_line(tmp_path, capsys, monkeypatch):
    _runs(tmp_path)
    args = [
        "m2td3",
        "report",
        str(tmp_path),
        "--stats",
        "rliable",
        "--bounds",
        "InvertedPendulum-1",
    ]
    monkeypatch.setattr(sys, "argv", args)
    with pytest.raises(SystemExit) as exited:
        main()
    err = capsys.readouterr().err
    assert exited.value.code == 2 and "--bounds takes SCENARIO=LOW:HIGH" in err
