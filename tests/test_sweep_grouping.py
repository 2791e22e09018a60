"""Sweeps with several seeds per process: grouping, per-seed folders as if trained alone, and
the plan printed before any work."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from m2td3.run_folder import RunFolder, read_config, read_metrics
from m2td3.workflows.sweep import expand, group_jobs, plan, run_sweep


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
    # 2 jobs × 20,000 training steps; 10 checkpoints × (10 grid points + reference) × 3 × 1000.
    assert "plan: 2 jobs (0 already done)" in text
    assert "40,000 training env-steps" in text and "up to 660,000 evaluation env-steps" in text
    # one worker: 40,000 / 304 + 660,000 / 37,255 seconds, in minutes, not "0.0 h"
    assert "about 2 min with 1 worker(s)" in plan(jobs, tmp_path, workers=1, seeds_per_process=2)


def test_durations_read_as_minutes_hours_or_days():
    from m2td3.evaluation.cost import describe_duration

    assert describe_duration(30) == "under a minute"
    assert describe_duration(90) == "about 2 min"
    assert describe_duration(2 * 3600) == "about 2.0 h"
    assert describe_duration(3 * 86400) == "about 3.0 days"


def test_a_dry_run_lists_the_first_jobs_and_counts_the_rest(tmp_path, capsys, monkeypatch):
    from helpers import run_cli

    args = ["sweep", "--algorithms", "td3,dr", "--scenarios", "InvertedPendulum-1,Hopper-1",
            "--seeds", "0-9", "--scale", "0.001", "--episodes", "2", "--root", str(tmp_path / "s"),
            "--dry-run"]  # fmt: skip
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    listed = [line.strip() for line in out.splitlines() if "__s" in line]
    assert len(listed) == 20 and "… and 20 more jobs" in out
    first = f"{tmp_path / 's'}/InvertedPendulum-1__td3__s0: 2,000 steps [start_steps=100], "
    assert (
        listed[0] == first + "a checkpoint every 200, evaluate 10 checkpoint(s) × 10 pts/dim × 2 ep"
    ), out
    assert "plan: 40 jobs" in out and " h with" not in out and not (tmp_path / "s").exists()


@pytest.mark.long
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
    from m2td3 import children
    from m2td3.workflows.sweep import CorePool

    cores = sorted(os.sched_getaffinity(0))
    pool = CorePool(workers=len(cores))
    with pool.core() as first:
        if len(cores) > 1:
            with pool.core() as second:
                assert second != first
        # a child pins itself as it starts (m2td3.children.as_child, before its module is
        # imported); an environment worker then waits for its setup line on stdin
        child = children.start(
            "m2td3.scenarios.worker", stdin=subprocess.PIPE, stdout=subprocess.PIPE, core=first
        )
        status = Path(f"/proc/{child.pid}/status")
        try:
            for _ in range(600):
                allowed = re.search(r"Cpus_allowed_list:\s*(\S+)", status.read_text()).group(1)
                if allowed == str(first):
                    break
                time.sleep(0.1)
            assert allowed == str(first)
        finally:
            children.end(child)
    with pool.core() as again:  # returned to the pool
        assert again in cores
    assert CorePool(workers=len(cores) + 1).free is None  # more workers than cores: no pinning


@pytest.mark.parametrize("episodes", [30, 5])
def test_the_readme_quotes_the_quick_looks_plan(episodes, monkeypatch):
    """README.md's estimate of `sweep --preset table1 --scale 0.01 --workers 2` is the tool's."""
    import re
    from pathlib import Path

    from m2td3.workflows.sweep import preset_jobs

    monkeypatch.setattr(os, "cpu_count", lambda: 2)  # the 2-core machine the README speaks of
    text = plan(preset_jobs("table1", 0.01, episodes), Path("nowhere"), 2, None)
    readme = " ".join(Path(__file__).parents[1].joinpath("README.md").read_text().split())
    estimate, adaptive_estimate = re.findall(r"about [\d.,]+ days", text)  # full, adaptive
    if episodes == 30:
        numbers = re.search(r"plan: ([\d,]+) jobs .*?, ([\d,]+) training .*? up to ([\d,]+) ", text)
        jobs, train_steps, eval_steps = numbers.groups()
        assert f"is {jobs} jobs" in readme and f"{train_steps} training env-steps" in readme
        assert f"up to {eval_steps} evaluation env-steps" in readme
        assert f"{estimate} with 2 worker(s)" in readme
        [adaptive_steps] = re.findall(r"--adaptive` instead: about ([\d,]+) evaluation", text)
        assert f"the full protocol {adaptive_estimate} ({adaptive_steps} evaluation" in readme
    else:
        assert f"`--episodes 5` makes it {estimate}" in readme


def test_the_top_level_help_names_every_command(capsys, monkeypatch):
    from helpers import run_cli

    from m2td3.cli import app

    code, out, _ = run_cli(["--help"], capsys, monkeypatch)
    summary = " ".join(out.split("╭")[0].split())  # the description, above the panels
    assert code == 0 and "sweep" in summary
    for command in app.registered_commands:
        assert (command.name or command.callback.__name__) in summary, summary
