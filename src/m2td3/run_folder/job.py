"""A child job's spec: what a process the package starts for one job (the background evaluation of
``train --evaluate-every``, each step of a sweep's job) is asked to do, as one JSON document, its
only argument: ``{"kind": "evaluate", "run_dir": ..., "request": <EvaluationRequest.to_json()>}``,
``{"kind": "train", ...}``, ``{"kind": "attack", ...}`` (docs/architecture.md, "Child jobs").

A spec carries the workflow's own arguments (a request, settings, folders), never command-line
flags, so the child calls the workflow function directly and parses no flag; the defaults it
uses are the ones its parent wrote into it. The spec travels as the child's argument (not a file:
nothing to clean up, and ``ps`` shows which run a child works on).

The spec is the run folder's floor's because every floor that starts a job writes one (training
its background evaluation, the workflows the sweep's steps); which module runs it is named by the
floor that starts the child (:mod:`m2td3.workflows.jobs`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder.request import EvaluationRequest

#: The kind of job that evaluates one run folder's checkpoints as a request asks.
EVALUATE = "evaluate"


def evaluate_job(run_dir: str | os.PathLike[str], request: EvaluationRequest) -> dict[str, Any]:
    """The spec of the evaluation of ``run_dir`` that ``request`` asks for."""
    return {"kind": EVALUATE, "run_dir": os.fspath(run_dir), "request": request.to_json()}


def spec_text(spec: dict[str, Any]) -> str:
    """The spec as the child's argument: one line of JSON (keys sorted: one text per spec)."""
    return json.dumps(spec, sort_keys=True, allow_nan=False)


def read_spec(text: str, kinds: Collection[str]) -> dict[str, Any]:
    """A spec from its text: a JSON object whose ``kind`` is one of ``kinds``, else one line."""
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as error:
        raise M2TD3Error(f"bad job spec: not JSON ({error})") from None
    if not isinstance(spec, dict):
        raise M2TD3Error(f"bad job spec: expected a JSON object, got {type(spec).__name__}")
    if spec.get("kind") not in kinds:
        raise M2TD3Error(
            f"bad job spec: kind {spec.get('kind')!r} is none of {', '.join(sorted(kinds))}"
        )
    return spec
