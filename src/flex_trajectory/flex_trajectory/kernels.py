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
``[3, n, capacity, count, origin, segment 0, ..., segment capacity-1]``
    Piecewise quintic (:class:`~flex_trajectory.piecewise.PiecewiseQuintic`), sampled at the
    motion time τ = t − ``origin`` [s]. Each segment is ``[form, start, T, data (6 n)]``
    (``SEGMENT_HEADER + 6 n`` values): ``form`` 0 is the rest-to-rest blend
    θ0 + (10 s³ − 15 s⁴ + 6 s⁵) Δ, s = (τ − start)/T, with ``data = [θ0 (n), Δ (n), 0 (4 n)]``
    (the expressions of kind 0, so the paper's scenario samples the same floats); ``form`` 1
    is the polynomial Σ c_j (τ − start)^j with ``data = [c0 (n), ..., c5 (n)]``. The first
    ``count`` segments are used, sorted by ``start``; segment i is active from its start to
    the next one's start, the last one from its start on. Outside [0, T] a segment gives
    its value at the nearer end with zero velocity and acceleration (held before the first
    segment starts and after the last one ends). Segments ``count`` to ``capacity - 1`` are
    padding (NaN), so a program of fixed capacity (:data:`SEGMENTS_CAPACITY` by default) can
    be overwritten in place with any trajectory of at most ``capacity`` segments.

A hold at θ is kind 0 (or kind 3) with Δ = 0: it samples θ, 0, 0 exactly.
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # numba missing: QuinticTrajectory uses its numpy expressions
    njit = None

__all__ = ["AVAILABLE", "FORM_BLEND", "FORM_POLY", "PIECEWISE_HEADER", "PROGRAM_PIECEWISE",
           "PROGRAM_QUINTIC", "PROGRAM_REPEATED", "PROGRAM_TABLE", "SEGMENTS_CAPACITY",
           "SEGMENT_HEADER", "piecewise_program", "quintic_into", "quintic_program",
           "sample_program", "segment_into", "table_program"]

#: Program kinds (the first element of a program).
PROGRAM_QUINTIC, PROGRAM_REPEATED, PROGRAM_TABLE, PROGRAM_PIECEWISE = 0, 1, 2, 3
#: Segment forms of a piecewise program: the rest-to-rest blend and the general polynomial.
FORM_BLEND, FORM_POLY = 0, 1
#: Values before the first segment of a piecewise program ([3, n, capacity, count, origin])
#: and before the data of each segment ([form, start, T]).
PIECEWISE_HEADER, SEGMENT_HEADER = 5, 3
#: Segments a piecewise program holds by default (a goal of up to 255 points replacing a
#: running one: one segment of the running trajectory is kept; 256 x 15 values = 30 KiB).
SEGMENTS_CAPACITY = 256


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


def _poly_into(c, n, td, x, out):
    """The quintic Σ c_j x^j (``c`` = [c0 (n), ..., c5 (n)]) at ``x`` ∈ [0, ``td``] into
    ``out`` (3, n); outside, its value at the nearer end with zero velocity and
    acceleration."""
    clamped = x < 0.0 or x > td
    if x <= 0.0:
        x = 0.0
    elif x >= td:
        x = td
    for i in range(n):
        c0 = c[i]
        c1 = c[n + i]
        c2 = c[2 * n + i]
        c3 = c[3 * n + i]
        c4 = c[4 * n + i]
        c5 = c[5 * n + i]
        out[0, i] = c0 + x * (c1 + x * (c2 + x * (c3 + x * (c4 + x * c5))))
        if clamped:
            out[1, i] = 0.0
            out[2, i] = 0.0
        else:
            out[1, i] = c1 + x * (2.0 * c2 + x * (3.0 * c3 + x * (4.0 * c4 + x * (5.0 * c5))))
            out[2, i] = 2.0 * c2 + x * (6.0 * c3 + x * (12.0 * c4 + x * (20.0 * c5)))


def _segment_into(seg, n, x, out):
    """Segment ``seg`` ([form, start, T, data]) of a piecewise program at the local time
    ``x`` = τ − start [s] into ``out`` (3, n). False for an unknown form."""
    form = seg[0]
    td = seg[2]
    o = 3
    if form == 0.0:
        _quintic_into(seg[o : o + n], seg[o + n : o + 2 * n], td, x, out)
        return True
    if form == 1.0:
        _poly_into(seg[o : o + 6 * n], n, td, x, out)
        return True
    return False


def _piecewise_into(prog, t, out):
    """A piecewise program (kind 3) at time ``t`` [s] into ``out`` (3, n). False for a
    program it cannot read (a count outside [1, capacity], a short array, a bad form)."""
    n = int(prog[1])
    cap = int(prog[2])
    count = int(prog[3])
    stride = 3 + 6 * n
    if n < 1 or count < 1 or count > cap or prog.shape[0] < 5 + cap * stride:
        return False
    tau = t - prog[4]
    # the active segment: the last one that starts at or before τ (binary search)
    lo = 0
    hi = count - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if prog[5 + mid * stride + 1] <= tau:
            lo = mid
        else:
            hi = mid - 1
    base = 5 + lo * stride
    return _segment_into(prog[base : base + stride], n, tau - prog[base + 1], out)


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
    if kind == 3:
        return _piecewise_into(prog, t, out)
    return False


if njit is not None:
    _jit = njit(cache=True, nogil=True, error_model="numpy")
    _quintic_into = _jit(_quintic_into)
    _poly_into = _jit(_poly_into)
    _segment_into = _jit(_segment_into)
    _piecewise_into = _jit(_piecewise_into)
    _sample_program = _jit(_sample_program)
    AVAILABLE = True
else:  # pragma: no cover - numba is a pinned dependency
    AVAILABLE = False

#: The compiled kernels (numba dispatchers; compiled code calls them directly).
quintic_into = _quintic_into
segment_into = _segment_into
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


def piecewise_program(forms, starts, durations, data, *, origin: float = 0.0,
                      capacity: int | None = None) -> np.ndarray:
    """The program of a piecewise quintic (kind 3).

    Parameters
    ----------
    forms : array_like of int, shape (m,)
        :data:`FORM_BLEND` or :data:`FORM_POLY` per segment.
    starts, durations : array_like, shape (m,)
        Start (motion time) and length T of each segment [s], starts increasing.
    data : array_like, shape (m, 6, n)
        Per segment: [θ0, Δ, 0, 0, 0, 0] (blend) or [c0, ..., c5] (polynomial, SI units:
        rad, rad/s, rad/s², ...).
    origin : float, keyword-only
        Time [s] of τ = 0 on the sampling loop's clock (τ = t − origin).
    capacity : int or None, keyword-only
        Segments the array holds (padding NaN); None: exactly m.

    Raises
    ------
    ValueError
        Shapes that disagree, no segment, or more segments than ``capacity``.
    """
    forms = np.asarray(forms, dtype=float)
    starts = np.asarray(starts, dtype=float)
    durations = np.asarray(durations, dtype=float)
    data = np.asarray(data, dtype=float)
    m = forms.shape[0] if forms.ndim == 1 else -1
    if not (m >= 1 and starts.shape == durations.shape == (m,) and data.ndim == 3
            and data.shape[:2] == (m, 6)):
        raise ValueError(f"forms, starts, durations, data: expected shapes (m,), (m,), (m,), "
                         f"(m, 6, n) with m >= 1, got {forms.shape}, {starts.shape}, "
                         f"{durations.shape}, {data.shape}")
    capacity = m if capacity is None else int(capacity)
    if m > capacity:
        raise ValueError(f"capacity: {m} segments do not fit in {capacity}")
    n = data.shape[2]
    segs = np.full((capacity, SEGMENT_HEADER + 6 * n), np.nan)
    segs[:m, 0] = forms
    segs[:m, 1] = starts
    segs[:m, 2] = durations
    segs[:m, SEGMENT_HEADER:] = data.reshape(m, 6 * n)
    return np.concatenate(([PROGRAM_PIECEWISE, n, capacity, m, float(origin)], segs.ravel()))
