"""One exception type for every bad input, so the CLI can print it as a single line."""

from __future__ import annotations

import errno
import os
import string
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path


class M2TD3Error(ValueError):
    """A user-facing error whose message names what is allowed."""


class FolderInUse(M2TD3Error):
    """A folder another live process holds (its lock): trying again later may succeed. The
    command line exits with :data:`EXIT_IN_USE` for it, so a caller can tell it from bad input."""


#: The exit status of a command refused because a folder is in use (EX_TEMPFAIL: try again).
EXIT_IN_USE = 75
#: The exit status of a command or job stopped by Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


#: Errors that only a write raises (a full disk, a read-only file system, a quota, a size limit).
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EFBIG})


def describe_os_error(error: OSError, reading: bool = False) -> str:
    """``cannot read`` / ``cannot write`` / ``cannot run`` / ``cannot access`` FILE: what
    actually failed, from where the error was raised and its errno. ``reading``: the error came
    from loading files (a user's policy module and what it opens), so anything but a write-only
    errno is a read; a relative path is named with the working folder it was resolved against.

    Never raises: it runs inside error handlers (the CLI's, discovery's), where a second
    exception would bury the first under two tracebacks. Probing the file can itself fail
    (``Path.exists`` raises ``PermissionError`` below an unsearchable folder, ``Path.cwd`` a
    ``FileNotFoundError`` once the working folder is removed); then the plain wording is used."""
    name = reason = None
    try:
        name = os.fsdecode(error.filename) if error.filename is not None else None
        reason = error.strerror or str(error)
        return _describe(error, name, reason, reading)
    except Exception:  # see the docstring: the message must come out whatever failed
        where = f" {name}" if name else ""
        return f"cannot access{where}: {reason if reason else repr(error)}"


def _describe(error: OSError, name: str | None, reason: str, reading: bool) -> str:
    where = f" {name}" if name else ""
    frames = traceback.extract_tb(error.__traceback__) if error.__traceback__ else []
    if any(Path(f.filename).name == "subprocess.py" for f in frames):
        hint = " (is it installed?)" if error.errno == errno.ENOENT else ""
        return f"cannot run{where}: {reason}{hint}"
    if error.errno in WRITE_ERRNOS:
        return f"cannot write{where}: {reason}"
    if error.errno in (errno.EACCES, errno.EPERM) and name:
        # A folder on the way that cannot be searched (no execute permission) denies the file
        # whatever the file's own mode: name that folder, the one the user has to change.
        blocked = unsearchable_folder_above(Path(name))
        if blocked is not None:
            return (
                f"cannot access{where}: {reason} (the folder {blocked} cannot be searched: "
                "it lacks execute permission)"
            )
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
        try:
            readable = not path.exists() or _may(path, os.R_OK)
        except OSError:  # cannot even be looked at: neither a read nor a write is known to fail
            return f"cannot access{where}: {reason}"
        return f"cannot write{where}: {reason}" if readable else f"cannot read{where}: {reason}"
    return f"cannot access{where}: {reason}"


def unsearchable_folder_above(path: Path) -> Path | None:
    """The outermost existing folder above ``path`` that this process may not search (enter), or
    None. Never raises: ``os.path.isdir`` and ``os.access`` answer False where they cannot look."""
    for folder in reversed(Path(path).parents):
        if os.path.isdir(folder) and not _may(folder, os.X_OK):
            return folder
    return None


def _may(path: Path, mode: int) -> bool:
    """``os.access`` for the effective user, the one the kernel checks (the real one by
    default: they differ in a set-user-ID program)."""
    if os.access in os.supports_effective_ids:
        return os.access(path, mode, effective_ids=True)
    return os.access(path, mode)


#: Options that are switches: the API names them ``yes=True``, the command line ``--yes``.
SWITCHES = frozenset({"yes", "oversubscribe", "overwrite", "clip_actions", "search", "adaptive"})


def api_word(option: str) -> str:
    return f"{option}=True" if option in SWITCHES else option


def flag_word(option: str) -> str:
    return f"--{option.replace('_', '-')}"


class NamesOptions(M2TD3Error):
    """A message that names options: a template whose fields are options (``give {yes} to start
    it, or lower {points}``) or values given by keyword (never read as options, whatever they
    hold). Read as the Python API words the options (``yes=True``, ``points``); the command
    line's door words them as its flags (``worded(flag_word)``: ``--yes``, ``--points``), so no
    message raised below the doors names a flag."""

    def __init__(self, template: str, **values: object):
        self.template, self.values = template, values
        super().__init__(self.worded(api_word))

    def worded(self, word: Callable[[str], str]) -> str:
        fields = {name for _, name, _, _ in string.Formatter().parse(self.template) if name}
        options = {name: word(name) for name in fields - set(self.values)}
        return self.template.format(**options, **self.values)


class BadSetting(NamesOptions):
    """A setting out of range, named by the Python API's word for it (``points``, ``episodes``,
    ``search_budget``); the command line names its flag (``--points``)."""

    def __init__(self, name: str, rule: str):
        self.name, self.rule = name, rule
        self.template, self.values = "{" + name + "} {rule}", {"rule": rule}
        M2TD3Error.__init__(self, f"{name} {rule}")  # the setting's own name, even a switch's

    def worded(self, word: Callable[[str], str]) -> str:
        return f"{word(self.name)} {self.rule}"


def one_line(error: M2TD3Error | OSError, word: Callable[[str], str] = api_word) -> str:
    """The one line a door shows for ``error``: an OS error's wording (the file and what
    failed), a message naming options in the door's ``word`` for them, or the message itself."""
    if isinstance(error, OSError):
        return describe_os_error(error)
    return error.worded(word) if isinstance(error, NamesOptions) else str(error)


class NonFinite(M2TD3Error):
    """A value that must be finite is NaN or infinite (an ω, an action, an observation). While
    a run trains it means the run diverged: training's workflow says so with the step, by this
    type, never by the message's wording."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """``"; did you mean 'Hopper-2'? (names are case-sensitive)"``, the end of the refusal of a
    mistyped name: the choice that differs only in case, else the closest few (difflib)."""
    import difflib

    choices = list(choices)
    text = str(name)
    same = [c for c in choices if c.lower() == text.lower()]
    if same:
        return f"; did you mean {same[0]!r}? (names are case-sensitive)"
    lowered = {c.lower(): c for c in choices}
    close = difflib.get_close_matches(text.lower(), list(lowered), n=3, cutoff=0.6)
    if not close:
        return " (names are case-sensitive)"
    listed = " or ".join(repr(lowered[c]) for c in close)
    return f"; did you mean {listed}? (names are case-sensitive)"
