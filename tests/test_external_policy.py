"""`m2td3 evaluate --policy MODULE:ATTR`: any policy function's worst case, beside trained runs."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import run_cli

from m2td3.evaluation.grid import evaluate_policy
from m2td3.reporting.report import write_report
from m2td3.run_folder import RunFolder

POLICIES = """
import numpy as np

def make_zero():  # a factory: called once, returns act
    return lambda obs: np.zeros((len(obs), 1))

def push(obs):  # an act function itself
    return np.full((len(obs), 1), 0.5)

def wrong_shape(obs):
    return np.zeros((len(obs), 3))

def not_finite(obs):
    return np.full((len(obs), 1), np.nan)
"""


@pytest.fixture
def policies(tmp_path):
    path = tmp_path / "policies.py"
    path.write_text(POLICIES)
    return path


def _evaluate(policies, attr, out, capsys, monkeypatch, *extra):
    args = ["evaluate", "--policy", f"{policies}:{attr}", "--scenario", "InvertedPendulum-1",
            "--points", "2", "--episodes", "2", "--workers", "1", "--out", str(out),
            "--no-progress", *extra]  # fmt: skip
    return run_cli(args, capsys, monkeypatch)


def test_a_file_policy_is_evaluated_like_a_run_and_reported_under_its_label(
    policies, tmp_path, capsys, monkeypatch
):
    code, out, err = _evaluate(policies, "make_zero", tmp_path / "zero", capsys, monkeypatch,
                               "--label", "zero-policy")  # fmt: skip
    assert code == 0, err
    direct = evaluate_policy(lambda obs: np.zeros((len(obs), 1)), "InvertedPendulum-1", 2, 2)
    assert f"R_worst {direct.worst:.1f}" in out and "zero-policy on InvertedPendulum-1" in out
    run = RunFolder(tmp_path / "zero")
    assert run.is_external() and run.grid(0).with_suffix(".npz").exists()
    code, _, err = _evaluate(policies, "push", tmp_path / "push", capsys, monkeypatch)
    assert code == 0, err
    rows = write_report([tmp_path], tmp_path / "report")["rows"]
    labels = {row["algorithm"]: row for row in rows}
    assert set(labels) == {
        "zero-policy, eval 2 pts × 2 ep, eval seed 0",
        "push, eval 2 pts × 2 ep, eval seed 0",
    }
    assert labels["zero-policy, eval 2 pts × 2 ep, eval seed 0"]["worst"] == pytest.approx(
        direct.worst
    )


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_such_module_xyz:act", "cannot import module 'no_such_module_xyz'"),
        ("{file}:missing", "has no attribute 'missing'"),
        ("{file}:wrong_shape", "returned actions of shape (2, 3); expected (2, 1)"),
        ("{file}:not_finite", "returned a non-finite action"),
        ("{file}", "--policy takes MODULE:ATTR"),
        ("/nowhere/p.py:act", "no such file"),
    ],
)
def test_bad_policies_are_one_line_each(spec, message, policies, tmp_path, capsys, monkeypatch):
    args = ["evaluate", "--policy", spec.format(file=policies), "--scenario",
            "InvertedPendulum-1", "--out", str(tmp_path / "o"), "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err.strip().count("\n") == 0 and message in err, err
    assert not (tmp_path / "o").exists()
