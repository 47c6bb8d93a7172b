"""Fast-subsystem designs of the arm: H∞ (SNHC) and LQR (SCLC), scheduled over θ̄2.

The design model is the fast model of :mod:`flex_plant_sim.singular` with one mode per link
(x_f = [z1 (2), z3 (2), ż1 (2), ż3 (2)], physical time), frozen at θ̄ = [0, θ̄2]: the fast
matrices depend on θ̄2 only (H(θ̄, 0) does not depend on θ̄1). The H∞ generalised plant
(paper eq. 49) is

    ẋ_f = A_f x_f + B_w w + B_f u_f,   y = [z1; z3],   z = [W_t u_f ; W_s y],

with B_w = [0; f_w · A21]: the disturbance is the perturbation of the acceleration-row
entries of A_f by the fraction f_w (1 % in the paper's eq. 42) acting on the positions.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.singular import SingularPerturbation

from . import synthesis as sy

__all__ = [
    "FastDesign",
    "GainSchedule",
    "HinfWeights",
    "LQRWeights",
    "design_hinf",
    "design_lqr",
    "design_model",
]

N_DESIGN = 4  # fast positions of the design model: z1 (2 link modes), z3 (2 joints)


@dataclasses.dataclass(frozen=True)
class HinfWeights:
    """Weights of the H∞ fast design.

    W_t(s) = wt_gain s² / (s + wt_corner)² on each control channel,
    W_s(s) = ws_gain / (s + ws_pole) on each fast output, B_w = bw_fraction · [0; A21],
    and (our extension, 0 in the paper's set) ``rate_weight`` · ż appended to z.
    """

    wt_gain: float = 25.0
    wt_corner: float = 10.0  # [rad/s]
    ws_gain: float = 5.0  # [1/s]
    ws_pole: float = 0.01  # [rad/s]
    bw_fraction: float = 0.01
    rate_weight: float = 0.0  # [s] static weight on ż in z (our extension; 0 = the paper's)
    name: str = "paper"

    @classmethod
    def paper(cls) -> HinfWeights:
        """The paper's weights (Section III.2)."""
        return cls()

    @classmethod
    def tuned(cls) -> HinfWeights:
        """Our tuned weights (evidence: README "Parameter sets" and the closing note).

        The paper's W_t weights control 25x at and above 10 rad/s, where every flexible mode
        of this arm lies (13.6 to 918 rad/s): γ_opt = 1.5e3-3.1e3 (no admissible γ for
        θ̄2 < 0.4 rad) and the fast modes stay undamped
        (ζ ≈ 3e-8). Here: W_t = s²/(s + 100)² (control cheap below 100 rad/s, weighted 1
        beyond, so the loop keeps out of the 1 kHz sampler's reach), W_s = 1000/(s + 100)
        (deflections weighted 10 up to 100 rad/s), and a static weight 1 s on the rates ż:
        without it the optimum is set by the static deflection floor (two torques cannot
        cancel a constant disturbance in four coordinates) and leaves the modes with
        ζ ≈ 1e-4, which the sampled loop on the 2-mode plant does not survive. Result:
        γ = 60-176 over θ̄2 (176 at 0), min ζ 0.091, sampled-loop spectral radius 0.9995.
        """
        return cls(wt_gain=1.0, wt_corner=100.0, ws_gain=1000.0, ws_pole=100.0,
                   bw_fraction=0.01, rate_weight=1.0, name="tuned")

    def wt(self):
        """State-space realisation of W_t (SISO)."""
        c = self.wt_corner
        return sy.tf_to_ss_siso([self.wt_gain, 0.0, 0.0], [1.0, 2.0 * c, c * c])

    def ws(self):
        """State-space realisation of W_s (SISO)."""
        return sy.tf_to_ss_siso([self.ws_gain], [1.0, self.ws_pole])


@dataclasses.dataclass(frozen=True)
class LQRWeights:
    """LQR weights of the SCLC fast design: Q = diag(q_pos I4, q_vel I4), R = r I2.

    Chosen by us (the paper gives no numbers) with the linearised sampled-data loop of
    :func:`flex_msgs_util.closed_loop.loop_spectral_radius` on the 2-mode plant: with
    q_vel = 0.01 a joint mode near 800 rad/s is unstable at θ2 = 0.5 rad (spectral radius
    1.018 per 1 ms step); q_vel = 1 gives 0.99943 at θ2 = 0 and 0.5 (the slowest mode is
    the slow loop's, ~4 rad/s). Smaller r (cheaper torque) destabilises it again.
    """

    q_pos: float = 100.0
    q_vel: float = 1.0
    r: float = 1.0


@dataclasses.dataclass(frozen=True)
class FastDesign:
    """One fast design at θ̄2.

    Attributes
    ----------
    theta2 : float
        Frozen θ̄2 [rad].
    A_f, B_f : ndarray
        Fast design model (physical time).
    K : ndarray (2, n_g)
        State feedback u_f = K x_g on the generalised-plant state (for LQR n_g = 8).
    K_m : ndarray (2, n_m)
        Gain on the measured states x_m = L x_g (eq. 59).
    gamma_opt, gamma : float
        Optimal γ found by bisection and γ used (NaN for LQR).
    hinf_norm : float
        Closed-loop ‖T_zw‖∞ computed independently (python-control/slycot); NaN for LQR.
    poles : ndarray
        Closed-loop poles of the design model.
    plant : tuple
        Generalised plant (A, B1, B2, C1, D12) for H∞, (A_f, B_f) for LQR.
    """

    theta2: float
    A_f: np.ndarray
    B_f: np.ndarray
    K: np.ndarray
    K_m: np.ndarray
    gamma_opt: float
    gamma: float
    hinf_norm: float
    poles: np.ndarray
    plant: tuple
    riccati: object = None


def design_model(params: ArmParams) -> SingularPerturbation:
    """Singular-perturbation pieces of the one-mode-per-link design model."""
    return SingularPerturbation(ArmModel(dataclasses.replace(params, modes=1)))


def _fast(sp, theta2):
    return sp.fast_matrices(np.array([0.0, float(theta2)]))


def design_hinf(sp: SingularPerturbation, theta2: float, weights: HinfWeights,
                measured: np.ndarray | None = None) -> FastDesign:
    """H∞ state-feedback design at θ̄2 (γ bisection, independent norm check).

    Parameters
    ----------
    sp : SingularPerturbation
        Design model (one mode per link).
    theta2 : float
        Frozen θ̄2 [rad].
    weights : HinfWeights
    measured : ndarray (n_m, n_g), optional
        L of x_m = L x_g; default the identity (the fast states are measured and the
        controller runs the weight-filter states itself).
    """
    A, B = _fast(sp, theta2)
    n = N_DESIGN
    Bw = np.vstack([np.zeros((n, n)), weights.bw_fraction * A[n:, :n]])
    Cy = np.hstack([np.eye(n), np.zeros((n, n))])
    Ag, B1, B2, C1, D12 = sy.augment_weights(A, Bw, B, Cy, weights.wt(), weights.ws())
    if weights.rate_weight > 0:
        rows = np.zeros((n, Ag.shape[0]))
        rows[:, n : 2 * n] = weights.rate_weight * np.eye(n)
        C1 = np.vstack([C1, rows])
        D12 = np.vstack([D12, np.zeros((n, D12.shape[1]))])
    res = sy.hinf_sf_synthesis(Ag, B1, B2, C1, D12, gamma_max=1e7)
    if not res.ok:
        raise RuntimeError(f"H∞ design at theta2 = {theta2:.3f} rad failed: {res.reason}")
    L = np.eye(Ag.shape[0]) if measured is None else np.asarray(measured, float)
    K_m = sy.measured_state_gain(res.K, L)
    norm = sy.closed_loop_hinf_norm(Ag, B1, B2, C1, D12, res.K)
    poles = np.linalg.eigvals(Ag + B2 @ res.K)
    return FastDesign(float(theta2), A, B, res.K, K_m, res.gamma_opt, res.gamma, norm, poles,
                      (Ag, B1, B2, C1, D12), res)


def design_lqr(sp: SingularPerturbation, theta2: float, weights: LQRWeights) -> FastDesign:
    """LQR design at θ̄2 on the fast model (u_f = K x_f with K = −K_lqr)."""
    A, B = _fast(sp, theta2)
    n = N_DESIGN
    Q = np.diag([weights.q_pos] * n + [weights.q_vel] * n)
    R = weights.r * np.eye(2)
    K_lqr, _, poles = sy.lqr(A, B, Q, R)
    K = -np.asarray(K_lqr)
    return FastDesign(float(theta2), A, B, K, K, float("nan"), float("nan"), float("nan"),
                      np.asarray(poles), (A, B))


def _fold(theta2):
    """Map θ̄2 to [0, π]: H(θ̄, 0) depends on θ̄2 through cos θ̄2 (and sin² terms) only."""
    return abs((float(theta2) + np.pi) % (2.0 * np.pi) - np.pi)


class GainSchedule:
    """Designs on a θ̄2 grid over [0, π], gains linearly interpolated in θ̄2.

    Parameters
    ----------
    designs : list of FastDesign
        Ordered by θ̄2 over [0, π].
    """

    def __init__(self, designs, failed=()):
        self.designs = list(designs)
        #: (θ̄2, reason) of grid points where no admissible design exists; gain() holds the
        #: nearest admissible design there (clamped interpolation).
        self.failed = list(failed)
        if len(self.designs) < 2:
            raise RuntimeError(f"gain schedule: fewer than 2 admissible designs ({self.failed})")
        self.grid = np.array([d.theta2 for d in self.designs])
        self._K = np.array([d.K_m for d in self.designs])

    @classmethod
    def build(cls, design_fn, n_grid: int = 13):
        """Compute ``design_fn(theta2)`` on ``n_grid`` points of [0, π] (start-up cost).

        Points whose design raises RuntimeError (no admissible γ) are recorded in
        ``failed`` and left out of the schedule.
        """
        designs, failed = [], []
        for t in np.linspace(0.0, np.pi, n_grid):
            try:
                designs.append(design_fn(t))
            except RuntimeError as exc:
                failed.append((float(t), str(exc)))
        return cls(designs, failed)

    def gain(self, theta2: float) -> np.ndarray:
        """Interpolated K_m at θ̄2 [rad]."""
        t = float(np.clip(_fold(theta2), self.grid[0], self.grid[-1]))
        i = int(np.clip(np.searchsorted(self.grid, t) - 1, 0, len(self.grid) - 2))
        a = (t - self.grid[i]) / (self.grid[i + 1] - self.grid[i])
        return (1.0 - a) * self._K[i] + a * self._K[i + 1]

    def gamma(self, theta2: float) -> float:
        """γ of the nearest grid design."""
        t = _fold(theta2)
        return self.designs[int(np.argmin(abs(self.grid - t)))].gamma
