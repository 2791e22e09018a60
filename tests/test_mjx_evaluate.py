"""``m2td3 evaluate RUN --backend mjx`` (and ``Run.evaluate(backend="mjx")``): a run's checkpoints
on MJX physics, with results apart from the native ones (``evaluation-mjx/``), marked with their
backend in the summary, TensorBoard and the report, never in a native row."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder
from m2td3.run_folder.config import TrainConfig
from m2td3.run_folder.grid import GridEvaluation
from m2td3.training.loop import train
from tests.helpers import run_cli

# A training and two jitted grid evaluations (about a minute): make test-long and CI.
pytestmark = pytest.mark.long

@pytest.fixture(scope="module")
def ip_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "ip"
    config = TrainConfig.create(
        "InvertedPendulum-1", "m2td3", steps=400, checkpoint_interval=200, log_interval=100,
        overrides={"start_steps": 150, "hidden": (16, 16)},
    )  # fmt: skip
    train(config, run)
    return run


def test_mjx_results_live_apart_and_agree_with_native_on_inverted_pendulum(
    ip_run, capsys, monkeypatch
):
    args = ["evaluate", str(ip_run), "--points", "3", "--episodes", "2", "--no-progress"]
    code, _, err = run_cli([*args, "--workers", "1"], capsys, monkeypatch)
    assert code == 0, err
    code, out, err = run_cli([*args, "--backend", "mjx"], capsys, monkeypatch)
    assert code == 0, err
    assert "on the mjx backend" in out
    folder = RunFolder(ip_run)
    native = GridEvaluation.load(folder.grid(400))
    mjx = GridEvaluation.load(folder.on_backend("mjx").grid(400))
    assert folder.on_backend("mjx").evaluation == ip_run / "evaluation-mjx"
    assert "backend" not in native.meta and mjx.meta["backend"] == "mjx"
    # IP's reward is 1 a step: the same episodes to float32 error (docs/scenarios.md)
    assert np.array_equal(mjx.omegas, native.omegas)
    assert np.allclose(mjx.returns, native.returns, rtol=0, atol=1e-3)
    summary = json.loads(folder.on_backend("mjx").evaluation_summary.read_text())
    assert summary["last"]["backend"] == "mjx"
    assert "backend" not in json.loads(folder.evaluation_summary.read_text())["last"]
    tensorboard = sorted(p.name for p in folder.tensorboard.glob("*.evaluation*"))
    assert len(tensorboard) == 2 and tensorboard[0].endswith(".evaluation") != tensorboard[
        1
    ].endswith(".evaluation")
    # the cached mjx grid answers a second call (nothing recomputed: the file is unchanged)
    before = folder.on_backend("mjx").grid(400).with_suffix(".npz").stat().st_mtime_ns
    worst = m2td3.Run(ip_run).evaluate(points=3, episodes=2, backend="mjx")
    assert worst.worst == pytest.approx(mjx.worst)
    assert folder.on_backend("mjx").grid(400).with_suffix(".npz").stat().st_mtime_ns == before

    # two rows in the report: the native one and the mjx one, never averaged together
    code, _, err = run_cli(
        ["report", str(ip_run), "--include-unfinished", "--out", str(ip_run / "report")],
        capsys, monkeypatch,
    )  # fmt: skip
    assert code == 0, err
    table = (ip_run / "report" / "table.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| InvertedPendulum-1 | m2td3")]
    assert len(rows) == 2, table
    assert sum("mjx backend" in row for row in rows) == 1


def test_what_mjx_cannot_run_is_refused_in_one_line(ip_run, capsys, monkeypatch):
    base = ["evaluate", str(ip_run), "--points", "2", "--episodes", "1", "--backend"]
    for extra, match in (
        (["mjx", "--search"], "--search"),
        (["mjx", "--adaptive"], "--adaptive"),
        (["warp"], "native or mjx"),
    ):
        code, _, err = run_cli([*base, *extra], capsys, monkeypatch)
        assert code != 0 and match in err, err
        assert len(err.strip().splitlines()) == 1, err
    with pytest.raises(M2TD3Error, match="native"):
        m2td3.Run(ip_run).evaluate(points=2, episodes=1, backend="warp")
    policy = ["evaluate", "--policy", "m2td3:train", "--scenario", "InvertedPendulum-1"]
    code, _, err = run_cli([*policy, "--backend", "mjx"], capsys, monkeypatch)
    assert code != 0 and "native" in err and len(err.strip().splitlines()) == 1, err
