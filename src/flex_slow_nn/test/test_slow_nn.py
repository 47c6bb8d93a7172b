"""Tests of flex_slow_nn.core: the NN slow controller and the computed-torque baseline."""

from types import SimpleNamespace as NS

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flex_slow_nn.core import (
    N_INPUTS,
    ComputedTorqueController,
    NNController,
    NNGains,
    hidden_layer,
    nn_output,
    sigmoid,
    tuning_rate,
)
from flex_trajectory.core import QuinticTrajectory

# ---------------------------------------------------------------------------------------
# A rigid 2-link arm written here (independent of flex_plant_sim): two uniform links of
# 0.1 kg and 0.5 m, a 0.1 kg / 0.005 kg m^2 payload at link 2's tip and 0.02 kg m^2 rotors,
# i.e. the rigid slow model (M11(theta, 0) + J) theta_ddot + f1 = u_bar of the paper's arm.
# ---------------------------------------------------------------------------------------
_L, _M_LINK, _M_P, _I_P, _J = 0.5, 0.1, 0.1, 0.005, 0.02
_D = _M_LINK * _L**2 / 3 + _M_P * _L**2 + _I_P  # link 2 + payload about joint 2
_B = _L * (_M_LINK * _L / 2 + _M_P * _L)  # l1 times link 2's first moment of mass
_A = _M_LINK * _L**2 / 3 + _D + (_M_LINK + _M_P) * _L**2  # about joint 1, straight arm


class RigidArm:
    """Slow model with the interface ComputedTorqueController expects."""

    def slow_mass(self, theta):
        c2 = np.cos(theta[1])
        return np.array([[_A + 2 * _B * c2 + _J, _D + _B * c2], [_D + _B * c2, _D + _J]])

    def slow_bias(self, theta, theta_dot):
        s2 = np.sin(theta[1])
        w1, w2 = theta_dot
        return _B * s2 * np.array([-(2 * w1 * w2 + w2**2), w1**2])

    def accel(self, y, u):
        theta, theta_dot = y[:2], y[2:]
        return np.linalg.solve(self.slow_mass(theta), u - self.slow_bias(theta, theta_dot))


def _state(theta, theta_dot):
    return NS(theta=np.asarray(theta, float), theta_dot=np.asarray(theta_dot, float))


def _ref(pos, vel, acc):
    return NS(pos=np.asarray(pos, float), vel=np.asarray(vel, float),
              acc=np.asarray(acc, float))


def _signals(t, scale=1.0, offset=0.1):
    """Smooth test signals: e (offset [rad] on joint 1), e_dot and a reference."""
    e = scale * np.array([0.3 * np.sin(2 * t), -0.2 * np.cos(3 * t)])
    e[0] += offset
    e_dot = scale * np.array([0.6 * np.cos(2 * t), 0.6 * np.sin(3 * t)])
    pos = np.array([np.sin(t), 0.5 * np.cos(0.7 * t)])
    vel = np.array([np.cos(t), -0.35 * np.sin(0.7 * t)])
    acc = np.array([-np.sin(t), -0.245 * np.cos(0.7 * t)])
    return e, e_dot, pos, vel, acc


def _drive(ctrl, t, dt, scale=1.0, offset=0.1):
    """One controller call with the measured state built from the wanted errors."""
    e, e_dot, pos, vel, acc = _signals(t, scale, offset)
    return ctrl.step(_state(pos - e, vel - e_dot), _ref(pos, vel, acc), dt)


def _x_and_ef(t, lam):
    e, e_dot, pos, vel, acc = _signals(t)
    x = np.concatenate(([1.0], e, e_dot, pos, vel, acc))  # the paper's layout, by hand
    return x, e_dot + np.asarray(lam) * e


# ------------------------------------------------------------------------ gains, helpers
def test_paper_defaults():
    g = NNGains()
    assert g.K_D == (2.5, 2.5) and g.K_z == (15.0, 15.0) and g.Lambda == (1.5, 1.5)
    assert (g.Z_M, g.F, g.G, g.kappa, g.hidden) == (50.0, 12.0, 12.0, 1e-6, 10)
    assert NNGains(K_D=3.0).K_D == (3.0, 3.0)
    assert not hasattr(NNGains, "tuned")


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"K_D": (1.0, -1.0)}, "K_D"),
        ({"K_D": (1.0, 2.0, 3.0)}, "K_D"),
        ({"K_z": np.nan}, "K_z"),
        ({"Lambda": 0.0}, "Lambda"),
        ({"Z_M": -5.0}, "Z_M"),
        ({"F": np.inf}, "F"),
        ({"G": -1.0}, "G"),  # G = 0 is allowed: the network off (the 'pd' ablation)
        ({"v_init": -0.1}, "v_init"),
        ({"kappa": -1e-6}, "kappa"),
        ({"hidden": 0}, "hidden"),
        ({"hidden": 2.5}, "hidden"),
        ({"Z_M": "big"}, "Z_M"),
    ],
)
def test_gain_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        NNGains(**kwargs)


def test_sigmoid_is_safe_and_correct():
    z = np.array([-1000.0, -30.0, 0.0, 2.0, 30.0, 1000.0])
    with np.errstate(all="raise"):
        s = sigmoid(z)
    np.testing.assert_allclose(s[2:5], 1.0 / (1.0 + np.exp(-z[2:5])), rtol=1e-15)
    assert s[0] == 0.0 and s[-1] == 1.0
    np.testing.assert_allclose(s + sigmoid(-z), 1.0, rtol=1e-15)


def test_hidden_layer_jacobian_by_finite_differences():
    rng = np.random.default_rng(1)
    V = rng.normal(size=(N_INPUTS, 10))
    x = rng.normal(size=N_INPUTS)
    sigma_hat, sigma_hat_prime = hidden_layer(V, x)
    assert sigma_hat.shape == (11,) and sigma_hat_prime.shape == (11, 10)
    assert sigma_hat[0] == 1.0
    z = V.T @ x
    h = 1e-6
    for j in range(10):
        dz = np.zeros(10)
        dz[j] = h
        # sigma_hat as a function of z = V^T x, evaluated by perturbing x along V's pinv
        plus = np.concatenate(([1.0], 1.0 / (1.0 + np.exp(-(z + dz)))))
        minus = np.concatenate(([1.0], 1.0 / (1.0 + np.exp(-(z - dz)))))
        np.testing.assert_allclose(sigma_hat_prime[:, j], (plus - minus) / (2 * h),
                                   rtol=0, atol=1e-9)


def test_tuning_rate_energy_identity():
    # d/dt (||W||^2/F + ||V||^2/G)/2 = e_f^T W^T sigma_hat - kappa ||e_f|| ||Z||^2: the two
    # Jacobian terms of Lewis' law cancel. A wrong sign or transpose in either breaks this.
    rng = np.random.default_rng(2)
    for _ in range(20):
        g = NNGains(F=rng.uniform(1, 20), G=rng.uniform(1, 20), kappa=rng.uniform(0, 0.5))
        W = rng.normal(size=(11, 2))
        V = rng.normal(size=(11, 10))
        x = rng.normal(size=11)
        x[0] = 1.0
        e_f = rng.normal(size=2)
        W_dot, V_dot = tuning_rate(W, V, x, e_f, g)
        lhs = np.sum(W * W_dot) / g.F + np.sum(V * V_dot) / g.G
        z2 = np.sum(W**2) + np.sum(V**2)
        rhs = e_f @ nn_output(W, V, x) - g.kappa * np.linalg.norm(e_f) * z2
        assert lhs == pytest.approx(rhs, rel=1e-10, abs=1e-12)


def test_tuning_rate_closed_form_at_zero_weights():
    # With W = V = 0: sigma_hat = [1, 1/2, ..., 1/2], W_dot = F sigma_hat e_f^T, V_dot = 0.
    g = NNGains()
    e_f = np.array([0.3, -0.7])
    x = np.arange(11.0)
    W_dot, V_dot = tuning_rate(np.zeros((11, 2)), np.zeros((11, 10)), x, e_f, g)
    expected = 12.0 * np.outer(np.r_[1.0, np.full(10, 0.5)], e_f)
    np.testing.assert_allclose(W_dot, expected, rtol=1e-15)
    np.testing.assert_array_equal(V_dot, 0.0)


def test_tuning_rate_validation():
    g = NNGains()
    W, V, x, e_f = np.zeros((11, 2)), np.zeros((11, 10)), np.ones(11), np.ones(2)
    with pytest.raises(ValueError, match=r"^W\b"):
        tuning_rate(np.zeros((10, 2)), V, x, e_f, g)
    with pytest.raises(ValueError, match=r"^V\b"):
        tuning_rate(W, np.zeros((11, 9)), x, e_f, g)
    with pytest.raises(ValueError, match=r"^x\b"):
        tuning_rate(W, V, np.ones(10), e_f, g)
    with pytest.raises(ValueError, match=r"^e_f\b"):
        tuning_rate(W, V, x, [np.nan, 0.0], g)
    with pytest.raises(TypeError, match="gains"):
        tuning_rate(W, V, x, e_f, {"F": 12.0})


# ---------------------------------------------------------------- (a) zero weights = PD
@pytest.mark.parametrize("gains", [NNGains(), NNGains(K_D=(2.0, 3.0), K_z=(10.0, 20.0),
                                                       Lambda=(1.2, 2.5), Z_M=7.0)])
def test_first_step_is_pd_plus_robust_term(gains):
    theta, theta_dot = np.array([0.1, -0.4]), np.array([0.5, 0.2])
    pos, vel, acc = np.array([0.3, -0.1]), np.array([0.2, 0.9]), np.array([4.0, -3.0])
    e1, e2 = pos - theta
    ed1, ed2 = vel - theta_dot
    ef = [ed1 + gains.Lambda[0] * e1, ed2 + gains.Lambda[1] * e2]
    expected = [(gains.K_D[i] + gains.K_z[i] * gains.Z_M) * ef[i] for i in range(2)]
    ctrl = NNController(gains)
    for _ in range(2):  # fresh, then again after reset
        u = ctrl.step(_state(theta, theta_dot), _ref(pos, vel, acc), 1e-3)
        np.testing.assert_allclose(u, expected, rtol=1e-14)
        np.testing.assert_allclose(ctrl.e_f, ef, rtol=1e-15)
        np.testing.assert_array_equal(ctrl.W, 0.0)
        np.testing.assert_array_equal(ctrl.V, 0.0)
        assert ctrl.z_norm == 0.0
        ctrl.step(_state(theta, theta_dot), _ref(pos, vel, acc), 1e-3)
        assert ctrl.z_norm > 0.0
        ctrl.reset()


def test_second_step_heun_closed_form():
    # From zero weights one Heun step has a closed form (sigma = 1/2, sigma' = 1/4 I):
    #   W_1 = dt/2 F sigma_hat0 (e_f0 + e_f1 - kappa dt F ||e_f1|| e_f0)^T,
    #   V_1 = dt/2 G x_1 (dt F (e_f0 . e_f1) / 8) 1^T.
    # It fixes which sample enters the predictor and which the corrector.
    g = NNGains(kappa=0.3)
    dt = 0.01
    ctrl = NNController(g)
    _drive(ctrl, 0.0, dt)
    u1 = _drive(ctrl, dt, dt)
    _, ef0 = _x_and_ef(0.0, g.Lambda)
    x1, ef1 = _x_and_ef(dt, g.Lambda)
    sig0 = np.r_[1.0, np.full(10, 0.5)]
    W1 = dt / 2 * g.F * np.outer(sig0, ef0 + ef1 - g.kappa * dt * g.F * np.linalg.norm(ef1) * ef0)
    V1 = dt / 2 * g.G * np.outer(x1, np.full(10, dt * g.F * (ef0 @ ef1) / 8))
    np.testing.assert_allclose(ctrl.W, W1, rtol=1e-13)
    np.testing.assert_allclose(ctrl.V, V1, rtol=1e-13)
    # and the torque of that call uses the updated weights (W_1, V_1), not the old ones
    f_hat = W1.T @ np.r_[1.0, 1.0 / (1.0 + np.exp(-(V1.T @ x1)))]
    z1 = np.sqrt(np.sum(W1**2) + np.sum(V1**2))
    gain = np.asarray(g.K_D) + np.asarray(g.K_z) * (z1 + g.Z_M)
    np.testing.assert_allclose(u1, f_hat + gain * ef1, rtol=1e-13)


# -------------------------------------------------- (b) trapezoid vs fine integration
def _trapezoid_error(dt, T=1.0):
    g = NNGains()
    ctrl = NNController(g)
    n = round(T / dt)
    samples = [_x_and_ef(k * dt, g.Lambda) for k in range(n + 1)]
    for k in range(n + 1):
        _drive(ctrl, k * dt, dt)
    n_w = 11 * 2

    def rhs(t, z, k):
        w = (t - k * dt) / dt  # s(t) linear between the samples k and k + 1
        x = (1 - w) * samples[k][0] + w * samples[k + 1][0]
        e_f = (1 - w) * samples[k][1] + w * samples[k + 1][1]
        W_dot, V_dot = tuning_rate(z[:n_w].reshape(11, 2), z[n_w:].reshape(11, 10), x, e_f, g)
        return np.concatenate((W_dot.ravel(), V_dot.ravel()))

    z = np.zeros(n_w + 110)
    for k in range(n):  # restart at each sample: s(t) has a kink there
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), z, args=(k,), method="DOP853",
                        rtol=1e-10, atol=1e-12)
        assert sol.success
        z = sol.y[:, -1]
    W_ref, V_ref = z[:n_w].reshape(11, 2), z[n_w:].reshape(11, 10)
    err = np.sqrt(np.sum((ctrl.W - W_ref) ** 2) + np.sum((ctrl.V - V_ref) ** 2))
    return err, np.sqrt(np.sum(W_ref**2) + np.sum(V_ref**2))


def test_trapezoid_update_is_second_order():
    # Measured: err(0.02) = 2.542e-3, err(0.01) = 6.376e-4, err(0.005) = 1.597e-4 with
    # ||Z|| = 26.8: ratios 3.99, 3.99.
    err_coarse, z_ref = _trapezoid_error(0.02)
    err_fine, _ = _trapezoid_error(0.01)
    assert z_ref > 10.0  # the weights moved a lot: the comparison is not trivial
    assert err_fine < 1e-4 * z_ref
    assert 3.6 < err_coarse / err_fine < 4.4


# ------------------------------------------------------------------- (c) boundedness
def test_rates_vanish_and_weights_freeze_when_e_f_is_zero():
    ctrl = NNController(NNGains(kappa=0.5))
    dt = 1e-3
    for k in range(500):
        _drive(ctrl, k * dt, dt)
    W, V = ctrl.W, ctrl.V
    assert ctrl.z_norm > 0.1
    # e = e_dot = 0 (state on the reference) with a non-trivial reference: e_f = 0. The
    # first such call still integrates over the interval from the last nonzero sample.
    t0 = 500 * dt
    _, _, pos, vel, acc = _signals(t0)
    ctrl.step(_state(pos, vel), _ref(pos, vel, acc), dt)
    W, V = ctrl.W, ctrl.V
    for k in range(1, 300):
        _, _, pos, vel, acc = _signals(t0 + k * dt)
        u = ctrl.step(_state(pos, vel), _ref(pos, vel, acc), dt)
        # u = f_hat (equal to the rounding of the sum's order: the compiled kernel)
        np.testing.assert_allclose(u, nn_output(W, V, np.r_[1.0, 0, 0, 0, 0, pos, vel, acc]),
                                   rtol=1e-14, atol=1e-300)
    np.testing.assert_array_equal(ctrl.W, W)
    np.testing.assert_array_equal(ctrl.V, V)
    W_dot, V_dot = tuning_rate(W, V, np.r_[1.0, np.zeros(4), pos, vel, acc], np.zeros(2),
                               ctrl.gains)
    np.testing.assert_array_equal(W_dot, 0.0)
    np.testing.assert_array_equal(V_dot, 0.0)


def _long_run(gains, T=40.0, dt=1e-2, offset=0.0):
    ctrl = NNController(gains)
    norms = []
    for k in range(round(T / dt) + 1):
        _drive(ctrl, k * dt, dt, scale=1 / 6, offset=offset)  # |e_f| <= ~0.2 rad/s
        norms.append(ctrl.z_norm)
    return np.array(norms), ctrl


def test_weights_bounded_with_zero_mean_e_f():
    # Paper's gains, a bounded zero-mean e_f for 40 s. Measured max ||Z|| per 10 s quarter:
    # 2.82, 2.83, 2.85, 2.87: bounded over this run, with a slow drift (kappa = 1e-6 adds
    # no useful leakage; over 120 s the maxima went 2.75 -> 3.13).
    norms, ctrl = _long_run(NNGains())
    quarter = norms.size // 4
    maxima = [norms[i * quarter:(i + 1) * quarter].max() for i in range(4)]
    assert max(maxima) < 5.0
    assert maxima[3] < 1.1 * maxima[0]
    # zero initial weights: the hidden units stay identical (see NNController notes)
    assert np.ptp(ctrl.V[:, :], axis=1).max() < 1e-12
    assert np.ptp(ctrl.W[1:, :], axis=0).max() < 1e-12


def test_leakage_bounds_the_weights_with_biased_e_f():
    # With F = G, ||Z|| <= max(||Z(0)||, sqrt(L + 1) / kappa) for any e_f (energy identity).
    # A biased e_f makes the weights drift without leakage; kappa = 1 caps them at
    # sqrt(11) = 3.32. Measured: kappa = 1 -> max 1.96; kappa = 1e-6 -> 271 after 40 s.
    norms_leak, _ = _long_run(NNGains(kappa=1.0), offset=0.12)
    norms_paper, _ = _long_run(NNGains(), offset=0.12)
    assert norms_leak.max() <= np.sqrt(11.0) * (1 + 1e-6)
    assert norms_paper.max() > 3 * np.sqrt(11.0)


# ---------------------------------------------------------- (d) closed loop, rigid arm
def _simulate_sampled(ctrl, T=6.0, h=1e-3):
    """Rigid arm, controller sampled every h with zero-order hold, RK4 per period."""
    arm, traj = RigidArm(), QuinticTrajectory.paper_scenario()
    y = np.zeros(4)
    errors = []
    for k in range(round(T / h)):
        ref = traj.sample(k * h)
        errors.append(ref.pos - y[:2])
        u = ctrl.step(_state(y[:2], y[2:]), ref, h)

        def f(y, u=u):
            return np.concatenate((y[2:], arm.accel(y, u)))

        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(errors)


class _PDRobust:
    """The NN controller's law with the network removed: (K_D + K_z Z_M) e_f."""

    def __init__(self, g):
        self.g = g

    def step(self, state, ref, dt):
        e_f = (ref.vel - state.theta_dot) + np.asarray(self.g.Lambda) * (ref.pos - state.theta)
        return (np.asarray(self.g.K_D) + np.asarray(self.g.K_z) * self.g.Z_M) * e_f


def test_nn_closed_loop_tracks_quintic_on_rigid_arm():
    # Small gains (effective e_f gain 2.51 N m s/rad, K h / M ~ 0.04 at 1 kHz): the paper's
    # 752.5 N m s/rad is far past the sampled-data limit K h / M ~ 2 on this arm.
    # Measured: NN max |e| = (1.9e-3, 0.8e-3) rad, PD alone (2.5e-2, 1.1e-2) rad.
    g = NNGains(K_z=0.01, Z_M=1.0)
    ctrl = NNController(g)
    e_nn = _simulate_sampled(ctrl)
    e_pd = _simulate_sampled(_PDRobust(g))
    assert np.all(np.isfinite(e_nn))
    assert np.abs(e_nn).max() < 5e-3  # on a 1.57 rad move
    assert np.all(np.abs(e_nn).max(axis=0) < 0.2 * np.abs(e_pd).max(axis=0))
    assert np.abs(e_nn[-1]).max() < 2e-4  # settles after t_d = 4 s
    assert ctrl.z_norm < 1.0


# ------------------------------------------------------------ (e) computed torque
@pytest.mark.parametrize("omega_n", [4.0, 7.5])
def test_computed_torque_gives_exact_error_dynamics(omega_n):
    arm, traj = RigidArm(), QuinticTrajectory.paper_scenario()
    ctrl = ComputedTorqueController(arm, omega_n=omega_n)
    assert ctrl.K_v == 2 * omega_n and ctrl.K_p == omega_n**2
    e0, ed0 = np.array([0.05, -0.03]), np.array([0.1, 0.2])

    def rhs(t, y):
        ref = traj.sample(t)
        u = ctrl.step(_state(y[:2], y[2:]), ref, 1e-3)
        return np.concatenate((y[2:], arm.accel(y, u)))

    ref0 = traj.sample(0.0)
    y = np.concatenate((ref0.pos - e0, ref0.vel - ed0))
    ts, errs = [], []
    for t0, t1 in ((0.0, 4.0), (4.0, 6.0)):  # split at t_d where the jerk jumps
        t_eval = np.linspace(t0, t1, 81)
        sol = solve_ivp(rhs, (t0, t1), y, t_eval=t_eval, method="DOP853", rtol=1e-11,
                        atol=1e-12)
        assert sol.success
        y = sol.y[:, -1]
        for t, yk in zip(sol.t, sol.y.T, strict=True):
            ts.append(t)
            errs.append(traj.sample(t).pos - yk[:2])
    ts, errs = np.array(ts), np.array(errs)
    # critically damped: e(t) = (e0 + (ed0 + omega_n e0) t) exp(-omega_n t)
    closed = (e0 + np.outer(ts, ed0 + omega_n * e0)) * np.exp(-omega_n * ts)[:, None]
    np.testing.assert_allclose(errs, closed, rtol=0, atol=1e-8)


def test_computed_torque_validation():
    with pytest.raises(ValueError, match=r"^omega_n\b"):
        ComputedTorqueController(RigidArm(), omega_n=0.0)
    with pytest.raises(ValueError, match=r"^omega_n\b"):
        ComputedTorqueController(RigidArm(), omega_n=np.nan)
    with pytest.raises(TypeError, match="slow_mass"):
        ComputedTorqueController(NS(slow_bias=lambda th, w: np.zeros(2)))

    bad = NS(slow_mass=lambda th: np.eye(3), slow_bias=lambda th, w: np.zeros(2))
    ctrl = ComputedTorqueController(bad)
    with pytest.raises(ValueError, match=r"^slow_model\.slow_mass"):
        ctrl.step(_state([0, 0], [0, 0]), _ref([0, 0], [0, 0], [0, 0]), 1e-3)
    ctrl = ComputedTorqueController(RigidArm())
    with pytest.raises(ValueError, match=r"^reference\.acc\b"):
        ctrl.step(_state([0, 0], [0, 0]), _ref([0, 0], [0, 0], [np.inf, 0]), 1e-3)
    with pytest.raises(ValueError, match=r"^dt\b"):
        ctrl.step(_state([0, 0], [0, 0]), _ref([0, 0], [0, 0], [0, 0]), -1e-3)
    ctrl.reset()


# -------------------------------------------------------- (f) non-finite input rejected
@pytest.mark.parametrize(
    "field", ["state.theta", "state.theta_dot", "reference.pos", "reference.vel",
              "reference.acc", "dt"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_rejected_and_state_unchanged(field, bad):
    dt = 1e-3
    ctrl, twin = NNController(), NNController()
    for k in range(20):
        _drive(ctrl, k * dt, dt)
        _drive(twin, k * dt, dt)
    W, V, e_f = ctrl.W, ctrl.V, ctrl.e_f
    e, e_dot, pos, vel, acc = _signals(20 * dt)
    parts = {"state.theta": pos - e, "state.theta_dot": vel - e_dot, "reference.pos": pos,
             "reference.vel": vel, "reference.acc": acc, "dt": dt}
    if field == "dt":
        parts["dt"] = bad
    else:
        parts[field] = parts[field].copy()
        parts[field][1] = bad
    state = _state(parts["state.theta"], parts["state.theta_dot"])
    ref = _ref(parts["reference.pos"], parts["reference.vel"], parts["reference.acc"])
    with pytest.raises(ValueError, match=rf"^{field.replace('.', '[.]')}\b"):
        ctrl.step(state, ref, parts["dt"])
    np.testing.assert_array_equal(ctrl.W, W)
    np.testing.assert_array_equal(ctrl.V, V)
    np.testing.assert_array_equal(ctrl.e_f, e_f)
    # the previous sample is kept too: the next valid call matches a twin that never saw
    # the bad input
    np.testing.assert_array_equal(_drive(ctrl, 20 * dt, dt), _drive(twin, 20 * dt, dt))
    np.testing.assert_array_equal(ctrl.W, twin.W)


def test_wrong_shape_and_dt_rejected():
    ctrl = NNController()
    with pytest.raises(ValueError, match=r"^state[.]theta\b.*shape \(2,\)"):
        ctrl.step(_state([0.0, 0.0, 0.0], [0.0, 0.0]), _ref([0, 0], [0, 0], [0, 0]), 1e-3)
    for dt in (0.0, -1e-3, [1e-3, 1e-3]):
        with pytest.raises(ValueError, match=r"^dt\b"):
            ctrl.step(_state([0, 0], [0, 0]), _ref([0, 0], [0, 0], [0, 0]), dt)
    with pytest.raises(TypeError, match="gains"):
        NNController(gains={"K_D": 1.0})


# ------------------------------------------------------------------ (g) determinism
def test_determinism_and_reset():
    def run(ctrl):
        return np.array([_drive(ctrl, k * 1e-3, 1e-3) for k in range(300)])

    a, b = NNController(), NNController()
    ua, ub = run(a), run(b)
    np.testing.assert_array_equal(ua, ub)
    np.testing.assert_array_equal(a.W, b.W)
    np.testing.assert_array_equal(a.V, b.V)
    a.reset()
    assert a.z_norm == 0.0
    np.testing.assert_array_equal(run(a), ua)


def test_properties_are_copies():
    ctrl = NNController()
    for k in range(5):
        _drive(ctrl, k * 1e-3, 1e-3)
    W = ctrl.W
    W[:] = 99.0
    ef = ctrl.e_f
    ef[:] = 99.0
    assert not np.any(ctrl.W == 99.0) and not np.any(ctrl.e_f == 99.0)
    assert ctrl.z_norm == pytest.approx(np.sqrt(np.sum(ctrl.W**2) + np.sum(ctrl.V**2)))


# ------------------------------------------------------- (h) compiled kernel vs numpy
@pytest.mark.parametrize("seed", [None, 3])
def test_compiled_step_equals_numpy_reference_over_a_closed_loop_run(seed):
    # The numba kernel (default path) against the numpy expressions of core: the whole
    # 6 s quintic move on the rigid arm, then 3 s of the large driven errors of _signals
    # (weights that move a lot; hidden units distinct when V̂(0) is random).
    from flex_slow_nn import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba not installed")
    g = NNGains(K_z=0.01, Z_M=1.0)
    fast, ref = NNController(g, seed=seed), NNController(g, seed=seed, compiled=False)
    assert fast._kernel is not None and ref._kernel is None
    e_fast, e_ref = _simulate_sampled(fast), _simulate_sampled(ref)
    np.testing.assert_allclose(e_fast, e_ref, rtol=0, atol=1e-12)
    u_fast = np.array([_drive(fast, 6.0 + k * 1e-3, 1e-3) for k in range(3000)])
    u_ref = np.array([_drive(ref, 6.0 + k * 1e-3, 1e-3) for k in range(3000)])
    assert np.abs(ref.W).max() > 0.05  # the network learned something
    np.testing.assert_allclose(u_fast, u_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.W, ref.W, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.V, ref.V, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.f_hat, ref.f_hat, rtol=1e-9, atol=1e-12)
    assert fast.z_norm == pytest.approx(ref.z_norm, rel=1e-12)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # what it tests
def test_compiled_step_rejects_an_overflowing_update_and_keeps_the_state():
    # learning rates so large that one update overflows: FloatingPointError, state kept
    for compiled in (True, False):
        ctrl = NNController(NNGains(F=1e300, G=1e300), seed=1, compiled=compiled)
        _drive(ctrl, 0.0, 1e-3, scale=100.0)
        W, V = ctrl.W, ctrl.V
        with pytest.raises(FloatingPointError, match="non-finite"):
            _drive(ctrl, 1e-3, 1e-3, scale=100.0)
        np.testing.assert_array_equal(ctrl.W, W)
        np.testing.assert_array_equal(ctrl.V, V)


def test_computed_torque_kernel_equals_the_numpy_expression():
    """SCLC's compiled path (slow_terms of the compiled plant + the ct kernel, what every
    deployment runs) against the numpy expression on the same slow model, to rounding."""
    from flex_plant_sim.params import ArmParams
    from flex_slow_nn.factory import _SlowModel

    model = _SlowModel(ArmParams())
    if model.slow_terms is None:
        pytest.skip("numba not available")
    fast = ComputedTorqueController(model, omega_n=4.0)
    ref = ComputedTorqueController(model, omega_n=4.0, compiled=False)
    assert fast._kernel is not None and ref._kernel is None
    rng = np.random.default_rng(3)
    for _ in range(200):
        th, thd = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        r = NS(pos=rng.uniform(-3, 3, 2), vel=rng.uniform(-1, 1, 2), acc=rng.uniform(-1, 1, 2))
        s = NS(theta=th, theta_dot=thd)
        np.testing.assert_allclose(fast.step(s, r, 1e-3), ref.step(s, r, 1e-3), rtol=1e-13,
                                   atol=1e-15)


def test_compiled_norms_equal_numpy():
    c = NNController(seed=4)
    ref = NNController(seed=4, compiled=False)
    rng = np.random.default_rng(0)
    W, V = rng.standard_normal(c._W.shape), rng.standard_normal(c._V.shape)
    c._W, c._V, ref._W, ref._V = W, V, W.copy(), V.copy()
    assert c.z_norm == pytest.approx(ref.z_norm, rel=1e-15)
    assert c.w_norm == pytest.approx(np.linalg.norm(W), rel=1e-15)
    assert c.v_norm == pytest.approx(np.linalg.norm(V), rel=1e-15)
