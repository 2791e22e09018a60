"""Seeds that cannot lie (issue 31, item 1): two train seeds of one report row whose grids hold
the same per-episode returns (a factory that takes ``train_seed`` and ignores it) are named in a
warning of the report, its table.md and the command line; seeds with their own models are not."""

from __future__ import annotations

from pathlib import Path

from helpers import run_cli

from m2td3.reporting.report import write_report
from m2td3.run_folder.request import EvaluationRequest
from m2td3.workflows.external import evaluate_spec

POLICIES = """
import numpy as np


def ignores_seed(train_seed: int = 0):
    return lambda obs: np.zeros((len(obs), 1), np.float32)


def own_model(train_seed: int = 0):
    gain = 0.1 * (train_seed + 1)
    return lambda obs: np.clip(gain * obs[:, 1:2], -3, 3).astype(np.float32)
"""


def evaluated(tmp_path: Path, attr: str) -> Path:
    module = tmp_path / "policies.py"
    module.write_text(POLICIES)
    for train_seed in (0, 1):
        evaluate_spec(
            f"{module}:{attr}", "InvertedPendulum-1",
            EvaluationRequest.build(points=2, episodes=1, workers=1),
            tmp_path / attr / f"s{train_seed}", attr, train_seed=train_seed,
        )  # fmt: skip
    return tmp_path / attr


def test_identical_returns_of_two_train_seeds_are_a_warning(tmp_path, capsys, monkeypatch):
    folder = evaluated(tmp_path, "ignores_seed")
    result = write_report([folder], tmp_path / "report")
    [warning] = result["warnings"]
    assert warning.startswith("warning: ignores_seed") and "on InvertedPendulum-1" in warning
    assert "train seeds 0 and 1 have" in warning
    assert "identical per-episode returns" in warning
    assert warning in (tmp_path / "report" / "table.md").read_text()
    code, out, _ = run_cli(["report", str(folder), "--out", str(tmp_path / "cli")], capsys,
                           monkeypatch)  # fmt: skip
    assert code == 0 and "train seeds 0 and 1 have identical" in out.replace("\n", " ")


def test_seeds_with_their_own_models_give_no_warning(tmp_path):
    result = write_report([evaluated(tmp_path, "own_model")], tmp_path / "report")
    assert result["warnings"] == [] and len(result["rows"]) == 1
    assert result["rows"][0]["seeds"] == 2


# -- issue 43, case 18: hashes decide where they exist; "identical returns" where they do not ---
def _trained_pair(tmp_path: Path, hashes: tuple[str, str]):
    """Two trained runs of one row (train seeds 0 and 1) with the same per-episode returns on
    the grid (actors that saturate: every episode alike), their checkpoints' SHA-256 as
    recorded by their evaluations."""
    import numpy as np

    from m2td3.reporting.tables import RunRecord, configuration_label
    from m2td3.run_folder import RunFolder, TrainConfig
    from m2td3.run_folder.grid import GridEvaluation
    from m2td3.run_folder.summary import CurvePoint, EvaluationSummary
    from m2td3.scenarios import get_scenario

    scenario = "InvertedPendulum-1"
    omegas = get_scenario(scenario).uncertainty_set.grid(2)
    returns = np.full((2, 1), 1000.0)  # every episode reaches the step limit
    records = []
    for seed, digest in enumerate(hashes):
        run = RunFolder(tmp_path / f"s{seed}")
        grid = GridEvaluation(scenario, omegas, returns, np.ones_like(returns),
                              np.array([1000.0]), np.ones(1), 2, 0)  # fmt: skip
        grid.save(run.grid(300))
        point = CurvePoint(300, grid.statistics(), tuple(omegas[0]), scenario, digest, 2, 1,
                           0)  # fmt: skip
        summary = EvaluationSummary(scenario, "m2td3", seed, "paper", (point,), point)
        config = TrainConfig.create(scenario, "m2td3", seed=seed, steps=300)
        label = configuration_label(config, point)
        records.append(RunRecord(run, scenario, "m2td3", seed, summary, label, config))
    return records


def test_two_seeds_trained_apart_with_identical_returns_are_no_warning(tmp_path):
    from m2td3.reporting.tables import identical_seeds, pseudo_replications

    records = _trained_pair(tmp_path, ("a" * 64, "b" * 64))  # different checkpoints
    assert pseudo_replications(records) == [] and identical_seeds(records) == []


def test_two_seeds_from_one_checkpoint_are_named_as_one_policy(tmp_path):
    from m2td3.reporting.tables import pseudo_replications

    [found] = pseudo_replications(_trained_pair(tmp_path, ("c" * 64, "c" * 64)))
    assert found.same_policy and found.seeds == (0, 1)
    assert "same checkpoint (SHA-256 cccccccccccc" in found.line()


def test_identical_returns_without_hashes_are_not_called_the_same_policy(tmp_path):
    result = write_report([evaluated(tmp_path, "ignores_seed")], tmp_path / "report")
    [warning] = result["warnings"]
    assert "the same policy evaluated twice" not in warning and "identical" in warning
    assert "no checkpoint hash tells whether they are one policy" in warning


# -- issue 41, item 7: the warning in table.csv and the statistics, not only table.md -----------
def test_the_warning_is_in_table_csv_and_the_statistics(tmp_path):
    import csv

    folder = evaluated(tmp_path, "ignores_seed")
    result = write_report([folder], tmp_path / "report", stats="rliable", reps=100)
    [row] = list(csv.DictReader((tmp_path / "report" / "table.csv").open()))
    assert row["warning"] == "InvertedPendulum-1: seeds 0, 1: identical returns"
    stats_md = (tmp_path / "report" / "stats.md").read_text()
    assert result["warnings"][0] in stats_md and "resamples them as independent runs" in stats_md
    stats = list(csv.DictReader((tmp_path / "report" / "stats.csv").open()))
    assert stats and all(r["warning"] == row["warning"] for r in stats)
    # seeds with their own models: the column is there, empty
    clean = write_report([evaluated(tmp_path, "own_model")], tmp_path / "clean")
    [own] = list(csv.DictReader((tmp_path / "clean" / "table.csv").open()))
    assert clean["warnings"] == [] and own["warning"] == ""
