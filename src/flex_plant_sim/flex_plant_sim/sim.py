"""Fixed-step simulator of the arm with zero-order-hold torque."""

from __future__ import annotations

import math

import numpy as np

from .linear import natural_frequencies
from .model import ArmModel
from .types import ArmState

__all__ = ["RK4_STEP_LIMIT", "Simulator", "rk4_step"]

#: Largest ω_max·h accepted for an RK4 substep h (RK4's stability limit on the imaginary
#: axis is 2.83; the margin covers the stiffening of the modes away from rest).
RK4_STEP_LIMIT = 2.0


def rk4_step(f, x, h):
    """One classical Runge-Kutta step of ẋ = f(x) with step ``h`` [s]."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class Simulator:
    """Steps the arm with RK4 substeps while holding the motor torque (zero-order hold).

    Parameters
    ----------
    model : ArmModel
        The arm.
    substeps : int
        RK4 substeps per call of :meth:`step`. RK4 is stable for ω h < 2.8; the joint
        modes sit near 3.4e3 rad/s with the defaults, so the substep must stay below
        about 0.8 ms. The default 4 at a 1 ms period (h = 0.25 ms) was chosen by
        measurement (see the integrator tests and ``flexarm bench``).
    torque_limit : float or None
        Symmetric motor torque limit per joint [N m]; None for no limit.
    """

    def __init__(self, model: ArmModel, substeps: int = 4, torque_limit: float | None = None):
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1, got {substeps!r}")
        if torque_limit is not None and not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ValueError(
                f"torque_limit: expected a finite value > 0 [N m], got {torque_limit!r}"
            )
        self.model = model
        # Stiffest mode of the arm linearised at rest (θ2 = 0 and π/2) [rad/s].
        self.omega_max = float(max(natural_frequencies(model, t).max() for t in (0.0, np.pi / 2)))
        self.substeps = int(substeps)
        self.torque_limit = torque_limit
        self.x = np.zeros(model.nx)
        self.t = 0.0
        self.u_applied = np.zeros(2)

    def min_substeps(self, dt: float) -> int:
        """Fewest RK4 substeps per ``dt`` [s] that keep ω_max·h within :data:`RK4_STEP_LIMIT`."""
        return max(1, math.ceil(self.omega_max * dt / RK4_STEP_LIMIT))

    def reset(self, x0=None, t0: float = 0.0) -> np.ndarray:
        """Reset to ``x0`` (default: rest at zero) and time ``t0`` [s]."""
        x = np.zeros(self.model.nx) if x0 is None else np.asarray(x0, dtype=float).copy()
        if x.shape != (self.model.nx,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0: expected {self.model.nx} finite values, got {x0!r}")
        self.x, self.t = x, float(t0)
        self.u_applied = np.zeros(2)
        return self.x.copy()

    @property
    def state(self) -> ArmState:
        """The current state as an :class:`ArmState`."""
        return ArmState.from_vector(self.x, self.model.m, self.t)

    def step(self, u, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s] with the motor torque ``u`` [N m] held constant.

        Raises
        ------
        ValueError
            If ``u`` is not two finite numbers or ``dt`` is not finite and > 0; the state
            is left unchanged.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u: expected 2 finite torques [N m], got {u.tolist()!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a finite step > 0 [s], got {dt!r}")
        if self.substeps < self.min_substeps(dt):
            raise ValueError(
                f"dt: {dt:g} s with {self.substeps} RK4 substeps gives ω_max·h = "
                f"{self.omega_max * dt / self.substeps:.2f} > {RK4_STEP_LIMIT} (stiffest mode "
                f"{self.omega_max:.0f} rad/s); use at least {self.min_substeps(dt)} substeps"
            )
        if self.torque_limit is not None:
            u = np.clip(u, -self.torque_limit, self.torque_limit)
        self.u_applied = u
        def f(x):
            return self.model.accel(x, u)
        h = dt / self.substeps
        x = self.x
        for _ in range(self.substeps):
            x = rk4_step(f, x, h)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"state became non-finite at t = {self.t + dt:.6f} s")
        self.x = x
        self.t += dt
        return x.copy()
