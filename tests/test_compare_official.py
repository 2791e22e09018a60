"""Update-level equivalence with the authors' code (benchmarks/compare_official.py --updates).

Opt-in: runs only where PyTorch is importable and ``M2TD3_OFFICIAL_DIR`` names a checkout of
akimotolab/M2TD3 (commit a650b10), e.g. ``M2TD3_OFFICIAL_DIR=/tmp/official-M2TD3``. Both agents
get the same initial weights and candidates and the same mini-batches; every difference must stay
within float32 drift (the tolerance is stated in benchmarks/official_updates.py).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

pytest.importorskip("torch")
OFFICIAL = os.environ.get("M2TD3_OFFICIAL_DIR")
pytestmark = pytest.mark.skipif(
    not OFFICIAL or not (Path(OFFICIAL) / "configs").is_dir(),
    reason="set M2TD3_OFFICIAL_DIR to a checkout of the authors' M2TD3 code",
)

SCENARIO = "HalfCheetah-1"  # Ω = world friction in [0.1, 4.0], their HalfCheetahv2-1_4.yaml


@pytest.mark.parametrize("algorithm", ["m2td3", "soft-m2td3"])
def test_updates_agree_within_float32_drift(algorithm):
    from benchmarks import official_updates

    result = official_updates.check_updates(
        Path(OFFICIAL), SCENARIO, algorithm, updates=12, episode_every=4, ties=(4, 8)
    )
    assert result["ok"], result["failures"]
    assert result["updates"] == 12 and result["actor_updates"] == 6
    assert result["worst_agree"] == 6
    assert result["episode_starts"] == 2
    # T_last 1000, 3, 1000 (EPISODE_LENGTHS) on actor updates; exact ties, given to the last
    # (a tie is made only where our batched means of two identical candidates are equal too).
    assert {r["length"] for r in result["rows"] if r["actor_update"]} == {1000, 3}
    made = [t for t in result["ties"] if t["tied"]]
    assert made and result["exact_ties"] == len(made)
    assert result["max"]["critic_loss"] <= official_updates.LOSS_REL
    assert result["max"]["sigma"] <= official_updates.SIGMA_ABS
    assert result["refresh_cases_agree"] == result["refresh_cases"] == 8


def test_refresh_cases_pick_what_the_official_rule_picks():
    """Close pairs, p below p_thre, and the edges (distances 0.0999 / 0.1001, p 0.0499 / 0.0501):
    the same candidates refreshed, with the same p, in both."""
    from benchmarks import official_updates

    pair = official_updates.build_pair(Path(OFFICIAL), SCENARIO, "m2td3")
    for case in official_updates.run_refresh_cases(pair):
        assert case["refreshed_ours"] == case["refreshed_theirs"] == case["expected"], case
        assert case["p"] <= official_updates.PROB_ABS, case


def test_the_command_prints_json_last_and_fails_on_a_real_difference(tmp_path, capsys):
    from benchmarks import compare_official

    common = ["--official-dir", OFFICIAL, "--scenario", SCENARIO, "--out", str(tmp_path)]
    result = compare_official.main([*common, "--updates", "4"])
    assert result["ok"]
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last)["ok"] is True
    # lr_critic 10 % off: not float32 drift, so the exit status is 1.
    with pytest.raises(SystemExit) as exit_info:
        compare_official.main([*common, "--updates", "2", "--ours-set", "lr_critic=0.00033"])
    assert exit_info.value.code == 1
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ok"] is False
