"""The worst case of anyone's policy: ``m2td3 evaluate --policy MODULE:ATTR --scenario S``.

``MODULE:ATTR`` names a callable ``act(obs_batch) -> action_batch`` or a factory returning one (a
callable that needs no argument; one with a ``train_seed`` parameter is given ``--train-seed``);
``MODULE`` is an importable module (``my_pkg.policies``) or a file (``path/to/file.py``). Results
go to an evaluation folder laid out like a run folder's (``external.json`` beside
``evaluation/``), by default ``runs/external/<scenario>__<label>__s<train seed>``, so
``m2td3 report`` lists it under its label beside trained runs, the train seeds of one label in
one row. An external policy is evaluated afresh on every call (its weights may live in files
that no key could cover); the SHA-256 of its source file and attribute is recorded with the
results and names the policy.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from m2td3.errors import M2TD3Error, describe_os_error
from m2td3.evaluation.grid import evaluate_policy
from m2td3.evaluation.runs import cache_key, curve_point
from m2td3.evaluation.search import search_worst_case
from m2td3.run_folder import (
    Policy,
    RunFolder,
    atomic_write,
    exclusive,
    read_json,
    run_name,
    scenario_spec,
    write_json,
)
from m2td3.run_folder.config import MAX_SEED
from m2td3.run_folder.policy import WorkerPolicy
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios import get_scenario

#: What user code may raise besides Exception: ``sys.exit()`` in a module, a factory or ``act``
#: must not end ``m2td3 evaluate`` with no result and no message.
USER_ERRORS = (Exception, SystemExit)


#: The factory parameter that receives ``--train-seed``.
TRAIN_SEED = "train_seed"


def _user_error(error: BaseException) -> str:
    """What user code did, in a few words: a file it could not read is named (with the working
    folder a relative path was resolved against), never called a write."""
    if isinstance(error, SystemExit):
        return f"called sys.exit({error.code!r})"
    if isinstance(error, OSError):
        return describe_os_error(error, reading=True)
    return repr(error)


def _import(module: str):
    if module.endswith(".py") or "/" in module:
        path = Path(module)
        if not path.is_file():
            raise M2TD3Error(f"--policy: no such file {path}")
        spec = importlib.util.spec_from_file_location(f"m2td3_external_{path.stem}", path)
        loaded = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = loaded
        try:
            spec.loader.exec_module(loaded)
        except USER_ERRORS as error:
            raise M2TD3Error(f"--policy: {path} failed to import: {_user_error(error)}") from None
        return loaded, path
    try:
        loaded = importlib.import_module(module)
    except ImportError as error:
        raise M2TD3Error(f"--policy: cannot import module {module!r} ({error})") from None
    except USER_ERRORS as error:
        raise M2TD3Error(
            f"--policy: module {module!r} failed to import: {_user_error(error)}"
        ) from None
    source = getattr(loaded, "__file__", None)
    return loaded, Path(source) if source else None


def _takes_train_seed(target: Callable) -> bool:
    try:
        parameters = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(
        p.name == TRAIN_SEED and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        for p in parameters
    )


def _factory_call(target: Callable) -> Callable[[int], Any] | None:
    """How to call ``target`` as a factory given the train seed, or None when it is ``act``
    itself: a callable needing no argument is a factory, and one with a ``train_seed``
    parameter (all others optional) is given the seed by keyword."""
    try:
        parameters = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):
        return None
    takes_seed = _takes_train_seed(target)
    required = [
        p for p in parameters
        if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        and not (takes_seed and p.name == TRAIN_SEED)
    ]  # fmt: skip
    if required:
        return None
    if takes_seed:
        return lambda seed: target(**{TRAIN_SEED: seed})
    return lambda seed: target()


def split_spec(spec: str) -> tuple[str, str]:
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise M2TD3Error(f"--policy takes MODULE:ATTR or path/to/file.py:ATTR, got {spec!r}")
    return module, attr


def policy_identity(spec: str) -> str:
    """What names one policy whatever the working folder: the resolved file (or the module's
    name) and the attribute."""
    module, attr = split_spec(spec)
    if module.endswith(".py") or "/" in module:
        module = str(Path(module).resolve())
    return f"{module}:{attr}"


def load_external_policy(
    spec: str, scenario: str, clip_actions: bool = False, train_seed: int = 0
) -> tuple[WorkerPolicy, str]:
    """(a checked ``act``, the SHA-256 identifying it) for ``MODULE:ATTR`` on ``scenario``; a
    factory with a ``train_seed`` parameter is called with ``train_seed``."""
    module, attr = split_spec(spec)
    loaded, source = _import(module)
    if not hasattr(loaded, attr):
        raise M2TD3Error(f"--policy: {module!r} has no attribute {attr!r}")
    target = getattr(loaded, attr)
    if not callable(target):
        raise M2TD3Error(f"--policy: {spec} is not callable")
    factory = _factory_call(target)
    if train_seed != 0 and not _takes_train_seed(target):
        # every train seed would evaluate the same policy: pseudo-replication, never silent
        raise M2TD3Error(
            f"--train-seed {train_seed}: {spec} has no train_seed parameter, so every train "
            "seed would evaluate the same policy; give the factory a train_seed parameter that "
            "loads that seed's model (docs/evaluation.md), or evaluate each seed's own module"
        )
    if factory is not None:
        try:
            act = factory(train_seed)
        except USER_ERRORS as error:
            raise M2TD3Error(f"--policy: the factory {spec} failed: {_user_error(error)}") from None
    else:
        act = target
    if not callable(act):
        raise M2TD3Error(f"--policy: the factory {spec} did not return a callable")
    digest = hashlib.sha256(attr.encode())
    if source is not None and source.is_file():
        try:
            digest.update(source.read_bytes())
        except OSError as error:
            raise M2TD3Error(f"--policy: {describe_os_error(error, reading=True)}") from None
    policy = cast(WorkerPolicy, checked(act, spec, scenario, clip_actions))
    # How an evaluation worker process rebuilds this very policy (m2td3.evaluation.engine).
    policy.worker_spec = {
        "kind": "external", "spec": policy_identity(spec), "scenario": scenario,
        "clip_actions": clip_actions, "train_seed": train_seed, "sha256": digest.hexdigest(),
    }  # fmt: skip
    return policy, digest.hexdigest()


def checked(act: Any, name: str, scenario: str, clip_actions: bool = False) -> Policy:
    """``act`` wrapped so a wrong output shape, a non-finite action or one outside the action
    space (unless ``clip_actions``: then clipped into it) is one line."""
    env = scenario_spec(scenario)

    def checked_act(obs: np.ndarray) -> np.ndarray:
        try:
            out = np.asarray(act(obs), dtype=np.float64)
        except USER_ERRORS as error:
            raise M2TD3Error(
                f"the policy {name} failed on an observation batch: {_user_error(error)}"
            ) from None
        expected = (*np.shape(obs)[:-1], env.action_dim)
        if out.shape != expected:
            raise M2TD3Error(
                f"the policy {name} returned actions of shape {out.shape}; expected {expected} "
                f"(one {env.action_dim}-vector per observation)"
            )
        if not np.all(np.isfinite(out)):
            raise M2TD3Error(f"the policy {name} returned a non-finite action")
        bound = env.max_action
        if clip_actions:
            out = np.clip(out, -bound, bound)
        elif np.any(np.abs(out) > bound * (1 + 1e-6)):
            raise M2TD3Error(
                f"the policy {name} returned an action outside the action space [-{bound:g}, "
                f"{bound:g}] (largest |a| = {np.abs(out).max():.4g}); give --clip-actions to "
                "clip its actions into the space"
            )
        return out.astype(np.float32)

    return checked_act


#: Longest folder label kept whole, in UTF-8 bytes (file names stop at 255 bytes).
MAX_FOLDER_LABEL_BYTES = 100


def folder_label(text: str) -> str:
    """``text`` as the label part of a folder name: letters and digits of any script, ``.``,
    ``_``, ``+`` and ``-`` are kept; anything else (``/``, ``|``, a space, a combining mark)
    becomes ``_`` and a long label is cut. Whenever the name had to change, ``-`` and 8 hex
    digits of the label's SHA-256 are added, so two labels never share a folder (``sb3|td3``
    and ``sb3/td3`` both read ``sb3_td3``, but each keeps its own hash); a label that needs no
    change keeps its plain name, as before."""
    safe = re.sub(r"[^\w.+-]", "_", text)
    cut = safe.encode("utf-8")[:MAX_FOLDER_LABEL_BYTES].decode("utf-8", "ignore")
    if cut == text:
        return text
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{cut}-{digest}"


def default_output(
    spec: str, scenario: str, label: str | None, digest: str, train_seed: int = 0
) -> Path:
    """``runs/external/<scenario>__<label>__s<train seed>`` with a label, else
    ``runs/external/<scenario>__<module>.<attr>__<content hash>__s<train seed>``: one folder per
    policy, label and train seed, named as a run folder is (``<scenario>__<algorithm>__s<seed>``;
    the label as :func:`folder_label` writes it)."""
    if label:
        name = label
    else:
        module, attr = split_spec(spec)
        stem = Path(module).stem if module.endswith(".py") or "/" in module else module
        name = f"{stem}.{attr}__{digest[:10]}"
    return Path("runs") / "external" / run_name(scenario, folder_label(name), train_seed)


def _check_output(
    run: RunFolder,
    spec: str,
    overwrite: bool,
    train_seed: int,
    label: str | None = None,
) -> None:
    """An output folder of another policy (or another train seed of it) is never overwritten
    without ``overwrite``; a folder that is neither new nor an external evaluation is refused.
    ``label``: the folder is the default one of this label, so one holding another label's
    results is refused too (two labels that a case-insensitive or normalising file system
    reads as one name); an explicit ``--out`` may be evaluated again under a new label."""
    if run.is_run():
        raise M2TD3Error(f"--out {run.root} holds a training run; give another folder")
    if run.root.exists() and not run.root.is_dir():
        raise M2TD3Error(f"--out {run.root} is a file; give a folder")
    if not run.is_external():
        if run.root.is_dir() and any(p.name != ".lock" for p in run.root.iterdir()):
            raise M2TD3Error(
                f"--out {run.root} is not empty and holds no external evaluation; give a new "
                "or empty folder"
            )
        return
    record = read_json(run.external, "external policy record")
    recorded = record.get("identity", record.get("policy")) if isinstance(record, dict) else None
    mine = policy_identity(spec)
    if recorded not in (mine, spec) and not overwrite:
        raise M2TD3Error(
            f"--out {run.root} holds the results of another policy ({recorded}); give another "
            "--out, or --overwrite to replace them"
        )
    recorded_seed = record.get(TRAIN_SEED, 0) if isinstance(record, dict) else 0
    if recorded_seed != train_seed and not overwrite:
        raise M2TD3Error(
            f"--out {run.root} holds train seed {recorded_seed} of this policy, not "
            f"--train-seed {train_seed}; give another --out, or --overwrite to replace them"
        )
    recorded_label = record.get("label") if isinstance(record, dict) else None
    if label is not None and recorded_label != label and not overwrite:
        raise M2TD3Error(
            f"the folder for --label {label!r}, {run.root}, holds the results of --label "
            f"{recorded_label!r}; give --out, or --overwrite to replace them"
        )


def evaluate_external(
    spec: str,
    scenario: str,
    out: Path | None = None,
    label: str | None = None,
    points_per_dim: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    search: bool = False,
    search_budget: int = 60,
    progress: bool = False,
    overwrite: bool = False,
    clip_actions: bool = False,
    train_seed: int = 0,
    adaptive: float | None = None,
) -> tuple[EvaluationSummary, Path]:
    """Evaluate ``MODULE:ATTR`` into ``out`` (default: :func:`default_output`); returns the
    summary and the folder it was written to. ``train_seed`` is
    the seed the policy was trained with (reports average the train seeds of one label);
    ``seed`` is the evaluation's; ``adaptive=δ`` the adaptive worst-case evaluation."""
    if (
        isinstance(train_seed, bool)
        or not isinstance(train_seed, int)
        or not (0 <= train_seed <= MAX_SEED)
    ):
        raise M2TD3Error(
            f"--train-seed must be an integer in [0, {MAX_SEED:,}], got {train_seed!r}"
        )
    info = get_scenario(scenario)
    act, digest = load_external_policy(spec, info.name, clip_actions, train_seed)
    act(np.zeros((2, scenario_spec(info.name).obs_dim), np.float32))  # fail before any work
    chosen = out is None  # the default folder of this label: see _check_output
    if out is None:
        out = default_output(spec, info.name, label, digest, train_seed)
    run = RunFolder(out)
    label = label or split_spec(spec)[1]  # the attribute's name, as in the report
    checked_label = label if chosen else None
    _check_output(run, spec, overwrite, train_seed, checked_label)
    with exclusive(run.lock_file, "evaluation folder"):
        # under the lock: no evaluator between
        _check_output(run, spec, overwrite, train_seed, checked_label)
        # Everything is computed before anything is written: a re-evaluation that fails (a
        # policy that raises, Ctrl-C) leaves the folder's record and results as they were,
        # never a new label and hash over the old numbers.
        evaluation = evaluate_policy(
            act, info.name, points_per_dim, episodes, seed, workers, progress, adaptive=adaptive
        )
        evaluation.meta = {
            "step": 0, "policy_sha256": digest, "algorithm": label, TRAIN_SEED: train_seed
        }  # fmt: skip
        settings = {"points_per_dim": points_per_dim, "episodes": episodes, "seed": seed}
        last = curve_point(evaluation, cache_key(info.name, 0, digest, settings))
        result = found = None
        if search:
            result = search_worst_case(
                act, info.name, evaluation.worst_omega, evaluation.worst, episodes,
                search_budget, seed, workers,
            )  # fmt: skip
            found = {"step": 0, **result.summary()}
        summary = EvaluationSummary(
            scenario=info.name, algorithm=label, seed=train_seed, preset="external",
            checkpoints=(last,), last=last, search=found,
        )  # fmt: skip
        # Then the files. The summary is what the report reads, so it is removed first and
        # written last: a kill between two writes leaves a folder with no results (reported as
        # not evaluated, evaluated again by the next call), never a record beside another
        # policy's numbers. The record comes next, so a new folder is known as this policy's.
        run.evaluation_summary.unlink(missing_ok=True)
        write_json(
            run.external,
            {"policy": spec, "identity": policy_identity(spec), "policy_sha256": digest,
             "label": label, "scenario": info.name, TRAIN_SEED: train_seed},
        )  # fmt: skip
        evaluation.save(run.grid(0))
        if result is None:
            run.search(0).unlink(missing_ok=True)  # an earlier search is not this policy's
        else:
            atomic_write(
                run.search(0),
                lambda f: np.savez(
                    f, omegas=result.evaluated_omegas, values=result.evaluated_values
                ),
            )
        summary.write(run.evaluation_summary)
    return summary, Path(out)
