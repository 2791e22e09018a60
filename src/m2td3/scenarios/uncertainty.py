"""Uncertainty parameters and the box Ω they span (docs/scenarios.md).

A :class:`Parameter` names one model constant (a body's mass or a sliding friction) and its
interval. An :class:`UncertaintySet` is the Cartesian product of those intervals together with the
reference value read from the loaded model. Both are plain data: nothing here knows MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from m2td3.errors import M2TD3Error, NonFinite
from m2td3.scenarios.protocol import PAPER

ParameterKind = Literal["mass", "friction"]
FLOOR = "floor"
ALL_GEOMS = "*"


def is_real_number(value: object) -> bool:
    """An int or a float (Python or numpy); never a boolean, a string or a sequence. The one
    rule for every number of Ω: a parameter's bounds and every entry of an ω."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def describe_value(value: object) -> str:
    """``value`` for a one-line error: an array's repr spans several lines, so an array is
    named by its dtype and shape; anything else by its repr."""
    if isinstance(value, np.ndarray) or hasattr(value, "__array__"):
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):  # never fail while describing a failure
            return f"a {type(value).__name__}"
        return f"a {array.dtype} array of shape {array.shape}"
    return " ".join(repr(value).split())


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
        for bound in ("low", "high"):
            value = getattr(self, bound)
            if not is_real_number(value):
                raise M2TD3Error(
                    f"parameter {self.label!r}: {bound} must be a real number (an int or a "
                    f"float, not a string, a boolean or a list), got {describe_value(value)}"
                )
            # Stored as a Python float: numpy scalars would not survive the JSON that carries a
            # user scenario to the worker processes, and a bound is a float whatever was typed.
            object.__setattr__(self, bound, float(value))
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
        raw = self._real_array(omega, usage)
        scalar_ok = self.dim == 1 and raw.ndim == 0
        if not scalar_ok and raw.shape != (self.dim,):
            raise M2TD3Error(f"{usage}, got shape {raw.shape}")
        return self._inside(raw.reshape(-1))

    def validate_rows(self, omega: object, rows: int, used: np.ndarray | None = None) -> np.ndarray:
        """One ω per row of a batch (the sub-envs of a vector env), as a float64 array of shape
        ``(rows, d)``, or a one-line error. Never clips.

        Accepted: shape ``(rows, d)`` (one ω each) or ``(d,)`` (the same ω for every row), under
        :meth:`validate`'s rules for each entry (real numbers: no strings, no booleans). Only the
        rows in ``used`` (a boolean mask; default all) must be finite and inside Ω: a row that
        is not used (a sub-env reset to the model's own value) is never written anywhere."""
        usage = (
            f"omega must have shape ({rows}, {self.dim}) (one row per sub-environment) or "
            f"({self.dim},) (every sub-environment), of numbers ({', '.join(self.names)})"
        )
        raw = self._real_array(omega, usage)
        if raw.shape not in ((self.dim,), (rows, self.dim)):
            raise M2TD3Error(f"{usage}, got shape {raw.shape}")
        value = np.array(np.broadcast_to(raw, (rows, self.dim)))
        for i in np.flatnonzero(np.ones(rows, bool) if used is None else used):
            value[i] = self._inside(value[i])
        return value

    def _real_array(self, omega: object, usage: str) -> np.ndarray:
        """ω as a float64 array of its own shape, if every entry is a real number (checked
        before any conversion: numpy would turn True into 1.0 and "2" into 2.0 silently)."""
        try:
            if isinstance(omega, np.ndarray) or hasattr(omega, "__array__"):  # numpy, JAX
                raw = np.asarray(omega)
            else:  # lists, tuples, scalars: checked element by element
                raw = np.asarray(omega, dtype=object)
        except (TypeError, ValueError):  # ragged nestings numpy cannot lay out
            raise M2TD3Error(f"{usage}, got {describe_value(omega)}") from None
        if raw.dtype == object:
            if not all(is_real_number(v) for v in raw.reshape(-1)):
                raise M2TD3Error(f"{usage}, got {describe_value(omega)}")
        elif raw.dtype.kind not in "iuf":  # bool, str, complex arrays
            raise M2TD3Error(f"{usage}, got {describe_value(omega)}")
        return np.asarray(raw, dtype=np.float64)

    def _inside(self, value: np.ndarray) -> np.ndarray:
        """``value`` (shape (d,)) if it is finite and inside Ω, else a one-line error."""
        if not np.all(np.isfinite(value)):
            raise NonFinite(f"omega must be finite, got {value.tolist()}")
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

    def grid_axes(self, points_per_dim: int = PAPER.points_per_dim) -> list[np.ndarray]:
        if int(points_per_dim) != points_per_dim or points_per_dim < 2:
            raise M2TD3Error(f"points_per_dim must be an integer >= 2, got {points_per_dim}")
        return [np.linspace(lo, hi, int(points_per_dim)) for lo, hi in zip(self.low, self.high)]

    def grid(self, points_per_dim: int = PAPER.points_per_dim) -> np.ndarray:
        """The evaluation grid (docs/evaluation.md): ``linspace(l_j, u_j, n)`` per dimension,
        both ends.

        Returns an array of shape ``(n**dim, dim)`` in C order: the **last** parameter varies
        fastest, so ``grid.reshape(n, …, n, dim)[i, j, …]`` is the point (axis0[i], axis1[j], …).
        """
        axes = self.grid_axes(points_per_dim)
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack(mesh, axis=-1).reshape(-1, self.dim)
