"""The uncertainty box: evaluation grid size and order, sampling, projection, validation."""

import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.scenarios import SCENARIOS, UncertaintySet

BOX = UncertaintySet(
    names=("a", "b", "c"),
    low=np.array([0.0, 1.0, 10.0]),
    high=np.array([1.0, 3.0, 20.0]),
    reference=np.array([0.5, 2.0, 15.0]),
)


@pytest.mark.parametrize(
    ("name", "size"), [("Hopper-1", 10), ("Hopper-2", 100), ("Hopper-3", 1000)]
)
def test_grid_sizes(name, size):
    grid = SCENARIOS[name].uncertainty_set.grid()
    assert grid.shape == (size, SCENARIOS[name].dim)


def test_grid_includes_both_ends_and_is_in_c_order():
    grid = BOX.grid(points_per_dim=3)
    assert grid.shape == (27, 3)
    np.testing.assert_array_equal(grid[0], [0.0, 1.0, 10.0])
    np.testing.assert_array_equal(grid[1], [0.0, 1.0, 15.0])  # last parameter varies fastest
    np.testing.assert_array_equal(grid[3], [0.0, 2.0, 10.0])
    np.testing.assert_array_equal(grid[9], [0.5, 1.0, 10.0])
    np.testing.assert_array_equal(grid[-1], [1.0, 3.0, 20.0])
    np.testing.assert_array_equal(grid.reshape(3, 3, 3, 3)[2, 0, 1], [1.0, 1.0, 15.0])


def test_ten_point_axis_matches_linspace():
    grid = SCENARIOS["InvertedPendulum-1"].uncertainty_set.grid()
    np.testing.assert_array_equal(grid[:, 0], np.linspace(1.0, 31.0, 10))


def test_grid_rejects_fewer_than_two_points():
    for bad in (1, 0, 2.5):
        with pytest.raises(M2TD3Error, match="points_per_dim must be an integer >= 2"):
            BOX.grid(points_per_dim=bad)


def test_sampling_stays_inside_and_is_reproducible():
    a = BOX.sample(np.random.default_rng(1), n=5000)
    b = BOX.sample(np.random.default_rng(1), n=5000)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (5000, 3)
    assert np.all(a >= BOX.low) and np.all(a <= BOX.high)
    # Uniform: the mean of each dimension is near the centre.
    np.testing.assert_allclose(a.mean(axis=0), (BOX.low + BOX.high) / 2, rtol=0.02)
    assert BOX.sample(np.random.default_rng(0)).shape == (3,)


def test_clip_and_contains():
    assert BOX.contains([0.5, 2.0, 10.0]) and not BOX.contains([1.5, 2.0, 10.0])
    np.testing.assert_array_equal(BOX.clip(np.array([-1.0, 5.0, 12.0])), [0.0, 3.0, 12.0])
    np.testing.assert_array_equal(BOX.length, [1.0, 2.0, 10.0])


def test_validate_returns_float_vector_and_never_clips():
    np.testing.assert_array_equal(BOX.validate([1, 3, 20]), [1.0, 3.0, 20.0])
    with pytest.raises(M2TD3Error, match=r"omega\[2\] \(c\) = 20.5 is outside \[10, 20\]"):
        BOX.validate([0.0, 1.0, 20.5])


def test_arrays_are_read_only():
    with pytest.raises(ValueError):
        BOX.low[0] = 5.0
