"""Compiled fast-controller step: manifold, fast state, scheduled gain and weight filter.

:meth:`flex_fast_hinf.core.FastHinfController.step` and
:meth:`~flex_fast_hinf.core.FastLQRController.step` run :func:`fast_step` when numba works;
the numpy expressions of ``core`` stay the reference (the tests hold the two equal to
rounding level over whole closed-loop runs). M(θ̄, 0) and h(θ̄, 0, θ̄̇, 0) come in as
arguments (from the compiled plant), so this kernel does not call into another package's
compiled code (numba's cache would not notice a change there).

Written by hand because no kept library offers a gain-scheduled state feedback with a
discretised weight filter as one allocation-light call.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # numba missing: the controllers use the numpy path of core
    njit = None

__all__ = ["AVAILABLE", "fast_step", "fast_step_kernel", "manifold_rows"]


def _fast_step(M, h, J, ks, Kw_inv, theta2, u_bar, q, m, delta, q_dot, delta_dot, grid, K,
               L, x_w, Phi, Gam):
    """One step (see :func:`fast_step`); returns (u_f, x_w_new, x_f, nearest, ok)."""
    n = Kw_inv.shape[0]
    # quasi-steady manifold (core.Manifold.__call__)
    a = M[0, 0] + J[0]
    b = M[0, 1]
    c = M[1, 0]
    d = M[1, 1] + J[1]
    r0 = u_bar[0] - h[0]
    r1 = u_bar[1] - h[1]
    det = a * d - b * c
    tdd0 = (d * r0 - b * r1) / det
    tdd1 = (a * r1 - c * r0) / det
    x_f = np.empty(8)
    rhs = np.empty(n)
    for i in range(n):
        rhs[i] = -M[2 + i, 0] * tdd0 - M[2 + i, 1] * tdd1 - h[2 + i]
    # q̄ = K_w⁻¹ rhs of the design model (one mode per link: n = 2), against the first mode
    # of each link of the plant (index k m: the first clamped-mass shape is the same function)
    for k in range(2):
        qb = 0.0
        for j in range(n):
            qb += Kw_inv[k, j] * rhs[j]
        x_f[k] = q[k * m] - qb
        x_f[4 + k] = q_dot[k * m]
    x_f[2] = delta[0] - (u_bar[0] - J[0] * tdd0) / ks[0]
    x_f[3] = delta[1] - (u_bar[1] - J[1] * tdd1) / ks[1]
    x_f[6] = delta_dot[0]
    x_f[7] = delta_dot[1]
    # scheduled gain at |θ2| wrapped to [0, π], clamped to the grid
    t = abs((theta2 + math.pi) % (2.0 * math.pi) - math.pi)
    g_n = grid.shape[0]
    t = min(max(t, grid[0]), grid[g_n - 1])
    i = 0
    while i < g_n - 2 and grid[i + 1] < t:
        i += 1
    w = (t - grid[i]) / (grid[i + 1] - grid[i])
    nearest = i if t - grid[i] <= grid[i + 1] - t else i + 1
    # y = L [x_f; x_w], u_f = K(θ2) y
    n_w = x_w.shape[0]
    n_g = 8 + n_w
    x_g = np.empty(n_g)
    for j in range(8):
        x_g[j] = x_f[j]
    for j in range(n_w):
        x_g[8 + j] = x_w[j]
    n_y = L.shape[0]
    y = np.empty(n_y)
    for r in range(n_y):
        v = 0.0
        for j in range(n_g):
            v += L[r, j] * x_g[j]
        y[r] = v
    u_f = np.zeros(2)
    for k in range(2):
        v = 0.0
        for r in range(n_y):
            v += ((1.0 - w) * K[i, k, r] + w * K[i + 1, k, r]) * y[r]
        u_f[k] = v
    # weight filter x_w ← Φ x_w + Γ [u_f; y_f], y_f = x_f[:4] (exact ZOH discretisation)
    x_new = np.empty(n_w)
    for r in range(n_w):
        v = 0.0
        for j in range(n_w):
            v += Phi[r, j] * x_w[j]
        v += Gam[r, 0] * u_f[0] + Gam[r, 1] * u_f[1]
        for j in range(4):
            v += Gam[r, 2 + j] * x_f[j]
        x_new[r] = v
    ok = math.isfinite(u_f[0]) and math.isfinite(u_f[1])
    for r in range(n_w):
        ok = ok and math.isfinite(x_new[r])
    return u_f, x_new, x_f, nearest, ok


def _manifold_rows(M, h, J, ks, Kw_inv, u_bar, q_bar, delta_bar):
    """The quasi-steady manifold of N rows (``core.Manifold.__call__`` row by row) from
    each row's M (N, nq, nq), h (N, nq) and ū (N, 2) into q̄ (N, n), δ̄ (N, 2); a row
    whose ū is not finite gives NaN."""
    n = Kw_inv.shape[0]
    rhs = np.empty(n)
    for r in range(M.shape[0]):
        ub0 = u_bar[r, 0]
        ub1 = u_bar[r, 1]
        if not (math.isfinite(ub0) and math.isfinite(ub1)):
            for i in range(n):
                q_bar[r, i] = np.nan
            delta_bar[r, 0] = np.nan
            delta_bar[r, 1] = np.nan
            continue
        a = M[r, 0, 0] + J[0]
        b = M[r, 0, 1]
        c = M[r, 1, 0]
        d = M[r, 1, 1] + J[1]
        r0 = ub0 - h[r, 0]
        r1 = ub1 - h[r, 1]
        det = a * d - b * c
        tdd0 = (d * r0 - b * r1) / det
        tdd1 = (a * r1 - c * r0) / det
        delta_bar[r, 0] = (ub0 - J[0] * tdd0) / ks[0]
        delta_bar[r, 1] = (ub1 - J[1] * tdd1) / ks[1]
        for i in range(n):
            rhs[i] = -M[r, 2 + i, 0] * tdd0 - M[r, 2 + i, 1] * tdd1 - h[r, 2 + i]
        for i in range(n):
            v = 0.0
            for j in range(n):
                v += Kw_inv[i, j] * rhs[j]
            q_bar[r, i] = v


if njit is not None:
    _compiled = njit(cache=True, nogil=True, error_model="numpy")(_fast_step)
    manifold_rows = njit(cache=True, nogil=True, error_model="numpy")(_manifold_rows)
else:  # pragma: no cover - numba is a pinned dependency
    _compiled = None
    manifold_rows = _manifold_rows

AVAILABLE = _compiled is not None

#: The compiled kernel itself (a numba dispatcher): the controllers call it through
#: :func:`fast_step`, the compiled control chain of flex_chain from compiled code.
fast_step_kernel = _compiled


def fast_step(M, h, J, ks, Kw_inv, theta2, u_bar, q, m, delta, q_dot, delta_dot, grid, K, L,
              x_w, Phi, Gam):
    """Fast torque from the plant state, the slow torque and the gain schedule.

    Parameters
    ----------
    M, h : ndarray (4, 4), (4,)
        Mass matrix M(θ, 0) [SI] and bias h(θ, 0, θ̇, 0) [N m] of the one-mode-per-link
        design model at the measured slow state.
    J, ks : ndarray (2,)
        Rotor inertias [kg m²] and joint stiffnesses [N m/rad].
    Kw_inv : ndarray (2, 2)
        Inverse of the design model's modal stiffness K_w.
    theta2 : float
        Measured θ2 [rad] (the scheduling variable).
    u_bar : ndarray (2,)
        Slow torque ū [N m].
    q, q_dot : ndarray (2 m,)
        The plant's modal coordinates and rates (first mode of link i at index i m).
    m : int
        The plant's modes per link.
    delta, delta_dot : ndarray (2,)
        Joint deflection δ = α − θ [rad] and its rate [rad/s].
    grid : ndarray (g,)
        Schedule grid θ̄2 over [0, π] [rad], increasing.
    K : ndarray (g, 2, n_y)
        Gains at the grid points, acting on y = L [x_f; x_w].
    L : ndarray (n_y, 8 + n_w)
        Measurement selector (eq. 59; the identity when every state is fed back).
    x_w, Phi, Gam : ndarray (n_w,), (n_w, n_w), (n_w, 6)
        Weight-filter state and its ZOH discretisation at the control period (inputs
        [u_f (2), y_f (4)]); n_w = 0 for a controller without filters (LQR).

    Returns
    -------
    u_f : ndarray (2,)
        Fast torque [N m].
    x_w : ndarray (n_w,)
        The filter state for the next period (a new array).
    x_f : ndarray (8,)
        Fast state [q11 − q̄11, q21 − q̄21, δ − δ̄, q̇11, q̇21, δ̇].
    nearest : int
        Index of the grid point nearest θ2 (for the γ in use).
    ok : bool
        False if u_f or the new filter state is not finite.
    """
    return _compiled(M, h, J, ks, Kw_inv, float(theta2), u_bar, q, int(m), delta, q_dot,
                     delta_dot, grid, K, L, x_w, Phi, Gam)
