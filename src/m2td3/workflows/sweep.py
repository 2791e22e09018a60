"""Sweeps: algorithms × scenarios × seeds as idempotent jobs (train, evaluate, report).

A job's run folder is ``ROOT/<scenario>__<algorithm>__s<seed>``. A finished job (its evaluation
summary exists) is skipped; an interrupted one resumes from its last state (``train --resume``
and the evaluation's own skipping); a failing one is retried ``retries`` times, then reported with
the end of its error output. Each step of a job (train, evaluate) runs as its own process, one
thread, given a job spec (``python -m m2td3.workflows.jobs SPEC``: the step's settings and
request, no command-line flags; docs/architecture.md, "Child jobs"), ``workers`` at a time;
the sweep's report is rewritten after every finished job, and ``ROOT/sweep.json`` records every
job's status, so a sweep can be stopped and restarted at any moment with nothing lost or redone.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import m2td3.children as children
from m2td3.errors import M2TD3Error
from m2td3.evaluation.cost import (
    MEASURED_EVAL_RATE,
    MEASURED_TRAIN_RATE,
    adaptive_share,
    describe_duration,
    grid_cost,
)
from m2td3.run_folder import RunFolder, read_json, run_name, write_json
from m2td3.run_folder.config import parse_seeds
from m2td3.run_folder.job import evaluate_job, spec_text
from m2td3.run_folder.lock import holder_pid, is_locked
from m2td3.run_folder.request import EvaluationRequest
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios import (
    FORCE_SCENARIOS,
    SCENARIOS,
    ForceScenario,
    Scenario,
    get_scenario,
    scenario_definition,
    scenario_from_text,
    use_scenario,
)
from m2td3.scenarios.protocol import PAPER, Protocol
from m2td3.scenarios.registry import is_user_scenario
from m2td3.workflows import JOB_MODULE
from m2td3.workflows.jobs import attack_job, train_job
from m2td3.workflows.settings import JobHyperparameters, override_text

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


def run_algorithm(algorithm: str) -> str:
    """The algorithm's name in its run's folder and config: ours and registered names as they
    are; ``MODULE:NAME`` (``--algorithms my_learners:ddpg-dr``) imports MODULE and is the name
    it registers (``ddpg-dr``): a module and a colon never name a folder. The job's specs
    still pass ``MODULE:NAME``, so each process it starts imports the module."""
    if ":" not in algorithm:
        return algorithm
    from m2td3.algorithms.registry import resolve_algorithm

    return resolve_algorithm(algorithm)


@dataclass(frozen=True)
class Job:
    algorithm: str
    scenario: str
    seed: int
    steps: int
    overrides: tuple[tuple[str, str], ...] = ()
    adversary_steps: int = 0  # force setting: the attack budget (0: grid evaluation)
    episodes: int = PAPER.episodes
    #: Evaluate every N-th checkpoint while the job trains (train --evaluate-every; 0: after).
    evaluate_every: int = 0
    #: Policy checkpoint (and resumable state) every N steps; 0: the scenario's interval.
    checkpoint_interval: int = 0

    @property
    def name(self) -> str:
        """The job's run folder: ``<scenario>__<algorithm>__s<seed>``, the algorithm named as
        its run is (``MODULE:NAME`` is the name ``NAME`` that MODULE registers)."""
        return run_name(self.scenario, run_algorithm(self.algorithm), self.seed)

    @property
    def protocol(self) -> Protocol:
        """The job's grid evaluation: the paper's grid and seed, the job's episodes."""
        return Protocol(PAPER.points_per_dim, self.episodes, PAPER.seed)

    @property
    def request(self) -> EvaluationRequest:
        """The evaluation the job's evaluate step is given (grid jobs): its protocol on every
        checkpoint, one worker; :meth:`done` checks the results against this very request."""
        return EvaluationRequest(protocol=self.protocol, checkpoints="all", workers=1)

    @property
    def interval(self) -> int:
        """The checkpoint interval the job trains with."""
        return self.checkpoint_interval or get_scenario(self.scenario).checkpoint_interval

    @property
    def checkpoints(self) -> int:
        """Policy checkpoints the job writes: every interval, and the last step."""
        return max(-(-self.steps // self.interval), 1)

    def config(self):
        """The run configuration this job asks for (what its ``train`` step creates)."""
        from m2td3.algorithms.base import Hyperparameters
        from m2td3.run_folder import TrainConfig

        overrides = dict(Hyperparameters.parse(f"{k}={v}") for k, v in self.overrides)
        return TrainConfig.create(
            self.scenario, self.algorithm, seed=self.seed, steps=self.steps,
            checkpoint_interval=self.interval, overrides=overrides,
        )  # fmt: skip

    def train_settings(self) -> dict[str, Any]:
        """The train settings of the job's configuration, whichever way it is trained (the
        hyperparameters as their texts, read as ``--set`` reads them)."""
        return {"steps": self.steps, "checkpoint_interval": self.interval,
                "hyperparameters": dict(self.overrides)}  # fmt: skip

    def difference(self, root: Path) -> str | None:
        """How the run already in this job's folder differs from the job (None: it is this
        job's run, or there is none yet)."""
        from m2td3.run_folder import read_config

        run = RunFolder(root / self.name)
        if not run.is_run():
            return None
        try:
            found = read_config(run)
        except M2TD3Error as error:
            return str(error)
        asked = self.config()
        names = asked.differences(found)
        if not names:
            return None
        mine, theirs = asked.to_json(), found.to_json()

        def value(data: dict, name: str):
            return data["hyperparameters"][name.split(".", 1)[1]] if "." in name else data[name]

        return ", ".join(f"{n} {value(theirs, n)!r} (asked {value(mine, n)!r})" for n in names)

    def done(self, root: Path) -> bool:
        """Done only when the folder holds this very job's run (full configuration) and its
        evaluation of the run's last checkpoint used this job's settings."""
        run = RunFolder(root / self.name)
        summary = run.adversarial_summary if self.adversary_steps else run.evaluation_summary
        if not summary.exists() or not run.finished() or self.difference(root) is not None:
            return False
        if self.adversary_steps:
            try:
                data = read_json(summary, "adversarial summary")
            except M2TD3Error:
                return False
            return (
                isinstance(data, dict)
                and data.get("checkpoint") == self.steps
                and data.get("attack_steps") == self.adversary_steps
                and data.get("episodes") == self.episodes
            )
        try:
            evaluation = EvaluationSummary.read(summary)
        except M2TD3Error:
            return False
        wanted = self.request.settings()
        return any(c.step == self.steps and c.settings() == wanted for c in evaluation.checkpoints)

    def specs(self, root: Path) -> list[dict[str, Any]]:
        """The job's steps still to run, as job specs (:mod:`m2td3.workflows.jobs`): its
        training (new, or resumed) unless finished, then its evaluation."""
        run = RunFolder(root / self.name)
        folder = run.root
        steps: list[dict[str, Any]] = []
        if not run.finished():
            # a config never imports code: a resumed job still names its module
            given: dict[str, Any] = (
                ({"algorithm": self.algorithm} if ":" in self.algorithm else {})
                if run.is_run()
                else {"scenario": scenario_option(self.scenario, root),
                      "algorithm": self.algorithm, "seed": self.seed, **self.train_settings()}
            )  # fmt: skip
            if self.evaluate_every and not self.adversary_steps:
                # the job's own evaluation settings: its evaluate step then reuses these results
                given.update(evaluate_every=self.evaluate_every,
                             eval_points=self.request.points_per_dim,
                             eval_episodes=self.request.episodes)  # fmt: skip
            folders = {"resume_dir": folder} if run.is_run() else {"run_dir": folder}
            steps.append(train_job(given, **folders))
        if self.adversary_steps:
            steps.append(attack_job(
                folder, steps=self.adversary_steps,
                record_every=max(self.adversary_steps // 20, 1), episodes=self.episodes,
                repeats=ADVERSARY_REPEATS, seed=PAPER.seed,
            ))  # fmt: skip
        else:  # the very request done() checks the results against
            steps.append(evaluate_job(folder, self.request))
        return steps


#: Independent attacks of a force-setting job (the worst of them is its worst case).
ADVERSARY_REPEATS = 3


def scenario_option(name: str, root: Path) -> str:
    """What a job's ``train --scenario`` gets: a built-in scenario's name, or for a user
    scenario its definition, written once to ``ROOT/scenarios/<name>.json``, so the job's
    process rebuilds it without importing the user's code (docs/scenarios.md)."""
    scenario = get_scenario(name)
    if not is_user_scenario(scenario):
        return name
    assert isinstance(scenario, Scenario)
    path = root / "scenarios" / f"{name}.json"
    definition = scenario_definition(scenario)
    if not path.exists() or read_json(path, "scenario file") != definition:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, definition)
    return str(path)


#: Checkpoints of a job of a scaled sweep (``--scale`` < 1): enough points for a learning curve.
SCALED_CHECKPOINTS = 10


def expand(
    algorithms: list[str],
    scenarios: list[str],
    seeds: list[int],
    scale: float = 1.0,
    overrides: dict[str, str] | None = None,
    episodes: int = PAPER.episodes,
    evaluate_every: int = 0,
) -> list[Job]:
    """Jobs of the Cartesian product with the paper's budgets × ``scale`` (a quick look: 0.01).
    The warm-up T_rand scales with the budget too, and so does the checkpoint interval: a scaled
    job writes :data:`SCALED_CHECKPOINTS` checkpoints (a learning curve), not one."""
    if not 0 < scale <= 1:
        raise M2TD3Error(f"scale must lie in (0, 1], got {scale}")
    jobs = []
    for scenario in scenarios:
        # a name, FILE.json or MODULE:NAME (the CLI's), or a scenario value
        info = scenario_from_text(scenario) if isinstance(scenario, str) else use_scenario(scenario)
        steps = max(int(info.budget_steps * scale), 1000)
        interval = max(steps // SCALED_CHECKPOINTS, 1) if scale < 1 else 0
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
                        0 if force else int(evaluate_every),
                        interval,
                    )
                )
    return jobs


def preset_jobs(
    preset: str, scale: float = 1.0, episodes: int = PAPER.episodes, evaluate_every: int = 0
) -> list[Job]:
    if preset not in PRESETS:
        raise M2TD3Error(f"unknown sweep preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    table = PRESETS[preset]
    return expand(
        table["algorithms"], table["scenarios"], table["seeds"], scale, episodes=episodes,
        evaluate_every=evaluate_every,
    )  # fmt: skip


@dataclass
class JobStatus:
    job: dict[str, Any]
    status: str = "pending"  # pending | running | done | failed | skipped
    attempts: int = 0
    error: str = ""
    seconds: float = 0.0
    pid: int | None = None  # the running command's process (local backend)
    started_at: str = ""  # when the job started (local time, ISO 8601)


def validate_jobs(jobs: list[Job]) -> None:
    """Every job's algorithm, scenario, seed, budget, overrides and evaluation settings are
    checked before the first job starts (a bad one would otherwise fail, and be retried, late)."""

    if not jobs:
        raise M2TD3Error("the sweep has no job; give at least one algorithm, scenario and seed")
    checked: set[tuple] = set()
    for job in jobs:
        key = (job.algorithm, job.scenario, job.steps, job.overrides, job.evaluate_every,
               job.checkpoint_interval)  # fmt: skip
        if job.episodes < 1:
            raise M2TD3Error(f"--episodes must be >= 1, got {job.episodes}")
        if job.seed < 0:
            raise M2TD3Error(f"seeds must be >= 0, got {job.seed}")
        if key in checked:
            continue
        try:
            config = job.config()
        except M2TD3Error as error:
            raise M2TD3Error(f"job {job.name}: {error}") from None
        if job.evaluate_every and (
            job.evaluate_every < 0 or job.evaluate_every % config.checkpoint_interval
        ):
            raise M2TD3Error(
                f"job {job.name}: --evaluate-every {job.evaluate_every} must be a multiple of its "
                f"checkpoint interval {config.checkpoint_interval:,}"
            )
        checked.add(key)


def check_job_folders(jobs: list[Job], root: Path) -> None:
    """One line, before any job starts, when a job's folder holds a run of another
    configuration (say a 1,000-step run where 2,000 steps are asked): it is never taken for
    this job's result, nor resumed into it."""
    conflicts = [(job, d) for job in jobs if (d := job.difference(root)) is not None]
    if conflicts:
        job, difference = conflicts[0]
        more = f" (and {len(conflicts) - 1} more jobs)" if len(conflicts) > 1 else ""
        raise M2TD3Error(
            f"{root / job.name} holds a run that differs from the job in {difference}{more}; "
            "give another --root for these settings, or remove that folder"
        )


#: Children of this sweep still running: killed with their process group when the sweep ends.
_children: set[subprocess.Popen] = set()
_children_lock = threading.Lock()


#: The core the current worker thread's job runs on (None: not pinned).
_job_core = threading.local()


class CorePool:
    """One CPU core per running local job, handed out as jobs start and returned as they end.

    JAX sizes its CPU thread pool by the process's CPU affinity; ``XLA_FLAGS`` does not cap it
    (with jax 0.10 an unpinned training process runs two busy Eigen threads beside its Python
    thread on this 2-core machine). A pinned job is one thread's worth of work. Opt-in: with as
    many workers as cores, unpinned jobs measured faster (the pools use idle cycles of the other
    core; docs/results.md); pinning is for machines shared with other work. Only on Linux, and
    only when there are at least as many cores as workers."""

    def __init__(self, workers: int, pin: bool = True):
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.free: queue.SimpleQueue[int] | None = None  # None: nothing is pinned
        if pin and sys.platform == "linux" and len(cores) >= workers:
            self.free = queue.SimpleQueue()
            for core in cores:
                self.free.put(core)

    @contextlib.contextmanager
    def core(self):
        core = None if self.free is None else self.free.get()
        _job_core.value = core
        try:
            yield core
        finally:
            _job_core.value = None
            if self.free is not None and core is not None:  # a core is taken from free only
                self.free.put(core)


def kill_children() -> None:
    with _children_lock:
        for child in list(_children):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pid, signal.SIGKILL)


atexit.register(kill_children)


@dataclass
class SweepResult:
    statuses: list[JobStatus] = field(default_factory=list)
    started: float = field(default_factory=time.time)

    def count(self, status: str) -> int:
        return sum(s.status == status for s in self.statuses)


def _run_step(
    spec: dict[str, Any],
    *statuses: JobStatus,
    on_start: Callable[[], None] = lambda: None,
) -> tuple[int, str]:
    """One job step (its spec) in a process group of its own that dies with the sweep
    (m2td3.children: one thread, pinned to the job's core when the pool pins them); returns its
    exit status and output (stdout and stderr; a failure's last line is its ``error:``)."""
    child = children.start(
        JOB_MODULE,
        spec_text(spec),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        core=getattr(_job_core, "value", None),
        new_session=True,
    )
    with _children_lock:
        _children.add(child)
    for status in statuses:
        status.pid = child.pid
    on_start()  # sweep.json now shows the job running, with its PID
    try:
        output, _ = child.communicate()
    finally:
        with _children_lock:
            _children.discard(child)
        for status in statuses:
            status.pid = None
    return child.returncode, output


#: Seeds per training process when --seeds-per-process is not given: on this 2-core CPU one
#: process of K = 4 seeds measured 380 env-steps/s against 245 for K = 1 (docs/results.md).
AUTO_SEEDS_PER_PROCESS = 4


def group_jobs(jobs: list[Job], seeds_per_process: int) -> list[list[Job]]:
    """Jobs that differ only in the seed, in groups of at most K (on-policy ones alone)."""
    from m2td3.algorithms import ON_POLICY

    by_config: dict[tuple, list[Job]] = {}
    for job in jobs:
        key = (job.algorithm, job.scenario, job.steps, job.overrides, job.adversary_steps,
               job.episodes, job.evaluate_every, job.checkpoint_interval)  # fmt: skip
        by_config.setdefault(key, []).append(job)
    groups = []
    for same in by_config.values():
        alone = same[0].algorithm in ON_POLICY or same[0].evaluate_every  # one seed a process
        k = 1 if alone else seeds_per_process
        groups += [same[i : i + k] for i in range(0, len(same), k)]
    return groups


def _train_together(
    group: list[Job], root: Path, statuses: list[JobStatus], on_start: Callable[[], None]
) -> None:
    """The group's fresh seeds in one process (train --seeds, one vmapped update); seeds that
    already have a folder, and any seed this leaves unfinished, go through _run_job alone."""
    fresh = [
        (job, status)
        for job, status in zip(group, statuses)
        if not (root / job.name).exists() and status.status == "pending"
    ]
    if len(fresh) < 2:
        return
    job = fresh[0][0]
    spec = train_job(
        {"scenario": scenario_option(job.scenario, root), "algorithm": job.algorithm,
         "seeds": ",".join(str(j.seed) for j, _ in fresh), **job.train_settings()},
        run_dir=root,
    )  # fmt: skip
    for _, status in fresh:
        status.status = "running"
        status.started_at = time.strftime("%Y-%m-%dT%H:%M:%S")
    _run_step(spec, *(s for _, s in fresh), on_start=on_start)
    for _, status in fresh:
        status.status = "pending"  # evaluated (or resumed, retried) by _run_job next


def _run_group(
    group: list[Job],
    root: Path,
    retries: int,
    statuses: list[JobStatus],
    on_start,
    cores: CorePool,
) -> list[JobStatus]:
    with cores.core():
        if not any(is_locked(RunFolder(root / job.name).lock_file) for job in group):
            _train_together(group, root, statuses, on_start)
        return [
            _run_job(job, root, retries, status, on_start) for job, status in zip(group, statuses)
        ]


def _run_job(
    job: Job,
    root: Path,
    retries: int,
    status: JobStatus,
    on_start: Callable[[], None] = lambda: None,
) -> JobStatus:
    run = RunFolder(root / job.name)
    if is_locked(run.lock_file):  # e.g. an orphan of a killed sweep: never a second writer
        status.status = "failed"
        status.error = f"{run.root} is in use by process {holder_pid(run.lock_file)}"
        return status
    status.status = "running"
    status.started_at = time.strftime("%Y-%m-%dT%H:%M:%S")
    started = time.time()
    while status.attempts <= retries:
        status.attempts += 1
        failed = None
        for spec in job.specs(root):
            code, output = _run_step(spec, status, on_start=on_start)
            if code != 0:
                failed = output.strip().splitlines()[-5:]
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
    seeds_per_process: int | None = None,
    pin_cores: bool = False,
) -> SweepResult:
    """Run every job not yet done; returns the status of each.

    ``backend="local"``: ``workers`` jobs at a time on this machine; with ``pin_cores`` each
    on a core of its own (see :class:`CorePool`). ``backend="ray"``: one Ray
    task per job with ``cpus_per_job`` / ``gpus_per_job`` resources, on the cluster at
    ``address`` (``"auto"``: the running one; None: a local instance started here)."""
    if backend not in ("local", "ray"):
        raise M2TD3Error(f"unknown backend {backend!r}; choose local or ray")
    if workers < 1 or retries < 0:
        raise M2TD3Error(f"--workers must be >= 1 and --retries >= 0, got {workers}, {retries}")
    if seeds_per_process is not None and seeds_per_process < 1:
        raise M2TD3Error(f"--seeds-per-process must be >= 1, got {seeds_per_process}")
    validate_jobs(jobs)
    root = Path(root)
    check_job_folders(jobs, root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise M2TD3Error(f"cannot create the sweep folder {root}: {error.strerror}") from None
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
    groups = group_jobs(pending, seeds_per_process or AUTO_SEEDS_PER_PROCESS)
    cores = CorePool(workers, pin=pin_cores)
    with ThreadPoolExecutor(workers) as pool:
        futures = [
            pool.submit(
                _run_group,
                group,
                root,
                retries,
                [result.statuses[index[j.name]] for j in group],
                save,
                cores,
            )
            for group in groups
        ]
        for future in as_completed(futures):
            future.result()
            _report(root)
            save()
    if not pending:
        _report(root)
    return result


def _evaluation_steps(job: Job) -> int:
    """Evaluation env-steps of a job at most: every checkpoint on the grid (at most 1000 steps
    an episode); the force setting's attacks are counted as training."""
    if job.adversary_steps:
        return 0
    protocol = job.protocol
    return grid_cost(job.scenario, protocol.points_per_dim, protocol.episodes,
                     job.checkpoints)["env_steps"]  # fmt: skip


def plan(jobs: list[Job], root: Path, workers: int, seeds_per_process: int | None) -> str:
    """What the sweep will do and roughly cost, printed before any work."""
    todo = [job for job in jobs if not job.done(root)]
    # the force setting's 3 attacks train as long as the job (their records cost little)
    train_steps = sum(job.steps + 3 * job.adversary_steps for job in todo)
    eval_steps = sum(_evaluation_steps(job) for job in todo)
    k = seeds_per_process or AUTO_SEEDS_PER_PROCESS
    per_process = MEASURED_TRAIN_RATE.get(k, MEASURED_TRAIN_RATE[4] * (k / 4) ** 0.5)
    parallel = min(workers, os.cpu_count() or 1)
    training = train_steps / (per_process * parallel)
    seconds = training + eval_steps / MEASURED_EVAL_RATE
    adaptive_steps = sum(
        round(_evaluation_steps(job) * adaptive_share(get_scenario(job.scenario).dim))
        for job in todo
    )
    adaptive_seconds = training + adaptive_steps / MEASURED_EVAL_RATE
    beyond = sorted({d for d in (get_scenario(job.scenario).dim for job in todo) if d > 3})
    extrapolated = (
        f"; for {', '.join(f'{d}-D' for d in beyond)} Ω, not measured: the 3-D share"
        if beyond
        else ""
    )
    return (
        f"plan: {len(jobs):,} jobs ({len(jobs) - len(todo):,} already done), "
        f"{train_steps:,} training env-steps, up to {eval_steps:,} evaluation env-steps; "
        f"{describe_duration(seconds)} with {workers} worker(s) × {k} seeds per process "
        "at the rates measured on a 2-core CPU (docs/results.md); evaluated with "
        f"`m2td3 evaluate --adaptive` instead: about {adaptive_steps:,} evaluation env-steps, "
        f"{describe_duration(adaptive_seconds)} (the shares it ran on saved policies, "
        f"docs/results.md{extrapolated})"
    )


#: Jobs ``sweep --dry-run`` lists one by one; the rest are counted.
LISTED_JOBS = 20


def job_lines(jobs: list[Job], root: Path, limit: int = LISTED_JOBS) -> list[str]:
    """One line per job (the first ``limit``, then how many more): its folder, budget,
    checkpoints, evaluation and whether it is already done."""
    lines = []
    for job in jobs[:limit]:
        overrides = f" [{', '.join(f'{k}={v}' for k, v in job.overrides)}]" if job.overrides else ""
        if job.adversary_steps:
            evaluation = f"3 attacks of {job.adversary_steps:,} steps"
        else:
            protocol = job.request.protocol
            evaluation = (f"{job.checkpoints} checkpoint(s) × {protocol.points_per_dim} pts/dim × "
                          f"{protocol.episodes} ep")  # fmt: skip
        lines.append(
            f"  {root / job.name}: {job.steps:,} steps{overrides}, a checkpoint every "
            f"{job.interval:,}, evaluate {evaluation}{' (done)' if job.done(root) else ''}"
        )
    if len(jobs) > limit:
        lines.append(f"  … and {len(jobs) - limit:,} more jobs")
    return lines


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


@dataclass(frozen=True)
class SweepPlan:
    """A sweep's checked jobs, its plan and cost line, and the jobs listed for ``--dry-run``."""

    jobs: list[Job]
    root: Path
    text: str
    job_lines: list[str]


def plan_sweep(
    *,
    preset: str | None = None,
    algorithms: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    seeds: str | Sequence[int] = "0",
    scale: float = 1.0,
    episodes: int = PAPER.episodes,
    root: str | os.PathLike[str] = "runs/sweep",
    workers: int = 1,
    seeds_per_process: int | None = None,
    evaluate_every: int = 0,
    hyperparameters: JobHyperparameters | None = None,
    source: str = "--config",
) -> SweepPlan:
    """The sweep's jobs (a preset's, or ``algorithms`` × ``scenarios`` × ``seeds``), every one
    checked, every job folder checked, and the plan with its cost: all before any job starts.
    ``hyperparameters``: for every job, an algorithm's or an (algorithm, scenario)'s (``m2td3
    sweep --config``'s tables, named in errors by ``source``)."""
    root = Path(root)
    if preset:
        if hyperparameters is not None:
            raise M2TD3Error("--preset runs the paper's settings; hyperparameters are for "
                             "--algorithms and --scenarios")  # fmt: skip
        jobs = preset_jobs(preset, scale, episodes, evaluate_every)
    elif algorithms and scenarios and hyperparameters is not None:
        chosen = parse_seeds(seeds) if isinstance(seeds, str) else list(seeds)
        names = [  # a name, FILE.json or MODULE:NAME: the tables name the scenario
            scenario_from_text(s).name if isinstance(s, str) else use_scenario(s).name
            for s in scenarios
        ]
        hyperparameters.check_names(list(algorithms), names, source)
        jobs = [
            job
            for name in names
            for algorithm in algorithms
            for job in expand(
                [algorithm], [name], chosen, scale, episodes=episodes,
                evaluate_every=evaluate_every,
                overrides={k: override_text(v)
                           for k, v in hyperparameters.for_job(algorithm, name).items()},
            )
        ]  # fmt: skip
    elif algorithms and scenarios:
        chosen = parse_seeds(seeds) if isinstance(seeds, str) else list(seeds)
        jobs = expand(
            list(algorithms), list(scenarios), chosen, scale, episodes=episodes,
            evaluate_every=evaluate_every,
        )  # fmt: skip
    else:
        raise M2TD3Error("give --preset, or --algorithms and --scenarios")
    validate_jobs(jobs)
    check_job_folders(jobs, root)
    if workers < 1:
        raise M2TD3Error(f"--workers must be an integer >= 1, got {workers}")
    return SweepPlan(
        jobs, root, plan(jobs, root, workers, seeds_per_process), job_lines(jobs, root)
    )
