"""docs/evaluation.md's Stable-Baselines3 example, end to end, as written: train TD3 with SB3 on
our Gymnasium env, evaluate it with ``m2td3 evaluate --policy``, report it beside our runs.

Opt-in: skipped unless ``stable-baselines3`` is installed (it pulls in PyTorch, too heavy for CI;
``pip install stable-baselines3``). Two changes to the doc's text, both budgets: the training
block's ``total_timesteps=1_000_000`` becomes 300, and the evaluation command gets
``--points 2 --episodes 1``.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from helpers import run_cli

import m2td3

pytest.importorskip("stable_baselines3")

DOC = Path(__file__).resolve().parents[1] / "docs" / "evaluation.md"
BUDGET = "total_timesteps=1_000_000"


def fenced(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)


def test_the_sb3_example_of_the_docs_runs_end_to_end(tmp_path, monkeypatch, capsys):
    text = DOC.read_text()
    [policy_file] = [b for b in fenced(text, "python") if b.startswith("# sb3_policy.py")]
    [training] = [b for b in fenced(text, "python") if "model.learn(" in b]
    example = "m2td3 evaluate --policy sb3_policy.py:make_act --scenario Hopper-2 --label sb3-td3"
    [command] = sorted(  # the same command line in two blocks of the doc
        {
            line.split("#")[0].strip()
            for b in fenced(text, "bash")
            for line in b.splitlines()
            if line.strip().startswith(example)
        }
    )
    assert training.count(BUDGET) == 1  # the only change to the block is its budget
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sb3_policy.py").write_text(policy_file)
    exec(compile(training.replace(BUDGET, "total_timesteps=300"), "training", "exec"), {})
    assert all((tmp_path / f"td3_hopper2_s{seed}.zip").is_file() for seed in (0, 1))

    for seed in ("0", "1"):  # the doc's loop over train seeds
        args = [*shlex.split(command.replace("$s", seed))[1:], "--points", "2", "--episodes", "1"]
        code, out, err = run_cli(args, capsys, monkeypatch)
        assert code == 0, err
        folder = tmp_path / "runs" / "external" / f"Hopper-2__sb3-td3__s{seed}"  # as the doc says
        assert (folder / "evaluation" / "summary.json").is_file() and "R_worst" in out

    # beside our m2td3 and dr (tiny runs, the same grid): one table, one figure set
    for algorithm in ("m2td3", "dr"):
        m2td3.train(
            "Hopper-2", algorithm, steps=300, checkpoint_interval=300, run_dir=f"runs/{algorithm}",
            start_steps=100, hidden=(16, 16),
        )  # fmt: skip
        code, _, err = run_cli(["evaluate", f"runs/{algorithm}", "--points", "2", "--episodes",
                                "1", "--workers", "1"], capsys, monkeypatch)  # fmt: skip
        assert code == 0, err
    code, out, err = run_cli(["report", "runs/", "--out", "report"], capsys, monkeypatch)
    assert code == 0, err
    table = (tmp_path / "report" / "table.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| Hopper-2 |")]
    assert len(rows) == 3, table  # sb3-td3 (2 seeds), m2td3, dr
    assert any("sb3-td3" in row and "| 2 |" in row for row in rows), table
    assert {"m2td3", "dr"} <= {row.split("|")[2].split()[0] for row in rows}
    assert (tmp_path / "report" / "captions.md").is_file()
    assert list((tmp_path / "report").glob("*Hopper-2*.png"))
