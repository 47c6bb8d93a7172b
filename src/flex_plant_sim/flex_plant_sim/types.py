"""Plain state containers shared by the cores (no ROS)."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["ArmState", "state_slices"]


def state_slices(modes: int) -> dict[str, slice]:
    """Index slices of the plant state vector for ``modes`` assumed modes per link.

    The layout is ``[theta(2), q(2m), alpha(2), theta_dot(2), q_dot(2m), alpha_dot(2)]`` with
    q ordered ``[q11..q1m, q21..q2m]``.
    """
    n = 2 * modes
    half = 4 + n
    return {
        "theta": slice(0, 2),
        "q": slice(2, 2 + n),
        "alpha": slice(2 + n, half),
        "theta_dot": slice(half, half + 2),
        "q_dot": slice(half + 2, half + 2 + n),
        "alpha_dot": slice(half + 2 + n, 2 * half),
    }


@dataclasses.dataclass(frozen=True)
class ArmState:
    """Arm state at time ``t`` [s]: link angles θ [rad], modal coordinates q [-],
    rotor angles α [rad] and their rates (per second)."""

    t: float
    theta: np.ndarray
    q: np.ndarray
    alpha: np.ndarray
    theta_dot: np.ndarray
    q_dot: np.ndarray
    alpha_dot: np.ndarray

    @property
    def delta(self) -> np.ndarray:
        """Joint deflection δ = α − θ [rad]."""
        return self.alpha - self.theta

    @property
    def delta_dot(self) -> np.ndarray:
        """Joint deflection rate δ̇ [rad/s]."""
        return self.alpha_dot - self.theta_dot

    @property
    def modes(self) -> int:
        """Assumed modes per link."""
        return len(self.q) // 2

    @classmethod
    def from_vector(cls, x, modes: int, t: float = 0.0) -> ArmState:
        """Split a plant state vector (layout of :func:`state_slices`)."""
        x = np.asarray(x, dtype=float)
        sl = state_slices(modes)
        if x.shape != (2 * (4 + 2 * modes),):
            raise ValueError(f"x: expected shape ({2 * (4 + 2 * modes)},), got {x.shape}")
        return cls(t=float(t), **{k: x[s].copy() for k, s in sl.items()})

    def to_vector(self) -> np.ndarray:
        """Join the fields into a plant state vector."""
        return np.concatenate(
            [self.theta, self.q, self.alpha, self.theta_dot, self.q_dot, self.alpha_dot]
        )
