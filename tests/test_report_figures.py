"""Seed Fig. 7 (upper panels): R(μ, ω) per ω value against training steps, from hand-made grids."""

from __future__ import annotations

import numpy as np

from m2td3.evaluation.grid import GridEvaluation
from m2td3.reporting.figures import omega_curve_data, omega_curves
from m2td3.reporting.tables import RunRecord
from m2td3.run_folder import RunFolder
from m2td3.scenarios import get_scenario


def _grid(scenario: str, point_returns: np.ndarray) -> GridEvaluation:
    omegas = get_scenario(scenario).uncertainty_set.grid(2)
    returns = np.repeat(point_returns[:, None], 2, axis=1)  # two episodes, equal returns
    return GridEvaluation(scenario, omegas, returns, np.ones_like(returns), np.zeros(2),
                          np.ones(2), points_per_dim=2, seed=0)  # fmt: skip


def test_each_value_of_each_dimension_is_the_mean_over_the_points_sharing_it(tmp_path):
    run = RunFolder(tmp_path / "run")
    # Hopper-2 on a 2 × 2 grid, C order: (f0, m0), (f0, m1), (f1, m0), (f1, m1).
    _grid("Hopper-2", np.array([1.0, 3.0, 5.0, 7.0])).save(run.grid(100))
    _grid("Hopper-2", np.array([2.0, 2.0, 4.0, 8.0])).save(run.grid(200))
    summary = {"checkpoints": [{"step": 100}, {"step": 200}], "last": {"step": 200}}
    record = RunRecord(run, "Hopper-2", "m2td3", 0, summary, "m2td3")
    steps, axes_values, marginals = omega_curve_data(record)
    assert steps == [100, 200] and len(axes_values) == 2
    np.testing.assert_allclose(marginals[0], [[2.0, 6.0], [2.0, 6.0]])  # by friction
    np.testing.assert_allclose(marginals[1], [[3.0, 5.0], [3.0, 5.0]])  # by torso mass
    [figure] = omega_curves([record], tmp_path / "report")
    assert figure.name == "omega_curves_run.png" and figure.stat().st_size > 0
