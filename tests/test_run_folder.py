"""The run folder cannot silently lie (issue 10): every damaged, swapped, stale or contested file
is either handled correctly or refused with one line. Failures are injected at named crash
points (``M2TD3_CRASH_AT``), never raced."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import fake_evaluated_run, lock_held_by_another_process

from m2td3.errors import M2TD3Error
from m2td3.evaluation.runs import evaluate_run
from m2td3.reporting.report import write_report
from m2td3.run_folder import (
    ReportFolder,
    RunFolder,
    TrainConfig,
    exclusive,
    load_policy,
    read_config,
    read_metrics,
    save_pytree,
    write_json,
)
from m2td3.run_folder.files import CRASH_ENV, load_pytree
from m2td3.run_folder.request import EvaluationRequest
from m2td3.run_folder.state import LOOP, read_loop
from m2td3.training.loop import LoopState, build, train

TINY = {"start_steps": 100, "hidden": (16, 16), "buffer_size": 2000, "batch_size": 32}
ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def config(steps=400, seed=1, preset="paper", state_interval=150, **overrides) -> TrainConfig:
    return TrainConfig.create(
        "InvertedPendulum-1",
        "m2td3",
        seed=seed,
        preset=preset,
        steps=steps,
        checkpoint_interval=200,
        state_interval=state_interval,
        log_interval=50,
        overrides={**TINY, **overrides},
    )


def cli_train(run_dir: Path, cfg: TrainConfig, crash_at: str | None = None, resume=False):
    """Train through the CLI in a subprocess, optionally dying at a named crash point."""
    if resume:
        args = ["train", "--resume", str(run_dir)]
    else:
        sets = [
            f"{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in TINY.items()
        ]
        args = [
            "train", "--scenario", cfg.scenario, "--algorithm", cfg.algorithm,
            "--seed", str(cfg.seed), "--steps", str(cfg.steps),
            "--checkpoint-interval", str(cfg.checkpoint_interval),
            "--state-interval", str(cfg.state_interval), "--log-interval", str(cfg.log_interval),
            *(a for s in sets for a in ("--set", s)), "--run-dir", str(run_dir),
        ]  # fmt: skip
    env = {**ENV, CRASH_ENV: crash_at} if crash_at else ENV
    return subprocess.run(
        [sys.executable, "-m", "m2td3.cli", *args, "--no-progress"],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip


def _records(run_dir: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "steps_per_second"} for r in read_metrics(run_dir)]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train(config(), run_dir)
    return run_dir


def test_edited_hidden_in_config_is_refused_not_loaded_into_a_smaller_network(tmp_path):
    run_dir = tmp_path / "run"
    train(config(), run_dir, stop_after=200)
    run = RunFolder(run_dir)
    data = json.loads(run.config.read_text())
    data["hyperparameters"]["hidden"] = [4, 4]
    run.config.write_text(json.dumps(data))
    with pytest.raises(M2TD3Error, match=r"config.json was changed after the run started"):
        read_config(run)
    manifest = run.manifest()  # past the config's hash (as in a folder from before it existed)
    write_json(run.manifest_file, {k: v for k, v in manifest.items() if k != "config.json"})
    edited = read_config(run)
    with pytest.raises(M2TD3Error, match=r"does not match this run's configuration .*expected"):
        train(edited, run_dir, resume=True)
    with pytest.raises(M2TD3Error, match="does not match this run's configuration"):
        load_policy(run_dir)


def test_every_loop_state_key_is_required_and_typed(tmp_path):
    path = tmp_path / LOOP
    complete = {"step": 5, "episode": 2, "last_episode_length": 3, "wall_seconds": 1.5}
    complete["rng_state"] = np.random.Generator(np.random.PCG64(0)).bit_generator.state
    write_json(path, complete)
    assert read_loop(path, LoopState).episode == 2
    for key in complete:
        write_json(path, {k: v for k, v in complete.items() if k != key})
        with pytest.raises(M2TD3Error, match=f"the key '{key}' is missing"):
            read_loop(path, LoopState)
    write_json(path, {**complete, "episode": "2"})
    with pytest.raises(M2TD3Error, match="'episode' has the wrong type"):
        read_loop(path, LoopState)
    write_json(path, {**complete, "rng_state": {"bit_generator": "PCG64", "state": 3}})
    with pytest.raises(M2TD3Error, match="rng_state is not a PCG64 state"):
        read_loop(path, LoopState)


@pytest.mark.long
def test_a_missing_key_in_a_saved_loop_state_stops_the_resume(tmp_path):
    run_dir = tmp_path / "run"
    train(config(), run_dir, stop_after=200)
    run = RunFolder(run_dir)
    loop_file = run.latest_state_dir() / LOOP
    data = json.loads(loop_file.read_text())
    del data["episode"]
    loop_file.write_text(json.dumps(data))  # the manifest catches the edit first
    with pytest.raises(M2TD3Error, match=r"loop state .* is corrupt: its SHA-256 differs"):
        train(config(), run_dir, resume=True)
    run.manifest_file.unlink()  # a rebuilt manifest (it records the edit): the key check holds
    run.rebuild_manifest(400)
    with pytest.raises(M2TD3Error, match="the key 'episode' is missing"):
        train(config(), run_dir, resume=True)


def test_a_flipped_byte_in_a_checkpoint_is_detected(finished, tmp_path):
    run_dir = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(finished), str(run_dir)], check=True)
    run = RunFolder(run_dir)
    path = run.policy(400)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(M2TD3Error, match=r"policy checkpoint .* is corrupt: its SHA-256 differs"):
        load_policy(run_dir)
    load_policy(run_dir, 200)  # the untouched checkpoint still loads


@pytest.mark.long
def test_a_swapped_policy_is_re_evaluated_or_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train(config(seed=1), a)
    train(config(seed=2), b)
    first = evaluate_run(
        a, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    ).last
    run_a, run_b = RunFolder(a), RunFolder(b)
    run_a.policy(400).write_bytes(run_b.policy(400).read_bytes())
    with pytest.raises(M2TD3Error, match="is corrupt: its SHA-256 differs"):
        evaluate_run(
            a, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )
    run_a.manifest_file.unlink()  # rebuilt: it records the swap; the cache key still decides
    run_a.rebuild_manifest(400)
    notices: list[str] = []
    second = evaluate_run(
        a,
        EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1),
        notice=notices.append,
    ).last
    expected = evaluate_run(
        b, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    ).last
    assert second.policy_sha256 == expected.policy_sha256 != first.policy_sha256
    assert second.worst == expected.worst and second.average == expected.average
    assert notices and "differs in policy_sha256" in notices[0]


def test_a_cached_grid_of_another_scenario_is_never_reused(finished, tmp_path):
    run_dir = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(finished), str(run_dir)], check=True)
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    )
    grid = RunFolder(run_dir).grid(400)
    cached = json.loads(grid.with_suffix(".json").read_text())
    with np.load(grid.with_suffix(".npz")) as data:  # the key lives inside the array file
        arrays = {name: data[name] for name in data.files}
    other = {**cached, "scenario": "InvertedPendulum-2", "worst": -1.0}
    np.savez(grid.with_suffix(".npz"), **{**arrays, "summary_json": np.array(json.dumps(other))})
    notices: list[str] = []
    summary = evaluate_run(
        run_dir,
        EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1),
        notice=notices.append,
    )
    assert summary.last.worst == cached["worst"] and "differs in scenario" in notices[0]


@pytest.mark.long
def test_non_finite_parameters_are_never_saved_and_never_evaluated(tmp_path):
    run_dir = tmp_path / "run"
    diverging = config(steps=400, lr_critic=1e30, state_interval=50)
    with pytest.raises(
        M2TD3Error, match=r"stopped \((the last finite checkpoint is|no checkpoint)"
    ):
        train(diverging, run_dir)
    run = RunFolder(run_dir)
    for step in run.policy_steps():  # every checkpoint written is finite
        assert load_policy(run_dir, step)(np.zeros(4)).shape == (1,)
    # A NaN policy put in place by hand (and recorded) is refused by the evaluation.
    good = tmp_path / "good"
    train(config(steps=200), good)
    run = RunFolder(good)
    algorithm = build(read_config(run))
    params = load_pytree(run.policy(200), algorithm.actor_template())
    nan_params = jax.tree.map(lambda x: x * np.nan, params)
    save_pytree(run.policy(200), nan_params)
    run.record([run.policy(200)])
    with pytest.raises(M2TD3Error, match="holds non-finite parameters"):
        evaluate_run(
            good, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )


def test_the_stop_message_says_when_there_is_no_finite_checkpoint(tmp_path):
    diverging = TrainConfig.create(
        "InvertedPendulum-1", "m2td3", seed=1, steps=400, checkpoint_interval=400,
        state_interval=50, log_interval=50, overrides={**TINY, "lr_critic": 1e30},
    )  # fmt: skip
    with pytest.raises(M2TD3Error, match=r"stopped \(no checkpoint was written\)"):
        train(diverging, tmp_path / "run")


@pytest.mark.long
def test_a_kill_between_pointer_and_old_state_removal_loses_and_duplicates_no_record(tmp_path):
    reference = tmp_path / "reference"
    assert cli_train(reference, config()).returncode == 0
    for point in ("state_written", "logs_flushed", "pointer_moved"):
        victim = tmp_path / point
        killed = cli_train(victim, config(), crash_at=point)
        assert killed.returncode == 137, killed.stderr
        assert not RunFolder(victim).finished()
        resumed = cli_train(victim, config(), resume=True)
        assert resumed.returncode == 0, resumed.stderr
        assert _records(victim) == _records(reference), point
        steps = [(r["kind"], r["step"]) for r in read_metrics(victim)]
        assert len(steps) == len(set(steps))  # no duplicate record


@pytest.mark.long
def test_a_kill_during_the_final_save_is_cleaned_up_and_a_finished_resume_changes_nothing(
    tmp_path,
):
    whole = config(state_interval=10_000)  # the only state save is the final one
    reference = tmp_path / "reference"
    assert cli_train(reference, whole).returncode == 0
    victim = tmp_path / "victim"
    assert cli_train(victim, whole, crash_at="state_written").returncode == 137
    run = RunFolder(victim)
    assert run.state_dirs() and run.latest_state_dir() is None  # a stale, unpointed state
    (run.checkpoints / ".policy_000000400.msgpack.abc.tmp").write_bytes(b"half")
    assert cli_train(victim, whole, resume=True).returncode == 0
    assert not list(run.checkpoints.glob(".*.tmp"))
    assert run.state_dirs() == [run.latest_state_dir()]
    summary = json.loads(run.summary.read_text())
    assert summary["last_episode_returns"]
    assert (
        summary["last_episode_returns"]
        == json.loads(RunFolder(reference).summary.read_text())["last_episode_returns"]
    )
    before = {p: p.stat().st_mtime_ns for p in run.root.rglob("*") if p.is_file()}
    time.sleep(0.01)
    again = cli_train(victim, whole, resume=True)
    assert again.returncode == 0, again.stderr
    after = {p: p.stat().st_mtime_ns for p in run.root.rglob("*") if p.is_file()}
    changed = [p for p in after if after[p] != before.get(p) and p != run.lock_file]
    assert changed == []


def test_a_second_writer_is_refused_naming_the_pid_and_a_dead_holder_is_taken_over(tmp_path):
    run_dir = tmp_path / "run"
    with lock_held_by_another_process(RunFolder(run_dir).lock_file) as holder:
        with pytest.raises(M2TD3Error, match=f"in use by process {holder.pid}"):
            train(config(steps=200), run_dir)
        assert not RunFolder(run_dir).is_run()  # nothing was written
    train(config(steps=200), run_dir)  # the dead holder's lock is taken over
    with exclusive(RunFolder(run_dir).lock_file, "run folder"):  # re-entrant within a process
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )


def test_paths_in_the_folder_must_stay_inside_it(finished, tmp_path):
    run_dir = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(finished), str(run_dir)], check=True)
    run = RunFolder(run_dir)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    for folder in ("../../elsewhere", str(outside), "state_latest.json", ["x"]):
        write_json(run.state_pointer, {"step": 400, "folder": folder})
        with pytest.raises(M2TD3Error, match="training state pointer"):
            run.latest_state_dir()
    write_json(run.state_pointer, ["not", "an", "object"])
    with pytest.raises(M2TD3Error, match="expected a JSON object"):
        run.latest_state_dir()
    attack = TrainConfig.create(
        "InvertedPendulum-1", "td3", steps=200,
        overrides=TINY, protagonist=f"{outside}@400",
    )  # fmt: skip
    with pytest.raises(M2TD3Error, match="must be RUN_DIR@STEP naming an existing run folder"):
        train(attack, tmp_path / "attack")


def test_two_configurations_under_one_root_are_two_rows_and_duplicates_are_left_out(tmp_path):
    def make(seed, preset="paper", steps=None, **hp):
        return TrainConfig.create(
            "InvertedPendulum-1", "m2td3", seed=seed, preset=preset, steps=steps, overrides=hp
        )

    fake_evaluated_run(tmp_path, "a0", make(0), 10.0)
    fake_evaluated_run(tmp_path, "a1", make(1), 20.0)
    fake_evaluated_run(tmp_path, "b0", make(0, "official-code", 100_000, start_steps=10_000), 100.0)
    fake_evaluated_run(tmp_path, "c0", make(0, omega_input="normalized"), 50.0)
    fake_evaluated_run(tmp_path, "dup", make(1), 999.0)  # a second run of seed 1
    result = write_report([tmp_path], tmp_path / "report")
    rows = {row["algorithm"]: row for row in result["rows"]}
    assert set(rows) == {
        "m2td3",
        "m2td3 (official-code) [start_steps=10000], 100k steps",
        "m2td3 [omega_input=normalized]",
    }
    assert rows["m2td3"]["seeds"] == 2 and rows["m2td3"]["worst"] == 15.0
    assert rows["m2td3 (official-code) [start_steps=10000], 100k steps"]["worst"] == 100.0
    assert np.isnan(rows["m2td3 [omega_input=normalized]"]["worst_se"])
    [left] = result["left_out"]
    assert left.run_dir.name == "dup" and "a second run of seed 1" in left.reason
    table = ReportFolder(tmp_path / "report").table_md.read_text()
    assert "| 50.0 |" in table and "Left out:" in table and "± nan" not in table


# -- the evaluation summary's schema, once (issue 19) ---------------------------------------------
def _summary_json() -> dict:
    point = {
        "step": 400, "worst": -1.5, "average": 2.0, "reference": 3.25, "worst_omega": [0.5, 2.0],
        "scenario": "Hopper-2", "policy_sha256": "ab" * 32, "points_per_dim": 2, "episodes": 1,
        "seed": 0,
    }  # fmt: skip
    return {
        "scenario": "Hopper-2", "algorithm": "m2td3", "seed": 3, "preset": "paper",
        "checkpoints": [{**point, "step": 200}, point], "last": point, "search": None,
    }  # fmt: skip


def test_evaluation_summary_round_trips_its_json_and_reads_older_points(tmp_path):
    from m2td3.run_folder.summary import EvaluationSummary

    data = _summary_json()
    summary = EvaluationSummary.from_json(data, tmp_path / "summary.json")
    assert summary.to_json() == data  # the file format is unchanged
    assert summary.last.worst_omega == (0.5, 2.0) and summary.point(200).step == 200
    assert summary.point(300) is None and summary.last.settings() == {
        "points_per_dim": 2, "episodes": 1, "seed": 0
    }  # fmt: skip
    del data["last"]["scenario"]  # written before points recorded their scenario
    assert EvaluationSummary.from_json(data, tmp_path / "s.json").last.scenario == "Hopper-2"


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda d: d.pop("last"), "'last' is missing"),
        (lambda d: d["last"].update(worst="x"), "'worst' must be finite"),
        (lambda d: d["last"].update(average=float("nan")), "'average' must be finite"),
        (lambda d: d["checkpoints"][0].update(worst_omega="a"), "checkpoint 0: 'worst_omega'"),
        (lambda d: d["last"].update(step=True), "'step'"),
        (lambda d: d.update(seed="0"), "'seed' must be an integer"),
        (lambda d: d.update(checkpoints={}), "'checkpoints' must be a list"),
    ],
)
def test_a_damaged_evaluation_summary_names_the_field_in_one_line(tmp_path, damage, named):
    from m2td3.run_folder.summary import CorruptSummary, EvaluationSummary

    data = _summary_json()
    damage(data)
    with pytest.raises(CorruptSummary, match=re.escape(named)) as error:
        EvaluationSummary.from_json(data, tmp_path / "summary.json")
    assert "\n" not in str(error.value) and "summary.json" in str(error.value)
