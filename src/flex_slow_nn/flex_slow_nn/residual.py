"""The ``residual`` slow controller: a two-layer NN that learns what the nominal inverse
dynamics get wrong (a named extension of the paper's SNHC slow part), ROS-free.

Why it exists (docs/STUDY.md section 10): the paper's slow part puts the whole slow torque
on the network, whose output layer then acts as an integral on e_f
(f̂ ≈ F(1 + Σσ_j²)∫e_f while σ̂ is nearly constant); for integral gains of about 10-700
N m/(rad s) that integral destabilises a slow mode of the flexible arm (the 4.3 rad/s
arm mode with computed torque, a 20-23 rad/s mode with the tuned H∞), and the weights grow
with the oscillation. This controller keeps the paper's pieces (two-layer NN, robust term
K_z(‖Ẑ‖ + Z_M)e_f, Lewis' tuning law with e-modification) and adds three known extensions,
each named:

1. **residual learning** on top of the nominal inverse dynamics of the slow model (the
   computed torque of SCLC): the network learns only what the model misses;
2. **reference inputs** (a reference-model / desired-compensation input, after Sadegh &
   Horowitz's DCAL): x = [θ̇_d, θ̈_d] and zero-mean hidden units σ = tanh, so f̂ = 0 and
   the weights freeze whenever the reference rests (no integral action in the holds) and
   the network adds no feedback path (∂f̂/∂e = 0: the slow loop's margins are those of
   the nominal part, exactly);
3. **the rotor rate in an inner loop** (the rotor angle α inside, θ outside): the rate
   error is ė_m = θ̇_d − ((1 − β)θ̇ + βα̇), half of the damping collocated with the motor,
   which keeps the joint modes of the non-collocated loop on θ stable at every posture.

Control law (``theta`` the link angles, ``alpha_dot`` the rotor rates; SI units)::

    e = θ_d − θ,   ė_m = θ̇_d − ((1 − β) θ̇ + β α̇),   e_f = ė_m + Λ e,  Λ = ω_n
    ū = (M11(θ) + J)(θ̈_d + 2 ω_n ė_m + ω_n² e) + f1(θ, θ̇)
        + Ŵᵀ σ(V̂ᵀ x) + K_z (‖Ẑ‖_F + Z_M) e_f,          x = [θ̇_d; θ̈_d]

Tuning law (Lewis' form, e-modification with each layer's leakage weighted by the
activity of its input, σ' = 1 − σ²)::

    Ŵ̇ = F [(σ − σ' ⊙ V̂ᵀx) e_fᵀ − κ ‖e_f‖ ‖σ‖ Ŵ]
    V̂̇ = G [x (σ' ⊙ Ŵ e_f)ᵀ − κ ‖e_f‖ ‖x‖ (V̂ − V̂(0))]

Weight bound (:func:`weight_bounds`, proof in docs/STUDY.md): ‖Ŵ(t)‖_F ≤ max(‖Ŵ(0)‖_F,
1/κ) and ‖V̂(t) − V̂(0)‖_F ≤ max(‖V̂(0) − V̂(0)‖_F, W̄/κ) for every input signal and every
closed loop, because |tanh a − a sech² a| ≤ |tanh a| and σ' ≤ 1.

V̂(0) is an orthogonal initialisation (Saxe et al. 2014): V̂(0) V̂(0)ᵀ = v_init² (L/n) I,
drawn from the seed, so every seed learns at the same rate in every input direction
(with i.i.d. normal entries the learning metric V̂V̂ᵀ, and with it the first run's torque,
changed from seed to seed). Ŵ(0) = 0, so the first torque is the nominal part plus the
robust term.

Conventions as :mod:`flex_slow_nn.core`; the state is duck-typed (``.theta``,
``.theta_dot`` and, when β > 0, ``.alpha_dot``), the reference too (``.pos``, ``.vel``,
``.acc``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .core import _check, _check_dt, _read_inputs

__all__ = [
    "RESIDUAL_GAINS",
    "RESIDUAL_N_INPUTS",
    "ResidualGains",
    "ResidualNNController",
    "orthogonal_init",
    "residual_input",
    "residual_rate",
    "weight_bounds",
]

N_JOINTS = 2
RESIDUAL_N_INPUTS = 2 * N_JOINTS
"""Length of the network input x = [θ̇_d1, θ̇_d2, θ̈_d1, θ̈_d2] (4)."""


@dataclasses.dataclass(frozen=True)
class ResidualGains:
    """Gains of the ``residual`` slow controller (defaults: the ``residual`` set).

    Parameters
    ----------
    omega_n : float
        Natural frequency of the nominal error dynamics [rad/s] (K_v = 2 ω_n, K_p = ω_n²,
        Λ = ω_n), > 0. 4.25: SCLC's 4 rad/s plus what the measured 10-period delay and
        the joint modes allow (docs/STUDY.md section 10).
    rate_mix : float
        β in [0, 1]: share of the rate error taken from the rotor rate α̇ (0: link rate
        only, 1: rotor rate only).
    K_z : float
        Robust-term gain [N m s/rad per unit of ‖Ẑ‖_F + Z_M], > 0.
    Z_M : float
        Bound of the ideal weights in the robust term (dimensionless), > 0.
    F, G : float
        Learning rates of the output and hidden layer [1/s per unit of e_f], >= 0.
    kappa : float
        e-modification gain κ, > 0 (it sets the weight bound ‖Ŵ‖_F ≤ 1/κ).
    hidden : int
        Number of tanh hidden units L (no bias unit), >= 1.
    v_init : float
        Scale of the orthogonal V̂(0): V̂(0)V̂(0)ᵀ = v_init² (L/4) I, >= 0 (0: V̂(0) = 0).

    Raises
    ------
    ValueError
        A gain that is not finite or out of its range; the message names the field.
    """

    omega_n: float = 4.25
    rate_mix: float = 0.5
    K_z: float = 0.01
    Z_M: float = 1.0
    F: float = 12.0
    G: float = 6.0
    kappa: float = 3.0
    hidden: int = 10
    v_init: float = 1.0

    def __post_init__(self):
        for field in ("omega_n", "K_z", "Z_M", "kappa"):
            object.__setattr__(self, field, _check(getattr(self, field), field,
                                                   positive=True))
        for field in ("F", "G", "v_init"):
            object.__setattr__(self, field, _check(getattr(self, field), field,
                                                   nonnegative=True))
        beta = _check(self.rate_mix, "rate_mix")
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"rate_mix must be in [0, 1], got {beta}")
        object.__setattr__(self, "rate_mix", beta)
        object.__setattr__(self, "hidden",
                           _check(self.hidden, "hidden", positive=True, integer=True))


#: The ``residual`` set (docs/PARAMETER_SETS.md): :class:`ResidualGains`' defaults.
RESIDUAL_GAINS = dataclasses.asdict(ResidualGains())


def residual_input(theta_d_dot, theta_d_ddot) -> np.ndarray:
    """The network input x = [θ̇_d; θ̈_d] (4,) [rad/s, rad/s²]: zero while the reference
    rests."""
    return np.concatenate((np.asarray(theta_d_dot, float), np.asarray(theta_d_ddot, float)))


def orthogonal_init(seed: int, hidden: int, scale: float) -> np.ndarray:
    """V̂(0) (4, L) with orthogonal rows of norm ``scale`` √(L/4): V̂(0)V̂(0)ᵀ = scale² (L/4) I.

    Rows of Qᵀ, Q from the QR decomposition of an L × 4 standard normal matrix drawn with
    ``numpy.random.default_rng(seed)`` (for L < 4 the columns are orthogonal instead).
    """
    n = RESIDUAL_N_INPUTS
    rng = np.random.default_rng(seed)
    if scale == 0.0:
        return np.zeros((n, hidden))
    if hidden >= n:
        q, _ = np.linalg.qr(rng.standard_normal((hidden, n)))
        return scale * math.sqrt(hidden / n) * q.T
    q, _ = np.linalg.qr(rng.standard_normal((n, hidden)))
    return scale * q


def weight_bounds(gains: ResidualGains, w0_norm: float = 0.0) -> tuple[float, float]:
    """The proven bounds (W̄, V̄) of the tuning law: ‖Ŵ(t)‖_F ≤ W̄ = max(‖Ŵ(0)‖_F, 1/κ),
    ‖V̂(t) − V̂(0)‖_F ≤ V̄ = W̄/κ, for every input and every closed loop (continuous time).
    The sampled law (Heun's trapezoid) keeps them to O(dt²) per step while its leakage is
    resolved, dt F κ ‖e_f‖ ‖σ‖ ≲ 1 and dt G κ ‖e_f‖ ‖x‖ ≲ 1 (the set: F κ = 36 1/s, so
    ‖e_f‖ up to ~9 rad/s at 1 ms); docs/STUDY.md section 10 has the proof."""
    w_bar = max(float(w0_norm), 1.0 / gains.kappa)
    return w_bar, w_bar / gains.kappa


def _rate(W, V, V0, x, e_f, F, G, kappa):
    """Unchecked weight rates (see :func:`residual_rate`)."""
    a = V.T @ x
    s = np.tanh(a)
    d = 1.0 - s * s
    norm_ef = math.sqrt(e_f[0] * e_f[0] + e_f[1] * e_f[1])
    W_dot = F * (np.outer(s - d * a, e_f) - kappa * norm_ef * math.sqrt(s @ s) * W)
    V_dot = G * (np.outer(x, d * (W @ e_f)) - kappa * norm_ef * math.sqrt(x @ x) * (V - V0))
    return W_dot, V_dot


def residual_rate(W, V, V0, x, e_f, gains: ResidualGains):
    """Rates (Ŵ̇ (L, 2), V̂̇ (4, L)) of the tuning law (module docstring) [1/s].

    Raises
    ------
    ValueError
        An array of the wrong shape or not finite (the message names it).
    """
    if not isinstance(gains, ResidualGains):
        raise TypeError(f"gains must be a ResidualGains, got {type(gains).__name__}")
    L, n = gains.hidden, RESIDUAL_N_INPUTS
    W = _check(W, "W", (L, N_JOINTS))
    V = _check(V, "V", (n, L))
    V0 = _check(V0, "V0", (n, L))
    x = _check(x, "x", (n,))
    e_f = _check(e_f, "e_f", (N_JOINTS,))
    return _rate(W, V, V0, x, e_f, gains.F, gains.G, gains.kappa)


class _SlowTerms:
    """M11(θ, 0) + J and f1(θ, θ̇) of the design arm: the compiled plant's ``slow_terms``
    kernel, or :class:`~flex_plant_sim.singular.SingularPerturbation` (same numbers to
    rounding)."""

    def __init__(self, params, compiled: bool):
        from flex_plant_sim.model import ArmModel

        model = ArmModel(params)
        self._arm = self._sp = None
        if compiled:
            from flex_plant_sim.compiled import CompiledArm

            self._arm = CompiledArm(model)
        else:
            from flex_plant_sim.singular import SingularPerturbation

            self._sp = SingularPerturbation(model)

    def __call__(self, theta, theta_dot):
        if self._arm is not None:
            return self._arm.slow_terms(theta, theta_dot)
        return self._sp.slow_mass(theta), self._sp.slow_bias(theta, theta_dot)


class ResidualNNController:
    """The ``residual`` slow controller (module docstring).

    Parameters
    ----------
    params : flex_plant_sim.params.ArmParams
        The arm the nominal inverse dynamics believe in (its slow model).
    gains : ResidualGains, optional
        Default: the ``residual`` set.
    seed : int, optional
        Seed of the orthogonal V̂(0) (default 0).
    v_init : float, optional
        Overrides ``gains.v_init`` (0: V̂(0) = 0).
    compiled : bool, optional
        None (default): the numba kernel :func:`flex_slow_nn.kernels.residual_step` with
        the compiled plant's slow terms when numba works; False: the numpy reference of
        this module (the tests hold the two equal over whole runs); True: require numba.

    Notes
    -----
    Discretisation as :class:`flex_slow_nn.core.NNController`: Heun's trapezoid over the
    last period with the previous sample's (x, e_f), then ū with the new weights; the first
    call after construction or :meth:`reset` keeps the initial weights. A non-finite or
    mis-shaped input raises ValueError naming the field and leaves the state unchanged; an
    update that overflows raises FloatingPointError and leaves it unchanged.
    """

    def __init__(self, params, gains: ResidualGains | None = None, seed: int | None = None,
                 v_init: float | None = None, compiled: bool | None = None):
        from . import kernels

        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        use_kernel = kernels.AVAILABLE if compiled is None else bool(compiled)
        gains = ResidualGains() if gains is None else gains
        if not isinstance(gains, ResidualGains):
            raise TypeError(f"gains must be a ResidualGains, got {type(gains).__name__}")
        self._gains = gains
        self._kernel = kernels.residual_step if use_kernel else None
        self._terms = _SlowTerms(params, use_kernel)
        self._seed = 0 if seed is None else _check(seed, "seed", integer=True)
        scale = gains.v_init if v_init is None else _check(v_init, "v_init", nonnegative=True)
        self._v_scale = float(scale)
        self._V0 = orthogonal_init(self._seed, gains.hidden, self._v_scale)
        self._beta = gains.rate_mix
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Restore Ŵ = 0, V̂ = V̂(0) and forget the previous sample."""
        self._W = np.zeros((self._gains.hidden, N_JOINTS))
        self._V = self._V0.copy()
        self._prev = None
        self._e_f = np.zeros(N_JOINTS)
        self._f_hat = np.zeros(N_JOINTS)
        self._u_bar = np.zeros(N_JOINTS)
        self._z = math.sqrt(float(np.sum(self._V * self._V)))

    @property
    def gains(self) -> ResidualGains:
        """The controller's gains."""
        return self._gains

    @property
    def seed(self) -> int:
        """Seed of V̂(0)."""
        return self._seed

    @property
    def v_init(self) -> float:
        """Scale of the orthogonal V̂(0)."""
        return self._v_scale

    @property
    def W(self) -> np.ndarray:
        """Output-layer weights (L, 2) (a copy)."""
        return self._W.copy()

    @property
    def V(self) -> np.ndarray:
        """Input-layer weights (4, L) (a copy)."""
        return self._V.copy()

    @property
    def V0(self) -> np.ndarray:
        """V̂(0) (4, L) (a copy)."""
        return self._V0.copy()

    @property
    def e_f(self) -> np.ndarray:
        """Filtered error e_f of the last step [rad/s] (a copy)."""
        return self._e_f.copy()

    @property
    def f_hat(self) -> np.ndarray:
        """The network's share f̂ of the last ū [N m] (a copy)."""
        return self._f_hat.copy()

    @property
    def u_bar(self) -> np.ndarray:
        """The last slow torque [N m] (a copy)."""
        return self._u_bar.copy()

    @property
    def w_norm(self) -> float:
        """‖Ŵ‖_F (the kernel's sum of squares when compiled: the compiled chain's float)."""
        return math.sqrt(self._squares()[0])

    @property
    def v_norm(self) -> float:
        """‖V̂‖_F (as :attr:`w_norm`)."""
        return math.sqrt(self._squares()[1])

    def _squares(self):
        if self._kernel is not None:
            from .kernels import sq_norms_kernel

            return sq_norms_kernel(self._W, self._V)
        return float(np.sum(self._W * self._W)), float(np.sum(self._V * self._V))

    @property
    def v_change(self) -> float:
        """‖V̂ − V̂(0)‖_F."""
        return float(np.linalg.norm(self._V - self._V0))

    @property
    def z_norm(self) -> float:
        """‖Ẑ‖_F = √(‖Ŵ‖_F² + ‖V̂‖_F²)."""
        return self._z

    @property
    def bounds(self) -> tuple[float, float]:
        """(W̄, V̄) of :func:`weight_bounds` for this controller (Ŵ(0) = 0)."""
        return weight_bounds(self._gains)

    def hidden_spread(self, x) -> float:
        """max − min of σ(V̂ᵀx) at the input ``x`` (4,)."""
        s = np.tanh(self._V.T @ _check(x, "x", (RESIDUAL_N_INPUTS,)))
        return float(s.max() - s.min())

    # ------------------------------------------------------------------ step
    def _rate_error(self, state, theta_dot):
        if self._beta == 0.0:
            return theta_dot
        alpha_dot = getattr(state, "alpha_dot", None)
        if alpha_dot is None:
            raise ValueError("state.alpha_dot is needed (rate_mix > 0): the rotor rates "
                             "[rad/s], shape (2,)")
        alpha_dot = _check(alpha_dot, "state.alpha_dot", (N_JOINTS,))
        return (1.0 - self._beta) * theta_dot + self._beta * alpha_dot

    def step(self, state, reference, dt) -> np.ndarray:
        """Update the weights and return ū [N m] (2,).

        Parameters
        ----------
        state : object
            ``.theta`` [rad], ``.theta_dot`` [rad/s] and (β > 0) ``.alpha_dot`` [rad/s].
        reference : object
            ``.pos`` [rad], ``.vel`` [rad/s], ``.acc`` [rad/s²].
        dt : float
            Time since the previous call [s] (the control period), > 0.

        Raises
        ------
        ValueError
            A non-finite or mis-shaped input, or a slow model that is (state unchanged).
        FloatingPointError
            The weight update overflowed (state unchanged).
        """
        dt = _check_dt(dt)
        theta, theta_dot, pos, vel, acc = _read_inputs(state, reference)
        rate = self._rate_error(state, theta_dot)
        g = self._gains
        e = pos - theta
        e_dot = vel - rate
        e_f = e_dot + g.omega_n * e
        x = residual_input(vel, acc)
        M_s, f1 = self._terms(theta, theta_dot)
        if not (np.isfinite(M_s).all() and np.isfinite(f1).all()):
            raise ValueError("slow model: M11 + J or f1 is not finite at this state")
        has_prev = self._prev is not None
        x_prev, ef_prev = self._prev if has_prev else (x, e_f)
        if self._kernel is not None:
            W, V, u_bar, f_hat, z = self._kernel(
                self._W, self._V, self._V0, x_prev, ef_prev, has_prev, x, e_f, dt, g.F, g.G,
                g.kappa, M_s, f1, e, e_dot, acc, g.omega_n, g.K_z, g.Z_M)
        else:
            W, V = self._W, self._V
            if has_prev:
                W1, V1 = _rate(W, V, self._V0, x_prev, ef_prev, g.F, g.G, g.kappa)
                W2, V2 = _rate(W + dt * W1, V + dt * V1, self._V0, x, e_f, g.F, g.G, g.kappa)
                W = W + 0.5 * dt * (W1 + W2)
                V = V + 0.5 * dt * (V1 + V2)
            f_hat = W.T @ np.tanh(V.T @ x)
            z = math.sqrt(float(np.sum(W * W) + np.sum(V * V)))
            w = g.omega_n
            u_bar = (M_s @ (acc + 2.0 * w * e_dot + w * w * e) + f1 + f_hat
                     + g.K_z * (z + g.Z_M) * e_f)
        if not (np.isfinite(W).all() and np.isfinite(V).all() and np.isfinite(u_bar).all()):
            raise FloatingPointError("residual NN weight update produced non-finite values")
        self._W, self._V, self._z = W, V, float(z)
        self._prev = (x, e_f)
        self._e_f, self._f_hat, self._u_bar = e_f, f_hat, u_bar
        return u_bar
