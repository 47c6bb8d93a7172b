"""The ``trajectory`` node: the reference θd, θ̇d, θ̈d, one sample per state, from where the
arm is.

It answers each ``joint_states`` with ``reference`` (trajectory_msgs/JointTrajectory,
:mod:`flex_trajectory.interface`) stamped like that state and sampled at the state's
*motion time* τ = stamp − origin, where the origin is the stamp of the first state after
activation. The stamps may come from any clock (the simulator's ``k * control_period``
from 0, a driver's wall clock, sim time from elsewhere): a motion's time origin is its
start, never stamp 0. For the simulator's stamps (origin 0, on the period grid) τ is
``k * control_period``, the offline loop's expression, so the reference is bit-identical to
the offline one.

A lifecycle node (:mod:`flex_msgs_util.managed`). On activation it holds the measured
posture: the first state after activation gives θ(0) and the origin, so the first
reference equals the measured θ (no step, ever). With ``scenario: paper`` (the default) the
paper's motion starts there: a rest-to-rest quintic to ``thetaf`` in ``duration_s``; with
``scenario: hold`` it holds until a goal arrives. A state stamped earlier than the last one
(a driver restart) restarts the origin holding the measured posture, with a log line. A
repeated state (the plant's resend) republishes the same reference. ``joint_states``
arrives and ``reference`` leaves as serialized CDR (:mod:`flex_msgs_util.wire`; the topics
stay typed).

Parameters ``thetaf`` [rad] and ``duration_s`` [s] may change at run time: the motion
starts again from where the reference is (invalid values are refused with the core's
message).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flex_msgs_util.managed import ManagedNode
from flex_msgs_util.msgs import MessageError
from flex_msgs_util.names import JOINTS
from flex_msgs_util.node import run_node, source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import control_qos
from flex_msgs_util.wire import JointStateReader

from .core import HoldTrajectory, QuinticTrajectory
from .interface import reference_layout, sample_time

__all__ = ["SCENARIOS", "TrajectoryNode", "main"]

_PAPER = QuinticTrajectory.paper_scenario()
#: What the node does on activation: the paper's motion from the measured posture, or hold.
SCENARIOS = ("paper", "hold")


class TrajectoryNode(ManagedNode):
    """Reference publisher (see the module docstring)."""

    PARAMS = (
        ParamSpec("thetaf", _PAPER.thetaf.tolist(), "goal link angles of the paper scenario",
                  unit="rad", length=len(JOINTS)),
        ParamSpec("duration_s", _PAPER.duration, "motion time t_d of the paper scenario",
                  unit="s", lo=1e-6, hi=1e6),
        ParamSpec("scenario", "paper", "on activation: the paper's motion to thetaf from the "
                  "measured posture, or hold the measured posture until a goal arrives",
                  choices=SCENARIOS, read_only=True),
        source_param("joint_states"),
    )

    def __init__(self, node_name="trajectory", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.trajectory = None  # the plan being sampled (None until the first state)
        self.origin_ns = None  # stamp of the motion's start [ns]
        self.theta_start = None  # the measured posture at the start [rad]
        self._pending_start = True
        for name in ("thetaf", "duration_s"):
            self.on_parameter(name, lambda v, n=name: self._retarget(n, v),
                              lambda v, n=name: self._check(n, v))
        # The first sample loads the numba kernel from its cache (1.0-1.8 s measured in a
        # fresh process): paid on state 0 it outlasted the plant's resend timeout (every
        # lockstep run sent and recorded state 0 twice), and on a driver's clock the motion
        # ran ahead. A fresh copy samples, so the node's state is untouched.
        self.warm_up("the trajectory", lambda: self._paper([0.0] * len(JOINTS)).sample(0.5))
        self.pub = self.create_publisher(JointTrajectory, "reference", control_qos())
        self._layout = reference_layout()
        self._last = (None, None)  # (stamp, serialized message) of the newest answer
        if not self.chained:
            self._state_reader = JointStateReader([("position", JOINTS)])
            self.add_input("joint_states", JointState, self._on_state, from_plant=True,
                           raw=True)
        self.get_logger().info(
            f"ready: {self.mode}, scenario {self.p('scenario')}: from the measured posture "
            f"to {self.p('thetaf')} rad in {self.p('duration_s'):g} s")

    def cleanup_hook(self):
        self.trajectory = None

    def activate(self):
        self._pending_start = True  # the next state is the start: hold where the arm is

    # ------------------------------------------------------------------ parameters
    def _paper(self, theta0, changed=None):
        values = {n: (changed or {}).get(n, self.p(n)) for n in ("thetaf", "duration_s")}
        return QuinticTrajectory(list(theta0), list(values["thetaf"]), values["duration_s"])

    def _check(self, name, value):
        try:
            self._paper([0.0] * len(JOINTS), {name: value})
        except ValueError as exc:
            return str(exc)
        return None

    def _retarget(self, name, value):
        self.get_logger().info(f"{name} = {value}: the motion starts again from the "
                               "measured posture at the next state")
        self._pending_start = True

    # ------------------------------------------------------------------ core
    def begin(self, stamp_ns: int, theta, hold: bool = False) -> None:
        """Start a motion at ``stamp_ns`` from the measured link angles ``theta`` [rad]: the
        paper scenario (``scenario: paper``) or a hold (``hold``, or ``scenario: hold``)."""
        theta = np.array(theta, dtype=float)
        self.origin_ns, self.theta_start = int(stamp_ns), theta
        self._pending_start = False
        if hold or self.p("scenario") == "hold":
            self.trajectory = HoldTrajectory(theta)
        else:
            self.trajectory = self._paper(theta)
        self.get_logger().info(
            f"motion from {np.round(theta, 6).tolist()} rad at stamp {stamp_ns} ns: "
            + ("holding" if isinstance(self.trajectory, HoldTrajectory) else
               f"to {self.trajectory.thetaf.tolist()} rad in {self.trajectory.duration:g} s"))

    def motion_time(self, stamp_ns: int) -> float:
        """τ [s] of a stamp: ``k * control_period`` when ``stamp − origin = k * period``."""
        return sample_time(int(stamp_ns) - self.origin_ns, self.period_ns, self.control_period)

    def step(self, stamp_ns: int):
        """The reference at a state stamp (the core call; recorded with keep_history)."""
        ref = self.trajectory.sample(self.motion_time(stamp_ns))
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "pos": ref.pos, "vel": ref.vel,
                                 "acc": ref.acc})
        self.last_stamp_ns = stamp_ns
        self.counts["processed"] += 1
        return ref

    def _on_state(self, data):
        try:
            stamp_ns, theta = self._state_reader.read(data)
        except MessageError as exc:
            self.reject(f"joint_states: {exc}")
            return
        last = self._last[0]
        if stamp_ns == last:
            self.counts["duplicates"] += 1
            self.pub.publish(self._last[1])
            return
        if self._pending_start:
            self.begin(stamp_ns, theta)
        elif last is not None and stamp_ns < last:
            self.count("restarts", f"joint_states stamped {stamp_ns} ns is older than "
                       f"{last} ns: the source restarted; holding the measured posture")
            self.begin(stamp_ns, theta, hold=True)
        self.emit(stamp_ns, self.step(stamp_ns))

    def emit(self, stamp_ns, ref):
        """Pack (serialized) and publish the reference of one stamp."""
        out = self._layout.encode(stamp_ns, ref.pos, ref.vel, ref.acc)
        self.pub.publish(out)
        self._last = (stamp_ns, out)

    def diagnostic_values(self):
        started = self.origin_ns is not None and self.last_stamp_ns is not None
        tau = self.motion_time(self.last_stamp_ns) if started else math.nan
        kind = ("none" if self.trajectory is None else
                "hold" if isinstance(self.trajectory, HoldTrajectory) else "motion")
        return DiagnosticStatus.OK, "running" if started else "waiting", [
            ("motion_time_s", tau), ("origin_ns", self.origin_ns), ("plan", kind),
            ("restarts", self.counts["restarts"])]


def main(args=None):
    """Run the trajectory node (exit 0; 2 on a bad parameter)."""
    return run_node(TrajectoryNode, "trajectory", args)


if __name__ == "__main__":
    sys.exit(main())
