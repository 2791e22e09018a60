"""One writer per run folder: an exclusive ``fcntl.flock`` on ``RUN/.lock``.

The kernel releases a flock when its process dies, so the lock of a killed process is simply
taken over; the file holds the PID of the holder for the error message. Within one process the
lock is re-entrant (a demo trains, then evaluates the same folder).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from m2td3.errors import FolderInUse, M2TD3Error

_held: dict[Path, tuple[int, int]] = {}  # resolved lock path -> (fd, depth)


def holder_pid(lock_file: Path) -> int | None:
    try:
        text = Path(lock_file).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


#: Never through a symbolic link: a lock file that is one is refused (its folder's accessors
#: name the link first, see RunFolder), so a lock never truncates or writes a file elsewhere.
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def is_locked(lock_file: Path) -> bool:
    """Whether another live process holds the lock (never blocks). A lock file that is a
    symbolic link is nobody's lock (no process of ours takes one)."""
    path = Path(lock_file).resolve()
    if path in _held or not os.path.lexists(lock_file):
        return False
    try:
        fd = os.open(lock_file, os.O_RDONLY | _NOFOLLOW)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


@contextlib.contextmanager
def exclusive(lock_file: Path, what: str) -> Iterator[None]:
    """Hold the lock for the block, or fail at once naming the PID that holds it."""
    path = Path(lock_file).resolve()
    if path in _held:
        fd, depth = _held[path]
        _held[path] = (fd, depth + 1)
        try:
            yield
        finally:
            fd, depth = _held[path]
            _held[path] = (fd, depth - 1)
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock_file, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o644)
    except OSError as error:
        if os.path.islink(lock_file):
            raise M2TD3Error(
                f"{lock_file} is a symbolic link: refused (a lock file is written only where it "
                "lies); remove it"
            ) from None
        raise M2TD3Error(f"cannot write {what} {path.parent}: {error.strerror or error}") from None
    if os.fstat(fd).st_nlink > 1:  # a hard link: the pid would be written into another file too
        os.close(fd)
        raise M2TD3Error(
            f"{lock_file} is a hard link to another file: refused (a lock file is written only "
            "where it lies); remove it"
        )
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        pid = holder_pid(path)
        who = f"process {pid}" if pid else "another process"
        raise FolderInUse(
            f"{what} {path.parent} is in use by {who} (lock {path}); wait for it to end or stop it"
        ) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _held[path] = (fd, 1)
    try:
        yield
    finally:
        _held.pop(path, None)
        os.close(fd)  # closing the descriptor releases the flock
