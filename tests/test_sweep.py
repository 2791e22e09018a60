"""Sweeps: preset expansion, idempotence, resume of an interrupted job, retries and failures."""

from __future__ import annotations

import json

import pytest

from m2td3.errors import M2TD3Error
from m2td3.experiments.sweep import PRESETS, expand, parse_seeds, preset_jobs, run_sweep
from m2td3.run_folder import TrainConfig
from m2td3.training.loop import train


def test_preset_expansion_has_the_right_jobs_and_budgets():
    table1 = preset_jobs("table1")
    assert len(table1) == 19 * 6 * 10
    budgets = {(j.scenario, j.steps) for j in table1}
    assert ("Hopper-1", 2_000_000) in budgets and ("Hopper-2", 4_000_000) in budgets
    assert ("Walker-3", 5_000_000) in budgets
    assert {j.algorithm for j in table1} == set(PRESETS["table1"]["algorithms"])
    table9 = preset_jobs("table9", scale=0.01)
    assert len(table9) == 5 * 7 * 5
    assert all(j.steps == 20_000 and j.adversary_steps == 20_000 for j in table9)
    assert dict(table9[0].overrides)["start_steps"] == "1000"
    assert preset_jobs("table7")[0].algorithm == "td3"
    with pytest.raises(M2TD3Error, match="unknown sweep preset 'table2'; choose one of: table1"):
        preset_jobs("table2")
    with pytest.raises(M2TD3Error, match=r"scale must lie in \(0, 1\]"):
        expand(["td3"], ["Hopper-1"], [0], scale=2.0)
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    with pytest.raises(M2TD3Error, match="seeds take the form"):
        parse_seeds("a-b")


def _jobs():
    return expand(
        ["dr"],
        ["InvertedPendulum-1"],
        [0, 1],
        scale=0.0005,
        episodes=1,
        overrides={"hidden": "8,8"},
    )


def test_sweep_runs_resumes_skips_and_reports(tmp_path):
    jobs = _jobs()
    assert jobs[0].steps == 1000
    # seed 1 was interrupted mid-run: its folder holds a partial, resumable run
    config = TrainConfig.create(
        "InvertedPendulum-1",
        "dr",
        seed=1,
        steps=1000,
        overrides={"start_steps": 100, "hidden": (8, 8)},
    )
    train(config, tmp_path / jobs[1].name, stop_after=600)
    result = run_sweep(jobs, tmp_path, workers=2, retries=0)
    assert [s.status for s in result.statuses] == ["done", "done"]
    assert json.loads((tmp_path / jobs[1].name / "summary.json").read_text())["steps"] == 1000
    assert (tmp_path / "report" / "table.md").exists()
    stamp = (tmp_path / jobs[0].name / "evaluation" / "summary.json").stat().st_mtime_ns
    again = run_sweep(jobs, tmp_path, workers=2, retries=0)
    assert [s.status for s in again.statuses] == ["skipped", "skipped"]
    assert (tmp_path / jobs[0].name / "evaluation" / "summary.json").stat().st_mtime_ns == stamp
    recorded = json.loads((tmp_path / "sweep.json").read_text())["jobs"]
    assert [j["status"] for j in recorded] == ["skipped", "skipped"]


def test_failing_jobs_are_retried_then_reported(tmp_path):
    bad = expand(["dr"], ["InvertedPendulum-1"], [0], scale=0.0005, overrides={"batch_size": "0"})
    result = run_sweep(bad, tmp_path, retries=1)
    status = result.statuses[0]
    assert status.status == "failed" and status.attempts == 2
    assert "batch_size must be >= 1" in status.error


def test_ray_backend_end_to_end_on_a_local_instance(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        jobs = _jobs()[:1]
        result = run_sweep(jobs, tmp_path, retries=0, backend="ray")
        assert [s.status for s in result.statuses] == ["done"]
        assert (tmp_path / jobs[0].name / "evaluation" / "summary.json").exists()
        assert run_sweep(jobs, tmp_path, backend="ray").statuses[0].status == "skipped"
    finally:
        ray.shutdown()
    with pytest.raises(M2TD3Error, match="unknown backend 'slurm'; choose local or ray"):
        run_sweep(jobs, tmp_path, backend="slurm")
