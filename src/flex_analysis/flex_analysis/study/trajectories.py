"""The references of the study: the paper's quintic θ0 → θf in t_d
(:class:`QuinticReference`) and go-and-return trials repeated with the controllers never
reset (:class:`RepeatedTrajectory`)."""

from __future__ import annotations

import math

import numpy as np

from flex_trajectory.kernels import AVAILABLE, PROGRAM_REPEATED, quintic_into, quintic_program

from ..metrics import T_D

__all__ = ["QuinticReference", "RepeatedTrajectory"]


class _Ref:
    """A reference sample (``t``, ``pos``, ``vel``, ``acc``), the fields the cores read."""

    __slots__ = ("t", "pos", "vel", "acc")

    def __init__(self, t, pos, vel, acc):
        self.t, self.pos, self.vel, self.acc = t, pos, vel, acc


def _quintic(s):
    """Blend and its first two derivatives w.r.t. s of 10 s³ − 15 s⁴ + 6 s⁵ (s ∈ [0, 1])."""
    return (s**3 * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s**2 * (1.0 - s) ** 2,
            60.0 * s * (1.0 - s) * (1.0 - 2.0 * s))


class QuinticReference:
    """The paper's quintic θ0 → θf in t_d (as :class:`flex_trajectory.core.
    QuinticTrajectory`, same numbers: the same kernel when numba works; a lighter sample
    object for long runs)."""

    def __init__(self, theta0=(0.0, 0.0), thetaf=(math.pi / 2, math.pi / 6), t_d=T_D):
        self.theta0 = np.asarray(theta0, float)
        self.thetaf = np.asarray(thetaf, float)
        self.t_d = float(t_d)
        self._delta = self.thetaf - self.theta0

    def program(self) -> np.ndarray:
        """This reference as a program of :mod:`flex_trajectory.kernels` (kind 0)."""
        return quintic_program(self.theta0, self.thetaf, self.t_d)

    def sample(self, t) -> _Ref:
        """Reference at ``t`` [s] (held at θf after t_d)."""
        t = float(t)
        if AVAILABLE:
            out = np.empty((3, self.theta0.size))
            quintic_into(self.theta0, self._delta, self.t_d, t, out)
            return _Ref(t, out[0], out[1], out[2])
        s = min(max(t / self.t_d, 0.0), 1.0)
        b, db, ddb = _quintic(s)
        d = self._delta
        return _Ref(t, self.theta0 + b * d, (db / self.t_d) * d, (ddb / self.t_d**2) * d)


class RepeatedTrajectory:
    """Go and return, repeated: trial k (k = 0, 1, ...) moves θ0 → θf in ``t_move``, holds
    ``t_hold``, moves back in ``t_move`` and holds ``t_hold`` (a trial lasts
    2 (t_move + t_hold)); quintic moves. The controllers are never reset between trials,
    so the NN's weights carry over."""

    def __init__(self, n_trials: int, t_move: float = T_D, t_hold: float = 1.0,
                 theta0=(0.0, 0.0), thetaf=(math.pi / 2, math.pi / 6)):
        self.n_trials = int(n_trials)
        self.t_move, self.t_hold = float(t_move), float(t_hold)
        self.go = QuinticReference(theta0, thetaf, t_move)
        self.back = QuinticReference(thetaf, theta0, t_move)
        self.period = 2.0 * (self.t_move + self.t_hold)

    @property
    def duration(self) -> float:
        """Length of all trials [s]."""
        return self.n_trials * self.period

    def program(self) -> np.ndarray:
        """These trials as a program of :mod:`flex_trajectory.kernels` (kind 1)."""
        go, back = self.go, self.back
        return np.concatenate(([PROGRAM_REPEATED, go.theta0.size, self.n_trials,
                                self.t_move, self.t_hold], go.theta0, go.thetaf, go._delta,
                               back._delta))

    def trial_windows(self):
        """[(t_start, t_end)] of each trial [s]."""
        return [(k * self.period, (k + 1) * self.period) for k in range(self.n_trials)]

    def sample(self, t) -> _Ref:
        """Reference at ``t`` [s]."""
        t = float(t)
        k = min(int(t // self.period), self.n_trials - 1) if t > 0 else 0
        tau = t - k * self.period
        half = self.t_move + self.t_hold
        r = self.go.sample(tau) if tau < half else self.back.sample(tau - half)
        r.t = t
        return r
