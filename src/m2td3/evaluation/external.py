"""The worst case of anyone's policy: ``m2td3 evaluate --policy MODULE:ATTR --scenario S``.

``MODULE:ATTR`` names a callable ``act(obs_batch) -> action_batch`` or a factory returning one (a
callable that needs no argument; one with a ``train_seed`` parameter is given ``--train-seed``,
one with a ``step`` parameter each ``--step``: that checkpoint's ``act``); ``MODULE`` is an
importable module (``my_pkg.policies``) or a file (``path/to/file.py``). Results go to an
evaluation folder laid out like a run folder's (``external.json`` beside ``evaluation/``), by
default ``runs/external/<scenario>__<label>__s<train seed>``, so ``m2td3 report`` lists it under
its label beside trained runs, the train seeds of one label in one row. Each step is one point of
the label's learning curve (``grid_<step>``); steps evaluated later into the same folder add
points to it, a step evaluated again replaces its own. An external policy is evaluated afresh on
every call (its weights may live in files that no key could cover); the SHA-256 of its source
file and attribute is recorded with the results and names the policy.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import numbers
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, cast

import numpy as np

from m2td3.errors import BadSetting, M2TD3Error, NamesOptions, NonFinite, describe_os_error
from m2td3.evaluation.grid import evaluate_request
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
from m2td3.run_folder.provenance import describe_process
from m2td3.run_folder.request import EvaluationRequest, answered_by
from m2td3.run_folder.summary import CurvePoint, EvaluationSummary, readable_points
from m2td3.scenarios import get_scenario, scenario_definition
from m2td3.scenarios.backends import REFERENCE_BACKEND
from m2td3.scenarios.registry import is_user_scenario

#: What user code may raise besides Exception: ``sys.exit()`` in a module, a factory or ``act``
#: must not end ``m2td3 evaluate`` with no result and no message.
USER_ERRORS = (Exception, SystemExit)


#: The factory parameter that receives ``--train-seed``.
TRAIN_SEED = "train_seed"
#: The factory parameter that receives each ``--step``.
STEP = "step"
#: ``external.json``'s flag: the policy was evaluated at ``--step`` checkpoints (a curve), not
#: once at no step (a level, recorded at step 0). Records without it: no step.
STEPPED = "stepped"


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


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
            raise NamesOptions("{policy}: no such file {path}", path=path)
        spec = importlib.util.spec_from_file_location(f"m2td3_external_{path.stem}", path)
        if spec is None or spec.loader is None:  # a file Python cannot import (not a .py)
            raise NamesOptions("{policy}: {path} is not a Python file", path=path)
        loaded = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = loaded
        try:
            spec.loader.exec_module(loaded)
        except USER_ERRORS as error:
            raise NamesOptions(
                "{policy}: {path} failed to import: {why}", path=path, why=_user_error(error)
            ) from None
        return loaded, path
    try:
        loaded = importlib.import_module(module)
    except ImportError as error:
        raise NamesOptions(
            "{policy}: cannot import module {module!r} ({error})", module=module, error=error
        ) from None
    except USER_ERRORS as error:
        raise NamesOptions(
            "{policy}: module {module!r} failed to import: {why}", module=module,
            why=_user_error(error),
        ) from None  # fmt: skip
    source = getattr(loaded, "__file__", None)
    return loaded, Path(source) if source else None


def _keyword(target: Callable, name: str) -> inspect.Parameter | None:
    """``target``'s parameter ``name`` when it can be given by keyword, else None."""
    try:
        parameters = inspect.signature(target).parameters
    except (TypeError, ValueError):
        return None
    found = parameters.get(name)
    if found is None or found.kind not in (found.POSITIONAL_OR_KEYWORD, found.KEYWORD_ONLY):
        return None
    return found


def _takes_train_seed(target: Callable) -> bool:
    return _keyword(target, TRAIN_SEED) is not None


def _factory_call(target: Callable) -> Callable[[int, int | None], Any] | None:
    """How to call ``target`` as a factory given the train seed and the step (None: no
    ``--step``), or None when it is ``act`` itself: a callable needing no argument is a factory,
    and so is one whose only required parameters are ``train_seed`` and ``step``; each is given
    by keyword when the factory has it (the step only when there is one)."""
    try:
        parameters = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):
        return None
    takes = {name for name in (TRAIN_SEED, STEP) if _keyword(target, name) is not None}
    required = [
        p for p in parameters
        if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        and p.name not in takes
    ]  # fmt: skip
    if required:
        return None

    def call(seed: int, step: int | None) -> Any:
        given = {TRAIN_SEED: seed, STEP: step}
        return target(**{k: v for k, v in given.items() if k in takes and v is not None})

    return call


def parse_steps(steps: int | str | Iterable[int] | None) -> list[int] | None:
    """The policy's checkpoint steps in increasing order, once each: an integer (a NumPy one
    too), a list of them, or text like ``10000,20000``; None: no step. Anything else is one
    line (named ``step``, as the API and the command line call it)."""
    if steps is None:
        return None
    if isinstance(steps, str):
        parts = [p.strip() for p in steps.split(",")]
        found: list[Any] = [int(p) if re.fullmatch(r"\d+", p) else p for p in parts]
    elif isinstance(steps, int | numbers.Integral):
        found = [steps]
    else:
        try:
            found = list(steps)
        except TypeError:
            found = [steps]
    bad = [s for s in found
           if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0]  # fmt: skip
    if bad or not found:
        raise BadSetting(
            "step", "takes checkpoint steps like 10000 or 10000,20000,30000 (integers >= 0), "
            f"got {steps!r}",
        )  # fmt: skip
    return sorted({int(s) for s in found})


def split_spec(spec: str) -> tuple[str, str]:
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise NamesOptions("{policy} takes MODULE:ATTR or path/to/file.py:ATTR, got {spec!r}",
                           spec=spec)  # fmt: skip
    return module, attr


def policy_identity(spec: str) -> str:
    """What names one policy whatever the working folder: the resolved file (or the module's
    name) and the attribute."""
    module, attr = split_spec(spec)
    if module.endswith(".py") or "/" in module:
        module = str(Path(module).resolve())
    return f"{module}:{attr}"


def load_external_policy(
    spec: str,
    scenario: str,
    clip_actions: bool = False,
    train_seed: int = 0,
    step: int | None = None,
) -> tuple[WorkerPolicy, str]:
    """(a checked ``act``, the SHA-256 identifying it) for ``MODULE:ATTR`` on ``scenario``; a
    factory with a ``train_seed`` parameter is called with ``train_seed``, one with a ``step``
    parameter with ``step`` (that checkpoint's policy; None: the factory's own default)."""
    module, attr = split_spec(spec)
    loaded, source = _import(module)
    if not hasattr(loaded, attr):
        raise NamesOptions("{policy}: {module!r} has no attribute {attr!r}", module=module,
                           attr=attr)  # fmt: skip
    target = getattr(loaded, attr)
    if not callable(target):
        raise NamesOptions("{policy}: {spec} is not callable", spec=spec)
    factory = _factory_call(target)
    if train_seed != 0 and not _takes_train_seed(target):
        # every train seed would evaluate the same policy: pseudo-replication, never silent
        raise NamesOptions(
            "{train_seed} {seed}: {spec} has no train_seed parameter, so every train seed would "
            "evaluate the same policy; give the factory a train_seed parameter that loads that "
            "seed's model (docs/evaluation.md), or evaluate each seed's own module",
            seed=train_seed, spec=spec,
        )  # fmt: skip
    takes_step = factory is not None and _keyword(target, STEP) is not None
    if step is not None and not takes_step:
        # every step would evaluate the same policy: a flat "curve" of one model, never silent
        raise NamesOptions(
            "{step}: {spec} is not a factory with a step parameter, so every step would "
            "evaluate the same policy; give the factory a step parameter that loads that "
            "step's checkpoint (docs/evaluation.md)", spec=spec,
        )  # fmt: skip
    needs_step = takes_step and cast(inspect.Parameter, _keyword(target, STEP)).default is (
        inspect.Parameter.empty
    )
    if step is None and needs_step:
        raise NamesOptions(
            "{policy}: the factory {spec} needs a step (its step parameter has no default); "
            "give {step} with the checkpoint steps to evaluate", spec=spec,
        )  # fmt: skip
    if factory is not None:
        try:
            act = factory(train_seed, step)
        except USER_ERRORS as error:
            at = "" if step is None else f" at step {step}"
            raise NamesOptions(
                "{policy}: the factory {spec} failed{at}: {why}", spec=spec, at=at,
                why=_user_error(error),
            ) from None  # fmt: skip
    else:
        act = target
    if not callable(act):
        raise NamesOptions("{policy}: the factory {spec} did not return a callable", spec=spec)
    digest = hashlib.sha256(attr.encode())
    if source is not None and source.is_file():
        try:
            digest.update(source.read_bytes())
        except OSError as error:
            raise NamesOptions(
                "{policy}: {why}", why=describe_os_error(error, reading=True)
            ) from None
    policy = cast(WorkerPolicy, checked(act, spec, scenario, clip_actions))
    # How an evaluation worker process rebuilds this very policy (m2td3.evaluation.engine).
    policy.worker_spec = {
        "kind": "external", "spec": policy_identity(spec), "scenario": scenario,
        "clip_actions": clip_actions, "train_seed": train_seed, "step": step,
        "sha256": digest.hexdigest(),
    }  # fmt: skip
    return policy, digest.hexdigest()


def checked(
    act: Any, name: str, scenario: str, clip_actions: bool = False, may_clip: bool = True
) -> Policy:
    """``act`` wrapped so a wrong output shape, a non-finite action or one outside the action
    space (unless ``clip_actions``: then clipped into it) is one line; ``may_clip``: the caller
    has the ``clip_actions`` option to advise (a function given to ``m2td3.evaluate`` has not)."""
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
            raise NonFinite(f"the policy {name} returned a non-finite action")
        bound = env.max_action
        if clip_actions:
            out = np.clip(out, -bound, bound)
        elif np.any(np.abs(out) > bound * (1 + 1e-6)):
            found = (
                f"the policy {name} returned an action outside the action space [-{bound:g}, "
                f"{bound:g}] (largest |a| = {np.abs(out).max():.4g})"
            )
            if not may_clip:
                raise M2TD3Error(f"{found}; clip its actions into the space in the function")
            raise NamesOptions(
                "{found}; give {clip_actions} to clip its actions into the space", found=found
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
    stepped: bool = False,
) -> None:
    """An output folder of another policy (or another train seed of it) is never overwritten
    without ``overwrite``; a folder that is neither new nor an external evaluation is refused.
    ``label``: the folder is the default one of this label, so one holding another label's
    results is refused too (two labels that a case-insensitive or normalising file system
    reads as one name); an explicit ``--out`` may be evaluated again under a new label.
    ``stepped``: this call evaluates ``--step`` checkpoints (a learning curve, which another
    step adds to); a folder holding the policy evaluated at no step (a level) is not turned into
    a curve without ``overwrite``, nor a curve into a level."""
    if run.is_run():
        raise NamesOptions("{out} {root} holds a training run; give another folder", root=run.root)
    if run.root.exists() and not run.root.is_dir():
        raise NamesOptions("{out} {root} is a file; give a folder", root=run.root)
    if not run.is_external():
        if run.root.is_dir() and any(p.name != ".lock" for p in run.root.iterdir()):
            raise NamesOptions(
                "{out} {root} is not empty and holds no external evaluation; give a new or empty "
                "folder", root=run.root,
            )  # fmt: skip
        return
    record = read_json(run.external, "external policy record")
    recorded = record.get("identity", record.get("policy")) if isinstance(record, dict) else None
    mine = policy_identity(spec)
    if recorded not in (mine, spec) and not overwrite:
        raise NamesOptions(
            "{out} {root} holds the results of another policy ({recorded}); give another {out}, "
            "or {overwrite} to replace them", root=run.root, recorded=recorded,
        )  # fmt: skip
    recorded_seed = record.get(TRAIN_SEED, 0) if isinstance(record, dict) else 0
    if recorded_seed != train_seed and not overwrite:
        raise NamesOptions(
            "{out} {root} holds train seed {recorded} of this policy, not {train_seed} {seed}; "
            "give another {out}, or {overwrite} to replace them",
            root=run.root, recorded=recorded_seed, seed=train_seed,
        )  # fmt: skip
    recorded_label = record.get("label") if isinstance(record, dict) else None
    if label is not None and recorded_label != label and not overwrite:
        raise NamesOptions(
            "the folder for {label} {mine!r}, {root}, holds the results of {label} {theirs!r}; "
            "give {out}, or {overwrite} to replace them",
            mine=label, root=run.root, theirs=recorded_label,
        )  # fmt: skip
    recorded_stepped = isinstance(record, dict) and record.get(STEPPED) is True
    if recorded_stepped != stepped and run.evaluation_summary.exists() and not overwrite:
        raise NamesOptions(
            "{out} {root} holds the learning curve of this policy (evaluated with {step}); give "
            "{step} to add points to it, another {out}, or {overwrite} to replace it"
            if recorded_stepped
            else "{out} {root} holds this policy evaluated without {step} (a level, not a "
            "learning curve); give another {out}, or {overwrite} to replace it by the curve",
            root=run.root,
        )  # fmt: skip


def _kept_points(
    run: RunFolder,
    spec: str,
    scenario: str,
    train_seed: int,
    stepped: bool,
    digest: str,
    request: EvaluationRequest,
    evaluated: Iterable[int],
    overwrite: bool,
    notice: Callable[[str], None],
) -> tuple[list[CurvePoint], list[CurvePoint], Any]:
    """(the earlier curve points this evaluation keeps, those it replaces, the earlier search
    entry): the points of this policy (the same identity, train seed and source), scenario and
    request (its protocol; a full request's curve holds only full points, an adaptive one's
    full points and those of its δ and bound), evaluated with ``--step`` as this call is or
    without it as this call is. An earlier point this call would drop at a step it does not
    evaluate (its grid removed with it) is refused in one line, naming the steps and why, unless
    ``overwrite`` (then it is named in one notice line); a folder of another policy, train seed
    or kind (a curve, a level), which only ``overwrite`` gets this far, is replaced whole."""
    if not run.is_external():
        return [], [], None
    record = read_json(run.external, "external policy record")
    record = record if isinstance(record, dict) else {}
    previous, old_search = readable_points(run.evaluation_summary, scenario)
    same_policy = record.get("identity", record.get("policy")) in (policy_identity(spec), spec)
    same_kind = (record.get(STEPPED) is True) == stepped
    if not same_policy or record.get(TRAIN_SEED, 0) != train_seed or not same_kind:
        return [], previous, None
    reasons: dict[str, list[int]] = {}
    kept = []
    for point in previous:
        reason = (
            "another scenario" if point.scenario != scenario
            else "other points, episodes or seed" if point.settings() != request.settings()
            else "the policy's source file changed" if point.policy_sha256 != digest
            else "another backend" if point.backend != REFERENCE_BACKEND
            else "adaptive, and this evaluation is full" if point.adaptive is not None
            and request.adaptive is None
            else "another adaptive δ or bound"
            if not answered_by(point.adaptive, request.adaptive)
            else None
        )  # fmt: skip
        if reason is None:
            kept.append(point)
        elif point.step not in evaluated:
            reasons.setdefault(reason, []).append(point.step)
    why = "; ".join(
        f"step{'s' if len(steps) > 1 else ''} {', '.join(map(str, steps))}: {reason}"
        for reason, steps in reasons.items()
    )
    if reasons and not overwrite:
        raise NamesOptions(
            "{root} holds curve points this evaluation would drop ({why}); evaluate those steps "
            "too with the same settings, give another {out}, or {overwrite} to drop them",
            root=run.root, why=why,
        )  # fmt: skip
    if reasons:
        notice(f"{run.root}: earlier curve points dropped ({why})")
    dropped = [p for p in previous if p not in kept]
    return kept, dropped, old_search


def evaluate_external(
    spec: str,
    scenario: str,
    request: EvaluationRequest,
    out: Path | None = None,
    label: str | None = None,
    *,
    train_seed: int = 0,
    progress: bool = False,
    overwrite: bool = False,
    clip_actions: bool = False,
    notice: Callable[[str], None] = _stderr,
) -> tuple[EvaluationSummary, Path]:
    """Evaluate ``MODULE:ATTR`` into ``out`` (default: :func:`default_output`) as ``request``
    asks; returns the summary and the folder it was written to. ``train_seed`` is the seed the
    policy was trained with (reports average the train seeds of one label); the request's seed
    is the evaluation's. ``request.checkpoints``: ``"last"``, the policy once (a level recorded
    at step 0), or the steps (see :func:`parse_steps`) a factory with a ``step`` parameter is
    called with, one curve point each, added to the folder's earlier points of the same policy
    and settings (a step evaluated again replaces its point); the summary's ``last`` is the
    highest step. The search runs at the highest step of this call."""
    if (
        isinstance(train_seed, bool)
        or not isinstance(train_seed, numbers.Integral)
        or not (0 <= train_seed <= MAX_SEED)
    ):
        raise BadSetting(
            "train_seed", f"must be an integer in [0, {MAX_SEED:,}], got {train_seed!r}"
        )
    train_seed = int(train_seed)
    checkpoints = request.checkpoints
    chosen_steps = None if checkpoints == "last" else parse_steps(checkpoints)
    stepped = chosen_steps is not None
    info = get_scenario(scenario)
    dummy = np.zeros((2, scenario_spec(info.name).obs_dim), np.float32)
    order: list[int | None] = [*chosen_steps] if chosen_steps is not None else [None]
    loaded: dict[int | None, WorkerPolicy] = {}
    digest = ""
    for step in order:  # every checkpoint loads and acts before any work
        act, found = load_external_policy(spec, info.name, clip_actions, train_seed, step)
        if digest and found != digest:
            raise M2TD3Error(f"the policy {spec} changed while it was loaded; evaluate it again")
        digest = found
        act(dummy)
        if not loaded:
            loaded[step] = act  # the first is evaluated first; the others are loaded again then
        del act  # at most two checkpoints in memory at a time
    chosen = out is None  # the default folder of this label: see _check_output
    if out is None:
        out = default_output(spec, info.name, label, digest, train_seed)
    run = RunFolder(out)
    label = label or split_spec(spec)[1]  # the attribute's name, as in the report
    checked_label = label if chosen else None
    _check_output(run, spec, overwrite, train_seed, checked_label, stepped)
    settings = request.settings()
    evaluated = [0 if step is None else step for step in order]
    with exclusive(run.lock_file, "evaluation folder"):
        # under the lock: no evaluator between
        _check_output(run, spec, overwrite, train_seed, checked_label, stepped)
        kept, dropped, old_search = _kept_points(
            run, spec, info.name, train_seed, stepped, digest, request, evaluated, overwrite,
            notice,
        )  # before any work: what would be dropped is refused now, not after the episodes
        # Everything is computed before anything is written: a re-evaluation that fails (a
        # policy that raises, Ctrl-C) leaves the folder's record and results as they were,
        # never a new label and hash over the old numbers.
        evaluations, keys = {}, {}
        for step in order:
            if step in loaded:
                act = loaded.pop(step)
            else:
                act, found = load_external_policy(spec, info.name, clip_actions, train_seed, step)
                if found != digest:
                    raise M2TD3Error(
                        f"the policy {spec} changed while it was evaluated; evaluate it again"
                    )
            at = 0 if step is None else step
            evaluation = evaluate_request(act, info.name, request, progress)
            evaluation.meta = {
                "step": at, "policy_sha256": digest, "algorithm": label, TRAIN_SEED: train_seed,
                "provenance": describe_process(),  # who made this grid (docs/run-folder.md)
            }  # fmt: skip
            evaluations[at], keys[at] = evaluation, cache_key(info.name, at, digest, settings)
        top = max(evaluations)
        result = found_search = None
        if request.search:  # steps run in increasing order: ``act`` is the highest step's
            result = search_worst_case(
                act, info.name, evaluations[top].worst_omega, evaluations[top].worst,
                request.episodes, request.search_budget, request.seed, request.workers,
            )  # fmt: skip
            found_search = {"step": top, **result.summary()}
        curve = {p.step: p for p in kept}
        for at, evaluation in evaluations.items():
            curve[at] = curve_point(evaluation, keys[at])
        if (
            not request.search
            and isinstance(old_search, dict)
            and old_search.get("step") in (set(curve) - set(evaluations))
        ):
            found_search = old_search  # an earlier search of a point this call keeps
        last = curve[max(curve)]
        summary = EvaluationSummary(
            scenario=info.name, algorithm=label, seed=train_seed, preset="external",
            checkpoints=tuple(curve[s] for s in sorted(curve)), last=last, search=found_search,
        )  # fmt: skip
        # Then the files. The summary is what the report reads, so it is written last and,
        # when the record changes, removed first: a kill between two writes leaves a folder
        # with no results (reported as not evaluated, evaluated again by the next call), never
        # a record beside another policy's numbers. The record comes next, so a new folder is
        # known as this policy's. A record that stays as it was (more steps of one policy)
        # keeps the earlier summary until the new one replaces it, so a kill loses no point.
        record = {
            "policy": spec, "identity": policy_identity(spec), "policy_sha256": digest,
            "label": label, "scenario": info.name, TRAIN_SEED: train_seed, STEPPED: stepped,
        }  # fmt: skip
        if is_user_scenario(info):  # the report rebuilds it from here, never from user code
            record["scenario_definition"] = scenario_definition(info)
        if not run.is_external() or read_json(run.external, "external policy record") != record:
            run.evaluation_summary.unlink(missing_ok=True)
            write_json(run.external, record)
        for point in dropped:  # no grid left behind without its curve point
            if point.step not in curve:
                for suffix in (".npz", ".json"):
                    run.grid(point.step).with_suffix(suffix).unlink(missing_ok=True)
        for at, evaluation in evaluations.items():
            evaluation.save(run.grid(at))
        for step in {*curve, *(p.step for p in dropped)}:
            if found_search is None or step != found_search["step"]:
                run.search(step).unlink(missing_ok=True)  # not this curve's search
        if result is not None:
            atomic_write(
                run.search(top),
                lambda f: np.savez(
                    f, omegas=result.evaluated_omegas, values=result.evaluated_values
                ),
            )
        summary.write(run.evaluation_summary)
    return summary, Path(out)
