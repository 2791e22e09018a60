"""Command-line interface: ``m2td3 scenarios``, ``m2td3 demo``."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from m2td3.errors import M2TD3Error

app = typer.Typer(
    add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, help=__doc__
)
console = Console()


@app.command()
def scenarios() -> None:
    """Print every scenario: dimension, parameters, bounds, reference values, training budget."""
    from m2td3.scenarios import SCENARIOS

    table = Table(title="Uncertainty scenarios (seed Table 4, Gymnasium MuJoCo v5)")
    for column in ("scenario", "base env", "dim", "parameters", "bounds", "reference", "budget"):
        table.add_column(column)
    for scenario in SCENARIOS.values():
        omega = scenario.uncertainty_set
        table.add_row(
            scenario.name,
            scenario.base_env_id,
            str(scenario.dim),
            "\n".join(omega.names),
            "\n".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(omega.low, omega.high)),
            "\n".join(f"{r:.4g}" for r in omega.reference),
            f"{scenario.budget_steps:,}",
        )
    console.print(table)


@app.command()
def demo(
    steps: Annotated[int, typer.Option(help="Steps of the random rollout in each scenario.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the rollouts and of the drawn ω.")] = 0,
) -> None:
    """List the scenarios, then roll out a random policy at a random ω in each."""
    import gymnasium as gym
    import numpy as np

    from m2td3.scenarios import SCENARIOS

    scenarios()
    rng = np.random.default_rng(seed)
    table = Table(title=f"Random-action rollouts, {steps} steps each")
    for column in ("scenario", "ω", "return", "steps"):
        table.add_column(column)
    for scenario in SCENARIOS.values():
        env = gym.make(scenario.gym_id)
        omega = scenario.uncertainty_set.sample(rng)
        env.reset(seed=seed, options={"omega": omega})
        env.action_space.seed(seed)
        total, t, done = 0.0, 0, False
        while t < steps and not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, t, done = total + float(reward), t + 1, terminated or truncated
        env.close()
        table.add_row(scenario.name, np.array2string(omega, precision=3), f"{total:.1f}", str(t))
    console.print(table)


def main() -> None:
    """Console entry point: a bad input prints one line and exits with status 2."""
    try:
        app()
    except M2TD3Error as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
