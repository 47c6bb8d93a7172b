"""Quintic point-to-point joint trajectories (ROS-free core).

The paper's reference (Subudhi & Morris, Section IV) is the minimum-jerk quintic

    theta_d(t) = theta0 + (6 s^5 - 15 s^4 + 10 s^3) (thetaf - theta0),   s = t / t_d,

held at ``theta0`` for ``t < 0`` and at ``thetaf`` for ``t >= t_d``. Velocity and
acceleration are its exact derivatives; both vanish at ``t = 0`` and ``t = t_d``, so the
held reference is continuous in position, velocity and acceleration (the jerk jumps).

Only numpy is used; nothing here imports ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HoldTrajectory", "QuinticTrajectory", "Reference", "paper_scenario"]


def _check(value, name, shape=None, positive=False):
    """Convert ``value`` to a finite float array and validate it.

    Parameters
    ----------
    value : array_like
        The value to check.
    name : str
        Argument name used in the error message.
    shape : tuple of int or None, optional
        Required shape; ``()`` asks for a scalar (a Python ``float`` is returned). ``None``
        asks for any 1-D array.
    positive : bool, optional
        Require every entry to be strictly positive.

    Returns
    -------
    float or numpy.ndarray
        A float for ``shape == ()``, otherwise a new float64 array.

    Raises
    ------
    ValueError
        If the value is not numeric, has the wrong shape, is not finite or (with
        ``positive``) is not strictly positive. The message names the argument.
    """
    expected = "a 1-D array" if shape is None else (
        "a scalar" if shape == () else f"an array of shape {shape}")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {expected} of finite numbers, got {value!r}") from None
    if shape is None:
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{name} must be {expected} (non-empty), got shape {arr.shape}")
    elif arr.shape != tuple(shape):
        raise ValueError(f"{name} must be {expected}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if positive and not np.all(arr > 0.0):
        raise ValueError(f"{name} must be > 0, got {arr.tolist()}")
    return float(arr) if arr.ndim == 0 else arr


@dataclass(frozen=True, eq=False)
class Reference:
    """One sample of a joint-space reference.

    Parameters
    ----------
    t : float
        Sample time [s].
    pos : numpy.ndarray, shape (n,)
        Desired link angles theta_d [rad].
    vel : numpy.ndarray, shape (n,)
        Desired link angular velocities [rad/s].
    acc : numpy.ndarray, shape (n,)
        Desired link angular accelerations [rad/s^2].

    Notes
    -----
    The arrays are copied to float64 and made read-only, so a ``Reference`` is immutable.
    All fields must be finite and ``pos``, ``vel``, ``acc`` share one 1-D shape
    (``(2,)`` for the arm).
    """

    t: float
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "t", _check(self.t, "t", shape=()))
        pos = _check(self.pos, "pos")
        for field in ("pos", "vel", "acc"):
            arr = _check(getattr(self, field), field, shape=pos.shape)
            arr.setflags(write=False)
            object.__setattr__(self, field, arr)

    @classmethod
    def _trusted(cls, t: float, pos, vel, acc) -> Reference:
        """Build from arrays already known to be finite float64 of one shape (no checks;
        the trajectory's own samples, built every control period)."""
        ref = object.__new__(cls)
        for field, value in (("t", t), ("pos", pos), ("vel", vel), ("acc", acc)):
            if field != "t":
                value.setflags(write=False)
            object.__setattr__(ref, field, value)
        return ref


class QuinticTrajectory:
    """Quintic rest-to-rest trajectory between two joint configurations.

    Parameters
    ----------
    theta0 : array_like, shape (n,)
        Start link angles [rad].
    thetaf : array_like, shape (n,)
        Goal link angles [rad]; same shape as ``theta0``.
    duration : float
        Motion time t_d [s], finite and > 0.

    compiled : bool or None, keyword-only
        Sample with the numba kernel :func:`flex_trajectory.kernels.quintic_into` (None:
        when numba works), the one the compiled control chain calls, so that every
        deployment samples the same floats; False: the numpy expressions of this module
        (the reference the tests hold the kernel to).

    Raises
    ------
    ValueError
        If an argument is non-finite, the shapes differ or ``duration <= 0``; the message
        names the argument.

    Examples
    --------
    >>> traj = QuinticTrajectory([0.0, 0.0], [1.0, 2.0], 2.0)
    >>> traj.sample(1.0).pos.tolist()
    [0.5, 1.0]
    """

    def __init__(self, theta0, thetaf, duration, *, compiled: bool | None = None):
        self._theta0 = _check(theta0, "theta0")
        self._thetaf = _check(thetaf, "thetaf", shape=self._theta0.shape)
        self._duration = _check(duration, "duration", shape=(), positive=True)
        self._delta = self._thetaf - self._theta0
        from . import kernels

        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        use = kernels.AVAILABLE if compiled is None else bool(compiled)
        self._kernel = kernels.quintic_into if use else None

    @classmethod
    def paper_scenario(cls, *, compiled: bool | None = None) -> QuinticTrajectory:
        """Return the paper's scenario: [0, 0] -> [pi/2, pi/6] rad in t_d = 4 s."""
        return cls([0.0, 0.0], [np.pi / 2.0, np.pi / 6.0], 4.0, compiled=compiled)

    def program(self) -> np.ndarray:
        """This trajectory as a program of :mod:`flex_trajectory.kernels` (kind 0)."""
        from .kernels import PROGRAM_QUINTIC

        return np.concatenate(([PROGRAM_QUINTIC, self._theta0.size, self._duration],
                               self._theta0, self._delta))

    @property
    def theta0(self) -> np.ndarray:
        """Start link angles [rad] (a copy)."""
        return self._theta0.copy()

    @property
    def thetaf(self) -> np.ndarray:
        """Goal link angles [rad] (a copy)."""
        return self._thetaf.copy()

    @property
    def duration(self) -> float:
        """Motion time t_d [s]."""
        return self._duration

    def sample(self, t) -> Reference:
        """Evaluate the reference at time ``t``.

        Parameters
        ----------
        t : float
            Time [s], finite. Before 0 the start is held, from ``duration`` on the goal.

        Returns
        -------
        Reference
            Position [rad], velocity [rad/s] and acceleration [rad/s^2] at ``t``.

        Raises
        ------
        ValueError
            If ``t`` is not a finite scalar.
        """
        if type(t) is not float or not math.isfinite(t):  # noqa: E721 - the fast path
            t = _check(t, "t", shape=())
        if self._kernel is not None:
            out = np.empty((3, self._theta0.size))
            self._kernel(self._theta0, self._delta, self._duration, t, out)
            return Reference._trusted(t, out[0], out[1], out[2])
        td = self._duration
        delta = self._delta
        if t <= 0.0:
            s = 0.0
        elif t >= td:
            s = 1.0
        else:
            s = t / td
        # Blend and its derivatives with respect to s; clamping s at 0 or 1 zeroes the
        # derivatives exactly (the polynomial's first two derivatives vanish there).
        blend = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
        d_blend = 30.0 * s**2 * (1.0 - s) ** 2
        dd_blend = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
        return Reference._trusted(t, self._theta0 + blend * delta, (d_blend / td) * delta,
                                  (dd_blend / td**2) * delta)


class HoldTrajectory(QuinticTrajectory):
    """Hold the link angles ``theta`` [rad]: zero velocity and acceleration at every time.

    A quintic from ``theta`` to itself (Δ = 0: the samples are ``theta`` exactly, and its
    program is a kind-0 program that every compiled loop samples).
    """

    def __init__(self, theta, *, compiled: bool | None = None):
        super().__init__(theta, theta, 1.0, compiled=compiled)


def paper_scenario() -> QuinticTrajectory:
    """Return the paper's scenario trajectory (see `QuinticTrajectory.paper_scenario`)."""
    return QuinticTrajectory.paper_scenario()
