"""The ``plant`` node: the simulated arm (it stands in for the hardware).

It wires :class:`flex_plant_sim.loop.PlantLoop` (timing modes, handshake, resend, stall,
watchdog, motor limits, envelope) to ROS: the ``torque_cmd`` subscription feeds
``on_command``, a steady timer feeds ``tick``, the graph feeds the handshake, and the loop's
sink publishes ``joint_states`` (layout: :mod:`flex_plant_sim.interface`; sent and
``torque_cmd`` received as serialized CDR, :mod:`flex_msgs_util.wire`), ``/clock`` and
the monitoring topics ``tip`` and ``link1_tip`` (geometry_msgs/PointStamped, frame
``base`` [m]), ``deflection`` (sensor_msgs/JointState: δ of the joints [rad], v_i(l) of the
link tips [m], and their rates; :class:`flex_plant_sim.interface.DeflectionPacker`) and
``arm_markers`` (visualization_msgs/MarkerArray, the deformed arm; serialized by
:class:`flex_plant_sim.markers.MarkerArrayLayout`).

Sensors (``sensors_file``, a sensor YAML: :mod:`flex_plant_sim.sensors`): the plant also
publishes what a real arm measures on ``sensors`` (:class:`flex_plant_sim.interface.
SensorPacker`: one name per channel, the reading in ``position``, the applied torque in the
effort of ``joint<i>_motor_encoder``), stamped like the state, serialized like the control
topics. The readings come from the plant's own arm (its mode shapes) with the file's seeded
noise: one draw of every channel per new state, in order (a resent or repeated state
carries the same readings), so a run is reproducible and a sample k is
``SensorModel(plant_model, cfg).measure(x_k, u_k, rng)`` of the k-th draw. ``joint_states``
stays the true state (recorded for evaluation); the handshake then waits for
``min_sensor_subscribers`` on ``sensors`` (the state estimator) and, with
``wait_for_graph``, for ``state_estimate`` and its three readers. A bad sensor file stops
start-up with one line naming the field (exit 2).

Timing: state k is stamped ``k * control_period`` (sim time) in both modes. Lockstep: the
plant steps when the command stamped like its last state arrives. Realtime: a steady timer
steps it once per period with the newest command held. ``/clock`` is published every
``clock_period`` of sim time, the monitoring topics every ``monitor_period``.

Hardware style (``stamps: clock``, realtime): the plant behaves as a real arm's driver (see
:class:`flex_plant_sim.loop.PlantLoop`): it publishes from its start, stamps each state with
its ROS clock, steps over the measured interval and applies the newest command; with
``period_jitter``, ``drop_rate`` and ``repeat_rate`` it misbehaves as drivers do. It
publishes no ``/clock`` (a driver does not). ``theta0`` is the arm's initial posture.

Faults: a stack node's diagnostics at ERROR level ("fault: ...", e.g. the slow controller's
tracking envelope) end the run as diverged. The run ends with exit code 0 (finished),
3 (diverged: the envelope was left; a safe stop) or 4 (stalled), when
``exit_when_finished``.
"""

from __future__ import annotations

import collections
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from flex_msgs_util.msgs import ns_to_stamp
from flex_msgs_util.names import ESTIMATOR, NODES, SENSORS_TOPIC, STATE_ESTIMATE_TOPIC
from flex_msgs_util.node import (
    EXIT,
    FlexNode,
    PeerWatch,
    graph_missing,
    run_node,
)
from flex_msgs_util.qos import CLOCK_QOS, MONITOR_QOS, control_qos
from flex_msgs_util.wire import PointStampedLayout, clock_bytes, torque_reader

from .envelope import Envelope
from .interface import (
    PLANT_PARAMS,
    DeflectionPacker,
    SensorPacker,
    StatePacker,
    load_arm,
    load_sensor_file,
)
from .loop import LoopConfig, PlantLoop
from .markers import MarkerArrayLayout
from .model import ArmModel
from .sim import Simulator
from .types import state_slices

__all__ = ["PlantNode", "main"]

STACK_TOPICS = ("joint_states", "reference", "slow_torque", "fast_torque", "torque_cmd")
_EXIT = {"finished": EXIT["ok"], "diverged": EXIT["diverged"], "stalled": EXIT["stalled"],
         "stopped": EXIT["ok"]}


class PlantNode(FlexNode):
    """Simulated arm node (see the module docstring)."""

    PARAMS = PLANT_PARAMS

    def __init__(self, node_name="plant", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        params = load_arm(self)
        self.model = ArmModel(params)
        self.sim = Simulator(self.model, substeps=self.p("substeps"))
        needed = self.sim.min_substeps(self.control_period)
        if self.sim.substeps < needed:  # a long period would make RK4 unstable: refine
            self.get_logger().warning(f"substeps {self.sim.substeps} too few for a "
                                      f"{self.control_period:g} s period: using {needed}")
            self.sim.substeps = needed
        x0 = np.zeros(self.sim.model.nx)
        theta0 = np.asarray(self.p("theta0"), dtype=float)
        sl = state_slices(params.modes)
        x0[sl["theta"]] = theta0
        x0[sl["alpha"]] = theta0  # at rest, δ = 0
        self.sim.reset(x0)
        d = self.p("duration")
        ns = lambda name: int(round(self.p(name) * 1e9))  # noqa: E731
        self.loop = PlantLoop(self.sim, LoopConfig(
            mode=self.mode, period_ns=self.period_ns,
            steps=int(round(d / self.control_period)) if d > 0 else None,
            resend_timeout_ns=ns("resend_timeout"), stall_timeout_ns=ns("stall_timeout"),
            watchdog_timeout_ns=ns("watchdog_timeout"), start_delay_ns=ns("start_delay"),
            torque_max=params.torque_max, torque_rate_max=params.torque_rate_max,
            envelope=Envelope.from_params(params, self.p("tracking_error_max")),
            stamps=self.p("stamps"), jitter=self.p("period_jitter"),
            drop_rate=self.p("drop_rate"), repeat_rate=self.p("repeat_rate"),
            seed=self.p("driver_seed")), self)
        self.packer = StatePacker(params.modes, params.k_s)
        self._setup_sensors()
        self.deflection_packer = DeflectionPacker(params.modes, self.sim.tip_deflections)
        self._point = PointStampedLayout("base")
        self._clock_every = max(1, int(round(self.p("clock_period") / self.control_period)))
        self._monitor_every = max(1, int(round(self.p("monitor_period")
                                               / self.control_period)))
        self.state_pub = self.create_publisher(JointState, "joint_states", control_qos())
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
        self.tip_pub = self.create_publisher(PointStamped, "tip", MONITOR_QOS)
        self.tip1_pub = self.create_publisher(PointStamped, "link1_tip", MONITOR_QOS)
        self.deflection_pub = self.create_publisher(JointState, "deflection", MONITOR_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, "arm_markers", MONITOR_QOS)
        self._markers = MarkerArrayLayout("base")  # serialized: 0.2 ms, typed 1.2 ms
        self._marker_every = max(1, int(round(self.p("marker_period") / self.control_period)))
        self.outbox = collections.deque()  # chained: states the publisher side sends
        peers = (*NODES, ESTIMATOR) if self.sensors is not None else NODES
        self.peers = PeerWatch(peers, self.get_name())
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 50)
        if not self.chained:
            self._cmd_reader = torque_reader()
            self.cmd_sub = self.add_input("torque_cmd", JointState, self._on_command,
                                          keep_all_arrivals=True, raw=True)
            self._supervisor = self.create_timer(0.05, self._supervise, clock=self.steady)
            self._ticker = None
        backend = getattr(self.sim, "backend", "numpy")
        sensed = ("" if self.sensors is None else
                  f", sensors {', '.join(self.sensors.names)} (seed {self.sensors.config.seed})")
        self.get_logger().info(
            f"ready: {self.mode}, period {self.control_period:g} s, {params.modes} "
            f"modes/link, {self.sim.substeps} substeps ({backend}), duration {d:g} s{sensed}")

    def _setup_sensors(self):
        """The ``sensors`` topic of ``sensors_file`` (None: no sensors)."""
        self.sensors = self.sensor_packer = self.sensors_pub = None
        self._sensor_bytes = None  # the newest sample, serialized (resends repeat it)
        path = self.p("sensors_file")
        if not path:
            return
        from .sensors import SensorModel

        cfg = load_sensor_file(path, self.control_period)  # SensorError: one line, exit 2
        self.sensors = SensorModel(self.model, cfg)  # on the plant's own arm
        self.sensor_rng = self.sensors.rng()
        self.sensor_packer = SensorPacker(self.sensors.names)
        self.sensors_pub = self.create_publisher(JointState, SENSORS_TOPIC, control_qos())
        x, u = self.sim.x.copy(), np.zeros(2)
        self.sensors.measure(x, u, np.random.default_rng(0))  # loads the numba kernel now

    def sense(self, x, u_applied) -> np.ndarray:
        """One new sensor sample of state ``x`` with the applied torque [N m] (draws the
        next noise of the file's seeded stream)."""
        return self.sensors.measure(x, u_applied, self.sensor_rng)

    # ------------------------------------------------------------------ ROS -> loop
    def now_ns(self) -> int:
        """The loop's clock: steady time [ns]."""
        return time.monotonic_ns()

    def _on_command(self, data):
        try:
            stamp_ns, u = self._cmd_reader.read(data)
        except ValueError as exc:
            self.reject(f"torque_cmd: {exc}")
            return
        verdict = self.loop.on_command(stamp_ns, u, self.now_ns())
        if verdict in ("stale", "future"):
            self.count(verdict, f"torque_cmd stamped {stamp_ns} ns is {verdict} (state "
                       f"{self.loop.stamp_ns} ns)")

    def _supervise(self):
        now = self.now_ns()
        if self.loop.status == "waiting":
            if self.loop.clock_stamps:  # a driver's stamps: its ROS clock's
                self.loop.stamp_offset_ns = self.get_clock().now().nanoseconds - now
            # The handshake in every mode: a driver would start at once, but then the
            # recorder (and every node) misses the states sent before its match completes
            # (measured: the first 0.1 s of a realtime run missing from the bag while the
            # trajectory had answered them). The chained loop waits the same way.
            self.loop.on_graph(self.missing(), now)
            if self.loop.running and not self.lockstep:
                self._ticker = self.create_timer(self.control_period, self._tick,
                                                 clock=self.steady)
        elif self.lockstep:
            self.loop.tick(now)

    def _tick(self):
        self.loop.tick(self.now_ns())
        if self.loop.cfg.jitter and self._ticker is not None:
            self._ticker.timer_period_ns = self.loop.next_period_ns()

    def _on_diagnostics(self, msg):
        for peer, reason in self.peers.update(msg):
            self.loop.on_fault(reason, peer, self.now_ns())

    def missing(self) -> list:
        """What the start-up handshake still waits for (empty: complete)."""
        rec = self.p("recorder_node")
        if self.chained:  # the loop answers in memory: only the recorder is waited for
            return graph_missing(self, [(t, 0, 0) for t in STACK_TOPICS], rec) if rec else []
        need = self.p("min_state_subscribers")
        needs = [("joint_states", 1, need), ("torque_cmd", 1, 1)]
        sensed = self.sensors is not None
        if sensed:  # the estimator reads the sensors; the controllers its estimate
            needs.append((SENSORS_TOPIC, 1, self.p("min_sensor_subscribers")))
        if self.p("wait_for_graph"):
            needs += [("reference", 1, 1), ("slow_torque", 1, 2), ("fast_torque", 1, 1)]
            if sensed:
                needs.append((STATE_ESTIMATE_TOPIC, 1, 3))
        if rec:  # the run's outcome travels in the plant's last diagnostics: record them
            needs.append(("diagnostics", 1, 0))
        out = graph_missing(self, needs, rec)
        extra = 1 if rec else 0  # DDS matches seen from the plant's own endpoints
        pubs = [("joint_states", self.state_pub, need + extra)]
        if sensed:
            pubs.append((SENSORS_TOPIC, self.sensors_pub,
                         self.p("min_sensor_subscribers") + extra))
        for topic, pub, want in pubs:
            if pub.get_subscription_count() < want:
                out.append(f"{topic} matches {pub.get_subscription_count()}/{want}")
        if self.cmd_sub.get_publisher_count() < 1:
            out.append("a matched torque_cmd publisher")
        return out

    # ------------------------------------------------------------------ loop -> ROS (sink)
    def publish_state(self, k, stamp_ns, x, u_applied, resend):
        y = None
        if self.sensors is not None and not resend:
            y = self.sense(x, u_applied)
        if self.keep_history and not resend:
            row = {"stamp": stamp_ns, "x": x.copy(), "u_applied": u_applied.copy()}
            if y is not None:
                row["y"] = y.copy()
            self.history.append(row)
        self.last_stamp_ns = stamp_ns
        if self.chained:  # the publisher side packs and sends it, off the loop
            state = (k, stamp_ns, x.copy(), u_applied.copy(), resend)
            self.outbox.append(state if self.sensors is None else (*state, y))
        else:
            self.emit_state(k, stamp_ns, x, u_applied, resend, y)

    def emit_state(self, k, stamp_ns, x, u_applied, resend=False, y=None):
        """Pack and publish state k: with sensors, ``sensors`` first (the readings ``y`` of
        this state: None draws a new sample, a resend repeats the newest), then
        joint_states (serialized), and /clock, the tips and the deflections when due (the
        chained deployment's publisher side calls this too)."""
        if self.sensors is not None:
            if not resend or self._sensor_bytes is None:
                if y is None:
                    y = self.sense(x, u_applied)
                self._sensor_bytes = self.sensor_packer.encode(y, u_applied, stamp_ns)
            self.sensors_pub.publish(self._sensor_bytes)
        self.state_pub.publish(self.packer.encode(x, u_applied, stamp_ns))
        if resend:
            return
        if k % self._clock_every == 0 and not self.loop.clock_stamps:
            self.clock_pub.publish(clock_bytes(stamp_ns))
        if k % self._monitor_every == 0:  # serialized too: the chained bag writes the bytes
            self.tip1_pub.publish(self._point.encode(stamp_ns,
                                                     *self.sim.link1_tip_position(x)))
            self.tip_pub.publish(self._point.encode(stamp_ns, *self.sim.tip_position(x)))
            self.deflection_pub.publish(self.deflection_packer.encode(x, stamp_ns))
        if k % self._marker_every == 0:
            self.marker_pub.publish(self._markers.encode(self.model, x, stamp_ns))

    def finished(self, outcome, cause):
        text = self.loop.summary_line(self.now_ns())
        if self.p("summary_file"):
            import json

            with open(self.p("summary_file"), "w", encoding="utf-8") as fh:
                json.dump(self.loop.summary(self.now_ns()), fh, indent=2, default=str)
        if outcome == "finished":
            self.get_logger().info(text)
        elif outcome == "stopped":  # a user's stop (a signal): not a fault
            self.get_logger().warning(text)
        else:
            self.get_logger().error(text)
            self.fault = f"{outcome} at t = {self.loop.t_event_s:.3f} s: {cause}"
        self.exit_code = _EXIT[outcome]
        for timer in (getattr(self, "_ticker", None), getattr(self, "_supervisor", None)):
            if timer is not None:
                timer.cancel()
        self.publish_diagnostics()

    def log(self, level, text):
        logger = self.get_logger()  # one call site per severity (rclpy requires it)
        if level == "info":
            logger.info(text)
        elif level == "warning":
            logger.warning(text)
        else:
            logger.error(text)

    def explain_stall(self) -> str:
        """Which stack node is silent (from the nodes' diagnostics)."""
        return self.peers.explain(self.loop.stamp_ns, float(self.p("diagnostics_period")))

    # ------------------------------------------------------------------ status
    def destroy_node(self):
        """Stop a run still going (a signal): it is logged and reported as stopped."""
        loop = getattr(self, "loop", None)
        if loop is not None and loop.running:
            loop.stop(self.now_ns())
        return super().destroy_node()

    def diagnostics_stamp(self):
        """The plant is the sim-time source: its diagnostics carry the newest state's stamp."""
        return ns_to_stamp(self.loop.stamp_ns)

    @property
    def done(self):
        return self.loop.ended and bool(self.p("exit_when_finished"))

    def diagnostic_values(self):
        s = self.loop.summary(self.now_ns())
        lat = s["latency_ms"]
        level, message = DiagnosticStatus.OK, s["outcome"]
        if s["outcome"] == "waiting":
            level, message = DiagnosticStatus.WARN, "waiting for the stack"
        elif self.loop.watchdog_active and self.loop.running:
            level, message = DiagnosticStatus.WARN, "watchdog: torque zeroed"
        x = self.sim.x
        values = [(k, s[k]) for k in ("steps", "sim_time_s", "rtf", "stale", "future",
                                      "resends", "overruns", "missed_periods",
                                      "watchdog_trips", "on_time", "within_two", "stamps",
                                      "dropped", "repeated")]
        values += [("latency_p50_ms", lat["p50"]), ("latency_p99_ms", lat["p99"]),
                   ("latency_max_ms", lat["max"]), ("energy_J", self.sim.energy(x)),
                   ("torque_max", self.model.params.torque_max),
                   ("outcome", s["outcome"]), ("cause", s["cause"]),
                   ("t_event_s", s["t_event_s"]),
                   ("applied_torque", " ".join(f"{v:.6g}" for v in self.loop.u_applied))]
        return level, message, values


def main(args=None):
    """Run the plant node (exit 0 finished, 2 bad parameter, 3 diverged, 4 stalled)."""
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
