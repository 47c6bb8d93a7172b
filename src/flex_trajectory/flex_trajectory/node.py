"""The ``trajectory`` node: publishes the quintic reference of :mod:`flex_trajectory.core`.

``reference`` (trajectory_msgs/JointTrajectory): header stamped with the sample time,
joint_names ``[joint1, joint2]``, one point with positions [rad], velocities [rad/s],
accelerations [rad/s²] and time_from_start 0.

Timing modes
    lockstep
        One reference per ``/clock`` message, sampled at that time and stamped with it. A
        repeated clock stamp (the plant resending a state) republishes the same message
        (counted as a duplicate) instead of sampling again. The sample time of the stamp
        k · period_ns is computed as ``k * control_period``, the expression of the offline
        loop, so the reference is bit-identical to :func:`closed_loop.run_offline`'s.
    realtime
        Its own steady (wall) timer at control_period; t = the stamp of the first
        ``joint_states`` received + the wall time elapsed since it arrived (nothing is
        published before the first state).

Parameters (besides mode, control_period, diagnostics_period)
    theta0, thetaf : float arrays (2)
        Start and goal link angles [rad] (default the paper's [0, 0] → [π/2, π/6]).
    duration_s : float
        Motion time t_d [s] (default 4).
    All three can be changed at run time (the trajectory is rebuilt; invalid values are
    refused with the core's message).

QoS: ``reference`` reliable keep-last 10 volatile; ``/clock`` reliable keep-last 10 (see
:mod:`flex_msgs_util.stack`).
"""

from __future__ import annotations

import math
import sys

from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticStatus
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flex_msgs_util.msgs import MessageError, ns_to_stamp, stamp_to_ns
from flex_msgs_util.stack import (
    CLOCK_QOS,
    JOINTS,
    FlexNode,
    control_qos,
    run_node,
    sim_time,
)

from .core import QuinticTrajectory

__all__ = ["TrajectoryNode", "main"]


class TrajectoryNode(FlexNode):
    """Reference publisher (see the module docstring)."""

    def __init__(self, node_name="trajectory", *, keep_history=False, **kwargs):
        super().__init__(node_name, keep_history=keep_history, **kwargs)

    def setup(self):
        paper = QuinticTrajectory.paper_scenario()
        self.param("theta0", paper.theta0.tolist(), "start link angles [rad]",
                   ptype="double[]")
        self.param("thetaf", paper.thetaf.tolist(), "goal link angles [rad]",
                   ptype="double[]")
        self.param("duration_s", paper.duration, "motion time t_d [s]",
                   fp_range=(1e-6, 1e6))
        self.trajectory = self._build({})
        for name in ("theta0", "thetaf", "duration_s"):
            self.on_parameter(name, lambda v, n=name: self._rebuild(n, v),
                              lambda v, n=name: self._check(n, v))
        self.pub = self.create_publisher(JointTrajectory, "reference", control_qos())
        self._last_stamp = None
        self._last_msg = None
        self._first = None  # (stamp ns, steady ns) of the first joint_states (realtime)
        if self.lockstep:
            self.add_input("/clock", self.create_subscription(
                ClockMsg, "/clock", self._on_clock, CLOCK_QOS), from_plant=True)
        else:
            self._state_sub = self.create_subscription(JointState, "joint_states",
                                                       self._on_state, control_qos())
            self.create_timer(self.control_period, self._on_timer, clock=self.steady)
        self.get_logger().info(
            f"ready: {self.mode}, {self.trajectory.theta0.tolist()} -> "
            f"{self.trajectory.thetaf.tolist()} rad in {self.trajectory.duration:g} s")

    # ------------------------------------------------------------------ parameters
    def _build(self, changed):
        values = {n: changed.get(n, self.get_parameter(n).value)
                  for n in ("theta0", "thetaf", "duration_s")}
        return QuinticTrajectory(list(values["theta0"]), list(values["thetaf"]),
                                 values["duration_s"])

    def _check(self, name, value):
        try:
            traj = self._build({name: value})
        except ValueError as exc:
            return str(exc)
        if traj.theta0.shape != (len(JOINTS),):
            return f"{name}: expected {len(JOINTS)} values (joint1, joint2)"
        return None

    def _rebuild(self, name, value):
        self.trajectory = self._build({name: value})
        self.get_logger().info(f"trajectory changed ({name} = {value})")

    # ------------------------------------------------------------------ output
    def _publish(self, stamp_ns, t):
        ref = self.trajectory.sample(t)
        msg = JointTrajectory()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.joint_names = list(JOINTS)
        msg.points = [JointTrajectoryPoint(
            positions=ref.pos.tolist(), velocities=ref.vel.tolist(),
            accelerations=ref.acc.tolist(), time_from_start=DurationMsg())]
        self.pub.publish(msg)
        self.processed += 1
        self._last_stamp, self._last_msg = stamp_ns, msg
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "t": t, "pos": ref.pos.copy(),
                                 "vel": ref.vel.copy(), "acc": ref.acc.copy()})

    def _on_clock(self, msg):
        try:
            stamp_ns = stamp_to_ns(msg.clock)
        except MessageError as exc:
            self.reject(f"/clock: {exc}")
            return
        if stamp_ns == self._last_stamp:
            self.duplicates += 1
            self.pub.publish(self._last_msg)
            return
        self._publish(stamp_ns, sim_time(stamp_ns, self.period_ns, self.control_period))

    def _on_state(self, msg):
        if self._first is not None:
            return
        try:
            stamp_ns = stamp_to_ns(msg.header.stamp)
        except MessageError as exc:
            self.reject(f"joint_states: {exc}")
            return
        self._first = (stamp_ns, self.steady.now().nanoseconds)
        self.destroy_subscription(self._state_sub)  # only the first state is needed

    def _on_timer(self):
        if self._first is None:
            return
        stamp0, wall0 = self._first
        stamp_ns = stamp0 + (self.steady.now().nanoseconds - wall0)
        self._publish(stamp_ns, stamp_ns * 1e-9)

    def diagnostic_values(self):
        t = math.nan if self._last_stamp is None else self._last_stamp * 1e-9
        return DiagnosticStatus.OK, "running" if self._last_stamp is not None else "waiting", [
            ("last_sample_time_s", t), ("duration_s", self.trajectory.duration)]


def main(args=None):
    """Run the trajectory node (exit 0; 2 on a bad parameter)."""
    return run_node(TrajectoryNode, "trajectory", args)


if __name__ == "__main__":
    sys.exit(main())
