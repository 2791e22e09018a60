"""Sweeps: algorithms × scenarios × seeds as idempotent jobs (train, evaluate, report).

A job's run folder is ``ROOT/<scenario>__<algorithm>__s<seed>``. A finished job (its evaluation
summary exists) is skipped; an interrupted one resumes from its last state (``train --resume``
and the evaluation's own skipping); a failing one is retried ``retries`` times, then reported with
the end of its error output. Each job runs as its own process (``python -m m2td3.cli``, one thread),
``workers`` at a time; the sweep's report is rewritten after every finished job, and
``ROOT/sweep.json`` records every job's status, so a sweep can be stopped and restarted at any
moment with nothing lost or redone.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, run_name, write_json
from m2td3.scenarios import FORCE_SCENARIOS, SCENARIOS, ForceScenario, get_scenario

#: The seed's experiments: which methods on which scenarios, how many seeds.
PRESETS: dict[str, dict[str, Any]] = {
    "table1": {  # worst-case table over all 19 scenarios (seed Table 1)
        "algorithms": ["m2td3", "soft-m2td3", "dr", "m2ddpg", "m3ddpg", "rarl-ddpg"],
        "scenarios": list(SCENARIOS),
        "seeds": list(range(10)),
    },
    "table7": {"algorithms": ["td3"], "scenarios": list(SCENARIOS), "seeds": list(range(10))},
    "table8": {"algorithms": ["rarl-trpo"], "scenarios": list(SCENARIOS), "seeds": list(range(10))},
    "table9": {  # the adversarial external-force setting (seed Table 9)
        "algorithms": ["td3", "dr", "m2td3-adv", "m2ddpg-adv", "m3ddpg", "rarl-td3", "rarl-trpo"],
        "scenarios": list(FORCE_SCENARIOS),
        "seeds": list(range(5)),
    },
}


@dataclass(frozen=True)
class Job:
    algorithm: str
    scenario: str
    seed: int
    steps: int
    overrides: tuple[tuple[str, str], ...] = ()
    adversary_steps: int = 0  # force setting: the attack budget (0: grid evaluation)
    episodes: int = 30

    @property
    def name(self) -> str:
        return run_name(self.scenario, self.algorithm, self.seed)

    def done(self, root: Path) -> bool:
        run = RunFolder(root / self.name)
        summary = run.adversarial_summary if self.adversary_steps else run.evaluation_summary
        return summary.exists()

    def commands(self, root: Path) -> list[list[str]]:
        run = RunFolder(root / self.name)
        folder = run.root
        if run.finished():
            train: list[str] = []
        elif run.is_run():
            train = ["train", "--resume", str(folder)]
        else:
            train = [
                "train",
                "--scenario",
                self.scenario,
                "--algorithm",
                self.algorithm,
                "--seed",
                str(self.seed),
                "--steps",
                str(self.steps),
                "--run-dir",
                str(folder),
            ]
            for key, value in self.overrides:
                train += ["--set", f"{key}={value}"]
        if self.adversary_steps:
            evaluate = [
                "evaluate",
                str(folder),
                "--adversary",
                "--adversary-steps",
                str(self.adversary_steps),
                "--record-every",
                str(max(self.adversary_steps // 20, 1)),
                "--episodes",
                str(self.episodes),
            ]
        else:
            evaluate = [
                "evaluate",
                str(folder),
                "--checkpoints",
                "all",
                "--episodes",
                str(self.episodes),
                "--workers",
                "1",
            ]
        return [[*c, "--no-progress"] for c in (train, evaluate) if c]


def expand(
    algorithms: list[str],
    scenarios: list[str],
    seeds: list[int],
    scale: float = 1.0,
    overrides: dict[str, str] | None = None,
    episodes: int = 30,
) -> list[Job]:
    """Jobs of the Cartesian product with the paper's budgets × ``scale`` (a quick look: 0.01).
    The warm-up T_rand scales with the budget too."""
    if not 0 < scale <= 1:
        raise M2TD3Error(f"scale must lie in (0, 1], got {scale}")
    jobs = []
    for scenario in scenarios:
        info = get_scenario(scenario)
        steps = max(int(info.budget_steps * scale), 1000)
        extra = {
            **({"start_steps": str(max(int(100_000 * scale), 100))} if scale < 1 else {}),
            **(overrides or {}),
        }
        force = isinstance(info, ForceScenario)
        for algorithm in algorithms:
            for seed in seeds:
                jobs.append(
                    Job(
                        algorithm,
                        info.name,
                        int(seed),
                        steps,
                        tuple(sorted(extra.items())),
                        steps if force else 0,
                        episodes,
                    )
                )
    return jobs


def preset_jobs(preset: str, scale: float = 1.0, episodes: int = 30) -> list[Job]:
    if preset not in PRESETS:
        raise M2TD3Error(f"unknown sweep preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    table = PRESETS[preset]
    return expand(table["algorithms"], table["scenarios"], table["seeds"], scale, episodes=episodes)


@dataclass
class JobStatus:
    job: dict[str, Any]
    status: str = "pending"  # pending | running | done | failed | skipped
    attempts: int = 0
    error: str = ""
    seconds: float = 0.0


@dataclass
class SweepResult:
    statuses: list[JobStatus] = field(default_factory=list)
    started: float = field(default_factory=time.time)

    def count(self, status: str) -> int:
        return sum(s.status == status for s in self.statuses)


def _run_job(job: Job, root: Path, retries: int, status: JobStatus) -> JobStatus:
    status.status = "running"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}
    started = time.time()
    while status.attempts <= retries:
        status.attempts += 1
        failed = None
        for command in job.commands(root):
            out = subprocess.run(
                [sys.executable, "-m", "m2td3.cli", *command],
                env=env,
                capture_output=True,
                text=True,
            )
            if out.returncode != 0:
                failed = (out.stderr or out.stdout).strip().splitlines()[-5:]
                break
        if failed is None and job.done(root):
            status.status, status.error = "done", ""
            break
        status.status, status.error = "failed", "\n".join(failed or ["no summary written"])
    status.seconds = time.time() - started
    return status


def _run_job_remote(job: Job, root: str, retries: int) -> JobStatus:
    """The Ray task: the same job, on whichever node runs it (run folders on shared storage)."""
    return _run_job(job, Path(root), retries, JobStatus(asdict(job)))


def run_sweep(
    jobs: list[Job],
    root: Path,
    workers: int = 1,
    retries: int = 1,
    on_update: Callable[[SweepResult], None] | None = None,
    backend: str = "local",
    address: str | None = None,
    cpus_per_job: float = 1.0,
    gpus_per_job: float = 0.0,
) -> SweepResult:
    """Run every job not yet done; returns the status of each.

    ``backend="local"``: ``workers`` jobs at a time on this machine. ``backend="ray"``: one Ray
    task per job with ``cpus_per_job`` / ``gpus_per_job`` resources, on the cluster at
    ``address`` (``"auto"``: the running one; None: a local instance started here)."""
    if backend not in ("local", "ray"):
        raise M2TD3Error(f"unknown backend {backend!r}; choose local or ray")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    result = SweepResult(
        [JobStatus(asdict(j), "skipped" if j.done(root) else "pending") for j in jobs]
    )
    index = {j.name: i for i, j in enumerate(jobs)}

    def save() -> None:
        write_json(root / "sweep.json", {"jobs": [asdict(s) for s in result.statuses]})
        if on_update:
            on_update(result)

    save()
    pending = [j for j in jobs if result.statuses[index[j.name]].status == "pending"]
    if backend == "ray" and pending:
        import ray

        if not ray.is_initialized():
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        task = ray.remote(num_cpus=cpus_per_job, num_gpus=gpus_per_job)(_run_job_remote)
        refs = {task.remote(job, str(root.resolve()), retries): job for job in pending}
        for job in pending:
            result.statuses[index[job.name]].status = "running"
        save()
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            job = refs.pop(ready[0])
            result.statuses[index[job.name]] = ray.get(ready[0])
            _report(root)
            save()
        return result
    with ThreadPoolExecutor(max(1, workers)) as pool:
        futures = [
            pool.submit(_run_job, job, root, retries, result.statuses[index[job.name]])
            for job in pending
        ]
        for future in as_completed(futures):
            future.result()
            _report(root)
            save()
    if not pending:
        _report(root)
    return result


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or a mix: ``"0-2,7"``."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            low, _, high = part.partition("-")
            seeds += list(range(int(low), int(high or low) + 1))
    except ValueError:
        raise M2TD3Error(f"seeds take the form 0-9 or 0,3,5; got {text!r}") from None
    return seeds


def progress_line(result: SweepResult, workers: int) -> str:
    done = [s for s in result.statuses if s.status == "done"]
    total = len(result.statuses)
    finished = len(done) + result.count("skipped") + result.count("failed")
    line = (
        f"jobs: {result.count('done')} done, {result.count('skipped')} skipped, "
        f"{result.count('running')} running, {result.count('failed')} failed, "
        f"{result.count('pending')} pending of {total}"
    )
    if done:
        mean = sum(s.seconds for s in done) / len(done)
        left = (total - finished) * mean / max(workers, 1)
        steps = sum(s.job["steps"] for s in done)
        rate = steps / max(time.time() - result.started, 1e-9)
        line += f"; {rate:,.0f} env-steps/s over the sweep; ~{left / 60:.0f} min left"
    return line


def _report(root: Path) -> None:
    from m2td3.reporting.report import write_report

    with contextlib.suppress(M2TD3Error):  # nothing evaluated yet
        write_report([root], root / "report")
