"""How a run folder was made: the invocation (the command line, or the Python API call with its
arguments), the m2td3 version, the git commit of a checkout (and whether it had uncommitted
changes), the versions of the libraries that decide the bits, Python, the processor and the time.

One file, ``provenance.json``, holds the run's record (docs/run-folder.md):

- ``sessions``: one entry per training process that wrote the run (the start, each resume, each
  extension), each with :func:`describe_process`'s fields and what it did;
- ``tags``: the user's labels (``m2td3 train --tag``, ``m2td3.train(tags=...)``);
- ``tracking``: the experiment tracker the run reports to (``--track wandb|mlflow``), with the
  tracked run's id, so a resume, a background evaluation and a later ``m2td3 evaluate`` report to
  the same tracked run.

A grid evaluation records the same fields of the process that made it inside its own file (the
grid's ``provenance``). Nothing here decides a number: the file is not in the checksum manifest,
and ``m2td3 verify`` compares its library versions with the ones installed now, naming each
difference (bits may differ between JAX releases and between processors).
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder.files import read_json, write_json

PROVENANCE_VERSION = 1
#: The libraries whose versions decide a run's bits (and the ones a reader asks about first).
LIBRARIES = ("m2td3", "jax", "jaxlib", "flax", "optax", "mujoco", "gymnasium", "numpy")
#: The processor's fields compared by ``m2td3 verify`` beside the library versions.
COMPARED_MACHINE = ("python", "processor")

#: How this process was started, as the door that took the request says it (set by
#: :func:`set_invocation`; the command line records its argv, the API its call).
_invocation: dict[str, Any] | None = None


def set_invocation(*, argv: Sequence[str] | None = None, api: str | None = None,
                   arguments: Mapping[str, Any] | None = None) -> None:  # fmt: skip
    """Record how this process was asked to do its work: ``argv`` (the command line) or the API
    function ``api`` with its ``arguments`` (made JSON-ready: anything else as its ``repr``)."""
    global _invocation
    if api is not None:
        _invocation = {
            "api": api,
            "arguments": {str(k): _plain(v) for k, v in (arguments or {}).items()},
            "argv": list(sys.argv),  # the script or notebook kernel that made the call
        }
    else:
        _invocation = {"argv": list(sys.argv if argv is None else argv)}


def invocation() -> dict[str, Any]:
    """How this process was started (its argv when no door said more)."""
    return dict(_invocation) if _invocation is not None else {"argv": list(sys.argv)}


def _plain(value: Any) -> Any:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # a NumPy scalar
        return _plain(value.item())
    if callable(value):
        return f"{getattr(value, '__module__', '?')}:{getattr(value, '__qualname__', repr(value))}"
    return repr(value)


@functools.cache
def library_versions() -> dict[str, str | None]:
    """The installed version of each of :data:`LIBRARIES` (None: not installed); a copy is
    returned by :func:`describe_process`."""
    versions: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


@functools.cache
def processor() -> str:
    """The processor as its maker names it (Linux: /proc/cpuinfo's model name), and its
    architecture; the bits of a float reduction can differ between processors."""
    name = ""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    if not name and sys.platform == "darwin":
        name = _output(["sysctl", "-n", "machdep.cpu.brand_string"]) or ""
    return f"{name or platform.processor() or 'unknown'} ({platform.machine()})"


def _output(command: list[str], cwd: Path | None = None) -> str | None:
    try:
        done = subprocess.run(
            command, cwd=cwd, capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.cache
def git_checkout() -> dict[str, Any] | None:
    """The commit of the checkout m2td3 is imported from, and whether its work tree had changes
    (None: an installed package, not a checkout, or no git)."""
    package = Path(__file__).resolve().parents[1]  # src/m2td3
    top = _output(["git", "rev-parse", "--show-toplevel"], cwd=package)
    if not top or not (Path(top) / "pyproject.toml").is_file():
        return None
    commit = _output(["git", "rev-parse", "HEAD"], cwd=Path(top))
    if commit is None:
        return None
    status = _output(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(top))
    return {"commit": commit, "dirty": bool(status), "path": top}


def accelerator() -> str | None:
    """JAX's platform and devices, when JAX is already imported in this process (asking an
    unimported JAX would start it only to describe it)."""
    jax = sys.modules.get("jax")
    if jax is None:
        return None
    try:
        devices = jax.devices()
    except Exception:
        return None
    kinds = sorted({getattr(d, "device_kind", str(d)) for d in devices})
    return f"{jax.default_backend()}: {len(devices)} × {', '.join(kinds)}"


def describe_process() -> dict[str, Any]:
    """This process's provenance: its invocation, versions, checkout, machine and the time."""
    return {
        "invocation": invocation(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": dict(library_versions()),
        "git": git_checkout(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": processor(),
        "accelerator": accelerator(),
        "pid": os.getpid(),
    }


# -- the run's record ------------------------------------------------------------------------------
def provenance_file(root: Path) -> Path:
    return Path(root) / "provenance.json"


def read_provenance(root: Path) -> dict[str, Any]:
    """The run's record (an empty one for a run made before provenance was recorded); a damaged
    file is one line naming it."""
    path = provenance_file(root)
    if not path.is_file():
        return {"version": PROVENANCE_VERSION, "tags": [], "tracking": None, "sessions": []}
    data = read_json(path, "provenance record")
    if (
        not isinstance(data, dict)
        or not isinstance(data.get("sessions"), list)
        or not isinstance(data.get("tags"), list)
        or not all(isinstance(t, str) for t in data["tags"])
        or not (data.get("tracking") is None or isinstance(data.get("tracking"), dict))
    ):
        raise M2TD3Error(
            f"corrupt provenance record {path}: expected sessions, tags and tracking; delete it "
            "to start a new record (it holds no numbers)"
        )
    return data


def check_tags(tags: Any) -> list[str]:
    """Tags are non-empty strings without a comma or a line break, each once."""
    if isinstance(tags, str):
        tags = [tags]
    chosen = list(tags or [])
    for tag in chosen:
        if not isinstance(tag, str) or not tag.strip() or any(c in tag for c in ",\n\r"):
            raise M2TD3Error(f"tags are non-empty words without commas or line breaks, got {tag!r}")
    return list(dict.fromkeys(t.strip() for t in chosen))


def record_session(
    root: Path,
    event: str,
    *,
    tags: Sequence[str] = (),
    tracking: Mapping[str, Any] | None = None,
    **details: Any,
) -> dict[str, Any]:
    """Add this process's provenance to the run's record as one session (``event``: ``train``,
    ``resume``, ``extend``), with ``tags`` added and ``tracking`` set when given; returns the
    record as written."""
    data = read_provenance(root)
    data["tags"] = list(dict.fromkeys([*data["tags"], *check_tags(tags)]))
    if tracking is not None:
        data["tracking"] = dict(tracking)
    data["sessions"].append({"event": event, **details, **describe_process()})
    write_json(provenance_file(root), data)
    return data


def set_tracking(root: Path, tracking: Mapping[str, Any]) -> None:
    """Record the tracked run (its id known once the tracker has started it)."""
    data = read_provenance(root)
    data["tracking"] = dict(tracking)
    write_json(provenance_file(root), data)


def version_differences(recorded: Mapping[str, Any]) -> list[str]:
    """What differs between a recorded provenance (a session, or a grid's) and this process: each
    library version, Python and the processor, as ``jax 0.4.30 (recorded) → 0.6.0 (here)``."""
    here: dict[str, Any] = {"versions": library_versions(), "python": platform.python_version(),
            "processor": processor()}  # fmt: skip
    lines = []
    old_versions = recorded.get("versions")
    if not isinstance(old_versions, dict):
        old_versions = {}
    for name in LIBRARIES:
        if name in old_versions and old_versions[name] != here["versions"][name]:
            now = here["versions"][name]
            lines.append(f"{name} {old_versions[name]} (recorded) → {now} (here)")
    for name in COMPARED_MACHINE:
        if name in recorded and recorded[name] != here[name]:
            lines.append(f"{name} {recorded[name]} (recorded) → {here[name]} (here)")
    return lines
