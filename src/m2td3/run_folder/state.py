"""Full training states: written so that a kill at any instant leaves one complete, verified
state to resume from, and logs that never hold a record the state does not.

Order of a save (each step a named crash point for the tests):
1. the state folder's files (learner, buffer, loop), each atomic;
2. the logs flushed and fsynced, so they hold every record up to the state's step;
3. their checksums into the manifest, then the pointer moved (one atomic rename);
4. older state folders removed.
A resume truncates the logs back to the state's step (no duplicates).
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import (
    atomic_write,
    crash_point,
    load_npz,
    load_pytree,
    read_json_object,
    save_pytree,
    write_json,
)
from m2td3.run_folder.layout import RunFolder

LEARNER, BUFFER, LOOP = "learner.msgpack", "buffer.npz", "loop.json"
#: What can be done with a damaged replay buffer: nothing recomputes one (its transitions were
#: collected while training), and resuming without it is refused as a missing buffer.
BUFFER_ADVICE = (
    "a replay buffer cannot be recomputed: restore the run's state folder from a copy, or "
    "train the run again into a new --run-dir (its policy checkpoints can still be evaluated)"
)


class Restorable(Protocol):
    """What a replay buffer offers to be saved with a state (training.buffer.ReplayBuffer)."""

    def save(self, file: Any) -> None: ...
    def restore(self, rows: np.ndarray, cursor: np.ndarray) -> None: ...


def save_state(
    run: RunFolder,
    learner: Any,
    loop: Any,
    buffer: Restorable | None = None,
    flush_logs: Callable[[], None] | None = None,
) -> None:
    """Write one full state (``loop`` is a dataclass of host-side progress with a ``step``)."""
    folder = run.state_dir(loop.step)
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / LEARNER, folder / LOOP]
    save_pytree(folder / LEARNER, learner)
    if buffer is not None:
        atomic_write(folder / BUFFER, buffer.save)
        written.append(folder / BUFFER)
    write_json(folder / LOOP, dataclasses.asdict(loop))
    crash_point("state_written")
    if flush_logs is not None:
        flush_logs()
    crash_point("logs_flushed")
    old = [p for p in run.state_dirs() if p != folder]
    run.record(written)
    run.point_at_state(loop.step)
    crash_point("pointer_moved")
    for path in old:
        shutil.rmtree(path, ignore_errors=True)
    if old:
        run.record([], drop=old)


def load_state(
    run: RunFolder,
    template: Any,
    loop_type: type,
    buffer: Restorable | None = None,
) -> tuple[Any, Any] | None:
    """(learner, loop) of the latest state, each file verified against the manifest and the
    template; None when no state was saved yet (killed before the first save)."""
    folder = run.latest_state_dir()
    if folder is None:
        return None
    run.verify(folder / LEARNER, "learner state")
    learner = load_pytree(folder / LEARNER, template, "learner state")
    if buffer is not None:
        run.verify(folder / BUFFER, "replay buffer")
        arrays = load_npz(folder / BUFFER, "replay buffer", ("rows", "cursor"), BUFFER_ADVICE)
        try:
            buffer.restore(arrays["rows"], arrays["cursor"])
        except ValueError as error:
            raise M2TD3Error(
                f"corrupt replay buffer {folder / BUFFER}: {error}; {BUFFER_ADVICE}"
            ) from None
    run.verify(folder / LOOP, "loop state")
    return learner, read_loop(folder / LOOP, loop_type)


def read_loop(path: Path, loop_type: type) -> Any:
    """A loop-state dataclass from JSON: every field required, each of its declared type."""
    kinds: dict[str, type | tuple[type, ...]] = {
        "int": int,
        "float": (int, float),
        "dict[str, Any] | None": dict,
    }
    fields = {f.name: kinds.get(str(f.type), object) for f in dataclasses.fields(loop_type)}
    data = read_json_object(path, "loop state", fields)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise M2TD3Error(f"corrupt loop state {path}: unknown key(s) {', '.join(unknown)}")
    loop = loop_type(**data)
    _check_rng_state(loop.rng_state, path)
    return loop


def _check_rng_state(state: Any, path: Path) -> None:
    try:
        np.random.Generator(np.random.PCG64()).bit_generator.state = state
    except (TypeError, ValueError, KeyError) as error:
        raise M2TD3Error(
            f"corrupt loop state {path}: rng_state is not a PCG64 state ({error})"
        ) from None


def clean_interrupted_writes(run: RunFolder) -> list[Path]:
    """Remove what a kill mid-write leaves behind: ``.tmp`` files and state folders the pointer
    does not name (a half-written final save). Returns the removed paths."""
    from m2td3.run_folder.lock import is_locked

    removed = []
    folders = [run.root, run.checkpoints, *run.state_dirs()]
    if not (run.evaluation_lock.exists() and is_locked(run.evaluation_lock)):
        folders.append(run.evaluation)  # never the files of an evaluation running beside us
    for folder in folders:
        if folder.is_dir():
            for tmp in folder.glob(".*.tmp"):
                tmp.unlink(missing_ok=True)
                removed.append(tmp)
    current = run.latest_state_dir()
    stale = [p for p in run.state_dirs() if p != current]
    for path in stale:
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    if stale:
        run.record([], drop=stale)
    return removed
