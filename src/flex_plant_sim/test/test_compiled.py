"""The numba plant (flex_plant_sim.compiled) against the numpy reference ArmModel."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from flex_plant_sim import compiled, sim
from flex_plant_sim.compiled import CompiledArm
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sim import DEFAULT_SUBSTEPS, Simulator, study_torque, substep_study

#: The tests of the compiled kernels need numba; the fallback tests run without it too.
needs_numba = pytest.mark.skipif(
    compiled.NUMBA_IMPORT_ERROR is not None, reason="numba is not installed"
)


def rng_for(*key):
    """A generator seeded by the test's own key: the same draws however tests are selected."""
    return np.random.default_rng([20240611, *(sum(map(ord, str(k))) for k in key)])

#: Parameter sets: 1..4 modes, and one with hub inertia, another payload, stiffer joints,
#: a gear ratio and more damping (every constant block of the packed data differs).
PARAMS = {
    "modes1": ArmParams(modes=1),
    "modes2": ArmParams(),
    "modes3": ArmParams(modes=3),
    "modes4": ArmParams(modes=4),
    "hub_payload": ArmParams(modes=2, J_h=0.01, m_p=0.35, I_p=0.012, k_s=240.0,
                             gear_ratio=1.7, zeta=0.05, rho=0.25, EI=1.3, length=0.45),
    "friction": ArmParams(modes=2, rotor_viscous=2e-3, rotor_coulomb=5e-3),
}


def random_state(model, rng):
    """Random θ ∈ [−π, π], tip deflections of a few cm, joint deflections and rates."""
    s = model.slices
    x = np.zeros(model.nx)
    x[s["theta"]] = rng.uniform(-np.pi, np.pi, 2)
    x[s["q"]] = rng.normal(0.0, 0.02, model.n)
    x[s["alpha"]] = x[s["theta"]] + rng.normal(0.0, 0.05, 2)
    x[s["theta_dot"]] = rng.normal(0.0, 2.0, 2)
    x[s["q_dot"]] = rng.normal(0.0, 0.5, model.n)
    # Rotor rates near 0 too, where the smoothed Coulomb friction tanh(α̇ / 0.01) is linear.
    x[s["alpha_dot"]] = x[s["theta_dot"]] + rng.normal(0.0, 1.0, 2)
    if rng.random() < 0.3:
        x[s["alpha_dot"]] = rng.normal(0.0, 0.01, 2)
    return x


def rel(a, b):
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-300))


@needs_numba
@pytest.mark.parametrize("name", list(PARAMS))
def test_accel_equals_numpy_model(name):
    """ẋ, M and h of the kernels equal ArmModel's over 200 random states and torques."""
    model = ArmModel(PARAMS[name])
    arm = CompiledArm(model)
    s = model.slices
    rng = rng_for("accel", name)
    worst = {"xdot": 0.0, "M": 0.0, "h": 0.0}
    for _ in range(200):
        x = random_state(model, rng)
        u = rng.normal(0.0, 1.0, 2)
        worst["xdot"] = max(worst["xdot"], rel(arm.accel(x, u), model.accel(x, u)))
        M, h = arm.mass_bias(x)
        theta, q, Qd = x[s["theta"]], x[s["q"]], x[model.nq + 2 : 2 * model.nq + 2]
        worst["M"] = max(worst["M"], rel(M, model.mass_matrix(theta, q)))
        worst["h"] = max(worst["h"], rel(h, model.bias(theta, q, Qd[:2], Qd[2:])))
    print(name, {k: f"{v:.2e}" for k, v in worst.items()})
    # M and h are sums of a few products: rounding only. ẋ goes through a solve with
    # cond(M) up to ~5e5 (4 modes), where LU (numpy) and Cholesky (here) round differently.
    assert worst["M"] < 1e-13 and worst["h"] < 1e-13
    assert worst["xdot"] < 1e-11


@needs_numba
@pytest.mark.parametrize("name", ["modes1", "modes3", "hub_payload"])
def test_outputs_equal_numpy_model(name):
    """energy, the tip deflections and positions equal ArmModel's (CompiledArm, Simulator)."""
    model = ArmModel(PARAMS[name])
    arm = CompiledArm(model)
    rng = rng_for("outputs", name)
    fast, ref = Simulator(model, backend="numba"), Simulator(model, backend="numpy")
    reach = 2.0 * model.params.length  # positions may cancel to ~0: compare on the reach

    def close_m(a, b, scale):
        return np.abs(np.asarray(a) - b).max() < 1e-14 * scale

    for _ in range(50):
        x = random_state(model, rng)
        E = model.energy(x)
        v, tip = model.tip_deflections(x), model.tip_position(x)
        tip1 = model.link1_tip_position(x)
        fast.reset(x)
        ref.reset(x)
        # CompiledArm takes the state; the simulators default to their current state.
        for out, arg in ((arm, x), (fast, None), (ref, None)):
            assert abs(out.energy(arg) - E) < 1e-13 * abs(E)
            assert close_m(out.tip_deflections(arg), v, 0.1)  # |v(l)| of a few cm
            assert close_m(out.tip_position(arg), tip, reach)
            assert close_m(out.link1_tip_position(arg), tip1, reach)


@needs_numba
def test_zoh_step_equals_numpy_rk4():
    """One compiled period equals the numpy RK4 loop of sim.rk4_step to rounding."""
    model = ArmModel(PARAMS["hub_payload"])
    arm = CompiledArm(model)
    rng = rng_for("zoh")
    for _ in range(20):
        x = random_state(model, rng)
        u = rng.normal(0.0, 1.0, 2)
        ref = x
        for _ in range(4):
            ref = sim.rk4_step(lambda y, u=u: model.accel(y, u), ref, 2.5e-4)
        got = arm.step(x, u, 2.5e-4, 4)
        assert np.abs(got - ref).max() < 1e-12 * max(1.0, np.abs(ref).max())
        assert not np.shares_memory(got, x)


def _pd_run(backend, params, T=2.0, dt=1e-3, torque_limit=None):
    """The paper-like scenario: a PD law on θ tracks a smooth 2 s swing (written here)."""
    model = ArmModel(params)
    s = Simulator(model, torque_limit=torque_limit, backend=backend)
    assert s.backend == backend
    s.reset()
    kp, kd = np.array([4.0, 2.0]), np.array([0.8, 0.4])
    xs = []
    for k in range(int(round(T / dt))):
        t = k * dt
        r = np.array([1.2, -0.8]) * (1.0 - np.cos(np.pi * t / T)) / 2.0  # 0 to [1.2, -0.8]
        rd = np.array([1.2, -0.8]) * np.pi / (2.0 * T) * np.sin(np.pi * t / T)
        x = s.x
        u = kp * (r - x[:2]) + kd * (rd - x[model.nq + 2 : model.nq + 4])
        s.step(u, dt)
        xs.append(s.x.copy())
    return np.array(xs), s


@needs_numba
@pytest.mark.parametrize("name, limit", [("modes2", None), ("hub_payload", 0.3),
                                         ("friction", None)])
def test_backends_give_the_same_trajectory(name, limit):
    xn, sn = _pd_run("numba", PARAMS[name], torque_limit=limit)
    xr, sr = _pd_run("numpy", PARAMS[name], torque_limit=limit)
    assert np.abs(xr[-1, :2] - [1.2, -0.8]).max() < 0.2  # it really swung to the target
    diff = np.abs(xn - xr).max() / np.abs(xr).max()
    print(f"{name}: max state difference {diff:.2e} (relative to max |x| "
          f"{np.abs(xr).max():.3g}), |theta| diff {np.abs(xn[:, :2] - xr[:, :2]).max():.2e}")
    assert diff < 1e-9
    assert sn.t == sr.t and np.abs(sn.u_applied - sr.u_applied).max() < 1e-9


@needs_numba
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_simulator_api_on_both_backends(backend):
    """Input checks, the RK4 stability refusal, torque clipping and the non-finite error."""
    model = ArmModel(ArmParams())
    s = Simulator(model, backend=backend, torque_limit=0.5)
    assert s.backend == backend and (s.arm is not None) == (backend == "numba")
    assert s.min_substeps(1e-3) == 2 and 2000 < s.omega_max < 3000
    s.reset()
    for bad in ([np.nan, 0.0], [0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="u: expected 2 finite"):
            s.step(bad, 1e-3)
    with pytest.raises(ValueError, match="use at least 7 substeps"):
        s.step([0.0, 0.0], 5e-3)
    s.step([10.0, -10.0], 1e-3)
    assert np.allclose(s.u_applied, [0.5, -0.5]) and s.t == pytest.approx(1e-3)
    assert isinstance(s.state.theta, np.ndarray)
    # A state whose rates overflow h: FloatingPointError, state and time unchanged.
    x0 = np.zeros(model.nx)
    x0[model.nq + 2] = 1e160
    s.reset(x0, t0=3.0)
    with np.errstate(all="ignore"), pytest.raises(FloatingPointError, match="non-finite"):
        s.step([0.0, 0.0], 1e-3)
    assert np.array_equal(s.x, x0) and s.t == 3.0


def test_backend_argument_checked():
    with pytest.raises(ValueError, match="backend"):
        Simulator(ArmModel(), backend="jax")


@needs_numba
def test_kernels_release_the_gil():
    """nogil=True and cache=True on every kernel (a loop thread can step without the GIL)."""
    for k in compiled._KERNELS:
        assert k.targetoptions.get("nogil") is True, k.__name__
        assert k._cache.__class__.__name__ == "FunctionCache", k.__name__


def test_fallback_warns_once(monkeypatch):
    """numba unusable: "auto" falls back to numpy with exactly one warning per process."""
    monkeypatch.setattr(compiled, "NUMBA_IMPORT_ERROR", ImportError("simulated: no numba"))
    monkeypatch.setattr(sim, "_fallback_warned", False)
    model = ArmModel()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sims = [Simulator(model) for _ in range(3)]
        Simulator(model, backend="numpy")
    ours = [w for w in caught if "numba backend not usable" in str(w.message)]
    assert len(ours) == 1, [str(w.message) for w in caught]
    assert issubclass(ours[0].category, RuntimeWarning) and "simulated" in str(ours[0].message)
    assert all(s.backend == "numpy" and s.arm is None for s in sims)
    with pytest.raises(RuntimeError, match="'numba' is not usable"):
        Simulator(model, backend="numba")
    # The fallback plant is the reference itself.
    s = sims[0]
    s.reset()
    s.step([0.2, -0.1], 1e-3)
    x = np.zeros(model.nx)
    for _ in range(s.substeps):
        x = sim.rk4_step(lambda y: model.accel(y, np.array([0.2, -0.1])), x, 1e-3 / s.substeps)
    assert np.array_equal(s.x, x)


def test_fallback_without_numba_installed(tmp_path):
    """In a process where `import numba` fails the package still imports and falls back."""
    script = textwrap.dedent(
        """
        import json, sys, warnings
        sys.modules["numba"] = None  # makes `import numba` raise ImportError
        from flex_plant_sim import compiled
        from flex_plant_sim.model import ArmModel
        from flex_plant_sim.sim import Simulator
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sims = [Simulator(ArmModel()) for _ in range(2)]
        sims[0].step([0.1, 0.0], 1e-3)
        print(json.dumps({
            "import_error": isinstance(compiled.NUMBA_IMPORT_ERROR, ImportError),
            "backends": [s.backend for s in sims],
            "warnings": [str(w.message) for w in caught if w.category is RuntimeWarning],
            "t": sims[0].t,
        }))
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, cwd=tmp_path, timeout=300)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["import_error"]
    assert res["backends"] == ["numpy", "numpy"]
    assert len(res["warnings"]) == 1 and "numba backend not usable" in res["warnings"][0]
    assert res["t"] == pytest.approx(1e-3)


_CACHE_PROBE = textwrap.dedent(
    """
    import json, time
    t0 = time.perf_counter()
    from flex_plant_sim.compiled import CompiledArm
    from flex_plant_sim.model import ArmModel
    model = ArmModel()
    arm = CompiledArm(model)
    t1 = time.perf_counter()
    x = arm.step([0.0] * model.nx, [0.1, 0.0], 2.5e-4, 4)
    arm.accel(x, [0.1, 0.0]); arm.energy(x); arm.mass_bias(x)
    arm.tip_deflections(x); arm.tip_position(x); arm.link1_tip_position(x)
    arm.all_finite(x)
    arm.slow_terms([0.1, 0.2], [0.0, 0.0]); arm.manifold([0.1, 0.2], [0.0, 0.0], [0.1, 0.0])
    arm.rigid_mass_bias_rows([[0.1, 0.2]], [[0.0, 0.0]])
    t2 = time.perf_counter()
    print(json.dumps({"import_model_s": t1 - t0, "first_calls_s": t2 - t1,
                      "stats": CompiledArm.cache_stats()}))
    """
)


@needs_numba
@pytest.mark.slow
def test_cache_makes_a_second_process_start_fast(tmp_path):
    """cache=True: a second process loads every kernel from the on-disk cache (no compile).

    The compile time without a cache and the start-up with it are printed, not asserted.
    """
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _CACHE_PROBE], capture_output=True,
                             text=True, check=True, env=env, timeout=600)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    cold, warm = runs
    print(f"first kernel calls: {cold['first_calls_s']:.2f} s without cache (compile), "
          f"{warm['first_calls_s']:.3f} s with cache, ratio "
          f"{cold['first_calls_s'] / warm['first_calls_s']:.0f}x; imports + model "
          f"{cold['import_model_s']:.2f} s / {warm['import_model_s']:.2f} s")
    for name, (hits, misses) in cold["stats"].items():
        assert hits == 0 and misses >= 1, (name, hits, misses)
    for name, (hits, misses) in warm["stats"].items():
        assert hits >= 1 and misses == 0, (name, hits, misses)
    assert any((tmp_path / "numba_cache").rglob("*.nbc"))


def square_torque(t):
    """Torque jumps of ±0.5 and ±0.2 N m every 0.25 s and 0.15 s: the harsh case for RK4."""
    return np.array([0.5 if t % 0.5 < 0.25 else -0.5, -0.2 if t % 0.3 < 0.15 else 0.2])


@needs_numba
@pytest.mark.slow
def test_default_substeps_meet_the_target_against_dop853():
    """DEFAULT_SUBSTEPS at 1 ms keeps |θ − θ_DOP853| < 1e-6 rad over 2 s (smooth and jumps).

    On the jumping torque 2 substeps miss the target, and halving h divides the error by
    about 2⁴ (RK4's order, so the DOP853 reference is far more accurate than the runs).
    """
    model = ArmModel()
    smooth = substep_study(model, substeps=(DEFAULT_SUBSTEPS,), torque=study_torque,
                           timing_steps=10)[0]
    rows = substep_study(model, substeps=sorted({2, DEFAULT_SUBSTEPS, 8}),
                         torque=square_torque, timing_steps=10)
    by = {r["substeps"]: r for r in rows}
    print({k: f"{r['theta_err_max']:.2e}" for k, r in by.items()},
          f"smooth: {smooth['theta_err_max']:.2e}")
    assert smooth["allowed"] and smooth["theta_err_max"] < 1e-6
    assert by[DEFAULT_SUBSTEPS]["allowed"] and by[DEFAULT_SUBSTEPS]["theta_err_max"] < 1e-6
    assert by[2]["theta_err_max"] > 1e-6
    order = np.log2(by[2]["theta_err_max"] / by[8]["theta_err_max"]) / 2.0
    assert 3.5 < order < 4.5, order


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_compiled_singular_pieces_equal_the_numpy_ones(modes):
    """The controllers' per-period pieces (manifold, slow inertia and bias) compiled."""
    from flex_plant_sim.singular import SingularPerturbation

    model = ArmModel(dataclasses.replace(ArmParams(), modes=modes))
    fast, ref = SingularPerturbation(model, "numba"), SingularPerturbation(model, "numpy")
    rng = np.random.default_rng(modes)
    for _ in range(40):
        th, thd, ub = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(-1, 1, 2)
        q1, d1 = fast.manifold(th, thd, ub)
        q0, d0 = ref.manifold(th, thd, ub)
        # rounding level relative to the largest entry (M⁻¹ has cond ~1e5 with 3 modes)
        np.testing.assert_allclose(q1, q0, rtol=0, atol=1e-11 * np.abs(q0).max())
        np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-11 * np.abs(d0).max())
        np.testing.assert_allclose(fast.slow_mass(th), ref.slow_mass(th), rtol=1e-13)
        np.testing.assert_allclose(fast.slow_bias(th, thd), ref.slow_bias(th, thd), rtol=1e-12,
                                   atol=1e-15)
