"""Worst-case search beyond the grid: a derivative-free minimiser of R(μ, ω) over Ω.

CMA-ES (``cma``) for d ≥ 2, bounded Brent (``scipy.optimize.minimize_scalar``) for d = 1
(pycma does not optimise in one dimension). The search starts from the grid's worst point,
works in the unit box [0, 1]^d, evaluates each candidate ω with the same fixed episode seeds
(so the objective is deterministic), spends at most ``budget`` evaluations, and reports only
values it measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import Policy, rollout_seed, run_episodes
from m2td3.run_folder.request import DEFAULT_SEARCH_BUDGET
from m2td3.scenarios import Scenario, get_scenario
from m2td3.scenarios.protocol import PAPER

SEARCH_POINT = 2_000_000  # seeds: the same episodes for every searched ω


@dataclass
class SearchResult:
    start_omega: np.ndarray
    start_value: float
    best_omega: np.ndarray
    best_value: float
    evaluated_omegas: np.ndarray  # (n, d) every ω the search measured
    evaluated_values: np.ndarray  # (n,)
    method: str
    meta: dict = field(default_factory=dict)

    @property
    def improved(self) -> bool:
        """Whether the search found an ω whose measured return is below the grid's worst."""
        return self.best_value < self.start_value

    def summary(self) -> dict:
        return {
            "method": self.method,
            "start_omega": self.start_omega.tolist(),
            "start_value": self.start_value,
            "best_omega": self.best_omega.tolist(),
            "best_value": self.best_value,
            "improved_on_grid": self.improved,
            "evaluations": len(self.evaluated_values),
        }


def search_worst_case(
    act: Policy,
    scenario: str | Scenario,
    start_omega: np.ndarray,
    start_value: float,
    episodes: int = PAPER.episodes,
    budget: int = DEFAULT_SEARCH_BUDGET,
    seed: int = PAPER.seed,
    workers: int | None = None,
) -> SearchResult:
    """Minimise the mean return over Ω from ``start_omega`` in at most ``budget`` evaluations."""
    info = get_scenario(scenario)
    omega_set = info.uncertainty_set
    start = omega_set.validate(start_omega)
    if budget < 1:
        raise M2TD3Error(f"the search budget must be >= 1 evaluations, got {budget}")
    measured_omegas: list[np.ndarray] = []
    measured_values: list[float] = []

    def to_omega(unit: np.ndarray) -> np.ndarray:
        return omega_set.low + omega_set.length * np.clip(np.asarray(unit, float), 0.0, 1.0)

    def evaluate(units: list[np.ndarray]) -> list[float]:
        units = units[: budget - len(measured_values)]
        points = [to_omega(u) for u in units]
        omegas, seeds = [], []
        for w in points:
            for e in range(episodes):
                omegas.append(w)
                seeds.append(rollout_seed(seed, SEARCH_POINT, e))
        returns, _ = run_episodes(act, info, omegas, seeds, workers)
        values = returns.reshape(len(points), episodes).mean(axis=1).tolist()
        measured_omegas.extend(points)
        measured_values.extend(values)
        return values

    x0 = (start - omega_set.low) / omega_set.length
    if omega_set.dim == 1:
        from scipy.optimize import minimize_scalar

        # The grid already brackets the worst point within one spacing on each side.
        spacing = 1.0 / 9.0
        lo, hi = max(0.0, x0[0] - spacing), min(1.0, x0[0] + spacing)

        def objective(u: float) -> float:
            if len(measured_values) >= budget:
                return float("inf")  # budget spent: nothing more is measured
            return evaluate([np.array([u])])[0]

        minimize_scalar(
            objective, bounds=(lo, hi), method="bounded", options={"maxiter": budget, "xatol": 1e-4}
        )
        method = "bounded Brent (scipy)"
    else:
        import cma

        strategy = cma.CMAEvolutionStrategy(
            x0.tolist(),
            0.2,
            {"bounds": [0.0, 1.0], "seed": int(seed) + 1, "verbose": -9, "maxfevals": budget},
        )
        while not strategy.stop() and len(measured_values) < budget:
            candidates = strategy.ask()
            values = evaluate(candidates)
            if len(values) < len(candidates):
                break  # the budget ended inside a generation
            strategy.tell(candidates, values)
        method = "CMA-ES (pycma)"
    measured = np.array(measured_values)
    best = int(np.argmin(measured))
    return SearchResult(
        start_omega=start,
        start_value=float(start_value),
        best_omega=measured_omegas[best],
        best_value=float(measured[best]),
        evaluated_omegas=np.array(measured_omegas),
        evaluated_values=measured,
        method=method,
    )
