"""Adaptive worst-case evaluation: the protocol's episodes, spent where the minimum can be.

The worst case R_worst is a minimum over the grid, and most grid points are far from it. Here the
episodes run in rounds over the points still in play (after 1/6, 1/3, 2/3 and all of the
``episodes``: 5, 10, 20 and 30 of the protocol's 30). After each round but the last, a point
leaves play when a confidence bound shows that its full mean (over all ``episodes``) cannot be
the grid's minimum. Every episode is the protocol's own (the same seed from (seed, point,
episode), the same row of its policy block), so every point kept to the end has exactly the full
protocol's mean, bit for bit, and R_worst is the full protocol's unless a bound failed.

**The bound.** At a point with ``n`` of its ``N`` episodes run and mean ``m``, the full mean
lies in ``m ± t·s·sqrt((N − n) / (n·N))``: the mean of the ``N − n`` episodes not run, predicted
from the ``n`` run (a prediction interval with the finite-population correction: once all ``N``
have run it is exact). ``t`` is Student's t quantile at ``1 − δ / (2·P·R)``, for ``P`` grid points
and ``R`` elimination checks (a union bound: with probability at least ``1 − δ`` every interval
of every check holds, under the assumptions). A point leaves play when its lower bound exceeds the
smallest upper bound in play. If every interval holds, the point with the smallest full mean is
never eliminated, so R_worst and the worst ω are the full protocol's. The spread ``s`` and the
degrees of freedom of ``t`` are the bound's (``bound=``):

- ``"neighbours"`` (the default): ``s`` is the larger of the point's own standard deviation and
  the one pooled over its grid neighbourhood (the points at most one grid step away along every
  axis, itself included: 9 in 2-D, 27 in 3-D, fewer at the faces; each weighted by its degrees of
  freedom, over the returns run so far), and ``t`` has the pooled degrees of freedom (about 36 in
  2-D and 108 in 3-D after 5 episodes, against 4): at ``P = 1,000``, ``t`` ≈ 4.9 instead of 37.
- ``"own"``: ``s`` the point's own standard deviation, ``t`` with ``n − 1`` degrees of freedom.

**Assumptions.** A point's episode returns are independent draws from one distribution (its
episodes differ only in their seeded start states), and the mean of a few of them is close to
normal (the t interval is exact for normal returns, approximate otherwise). The neighbours bound
assumes besides that a point's standard deviation is at most its neighbourhood's pooled one (the
spread of the returns changes little from one grid point to the next), unless its own returns
show a larger one, which is then used. A point whose returns run do not vary at all (``s = 0``)
is bounded by a relative width of 1e-9 of its mean, so it is never taken as exactly known from a
few identical returns alone. Returns with heavy tails (a rare fall among steady runs) are where
the assumptions are weakest; docs/results.md reports how often each bound failed on saved
policies.

R_average is the mean over the grid of each point's mean over the episodes it ran, with a
standard error from those episodes (zero when every point ran all of them); R_ref runs all its
episodes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
from scipy import stats

from m2td3.errors import M2TD3Error
from m2td3.run_folder.request import (  # the request's checks, so every door shares them
    BOUNDS,
    DEFAULT_BOUND,
    DEFAULT_DELTA,
    check_bound,
    check_delta,
)

__all__ = ["BOUNDS", "DEFAULT_BOUND", "DEFAULT_DELTA", "adaptive_returns", "check_bound",
           "check_delta", "replay", "rounds"]  # fmt: skip

#: After these shares of the episodes, the points in play are checked (the last: all of them).
ROUND_SHARES = (1 / 6, 1 / 3, 2 / 3, 1.0)
#: The least standard deviation of a point, relative to its mean (see the module's docstring).
RELATIVE_FLOOR = 1e-9


def rounds(episodes: int) -> list[int]:
    """How many episodes each point in play has run after each round (cumulative)."""
    cuts = {min(episodes, max(2, math.ceil(episodes * share))) for share in ROUND_SHARES}
    return sorted(cuts | {episodes})


def neighbourhood_sum(values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Each grid point's sum of ``values`` over its neighbourhood: the points at most one grid
    step away along every axis, itself included (3**d points inside the grid, fewer at its
    faces). ``values`` and the result are in the grid's C order."""
    padded = np.pad(np.asarray(values, np.float64).reshape(shape), 1)
    total = np.zeros(shape)
    for offset in itertools.product(range(3), repeat=len(shape)):
        total += padded[tuple(slice(o, o + size) for o, size in zip(offset, shape))]
    return total.ravel()


def neighbourhood_spread(
    returns: np.ndarray, shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Each point's standard deviation for the ``neighbours`` bound, the larger of its own and
    its neighbourhood's pooled one, and the pooled estimate's degrees of freedom; from the
    returns run so far (NaN: not run)."""
    counts = np.isfinite(returns).sum(axis=1)
    dof = np.maximum(counts - 1, 0)
    own = np.zeros(len(returns))
    enough = counts >= 2
    own[enough] = np.nanvar(returns[enough], axis=1, ddof=1)
    pooled_dof = neighbourhood_sum(dof, shape)
    pooled = neighbourhood_sum(dof * own, shape) / pooled_dof
    return np.sqrt(np.maximum(own, pooled)), pooled_dof


def in_play_after(
    returns: np.ndarray,
    playing: np.ndarray,
    done: int,
    episodes: int,
    t: float | np.ndarray,
    sd: np.ndarray | None = None,
) -> np.ndarray:
    """The points still in play after ``done`` episodes of each: those whose lower bound on the
    full mean does not exceed the smallest upper bound among the points in play. ``t`` and
    ``sd`` (default: each point's own standard deviation) are per point in play, or one ``t``."""
    observed = returns[playing, :done]
    mean = observed.mean(axis=1)
    if sd is None:
        sd = observed.std(axis=1, ddof=1)
    sd = np.maximum(sd, RELATIVE_FLOOR * np.abs(mean))
    half = t * sd * math.sqrt((episodes - done) / (done * episodes))
    keep = mean - half <= (mean + half).min()
    after = np.zeros_like(playing)
    after[np.flatnonzero(playing)[keep]] = True
    return after


#: ``draw(points, first, last)``: the returns and lengths of episodes ``first..last-1`` of each
#: of ``points`` (arrays of shape ``(len(points), last - first)``).
Draw = Callable[[np.ndarray, int, int], tuple[np.ndarray, np.ndarray]]


def adaptive_returns(
    draw: Draw,
    n_points: int,
    episodes: int,
    delta: float,
    shape: tuple[int, ...] | None = None,
    bound: str = DEFAULT_BOUND,
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The rounds: returns and lengths of shape ``(n_points, episodes)``, NaN and -1 where an
    episode was not run (its point left play), and the number of points in each round.
    ``shape``: the grid's, ``(points_per_dim,) * d`` in C order (default: one axis), whose
    neighbourhoods the ``neighbours`` bound pools."""
    bound = check_bound(bound)
    shape = (n_points,) if shape is None else tuple(shape)
    if math.prod(shape) != n_points:
        raise M2TD3Error(f"a grid of shape {shape} does not have {n_points} points")
    returns = np.full((n_points, episodes), np.nan)
    lengths = np.full((n_points, episodes), -1, np.int64)
    cuts = rounds(episodes)
    checks = max(1, len(cuts) - 1)
    playing = np.ones(n_points, bool)
    done, sizes = 0, []
    for cut in cuts:
        where = np.flatnonzero(playing)
        sizes.append(len(where))
        r, lengths_run = draw(where, done, cut)
        returns[where, done:cut], lengths[where, done:cut] = r, lengths_run
        done = cut
        if cut < episodes and len(where) > 1:
            level = 1 - delta / (2 * n_points * checks)
            if bound == "own":
                t, sd = stats.t.ppf(level, done - 1), None
            else:
                spread, dof = neighbourhood_spread(returns, shape)
                t, sd = stats.t.ppf(level, dof[playing]), spread[playing]
            playing = in_play_after(returns, playing, done, episodes, t, sd)
    return returns, lengths, sizes


def replay(
    full_returns: np.ndarray,
    delta: float,
    shape: tuple[int, ...] | None = None,
    bound: str = DEFAULT_BOUND,
) -> tuple[np.ndarray, list[int]]:
    """What the adaptive evaluation would run, given every return of a full evaluation (the
    same episodes, so the same numbers): the returns it would see, NaN where not run."""

    def draw(where: np.ndarray, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        part = full_returns[where, first:last]
        return part, np.ones_like(part, np.int64)

    n_points, episodes = full_returns.shape
    returns, _, sizes = adaptive_returns(draw, n_points, episodes, delta, shape, bound)
    return returns, sizes
