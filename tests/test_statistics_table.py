"""The one table of grid statistics (run_folder/statistics.py, docs/architecture.md "Adding a
statistic"): every statistic in it appears in a grid's summary, the evaluation summary, the log
record and its TensorBoard/tracker scalars, ``WorstCase``, the report's tables and the terminal.
The checks read the table, so a statistic added to it is checked here with no new test."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rich.console import Console

from m2td3.api import WorstCase
from m2td3.evaluation.runs import curve_point
from m2td3.reporting.report import DEFINITIONS, PER_SEED_FIELDS
from m2td3.reporting.tables import csv_table, markdown_table
from m2td3.reporting.terminal import results_table
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.logs import HPARAM_METRICS, evaluation_record
from m2td3.run_folder.statistics import NAMES, STATISTICS, statistics_text
from m2td3.run_folder.summary import CurvePoint, EvaluationSummary
from m2td3.run_folder.tracking import evaluation_scalars
from m2td3.scenarios import get_scenario

SCENARIO = "Hopper-2"


@pytest.fixture
def grid() -> GridEvaluation:
    """A 2 × 2 grid of Hopper-2's Ω with unequal episodes, and a reference ω of its own."""
    omegas = get_scenario(SCENARIO).uncertainty_set.grid(2)
    returns = np.array([[10.0, 12.0], [3.0, 5.0], [7.0, 7.5], [20.0, 1.0]])
    return GridEvaluation(SCENARIO, omegas, returns, np.ones_like(returns),
                          np.array([30.0, 34.0]), np.ones(2), points_per_dim=2, seed=0)  # fmt: skip


def point_of(grid: GridEvaluation) -> CurvePoint:
    key = {"step": 100, "scenario": SCENARIO, "policy_sha256": "0" * 64,
           "points_per_dim": 2, "episodes": 2, "seed": 0}  # fmt: skip
    return curve_point(grid, key)


def test_the_table_names_each_statistic_once():
    assert len(set(NAMES)) == len(NAMES) == len(STATISTICS)
    assert len({s.label for s in STATISTICS}) == len({s.log_key for s in STATISTICS}) == len(NAMES)
    assert NAMES[:3] == ("worst", "average", "reference")  # the stored keys, as always


def test_the_three_statistics_are_the_protocols(grid):
    means = grid.returns.mean(axis=1)
    assert grid.worst == means.min() == means[grid.worst_index]
    assert grid.average == means.mean()
    assert grid.reference == 32.0


def test_every_statistic_is_in_the_grid_summary_and_its_files(grid, tmp_path):
    values = grid.statistics()
    assert list(values) == list(NAMES)
    for s in STATISTICS:
        assert values[s.name] == s.compute(grid.grid_returns())
    grid.save(tmp_path / "grid")
    on_disk = json.loads((tmp_path / "grid.json").read_text())
    with np.load(tmp_path / "grid.npz") as data:
        embedded = json.loads(str(data["summary_json"]))
    loaded = GridEvaluation.load(tmp_path / "grid")
    for s in STATISTICS:
        assert on_disk[s.name] == embedded[s.name] == values[s.name]
        assert loaded.statistics()[s.name] == values[s.name]
        assert s.name not in loaded.meta  # a statistic is recomputed, never carried as meta


def test_every_statistic_is_in_the_evaluation_summary(grid, tmp_path):
    point = point_of(grid)
    data = point.to_json()
    # the file's keys, in the order it always had them: the statistics after the step
    assert list(data)[: 2 + len(NAMES)] == ["step", *NAMES, "worst_omega"]
    summary = EvaluationSummary(SCENARIO, "m2td3", 0, "paper", (point,), point)
    summary.write(tmp_path / "summary.json")
    read = EvaluationSummary.read(tmp_path / "summary.json")
    for s in STATISTICS:
        assert data[s.name] == grid.statistics()[s.name]
        assert read.last.statistics[s.name] == point.statistics[s.name]
    assert (read.last.worst, read.last.average, read.last.reference) == (
        grid.worst, grid.average, grid.reference,
    )  # fmt: skip


def test_every_statistic_is_in_the_log_record_and_its_scalars(grid):
    point = point_of(grid)
    record = evaluation_record(point)
    scalars = evaluation_scalars(record, get_scenario(SCENARIO).uncertainty_set.names)
    for s in STATISTICS:
        assert record[s.log_key] == point.statistics[s.name]
        assert scalars[f"eval/{s.log_key}"] == point.statistics[s.name]
        assert f"eval/{s.log_key}" in HPARAM_METRICS
    assert [k for k in record if k.startswith("R_")] == [s.log_key for s in STATISTICS]


def test_every_statistic_is_in_worst_case(grid):
    result = WorstCase.from_grid(grid, step=100)
    record = result.as_dict()
    json.dumps(record)  # JSON-ready
    for s in STATISTICS:
        assert result.statistics[s.name] == record[s.name] == grid.statistics()[s.name]
    assert (result.worst, result.average, result.reference) == (
        grid.worst, grid.average, grid.reference,
    )  # fmt: skip
    assert list(record)[:5] == ["scenario", *NAMES, "worst_omega"][:5]


def test_every_statistic_is_in_the_tables_and_the_terminal(grid):
    point = point_of(grid)
    row = {"scenario": SCENARIO, "algorithm": "m2td3", "seeds": 1}
    for s in STATISTICS:
        row[s.name], row[f"{s.name}_se"] = point.statistics[s.name], float("nan")
    header = markdown_table([row]).splitlines()[0]
    csv_header = csv_table([row]).splitlines()[0].split(",")
    console = Console(record=True, width=200)
    console.print(results_table("results", [row]))
    shown = console.export_text()
    line = statistics_text(point.statistics, point.worst_omega)
    for s in STATISTICS:
        assert f"| {s.label} |" in header
        assert s.name in csv_header and f"{s.name}_se" in csv_header
        assert s.name in PER_SEED_FIELDS
        assert s.definition in DEFINITIONS
        assert s.label in shown
        assert s.text(point.statistics[s.name]) in line
    assert line.startswith(f"R_worst {grid.worst:.1f} at ω = {list(point.worst_omega)}, ")
