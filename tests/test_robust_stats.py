"""Aggregate statistics (IQM, mean, probability of improvement) on synthetic known scores."""

import csv
import io
import sys

import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.reporting import robust_stats as rs

REPS = 500  # small, so the file runs in seconds; intervals still well defined
UNIT = {s: (0.0, 1.0) for s in ("s1", "s2", "s3", "s4")}  # identity normalisation


def stats(scores, scenarios, bounds=None, **kwargs):
    return rs.robust_statistics(scores, scenarios, bounds=bounds, **{"reps": REPS, **kwargs})


def test_iqm_is_the_25_percent_trimmed_mean_of_all_runs_and_scenarios():
    # 8 values over 2 runs × 4 scenarios: the 2 lowest and 2 highest go, IQM = mean(3, 4, 5, 6).
    scores = np.array([[1.0, 7.0, 3.0, 1000.0], [5.0, 2.0, 6.0, 4.0]])
    result = stats({"A": scores}, ["s1", "s2", "s3", "s4"], UNIT).aggregates[0]
    assert result.iqm.value == pytest.approx(4.5)
    assert result.mean.value == pytest.approx(1028 / 8)
    assert result.runs == 2
    # 6 values: scipy's trim_mean drops floor(0.25 · 6) = 1 at each end, IQM = mean(10, .., 40).
    six_runs = np.array([[0.0], [10.0], [20.0], [30.0], [40.0], [1000.0]])
    assert stats({"A": six_runs}, ["s1"]).aggregates[0].iqm.value == pytest.approx(25.0)


def test_normalisation_by_hand():
    scores = {"A": [[50.0, 300.0], [150.0, 500.0]]}
    bounds = {"s1": (0.0, 100.0), "s2": (100.0, 500.0), "unused": (0.0, 1.0)}
    normalised = rs.normalise_scores(scores, ["s1", "s2"], bounds)
    np.testing.assert_allclose(normalised["A"], [[0.5, 0.5], [1.5, 1.0]])
    result = stats(scores, ["s1", "s2"], bounds)
    assert result.aggregates[0].mean.value == pytest.approx((0.5 + 0.5 + 1.5 + 1.0) / 4)
    assert result.bounds == {"s1": (0.0, 100.0), "s2": (100.0, 500.0)}
    # A negative low: 0 lies half-way between -100 and 100.
    np.testing.assert_allclose(
        rs.normalise_scores({"A": [[0.0], [100.0]]}, ["s1"], {"s1": (-100, 100)})["A"],
        [[0.5], [1.0]],
    )
    assert rs.reference_bounds({"s1": 250, "s2": 3.5}) == {"s1": (0.0, 250.0), "s2": (0.0, 3.5)}


def test_intervals_contain_the_true_value_and_shrink_like_one_over_root_n():
    rng = np.random.default_rng(0)
    scenarios = ["s1", "s2", "s3", "s4"]
    few_scores, many_scores = rng.normal(0.5, 0.1, (10, 4)), rng.normal(0.5, 0.1, (160, 4))
    few = stats({"A": few_scores}, scenarios, UNIT, reps=2000).aggregates[0]
    many = stats({"A": many_scores}, scenarios, UNIT, reps=2000).aggregates[0]
    for estimate in (few.iqm, few.mean, many.iqm, many.mean):
        assert estimate.low < 0.5 < estimate.high  # symmetric law: IQM and mean are both 0.5
        assert estimate.low <= estimate.value <= estimate.high
    # Per unit of sample spread, 16 times the runs give an interval about √16 · √(9/10) ≈ 3.8
    # times narrower (the bootstrap's plug-in variance has the factor (n - 1) / n).
    spread_ratio = few_scores.std(ddof=1) / many_scores.std(ddof=1)
    for statistic in ("iqm", "mean"):
        width_few = getattr(few, statistic).high - getattr(few, statistic).low
        width_many = getattr(many, statistic).high - getattr(many, statistic).low
        assert 3.3 < width_few / width_many / spread_ratio < 4.3
    # The mean's interval is the normal one, ± 1.96 s √((n - 1) / n) / √(runs × scenarios).
    for scores, result in ((few_scores, few), (many_scores, many)):
        runs = len(scores)
        normal = 2 * 1.96 * scores.std(ddof=1) * np.sqrt((runs - 1) / runs) / np.sqrt(scores.size)
        assert result.mean.high - result.mean.low == pytest.approx(normal, rel=0.1)


def improvement(result, x, y):
    (pair,) = [p for p in result.improvements if (p.algorithm_x, p.algorithm_y) == (x, y)]
    return pair.probability


def test_probability_of_improvement_is_one_when_an_algorithm_dominates():
    rng = np.random.default_rng(1)
    scores = {"best": rng.uniform(2, 3, (5, 3)), "worst": rng.uniform(0, 1, (4, 3))}
    result = stats(scores, ["s1", "s2", "s3"], UNIT)
    assert improvement(result, "best", "worst") == rs.IntervalEstimate(1.0, 1.0, 1.0)
    assert improvement(result, "worst", "best") == rs.IntervalEstimate(0.0, 0.0, 0.0)


def test_probability_of_improvement_is_one_half_for_identical_distributions():
    same = np.array([[1.0, 4.0], [2.0, 5.0], [3.0, 6.0]])
    result = stats({"A": same, "B": same.copy()}, ["s1", "s2"], UNIT)
    assert improvement(result, "A", "B").value == 0.5
    assert improvement(result, "A", "B").low < 0.5 < improvement(result, "A", "B").high
    # Same values in another order: 3 wins, 3 ties (half each) and 3 losses out of 9 pairs.
    result = stats({"A": [[1.0], [2.0], [3.0]], "B": [[3.0], [2.0], [1.0]]}, ["s1"])
    assert improvement(result, "A", "B").value == pytest.approx(0.5)


def test_probability_of_improvement_by_hand_with_ties_and_unequal_runs():
    # s1: x = 3, 5, 7 against y = 2, 4: 5 of 6 pairs won.  s2: x = 2, 2, 2 against y = 2, 1:
    # 3 ties and 3 wins of 6 pairs, 4.5 / 6.  Average over scenarios: (5/6 + 3/4) / 2 = 19/24.
    scores = {"x": [[3.0, 2.0], [5.0, 2.0], [7.0, 2.0]], "y": [[2.0, 2.0], [4.0, 1.0]]}
    result = stats(scores, ["s1", "s2"], {"s1": (0, 10), "s2": (-5, 5)})
    assert improvement(result, "x", "y").value == pytest.approx(19 / 24)
    assert improvement(result, "y", "x").value == pytest.approx(5 / 24)
    forward, backward = improvement(result, "x", "y"), improvement(result, "y", "x")
    # The reverse order reads the same replicates: P(Y > X) = 1 - P(X > Y) in each of them.
    assert backward.low == pytest.approx(1 - forward.high)
    assert backward.high == pytest.approx(1 - forward.low)


def test_every_ordered_pair_in_input_order():
    rng = np.random.default_rng(2)
    scores = {name: rng.normal(0, 1, (3, 2)) for name in ("c", "a", "b")}
    result = stats(scores, ["s1", "s2"], UNIT)
    assert [a.algorithm for a in result.aggregates] == ["c", "a", "b"]
    pairs = [(p.algorithm_x, p.algorithm_y) for p in result.improvements]
    assert pairs == [("c", "a"), ("c", "b"), ("a", "c"), ("a", "b"), ("b", "c"), ("b", "a")]


def test_vectorised_replicates_match_rliable_estimators():
    from rliable import metrics

    rng = np.random.default_rng(3)
    x = rng.integers(0, 4, (5, 3)).astype(float)  # small integers: many ties
    y = rng.integers(0, 4, (4, 3)).astype(float)
    resampled_x = rs._resample(x, 50, np.random.default_rng(0))
    resampled_y = rs._resample(y, 50, np.random.default_rng(1))
    assert resampled_x.shape == (50, 5, 3)
    for column in range(3):  # stratified: each scenario draws only from its own runs
        assert set(resampled_x[:, :, column].ravel()) <= set(x[:, column])
    aggregates = rs._iqm_and_mean(resampled_x)
    improvements = rs._improvement(resampled_x, resampled_y)
    for k in range(50):
        assert aggregates[k, 0] == pytest.approx(metrics.aggregate_iqm(resampled_x[k]))
        assert aggregates[k, 1] == pytest.approx(metrics.aggregate_mean(resampled_x[k]))
        assert improvements[k] == pytest.approx(
            metrics.probability_of_improvement(resampled_x[k], resampled_y[k])
        )


def test_seeded_bootstrap_is_deterministic_and_independent_of_the_other_algorithms():
    rng = np.random.default_rng(4)
    scores = {"A": rng.normal(0, 1, (6, 2)), "B": rng.normal(0, 1, (6, 2))}
    first = stats(scores, ["s1", "s2"], UNIT, seed=7)
    assert stats(scores, ["s1", "s2"], UNIT, seed=7) == first
    other_seed = stats(scores, ["s1", "s2"], UNIT, seed=8)
    assert other_seed.aggregates[0].iqm != first.aggregates[0].iqm
    assert other_seed.aggregates[0].iqm.value == first.aggregates[0].iqm.value
    with_third = stats({**scores, "C": rng.normal(0, 1, (3, 2))}, ["s1", "s2"], UNIT, seed=7)
    assert with_third.aggregates[:2] == first.aggregates
    assert improvement(with_third, "A", "B") == improvement(first, "A", "B")
    reordered = stats({"B": scores["B"], "A": scores["A"]}, ["s1", "s2"], UNIT, seed=7)
    assert reordered.aggregates[::-1] == first.aggregates
    for x, y in (("A", "B"), ("B", "A")):
        ours, theirs = improvement(reordered, x, y), improvement(first, x, y)
        assert (ours.value, ours.low, ours.high) == pytest.approx(
            (theirs.value, theirs.low, theirs.high)
        )


def test_score_matrices_from_run_entries():
    entries = [
        ("M2TD3", "Hopper-2", 1, 20.0),
        ("M2TD3", "Ant-1", 0, 3.0),
        ("M2TD3", "Hopper-2", 0, 10.0),
        ("M2TD3", "Ant-1", 1, 4.0),
        ("DR", "Ant-1", 5, 1.0),
        ("DR", "Hopper-2", 2, 7.0),
    ]
    scenarios, matrices = rs.score_matrices(entries)
    assert scenarios == ["Ant-1", "Hopper-2"]
    np.testing.assert_array_equal(matrices["M2TD3"], [[3.0, 10.0], [4.0, 20.0]])
    np.testing.assert_array_equal(matrices["DR"], [[1.0, 7.0]])
    with pytest.raises(M2TD3Error, match="DR has no runs on Hopper-2"):
        rs.score_matrices([("M2TD3", "Hopper-2", 0, 1.0), ("DR", "Ant-1", 0, 1.0)])
    with pytest.raises(M2TD3Error, match=r"same number of runs per scenario \(Ant-1: 1, B: 2\)"):
        rs.score_matrices([("A", "Ant-1", 0, 1.0), ("A", "B", 0, 1.0), ("A", "B", 1, 1.0)])
    with pytest.raises(M2TD3Error, match="two runs of A on B with seed 0"):
        rs.score_matrices([("A", "B", 0, 1.0), ("A", "B", 0, 2.0)])
    with pytest.raises(M2TD3Error, match="no runs"):
        rs.score_matrices([])


def test_markdown_and_csv_report_the_computed_estimates():
    scores = {"A": [[50.0, 300.0], [150.0, 500.0]], "B": [[10.0, 100.0], [30.0, 200.0]]}
    result = stats(scores, ["s1", "s2"], {"s1": (0.0, 100.0), "s2": (100.0, 500.0)}, metric="worst")
    table = rs.markdown_table(result)
    a = result.aggregates[0]
    assert (
        f"| A | 2 | {a.iqm.value:.3f} [{a.iqm.low:.3f}, {a.iqm.high:.3f}] | "
        f"{a.mean.value:.3f} [{a.mean.low:.3f}, {a.mean.high:.3f}] |" in table
    )
    assert "| A | B | 1.00 [1.00, 1.00] |" in table and "| B | A | 0.00 [0.00, 0.00] |" in table
    assert "s1 (0, 100), s2 (100, 500)" in table and "500 replicates, seed 0" in table

    rows = list(csv.DictReader(io.StringIO(rs.csv_table(result))))
    assert len(rows) == 2 * 2 + 2
    mean_a = next(r for r in rows if (r["statistic"], r["algorithm"]) == ("mean", "A"))
    assert float(mean_a["value"]) == pytest.approx(0.875)
    assert float(mean_a["ci_low"]) == a.mean.low and float(mean_a["ci_high"]) == a.mean.high
    assert (mean_a["metric"], mean_a["normalised"], mean_a["runs"]) == ("worst", "True", "2")
    pi = next(r for r in rows if r["statistic"] == "probability_of_improvement")
    assert (pi["algorithm"], pi["versus"], float(pi["value"])) == ("A", "B", 1.0)


def test_raw_scores_of_one_scenario_are_printed_with_one_decimal():
    result = stats({"A": [[10.0], [20.0], [30.0], [40.0]]}, ["Hopper-2"], metric="R_worst")
    table = rs.markdown_table(result)
    assert table.startswith("Raw R_worst on Hopper-2.")
    assert "| A | 4 | 25.0 [" in table
    assert "P(X > Y)" not in table  # one algorithm: no pairs


def test_interval_figure_is_written(tmp_path):
    from matplotlib.image import imread

    rng = np.random.default_rng(5)
    scores = {name: rng.normal(0.5, 0.1, (4, 2)) for name in ("A", "B", "C")}
    path = rs.interval_figure(stats(scores, ["s1", "s2"], UNIT), tmp_path / "sub" / "iqm.png")
    assert path == tmp_path / "sub" / "iqm.png"
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 500


def one_line_error(match, *args, **kwargs):
    with pytest.raises(M2TD3Error, match=match) as error:
        stats(*args, **kwargs)
    assert "\n" not in str(error.value)


def test_bad_input_gets_one_line_errors():
    good = np.zeros((3, 2))
    one_line_error(
        "A has 1 run\\(s\\) per scenario; .* at least 2",
        {"A": np.zeros((1, 2))},
        ["s1", "s2"],
        UNIT,
    )
    one_line_error(r"shape \(3, 2\); expected \(runs, 3\)", {"A": good}, ["s1", "s2", "s3"], UNIT)
    one_line_error(r"shape \(3,\)", {"A": np.zeros(3)}, ["s1"])
    one_line_error(
        "no normalisation bounds .* scenario s2", {"A": good}, ["s1", "s2"], {"s1": (0, 1)}
    )
    one_line_error(
        "high > low, got low=5, high=5", {"A": good}, ["s1", "s2"], {"s1": (0, 1), "s2": (5, 5)}
    )
    one_line_error(
        "high > low, got low=1, high=0", {"A": good}, ["s1", "s2"], {"s1": (1, 0), "s2": (0, 1)}
    )
    one_line_error(
        "two finite numbers", {"A": good}, ["s1", "s2"], {"s1": (0, np.nan), "s2": (0, 1)}
    )
    one_line_error("two finite numbers", {"A": good}, ["s1", "s2"], {"s1": (0,), "s2": (0, 1)})
    one_line_error("different scales; give a \\(low, high\\)", {"A": good}, ["s1", "s2"])
    one_line_error("NaN or infinite", {"A": [[0.0, np.inf], [0.0, 1.0]]}, ["s1", "s2"], UNIT)
    one_line_error("distinct", {"A": good}, ["s1", "s1"], UNIT)
    one_line_error("no algorithm", {}, ["s1"])
    one_line_error("reps must be an integer ≥ 100", {"A": good}, ["s1", "s2"], UNIT, reps=10)
    one_line_error(
        "confidence must lie strictly between 0 and 1",
        {"A": good},
        ["s1", "s2"],
        UNIT,
        confidence=95,
    )
    one_line_error("seed must be a non-negative integer", {"A": good}, ["s1", "s2"], UNIT, seed=-1)


def test_missing_rliable_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rliable", None)  # makes `import rliable` fail
    one_line_error(
        r"install the extra: pip install 'm2td3\[rliable\]'", {"A": np.zeros((2, 1))}, ["s1"]
    )


def test_intervals_agree_with_rliable_library_bootstrap():
    """Same resampling scheme as rliable.library, so the same intervals up to Monte-Carlo error.
    rliable 1.2 needs arch < 8, whose import fails with pandas ≥ 3: then this is skipped."""
    try:
        from rliable import library, metrics
    except Exception as error:  # arch 7 under pandas 3 raises TypeError, not ImportError
        pytest.skip(f"rliable.library does not import here: {type(error).__name__}: {error}")
    rng = np.random.default_rng(6)
    x, y = rng.normal(0.6, 0.2, (6, 4)), rng.normal(0.5, 0.25, (8, 4))
    global_state = np.random.get_state()
    np.random.seed(0)  # rliable's bootstrap draws from numpy's global state
    try:
        _, theirs = library.get_interval_estimates(
            {"x": x},
            lambda s: np.array([metrics.aggregate_iqm(s), metrics.aggregate_mean(s)]),
            reps=5000,
        )
        _, theirs_pi = library.get_interval_estimates(
            {"xy": [x, y]}, metrics.probability_of_improvement, reps=1000
        )
    finally:
        np.random.set_state(global_state)
    # Tolerances: about 4 standard deviations of the percentile endpoints at these reps.
    ours = rs.robust_statistics(
        {"x": x, "y": y}, ["a", "b", "c", "d"], bounds={s: (0, 1) for s in "abcd"}, reps=20000
    )
    for column, estimate in enumerate((ours.aggregates[0].iqm, ours.aggregates[0].mean)):
        assert estimate.low == pytest.approx(theirs["x"][0, column], abs=0.01)
        assert estimate.high == pytest.approx(theirs["x"][1, column], abs=0.01)
    assert improvement(ours, "x", "y").low == pytest.approx(theirs_pi["xy"][0, 0], abs=0.03)
    assert improvement(ours, "x", "y").high == pytest.approx(theirs_pi["xy"][1, 0], abs=0.03)
