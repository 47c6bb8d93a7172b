"""Linearisation of the arm at rest and its natural frequencies."""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh

from .model import ArmModel

__all__ = ["linearise_at_rest", "natural_frequencies"]


def linearise_at_rest(model: ArmModel, theta2: float = 0.0, locked_rotors: bool = False):
    """Mass and stiffness matrices of the arm linearised about rest at θ = [0, θ2], q = 0.

    At rest the Coriolis terms (quadratic in the rates) vanish to first order, so the
    linear model is M₀ ẍ + K x = B u with coordinates ``[θ, q, α]`` (or ``[θ, q]`` with the
    rotors locked at α = 0).

    Returns
    -------
    M, K : ndarray
        Symmetric mass [SI] and stiffness matrices.
    """
    nq, n = model.nq, model.n
    M0 = model.mass_matrix(np.array([0.0, theta2]), np.zeros(n))
    Ks = model.K_s
    K = np.zeros((nq + 2, nq + 2))
    K[:2, :2] = Ks
    K[2:nq, 2:nq] = model.K_w
    K[:2, nq:] = -Ks
    K[nq:, :2] = -Ks
    K[nq:, nq:] = Ks
    M = np.zeros_like(K)
    M[:nq, :nq] = M0
    M[nq:, nq:] = model.J
    if locked_rotors:
        return M[:nq, :nq], K[:nq, :nq]
    return M, K


def natural_frequencies(
    model: ArmModel, theta2: float = 0.0, locked_rotors: bool = False
) -> np.ndarray:
    """Natural frequencies [rad/s] of the arm linearised at rest, ascending, zeros included.

    Eigenvalues of the pencil (K, M); round-off negatives are clipped to zero.
    """
    M, K = linearise_at_rest(model, theta2, locked_rotors)
    lam = eigh(K, M, eigvals_only=True)
    scale = max(abs(lam).max(), 1.0)
    lam = np.where(lam < 1e-9 * scale, 0.0, lam)
    return np.sqrt(np.sort(lam))
