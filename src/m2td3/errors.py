"""One exception type for every bad input, so the CLI can print it as a single line."""

from __future__ import annotations

import errno
import os
import traceback
from pathlib import Path


class M2TD3Error(ValueError):
    """A user-facing error whose message names what is allowed."""


#: Errors that only a write raises (a full disk, a read-only file system, a quota, a size limit).
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EFBIG})


def describe_os_error(error: OSError, reading: bool = False) -> str:
    """``cannot read`` / ``cannot write`` / ``cannot run`` FILE: what actually failed, from
    where the error was raised and its errno. ``reading``: the error came from loading files
    (a user's policy module and what it opens), so anything but a write-only errno is a read;
    a relative path is named with the working folder it was resolved against."""
    name = os.fsdecode(error.filename) if error.filename is not None else None
    where = f" {name}" if name else ""
    reason = error.strerror or str(error)
    frames = traceback.extract_tb(error.__traceback__) if error.__traceback__ else []
    if any(Path(f.filename).name == "subprocess.py" for f in frames):
        hint = " (is it installed?)" if error.errno == errno.ENOENT else ""
        return f"cannot run{where}: {reason}{hint}"
    if error.errno in WRITE_ERRNOS:
        return f"cannot write{where}: {reason}"
    if reading:
        relative = (
            f" (relative to the working folder {Path.cwd()})"
            if name and not Path(name).is_absolute()
            else ""
        )
        return f"cannot read{where}{relative}: {reason}"
    if error.errno in (errno.ENOENT, errno.EISDIR, errno.ENOTDIR):
        return f"cannot read{where}: {reason}"
    if error.errno in (errno.EACCES, errno.EPERM) and name:
        path = Path(name)
        if path.exists() and not os.access(path, os.R_OK):
            return f"cannot read{where}: {reason}"
        return f"cannot write{where}: {reason}"
    return f"cannot access{where}: {reason}"
