"""Compiled NN step: Heun's trapezoid of the weight law and the slow torque, in one call.

:meth:`flex_slow_nn.core.NNController.step` runs this numba kernel when numba works (the
numpy expressions of ``core`` stay the reference; the tests hold the two equal to rounding
level over whole runs). It costs a few microseconds instead of the ~100 µs of the small
numpy operations it replaces (every control period, in every deployment).

:func:`residual_step` is the same for the ``residual`` set
(:class:`flex_slow_nn.residual.ResidualNNController`): plain arrays and floats in and out,
the slow model's M11 + J and f1 passed in (computed by the compiled plant's ``slow_terms``),
so a loop compiled end to end can call it as it is.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # numba missing: the controller uses the numpy path of core
    njit = None

__all__ = ["AVAILABLE", "ct_torque_kernel", "nn_step", "nn_step_kernel", "residual_step",
           "sq_norms_kernel"]


def _rate_into(W, V, x, ef0, ef1, F, G, kappa, Wd, Vd):
    """W_dot, V_dot of Lewis' law into ``Wd``, ``Vd`` (core._rate, unchecked)."""
    n_in, L = V.shape
    norm = math.sqrt(ef0 * ef0 + ef1 * ef1)
    for j in range(L):
        a = 0.0
        for i in range(n_in):
            a += V[i, j] * x[i]
        s = 1.0 / (1.0 + math.exp(-a))
        d = s * (1.0 - s)
        c = s - d * a  # sigma_hat - sigma_hat' V^T x, hidden unit j
        Wd[j + 1, 0] = F * (c * ef0 - kappa * norm * W[j + 1, 0])
        Wd[j + 1, 1] = F * (c * ef1 - kappa * norm * W[j + 1, 1])
        g = d * (W[j + 1, 0] * ef0 + W[j + 1, 1] * ef1)  # (sigma_hat'^T W e_f)_j
        for i in range(n_in):
            Vd[i, j] = G * (x[i] * g - kappa * norm * V[i, j])
    Wd[0, 0] = F * (ef0 - kappa * norm * W[0, 0])  # the bias unit: sigma = 1, sigma' = 0
    Wd[0, 1] = F * (ef1 - kappa * norm * W[0, 1])


def _step(W, V, x_prev, ef_prev, has_prev, x, ef, dt, F, G, kappa, K_D, K_z, Z_M):
    """One controller step (see :func:`nn_step`)."""
    Wn = W.copy()
    Vn = V.copy()
    if has_prev:
        Wd1 = np.empty_like(W)
        Vd1 = np.empty_like(V)
        _rate_into(W, V, x_prev, ef_prev[0], ef_prev[1], F, G, kappa, Wd1, Vd1)
        Wp = W + dt * Wd1
        Vp = V + dt * Vd1
        Wd2 = np.empty_like(W)
        Vd2 = np.empty_like(V)
        _rate_into(Wp, Vp, x, ef[0], ef[1], F, G, kappa, Wd2, Vd2)
        Wn = W + 0.5 * dt * (Wd1 + Wd2)
        Vn = V + 0.5 * dt * (Vd1 + Vd2)
    n_in, L = Vn.shape
    f0 = Wn[0, 0]
    f1 = Wn[0, 1]
    for j in range(L):
        a = 0.0
        for i in range(n_in):
            a += Vn[i, j] * x[i]
        s = 1.0 / (1.0 + math.exp(-a))
        f0 += Wn[j + 1, 0] * s
        f1 += Wn[j + 1, 1] * s
    z2 = 0.0
    for v in Wn.ravel():
        z2 += v * v
    for v in Vn.ravel():
        z2 += v * v
    z = math.sqrt(z2)
    u = np.empty(2)
    f = np.empty(2)
    f[0], f[1] = f0, f1
    u[0] = f0 + K_D[0] * ef[0] + K_z[0] * (z + Z_M) * ef[0]
    u[1] = f1 + K_D[1] * ef[1] + K_z[1] * (z + Z_M) * ef[1]
    return Wn, Vn, u, f, z


def _sq_norms(W, V):
    """(‖Ŵ‖_F², ‖V̂‖_F²): sums of squares in row-major order."""
    w2 = 0.0
    for v in W.ravel():
        w2 += v * v
    v2 = 0.0
    for v in V.ravel():
        v2 += v * v
    return w2, v2


def _ct_torque(Ms, f1, acc, e, e_dot, K_p, K_v):
    """Computed torque ū = Ms (θ̈d + K_v ė + K_p e) + f1 (see :func:`ct_torque`)."""
    a0 = acc[0] + K_v * e_dot[0] + K_p * e[0]
    a1 = acc[1] + K_v * e_dot[1] + K_p * e[1]
    u = np.empty(2)
    u[0] = Ms[0, 0] * a0 + Ms[0, 1] * a1 + f1[0]
    u[1] = Ms[1, 0] * a0 + Ms[1, 1] * a1 + f1[1]
    return u


def _residual_rate_into(W, V, V0, x, ef0, ef1, F, G, kappa, Wd, Vd):
    """Ŵ̇, V̂̇ of the residual set's law into ``Wd``, ``Vd`` (residual._rate, unchecked)."""
    n_in, L = V.shape
    norm = math.sqrt(ef0 * ef0 + ef1 * ef1)
    xn = 0.0
    for i in range(n_in):
        xn += x[i] * x[i]
    xn = math.sqrt(xn)
    a = np.empty(L)
    s = np.empty(L)
    sn = 0.0
    for j in range(L):
        v = 0.0
        for i in range(n_in):
            v += V[i, j] * x[i]
        a[j] = v
        s[j] = math.tanh(v)
        sn += s[j] * s[j]
    sn = math.sqrt(sn)
    for j in range(L):
        d = 1.0 - s[j] * s[j]
        c = s[j] - d * a[j]  # sigma - sigma' V^T x, hidden unit j
        Wd[j, 0] = F * (c * ef0 - kappa * norm * sn * W[j, 0])
        Wd[j, 1] = F * (c * ef1 - kappa * norm * sn * W[j, 1])
        g = d * (W[j, 0] * ef0 + W[j, 1] * ef1)  # (sigma' o W e_f)_j
        for i in range(n_in):
            Vd[i, j] = G * (x[i] * g - kappa * norm * xn * (V[i, j] - V0[i, j]))


def _residual_step(W, V, V0, x_prev, ef_prev, has_prev, x, ef, dt, F, G, kappa, M_s, f1, e,
                   e_dot, theta_d_ddot, omega_n, K_z, Z_M):
    """One residual-controller step (see :func:`residual_step`)."""
    Wn = W.copy()
    Vn = V.copy()
    if has_prev:
        Wd1 = np.empty_like(W)
        Vd1 = np.empty_like(V)
        _residual_rate_into(W, V, V0, x_prev, ef_prev[0], ef_prev[1], F, G, kappa, Wd1, Vd1)
        Wp = W + dt * Wd1
        Vp = V + dt * Vd1
        Wd2 = np.empty_like(W)
        Vd2 = np.empty_like(V)
        _residual_rate_into(Wp, Vp, V0, x, ef[0], ef[1], F, G, kappa, Wd2, Vd2)
        Wn = W + 0.5 * dt * (Wd1 + Wd2)
        Vn = V + 0.5 * dt * (Vd1 + Vd2)
    n_in, L = Vn.shape
    f = np.zeros(2)
    for j in range(L):
        a = 0.0
        for i in range(n_in):
            a += Vn[i, j] * x[i]
        s = math.tanh(a)
        f[0] += Wn[j, 0] * s
        f[1] += Wn[j, 1] * s
    z2 = 0.0
    for v in Wn.ravel():
        z2 += v * v
    for v in Vn.ravel():
        z2 += v * v
    z = math.sqrt(z2)
    r0 = theta_d_ddot[0] + 2.0 * omega_n * e_dot[0] + omega_n * omega_n * e[0]
    r1 = theta_d_ddot[1] + 2.0 * omega_n * e_dot[1] + omega_n * omega_n * e[1]
    u = np.empty(2)
    u[0] = M_s[0, 0] * r0 + M_s[0, 1] * r1 + f1[0] + f[0] + K_z * (z + Z_M) * ef[0]
    u[1] = M_s[1, 0] * r0 + M_s[1, 1] * r1 + f1[1] + f[1] + K_z * (z + Z_M) * ef[1]
    return Wn, Vn, u, f, z


if njit is not None:
    _rate_into = njit(cache=True, nogil=True, error_model="numpy")(_rate_into)
    _step_compiled = njit(cache=True, nogil=True, error_model="numpy")(_step)
    _ct_compiled = njit(cache=True, nogil=True, error_model="numpy")(_ct_torque)
    _sq_compiled = njit(cache=True, nogil=True, error_model="numpy")(_sq_norms)
    _residual_rate_into = njit(cache=True, nogil=True,
                               error_model="numpy")(_residual_rate_into)
    _residual_compiled = njit(cache=True, nogil=True, error_model="numpy")(_residual_step)
else:  # pragma: no cover - numba is a pinned dependency
    _step_compiled = _ct_compiled = _sq_compiled = _residual_compiled = None

AVAILABLE = _step_compiled is not None

#: The compiled kernels themselves (numba dispatchers): the controllers below call them from
#: Python, and the compiled control chain of flex_chain calls them from compiled code.
nn_step_kernel = _step_compiled
ct_torque_kernel = _ct_compiled
sq_norms_kernel = _sq_compiled
residual_step_kernel = _residual_compiled


def ct_torque(Ms, f1, acc, e, e_dot, K_p, K_v):
    """Computed torque on the slow model, ū = Ms (θ̈d + K_v ė + K_p e) + f1 [N m].

    Parameters
    ----------
    Ms : ndarray (2, 2)
        Slow inertia M11(θ, 0) + J [kg m²].
    f1 : ndarray (2,)
        Slow bias f1(θ, θ̇) [N m].
    acc, e, e_dot : ndarray (2,)
        θ̈d [rad/s²], e = θd − θ [rad], ė [rad/s].
    K_p, K_v : float
        ω_n² [1/s²] and 2 ω_n [1/s].
    """
    return _ct_compiled(Ms, f1, acc, e, e_dot, float(K_p), float(K_v))


def nn_step(W, V, x_prev, ef_prev, has_prev, x, ef, dt, F, G, kappa, K_D, K_z, Z_M):
    """Heun's trapezoid of the weight law over the last period, then the slow torque.

    Parameters
    ----------
    W, V : ndarray (L + 1, 2), (11, L)
        The weights before the step.
    x_prev, ef_prev : ndarray (11,), (2,)
        The NN input and filtered error of the previous sample (ignored when
        ``has_prev`` is False, the first call).
    x, ef : ndarray (11,), (2,)
        This sample's input and filtered error [rad/s].
    dt : float
        Period [s].
    F, G, kappa : float
        Learning rates and leakage.
    K_D, K_z : ndarray (2,)
        PD and robust gains [N m s/rad].
    Z_M : float
        Bound of the ideal weights.

    Returns
    -------
    W, V : ndarray
        The new weights.
    u_bar, f_hat : ndarray (2,)
        Slow torque and the network's share of it [N m].
    z_norm : float
        ‖Ẑ‖_F of the new weights.
    """
    return _step_compiled(W, V, x_prev, ef_prev, bool(has_prev), x, ef, float(dt), float(F),
                          float(G), float(kappa), K_D, K_z, float(Z_M))


def residual_step(W, V, V0, x_prev, ef_prev, has_prev, x, ef, dt, F, G, kappa, M_s, f1, e,
                  e_dot, theta_d_ddot, omega_n, K_z, Z_M):
    """The ``residual`` slow controller's step: Heun's trapezoid of its tuning law over the
    last period, then ū (:mod:`flex_slow_nn.residual`).

    ``ū = M_s (θ̈_d + 2 ω_n ė + ω_n² e) + f1 + Ŵᵀ tanh(V̂ᵀx) + K_z (‖Ẑ‖_F + Z_M) e_f``.

    Parameters
    ----------
    W, V, V0 : ndarray (L, 2), (4, L), (4, L)
        Output weights, input weights before the step, and V̂(0) (the leakage's centre).
    x_prev, ef_prev : ndarray (4,), (2,)
        The previous sample's input x = [θ̇_d; θ̈_d] and filtered error (ignored when
        ``has_prev`` is False, the first call).
    x, ef : ndarray (4,), (2,)
        This sample's input [rad/s, rad/s²] and filtered error e_f = ė + ω_n e [rad/s].
    dt : float
        Period [s].
    F, G, kappa : float
        Learning rates [1/s] and the e-modification gain.
    M_s, f1 : ndarray (2, 2), (2,)
        Slow inertia M11(θ, 0) + J [kg m²] and f1(θ, θ̇) [N m] of the design arm at the
        measured state (``flex_plant_sim.compiled.slow_terms``).
    e, e_dot, theta_d_ddot : ndarray (2,)
        Tracking error [rad], rate error [rad/s] (with the rotor share of the rate), and
        the reference acceleration [rad/s²].
    omega_n, K_z, Z_M : float
        Nominal bandwidth [rad/s], robust gain [N m s/rad] and weight bound.

    Returns
    -------
    W, V : ndarray
        The new weights (new arrays).
    u_bar, f_hat : ndarray (2,)
        Slow torque and the network's share of it [N m].
    z_norm : float
        ‖Ẑ‖_F of the new weights.
    """
    return _residual_compiled(W, V, V0, x_prev, ef_prev, bool(has_prev), x, ef, float(dt),
                              float(F), float(G), float(kappa), M_s, f1, e, e_dot,
                              theta_d_ddot, float(omega_n), float(K_z), float(Z_M))
