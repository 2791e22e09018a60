"""Replay buffer: one preallocated float32 array of transition rows, uniform sampling
(seed Alg. 2 lines 14 and 22).

Rows follow :func:`m2td3.algorithms.base.transition_layout`, so a sampled mini-batch is one
array: one transfer to the compiled update instead of six.
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

from m2td3.algorithms.base import EnvSpec, transition_layout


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

    def sample(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """``batch_size`` rows drawn uniformly with replacement."""
        return self.rows[rng.integers(0, self.size, size=batch_size)]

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
