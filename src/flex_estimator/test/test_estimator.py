"""The state estimator against simulated motions of the plant, and its observability check."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import flex_plant_sim
from flex_estimator import kernels
from flex_estimator.core import (
    EstimatorError,
    ProcessNoise,
    StateEstimator,
    UnobservableError,
    check_observability,
    estimator_model,
)
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sensors import SensorError, SensorModel, load_sensors, sensors_from_dict
from flex_plant_sim.sim import Simulator

CONFIG = Path(flex_plant_sim.__file__).resolve().parents[1] / "config"
QUANSER = CONFIG / "sensors_quanser_2dsfl.yaml"
BOTH = CONFIG / "sensors_motor_link_gauges.yaml"
ENCODERS = CONFIG / "sensors_encoders_only.yaml"
DT = 1e-3


def pulses(t):
    """Open-loop torque pulses [N m]: a swing out and back, then a small kick; the arm
    rings freely in between (θ2 ends near −1.2 rad, beyond the first grid points)."""
    if t < 0.5:
        return np.array([0.2, 0.06])
    if t < 1.0:
        return np.array([-0.2, -0.06])
    if 2.0 < t < 2.3:
        return np.array([0.05, -0.04])
    return np.zeros(2)


def simulate(sensor_file, plant=None, x0_error=None, duration=4.0, **kw):
    """Plant (``plant`` parameters) under :func:`pulses`, measured by its own sensors (its
    own mode shapes), estimated on the nominal model; returns the true and estimated
    states (one row per sample), the plant model and the estimator."""
    plant_model = ArmModel(plant if plant is not None else ArmParams())
    sim = Simulator(plant_model)
    sim.reset()
    cfg = load_sensors(sensor_file)
    sensors = SensorModel(plant_model, cfg)
    rng = sensors.rng()
    est = StateEstimator(ArmModel(), cfg, DT, **kw)
    est.reset(None if x0_error is None else sim.x + x0_error)
    X, E = [], []
    u = np.zeros(2)
    for k in range(int(round(duration / DT))):
        y = sensors.measure(sim.x, u, rng)
        E.append(est.step(y, u))
        X.append(sim.x.copy())
        u = pulses(k * DT)
        sim.step(u, DT)
    return np.array(X), np.array(E), plant_model, est


def rms(a):
    return np.sqrt((np.asarray(a) ** 2).mean(0))


# ------------------------------------------------------------------------------ observability
def test_encoders_only_are_refused_in_one_line():
    model = ArmModel()
    sensors = SensorModel(model, load_sensors(ENCODERS))
    with pytest.raises(UnobservableError) as info:
        check_observability(model, sensors)
    msg = str(info.value)
    assert "\n" not in msg and "sensors_encoders_only.yaml" in msg
    assert "link 1's quasi-static deflection" in msg and "link 2's" in msg
    assert "without moving any channel" in msg
    with pytest.raises(UnobservableError):
        StateEstimator(model, load_sensors(ENCODERS), DT)


def test_encoders_only_see_the_vibration_but_not_the_deflection():
    """Why a rank test is not enough: every flexible mode shows in the encoders far above
    their noise (the links couple into the hub and rotor angles through the mass matrix),
    but a steady load bends a link without moving any encoder: exactly zero signal."""
    model = ArmModel()
    sensors = SensorModel(model, load_sensors(ENCODERS))
    ob = check_observability(model, sensors, allow_unobservable=True)
    assert ob.static == (0.0, 0.0) and not ob.ok and ob.loads == ()
    assert len(ob.modes) == 6 and min(s for _, s in ob.modes) > ob.threshold
    # ... and the linear model with those channels is observable by the rank test
    A, _, _ = estimator_model(model, 0.0, DT, loads=())
    A = A[:model.nx, :model.nx]
    C, _ = sensors.linear_map(0.0)
    O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(model.nx)])
    s = np.linalg.svd(O, compute_uv=False)
    assert s[-1] > 1e-12 * s[0]


@pytest.mark.parametrize("path", [QUANSER, BOTH])
def test_gauge_files_pass(path):
    model = ArmModel()
    ob = check_observability(model, SensorModel(model, load_sensors(path)))
    assert ob.ok and ob.loads == (0, 1) and ob.message() == ""
    assert min(ob.static) > 3 * ob.threshold  # 1 % gauge noise: 4-5 σ at 10 % of the RMS


def test_allow_unobservable_reports_the_loss_and_runs():
    X, E, plant, est = simulate(ENCODERS, allow_unobservable=True, duration=1.0)
    assert not est.observability.ok and est.loads == ()
    assert "quasi-static deflection" in est.observability.message()
    assert np.all(np.isfinite(E))


# ------------------------------------------------------------------------------ accuracy
@pytest.mark.parametrize("path", [QUANSER, BOTH])
def test_estimate_of_a_simulated_motion(path):
    """The nominal plant under open-loop pulses: the first-mode coordinates (what the fast
    controller reads) within 5 % of their RMS (the target is 10 %), the link angles within
    0.1 mrad, the link rates within 2 % (the rotor encoders' steps are 15-31 µrad; the
    link angle is only the model's in the Quanser set)."""
    X, E, model, _ = simulate(path)
    sl = model.slices
    assert abs(X[-1, 0]) > 0.5 and abs(X[-1, 1]) > 0.5  # a large motion, not a vibration
    q, qe = X[:, sl["q"]], E[:, sl["q"]]
    first = [0, model.m]
    rel = rms(qe - q) / rms(q)
    assert np.all(rel[first] < 0.05), rel
    assert np.sqrt(((qe - q) ** 2).sum(1).mean() / (q**2).sum(1).mean()) < 0.05
    assert np.all(rms(E[:, :2] - X[:, :2]) < 1e-4)
    qd = sl["q_dot"]
    assert np.all((rms(E[:, qd] - X[:, qd]) / rms(X[:, qd]))[first] < 0.05)
    td = sl["theta_dot"]
    assert np.all(rms(E[:, td] - X[:, td]) / rms(X[:, td]) < 0.02)


def test_convergence_from_a_wrong_start():
    """Started 10 mrad off in θ and α, 4 and 2 (x 1e-3) off in q11 and q21, 0.1 rad/s off in
    θ̇ and 0.05 /s in q̇: the start shows at first (the error is several times that of a
    correct start), and after 2 s it is forgotten (the same error as a correct start's,
    within 10 %). Every design point's error map is stable."""
    model = ArmModel()
    sl = model.slices
    err0 = np.zeros(model.nx)
    err0[sl["theta"]] = err0[sl["alpha"]] = [0.01, -0.01]
    err0[sl["q"]] = [0.004, 0.0, 0.002, 0.0]
    err0[sl["theta_dot"]] = [0.1, 0.1]
    err0[sl["q_dot"]] = [0.05, 0.0, 0.05, 0.0]
    X, E, _, est = simulate(QUANSER, x0_error=err0)
    Xc, Ec, _, _ = simulate(QUANSER)
    early, late = slice(0, 50), slice(2000, None)
    for key in ("theta", "q", "theta_dot", "q_dot"):
        s = sl[key]

        def worst(rows, s=s):
            return np.abs(E[rows, s] - X[rows, s]).max(), np.abs(Ec[rows, s] - Xc[rows, s]).max()

        wrong, right = worst(early)
        assert wrong > 5 * right, key
        wrong, right = worst(late)
        assert wrong < 1.1 * right, key
    for theta2 in est.grid:
        assert est.error_spectral_radius(theta2) < 1.0


def test_gauges_see_an_unknown_payload_that_encoders_miss():
    """A plant with 1.5x the payload (the estimator does not know it): with the gauges the
    tip deflections are within 25 %, with encoders only (run with allow_unobservable) they
    are off by their own size - what the refusal is about."""
    heavy = dataclasses.replace(ArmParams(), m_p=0.15, I_p=0.0075)
    errs = {}
    for name, path in (("gauges", QUANSER), ("encoders", ENCODERS)):
        X, E, plant, _ = simulate(path, plant=heavy, allow_unobservable=True)
        nominal = ArmModel()
        vt = np.array([plant.tip_deflections(x) for x in X])
        ve = np.array([nominal.tip_deflections(x) for x in E])
        errs[name] = rms(ve - vt) / rms(vt)
    assert np.all(errs["gauges"] < 0.25), errs
    assert np.all(errs["encoders"] > 0.5) and np.all(errs["encoders"] > 3 * errs["gauges"])


# ------------------------------------------------------------------------------ the kernel
@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")
def test_kernel_equals_the_numpy_reference_over_a_run():
    model = ArmModel()
    cfg = load_sensors(BOTH)
    compiled = StateEstimator(model, cfg, DT, compiled=True)
    reference = StateEstimator(model, cfg, DT, compiled=False)
    assert compiled._kernel is not None and reference._kernel is None
    sim = Simulator(model)
    sim.reset()
    sensors = SensorModel(model, cfg)
    rng = sensors.rng()
    u = np.zeros(2)
    worst = 0.0
    for k in range(3000):
        y = sensors.measure(sim.x, u, rng)
        a = compiled.step(y, u)
        reference.step(y, u)
        worst = max(worst, float(np.abs(compiled.z - reference.z).max()
                                 / max(np.abs(reference.z).max(), 1e-12)))
        u = pulses(k * DT)
        sim.step(u, DT)
    assert np.all(np.isfinite(a)) and worst < 1e-10, worst


# ------------------------------------------------------------------------------ bad input
def test_bad_settings_give_one_clear_error():
    model = ArmModel()
    cfg = load_sensors(QUANSER)
    with pytest.raises(EstimatorError, match=r"dt: expected a control period > 0"):
        StateEstimator(model, cfg, 0.0)
    with pytest.raises(SensorError, match=r"sample_rate: expected 500 Hz"):
        StateEstimator(model, cfg, 2e-3)
    with pytest.raises(EstimatorError, match=r"n_grid: expected an integer >= 2"):
        StateEstimator(model, cfg, DT, n_grid=1)
    with pytest.raises(EstimatorError, match=r"process noise 'torque_drift': expected"):
        ProcessNoise(torque_drift=-1.0)
    with pytest.raises(EstimatorError, match=r"sensors: expected a SensorConfig"):
        StateEstimator(model, str(QUANSER), DT)
    with pytest.raises(EstimatorError, match=r"amplitude: expected 2 tip deflections"):
        check_observability(model, SensorModel(model, cfg), amplitude=[1e-3, -1.0])
    est = StateEstimator(model, cfg, DT)
    z = est.z.copy()
    with pytest.raises(EstimatorError, match=r"y: expected 4 finite readings "
                                             r"\(joint1_motor_encoder, "):
        est.step(np.zeros(3), np.zeros(2))
    with pytest.raises(EstimatorError, match=r"u: expected 2 finite torques"):
        est.step(np.zeros(4), [np.nan, 0.0])
    assert np.array_equal(est.z, z)
    with pytest.raises(EstimatorError, match=r"x0: expected 16 finite values"):
        est.reset(np.zeros(3))


def test_a_weak_gauge_is_refused():
    """Gauges so noisy that a deflection of the stated amplitude is below one σ."""
    cfg = sensors_from_dict({"motor_encoders": {"counts": 4096, "gear": [100, 50]},
                             "strain_gauges": {"half_thickness": 7.673e-4, "noise": 1e-4}},
                            source="noisy")
    with pytest.raises(UnobservableError, match=r"link 1's quasi-static deflection \(its "
                                                r"signal is 0\.\d+ σ"):
        StateEstimator(ArmModel(), cfg, DT)


# ------------------------------------------------------------------------------ intervals
def simulate_jitter(sensor_file, jitter, measured, duration=3.0, seed=3):
    """The plant under :func:`pulses`, stepped over jittered intervals h_k = DT (1 + U(-j,
    j)) (a driver's timer); the estimator predicts over the measured interval
    (``measured``) or always over one period. Returns true and estimated states."""
    model = ArmModel()
    sim = Simulator(model)
    sim.reset()
    cfg = load_sensors(sensor_file)
    sensors = SensorModel(model, cfg)
    rng, jr = sensors.rng(), np.random.default_rng(seed)
    est = StateEstimator(model, cfg, DT)
    X, E = [], []
    u, h, t = np.zeros(2), None, 0.0
    while t < duration:
        y = sensors.measure(sim.x, u, rng)
        E.append(est.step(y, u, dt=h if measured else None))
        X.append(sim.x.copy())
        u = pulses(t)
        h = DT * (1.0 + jr.uniform(-jitter, jitter))
        sim.step(u, h)
        t += h
    return np.array(X), np.array(E), model


def test_the_measured_interval_keeps_the_estimate_under_jitter():
    """±30 % period jitter: predicting over one period puts the timing error into the
    rates (the link rates several times worse than without jitter); over the measured
    interval the estimate is as good as without jitter (within 20 %)."""
    X0, E0, model = simulate_jitter(QUANSER, 0.0, False)
    Xf, Ef, _ = simulate_jitter(QUANSER, 0.3, False)
    Xm, Em, _ = simulate_jitter(QUANSER, 0.3, True)
    td, q = model.slices["theta_dot"], model.slices["q"]

    def err(X, E, s):
        return rms(E[:, s] - X[:, s]) / rms(X[:, s])

    base, fixed, measured = err(X0, E0, td), err(Xf, Ef, td), err(Xm, Em, td)
    assert np.all(fixed > 3 * base), (fixed, base)
    assert np.all(measured < 1.2 * base), (measured, base)
    first = [0, model.m]
    assert np.all(err(Xm, Em, q)[first] < 1.2 * err(X0, E0, q)[first] + 1e-3)


def test_an_interval_of_one_period_is_the_one_period_step():
    model = ArmModel()
    cfg = load_sensors(BOTH)
    a, b = StateEstimator(model, cfg, DT), StateEstimator(model, cfg, DT)
    sensors = SensorModel(model, cfg)
    rng = sensors.rng()
    x = np.zeros(model.nx)
    x[model.slices["theta_dot"]] = [0.3, -0.1]
    for _ in range(20):
        y = sensors.measure(x, np.array([0.1, 0.0]), rng)
        assert np.array_equal(a.step(y, [0.1, 0.0]), b.step(y, [0.1, 0.0], dt=DT))
    # ... and the interval table at one period holds the one-period model
    j = int(np.argmin(np.abs(a.dts - DT)))
    assert abs(a.dts[j] - DT) < 1e-15
    np.testing.assert_allclose(a.A_dt[j], a.A, rtol=0, atol=1e-12)


def test_intervals_are_bounded_to_the_band_and_gaps_predicted_in_steps():
    model = ArmModel()
    cfg = load_sensors(QUANSER)
    est = StateEstimator(model, cfg, DT)
    assert est.interval_steps(1.3 * DT) == (1.3 * DT, 1)
    assert est.interval_steps(0.1 * DT) == (0.5 * DT, 1)  # the band's lower edge
    h, n = est.interval_steps(10 * DT)
    assert n == 5 and abs(h - 2 * DT) < 1e-15
    h, n = est.interval_steps(7 * DT)
    assert n == 4 and abs(h - 1.75 * DT) < 1e-15
    assert est.interval_steps(1000 * DT) == (2 * DT, est.MAX_PREDICTIONS)
    y = SensorModel(model, cfg).ideal(np.zeros(model.nx), np.zeros(2))
    est.step(y, [0.0, 0.0])
    with pytest.raises(EstimatorError, match=r"dt: expected an interval > 0"):
        est.step(y, [0.0, 0.0], dt=-1e-3)
    with pytest.raises(EstimatorError, match=r"dt_band: expected \(lo, hi\)"):
        StateEstimator(model, cfg, DT, dt_band=(1.5, 2.0))


def test_lost_samples_are_predicted_over_the_whole_gap():
    """Only every 6th sample arrives (a subscriber that fell behind): predicted over the
    6 periods and corrected with the gain of a 6-period gap, the first modal coordinates
    stay within 2x of the error with every sample; with the one-period gain the filter
    diverges (its error map over a 6-period gap is unstable)."""
    model = ArmModel()
    sim = Simulator(model)
    sim.reset()
    cfg = load_sensors(QUANSER)
    sensors = SensorModel(model, cfg)
    rng = sensors.rng()
    every = StateEstimator(model, cfg, DT)
    gap = StateEstimator(model, cfg, DT, max_gap=6)
    one = StateEstimator(model, cfg, DT)
    X, E_all, E_gap, E_one = [], [], [], []
    u = np.zeros(2)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(3000):
            y = sensors.measure(sim.x, u, rng)
            E_all.append(every.step(y, u))
            if k % 6 == 0:
                X.append(sim.x.copy())
                dt = None if k == 0 else 6 * DT
                E_gap.append(gap.step(y, u, dt=dt))
                E_one.append(one.z[:one.nx].copy() if not np.all(np.isfinite(one.z))
                             else one.step(y, u, dt=dt))
            u = pulses(k * DT)
            sim.step(u, DT)
    X, E_gap, E_one = np.array(X), np.array(E_gap), np.array(E_one)
    E_all = np.array(E_all)[::6]
    q = model.slices["q"]
    first = [0, model.m]

    def err(E):
        return (rms(E[:, q] - X[:, q]) / rms(X[:, q]))[first]

    assert np.all(err(E_gap) < 2 * err(E_all) + 2e-3), (err(E_gap), err(E_all))
    assert not np.all(err(E_one) < 1.0), err(E_one)  # NaN or far off: diverged
    assert np.array_equal(gap.K_gap[1], gap.K) and gap.K_gap.shape[0] == 7


def test_gap_gains_are_stable_for_every_gap():
    est = StateEstimator(ArmModel(), load_sensors(BOTH), DT, max_gap=4)
    for m in range(1, 5):
        for i in range(len(est.grid)):
            Ca = np.hstack([est.C[i], np.zeros((est.ny, est.nz - est.nx))])
            Am = np.linalg.matrix_power(est.A[i], m)
            rho = np.abs(np.linalg.eigvals((np.eye(est.nz) - est.K_gap[m, i] @ Ca) @ Am))
            assert rho.max() < 1.0
    assert est.gap_periods(3.4 * DT) == 3 and est.gap_periods(40 * DT) == 4
    with pytest.raises(EstimatorError, match=r"max_gap: expected an integer in \[1, 25\]"):
        StateEstimator(ArmModel(), load_sensors(BOTH), DT, max_gap=0)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")
def test_interval_kernel_equals_the_numpy_reference():
    X, _, model = simulate_jitter(BOTH, 0.3, True, duration=0.5)
    cfg = load_sensors(BOTH)
    compiled = StateEstimator(model, cfg, DT, compiled=True, max_gap=6)
    reference = StateEstimator(model, cfg, DT, compiled=False, max_gap=6)
    sensors = SensorModel(model, cfg)
    rng, jr = sensors.rng(), np.random.default_rng(5)
    worst = 0.0
    for x in X:
        y = sensors.measure(x, np.array([0.05, -0.02]), rng)
        h = DT * (1.0 + jr.uniform(-0.6, 5.0))  # inside and beyond the band
        compiled.step(y, [0.05, -0.02], dt=h)
        reference.step(y, [0.05, -0.02], dt=h)
        worst = max(worst, float(np.abs(compiled.z - reference.z).max()
                                 / max(np.abs(reference.z).max(), 1e-12)))
    assert worst < 1e-10, worst


# ------------------------------------------------------------------------------ start
@pytest.mark.parametrize("path", [QUANSER, BOTH])
def test_the_start_is_the_posture_the_encoders_read(path):
    """At rest at θ = [0.3, −0.2] rad: the first estimate is there (within the encoders'
    step), q and the rates zero; without link encoders θ = α."""
    model = ArmModel()
    cfg = load_sensors(path)
    sensors = SensorModel(model, cfg)
    x = np.zeros(model.nx)
    sl = model.slices
    x[sl["theta"]] = x[sl["alpha"]] = [0.3, -0.2]
    y = sensors.measure(x, np.zeros(2), sensors.rng())
    est = StateEstimator(model, cfg, DT)
    x0 = est.initial_state(y)
    step = 2 * np.pi / 4096  # the coarsest encoder (the link side of the both-sides file)
    np.testing.assert_allclose(x0[sl["theta"]], [0.3, -0.2], atol=step)
    np.testing.assert_allclose(x0[sl["alpha"]], [0.3, -0.2], atol=2 * np.pi / 4096 / 50)
    assert not x0[sl["q"]].any() and not x0[model.nx // 2:].any()
    est.reset(x0)
    first = est.step(y, np.zeros(2))
    np.testing.assert_allclose(first[sl["theta"]], [0.3, -0.2], atol=step)
