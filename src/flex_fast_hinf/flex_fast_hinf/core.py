"""Fast controllers (ROS-free): the scheduled H∞ state feedback (SNHC) and LQR (SCLC).

Both read the plant state, form the fast state of the one-mode-per-link design model
relative to the quasi-steady manifold at the current slow variables and ū,

    z1 = [q11, q21] − q̄,   z3 = δ − δ̄,   ż1 ≈ [q̇11, q̇21],   ż3 ≈ δ̇

(the manifold's own rate of change is of the slow time scale and is neglected), and apply
the gain scheduled at the measured θ2. The first clamped-mass shape of each link is the same
function in the design model and in a plant with more modes, so q11 and q21 are read
directly. The H∞ controller runs the weight-filter states of W_t and W_s itself, discretised
exactly (zero-order hold) at the control period, and applies u_f = K_m(θ2) L [x_f; x_w]
(L the measurement selector of the design, eq. 59).

The quasi-steady manifold is computed by :class:`Manifold` from the manifold conditions
themselves (q̈ = 0, δ̈ = 0 in the full equations): with M = M(θ̄, 0), h = h(θ̄, 0, θ̄̇, 0),

    θ̄̈ = (M11 + J)⁻¹ (ū − h1),   K_s δ̄ = ū − J θ̄̈,   K_w q̄ = −M21 θ̄̈ − h2,

which equals :meth:`flex_plant_sim.singular.SingularPerturbation.manifold` (the H = M⁻¹
form of the paper's eqs. 22-23; the tests compare the two) at a fraction of its cost
(M and h from the compiled plant when numba is available).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from flex_plant_sim.params import ArmParams

from .design import (
    GainSchedule,
    HinfWeights,
    LQRWeights,
    design_hinf,
    design_lqr,
    design_model,
)

__all__ = ["HINF_SETS", "FastHinfController", "FastLQRController", "Manifold",
           "NoFastController", "make_fast_controller"]

#: The named H∞ weight sets: 'paper' (faithful), 'tuned', and 'residual' (the faithful
#: weights, the fast part of the residual set).
HINF_SETS = ("paper", "tuned", "residual")


class Manifold:
    """Quasi-steady manifold q̄(θ̄, θ̄̇, ū), δ̄(θ̄, θ̄̇, ū) of an arm model (module doc).

    Parameters
    ----------
    model : flex_plant_sim.model.ArmModel
        The model (any number of modes per link).
    compiled : bool or None
        Use the compiled plant's M and h (None: when numba is available).
    """

    def __init__(self, model, compiled: bool | None = None):
        self.model = model
        self.n = model.n
        self._J = np.diag(model.J).copy()
        self._ks = np.diag(model.K_s).copy()
        self._Kw_inv = np.linalg.inv(model.K_w)
        self._arm = None
        if compiled is None or compiled:
            try:
                from flex_plant_sim.compiled import CompiledArm

                self._arm = CompiledArm(model)
            except Exception:  # noqa: BLE001 - numba missing or broken: numpy model
                if compiled:
                    raise
        self._x = np.zeros(model.nx)
        self._half = model.nx // 2

    def _mass_bias(self, theta, theta_dot):
        if self._arm is not None:
            x = self._x
            x[0], x[1] = theta[0], theta[1]
            x[self._half], x[self._half + 1] = theta_dot[0], theta_dot[1]
            return self._arm.mass_bias(x)
        z = np.zeros(self.n)
        M = self.model.mass_matrix(theta, z)
        return M, self.model.bias(theta, z, theta_dot, z)

    def series(self, theta, theta_dot, u_bar):
        """(q̄ (N, n), δ̄ (N, 2) [rad]) of N rows of θ, θ̇ (N, 2) and ū (N, 2) [N m] (NaN
        where ū is not finite): two compiled calls with the compiled plant, else
        :meth:`__call__` row by row (the same expressions)."""
        theta, theta_dot, u_bar = (np.ascontiguousarray(a, dtype=float).reshape(-1, 2)
                                   for a in (theta, theta_dot, u_bar))
        rows = theta.shape[0]
        q_bar, delta_bar = np.empty((rows, self.n)), np.empty((rows, 2))
        if self._arm is not None:
            from .kernels import manifold_rows

            M, h = self._arm.rigid_mass_bias_rows(theta, theta_dot)
            manifold_rows(M, h, self._J, self._ks, np.ascontiguousarray(self._Kw_inv), u_bar,
                          q_bar, delta_bar)
            return q_bar, delta_bar
        for r in range(rows):
            if np.isfinite(u_bar[r]).all():
                q_bar[r], delta_bar[r] = self(theta[r], theta_dot[r], u_bar[r])
            else:
                q_bar[r], delta_bar[r] = np.nan, np.nan
        return q_bar, delta_bar

    def __call__(self, theta, theta_dot, u_bar):
        """(q̄ (n,), δ̄ (2,) [rad]) at the slow state and slow torque ū [N m]."""
        M, h = self._mass_bias(theta, theta_dot)
        a, b = M[0, 0] + self._J[0], M[0, 1]
        c, d = M[1, 0], M[1, 1] + self._J[1]
        r0, r1 = u_bar[0] - h[0], u_bar[1] - h[1]
        det = a * d - b * c  # (M11 + J) is symmetric positive definite: det > 0
        theta_dd = np.array([(d * r0 - b * r1) / det, (a * r1 - c * r0) / det])
        delta_bar = (np.asarray(u_bar, float) - self._J * theta_dd) / self._ks
        q_bar = self._Kw_inv @ (-M[2:, :2] @ theta_dd - h[2:])
        return q_bar, delta_bar


class _FastBase:
    """Shared part: the manifold, the fast state, input checks and the compiled step.

    With ``compiled`` None (default: when numba works) or True, ``step`` runs
    :func:`flex_fast_hinf.kernels.fast_step` (about 15 µs instead of 70-140 µs); False
    runs the numpy expressions of this module, the reference the tests hold it to.
    """

    _FIELDS = ("theta", "theta_dot", "q", "q_dot", "delta", "delta_dot")

    def __init__(self, params: ArmParams, schedule: GainSchedule, sp,
                 compiled: bool | None = None):
        from . import kernels

        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        self.params = params
        self.schedule = schedule
        self.sp = sp
        self.manifold = Manifold(sp.model, compiled=compiled)
        self.m = params.modes
        self.u_f = np.zeros(2)
        self.x_fast = np.zeros(8)
        use = kernels.AVAILABLE if compiled is None else bool(compiled)
        self._kernel = kernels.fast_step if use else None
        model = sp.model
        self._J = np.ascontiguousarray(np.diag(model.J), dtype=float)
        self._ks = np.ascontiguousarray(np.diag(model.K_s), dtype=float)
        # the plant's K_w (its modes, not the design's one per link) for q̄ of the plant
        self._Kw_inv = self.manifold._Kw_inv
        self._grid = np.ascontiguousarray(schedule.grid, dtype=float)
        self._gammas = np.asarray(schedule._gamma, dtype=float)
        self._nearest = 0
        self._shapes = {"theta": (2,), "theta_dot": (2,), "q": (2 * self.m,),
                        "q_dot": (2 * self.m,), "delta": (2,), "delta_dot": (2,)}

    def _period(self, state, u_bar, dt) -> float:
        """``dt`` as a float, checked (ValueError naming it otherwise)."""
        if not (type(dt) is float and dt > 0.0 and math.isfinite(dt)):
            self._check(state, u_bar, dt)  # raises for a bad dt; an int passes
            dt = float(dt)
        return dt

    def _compiled_step(self, state, u_bar, dt, K, L, x_w, Phi, Gam):
        """Run the kernel; returns (u_f, x_w, x_f) or raises as the numpy path does.

        Nothing is changed on an error: the caller stores the results only on return.
        """
        dt = self._period(state, u_bar, dt)
        arrays = []
        for name in self._FIELDS:
            v = getattr(state, name)
            if not (type(v) is np.ndarray and v.dtype == np.float64
                    and v.shape == self._shapes[name]):
                v = np.ascontiguousarray(v, dtype=float)
                if v.shape != self._shapes[name]:
                    raise ValueError(f"state.{name}: expected shape {self._shapes[name]}, "
                                     f"got {v.shape}")
            arrays.append(v)
        theta, theta_dot, q, q_dot, delta, delta_dot = arrays
        ub = u_bar if type(u_bar) is np.ndarray and u_bar.dtype == np.float64 \
            else np.asarray(u_bar, dtype=float)
        if ub.shape != (2,):
            self._check(state, u_bar, dt)
        M, h = self.manifold._mass_bias(theta, theta_dot)
        u_f, x_new, x_f, nearest, ok = self._kernel(
            M, h, self._J, self._ks, self._Kw_inv, theta[1], ub, q, self.m, delta, q_dot,
            delta_dot, self._grid, K, L, x_w, Phi, Gam)
        if not ok or not (math.isfinite(theta[0]) and math.isfinite(theta_dot[0])
                          and math.isfinite(theta_dot[1]) and np.isfinite(q).all()
                          and np.isfinite(q_dot).all() and math.isfinite(ub[0])
                          and math.isfinite(ub[1])):
            self._check(state, u_bar, dt)  # names the non-finite field
            raise FloatingPointError("fast controller: non-finite torque or filter state")
        self._nearest = nearest
        return u_f, x_new, x_f

    def fast_state(self, state, u_bar) -> np.ndarray:
        """Fast state x_f of the design model from the plant state (see module doc)."""
        q_bar, delta_bar = self.manifold(state.theta, state.theta_dot, u_bar)
        q1 = np.array([state.q[0], state.q[self.m]])
        qd1 = np.array([state.q_dot[0], state.q_dot[self.m]])
        return np.concatenate([q1 - q_bar, state.delta - delta_bar, qd1, state.delta_dot])

    @staticmethod
    def _check(state, u_bar, dt):
        if not (isinstance(dt, float | int) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a finite period > 0 [s], got {dt!r}")
        u_bar = np.asarray(u_bar, dtype=float)
        if u_bar.shape != (2,) or not np.isfinite(u_bar).all():
            raise ValueError(f"u_bar: expected 2 finite torques [N m], got {u_bar!r}")
        names = ("theta", "theta_dot", "q", "q_dot", "alpha", "alpha_dot", "delta",
                 "delta_dot")
        fields = [getattr(state, name) for name in names]
        if not np.isfinite(np.concatenate(fields)).all():
            for name, v in zip(names, fields, strict=True):
                if not np.isfinite(v).all():
                    raise ValueError(f"state.{name}: expected finite values")
        return u_bar


class FastHinfController(_FastBase):
    """Scheduled H∞ state-feedback fast controller (SNHC).

    Parameters
    ----------
    params : ArmParams
        Nominal arm (the design uses it with one mode per link); ``params.modes`` is the
        plant's number of modes (for reading q).
    weights : HinfWeights
        Design weights; default the paper's.
    n_grid : int
        θ̄2 grid points over [0, π] for scheduling.
    """

    def __init__(self, params: ArmParams | None = None, weights: HinfWeights | None = None,
                 n_grid: int = 13, compiled: bool | None = None):
        params = params if params is not None else ArmParams()
        self.weights = weights if weights is not None else HinfWeights.paper()
        sp = design_model(params)
        schedule = GainSchedule.build(lambda t: design_hinf(sp, t, self.weights), n_grid,
                                      cache_key=("hinf", sp.model.params.to_dict(),
                                                 self.weights))
        super().__init__(params, schedule, sp, compiled)
        # Filter system: ẋ_w = A_w x_w + B_w [u_f; y] with W_t on u_f (2), W_s on y (4).
        Ag = schedule.designs[0].plant[0]
        B2 = schedule.designs[0].plant[2]
        n_w = Ag.shape[0] - 8
        self._A_w = Ag[8:, 8:]
        self._B_w = np.hstack([B2[8:, :], Ag[8:, :4]])  # inputs [u_f (2), y (4)]
        self.n_w = n_w
        #: Measurement selector of eq. 59 (rows of the identity on [x_f, x_w]).
        self.L = schedule.L if schedule.L is not None else np.eye(8 + n_w)
        self._sel = np.flatnonzero(self.L.sum(axis=0) > 0)
        self._selector = bool(np.array_equal(self.L, np.eye(8 + n_w)[self._sel]))
        self._K_grid = np.ascontiguousarray(schedule._K, dtype=float)
        self._L_c = np.ascontiguousarray(self.L, dtype=float)
        self._dt = None
        self.reset()

    def reset(self) -> None:
        """Zero the weight-filter states and the last output."""
        self.x_w = np.zeros(self.n_w)
        self.u_f = np.zeros(2)
        self.gamma = float("nan")  # γ of the design in use (nearest grid point), after step()

    def _discretise(self, dt):
        if self._dt != dt:
            n, m = self.n_w, self._B_w.shape[1]
            big = np.zeros((n + m, n + m))
            big[:n, :n], big[:n, n:] = self._A_w, self._B_w
            E = expm(big * dt)
            self._Phi, self._Gam, self._dt = E[:n, :n], E[:n, n:], dt
        return self._Phi, self._Gam

    def step(self, state, u_bar, dt: float) -> np.ndarray:
        """Fast torque u_f [N m] for the plant ``state`` and slow torque ``u_bar``.

        Raises ValueError (naming the field) on non-finite input; no state is changed then.
        """
        if self._kernel is not None:
            Phi, Gam = self._discretise(self._period(state, u_bar, dt))
            u_f, self.x_w, self.x_fast = self._compiled_step(
                state, u_bar, dt, self._K_grid, self._L_c, self.x_w, Phi, Gam)
            self.u_f = u_f
            self.gamma = float(self._gammas[self._nearest])
            return u_f.copy()
        u_bar = self._check(state, u_bar, dt)
        x_f = self.fast_state(state, u_bar)
        K = self.schedule.gain(state.theta[1])
        x_g = np.concatenate([x_f, self.x_w])
        u_f = K @ (x_g[self._sel] if self._selector else self.L @ x_g)
        Phi, Gam = self._discretise(float(dt))
        self.x_w = Phi @ self.x_w + Gam @ np.concatenate([u_f, x_f[:4]])
        self.x_fast, self.u_f = x_f, u_f
        self.gamma = self.schedule.gamma(state.theta[1])
        return u_f.copy()


class FastLQRController(_FastBase):
    """Scheduled LQR fast controller (SCLC): u_f = −K_lqr(θ̄2) x_f."""

    def __init__(self, params: ArmParams | None = None, weights: LQRWeights | None = None,
                 n_grid: int = 13, compiled: bool | None = None):
        params = params if params is not None else ArmParams()
        self.weights = weights if weights is not None else LQRWeights()
        sp = design_model(params)
        schedule = GainSchedule.build(lambda t: design_lqr(sp, t, self.weights), n_grid,
                                      cache_key=("lqr", sp.model.params.to_dict(),
                                                 self.weights))
        super().__init__(params, schedule, sp, compiled)
        self._K_grid = np.ascontiguousarray(schedule._K, dtype=float)
        self._L_c = np.eye(8)
        self._x_w0, self._Phi0, self._Gam0 = np.zeros(0), np.zeros((0, 0)), np.zeros((0, 6))

    #: LQR has no γ (reported as NaN in diagnostics).
    gamma = float("nan")

    def reset(self) -> None:
        """Nothing to reset but the last output."""
        self.u_f = np.zeros(2)

    def step(self, state, u_bar, dt: float) -> np.ndarray:
        """Fast torque u_f [N m]; see :class:`FastHinfController`."""
        if self._kernel is not None:
            u_f, _, self.x_fast = self._compiled_step(state, u_bar, dt, self._K_grid,
                                                      self._L_c, self._x_w0, self._Phi0,
                                                      self._Gam0)
            self.u_f = u_f
            return u_f.copy()
        u_bar = self._check(state, u_bar, dt)
        x_f = self.fast_state(state, u_bar)
        self.x_fast = x_f
        self.u_f = self.schedule.gain(state.theta[1]) @ x_f
        return self.u_f.copy()


class NoFastController:
    """u_f = 0 (the ablation without a fast controller); same interface as the others."""

    gamma = float("nan")

    def reset(self) -> None:
        """Nothing to reset."""
        self.u_f = np.zeros(2)

    def step(self, state, u_bar, dt: float) -> np.ndarray:
        """Zero fast torque [N m]."""
        return np.zeros(2)


def make_fast_controller(kind: str, gains: str, params: ArmParams):
    """Build the fast controller the nodes and the offline loop share.

    Parameters
    ----------
    kind : {'hinf', 'lqr', 'none'}
        SNHC's H∞, SCLC's LQR, or no fast controller.
    gains : {'paper', 'tuned', 'residual'} or HinfWeights
        Weight set of the H∞ design (LQR has one documented set): 'paper' is the faithful
        set (:meth:`HinfWeights.paper`: the paper's weights in its fast time and scaled
        states, K_m on the 6 measured states), and so is 'residual' (that set keeps the
        faithful fast part); an :class:`HinfWeights` is used as given (e.g.
        :meth:`HinfWeights.paper_all_states` or :meth:`HinfWeights.paper_physical`).
    params : ArmParams
        The arm the design believes in; ``modes`` = the plant's modes per link.
    """
    if kind == "hinf":
        if isinstance(gains, HinfWeights):
            return FastHinfController(params, gains)
        if gains not in HINF_SETS:
            raise ValueError(f"gains: expected one of {', '.join(HINF_SETS)}, got {gains!r}")
        w = HinfWeights.tuned() if gains == "tuned" else HinfWeights.paper()
        return FastHinfController(params, w)
    if kind == "lqr":
        return FastLQRController(params, LQRWeights())
    if kind == "none":
        return NoFastController()
    raise ValueError(f"fast controller kind: expected 'hinf', 'lqr' or 'none', got {kind!r}")
