"""The worst-case evaluation protocol (docs/evaluation.md): R(μ, ω) on a grid of Ω, R_worst,
R_average, R_ref.

Per-episode returns are stored with the ω grid, so any aggregate can be recomputed without
rerunning a single episode.
"""

from __future__ import annotations

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.adaptive import adaptive_returns, rounds
from m2td3.evaluation.cost import check_grid_size
from m2td3.evaluation.engine import (
    POLICY_BLOCK,
    Policy,
    check_wave_size,
    rollout_seed,
    run_episodes,
    worker_pool,
)
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import Adaptive, EvaluationRequest, as_adaptive
from m2td3.scenarios import ForceScenario, Scenario, get_scenario
from m2td3.scenarios.backends import get_backend
from m2td3.scenarios.protocol import PAPER

#: Point index used to seed the reference-parameter episodes (grid points use 0..P-1).
REFERENCE_POINT = 1_000_000


def evaluate_request(
    act: Policy, scenario: str | Scenario, request: EvaluationRequest, progress: bool = False
) -> GridEvaluation:
    """The grid evaluation a request asks for, stepped through the vector env (the request's
    protocol, adaptive settings, workers and waves): an exact backend's on the fastest exact
    physics for the scenario, another one's on that backend."""
    backend = None if get_backend(request.backend).exact else request.backend
    return evaluate_policy(
        act, scenario, request.points_per_dim, request.episodes, request.seed, request.workers,
        progress, request.wave_size, backend, adaptive=request.adaptive,
    )  # fmt: skip


def evaluate_policy(
    act: Policy,
    scenario: str | Scenario,
    points_per_dim: int = PAPER.points_per_dim,
    episodes: int = PAPER.episodes,
    seed: int = PAPER.seed,
    workers: int | None = None,
    progress: bool = False,
    wave_size: int | None = None,
    backend: str | None = None,
    adaptive: Adaptive | float | None = None,
) -> GridEvaluation:
    """Evaluate ``act(obs_batch) -> action_batch`` on the scenario's grid (docs/evaluation.md).

    ``adaptive`` (an :class:`~m2td3.run_folder.request.Adaptive`, or a δ with the default bound)
    runs the protocol's episodes in rounds over the points still in play
    (:mod:`m2td3.evaluation.adaptive`); ``None``, the default, runs every episode.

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
    settings = as_adaptive(adaptive)
    if settings is not None:
        shape = (int(points_per_dim),) * info.uncertainty_set.dim
        with GridEpisodes(act, info, grid, episodes, seed, workers, wave_size, backend) as draw:
            returns, lengths, sizes = adaptive_returns(
                draw, len(grid), episodes, settings.delta, shape, settings.bound
            )
        run = int(np.isfinite(returns).sum())
        return GridEvaluation(
            scenario=info.name,
            omegas=grid,
            returns=returns,
            lengths=lengths,
            reference_returns=draw.reference_returns,
            reference_lengths=draw.reference_lengths,
            points_per_dim=int(points_per_dim),
            seed=int(seed),
            adaptive={
                "delta": settings.delta,
                "bound": settings.bound,
                "episodes_run": run,
                "episodes_full": int(returns.size),
                "saved": round(1 - run / returns.size, 6),
                "points_in_play": sizes,
                "average_se": average_standard_error(returns),
            },
        )
    omegas, seeds = episode_plan(grid, episodes, seed)
    bar = _bar(len(omegas), info.name) if progress else None
    returns, lengths = run_episodes(act, info, omegas, seeds, workers, bar, wave_size, backend)
    return full_grid(info, grid, returns, lengths, points_per_dim, seed)


def episode_plan(
    grid: np.ndarray, episodes: int, seed: int
) -> tuple[list[np.ndarray | None], list[int]]:
    """Every episode of the full protocol, in order: each grid point's ``episodes``, then the
    reference-parameter ones (ω None), each with its seed ``rollout_seed(seed, point, e)``. The
    one plan every engine runs (native waves, the jitted MJX waves), so their episodes are the
    same ones."""
    omegas: list[np.ndarray | None] = []
    seeds: list[int] = []
    for p, omega in enumerate(grid):
        for e in range(episodes):
            omegas.append(omega)
            seeds.append(rollout_seed(seed, p, e))
    for e in range(episodes):
        omegas.append(None)
        seeds.append(rollout_seed(seed, REFERENCE_POINT, e))
    return omegas, seeds


def full_grid(
    info: Scenario | ForceScenario,
    grid: np.ndarray,
    returns: np.ndarray,
    lengths: np.ndarray,
    points_per_dim: int,
    seed: int,
    meta: dict | None = None,
) -> GridEvaluation:
    """The :class:`GridEvaluation` of :func:`episode_plan`'s episodes (``returns`` and
    ``lengths`` in its order)."""
    episodes = len(returns) // (len(grid) + 1)  # each point's, then the reference episodes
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
        meta=dict(meta or {}),
    )


class GridEpisodes:
    """The ``draw`` of an adaptive evaluation: episodes ``first..last-1`` of some grid points,
    each at the row and with the seed it has in the full protocol's request, so its return is the
    full protocol's bit for bit; the reference episodes run with the first round."""

    def __init__(self, act: Policy, info: Scenario | ForceScenario, grid: np.ndarray,
                 episodes: int, seed: int, workers: int | None, wave_size: int | None,
                 backend: str | None):  # fmt: skip
        self.act, self.info, self.grid, self.episodes, self.seed = act, info, grid, episodes, seed
        self.workers, self.wave_size, self.backend = workers, wave_size, backend
        self.block = min(POLICY_BLOCK, (len(grid) + 1) * episodes)  # the full request's
        self.reference_returns = np.zeros(0)
        self.reference_lengths = np.zeros(0, np.int64)
        # Every round on the same workers: each rebuilds the policy once, not once a round.
        first_round = len(grid) * rounds(episodes)[0] + episodes  # the largest request
        self.pool = worker_pool(act, info, workers, backend, self.block, first_round)

    def __enter__(self) -> GridEpisodes:
        return self

    def __exit__(self, kind: object, *_: object) -> None:
        if self.pool is not None:
            self.pool.close(kill=kind is not None)

    def __call__(self, points: np.ndarray, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        e_range = range(first, last)
        omegas: list[np.ndarray | None] = [self.grid[p] for p in points for _ in e_range]
        seeds = [rollout_seed(self.seed, int(p), e) for p in points for e in e_range]
        rows = [int(p) * self.episodes + e for p in points for e in e_range]
        reference = first == 0
        if reference:  # at rows P·E + e of the full request, as there
            omegas += [None] * self.episodes
            seeds += [rollout_seed(self.seed, REFERENCE_POINT, e) for e in range(self.episodes)]
            rows += [len(self.grid) * self.episodes + e for e in range(self.episodes)]
        returns, lengths = run_episodes(
            self.act, self.info, omegas, seeds, self.workers, None, self.wave_size, self.backend,
            rows, self.block, self.pool,
        )  # fmt: skip
        n = len(points) * len(e_range)
        if reference:
            self.reference_returns, self.reference_lengths = returns[n:], lengths[n:]
        shape = (len(points), len(e_range))
        return returns[:n].reshape(shape), lengths[:n].reshape(shape)


def average_standard_error(returns: np.ndarray) -> float:
    """R_average's standard error from the episodes an adaptive evaluation ran: each point's
    mean over its ``n`` of ``N`` episodes errs by ``s·sqrt((N − n) / (n·N))`` (finite-population
    correction: zero for a point that ran them all), independently across points."""
    total = returns.shape[1]
    variance = 0.0
    for row in returns:
        run = row[np.isfinite(row)]
        if len(run) < total and len(run) > 1:
            variance += run.var(ddof=1) * (total - len(run)) / (len(run) * total)
    return float(np.sqrt(variance) / len(returns))


def _bar(total: int, name: str):
    """A progress callback backed by a rich progress bar that closes itself at the end."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from m2td3.console import bar_console

    bar = Progress(
        TextColumn(f"evaluating on {name}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes"),
        console=bar_console(),  # a log file gets one whole line, not one cut at 80 columns
    )
    task = bar.add_task("eval", total=total)
    bar.start()

    def update(finished: int, n: int) -> None:
        bar.update(task, completed=finished)
        if finished == n:
            bar.stop()

    return update
