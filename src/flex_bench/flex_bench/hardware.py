"""``flexarm bench --hardware``: the hardware path's figures, measured (docs/HARDWARE.md).

The simulator in hardware style (``stamps: clock``: its ROS clock as stamps, its own timer,
the newest command, no wait for an answer) stands in for a driver; each figure is a ratio of two
runs of this one call (the same machine, the same minute), never a bound held against a
constant. The JSON (``--json``) has exactly these keys::

    clock_separate_500.{rms_e_ratio, rms_e_mrad, lockstep_rms_e_mrad, outcome}
        separate, realtime, 500 Hz, clock stamps: RMS e per joint over lockstep at 500 Hz
    clock_chained_1000.{rms_e_ratio, rms_e_mrad, lockstep_rms_e_mrad, rtf, outcome}
        the same in the chained loop at 1 kHz, and its real-time factor
    misbehaving_driver_500.{rms_e_ratio, rms_e_mrad, jitter, drop_rate, repeat_rate,
                            outcome}
        separate, 500 Hz, clock stamps with ±30 % period jitter, 1 % dropped and 0.5 %
        repeated states: RMS e per joint over lockstep at 500 Hz
    start_elsewhere_500.{theta0, first_reference_error_rad, peak_torque_ratio, outcome}
        started at rest at θ = [0.3, −0.2] rad: the first reference minus the measured θ
        (max over the joints) and the peak |u| per joint over the run from [0, 0]'s
    second_goal_500.{goal, sent_at_s, rms_e_ratio, first_rms_e_mrad, second_rms_e_mrad,
                     accepted, outcome}
        a goal sent on /trajectory/joint_trajectory 2 s after the paper motion (to
        [1.0, 0.2] rad in 3 s): RMS e over it per joint over the paper motion's
    state_lost.{state_timeout_s, period_s, latency_ms.{p50, p99, max},
                from_publish_ms.{p50, p99, max}, bound_ms, trials, missed}
        the summer alone, fed at 500 Hz, then its inputs stop: time from its last input
        (received; and published) to the zero torque on torque_cmd, against
        state_timeout + 2 periods
    fixed_dt.<period_ms>.{no_jitter_rms_e_mrad, fixed_ratio, measured_ratio}
        offline, ±30 % jitter and 1 % drops (two seeds): RMS e with the laws' fixed dt and
        with the measured interval (clipped to [0.5, 2] periods), per joint, over the
        no-jitter run's (the reason the nodes keep a fixed dt)

plus ``machine``. Every run is SNHC with the default gains, 6 s (the second goal: 9.5 s).
About four minutes on the reference machine.
"""

from __future__ import annotations

import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["format_hardware", "run_hardware"]

CONTROLLER = "snhc"
#: The misbehaving driver of the issue's target (period jitter, drop and repeat rates).
MISBEHAVING = {"jitter": 0.3, "drop_rate": 0.01, "repeat_rate": 0.005}
THETA0 = (0.3, -0.2)  # [rad] a posture other than the paper's start
SECOND_GOAL = ((1.0, 0.2), 3.0)  # [rad], [s]
#: When the second goal is sent [s of motion time]: 2 s after the paper motion (4 s), when
#: its residual oscillation (time constant about 1.4 s) has mostly decayed.
SECOND_GOAL_AT = 6.0


def _log(progress, msg):
    if progress:
        print(f"bench: {msg}", file=sys.stderr, flush=True)


def _rms_e(samples, t0: float = 0.0, t1: float = np.inf) -> np.ndarray:
    """RMS [rad] of θd − θ per joint over ``t0 <= t < t1`` (answered periods only)."""
    t = np.asarray(samples.t)
    sel = (t >= t0) & (t < t1) & np.isfinite(np.asarray(samples.theta_d)[:, 0])
    e = np.asarray(samples.theta_d)[sel] - np.asarray(samples.x)[sel, 0:2]
    return np.sqrt(np.mean(e**2, axis=0))


def _run(workdir: Path, name: str, **kw):
    """One recorded run of the stack (``flexarm run``'s function); its StackRun."""
    from flex_bringup.api import run_stack

    return run_stack(CONTROLLER, DEFAULT_GAINS, run_dir=Path(workdir) / name, force=True, **kw)


def _mrad(v) -> list:
    return [round(float(x) * 1e3, 4) for x in v]


def _ratio(run, base) -> dict:
    a, b = _rms_e(run.samples), _rms_e(base.samples)
    return {"rms_e_ratio": [round(float(x), 4) for x in a / b], "rms_e_mrad": _mrad(a),
            "lockstep_rms_e_mrad": _mrad(b), "outcome": run.outcome}


class _GoalAt:
    """Send one goal to ``/trajectory/joint_trajectory`` once the run's references reach
    ``motion_time_s`` (its own context on the run's domain, read from its ``env.sh``)."""

    def __init__(self, motion_time_s: float, positions, seconds: float):
        self.at, self.positions, self.seconds = motion_time_s, positions, seconds
        self.sent_at = None
        self.verdict = None
        self._stop = threading.Event()
        self._thread = None

    def start(self, run_dir) -> None:
        self._thread = threading.Thread(target=self._main, args=(Path(run_dir),),
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _main(self, run_dir: Path) -> None:
        import rclpy
        from builtin_interfaces.msg import Duration
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from flex_bringup.runs import domain_of
        from flex_msgs_util.msgs import stamp_to_ns
        from flex_msgs_util.names import JOINTS
        from flex_msgs_util.qos import control_qos

        domain = None
        while domain is None and not self._stop.wait(0.05):
            domain = domain_of(run_dir)
        if domain is None:
            return
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        try:
            node = rclpy.create_node("bench_goal_sender", context=ctx)
            pub = node.create_publisher(JointTrajectory, "/trajectory/joint_trajectory", 10)
            first = []

            def on_ref(msg):
                stamp = stamp_to_ns(msg.header.stamp)
                if not first:
                    first.append(stamp)
                tau = (stamp - first[0]) * 1e-9
                if self.sent_at is None and tau >= self.at:
                    sec = int(self.seconds)
                    pub.publish(JointTrajectory(joint_names=list(JOINTS), points=[
                        JointTrajectoryPoint(positions=[float(v) for v in self.positions],
                                             time_from_start=Duration(sec=sec, nanosec=int(
                                                 round((self.seconds - sec) * 1e9))))]))
                    self.sent_at = tau

            def on_diag(msg):
                for status in msg.status:
                    if status.name.endswith("trajectory") and self.sent_at is not None:
                        for kv in status.values:
                            if kv.key == "last_goal" and kv.value:
                                self.verdict = kv.value

            node.create_subscription(JointTrajectory, "reference", on_ref, control_qos())
            node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            while not self._stop.is_set():
                ex.spin_once(timeout_sec=0.05)
        finally:
            rclpy.try_shutdown(context=ctx)


def second_goal(workdir: Path, rate_hz: float = 500.0) -> dict:
    """The second-goal figure (module docstring)."""
    from flex_trajectory.core import QuinticTrajectory

    (goal, seconds), sender = SECOND_GOAL, _GoalAt(SECOND_GOAL_AT, *SECOND_GOAL)
    try:
        run = _run(workdir, "second_goal", mode="realtime", stamps="clock",
                   duration=SECOND_GOAL_AT + seconds + 0.5, control_period=1.0 / rate_hz,
                   on_start=sender.start)
    finally:
        sender.stop()
    out = {"goal": list(goal), "seconds": seconds, "sent_at_s": sender.sent_at,
           "accepted": bool(sender.verdict and sender.verdict.startswith("accepted")),
           "verdict": sender.verdict, "outcome": run.outcome}
    if sender.sent_at is None:
        return out
    first = _rms_e(run.samples, 0.0, QuinticTrajectory.paper_scenario().duration)
    second = _rms_e(run.samples, sender.sent_at, sender.sent_at + seconds)
    out.update(rms_e_ratio=[round(float(x), 4) for x in second / first],
               first_rms_e_mrad=_mrad(first), second_rms_e_mrad=_mrad(second))
    return out


def state_lost(trials: int = 20, period: float = 0.002, state_timeout: float = 0.05) -> dict:
    """The state-lost figure: the summer on its own executor thread, its inputs from a
    feeder node (another executor, this thread) at ``1/period``; after each burst the
    inputs stop. ``sent_ms``: from the summer's receipt of its last input to its call that
    publishes the zero torque (what the summer itself controls); ``latency_ms``: to the zero
    torque's arrival at the feeder (plus the hop); ``from_publish_ms``: from the last
    input's publish to that arrival."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from flex_msgs_util.msgs import pack_joint_state
    from flex_msgs_util.names import JOINTS
    from flex_msgs_util.qos import control_qos
    from flex_msgs_util.summer_node import TorqueSummerNode

    ctx = Context()
    rclpy.init(context=ctx)
    latencies, from_publish, sent = [], [], []
    try:
        summer = TorqueSummerNode(context=ctx, parameter_overrides=[
            Parameter("mode", value="realtime"), Parameter("state_timeout", value=state_timeout),
            Parameter("source.slow_torque", value="bench_feeder"),
            Parameter("source.fast_torque", value="bench_feeder")])
        received = []
        receive = summer.receive

        def timed_receive(slot, msg, parse):  # when the summer sees each input
            received.append(time.monotonic())
            return receive(slot, msg, parse)

        summer.receive = timed_receive
        zeros = []
        send_zero = summer.send_zero

        def timed_send_zero(*args, **kwargs):  # when the summer publishes its zero torque
            zeros.append(time.monotonic())
            return send_zero(*args, **kwargs)

        summer.send_zero = timed_send_zero
        io = rclpy.create_node("bench_feeder", context=ctx)
        slow = io.create_publisher(JointState, "slow_torque", control_qos())
        fast = io.create_publisher(JointState, "fast_torque", control_qos())
        got = []
        io.create_subscription(JointState, "torque_cmd",
                               lambda m: got.append((time.monotonic(), list(m.effort))),
                               control_qos())
        s_ex, ex = SingleThreadedExecutor(context=ctx), SingleThreadedExecutor(context=ctx)
        s_ex.add_node(summer)
        ex.add_node(io)
        spinner = threading.Thread(target=s_ex.spin, daemon=True)
        spinner.start()
        t_end = time.monotonic() + 10.0
        while (slow.get_subscription_count() < 1 or fast.get_subscription_count() < 1
               or io.count_publishers("torque_cmd") < 1) and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
        stamp = 1_798_000_000_000_000_000
        for _ in range(trials):
            last_in = None
            for _k in range(25):  # 50 ms of inputs at the period
                stamp += int(period * 1e9)
                slow.publish(pack_joint_state(JOINTS, effort=[0.2, 0.1], stamp_ns=stamp))
                fast.publish(pack_joint_state(JOINTS, effort=[0.05, 0.0], stamp_ns=stamp))
                last_in = time.monotonic()
                t_next = last_in + period
                while time.monotonic() < t_next:
                    ex.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
            n0, z0 = len(got), len(zeros)
            t_end = time.monotonic() + 1.0
            zero = None
            while zero is None and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.005)
                zero = next((t for t, u in got[n0:] if u == [0.0, 0.0]), None)
            seen = max((t for t in received if t <= (zero or t_end)), default=last_in)
            latencies.append(np.nan if zero is None else (zero - seen) * 1e3)
            from_publish.append(np.nan if zero is None else (zero - last_in) * 1e3)
            sent.append((zeros[z0] - seen) * 1e3 if len(zeros) > z0 else np.nan)
            while time.monotonic() < t_end:  # settle before the next burst
                ex.spin_once(timeout_sec=0.01)
                if zero is not None and time.monotonic() - zero > 0.1:
                    break
        s_ex.shutdown(timeout_sec=1.0)
        summer.destroy_node()
        io.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)

    def pct(values):
        v = np.asarray(values)
        return {q: (round(float(np.nanpercentile(v, p)), 3) if np.isfinite(v).any() else None)
                for q, p in (("p50", 50), ("p99", 99), ("max", 100))}

    return {"state_timeout_s": state_timeout, "period_s": period, "trials": trials,
            "missed": int(np.isnan(np.asarray(latencies)).sum()),
            "sent_ms": pct(sent), "latency_ms": pct(latencies),
            "from_publish_ms": pct(from_publish),
            "bound_ms": round((state_timeout + 2 * period) * 1e3, 3)}


def _offline_jitter(law_dt: str, period: float, jitter: float, drop: float, seed: int,
                    duration: float = 6.0) -> np.ndarray:
    """RMS e [rad] of an offline run whose periods jitter (and whose states drop), the laws
    given the fixed period (``law_dt='fixed'``) or the measured interval since the last
    state they saw (``'measured'``, clipped to [0.5, 2] periods)."""
    from flex_chain.closed_loop import build_stack
    from flex_plant_sim.types import ArmState
    from flex_slow_nn.factory import SensorView

    st = build_stack(CONTROLLER, DEFAULT_GAINS, dt=period)
    st.slow.reset()
    st.fast.reset()
    sim = st.sim
    sim.reset()
    rng = np.random.default_rng(seed)
    t, last_seen, u, errs = 0.0, None, np.zeros(2), []
    while t < duration:
        x = sim.x.copy()
        if rng.random() >= drop:
            interval = period if last_seen is None else t - last_seen
            dt = period if law_dt == "fixed" else min(max(interval, 0.5 * period), 2 * period)
            state = ArmState.from_vector(x, sim.model.m, t)
            ref = st.trajectory.sample(float(t))
            u_bar = st.slow.step(SensorView(state, st.feedback), ref, dt)
            u = st.summer.step(u_bar, st.fast.step(state, u_bar, dt))
            last_seen = t
            errs.append(ref.pos - x[:2])
        h = period * (1.0 + rng.uniform(-jitter, jitter)) if jitter else period
        substeps, sim.substeps = sim.substeps, max(sim.substeps, sim.min_substeps(h))
        sim.step(u, h)
        sim.substeps = substeps
        t += h
    e = np.asarray(errs)
    return np.sqrt(np.mean(e**2, axis=0))


def fixed_dt(periods=(0.002, 0.001), seeds=(1, 2)) -> dict:
    """The fixed-dt figure (module docstring): ROS-free, about a minute."""
    out = {}
    for period in periods:
        base = _offline_jitter("fixed", period, 0.0, 0.0, 0)
        fixed = [_offline_jitter("fixed", period, 0.3, 0.01, s) / base for s in seeds]
        measured = [_offline_jitter("measured", period, 0.3, 0.01, s) / base for s in seeds]
        out[f"{period * 1e3:g}"] = {
            "no_jitter_rms_e_mrad": _mrad(base),
            "fixed_ratio": [round(float(x), 4) for x in np.max(fixed, axis=0)],
            "measured_ratio": [round(float(x), 4) for x in np.max(measured, axis=0)]}
    return out


def run_hardware(progress: bool = True, workdir=None) -> dict:
    """Measure every figure of the module docstring; the results' dict."""
    from .suite import machine

    work = Path(workdir or tempfile.mkdtemp(prefix="flexarm-hardware-"))
    res = {"machine": machine(), "workdir": str(work)}
    _log(progress, "lockstep at 500 Hz and 1 kHz (the references)")
    lock500 = _run(work, "lockstep_500", mode="lockstep", control_period=0.002)
    lock1k = _run(work, "lockstep_1000", mode="lockstep", deployment="chained")
    _log(progress, "clock stamps: separate at 500 Hz")
    clock500 = _run(work, "clock_separate_500", mode="realtime", stamps="clock",
                    control_period=0.002)
    res["clock_separate_500"] = _ratio(clock500, lock500)
    _log(progress, "clock stamps: chained at 1 kHz")
    chained = _run(work, "clock_chained_1000", mode="realtime", stamps="clock",
                   deployment="chained")
    res["clock_chained_1000"] = {**_ratio(chained, lock1k),
                                 "rtf": chained.summary["stack"].get("rtf")}
    _log(progress, "a misbehaving driver: jitter, drops, repeats at 500 Hz")
    bad = _run(work, "misbehaving_500", mode="realtime", stamps="clock", control_period=0.002,
               **MISBEHAVING)
    res["misbehaving_driver_500"] = {**_ratio(bad, lock500), **MISBEHAVING}
    _log(progress, f"starting at rest at {list(THETA0)} rad")
    away = _run(work, "start_elsewhere_500", mode="realtime", stamps="clock",
                control_period=0.002, theta0=THETA0)
    s, base = away.samples, clock500.samples
    first = np.flatnonzero(np.isfinite(np.asarray(s.theta_d)[:, 0]))
    err = (float(np.max(np.abs(np.asarray(s.theta_d)[first[0]] - np.asarray(s.x)[first[0], 0:2])))
           if first.size else None)
    peak = np.nanmax(np.abs(np.asarray(s.u)), axis=0) / np.nanmax(np.abs(np.asarray(base.u)),
                                                                   axis=0)
    res["start_elsewhere_500"] = {"theta0": list(THETA0), "first_reference_error_rad": err,
                                  "peak_torque_ratio": [round(float(x), 4) for x in peak],
                                  "outcome": away.outcome}
    _log(progress, "a second goal after the paper motion")
    res["second_goal_500"] = second_goal(work)
    _log(progress, "state lost: the summer's zero torque")
    res["state_lost"] = state_lost()
    _log(progress, "fixed dt against the measured interval, offline under jitter")
    res["fixed_dt"] = fixed_dt()
    return res


def format_hardware(res: dict) -> str:
    """The figures as a Markdown table against the hardware path's targets."""
    def pair(v):
        return " / ".join(f"{x:.4g}" for x in v) if isinstance(v, list) else str(v)

    def num(v, fmt):
        return "None" if v is None else format(v, fmt)

    rows = [("figure", "measured", "target")]
    c5 = res.get("clock_separate_500", {})
    rows.append(("clock stamps, separate, realtime 500 Hz: RMS e / lockstep 500 Hz",
                 f"{pair(c5.get('rms_e_ratio'))} ({c5.get('outcome')})", "≤ 1.25×"))
    c1 = res.get("clock_chained_1000", {})
    rows.append(("the same, chained 1 kHz (rtf)", f"{pair(c1.get('rms_e_ratio'))}, rtf "
                 f"{c1.get('rtf')} ({c1.get('outcome')})", "≤ 1.05×, rtf ≥ 0.999"))
    mb = res.get("misbehaving_driver_500", {})
    rows.append(("±30 % jitter, 1 % drops, 0.5 % repeats (500 Hz): RMS e / lockstep",
                 f"{pair(mb.get('rms_e_ratio'))} ({mb.get('outcome')})", "≤ 1.5×"))
    se = res.get("start_elsewhere_500", {})
    rows.append((f"start at {se.get('theta0')} rad: first ref − measured θ; peak torque / "
                 "paper's",
                 f"{num(se.get('first_reference_error_rad'), '.3g')} rad; "
                 f"{pair(se.get('peak_torque_ratio'))} ({se.get('outcome')})",
                 "≤ 1e-9 rad; ≤ 1.5×"))
    sg = res.get("second_goal_500", {})
    rows.append((f"second goal {sg.get('goal')} rad in {sg.get('seconds')} s at "
                 f"{num(sg.get('sent_at_s'), '.3f')} s: RMS e / paper motion's",
                 f"{pair(sg.get('rms_e_ratio'))} (accepted {sg.get('accepted')}, "
                 f"{sg.get('outcome')})", "followed; ≤ 1.5×"))
    sl = res.get("state_lost", {})
    lat, snt = sl.get("latency_ms", {}), sl.get("sent_ms", {})
    rows.append(("state lost: zero torque sent after the last input [ms] p50 / p99 / max; "
                 "received max",
                 f"{snt.get('p50')} / {snt.get('p99')} / {snt.get('max')}; {lat.get('max')} "
                 f"({sl.get('trials')} trials, {sl.get('missed')} missed)",
                 f"≤ {sl.get('bound_ms')} ms"))
    for period, f in res.get("fixed_dt", {}).items():
        rows.append((f"offline {period} ms, ±30 % jitter, 1 % drops: RMS e / no jitter, "
                     "fixed dt; measured dt",
                     f"{pair(f['fixed_ratio'])}; {pair(f['measured_ratio'])}",
                     "fixed within 1 % of measured"))
    width = [max(len(str(r[i])) for r in rows) for i in range(3)]
    lines = ["| " + " | ".join(str(c).ljust(w) for c, w in zip(r, width, strict=True)) + " |"
             for r in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in width) + "|")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``python -m flex_bench.hardware [--json]``."""
    res = run_hardware()
    print(json.dumps(res, indent=1) if argv and "--json" in argv else format_hardware(res))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
