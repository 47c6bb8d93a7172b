"""The linearised composite loop (:func:`linearise_loop`, finite differences of the very
controller objects) and what the study reads from it: continuous and sampled poles, the
slow loop's stability margins on the link angle θ or the rotor angle α
(:func:`sensor_margins`, :func:`sensor_curves`), the fast-time mapping check
(:func:`mapping_check`), the fast designs over θ̄2 and the slowest pole of each
configuration."""

from __future__ import annotations

import math

import numpy as np

from flex_plant_sim.params import ArmParams

from .configs import DT, PAPER_EFFECTIVE_GAIN, Config, _by_name, _hinf_weights, make_stack
from .trajectories import _Ref

__all__ = [
    "SET_POSTURES",
    "continuous_poles",
    "discrete_eigs",
    "integral_action",
    "linearise_loop",
    "mapping_check",
    "sensor_curves",
    "sensor_margins",
    "set_margins",
    "slowest_pole",
]

#: Postures θ2 [rad] of the margins of a named set: the scenario's range 0 … π/6 and beyond.
SET_POSTURES = tuple(k * math.pi / 12 for k in (0, 1, 2, 3, 4, 6, 8, 10, 12))


# ==========================================================================================
# the linearised composite loop (finite differences of the very controller objects)
# ==========================================================================================
def _rest_state(model, theta2):
    x0 = np.zeros(model.nx)
    x0[1] = theta2
    x0[model.slices["alpha"]] = x0[model.slices["theta"]]
    return x0


def linearise_loop(stack, theta2: float, eps: float = 1e-7) -> dict:
    """Linearise plant and controllers of ``stack`` about rest at θ = α = [0, θ2].

    The plant ẋ = f(x, u) is differentiated by central differences of
    :meth:`ArmModel.accel` (modal damping and the rotor friction's slope included). The
    controllers are differentiated through their own ``step`` methods (reset before each
    call, reference held at the rest posture, the slow controller fed through
    :class:`~flex_slow_nn.factory.SensorView` with the stack's feedback): the slow torque
    ū = S x; the fast torque u_f = F_x x + F_u ū + F_w x_w and the fast output
    y = Y_x x + Y_u ū (the first four fast states, the W_s filter input); the H∞
    controller's filter ẋ_w = A_w x_w + B_w [u_f; y] from its own matrices. The NN weights
    stay at their initial values (Ŵ = 0: f̂ and its Jacobian vanish; the PD + robust term
    remains, with ‖Ẑ‖ = ‖V̂(0)‖).

    Returns
    -------
    dict
        ``A``, ``B`` (plant), ``S``, ``FX``, ``FU``, ``FW``, ``YX``, ``YU``, ``n_w`` and
        ``A_w``, ``B_w`` (when the fast controller has filters), ``x0``, ``theta2``,
        ``fast`` (the fast controller, for its discretisation).
    """
    from flex_plant_sim.types import ArmState
    from flex_slow_nn.factory import SensorView

    model = stack.sim.model
    nx = model.nx
    x0 = _rest_state(model, theta2)
    u0 = np.zeros(2)

    def d(f, z0, n):
        cols = []
        for i in range(n):
            e = np.zeros(n)
            e[i] = eps
            cols.append((np.asarray(f(z0 + e)) - np.asarray(f(z0 - e))) / (2 * eps))
        return np.array(cols).T

    A = d(lambda x: model.accel(x, u0), x0, nx)
    B = d(lambda u: model.accel(x0, u), u0, 2)
    ref = _Ref(0.0, x0[:2].copy(), np.zeros(2), np.zeros(2))
    slow, fast, fb = stack.slow, stack.fast, stack.feedback
    dt = DT

    def u_bar_of(x):
        slow.reset()
        st = ArmState.from_vector(x, model.m)
        return np.asarray(slow.step(SensorView(st, fb), ref, dt), float)

    n_w = len(getattr(fast, "x_w", ()))
    zw = np.zeros(n_w)

    def fast_of(x, ub, xw):
        fast.reset()
        if n_w:
            fast.x_w = xw.copy()
        uf = np.asarray(fast.step(ArmState.from_vector(x, model.m), ub, dt), float)
        y = np.asarray(getattr(fast, "x_fast", np.zeros(8)), float)[:4].copy()
        return np.concatenate([uf, y])

    S = d(u_bar_of, x0, nx)
    GX = d(lambda x: fast_of(x, u0, zw), x0, nx)
    GU = d(lambda u: fast_of(x0, u, zw), u0, 2)
    GW = d(lambda w: fast_of(x0, u0, w), zw, n_w) if n_w else np.zeros((6, 0))
    slow.reset()
    fast.reset()
    out = dict(A=A, B=B, S=S, FX=GX[:2], YX=GX[2:], FU=GU[:2], YU=GU[2:], FW=GW[:2],
               n_w=n_w, x0=x0, theta2=float(theta2), fast=fast)
    if n_w:
        out["A_w"], out["B_w"] = fast._A_w, fast._B_w
    return out


def _loop_maps(lin, kappa=1.0):
    """With ū = κ S x: u = C_u x + F_w x_w, u_f = C_f x + F_w x_w, y = C_y x."""
    S = kappa * lin["S"]
    Cf = lin["FX"] + lin["FU"] @ S
    Cy = lin["YX"] + lin["YU"] @ S
    return S + Cf, lin["FW"], Cf, Cy


def continuous_poles(lin: dict, kappa: float = 1.0) -> np.ndarray:
    """Poles [1/s] of the continuous-time loop of :func:`linearise_loop`, the slow gain
    scaled by ``kappa`` (ū = κ S x)."""
    A, B = lin["A"], lin["B"]
    Cu, FW, Cf, Cy = _loop_maps(lin, kappa)
    if not lin["n_w"] or not np.any(FW):
        # no filter, or filters the law does not read (6-state K_m): they are the
        # controller's internal modes only, left out
        return np.linalg.eigvals(A + B @ Cu)
    Aw, Bw = lin["A_w"], lin["B_w"]
    Acl = np.block([[A + B @ Cu, B @ FW],
                    [Bw[:, :2] @ Cf + Bw[:, 2:] @ Cy, Aw + Bw[:, :2] @ FW]])
    return np.linalg.eigvals(Acl)


def _zoh(A, B, h):
    from scipy.linalg import expm

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def discrete_eigs(lin: dict, h: float, kappa: float = 1.0, delay: int = 0) -> np.ndarray:
    """Eigenvalues of the one-period map of the sampled loop (zero-order hold, period
    ``h`` [s], exact plant discretisation; the H∞ filters discretised as the controller
    does), slow gain scaled by ``kappa``; ``delay`` = 1 answers state k with the
    measurement of state k − 1."""
    A, B = lin["A"], lin["B"]
    Ad, Bd = _zoh(A, B, h)
    Cu, FW, Cf, Cy = _loop_maps(lin, kappa)
    nx, n_w = A.shape[0], lin["n_w"]
    if n_w and not np.any(FW):
        n_w, FW = 0, np.zeros((2, 0))
    if n_w:
        Phi, Gam = lin["fast"]._discretise(float(h))
    else:
        Phi, Gam = np.zeros((0, 0)), np.zeros((0, 6))
    # z = [x, x_w] (the controller's filter is driven by the measurement it answers)
    if delay == 0:
        top = np.hstack([Ad + Bd @ Cu, Bd @ FW])
        bot = np.hstack([Gam[:, :2] @ Cf + Gam[:, 2:] @ Cy, Phi + Gam[:, :2] @ FW])
        return np.linalg.eigvals(np.vstack([top, bot]))
    # delayed: z = [x_k, x_(k-1), x_w]; u_k = C_u x_(k-1) + F_w x_w
    Z = np.zeros
    top = np.hstack([Ad, Bd @ Cu, Bd @ FW])
    mid = np.hstack([np.eye(nx), Z((nx, nx)), Z((nx, n_w))])
    bot = np.hstack([Z((n_w, nx)), Gam[:, :2] @ Cf + Gam[:, 2:] @ Cy, Phi + Gam[:, :2] @ FW])
    return np.linalg.eigvals(np.vstack([top, mid, bot]))


def slowest_pole(lin: dict, w_max: float = 30.0) -> dict:
    """The slowest-decaying closed-loop pole below ``w_max`` [rad/s] (continuous loop):
    ω_n, ζ, decay rate −Re λ [1/s] and period 2π/Im λ [s] (NaN when real)."""
    p = continuous_poles(lin)
    p = p[(np.abs(p) < w_max) & (np.abs(p) > 1e-6)]
    if not p.size:
        return dict(omega_n_rad_s=math.nan, zeta=math.nan, decay_per_s=math.nan,
                    period_s=math.nan)
    k = int(np.argmax(p.real))
    lam = p[k]
    wn = float(abs(lam))
    osc = abs(lam.imag) > 1e-9
    return dict(omega_n_rad_s=wn, zeta=float(-lam.real / wn), decay_per_s=float(-lam.real),
                period_s=float(2 * math.pi / abs(lam.imag)) if osc else math.nan)


def _growth(eigs_d, h):
    r = float(np.max(np.abs(eigs_d)))
    return r, math.log(r) / h if r > 0 else -math.inf


def _gain_limit(lin, K0, K_lo=1e-2, K_hi=1e4, h=None, n=61):
    """Largest static slow gain K (ū scaled from K0) below which the loop stays stable:
    scan [K_lo, K_hi] (log grid) for the first unstable K, then bisect. Continuous loop
    (``h`` None) or sampled at ``h``. Returns (K_limit or inf, frequency [rad/s] of the
    first unstable pole)."""
    def unstable(K):
        if h is None:
            p = continuous_poles(lin, K / K0)
            return bool(p.real.max() > 0), p[np.argmax(p.real)]
        ev = discrete_eigs(lin, h, K / K0)
        k = int(np.argmax(np.abs(ev)))
        return bool(abs(ev[k]) > 1.0), complex(np.log(ev[k]) / h)

    grid = np.logspace(math.log10(K_lo), math.log10(K_hi), n)
    prev = None
    for K in grid:
        bad, pole = unstable(K)
        if bad:
            if prev is None:
                return 0.0, abs(pole.imag)
            lo, hi = prev, K
            for _ in range(40):
                mid = math.sqrt(lo * hi)
                b, p = unstable(mid)
                lo, hi, pole = (lo, mid, p) if b else (mid, hi, pole)
                if hi / lo < 1 + 1e-4:
                    break
            return float(lo), float(abs(pole.imag))
        prev = K
    return math.inf, math.nan


def _period_limit(lin, kappa=1.0, h_lo=1e-7, h_hi=1e-3, n=41):
    """Largest sample period h (log scan then bisection) below which the sampled loop at
    slow gain ``kappa`` stays stable (radius < 1). NaN when it is unstable already at
    ``h_lo`` (typically: unstable in continuous time); ``h_hi`` when stable up to it."""
    def unstable(h):
        return bool(np.max(np.abs(discrete_eigs(lin, h, kappa))) > 1.0)

    grid = np.logspace(math.log10(h_lo), math.log10(h_hi), n)
    prev = None
    for h in grid:
        if unstable(h):
            if prev is None:
                return math.nan
            lo, hi = prev, h
            for _ in range(40):
                mid = math.sqrt(lo * hi)
                lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
                if hi / lo < 1 + 1e-3:
                    break
            return float(lo)
        prev = h
    return float(h_hi)


# ==========================================================================================
# the slow loop's sensor: stability margins
# ==========================================================================================
def _effective_gain(slow) -> float:
    """K_D + K_z (‖Ẑ(0)‖ + Z_M) of an NN (or PD) slow controller [N m s/rad] (joint 1)."""
    g = slow.gains
    return float(g.K_D[0] + g.K_z[0] * (slow.z_norm + g.Z_M))


def sensor_margins(theta2: float = 0.0, fast_sets=("paper", "tuned"), h: float = DT) -> dict:
    """Continuous-time and sampled stability margins of the slow loop closed on the link
    angle θ or the rotor angle α (the linearised composite loop of
    :func:`linearise_loop` at rest at θ = [0, θ2]).

    For each fast part in ``fast_sets`` (H∞ weight sets) and each feedback, with the NN's
    PD + robust term as the slow part (the network at its initial weights):

    - ``K_limit_continuous``: the static gain K on e_f [N m s/rad] up to which the
      continuous loop is stable (inf: stable over the whole scan to 1e4);
    - ``K_limit_sampled``: the same for the loop sampled at ``h``;
    - at the paper's gain (752.5) and at the tuned gain: the continuous growth rate (max
      Re λ) [1/s], the sampled spectral radius at ``h`` and its growth rate ln|λ|/h
      [1/s], and ``h_limit_s``: the largest sample period that keeps the sampled loop
      stable (NaN: unstable at any period, i.e. in continuous time), plus
      ``K_h_over_J`` = K h / J (the rotor's inertia J) and ``K_h_over_M`` (the slow
      inertia's smallest eigenvalue) at ``h``.

    Returns
    -------
    dict
        ``theta2_rad``, ``h_s``, ``paper_gain``, ``tuned_gain``, ``J_kgm2``, ``M_min_kgm2``
        and ``rows`` (one per fast set × feedback).
    """
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.singular import SingularPerturbation

    p = ArmParams()
    J = p.J_rotor
    M_min = float(np.min(np.linalg.eigvalsh(
        SingularPerturbation(ArmModel(p)).slow_mass(np.array([0.0, theta2])))))
    rows = []
    tuned_gain = None
    for fs in fast_sets:
        for fb in ("link", "rotor"):
            cfg = Config(f"pd_{fs}_{fb}", "", "pd", "hinf", gains="paper", hinf=fs,
                         feedback=fb)
            stack = make_stack(cfg)
            lin = linearise_loop(stack, theta2)
            K0 = _effective_gain(stack.slow)
            tuned = Config("t", "", "pd", "hinf", gains="tuned", hinf=fs, feedback=fb)
            tg = _effective_gain(make_stack(tuned).slow)
            tuned_gain = tg
            K_c, w_c = _gain_limit(lin, K0)
            K_s, w_s = _gain_limit(lin, K0, h=h)
            row = dict(fast=fs, feedback=fb, K_limit_continuous=K_c,
                       K_limit_continuous_freq_rad_s=w_c, K_limit_sampled=K_s,
                       K_limit_sampled_freq_rad_s=w_s)
            for tag, K in (("paper", K0), ("tuned", tg)):
                kap = K / K0
                pc = continuous_poles(lin, kap)
                r, g = _growth(discrete_eigs(lin, h, kap), h)
                row[f"{tag}_gain"] = K
                row[f"{tag}_continuous_max_re_per_s"] = float(pc.real.max())
                row[f"{tag}_sampled_radius"] = r
                row[f"{tag}_sampled_growth_per_s"] = g
                row[f"{tag}_h_limit_s"] = _period_limit(lin, kap)
                row[f"{tag}_K_h_over_J"] = K * h / J
                row[f"{tag}_K_h_over_M"] = K * h / M_min
            rows.append(row)
    return dict(theta2_rad=float(theta2), h_s=float(h), paper_gain=PAPER_EFFECTIVE_GAIN,
                tuned_gain=tuned_gain, J_kgm2=J, M_min_kgm2=M_min, rows=rows)


def sensor_curves(theta2: float = 0.0, fast: str = "paper") -> dict:
    """Curves behind the sensor margins (paper gain, fast part ``fast``): spectral radius
    and growth rate ln|λ|/h of the sampled loop against the period h (1 µs to 1 ms), and
    the continuous max Re λ against the static gain K, for both feedbacks."""
    out = dict(theta2_rad=float(theta2), fast=fast, h_s=list(np.logspace(-6, -3, 25)),
               K=list(np.logspace(-1, 3.5, 46)))
    for fb in ("link", "rotor"):
        stack = make_stack(Config("c", "", "pd", "hinf", gains="paper", hinf=fast,
                                  feedback=fb))
        lin = linearise_loop(stack, theta2)
        K0 = _effective_gain(stack.slow)
        rad, gro = [], []
        for h in out["h_s"]:
            r, g = _growth(discrete_eigs(lin, h), h)
            rad.append(r)
            gro.append(g)
        out[f"{fb}_radius"] = rad
        out[f"{fb}_growth_per_s"] = gro
        out[f"{fb}_continuous_max_re_per_s"] = [
            float(continuous_poles(lin, K / K0).real.max()) for K in out["K"]]
    return out


# ==========================================================================================
# the fast designs and the slowest poles of the configurations
# ==========================================================================================
def mapping_check(theta2: float = 0.5) -> dict:
    """The faithful paper design done in fast time and mapped back vs the same design done
    in physical time with the mapped weights (:meth:`HinfWeights.physical`), at one γ.

    Returns γ_opt of both, the relative difference of K∞ on the plant states at
    γ = 1.2 γ_opt, the relative difference of the closed-loop poles, and the independent
    (python-control) norms of both closed loops.
    """
    from flex_fast_hinf import synthesis as sy
    from flex_fast_hinf.design import (
        design_model,
        fast_time_plant,
        map_fast_to_physical,
        physical_plant,
    )

    sp = design_model(ArmParams())
    w = _hinf_weights("paper")
    pf, T = fast_time_plant(sp, theta2, w)
    pp = physical_plant(sp, theta2, w.physical(sp.mu, sp.epsilon))
    rf = sy.hinf_sf_synthesis(*pf, gamma_max=1e7)
    rp = sy.hinf_sf_synthesis(*pp, gamma_max=1e7)
    g = 1.2 * rf.gamma_opt
    r1 = sy.hinf_sf_riccati(*pf, g)
    plant1, K1 = map_fast_to_physical(pf, r1.K, T, sp.epsilon)
    r2 = sy.hinf_sf_riccati(*pp, g)
    p1 = np.sort_complex(np.linalg.eigvals(plant1[0] + plant1[2] @ K1))
    p2 = np.sort_complex(np.linalg.eigvals(pp[0] + pp[2] @ r2.K))
    return dict(theta2_rad=theta2, mu=sp.mu, epsilon=sp.epsilon,
                gamma_opt_fast_time=rf.gamma_opt, gamma_opt_physical_time=rp.gamma_opt,
                gamma_compared=g,
                K_plant_states_rel_diff=float(np.abs(K1[:, :8] - r2.K[:, :8]).max()
                                              / np.abs(K1[:, :8]).max()),
                poles_rel_diff=float(np.abs(p1 - p2).max() / np.abs(p1).max()),
                norm_fast_time=sy.closed_loop_hinf_norm(*pf, r1.K),
                norm_mapped=sy.closed_loop_hinf_norm(*plant1, K1),
                norm_physical_design=sy.closed_loop_hinf_norm(*pp, r2.K))


def _design_summary(gains: str, n_grid: int) -> dict:
    from flex_fast_hinf.design import design_table

    t = design_table(gains, ArmParams(), n_grid)
    for r in t["rows"]:
        for key in ("modes_design_full", "modes_design_applied", "modes_plant_applied"):
            if key in r:
                r[key] = [m for m in r[key] if m["kind"] == "oscillatory"]
    return t


def _config_poles(names, theta2: float = math.pi / 6, scan=(0.0, math.pi / 6, math.pi / 3,
                                                           math.pi / 2, 2 * math.pi / 3,
                                                           5 * math.pi / 6, math.pi)) -> dict:
    """Slowest closed-loop pole of each configuration at rest at the final posture, and a
    posture scan: the full linearised loop's max Re λ [1/s] (continuous) and spectral
    radius at its period, at rest at θ = [0, θ2] for θ2 in ``scan``."""
    out = {}
    by = _by_name()
    for n in names:
        stack = make_stack(by[n], seed=0)
        lin = linearise_loop(stack, theta2)
        sp = slowest_pole(lin)
        p = continuous_poles(lin)
        sp["max_re_per_s"] = float(p.real.max())
        r, g = _growth(discrete_eigs(lin, by[n].dt), by[n].dt)
        sp["sampled_radius"], sp["sampled_growth_per_s"] = r, g
        rows = []
        for t2 in scan:
            li = lin if t2 == theta2 else linearise_loop(stack, t2)
            pc = continuous_poles(li)
            k = int(np.argmax(pc.real))
            rr, gg = _growth(discrete_eigs(li, by[n].dt), by[n].dt)
            rows.append(dict(theta2_rad=float(t2), max_re_per_s=float(pc[k].real),
                             at_rad_s=float(abs(pc[k])), sampled_radius=rr))
        sp["posture_scan"] = rows
        out[n] = sp
    return out


# ==========================================================================================
# the margins of a named set, and the integral action of the NN's output layer
# ==========================================================================================
def set_margins(config: str = "residual", postures=SET_POSTURES, periods=(1e-3, 2e-3),
                h_max: float = 2e-2) -> dict:
    """Stability margins of configuration ``config`` (:data:`~flex_analysis.study.configs.
    CONFIGS`) linearised at rest at θ = [0, θ2] for each posture (:func:`linearise_loop`;
    the network at its initial weights: for the residual set f̂ and its Jacobian vanish
    there, so this is the loop exactly).

    Per posture: the continuous loop's max Re λ [1/s] and its |λ| [rad/s]; for each period
    h in ``periods`` the sampled spectral radius, and with one period of delay; the gain
    margin, the factor by which the whole slow feedback ∂ū/∂x can be scaled before the loop
    is unstable (:func:`_gain_limit` on the factor; continuous and sampled at the first
    period; inf when stable up to 1e4), and the lower one (the factor below which it is
    unstable, 0 when stable down to 1e-2); and ``h_limit_s``, the largest period up to
    ``h_max`` that keeps the sampled loop stable (:func:`_period_limit`).
    """
    from .configs import _by_name

    stack = make_stack(_by_name()[config], seed=0)
    rows = []
    for t2 in postures:
        lin = linearise_loop(stack, t2)
        pc = continuous_poles(lin)
        k = int(np.argmax(pc.real))
        row = dict(theta2_rad=float(t2), continuous_max_re_per_s=float(pc[k].real),
                   continuous_at_rad_s=float(abs(pc[k])))
        for h in periods:
            tag = f"{1e3 * h:g}ms"
            r, g = _growth(discrete_eigs(lin, h), h)
            row[f"radius_{tag}"], row[f"growth_{tag}_per_s"] = r, g
            row[f"radius_delay1_{tag}"] = _growth(discrete_eigs(lin, h, delay=1), h)[0]
        up_c, w_c = _gain_limit(lin, 1.0)
        up_s, w_s = _gain_limit(lin, 1.0, h=periods[0])
        row.update(gain_margin_continuous=up_c, gain_margin_continuous_at_rad_s=w_c,
                   gain_margin_sampled=up_s, gain_margin_sampled_at_rad_s=w_s,
                   h_limit_s=_period_limit(lin, 1.0, h_hi=h_max))
        rows.append(row)
    tags = [f"{1e3 * h:g}ms" for h in periods]
    return dict(name=config, postures_rad=[float(t) for t in postures],
                periods_s=[float(h) for h in periods], h_max_s=float(h_max), rows=rows,
                max_continuous_re_per_s=max(r["continuous_max_re_per_s"] for r in rows),
                max_radius={t: max(r[f"radius_{t}"] for r in rows) for t in tags},
                max_radius_delay1={t: max(r[f"radius_delay1_{t}"] for r in rows)
                                   for t in tags},
                min_gain_margin_sampled=min(r["gain_margin_sampled"] for r in rows),
                min_h_limit_s=min(r["h_limit_s"] for r in rows))


#: The loops of :func:`integral_action`: name -> (slow kind, gains, fast, H∞ set, Λ).
INTEGRAL_LOOPS = {
    "nn_pd_tuned_hinf": ("pd", "tuned", "hinf", "tuned", 1.5),
    "nn_pd_paper_hinf": ("pd", "tuned", "hinf", "paper", 1.5),
    "nn_pd_lqr": ("pd", "tuned", "lqr", "tuned", 1.5),
    "nn_pd_no_fast": ("pd", "tuned", "none", "tuned", 1.5),
    "ct_paper_hinf": ("computed_torque", "tuned", "hinf", "paper", 4.0),
    "ct_lqr": ("computed_torque", "tuned", "lqr", "tuned", 4.0),
}


def _integral_poles(lin, K_I: float, Lam: float) -> np.ndarray:
    """Continuous poles of the loop of :func:`linearise_loop` with ū = S x + K_I z and
    ż = e_f = −(θ̇ + Λ θ) (+ the reference's constant): the output layer of the NN with a
    frozen σ̂, whose f̂ integrates e_f with the gain K_I = F ‖σ̂‖²."""
    A, B, S = lin["A"], lin["B"], lin["S"]
    nx, n_w = A.shape[0], lin["n_w"]
    C = np.zeros((2, nx))
    half = nx // 2
    C[0, 0] = C[1, 1] = -Lam
    C[0, half] = C[1, half + 1] = -1.0
    Sz = np.hstack([S, np.zeros((2, n_w)), K_I * np.eye(2)])
    Ex = np.hstack([np.eye(nx), np.zeros((nx, n_w + 2))])
    Ew = np.hstack([np.zeros((n_w, nx)), np.eye(n_w), np.zeros((n_w, 2))])
    uf = lin["FX"] @ Ex + lin["FU"] @ Sz + lin["FW"] @ Ew
    y = lin["YX"] @ Ex + lin["YU"] @ Sz
    rows = [A @ Ex + B @ (Sz + uf)]
    if n_w:
        rows.append(lin["A_w"] @ Ew + lin["B_w"][:, :2] @ uf + lin["B_w"][:, 2:] @ y)
    rows.append(C @ Ex)
    Acl = np.vstack(rows)
    if n_w and not np.any(lin["FW"]):  # filters the law does not read: left out
        keep = [i for i in range(Acl.shape[0]) if not nx <= i < nx + n_w]
        Acl = Acl[np.ix_(keep, keep)]
    return np.linalg.eigvals(Acl)


def integral_action(loops=tuple(INTEGRAL_LOOPS), theta2s=(0.0, math.pi / 6),
                    K_I=(1.0, 3.0, 10.0, 30.0, 60.0, 100.0, 200.0, 370.0, 600.0, 1000.0),
                    w_slow: float = 200.0) -> dict:
    """Why the NN's learning destabilises the loop: its output layer with a frozen σ̂ is an
    integral on e_f of gain K_I = F(1 + Σσ_j²) (≈ 3.7 F with the tuned V̂(0); 370 at
    F = 100). For each loop of :data:`INTEGRAL_LOOPS` (the slow part's feedback S at rest
    plus that integral) and posture: the largest Re λ [1/s] of the poles below ``w_slow``
    [rad/s] and its |λ|, per K_I [N m/(rad s)... per unit e_f]."""
    out = dict(K_I=list(K_I), theta2_rad=list(theta2s), w_slow_rad_s=w_slow, loops={})
    for name in loops:
        slow, gains, fast, hinf, lam = INTEGRAL_LOOPS[name]
        stack = make_stack(Config(name, "", slow, fast, gains=gains, hinf=hinf))
        rows = []
        for t2 in theta2s:
            lin = linearise_loop(stack, t2)
            for ki in K_I:
                p = _integral_poles(lin, ki, lam)
                sl = p[np.abs(p) < w_slow]
                k = int(np.argmax(sl.real))
                rows.append(dict(theta2_rad=float(t2), K_I=float(ki),
                                 slow_max_re_per_s=float(sl[k].real),
                                 slow_at_rad_s=float(abs(sl[k]))))
        out["loops"][name] = dict(Lambda=lam, rows=rows)
    return out
