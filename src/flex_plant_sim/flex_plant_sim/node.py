"""The ``plant`` node: the simulated arm (it stands in for the hardware).

It wraps :class:`flex_plant_sim.sim.Simulator` on :class:`flex_plant_sim.model.ArmModel`
(the objects :func:`flex_msgs_util.closed_loop.build_stack` builds) and steps it once per
control period with the motor torque of ``torque_cmd`` held over the period.

Topics
    publishes ``joint_states`` (sensor_msgs/JointState): ``joint1``, ``joint2``: θ [rad],
    θ̇ [rad/s], effort = joint spring torque k_s δ [N m]; ``joint1_rotor``, ``joint2_rotor``:
    α, α̇, effort = the motor torque applied over the period that ended at this state (0 at
    t = 0 and while the watchdog holds); ``link{i}_mode{j}``: q_ij, q̇_ij, effort 0.
    ``tip`` (geometry_msgs/PointStamped, frame ``base``): end-effector position [m], z = 0.
    ``tip_deflection`` (sensor_msgs/JointState): names ``link1_tip``, ``link2_tip``,
    ``energy``; ``position`` = [v_1(l) [m], v_2(l) [m], total energy T + V [J]], the other
    arrays empty. (JointState because it is stamped, standard, keyed by name and already
    understood by every tool of the stack.)
    ``/clock`` (rosgraph_msgs/Clock), lockstep only. ``diagnostics``.
    Subscribes ``torque_cmd`` (JointState, names exactly ``joint1``, ``joint2``, effort
    [N m]).

Stamps
    State k is stamped t_k = k · control_period as exact integer nanoseconds
    (``k * period_ns``), in both modes (sim time; in realtime it lags wall time when the
    plant cannot keep the rate).

Timing modes
    lockstep
        Start-up handshake: the node waits (and says so) until ``joint_states`` has at
        least ``min_state_subscribers`` subscribers (the recorder not counted) matched to
        its writer, ``/clock`` at least one, ``torque_cmd`` a matched publisher,
        ``reference``, ``slow_torque`` and ``fast_torque`` their publisher and subscribers
        in the graph (``wait_for_graph``) and, if ``recorder_node`` is set, that node
        subscribes to every topic of the stack; after ``start_delay`` (time for the reader
        side of each match) it publishes ``/clock(t_0)`` then
        ``joint_states(t_0)``. It steps only when the ``torque_cmd`` stamped like the last
        published state arrives (others are ignored and counted as stale); no answer within
        ``resend_timeout`` (wall clock) → the same state (and clock) is published again;
        the controllers dedupe by stamp and answer again from their cache. Deterministic.
    realtime
        Same handshake, then a steady (wall) timer at control_period steps with the newest
        command (zero-order hold) and publishes. It counts late periods (timer interval −
        period > period) and the periods missed, measures the latency from publishing
        state k to receiving the command stamped k (p50/p95/max in diagnostics and in the
        log at the end) and runs the watchdog: no fresh command for ``watchdog_timeout`` →
        motor torque 0, diagnostics WARN 'watchdog: torque zeroed'; it resumes when
        commands return.

Safety
    Commands with non-finite values, wrong lengths, unknown or missing joint names, bad
    stamps (or, in realtime, stamps of states not yet published) are rejected and counted,
    never integrated. ``torque_limit`` > 0 clips the motor torque per joint.

When ``duration`` > 0 the plant stops after round(duration / control_period) steps (in
lockstep after the command answering the last state) and logs 'experiment finished'; with
``exit_when_finished`` the process then exits (code 0; 1 if the simulation diverged).

QoS: see :mod:`flex_msgs_util.stack` (control topics reliable keep-last 10 volatile; in
realtime ``torque_cmd`` is subscribed keep-last 1 and ``joint_states`` offers a deadline of
5 periods, misses counted; ``/clock`` reliable keep-last 10).
"""

from __future__ import annotations

import collections
import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.event_handler import PublisherEventCallbacks
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from flex_msgs_util.msgs import MessageError, ns_to_stamp, pack_joint_state
from flex_msgs_util.stack import (
    CLOCK_QOS,
    DEADLINE_PERIODS,
    FlexNode,
    control_qos,
    percentiles_ms,
    run_node,
    state_joint_names,
    unpack_torque,
)

from .model import ArmModel
from .sim import Simulator
from .types import state_slices

__all__ = ["PlantNode", "main"]

TIP_NAMES = ["link1_tip", "link2_tip", "energy"]
#: Topics of the stack the recorder must have subscribed before the plant starts.
STACK_TOPICS = ("joint_states", "tip", "tip_deflection", "reference", "slow_torque",
                "fast_torque", "torque_cmd")
_SUPERVISOR_PERIOD = 0.05  # s, handshake and resend checks (wall clock)


class PlantNode(FlexNode):
    """Simulated arm node (see the module docstring).

    Parameters (ROS), besides the common ones of :class:`flex_msgs_util.stack.FlexNode`
    (mode, control_period, arm_params_file, modes, diagnostics_period)
    -----------------------------------------------------------------------------------
    substeps : int, read-only
        RK4 substeps per control period (1 .. 1000, default 4).
    torque_limit : float
        Motor torque limit per joint [N m] (0 = none).
    watchdog_timeout : float
        Realtime: seconds without a fresh command before the torque is zeroed (0.001 .. 60,
        default 0.1).
    duration : float
        Sim time of the experiment [s] (0 = run forever).
    resend_timeout : float
        Lockstep: wall seconds without an answer before the state is published again
        (0.01 .. 60, default 0.5).
    min_state_subscribers : int
        Subscribers of ``joint_states`` (other than the recorder) to wait for before
        starting (default 2: the slow and fast controllers).
    recorder_node : str
        Name of a recorder node to wait for (it must subscribe to every stack topic);
        ``''`` = do not wait for one.
    wait_for_graph : bool
        Also wait until ``reference``, ``slow_torque`` and ``fast_torque`` each have a
        publisher and a subscriber (default true).
    start_delay : float
        Extra wall seconds between a complete handshake and the first state (0 .. 60).
    exit_when_finished : bool
        Let ``main`` exit once the experiment is finished (default true).
    """

    def __init__(self, node_name="plant", *, keep_history=False, **kwargs):
        super().__init__(node_name, arm=True, keep_history=keep_history, **kwargs)

    # ------------------------------------------------------------------ set-up
    def setup(self):
        substeps = self.param("substeps", 4, "RK4 substeps per control period",
                              read_only=True, int_range=(1, 1000))
        limit = self.param("torque_limit", 0.0, "motor torque limit per joint [N m] "
                           "(0 = none)", fp_range=(0.0, 1e6))
        self.param("watchdog_timeout", 0.1, "realtime: seconds without a fresh command "
                   "before the motor torque is zeroed", fp_range=(0.001, 60.0))
        self.param("duration", 0.0, "sim time of the experiment [s] (0 = forever)",
                   fp_range=(0.0, 1e7))
        self.param("resend_timeout", 0.5, "lockstep: wall seconds without an answer "
                   "before the state is published again", fp_range=(0.01, 60.0))
        self.param("min_state_subscribers", 2, "joint_states subscribers to wait for "
                   "before the first state", int_range=(0, 1000))
        self.param("recorder_node", "", "recorder node to wait for ('' = none)")
        self.param("wait_for_graph", True, "also wait until reference, slow_torque and "
                   "fast_torque each have a publisher and a subscriber")
        self.param("start_delay", 0.0, "wall seconds between the handshake and the first "
                   "state", fp_range=(0.0, 60.0))
        self.param("exit_when_finished", True, "exit the process when the experiment is "
                   "finished")
        self.on_parameter("torque_limit", self._set_torque_limit)

        self.model = ArmModel(self.arm_params)
        self.sim = Simulator(self.model, substeps=substeps, torque_limit=limit or None)
        needed = self.sim.min_substeps(self.control_period)
        if substeps < needed:  # a long period would make RK4 unstable: refine, and say so
            self.get_logger().warning(
                f"substeps {substeps} too few for a {self.control_period:g} s period "
                f"(stiffest mode {self.sim.omega_max:.0f} rad/s): using {needed}")
            substeps = self.sim.substeps = needed
        self.sim.reset()
        m = self.model.m
        sl = state_slices(m)
        self.names = state_joint_names(m)
        pos = [0, 1, sl["alpha"].start, sl["alpha"].start + 1, *range(sl["q"].start,
                                                                     sl["q"].stop)]
        half = sl["theta_dot"].start
        self._pos_idx = np.array(pos)
        self._vel_idx = self._pos_idx + half
        self._n_modal = 2 * m

        self.k = 0                  # index of the last published state
        self.started = False
        self.finished = False
        self.diverged = False
        self.start_wall = None      # time.monotonic() at the first state
        self.published_states = 0   # joint_states messages sent (resends included)
        self.resends = 0
        self.stale = 0              # well-formed commands not answering the current state
        self.late_periods = 0
        self.missed_periods = 0
        self.deadline_missed = 0
        self.watchdog_active = True  # torque zeroed until the first fresh command
        self.watchdog_trips = 0
        self.latencies_ns = []
        self._pub_wall = collections.OrderedDict()  # stamp -> steady ns of publishing
        self._answered = False
        self._last_pub_ns = None
        self._last_tick = None
        self._tick_intervals = collections.deque(maxlen=10000)
        self._cmd_u = np.zeros(2)
        self._cmd_stamp = -1
        self._cmd_wall = None
        self._state_msgs = None
        self._ready_since = None
        self._waiting_logged = None
        self._u_hold = np.zeros(2)

        deadline = None if self.lockstep else DEADLINE_PERIODS * self.control_period
        events = PublisherEventCallbacks(deadline=self._on_deadline) if deadline else None
        self.state_pub = self.create_publisher(JointState, "joint_states",
                                               control_qos(deadline), event_callbacks=events)
        self.tip_pub = self.create_publisher(PointStamped, "tip", control_qos())
        self.defl_pub = self.create_publisher(JointState, "tip_deflection", control_qos())
        self.clock_pub = (self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
                          if self.lockstep else None)
        self.cmd_sub = self.create_subscription(JointState, "torque_cmd", self._on_command,
                                                self.sub_qos())
        self._supervisor = self.create_timer(_SUPERVISOR_PERIOD, self._supervise,
                                             clock=self.steady)
        self._step_timer = None
        self.get_logger().info(
            f"ready: {self.mode}, period {self.control_period:g} s, {m} modes/link, "
            f"{substeps} substeps, duration {self._duration():g} s")

    # ------------------------------------------------------------------ parameters
    def _set_torque_limit(self, value):
        self.sim.torque_limit = float(value) or None

    def _p(self, name):
        return self.get_parameter(name).value

    def _duration(self):
        return float(self._p("duration"))

    @property
    def n_final(self):
        """Index of the last state (None = run forever)."""
        d = self._duration()
        return int(round(d / self.control_period)) if d > 0 else None

    @property
    def done(self):
        return self.finished and bool(self._p("exit_when_finished"))

    # ------------------------------------------------------------------ start-up
    def _endpoints(self, topic, kind):
        """Node names of the publishers/subscribers of a topic (recorder excluded)."""
        get = (self.get_publishers_info_by_topic if kind == "pub"
               else self.get_subscriptions_info_by_topic)
        recorder = self._p("recorder_node")
        return [i.node_name for i in get(self.resolve_topic_name(topic))
                if not recorder or i.node_name != recorder]

    def _missing(self):
        missing = []
        n = len(self._endpoints("joint_states", "sub"))
        need = int(self._p("min_state_subscribers"))
        if n < need:
            missing.append(f"joint_states subscribers {n}/{need}")
        if self.lockstep and self.count_subscribers("/clock") < 1:
            missing.append("a /clock subscriber")
        if not self._endpoints("torque_cmd", "pub") or self.cmd_sub.get_publisher_count() < 1:
            missing.append("a matched torque_cmd publisher")
        # DDS matches seen from the plant's writers (the graph above comes from discovery)
        want = need + (1 if self._p("recorder_node") else 0)
        if self.state_pub.get_subscription_count() < want:
            missing.append(f"joint_states matches {self.state_pub.get_subscription_count()}"
                           f"/{want}")
        if self.lockstep and self.clock_pub.get_subscription_count() < 1:
            missing.append("a matched /clock subscriber")
        if self._p("wait_for_graph"):
            # slow_torque: fast_controller and torque_summer; the others: one each
            for topic, subs in (("reference", 1), ("slow_torque", 2), ("fast_torque", 1)):
                if (not self._endpoints(topic, "pub")
                        or len(self._endpoints(topic, "sub")) < subs):
                    missing.append(f"{topic} publisher and {subs} subscriber(s)")
        recorder = self._p("recorder_node")
        if recorder:
            topics = [*STACK_TOPICS, "/clock"] if self.lockstep else list(STACK_TOPICS)
            absent = [t for t in topics if not any(
                i.node_name == recorder for i in
                self.get_subscriptions_info_by_topic(self.resolve_topic_name(t)))]
            if absent:
                missing.append(f"{recorder} on {', '.join(absent)}")
        return missing

    def _supervise(self):
        now = self.steady.now().nanoseconds
        if self.finished:
            return
        if not self.started:
            missing = self._missing()
            if missing:
                self._ready_since = None
                text = "; ".join(missing)
                if self._waiting_logged is None or (
                        text != self._waiting_logged[0] and now - self._waiting_logged[1] > 5e9):
                    self.get_logger().info(f"waiting for {text}")
                    self._waiting_logged = (text, now)
                return
            if self._ready_since is None:
                self._ready_since = now
            if now - self._ready_since < float(self._p("start_delay")) * 1e9:
                return
            self._start()
            return
        if self.lockstep and not self._answered and self._last_pub_ns is not None:
            if now - self._last_pub_ns > float(self._p("resend_timeout")) * 1e9:
                self.resends += 1
                self.get_logger().warning(
                    f"no answer to state {self.k} (t = {self.k * self.control_period:.3f} s) "
                    f"within {self._p('resend_timeout'):g} s: publishing it again "
                    f"({self.resends} resends)")
                self._publish_state(resend=True)

    def _start(self):
        import time

        self.started = True
        self.start_wall = time.monotonic()
        self.get_logger().info(f"started ({self.mode}): publishing state 0")
        self._publish_state()
        if not self.lockstep:
            self._supervisor.cancel()
            self._step_timer = self.create_timer(self.control_period, self._tick,
                                                 clock=self.steady)
        if not self.lockstep and self.n_final == 0:
            self._finish()

    # ------------------------------------------------------------------ state out
    def _publish_state(self, resend=False):
        if not resend or self._state_msgs is None:
            stamp_ns = self.k * self.period_ns
            x = self.sim.x
            effort = np.concatenate([
                self.model.K_s @ (x[self._pos_idx[2:4]] - x[:2]), self.sim.u_applied,
                np.zeros(self._n_modal)])
            js = pack_joint_state(self.names, x[self._pos_idx], x[self._vel_idx], effort,
                                  stamp_ns=stamp_ns)
            clock = ClockMsg(clock=ns_to_stamp(stamp_ns)) if self.lockstep else None
            self._state_msgs = [clock, js, None, None]
        clock, js = self._state_msgs[0], self._state_msgs[1]
        if clock is not None:
            self.clock_pub.publish(clock)
        now = self.steady.now().nanoseconds
        self.state_pub.publish(js)
        self.published_states += 1
        self._last_pub_ns = now
        if not resend:
            self._pub_wall[self.k * self.period_ns] = now
            while len(self._pub_wall) > 1000:
                self._pub_wall.popitem(last=False)
            self._answered = False
            x = self.sim.x
            tip = self.model.tip_position(x)
            defl = self.model.tip_deflections(x)
            energy = self.model.energy(x)
            pt = PointStamped()
            pt.header.stamp = js.header.stamp
            pt.header.frame_id = "base"
            pt.point.x, pt.point.y = float(tip[0]), float(tip[1])
            dm = pack_joint_state(TIP_NAMES, [defl[0], defl[1], energy],
                                  stamp_ns=self.k * self.period_ns)
            self._state_msgs[2:] = [pt, dm]
            if self.keep_history:
                self.history.append({"stamp": self.k * self.period_ns, "x": x.copy(),
                                     "tip": tip, "tip_deflection": defl, "energy": energy,
                                     "u_cmd": None, "u_applied": None})
        self.tip_pub.publish(self._state_msgs[2])
        self.defl_pub.publish(self._state_msgs[3])

    # ------------------------------------------------------------------ commands in
    def _on_command(self, msg):
        try:
            stamp_ns, u = unpack_torque(msg)
        except MessageError as exc:
            self.reject(f"torque_cmd: {exc}")
            return
        now = self.steady.now().nanoseconds
        current = self.k * self.period_ns
        if not self.started or stamp_ns > current:
            self.reject(f"torque_cmd stamped {stamp_ns} ns answers no published state "
                        f"(last {current} ns)")
            return
        if self.finished:
            self.stale += 1
            return
        if self.lockstep:
            if stamp_ns != current or self._answered:
                self.stale += 1
                return
            self._answered = True
            self._latency(stamp_ns, now)
            if self.keep_history:
                self.history[-1]["u_cmd"] = u.copy()
            if self.n_final is not None and self.k >= self.n_final:
                self._finish()
                return
            self._step(u)
            if not self.finished:
                self._publish_state()
        else:
            if stamp_ns <= self._cmd_stamp:
                self.stale += 1
                return
            self._latency(stamp_ns, now)
            self._cmd_u, self._cmd_stamp, self._cmd_wall = u, stamp_ns, now

    def _latency(self, stamp_ns, now):
        sent = self._pub_wall.pop(stamp_ns, None)
        if sent is not None and len(self.latencies_ns) < 10_000_000:
            self.latencies_ns.append(now - sent)

    def _step(self, u):
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                self.sim.step(u, self.control_period)
        except (FloatingPointError, np.linalg.LinAlgError) as exc:
            # Simulator raises FloatingPointError on a non-finite state; an overflowing
            # state can first make the mass matrix singular.
            self.get_logger().error(f"simulation diverged at step {self.k}: {exc}")
            self.diverged = True
            self.exit_code = 1
            self._finish()
            return
        if self.keep_history:
            self.history[-1]["u_applied"] = self.sim.u_applied.copy()
        self.k += 1
        self.processed += 1

    # ------------------------------------------------------------------ realtime loop
    def _tick(self):
        now = self.steady.now().nanoseconds
        if self._last_tick is not None:
            interval = now - self._last_tick
            self._tick_intervals.append(interval)
            if interval - self.period_ns > self.period_ns:
                self.late_periods += 1
                self.missed_periods += interval // self.period_ns - 1
        self._last_tick = now
        if self.finished:
            return
        timeout_ns = float(self._p("watchdog_timeout")) * 1e9
        fresh = self._cmd_wall is not None and now - self._cmd_wall <= timeout_ns
        if fresh:
            u = self._cmd_u
            if self.watchdog_active:
                self.watchdog_active = False
                if self.watchdog_trips:
                    self.get_logger().info("watchdog: commands resumed")
        else:
            u = np.zeros(2)
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_trips += 1
                self.get_logger().warning(
                    f"watchdog: torque zeroed (no fresh command for "
                    f"{self._p('watchdog_timeout'):g} s)")
        if self.keep_history:
            self.history[-1]["u_cmd"] = np.array(u, float)
        self._step(u)
        if self.finished:
            return
        self._publish_state()
        if self.n_final is not None and self.k >= self.n_final:
            self._finish()

    def _on_deadline(self, _info):
        self.deadline_missed += 1

    # ------------------------------------------------------------------ end
    def summary(self) -> dict:
        """Run statistics (steps, rates, late periods, latency percentiles)."""
        import time

        wall = time.monotonic() - self.start_wall if self.start_wall else math.nan
        iv = np.asarray(self._tick_intervals, float)
        return {"steps": self.k, "sim_time_s": self.k * self.control_period,
                "wall_s": wall, "steps_per_s": self.k / wall if wall and wall > 0 else math.nan,
                "late_periods": self.late_periods, "missed_periods": self.missed_periods,
                "rejected": self.rejected, "stale": self.stale, "resends": self.resends,
                "watchdog_trips": self.watchdog_trips, "deadline_missed": self.deadline_missed,
                "latency_ms": percentiles_ms(self.latencies_ns),
                "tick_interval_ms_mean": float(iv.mean() * 1e-6) if iv.size else math.nan}

    def _log_summary(self, what):
        s = self.summary()
        lat = s["latency_ms"]
        self.get_logger().info(
            f"{what}: {s['steps']} steps, sim time {s['sim_time_s']:.3f} s in "
            f"{s['wall_s']:.2f} s wall ({s['steps_per_s']:.1f} steps/s); latency p50 "
            f"{lat['p50']:.3f} ms, p95 {lat['p95']:.3f} ms, max {lat['max']:.3f} ms; late "
            f"periods {s['late_periods']} (missed {s['missed_periods']}); rejected "
            f"{s['rejected']}, stale {s['stale']}, resends {s['resends']}, watchdog trips "
            f"{s['watchdog_trips']}")

    def _finish(self):
        if self.finished:
            return
        self.finished = True
        for timer in (self._step_timer, self._supervisor):
            if timer is not None:
                timer.cancel()
        self._log_summary("experiment finished" if not self.diverged else "experiment aborted")

    def diagnostic_values(self):
        s = self.summary()
        lat = s["latency_ms"]
        if self.diverged:
            level, message = DiagnosticStatus.ERROR, "simulation diverged"
        elif self.finished:
            level, message = DiagnosticStatus.OK, "experiment finished"
        elif not self.started:
            level, message = DiagnosticStatus.WARN, "waiting for the stack"
        elif not self.lockstep and self.watchdog_active:
            level, message = DiagnosticStatus.WARN, "watchdog: torque zeroed"
        else:
            level, message = DiagnosticStatus.OK, "running"
        watchdog = ("inactive (lockstep)" if self.lockstep else
                    ("torque zeroed" if self.watchdog_active else "ok"))
        values = [("step", self.k), ("sim_time_s", s["sim_time_s"]), ("watchdog", watchdog),
                  ("watchdog_trips", self.watchdog_trips), ("stale_commands", self.stale),
                  ("resends", self.resends), ("late_periods", self.late_periods),
                  ("missed_periods", self.missed_periods),
                  ("deadline_missed", self.deadline_missed),
                  ("latency_p50_ms", lat["p50"]), ("latency_p95_ms", lat["p95"]),
                  ("latency_max_ms", lat["max"]),
                  ("torque_limit", self.sim.torque_limit or 0.0),
                  ("applied_torque", " ".join(f"{v:.6g}" for v in self.sim.u_applied))]
        return level, message, values

    def destroy_node(self):
        if getattr(self, "started", False) and not self.finished:
            self._log_summary("stopped before the end")
        return super().destroy_node()


def main(args=None):
    """Run the plant node (exit 0; 1 if the simulation diverged; 2 on a bad parameter)."""
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
