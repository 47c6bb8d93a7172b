"""Compiled reference samples (numba): the quintic and a *trajectory program*.

:meth:`flex_trajectory.core.QuinticTrajectory.sample` runs :func:`quintic_into` when numba
works, and the compiled control chain of ``flex_chain`` calls the same kernel through
:func:`sample_program`, so every deployment samples the very same floats (numba's ``s**3``
is not CPython's ``pow``: they differ in the last bit for about a quarter of all ``s``).
The numpy expressions of :mod:`flex_trajectory.core` stay the reference (tests hold the
kernel to them to rounding).

A trajectory program is a flat float64 vector that a compiled loop can sample at any period
without calling back into Python (layouts, ``n`` joints):

``[0, n, t_d, θ0 (n), Δ (n)]``
    Rest-to-rest quintic θ0 → θ0 + Δ in t_d [s], held outside [0, t_d]
    (:class:`~flex_trajectory.core.QuinticTrajectory`).
``[1, n, trials, t_move, t_hold, θ0 (n), θf (n), Δ_go (n), Δ_back (n)]``
    Go and return, repeated: each trial moves θ0 → θf in ``t_move``, holds ``t_hold``,
    moves back and holds again (``flex_analysis.study.trajectories.RepeatedTrajectory``).
``[2, n, rows, pos (rows × n), vel (rows × n), acc (rows × n)]``
    A table: row ``k`` is the sample of period ``k`` (any other reference, sampled once in
    Python).
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # numba missing: QuinticTrajectory uses its numpy expressions
    njit = None

__all__ = ["AVAILABLE", "PROGRAM_QUINTIC", "PROGRAM_REPEATED", "PROGRAM_TABLE",
           "quintic_into", "quintic_program", "sample_program", "table_program"]

#: Program kinds (the first element of a program).
PROGRAM_QUINTIC, PROGRAM_REPEATED, PROGRAM_TABLE = 0, 1, 2


def _quintic_into(theta0, delta, td, t, out):
    """The quintic θ0 → θ0 + Δ in ``td`` at ``t`` into ``out`` (3, n): pos, vel, acc."""
    if t <= 0.0:
        s = 0.0
    elif t >= td:
        s = 1.0
    else:
        s = t / td
    blend = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    d_blend = 30.0 * s**2 * (1.0 - s) ** 2
    dd_blend = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
    v = d_blend / td
    a = dd_blend / td**2
    for i in range(theta0.shape[0]):
        out[0, i] = theta0[i] + blend * delta[i]
        out[1, i] = v * delta[i]
        out[2, i] = a * delta[i]


def _sample_program(prog, k, t, out):
    """Sample the program ``prog`` at period ``k``, time ``t`` [s] into ``out`` (3, n).

    Returns False for a program it cannot read (unknown kind, a table without row k)."""
    kind = int(prog[0])
    n = int(prog[1])
    if kind == 0:
        _quintic_into(prog[3 : 3 + n], prog[3 + n : 3 + 2 * n], prog[2], t, out)
        return True
    if kind == 1:
        trials = int(prog[2])
        t_move = prog[3]
        t_hold = prog[4]
        period = 2.0 * (t_move + t_hold)
        j = min(int(t // period), trials - 1) if t > 0 else 0
        tau = t - j * period
        half = t_move + t_hold
        o = 5
        if tau < half:  # go: θ0 → θf
            _quintic_into(prog[o : o + n], prog[o + 2 * n : o + 3 * n], t_move, tau, out)
        else:  # back: θf → θ0
            _quintic_into(prog[o + n : o + 2 * n], prog[o + 3 * n : o + 4 * n], t_move,
                          tau - half, out)
        return True
    if kind == 2:
        rows = int(prog[2])
        if k < 0 or k >= rows:
            return False
        for f in range(3):
            base = 3 + f * rows * n + k * n
            for i in range(n):
                out[f, i] = prog[base + i]
        return True
    return False


if njit is not None:
    _quintic_into = njit(cache=True, nogil=True, error_model="numpy")(_quintic_into)
    _sample_program = njit(cache=True, nogil=True, error_model="numpy")(_sample_program)
    AVAILABLE = True
else:  # pragma: no cover - numba is a pinned dependency
    AVAILABLE = False

#: The compiled kernels (numba dispatchers; compiled code calls them directly).
quintic_into = _quintic_into
sample_program = _sample_program


def quintic_program(theta0, thetaf, duration) -> np.ndarray:
    """The program of a rest-to-rest quintic θ0 → θf in ``duration`` [s] (kind 0).

    Δ = θf − θ0 is computed here with numpy, as :class:`QuinticTrajectory` does."""
    theta0 = np.asarray(theta0, float)
    delta = np.asarray(thetaf, float) - theta0
    return np.concatenate(([PROGRAM_QUINTIC, theta0.size, float(duration)], theta0, delta))


def table_program(pos, vel, acc) -> np.ndarray:
    """The program of a sampled reference (kind 2): ``pos``, ``vel``, ``acc`` of shape
    (rows, n), row ``k`` the sample of period ``k``."""
    pos, vel, acc = (np.ascontiguousarray(a, dtype=float) for a in (pos, vel, acc))
    if not (pos.ndim == 2 and pos.shape == vel.shape == acc.shape):
        raise ValueError(f"pos, vel, acc: expected three arrays of one shape (rows, n), got "
                         f"{pos.shape}, {vel.shape}, {acc.shape}")
    rows, n = pos.shape
    return np.concatenate(([PROGRAM_TABLE, n, rows], pos.ravel(), vel.ravel(), acc.ravel()))
