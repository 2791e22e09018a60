"""The worst-case evaluation protocol (docs/evaluation.md): R(μ, ω) on a grid of Ω, R_worst,
R_average, R_ref.

Per-episode returns are stored with the ω grid, so any aggregate can be recomputed without
rerunning a single episode.
"""

from __future__ import annotations

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.cost import check_grid_size
from m2td3.evaluation.engine import Policy, check_wave_size, rollout_seed, run_episodes
from m2td3.run_folder.grid import GridEvaluation
from m2td3.scenarios import Scenario, get_scenario

#: Point index used to seed the reference-parameter episodes (grid points use 0..P-1).
REFERENCE_POINT = 1_000_000


def evaluate_policy(
    act: Policy,
    scenario: str | Scenario,
    points_per_dim: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = False,
    wave_size: int | None = None,
    backend: str | None = None,
) -> GridEvaluation:
    """Evaluate ``act(obs_batch) -> action_batch`` on the scenario's grid (docs/evaluation.md).

    Every (grid point × episode) episode and the reference-parameter episodes run in lockstep,
    deterministic (no exploration noise), up to the 1000-step time limit, ``wave_size`` episodes
    per worker at a time (``None``: the engine's measured default), on the vector env's
    ``backend`` (``None``: the fastest exact one); the returns are the same bits for any wave
    size, number of workers and backend.
    """
    info = get_scenario(scenario)
    if int(episodes) != episodes or episodes < 1:
        raise M2TD3Error(f"episodes must be an integer >= 1, got {episodes}")
    check_grid_size(info, points_per_dim, episodes)
    wave_size = check_wave_size(wave_size)  # before a progress bar starts
    grid = info.uncertainty_set.grid(points_per_dim)
    omegas: list[np.ndarray | None] = []
    seeds: list[int] = []
    for p, omega in enumerate(grid):
        for e in range(episodes):
            omegas.append(omega)
            seeds.append(rollout_seed(seed, p, e))
    for e in range(episodes):
        omegas.append(None)
        seeds.append(rollout_seed(seed, REFERENCE_POINT, e))
    bar = _bar(len(omegas), info.name) if progress else None
    returns, lengths = run_episodes(act, info, omegas, seeds, workers, bar, wave_size, backend)
    n_grid = len(grid) * episodes
    return GridEvaluation(
        scenario=info.name,
        omegas=grid,
        returns=returns[:n_grid].reshape(len(grid), episodes),
        lengths=lengths[:n_grid].reshape(len(grid), episodes),
        reference_returns=returns[n_grid:],
        reference_lengths=lengths[n_grid:],
        points_per_dim=int(points_per_dim),
        seed=int(seed),
    )


def _bar(total: int, name: str):
    """A progress callback backed by a rich progress bar that closes itself at the end."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    bar = Progress(
        TextColumn(f"evaluating on {name}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes"),
    )
    task = bar.add_task("eval", total=total)
    bar.start()

    def update(finished: int, n: int) -> None:
        bar.update(task, completed=finished)
        if finished == n:
            bar.stop()

    return update
