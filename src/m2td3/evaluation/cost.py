"""What a worst-case evaluation costs, before any work: the rates measured on this project's
2-core CPU (docs/results.md), one cost formula for a grid evaluation (used by ``m2td3 evaluate``'s
gate and by the sweep planner), the memory check and durations as a person reads them.

A leaf: it imports only the scenarios, the run folder's machine facts and the errors, so the grid,
the sweep and the doors can all use it without importing each other."""

from __future__ import annotations

from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.scenarios import ForceScenario, Scenario, get_scenario
from m2td3.scenarios.catalog import MAX_EPISODE_STEPS

#: Rates measured on the 2-core CPU of docs/results.md (M2TD3, HalfCheetah-1): aggregate
#: training env-steps/s of one process by seeds per process, and grid-evaluation env-steps/s.
MEASURED_TRAIN_RATE = {1: 274.0, 2: 304.0, 4: 380.0}
MEASURED_EVAL_RATE = 37_255.0  # eval_throughput, HalfCheetah-2, policy in the workers, waves of 64
#: The share of a grid evaluation's env-steps that the adaptive evaluation (δ = 0.01, the
#: neighbours bound) ran on saved policies, by dimension of Ω (benchmarks/adaptive_study.py,
#: docs/results.md: 14 policies of Hopper-2 and HalfCheetah-2, 12 of Hopper-3); 1-D was not
#: measured and is priced in full.
MEASURED_ADAPTIVE_SHARE = {1: 1.0, 2: 0.352, 3: 0.310}


def adaptive_share(dim: int) -> float:
    """The adaptive evaluation's share of a full grid's env-steps on a ``dim``-D Ω: measured up
    to 3-D; beyond, not measured, the 3-D share (a stated extrapolation, docs/scenarios.md: the
    share fell from 2-D to 3-D, so the 3-D one prices a larger grid high rather than low)."""
    return MEASURED_ADAPTIVE_SHARE.get(dim, MEASURED_ADAPTIVE_SHARE[max(MEASURED_ADAPTIVE_SHARE)])
#: Bytes held per episode while a grid is evaluated (a reference to its ω, its seed, its return
#: and length), for the memory estimate made before any work.
BYTES_PER_EPISODE = 64
#: An evaluation estimated to run longer than this needs ``--yes``; one longer than
#: ``NOTICE_SECONDS`` prints its cost first.
CONFIRM_SECONDS = 24 * 3600
NOTICE_SECONDS = 3600


def _size(count: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if count < 1024 or unit == "EiB":
            return f"{count:,.2f} {unit}" if unit != "B" else f"{count:,.0f} B"
        count /= 1024
    raise AssertionError


def grid_cost(scenario: str | Scenario | ForceScenario, points_per_dim: int, episodes: int,
              checkpoints: int = 1) -> dict[str, Any]:  # fmt: skip
    """What evaluating ``checkpoints`` policies on the grid (``points_per_dim`` along each axis
    of Ω) costs at most: episodes, env-steps (every episode at its time limit), seconds at the
    measured rate, and the memory of one; ``n_points`` is the grid's number of points."""
    info = get_scenario(scenario)
    n_points = int(points_per_dim) ** info.dim
    per_checkpoint = (n_points + 1) * int(episodes)
    env_steps = per_checkpoint * checkpoints * MAX_EPISODE_STEPS
    return {
        "n_points": n_points,
        "episodes": per_checkpoint * checkpoints,
        "env_steps": env_steps,
        "seconds": env_steps / MEASURED_EVAL_RATE,
        "rate": MEASURED_EVAL_RATE,
        "memory": per_checkpoint * BYTES_PER_EPISODE + n_points * info.dim * 8,
    }


def check_grid_size(
    scenario: str | Scenario | ForceScenario, points_per_dim: int, episodes: int
) -> None:
    """One line, before anything is allocated, when one grid cannot fit in memory."""
    from m2td3.run_folder.config import machine_memory

    info = get_scenario(scenario)
    cost = grid_cost(info, points_per_dim, episodes)
    have = machine_memory()
    if have and cost["memory"] > have:
        raise M2TD3Error(
            f"{points_per_dim} points per dimension on the {info.dim}-D scenario "
            f"{info.name} is {cost['n_points']:.3g} grid points × {episodes} episodes: "
            f"about {_size(cost['memory'])} of memory, and this machine has {_size(have)}; lower "
            "the points or the episodes"
        )


def describe_duration(seconds: float) -> str:
    """An estimated duration as a person reads it: ``under a minute``, ``about 7 min``,
    ``about 5.1 h`` or ``about 49.9 days``."""
    if seconds < 60:
        return "under a minute"
    if seconds < 3600:
        return f"about {seconds / 60:.0f} min"
    if seconds < 86400:
        return f"about {seconds / 3600:.1f} h"
    return f"about {seconds / 86400:,.1f} days"


def cost_line(cost: dict[str, Any]) -> str:
    return (
        f"up to {cost['episodes']:,} episodes ({cost['env_steps']:,} env-steps), "
        f"{describe_duration(cost['seconds'])} at the {cost['rate']:,.0f} env-steps/s measured "
        "on a 2-core CPU"
    )
