"""Command-line interface: ``m2td3 scenarios | train | demo``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from m2td3.algorithms.base import Hyperparameters
from m2td3.errors import M2TD3Error

app = typer.Typer(
    add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, help=__doc__
)
# Wide enough for the scenario table when the output is not a terminal (files, pipes, CI).
console = Console(width=None if sys.stdout.isatty() else 160)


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
def train(
    scenario: Annotated[str | None, typer.Option(help="Scenario name, e.g. Hopper-2.")] = None,
    algorithm: Annotated[str | None, typer.Option(help="td3, dr, m2td3 or soft-m2td3.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of networks, noise and env.")] = None,
    steps: Annotated[
        int | None, typer.Option(help="Environment steps (default: the scenario's budget).")
    ] = None,
    preset: Annotated[str | None, typer.Option(help="paper (default) or official-code.")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a hyperparameter: --set lr_actor=1e-3 (repeatable)."),
    ] = None,
    checkpoint_interval: Annotated[
        int | None, typer.Option(help="Policy checkpoint every N steps (default: scenario's).")
    ] = None,
    state_interval: Annotated[
        int | None, typer.Option(help="Full resumable state every N steps (default: as above).")
    ] = None,
    log_interval: Annotated[int | None, typer.Option(help="Log losses every N steps.")] = None,
    run_dir: Annotated[Path | None, typer.Option(help="Run folder (default: runs/<name>).")] = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue the interrupted run in this folder.")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train one run and write its run folder (config, metrics, TensorBoard, checkpoints)."""
    from m2td3.training.config import TrainConfig
    from m2td3.training.loop import train as run_training
    from m2td3.training.storage import read_json

    given = {
        "scenario": scenario,
        "algorithm": algorithm,
        "seed": seed,
        "steps": steps,
        "preset": preset,
        "checkpoint_interval": checkpoint_interval,
        "state_interval": state_interval,
        "log_interval": log_interval,
    }
    overrides = dict(Hyperparameters.parse(item) for item in set_ or [])
    if resume is not None:
        saved = TrainConfig.from_json(read_json(resume / "config.json", "run config"))
        changed = {k: v for k, v in given.items() if v is not None and getattr(saved, k) != v}
        changed |= {
            f"hyperparameters.{k}": v
            for k, v in overrides.items()
            if getattr(saved.hyperparameters, k) != v
        }
        if changed:
            raise M2TD3Error(
                f"refusing to resume {resume}: the config differs in {', '.join(changed)}"
            )
        config, folder = saved, resume
    else:
        if scenario is None:
            raise M2TD3Error("--scenario is required (see `m2td3 scenarios`)")
        config = TrainConfig.create(
            **{k: v for k, v in given.items() if v is not None}, overrides=overrides
        )
        folder = run_dir
    result = run_training(config, folder, resume=resume is not None, progress=progress)
    console.print(
        f"{config.algorithm} on {config.scenario}: {result.steps:,} steps, "
        f"{result.episodes} episodes, {result.steps_per_second:.0f} env-steps/s -> {result.run_dir}"
    )


@app.command()
def demo(
    scenario: Annotated[str, typer.Option(help="A small scenario.")] = "InvertedPendulum-1",
    steps: Annotated[int, typer.Option(help="Training steps.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    run_dir: Annotated[Path, typer.Option(help="Where the run folder goes.")] = Path("runs/demo"),
) -> None:
    """Train M2TD3 on a small scenario with a small budget, then show what it learned."""
    import shutil

    import numpy as np

    from m2td3.scenarios import get_scenario
    from m2td3.training.config import TrainConfig
    from m2td3.training.loop import train as run_training
    from m2td3.training.policy import load_policy
    from m2td3.training.rollout import episode_return

    config = TrainConfig.create(
        scenario, "m2td3", seed=seed, steps=steps, overrides={"start_steps": min(2_000, steps)}
    )
    shutil.rmtree(run_dir, ignore_errors=True)
    result = run_training(config, run_dir, progress=True)
    candidates = np.asarray(result.state.candidates.logits)
    omega_set = get_scenario(scenario).uncertainty_set
    omega_hat = omega_set.low + omega_set.length / (1.0 + np.exp(-candidates))
    probs = np.asarray(result.state.candidates.probs)
    table = Table(title=f"Worst-case candidates ω̂_k after {result.steps:,} steps")
    for column in ("k", *omega_set.names, "p_k"):
        table.add_column(column)
    for k in range(len(probs)):
        table.add_row(str(k), *(f"{v:.3f}" for v in omega_hat[k]), f"{probs[k]:.3f}")
    console.print(table)
    policy = load_policy(run_dir)
    table = Table(title="Return of the final policy over Ω (one deterministic episode each)")
    for column in (*omega_set.names, "return"):
        table.add_column(column)
    for omega in omega_set.grid(points_per_dim=5):
        table.add_row(
            *(f"{v:.3g}" for v in omega), f"{episode_return(policy, scenario, omega):.1f}"
        )
    console.print(table)
    console.print(f"run folder: {result.run_dir} ({result.steps_per_second:.0f} env-steps/s)")


def main() -> None:
    """Console entry point: a bad input prints one line and exits with status 2."""
    try:
        app()
    except M2TD3Error as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
