"""Tests of flex_slow_nn.residual: the residual NN on the nominal inverse dynamics."""

import dataclasses
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.singular import SingularPerturbation
from flex_slow_nn.factory import make_slow_controller, nn_gains
from flex_slow_nn.residual import (
    RESIDUAL_N_INPUTS,
    ResidualGains,
    ResidualNNController,
    orthogonal_init,
    residual_input,
    residual_rate,
    weight_bounds,
)
from flex_trajectory.core import QuinticTrajectory

P = ArmParams()
SP = SingularPerturbation(ArmModel(P))


def _state(theta, theta_dot, alpha_dot=None):
    theta_dot = np.asarray(theta_dot, float)
    return NS(theta=np.asarray(theta, float), theta_dot=theta_dot,
              alpha_dot=theta_dot if alpha_dot is None else np.asarray(alpha_dot, float))


def _ref(pos, vel, acc):
    return NS(pos=np.asarray(pos, float), vel=np.asarray(vel, float),
              acc=np.asarray(acc, float))


def _rigid_run(ctrl, duration=6.0, dt=1e-3, payload=1.0):
    """The paper's quintic on the rigid slow model of an arm whose payload is ``payload``
    times Table I's (the controller keeps the nominal model): RK4 with ū held over each
    period. Returns the torques (N, 2) and the errors (N, 2)."""
    arm = SingularPerturbation(ArmModel(dataclasses.replace(
        P, m_p=P.m_p * payload, I_p=P.I_p * payload)))
    traj = QuinticTrajectory.paper_scenario()

    def f(y, u):
        th, thd = y[:2], y[2:]
        return np.concatenate([thd, np.linalg.solve(arm.slow_mass(th),
                                                    u - arm.slow_bias(th, thd))])

    y = np.zeros(4)
    us, es = [], []
    for k in range(int(round(duration / dt))):
        r = traj.sample(k * dt)
        u = ctrl.step(_state(y[:2], y[2:]), r, dt)
        us.append(u.copy())
        es.append(r.pos - y[:2])
        k1 = f(y, u)
        k2 = f(y + 0.5 * dt * k1, u)
        k3 = f(y + 0.5 * dt * k2, u)
        k4 = f(y + dt * k3, u)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(us), np.array(es)


def test_defaults_are_the_residual_set_and_validation_names_the_field():
    g = ResidualGains()
    assert nn_gains("residual") == g
    assert (g.omega_n, g.rate_mix, g.F, g.G, g.kappa, g.hidden) == (4.25, 0.5, 12.0, 6.0,
                                                                    3.0, 10)
    for kwargs, field in ((dict(omega_n=0.0), "omega_n"), (dict(kappa=-1.0), "kappa"),
                          (dict(rate_mix=1.5), "rate_mix"), (dict(F=math.nan), "F"),
                          (dict(hidden=2.5), "hidden"), (dict(K_z=0.0), "K_z")):
        with pytest.raises(ValueError, match=field):
            ResidualGains(**kwargs)


def test_orthogonal_start_is_isotropic_and_seeded():
    V0 = orthogonal_init(3, 10, 1.0)
    assert V0.shape == (RESIDUAL_N_INPUTS, 10)
    np.testing.assert_allclose(V0 @ V0.T, 2.5 * np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(V0, orthogonal_init(3, 10, 1.0))
    assert not np.allclose(V0, orthogonal_init(4, 10, 1.0))
    V3 = orthogonal_init(0, 3, 2.0)  # fewer units than inputs: orthogonal columns
    np.testing.assert_allclose(V3.T @ V3, 4.0 * np.eye(3), atol=1e-12)
    assert np.all(orthogonal_init(0, 10, 0.0) == 0.0)


def test_first_step_is_the_nominal_inverse_dynamics_plus_the_robust_term():
    # closed form from the slow model, written out here
    g = ResidualGains()
    for compiled in (False, None):
        c = ResidualNNController(P, g, seed=2, compiled=compiled)
        th, thd, ad = np.array([0.3, 0.7]), np.array([0.2, -0.1]), np.array([0.25, -0.05])
        pos, vel, acc = np.array([0.31, 0.68]), np.array([0.22, -0.12]), np.array([0.4, -0.3])
        u = c.step(_state(th, thd, ad), _ref(pos, vel, acc), 1e-3)
        e = pos - th
        e_dot = vel - (0.5 * thd + 0.5 * ad)
        e_f = e_dot + 4.25 * e
        want = (SP.slow_mass(th) @ (acc + 8.5 * e_dot + 4.25**2 * e) + SP.slow_bias(th, thd)
                + g.K_z * (np.linalg.norm(c.V0) + g.Z_M) * e_f)
        np.testing.assert_allclose(u, want, rtol=1e-12, atol=1e-15)
        assert np.all(c.f_hat == 0.0) and c.w_norm == 0.0


def test_rate_mix_needs_the_rotor_rate_and_zero_mix_ignores_it():
    c = ResidualNNController(P, seed=0)
    with pytest.raises(ValueError, match="alpha_dot"):
        c.step(NS(theta=np.zeros(2), theta_dot=np.zeros(2)), _ref([0.1, 0], [0, 0], [0, 0]),
               1e-3)
    link = ResidualNNController(P, dataclasses.replace(ResidualGains(), rate_mix=0.0))
    u1 = link.step(NS(theta=np.zeros(2), theta_dot=np.ones(2)), _ref([0.1, 0], [0, 0], [0, 0]),
                   1e-3)
    link.reset()
    u2 = link.step(_state(np.zeros(2), np.ones(2), 5 * np.ones(2)),
                   _ref([0.1, 0], [0, 0], [0, 0]), 1e-3)
    np.testing.assert_array_equal(u1, u2)


def test_weights_freeze_while_the_reference_rests():
    # x = [θ̇_d, θ̈_d] = 0: σ = tanh(0) = 0, so learning and leakage both vanish
    W = np.random.default_rng(0).normal(size=(10, 2))
    V0 = orthogonal_init(0, 10, 1.0)
    Wd, Vd = residual_rate(W, V0 + 0.1, V0, np.zeros(4), np.array([0.3, -0.2]),
                           ResidualGains())
    assert np.all(Wd == 0.0) and np.all(Vd == 0.0)
    c = ResidualNNController(P, seed=1)
    for k in range(200):
        c.step(_state([0.01 * k, 0.0], [0.1, 0.0]), _ref([0.5, 0.2], [0, 0], [0, 0]), 1e-3)
    assert c.w_norm == 0.0 and c.v_change == 0.0


@pytest.mark.parametrize("rate, kappa", [(400.0, 3.0), (40.0, 20.0)])
def test_weights_stay_inside_the_proven_bound_under_an_adversarial_error(rate, kappa):
    # A persistent, one-signed e_f on a persistently moving reference with huge learning
    # rates: without the leakage the weights grow without bound (checked below); with it
    # they stay inside (W̄, V̄) = (1/κ, 1/κ²) of weight_bounds (to the O(dt²) of the
    # trapezoid, which needs dt F κ ‖e_f‖ ‖σ‖ ≲ 1; the margin allowed here is 1 %).
    g = dataclasses.replace(ResidualGains(), F=rate, G=rate, kappa=kappa)
    c = ResidualNNController(P, g, seed=5)
    w_bar, v_bar = weight_bounds(g)
    assert (w_bar, v_bar) == (1 / kappa, 1 / kappa**2) == c.bounds
    w_max = v_max = 0.0
    for k in range(20000):
        t = k * 1e-3
        vel = np.array([np.cos(t), 0.5 * np.sin(2 * t)])
        acc = np.array([-np.sin(t), np.cos(2 * t)])
        e = np.array([0.05 + 0.02 * np.sin(5 * t), -0.04])
        c.step(_state(-e, vel - 0.1), _ref(np.zeros(2), vel, acc), 1e-3)
        w_max, v_max = max(w_max, c.w_norm), max(v_max, c.v_change)
    assert w_max <= 1.01 * w_bar and v_max <= 1.01 * v_bar
    assert w_max > 0.5 * w_bar  # the bound is what holds the weights here, not the error
    # the same stream with almost no leakage leaves the bound: the test can fail
    loose = ResidualNNController(P, dataclasses.replace(g, kappa=1e-6), seed=5)
    for k in range(2000):
        t = k * 1e-3
        vel = np.array([np.cos(t), 0.5 * np.sin(2 * t)])
        acc = np.array([-np.sin(t), np.cos(2 * t)])
        e = np.array([0.05 + 0.02 * np.sin(5 * t), -0.04])
        loose.step(_state(-e, vel - 0.1), _ref(np.zeros(2), vel, acc), 1e-3)
    assert loose.w_norm > 1.01 * w_bar


def test_rate_is_the_law_and_its_energy_bound():
    # d/dt ½‖Ŵ‖² = F[(σ − σ'a)ᵀŴe_f − κ‖e_f‖‖σ‖‖Ŵ‖²] ≤ F‖e_f‖‖σ‖‖Ŵ‖(1 − κ‖Ŵ‖) on random data
    rng = np.random.default_rng(7)
    g = ResidualGains()
    for _ in range(50):
        W, V0 = rng.normal(size=(10, 2)), rng.normal(size=(4, 10))
        V, x, e_f = V0 + 0.3 * rng.normal(size=(4, 10)), 2 * rng.normal(size=4), rng.normal(
            size=2)
        Wd, Vd = residual_rate(W, V, V0, x, e_f, g)
        s = np.tanh(V.T @ x)
        lhs = np.sum(W * Wd) / g.F
        rhs = np.linalg.norm(e_f) * np.linalg.norm(s) * np.linalg.norm(W) * (
            1 - g.kappa * np.linalg.norm(W))
        assert lhs <= rhs + 1e-12
        lv = np.sum((V - V0) * Vd) / g.G
        dv = np.linalg.norm(V - V0)
        assert lv <= np.linalg.norm(e_f) * np.linalg.norm(x) * dv * (
            np.linalg.norm(W) - g.kappa * dv) + 1e-12
    with pytest.raises(ValueError, match="x"):
        residual_rate(W, V, V0, np.zeros(3), e_f, g)


def test_compiled_step_equals_numpy_reference_over_a_closed_loop_run():
    # the whole quintic on a rigid arm with twice the payload (the network learns), then
    # the reference's rest: kernel (with the compiled slow terms) vs numpy reference
    from flex_slow_nn import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba not installed")
    fast = ResidualNNController(P, seed=3)
    ref = ResidualNNController(P, seed=3, compiled=False)
    assert fast._kernel is not None and ref._kernel is None
    u_fast, e_fast = _rigid_run(fast, payload=2.0)
    u_ref, e_ref = _rigid_run(ref, payload=2.0)
    assert ref.w_norm > 1e-3  # it learned
    np.testing.assert_allclose(u_fast, u_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(e_fast, e_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.W, ref.W, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(fast.V, ref.V, rtol=1e-9, atol=1e-13)
    assert fast.z_norm == pytest.approx(ref.z_norm, rel=1e-12)


def test_the_network_learns_a_payload_the_model_does_not_know():
    # rigid arm, payload ×2: the residual network reduces the tracking error of the
    # nominal inverse dynamics alone (same gains with F = G = 0)
    off = make_slow_controller("pd", "residual", P)
    on = make_slow_controller("nn", "residual", P, seed=0)
    _, e_off = _rigid_run(off, payload=2.0)
    _, e_on = _rigid_run(on, payload=2.0)
    rms = lambda e: np.sqrt(np.mean(e**2, axis=0))  # noqa: E731
    assert np.all(rms(e_on) < 0.8 * rms(e_off))
    assert on.w_norm < on.bounds[0]


def test_factory_builds_the_set_its_ablation_and_refuses_unknown_options():
    c = make_slow_controller("nn", "residual", P, seed=4, F=3.0, omega_n=5.0)
    assert isinstance(c, ResidualNNController) and c.seed == 4
    assert (c.gains.F, c.gains.omega_n) == (3.0, 5.0)
    off = make_slow_controller("pd", "residual", P, seed=4, v_init=0.3)
    assert off.gains.F == 0.0 and off.gains.G == 0.0 and off.v_norm == 0.0
    assert make_slow_controller("nn", "residual", P, v_init=0.0).v_norm == 0.0
    with pytest.raises(TypeError, match="unknown option"):
        make_slow_controller("nn", "residual", P, K_D=1.0)
    with pytest.raises(ValueError, match="gains"):
        nn_gains("robust")


def test_bad_input_leaves_the_state_unchanged():
    c = ResidualNNController(P, seed=0)
    r = _ref([0.1, 0.2], [0.3, 0.1], [0.2, 0.1])
    c.step(_state([0, 0], [0, 0]), r, 1e-3)
    c.step(_state([0.01, 0], [0.1, 0]), r, 1e-3)
    W, V = c.W, c.V
    for bad in (_state([math.nan, 0], [0, 0]), _state([0, 0], [0, 0], [math.inf, 0])):
        with pytest.raises(ValueError):
            c.step(bad, r, 1e-3)
    with pytest.raises(ValueError, match="dt"):
        c.step(_state([0, 0], [0, 0]), r, 0.0)
    np.testing.assert_array_equal(c.W, W)
    np.testing.assert_array_equal(c.V, V)
    assert residual_input([1, 2], [3, 4]).tolist() == [1, 2, 3, 4]
