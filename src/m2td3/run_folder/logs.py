"""Run logs: one JSON object per line in ``metrics.jsonl`` and TensorBoard event files."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from tensorboardX import SummaryWriter

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import write_bytes
from m2td3.run_folder.layout import RunFolder


def _plain(value: Any) -> Any:
    array = np.asarray(value)
    return array.item() if array.ndim == 0 else array.tolist()


class RunLogger:
    """Appends records to ``metrics.jsonl`` and mirrors scalars to TensorBoard.

    On resume from a state saved at step ``s``, records after ``s`` (written before the kill)
    are dropped from the JSONL file and purged from TensorBoard, so every step appears once.
    """

    def __init__(self, run: RunFolder, resume_step: int | None = None):
        self.path = run.metrics
        if resume_step is not None and self.path.exists():
            kept = [line for line in _lines(self.path) if _step_of(line) is not None]
            kept = [line for line in kept if _step_of(line) <= resume_step]
            write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        try:
            self.file = self.path.open("a")
        except OSError as error:
            raise M2TD3Error(f"cannot write {self.path}: {error.strerror or error}") from None
        purge = None if resume_step is None else resume_step + 1
        self.tb = SummaryWriter(str(run.tensorboard), purge_step=purge)

    def log(self, kind: str, step: int, values: dict[str, Any]) -> None:
        record = {"kind": kind, "step": int(step), **{k: _plain(v) for k, v in values.items()}}
        self.file.write(json.dumps(record) + "\n")
        for name, value in values.items():
            array = np.asarray(value, dtype=np.float64)
            if array.ndim == 0:
                self.tb.add_scalar(f"{kind}/{name}", float(array), step)
            else:  # arrays: one scalar per entry, e.g. candidate_omega/2_0 is ω̂_2, dimension 0
                for index in np.ndindex(array.shape):
                    tag = "_".join(str(i) for i in index)
                    self.tb.add_scalar(f"{kind}/{name}/{tag}", float(array[index]), step)

    def flush(self) -> None:
        """Everything logged so far is on disk when this returns (called before a state save
        moves the pointer)."""
        self.file.flush()
        os.fsync(self.file.fileno())
        self.tb.flush()

    def close(self) -> None:
        self.file.close()
        self.tb.close()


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
