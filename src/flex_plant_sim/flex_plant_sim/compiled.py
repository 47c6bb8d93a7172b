"""Numba-compiled plant: state derivative, zero-order-hold RK4 step and cheap outputs.

The numpy :class:`~flex_plant_sim.model.ArmModel` stays the reference. :class:`CompiledArm`
copies the model's constant data (mode tables at the tips, the moments ∫ρ, ∫ρx, ∫ρx², ∫ρφ,
∫ρxφ, ∫ρφφᵀ of each link, K_w, D, K_s, J, the payload and hub terms, the rotor friction
coefficients and the constant Jacobian row of β2 = θ1 + θ2 + φ1'(l)·q1) into one flat
float64 vector ``p`` and evaluates the same moment form of M(θ, q) and h(Q, Q̇) as
:meth:`ArmModel._mass_bias` in ``@njit(cache=True, nogil=True, error_model="numpy")``
kernels, with M Q̈ = rhs solved by a dense Cholesky factorisation (M is symmetric positive
definite). The kernels release the GIL, so a real-time loop thread can step the plant
while other Python threads run.

The flat layout of ``p`` (``m`` modes per link, ``n = 2 m``, ``nq = 2 + n``)::

    [m, l, m_p, ρl, ∫ρx, ∫ρx², b, τ_c, α̇_c]          header (9): b, τ_c rotor friction,
                                                     α̇_c its tanh smoothing speed
    φ1(l), φ1'(l), φ2(l), φ2'(l), ∫ρφ2                (m each)
    ∫ρφ1φ1ᵀ, ∫ρφ2φ2ᵀ                                  (m × m each, row-major)
    jβ                                               (nq), the Jacobian row of β2
    M_c                                              (nq × nq), the constant part of M
    K_w, D                                           (n × n each)
    K_s, J, J⁻¹                                      (2 × 2 each)

``M_c`` gathers every constant term of M (so the header's ∫ρx² is informative only): the
link-1 moments, link 2's ∫ρx² jβ jβᵀ, ∫ρxφ2 and ∫ρφ2φ2ᵀ terms, the payload inertia
I_p jω jωᵀ and the hub inertias J_h. The kernels read its upper triangle (M is symmetric).

Compile time without a cache is 10-25 s on a 2-core machine; ``cache=True`` stores the
machine code next to this file (``__pycache__``), a later process loads it in about 0.5 s,
and ``scripts/setup.sh`` warms that cache.
"""

from __future__ import annotations

import math

import numpy as np

from .model import COULOMB_SMOOTHING

try:
    import numba
    from numba import njit
except ImportError as exc:  # numba missing: the module still imports, CompiledArm refuses
    numba = None
    NUMBA_IMPORT_ERROR: Exception | None = exc

    def njit(*args, **kwargs):
        """Stand-in for ``numba.njit`` when numba is not installed (returns the function)."""
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f
else:
    NUMBA_IMPORT_ERROR = None

__all__ = [
    "NUMBA_IMPORT_ERROR",
    "CompiledArm",
    "numba_version",
    "pack_model",
]

_HEADER = 9

#: Decorator of every kernel: compiled once and cached on disk (``cache=True``), run without
#: the GIL (``nogil=True``); ``error_model="numpy"`` lets a float division give inf/NaN
#: instead of raising inside a GIL-free kernel (the kernels divide only by Cholesky pivots
#: already checked > 0), and keeps the machine code free of exception objects so it caches
#: under every optimisation setting.
_kernel = njit(cache=True, nogil=True, error_model="numpy")


def numba_version() -> str | None:
    """Installed numba version, or None when numba cannot be imported."""
    return None if numba is None else numba.__version__


def pack_model(model) -> np.ndarray:
    """Flatten the constant data of an :class:`ArmModel` into the kernels' vector ``p``.

    Only public attributes of the model (its parameters, mode tables, K_w, D, K_s, J) are
    read; the moments use the model's own Gauss-Legendre points and weights, so they equal
    the model's to rounding.

    Parameters
    ----------
    model : ArmModel
        The reference model.

    Returns
    -------
    ndarray (N,)
        float64 vector in the layout given in the module docstring [SI].
    """
    par = model.params
    m, n, nq = model.m, model.n, model.nq
    l, rho = float(par.length), float(par.rho)
    L1, L2 = model.link1, model.link2
    rw1, rw2 = rho * L1.w, rho * L2.w
    rho_l1 = float(np.sum(rw1))
    m1x2 = float(rw2 @ L2.x)  # ∫ρx of link 2 (link 1 has the same quadrature)
    Ix2_1, Ix2_2 = float(rw1 @ L1.x**2), float(rw2 @ L2.x**2)
    Phi1 = np.einsum("g,gj,gk->jk", rw1, L1.phi, L1.phi)
    Phi2 = np.einsum("g,gj,gk->jk", rw2, L2.phi, L2.phi)
    S1 = (rw1 * L1.x) @ L1.phi  # ∫ρ x φ1
    S2 = (rw2 * L2.x) @ L2.phi
    P2 = rw2 @ L2.phi  # ∫ρ φ2
    jb = np.zeros(nq)  # β2 = θ1 + θ2 + φ1'(l)·q1
    jb[:2] = 1.0
    jb[2 : 2 + m] = L1.dphi_l
    jw = jb.copy()  # payload rotation rate adds φ2'(l)·q̇2
    jw[2 + m :] = L2.dphi_l
    e2s2 = np.zeros(nq)
    e2s2[2 + m :] = S2
    Mc = Ix2_2 * np.outer(jb, jb) + np.outer(jb, e2s2) + np.outer(e2s2, jb)
    Mc[2 + m :, 2 + m :] += Phi2
    Mc[0, 0] += Ix2_1
    Mc[0, 2 : 2 + m] += S1
    Mc[2 : 2 + m, 0] += S1
    Mc[2 : 2 + m, 2 : 2 + m] += Phi1
    Mc += par.I_p * np.outer(jw, jw)
    Mc[0, 0] += par.J_h
    Mc += par.J_h * np.outer(jb, jb)
    J = np.asarray(model.J, float)
    parts = [
        [m, l, par.m_p, rho_l1, m1x2, Ix2_2, par.rotor_viscous, par.rotor_coulomb,
         COULOMB_SMOOTHING],
        L1.phi_l, L1.dphi_l, L2.phi_l, L2.dphi_l, P2,
        Phi1.ravel(), Phi2.ravel(),
        jb, Mc.ravel(),
        np.asarray(model.K_w, float).ravel(), np.asarray(model.D, float).ravel(),
        np.asarray(model.K_s, float).ravel(), J.ravel(), np.linalg.inv(J).ravel(),
    ]
    p = np.ascontiguousarray(np.concatenate([np.asarray(a, float).ravel() for a in parts]))
    assert p.size == _HEADER + 5 * m + 2 * m * m + nq + nq * nq + 2 * n * n + 12
    return p


# ---------------------------------------------------------------------------- kernels
# The kernels index the flat vector p directly through integer offsets (array views made
# by slicing and reshaping cost about as much as the arithmetic at this size).
@_kernel
def _offsets(p):
    """(m, o_φ1l, o_φ1'l, o_φ2l, o_φ2'l, o_P2, o_Φ1, o_Φ2, o_jβ, o_Mc, o_Kw, o_D, o_Ks,
    o_J, o_J⁻¹): the start of each block of ``p``."""
    m = int(p[0])
    n = 2 * m
    nq = 2 + n
    o_phi1 = _HEADER
    o_dphi1 = o_phi1 + m
    o_phi2 = o_dphi1 + m
    o_dphi2 = o_phi2 + m
    o_P2 = o_dphi2 + m
    o_Phi1 = o_P2 + m
    o_Phi2 = o_Phi1 + m * m
    o_jb = o_Phi2 + m * m
    o_Mc = o_jb + nq
    o_Kw = o_Mc + nq * nq
    o_D = o_Kw + n * n
    o_Ks = o_D + n * n
    o_J = o_Ks + 4
    o_Ji = o_J + 4
    return (m, o_phi1, o_dphi1, o_phi2, o_dphi2, o_P2, o_Phi1, o_Phi2, o_jb, o_Mc, o_Kw,
            o_D, o_Ks, o_J, o_Ji)


@_kernel
def _workspace(p):
    """Scratch arrays of one derivative evaluation: M (nq, nq), h (nq), rows (8, nq)."""
    nq = 2 + 2 * int(p[0])
    return np.empty((nq, nq)), np.empty(nq), np.empty((8, nq))


@_kernel
def _mass_bias(p, x, M, h, rows, with_bias):
    """Moment-form M(θ, q) into ``M`` and, if ``with_bias``, h(Q, Q̇) into ``h``.

    ``rows`` holds B (rows 0-1), C̄ (2-3), A2(l) (4-5), ∫ρφ1φ1ᵀ q1 (6) and ∫ρφ2φ2ᵀ q2 (7).
    The formulas are those of :meth:`ArmModel._mass_bias` written out element by element:
    B = R(γ)ᵀ A1(l) is link 1's tip velocity map in link 2's frame, C̄ = ∫ρ C(x) dx and
    A2(l) = B + C(l) the payload's.
    """
    (m, o_phi1, o_dphi1, o_phi2, _, o_P2, o_Phi1, o_Phi2, o_jb, o_Mc,
     _, _, _, _, _) = _offsets(p)
    l, m_p, rho_l, m1x = p[1], p[2], p[3], p[4]
    nq = 2 + 2 * m
    v1l = 0.0
    v2l = 0.0
    gam = x[1]
    P2q = 0.0
    for j in range(m):
        v1l += p[o_phi1 + j] * x[2 + j]
        v2l += p[o_phi2 + j] * x[2 + m + j]
        gam += p[o_dphi1 + j] * x[2 + j]
        P2q += p[o_P2 + j] * x[2 + m + j]
    c = math.cos(gam)
    s = math.sin(gam)
    q1q = 0.0  # q1ᵀ Φ1 q1
    q2q = 0.0  # q2ᵀ Φ2 q2
    for j in range(m):
        a = 0.0
        b = 0.0
        for k in range(m):
            a += p[o_Phi1 + j * m + k] * x[2 + k]
            b += p[o_Phi2 + j * m + k] * x[2 + m + k]
        rows[6, j] = a
        rows[7, j] = b
        q1q += x[2 + j] * a
        q2q += x[2 + m + j] * b
    # A1(l): row 0 = [−v1(l), 0, 0.., 0..], row 1 = [l, 0, φ1(l), 0..].
    for i in range(nq):
        jbi = p[o_jb + i]
        a0 = 0.0
        a1 = 0.0
        extra_c = 0.0
        extra_l = 0.0
        if i == 0:
            a0 = -v1l
            a1 = l
        elif i < 2 + m:
            if i >= 2:
                a1 = p[o_phi1 + i - 2]
        else:
            extra_c = p[o_P2 + i - 2 - m]
            extra_l = p[o_phi2 + i - 2 - m]
        rows[0, i] = c * a0 + s * a1
        rows[1, i] = -s * a0 + c * a1
        rows[2, i] = -P2q * jbi
        rows[3, i] = m1x * jbi + extra_c
        rows[4, i] = rows[0, i] - v2l * jbi
        rows[5, i] = rows[1, i] + l * jbi + extra_l
    for i in range(nq):
        b0 = rows[0, i]
        b1 = rows[1, i]
        c0 = rows[2, i]
        c1 = rows[3, i]
        d0 = rows[4, i]
        d1 = rows[5, i]
        jbi = q2q * p[o_jb + i]
        for j in range(i, nq):
            v = (
                p[o_Mc + i * nq + j]
                + jbi * p[o_jb + j]
                + rho_l * (b0 * rows[0, j] + b1 * rows[1, j])
                + (b0 * rows[2, j] + b1 * rows[3, j])
                + (c0 * rows[0, j] + c1 * rows[1, j])
                + m_p * (d0 * rows[4, j] + d1 * rows[5, j])
            )
            M[i, j] = v
            M[j, i] = v
    M[0, 0] += q1q
    if not with_bias:
        return
    half = nq + 2
    th1d = x[half]
    bd = 0.0  # β̇2
    f1 = 0.0  # (Φ1 q1)·q̇1
    f2 = 0.0  # (Φ2 q2)·q̇2
    pq1 = 0.0  # φ1(l)·q̇1
    pq2 = 0.0  # φ2(l)·q̇2
    P2qd = 0.0  # ∫ρφ2 · q̇2
    for i in range(nq):
        bd += p[o_jb + i] * x[half + i]
    for j in range(m):
        qd1 = x[half + 2 + j]
        qd2 = x[half + 2 + m + j]
        f1 += rows[6, j] * qd1
        f2 += rows[7, j] * qd2
        pq1 += p[o_phi1 + j] * qd1
        pq2 += p[o_phi2 + j] * qd2
        P2qd += p[o_P2 + j] * qd2
    w2 = th1d * th1d
    b2 = bd * bd
    b1l0 = -w2 * l - 2.0 * th1d * pq1
    b1l1 = -w2 * v1l
    bt0 = c * b1l0 + s * b1l1  # link-1 tip bias acceleration in link 2's frame
    bt1 = -s * b1l0 + c * b1l1
    db0 = -b2 * m1x - 2.0 * bd * P2qd
    db1 = -b2 * P2q
    dl0 = -b2 * l - 2.0 * bd * pq2
    dl1 = -b2 * v2l
    g0 = rho_l * bt0 + db0
    g1 = rho_l * bt1 + db1
    e0 = m_p * (bt0 + dl0)
    e1 = m_p * (bt1 + dl1)
    cj = 2.0 * bd * f2
    for i in range(nq):
        h[i] = (
            rows[0, i] * g0 + rows[1, i] * g1
            + rows[2, i] * bt0 + rows[3, i] * bt1
            + rows[4, i] * e0 + rows[5, i] * e1
            + cj * p[o_jb + i]
        )
    h[0] += 2.0 * th1d * f1
    for j in range(m):
        h[2 + j] -= w2 * rows[6, j]
        h[2 + m + j] -= b2 * rows[7, j]


@_kernel
def _cholesky_solve(M, b):
    """Solve M z = b in place (z in ``b``) by Cholesky; M is overwritten by its factor.

    A matrix that is not numerically positive definite (or holds NaN) gives z = NaN, which
    the simulator reports as a non-finite state.
    """
    n = M.shape[0]
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > 0.0:
            for i in range(n):
                b[i] = np.nan
            return
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v -= M[i, k] * M[j, k]
            M[i, j] = v / d
    for i in range(n):  # L y = b
        v = b[i]
        for k in range(i):
            v -= M[i, k] * b[k]
        b[i] = v / M[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ z = y
        v = b[i]
        for k in range(i + 1, n):
            v -= M[k, i] * b[k]
        b[i] = v / M[i, i]


@_kernel
def _accel_into(p, x, u, out, M, h, rows):
    """ẋ of the state ``x`` under the motor torque ``u`` into ``out`` (as ArmModel.accel)."""
    (m, _, _, _, _, _, _, _, _, _, o_Kw, o_D, o_Ks, _, o_Ji) = _offsets(p)
    n = 2 * m
    nq = 2 + n
    half = nq + 2
    _mass_bias(p, x, M, h, rows, True)
    d0 = x[nq] - x[0]
    d1 = x[nq + 1] - x[1]
    ts0 = p[o_Ks] * d0 + p[o_Ks + 1] * d1  # τ_s = K_s δ
    ts1 = p[o_Ks + 2] * d0 + p[o_Ks + 3] * d1
    rhs = h  # h's storage becomes rhs = −h + [τ_s ; −K_w q − D q̇]
    rhs[0] = ts0 - h[0]
    rhs[1] = ts1 - h[1]
    for i in range(n):
        v = 0.0
        for k in range(n):
            v += p[o_Kw + i * n + k] * x[2 + k] + p[o_D + i * n + k] * x[half + 2 + k]
        rhs[2 + i] = -h[2 + i] - v
    _cholesky_solve(M, rhs)
    for i in range(half):
        out[i] = x[half + i]
    for i in range(nq):
        out[half + i] = rhs[i]
    r0 = u[0] - ts0
    r1 = u[1] - ts1
    b, tc = p[6], p[7]
    if b != 0.0 or tc != 0.0:  # rotor friction τ_f = b α̇ + τ_c tanh(α̇ / α̇_c)
        ad0 = x[half + nq]
        ad1 = x[half + nq + 1]
        r0 -= b * ad0 + tc * math.tanh(ad0 / p[8])
        r1 -= b * ad1 + tc * math.tanh(ad1 / p[8])
    out[half + nq] = p[o_Ji] * r0 + p[o_Ji + 1] * r1
    out[half + nq + 1] = p[o_Ji + 2] * r0 + p[o_Ji + 3] * r1


@_kernel
def accel(p, x, u):
    """State derivative ẋ (nx,) for the state ``x`` and motor torque ``u`` (2,) [N m]."""
    M, h, rows = _workspace(p)
    out = np.empty(x.size)
    _accel_into(p, x, u, out, M, h, rows)
    return out


@_kernel
def zoh_rk4(p, x0, u, h, substeps):
    """``substeps`` classical RK4 steps of size ``h`` [s] from ``x0`` with ``u`` held.

    The RK4 combinations are written in the same order as :func:`flex_plant_sim.sim.rk4_step`
    so that, derivative rounding aside, both backends do the same arithmetic.
    """
    nx = x0.size
    M, hv, rows = _workspace(p)
    x = x0.copy()
    xt = np.empty(nx)
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        _accel_into(p, x, u, k1, M, hv, rows)
        for i in range(nx):
            xt[i] = x[i] + hh * k1[i]
        _accel_into(p, xt, u, k2, M, hv, rows)
        for i in range(nx):
            xt[i] = x[i] + hh * k2[i]
        _accel_into(p, xt, u, k3, M, hv, rows)
        for i in range(nx):
            xt[i] = x[i] + h * k3[i]
        _accel_into(p, xt, u, k4, M, hv, rows)
        for i in range(nx):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return x


@_kernel
def mass_bias(p, x):
    """M(θ, q) (nq, nq) [SI] and h(Q, Q̇) (nq,) [N m] of the state ``x``."""
    M, h, rows = _workspace(p)
    _mass_bias(p, x, M, h, rows, True)
    return M, h


@_kernel
def energy(p, x):
    """Total energy T + V [J] of the state ``x``."""
    (m, _, _, _, _, _, _, _, _, _, o_Kw, _, o_Ks, o_J, _) = _offsets(p)
    n = 2 * m
    nq = 2 + n
    half = nq + 2
    M, h, rows = _workspace(p)
    _mass_bias(p, x, M, h, rows, False)
    T = 0.0
    for i in range(nq):
        v = 0.0
        for j in range(nq):
            v += M[i, j] * x[half + j]
        T += x[half + i] * v
    for i in range(2):
        for j in range(2):
            T += x[half + nq + i] * p[o_J + 2 * i + j] * x[half + nq + j]
    V = 0.0
    for i in range(n):
        for j in range(n):
            V += x[2 + i] * p[o_Kw + i * n + j] * x[2 + j]
    for i in range(2):
        for j in range(2):
            V += (x[nq + i] - x[i]) * p[o_Ks + 2 * i + j] * (x[nq + j] - x[j])
    return 0.5 * T + 0.5 * V


@_kernel
def tip_deflections(p, x):
    """Link tip deflections [v1(l), v2(l)] [m] of the state ``x``."""
    m = int(p[0])
    o = _HEADER
    out = np.zeros(2)
    for j in range(m):
        out[0] += p[o + j] * x[2 + j]
        out[1] += p[o + 2 * m + j] * x[2 + m + j]
    return out


@_kernel
def link1_tip_position(p, x):
    """Link 1 tip (elbow) position [m] in the base frame of the state ``x``."""
    m = int(p[0])
    l = p[1]
    v1l = 0.0
    for j in range(m):
        v1l += p[_HEADER + j] * x[2 + j]
    c1, s1 = math.cos(x[0]), math.sin(x[0])
    out = np.empty(2)
    out[0] = c1 * l - s1 * v1l
    out[1] = s1 * l + c1 * v1l
    return out


@_kernel
def tip_position(p, x):
    """End-effector (payload) position [m] in the base frame of the state ``x``."""
    m = int(p[0])
    l = p[1]
    o = _HEADER
    v1l = 0.0
    v2l = 0.0
    b2 = x[0] + x[1]
    for j in range(m):
        v1l += p[o + j] * x[2 + j]
        b2 += p[o + m + j] * x[2 + j]
        v2l += p[o + 2 * m + j] * x[2 + m + j]
    c1, s1 = math.cos(x[0]), math.sin(x[0])
    c2, s2 = math.cos(b2), math.sin(b2)
    out = np.empty(2)
    out[0] = c1 * l - s1 * v1l + c2 * l - s2 * v2l
    out[1] = s1 * l + c1 * v1l + s2 * l + c2 * v2l
    return out


@_kernel
def all_finite(x):
    """True if every element of ``x`` is finite (no inf, no NaN)."""
    for v in x:
        if not math.isfinite(v):
            return False
    return True


# ---------------------------------------------------------------------------- slow/fast split
@_kernel
def _solve_general(A, b):
    """Solve A z = b in place (z in ``b``) by Gaussian elimination with partial pivoting;
    A is overwritten. A singular A gives NaN."""
    n = A.shape[0]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if A[piv, c] == 0.0:
            for i in range(n):
                b[i] = np.nan
            return
        if piv != c:
            for k in range(n):
                A[c, k], A[piv, k] = A[piv, k], A[c, k]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n):
                A[r, k] -= f * A[c, k]
            b[r] -= f * b[c]
    for i in range(n - 1, -1, -1):
        v = b[i]
        for k in range(i + 1, n):
            v -= A[i, k] * b[k]
        b[i] = v / A[i, i]


@_kernel
def _rigid_state(p, theta, theta_dot):
    """The state with the given θ, θ̇ and every q, q̇, α, α̇ zero."""
    m = int(p[0])
    n = 2 * m
    x = np.zeros(2 * (4 + n))
    x[0], x[1] = theta[0], theta[1]
    x[4 + n], x[5 + n] = theta_dot[0], theta_dot[1]
    return x


@_kernel
def slow_terms(p, theta, theta_dot):
    """Slow inertia M11(θ̄, 0) + J (2, 2) [kg m²] and f1(θ̄, θ̄̇) (2,) [N m]."""
    (m, _, _, _, _, _, _, _, _, _, _, _, _, o_J, _) = _offsets(p)
    M, h, rows = _workspace(p)
    _mass_bias(p, _rigid_state(p, theta, theta_dot), M, h, rows, True)
    Ms = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            Ms[i, j] = M[min(i, j), max(i, j)] + p[o_J + 2 * i + j]
    return Ms, h[:2].copy()


@_kernel
def manifold(p, theta, theta_dot, u_bar):
    """Quasi-steady q̄ (n,) and δ̄ (2,) [rad] (singular.SingularPerturbation.manifold)."""
    (m, _, _, _, _, _, _, _, _, _, o_Kw, _, o_Ks, _, o_Ji) = _offsets(p)
    n = 2 * m
    nq = 2 + n
    M, h, rows = _workspace(p)
    _mass_bias(p, _rigid_state(p, theta, theta_dot), M, h, rows, True)
    for i in range(nq):  # the kernels fill the upper triangle: symmetrise
        for j in range(i):
            M[i, j] = M[j, i]
    H = np.empty((nq, nq))  # H = M⁻¹, column by column
    for c in range(nq):
        Mc = M.copy()
        e = np.zeros(nq)
        e[c] = 1.0
        _cholesky_solve(Mc, e)
        for r in range(nq):
            H[r, c] = e[r]
    # H22 z1 − H21 z3 = −H21 h1 − H22 h2 ;  −H12 z1 + (H11 + J⁻¹) z3 = J⁻¹ū + H11 h1 + H12 h2
    A = np.empty((nq, nq))
    b = np.zeros(nq)
    for i in range(n):
        for j in range(n):
            A[i, j] = H[2 + i, 2 + j]
        for j in range(2):
            A[i, n + j] = -H[2 + i, j]
        for k in range(2):
            b[i] -= H[2 + i, k] * h[k]
        for k in range(n):
            b[i] -= H[2 + i, 2 + k] * h[2 + k]
    for i in range(2):
        for j in range(n):
            A[n + i, j] = -H[i, 2 + j]
        for j in range(2):
            A[n + i, n + j] = H[i, j] + p[o_Ji + 2 * i + j]
        v = 0.0
        for k in range(2):
            v += p[o_Ji + 2 * i + k] * u_bar[k] + H[i, k] * h[k]
        for k in range(n):
            v += H[i, 2 + k] * h[2 + k]
        b[n + i] = v
    _solve_general(A, b)
    Kw = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Kw[i, j] = p[o_Kw + n * i + j]
    q_bar = b[:n].copy()
    _solve_general(Kw, q_bar)
    Ks = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            Ks[i, j] = p[o_Ks + 2 * i + j]
    delta_bar = b[n:].copy()
    _solve_general(Ks, delta_bar)
    return q_bar, delta_bar


@_kernel
def rigid_mass_bias_rows(p, theta, theta_dot):
    """M (N, nq, nq) and h (N, nq) at the rigid states of N rows of θ, θ̇ (N, 2) (q, α and
    their rates zero), as :func:`mass_bias` row by row."""
    n_rows = theta.shape[0]
    nq = 2 + 2 * int(p[0])
    Ms = np.empty((n_rows, nq, nq))
    hs = np.empty((n_rows, nq))
    M, h, rows = _workspace(p)
    for r in range(n_rows):
        _mass_bias(p, _rigid_state(p, theta[r], theta_dot[r]), M, h, rows, True)
        for i in range(nq):
            hs[r, i] = h[i]
            for j in range(nq):
                Ms[r, i, j] = M[i, j]
    return Ms, hs


_KERNELS = (accel, zoh_rk4, mass_bias, energy, tip_deflections, link1_tip_position,
            tip_position, all_finite, slow_terms, manifold, rigid_mass_bias_rows)


# ---------------------------------------------------------------------------- wrapper
class CompiledArm:
    """The compiled plant of one :class:`ArmModel` (numba kernels on its packed data).

    Parameters
    ----------
    model : ArmModel
        The reference model; its constant data are copied (see :func:`pack_model`).

    Raises
    ------
    ImportError
        If numba cannot be imported.

    Attributes
    ----------
    p : ndarray
        Packed constant data (layout in the module docstring).
    nx : int
        State size.

    Notes
    -----
    Every method takes a state ``x`` in the layout of :func:`~flex_plant_sim.types.
    state_slices` and equals the :class:`ArmModel` method of the same name to rounding:
    M, h and the outputs to ~1e-15 relative, ẋ to ~1e-12 (LU there, Cholesky here, on
    cond(M) up to ~5e5 with 4 modes). The kernels run without the GIL.
    """

    def __init__(self, model):
        if NUMBA_IMPORT_ERROR is not None:
            raise ImportError(f"numba is not available ({NUMBA_IMPORT_ERROR})")
        self.model = model
        self.nx = model.nx
        self.p = pack_model(model)

    def _x(self, x):
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.nx,):
            raise ValueError(f"x: expected shape ({self.nx},), got {x.shape}")
        return x

    def accel(self, x, u) -> np.ndarray:
        """State derivative ẋ (nx,) under the motor torque ``u`` [N m] (2,)."""
        return accel(self.p, self._x(x), np.ascontiguousarray(u, dtype=np.float64))

    def step(self, x, u, h: float, substeps: int) -> np.ndarray:
        """``substeps`` RK4 steps of ``h`` [s] from ``x`` with ``u`` [N m] held; a new array."""
        u = np.ascontiguousarray(u, dtype=np.float64)
        return zoh_rk4(self.p, self._x(x), u, float(h), int(substeps))

    @staticmethod
    def all_finite(x) -> bool:
        """True if every element of the float64 array ``x`` is finite."""
        return all_finite(x)

    def mass_bias(self, x) -> tuple[np.ndarray, np.ndarray]:
        """M(θ, q) (nq, nq) [SI] and h(Q, Q̇) (nq,) [N m] at the state ``x``."""
        return mass_bias(self.p, self._x(x))

    def energy(self, x) -> float:
        """Total energy T + V [J]."""
        return float(energy(self.p, self._x(x)))

    def slow_terms(self, theta, theta_dot) -> tuple[np.ndarray, np.ndarray]:
        """Slow inertia M11(θ̄, 0) + J [kg m²] and f1(θ̄, θ̄̇) [N m] (singular model)."""
        return slow_terms(self.p, np.ascontiguousarray(theta, dtype=np.float64),
                          np.ascontiguousarray(theta_dot, dtype=np.float64))

    def manifold(self, theta, theta_dot, u_bar) -> tuple[np.ndarray, np.ndarray]:
        """Quasi-steady q̄ and δ̄ [rad] of the singular perturbation split."""
        return manifold(self.p, np.ascontiguousarray(theta, dtype=np.float64),
                        np.ascontiguousarray(theta_dot, dtype=np.float64),
                        np.ascontiguousarray(u_bar, dtype=np.float64))

    def rigid_mass_bias_rows(self, theta, theta_dot) -> tuple[np.ndarray, np.ndarray]:
        """M (N, nq, nq) and h (N, nq) at the rigid states of the rows of θ, θ̇ (N, 2)."""
        return rigid_mass_bias_rows(self.p, np.ascontiguousarray(theta, dtype=np.float64),
                                    np.ascontiguousarray(theta_dot, dtype=np.float64))

    def tip_deflections(self, x) -> np.ndarray:
        """Link tip deflections v_i(l) [m], shape (2,)."""
        return tip_deflections(self.p, self._x(x))

    def link1_tip_position(self, x) -> np.ndarray:
        """Link 1 tip (elbow) position in the base frame [m], shape (2,)."""
        return link1_tip_position(self.p, self._x(x))

    def tip_position(self, x) -> np.ndarray:
        """End-effector (payload) position in the base frame [m], shape (2,)."""
        return tip_position(self.p, self._x(x))

    @staticmethod
    def cache_stats() -> dict[str, tuple[int, int]]:
        """Per kernel (cache hits, cache misses) of numba's on-disk cache in this process."""
        out = {}
        for k in _KERNELS:
            st = k.stats
            out[k.__name__] = (sum(st.cache_hits.values()), sum(st.cache_misses.values()))
        return out
