"""benchmarks/compare_official.py's statistics, by hand: the paired sign test, Welch and
Pearson over paired seeds, and whether a comparison survives other evaluation seeds."""

from __future__ import annotations

import pytest

compare_official = pytest.importorskip("benchmarks.compare_official")


def test_paired_tests_count_wins_and_correlate_common_seeds():
    a = {0: 10.0, 1: 20.0, 2: 30.0, 3: 5.0}
    b = {0: 9.0, 1: 18.0, 2: 27.0, 4: 100.0}  # seed 3 / 4: unpaired
    t = compare_official.paired_tests(a, b)
    assert t["paired_seeds"] == [0, 1, 2]
    assert (t["a_higher"], t["b_higher"]) == (3, 0)
    assert t["sign_p"] == pytest.approx(0.25)  # two-sided binomial: 2 · 0.5³
    assert t["pearson_r"] == pytest.approx(1.0)  # b = 0.9 a on the common seeds


def test_regrade_summary_per_evaluation_seed_and_median_spread():
    regrades = {
        "official": {0: {0: 100.0, 1: 140.0}, 1: {0: 300.0, 1: 260.0}, 2: {0: 50.0}},
        "ours": {0: {0: 90.0, 1: 150.0}, 1: {0: 200.0, 1: 280.0}},
    }
    text = compare_official.regrade_summary(regrades)
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line[:3] in ("| 0", "| 1")}
    # evaluation seed 0: official (100, 300) -> 200 ± 100 (seed 2 lacks seed 1's grade: left out)
    assert "200.0 ± 100.0 (2)" in rows["| 0"] and "145.0 ± 55.0 (2)" in rows["| 0"]
    assert rows["| 0"].endswith("| 2, 0, 0.500 |")
    # evaluation seed 1: official 140 < 150, 260 < 280: ours higher on both
    assert rows["| 1"].endswith("| 0, 2, 0.500 |")
    # spreads: 40, 40, 60, 80 -> median 50
    assert "median 50.0, range 40.0-80.0 (4 policies)" in text
