"""The entry point of the package's child jobs: ``python -P -m m2td3.workflows.jobs SPEC``, SPEC a
job spec (:mod:`m2td3.run_folder.job`: one JSON document), as :func:`m2td3.children.start` runs
it for the background evaluation of ``train --evaluate-every`` and for each step of a sweep's
job. The spec's kind names the workflow function called, the same one the command line's door
calls, with the spec's arguments: ``evaluate`` (:func:`~m2td3.workflows.evaluate.evaluate_runs`
of one run folder and a request), ``train`` (:func:`~m2td3.workflows.train.train_as_asked` of
train settings, a new folder or one to resume) and ``attack``
(:func:`~m2td3.workflows.attack.attack_runs`). No flag is parsed here.

It sits on the workflows' floor because it calls workflows. The training floor, whose background
evaluator starts an evaluation job, cannot name a module above it (``tests/test_floors.py`` counts
a module's name written in the code as a dependency): the workflow that sets up the background
evaluation gives it this module's name (:data:`m2td3.workflows.JOB_MODULE`, in
``EvaluateEvery.job``), as it gives it every other setting.

A job that fails prints one line, ``error: …``, last on its stderr and exits with status 2, or
with :data:`~m2td3.errors.EXIT_IN_USE` when a folder it needs is in use (the command line's
statuses: the parent tells a busy folder from a failure); Ctrl-C: status 130.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NoReturn

from m2td3.algorithms import Hyperparameters
from m2td3.errors import (
    EXIT_IN_USE,
    EXIT_INTERRUPTED,
    FolderInUse,
    M2TD3Error,
    flag_word,
    one_line,
)
from m2td3.run_folder.job import EVALUATE, read_spec, spec_text
from m2td3.run_folder.provenance import set_invocation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.workflows import JOB_MODULE
from m2td3.workflows.settings import TrainSettings


def train_job(
    settings: dict[str, Any],
    *,
    run_dir: str | os.PathLike[str] | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """The spec of a training: ``settings`` are :class:`~m2td3.workflows.settings.TrainSettings`
    fields (those not given left out; ``hyperparameters`` as ``{name: text}``, each text read
    as that hyperparameter's type, as ``--set name=text`` is), into ``run_dir`` or continuing
    ``resume_dir``."""
    return {
        "kind": "train",
        "settings": settings,
        "run_dir": None if run_dir is None else os.fspath(run_dir),
        "resume_dir": None if resume_dir is None else os.fspath(resume_dir),
    }


def attack_job(
    run_dir: str | os.PathLike[str],
    *,
    steps: int,
    record_every: int,
    episodes: int,
    repeats: int,
    seed: int,
    checkpoint: str | int = "last",
) -> dict[str, Any]:
    """The spec of the force setting's worst case of one checkpoint of ``run_dir``
    (:func:`~m2td3.workflows.attack.attack_runs`' arguments)."""
    return {
        "kind": "attack", "run_dir": os.fspath(run_dir), "checkpoint": checkpoint,
        "repeats": repeats, "steps": steps, "record_every": record_every, "episodes": episodes,
        "seed": seed,
    }  # fmt: skip


def _evaluate(spec: dict[str, Any]) -> Callable[[], object]:
    from m2td3.workflows.evaluate import evaluate_runs

    request = EvaluationRequest.from_json(spec["request"])
    return partial(evaluate_runs, [_path(spec["run_dir"])], request, progress=False)


def _train(spec: dict[str, Any]) -> Callable[[], object]:
    from m2td3.workflows.train import train_as_asked

    given = dict(spec["settings"])
    texts = given.pop("hyperparameters", None) or {}
    hyperparameters = dict(Hyperparameters.parse(f"{name}={text}") for name, text in texts.items())
    settings = TrainSettings(**given, hyperparameters=hyperparameters)
    run_dir, resume_dir = spec.get("run_dir"), spec.get("resume_dir")
    return partial(
        train_as_asked, settings, progress=False,
        run_dir=None if run_dir is None else _path(run_dir),
        resume_dir=None if resume_dir is None else _path(resume_dir),
    )  # fmt: skip


def _attack(spec: dict[str, Any]) -> Callable[[], object]:
    from m2td3.workflows.attack import attack_runs

    return partial(
        attack_runs, [_path(spec["run_dir"])], spec["checkpoint"], spec["repeats"],
        spec["steps"], spec["record_every"], spec["episodes"], spec["seed"], progress=False,
    )  # fmt: skip


def _path(value: object) -> str:
    if not isinstance(value, str) or not value:
        raise TypeError(f"a folder must be a non-empty string, got {value!r}")
    return value


#: Each kind's reader: the spec's arguments checked and bound to the workflow function.
KINDS: dict[str, Callable[[dict[str, Any]], Callable[[], object]]] = {
    EVALUATE: _evaluate,
    "train": _train,
    "attack": _attack,
}


def prepared(text: str) -> Callable[[], object]:
    """The job that ``text`` (a spec) asks for, ready to run; a spec that is not one of
    :data:`KINDS`' with its arguments is one line (:class:`~m2td3.errors.M2TD3Error`)."""
    spec = read_spec(text, KINDS)
    try:
        job = KINDS[spec["kind"]](spec)
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        what = f"missing {error}" if isinstance(error, KeyError) else str(error)
        raise M2TD3Error(f"bad {spec['kind']} job spec: {what}") from None
    set_invocation(api=JOB_MODULE, arguments=spec)  # the provenance of what it writes
    return job


def main(argv: Sequence[str] | None = None) -> NoReturn:
    """Run the job whose spec is the one argument; exit with its status (the module doc)."""
    from m2td3.reporting.terminal import degrade_unencodable

    args = list(sys.argv[1:] if argv is None else argv)
    for stream in (sys.stdout, sys.stderr):
        degrade_unencodable(stream)
    try:
        if len(args) != 1:
            raise M2TD3Error(f"usage: python -m {JOB_MODULE} SPEC (one job spec, JSON)")
        prepared(args[0])()
    except KeyboardInterrupt:
        sys.exit(EXIT_INTERRUPTED)
    except (M2TD3Error, OSError) as error:
        print(f"error: {one_line(error, flag_word)}", file=sys.stderr)
        sys.exit(EXIT_IN_USE if isinstance(error, FolderInUse) else 2)
    sys.exit(0)


__all__ = ["KINDS", "attack_job", "main", "prepared", "spec_text", "train_job"]

if __name__ == "__main__":
    main()
