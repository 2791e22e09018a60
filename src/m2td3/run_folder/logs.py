"""Run logs: one JSON object per line in ``metrics.jsonl`` and TensorBoard event files.

TensorBoard tags are ``kind/name``; an array is one scalar per entry, and the entries of an ω
(``omega``, ``candidate_omega``) are named by the scenario's parameters
(``episode/omega/torso_mass``, ``train/candidate_omega/2/torso_mass``), other arrays by index
(``train/candidate_prob/2``). A new run's hyperparameters go to TensorBoard's HParams tab;
:func:`log_evaluation` adds a run's grid evaluation per checkpoint (``eval/R_worst``,
``eval/R_average``, ``eval/R_ref``: every statistic of run_folder/statistics.py).
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import read_json, write_bytes
from m2td3.run_folder.layout import RunFolder
from m2td3.run_folder.statistics import STATISTICS, log_values
from m2td3.run_folder.summary import CurvePoint
from m2td3.scenarios.backends import apart_suffix

if TYPE_CHECKING:  # imported where a writer is made: tensorboardX imports torch when installed
    from tensorboardX import SummaryWriter


def _plain(value: Any) -> Any:
    array = np.asarray(value)
    return array.item() if array.ndim == 0 else array.tolist()


class RunLogger:
    """Appends records to ``metrics.jsonl`` and mirrors scalars to TensorBoard.

    On resume from a state saved at step ``s``, records after ``s`` (written before the kill)
    are dropped from the JSONL file and purged from TensorBoard, so every step appears once.
    """

    def __init__(self, run: RunFolder, resume_step: int | None = None, tracker: Any = None):
        self.path = run.metrics
        #: An experiment tracker fed the same scalars (``run_folder.tracking.SafeTracker``).
        self.tracker = tracker
        if resume_step is not None and self.path.exists():
            kept = [
                line
                for line in _lines(self.path)
                if (step := _step_of(line)) is not None and step <= resume_step
            ]
            write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        try:
            # line-buffered: each record reaches the file in one append (write(2) with
            # O_APPEND), so an evaluation's records appended beside it never cut a line
            self.file = os.fdopen(open_for_append(self.path, create=True), "a", buffering=1)
        except OSError as error:
            raise M2TD3Error(f"cannot write {self.path}: {error.strerror or error}") from None
        purge = None if resume_step is None else resume_step + 1
        # tensorboardX names the file by the second: a resume within the same second would
        # overwrite the earlier file, so the name ends with the nanosecond (and sorts after it).
        suffix = f".{time.time_ns():020d}"
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(str(run.tensorboard), purge_step=purge, filename_suffix=suffix)
        config = _config(run)
        self.omega_names = _omega_names(config)
        if resume_step is None and config is not None:
            write_hparams(self.tb, config)

    def log(self, kind: str, step: int, values: dict[str, Any], tensorboard: bool = True) -> None:
        """One record in metrics.jsonl and (unless ``tensorboard`` is false: another writer
        owns those tags) its scalars in TensorBoard."""
        record = {"kind": kind, "step": int(step), **{k: _plain(v) for k, v in values.items()}}
        self.file.write(json.dumps(record) + "\n")
        if not tensorboard:
            return
        scalars = self.scalars(kind, values)
        for tag, value in scalars.items():
            self.tb.add_scalar(tag, value, step)
        if self.tracker is not None:  # the same scalars, under the same names
            self.tracker.log(step, scalars)

    def scalars(self, kind: str, values: dict[str, Any]) -> dict[str, float]:
        """A record's values as TensorBoard's (and a tracker's) scalars: an array is one scalar
        per entry (``train/candidate_omega/2/torso_mass`` is ω̂_2's)."""
        scalars = {}
        for name, value in values.items():
            array = np.asarray(value, dtype=np.float64)
            if array.ndim == 0:
                scalars[f"{kind}/{name}"] = float(array)
            else:
                for index in np.ndindex(array.shape):
                    tag = entry_tag(name, index, array.shape, self.omega_names)
                    scalars[f"{kind}/{name}/{tag}"] = float(array[index])
        return scalars

    def flush(self) -> None:
        """Everything logged so far is on disk when this returns (called before a state save
        moves the pointer)."""
        self.file.flush()
        os.fsync(self.file.fileno())
        self.tb.flush()

    def close(self) -> None:
        self.file.close()
        self.tb.close()


def _config(run: RunFolder) -> dict[str, Any] | None:
    """The run's saved config (a plain dict), None when there is none or it is unreadable: the
    logs never fail on it (training validates the config itself)."""
    if not run.config.is_file():
        return None
    try:
        data = read_json(run.config, "run config")
    except M2TD3Error:
        return None
    return data if isinstance(data, dict) else None


def _omega_names(config: Mapping[str, Any] | None) -> tuple[str, ...]:
    """The scenario's parameter names as tag parts (``torso mass`` -> ``torso_mass``)."""
    if config is None or not isinstance(config.get("scenario"), str):
        return ()
    from m2td3.scenarios import get_scenario

    try:
        names = get_scenario(config["scenario"]).uncertainty_set.names
    except M2TD3Error:
        return ()
    return tuple(re.sub(r"[^0-9A-Za-z_.-]+", "_", name).strip("_") for name in names)


def entry_tag(name: str, index: tuple[int, ...], shape: tuple[int, ...], omega_names) -> str:
    """The tag of one entry of a logged array: an ω's last axis by parameter name, the rest by
    index (``2/torso_mass``); any other array by index (``2`` or ``1_0``)."""
    if "omega" in name and omega_names and shape[-1] == len(omega_names):
        return "/".join([*(str(i) for i in index[:-1]), omega_names[index[-1]]])
    return "_".join(str(i) for i in index)


def _hparam_value(value: Any) -> int | float | str | bool:
    if isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return ",".join(map(str, value))
    return str(value)


#: The metrics the HParams tab shows beside a run's hyperparameters.
HPARAM_METRICS = (*(f"eval/{s.log_key}" for s in STATISTICS), "episode/return")


def write_hparams(tb: SummaryWriter, config: Mapping[str, Any]) -> None:
    """The run's configuration in TensorBoard's HParams tab (its metrics are the scalars
    logged under :data:`HPARAM_METRICS`), in the run's own event file."""
    from tensorboardX.summary import hparams

    values = {
        k: _hparam_value(v) for k, v in config.items() if k not in ("version", "hyperparameters")
    }
    hp = config.get("hyperparameters")
    if isinstance(hp, dict):
        values |= {f"hp/{k}": _hparam_value(v) for k, v in hp.items()}
    for summary in hparams(values, {name: float("nan") for name in HPARAM_METRICS}):
        tb.file_writer.add_summary(summary)


#: Event files of a run's evaluation (rewritten whole by each :func:`log_evaluation`).
EVALUATION_SUFFIX = ".evaluation"


def log_evaluation(run: RunFolder, checkpoints: Iterable[CurvePoint]) -> None:
    """The grid evaluation of every checkpoint (the ``checkpoints`` of the evaluation summary)
    as ``eval/R_worst``, ``eval/R_average``, ``eval/R_ref`` at its step, in an event file of its
    own beside the training's (one TensorBoard run); a later evaluation replaces it. Points of
    an approximate backend (``mjx``) go to ``eval-mjx/…`` in a file of their own."""
    points = sorted(checkpoints, key=lambda p: p.step)
    apart = apart_suffix(points[0].backend) if points else ""
    suffix, prefix = f"{EVALUATION_SUFFIX}{apart}", f"eval{apart}"
    run.tensorboard.mkdir(parents=True, exist_ok=True)
    for old in run.tensorboard.glob(f"events.out.tfevents.*{suffix}"):
        old.unlink(missing_ok=True)  # the summary holds every point: write them all again
    from tensorboardX import SummaryWriter

    tb = SummaryWriter(str(run.tensorboard), filename_suffix=suffix)
    try:
        for point in points:
            for key, value in log_values(point.statistics).items():
                tb.add_scalar(f"{prefix}/{key}", value, point.step)
    finally:
        tb.close()


def evaluation_record(point: CurvePoint) -> dict[str, Any]:
    """A checkpoint's grid evaluation as its ``metrics.jsonl`` record (kind ``eval``; ``eval-mjx``
    on the mjx backend): the metrics, the worst ω and the settings it was computed with."""
    record = {
        "kind": f"eval{apart_suffix(point.backend)}",
        "step": point.step,
        **log_values(point.statistics),
        "worst_omega": list(point.worst_omega),
        "points_per_dim": point.points_per_dim,
        "episodes": point.episodes,
        "seed": point.seed,
    }
    if point.adaptive is not None:
        record["adaptive_delta"] = point.adaptive.get("delta")
    return record


def append_evaluation_records(run: RunFolder, points: Iterable[CurvePoint]) -> None:
    """Every evaluation, from any door (a background one while training, ``m2td3 evaluate``,
    ``Run.evaluate``), appends its checkpoints' records to the run's ``metrics.jsonl``, the
    same ones its TensorBoard file holds; a record already there (the same step, settings and
    numbers: a cached grid evaluated again) is not repeated. One ``write(2)`` in append mode:
    a training writing beside it (line-buffered) never interleaves within a line."""
    if not run.metrics.is_file():
        return  # an external policy's folder, or a run without a log: nothing to add to
    present = [_parsed(line) for line in _lines(run.metrics) if '"kind": "eval' in line]
    new = [record for record in map(evaluation_record, points) if record not in present]
    if not new:
        return
    data = "".join(json.dumps(record) + "\n" for record in new).encode()
    try:
        fd = open_for_append(run.metrics)
    except OSError as error:
        raise M2TD3Error(f"cannot write {run.metrics}: {error.strerror or error}") from None
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    from m2td3.run_folder.tracking import track_evaluation

    track_evaluation(run.root, new, _omega_names(_config(run)))  # a tracked run gets them too


def open_for_append(path: Path, create: bool = False) -> int:
    """A descriptor appending to the log ``path`` itself: never through a symbolic link (the run
    folder's accessors name one first), never into a file hard-linked elsewhere."""
    flags = os.O_WRONLY | os.O_APPEND | getattr(os, "O_NOFOLLOW", 0) | (os.O_CREAT if create else 0)
    fd = os.open(path, flags, 0o666)
    if os.fstat(fd).st_nlink > 1:
        os.close(fd)
        raise M2TD3Error(
            f"{path} is a hard link to another file: refused (a run's log is written only "
            "inside its folder); replace it by a copy"
        )
    return fd


def _parsed(line: str) -> Any:
    try:
        return json.loads(line)
    except json.JSONDecodeError:
        return None  # a line cut by a kill, or damaged


def _lines(path) -> list[str]:
    """Lines of a log; undecodable bytes (a damaged file) become U+FFFD and the line is skipped
    by the JSON parse, never a traceback."""
    return [line for line in path.read_bytes().decode("utf-8", "replace").splitlines() if line]


def _step_of(line: str) -> int | None:
    try:
        step = json.loads(line)["step"]
    except (ValueError, KeyError, TypeError):
        return None  # a line cut by the kill, or damaged
    return step if isinstance(step, int) and not isinstance(step, bool) else None


def read_metrics(run: RunFolder | Path, kind: str | None = None) -> list[dict[str, Any]]:
    """The records of ``metrics.jsonl`` (of one ``kind``), skipping cut or damaged lines."""
    run = run if isinstance(run, RunFolder) else RunFolder(run)
    if not run.metrics.is_file():
        raise M2TD3Error(f"missing training log {run.metrics}")
    records = []
    for line in _lines(run.metrics):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and (kind is None or record.get("kind") == kind):
            records.append(record)
    return records
