"""Arm fast designs (H∞ and LQR) and their scheduling over θ̄2."""

import control
import numpy as np
import pytest

from flex_fast_hinf.core import FastHinfController
from flex_fast_hinf.design import (
    GainSchedule,
    HinfWeights,
    LQRWeights,
    design_hinf,
    design_lqr,
    design_model,
)
from flex_plant_sim.params import ArmParams

SP = design_model(ArmParams())


def oscillatory_damping(poles):
    osc = poles[np.abs(poles.imag) > 1.0]
    return -osc.real / np.abs(osc)


@pytest.fixture(scope="module")
def tuned_controller():
    return FastHinfController(ArmParams(), HinfWeights.tuned())


def test_tuned_hinf_design_checks_at_every_scheduled_theta2(tuned_controller):
    for d in tuned_controller.schedule.designs:
        res = d.riccati
        assert res.ok, res.reason
        assert np.linalg.eigvalsh(res.P).min() > 0  # P ≻ 0
        assert d.poles.real.max() < 0  # closed loop Hurwitz
        Ag, B1, B2, C1, D12 = d.plant
        # Independent norm (python-control / slycot ab13dd) of the closed loop.
        D_cl = np.zeros((C1.shape[0], B1.shape[1]))
        sys_cl = control.ss(Ag + B2 @ d.K, B1, C1 + D12 @ d.K, D_cl)
        n_ctrl = control.linfnorm(sys_cl)[0]
        assert n_ctrl == pytest.approx(d.hinf_norm, rel=1e-4)
        assert n_ctrl <= d.gamma * (1 + 1e-6)
        assert d.gamma_opt <= d.gamma
        # The tuned weights damp every fast mode of the design model (measured min ζ 0.091).
        assert oscillatory_damping(d.poles[np.abs(d.poles) < 5e3]).min() > 0.08


def test_lqr_design_is_the_riccati_optimum_applied_as_u_equals_k_x():
    """Closed-loop facts of the LQR design, independent of how it was computed: with the
    Riccati solution P (scipy's solver here), K = −R⁻¹BᵀP (the u = K x convention), A + BK
    is Hurwitz, and the cost xᵀPx is what the closed loop accumulates from x(0).

    The accumulated cost is integrated exactly: over a short h (|λ|max h ≤ 0.25) the state
    map Φ = e^{A_cl h} and the cost matrix S = ∫₀^h e^{A_clᵀs} Q_K e^{A_cl s} ds come from
    one matrix exponential (Van Loan), and the horizon is doubled, S ← S + Φᵀ S Φ,
    Φ ← Φ², until it spans 20 time constants of the slowest pole (a Radau integration of
    the same quantity took a minute; this takes milliseconds)."""
    from scipy.linalg import expm, solve_continuous_are

    w = LQRWeights()
    for theta2 in (0.3, 2.0):
        d = design_lqr(SP, theta2, w)
        A, B = d.A_f, d.B_f
        Q, R = np.diag([w.q_pos] * 4 + [w.q_vel] * 4), w.r * np.eye(2)
        P = solve_continuous_are(A, B, Q, R)
        np.testing.assert_allclose(d.K, -np.linalg.solve(R, B.T @ P), rtol=1e-6,
                                   atol=1e-9 * np.abs(d.K).max())
        Acl = A + B @ d.K
        assert np.linalg.eigvals(Acl).real.max() < 0
        np.testing.assert_allclose(np.sort_complex(d.poles),
                                   np.sort_complex(np.linalg.eigvals(Acl)), rtol=1e-9)
        x0 = np.r_[1e-3, -1e-3, 2e-3, 0.0, 0.0, 0.0, 0.0, 0.0]
        Qk = Q + d.K.T @ R @ d.K

        lam = np.linalg.eigvals(Acl)
        tau = 20.0 / np.abs(lam.real).min()
        h = 0.25 / np.abs(lam).max()
        vl = np.zeros((16, 16))
        vl[:8, :8], vl[:8, 8:], vl[8:, 8:] = -Acl.T, Qk, Acl
        E = expm(vl * h)
        Phi = E[8:, 8:]
        S = Phi.T @ E[:8, 8:]
        while h < tau:
            S = S + Phi.T @ S @ Phi
            Phi = Phi @ Phi
            h *= 2.0
        assert x0 @ S @ x0 == pytest.approx(x0 @ P @ x0, rel=1e-4)


def test_schedule_interpolates_and_folds():
    sched = GainSchedule.build(lambda t: design_lqr(SP, t, LQRWeights()), n_grid=7)
    for d in sched.designs:
        assert np.allclose(sched.gain(d.theta2), d.K_m)
        assert np.allclose(sched.gain(-d.theta2), d.K_m)  # H depends on cos θ2
    mid = 0.5 * (sched.grid[1] + sched.grid[2])
    direct = design_lqr(SP, mid, LQRWeights()).K
    interp = sched.gain(mid)
    # Interpolation error is small against the gain itself (a design fact, not a formula).
    assert np.abs(interp - direct).max() < 0.05 * np.abs(direct).max()


# ---------------------------------------------------------------------------------------
# the faithful paper set: weights in the paper's fast time on scaled states
# ---------------------------------------------------------------------------------------
def test_paper_faithful_design_checks():
    """Measured: γ_opt = 112.8 / 62.05 / 40.06 at θ̄2 = 0 / 0.5 / π/2 (the audit's 113/62/40)."""
    for theta2, g_opt in ((0.0, 112.76), (0.5, 62.05), (np.pi / 2, 40.06)):
        d = design_hinf(SP, theta2, HinfWeights.paper())
        assert d.riccati.ok, d.riccati.reason
        assert d.gamma_opt == pytest.approx(g_opt, rel=2e-3)
        assert d.poles.real.max() < 0  # the physical-time closed loop under K∞ is Hurwitz
        # independent norm (slycot) of the physical-time closed loop: ≤ γ of the design
        assert d.hinf_norm <= d.gamma * (1 + 1e-4)
        assert d.hinf_norm >= d.gamma_opt * (1 - 1e-3)  # nothing beats the optimum
        # the joint modes stay almost undamped under the faithful weights
        assert oscillatory_damping(d.poles).min() < 1e-3


def test_fast_time_design_mapped_back_equals_the_physical_time_design():
    """Same design two ways: synthesis in fast time on ξ = z/μ mapped back with K∞,f T, and
    synthesis in physical time with W_t = 25μ s²/(s + 10/ε)², W_s = 5/(εs + 0.01)."""
    from flex_fast_hinf import synthesis as sy
    from flex_fast_hinf.design import fast_time_plant, map_fast_to_physical, physical_plant

    w = HinfWeights.paper()
    wp = w.physical(SP.mu, SP.epsilon)
    assert wp.wt_gain == pytest.approx(25 * SP.mu) and wp.wt_corner == pytest.approx(
        10 / SP.epsilon)
    assert wp.ws_gain / wp.ws_pole == pytest.approx(5 / 0.01)  # 5/(εs + 0.01) at s = 0
    theta2 = 0.5
    pf, T = fast_time_plant(SP, theta2, w)
    pp = physical_plant(SP, theta2, wp)
    rf = sy.hinf_sf_synthesis(*pf, gamma_max=1e7)
    rp = sy.hinf_sf_synthesis(*pp, gamma_max=1e7)
    assert rf.ok and rp.ok
    assert rp.gamma_opt == pytest.approx(rf.gamma_opt, rel=2e-4)  # bisection rtol 1e-4
    g = 1.2 * rf.gamma_opt
    r1, r2 = sy.hinf_sf_riccati(*pf, g), sy.hinf_sf_riccati(*pp, g)
    assert r1.ok and r2.ok
    plant1, K1 = map_fast_to_physical(pf, r1.K, T, SP.epsilon)
    # K∞ on the plant states x_f = [z, ż] is realisation-independent: the same law
    np.testing.assert_allclose(K1[:, :8], r2.K[:, :8], rtol=1e-3,
                               atol=1e-3 * np.abs(K1[:, :8]).max())
    p1 = np.sort_complex(np.linalg.eigvals(plant1[0] + plant1[2] @ K1))
    p2 = np.sort_complex(np.linalg.eigvals(pp[0] + pp[2] @ r2.K))
    assert np.abs(p1 - p2).max() < 1e-6 * np.abs(p1).max()
    # fast-time poles are ε times the physical ones
    pf_cl = np.sort_complex(np.linalg.eigvals(pf[0] + pf[2] @ r1.K))
    np.testing.assert_allclose(np.sort_complex(pf_cl / SP.epsilon), p1, rtol=1e-6, atol=1e-9)
    # the time scale leaves ‖T_zw‖∞ unchanged (independent slycot norm of both loops)
    n_f = sy.closed_loop_hinf_norm(*pf, r1.K)
    n_p = sy.closed_loop_hinf_norm(*plant1, K1)
    assert n_p == pytest.approx(n_f, rel=1e-5) and n_f < g


def test_paper_in_physical_time_is_the_literal_reading():
    """The paper's W_t = 25 s²/(s+10)² applied in physical time puts control at 25x over
    every flexible mode: no admissible γ at θ̄2 = 0, γ_opt > 1e3 elsewhere, ζ ≈ 0."""
    with pytest.raises(RuntimeError, match="no admissible gamma"):
        design_hinf(SP, 0.0, HinfWeights.paper_physical())
    d = design_hinf(SP, 0.6, HinfWeights.paper_physical())
    assert d.riccati.ok
    assert d.hinf_norm <= d.gamma * (1 + 1e-6)
    assert d.gamma_opt > 1e3
    assert oscillatory_damping(d.poles).min() < 1e-3


def test_six_state_measured_gain_and_controller():
    """K_m of eq. 59 with L a selector is K∞'s selected columns, and the controller
    applies exactly that: the weight-filter states it does not measure do not enter."""
    from flex_fast_hinf.design import PAPER_MEASURED, measured_selector

    d = design_hinf(SP, 0.3, HinfWeights.paper())
    assert d.K_m.shape == (2, 6) and d.L.shape == (6, 16)
    L = measured_selector(PAPER_MEASURED, 16, 4, 4)
    idx = [0, 1, 2, 3, 6, 7]  # z1, z3, ż3
    np.testing.assert_array_equal(L, np.eye(16)[idx])
    np.testing.assert_allclose(d.K_m, d.K[:, idx], rtol=1e-12)
    full = design_hinf(SP, 0.3, HinfWeights.paper_all_states())
    np.testing.assert_allclose(full.K_m, d.K, rtol=1e-12)
    # the closed design loop under the 6-state law: poles of A + B2 K_m L, by hand
    Ag, _, B2, _, _ = d.plant
    Kfull = np.zeros((2, 16))
    Kfull[:, idx] = d.K_m
    np.testing.assert_allclose(np.sort_complex(d.poles_measured),
                               np.sort_complex(np.linalg.eigvals(Ag + B2 @ Kfull)), rtol=1e-9)


def test_controller_applies_k_m_to_the_measured_states():
    from types import SimpleNamespace as NS

    ctrl = FastHinfController(ArmParams(modes=1), HinfWeights.paper(), n_grid=3)
    rng = np.random.default_rng(3)
    st = NS(theta=np.array([0.1, 0.0]), theta_dot=np.zeros(2), q=rng.normal(0, 1e-3, 2),
            q_dot=rng.normal(0, 1e-2, 2), alpha=np.array([0.1, 0.0]) + 1e-3,
            alpha_dot=np.array([0.02, -0.01]))
    st.delta = st.alpha - st.theta
    st.delta_dot = st.alpha_dot - st.theta_dot
    ctrl.reset()
    ctrl.x_w = rng.normal(size=ctrl.n_w)  # unmeasured: must not change u_f
    u = ctrl.step(st, np.zeros(2), 1e-3)
    x_f = ctrl.x_fast
    K = ctrl.schedule.gain(0.0)
    np.testing.assert_allclose(u, K @ x_f[[0, 1, 2, 3, 6, 7]], rtol=1e-12)


def test_manifold_solves_the_fast_equations_at_rest():
    """On the quasi-steady manifold the full model's fast accelerations vanish: with
    q = q̄, δ = δ̄, q̇ = 0, α̇ = θ̇ and u = ū, ArmModel.accel gives q̈ = 0 and α̈ = θ̈
    (an independent fact), and Manifold equals SingularPerturbation.manifold."""
    from flex_fast_hinf.core import Manifold
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.singular import SingularPerturbation

    model = ArmModel(ArmParams())
    sp = SingularPerturbation(model)
    rng = np.random.default_rng(0)
    for compiled in (True, False):
        man = Manifold(model, compiled=compiled if compiled is False else None)
        for _ in range(4):
            th, thd, ub = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
            q_bar, d_bar = man(th, thd, ub)
            q_ref, d_ref = sp.manifold(th, thd, ub)
            np.testing.assert_allclose(q_bar, q_ref, rtol=1e-10, atol=1e-14)
            np.testing.assert_allclose(d_bar, d_ref, rtol=1e-10, atol=1e-14)
    # The fast accelerations at q = q̄, δ = δ̄, q̇ = 0, α̇ = θ̇ vanish to first order: scaling
    # ū by s and θ̇ by √s leaves a residual of order s² (measured: 1.2e-3 at s = 0.1,
    # 1.2e-5 at s = 0.01), far below the accelerations themselves (order s).
    man = Manifold(model)
    th, thd0, ub0 = np.array([0.2, 0.7]), np.array([0.05, -0.03]), np.array([0.02, -0.01])
    half = model.nx // 2
    res, acc = [], []
    for scale in (0.1, 0.01):
        thd, ub = thd0 * np.sqrt(scale), ub0 * scale
        q_bar, d_bar = man(th, thd, ub)
        x = np.concatenate([th, q_bar, th + d_bar, thd, np.zeros(model.n), thd])
        xd = model.accel(x, ub)
        qdd, thdd, add = xd[half + 2: half + 6], xd[half: half + 2], xd[half + 6: half + 8]
        res.append(max(np.abs(qdd).max(), np.abs(add - thdd).max()))
        acc.append(np.abs(thdd).max())
    assert res[0] / res[1] > 50  # quadratic, not linear, in the scale
    assert res[1] < 5e-3 * acc[1]  # measured 2.1e-3


def test_closed_loop_modes_and_design_table():
    from flex_fast_hinf.design import closed_loop_modes, design_table

    modes = closed_loop_modes([-1 + 10j, -1 - 10j, -3.0])
    assert [m["kind"] for m in modes] == ["real", "oscillatory"]
    assert modes[1]["omega_n_rad_s"] == pytest.approx(np.hypot(1, 10))
    assert modes[1]["zeta"] == pytest.approx(1 / np.hypot(1, 10))
    t = design_table("paper", n_grid=2)
    assert t["weights"]["time_scale"] == "fast" and len(t["rows"]) == 2
    r0 = t["rows"][0]
    assert r0["gamma_opt"] == pytest.approx(112.76, rel=2e-3) and r0["n_measured"] == 6
    assert r0["stable_design_full"] and r0["min_zeta_design_full"] < 1e-3
    lit = design_table("paper_physical", n_grid=2)
    assert "error" in lit["rows"][0]  # θ̄2 = 0: no admissible γ


@pytest.mark.parametrize("kind", ["hinf", "lqr"])
def test_compiled_step_equals_numpy_reference_in_closed_loop(kind):
    """The numba fast step (default) against the numpy expressions of core: a 1.5 s
    closed loop on the 2-mode plant, slow torque a PD written here, θ2 swept across the
    schedule's grid points (interpolation and γ lookup), tolerance at rounding level."""
    from flex_fast_hinf import kernels
    from flex_fast_hinf.core import FastLQRController
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.sim import Simulator

    if not kernels.AVAILABLE:
        pytest.skip("numba not installed")
    p = ArmParams()
    make = {"hinf": lambda c: FastHinfController(p, HinfWeights.tuned(), compiled=c),
            "lqr": lambda c: FastLQRController(p, compiled=c)}[kind]
    runs = []
    for compiled in (None, False):
        ctrl = make(compiled)
        assert (ctrl._kernel is None) == (compiled is False)
        sim = Simulator(ArmModel(p))
        sim.reset()
        us, gammas = [], []
        for k in range(1500):
            t = k * 1e-3
            target = np.array([0.3 * t, 2.0 * t])  # θ2 crosses 6 of the 13 grid points
            st = sim.state
            u_bar = 0.8 * (target - st.theta) - 0.3 * st.theta_dot
            u_f = ctrl.step(st, u_bar, 1e-3)
            us.append(u_f)
            gammas.append(ctrl.gamma)
            sim.step(u_bar + u_f, 1e-3)
        runs.append((np.array(us), np.array(gammas), sim.state.theta))
    (u_c, g_c, th_c), (u_n, g_n, th_n) = runs
    assert np.abs(u_n).max() > 1e-3  # the fast loop did act
    assert th_n[1] > 1.5
    np.testing.assert_allclose(u_c, u_n, rtol=0, atol=1e-10 * np.abs(u_n).max())
    np.testing.assert_array_equal(g_c, g_n)
    np.testing.assert_allclose(th_c, th_n, rtol=1e-9)


@pytest.mark.parametrize("compiled", [None, False])
def test_bad_input_names_the_field_and_changes_nothing(compiled):
    from types import SimpleNamespace as NS

    ctrl = FastHinfController(ArmParams(), HinfWeights.tuned(), n_grid=3, compiled=compiled)
    m = ctrl.m

    def state(**bad):
        fields = dict(theta=np.array([0.1, 0.4]), theta_dot=np.zeros(2),
                      q=np.full(2 * m, 1e-4), q_dot=np.zeros(2 * m),
                      alpha=np.array([0.1, 0.4]) + 1e-3, alpha_dot=np.zeros(2),
                      delta=np.full(2, 1e-3), delta_dot=np.zeros(2))
        fields.update(bad)
        return NS(**fields)

    for _ in range(3):
        ctrl.step(state(), np.array([0.1, 0.0]), 1e-3)
    x_w, u_f = ctrl.x_w.copy(), ctrl.u_f.copy()
    for name in ("theta", "theta_dot", "q", "q_dot", "delta", "delta_dot"):
        bad = state()
        v = getattr(bad, name).copy()
        v[-1] = np.nan
        setattr(bad, name, v)
        with pytest.raises(ValueError, match=rf"^state\.{name}\b"):
            ctrl.step(bad, np.array([0.1, 0.0]), 1e-3)
    with pytest.raises(ValueError, match=r"^u_bar\b"):
        ctrl.step(state(), np.array([np.inf, 0.0]), 1e-3)
    with pytest.raises(ValueError, match=r"^dt\b"):
        ctrl.step(state(), np.array([0.1, 0.0]), float("nan"))
    np.testing.assert_array_equal(ctrl.x_w, x_w)
    np.testing.assert_array_equal(ctrl.u_f, u_f)


def test_manifold_series_equals_the_rows():
    """Manifold.series (two compiled calls for a whole run, what the study's metrics use)
    against Manifold.__call__ row by row, with NaN rows where ū is not finite."""
    from flex_fast_hinf.core import Manifold
    from flex_plant_sim.model import ArmModel

    rng = np.random.default_rng(2)
    n = 300
    th, thd, ub = rng.uniform(-3, 3, (n, 2)), rng.uniform(-2, 2, (n, 2)), rng.normal(size=(n, 2))
    ub[[5, 17], 1] = np.nan
    for modes in (1, 2, 3):
        model = ArmModel(ArmParams(modes=modes))
        for compiled in (None, False):
            man = Manifold(model, compiled=compiled)
            q, d = man.series(th, thd, ub)
            assert q.shape == (n, 2 * modes) and d.shape == (n, 2)
            assert np.isnan(q[[5, 17]]).all() and np.isnan(d[[5, 17]]).all()
            for r in range(n):
                if r in (5, 17):
                    continue
                qr, dr = man(th[r], thd[r], ub[r])
                np.testing.assert_allclose(q[r], qr, rtol=1e-13, atol=1e-16)
                np.testing.assert_allclose(d[r], dr, rtol=1e-13, atol=1e-16)


# ---------------------------------------------------------------------------------------
# the on-disk schedule cache
# ---------------------------------------------------------------------------------------
def test_schedule_cache_reads_back_and_keys_on_inputs(tmp_path, monkeypatch):
    """A second build with the same key designs nothing and returns the same gains; another
    key, a changed code hash or a damaged file designs again."""
    import flex_fast_hinf.design as design

    def where(key, n_grid):
        name = abs(hash(repr((key, n_grid, design._design_code_version()))))
        return tmp_path / f"{name}.pkl"

    monkeypatch.setattr(design, "_schedule_cache", where)
    calls = []

    def lqr(weights):
        def fn(t):
            calls.append(t)
            return design_lqr(SP, t, weights)
        return fn

    w = LQRWeights()
    first = GainSchedule.build(lqr(w), n_grid=3, cache_key=("lqr", w))
    assert len(calls) == 3
    again = GainSchedule.build(lqr(w), n_grid=3, cache_key=("lqr", w))
    assert len(calls) == 3  # read back: no design ran
    assert np.array_equal(again._K, first._K)
    assert [d.theta2 for d in again.designs] == [d.theta2 for d in first.designs]

    w2 = LQRWeights(q_pos=50.0)
    other = GainSchedule.build(lqr(w2), n_grid=3, cache_key=("lqr", w2))
    assert len(calls) == 6
    assert not np.allclose(other._K, first._K)

    design._design_code_version.cache_clear()
    monkeypatch.setattr(design, "_design_code_version", lambda: "another version")
    GainSchedule.build(lqr(w), n_grid=3, cache_key=("lqr", w))
    assert len(calls) == 9

    where(("lqr", w), 3).write_bytes(b"not a pickle")
    damaged = GainSchedule.build(lqr(w), n_grid=3, cache_key=("lqr", w))
    assert len(calls) == 12
    assert np.array_equal(damaged._K, first._K)
    # Without a key nothing is cached.
    GainSchedule.build(lqr(w), n_grid=3)
    GainSchedule.build(lqr(w), n_grid=3)
    assert len(calls) == 18
