"""Run logs: one JSON object per line in ``metrics.jsonl`` and TensorBoard event files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from tensorboardX import SummaryWriter

from m2td3.training.storage import write_bytes


def _plain(value: Any) -> Any:
    array = np.asarray(value)
    return array.item() if array.ndim == 0 else array.tolist()


class RunLogger:
    """Appends records to ``metrics.jsonl`` and mirrors scalars to TensorBoard.

    On resume from a state saved at step ``s``, records after ``s`` (written before the kill)
    are dropped from the JSONL file and purged from TensorBoard, so every step appears once.
    """

    def __init__(self, run_dir: Path, resume_step: int | None = None):
        self.path = Path(run_dir) / "metrics.jsonl"
        if resume_step is not None and self.path.exists():
            kept = [
                line
                for line in self.path.read_text().splitlines()
                if line.strip() and _step_of(line) is not None and _step_of(line) <= resume_step
            ]
            write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        self.file = self.path.open("a")
        purge = None if resume_step is None else resume_step + 1
        self.tb = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=purge)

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
        self.file.flush()
        self.tb.flush()

    def close(self) -> None:
        self.file.close()
        self.tb.close()


def _step_of(line: str) -> int | None:
    try:
        return int(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return None  # a line cut by the kill


def read_metrics(run_dir: Path, kind: str | None = None) -> list[dict[str, Any]]:
    path = Path(run_dir) / "metrics.jsonl"
    records = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if kind is None or record.get("kind") == kind:
            records.append(record)
    return records
