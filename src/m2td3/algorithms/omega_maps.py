"""The affine map between Ω and the unit box [-1, 1]^d, defined once.

An adversary's action a ∈ [-1, 1]^d selects ω = l + (a + 1)/2 · (u - l) (RARL, m2td3-adv, the
force attacks); the inverse gives the action that selects a stored ω, and is also the critic's
``omega_input=normalized`` view of ω. Both are written with array methods and operators only,
so the same definition serves host numpy arrays (float64, as the env gets them) and traced jax
arrays (float32 inside the jitted updates), with one order of operations and hence the same bits
as the copies they replace.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol


class OmegaBounds(Protocol):
    """Anything that knows Ω's lower corner and side lengths: an ``EnvSpec`` (numpy float64),
    a ``td3.Learner`` (jax float32) or an :class:`OmegaBox`."""

    @property
    def omega_low(self) -> Any: ...

    @property
    def omega_length(self) -> Any: ...


class OmegaBox(NamedTuple):
    """Ω's bounds as given arrays, for callers that hold them in a dtype of their own."""

    omega_low: Any
    omega_length: Any


def action_to_omega(bounds: OmegaBounds, action: Any) -> Any:
    """ω = l + (clip(a, -1, 1) + 1)/2 · len: an action outside the box selects Ω's boundary."""
    return bounds.omega_low + (action.clip(-1.0, 1.0) + 1.0) / 2.0 * bounds.omega_length


def omega_to_action(bounds: OmegaBounds, omega: Any) -> Any:
    """a = 2 (ω - l) / len - 1, the inverse of :func:`action_to_omega` on Ω."""
    return 2.0 * (omega - bounds.omega_low) / bounds.omega_length - 1.0
