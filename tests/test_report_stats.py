"""`m2td3 report --stats rliable`: IQM / mean intervals and probability of improvement from runs."""

from __future__ import annotations

import csv
import shutil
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


def _configurations(root, seeds_by_label):
    """Fake evaluated runs: per (algorithm, overrides) the given seeds, 900 steps each."""
    for (algorithm, overrides), seeds in seeds_by_label.items():
        for seed in seeds:
            cfg = TrainConfig.create(
                "InvertedPendulum-1", algorithm, seed=seed, steps=900, overrides=overrides
            )
            name = f"{algorithm}{len(overrides)}_{seed}"
            fake_evaluated_run(root, name, cfg, 10.0 * seed + len(algorithm))


def test_a_configuration_with_one_seed_is_left_out_of_the_statistics_in_one_line(
    tmp_path, capsys, monkeypatch
):
    from helpers import run_cli

    _configurations(
        tmp_path / "runs",
        {("m2td3", (("start_steps", 200),)): [0, 1], ("td3", ()): [0, 1, 2], ("dr", ()): [0]},
    )
    args = ["report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"), "--stats",
            "rliable", "--reps", "200"]  # fmt: skip
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    table = [r["algorithm"] for r in csv.DictReader((tmp_path / "rep/table.csv").open())]
    assert sorted(table) == [
        "dr, 900 steps",
        "m2td3 [start_steps=200], 900 steps",
        "td3, 900 steps",
    ]
    [line] = [line for line in out.splitlines() if line.startswith("--stats rliable")]
    assert line == (
        "--stats rliable: left out of the statistics: dr, 900 steps (1 seed on "
        "InvertedPendulum-1); a bootstrap over seeds needs 2 or more per configuration"
    )
    # the labels printed and written are the table's, overrides and all (no markup eaten)
    assert "| m2td3 [start_steps=200], 900 steps | 2 |" in out and "m2td3 , 900" not in out
    stats = ReportFolder(tmp_path / "rep").stats_csv.read_text()
    assert "m2td3 [start_steps=200], 900 steps" in stats and "dr," not in stats


def test_statistics_of_runs_with_one_seed_each_are_skipped_not_the_report(
    tmp_path, capsys, monkeypatch
):
    from helpers import run_cli

    runs = tmp_path / "runs"
    _configurations(runs, {("m2td3", ()): [0, 1], ("td3", ()): [0, 1]})
    rep = ReportFolder(tmp_path / "rep")
    assert write_report([runs], rep.root, stats="rliable", reps=200)["stats"]["skipped"] is None
    assert rep.stats_md.exists()
    for extra in ("m2td30_1", "td30_1"):  # now every configuration has one seed
        shutil.rmtree(runs / extra)
    args = ["report", str(runs), "--out", str(rep.root), "--stats", "rliable", "--reps", "200"]
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    assert rep.table_md.exists() and "m2td3, 900 steps" in rep.table_md.read_text()
    [line] = [line for line in out.splitlines() if line.startswith("--stats rliable")]
    assert line.startswith("--stats rliable: no statistics: every configuration has one seed")
    assert not rep.stats_md.exists() and not rep.stats_csv.exists()  # no stale statistics


def test_the_interval_figure_names_configurations_in_full_with_the_reports_colours():
    import numpy as np
    from matplotlib.colors import to_rgb

    from m2td3.reporting import robust_stats as rs
    from m2td3.reporting.style import label_styles

    labels = ["m2td3 [start_steps=200], 900 steps", "m2td3, 900 steps", "td3, 900 steps"]
    scores = {label: np.array([[1.0 + i], [2.0 + i], [3.0 + i]]) for i, label in enumerate(labels)}
    stats = rs.robust_statistics(scores, ["InvertedPendulum-1"], reps=200)
    # The report's style table holds every label of the report, here one more (dr): the bars
    # take its colours, the colours of the same labels in every other figure.
    styles = label_styles([*labels, "dr, 900 steps"])
    figure = rs.interval_plot(stats, styles)
    axes = figure.axes[0]
    # issue 41: the rows carry the full labels (the key itself), not m2td3 #1 / #2
    assert [t.get_text().replace("\n", " ") for t in axes.get_yticklabels()] == labels
    colours = [to_rgb(patch.get_facecolor()) for patch in axes.patches]
    assert colours == [to_rgb(styles[label].colour) for label in labels]
    assert figure.get_size_inches()[0] <= 7.2 and axes.get_xlabel() == "R_worst (return)"
    assert "R_worst of a run: the lowest R(μ, ω)" in rs.interval_caption(stats)
