"""Replay buffer: preallocated float32 arrays, uniform sampling (seed Alg. 2 lines 14, 22)."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from m2td3.algorithms.base import Batch

FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "omega")


class ReplayBuffer:
    """A ring buffer of transitions (s, a, r, s', h, ω).

    1e6 transitions of HalfCheetah-3 (17 + 6 + 1 + 17 + 1 + 3 floats) take 180 MB.
    """

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, omega_dim: int):
        self.capacity = int(capacity)
        shapes = {
            "obs": (obs_dim,),
            "action": (action_dim,),
            "reward": (),
            "next_obs": (obs_dim,),
            "terminated": (),
            "omega": (omega_dim,),
        }
        self.arrays = {k: np.zeros((self.capacity, *s), np.float32) for k, s in shapes.items()}
        self.size = 0
        self.cursor = 0

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays.values())

    def add(self, obs, action, reward, next_obs, terminated, omega) -> None:
        i = self.cursor
        a = self.arrays
        a["obs"][i] = obs
        a["action"][i] = action
        a["reward"][i] = reward
        a["next_obs"][i] = next_obs
        a["terminated"][i] = terminated
        a["omega"][i] = omega
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(**{k: v[idx] for k, v in self.arrays.items()})

    # -- persistence (no pickle) -----------------------------------------------------------
    def save(self, file: BinaryIO) -> None:
        n = self.size
        np.savez(
            file,
            size=np.int64(n),
            cursor=np.int64(self.cursor),
            **{k: v[:n] for k, v in self.arrays.items()},
        )

    def load(self, path: Path) -> None:
        with np.load(path, allow_pickle=False) as data:
            n = int(data["size"])
            for k in FIELDS:
                self.arrays[k][:n] = data[k]
            self.size, self.cursor = n, int(data["cursor"])
