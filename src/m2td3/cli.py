"""Command-line interface: ``m2td3 scenarios | train | evaluate | report | render | verify |
show | sweep | demo``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
import typer.rich_utils
from rich.console import Console
from rich.markup import escape

import m2td3
from m2td3.algorithms import Hyperparameters, algorithm_help
from m2td3.errors import EXIT_IN_USE, EXIT_INTERRUPTED, FolderInUse, M2TD3Error, flag_word, one_line
from m2td3.run_folder.config import parse_count
from m2td3.run_folder.provenance import set_invocation
from m2td3.run_folder.request import DEFAULT_DELTA, DEFAULT_SEARCH_BUDGET, parse_checkpoints
from m2td3.scenarios.backends import evaluation_choices
from m2td3.scenarios.protocol import LEARNING_CURVE, PAPER

app = typer.Typer(
    add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, help=__doc__,
    context_settings={"help_option_names": ["-h", "--help"]},
)  # fmt: skip
# Wide enough for the scenario table when the output is not a terminal (files, pipes, CI).
console = Console(width=None if sys.stdout.isatty() else 160)
if not sys.stdout.isatty() and typer.rich_utils.MAX_WIDTH is None:  # TERMINAL_WIDTH unset
    # --help into a file or a pipe: as wide as the output above, not rich's 80 columns, which
    # cut the options' help texts short ("m2td3.register_algo…")
    typer.rich_utils.MAX_WIDTH = 160


MaybeInt = int | None
MaybeStr = str | None
MaybePath = Path | None


def opt(help: str, *flags: str, **settings: Any) -> Any:
    """A command's option with its help text (typer.Option, one line a parameter)."""
    return typer.Option(*flags, help=help, **settings)


def _version(given: bool) -> None:
    if given:
        print(f"m2td3 {m2td3.__version__}")
        raise typer.Exit()


@app.callback()
def options(version: Annotated[bool, opt("Print the version and exit.", "--version",
            callback=_version, is_eager=True)] = False) -> None:  # fmt: skip
    """Worst-case robust RL under model misspecification: M2TD3, its variants and baselines."""


@app.command()
def scenarios(
    yours: Annotated[list[str] | None, typer.Argument(
        help="Your own scenarios to list too: FILE.json or MODULE:NAME (any number).",
        metavar="YOURS", show_default=False)] = None,
) -> None:  # fmt: skip
    """Print every scenario: dimension, parameters, bounds, reference values, training budget;
    then the user scenarios registered in this process (those given, and any their modules
    register), apart from the paper's."""
    from m2td3.reporting.terminal import scenario_tables

    for table in scenario_tables(yours or []):
        console.print(table)


@app.command()
def train(
    scenario: Annotated[MaybeStr, opt(
        "Scenario (required): a name (Hopper-2), FILE.json or MODULE:NAME (docs).")] = None,
    algorithm: Annotated[MaybeStr, opt(algorithm_help())] = None,
    seed: Annotated[MaybeInt, opt("Seed of networks, noise and env (default: 0).")] = None,
    steps: Annotated[MaybeStr, opt("Environment steps, e.g. 20000 or 2e4 (default: the "
        "scenario's budget; with --resume, more than the run's extends it).")] = None,
    preset: Annotated[MaybeStr, opt("paper (default) or official-code.")] = None,
    set_: Annotated[list[str] | None, opt(
        "Override a hyperparameter: --set lr_actor=1e-3 (repeatable).", "--set")] = None,
    checkpoint_interval: Annotated[MaybeInt, opt(
        "Policy checkpoint every N steps (default: scenario's).")] = None,
    state_interval: Annotated[MaybeInt, opt(
        "Full resumable state every N steps (default: as above).")] = None,
    log_interval: Annotated[MaybeInt, opt("Log losses every N steps (default: 1000).")] = None,
    run_dir: Annotated[MaybePath, opt("Run folder (default: runs/<name>).")] = None,
    resume: Annotated[MaybePath, opt("Continue the interrupted run in this folder.")] = None,
    progress: Annotated[bool, opt("Show a progress bar.")] = True,
    seeds: Annotated[MaybeStr, opt(
        "Several seeds in one process (0-9 or 0,3,5), updates vmapped (default: one).")] = None,
    evaluate_every: Annotated[MaybeInt, opt(
        "Evaluate every N-th checkpoint step on the grid in a background process (learning "
        "curves while training; N a multiple of the checkpoint interval; default: off).")] = None,
    eval_points: Annotated[MaybeInt, opt(
        "With --evaluate-every: points per dim (default: 10).")] = None,
    eval_episodes: Annotated[MaybeInt, opt(
        "With --evaluate-every: episodes per grid point (default: 10).")] = None,
    config_file: Annotated[MaybePath, opt(
        "Settings from a TOML file; flags given override it (docs/experiments.md).",
        "--config")] = None,
    print_config: Annotated[bool, opt(
        "Print the resolved settings as a --config file and stop (with --resume: the run's).",
        "--print-config")] = False,
    tag: Annotated[list[str] | None, opt("A label for the run (repeatable; `m2td3 show`).",
        "--tag")] = None,
    track: Annotated[MaybeStr, opt(
        "Also send the metrics to an experiment tracker: wandb or mlflow (extras; docs).")] = None,
    tracking_uri: Annotated[MaybeStr, opt(
        "With --track: MLflow's tracking URI (default mlruns/) or W&B's folder.")] = None,
) -> None:  # fmt: skip
    """Train one run and write its run folder (config, metrics, TensorBoard, checkpoints)."""
    from m2td3.reporting.terminal import trained_lines
    from m2td3.workflows.settings import TrainSettings
    from m2td3.workflows.train import train_as_asked

    flags = TrainSettings(
        scenario=scenario, algorithm=algorithm, preset=preset, seed=seed, seeds=seeds,
        steps=None if steps is None else parse_count("--steps", steps),
        checkpoint_interval=checkpoint_interval, state_interval=state_interval,
        log_interval=log_interval, hyperparameters=dict(map(Hyperparameters.parse, set_ or [])),
        evaluate_every=evaluate_every, eval_points=eval_points, eval_episodes=eval_episodes,
    )  # fmt: skip
    done = train_as_asked(
        flags, config_file=config_file, resume_dir=resume, run_dir=run_dir, tags=tag or [],
        print_config=print_config, progress=progress, track=track, tracking_uri=tracking_uri,
    )  # fmt: skip
    if isinstance(done, str):  # --print-config: the settings as a --config file
        sys.stdout.write(done)
    else:  # the run, or one line per seed (--seeds)
        for line in trained_lines(done):
            console.print(line)


@app.command()
def evaluate(
    run_dirs: Annotated[list[Path] | None, typer.Argument(
        help="Run folders (or folders holding them) to evaluate.", show_default=False)] = None,
    checkpoints: Annotated[str, opt("last, all, or steps like 100000,200000.")] = "last",
    points: Annotated[int, opt("Grid points per dimension of Ω (a 2-D Ω has their square).")
        ] = PAPER.points_per_dim,
    episodes: Annotated[int, opt("Deterministic episodes per grid point.")] = PAPER.episodes,
    seed: Annotated[int, opt("Seed of the evaluation episodes.")] = PAPER.seed,
    train_seed: Annotated[int, opt("With --policy: the seed it was trained with (a factory's "
        "train_seed parameter is given it); one --label's train seeds form one row.")] = 0,
    step: Annotated[MaybeStr, opt("With --policy: checkpoint steps like 10000,20000.")] = None,
    workers: Annotated[MaybeInt, opt("Worker processes (default: cores).")] = None,
    search: Annotated[bool, opt("Search beyond the grid for a worse ω.")] = False,
    search_budget: Annotated[int, opt("ω evaluations of the search.")] = DEFAULT_SEARCH_BUDGET,
    adversary: Annotated[bool, opt(
        "Force setting: the worst case against trained TD3 adversaries.")] = False,
    adversary_steps: Annotated[int, opt("Training steps of each attack.")] = 2_000_000,
    adversary_repeats: Annotated[int, opt("Independent attacks.")] = 3,
    record_every: Annotated[int, opt("Record the return every N steps.")] = 100_000,
    progress: Annotated[bool, opt("Show progress bars.")] = True,
    policy: Annotated[MaybeStr, opt(
        "Evaluate any policy: MODULE:ATTR or path/to/file.py:ATTR (docs).")] = None,
    scenario: Annotated[MaybeStr, opt("With --policy: the scenario.")] = None,
    out: Annotated[MaybePath, opt("With --policy: the results folder.")] = None,
    label: Annotated[MaybeStr, opt("With --policy: its name in reports.")] = None,
    yes: Annotated[bool, opt("Start an evaluation estimated to take over a day.", "--yes")] = False,
    oversubscribe: Annotated[bool, opt("Start more --workers than there are cores.")] = False,
    overwrite: Annotated[bool, opt(
        "With --policy: replace another policy's results in --out.")] = False,
    clip_actions: Annotated[bool, opt(
        "With --policy: clip actions into the action space.")] = False,
    adaptive: Annotated[bool, opt("Spend the episodes where the minimum can be (docs).")] = False,
    delta: Annotated[float | None, opt(
        f"With --adaptive: the bounds' failure probability (default {DEFAULT_DELTA}).")] = None,
    full_average: Annotated[bool, opt("With --adaptive: every episode (exact R_average).")] = False,
    backend: Annotated[str, opt(f"Physics: {evaluation_choices()} (docs).")] = "native",
) -> None:  # fmt: skip
    """R(μ, ω) on the grid of Ω for a run's checkpoints: R_worst, R_average, R_ref
    (docs/evaluation.md). Runs are found at any depth under the folders given; a folder holding
    none (runs/external/, say) is skipped, one line each.

    With --policy MODULE:ATTR --scenario S: the same for any policy function (act(obs_batch) ->
    action_batch, or a factory returning one), results in --out (default
    runs/external/S__LABEL__sN: N the --train-seed, LABEL the --label or, without one,
    MODULE.ATTR__HASH).

    With --adversary (force scenarios): fresh TD3 adversaries are trained against the policy and
    its lowest recorded return is the worst case (seed Appendix J); --episodes applies to each
    record (default 30; 10 is cheaper)."""
    from m2td3.reporting.terminal import attack_line, evaluation_lines
    from m2td3.workflows import evaluate as workflow
    from m2td3.workflows.external import evaluate_spec, spec_request

    settings: dict[str, Any] = dict(
        points=points, episodes=episodes, seed=seed, workers=workers, search_budget=search_budget,
        search=search, adaptive=workflow.adaptive_setting(adaptive, delta, full_average),
    )  # fmt: skip
    if policy is not None:  # one policy of one's own
        named, request = spec_request(run_dirs, scenario, backend, step, **settings)
        summary, folder = evaluate_spec(
            policy, named, request, out, label, train_seed=train_seed, progress=progress,
            overwrite=overwrite, clip_actions=clip_actions, yes=yes, oversubscribe=oversubscribe,
        )  # fmt: skip
        console.print("\n".join([*evaluation_lines(summary, search), f"results: {folder}"]))
        return
    folders = workflow.run_folders_given(
        run_dirs, train_seed=train_seed, step=step, scenario=scenario, out=out, label=label,
        overwrite=overwrite, clip_actions=clip_actions,
    )  # fmt: skip
    chosen = parse_checkpoints(checkpoints)
    if adversary:
        from m2td3.workflows.attack import attack_runs  # (it imports training)

        results = attack_runs(folders, chosen, adversary_repeats, adversary_steps, record_every,
                              episodes, seed, progress=progress)  # fmt: skip
        console.print("\n".join(map(attack_line, results)))
        return
    evaluated = workflow.evaluate_run_folders(
        folders, chosen, backend=backend, progress=progress, yes=yes, oversubscribe=oversubscribe,
        **settings,
    )  # fmt: skip
    for folder, summary in evaluated:  # each result names its run
        lines = [*evaluation_lines(summary, search), f"  run folder: {escape(str(folder))}"]
        console.print("\n".join(lines))


@app.command()
def report(
    paths: Annotated[list[Path], typer.Argument(help="Evaluated run folders or their parents.")],
    out: Annotated[Path, opt("Folder for tables and figures.")] = Path("reports"),
    stats: Annotated[MaybeStr, opt(
        "rliable: IQM, mean and P(improvement) with bootstrap CIs (extra).")] = None,
    bounds: Annotated[list[str] | None, opt(
        "With --stats: SCENARIO=LOW:HIGH normalisation (repeatable).")] = None,
    reps: Annotated[int, opt("With --stats: bootstrap replicates.")] = 2000,
    include_unfinished: Annotated[bool, opt(
        "Report unfinished runs too, in rows of their own (the step reached).")] = False,
    fmt: Annotated[str, opt("Figure formats: png, pdf, svg, comma-separated.", "--format")] = "png",
) -> None:  # fmt: skip
    """Paper-style tables (Markdown, CSV) and figures (--format) from evaluated runs, each run at
    its last checkpoint; unfinished runs are left out (listed, with why) unless asked for."""
    from m2td3.reporting.report import parse_bounds, write_report
    from m2td3.reporting.terminal import report_output

    result = write_report(paths, out, stats, parse_bounds(bounds), reps, include_unfinished, fmt)
    for shown, soft_wrap in report_output(result, out):
        console.print(shown, soft_wrap=soft_wrap)


@app.command()
def render(
    run_dir: Annotated[Path, typer.Argument(help="Run folder.")],
    omega: Annotated[MaybeStr, opt("ω as comma-separated values.")] = None,
    worst: Annotated[bool, opt("Use the worst grid point of the evaluation.")] = False,
    checkpoint: Annotated[str, opt("Checkpoint step or last.")] = "last",
    out: Annotated[MaybePath, opt("Video file (.mp4 or .gif).")] = None,
    seed: Annotated[int, opt("Episode seed.")] = 0,
) -> None:
    """Write a video of the policy at ω (offscreen rendering, MUJOCO_GL=egl by default)."""
    from m2td3.workflows.render import render as render_workflow

    path, total, value = render_workflow(
        run_dir, omega, worst=worst, checkpoint=checkpoint, out=out, seed=seed
    )
    console.print(f"wrote {path} (return {total:.1f} at ω = {value.tolist()})")


@app.command()
def verify(
    run_dir: Annotated[Path, typer.Argument(help="Run folder.")],
    rebuild_manifest: Annotated[bool, opt(
        "Record the SHA-256 of the files of a folder that has no manifest.")] = False,
) -> None:  # fmt: skip
    """Check every file of a run folder against its checksum manifest (config, checkpoints,
    state); with --rebuild-manifest, make a manifest for a folder that has none."""
    from m2td3.workflows import verify as workflow

    if rebuild_manifest:
        console.print("\n".join(workflow.manifest_lines(run_dir)))
        return
    count = workflow.verify(run_dir)
    console.print(f"{run_dir}: all {count} recorded files match their SHA-256")
    for note in workflow.provenance_notes(run_dir):  # the versions that decide the bits
        console.print(escape(note), soft_wrap=True)


@app.command()
def show(run_dir: Annotated[Path, typer.Argument(help="Run folder.")]) -> None:
    """A run's settings, status (steps done, checkpoints, evaluations, the process holding it),
    tags, tracked run and provenance: how each training session and each evaluation was made
    (command or API call, versions, git commit, processor, time)."""
    from m2td3.workflows.show import show_lines

    console.print(escape("\n".join(show_lines(run_dir))), soft_wrap=True, highlight=False)


@app.command()
def sweep(
    ctx: typer.Context,
    preset: Annotated[MaybeStr, opt("table1, table7, table8 or table9.")] = None,
    algorithms: Annotated[MaybeStr, opt("Comma-separated algorithms.")] = None,
    scenarios: Annotated[MaybeStr, opt("Comma-separated scenarios.")] = None,
    seeds: Annotated[str, opt("Seeds: 0-9, or 0,3,5.")] = "0",
    scale: Annotated[float, opt(
        "Budget scale for quick looks (e.g. 0.01); warm-up and checkpoint interval scale too "
        "(10 checkpoints a job).")] = 1.0,
    episodes: Annotated[int, opt("Evaluation episodes per grid point.")] = PAPER.episodes,
    root: Annotated[Path, opt("Folder of the sweep's runs.")] = Path("runs/sweep"),
    workers: Annotated[int, opt("Jobs at a time (one thread each).")] = 1,
    retries: Annotated[int, opt("Retries of a failing job.")] = 1,
    backend: Annotated[str, opt("local (process pool) or ray.")] = "local",
    address: Annotated[MaybeStr, opt("Ray cluster address, e.g. auto.")] = None,
    cpus_per_job: Annotated[float, opt("Ray: CPUs per job.")] = 1.0,
    seeds_per_process: Annotated[MaybeInt, opt(
        "Seeds trained together in one process (default: 4, measured best).")] = None,
    dry_run: Annotated[bool, opt(
        "Print the plan, its cost and the jobs (the first 20), then stop.")] = False,
    evaluate_every: Annotated[int, opt(
        "Evaluate every N-th checkpoint step while each job trains (one seed per process; N a "
        "multiple of the checkpoint interval; 0: after training).")] = 0,
    gpus_per_job: Annotated[float, opt("Ray: GPUs per job.")] = 0.0,
    pin_cores: Annotated[bool, opt(
        "Local: each running job on a CPU core of its own (Linux; opt-in).")] = False,
    config_file: Annotated[MaybePath, opt(
        "The plan from a TOML file (algorithms, scenarios, seeds, scale, episodes, "
        "hyperparameters per algorithm and scenario); flags given override it (docs).",
        "--config")] = None,
) -> None:  # fmt: skip
    """Train, evaluate and report every (algorithm, scenario, seed); rerun to continue."""
    from m2td3.reporting.terminal import failure_lines
    from m2td3.workflows.settings import sweep_plan_options
    from m2td3.workflows.sweep import plan_sweep, progress_line, run_sweep

    flags: dict[str, Any] = dict(
        algorithms=algorithms.split(",") if algorithms else None,
        scenarios=scenarios.split(",") if scenarios else None, seeds=seeds, scale=scale,
        episodes=episodes, evaluate_every=evaluate_every,
    )  # fmt: skip
    sources = {name: ctx.get_parameter_source(name) for name in flags}  # typer's own click
    given = [name for name, source in sources.items() if source and source.name == "COMMANDLINE"]
    plan_options = sweep_plan_options(flags, config_file, given)  # the file's plan under them
    planned = plan_sweep(
        preset=preset, root=root, workers=workers, seeds_per_process=seeds_per_process,
        **plan_options,
    )  # fmt: skip
    console.print(planned.text, soft_wrap=True)
    if dry_run:
        for line in planned.job_lines:
            console.print(escape(line), highlight=False, soft_wrap=True)
        return
    result = run_sweep(
        planned.jobs, planned.root, workers, retries,
        on_update=lambda done: console.print(progress_line(done, workers)), backend=backend,
        address=address, cpus_per_job=cpus_per_job, seeds_per_process=seeds_per_process,
        gpus_per_job=gpus_per_job, pin_cores=pin_cores,
    )  # fmt: skip
    console.print("\n".join([*failure_lines(result), f"report: {root / 'report'}/"]))
    if result.count("failed"):
        raise typer.Exit(code=1)


@app.command()
def demo(
    scenario: Annotated[str, opt("A small scenario.")] = "InvertedPendulum-1",
    steps: Annotated[int, opt("Training steps.")] = 20_000,
    seed: Annotated[int, opt("Seed.")] = 0,
    episodes: Annotated[int, opt("Evaluation episodes per grid point.")
        ] = LEARNING_CURVE.episodes,
    run_dir: Annotated[Path, opt("Where the run folder goes.")] = Path("runs/demo"),
) -> None:
    """Train M2TD3 on a small scenario, evaluate its worst case on the grid, print the table.

    --run-dir must be new or empty, or hold a finished run of an earlier demo (which is replaced);
    any other folder is refused, never deleted."""
    from m2td3.reporting.terminal import demo_output
    from m2td3.workflows.demo import demo as run_demo

    made = run_demo(scenario, steps, seed, episodes, run_dir)
    for shown, soft_wrap in demo_output(made, episodes):
        console.print(shown, soft_wrap=soft_wrap)


def main() -> None:
    """Console entry point: a bad input prints one line and exits with status 2; so does a folder
    that cannot be written (the file named, never a traceback); a folder in use by another: 75."""
    from m2td3.reporting.terminal import degrade_unencodable

    set_invocation(argv=["m2td3", *sys.argv[1:]])  # the run folders' provenance
    for stream in (sys.stdout, sys.stderr):
        degrade_unencodable(stream)
    try:
        app()
    except KeyboardInterrupt:  # the workflow said how to resume, where there is something to
        sys.exit(EXIT_INTERRUPTED)
    except (M2TD3Error, OSError) as error:
        print(f"error: {one_line(error, flag_word)}", file=sys.stderr)  # --points, --yes
        sys.exit(EXIT_IN_USE if isinstance(error, FolderInUse) else 2)


if __name__ == "__main__":
    main()
