"""Training, as ``m2td3 train`` and ``m2td3.train`` run it: every check before any folder exists
(the config, the memory the replay buffer needs, the background evaluation's settings), one
seed or several in one process, resume with the saved config reconciled, and a run that diverges
named with its step and its last finite checkpoint (docs/api.md, docs/run-folder.md)."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from m2td3.algorithms import ON_POLICY
from m2td3.algorithms.registry import built_in
from m2td3.errors import M2TD3Error, NamesOptions, NonFinite
from m2td3.run_folder import (
    RunFolder,
    TrainConfig,
    default_run_dir,
    read_config,
    read_metrics,
    run_name,
    scenario_spec,
)
from m2td3.run_folder.config import parse_seeds
from m2td3.run_folder.provenance import check_tags
from m2td3.run_folder.tracking import check_tracking
from m2td3.scenarios import scenario_from_text
from m2td3.scenarios.protocol import LEARNING_CURVE
from m2td3.training import loop
from m2td3.training.background import EvaluateEvery
from m2td3.training.common import TrainResult, last_finite_checkpoint
from m2td3.workflows import JOB_MODULE
from m2td3.workflows.evaluate import stderr
from m2td3.workflows.settings import TrainSettings, read_settings, settings_toml

#: The loop's hook: ``hook(info) -> "stop" | None`` (``m2td3.api`` turns users' callbacks into it).
Hook = Callable[[Mapping[str, Any]], str | None]


def as_seeds(seeds: str | Iterable[int], argument: str = "--seeds") -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or a list of distinct non-negative integer seeds; a refusal
    names ``argument``, the door's own name for them (``--seeds``, or ``seeds`` in Python)."""
    if isinstance(seeds, str):
        return parse_seeds(seeds, argument)
    chosen = list(seeds)
    if not chosen or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in chosen):
        raise M2TD3Error(f"seeds takes distinct integers >= 0 (or '0-9', '0,3,5'), got {seeds!r}")
    repeated = sorted({s for s in chosen if chosen.count(s) > 1})
    if repeated:  # named as the user wrote them, not as the command line's text
        twice = ", ".join(map(str, repeated))
        raise M2TD3Error(f"seeds={chosen!r} names seed{'s' * (len(repeated) > 1)} {twice} twice")
    return parse_seeds(",".join(str(s) for s in chosen), argument)  # its bounds check


def background_evaluation(
    config: TrainConfig, every: int | None, points: int, episodes: int
) -> EvaluateEvery | None:
    """The background evaluation's settings, checked before training starts: ``every`` a
    multiple of the checkpoint interval, the grid settings the evaluation itself accepts."""
    if every is None:
        return None
    from m2td3.evaluation.runs import check_evaluation_settings

    # the child runs the workflows' job entry: training's floor cannot name a module above it
    settings = EvaluateEvery(every, points, episodes, job=JOB_MODULE)
    check_evaluation_settings(points, episodes, settings.seed, 1, 1)
    if every % config.checkpoint_interval:
        raise M2TD3Error(
            f"evaluate-every {every} is not a multiple of the checkpoint interval "
            f"{config.checkpoint_interval:,} (only checkpoints can be evaluated)"
        )
    return settings


def check_track(config: TrainConfig, track: str | None, tracking_uri: Any = None) -> dict | None:
    """The tracker's settings, checked before any folder exists (the library installed)."""
    return check_tracking(track, tracking_uri)


def train(
    config: TrainConfig,
    run_dir: str | os.PathLike[str] | None = None,
    *,
    progress: bool = False,
    callbacks: Sequence[Hook] = (),
    evaluate_every: int | None = None,
    eval_points: int = LEARNING_CURVE.points_per_dim,
    eval_episodes: int = LEARNING_CURVE.episodes,
    tags: Sequence[str] = (),
    track: str | None = None,
    tracking_uri: str | os.PathLike[str] | None = None,
) -> TrainResult:
    """Train one new run of ``config`` into ``run_dir`` (default ``runs/<name>``), with its
    ``tags``, reporting to the tracker ``track`` (``wandb``, ``mlflow``) when given."""
    config.check_memory(scenario_spec(config.scenario))  # before any folder exists
    background = background_evaluation(config, evaluate_every, eval_points, eval_episodes)
    tags = check_tags(tags)
    tracking = check_track(config, track, tracking_uri)
    folder = (
        Path(run_dir)
        if run_dir is not None
        else default_run_dir(config.scenario, config.algorithm, config.seed)
    )
    return _train_one(config, folder, False, progress, callbacks, background,
                      tags=tags, track=tracking)  # fmt: skip


def train_several(
    config: TrainConfig,
    seeds: str | Iterable[int],
    run_dir: str | os.PathLike[str] | None = None,
    *,
    progress: bool = False,
    callbacks: Sequence[Hook] = (),
    evaluate_every: int | None = None,
    eval_points: int = LEARNING_CURVE.points_per_dim,
    eval_episodes: int = LEARNING_CURVE.episodes,
    tags: Sequence[str] = (),
    track: str | None = None,
    tracking_uri: str | os.PathLike[str] | None = None,
    argument: str = "--seeds",
) -> list[TrainResult]:
    """Train ``config`` for each of ``seeds`` in one process, their updates batched by vmap:
    one folder per seed, inside ``run_dir`` when given (named as ``m2td3 train`` names them).
    With ``evaluate_every`` each seed's checkpoints are evaluated in the background (one
    process for all seeds): one learning curve per seed; each seed has its own tracked run."""
    chosen = as_seeds(seeds, argument)
    config.check_memory(scenario_spec(config.scenario), len(chosen))  # before any folder
    background = background_evaluation(config, evaluate_every, eval_points, eval_episodes)
    tags = check_tags(tags)
    tracks = [check_track(config, track, tracking_uri) for _ in chosen]  # a run id each
    folders = [
        Path(run_dir) / run_name(config.scenario, config.algorithm, s)
        if run_dir is not None
        else default_run_dir(config.scenario, config.algorithm, s)
        for s in chosen
    ]
    try:
        return loop.train_seeds(
            config, chosen, folders, progress=progress, callbacks=callbacks,
            evaluate_every=background, tags=tags, tracks=tracks,
        )  # fmt: skip
    except KeyboardInterrupt:
        for folder in folders:
            interrupted(RunFolder(folder))
        raise


def resume(
    run_dir: str | os.PathLike[str],
    *,
    given: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    progress: bool = False,
    callbacks: Sequence[Hook] = (),
    evaluate_every: int | None = None,
    eval_points: int = LEARNING_CURVE.points_per_dim,
    eval_episodes: int = LEARNING_CURVE.episodes,
    notice: Callable[[str], None] = stderr,
    tags: Sequence[str] = (),
    track: str | None = None,
    tracking_uri: str | os.PathLike[str] | None = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its latest full state. Settings given again
    (``given``: scenario, algorithm, seed, steps, preset, intervals; ``overrides``: hyperparameters)
    must agree with the saved config; a difference is refused, naming the fields. ``steps``
    above the recorded budget extends the run (:func:`extended_config`): it trains on from its
    last full state to the new budget."""
    folder = Path(run_dir)
    saved = read_config(RunFolder(folder))
    given = dict(given or {})
    extend_to = None
    if isinstance(given.get("steps"), int) and given["steps"] > saved.steps:
        extend_to = given.pop("steps")
    if given.get("algorithm") is not None:  # MODULE:NAME means the name it registers
        from m2td3.algorithms.registry import resolve_algorithm

        given["algorithm"] = resolve_algorithm(given["algorithm"])
    changed = [k for k, v in given.items() if v is not None and getattr(saved, k) != v]
    changed += [
        f"hyperparameters.{k}"
        for k, v in (overrides or {}).items()
        if getattr(saved.hyperparameters, k) != v
    ]
    if changed:
        raise M2TD3Error(f"refusing to resume {folder}: the config differs in {', '.join(changed)}")
    tags = check_tags(tags)
    tracking = check_track(saved, track, tracking_uri)
    if extend_to is not None:
        extended = extended_config(saved, extend_to)
        background = background_evaluation(extended, evaluate_every, eval_points, eval_episodes)
        notice(f"extending {folder} from {saved.steps:,} to {extend_to:,} steps")
        return _train_one(extended, folder, True, progress, callbacks, background, tags=tags,
                          track=tracking, extend_from=saved.steps)  # fmt: skip
    background = background_evaluation(saved, evaluate_every, eval_points, eval_episodes)
    if RunFolder(folder).finished():
        notice(f"{folder} is finished ({saved.steps:,} steps): nothing to resume")
    return _train_one(saved, folder, True, progress, callbacks, background, tags=tags,
                      track=tracking)  # fmt: skip


#: The algorithms whose learning uses Σ_ω (the M2TD3 family: the episode's ω drawn around ω̂_k
#: and the target's smoothing, algorithms/m2td3.py), whose decay is a share of the budget.
OMEGA_NOISE_ALGORITHMS = ("m2td3", "soft-m2td3", "m2ddpg")


#: The refusal of both a seed and seeds, worded by each door (``--seed``, or ``seed`` in Python).
SEED_OR_SEEDS = "give {seed} or {seeds}, not both"

#: The settings that ``m2td3 train --resume`` compares with the run's saved config, in the order
#: a refusal lists the fields that differ.
RESUME_GIVEN = ("scenario", "algorithm", "seed", "steps", "preset", "checkpoint_interval",
                "state_interval", "log_interval")  # fmt: skip


def train_as_asked(
    flags: TrainSettings,
    *,
    config_file: str | os.PathLike[str] | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
    run_dir: str | os.PathLike[str] | None = None,
    print_config: bool = False,
    progress: bool = False,
    tags: Sequence[str] = (),
    track: str | None = None,
    tracking_uri: str | os.PathLike[str] | None = None,
) -> str | TrainResult | list[TrainResult]:
    """``m2td3 train``'s job from its flags (``flags``: None where not given): a new run of
    ``config_file``'s settings with the flags over them, several seeds in one process when
    ``seeds`` are given, or ``resume_dir``'s run continued with its own config (flags given
    again must agree with it). Returns the settings file's text (``print_config``: the resolved
    settings, or the resumed run's), the run's result, or one result per seed. Refusals name
    options as :class:`~m2td3.errors.NamesOptions` (each door words them)."""
    tracked: dict[str, Any] = dict(tags=tags, track=track, tracking_uri=tracking_uri)
    if resume_dir is not None:
        if config_file is not None:
            raise NamesOptions("{config} starts a new run; {resume} continues {folder} with the "
                               "settings of its own config.json", folder=resume_dir)  # fmt: skip
        if print_config:
            return settings_toml(read_config(RunFolder(Path(resume_dir))))
        given = {name: getattr(flags, name) for name in RESUME_GIVEN}
        if flags.scenario is not None:  # FILE.json or MODULE:NAME means the scenario it names
            scenario = flags.scenario
            given["scenario"] = (
                scenario_from_text(scenario) if isinstance(scenario, str) else scenario
            ).name
        background = flags.background()
        unused = [name for name, value in (("run_dir", run_dir), ("seeds", flags.seeds)) if value]
        if unused:
            raise NamesOptions(
                "{resume} continues the run in its own folder {folder}; "
                + ", ".join("{" + name + "}" for name in unused)
                + " is not used with it (leave it out, or start a new run without {resume})",
                folder=resume_dir,
            )
        return resume(resume_dir, given=given, overrides=flags.hyperparameters,
                      progress=progress, **background, **tracked)  # fmt: skip
    settings = (read_settings(Path(config_file)) if config_file else TrainSettings()).overridden(
        **{f.name: getattr(flags, f.name) for f in dataclasses.fields(flags)}
    )
    config = settings.config()
    if settings.seeds is not None and settings.seed is not None:
        raise NamesOptions(SEED_OR_SEEDS)
    if print_config:
        return settings_toml(config, settings.background(), settings.seeds)
    if settings.seeds is not None:
        return train_several(config, settings.seeds, run_dir, progress=progress,
                             **settings.background(), **tracked)  # fmt: skip
    return train(config, run_dir, progress=progress, **settings.background(), **tracked)


def extended_config(saved: TrainConfig, steps: int) -> TrainConfig:
    """The run's config with the larger budget ``steps``, where nothing the run has learnt
    depends on the budget; a schedule that does is refused in one line, naming it."""
    name = saved.algorithm
    why = None
    hp = saved.hyperparameters
    if name in ON_POLICY:
        why = f"{name}'s loop has no extension"
    elif not built_in(name):
        why = f"the registered algorithm {name}'s builder is given the budget (total_steps)"
    elif (
        name in OMEGA_NOISE_ALGORITHMS
        and hp.omega_std_decay_fraction > 0
        and hp.omega_std_start != hp.omega_std_end
    ):
        why = (
            f"Σ_ω's decay spans omega_std_decay_fraction={hp.omega_std_decay_fraction:g} of the "
            f"budget ({saved.steps:,} steps): a larger budget would change the noise of every "
            "step already trained"
        )
    elif saved.protagonist:
        why = "a td3-attack's budget is the attack's own"
    if why is not None:
        raise M2TD3Error(
            f"cannot extend the run from {saved.steps:,} to {steps:,} steps: {why}; train a new "
            "run with the larger --steps"
        )
    extended = dataclasses.replace(saved, steps=steps)
    extended.validate()
    return extended


def _train_one(
    config: TrainConfig,
    folder: Path,
    resuming: bool,
    progress: bool,
    callbacks: Sequence[Hook],
    background: EvaluateEvery | None,
    *,
    tags: Sequence[str] = (),
    track: dict | None = None,
    extend_from: int | None = None,
) -> TrainResult:
    try:
        return loop.train(
            config,
            folder,
            resume=resuming,
            progress=progress,
            callbacks=callbacks,
            evaluate_every=background,
            tags=tags,
            track=track,
            extend_from=extend_from,
        )
    except M2TD3Error as error:
        raise diverged(error, RunFolder(folder)) from None
    except KeyboardInterrupt:
        interrupted(RunFolder(folder))
        raise


def interrupted(run: RunFolder) -> None:
    """Ctrl-C: one line saying how to continue (the command line exits with status 130)."""
    if not run.is_run():
        return
    if run.finished():
        return  # a wait for the background evaluation: its own line names what is left
    print(
        f"interrupted: {run.root} is resumable from its latest full state; continue it with "
        f"`m2td3 train --resume {run.root}` (in Python: m2td3.load_run(path).resume())",
        file=sys.stderr,
    )


def diverged(error: M2TD3Error, run: RunFolder) -> M2TD3Error:
    """A non-finite value met while training (an ω, an action, an observation) is the run
    diverging: say so, after which step, and name the last finite checkpoint. Errors that
    already say where the run stopped (training's own checks of its losses and parameters), and
    every other error, are returned unchanged: the value is known by its type,
    :class:`~m2td3.errors.NonFinite`, never by the message's wording."""
    message = str(error)
    if not isinstance(error, NonFinite) or not run.is_run():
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
