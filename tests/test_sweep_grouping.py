"""Sweeps with several seeds per process: grouping, per-seed folders as if trained alone, and
the plan printed before any work."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from m2td3.experiments.sweep import expand, group_jobs, plan, run_sweep
from m2td3.run_folder import RunFolder, read_config, read_metrics


def test_jobs_group_by_configuration_in_chunks_of_k_and_on_policy_alone():
    jobs = expand(["td3", "rarl-trpo"], ["Hopper-1", "Walker-1"], [0, 1, 2, 3, 4], scale=0.01)
    groups = group_jobs(jobs, 2)
    td3_hopper = [g for g in groups if g[0].algorithm == "td3" and g[0].scenario == "Hopper-1"]
    assert [[j.seed for j in g] for g in td3_hopper] == [[0, 1], [2, 3], [4]]
    assert all(len(g) == 1 for g in groups if g[0].algorithm == "rarl-trpo")
    assert sorted(j.name for g in groups for j in g) == sorted(j.name for j in jobs)


def test_the_plan_counts_jobs_and_env_steps(tmp_path):
    jobs = expand(["td3"], ["InvertedPendulum-1"], [0, 1], scale=0.01, episodes=3)
    text = plan(jobs, tmp_path, workers=2, seeds_per_process=2)
    # 2 jobs × 20,000 training steps; 1 checkpoint × (10 grid points + reference) × 3 × 1000.
    assert "plan: 2 jobs (0 already done)" in text
    assert "40,000 training env-steps" in text and "up to 66,000 evaluation env-steps" in text


def test_a_grouped_sweep_gives_each_seed_its_own_resumable_folder(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    jobs = expand(["m2td3"], ["InvertedPendulum-1"], [0, 1], scale=0.01, episodes=1)
    jobs = [j.__class__(**{**j.__dict__, "steps": 1000}) for j in jobs]
    result = run_sweep(jobs, tmp_path, workers=1, retries=0, seeds_per_process=2)
    assert result.count("done") == 2, [s.error for s in result.statuses]
    for job in jobs:
        run = RunFolder(tmp_path / job.name)
        assert run.finished() and run.evaluated() and read_config(run).seed == job.seed
        assert read_metrics(run, "episode")
    rerun = run_sweep(jobs, tmp_path, workers=1, retries=0, seeds_per_process=2)
    assert rerun.count("skipped") == 2  # idempotent
    dry = subprocess.run(
        [sys.executable, "-m", "m2td3.cli", "sweep", "--algorithms", "m2td3", "--scenarios",
         "InvertedPendulum-1", "--seeds", "0-1", "--root", str(tmp_path / "new"), "--dry-run"],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert dry.returncode == 0 and "plan: 2 jobs" in dry.stdout
    assert not (tmp_path / "new").exists()


@pytest.mark.skipif(sys.platform != "linux", reason="CPU affinity is Linux-only")
def test_running_jobs_get_distinct_cores_and_their_processes_are_pinned():
    from m2td3.experiments.sweep import CorePool, _child_setup

    cores = sorted(os.sched_getaffinity(0))
    pool = CorePool(workers=len(cores))
    with pool.core() as first:
        if len(cores) > 1:
            with pool.core() as second:
                assert second != first
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
            preexec_fn=_child_setup(first),
            capture_output=True,
            text=True,
            check=True,
        )
        assert child.stdout.strip() == f"[{first}]"
    with pool.core() as again:  # returned to the pool
        assert again in cores
    assert CorePool(workers=len(cores) + 1).free is None  # more workers than cores: no pinning
