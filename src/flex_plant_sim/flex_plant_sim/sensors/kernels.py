"""Compiled sensor model: one sample of every channel from plain arrays (numba).

:class:`flex_plant_sim.sensors.SensorModel` stays the reference (its
:meth:`~flex_plant_sim.sensors.SensorModel.from_noise`); the tests hold this kernel to it.
The arrays come from :meth:`SensorModel.kernel_arrays`; the state derivative a tip
accelerometer needs is an argument (the caller has it from the plant's ``accel`` kernel),
so this module calls no other module's compiled code (numba's cache checks only the file
of the function it compiled).

Written by hand: no library measures a flexible arm's sensors in compiled code.
"""

from __future__ import annotations

import math

try:
    from numba import njit
except ImportError:  # numba missing: the numpy SensorModel is used
    njit = None

__all__ = ["AVAILABLE", "measure_into"]


def _measure_into(kind, C, D, scale, bias, noise_std, step, tip, x, xdot, u, w, y):
    """One sample of the sensors into ``y`` (ny,).

    Parameters
    ----------
    kind : ndarray int64 (ny,)
        0: a linear channel (row of C); 1, 2: the tip accelerometer of link 1, 2.
    C, D : ndarray (ny, nx), (ny, 2)
        Linear map of the linear channels (gains folded in).
    scale, bias, noise_std, step : ndarray (ny,)
        Accelerometer gain, bias [output units], white-noise std [output units] and
        quantisation step (0: none) of each channel.
    tip : ndarray (2 + 4 m,)
        [l, m, φ1(l) (m), φ1'(l) (m), φ2(l) (m), φ2'(l) (m)].
    x, xdot : ndarray (nx,)
        Plant state and its derivative (only read when an accelerometer is present).
    u : ndarray (2,)
        Motor torque [N m].
    w : ndarray (ny,)
        Standard normal draws of this sample.
    y : ndarray (ny,)
        Output, written in place: Q(C x + D u + bias + noise_std w), Q rounding half up to the
        step (the accelerometers: scale · a_n + bias instead of the linear part).
    """
    ny, nx = C.shape
    half = nx // 2
    need_accel = False
    for i in range(ny):
        if kind[i] != 0:
            need_accel = True
    a_n1 = 0.0
    a_n2 = 0.0
    if need_accel:
        l = tip[0]
        m = int(tip[1])
        o1, od1, o2, od2 = 2, 2 + m, 2 + 2 * m, 2 + 3 * m
        v1 = 0.0
        vd1 = 0.0
        vdd1 = 0.0
        psi1 = 0.0
        psid1 = 0.0
        psidd1 = 0.0
        v2 = 0.0
        vd2 = 0.0
        vdd2 = 0.0
        psi2 = 0.0
        for j in range(m):
            q1, qd1, qdd1 = x[2 + j], x[half + 2 + j], xdot[half + 2 + j]
            q2, qd2, qdd2 = x[2 + m + j], x[half + 2 + m + j], xdot[half + 2 + m + j]
            v1 += tip[o1 + j] * q1
            vd1 += tip[o1 + j] * qd1
            vdd1 += tip[o1 + j] * qdd1
            psi1 += tip[od1 + j] * q1
            psid1 += tip[od1 + j] * qd1
            psidd1 += tip[od1 + j] * qdd1
            v2 += tip[o2 + j] * q2
            vd2 += tip[o2 + j] * qd2
            vdd2 += tip[o2 + j] * qdd2
            psi2 += tip[od2 + j] * q2
        w1 = x[half]
        wd1 = xdot[half]
        ax1 = -w1 * w1 * l - 2.0 * w1 * vd1 - wd1 * v1
        ay1 = vdd1 - w1 * w1 * v1 + wd1 * l
        a_n1 = -math.sin(psi1) * ax1 + math.cos(psi1) * ay1
        gam = x[1] + psi1
        c = math.cos(gam)
        s = math.sin(gam)
        w2 = x[half] + x[half + 1] + psid1
        wd2 = xdot[half] + xdot[half + 1] + psidd1
        ax2 = c * ax1 + s * ay1 - w2 * w2 * l - 2.0 * w2 * vd2 - wd2 * v2
        ay2 = -s * ax1 + c * ay1 + vdd2 - w2 * w2 * v2 + wd2 * l
        a_n2 = -math.sin(psi2) * ax2 + math.cos(psi2) * ay2
    for i in range(ny):
        if kind[i] == 0:
            v = bias[i] + D[i, 0] * u[0] + D[i, 1] * u[1]
            for j in range(nx):
                v += C[i, j] * x[j]
        elif kind[i] == 1:
            v = scale[i] * a_n1 + bias[i]
        else:
            v = scale[i] * a_n2 + bias[i]
        v += noise_std[i] * w[i]
        if step[i] > 0.0:
            v = step[i] * math.floor(v / step[i] + 0.5)
        y[i] = v


if njit is not None:
    _compiled = njit(cache=True, nogil=True, error_model="numpy")(_measure_into)
else:  # pragma: no cover - numba is a pinned dependency
    _compiled = None

AVAILABLE = _compiled is not None

#: The compiled kernel (a numba dispatcher), callable from other compiled code.
measure_into = _compiled if _compiled is not None else _measure_into
