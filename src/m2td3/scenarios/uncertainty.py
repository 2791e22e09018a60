"""Uncertainty parameters and the box Ω they span (docs/scenarios.md).

A :class:`Parameter` names one model constant (a body's mass or a sliding friction) and its
interval. An :class:`UncertaintySet` is the Cartesian product of those intervals together with the
reference value read from the loaded model. Both are plain data: nothing here knows MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from m2td3.errors import M2TD3Error

ParameterKind = Literal["mass", "friction"]
FLOOR = "floor"
ALL_GEOMS = "*"


@dataclass(frozen=True)
class Parameter:
    """One uncertain model constant.

    Attributes:
        label: human-readable name, e.g. ``"torso mass"``.
        kind: ``"mass"`` writes ``model.body_mass[body]``; ``"friction"`` writes the sliding
            coefficient ``model.geom_friction[geom, 0]``.
        target: for ``"mass"`` a body name or body index; for ``"friction"`` a geom name,
            ``"floor"`` (the geom named ``floor``) or ``"*"`` (every geom).
        low, high: the closed interval of the parameter (absolute values).
    """

    label: str
    kind: ParameterKind
    target: str | int
    low: float
    high: float

    def __post_init__(self) -> None:
        if self.kind not in ("mass", "friction"):
            raise M2TD3Error(
                f"parameter kind {self.kind!r} is unknown; allowed: 'mass', 'friction'"
            )
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise M2TD3Error(
                f"parameter {self.label!r}: bounds must be finite with low < high, "
                f"got [{self.low}, {self.high}]"
            )
        if self.kind == "mass" and self.low <= 0:
            raise M2TD3Error(f"parameter {self.label!r}: a mass must stay positive, low={self.low}")
        if self.kind == "friction" and self.low < 0:
            raise M2TD3Error(
                f"parameter {self.label!r}: friction cannot be negative, low={self.low}"
            )


@dataclass(frozen=True)
class UncertaintySet:
    """The box Ω = [l_1, u_1] × … × [l_d, u_d] with its reference point.

    ``reference`` is the model's own nominal value of each parameter. It may lie outside Ω
    (the seed's Hopper-2 and Hopper-3 scenarios, whose torso mass bound is below the model's).
    """

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    reference: np.ndarray

    def __post_init__(self) -> None:
        for field in ("low", "high", "reference"):
            value = np.asarray(getattr(self, field), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, field, value)
        if not (len(self.names) == self.low.size == self.high.size == self.reference.size):
            raise M2TD3Error("uncertainty set: names, low, high and reference must have one length")

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def length(self) -> np.ndarray:
        """Interval length of each dimension (``u - l``): the unit of every ω noise scale."""
        return self.high - self.low

    def validate(self, omega: object) -> np.ndarray:
        """Return ω as a float64 vector, or raise a one-line error. Never clips.

        Accepted: a real-valued vector of shape (d,) (a scalar for 1-D Ω); not strings, not
        booleans, not (d, 1) or (1, d) arrays."""
        usage = f"omega must be a vector of {self.dim} number(s) ({', '.join(self.names)})"
        if isinstance(omega, np.ndarray) or hasattr(omega, "__array__"):  # numpy, JAX
            raw = np.asarray(omega)
        else:  # lists, tuples, scalars: checked element by element
            raw = np.asarray(omega, dtype=object)
        if raw.dtype == object:
            items = raw.reshape(-1)
            if any(isinstance(v, bool | np.bool_ | str | bytes) for v in items) or not all(
                isinstance(v, int | float | np.integer | np.floating) for v in items
            ):
                raise M2TD3Error(f"{usage}, got {omega!r}")
        elif raw.dtype.kind not in "iuf":  # bool, str, complex arrays
            raise M2TD3Error(f"{usage}, got {omega!r}")
        scalar_ok = self.dim == 1 and raw.ndim == 0
        if not scalar_ok and raw.shape != (self.dim,):
            raise M2TD3Error(f"{usage}, got shape {raw.shape}")
        value = np.asarray(raw, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(value)):
            raise M2TD3Error(f"omega must be finite, got {value.tolist()}")
        outside = (value < self.low) | (value > self.high)
        if np.any(outside):
            j = int(np.argmax(outside))
            raise M2TD3Error(
                f"omega[{j}] ({self.names[j]}) = {value[j]:g} is outside "
                f"[{self.low[j]:g}, {self.high[j]:g}]; no clipping is done"
            )
        return value

    def contains(self, omega: np.ndarray) -> bool:
        value = np.asarray(omega, dtype=np.float64)
        return bool(np.all((value >= self.low) & (value <= self.high)))

    def clip(self, omega: np.ndarray) -> np.ndarray:
        """Projection Π_Ω onto the box (used by samplers, never on user input)."""
        return np.clip(omega, self.low, self.high)

    def sample(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """Uniform draw from Ω: shape ``(dim,)`` or ``(n, dim)``."""
        shape = (self.dim,) if n is None else (n, self.dim)
        return rng.uniform(self.low, self.high, size=shape)

    def grid_axes(self, points_per_dim: int = 10) -> list[np.ndarray]:
        if int(points_per_dim) != points_per_dim or points_per_dim < 2:
            raise M2TD3Error(f"points_per_dim must be an integer >= 2, got {points_per_dim}")
        return [np.linspace(lo, hi, int(points_per_dim)) for lo, hi in zip(self.low, self.high)]

    def grid(self, points_per_dim: int = 10) -> np.ndarray:
        """The evaluation grid (docs/evaluation.md): ``linspace(l_j, u_j, n)`` per dimension,
        both ends.

        Returns an array of shape ``(n**dim, dim)`` in C order: the **last** parameter varies
        fastest, so ``grid.reshape(n, …, n, dim)[i, j, …]`` is the point (axis0[i], axis1[j], …).
        """
        axes = self.grid_axes(points_per_dim)
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack(mesh, axis=-1).reshape(-1, self.dim)
