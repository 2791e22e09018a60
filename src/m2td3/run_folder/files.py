"""Atomic files, pickle-free pytrees (msgpack via flax.serialization) and content hashes.

Every loader here turns a missing, truncated or corrupt file into one :class:`M2TD3Error` line
that names the file; nothing is ever loaded with pickle.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import flax.serialization
import jax
import numpy as np

from m2td3.errors import M2TD3Error

#: Set by tests (``M2TD3_CRASH_AT=name``): the process dies at that named point as a SIGKILL would
#: (no ``finally`` blocks, no flushes), so crash windows are tested deterministically.
CRASH_ENV = "M2TD3_CRASH_AT"


def crash_point(name: str) -> None:
    if os.environ.get(CRASH_ENV) == name:
        os._exit(137)


def _within(path: str, folder: str) -> bool:
    return path == folder or os.path.commonpath([path, folder]) == folder


def check_inside(root: Path, path: Path, what: str = "run folder") -> Path:
    """``path`` (below ``root``), refused when it or a folder on the way from ``root`` is a
    symbolic link that leads out of ``root``: a folder's files are opened, written and deleted
    only inside it, whatever links a folder someone sent carries. One line names the link.
    Links that stay inside, and ``root`` itself being a link, are accepted."""
    real_root = os.path.realpath(root)
    if _within(os.path.realpath(path), real_root):
        return Path(path)
    current = Path(root)
    for part in Path(path).relative_to(root).parts:
        current = current / part
        if os.path.islink(current) and not _within(os.path.realpath(current), real_root):
            break
    raise M2TD3Error(links_out_message(current, root, what))


def links_out_message(link: Path, root: Path, what: str = "run folder") -> str:
    return (
        f"{link} is a symbolic link to {os.path.realpath(link)}, outside the {what} {root}: "
        f"refused (a {what}'s files are read and written only inside it); replace the link by "
        "the files themselves, or remove it"
    )


def refuse_links_out(root: Path, what: str = "run folder") -> None:
    """Every symbolic link anywhere in ``root`` must stay inside it (checked before a process
    writes the folder: no write, lock or deletion can then reach outside); the first that leads
    out is one :class:`M2TD3Error` naming it. Links are not followed; entries that vanish while
    the folder is walked (a training writing beside an evaluation) are skipped."""
    real_root = os.path.realpath(root)
    folders = [os.fspath(root)]
    while folders:
        try:
            entries = list(os.scandir(folders.pop()))
        except OSError:  # vanished or unreadable: what cannot be listed cannot be written either
            continue
        for entry in entries:
            try:
                if entry.is_symlink():
                    if not _within(os.path.realpath(entry.path), real_root):
                        raise M2TD3Error(links_out_message(Path(entry.path), Path(root), what))
                elif entry.is_dir(follow_symlinks=False):
                    folders.append(entry.path)
            except OSError:
                continue


def atomic_write(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write through ``write(file)`` into a temporary file beside ``path``, then rename it."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:
        raise M2TD3Error(f"cannot write {path}: {error.strerror or error}") from None
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file should be readable
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except OSError as error:
        Path(tmp).unlink(missing_ok=True)
        raise M2TD3Error(f"cannot write {path}: {error.strerror or error}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))


def write_json(path: Path, obj: Any) -> None:
    write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def read_json(path: Path, what: str = "file") -> Any:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise M2TD3Error(f"missing {what}: {path}") from None
    except IsADirectoryError:
        raise M2TD3Error(f"{what} {path} is a folder, not a file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise M2TD3Error(f"corrupt {what} {path}: {error}") from None


def read_json_object(path: Path, what: str, required: dict[str, type | tuple[type, ...]]) -> dict:
    """A JSON object with every ``required`` key present and of its type (bool is not int)."""
    data = read_json(path, what)
    if not isinstance(data, dict):
        raise M2TD3Error(f"corrupt {what} {path}: expected a JSON object")
    for key, kind in required.items():
        if key not in data:
            raise M2TD3Error(f"corrupt {what} {path}: the key {key!r} is missing")
        value = data[key]
        if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
            raise M2TD3Error(f"corrupt {what} {path}: {key!r} has the wrong type")
        if not isinstance(value, kind):
            raise M2TD3Error(f"corrupt {what} {path}: {key!r} has the wrong type")
    return data


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | jax.Array):
        return np.asarray(obj).tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def all_finite(tree: Any) -> bool:
    return all(
        bool(np.all(np.isfinite(leaf)))
        for leaf in jax.tree.leaves(jax.device_get(tree))
        if np.issubdtype(np.asarray(leaf).dtype, np.floating)
    )


def save_pytree(path: Path, tree: Any) -> None:
    write_bytes(path, flax.serialization.to_bytes(jax.device_get(tree)))


def _check_like(saved: Any, expected: Any, where: str) -> str | None:
    """Why the restored state dict ``saved`` does not match the template's, or None."""
    if isinstance(expected, dict):
        if not isinstance(saved, dict) or set(saved) != set(expected):
            return f"structure differs at {where or 'the top level'}"
        for key in expected:
            problem = _check_like(saved[key], expected[key], f"{where}/{key}")
            if problem:
                return problem
        return None
    got = np.asarray(saved)
    # an array, or a jax.ShapeDtypeStruct (a template from jax.eval_shape: nothing computed)
    typed = hasattr(expected, "shape") and hasattr(expected, "dtype")
    want = expected if typed else np.asarray(expected)
    if got.shape != tuple(want.shape) or got.dtype != np.dtype(want.dtype):
        found, wanted = f"{got.dtype}{list(got.shape)}", f"{want.dtype}{list(want.shape)}"
        return f"{where or 'the value'} is {found}, expected {wanted}"
    return None


def load_pytree(path: Path, template: Any, what: str = "checkpoint") -> Any:
    """Restore a pytree saved by :func:`save_pytree` into ``template``, refusing any difference
    in tree structure, shape or dtype (e.g. a config whose ``hidden`` was edited)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise M2TD3Error(f"missing {what}: {path}") from None
    try:
        saved = flax.serialization.msgpack_restore(data)
    except Exception as error:  # msgpack raises several types on bad bytes
        raise M2TD3Error(f"corrupt {what} {path}: {type(error).__name__}: {error}") from None
    expected = flax.serialization.to_state_dict(jax.device_get(template))
    problem = _check_like(saved, expected, "")
    if problem:
        raise M2TD3Error(
            f"{what} {path} does not match this run's configuration ({problem}); was config.json "
            "edited?"
        )
    return flax.serialization.from_state_dict(template, saved)


#: What to do with a damaged ``.npz`` that the library recomputes when it is missing.
RECOMPUTE = "delete it to recompute it, or restore it from a copy"


def load_npz(
    path: Path, what: str, names: tuple[str, ...], advice: str = RECOMPUTE
) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz`` written by this library, never with pickle; a damaged file is one
    line that says what to do, ``advice`` (never numpy's advice to load it unsafely): by
    default to delete it, for a file that something recomputes."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: np.array(data[name]) for name in names}
    except FileNotFoundError:
        raise M2TD3Error(f"missing {what}: {path}") from None
    except (ValueError, KeyError, OSError, EOFError, zipfile.BadZipFile) as error:
        kind = type(error).__name__
        raise M2TD3Error(f"corrupt {what} {path} ({kind}); {advice}") from None


def finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
