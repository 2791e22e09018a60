"""The worst case of anyone's policy: ``m2td3 evaluate --policy MODULE:ATTR --scenario S``.

``MODULE:ATTR`` names a callable ``act(obs_batch) -> action_batch`` or a factory (a callable that
takes no argument) returning one; ``MODULE`` is an importable module (``my_pkg.policies``) or a
file (``path/to/file.py``). Results go to an evaluation folder laid out like a run folder's
(``external.json`` beside ``evaluation/``), so ``m2td3 report`` lists it under its label beside
trained runs. The cache key is the SHA-256 of the module's source file (and the attribute), so an
edited policy file is re-evaluated.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.grid import evaluate_policy
from m2td3.evaluation.runs import cache_key, curve_point
from m2td3.evaluation.search import search_worst_case
from m2td3.run_folder import (
    Policy,
    RunFolder,
    atomic_write,
    exclusive,
    read_json,
    scenario_spec,
    write_json,
)
from m2td3.scenarios import get_scenario

#: What user code may raise besides Exception: ``sys.exit()`` in a module, a factory or ``act``
#: must not end ``m2td3 evaluate`` with no result and no message.
USER_ERRORS = (Exception, SystemExit)


def _user_error(error: BaseException) -> str:
    if isinstance(error, SystemExit):
        return f"called sys.exit({error.code!r})"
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
        except OSError as error:
            raise M2TD3Error(f"--policy: cannot read {path}: {error.strerror or error}") from None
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


def _takes_no_argument(function: Any) -> bool:
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):
        return False
    return all(p.default is not p.empty or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
               for p in parameters)  # fmt: skip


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
    spec: str, scenario: str, clip_actions: bool = False
) -> tuple[Policy, str]:
    """(a checked ``act``, the SHA-256 identifying it) for ``MODULE:ATTR`` on ``scenario``."""
    module, attr = split_spec(spec)
    loaded, source = _import(module)
    if not hasattr(loaded, attr):
        raise M2TD3Error(f"--policy: {module!r} has no attribute {attr!r}")
    target = getattr(loaded, attr)
    if not callable(target):
        raise M2TD3Error(f"--policy: {spec} is not callable")
    if _takes_no_argument(target):
        try:
            act = target()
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
            raise M2TD3Error(f"--policy: cannot read {source}: {error.strerror or error}") from None
    return checked(act, spec, scenario, clip_actions), digest.hexdigest()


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


def default_output(spec: str, scenario: str, label: str | None, digest: str) -> Path:
    """``runs/external/<scenario>__<label>`` with a label, else
    ``runs/external/<scenario>__<module>.<attr>__<content hash>``: one folder per policy."""
    if label:
        name = label
    else:
        module, attr = split_spec(spec)
        stem = Path(module).stem if module.endswith(".py") or "/" in module else module
        name = f"{stem}.{attr}__{digest[:10]}"
    return Path("runs") / "external" / f"{scenario}__{re.sub(r'[^A-Za-z0-9._+-]', '_', name)}"


def _check_output(run: RunFolder, spec: str, overwrite: bool) -> None:
    """An output folder of another policy is never overwritten without ``overwrite``; a
    folder that is neither new nor an external evaluation is refused."""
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
) -> dict[str, Any]:
    """Evaluate ``MODULE:ATTR`` into ``out`` (default: :func:`default_output`); the returned
    summary's ``"out"`` names the folder (it is not written into the file)."""
    info = get_scenario(scenario)
    act, digest = load_external_policy(spec, info.name, clip_actions)
    act(np.zeros((2, scenario_spec(info.name).obs_dim), np.float32))  # fail before any work
    out = Path(out) if out is not None else default_output(spec, info.name, label, digest)
    run = RunFolder(out)
    _check_output(run, spec, overwrite)
    label = label or split_spec(spec)[1]  # the attribute's name, as in the report
    with exclusive(run.lock_file, "evaluation folder"):
        _check_output(run, spec, overwrite)  # under the lock: no other evaluator came between
        if run.is_external() and overwrite:
            for stale in (run.evaluation_summary, run.grid(0).with_suffix(".json"),
                          run.grid(0).with_suffix(".npz"), run.search(0)):  # fmt: skip
                stale.unlink(missing_ok=True)
        write_json(
            run.external,
            {"policy": spec, "identity": policy_identity(spec), "policy_sha256": digest,
             "label": label, "scenario": info.name},
        )  # fmt: skip
        evaluation = evaluate_policy(
            act, info.name, points_per_dim, episodes, seed, workers, progress
        )
        evaluation.meta = {"step": 0, "policy_sha256": digest, "algorithm": label, "train_seed": 0}
        evaluation.save(run.grid(0))
        settings = {"points_per_dim": points_per_dim, "episodes": episodes, "seed": seed}
        last = curve_point(evaluation, cache_key(info.name, 0, digest, settings))
        summary: dict[str, Any] = {
            "scenario": info.name, "algorithm": label, "seed": 0, "preset": "external",
            "checkpoints": [last], "last": last, "search": None,
        }  # fmt: skip
        if search:
            result = search_worst_case(
                act, info.name, evaluation.worst_omega, evaluation.worst, episodes,
                search_budget, seed, workers,
            )  # fmt: skip
            summary["search"] = {"step": 0, **result.summary()}
            atomic_write(
                run.search(0),
                lambda f: np.savez(
                    f, omegas=result.evaluated_omegas, values=result.evaluated_values
                ),
            )
        write_json(run.evaluation_summary, summary)
    return {**summary, "out": str(out)}
