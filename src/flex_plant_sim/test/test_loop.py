"""The plant loop without ROS: modes, handshake, resend, stall, watchdog, limits, envelope.

Driven by plain calls with a fake clock (integer ns), deterministically.
"""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from flex_plant_sim.envelope import Envelope
from flex_plant_sim.loop import LoopConfig, PlantLoop
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sim import Simulator

P = 1_000_000  # 1 ms in ns
MODEL = ArmModel(ArmParams())


class Sink:
    def __init__(self, explain=""):
        self.states, self.ends, self.logs = [], [], []
        self._explain = explain

    def publish_state(self, k, stamp_ns, x, u_applied, resend):
        self.states.append((k, stamp_ns, x.copy(), u_applied.copy(), resend))

    def finished(self, outcome, cause):
        self.ends.append((outcome, cause))

    def log(self, level, text):
        self.logs.append((level, text))

    def explain_stall(self):
        return self._explain


def make(mode="lockstep", sink=None, **kw):
    sim = Simulator(MODEL, substeps=4)
    sim.reset()
    cfg = LoopConfig(mode=mode, period_ns=P, **kw)
    sink = sink or Sink()
    return PlantLoop(sim, cfg, sink), sink


def pd(x, k=(0.5, 0.2)):
    """A simple stabilising law on the rotor angles toward 0.3 rad (test controller)."""
    return np.array([k[0] * (0.3 - x[6]) - 0.05 * x[14], k[1] * (0.1 - x[7]) - 0.02 * x[15]])


def test_loop_module_does_not_import_rclpy():
    code = ("import sys; import flex_plant_sim.loop, flex_plant_sim.envelope; "
            "sys.exit('rclpy' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_handshake_waits_then_starts_after_the_delay():
    loop, sink = make(start_delay_ns=300 * P)
    loop.on_graph(["a /clock subscriber"], 0)
    assert loop.status == "waiting" and not sink.states
    assert any("waiting for a /clock subscriber" in t for _, t in sink.logs)
    loop.on_graph([], 10 * P)
    loop.on_graph([], 200 * P)
    assert loop.status == "waiting"
    loop.on_graph(["x"], 250 * P)  # incomplete again: the delay starts over
    loop.on_graph([], 260 * P)
    loop.on_graph([], 500 * P)
    assert loop.status == "waiting"
    loop.on_graph([], 560 * P)
    assert loop.running and [s[1] for s in sink.states] == [0]


def test_lockstep_steps_only_on_the_answer_to_the_current_state():
    loop, sink = make(steps=3)
    assert loop.on_command(0, [0.1, 0.0], 0) == "future"  # before state 0
    loop.start(0)
    assert loop.on_command(P, [0.1, 0.0], 1) == "future"  # answers no published state
    assert len(sink.states) == 1 and loop.k == 0
    assert loop.on_command(0, [0.1, 0.0], 2) == "applied"
    assert [s[1] for s in sink.states] == [0, P]
    assert loop.on_command(0, [5.0, 0.0], 3) == "stale"  # answered already
    np.testing.assert_allclose(sink.states[-1][3], [0.1, 0.0])  # u applied over [0, 1 ms)
    assert loop.on_command(P, [0.0, 0.0], 4) == "applied"
    assert loop.on_command(2 * P, [0.0, 0.0], 5) == "applied"
    assert loop.k == 3 and loop.running
    assert loop.on_command(3 * P, [0.0, 0.0], 6) == "final"
    assert loop.status == "finished" and sink.ends == [("finished", "")]
    assert loop.on_command(3 * P, [0.0, 0.0], 7) == "ignored"
    s = loop.summary()
    assert s["steps"] == 3 and s["stale"] == 1 and s["future"] == 2
    assert s["latency_ms"]["n"] == 4


def test_lockstep_resends_and_then_ends_as_stalled_naming_the_cause():
    loop, sink = make(resend_timeout_ns=500 * P, stall_timeout_ns=2000 * P,
                      startup_timeout_ns=0,
                      sink=Sink("slow_controller silent (no diagnostics for 3 s)"))
    loop.start(0)
    loop.tick(499 * P)
    assert len(sink.states) == 1
    loop.tick(500 * P)
    assert len(sink.states) == 2 and sink.states[-1][4] is True  # a resend of state 0
    assert sink.states[-1][1] == 0
    loop.tick(1000 * P)
    assert loop.summary()["resends"] == 2
    loop.tick(2000 * P)
    outcome, cause = sink.ends[0]
    assert outcome == "stalled" and "state 0" in cause and "slow_controller silent" in cause
    loop.tick(3000 * P)
    assert len(sink.ends) == 1


def test_start_up_waits_longer_than_the_stall_timeout():
    loop, sink = make(stall_timeout_ns=2000 * P, startup_timeout_ns=10_000 * P)
    loop.start(0)
    loop.tick(5000 * P)
    assert loop.running  # state 0: the start-up timeout applies
    loop.on_command(0, [0.0, 0.0], 5001 * P)
    loop.tick(7001 * P)
    assert loop.status == "stalled" and "state 1" in loop.cause  # then the stall timeout


def test_realtime_clock_starts_with_the_first_answer_to_state_0():
    """Ticks before the chain answers state 0 do not advance sim time (the arm would run
    unpowered); they resend state 0, and no answer at all ends the run as stalled."""
    loop, sink = make("realtime", resend_timeout_ns=100 * P, startup_timeout_ns=2000 * P,
                      stall_timeout_ns=0)
    loop.start(0)
    for t in range(1, 400):  # 0.4 s of ticks without an answer
        loop.tick(t * P)
    assert loop.k == 0 and loop.running
    assert [s[1] for s in sink.states] == [0] * 4 and sink.states[-1][4]  # 3 resends
    assert loop.on_command(0, [0.01, 0.0], 400 * P + P // 2) == "accepted"
    loop.tick(401 * P)
    assert loop.k == 1 and sink.states[-1][3][0] == 0.01  # on time, powered from step 1
    for t in range(402, 500):
        loop.on_command(loop.stamp_ns, [0.01, 0.0], (t - 1) * P + P // 2)
        loop.tick(t * P)
    s = loop.summary(now_ns=499 * P)
    assert s["on_time"] == 1.0 and s["watchdog_trips"] == 0 and s["overruns"] == 0
    assert s["rtf"] == pytest.approx(1.0, rel=0.01)  # the wait is not run time
    assert s["latency_ms"]["max"] < 1.0  # ... nor command latency (0.4 s)
    assert any("first answer to state 0 after 0.40" in t for _, t in sink.logs)

    silent, _ = make("realtime", startup_timeout_ns=50 * P, stall_timeout_ns=0)
    silent.start(0)
    for t in range(1, 60):
        silent.tick(t * P)
    assert silent.status == "stalled" and "no command answering state 0" in silent.cause
    assert silent.k == 0

    eager, _ = make("realtime", first_answer=False)  # the old behaviour, on request
    eager.start(0)
    eager.tick(P)
    assert eager.k == 1 and eager.watchdog_active


def test_realtime_holds_the_newest_command_and_counts_its_lag():
    loop, sink = make("realtime", watchdog_timeout_ns=100 * P, first_answer=False)
    loop.start(0)
    loop.tick(1 * P)  # no command yet: watchdog, zero torque
    np.testing.assert_array_equal(sink.states[-1][3], [0.0, 0.0])
    assert loop.watchdog_active
    assert loop.on_command(P, [0.01, 0.0], int(1.5 * P)) == "accepted"
    assert loop.on_command(0, [9.0, 0.0], int(1.6 * P)) == "stale"  # older than the newest
    assert loop.on_command(5 * P, [9.0, 0.0], int(1.7 * P)) == "future"
    loop.tick(2 * P)  # applies the answer to state 1 (the state stepped from): on time
    loop.tick(3 * P)  # holds it (ZOH): one period late
    loop.tick(4 * P)  # two periods late
    applied = [s[3][0] for s in sink.states]
    assert applied[2:] == [0.01, 0.01, 0.01]
    s = loop.summary()
    assert loop.lag_counts[0] == 1 and loop.lag_counts[1] == 1 and loop.lag_counts[2] == 1
    assert s["on_time"] == pytest.approx(1 / 4) and s["within_two"] == pytest.approx(2 / 4)


def test_watchdog_trips_and_torque_resumes_through_the_rate_limit():
    loop, sink = make("realtime", watchdog_timeout_ns=50 * P, torque_rate_max=1.0)
    loop.start(0)
    for k in range(1, 40):  # commands on time: 0.5 N m wanted, the slew allows 1 mN m/period
        loop.on_command((k - 1) * P, [0.5, 0.0], k * P - P // 2)
        loop.tick(k * P)
    u = np.array([s[3][0] for s in sink.states])
    assert np.all(np.diff(u) <= 1e-3 + 1e-15) and u[-1] == pytest.approx(0.039)
    # Commands stop: the last one is held until, 50 ms after it, the watchdog cuts the
    # torque to zero at once (safe torque off).
    for k in range(40, 150):
        loop.tick(k * P)
    assert loop.summary()["watchdog_trips"] == 1
    u = np.array([s[3][0] for s in sink.states])
    trip = 40 + int(np.argmax(u[40:] == 0.0))  # u[k]: applied over the period ending at k
    assert u[trip - 1] > 0.08 and np.all(u[trip:] == 0.0)
    assert trip == 89  # the last command (38.5 ms) is stale at the tick of 89 ms
    assert any("torque zeroed" in t for _, t in sink.logs)
    for k in range(150, 160):  # commands return: resumes by at most 1 mN m per period
        loop.on_command((k - 1) * P, [0.5, 0.0], k * P - P // 2)
        loop.tick(k * P)
    u = np.array([s[3][0] for s in sink.states])
    assert np.all(np.abs(np.diff(u[trip:])) <= 1e-3 + 1e-15) and u[-1] == pytest.approx(0.010)
    assert any("resumed" in t for _, t in sink.logs)


def test_a_command_beyond_the_motor_limit_ends_the_run_as_diverged():
    loop, sink = make(torque_max=2.0, envelope=Envelope(torque=2.0))
    loop.start(0)
    x0 = loop.sim.x.copy()
    loop.on_command(0, [1e6, 0.0], 1)
    assert loop.status == "diverged" and "beyond the 2 N m limit" in loop.cause
    assert loop.k == 0 and np.array_equal(loop.sim.x, x0)  # never integrated
    assert loop.summary()["t_event_s"] == 0.0


def test_a_torque_held_by_the_slew_limit_is_a_divergence():
    """A loop kept bounded only by the actuator's rate limit is not under control."""
    loop, sink = make(torque_max=2.0, torque_rate_max=1.0,
                      envelope=Envelope(torque=2.0, slew_limited_s=0.1))
    loop.start(0)
    k = 0
    while loop.running and k < 500:  # a bang-bang command: the slew always binds
        loop.on_command(k * P, [1.5 if k % 2 else -1.5, 0.0], k)
        k += 1
    assert loop.status == "diverged" and "slew-rate limit" in loop.cause
    assert loop.t_event_s == pytest.approx(0.1, abs=0.002)
    assert loop.summary()["slew_limited_fraction"] == 1.0


def test_saturation_scenario_clips_at_the_motor_limit():
    env = Envelope(torque=2.0, stop_on_saturation=False)
    loop, sink = make(torque_max=2.0, envelope=env)
    loop.start(0)
    for k in range(5):
        loop.on_command(k * P, [1e6, -1e6], k)
    np.testing.assert_array_equal(sink.states[-1][3], [2.0, -2.0])
    assert loop.running


def test_non_finite_command_is_a_divergence_not_a_crash():
    loop, sink = make()
    loop.start(0)
    loop.on_command(0, [math.nan, 0.0], 1)
    assert loop.status == "diverged" and "not finite" in loop.cause


def test_leaving_the_state_envelope_is_a_safe_stop():
    env = Envelope.from_params(dataclasses.replace(ArmParams(), speed_max=0.05))
    loop, sink = make(envelope=env, torque_max=2.0)
    loop.start(0)
    k = 0
    while loop.running and k < 500:
        loop.on_command(k * P, [1.0, 0.0], k)
        k += 1
    assert loop.status == "diverged" and "speed" in loop.cause and "0.05" in loop.cause
    assert 0 < loop.t_event_s < 0.5
    assert sink.states[-1][1] == loop.stamp_ns  # the offending state was published
    np.testing.assert_array_equal(loop.u_applied, [0.0, 0.0])


def test_fault_from_another_node_ends_the_run():
    loop, sink = make()
    loop.start(0)
    loop.on_fault("tracking error joint1 = 0.7 rad beyond ±0.5 rad", "slow_controller", 5)
    assert sink.ends == [("diverged", "slow_controller: tracking error joint1 = 0.7 rad "
                                      "beyond ±0.5 rad")]


def test_realtime_counts_overruns_and_its_real_time_factor():
    loop, _ = make("realtime", first_answer=False)
    loop.start(0)
    t = 0
    for k in range(1, 21):
        t += 3 * P if k % 5 == 0 else P  # every fifth tick comes two periods late
        loop.tick(t)
    s = loop.summary(now_ns=t)
    assert s["overruns"] == 4 and s["missed_periods"] == 8
    assert s["steps"] == 20 and s["rtf"] == pytest.approx(20 / 28)
    assert s["jitter_ms"]["max"] == pytest.approx(2.0, rel=0.03)


def test_realtime_with_on_time_commands_equals_lockstep_exactly():
    """One time base: the same law, answered within each period, gives the same states."""
    lock, ls = make(steps=200)
    lock.start(0)
    while lock.running:
        lock.on_command(lock.stamp_ns, pd(lock.sim.x), lock.k)
    rt, rs = make("realtime", steps=200)
    rt.start(0)
    t = 0
    while rt.running:
        rt.on_command(rt.stamp_ns, pd(rt.sim.x), t + P // 3)  # answered within the period
        t += P
        rt.tick(t)
    assert [s[1] for s in ls.states] == [s[1] for s in rs.states]
    np.testing.assert_array_equal(np.array([s[2] for s in ls.states]),
                                  np.array([s[2] for s in rs.states]))
    assert rt.summary()["on_time"] == 1.0
    assert np.abs(ls.states[-1][2][:2]).max() > 1e-3  # it moved


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="mode"):
        LoopConfig(mode="fast")
    with pytest.raises(ValueError, match="torque_max"):
        LoopConfig(torque_max=0.0)


# ------------------------------------------------------------------ compiled rules
def test_compiled_rules_give_the_reference_verdicts():
    """The compiled offline loop's limit and envelope kernels against PlantLoop.limit and
    Envelope (the reference), over random values around every bound, NaN and inf."""
    from flex_plant_sim import loop_kernels as lk

    if not lk.AVAILABLE:
        pytest.skip("numba not available")
    p = ArmParams()
    env = Envelope.from_params(p)
    loop = PlantLoop(Simulator(ArmModel(p)), LoopConfig(torque_max=2.0, torque_rate_max=50.0,
                                                        envelope=env), None)
    rng = np.random.default_rng(5)
    out = np.empty(2)
    specials = [0.0, 2.0, -2.0, 2.0 + 1e-15, math.nan, math.inf, -math.inf]
    for _ in range(3000):
        u = rng.choice([rng.uniform(-3, 3), *specials], 2).astype(float)
        prev = rng.uniform(-2, 2, 2)
        if np.isfinite(u).all():
            loop.u_applied = prev.copy()
            want = loop.limit(u)
            slewed = lk.limit_into(u, prev, 2.0, 50.0 * loop.dt, out)
            assert out.tolist() == want.tolist() and slewed == loop.slewed
        assert lk.torque_within(u, env.torque) == (env.check_torque(u) == "")
        assert lk.torque_within(u, math.inf) == bool(np.isfinite(u).all())
    bounds = np.array([env.theta, env.speed, env.deflection, env.tip_deflection])
    for m in (1, 2, 3):
        n = 8 + 4 * m
        for _ in range(2000):
            x = rng.normal(0.0, 0.05, n)
            i = rng.integers(n)
            x[i] = rng.choice([rng.uniform(-12, 12), math.nan, math.inf, 0.1, -0.1])
            v = rng.choice([0.0, 0.05, 0.1, 0.1000001, math.nan, -math.inf], 2).astype(float)
            assert lk.state_within(x, m, v, bounds) == (env.check_state(x, m, v) == ""), (x, v)


def test_hardware_style_stamps_steps_and_ends_as_a_driver_does():
    """stamps 'clock': each state is stamped with the injected time plus the ROS clock's
    offset, the physics runs over the measured interval (the same arm stepped once over
    that interval by hand), the newest command is applied whatever state it answers, and
    the run's duration counts from the first command (states at rest before it)."""
    offset = 1_798_000_000 * 10**9
    loop, sink = make("realtime", stamps="clock", steps=100)
    loop.stamp_offset_ns = offset
    loop.start(0)
    assert sink.states[0][1] == offset and loop.running
    ref = Simulator(MODEL, substeps=4)
    ref.reset()
    t = 0
    for gap in (P, P, 3 * P // 2, P // 2, P):  # a driver's timer: jittered periods
        t += gap
        loop.tick(t)
        ref.substeps = max(4, ref.min_substeps(gap * 1e-9))
        ref.step(np.zeros(2), gap * 1e-9)  # no command yet: the watchdog's zero torque
        ref.substeps = 4
        assert sink.states[-1][1] == offset + t
    np.testing.assert_array_equal(loop.sim.x, ref.x)
    assert loop.summary(t)["first_command_s"] is None
    # a command answering an older state is applied at the next tick (the newest wins)
    assert loop.on_command(offset + P, [0.02, -0.01], t + P // 4) == "accepted"
    assert loop.on_command(offset + 2 * P, [0.03, 0.0], t + P // 2) == "accepted"
    t += P
    loop.tick(t)
    np.testing.assert_array_equal(loop.u_applied, [0.03, 0.0])
    t_cmd = loop.t_first_command
    assert t_cmd == pytest.approx(5e-3) and loop.running
    assert any("duration counts from here" in text for _, text in sink.logs)
    while loop.running:  # commands keep coming: the run ends 100 periods after the first
        loop.on_command(loop.stamp_ns, [0.03, 0.0], t + P // 2)
        t += P
        loop.tick(t)
    assert loop.status == "finished"
    assert loop.t_sim - t_cmd == pytest.approx(0.1, abs=0.6e-3)
    assert loop.summary(t)["sim_time_s"] == pytest.approx(loop.t_sim)


def test_hardware_style_drops_and_repeats_are_seeded_and_counted():
    """A misbehaving driver: drops (stepped, not published) and repeats (published twice)
    at the configured rates, the same for the same seed."""
    def run(seed):
        loop, sink = make("realtime", stamps="clock", steps=None, drop_rate=0.1,
                          repeat_rate=0.05, seed=seed)
        loop.start(0)
        for k in range(1, 2001):
            loop.tick(k * P)
        return loop, sink

    loop, sink = run(3)
    c = loop.counts
    assert c["steps"] == 2000 and 150 < c["dropped"] < 250 and 50 < c["repeated"] < 130
    assert c["published"] == 1 + 2000 - c["dropped"] + c["repeated"]
    repeats = [s for s in sink.states if s[4]]
    assert len(repeats) == c["repeated"]
    stamps = [s[1] for s in sink.states if not s[4]]
    assert len(set(stamps)) == len(stamps)  # a dropped state's stamp never appears
    again, _ = run(3)
    assert again.counts == c and run(4)[0].counts["dropped"] != c["dropped"]
