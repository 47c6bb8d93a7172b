"""Fast-subsystem designs of the arm: H∞ (SNHC) and LQR (SCLC), scheduled over θ̄2.

The design model is the fast model of :mod:`flex_plant_sim.singular` with one mode per link
(x_f = [z1 (2), z3 (2), ż1 (2), ż3 (2)], physical time t), frozen at θ̄ = [0, θ̄2]: the fast
matrices depend on θ̄2 only (H(θ̄, 0) does not depend on θ̄1). The H∞ generalised plant
(paper eq. 49) is

    ẋ_f = A_f x_f + B_w w + B_f u_f,   y = [z1; z3],   z = [W_t u_f ; W_s y],

with B_w = [0; f_w · A21]: the disturbance is the perturbation of the acceleration-row
entries of A_f by the fraction f_w (1 % in the paper's eq. 42) acting on the positions.
Generalised-plant state ``x_g = [x_f (8), W_t states (2 per control), W_s states (1 per
output)]`` (16 states with the paper's and the tuned weights).

Time scales (the paper's weights live in fast time)
---------------------------------------------------
The paper writes the fast subsystem (its eqs. 17-25) in the fast time τ = t/ε with the
scaled states ξ = z/μ (q = μ ξ_q, δ = μ ξ_δ) and the fast-time rates ξ' = dξ/dτ = ε ż/μ,
μ = 1/k_c, ε = √μ (:class:`~flex_plant_sim.singular.SingularPerturbation`). Its weights
are functions of the fast-time Laplace variable p = ε s acting on ξ. With
x_gf = [ξ, ξ', x_t, x_s] the fast-time generalised plant is

    dx_gf/dτ = A_gf x_gf + B1_f w + B2_f u_f,   z = C1_f x_gf + D12_f u_f,
    A_f,fast = [[0, I], [μ A21, 0]],  B_f,fast = B_f,  B_w,fast = [0; f_w μ A21]

(d²ξ/dτ² = ε² z̈/μ = z̈, and A21 z = μ A21 ξ), with the paper's W_t(p), W_s(p) realised in
p. The physical-time law follows by two exact steps:

1. *time*: d/dt = (1/ε) d/dτ, so every realisation (A, B, C, D) in τ is (A/ε, B/ε, C, D)
   in t, and the H∞ norm (a supremum over frequency) is unchanged by the rescaled axis;
2. *coordinates*: x_gf = T x_g with x_g = [z, ż, x_t, x_s] and
   T = diag(I/μ, (ε/μ) I, I, I) (the weight-filter states are the same signals).

Hence the physical-time generalised plant is
(T⁻¹ A_gf T/ε, T⁻¹ B1_f/ε, T⁻¹ B2_f/ε, C1_f T, D12_f), it has the same ‖T_zw‖∞ under
u_f = K x_g with

    K∞ = K∞,fast T,      closed-loop poles s = p/ε,      γ unchanged.

As transfer functions, scaling w' = μ w and z' = μ z (which leaves the ratio ‖z‖/‖w‖
and the optimal law unchanged), the same design is the physical-time design with
B_w = f_w [0; A21] (as for the physical-time sets) and

    W_t'(s) = μ W_t(ε s) = 25 μ s²/(s + 10/ε)²,
    W_s'(s) = W_s(ε s) = 5/(ε s + 0.01),       acting on the unscaled z,

(and a rate weight r on ξ' becomes r ε on ż). :meth:`HinfWeights.physical` gives these
physical-time weights; the tests design both ways and compare γ_opt, K∞ on the plant
states and the closed-loop poles (the weight-filter columns of K∞ differ by the
similarity transform between the two realisations of the filters).

Measured states (paper eq. 59)
------------------------------
``u_f = K_m x_m`` with x_m = L x_g and K_m = K∞ Lᵀ(L Lᵀ)⁻¹; for a selector L, K_m is the
selected columns of K∞. The paper uses 6 measured fast states (12 gains); our notes do not
give its L, so the paper set measures ``PAPER_MEASURED`` = the link modal deviations z1, the
joint deflections z3 and their rates ż3 (strain gauges and the two encoders of each joint;
the modal rates ż1 and the weight-filter states are not used). Of the 28 six-state
selectors of x_f this is the one whose closed design loop has the largest stability margin
(paper weights, θ̄2 ∈ {0, 0.5, π/2, π}). :meth:`HinfWeights.paper_all_states` is the same
design with K_m = K∞ on all 16 states (the controller runs the filters).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.singular import SingularPerturbation

from . import synthesis as sy

__all__ = [
    "PAPER_MEASURED",
    "STATE_GROUPS",
    "FastDesign",
    "GainSchedule",
    "HinfWeights",
    "LQRWeights",
    "closed_loop_modes",
    "design_hinf",
    "design_lqr",
    "design_model",
    "design_table",
    "fast_time_plant",
    "map_fast_to_physical",
    "measured_selector",
    "physical_plant",
]

N_DESIGN = 4  # fast positions of the design model: z1 (2 link modes), z3 (2 joints)

#: Names of the state groups of the generalised plant x_g, in order (see the module doc).
STATE_GROUPS = ("z1", "z3", "dz1", "dz3", "wt", "ws")

#: The paper's 6 measured fast states (our reading of eq. 59, see the module docstring).
PAPER_MEASURED = ("z1", "z3", "dz3")

TIME_SCALES = ("physical", "fast")


@dataclasses.dataclass(frozen=True)
class HinfWeights:
    """Weights of the H∞ fast design.

    W_t(s) = wt_gain s² / (s + wt_corner)² on each control channel,
    W_s(s) = ws_gain / (s + ws_pole) on each fast output, B_w = bw_fraction · [0; A21],
    and (our extension, 0 in the paper's set) ``rate_weight`` · ż appended to z.

    The plain constructor gives physical-time weights on all states (defaults: the paper's
    numbers); :meth:`paper` is the faithful set.

    Attributes
    ----------
    time_scale : {'physical', 'fast'}
        'physical': s is the physical-time Laplace variable and the outputs are the
        unscaled z [rad, kg^0.5 m]. 'fast': s is the paper's fast-time variable p (τ = t/ε)
        acting on the scaled states ξ = z/μ (see the module docstring); the design is done
        there and mapped back exactly.
    measured : tuple of str or None
        State groups of :data:`STATE_GROUPS` the controller measures (K_m of eq. 59);
        None: all states (K_m = K∞, the controller runs the weight filters).
    """

    wt_gain: float = 25.0
    wt_corner: float = 10.0  # [rad/s] (of the weights' own time scale)
    ws_gain: float = 5.0  # [1/s]
    ws_pole: float = 0.01  # [rad/s]
    bw_fraction: float = 0.01
    rate_weight: float = 0.0  # [s] static weight on ż in z (our extension; 0 = the paper's)
    name: str = "custom"
    time_scale: str = "physical"
    measured: tuple | None = None

    def __post_init__(self):
        if self.time_scale not in TIME_SCALES:
            raise ValueError(f"time_scale: expected one of {TIME_SCALES}, got "
                             f"{self.time_scale!r}")
        if self.measured is not None:
            m = tuple(self.measured)
            bad = [g for g in m if g not in STATE_GROUPS]
            if bad or not m:
                raise ValueError(f"measured: expected a non-empty tuple of {STATE_GROUPS}, "
                                 f"got {self.measured!r}")
            object.__setattr__(self, "measured", m)

    @classmethod
    def paper(cls) -> HinfWeights:
        """The paper's weights in the paper's fast time and scaled states, K_m on the 6
        measured states of :data:`PAPER_MEASURED` (the faithful set).

        Measured (nominal arm, ε = 0.1635, μ = 0.02673): γ_opt = 112.8 / 62.05 / 40.06 at
        θ̄2 = 0 / 0.5 / π/2 rad (the paper's ‖T_zw‖∞ ≤ 1 is not reached); the two joint
        modes of the design loop keep ζ ≈ 1e-5 (≈ 280 and 920 rad/s at θ̄2 = 0).
        """
        return cls(name="paper", time_scale="fast", measured=PAPER_MEASURED)

    @classmethod
    def paper_all_states(cls) -> HinfWeights:
        """As :meth:`paper` with K_m = K∞ on all 16 generalised-plant states."""
        return cls(name="paper_all_states", time_scale="fast", measured=None)

    @classmethod
    def paper_physical(cls) -> HinfWeights:
        """The paper's weights applied literally in physical time on unscaled states (the
        earlier reading, kept as evidence; K_m = K∞ on all states).

        W_t = 25 s²/(s + 10)² controls 25x at and above 10 rad/s, where every flexible mode
        of this arm lies (13.6 to 918 rad/s): γ_opt = 1.5e3-3.1e3, no admissible γ for
        θ̄2 < 0.4 rad, and the fast modes stay undamped (ζ ≈ 3e-8).
        """
        return cls(time_scale="physical", measured=None, name="paper_physical")

    @classmethod
    def tuned(cls) -> HinfWeights:
        """Our tuned weights (physical time; evidence: docs/PARAMETER_SETS.md).

        W_t = s²/(s + 100)² (control cheap below 100 rad/s, weighted 1 beyond, so the loop
        keeps out of the 1 kHz sampler's reach), W_s = 1000/(s + 100) (deflections weighted
        10 up to 100 rad/s), and a static weight 1 s on the rates ż: without it the optimum
        is set by the static deflection floor (two torques cannot cancel a constant
        disturbance in four coordinates) and leaves the modes with ζ ≈ 1e-4, which the
        sampled loop on the 2-mode plant does not survive. Result: γ = 60-176 over θ̄2
        (176 at 0), min ζ 0.091, sampled-loop spectral radius 0.9995. K_m = K∞ on all
        states.
        """
        return cls(wt_gain=1.0, wt_corner=100.0, ws_gain=1000.0, ws_pole=100.0,
                   bw_fraction=0.01, rate_weight=1.0, name="tuned", time_scale="physical",
                   measured=None)

    def wt(self):
        """State-space realisation of W_t (SISO), in the weights' own time scale."""
        c = self.wt_corner
        return sy.tf_to_ss_siso([self.wt_gain, 0.0, 0.0], [1.0, 2.0 * c, c * c])

    def ws(self):
        """State-space realisation of W_s (SISO), in the weights' own time scale."""
        return sy.tf_to_ss_siso([self.ws_gain], [1.0, self.ws_pole])

    def physical(self, mu: float, epsilon: float) -> HinfWeights:
        """The equivalent physical-time weights on unscaled states (module docstring).

        For ``time_scale == 'physical'`` the weights themselves. For 'fast':
        W_t' = μ W_t(ε s), W_s' = W_s(ε s), rate weight r ε, same B_w fraction.
        """
        if self.time_scale == "physical":
            return self
        return dataclasses.replace(
            self, wt_gain=mu * self.wt_gain, wt_corner=self.wt_corner / epsilon,
            ws_gain=self.ws_gain / epsilon, ws_pole=self.ws_pole / epsilon,
            rate_weight=self.rate_weight * epsilon, time_scale="physical",
            name=f"{self.name}_in_physical_time")

    def wt_magnitude(self, w, epsilon: float | None = None) -> np.ndarray:
        """|W_t(jω)| at the physical frequencies ``w`` [rad/s] (without the μ output scale
        of :meth:`physical`: the multiplicative-uncertainty bound is scale-free).

        For fast-time weights the paper's W_t is evaluated at p = j ε ω.
        """
        w = np.asarray(w, float)
        if self.time_scale == "fast":
            if epsilon is None:
                raise ValueError("epsilon: needed for fast-time weights")
            w = epsilon * w
        c = self.wt_corner
        return np.abs(self.wt_gain * (1j * w) ** 2 / (1j * w + c) ** 2)


@dataclasses.dataclass(frozen=True)
class LQRWeights:
    """LQR weights of the SCLC fast design: Q = diag(q_pos I4, q_vel I4), R = r I2.

    Chosen by us (the paper gives no numbers) with the linearised sampled-data loop of
    :func:`flex_chain.closed_loop.loop_spectral_radius` on the 2-mode plant: with
    q_vel = 0.01 a joint mode near 800 rad/s is unstable at θ2 = 0.5 rad (spectral radius
    1.018 per 1 ms step); q_vel = 1 gives 0.99943 at θ2 = 0 and 0.5 (the slowest mode is
    the slow loop's, ~4 rad/s). Smaller r (cheaper torque) destabilises it again.
    """

    q_pos: float = 100.0
    q_vel: float = 1.0
    r: float = 1.0


@dataclasses.dataclass(frozen=True)
class FastDesign:
    """One fast design at θ̄2 (every matrix in physical time).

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
        Closed-loop ‖T_zw‖∞ under u_f = K x_g computed independently (python-control /
        slycot) on the physical-time plant; NaN for LQR.
    poles : ndarray
        Closed-loop poles of the design model under u_f = K x_g [1/s].
    plant : tuple
        Generalised plant (A, B1, B2, C1, D12) for H∞ in physical time, (A_f, B_f) for LQR.
    riccati : HinfSFResult or None
        The Riccati solution (in the time scale the design was done in).
    L : ndarray (n_m, n_g)
        The measurement selector (identity when every state is measured).
    time_scale : str
        Time scale the synthesis was done in ('physical' or 'fast').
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
    L: np.ndarray | None = None
    time_scale: str = "physical"

    @property
    def poles_measured(self) -> np.ndarray:
        """Closed-loop poles of the design model under the applied law u_f = K_m L x_g."""
        Ag, _, B2, _, _ = self.plant if len(self.plant) == 5 else (*self.plant, 0, 0, 0)
        L = np.eye(Ag.shape[0]) if self.L is None else self.L
        return np.linalg.eigvals(Ag + B2 @ self.K_m @ L)


def design_model(params: ArmParams) -> SingularPerturbation:
    """Singular-perturbation pieces of the one-mode-per-link design model."""
    return SingularPerturbation(ArmModel(dataclasses.replace(params, modes=1)))


def _fast(sp, theta2):
    return sp.fast_matrices(np.array([0.0, float(theta2)]))


def _augment(A, Bw, B, weights):
    """Weighted generalised plant of (A, Bw, B) with ``weights``' own realisations."""
    n = N_DESIGN
    Cy = np.hstack([np.eye(n), np.zeros((n, n))])
    Ag, B1, B2, C1, D12 = sy.augment_weights(A, Bw, B, Cy, weights.wt(), weights.ws())
    if weights.rate_weight > 0:
        rows = np.zeros((n, Ag.shape[0]))
        rows[:, n : 2 * n] = weights.rate_weight * np.eye(n)
        C1 = np.vstack([C1, rows])
        D12 = np.vstack([D12, np.zeros((n, D12.shape[1]))])
    return Ag, B1, B2, C1, D12


def physical_plant(sp: SingularPerturbation, theta2: float, weights: HinfWeights):
    """Generalised plant (A, B1, B2, C1, D12) in physical time with ``weights`` read as
    physical-time weights on the unscaled states (for fast-time weights use
    ``weights.physical(mu, epsilon)`` or :func:`fast_time_plant`)."""
    A, B = _fast(sp, theta2)
    n = N_DESIGN
    Bw = np.vstack([np.zeros((n, n)), weights.bw_fraction * A[n:, :n]])
    return _augment(A, Bw, B, weights)


def fast_time_plant(sp: SingularPerturbation, theta2: float, weights: HinfWeights):
    """The paper's generalised plant in fast time τ = t/ε on the scaled states ξ = z/μ.

    Returns
    -------
    plant : tuple
        (A_gf, B1_f, B2_f, C1_f, D12_f) with x_gf = [ξ (4), ξ' (4), x_t, x_s], weights
        ``weights.wt()``, ``weights.ws()`` realised in p = d/dτ.
    T : ndarray
        x_gf = T x_g, T = diag(I/μ, (ε/μ) I, I, I) (x_g the physical-time state).
    """
    A, B = _fast(sp, theta2)
    n = N_DESIGN
    mu, eps = sp.mu, sp.epsilon
    A21 = A[n:, :n]
    A_fast = np.block([[np.zeros((n, n)), np.eye(n)], [mu * A21, np.zeros((n, n))]])
    Bw = np.vstack([np.zeros((n, n)), weights.bw_fraction * mu * A21])
    plant = _augment(A_fast, Bw, B, weights)
    n_g = plant[0].shape[0]
    T = np.eye(n_g)
    T[:n, :n] /= mu
    T[n : 2 * n, n : 2 * n] *= eps / mu
    return plant, T


def map_fast_to_physical(plant_fast, K_fast, T, epsilon):
    """Map a fast-time design to physical time (module docstring, steps 1-2).

    Returns
    -------
    plant : tuple
        (T⁻¹A T/ε, T⁻¹B1/ε, T⁻¹B2/ε, C1 T, D12): the physical-time generalised plant.
    K : ndarray
        K_fast T, the physical-time gain on x_g.
    """
    A, B1, B2, C1, D12 = plant_fast
    Ti = np.linalg.inv(T)
    return ((Ti @ A @ T / epsilon, Ti @ B1 / epsilon, Ti @ B2 / epsilon, C1 @ T, D12),
            np.asarray(K_fast) @ T)


def _group_slices(n_g, n_t, n_s):
    """Index ranges of :data:`STATE_GROUPS` in x_g (n_t, n_s: W_t and W_s state counts)."""
    n = N_DESIGN
    if n_g != 2 * n + n_t + n_s:
        raise ValueError(f"generalised plant has {n_g} states, expected {2 * n + n_t + n_s}")
    return {"z1": range(0, 2), "z3": range(2, 4), "dz1": range(4, 6), "dz3": range(6, 8),
            "wt": range(8, 8 + n_t), "ws": range(8 + n_t, n_g)}


def measured_selector(groups, n_g: int, n_t: int, n_s: int) -> np.ndarray:
    """Selector L (rows of the identity) of the state groups ``groups`` in x_g."""
    sl = _group_slices(n_g, n_t, n_s)
    idx = sorted({i for g in groups for i in sl[g]})
    return np.eye(n_g)[idx]


def design_hinf(sp: SingularPerturbation, theta2: float, weights: HinfWeights,
                measured=None) -> FastDesign:
    """H∞ state-feedback design at θ̄2 (γ bisection, independent norm check).

    Parameters
    ----------
    sp : SingularPerturbation
        Design model (one mode per link).
    theta2 : float
        Frozen θ̄2 [rad].
    weights : HinfWeights
        With ``time_scale == 'fast'`` the synthesis runs on :func:`fast_time_plant` and is
        mapped back with :func:`map_fast_to_physical`.
    measured : ndarray (n_m, n_g) or tuple of str, optional
        L of x_m = L x_g, or state-group names; default ``weights.measured`` (None: all
        states, the controller runs the weight-filter states itself).

    Raises
    ------
    RuntimeError
        If no γ ≤ 1e7 is admissible at this θ̄2.
    """
    A, B = _fast(sp, theta2)
    if weights.time_scale == "fast":
        plant_f, T = fast_time_plant(sp, theta2, weights)
        res = sy.hinf_sf_synthesis(*plant_f, gamma_max=1e7)
        if not res.ok:
            raise RuntimeError(f"H∞ design at theta2 = {theta2:.3f} rad failed: {res.reason}")
        plant, K = map_fast_to_physical(plant_f, res.K, T, sp.epsilon)
    else:
        plant = physical_plant(sp, theta2, weights)
        res = sy.hinf_sf_synthesis(*plant, gamma_max=1e7)
        if not res.ok:
            raise RuntimeError(f"H∞ design at theta2 = {theta2:.3f} rad failed: {res.reason}")
        K = res.K
    Ag, B1, B2, C1, D12 = plant
    n_g = Ag.shape[0]
    n_t = 2 * weights.wt()[0].shape[0]
    n_s = N_DESIGN * weights.ws()[0].shape[0]
    if measured is None:
        measured = weights.measured
    if measured is None:
        L = np.eye(n_g)
    elif isinstance(measured, tuple | list) and all(isinstance(g, str) for g in measured):
        L = measured_selector(measured, n_g, n_t, n_s)
    else:
        L = np.asarray(measured, float)
    K_m = sy.measured_state_gain(K, L)
    norm = sy.closed_loop_hinf_norm(Ag, B1, B2, C1, D12, K)
    poles = np.linalg.eigvals(Ag + B2 @ K)
    return FastDesign(float(theta2), A, B, K, K_m, res.gamma_opt, res.gamma, norm, poles,
                      plant, res, L, weights.time_scale)


def design_lqr(sp: SingularPerturbation, theta2: float, weights: LQRWeights) -> FastDesign:
    """LQR design at θ̄2 on the fast model with :func:`control.lqr`.

    One sign convention in this package: every gain is applied as u_f = K x_f, so the
    stored ``K`` is −K_lqr of python-control's u = −K_lqr x (as for the H∞ gains).
    """
    import control

    A, B = _fast(sp, theta2)
    n = N_DESIGN
    Q = np.diag([weights.q_pos] * n + [weights.q_vel] * n)
    R = weights.r * np.eye(2)
    K_lqr, _, _ = control.lqr(A, B, Q, R)
    K = -np.asarray(K_lqr, dtype=float)
    poles = np.linalg.eigvals(A + B @ K)  # double precision (control may return complex64)
    return FastDesign(float(theta2), A, B, K, K, float("nan"), float("nan"), float("nan"),
                      poles, (A, B), None, np.eye(2 * n))


def _fold(theta2):
    """Map θ̄2 to [0, π]: H(θ̄, 0) depends on θ̄2 through cos θ̄2 (and sin² terms) only."""
    return abs((float(theta2) + np.pi) % (2.0 * np.pi) - np.pi)


@functools.cache
def _design_code_version() -> str:
    """A hash of what a gain schedule depends on besides its key: the source of the design
    code (this package's design and synthesis, the plant model it linearises) and the
    versions of the numerical libraries."""
    import importlib.metadata as md

    from flex_plant_sim import linear, model, modes, params, singular

    from . import synthesis

    digest = hashlib.sha256()
    for mod in (sys.modules[__name__], synthesis, model, modes, params, singular, linear):
        digest.update(Path(mod.__file__).read_bytes())
    for dist in ("numpy", "scipy", "control", "slycot"):
        try:
            digest.update(f"{dist}={md.version(dist)}".encode())
        except md.PackageNotFoundError:
            pass
    return digest.hexdigest()


def _schedule_cache(key, n_grid: int) -> Path | None:
    """Where the schedule of ``key`` is kept: ``__pycache__/schedules/<hash>.pkl`` beside
    this module (a per-user temporary folder when that is not writable; None when neither
    is)."""
    name = hashlib.sha256(repr((key, int(n_grid), _design_code_version())).encode())
    for folder in (Path(__file__).parent / "__pycache__" / "schedules",
                   Path(tempfile.gettempdir()) / f"flexarm-schedules-{os.getuid()}"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        # Only a folder of this user's (a pickle is read back): a shared temporary folder
        # someone else created is not used.
        if os.access(folder, os.W_OK) and folder.stat().st_uid == os.getuid():
            return folder / f"{name.hexdigest()[:32]}.pkl"
    return None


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
        L0 = self.designs[0].L
        #: The measurement selector shared by every design (None: all states).
        self.L = None if L0 is None else np.asarray(L0)
        self._gamma = np.array([d.gamma for d in self.designs])
        self._h = np.diff(self.grid)

    @classmethod
    def build(cls, design_fn, n_grid: int = 13, cache_key=None):
        """Compute ``design_fn(theta2)`` on ``n_grid`` points of [0, π] (start-up cost).

        Points whose design raises RuntimeError (no admissible γ) are recorded in
        ``failed`` and left out of the schedule.

        ``cache_key`` (any repr-stable description of what ``design_fn`` designs: kind,
        arm parameters, weights): the schedule is kept on disk (:func:`_schedule_cache`)
        under a hash of the key, ``n_grid`` and the source of the design code, and read
        back instead of designed again (a node, a test or a study worker then starts in
        milliseconds instead of 0.6-1.6 s; the γ bisections are deterministic).
        """
        path = _schedule_cache(cache_key, n_grid) if cache_key is not None else None
        if path is not None and path.is_file():
            try:
                with open(path, "rb") as fh:
                    cached = pickle.load(fh)
                if isinstance(cached, cls):
                    return cached
            except Exception:  # noqa: BLE001 - a damaged or foreign file: design again
                pass
        schedule = cls._design(design_fn, n_grid)
        if path is not None:
            try:
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                with open(tmp, "wb") as fh:
                    pickle.dump(schedule, fh, protocol=pickle.HIGHEST_PROTOCOL)
                os.replace(tmp, path)  # atomic: parallel processes may write it at once
            except OSError:
                pass  # a read-only install: design every time
        return schedule

    @classmethod
    def _design(cls, design_fn, n_grid: int):
        designs, failed = [], []
        for t in np.linspace(0.0, np.pi, n_grid):
            try:
                designs.append(design_fn(t))
            except RuntimeError as exc:
                failed.append((float(t), str(exc)))
        return cls(designs, failed)

    def _locate(self, theta2):
        t = abs((float(theta2) + math.pi) % (2.0 * math.pi) - math.pi)
        g = self.grid
        t = min(max(t, g[0]), g[-1])
        i = int(np.searchsorted(g, t)) - 1
        i = min(max(i, 0), len(g) - 2)
        return i, (t - g[i]) / self._h[i], t

    def gain(self, theta2: float) -> np.ndarray:
        """Interpolated K_m at θ̄2 [rad]."""
        i, a, _ = self._locate(theta2)
        return (1.0 - a) * self._K[i] + a * self._K[i + 1]

    def gamma(self, theta2: float) -> float:
        """γ of the nearest grid design."""
        _, _, t = self._locate(theta2)
        return float(self._gamma[int(np.argmin(abs(self.grid - t)))])


# ------------------------------------------------------------------------------------------
# closed-loop modes and the design table
# ------------------------------------------------------------------------------------------
def closed_loop_modes(poles, w_min: float = 1e-9) -> list[dict]:
    """Every closed-loop mode of a pole set: ω_n = |λ| [rad/s], ζ = −Re λ / |λ|, kind.

    Complex pairs count once (the pole with Im λ > 0); real poles are listed with
    kind 'real'. Sorted by ω_n.
    """
    out = []
    for p in np.asarray(poles, complex):
        if p.imag < -1e-9 * max(abs(p), 1.0):
            continue
        wn = float(abs(p))
        osc = abs(p.imag) > 1e-9 * max(wn, 1.0)
        out.append(dict(omega_n_rad_s=wn, zeta=float(-p.real / wn) if wn > w_min else 1.0,
                        kind="oscillatory" if osc else "real", real_per_s=float(p.real),
                        imag_rad_s=float(p.imag)))
    return sorted(out, key=lambda r: r["omega_n_rad_s"])


def _plant_fast_loop(design: FastDesign, params: ArmParams):
    """Continuous closed loop of the fast model with ``params.modes`` per link under the
    applied law (the controller reads the first mode of each link): poles [1/s]."""
    if params.modes == 1:
        return design.poles_measured
    sp2 = SingularPerturbation(ArmModel(params))
    A2, B2p = sp2.fast_matrices(np.array([0.0, design.theta2]))
    m = params.modes
    nf = 2 * m + 2
    Ag, _, B2, _, _ = design.plant
    n_w = Ag.shape[0] - 2 * N_DESIGN
    # Design fast state from the plant's fast state: [q11, q21, δ1, δ2, rates].
    S = np.zeros((2 * N_DESIGN, 2 * nf))
    for half in (0, 1):
        o_d, o_p = half * N_DESIGN, half * nf
        S[o_d + 0, o_p + 0] = S[o_d + 1, o_p + m] = 1.0
        S[o_d + 2, o_p + 2 * m] = S[o_d + 3, o_p + 2 * m + 1] = 1.0
    L = np.eye(Ag.shape[0]) if design.L is None else design.L
    KL = design.K_m @ L
    K_x, K_w = KL[:, : 2 * N_DESIGN] @ S, KL[:, 2 * N_DESIGN :]
    A_w = Ag[2 * N_DESIGN :, 2 * N_DESIGN :]
    B_wu = B2[2 * N_DESIGN :, :]
    B_wy = Ag[2 * N_DESIGN :, : 2 * N_DESIGN] @ S
    top = np.hstack([A2 + B2p @ K_x, B2p @ K_w])
    bot = np.hstack([B_wy + B_wu @ K_x, A_w + B_wu @ K_w]) if n_w else np.zeros((0, 2 * nf))
    return np.linalg.eigvals(np.vstack([top, bot]))


def design_table(gains: str = "paper", params: ArmParams | None = None, n_grid: int = 13,
                 weights: HinfWeights | None = None) -> dict:
    """γ_opt over the θ̄2 grid and the damping of every closed-loop mode (``flexarm design
    --gains ...`` table).

    Parameters
    ----------
    gains : {'paper', 'tuned', 'residual', 'paper_all_states', 'paper_physical'}
        Weight set (ignored when ``weights`` is given); 'residual' is the faithful set.
    params : ArmParams
        Nominal arm (default Table I); the design uses one mode per link, the "plant"
        columns use ``params.modes`` per link.
    n_grid : int
        θ̄2 points over [0, π].

    Returns
    -------
    dict
        ``weights`` (name, time scale, measured), ``mu``, ``epsilon`` and ``rows``: per
        θ̄2 ``theta2_rad``, ``gamma_opt``, ``gamma``, ``hinf_norm`` (independent, under
        K∞), ``n_measured``, ``modes_design_full`` (design loop under K∞ on all states),
        ``modes_design_applied`` (under K_m L), ``modes_plant_applied`` (the
        ``params.modes``-per-link fast model under K_m L), each a list of
        :func:`closed_loop_modes` rows, ``min_zeta_*`` of each, ``stable_*`` (all poles
        in the open left half plane), or ``error`` where no γ is admissible.
    """
    params = params if params is not None else ArmParams()
    if weights is None:
        makers = {"paper": HinfWeights.paper, "tuned": HinfWeights.tuned,
                  "residual": HinfWeights.paper,
                  "paper_all_states": HinfWeights.paper_all_states,
                  "paper_physical": HinfWeights.paper_physical}
        if gains not in makers:
            raise ValueError(f"gains: expected one of {sorted(makers)}, got {gains!r}")
        weights = makers[gains]()
    sp = design_model(params)
    rows = []
    for t in np.linspace(0.0, np.pi, n_grid):
        row: dict = {"theta2_rad": float(t)}
        try:
            d = design_hinf(sp, t, weights)
        except RuntimeError as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        row.update(gamma_opt=d.gamma_opt, gamma=d.gamma, hinf_norm=d.hinf_norm,
                   n_measured=int(d.K_m.shape[1]))
        for key, poles in (("design_full", d.poles), ("design_applied", d.poles_measured),
                           ("plant_applied", _plant_fast_loop(d, params))):
            modes = closed_loop_modes(poles)
            row[f"modes_{key}"] = modes
            osc = [r["zeta"] for r in modes if r["kind"] == "oscillatory"]
            row[f"min_zeta_{key}"] = min(osc) if osc else math.nan
            row[f"stable_{key}"] = bool(np.max(np.real(poles)) < 0)
        rows.append(row)
    return dict(weights=dict(name=weights.name, time_scale=weights.time_scale,
                             measured=weights.measured, wt_gain=weights.wt_gain,
                             wt_corner=weights.wt_corner, ws_gain=weights.ws_gain,
                             ws_pole=weights.ws_pole, bw_fraction=weights.bw_fraction,
                             rate_weight=weights.rate_weight),
                mu=sp.mu, epsilon=sp.epsilon, plant_modes_per_link=params.modes, rows=rows)
