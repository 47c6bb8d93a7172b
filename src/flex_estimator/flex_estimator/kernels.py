"""Compiled estimator step (numba): the scheduled Kalman filter of :mod:`flex_estimator.core`.

:meth:`flex_estimator.core.StateEstimator.step` runs :func:`estimator_step` when numba
works; :meth:`~flex_estimator.core.StateEstimator.reference_step` (numpy) stays the
reference and the tests hold the two equal over whole runs. The kernel takes only plain
arrays (the schedule of :meth:`StateEstimator.kernel_arrays`) and calls no other module's
compiled code (numba's on-disk cache checks only the file of the function it compiled), so
the compiled control chain can call it from its own compiled code.

Written by hand: no kept library offers a gain-scheduled Kalman step as one compiled call
(it allocates only the innovation, ny floats).
"""

from __future__ import annotations

import math

try:
    from numba import njit
except ImportError:  # numba missing: the estimator uses the numpy reference
    njit = None

__all__ = ["AVAILABLE", "estimator_step", "estimator_step_dt"]


def _jit(fn):
    """``fn`` compiled (cached, no GIL) when numba works, else ``fn`` itself."""
    if njit is None:  # pragma: no cover - numba is a pinned dependency
        return fn
    return njit(cache=True, nogil=True, error_model="numpy")(fn)


def _grid_point_py(grid, theta2):
    """Interval ``i`` and weight ``w`` of the schedule at |θ2| (wrapped to [0, π], clamped).

    Parameters
    ----------
    grid : ndarray (g,)
        Schedule points θ2 over [0, π] [rad], increasing.
    theta2 : float
        Elbow angle θ2 [rad].

    Returns
    -------
    i : int
        Grid interval [i, i + 1].
    w : float
        Weight of point i + 1 (that of point i is 1 − w).
    """
    g_n = grid.shape[0]
    t = abs((theta2 + math.pi) % (2.0 * math.pi) - math.pi)
    t = min(max(t, grid[0]), grid[g_n - 1])
    i = 0
    while i < g_n - 2 and grid[i + 1] < t:
        i += 1
    return i, (t - grid[i]) / (grid[i + 1] - grid[i])


def _correct_py(i, w, K, C, D, bias, y, u, out):
    """The correction in place: r = y − C(w) x⁻ − D u − bias, ``out`` += K(w) r.

    ``out`` (nz,) holds the prediction z⁻ on entry (its first nx entries are x⁻) and the
    corrected estimate on return; ``K``, ``C`` (g, ...) are interpolated between grid
    points i and i + 1 with weight ``w``. Returns True when ``out`` is finite.
    """
    nz = out.shape[0]
    ny = y.shape[0]
    nx = C.shape[2]
    v = 1.0 - w
    res = y.copy()
    for r in range(ny):
        s = y[r] - bias[r] - D[r, 0] * u[0] - D[r, 1] * u[1]
        for c in range(nx):
            s -= (v * C[i, r, c] + w * C[i + 1, r, c]) * out[c]
        res[r] = s
    ok = True
    for r in range(nz):
        s = out[r]
        for c in range(ny):
            s += (v * K[i, r, c] + w * K[i + 1, r, c]) * res[c]
        out[r] = s
        ok = ok and math.isfinite(s)
    return ok


_grid_point = _jit(_grid_point_py)
_correct = _jit(_correct_py)


def _estimator_step(grid, A, B, K, C, D, bias, z, y, u, predict, out):
    """One estimator update into ``out`` (nz,); returns True when ``out`` is finite.

    Parameters
    ----------
    grid : ndarray (g,)
        Schedule points θ2 over [0, π] [rad], increasing.
    A, B, K, C : ndarray (g, nz, nz), (g, nz, 2), (g, nz, ny), (g, ny, nx)
        Model, torque input, steady-state gain and measurement map at each grid point.
    D : ndarray (ny, 2)
        Direct torque term of the measurement (zero for every channel of
        :mod:`flex_plant_sim.sensors`).
    bias : ndarray (ny,)
        Known sensor offsets [output units].
    z : ndarray (nz,)
        Previous estimate [x (nx); disturbances] (not modified).
    y : ndarray (ny,)
        Sensor sample [output units].
    u : ndarray (2,)
        Torque held over the period that ended at the sample [N m].
    predict : bool
        False for the first sample (correction only).
    out : ndarray (nz,)
        The new estimate (written; must not be ``z``).

    Notes
    -----
    With i, w the grid interval and weight at |θ2| of ``z`` (:func:`_grid_point_py`):
    z⁻ = A(w) z + B(w) u, r = y − C(w) x⁻ − D u − bias, out = z⁻ + K(w) r, each matrix
    interpolated linearly between grid points i and i + 1 (:func:`_correct_py`).
    """
    nz = z.shape[0]
    i, w = _grid_point(grid, z[1])
    v = 1.0 - w
    if predict:
        for r in range(nz):
            s = 0.0
            for c in range(nz):
                s += (v * A[i, r, c] + w * A[i + 1, r, c]) * z[c]
            for c in range(2):
                s += (v * B[i, r, c] + w * B[i + 1, r, c]) * u[c]
            out[r] = s
    else:
        for r in range(nz):
            out[r] = z[r]
    return _correct(i, w, K, C, D, bias, y, u, out)


def _estimator_step_dt(grid, dts, A, B, K, C, D, bias, z, y, u, h, n_predict, out):
    """One estimator update over ``n_predict`` intervals of ``h`` into ``out``; returns True
    when ``out`` is finite.

    As :func:`_estimator_step`, but A and B come from the interval table: ``A`` (n, g, nz,
    nz) and ``B`` (n, g, nz, 2) at the intervals ``dts`` (n,) [s], increasing, interpolated
    linearly in h (clamped to [dts[0], dts[-1]]) and in θ2 (bilinear; the θ2 weights taken
    before each prediction); ``K`` and ``C`` are the one-period schedule's (g, ...), at the
    weights of the last prediction. ``n_predict`` 0: correction only.
    """
    n_d = dts.shape[0]
    nz = z.shape[0]
    hh = min(max(h, dts[0]), dts[n_d - 1])
    j = 0
    while j < n_d - 2 and dts[j + 1] < hh:
        j += 1
    wd = (hh - dts[j]) / (dts[j + 1] - dts[j])
    vd = 1.0 - wd
    for r in range(nz):
        out[r] = z[r]
    tmp = z.copy()
    i = 0
    w = 0.0
    for _ in range(max(n_predict, 1)):
        i, w = _grid_point(grid, out[1])
        if n_predict == 0:
            break
        v = 1.0 - w
        for r in range(nz):
            tmp[r] = out[r]
        for r in range(nz):
            s = 0.0
            for c in range(nz):
                a = (vd * (v * A[j, i, r, c] + w * A[j, i + 1, r, c])
                     + wd * (v * A[j + 1, i, r, c] + w * A[j + 1, i + 1, r, c]))
                s += a * tmp[c]
            for c in range(2):
                b = (vd * (v * B[j, i, r, c] + w * B[j, i + 1, r, c])
                     + wd * (v * B[j + 1, i, r, c] + w * B[j + 1, i + 1, r, c]))
                s += b * u[c]
            out[r] = s
    return _correct(i, w, K, C, D, bias, y, u, out)


AVAILABLE = njit is not None

#: The compiled kernel (a numba dispatcher), callable from other compiled code with the
#: arguments of :func:`_estimator_step`.
estimator_step = _jit(_estimator_step)
#: The compiled interval-table kernel (arguments of :func:`_estimator_step_dt`).
estimator_step_dt = _jit(_estimator_step_dt)
