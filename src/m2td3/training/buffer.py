"""Replay buffer: one preallocated float32 array of transition rows, uniform sampling
(seed Alg. 2 lines 14 and 22), and its mirror on an accelerator.

Rows follow :func:`m2td3.algorithms.base.transition_layout`, so a sampled mini-batch is one
array: one transfer to the compiled update instead of six.
"""

from __future__ import annotations

import os
from typing import BinaryIO

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.base import EnvSpec, transition_layout
from m2td3.errors import M2TD3Error


class ReplayBuffer:
    """A ring buffer of transitions (s, a, r, s', h, ω).

    1e6 transitions of HalfCheetah-3 (17 + 6 + 1 + 17 + 1 + 3 floats) take 180 MB.
    """

    def __init__(self, capacity: int, spec: EnvSpec):
        self.capacity = int(capacity)
        self.layout = transition_layout(spec)
        width = max(cut.stop for cut in self.layout.values())
        self.rows = np.zeros((self.capacity, width), np.float32)
        self.size = 0
        self.cursor = 0

    @property
    def nbytes(self) -> int:
        return self.rows.nbytes

    def add(self, obs, action, reward, next_obs, terminated, omega) -> None:
        row, cut = self.rows[self.cursor], self.layout
        row[cut["obs"]] = obs
        row[cut["action"]] = action
        row[cut["reward"]] = reward
        row[cut["next_obs"]] = next_obs
        row[cut["terminated"]] = terminated
        row[cut["omega"]] = omega
        self.cursor = (self.cursor + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """``batch_size`` row indices drawn uniformly with replacement."""
        return rng.integers(0, self.size, size=batch_size)

    def column(self, name: str) -> np.ndarray:
        """A view of one field of the stored transitions, e.g. ``column("omega")``."""
        return self.rows[: self.size, self.layout[name]]

    # -- persistence (no pickle) -----------------------------------------------------------
    def save(self, file: BinaryIO) -> None:
        np.savez(file, rows=self.rows[: self.size], cursor=np.int64(self.cursor))

    def restore(self, rows: np.ndarray, cursor: np.ndarray) -> None:
        """Refill from the arrays :meth:`save` wrote (read with run_folder.files.load_npz)."""
        if rows.ndim != 2 or rows.shape[1] != self.rows.shape[1] or len(rows) > self.capacity:
            raise ValueError(
                f"buffer rows have shape {rows.shape}, expected width "
                f"{self.rows.shape[1]} and at most {self.capacity} rows"
            )
        if cursor.shape != () or not 0 <= int(cursor) < max(self.capacity, 1):
            raise ValueError(f"buffer cursor {cursor} outside [0, {self.capacity})")
        self.rows[: len(rows)] = rows
        self.size, self.cursor = len(rows), int(cursor)


def device_buffer_wanted() -> bool:
    """Whether the loop mirrors the replay rows on the accelerator: by default when JAX's
    backend is not the CPU; ``M2TD3_DEVICE_BUFFER=1`` (or ``0``) forces it on (or off)."""
    choice = os.environ.get("M2TD3_DEVICE_BUFFER", "auto")
    if choice not in ("auto", "0", "1"):
        raise M2TD3Error(f"M2TD3_DEVICE_BUFFER must be auto, 0 or 1; got {choice!r}")
    return jax.default_backend() != "cpu" if choice == "auto" else choice == "1"


def _store(rows: jax.Array, new: jax.Array, cursors: jax.Array) -> jax.Array:
    return rows.at[jnp.arange(rows.shape[0]), cursors].set(new)


def _store_and_gather(
    rows: jax.Array, new: jax.Array, cursors: jax.Array, indices: jax.Array
) -> tuple[jax.Array, jax.Array]:
    rows = _store(rows, new, cursors)
    return rows, jax.vmap(lambda seed_rows, idx: seed_rows[idx])(rows, indices)


class DeviceMirror:
    """The K seeds' replay rows, kept on the accelerator beside the host buffers.

    The host :class:`ReplayBuffer` stays the record (checkpoints, resume) and the host RNG
    still draws the sampled indices, so the mini-batches are the very rows the host path would
    gather: results are unchanged. Per step, one host→device transfer carries the K new rows,
    their slots and the indices; the gather runs on the device and feeds the update directly.
    """

    def __init__(self, buffers: list[ReplayBuffer]):
        self.buffers = buffers
        self.rows = jnp.stack([jnp.asarray(b.rows) for b in buffers])  # resumed contents too
        self._store = jax.jit(_store, donate_argnums=0)
        self._store_and_gather = jax.jit(_store_and_gather, donate_argnums=0)

    def store_and_sample(self, indices: list[np.ndarray] | None) -> jax.Array | None:
        """Copy each buffer's newest row to the device; with indices, return the (K, B, width)
        mini-batch gathered there."""
        cursors = np.array([(b.cursor - 1) % b.capacity for b in self.buffers], np.int32)
        new = np.stack([b.rows[c] for b, c in zip(self.buffers, cursors)])
        if indices is None:
            self.rows = self._store(self.rows, *jax.device_put((new, cursors)))
            return None
        moved = jax.device_put((new, cursors, np.stack(indices).astype(np.int32)))
        self.rows, batch = self._store_and_gather(self.rows, *moved)
        return batch
