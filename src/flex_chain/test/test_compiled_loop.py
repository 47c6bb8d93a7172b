"""The compiled control chain and offline loop against the Python reference, bit for bit.

``run_offline(engine="reference")`` is the Python loop (PlantLoop + ControlChain calling the
controllers' own step methods, which run the same kernels one by one, as the nodes do);
``engine="compiled"`` is one compiled call for the whole run. Both must give the same floats
in every recorded field, the same outcome, cause and time, for every configuration of
``flexarm run`` and of the study (controllers, gain sets, feedback, fast parts, delays,
noise, repeated trials, plant mismatch, more modes), and for every way a run can end.
"""

import dataclasses
import math

import numpy as np
import pytest

from flex_analysis.study.configs import BASELINE, CONFIGS, PAPER_ROTOR, make_stack
from flex_analysis.study.montecarlo import SCENARIOS, mc_draw
from flex_analysis.study.runs import NoiseMeasure
from flex_analysis.study.trajectories import RepeatedTrajectory
from flex_chain import compiled as compiled_chain
from flex_chain.chain import ChainFault, ControlChain
from flex_chain.closed_loop import build_stack, run_offline
from flex_plant_sim.params import ArmParams

FIELDS = ("t", "stamps_ns", "x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "u_applied",
          "e_f", "z_norm", "w_norm", "v_norm", "f_hat", "tip", "tip_deflection", "energy")
BY_NAME = {c.name: c for c in CONFIGS}


def assert_identical(got, want):
    assert got.meta["engine"] == "compiled" and want.meta["engine"] == "reference"
    assert len(got) == len(want)
    assert (got.outcome, got.cause, got.t_event_s) == (want.outcome, want.cause,
                                                      want.t_event_s)
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(got[f]), np.asarray(want[f]), err_msg=f)


def both(make, duration, dt=1e-3, measure=None, **kw):
    got = run_offline(make(), duration, dt, engine="compiled",
                      measure=None if measure is None else measure(), **kw)
    want = run_offline(make(), duration, dt, engine="reference",
                       measure=None if measure is None else measure(), **kw)
    assert_identical(got, want)
    return got


@pytest.mark.parametrize("config", [*CONFIGS, BASELINE], ids=lambda c: c.name)
def test_every_study_configuration(config):
    got = both(lambda: make_stack(config, seed=1), 1.0)
    if config.gains == "paper":
        assert got.outcome == "diverged" and "beyond the 2 N m limit" in got.cause
    else:
        assert got.outcome == "finished" and len(got) == 1001


@pytest.mark.parametrize("controller", ["snhc", "sclc"])
def test_the_paper_scenario_whole(controller):
    got = both(lambda: build_stack(controller, "tuned"), 6.0)
    assert got.outcome == "finished" and len(got) == 6001
    assert np.abs(got.theta_d - got.x[:, :2]).max() < 0.03


@pytest.mark.parametrize("case", ["rotor", "paper", "three_modes", "paper_rotor_20us"])
def test_run_choices(case):
    if case == "rotor":
        both(lambda: build_stack("snhc", "tuned", feedback="rotor"), 1.0)
    elif case == "paper":
        both(lambda: build_stack("sclc", "paper"), 0.5)
    elif case == "three_modes":
        both(lambda: build_stack("snhc", "tuned", params=ArmParams(modes=3)), 0.5)
    else:
        got = both(lambda: make_stack(PAPER_ROTOR), 0.02, dt=PAPER_ROTOR.dt)
        assert len(got) == 1001


@pytest.mark.parametrize("delay", [1, 2, 5])
def test_measurement_delay(delay):
    both(lambda: make_stack(BY_NAME["tuned"], seed=0), 1.0, delay_periods=delay)


@pytest.mark.parametrize("name", ["tuned", "sclc"])
def test_sensor_noise(name):
    config = BY_NAME.get(name, BASELINE)
    spec = SCENARIOS["sensor_noise"]["noise"]
    got = both(lambda: make_stack(config, seed=0), 1.0, measure=lambda: NoiseMeasure(spec, 2))
    clean = run_offline(make_stack(config, seed=0), 1.0)
    assert not np.array_equal(got.u, clean.u)  # the noise reached the controllers


def test_noise_array_is_the_draws_of_the_calls():
    m = NoiseMeasure(SCENARIOS["sensor_noise"]["noise"], 2)
    x = np.zeros(16)
    calls = np.array([m(x, k) for k in range(5)])
    np.testing.assert_array_equal(calls, m.noise(5, 16))


def test_repeated_trials_and_mismatch():
    both(lambda: make_stack(BY_NAME["tuned_f100"], seed=0,
                            trajectory=RepeatedTrajectory(2, 0.6, 0.2)), 1.6)
    both(lambda: make_stack(BY_NAME["tuned"], seed=3, params=mc_draw(3),
                            design_params=ArmParams()), 1.0)
    both(lambda: make_stack(BASELINE, params=mc_draw(5), design_params=ArmParams()), 1.0)


@pytest.mark.parametrize("name,delay", [("mech_base", 0), ("residual", 0), ("rotor", 2),
                                        ("sclc", 0)])
def test_the_network_probe_of_the_compiled_loop_is_the_wrappers(name, delay):
    """The study's network probe measured afterwards from the weights the compiled loop
    kept (``probe_every``) gives the rows the Python :class:`_Probe` wrapper gives in the
    reference loop: same steps, same weights, same state and reference seen."""
    from flex_analysis.study.configs import _by_name
    from flex_analysis.study.runs import _Probe, probe_rows

    cfg = _by_name()[name]

    def make():
        return make_stack(cfg, seed=0 if cfg.seeded else None,
                          trajectory=RepeatedTrajectory(1, 2.5, 0.3))

    got_stack = make()
    got = compiled_chain.run_compiled(got_stack, 5.6, cfg.dt, delay_periods=delay,
                                      probe_every=20)
    rows = probe_rows(got, got_stack.slow, got_stack.feedback, cfg.dt)
    want_stack = make()
    want_stack.slow = _Probe(want_stack.slow, 20)
    want = run_offline(want_stack, 5.6, cfg.dt, engine="reference", delay_periods=delay)
    assert got.outcome == want.outcome == "finished"
    assert len(rows) == len(want_stack.slow.rows) == 5600 // 20 + 1
    np.testing.assert_allclose(np.array(rows), np.array(want_stack.slow.rows), rtol=1e-12,
                               atol=0.0, equal_nan=True)
    if name == "sclc":
        assert np.isnan(np.array(rows)[:, 1:]).all()
    else:  # the network learned: the probe saw its weights move
        assert np.array(rows)[-1, 1] > 0 and np.array(rows)[-1, 2] > 0


def test_saturation_scenario():
    p = dataclasses.replace(ArmParams(), torque_max=0.15)
    got = both(lambda: make_stack(BY_NAME["tuned"], seed=0, params=p,
                                  design_params=ArmParams(), stop_on_saturation=False), 1.5)
    assert np.abs(got.u_applied).max() == pytest.approx(0.15)


def test_a_trajectory_without_a_program_is_sampled_into_a_table():
    class Ramp:  # any object with sample(t)
        def sample(self, t):
            from types import SimpleNamespace

            return SimpleNamespace(pos=np.array([0.1 * t, 0.0]), vel=np.array([0.1, 0.0]),
                                   acc=np.zeros(2))

    got = both(lambda: build_stack("sclc", "tuned", trajectory=Ramp()), 0.5)
    np.testing.assert_allclose(got.theta_d[:, 0], 0.1 * got.t, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------- endings
@pytest.mark.parametrize("ending, cause", [
    ("tracking", "slow_controller: tracking error joint1"),
    ("slew", "slew-rate limit for 0.5 s"),
    ("state", "deflection"),
    ("simulation", "simulation: state became non-finite"),
])
def test_every_way_a_run_ends(ending, cause):
    if ending == "tracking":
        make = lambda: build_stack("snhc", "tuned", tracking_error_max=2e-4)  # noqa: E731
    elif ending == "slew":
        p = dataclasses.replace(ArmParams(), torque_rate_max=0.02)
        make = lambda: build_stack("sclc", "tuned", params=p)  # noqa: E731
    elif ending == "state":
        p = dataclasses.replace(ArmParams(), delta_max=1e-4)
        make = lambda: build_stack("sclc", "tuned", params=p)  # noqa: E731
    else:  # the paper's gains with every limit off blow up
        p = dataclasses.replace(ArmParams(), torque_max=1e300, torque_rate_max=1e300,
                                theta_max=1e300, speed_max=1e300, delta_max=1e300,
                                tip_deflection_max=1e300)
        make = lambda: build_stack("snhc", "paper", params=p,  # noqa: E731
                                   tracking_error_max=1e300, stop_on_saturation=False)
    got = both(make, 2.0)
    assert got.outcome == "diverged" and cause in got.cause, got.cause


def test_the_stack_objects_hold_the_final_state():
    """After a compiled run the controllers read as after the reference run."""
    a, b = build_stack("snhc", "tuned"), build_stack("snhc", "tuned")
    run_offline(a, 0.5, engine="compiled")
    run_offline(b, 0.5, engine="reference")
    np.testing.assert_array_equal(a.slow.W, b.slow.W)
    np.testing.assert_array_equal(a.slow.V, b.slow.V)
    np.testing.assert_array_equal(a.fast.x_w, b.fast.x_w)
    assert a.slow.z_norm == b.slow.z_norm and a.fast.gamma == b.fast.gamma
    np.testing.assert_array_equal(a.sim.x, b.sim.x)


def test_engine_choice():
    s = build_stack("sclc", "tuned")
    assert run_offline(s, 0.01).meta["engine"] == "compiled"  # auto
    with pytest.raises(ValueError, match="engine"):
        run_offline(s, 0.01, engine="fast")

    def measure(x, _k):  # a plain function: only the reference can call it
        return x

    assert run_offline(s, 0.01, measure=measure).meta["engine"] == "reference"
    with pytest.raises(ValueError, match="does not cover"):
        run_offline(s, 0.01, measure=measure, engine="compiled")


# ---------------------------------------------------------------------------- one period
def test_one_period_chain_equals_the_reference_chain():
    """CompiledChain (the chained deployment's) against ControlChain, state by state over
    the states of a reference run, faults included."""
    ref_run = run_offline(build_stack("snhc", "tuned"), 1.0, engine="reference")
    a, b = build_stack("snhc", "tuned"), build_stack("snhc", "tuned")
    dt, period_ns = 1e-3, 1_000_000

    def slow_step(stack):
        from flex_slow_nn.factory import SensorView

        return lambda _s, state, ref: stack.slow.step(SensorView(state, stack.feedback), ref,
                                                      dt)

    py = ControlChain(lambda _s, t: b.trajectory.sample(t), slow_step(b),
                      lambda _s, state, ub: b.fast.step(state, ub, dt),
                      lambda _s, ub, uf: b.summer.step(ub, uf), 2, dt, period_ns, b.envelope)
    cc = compiled_chain.CompiledChain(lambda: a.trajectory, a.slow, a.fast, a.summer, 2, dt,
                                      period_ns, a.envelope)
    for k, x in enumerate(ref_run.x):
        ua = cc.answer(k * period_ns, x)
        ub = py.answer(k * period_ns, x)
        np.testing.assert_array_equal(ua, ub)
        for got, want in zip(cc.last[1:], py.last[1:], strict=True):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(cc.last[0].pos, py.last[0].pos)
    cc.sync_back()
    assert a.slow.z_norm == b.slow.z_norm
    bad = ref_run.x[-1].copy()
    bad[0] += 1.0  # far off the reference: the tracking envelope
    with pytest.raises(ChainFault) as got:
        cc.answer(len(ref_run) * period_ns, bad)
    with pytest.raises(ChainFault) as want:
        py.answer(len(ref_run) * period_ns, bad)
    assert (got.value.source, got.value.reason) == (want.value.source, want.value.reason)
    bad[3] = math.nan  # a non-finite modal coordinate: the fast part names it
    cc.envelope = py.envelope = dataclasses.replace(a.envelope, tracking_error=10.0)
    cc.arrays.limits[0] = 10.0
    with pytest.raises(ChainFault) as got:
        cc.answer((len(ref_run) + 1) * period_ns, bad)
    with pytest.raises(ChainFault) as want:
        py.answer((len(ref_run) + 1) * period_ns, bad)
    assert (got.value.source, got.value.reason) == (want.value.source, want.value.reason)
    assert got.value.source == "fast_controller" and "state.q" in got.value.reason


# ---------------------------------------------------------------------------- the cache
def test_the_kernel_copy_is_renamed_when_any_source_changes(tmp_path):
    """numba's cache checks only the compiled function's own file: the chain's copy is
    named after a hash of every source it composes, so a changed kernel recompiles."""
    sources = compiled_chain._kernel_sources()
    assert {f"{p.parent.name}/{p.name}" for p in sources} >= {
        "flex_chain/kernels.py", "flex_plant_sim/compiled.py", "flex_slow_nn/kernels.py",
        "flex_plant_sim/loop_kernels.py", "flex_chain/kernels_layout.py"}
    copies = []
    for p in sources:
        c = tmp_path / p.parent.name / p.name
        c.parent.mkdir(exist_ok=True)
        c.write_bytes(p.read_bytes())
        copies.append(c)
    tag = compiled_chain.source_tag(copies)
    assert tag == compiled_chain.source_tag(sources)
    for c in copies[1:]:  # each dependency alone changes the name
        text = c.read_bytes()
        c.write_bytes(text + b"\n# changed\n")
        assert compiled_chain.source_tag(copies) != tag
        c.write_bytes(text)
    assert compiled_chain.source_tag(copies) == tag
    module = compiled_chain.kernels()
    assert module.__name__.endswith(tag) and module.__file__.endswith(f"_{tag}.py")


_PROBE = r"""
import json, time
t0 = time.perf_counter()
from flex_chain.closed_loop import build_stack, run_offline
from flex_chain import compiled as compiled_chain
run_offline(build_stack("sclc", "tuned"), 0.01, engine="compiled")
k = compiled_chain.kernels()
stats = {f.__name__: (sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))
         for f in (k.offline_loop,)}
print(json.dumps({"stats": stats, "s": time.perf_counter() - t0}))
"""


def test_a_new_process_loads_the_compiled_loop_from_the_cache():
    """The set-up (or the first run) compiles the loop once; a later process loads it from
    numba's cache (no compile: a hit, no miss) in about a second instead of ~20 s."""
    import json
    import subprocess
    import sys

    for _ in range(2):  # the first may compile (a fresh checkout without set-up)
        out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                             check=True, timeout=600)
        res = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"second process: {res['s']:.2f} s to the first compiled run")
    hits, misses = res["stats"]["offline_loop"]
    assert hits >= 1 and misses == 0


# ---------------------------------------------------------------------------- the chained loop
def _chained_kernel_args(stack, cap, realtime, n_steps, period_ns=1_000_000,
                         catchup_ns=20_000_000):
    from flex_chain import kernels_layout as L

    env = stack.envelope
    env_arr = np.array([env.torque, env.theta, env.speed, env.deflection, env.tip_deflection,
                        env.slew_limited_s, 0.0])
    arrays = compiled_chain.chain_arrays(stack.trajectory.program(), stack.slow, stack.fast,
                                         dt=1e-3, tracking_error=env.tracking_error)
    ring = dict(SX=np.zeros((cap + 1, stack.sim.model.nx)), SUA=np.zeros((cap + 1, 2)),
                SR=np.full((cap + 1, L.OUT_SIZE), np.nan),
                ST=np.zeros((cap + 1, L.ST_SIZE), dtype=np.int64),
                head=np.zeros(1, dtype=np.int64), tail=np.zeros(1, dtype=np.int64),
                ctrl=np.zeros(1, dtype=np.int64), stats=np.zeros(L.S_SIZE))
    p = stack.params
    x = stack.sim.x.copy()
    progs = np.stack([arrays.traj, arrays.traj])  # the loop's two program buffers
    psel = np.zeros(1, dtype=np.int64)
    nx = stack.sim.model.nx
    z1, z2, z3 = np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1, 1))
    no_estimator = (False, np.zeros(1, dtype=np.int64), z2, z2, z1, z1, z1, z1, z1, False,
                    np.zeros((1, 0)), z1, z3, z3, z3, z3, z2, z1, np.zeros(nx),
                    np.full((cap + 1, nx), np.nan), np.zeros((cap + 1, 0)))
    args = (realtime, n_steps, 0, x, 1e-3, 1e-3, period_ns, 150_000, catchup_ns,
            stack.sim.arm.p, 4,
            np.inf, p.torque_max, p.torque_rate_max * 1e-3, env_arr, progs, psel,
            *arrays.args()[1:],
            ring["SX"], ring["SUA"], ring["SR"], ring["ST"], ring["head"], ring["tail"],
            ring["ctrl"], ring["stats"], False, 0, 0, *no_estimator)
    return args, ring, x


def test_the_chained_loop_kernel_in_lockstep_is_the_offline_loop():
    """The chained deployment's compiled loop through a ring of 8 records (the loop waits
    for its consumer): every state and answer equals the compiled offline loop's."""
    import threading

    from flex_chain import kernels_layout as L

    want = run_offline(build_stack("snhc", "tuned"), 0.5)
    stack = build_stack("snhc", "tuned")
    args, ring, x = _chained_kernel_args(stack, 8, False, 500)
    rows = {}
    done = threading.Event()

    def consume():
        taken = 0
        while not done.is_set() or taken < ring["head"][0]:
            head = int(ring["head"][0])
            for j in range(taken, head):
                r = j % 8
                rows[int(ring["ST"][r, L.ST_K])] = (ring["SX"][r].copy(), ring["SR"][r].copy(),
                                                    bool(ring["ST"][r, L.ST_HAS_STATE]))
            taken = head
            ring["tail"][0] = head

    th = threading.Thread(target=consume)
    th.start()
    try:
        end, code, k = compiled_chain.kernels().chained_loop(*args)
    finally:
        done.set()
        th.join()
    assert (end, code, k) == (L.END_FINISHED, 0, 500)
    assert sorted(rows) == list(range(501)) and ring["head"][0] == 501
    for kk, (sx, sr, has_state) in rows.items():
        if has_state:
            np.testing.assert_array_equal(sx, want.x[kk])
        np.testing.assert_array_equal(sr[10:12], want.u[kk])
        np.testing.assert_array_equal(sr[0:2], want.theta_d[kk])
    np.testing.assert_array_equal(x, want.x[-1])
    assert ring["stats"][L.S_STEPS] == 500 and ring["stats"][L.S_DROPPED] == 0


def test_the_chained_loop_kernel_in_realtime_keeps_time_and_never_waits():
    """Realtime: the kernel keeps a 1 kHz deadline schedule on the monotonic clock, and with
    nobody consuming its ring of 4 it drops (and counts) what does not fit instead of
    waiting; a stop request ends it."""
    import threading
    import time

    from flex_chain import kernels_layout as L

    stack = build_stack("sclc", "tuned")
    args, ring, _ = _chained_kernel_args(stack, 4, True, 100)
    t0 = time.monotonic()
    end, code, k = compiled_chain.kernels().chained_loop(*args)
    wall = time.monotonic() - t0
    assert (end, code, k) == (L.END_FINISHED, 0, 100)
    assert ring["head"][0] == 4  # the ring's 4 records: state 0's answer, states 1-3
    assert ring["stats"][L.S_DROPPED] == 97  # states 4..100
    assert wall > 0.095  # 100 periods of 1 ms (at least: it never runs ahead)
    t_first, t_end = ring["stats"][L.S_T_FIRST], ring["stats"][L.S_T_END]
    assert 0.099e9 <= t_end - t_first  # deadlines from the first answer on
    stack2 = build_stack("sclc", "tuned")
    args, ring, _ = _chained_kernel_args(stack2, 4096, True, 10**6)
    threading.Timer(0.2, lambda: ring["ctrl"].__setitem__(0, 1)).start()
    end, code, k = compiled_chain.kernels().chained_loop(*args)
    assert end == L.END_STOPPED and 100 < k < 400


def test_a_late_chained_loop_catches_up_within_its_bound_and_counts_what_it_lost():
    """A 2 µs period the loop cannot keep (each period's work takes ~20-40 µs): with a
    catch-up bound longer than the whole lag it runs every period back to back and loses
    none; with a 0.1 ms bound it restarts its schedule again and again, and counts the
    periods it skipped. Every late tick is an overrun either way."""
    from flex_chain import kernels_layout as L

    lost = {}
    for bound in (10**15, 100_000):
        stack = build_stack("sclc", "tuned")
        args, ring, _ = _chained_kernel_args(stack, 4096, True, 400, period_ns=2_000,
                                             catchup_ns=bound)
        end, code, k = compiled_chain.kernels().chained_loop(*args)
        assert (end, code, k) == (L.END_FINISHED, 0, 400)
        assert ring["stats"][L.S_STEPS] == 400 and ring["stats"][L.S_OVERRUNS] > 300
        lost[bound] = ring["stats"][L.S_MISSED]
    assert lost[10**15] == 0
    assert lost[100_000] > 400  # ~20-40 µs behind per 2 µs period: thousands of periods


def test_the_kernels_clock_is_time_monotonic_ns():
    import time

    k = compiled_chain.kernels()
    ts = np.zeros(2, dtype=np.int64)
    a = time.monotonic_ns()
    b = k.monotonic_ns(ts)
    c = time.monotonic_ns()
    assert a <= b <= c
