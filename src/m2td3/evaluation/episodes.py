"""What the two episode engines are given: the episodes and how to run them in waves.

The lockstep engine (:func:`m2td3.evaluation.engine.lockstep`) and the policy workers
(:func:`m2td3.evaluation.policy_workers.run_in_workers`) take the same two records, so the
episodes' arguments are written once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Episodes:
    """Deterministic episodes: each one's ω (None: the model's reference value) and seed, and
    where it sits in the whole request: its row, of which blocks of ``block`` rows are the
    policy's calls, so that it gets the bits it gets there however the request is split."""

    omegas: Sequence[np.ndarray | None]
    seeds: Sequence[int]
    rows: np.ndarray
    block: int

    def __len__(self) -> int:
        return len(self.omegas)

    def part(self, start: int, end: int) -> Episodes:
        """Episodes ``start..end-1``, at their rows in the whole request."""
        return Episodes(
            self.omegas[start:end], self.seeds[start:end], self.rows[start:end], self.block
        )


@dataclass(frozen=True)
class Waves:
    """How the episodes are run: over ``workers`` processes, ``wave_size`` episodes per worker
    at a time, on the vector env's ``backend`` (None: the fastest exact one). None of them
    changes a return."""

    workers: int
    wave_size: int
    backend: str | None
