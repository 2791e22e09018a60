"""The worst-case evaluation protocol (docs/evaluation.md): how many grid points per dimension of
Ω, how many deterministic episodes per point, and the seed the episodes' start states come from.

Its defaults are written here and nowhere else: the paper's protocol (:data:`PAPER`: 10 points
per dimension, 30 episodes, seed 0) is what ``m2td3 evaluate``, ``m2td3.evaluate``, the report's
"protocol" column and the sweep's jobs mean by default, and :data:`LEARNING_CURVE` (10 points,
10 episodes) is the cheaper one of the evaluation while a run trains. It sits in the scenarios'
floor because the uncertainty set's ``grid()`` is the protocol's grid; every floor above reads it.

``points_per_dim`` always counts points along one axis; ``n_points`` counts a whole grid
(``points_per_dim ** dim``).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

from m2td3.errors import BadSetting

#: The largest evaluation seed (NumPy's seeds are 32-bit) and the largest count otherwise (the
#: training config's bounds, ``run_folder.config``).
MAX_SEED = 2**32 - 1
MAX_INT = 2**31 - 1


def as_int(name: str, value: object, low: int, high: int = MAX_INT, hint: str = "") -> int:
    """``value`` as a Python int when it is an integer (a NumPy one too) in ``[low, high]``, else
    one :class:`~m2td3.errors.BadSetting` line naming ``name`` (the API's word for it)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < low:
        raise BadSetting(name, f"must be an integer >= {low}{hint}, got {value!r}")
    if int(value) > high:
        raise BadSetting(name, f"must be <= {high:,}, got {int(value):,}")
    return int(value)


def as_real(value: object) -> float | None:
    """``value`` as a Python float when it is a real number (a NumPy one too), else None. A
    NumPy float narrower than double is read as the shortest decimal it rounds from
    (``np.float32(0.05)`` is 0.05, what was written, not 0.05000000074505806)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    if type(value).__module__ == "numpy" and getattr(value, "itemsize", 8) < 8:
        return float(str(value))
    return float(value)


@dataclass(frozen=True)
class Protocol:
    """Grid points per dimension, episodes per point, the episodes' seed; checked on creation
    (NumPy integers are taken as the Python ints they equal)."""

    points_per_dim: int
    episodes: int
    seed: int = 0

    def __post_init__(self) -> None:
        # a grid has both ends of every interval
        object.__setattr__(self, "points_per_dim", as_int("points", self.points_per_dim, 2))
        object.__setattr__(self, "episodes", as_int("episodes", self.episodes, 1))
        object.__setattr__(self, "seed", as_int("seed", self.seed, 0, MAX_SEED))

    def n_points(self, dim: int) -> int:
        """The grid's number of points on a ``dim``-dimensional Ω."""
        return self.points_per_dim**dim

    def settings(self) -> dict[str, int]:
        """The keys a grid, a curve point and a cached result record the protocol under."""
        return {"points_per_dim": self.points_per_dim, "episodes": self.episodes,
                "seed": self.seed}  # fmt: skip

    @classmethod
    def from_settings(cls, settings: dict[str, Any]) -> Protocol:
        return cls(settings["points_per_dim"], settings["episodes"], settings["seed"])


#: The paper's protocol: 10 points per dimension of Ω (100 on a 2-D Ω, 1,000 on a 3-D one), 30
#: episodes per point, seed 0.
PAPER = Protocol(points_per_dim=10, episodes=30, seed=0)
#: The learning curve's protocol while a run trains (``--evaluate-every``): the paper's grid,
#: 10 episodes a point.
LEARNING_CURVE = Protocol(points_per_dim=PAPER.points_per_dim, episodes=10, seed=0)
