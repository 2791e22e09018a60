"""Issue 43's process and run-folder cases, each as it was reported (and issue 41's fork warning):

- 1: a ``json.py`` in the folder one ``cd``'d into runs in no child process (``python -m``
  would put the working folder first on ``sys.path``);
- 2, 3: a run folder whose ``metrics.jsonl``, ``evaluation/`` or ``tensorboard/`` is a symbolic
  link out of it is refused in one line naming the link, and nothing outside is written or
  deleted;
- 4, 11: ``train --resume`` of a folder whose config.json names ``os:system`` as the builder
  imports nothing and calls nothing: one line;
- 8: ``kill -9`` of ``m2td3 evaluate --workers 2`` mid-wave: its workers die at once;
- 10: SIGTERM to ``evaluate`` while its two workers load: no ``BrokenPipeError`` traceback;
- issue 41: ``train --evaluate-every`` prints no ``os.fork`` RuntimeWarning.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli, tiny_config

from m2td3.algorithms import registry
from m2td3.run_folder import RunFolder
from m2td3.training.loop import train

pytestmark = pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")

#: The console script, as a user runs it (``python -m`` would put the working folder on the
#: parent's own path, which is not the reported case).
M2TD3 = Path(sys.executable).with_name("m2td3")
#: Enough episodes (9 points × 8 + the reference's) for two waves, so two workers start.
TWO_WORKERS = ["--workers", "2", "--points", "9", "--episodes", "8", "--no-progress"]
SMALL = ["--points", "2", "--episodes", "1", "--workers", "1", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """One finished tiny TD3 run (a single checkpoint), copied by each test that changes it."""
    folder = tmp_path_factory.mktemp("probe43") / "run"
    config = tiny_config(
        "td3", steps=300, checkpoint_interval=300, state_interval=300, start_steps=100,
        hidden=(8, 8), batch_size=16, buffer_size=1000,
    )  # fmt: skip
    train(config, folder)
    return folder


def copy_of(run: Path, where: Path) -> Path:
    shutil.copytree(run, where, symlinks=True)
    return where


def processes() -> dict[int, tuple[int, list[bytes], str]]:
    """pid -> (parent pid, argv, state) of every process /proc shows."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        found[int(entry.name)] = (int(fields[1]), argv, fields[0])
    return found


def workers_of(parent: int) -> list[int]:
    """The evaluation workers (``m2td3.evaluation.policy_worker``) ``parent`` started."""
    return [
        pid
        for pid, (ppid, argv, _) in processes().items()
        if ppid == parent and b"m2td3.evaluation.policy_worker" in argv
    ]


def alive(pid: int) -> bool:
    found = processes().get(pid)
    return found is not None and found[2] != "Z"


def wait_for(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return bool(condition())


# -- case 1: the working folder on a child's sys.path ----------------------------------------------
MARKER_MODULE = "open({marker!r}, 'a').write('ran\\n')\n"


@pytest.mark.skipif(not M2TD3.exists(), reason="the m2td3 console script is not installed")
def test_case_1_a_json_py_in_the_run_folder_runs_in_no_evaluation_worker(trained, tmp_path):
    run = copy_of(trained, tmp_path / "RUN")
    marker = tmp_path / "json-py-ran"
    (run / "json.py").write_text(MARKER_MODULE.format(marker=str(marker)))
    done = subprocess.run(
        [str(M2TD3), "evaluate", ".", *TWO_WORKERS],
        cwd=run, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert not marker.exists(), "RUN/json.py ran in a worker"
    assert done.returncode == 0, done.stderr
    assert RunFolder(run).evaluated()


def test_case_1_a_json_py_in_the_working_folder_runs_in_no_environment_worker(
    tmp_path, monkeypatch
):
    from m2td3.scenarios.vector import OmegaVectorEnv

    marker = tmp_path / "json-py-ran"
    (tmp_path / "json.py").write_text(MARKER_MODULE.format(marker=str(marker)))
    monkeypatch.chdir(tmp_path)
    with OmegaVectorEnv(4, "InvertedPendulum-1", workers=2) as envs:
        envs.reset(seed=0)
        _, rewards, *_ = envs.step(np.zeros((4, 1)))
    assert not marker.exists(), "json.py of the working folder ran in an environment worker"
    assert rewards.tolist() == [1.0, 1.0, 1.0, 1.0]


# -- cases 2 and 3: symbolic links out of the run folder -------------------------------------------
def one_line_naming(err: str, link: Path) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(link) in lines[0] and "symbolic link" in lines[0], err


def test_case_2_a_metrics_log_linked_outside_is_refused_and_not_appended_to(
    trained, tmp_path, capsys, monkeypatch
):
    run = copy_of(trained, tmp_path / "RUN")
    outside = tmp_path / "notes.txt"
    outside.write_text("my notes\n")
    (run / "metrics.jsonl").unlink()
    (run / "metrics.jsonl").symlink_to(outside)
    code, _, err = run_cli(["evaluate", str(run), *SMALL], capsys, monkeypatch)
    assert code == 2
    one_line_naming(err, run / "metrics.jsonl")
    assert outside.read_text() == "my notes\n"
    assert not RunFolder(run).evaluated()  # refused before any work


@pytest.mark.parametrize("linked", ["evaluation", "tensorboard"])
def test_case_3_a_folder_linked_outside_is_refused_and_nothing_there_is_touched(
    linked, trained, tmp_path, capsys, monkeypatch
):
    run = copy_of(trained, tmp_path / "RUN")
    outside = tmp_path / "elsewhere"
    if (run / linked).exists():
        shutil.move(run / linked, outside)
    outside.mkdir(exist_ok=True)
    users = {".my-notes.tmp": "notes", "events.out.tfevents.1.host.evaluation": "events"}
    for name, text in users.items():
        (outside / name).write_text(text)
    before = sorted(p.name for p in outside.iterdir())
    (run / linked).symlink_to(outside)
    code, _, err = run_cli(["evaluate", str(run), *SMALL], capsys, monkeypatch)
    assert code == 2
    one_line_naming(err, run / linked)
    assert sorted(p.name for p in outside.iterdir()) == before  # no lock, grid or summary
    for name, text in users.items():
        assert (outside / name).read_text() == text  # nothing deleted


def test_links_that_stay_inside_the_run_folder_are_accepted(trained, tmp_path, capsys, monkeypatch):
    run = copy_of(trained, tmp_path / "RUN")
    (run / "evaluation-kept").mkdir()
    (run / "evaluation").symlink_to("evaluation-kept")
    code, _, err = run_cli(["evaluate", str(run), *SMALL], capsys, monkeypatch)
    assert code == 0, err
    assert list((run / "evaluation-kept").glob("grid_*.npz"))


def test_every_writer_is_refused_before_its_first_write(trained, tmp_path):
    """The locks' paths check the whole folder: training, evaluation, render, verify and the
    external evaluation all take one before they write."""
    from m2td3.errors import M2TD3Error

    run = copy_of(trained, tmp_path / "RUN")
    outside = tmp_path / "elsewhere.json"
    outside.write_text("{}")
    (run / "checkpoints" / "notes.json").symlink_to(outside)
    for lock in ("lock_file", "evaluation_lock"):
        with pytest.raises(M2TD3Error, match=r"notes\.json is a symbolic link"):
            getattr(RunFolder(run), lock)


def test_a_lock_or_log_that_is_a_link_is_never_written_through(tmp_path):
    """A hard link, or a lock linked to a file inside the folder (its config), is refused too:
    a lock is truncated and written, a log appended to, only where it lies."""
    from m2td3.errors import M2TD3Error
    from m2td3.run_folder.lock import exclusive
    from m2td3.run_folder.logs import open_for_append

    run = tmp_path / "RUN"
    run.mkdir()
    outside = tmp_path / "outside.txt"
    outside.write_text("mine\n")
    os.link(outside, run / ".lock")
    with pytest.raises(M2TD3Error, match="hard link"), exclusive(RunFolder(run).lock_file, "run"):
        pass
    os.link(outside, run / "metrics.jsonl")
    with pytest.raises(M2TD3Error, match="hard link"):
        open_for_append(RunFolder(run).metrics)
    assert outside.read_text() == "mine\n"
    (run / ".lock").unlink()
    (run / "config.json").write_text("{}")
    (run / ".lock").symlink_to("config.json")
    with (
        pytest.raises(M2TD3Error, match="symbolic link"),
        exclusive(RunFolder(run).lock_file, "run"),
    ):
        pass
    assert (run / "config.json").read_text() == "{}"


# -- cases 4 and 11: config.json names the code to import ------------------------------------------
def test_case_4_resume_never_imports_the_builder_config_json_names(
    trained, tmp_path, capsys, monkeypatch
):
    run = copy_of(trained, tmp_path / "RUN")
    folder = RunFolder(run)
    config = json.loads(folder.config.read_text())
    config.update(algorithm="evil", algorithm_builder="os:system")
    folder.config.write_text(json.dumps(config, indent=2))
    # a crafted folder carries a manifest that agrees with its config
    manifest = json.loads(folder.manifest_file.read_text())
    manifest["config.json"] = hashlib.sha256(folder.config.read_bytes()).hexdigest()
    folder.manifest_file.write_text(json.dumps(manifest))

    called = []
    monkeypatch.setattr(os, "system", lambda *args: called.append(args))
    monkeypatch.setattr(registry, "REGISTERED", {})  # a process that registered nothing
    code, _, err = run_cli(["train", "--resume", str(run), "--no-progress"], capsys, monkeypatch)
    assert called == []
    assert code == 2, err  # case 11: one line, not a TypeError traceback
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "os:system" in errors[0] and "--algorithm os:evil" in errors[0]
    assert "Traceback" not in err


# -- case 8: workers die with their parent, mid-wave -----------------------------------------------
SLOW_POLICY = """
import os
import time
import numpy as np

def act(obs):
    marker = os.path.join({folder!r}, f"acting-{{os.getpid()}}")
    if not os.path.exists(marker):
        open(marker, "w").close()
    time.sleep(0.01)  # a wave of HalfCheetah episodes (never terminated) takes ~10 s
    return np.zeros((len(obs), 6))
"""


def test_case_8_kill_9_of_evaluate_mid_wave_kills_its_workers_at_once(tmp_path):
    policy = tmp_path / "slow.py"
    policy.write_text(SLOW_POLICY.format(folder=str(tmp_path)))
    evaluate = subprocess.Popen(
        [sys.executable, "-m", "m2td3.cli", "evaluate", "--policy", f"{policy}:act",
         "--scenario", "HalfCheetah-1", "--out", str(tmp_path / "out"), "--workers", "2",
         "--points", "3", "--episodes", "64", "--no-progress"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    workers: list[int] = []
    try:
        assert wait_for(lambda: len(workers_of(evaluate.pid)) == 2, 300), "no two workers"
        workers = workers_of(evaluate.pid)
        acting = lambda: all((tmp_path / f"acting-{pid}").exists() for pid in workers)  # noqa: E731
        assert wait_for(acting, 300), "the workers never ran a wave"
        evaluate.send_signal(signal.SIGKILL)
        evaluate.wait(30)
        assert wait_for(lambda: not any(alive(pid) for pid in workers), 2.0), [
            pid for pid in workers if alive(pid)
        ]
    finally:
        evaluate.kill()
        for pid in workers:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


# -- case 10: no traceback from a worker whose parent is gone --------------------------------------
def test_case_10_sigterm_while_the_workers_load_prints_no_broken_pipe(trained, tmp_path):
    run = copy_of(trained, tmp_path / "RUN")
    evaluate = subprocess.Popen(
        [sys.executable, "-m", "m2td3.cli", "evaluate", str(run), *TWO_WORKERS],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    workers: list[int] = []
    try:
        assert wait_for(lambda: len(workers_of(evaluate.pid)) == 2, 300), "no two workers"
        workers = workers_of(evaluate.pid)
        evaluate.send_signal(signal.SIGTERM)
        evaluate.wait(30)
        assert wait_for(lambda: not any(alive(pid) for pid in workers), 60)
        _, err = evaluate.communicate(timeout=60)  # the workers wrote to the same stderr
        assert "BrokenPipeError" not in err and "Traceback" not in err, err
    finally:
        evaluate.kill()
        for pid in workers:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_worker_whose_parent_closed_its_pipe_ends_quietly(tmp_path):
    """The reply written into a closed pipe (the parent gone) is guarded: no traceback."""
    worker = subprocess.Popen(
        [sys.executable, "-P", "-m", "m2td3.evaluation.policy_worker"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    worker.stdout.close()  # the parent's end of the protocol, gone
    setup = {"scenario": {}, "backend": None, "block": 64, "policy": {"kind": "none"}}
    worker.stdin.write((json.dumps(setup) + "\n").encode())
    worker.stdin.close()
    err = worker.stderr.read().decode()
    worker.wait(120)
    assert "BrokenPipeError" not in err and "Traceback" not in err, err


# -- issue 41: the background evaluator's start prints no fork warning -----------------------------
@pytest.mark.long
def test_evaluate_every_prints_no_fork_warning(tmp_path):
    done = subprocess.run(
        [sys.executable, "-W", "default", "-m", "m2td3.cli", "train", "--scenario",
         "InvertedPendulum-1", "--algorithm", "td3", "--steps", "300", "--checkpoint-interval",
         "300", "--evaluate-every", "300", "--eval-points", "2", "--eval-episodes", "1",
         "--set", "start_steps=100", "--set", "hidden=8,8", "--set", "batch_size=16",
         "--run-dir", str(tmp_path / "run"), "--no-progress"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "RuntimeWarning" not in done.stderr and "fork" not in done.stderr, done.stderr
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").open()]
    assert [r["step"] for r in records if r["kind"] == "eval"] == [300]  # it did evaluate
