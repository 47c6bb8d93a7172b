"""The sensor model (flex_plant_sim.sensors) and its kernel, against independent physics."""

import math
from pathlib import Path

import numpy as np
import pytest

from flex_plant_sim.model import ArmModel
from flex_plant_sim.modes import clamped_mass_modes
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sensors import (
    SensorError,
    SensorModel,
    load_sensors,
    sensors_from_dict,
    tip_normal_accelerations,
)
from flex_plant_sim.sensors import kernels as sensor_kernels
from flex_plant_sim.sim import Simulator

CONFIG = Path(__file__).resolve().parents[1] / "config"
H = 7.673e-4  # half-thickness of the shipped files [m]

#: Every kind of channel, with noise and quantisation on some.
FULL = {"seed": 5,
        "motor_encoders": {"counts": 4096, "gear": [100, 50]},
        "link_encoders": {"counts": 4096, "noise": 1e-4},
        "strain_gauges": {"half_thickness": H, "gain": [2.0, 1.0], "bias": [1e-5, -2e-5],
                          "noise": [1e-6, 5e-7], "quantum": [0.0, 1e-6]},
        "tip_accelerometers": {"noise": 0.01, "bias": [0.1, 0.0], "gain": [1.0, 3.0]}}


def rng_for(*key):
    """A generator seeded by the test's own key."""
    return np.random.default_rng([20240622, *(sum(map(ord, str(k))) for k in key)])


def random_state(model, rng):
    s = model.slices
    x = np.zeros(model.nx)
    x[s["theta"]] = rng.uniform(-np.pi, np.pi, 2)
    x[s["q"]] = rng.normal(0.0, 0.01, model.n)
    x[s["alpha"]] = x[s["theta"]] + rng.normal(0.0, 0.002, 2)
    x[s["theta_dot"]] = rng.normal(0.0, 1.0, 2)
    x[s["q_dot"]] = rng.normal(0.0, 0.1, model.n)
    x[s["alpha_dot"]] = x[s["theta_dot"]] + rng.normal(0.0, 0.1, 2)
    return x


# ------------------------------------------------------------------------------ mode shapes
@pytest.mark.parametrize("params", [ArmParams(), ArmParams(modes=3, m_p=0.3, I_p=0.01, J_h=0.004,
                                                           EI=1.4, rho=0.25, length=0.6)])
def test_root_curvature_balances_the_inertial_moment(params):
    """EI φ''(0) of a mode vibrating at ω is the root bending moment of its inertial loads:
    ω² (∫ρ x φ dx + M_t l φ(l) + J_t φ'(l)) - from the quadrature values of the shape, not
    from its coefficients."""
    model = ArmModel(params)
    p, l = params, params.length
    tips = [(p.rho * l + p.m_p, p.rho * l**3 / 3 + p.m_p * l**2 + p.I_p + p.J_h),
            (p.m_p, p.I_p + p.J_h)]
    for link, (M_t, J_t) in zip((model.link1, model.link2), tips, strict=True):
        moment = link.omega**2 * (p.rho * (link.w * link.x) @ link.phi + M_t * l * link.phi_l
                                  + J_t * link.dphi_l)
        assert np.allclose(p.EI * link.ddphi_0, moment, rtol=1e-9)


def test_root_curvature_of_a_bare_cantilever():
    """Clamped-free, unit modal mass: φ = (cosh − cos − σ(sinh − sin)) / √(ρ l), so
    |φ''(0)| = 2 β² / √(ρ l) with the textbook β l = 1.8751, 4.6941, 7.8548."""
    rho, length = 0.2, 0.5
    ms = clamped_mass_modes(3, rho=rho, EI=1.0, length=length)
    beta = np.array([1.87510407, 4.69409113, 7.85475744]) / length
    assert np.allclose(np.abs(ms.ddphi_0), 2 * beta**2 / math.sqrt(rho * length), rtol=1e-6)


def test_shapes_at_match_the_tables():
    model = ArmModel()
    for link in (model.link1, model.link2):
        s = link.shapes_at(link.x)
        assert np.allclose(s[0], link.phi, atol=1e-13)
        assert np.allclose(s[1], link.dphi, atol=1e-12)
        assert np.allclose(s[2], link.ddphi, atol=1e-11)
        # and a second difference of φ at the root gives φ''(0)
        h = 1e-4
        f = link.shapes_at([0.0, h, 2 * h])[0]
        assert np.allclose((f[2] - 2 * f[1] + f[0]) / h**2, link.ddphi_0, rtol=2e-3)


# ------------------------------------------------------------------------------ channels
def test_channel_names_and_order():
    sm = SensorModel(ArmModel(), sensors_from_dict(FULL))
    assert sm.names == ["joint1_motor_encoder", "joint2_motor_encoder", "joint1_link_encoder",
                        "joint2_link_encoder", "link1_strain", "link2_strain",
                        "link1_tip_accel", "link2_tip_accel"]
    assert sm.units[:5] == ["rad"] * 4 + ["2 x strain"]


def test_strain_is_the_root_moment_over_EI():
    """ε = h M(0)/EI with the root moment of each mode from its inertial loads (the
    independent route of the test above), times the gain, plus the bias."""
    params = ArmParams(m_p=0.2, EI=1.3)
    model = ArmModel(params)
    sm = SensorModel(model, sensors_from_dict(FULL))
    p, l, m = params, params.length, params.modes
    tips = [(p.rho * l + p.m_p, p.rho * l**3 / 3 + p.m_p * l**2 + p.I_p),
            (p.m_p, p.I_p)]
    rng = rng_for("strain")
    for _ in range(20):
        x = random_state(model, rng)
        q = x[model.slices["q"]]
        y = sm.ideal(x, np.zeros(2))
        for i, (link, (M_t, J_t)) in enumerate(zip((model.link1, model.link2), tips,
                                                    strict=True)):
            per_mode = link.omega**2 * (p.rho * (link.w * link.x) @ link.phi
                                        + M_t * l * link.phi_l + J_t * link.dphi_l)
            eps = H * (per_mode @ q[i * m:(i + 1) * m]) / p.EI
            assert y[4 + i] == pytest.approx(FULL["strain_gauges"]["gain"][i] * eps
                                             + FULL["strain_gauges"]["bias"][i], rel=1e-9)


def test_encoder_quantisation_is_uniform_within_a_count():
    """Readings are whole counts, within half a count of the angle, and the error over many
    angles is uniform: mean 0, variance step²/12 (the R the estimator uses)."""
    cfg = sensors_from_dict({"seed": 3, "motor_encoders": {"counts": 4096, "gear": [100, 50]},
                             "link_encoders": {"counts": 4096}})
    model = ArmModel()
    sm = SensorModel(model, cfg)
    steps = np.concatenate([2 * np.pi / (4096 * np.array([100, 50])),
                            [2 * np.pi / 4096] * 2])
    rng, noise = rng_for("quant"), sm.rng()
    errs = []
    for _ in range(20000):
        x = random_state(model, rng)
        y = sm.measure(x, np.zeros(2), noise)
        truth = np.concatenate([x[model.slices["alpha"]], x[model.slices["theta"]]])
        counts = y / steps
        assert np.allclose(counts, np.round(counts), atol=1e-6)
        errs.append((y - truth) / steps)
    errs = np.array(errs)
    assert np.abs(errs).max() <= 0.5 + 1e-9
    n = len(errs)
    assert np.all(np.abs(errs.mean(0)) < 4 * math.sqrt(1 / 12 / n))
    # variance of a uniform on [-1/2, 1/2]: 1/12, std of the estimate √(1/180 / n)
    assert np.all(np.abs(errs.var(0) - 1 / 12) < 4 * math.sqrt(1 / 180 / n))
    assert np.allclose(np.diag(sm.R), steps**2 / 12, rtol=1e-12)


def test_noise_statistics_and_seeding():
    """At a fixed state the readings scatter about the noise-free value + bias with the
    configured std; one seed repeats the run, another does not."""
    cfg = sensors_from_dict({"seed": 11, "strain_gauges": {
        "half_thickness": H, "noise_fraction": 0.01, "reference_strain": [1.2e-4, 5e-5],
        "bias": [3e-6, 0.0]}, "tip_accelerometers": {"noise": [0.02, 0.05]}})
    model = ArmModel()
    sm = SensorModel(model, cfg)
    x = random_state(model, rng_for("noise"))
    u = np.array([0.1, -0.05])
    xdot = model.accel(x, u)
    clean = sm.ideal(x, u, xdot)
    rng = sm.rng()
    ys = np.array([sm.measure(x, u, rng, xdot) for _ in range(20000)])
    std = np.array([1.2e-6, 5e-7, 0.02, 0.05])
    n = len(ys)
    assert np.all(np.abs(ys.mean(0) - clean) < 4 * std / math.sqrt(n))
    assert np.all(np.abs(ys.std(0) / std - 1) < 4 / math.sqrt(2 * n))
    assert np.allclose(np.diag(sm.R), std**2)
    again = sm.rng()
    assert np.array_equal([sm.measure(x, u, again, xdot) for _ in range(5)], ys[:5])
    other = SensorModel(model, sensors_from_dict({**{"seed": 12}, **{
        k: v for k, v in FULL.items() if k == "strain_gauges"}}))
    assert not np.array_equal(other.measure(x, u, other.rng())[:2], ys[0, :2])


def test_covariance_matches_quantisation_and_noise():
    """The empirical covariance of y − ideal over random states is R (diagonal)."""
    cfg = sensors_from_dict({"seed": 2, "motor_encoders": {"counts": 1024, "gear": 3.0},
                             "strain_gauges": {"half_thickness": H, "noise": 2e-6,
                                               "quantum": 1e-6}})
    model = ArmModel()
    sm = SensorModel(model, cfg)
    rng, noise = rng_for("cov"), sm.rng()
    e = []
    for _ in range(20000):
        x = random_state(model, rng)
        e.append(sm.measure(x, np.zeros(2), noise) - sm.ideal(x, np.zeros(2)))
    cov = np.cov(np.array(e).T)
    R = sm.R
    assert np.allclose(np.diag(cov), np.diag(R), rtol=0.05)
    corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.abs(corr - np.eye(len(R))).max() < 4 / math.sqrt(len(e))  # independent channels


def test_tip_acceleration_is_the_second_difference_of_the_tip_position():
    """The accelerometer law against the model's tip positions along a simulated motion:
    (p(t+h) − 2p(t) + p(t−h))/h² projected on the deformed tip normal."""
    model = ArmModel()
    sim = Simulator(model, substeps=1)
    sim.reset()
    h = 2e-5
    xs = []
    u = np.array([0.35, -0.12])  # held: the second difference sees one smooth solution
    for _ in range(30000):
        xs.append(sim.x.copy())
        sim.step(u, h)
    s, m = model.slices, model.m
    worst = 0.0
    for k in range(2000, 29000, 3000):
        x = xs[k]
        q = x[s["q"]]
        psi1 = x[0] + model.link1.dphi_l @ q[:m]
        psi2 = x[0] + x[1] + model.link1.dphi_l @ q[:m] + model.link2.dphi_l @ q[m:]
        got = tip_normal_accelerations(model, x, model.accel(x, u))
        for i, (pos, psi) in enumerate(((model.link1_tip_position, psi1),
                                        (model.tip_position, psi2))):
            a = (pos(xs[k + 1]) - 2 * pos(x) + pos(xs[k - 1])) / h**2
            want = -math.sin(psi) * a[0] + math.cos(psi) * a[1]
            worst = max(worst, abs(got[i] - want) / max(abs(want), 1e-3))
    assert abs(xs[-1][0]) > 0.5  # a real motion, not a vibration about rest
    assert worst < 1e-4, worst


def test_accelerometer_linear_map_is_the_jacobian_at_rest():
    """linear_map(θ2) rows of the accelerometers equal a central-difference Jacobian of the
    exact reading (with ẋ from the model) at rest at θ = [0, θ2]."""
    model = ArmModel()
    sm = SensorModel(model, sensors_from_dict(FULL))
    for theta2 in (0.0, 0.7, 2.5):
        x0 = np.zeros(model.nx)
        x0[1] = x0[model.slices["alpha"].start + 1] = theta2
        C, D = sm.linear_map(theta2)
        J = np.empty((sm.ny, model.nx))
        eps = 1e-7
        for j in range(model.nx):
            e = np.zeros(model.nx)
            e[j] = eps
            J[:, j] = (sm.ideal(x0 + e, np.zeros(2)) - sm.ideal(x0 - e, np.zeros(2))) / (2 * eps)
        assert np.allclose(C, J, rtol=1e-5, atol=1e-6 * np.abs(C).max())
        assert np.all(D == 0.0)


@pytest.mark.skipif(not sensor_kernels.AVAILABLE, reason="numba is not installed")
def test_kernel_equals_the_numpy_model():
    model = ArmModel(ArmParams(modes=3))
    sm = SensorModel(model, sensors_from_dict(FULL))
    arrays = sm.kernel_arrays()
    rng = rng_for("kernel")
    for _ in range(200):
        x = random_state(model, rng)
        u = rng.normal(0, 0.2, 2)
        xdot = model.accel(x, u)
        w = rng.standard_normal(sm.ny)
        y = np.empty(sm.ny)
        sensor_kernels.measure_into(*arrays, x, xdot, u, w, y)
        ref = sm.from_noise(x, u, w, xdot)
        assert np.allclose(y, ref, rtol=1e-12, atol=1e-15)
    # measure() runs the kernel (the plant's accelerations from the compiled arm); the same
    # draws as the numpy path, and a block of draws is the sequence of single draws
    numpy_sm = SensorModel(model, sensors_from_dict(FULL), compiled=False)
    assert sm._kernel is not None and numpy_sm._kernel is None
    r1, r2 = sm.rng(), numpy_sm.rng()
    block = sm.rng().standard_normal((50, sm.ny))
    for k in range(50):
        x = random_state(model, rng)
        a, b = sm.measure(x, np.zeros(2), r1), numpy_sm.measure(x, np.zeros(2), r2)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12)
        assert np.allclose(a, sm.from_noise(x, np.zeros(2), block[k]), rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------------------ the files
def test_shipped_files():
    quanser = SensorModel(ArmModel(), load_sensors(CONFIG / "sensors_quanser_2dsfl.yaml"))
    assert quanser.names == ["joint1_motor_encoder", "joint2_motor_encoder", "link1_strain",
                             "link2_strain"]
    # 4096 counts before 100:1 and 50:1
    assert np.allclose(quanser.step[:2], 2 * np.pi / (4096 * np.array([100.0, 50.0])))
    assert np.allclose(quanser.noise_std[2:], [1.2071e-6, 5.41e-7])
    both = SensorModel(ArmModel(), load_sensors(CONFIG / "sensors_motor_link_gauges.yaml"))
    assert both.names[2:4] == ["joint1_link_encoder", "joint2_link_encoder"]
    assert np.allclose(both.step[2:4], 2 * np.pi / 4096)
    enc = SensorModel(ArmModel(), load_sensors(CONFIG / "sensors_encoders_only.yaml"))
    assert all("encoder" in n for n in enc.names) and enc.ny == 4


@pytest.mark.parametrize("data, field, expected", [
    ({"motor_encoders": {"counts": 4096.5}}, "motor_encoders.counts", "an integer"),
    ({"motor_encoders": {"counts": [4096, 0]}}, "motor_encoders.counts[1]", ">= 1"),
    ({"motor_encoders": {"counts": [1, 2, 3]}}, "motor_encoders.counts", "list of 2"),
    ({"motor_encoders": {"gear": -1}}, "motor_encoders.gear", "> 0"),
    ({"motor_encoders": {"noise": -1e-3}}, "motor_encoders.noise", ">= 0"),
    ({"motor_encoders": {"enabled": "yes"}}, "motor_encoders.enabled", "true or false"),
    ({"motor_encoders": {"count": 4096}}, "motor_encoders: unknown field 'count'", "counts"),
    ({"motor_encoder": {}}, "unknown field 'motor_encoder'", "motor_encoders"),
    ({"seed": -1, "motor_encoders": {}}, "seed", ">= 0"),
    ({"sample_rate": 0, "motor_encoders": {}}, "sample_rate", "> 0"),
    ({"strain_gauges": {"noise": 1e-6}}, "strain_gauges.half_thickness", "> 0 [m]"),
    ({"strain_gauges": {"half_thickness": H}}, "strain_gauges.noise[0]", "quantisation"),
    ({"strain_gauges": {"half_thickness": H, "noise": 1e-6, "noise_fraction": 0.01,
                        "reference_strain": 1e-4}}, "strain_gauges.noise", "got both"),
    ({"strain_gauges": {"half_thickness": H, "noise_fraction": 0.01}},
     "strain_gauges.reference_strain", "go together"),
    ({"strain_gauges": {"half_thickness": H, "noise": 1e-6, "gain": 0}},
     "strain_gauges.gain", "!= 0"),
    ({"tip_accelerometers": {"noise": "loud"}}, "tip_accelerometers.noise", "a number"),
    ({"motor_encoders": {"enabled": False}}, "at least one enabled", "motor_encoders"),
    ([1, 2], "expected a mapping", "motor_encoders"),
])
def test_bad_settings_give_one_clear_error(data, field, expected):
    with pytest.raises(SensorError) as info:
        sensors_from_dict(data, source="sensor file 'x.yaml'")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("sensor file 'x.yaml'")
    assert field in msg and expected in msg


def test_bad_files_give_one_clear_error(tmp_path):
    cases = {"missing.yaml": None, "bad.yaml": "motor_encoders: [", "empty.yaml": "",
             "folder": "dir", "scalar.yaml": "3\n"}
    expected = {"missing.yaml": "no such file", "bad.yaml": "invalid YAML",
                "empty.yaml": "empty file", "folder": "is a folder",
                "scalar.yaml": "expected a mapping"}
    for name, text in cases.items():
        path = tmp_path / name
        if text == "dir":
            path.mkdir()
        elif text is not None:
            path.write_text(text)
        with pytest.raises(SensorError) as info:
            load_sensors(path)
        assert expected[name] in str(info.value) and name in str(info.value)
    path = tmp_path / "ok.yaml"
    path.write_text("sensors:\n  sample_rate: 500\n  motor_encoders: {counts: 4096}\n")
    cfg = load_sensors(path)
    cfg.check_period(2e-3)
    with pytest.raises(SensorError, match=r"sample_rate: expected 1000 Hz .*got 500"):
        cfg.check_period(1e-3)
