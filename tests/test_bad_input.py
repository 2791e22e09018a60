"""Every bad input is refused before any work with one line and exit status 2 (issue 11), and
nothing a sweep started outlives it."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import lock_held_by_another_process, run_cli

import m2td3  # noqa: F401  (registers the environments)
from m2td3.errors import M2TD3Error
from m2td3.evaluation.runs import evaluate_run
from m2td3.run_folder import RunFolder, TrainConfig, load_policy, run_name, write_json
from m2td3.run_folder.request import EvaluationRequest
from m2td3.run_folder.state import BUFFER, LOOP
from m2td3.training.loop import train

TINY_SETS = ["start_steps=100", "hidden=8,8", "batch_size=16", "buffer_size=1000"]
ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def assert_one_line_error(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    for needle in needles:
        assert needle in err, err


def _train_args(run_dir: Path, *extra: str) -> list[str]:
    sets = [a for s in TINY_SETS for a in ("--set", s)]
    return ["train", "--scenario", "InvertedPendulum-1", "--steps", "300", *sets, *extra,
            "--run-dir", str(run_dir), "--no-progress"]  # fmt: skip


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished, evaluated tiny run (copied by every test that damages a file)."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    config = TrainConfig.create(
        "InvertedPendulum-1", "m2td3", steps=300, checkpoint_interval=150, state_interval=10_000,
        overrides={"start_steps": 100, "hidden": (8, 8), "batch_size": 16, "buffer_size": 1000},
    )  # fmt: skip
    train(config, run_dir)
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    )
    return run_dir


@pytest.fixture
def copy(finished, tmp_path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(finished, target)
    return target


TRAIN_CASES = [
    (["--seeds", "5-3"], "--seeds takes the form"),
    (["--seeds", "0--2"], "--seeds takes the form"),
    (["--seeds", "0-"], "--seeds takes the form"),
    (["--seeds", "0-1", "--seed", "7"], "give --seed or --seeds, not both"),
    (["--seed", "-1"], "seed must be >= 0"),
    (["--set", "hidden=-4"], "hidden must be layer widths >= 1"),
    (["--set", "hidden=0"], "hidden must be layer widths >= 1"),
    (["--set", "action_noise=-1"], "action_noise must be >= 0"),
    (["--set", "lr_actor=nan"], "lr_actor must be finite"),
    (["--set", "lr_critic=-0.001"], "lr_critic must be > 0"),
    (["--set", "probability_threshold=1.5"], "probability_threshold must lie in [0, 1]"),
    (["--set", "batch_size=100000"], "batch_size=100000 exceeds the run's 300 steps"),
    (["--set", "omega_input=scaled"], "omega_input must be one of raw, normalized"),
]


@pytest.mark.parametrize(("extra", "message"), TRAIN_CASES)
def test_bad_train_input_is_one_line_and_creates_nothing(
    extra, message, tmp_path, capsys, monkeypatch
):
    run_dir = tmp_path / "run"
    code, _, err = run_cli(_train_args(run_dir, *extra), capsys, monkeypatch)
    assert_one_line_error(code, err, message)
    assert not run_dir.exists() and not list(tmp_path.iterdir())


SWEEP_CASES = [
    (["--seeds", "5-3"], "--seeds takes the form"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--algorithms", "bogus"], "unknown algorithm 'bogus'"),
    (["--scenarios", "Hopper-9"], "unknown scenario 'Hopper-9'"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
]


@pytest.mark.parametrize(("extra", "message"), SWEEP_CASES)
def test_bad_sweep_input_fails_before_the_first_job(extra, message, tmp_path, capsys, monkeypatch):
    args = {"--algorithms": "td3", "--scenarios": "InvertedPendulum-1", "--seeds": "0"}
    for flag, value in zip(extra[::2], extra[1::2]):
        args[flag] = value
    flat = [item for pair in args.items() for item in pair if pair[0] not in extra[::2]]
    flat += extra
    root = tmp_path / "sweep"
    code, _, err = run_cli(["sweep", *flat, "--root", str(root)], capsys, monkeypatch)
    assert_one_line_error(code, err, message)
    assert not root.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--checkpoints", ","], "--checkpoints takes last, all or comma-separated steps"),
        (["--checkpoints", "abc"], "--checkpoints takes last, all or comma-separated steps"),
        (["--checkpoints", "7"], "no checkpoint at step 7; choose last, all or steps among"),
        (["--workers", "0"], "--workers must be an integer >= 1"),
        (["--workers", "-3"], "--workers must be an integer >= 1"),
        (["--episodes", "0"], "--episodes must be an integer >= 1"),
        (["--points", "0"], "--points must be an integer >= 2"),
    ],
)
def test_bad_evaluate_input_is_one_line(args, message, copy, capsys, monkeypatch):
    before = sorted(p.name for p in RunFolder(copy).evaluation.iterdir())
    code, _, err = run_cli(["evaluate", str(copy), *args, "--no-progress"], capsys, monkeypatch)
    assert_one_line_error(code, err, message)
    assert sorted(p.name for p in RunFolder(copy).evaluation.iterdir()) == before


def test_report_of_a_file_and_render_of_a_bad_checkpoint(copy, tmp_path, capsys, monkeypatch):
    readme = tmp_path / "README.md"
    readme.write_text("# not a run\n")
    code, _, err = run_cli(["report", str(readme)], capsys, monkeypatch)
    assert_one_line_error(code, err, "is a file; give run folders")
    render = ["render", str(copy), "--worst", "--checkpoint", "abc"]
    code, _, err = run_cli(render, capsys, monkeypatch)
    assert_one_line_error(code, err, "--checkpoint takes last or a step number, got 'abc'")
    code, _, err = run_cli(["render", str(copy), "--omega", "a,b"], capsys, monkeypatch)
    assert_one_line_error(code, err, "--omega takes comma-separated numbers")


def test_a_stray_file_named_like_a_checkpoint_is_ignored(copy):
    run = RunFolder(copy)
    (run.checkpoints / "policy_abc.msgpack").write_bytes(b"stray")
    (run.checkpoints / "policy_12.msgpack").write_bytes(b"stray")
    assert run.policy_steps() == [150, 300]
    assert load_policy(copy).step == 300  # type: ignore[attr-defined]
    assert (
        evaluate_run(
            copy, EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1)
        ).last.step
        == 300
    )


def _corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flipped":
        flipped = bytearray(data)
        flipped[len(flipped) // 2] ^= 0xFF
        path.write_bytes(bytes(flipped))
    else:
        path.write_bytes(np.random.default_rng(0).bytes(len(data)))


def _unfinish(run: RunFolder) -> None:
    """Make a finished run resumable (its summary removed) to test the resume's checks."""
    run.summary.unlink()


@pytest.mark.long
@pytest.mark.parametrize("how", ["truncated", "flipped", "random"])
def test_a_damaged_replay_buffer_is_one_line_without_unsafe_advice(how, copy, capsys, monkeypatch):
    run = RunFolder(copy)
    _unfinish(run)
    _corrupt(run.latest_state_dir() / BUFFER, how)
    for manifest in (True, False):
        if not manifest:  # a folder whose manifest was rebuilt: the content checks still hold
            run.manifest_file.unlink()
            run.rebuild_manifest(10**9)
        code, _, err = run_cli(
            ["train", "--resume", str(copy), "--no-progress"], capsys, monkeypatch
        )
        assert_one_line_error(code, err, "replay buffer")
        assert "allow_pickle" not in err and "pickle" not in err.replace("no pickle", "")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("loop_type", "'episode' has the wrong type"),
        ("rng_garbage", "rng_state is not a PCG64 state"),
        ("pointer_list", "training state pointer"),
        ("config_no_hp", "missing hyperparameters"),
        ("config_steps_abc", "steps must be an integer"),
    ],
)
def test_damaged_state_and_config_files_are_one_line(damage, message, copy, capsys, monkeypatch):
    run = RunFolder(copy)
    _unfinish(run)
    loop_file = run.latest_state_dir() / LOOP
    loop = json.loads(loop_file.read_text())
    config = json.loads(run.config.read_text())
    if damage == "loop_type":
        write_json(loop_file, {**loop, "episode": "3"})
    elif damage == "rng_garbage":
        write_json(loop_file, {**loop, "rng_state": {"bit_generator": "PCG64", "state": "x"}})
    elif damage == "pointer_list":
        write_json(run.state_pointer, ["state_000000300"])
    elif damage == "config_no_hp":
        write_json(run.config, {k: v for k, v in config.items() if k != "hyperparameters"})
    else:
        write_json(run.config, {**config, "steps": "abc"})
    run.manifest_file.unlink()  # reach the content checks (the manifest would catch edits first)
    run.rebuild_manifest(10**9)
    code, _, err = run_cli(["train", "--resume", str(copy), "--no-progress"], capsys, monkeypatch)
    assert_one_line_error(code, err, message)
    if damage.startswith("config"):
        for command in (["evaluate", str(copy), "--no-progress"], ["report", str(copy)]):
            code, out, err = run_cli(command, capsys, monkeypatch)
            assert "Traceback" not in err
            assert code == 2 or "left out" in out, (command, out, err)


@pytest.mark.parametrize("damage", ["non_utf8", "deleted"])
def test_a_damaged_or_deleted_training_log_neither_breaks_resume_nor_report(
    damage, copy, capsys, monkeypatch
):
    run = RunFolder(copy)
    if damage == "deleted":
        run.metrics.unlink()
    else:
        run.metrics.write_bytes(run.metrics.read_bytes() + b"\xff\xfe{broken\n")
    code, _, err = run_cli(["report", str(copy), "--out", str(copy / "r")], capsys, monkeypatch)
    assert code == 0 and "Traceback" not in err, err
    _unfinish(run)
    code, _, err = run_cli(["train", "--resume", str(copy), "--no-progress"], capsys, monkeypatch)
    assert code == 0, err


@pytest.mark.parametrize(
    "summary",
    [{"scenario": "InvertedPendulum-1"}, {"last": {"worst": "x", "average": 1, "reference": 1}}],
)
def test_a_damaged_evaluation_summary_is_left_out_or_refused(summary, copy, capsys, monkeypatch):
    run = RunFolder(copy)
    write_json(run.evaluation_summary, summary)
    code, _, err = run_cli(["render", str(copy), "--worst"], capsys, monkeypatch)
    assert_one_line_error(code, err, "corrupt evaluation summary")
    code, _, err = run_cli(["report", str(copy)], capsys, monkeypatch)
    assert_one_line_error(code, err, "no evaluated run")


def test_a_truncated_evaluation_array_is_one_line_then_recomputed(copy, capsys, monkeypatch):
    run = RunFolder(copy)
    _corrupt(run.grid(300).with_suffix(".npz"), "truncated")
    code, _, err = run_cli(["report", str(copy), "--out", str(copy / "r")], capsys, monkeypatch)
    assert_one_line_error(code, err, "corrupt evaluation arrays", "delete it to recompute it")
    args = ["evaluate", str(copy), "--points", "2", "--episodes", "1", "--workers", "1"]
    code, _, err = run_cli([*args, "--no-progress"], capsys, monkeypatch)
    assert code == 0 and "re-evaluating step 300" in err, err


@pytest.mark.parametrize("kind", ["file", "unrelated"])
def test_a_run_dir_that_is_a_file_or_holds_other_files_is_refused(
    kind, tmp_path, capsys, monkeypatch
):
    target = tmp_path / "target"
    if kind == "file":
        target.write_text("x")
    else:
        target.mkdir()
        (target / "notes.txt").write_text("mine")
    code, _, err = run_cli(_train_args(target), capsys, monkeypatch)
    assert_one_line_error(code, err, "is a file" if kind == "file" else "is not empty")
    assert target.is_file() or sorted(p.name for p in target.iterdir()) == ["notes.txt"]


def test_seeds_are_all_checked_before_any_folder_is_created(tmp_path, capsys, monkeypatch):
    existing = tmp_path / run_name("InvertedPendulum-1", "m2td3", 1)
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    args = _train_args(tmp_path, "--seeds", "2,1")
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert_one_line_error(code, err, "is not empty")
    assert not (tmp_path / run_name("InvertedPendulum-1", "m2td3", 2)).exists()


@pytest.mark.parametrize(
    "omega", [[[0.5], [2.0]], [[0.5, 2.0]], ["0.5", "2.0"], [True, 2.0], np.array([1, 0], bool)]
)
def test_omega_must_be_a_real_vector_of_the_scenarios_dimension(omega):
    env = gym.make("m2td3/Hopper-2-v0")
    with pytest.raises(M2TD3Error, match=r"omega (must be a vector of 2 number\(s\)|has shape)"):
        env.reset(seed=0, options={"omega": omega})
    env.close()


def test_a_full_disk_is_one_line(finished, tmp_path):
    """RLIMIT_FSIZE stands for a full disk (it binds root too; a read-only folder does not)."""
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (300, 300))  # config.json is larger

    args = [sys.executable, "-m", "m2td3.cli", *_train_args(tmp_path / "run")]
    out = subprocess.run(
        args, capture_output=True, text=True, env=ENV, preexec_fn=limit, timeout=300
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().count("\n") == 0 and "cannot write" in out.stderr


_SWEEP = [
    sys.executable, "-m", "m2td3.cli", "sweep", "--algorithms", "td3", "--scenarios",
    "InvertedPendulum-1", "--seeds", "0", "--scale", "0.05",
]  # fmt: skip


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split()[2] == "Z")


def test_killing_a_sweep_kills_its_jobs(tmp_path):
    root = tmp_path / "sweep"
    sweep = subprocess.Popen([*_SWEEP, "--root", str(root)], env=ENV, stdout=subprocess.DEVNULL)
    status_file = root / "sweep.json"
    pid = None
    try:
        for _ in range(600):  # wait until the job's process is recorded (no fixed sleep)
            if status_file.exists():
                with contextlib.suppress(json.JSONDecodeError):
                    pid = json.loads(status_file.read_text())["jobs"][0].get("pid")
            if pid:
                break
            time.sleep(0.1)
        assert pid, "the sweep never started its job"
        assert json.loads(status_file.read_text())["jobs"][0]["status"] == "running"
    finally:
        sweep.send_signal(signal.SIGKILL)
        sweep.wait()
    for _ in range(100):
        if not _alive(pid):
            break
        time.sleep(0.1)
    assert not _alive(pid), "the job outlived its sweep"


def test_a_rerun_never_starts_a_job_whose_folder_is_locked(tmp_path):
    root = tmp_path / "sweep"
    lock = RunFolder(root / run_name("InvertedPendulum-1", "td3", 0)).lock_file
    with lock_held_by_another_process(lock) as holder:
        out = subprocess.run(
            [*_SWEEP, "--root", str(root)], capture_output=True, text=True, env=ENV, timeout=300
        )
        assert out.returncode == 1
        status = json.loads((root / "sweep.json").read_text())["jobs"][0]
        assert status["status"] == "failed" and f"in use by process {holder.pid}" in status["error"]
        assert not RunFolder(lock.parent).is_run()
