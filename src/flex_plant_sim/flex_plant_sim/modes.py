"""Clamped-mass assumed-mode shapes of an Euler-Bernoulli link.

A link is clamped at its hub (v(0) = v'(0) = 0) and carries a rigid tip load of mass
``M_t`` [kg] and rotary inertia ``J_t`` [kg m^2]. With ω² = EI β⁴ / ρ the shapes are

    φ(x) = A (cosh βx − cos βx) + B (sinh βx − sin βx)

and the tip conditions EI φ''(l) = ω² J_t φ'(l), EI φ'''(l) = −ω² M_t φ(l) give a 2×2
frequency determinant in β. Each shape is normalised to unit modal mass *including the
tip load*, ∫ρφ² dx + M_t φ(l)² + J_t φ'(l)² = 1, and signed so that φ(l) > 0. With that
normalisation the shapes are mass-orthonormal and EI∫φ_j''φ_k'' dx = ω_j² δ_jk.
(Written by hand: no kept library provides beam eigenfunctions with tip loads.)
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.optimize import brentq

__all__ = ["ModeSet", "clamped_mass_modes"]


@dataclasses.dataclass(frozen=True)
class ModeSet:
    """Mode shapes of one link evaluated where the model needs them.

    Attributes
    ----------
    beta : ndarray (m,)
        Wavenumbers β_j [1/m].
    omega : ndarray (m,)
        Clamped-mass natural frequencies ω_j [rad/s].
    x : ndarray (g,)
        Gauss-Legendre points along the link [m].
    w : ndarray (g,)
        Quadrature weights [m].
    phi, dphi, ddphi : ndarray (g, m)
        φ_j, φ_j' [1/m] and φ_j'' [1/m²] at the points (φ is in m per unit q).
    phi_l, dphi_l : ndarray (m,)
        φ_j(l) and φ_j'(l) at the tip.
    coeffs : ndarray (m, 2)
        The normalised coefficients (A_j, B_j) of each shape
        φ_j(x) = A_j (cosh β_j x − cos β_j x) + B_j (sinh β_j x − sin β_j x).
    ddphi_0 : ndarray (m,)
        Root curvature per unit q, φ_j''(0) = 2 A_j β_j² [1/m²] (a strain gauge at the hub
        reads the bending strain h φ''(0)·q, h the half-thickness).
    """

    beta: np.ndarray
    omega: np.ndarray
    x: np.ndarray
    w: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    phi_l: np.ndarray
    dphi_l: np.ndarray
    coeffs: np.ndarray
    ddphi_0: np.ndarray

    def shapes_at(self, x) -> np.ndarray:
        """φ_j, φ_j', φ_j'' at the points ``x`` [m] along the link, shape (3, len(x), m)
        [m, 1, 1/m per unit q]."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        out = np.empty((3, x.size, self.beta.size))
        for j, bj in enumerate(self.beta):
            out[:, :, j] = np.einsum("k,dkg->dg", self.coeffs[j], _basis(bj, x)[:3])
        return out


def _basis(beta, x):
    """Return the clamped basis functions and derivatives, shape (4 derivs, 2, len(x))."""
    bx = np.multiply.outer(beta, x) if np.ndim(beta) else beta * np.asarray(x)
    ch, sh, c, s = np.cosh(bx), np.sinh(bx), np.cos(bx), np.sin(bx)
    return np.array(
        [
            [ch - c, sh - s],
            [beta * (sh + s), beta * (ch - c)],
            [beta**2 * (ch + c), beta**2 * (sh + s)],
            [beta**3 * (sh - s), beta**3 * (ch + c)],
        ]
    )


def _tip_matrix(bl, length, rho, M_t, J_t):
    """Frequency matrix at β l = bl, scaled by 1/cosh(bl) to stay O(1)."""
    b = bl / length
    ch, sh, c, s = np.cosh(bl), np.sinh(bl), np.cos(bl), np.sin(bl)
    jt = b**3 * J_t / rho
    mt = b * M_t / rho
    row1 = [(ch + c) - jt * (sh + s), (sh + s) - jt * (ch - c)]
    row2 = [(sh - s) + mt * (ch - c), (ch + c) + mt * (sh - s)]
    return np.array([row1, row2]) / ch


def _det(bl, length, rho, M_t, J_t):
    """det of :func:`_tip_matrix` at a scalar β l (the same operations on scalars, without
    building the array: brentq calls it ~15 times per root)."""
    b = bl / length
    ch, sh, c, s = np.cosh(bl), np.sinh(bl), np.cos(bl), np.sin(bl)
    jt = b**3 * J_t / rho
    mt = b * M_t / rho
    m00, m01 = ((ch + c) - jt * (sh + s)) / ch, ((sh + s) - jt * (ch - c)) / ch
    m10, m11 = ((sh - s) + mt * (ch - c)) / ch, ((ch + c) + mt * (sh - s)) / ch
    return m00 * m11 - m01 * m10


@functools.lru_cache(maxsize=8)
def _gauss(n: int):
    """Gauss-Legendre points and weights on [-1, 1] (read-only; one computation per n)."""
    xg, wg = np.polynomial.legendre.leggauss(n)
    xg.flags.writeable = wg.flags.writeable = False
    return xg, wg


def clamped_mass_modes(
    n_modes: int,
    rho: float,
    EI: float,
    length: float,
    M_t: float = 0.0,
    J_t: float = 0.0,
    n_gauss: int = 24,
) -> ModeSet:
    """Compute the first ``n_modes`` clamped-mass mode shapes of a link.

    The sets are kept (least recently used, 64 of them) under their arguments: a study
    builds the same links many times. Their arrays are read-only for that reason.

    Parameters
    ----------
    n_modes : int
        Number of shapes (1..8).
    rho : float
        Mass per unit length [kg/m].
    EI : float
        Flexural rigidity [N m²].
    length : float
        Link length l [m].
    M_t, J_t : float
        Tip mass [kg] and tip rotary inertia about the tip [kg m²].
    n_gauss : int
        Gauss-Legendre points used for the model's integrals along the link.

    Returns
    -------
    ModeSet
        Shapes normalised to unit modal mass including the tip load, φ(l) > 0.
    """
    if not 1 <= n_modes <= 8:
        raise ValueError(f"n_modes: expected 1..8, got {n_modes}")
    return _modes(int(n_modes), float(rho), float(EI), float(length), float(M_t), float(J_t),
                  int(n_gauss))


@functools.lru_cache(maxsize=64)
def _modes(n_modes, rho, EI, length, M_t, J_t, n_gauss) -> ModeSet:
    # Bracket the roots of the determinant in β l on a fine grid, then refine each.
    grid = np.linspace(1e-3, (n_modes + 1.5) * np.pi, 4000 * (n_modes + 2))
    m = _tip_matrix(grid, length, rho, M_t, J_t)  # (2, 2, grid): vectorised over the grid
    vals = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    # The first n_modes brackets (a zero or a sign change), found at once on the grid.
    brackets = np.flatnonzero((vals[:-1] == 0.0) | (vals[:-1] * vals[1:] < 0.0))[:n_modes]
    roots = [brentq(_det, grid[i], grid[i + 1], args=(length, rho, M_t, J_t), xtol=1e-14)
             for i in brackets]
    if len(roots) < n_modes:
        raise RuntimeError(f"found only {len(roots)} of {n_modes} clamped-mass roots")
    bl = np.array(roots)
    beta = bl / length
    omega = beta**2 * np.sqrt(EI / rho)

    xg, wg = _gauss(n_gauss)
    x = 0.5 * length * (xg + 1.0)
    w = 0.5 * length * wg

    shapes = np.empty((3, n_gauss, n_modes))
    tip = np.empty((2, n_modes))
    coeffs = np.empty((n_modes, 2))
    for j, (bj, blj) in enumerate(zip(beta, bl, strict=False)):
        m = _tip_matrix(blj, length, rho, M_t, J_t)
        # Null vector of the 2x2 frequency matrix: take the row with the larger norm.
        r = m[0] if np.linalg.norm(m[0]) >= np.linalg.norm(m[1]) else m[1]
        ab = np.array([r[1], -r[0]])
        basis = _basis(bj, x)  # (4, 2, g)
        basis_l = _basis(bj, np.array([length]))[:, :, 0]  # (4, 2)
        vals_x = np.einsum("k,dkg->dg", ab, basis)
        vals_l = basis_l @ ab
        mass = rho * np.sum(w * vals_x[0] ** 2) + M_t * vals_l[0] ** 2 + J_t * vals_l[1] ** 2
        scale = np.sign(vals_l[0]) / np.sqrt(mass)
        shapes[:, :, j] = scale * vals_x[:3]
        tip[:, j] = scale * vals_l[:2]
        coeffs[j] = scale * ab
    ddphi_0 = 2.0 * coeffs[:, 0] * beta**2  # the basis' second derivatives at 0: 2β², 0
    for arr in (beta, omega, x, w, shapes, tip, coeffs, ddphi_0):
        arr.flags.writeable = False
    return ModeSet(
        beta=beta,
        omega=omega,
        x=x,
        w=w,
        phi=shapes[0],
        dphi=shapes[1],
        ddphi=shapes[2],
        phi_l=tip[0],
        dphi_l=tip[1],
        coeffs=coeffs,
        ddphi_0=ddphi_0,
    )
