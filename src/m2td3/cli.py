"""Command-line interface: ``m2td3 scenarios | train | evaluate | report | render | verify |
sweep | demo``."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from m2td3.algorithms.base import Hyperparameters
from m2td3.errors import M2TD3Error, describe_os_error

if TYPE_CHECKING:
    from m2td3.run_folder.summary import EvaluationSummary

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
    algorithm: Annotated[
        str | None,
        typer.Option(
            help="td3, dr, m2td3, soft-m2td3, m2ddpg, m3ddpg, rarl-ddpg, rarl-td3, rarl-trpo."
        ),
    ] = None,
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
    seeds: Annotated[
        str | None,
        typer.Option(help="Several seeds in one process (0-9 or 0,3,5), updates batched by vmap."),
    ] = None,
    evaluate_every: Annotated[
        int | None,
        typer.Option(
            help="Evaluate every N-th checkpoint step on the grid in a background process "
            "(learning curves while training; N a multiple of the checkpoint interval)."
        ),
    ] = None,
    eval_points: Annotated[int, typer.Option(help="With --evaluate-every: points per dim.")] = 10,
    eval_episodes: Annotated[
        int, typer.Option(help="With --evaluate-every: episodes per grid point.")
    ] = 10,
) -> None:
    """Train one run and write its run folder (config, metrics, TensorBoard, checkpoints)."""
    from m2td3.run_folder import RunFolder, TrainConfig, read_config
    from m2td3.training.loop import train as run_training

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
        unused = [name for name, value in (("--run-dir", run_dir), ("--seeds", seeds)) if value]
        if unused:
            raise M2TD3Error(
                f"--resume continues the run in its own folder {resume}; {', '.join(unused)} "
                "is not used with it (leave it out, or start a new run without --resume)"
            )
        saved = read_config(RunFolder(resume))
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
        from m2td3.experiments.sweep import parse_seeds
        from m2td3.run_folder import scenario_spec

        count = len(parse_seeds(seeds)) if seeds is not None else 1
        config.check_memory(scenario_spec(config.scenario), count)  # before any folder exists
    if seeds is not None:
        if seed is not None:
            raise M2TD3Error("give --seed or --seeds, not both")
        from m2td3.experiments.sweep import parse_seeds
        from m2td3.run_folder import default_run_dir, run_name
        from m2td3.training.loop import train_seeds

        if resume is not None:
            raise M2TD3Error("--seeds starts new runs; resume each seed's folder on its own")
        if evaluate_every is not None:
            raise M2TD3Error("--evaluate-every trains one seed; give --seed, not --seeds")
        chosen = parse_seeds(seeds)
        folders = [
            (run_dir / run_name(config.scenario, config.algorithm, s))
            if run_dir
            else default_run_dir(config.scenario, config.algorithm, s)
            for s in chosen
        ]
        for result in train_seeds(config, chosen, folders, progress=progress):
            console.print(
                f"{result.run_dir.name}: {result.steps:,} "
                f"steps, {result.episodes} episodes -> {result.run_dir}"
            )
        return
    from m2td3.run_folder import default_run_dir
    from m2td3.training.background import EvaluateEvery

    background = None
    if evaluate_every is not None:
        background = EvaluateEvery(evaluate_every, eval_points, eval_episodes)
    folder = folder or default_run_dir(config.scenario, config.algorithm, config.seed)
    try:
        result = run_training(
            config,
            folder,
            resume=resume is not None,
            progress=progress,
            evaluate_every=background,
        )
    except M2TD3Error as error:
        raise diverged(error, RunFolder(folder)) from None
    console.print(
        f"{config.algorithm} on {config.scenario}: {result.steps:,} steps, "
        f"{result.episodes} episodes, {result.steps_per_second:.0f} env-steps/s -> {result.run_dir}"
    )


def diverged(error: M2TD3Error, run) -> M2TD3Error:
    """A non-finite value met while training (an ω, an action, an observation) is the run
    diverging: say so, after which step, and name the last finite checkpoint. Errors that
    already say where the run stopped, and every other error, are returned unchanged."""
    from m2td3.run_folder import read_metrics
    from m2td3.training.common import last_finite_checkpoint

    message = str(error)
    if "finite" not in message or "stopped" in message or not run.is_run():
        return error
    try:
        steps = [r["step"] for r in read_metrics(run) if isinstance(r.get("step"), int)]
    except M2TD3Error:
        steps = []
    after = f"after step {max(steps):,} (the last one logged)" if steps else "before step 1"
    return M2TD3Error(
        f"the run diverged {after}: {message}; stopped ({last_finite_checkpoint(run)}); "
        "a learning rate or another --set value may be too large"
    )


def _results_table(title: str, rows: list[dict]) -> Table:
    from m2td3.reporting.tables import cell

    table = Table(title=title)
    for column in ("scenario", "algorithm", "seeds", "R_worst", "R_average", "R_ref"):
        table.add_column(column)
    for row in rows:
        table.add_row(
            row["scenario"],
            escape(row["algorithm"]),  # a label such as "m2td3 [omega_input=normalized]"
            str(row["seeds"]),
            *(cell(row[m], row[m + "_se"]) for m in ("worst", "average", "reference")),
        )
    return table


@app.command()
def evaluate(
    run_dirs: Annotated[
        list[Path] | None, typer.Argument(help="Run folders to evaluate.", show_default=False)
    ] = None,
    checkpoints: Annotated[
        str, typer.Option(help="last, all, or steps like 100000,200000.")
    ] = "last",
    points: Annotated[int, typer.Option(help="Grid points per dimension of Ω.")] = 10,
    episodes: Annotated[int, typer.Option(help="Deterministic episodes per grid point.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of the evaluation episodes.")] = 0,
    train_seed: Annotated[
        int,
        typer.Option(
            help="With --policy: the seed the policy was trained with (a factory with a "
            "train_seed parameter is given it); train seeds of one --label form one report row."
        ),
    ] = 0,
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: cores).")] = None,
    search: Annotated[bool, typer.Option(help="Search beyond the grid for a worse ω.")] = False,
    search_budget: Annotated[int, typer.Option(help="ω evaluations of the search.")] = 60,
    adversary: Annotated[
        bool, typer.Option(help="Force setting: the worst case against trained TD3 adversaries.")
    ] = False,
    adversary_steps: Annotated[
        int, typer.Option(help="Training steps of each attack.")
    ] = 2_000_000,
    adversary_repeats: Annotated[int, typer.Option(help="Independent attacks.")] = 3,
    record_every: Annotated[int, typer.Option(help="Record the return every N steps.")] = 100_000,
    progress: Annotated[bool, typer.Option(help="Show progress bars.")] = True,
    policy: Annotated[
        str | None,
        typer.Option(help="Evaluate any policy: MODULE:ATTR or path/to/file.py:ATTR (docs)."),
    ] = None,
    scenario: Annotated[str | None, typer.Option(help="With --policy: the scenario.")] = None,
    out: Annotated[Path | None, typer.Option(help="With --policy: the results folder.")] = None,
    label: Annotated[str | None, typer.Option(help="With --policy: its name in reports.")] = None,
    yes: Annotated[
        bool, typer.Option("--yes", help="Start an evaluation estimated to take over a day.")
    ] = False,
    oversubscribe: Annotated[
        bool, typer.Option(help="Start more --workers than there are cores.")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option(help="With --policy: replace another policy's results in --out.")
    ] = False,
    clip_actions: Annotated[
        bool, typer.Option(help="With --policy: clip actions into the action space.")
    ] = False,
) -> None:
    """R(μ, ω) on the grid of Ω for a run's checkpoints: R_worst, R_average, R_ref (SPEC §5).

    Folders given that are not runs (no config.json: runs/external/, say) are skipped, one line
    each.

    With --policy MODULE:ATTR --scenario S: the same for any policy function (act(obs_batch) ->
    action_batch, or a factory returning one), results in --out (default
    runs/external/S__LABEL__sN: N the --train-seed, LABEL the --label or, without one,
    MODULE.ATTR__HASH).

    With --adversary (force scenarios): fresh TD3 adversaries are trained against the policy and
    its lowest recorded return is the worst case (seed Appendix J); --episodes applies to each
    record (default 30; 10 is cheaper)."""
    from m2td3.evaluation.runs import check_evaluation_settings, evaluate_run

    check_evaluation_settings(points, episodes, seed, workers, search_budget)
    workers = cap_workers(workers, oversubscribe)
    if not adversary:
        _check_cost(
            run_dirs or [], scenario if policy else None, checkpoints, points, episodes, yes
        )
    if policy is not None:
        from m2td3.evaluation.external import evaluate_external

        if run_dirs or scenario is None:
            raise M2TD3Error("--policy evaluates one policy: give --scenario and no run folder")
        summary, folder = evaluate_external(
            policy, scenario, out, label, points, episodes, seed, workers, search,
            search_budget, progress, overwrite, clip_actions, train_seed,
        )  # fmt: skip
        _print_evaluation(summary, search)
        console.print(f"results: {folder}")
        return
    if not run_dirs:
        raise M2TD3Error("give run folders to evaluate, or --policy MODULE:ATTR --scenario S")
    if train_seed:
        raise M2TD3Error("--train-seed is for --policy; a run folder records its own seed")
    run_dirs = runs_among(run_dirs)
    chosen = parse_checkpoints(checkpoints)
    if adversary:
        from m2td3.evaluation.adversarial import estimate_adversarial_worst_case

        if chosen == "all" or (isinstance(chosen, list) and len(chosen) != 1):
            raise M2TD3Error(
                "--adversary evaluates one checkpoint: give --checkpoints last or STEP"
            )
        step = chosen if chosen == "last" else chosen[0]
        for run_dir in run_dirs:
            result = estimate_adversarial_worst_case(
                run_dir,
                step,
                adversary_repeats,
                adversary_steps,
                record_every,
                episodes,
                seed,
                progress=progress,
            )
            console.print(
                f"{result['algorithm']} on {result['scenario']} (seed {result['seed']}), step "
                f"{result['checkpoint']:,}: reference {result['reference']:.1f}, worst case "
                f"{result['worst']:.1f} over {result['repeats']} attacks"
            )
        return

    for run_dir in run_dirs:
        summary = evaluate_run(
            run_dir, chosen, points, episodes, seed, workers, search, search_budget, progress
        )
        _print_evaluation(summary, search)


def not_a_run(path: Path) -> str | None:
    """Why ``path`` is not a run folder to evaluate (None when it is one)."""
    from m2td3.run_folder import RunFolder

    folder = RunFolder(path)
    if folder.is_run():
        return None
    if not path.exists():
        return "no such folder"
    if not path.is_dir():
        return "a file, not a run folder"
    if folder.is_external():
        return "an external policy's evaluation (`m2td3 evaluate --policy`), not a run"
    children = [p for p in sorted(path.iterdir()) if p.is_dir()]
    runs = sum(RunFolder(p).is_run() for p in children)
    if runs:
        return f"not a run folder (no config.json); it holds {runs} run folder(s): give {path}/*/"
    if any(RunFolder(p).is_external() for p in children):
        return "a folder of external policies' evaluations (`m2td3 evaluate --policy`), not runs"
    return "not a run folder (no config.json)"


def runs_among(paths: list[Path]) -> list[Path]:
    """The run folders among ``paths``; every other one is skipped with one line saying why
    (``m2td3 evaluate runs/*/`` meets runs/external/ and other folders), and none at all is
    an error."""
    runs, skipped = [], []
    for path in paths:
        reason = not_a_run(path)
        if reason is None:
            runs.append(path)
        else:
            skipped.append(f"{path}: {reason}")
    if not runs:
        raise M2TD3Error(f"no run folder to evaluate: {'; '.join(skipped)}")
    for line in skipped:
        print(f"skipped {line}", file=sys.stderr)
    return runs


def available_cores() -> int:
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def cap_workers(workers: int | None, oversubscribe: bool) -> int | None:
    """More worker processes than cores only slow each other down: cap them, and say so."""
    cores = available_cores()
    if workers is not None and workers > cores and not oversubscribe:
        print(
            f"note: --workers {workers} is more than the {cores} cores available: using {cores} "
            f"(give --oversubscribe to start {workers})",
            file=sys.stderr,
        )
        return cores
    return workers


def _check_cost(
    run_dirs: list[Path], scenario: str | None, checkpoints: str, points: int, episodes: int,
    yes: bool,
) -> None:  # fmt: skip
    """The evaluation's size before any work: too large for memory is refused; one estimated
    to take over a day needs --yes; one over an hour prints its cost."""
    from m2td3.evaluation.grid import (
        CONFIRM_SECONDS,
        NOTICE_SECONDS,
        check_grid_size,
        cost_line,
        grid_cost,
    )
    from m2td3.run_folder import RunFolder, read_config

    plans = []  # (scenario, checkpoints)
    if scenario is not None:
        plans.append((scenario, 1))
    chosen = parse_checkpoints(checkpoints)
    for run_dir in run_dirs:
        run = RunFolder(run_dir)
        if not run.is_run():
            continue  # the evaluation itself says what is wrong
        count = (
            len(run.policy_steps()) if chosen == "all" else 1 if chosen == "last" else len(chosen)
        )
        plans.append((read_config(run).scenario, max(count, 1)))
    if not plans:
        return
    total = {"episodes": 0, "env_steps": 0, "seconds": 0.0}
    for name, count in plans:
        check_grid_size(name, points, episodes)
        cost = grid_cost(name, points, episodes, count)
        for key in total:
            total[key] += cost[key]
    total["rate"] = cost["rate"]
    if total["seconds"] > CONFIRM_SECONDS and not yes:
        raise M2TD3Error(
            f"this evaluation runs {cost_line(total)}; give --yes to start it, or lower --points "
            "or --episodes"
        )
    if total["seconds"] > NOTICE_SECONDS:
        print(f"note: this evaluation runs {cost_line(total)}", file=sys.stderr)


def _print_evaluation(summary: EvaluationSummary, search: bool) -> None:
    last = summary.last
    console.print(
        f"{escape(summary.algorithm)} on {summary.scenario} (seed {summary.seed}), step "
        f"{last.step:,}: R_worst {last.worst:.1f} at ω = {list(last.worst_omega)}, "
        f"R_average {last.average:.1f}, R_ref {last.reference:.1f}"
    )
    if search and summary.search:
        found = summary.search
        verdict = "lower than" if found["improved_on_grid"] else "not lower than"
        console.print(
            f"  search ({found['method']}, {found['evaluations']} evaluations): lowest "
            f"{found['best_value']:.1f} at ω = {np.round(found['best_omega'], 4).tolist()}, "
            f"{verdict} the grid's worst {found['start_value']:.1f}"
        )


@app.command()
def report(
    paths: Annotated[list[Path], typer.Argument(help="Evaluated run folders or their parents.")],
    out: Annotated[Path, typer.Option(help="Folder for tables and figures.")] = Path("reports"),
    stats: Annotated[
        str | None,
        typer.Option(help="rliable: IQM, mean and P(improvement) with bootstrap CIs (extra)."),
    ] = None,
    bounds: Annotated[
        list[str] | None,
        typer.Option(help="With --stats: SCENARIO=LOW:HIGH normalisation (repeatable)."),
    ] = None,
    reps: Annotated[int, typer.Option(help="With --stats: bootstrap replicates.")] = 2000,
    include_unfinished: Annotated[
        bool,
        typer.Option(help="Report unfinished runs too, in rows of their own (the step reached)."),
    ] = False,
) -> None:
    """Paper-style tables (Markdown, CSV) and figures (PNG) from evaluated runs, each run at its
    last checkpoint; unfinished runs are left out (listed, with why) unless asked for."""
    from m2td3.reporting.report import write_report
    from m2td3.run_folder import ReportFolder

    result = write_report(paths, out, stats, _parse_bounds(bounds), reps, include_unfinished)
    files = ReportFolder(out)
    if result["rows"]:
        console.print(_results_table("Avg ± s.e. over seeds (last checkpoint)", result["rows"]))
        console.print(f"tables: {files.table_md}, {files.table_csv}")
        console.print(f"figures ({len(result['figures'])}): {out}/")
    # escaped: labels such as "m2td3 [start_steps=200]" are text, not rich markup
    if result["adversarial_rows"]:
        console.print(escape(files.table9_md.read_text()))
        console.print(f"force-setting table: {files.table9_md}, {files.table9_csv}")
    for item in result["left_out"]:
        console.print(escape(f"left out {item.run_dir}: {item.reason}"))
    stats_result = result.get("stats")
    if stats_result and "markdown" in stats_result:
        console.print(escape(stats_result["markdown"]))
        console.print(f"statistics: {files.stats_md}, {files.stats_csv}")
    if stats_result and stats_result["skipped"]:
        console.print(escape(f"--stats rliable: {stats_result['skipped']}"), soft_wrap=True)


def _parse_bounds(items: list[str] | None) -> dict[str, tuple[float, float]] | None:
    """``SCENARIO=LOW:HIGH`` pairs of --bounds."""
    if not items:
        return None
    bounds = {}
    for item in items:
        scenario, sep, pair = item.partition("=")
        low, colon, high = pair.partition(":")
        try:
            bounds[scenario] = (float(low), float(high))
            if not sep or not colon:
                raise ValueError(item)
        except ValueError:
            raise M2TD3Error(f"--bounds takes SCENARIO=LOW:HIGH, got {item!r}") from None
    return bounds


@app.command()
def render(
    run_dir: Annotated[Path, typer.Argument(help="Run folder.")],
    omega: Annotated[str | None, typer.Option(help="ω as comma-separated values.")] = None,
    worst: Annotated[
        bool, typer.Option(help="Use the worst grid point of the evaluation.")
    ] = False,
    checkpoint: Annotated[str, typer.Option(help="Checkpoint step or last.")] = "last",
    out: Annotated[Path | None, typer.Option(help="Video file (.mp4 or .gif).")] = None,
    seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
) -> None:
    """Write a video of the policy at ω (offscreen rendering, MUJOCO_GL=egl by default)."""
    from m2td3.evaluation.render import render_video
    from m2td3.evaluation.runs import read_evaluation_summary
    from m2td3.run_folder import RunFolder, exclusive, load_policy, read_config

    check_render_backend(out.suffix.lower() if out else ".mp4")
    run = RunFolder(run_dir)
    config = read_config(run)
    if (omega is None) == (not worst):
        raise M2TD3Error("give exactly one of --omega VALUES or --worst")
    if checkpoint != "last" and not checkpoint.isdigit():
        raise M2TD3Error(f"--checkpoint takes last or a step number, got {checkpoint!r}")
    if worst:
        value = np.asarray(read_evaluation_summary(run).last.worst_omega)
    else:
        try:
            value = np.array([float(v) for v in omega.split(",")])
        except ValueError:
            raise M2TD3Error(f"--omega takes comma-separated numbers, got {omega!r}") from None
    from m2td3.scenarios import get_scenario

    value = get_scenario(config.scenario).uncertainty_set.validate(value)
    policy = load_policy(run, checkpoint if checkpoint == "last" else int(checkpoint))
    label = "_".join(f"{v:.3g}" for v in value)
    path = out or run.video(label)
    with exclusive(run.lock_file, "run folder"):
        try:
            path, total = render_video(policy, config.scenario, value, path, seed)
        except M2TD3Error:
            raise
        except Exception as error:  # an OpenGL context that could not be made
            if not _is_gl_error(error):
                raise
            backend = os.environ.get("MUJOCO_GL", "egl")
            raise M2TD3Error(
                f"cannot render with MUJOCO_GL={backend}: {type(error).__name__}: "
                f"{str(error).splitlines()[0] if str(error) else ''}; {RENDER_HELP}"
            ) from None
    console.print(f"wrote {path} (return {total:.1f} at ω = {value.tolist()})")


@app.command()
def verify(
    run_dir: Annotated[Path, typer.Argument(help="Run folder.")],
    rebuild_manifest: Annotated[
        bool,
        typer.Option(help="Record the SHA-256 of the files of a folder that has no manifest."),
    ] = False,
) -> None:
    """Check every file of a run folder against its checksum manifest (config, checkpoints,
    state); with --rebuild-manifest, make a manifest for a folder that has none."""
    from m2td3.run_folder import RunFolder, TrainConfig, exclusive, read_json

    run = RunFolder(run_dir)
    if not run.is_run():
        raise M2TD3Error(f"no run folder at {run_dir} (no config.json)")
    if rebuild_manifest:
        config = TrainConfig.from_json(read_json(run.config, "run config"), str(run.config))
        with exclusive(run.lock_file, "run folder"):
            recorded, skipped = run.rebuild_manifest(config.steps)
        console.print(
            f"recorded {len(recorded)} files of {run_dir} as they are now ({', '.join(recorded)})"
        )
        console.print(
            "not checked: whether any of them changed before now (there was no earlier record);"
            " from here on any change is detected"
        )
        for key in skipped:
            console.print(f"not recorded: {key} (beyond the run's {config.steps:,} steps)")
        return
    problems = run.check_all()
    if problems:
        raise M2TD3Error(f"{run_dir}: {'; '.join(problems)}")
    count = len(run.manifest())
    console.print(f"{run_dir}: all {count} recorded files match their SHA-256")


#: What offscreen rendering needs, by MUJOCO_GL backend (Debian/Ubuntu package names).
RENDER_HELP = (
    "MUJOCO_GL=egl needs libegl1 (and a GPU or Mesa's EGL: libegl-mesa0), MUJOCO_GL=osmesa "
    "needs libosmesa6, MUJOCO_GL=glfw needs a display"
)


def check_render_backend(suffix: str) -> None:
    """One line, before any work, when the OpenGL backend or ffmpeg that a video needs is not
    there (instead of a traceback from deep inside MuJoCo or imageio)."""
    import ctypes.util
    import shutil

    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise M2TD3Error(
            "MUJOCO_GL=glfw renders into a window and needs a display (DISPLAY is not set); "
            "use MUJOCO_GL=egl (Debian/Ubuntu: apt-get install libegl1) or MUJOCO_GL=osmesa "
            "(apt-get install libosmesa6)"
        )
    library = {"osmesa": ("OSMesa", "libosmesa6"), "egl": ("EGL", "libegl1")}.get(backend)
    if library and ctypes.util.find_library(library[0]) is None:
        raise M2TD3Error(
            f"MUJOCO_GL={backend} needs the {library[0]} library, which is not installed "
            f"(Debian/Ubuntu: apt-get install {library[1]}); {RENDER_HELP}"
        )
    if suffix == ".mp4":
        exe = os.environ.get("IMAGEIO_FFMPEG_EXE")
        if exe and not (Path(exe).is_file() and os.access(exe, os.X_OK)) and not shutil.which(exe):
            raise M2TD3Error(
                f"cannot run ffmpeg: IMAGEIO_FFMPEG_EXE={exe} is not an executable; unset it to "
                "use imageio-ffmpeg's own, or install ffmpeg (Debian/Ubuntu: apt-get install "
                "ffmpeg); or write a .gif"
            )
        if not exe:
            try:
                import imageio_ffmpeg

                imageio_ffmpeg.get_ffmpeg_exe()
            except (ImportError, RuntimeError):
                raise M2TD3Error(
                    "cannot write an .mp4: no ffmpeg found; pip install imageio-ffmpeg, or install "
                    "ffmpeg (Debian/Ubuntu: apt-get install ffmpeg); or write a .gif"
                ) from None


def _is_gl_error(error: BaseException) -> bool:
    kind = f"{type(error).__module__}.{type(error).__name__}"
    return kind.startswith(("mujoco.", "OpenGL.", "glfw.")) or "OpenGL" in str(error)


@app.command()
def sweep(
    preset: Annotated[str | None, typer.Option(help="table1, table7, table8 or table9.")] = None,
    algorithms: Annotated[str | None, typer.Option(help="Comma-separated algorithms.")] = None,
    scenarios: Annotated[str | None, typer.Option(help="Comma-separated scenarios.")] = None,
    seeds: Annotated[str, typer.Option(help="Seeds: 0-9, or 0,3,5.")] = "0",
    scale: Annotated[
        float,
        typer.Option(
            help="Budget scale for quick looks (e.g. 0.01); warm-up and checkpoint interval scale "
            "too (10 checkpoints a job)."
        ),
    ] = 1.0,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per grid point.")] = 30,
    root: Annotated[Path, typer.Option(help="Folder of the sweep's runs.")] = Path("runs/sweep"),
    workers: Annotated[int, typer.Option(help="Jobs at a time (one thread each).")] = 1,
    retries: Annotated[int, typer.Option(help="Retries of a failing job.")] = 1,
    backend: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address, e.g. auto.")] = None,
    cpus_per_job: Annotated[float, typer.Option(help="Ray: CPUs per job.")] = 1.0,
    seeds_per_process: Annotated[
        int | None,
        typer.Option(help="Seeds trained together in one process (default: 4, measured best)."),
    ] = None,
    dry_run: Annotated[
        bool,
        typer.Option(help="Print the plan, its cost and the jobs (the first 20), then stop."),
    ] = False,
    evaluate_every: Annotated[
        int,
        typer.Option(
            help="Evaluate every N-th checkpoint step while each job trains (one seed per "
            "process; N a multiple of the checkpoint interval; 0: after training)."
        ),
    ] = 0,
    gpus_per_job: Annotated[float, typer.Option(help="Ray: GPUs per job.")] = 0.0,
    pin_cores: Annotated[
        bool,
        typer.Option(help="Local: each running job on a CPU core of its own (Linux; opt-in)."),
    ] = False,
) -> None:
    """Train, evaluate and report every (algorithm, scenario, seed); rerun to continue."""
    from m2td3.experiments.sweep import (
        check_job_folders,
        expand,
        job_lines,
        parse_seeds,
        plan,
        preset_jobs,
        progress_line,
        run_sweep,
        validate_jobs,
    )

    if preset:
        jobs = preset_jobs(preset, scale, episodes, evaluate_every)
    elif algorithms and scenarios:
        jobs = expand(
            algorithms.split(","),
            scenarios.split(","),
            parse_seeds(seeds),
            scale,
            episodes=episodes,
            evaluate_every=evaluate_every,
        )
    else:
        raise M2TD3Error("give --preset, or --algorithms and --scenarios")
    validate_jobs(jobs)
    check_job_folders(jobs, root)
    if workers < 1:
        raise M2TD3Error(f"--workers must be >= 1, got {workers}")
    console.print(plan(jobs, root, workers, seeds_per_process), soft_wrap=True)
    if dry_run:
        for line in job_lines(jobs, root):
            console.print(escape(line), highlight=False, soft_wrap=True)
        return
    result = run_sweep(
        jobs,
        root,
        workers,
        retries,
        on_update=lambda r: console.print(progress_line(r, workers)),
        backend=backend,
        address=address,
        cpus_per_job=cpus_per_job,
        seeds_per_process=seeds_per_process,
        gpus_per_job=gpus_per_job,
        pin_cores=pin_cores,
    )
    for status in result.statuses:
        if status.status == "failed":
            console.print(
                f"[red]failed[/] {status.job['scenario']} {status.job['algorithm']} "
                f"seed {status.job['seed']} after {status.attempts} attempts:\n"
                f"{status.error}"
            )
    console.print(f"report: {root / 'report'}/")
    if result.count("failed"):
        raise typer.Exit(code=1)


@app.command()
def demo(
    scenario: Annotated[str, typer.Option(help="A small scenario.")] = "InvertedPendulum-1",
    steps: Annotated[int, typer.Option(help="Training steps.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per grid point.")] = 10,
    run_dir: Annotated[Path, typer.Option(help="Where the run folder goes.")] = Path("runs/demo"),
) -> None:
    """Train M2TD3 on a small scenario, evaluate its worst case on the grid, print the table.

    --run-dir must be new or empty, or hold a finished run of an earlier demo (which is replaced);
    any other folder is refused, never deleted."""
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.reporting.report import write_report
    from m2td3.run_folder import RunFolder, TrainConfig, write_json
    from m2td3.scenarios import get_scenario
    from m2td3.training.loop import train as run_training

    config = TrainConfig.create(
        scenario,
        "m2td3",
        seed=seed,
        steps=steps,
        checkpoint_interval=max(steps // 4, 1),
        overrides={"start_steps": min(2_000, steps)},
    )
    from m2td3.run_folder import scenario_spec

    config.check_memory(scenario_spec(scenario))
    clear_demo_folder(run_dir)
    result = run_training(config, run_dir, progress=True)
    write_json(
        RunFolder(run_dir).demo_marker,
        {"created_by": "m2td3 demo", "run_dir": str(run_dir.resolve())},
    )
    omega_set = get_scenario(scenario).uncertainty_set
    omega_hat = result.algorithm.omega_hat(result.state)
    probs = np.asarray(result.state.candidates.probs)
    table = Table(title=f"Worst-case candidates ω̂_k after {result.steps:,} steps")
    for column in ("k", *omega_set.names, "p_k"):
        table.add_column(column)
    for k in range(len(probs)):
        table.add_row(str(k), *(f"{v:.3f}" for v in omega_hat[k]), f"{probs[k]:.3f}")
    console.print(table)
    evaluate_run(run_dir, "all", 10, episodes, seed=0, progress=True)
    out = RunFolder(run_dir).report
    reported = write_report([run_dir], out)
    console.print(
        _results_table(
            f"Worst-case evaluation: 10-point grid of Ω × {episodes} episodes", reported["rows"]
        )
    )
    console.print(f"figures: {', '.join(str(p) for p in reported['figures'])}")
    console.print(f"run folder: {result.run_dir} ({result.steps_per_second:.0f} env-steps/s)")


#: What a finished demo run folder may hold; anything else in it is never deleted.
DEMO_ENTRIES = frozenset(
    {".lock", "config.json", "metrics.jsonl", "tensorboard", "checkpoints", "summary.json",
     "evaluation", "report", "demo.json"}
)  # fmt: skip


def clear_demo_folder(run_dir: Path) -> None:
    """Make room for a new demo run: nothing to do for a new or empty folder; a finished run
    of an earlier demo (its ``demo.json`` naming this folder, nothing else in it) is removed;
    anything else is refused with one line and left untouched."""
    import shutil

    from m2td3.run_folder import RunFolder, read_json
    from m2td3.run_folder.lock import holder_pid, is_locked

    if not run_dir.exists():
        return
    if not run_dir.is_dir():
        raise M2TD3Error(f"--run-dir {run_dir} is a file; give a folder for the demo run")
    entries = {p.name for p in run_dir.iterdir()}
    if not entries - {".lock"}:
        return
    run = RunFolder(run_dir)
    refusal = f"refusing to replace {run_dir}: "
    advice = "; give another --run-dir (or remove it yourself)"
    if not run.demo_marker.is_file():
        raise M2TD3Error(refusal + "it is not a run folder made by `m2td3 demo`" + advice)
    marker = read_json(run.demo_marker, "demo record")
    if not isinstance(marker, dict) or marker.get("run_dir") != str(run_dir.resolve()):
        raise M2TD3Error(refusal + "its demo run was made in another folder" + advice)
    if not run.finished():
        raise M2TD3Error(refusal + "its demo run did not finish" + advice)
    extra = sorted(entries - DEMO_ENTRIES)
    if extra:
        raise M2TD3Error(
            refusal + f"it holds files the demo did not write ({', '.join(extra)})" + advice
        )
    if is_locked(run.lock_file):
        raise M2TD3Error(refusal + f"it is in use by process {holder_pid(run.lock_file)}")
    shutil.rmtree(run_dir)


def parse_checkpoints(text: str) -> str | list[int]:
    """``last``, ``all`` or comma-separated steps such as ``100000,200000``."""
    if text in ("last", "all"):
        return text
    parts = [part.strip() for part in text.split(",")]
    if not parts or not all(part.isdigit() for part in parts):
        raise M2TD3Error(f"--checkpoints takes last, all or comma-separated steps, got {text!r}")
    return [int(part) for part in parts]


def main() -> None:
    """Console entry point: a bad input prints one line and exits with status 2; so does a
    folder that cannot be written (read-only, full disk)."""
    try:
        app()
    except M2TD3Error as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except OSError as error:  # permissions, a full disk: say which file, never a traceback
        print(f"error: {describe_os_error(error)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
