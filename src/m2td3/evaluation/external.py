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
import sys
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.grid import evaluate_policy
from m2td3.evaluation.runs import cache_key, curve_point
from m2td3.evaluation.search import search_worst_case
from m2td3.run_folder import Policy, RunFolder, atomic_write, exclusive, scenario_spec, write_json
from m2td3.scenarios import get_scenario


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
        except Exception as error:
            raise M2TD3Error(f"--policy: {path} failed to import: {error!r}") from None
        return loaded, path
    try:
        loaded = importlib.import_module(module)
    except ImportError as error:
        raise M2TD3Error(f"--policy: cannot import module {module!r} ({error})") from None
    except Exception as error:
        raise M2TD3Error(f"--policy: module {module!r} failed to import: {error!r}") from None
    source = getattr(loaded, "__file__", None)
    return loaded, Path(source) if source else None


def _takes_no_argument(function: Any) -> bool:
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):
        return False
    return all(p.default is not p.empty or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
               for p in parameters)  # fmt: skip


def load_external_policy(spec: str, scenario: str) -> tuple[Policy, str]:
    """(a checked ``act``, the SHA-256 identifying it) for ``MODULE:ATTR`` on ``scenario``."""
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise M2TD3Error(f"--policy takes MODULE:ATTR or path/to/file.py:ATTR, got {spec!r}")
    loaded, source = _import(module)
    if not hasattr(loaded, attr):
        raise M2TD3Error(f"--policy: {module!r} has no attribute {attr!r}")
    target = getattr(loaded, attr)
    if not callable(target):
        raise M2TD3Error(f"--policy: {spec} is not callable")
    act = target() if _takes_no_argument(target) else target
    if not callable(act):
        raise M2TD3Error(f"--policy: the factory {spec} did not return a callable")
    digest = hashlib.sha256(attr.encode())
    if source is not None and source.is_file():
        digest.update(source.read_bytes())
    return checked(act, spec, scenario), digest.hexdigest()


def checked(act: Any, name: str, scenario: str) -> Policy:
    """``act`` wrapped so a wrong output shape or a non-finite action is one line."""
    env = scenario_spec(scenario)

    def checked_act(obs: np.ndarray) -> np.ndarray:
        try:
            out = np.asarray(act(obs), dtype=np.float64)
        except Exception as error:
            raise M2TD3Error(
                f"the policy {name} failed on an observation batch: {error!r}"
            ) from None
        expected = (*np.shape(obs)[:-1], env.action_dim)
        if out.shape != expected:
            raise M2TD3Error(
                f"the policy {name} returned actions of shape {out.shape}; expected {expected} "
                f"(one {env.action_dim}-vector per observation)"
            )
        if not np.all(np.isfinite(out)):
            raise M2TD3Error(f"the policy {name} returned a non-finite action")
        return out.astype(np.float32)

    return checked_act


def evaluate_external(
    spec: str,
    scenario: str,
    out: Path,
    label: str | None = None,
    points_per_dim: int = 10,
    episodes: int = 30,
    seed: int = 0,
    workers: int | None = None,
    search: bool = False,
    search_budget: int = 60,
    progress: bool = False,
) -> dict[str, Any]:
    info = get_scenario(scenario)
    act, digest = load_external_policy(spec, info.name)
    act(np.zeros((2, scenario_spec(info.name).obs_dim), np.float32))  # fail before any work
    run = RunFolder(out)
    if run.is_run():
        raise M2TD3Error(f"--out {out} holds a training run; give another folder")
    label = label or spec
    with exclusive(run.lock_file, "evaluation folder"):
        write_json(run.external, {"policy": spec, "label": label, "scenario": info.name})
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
    return summary
