"""`m2td3 evaluate --policy MODULE:ATTR`: any policy function's worst case, beside trained runs."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import fake_evaluated_run, run_cli

from m2td3.evaluation.grid import evaluate_policy
from m2td3.reporting.report import write_report
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.grid import GridEvaluation
from m2td3.training.loop import train

POLICIES = """
import numpy as np

def make_zero():  # a factory: called once, returns act
    return lambda obs: np.zeros((len(obs), 1))

def push(obs):  # an act function itself
    return np.full((len(obs), 1), 0.5)

def wrong_shape(obs):
    return np.zeros((len(obs), 3))

def not_finite(obs):
    return np.full((len(obs), 1), np.nan)
"""


@pytest.fixture
def policies(tmp_path):
    path = tmp_path / "policies.py"
    path.write_text(POLICIES)
    return path


def _evaluate(policies, attr, out, capsys, monkeypatch, *extra):
    args = ["evaluate", "--policy", f"{policies}:{attr}", "--scenario", "InvertedPendulum-1",
            "--points", "2", "--episodes", "2", "--workers", "1", "--out", str(out),
            "--no-progress", *extra]  # fmt: skip
    return run_cli(args, capsys, monkeypatch)


def test_a_file_policy_is_evaluated_like_a_run_and_reported_under_its_label(
    policies, tmp_path, capsys, monkeypatch
):
    code, out, err = _evaluate(policies, "make_zero", tmp_path / "zero", capsys, monkeypatch,
                               "--label", "zero-policy")  # fmt: skip
    assert code == 0, err
    direct = evaluate_policy(lambda obs: np.zeros((len(obs), 1)), "InvertedPendulum-1", 2, 2)
    assert f"R_worst {direct.worst:.1f}" in out and "zero-policy on InvertedPendulum-1" in out
    run = RunFolder(tmp_path / "zero")
    assert run.is_external() and run.grid(0).with_suffix(".npz").exists()
    made = GridEvaluation.load(run.grid(0)).meta["provenance"]  # who made it, as for a run's
    assert made["invocation"]["argv"][:3] == ["m2td3", "evaluate", "--policy"]
    assert made["versions"]["m2td3"] and made["python"].count(".") == 2
    code, _, err = _evaluate(policies, "push", tmp_path / "push", capsys, monkeypatch)
    assert code == 0, err
    rows = write_report([tmp_path], tmp_path / "report")["rows"]
    labels = {row["algorithm"]: row for row in rows}
    assert set(labels) == {
        "zero-policy, eval 2 pts × 2 ep, eval seed 0",
        "push, eval 2 pts × 2 ep, eval seed 0",
    }
    assert labels["zero-policy, eval 2 pts × 2 ep, eval seed 0"]["worst"] == pytest.approx(
        direct.worst
    )


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_such_module_xyz:act", "cannot import module 'no_such_module_xyz'"),
        ("{file}:missing", "has no attribute 'missing'"),
        ("{file}:wrong_shape", "returned actions of shape (2, 3); expected (2, 1)"),
        ("{file}:not_finite", "returned a non-finite action"),
        ("{file}", "--policy takes MODULE:ATTR"),
        ("/nowhere/p.py:act", "no such file"),
    ],
)
def test_bad_policies_are_one_line_each(spec, message, policies, tmp_path, capsys, monkeypatch):
    args = ["evaluate", "--policy", spec.format(file=policies), "--scenario",
            "InvertedPendulum-1", "--out", str(tmp_path / "o"), "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err.strip().count("\n") == 0 and message in err, err
    assert not (tmp_path / "o").exists()


def test_a_policy_file_python_cannot_import_is_one_line(tmp_path, capsys, monkeypatch):
    # importlib finds no loader for a file without a Python suffix: once an AttributeError
    # traceback ('NoneType' object has no attribute 'name'), now one line.
    source = tmp_path / "policy.txt"
    source.write_text("def act(obs):\n    return 0.0 * obs[:, :1]\n")
    args = ["evaluate", "--policy", f"{source}:act", "--scenario", "InvertedPendulum-1",
            "--out", str(tmp_path / "o"), "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert f"--policy: {source} is not a Python file" in err, err
    assert not (tmp_path / "o").exists()


# -- train seeds, reports at any depth, `evaluate runs/*/` beside external evaluations ----------
IP = "InvertedPendulum-1"

SEEDED = """
import numpy as np

def make_act(train_seed):  # the seed picks the policy, as loading f"td3_s{train_seed}.zip" would
    gain = 0.5 * train_seed

    def act(obs):
        return np.clip(gain * (2.0 * obs[:, 1:2] + 0.3 * obs[:, 3:4]), -3.0, 3.0)

    return act
"""


def _external_args(spec: str, *extra: str) -> list[str]:
    return ["evaluate", "--policy", spec, "--scenario", IP, "--points", "2", "--episodes", "2",
            "--workers", "1", "--no-progress", *extra]  # fmt: skip


def test_train_seeds_of_a_label_form_one_row_found_at_any_depth(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("seeded.py").write_text(SEEDED)
    for train_seed in (1, 2):
        args = _external_args("seeded.py:make_act", "--label", "sb3-td3", "--train-seed",
                              str(train_seed))  # fmt: skip
        code, out, err = run_cli(args, capsys, monkeypatch)
        assert code == 0, err
        folder = f"runs/external/{IP}__sb3-td3__s{train_seed}"  # one folder per train seed
        assert f"results: {folder}" in out and f"(seed {train_seed})" in out
    spec = importlib.util.spec_from_file_location("seeded_here", "seeded.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    worst = [evaluate_policy(module.make_act(s), IP, 2, 2).worst for s in (1, 2)]
    assert worst[0] != worst[1]  # two different policies, so the s.e. is not a constant
    # our runs two levels down; a run inside a run's own subfolder is never searched for
    for seed, value in ((0, 10.0), (1, 20.0)):
        run = fake_evaluated_run(Path("runs/sweep/batch"), f"{IP}__td3__s{seed}",
                                 TrainConfig.create(IP, "td3", seed=seed), value)  # fmt: skip
    fake_evaluated_run(run / "checkpoints", "decoy", TrainConfig.create(IP, "td3", seed=7), 99.0)
    code, out, err = run_cli(
        ["report", "runs", "--out", "rep", "--stats", "rliable", "--reps", "200"], capsys,
        monkeypatch,
    )  # fmt: skip
    assert code == 0, err
    rows = {
        r["algorithm"]: r for r in csv.DictReader(Path("rep/table.csv").read_text().splitlines())
    }
    assert set(rows) == {"td3", "sb3-td3, eval 2 pts × 2 ep, eval seed 0"}
    external = rows["sb3-td3, eval 2 pts × 2 ep, eval seed 0"]
    assert external["seeds"] == "2"
    assert float(external["worst"]) == pytest.approx(np.mean(worst))
    assert float(external["worst_se"]) == pytest.approx(np.std(worst, ddof=1) / np.sqrt(2))
    assert rows["td3"]["seeds"] == "2" and float(rows["td3"]["worst"]) == 15.0  # no decoy
    stats = list(csv.DictReader(Path("rep/stats.csv").read_text().splitlines()))
    iqm = {r["algorithm"]: r for r in stats if (r["metric"], r["statistic"]) == ("worst", "iqm")}
    assert set(iqm) == set(rows) and {r["runs"] for r in iqm.values()} == {"2"}


def test_another_train_seed_is_not_written_over_and_bad_seeds_are_one_line(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    Path("seeded.py").write_text(SEEDED)
    assert run_cli(_external_args("seeded.py:make_act", "--out", "o"), capsys, monkeypatch)[0] == 0
    before = Path("o/evaluation/summary.json").read_bytes()
    code, _, err = run_cli(
        _external_args("seeded.py:make_act", "--out", "o", "--train-seed", "3"), capsys,
        monkeypatch,
    )  # fmt: skip
    assert code == 2 and "holds train seed 0 of this policy, not --train-seed 3" in err, err
    assert Path("o/evaluation/summary.json").read_bytes() == before
    for value in ("-1", str(2**32)):
        code, _, err = run_cli(_external_args("seeded.py:make_act", "--train-seed", value),
                               capsys, monkeypatch)  # fmt: skip
        assert code == 2 and "--train-seed must be an integer in [0," in err, err
        assert err.strip().count("\n") == 0
    code, _, err = run_cli(["evaluate", "o", "--train-seed", "2"], capsys, monkeypatch)
    assert code == 2 and "--train-seed: for --policy only" in err


READS_A_MISSING_FILE = {
    "import": 'open("weights.zip", "rb")\ndef act(obs):\n    return obs[:, :1] * 0\n',
    "factory": 'def act():\n    open("weights.zip", "rb")\n',
    "act": 'def act(obs):\n    open("weights.zip", "rb")\n',
}


@pytest.mark.parametrize("where", sorted(READS_A_MISSING_FILE))
def test_a_file_the_policy_cannot_read_is_named_as_a_read(where, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("reader.py").write_text(READS_A_MISSING_FILE[where])
    code, _, err = run_cli(_external_args("reader.py:act"), capsys, monkeypatch)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert f"cannot read weights.zip (relative to the working folder {tmp_path})" in err, err
    assert "cannot write" not in err and "reader.py" in err


@pytest.mark.long
def test_evaluate_of_several_folders_skips_those_that_are_not_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("seeded.py").write_text(SEEDED)
    assert run_cli(_external_args("seeded.py:make_act"), capsys, monkeypatch)[0] == 0
    config = TrainConfig.create(
        IP, "m2td3", steps=300, checkpoint_interval=150, state_interval=10_000,
        overrides={"start_steps": 100, "hidden": (8, 8), "batch_size": 16, "buffer_size": 1000},
    )  # fmt: skip
    train(config, Path("runs/ip"))
    Path("runs/notes").mkdir()
    evaluate = ["evaluate", "--points", "2", "--episodes", "1", "--workers", "1", "--no-progress"]
    code, out, err = run_cli([*evaluate, "runs/external", "runs/ip", "runs/notes"], capsys,
                             monkeypatch)  # fmt: skip
    assert code == 0, err
    assert "m2td3 on InvertedPendulum-1" in out and RunFolder("runs/ip").evaluation_summary.exists()
    skipped = [line for line in err.splitlines() if line.startswith("skipped")]
    assert skipped == [
        "skipped runs/external: a folder of external policies' evaluations (`m2td3 evaluate "
        "--policy`), not runs",
        "skipped runs/notes: not a run folder (no config.json)",
    ], err
    # one rule for finding runs, the report's: at any depth, each run once, externals left alone
    code, out, err = run_cli([*evaluate, "runs", "runs/ip", "runs/notes"], capsys, monkeypatch)
    assert code == 0, err
    assert out.count("m2td3 on InvertedPendulum-1") == 1, out
    assert [line for line in err.splitlines() if line.startswith("skipped")] == [
        "skipped runs/notes: not a run folder (no config.json)"
    ], err
    code, _, err = run_cli([*evaluate, "runs/external", "runs/notes"], capsys, monkeypatch)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert err.startswith("error: no run folder to evaluate: runs/external: a folder of external")


def test_an_external_policy_is_evaluated_afresh_each_time(tmp_path, capsys, monkeypatch):
    """Nothing is cached (docs/evaluation.md): new weights in a file the source reads, with the
    source unchanged, give new results in the same folder."""
    monkeypatch.chdir(tmp_path)
    Path("weights.txt").write_text("0.0")
    Path("weighted.py").write_text(
        "import numpy as np\n\ndef make_act():\n    gain = float(open('weights.txt').read())\n"
        "    return lambda obs: np.clip(gain * (2.0 * obs[:, 1:2] + 0.3 * obs[:, 3:4]), -3, 3)\n"
    )
    worst = []
    for gain in ("0.0", "1.0"):
        Path("weights.txt").write_text(gain)
        code, _, err = run_cli(_external_args("weighted.py:make_act", "--out", "o"), capsys,
                               monkeypatch)  # fmt: skip
        assert code == 0, err
        worst.append(json.loads(Path("o/evaluation/summary.json").read_text())["last"]["worst"])
    assert worst[0] != worst[1]


def test_a_train_seed_that_cannot_reach_the_policy_is_refused(tmp_path, capsys, monkeypatch):
    """Issue 31 item 1: a factory without ``train_seed`` under ``--train-seed 1`` evaluated the
    same model again, and the report averaged it with itself (``172.9 ± 0.0``)."""
    monkeypatch.chdir(tmp_path)
    Path("plain.py").write_text(
        "import numpy as np\n\ndef make_act():\n    return lambda obs: np.zeros((len(obs), 1))\n"
    )
    code, _, err = run_cli(_external_args("plain.py:make_act", "--train-seed", "1"), capsys,
                           monkeypatch)  # fmt: skip
    assert code == 2 and err.count("\n") == 1, err
    assert "--train-seed 1: " in err and "has no train_seed parameter" in err
    assert not Path("runs").exists()
    assert run_cli(_external_args("plain.py:make_act"), capsys, monkeypatch)[0] == 0  # seed 0
