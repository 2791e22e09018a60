"""The training loop on real MuJoCo with tiny budgets: run folder, determinism, resume after an
interruption (in process and with SIGKILL), load_policy, the CLI, and every bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY, final_state_bytes, tiny_config, without_rates

from m2td3.errors import M2TD3Error
from m2td3.run_folder import (
    RunFolder,
    load_policy,
    load_pytree,
    read_config,
    read_json,
    read_metrics,
    run_name,
    sha256_of,
)
from m2td3.run_folder.state import LEARNER
from m2td3.training.loop import train


def _saved_state_step(run_dir: Path) -> int:
    """The step of the state the pointer names (what a resume starts from)."""
    return read_json(RunFolder(run_dir).state_pointer)["step"]


@pytest.mark.parametrize(
    "algorithm", ["td3", "dr", "m2td3", "soft-m2td3", "m2ddpg", "m3ddpg", "rarl-td3"]
)
@pytest.mark.long
def test_each_algorithm_writes_a_complete_run_folder(tmp_path, algorithm):
    run = tmp_path / "run"
    result = train(tiny_config(algorithm, scenario="Hopper-1", steps=600), run)
    files = RunFolder(run)
    assert result.steps == 600 and files.summary.exists()
    config = read_json(files.config)
    assert config["algorithm"] == algorithm and config["hyperparameters"]["hidden"] == [32, 32]
    assert files.policy_steps() == [300, 600]
    assert list(files.tensorboard.glob("events.out.tfevents.*"))
    # every checkpoint and the state's files are recorded with their SHA-256
    manifest = files.manifest()
    for path in (files.policy(300), files.policy(600), files.latest_state_dir() / LEARNER):
        assert manifest[path.relative_to(run).as_posix()] == sha256_of(path)
    train_logs = read_metrics(run, "train")
    episodes = read_metrics(run, "episode")
    assert [r["step"] for r in train_logs] == list(range(100, 601, 100))
    assert all(np.isfinite(r["critic_loss"]) for r in train_logs)
    assert episodes and all(0.1 <= e["omega"][0] <= 3.0 for e in episodes)
    if algorithm in ("m2td3", "soft-m2td3", "m2ddpg"):
        assert np.array(train_logs[-1]["candidate_omega"]).shape == (5, 1)
        assert abs(sum(train_logs[-1]["candidate_prob"]) - 1) < 1e-5
    if algorithm == "td3":  # trained at the reference parameter only
        assert {tuple(e["omega"]) for e in episodes} == {(1.0,)}
    policy = load_policy(run)
    action = policy(np.zeros(11))
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    assert policy(np.zeros((4, 11))).shape == (4, 3)


@pytest.mark.long
def test_same_seed_gives_identical_parameters_and_logs(tmp_path):
    a = train(tiny_config(), tmp_path / "a")
    b = train(tiny_config(), tmp_path / "b")
    assert final_state_bytes(a.run_dir) == final_state_bytes(b.run_dir)
    assert without_rates(read_metrics(a.run_dir)) == without_rates(read_metrics(b.run_dir))
    c = train(tiny_config(seed=4), tmp_path / "c")
    assert final_state_bytes(c.run_dir) != final_state_bytes(a.run_dir)


def test_resume_after_interruption_equals_the_uninterrupted_run(tmp_path):
    full = train(tiny_config(), tmp_path / "full")
    cut = tmp_path / "cut"
    partial = train(tiny_config(), cut, stop_after=620)  # dies mid-run, after a state save
    assert partial.steps == 620
    saved_step = _saved_state_step(cut)
    assert 250 <= saved_step < 620
    resumed = train(tiny_config(), cut, resume=True)
    assert resumed.steps == 900
    assert final_state_bytes(cut) == final_state_bytes(full.run_dir)
    assert without_rates(read_metrics(cut)) == without_rates(read_metrics(full.run_dir))


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "m2td3.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )


@pytest.mark.long
def test_sigkill_then_cli_resume_reaches_the_uninterrupted_parameters(tmp_path):
    args = [
        "train",
        "--scenario",
        "InvertedPendulum-1",
        "--algorithm",
        "m2td3",
        "--seed",
        "3",
        "--steps",
        "2500",
        "--checkpoint-interval",
        "500",
        "--state-interval",
        "250",
        "--log-interval",
        "100",
        "--no-progress",
    ]
    for key, value in {**TINY, "hidden": "32,32"}.items():
        args += ["--set", f"{key}={value}"]
    reference = _cli(*args, "--run-dir", str(tmp_path / "ref"))
    assert reference.returncode == 0, reference.stderr
    victim_dir = tmp_path / "victim"
    victim = subprocess.Popen(
        [sys.executable, "-m", "m2td3.cli", *args, "--run-dir", str(victim_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    victim_run = RunFolder(victim_dir)
    deadline = time.time() + 300
    while time.time() < deadline and victim.poll() is None:
        if victim_run.state_pointer.exists() and _saved_state_step(victim_dir) >= 750:
            break
        time.sleep(0.05)
    assert victim.poll() is None, "the run finished before it could be killed"
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait()
    assert not victim_run.finished()
    resumed = _cli("train", "--resume", str(victim_dir), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert final_state_bytes(victim_dir) == final_state_bytes(tmp_path / "ref")
    ref_policy = RunFolder(tmp_path / "ref").policy(2500).read_bytes()
    assert victim_run.policy(2500).read_bytes() == ref_policy


@pytest.mark.long
@pytest.mark.parametrize("algorithm", ["dr", "m3ddpg", "rarl-trpo"])
def test_cli_train_smoke_and_scenarios_table(tmp_path, algorithm):
    settings = ["start_steps=150", "hidden=16,16", "trpo_batch_steps=100"]
    out = _cli(
        "train",
        "--scenario",
        "Hopper-1",
        "--algorithm",
        algorithm,
        "--steps",
        "300",
        *(arg for item in settings for arg in ("--set", item)),
        "--log-interval",
        "100",
        "--run-dir",
        str(tmp_path / "r"),
        "--no-progress",
    )
    assert out.returncode == 0, out.stderr
    assert f"{algorithm} on Hopper-1: 300 steps" in out.stdout
    assert load_policy(tmp_path / "r").step == 300  # type: ignore[attr-defined]
    table = _cli("scenarios")
    assert table.returncode == 0
    for name in ("Ant-3", "HumanoidStandup-3", "SmallHopper-1", "5,000,000"):
        assert name in table.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "Hopper-9"], "unknown scenario 'Hopper-9'; choose one of: Ant-1"),
        (["--scenario", "Hopper-1", "--algorithm", "ppo"], "unknown algorithm 'ppo'; choose one"),
        (["--scenario", "Hopper-1", "--preset", "fast"], "unknown preset 'fast'; choose one of"),
        (["--scenario", "Hopper-1", "--set", "lr=1"], "--set expects name=value with name one of"),
        (["--scenario", "Hopper-1", "--set", "batch_size=big"], "--set batch_size: expected int"),
        (["--scenario", "Hopper-1", "--steps", "0"], "steps must be >= 1"),
        ([], "--scenario is required"),
    ],
)
def test_cli_bad_input_is_one_clear_line(tmp_path, args, message):
    out = _cli("train", *args, "--run-dir", str(tmp_path / "x"), "--no-progress")
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and message in out.stderr, out.stderr


def test_resume_refuses_a_different_config_and_names_the_fields(tmp_path):
    run = tmp_path / "run"
    train(tiny_config(steps=300), run, stop_after=150)
    out = _cli(
        "train", "--resume", str(run), "--seed", "9", "--set", "lr_actor=0.1", "--no-progress"
    )
    assert out.returncode == 2
    assert "config differs in seed, hyperparameters.lr_actor" in out.stderr
    with pytest.raises(M2TD3Error, match="config differs in steps"):
        train(tiny_config(steps=400), run, resume=True)
    missing = _cli("train", "--resume", str(tmp_path / "nope"), "--no-progress")
    assert missing.returncode == 2 and "no run folder at" in missing.stderr, missing.stderr


def test_a_new_run_goes_into_an_empty_or_new_folder_only(tmp_path):
    train(tiny_config(steps=150), tmp_path / "run")
    with pytest.raises(M2TD3Error, match="already holds a run; use --resume or another folder"):
        train(tiny_config(steps=150), tmp_path / "run")
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("keep me")
    with pytest.raises(M2TD3Error, match="is not empty and holds no run"):
        train(tiny_config(steps=150), other)
    assert not RunFolder(other).is_run() and (other / "todo.txt").read_text() == "keep me"
    (tmp_path / "empty").mkdir()
    assert train(tiny_config(steps=150), tmp_path / "empty").steps == 150


def test_load_policy_errors(tmp_path):
    run = tmp_path / "run"
    train(tiny_config(steps=300), run)
    files = RunFolder(run)
    with pytest.raises(
        M2TD3Error, match="has no checkpoint at step 7; choose last, all or steps among 300"
    ):
        load_policy(run, 7)
    files.policy(300).write_bytes(b"\x00garbage")
    with pytest.raises(M2TD3Error, match=r"policy checkpoint .+ is corrupt: its SHA-256 differs"):
        load_policy(run)
    files.manifest_file.unlink()  # a rebuilt manifest records the garbage: the bytes are checked
    files.rebuild_manifest(300)
    with pytest.raises(M2TD3Error, match="corrupt policy checkpoint"):
        load_policy(run)
    with pytest.raises(M2TD3Error, match="no run folder at"):
        load_policy(tmp_path / "elsewhere")


def test_non_finite_loss_stops_the_run_and_keeps_the_last_good_state(tmp_path):
    run = tmp_path / "run"
    config = tiny_config(steps=600, lr_critic=1e30, state_interval=50, log_interval=20)
    with pytest.raises(
        M2TD3Error, match=r"(critic|actor)_loss is -?(nan|inf) at step \d+; stopped"
    ):
        train(config, run)
    assert _saved_state_step(run) < 120  # saved before learning diverged
    from m2td3.training.loop import build

    algorithm = build(config)
    template = algorithm.init(np.zeros(2, np.uint32))
    state = load_pytree(RunFolder(run).latest_state_dir() / LEARNER, template)
    assert np.all(np.isfinite(np.asarray(state.nets.critic)))


def test_k_seeds_in_one_process_reproduce_single_seed_runs(tmp_path):
    """K = 2 seeds with vmapped updates give each seed the run it gets alone (float tolerance),
    and each folder is a normal, resumable single-seed run folder."""
    from m2td3.training.loop import train_seeds

    config = tiny_config(steps=500, seed=0)
    batched = train_seeds(config, [3, 4], [tmp_path / "k3", tmp_path / "k4"])
    for seed, result in zip((3, 4), batched):
        alone = train(tiny_config(steps=500, seed=seed), tmp_path / f"alone{seed}")
        np.testing.assert_allclose(
            np.asarray(result.state.nets.actor),
            np.asarray(alone.state.nets.actor),
            rtol=1e-4,
            atol=1e-5,
        )
        np.testing.assert_allclose(
            np.asarray(result.state.nets.critic),
            np.asarray(alone.state.nets.critic),
            rtol=1e-4,
            atol=1e-5,
        )
        assert RunFolder(result.run_dir).policy_steps() == RunFolder(alone.run_dir).policy_steps()
        episodes = read_metrics(result.run_dir, "episode")
        assert [e["length"] for e in episodes] == [
            e["length"] for e in read_metrics(alone.run_dir, "episode")
        ]
        assert read_config(result.run_dir).seed == seed


def test_cli_trains_several_seeds_in_one_process(tmp_path):
    out = _cli(
        "train",
        "--scenario",
        "InvertedPendulum-1",
        "--seeds",
        "0-1",
        "--steps",
        "200",
        "--set",
        "start_steps=100",
        "--set",
        "hidden=8,8",
        "--run-dir",
        str(tmp_path),
        "--no-progress",
    )
    assert out.returncode == 0, out.stderr
    for seed in (0, 1):
        folder = tmp_path / run_name("InvertedPendulum-1", "m2td3", seed)
        assert read_config(folder).seed == seed
        assert load_policy(folder).step == 200  # type: ignore[attr-defined]
