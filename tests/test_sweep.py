"""Sweeps: preset expansion, idempotence, resume of an interrupted job, retries and failures."""

from __future__ import annotations

from pathlib import Path

import pytest

from m2td3.errors import M2TD3Error
from m2td3.run_folder import ReportFolder, RunFolder, TrainConfig, read_json, run_name
from m2td3.run_folder.config import parse_seeds
from m2td3.run_folder.request import EvaluationRequest
from m2td3.training.loop import train
from m2td3.workflows.sweep import expand, preset_jobs, run_sweep


def test_preset_expansion_has_the_right_jobs_and_budgets():
    table1 = preset_jobs("table1")
    assert len(table1) == 19 * 6 * 10
    budgets = {(j.scenario, j.steps) for j in table1}
    assert ("Hopper-1", 2_000_000) in budgets and ("Hopper-2", 4_000_000) in budgets
    assert ("Walker-3", 5_000_000) in budgets
    # Seed Table 1's methods, written out here (not read from the PRESETS dict under test).
    seed_table1 = {"m2td3", "soft-m2td3", "dr", "m2ddpg", "m3ddpg", "rarl-ddpg"}
    assert {j.algorithm for j in table1} == seed_table1
    table9 = preset_jobs("table9", scale=0.01)
    assert len(table9) == 5 * 7 * 5
    assert all(j.steps == 20_000 and j.adversary_steps == 20_000 for j in table9)
    assert dict(table9[0].overrides)["start_steps"] == "1000"
    assert preset_jobs("table7")[0].algorithm == "td3"
    # full budgets keep the scenario's interval (20 checkpoints); a scaled job has 10, not 1
    assert {j.interval for j in table1 if j.scenario == "Hopper-2"} == {200_000}
    scaled = preset_jobs("table1", scale=0.01)
    assert {j.steps // j.interval for j in scaled} == {10} and {j.checkpoints for j in scaled} == {
        10
    }
    hopper = next(j for j in scaled if j.scenario == "Hopper-2")
    assert hopper.interval == 4000 and hopper.config().checkpoint_interval == 4000
    train_spec = hopper.specs(Path("nowhere"))[0]
    assert train_spec["settings"]["checkpoint_interval"] == 4000
    with pytest.raises(M2TD3Error, match="unknown sweep preset 'table2'; choose one of: table1"):
        preset_jobs("table2")
    with pytest.raises(M2TD3Error, match=r"scale must lie in \(0, 1\]"):
        expand(["td3"], ["Hopper-1"], [0], scale=2.0)
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    with pytest.raises(M2TD3Error, match="--seeds takes the form 0-9, 0,3,5 or 0-2,7"):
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


@pytest.mark.long
def test_sweep_runs_resumes_skips_and_reports(tmp_path):
    jobs = _jobs()
    assert jobs[0].steps == 1000
    assert [j.name for j in jobs] == [run_name("InvertedPendulum-1", "dr", s) for s in (0, 1)]
    runs = [RunFolder(tmp_path / j.name) for j in jobs]
    # seed 1 was interrupted mid-run: its folder holds a partial, resumable run
    config = TrainConfig.create(
        "InvertedPendulum-1",
        "dr",
        seed=1,
        steps=1000,
        checkpoint_interval=100,  # the scaled job's: 10 checkpoints
        overrides={"start_steps": 100, "hidden": (8, 8)},
    )
    assert config == jobs[1].config()
    train(config, runs[1].root, stop_after=600)
    result = run_sweep(jobs, tmp_path, workers=2, retries=0)
    assert [s.status for s in result.statuses] == ["done", "done"]
    assert read_json(runs[1].summary)["steps"] == 1000
    for run in runs:  # a learning curve: every one of the 10 checkpoints evaluated
        assert run.policy_steps() == list(range(100, 1001, 100))
        curve = read_json(run.evaluation_summary)["checkpoints"]
        assert [c["step"] for c in curve] == list(range(100, 1001, 100))
    assert ReportFolder(tmp_path / "report").table_md.exists()  # the sweep's report
    stamp = runs[0].evaluation_summary.stat().st_mtime_ns
    again = run_sweep(jobs, tmp_path, workers=2, retries=0)
    assert [s.status for s in again.statuses] == ["skipped", "skipped"]
    assert runs[0].evaluation_summary.stat().st_mtime_ns == stamp
    recorded = read_json(tmp_path / "sweep.json")["jobs"]
    assert [j["status"] for j in recorded] == ["skipped", "skipped"]


def test_a_bad_job_is_refused_before_any_job_starts(tmp_path):
    bad = expand(["dr"], ["InvertedPendulum-1"], [0], scale=0.0005, overrides={"batch_size": "0"})
    name = run_name("InvertedPendulum-1", "dr", 0)
    with pytest.raises(M2TD3Error, match=f"job {name}: hyperparameter batch_size must be >= 1"):
        run_sweep(_jobs() + bad, tmp_path, retries=1)
    assert list(tmp_path.iterdir()) == []  # nothing was started


def test_failing_jobs_are_retried_then_reported(tmp_path):
    (job,) = _jobs()[:1]
    blocked = tmp_path / job.name  # a folder that holds no run: training refuses it each time
    blocked.mkdir()
    (blocked / "notes.txt").write_text("not a run")
    result = run_sweep([job], tmp_path, retries=1)
    status = result.statuses[0]
    assert status.status == "failed" and status.attempts == 2
    assert "is not empty and holds no run" in status.error
    assert not RunFolder(blocked).is_run() and (blocked / "notes.txt").read_text() == "not a run"


@pytest.mark.long
def test_ray_backend_end_to_end_on_a_local_instance(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        jobs = _jobs()[:1]
        result = run_sweep(jobs, tmp_path, retries=0, backend="ray")
        assert [s.status for s in result.statuses] == ["done"]
        assert RunFolder(tmp_path / jobs[0].name).evaluated()
        assert run_sweep(jobs, tmp_path, backend="ray").statuses[0].status == "skipped"
    finally:
        ray.shutdown()
    with pytest.raises(M2TD3Error, match="unknown backend 'slurm'; choose local or ray"):
        run_sweep(jobs, tmp_path, backend="slurm")


def test_a_job_is_done_only_with_its_own_configuration_and_evaluation_settings(tmp_path):
    from m2td3.evaluation.runs import evaluate_run

    def job(scale, episodes):
        args = (["dr"], ["InvertedPendulum-1"], [0])
        return expand(*args, scale=scale, episodes=episodes, overrides={"hidden": "8,8"})[0]

    short = job(0.0005, 1)
    assert short.steps == 1000
    train(short.config(), tmp_path / short.name)
    evaluate_run(
        tmp_path / short.name,
        EvaluationRequest.build(checkpoints="all", points=10, episodes=1, workers=1),
    )
    assert short.done(tmp_path)
    longer = job(0.001, 3)  # 2,000 steps asked: the 1,000-step result is not this job's
    assert longer.steps == 2000 and not longer.done(tmp_path)
    with pytest.raises(M2TD3Error, match=r"differs from the job in steps 1000 \(asked 2000\)"):
        run_sweep([longer], tmp_path)
    assert not job(0.0005, 3).done(tmp_path)  # same run, other evaluation settings: re-evaluated


def test_a_force_job_is_done_only_with_its_attack_settings(tmp_path):
    from m2td3.run_folder import write_json

    [job] = expand(["td3"], ["HopperAdv"], [0], scale=0.01, episodes=10)
    run = RunFolder(tmp_path / job.name)
    write_json(run.config, job.config().to_json())
    write_json(run.summary, {"steps": job.steps, "episodes": 1, "last_episode_returns": []})
    attack = {"checkpoint": job.steps, "attack_steps": job.adversary_steps, "episodes": 10}
    write_json(run.adversarial_summary, {**attack, "reference": 1.0, "worst": 0.0})
    assert job.done(tmp_path)
    [other] = expand(["td3"], ["HopperAdv"], [0], scale=0.01, episodes=5)
    assert not other.done(tmp_path)


def test_a_sweep_can_evaluate_checkpoints_as_they_appear(tmp_path):
    from m2td3.workflows.sweep import group_jobs, validate_jobs

    args = (["dr"], ["InvertedPendulum-1"], [0, 1])
    jobs = expand(*args, scale=0.0005, episodes=2, evaluate_every=1000)
    [train_spec, evaluate_spec] = jobs[0].specs(tmp_path)
    assert train_spec["kind"] == "train" and "scenario" in train_spec["settings"]
    given = train_spec["settings"]
    flags = [given["evaluate_every"], given["eval_points"], given["eval_episodes"]]
    assert flags == [1000, 10, 2]
    # the evaluation step reuses those results
    assert evaluate_spec["kind"] == "evaluate" and "evaluate_every" not in evaluate_spec
    assert [len(g) for g in group_jobs(jobs, 4)] == [1, 1]  # one seed per training process
    validate_jobs(jobs)
    with pytest.raises(M2TD3Error, match="must be a multiple of its checkpoint interval 100"):
        validate_jobs(expand(*args, scale=0.0005, evaluate_every=150))
