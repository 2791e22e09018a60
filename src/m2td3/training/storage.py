"""Atomic files and pickle-free serialisation of pytrees (msgpack via flax.serialization)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import flax.serialization
import jax
import numpy as np

from m2td3.errors import M2TD3Error


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write through ``write(file)`` into a temporary file beside ``path``, then rename it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file should be readable
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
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
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise M2TD3Error(f"corrupt {what} {path}: {error}") from None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | jax.Array):
        return np.asarray(obj).tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def save_pytree(path: Path, tree: Any) -> None:
    write_bytes(path, flax.serialization.to_bytes(jax.device_get(tree)))


def load_pytree(path: Path, template: Any, what: str = "checkpoint") -> Any:
    """Restore a pytree saved by :func:`save_pytree` into the structure of ``template``."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise M2TD3Error(f"missing {what}: {path}") from None
    try:
        return flax.serialization.from_bytes(template, data)
    except Exception as error:  # msgpack and flax raise several types on bad bytes
        raise M2TD3Error(f"corrupt {what} {path}: {type(error).__name__}: {error}") from None
