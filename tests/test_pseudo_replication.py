"""Seeds that cannot lie (issue 31, item 1): two train seeds of one report row whose grids hold
the same per-episode returns (a factory that takes ``train_seed`` and ignores it) are named in a
warning of the report, its table.md and the command line; seeds with their own models are not."""

from __future__ import annotations

from pathlib import Path

from helpers import run_cli

from m2td3.reporting.report import write_report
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
            f"{module}:{attr}", "InvertedPendulum-1", tmp_path / attr / f"s{train_seed}", attr,
            points=2, episodes=1, train_seed=train_seed, workers=1,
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
