"""The ``trajectory`` node: the quintic reference of :mod:`flex_trajectory.core`, one per state.

It answers each ``joint_states`` with ``reference`` (trajectory_msgs/JointTrajectory,
:mod:`flex_trajectory.interface`) sampled at that state's stamp, in both timing modes: the
plant's state stamp is the time of everything, never the wall clock. A repeated state (the
plant's resend) republishes the same reference. ``joint_states`` arrives and ``reference``
leaves as serialized CDR (:mod:`flex_msgs_util.wire`; the topics stay typed): the state's
stamp and structure are read and checked, its values are not needed here. The sample time
of the stamp ``k * period_ns`` is ``k * control_period``, the offline loop's expression, so
the reference is bit-identical to the offline one.

Parameters ``theta0``, ``thetaf`` [rad] and ``duration_s`` [s] may change at run time (the
trajectory is rebuilt from the next state on; invalid values are refused with the core's
message).
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flex_msgs_util.msgs import MessageError
from flex_msgs_util.names import JOINTS
from flex_msgs_util.node import FlexNode, run_node, source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import control_qos
from flex_msgs_util.wire import JointStateReader

from .core import QuinticTrajectory
from .interface import reference_layout, sample_time

__all__ = ["TrajectoryNode", "main"]

_PAPER = QuinticTrajectory.paper_scenario()


class TrajectoryNode(FlexNode):
    """Reference publisher (see the module docstring)."""

    PARAMS = (
        ParamSpec("theta0", _PAPER.theta0.tolist(), "start link angles", unit="rad",
                  length=len(JOINTS)),
        ParamSpec("thetaf", _PAPER.thetaf.tolist(), "goal link angles", unit="rad",
                  length=len(JOINTS)),
        ParamSpec("duration_s", _PAPER.duration, "motion time t_d", unit="s", lo=1e-6, hi=1e6),
        source_param("joint_states"),
    )

    def __init__(self, node_name="trajectory", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.trajectory = self._build({})
        # The first sample loads the numba kernel from its cache (1.0-1.8 s measured): paid
        # on state 0 it outlasted the plant's resend timeout, and every lockstep run sent
        # and recorded state 0 twice. A fresh copy samples, so the node's state is untouched.
        self.warm_up("the trajectory", lambda: self._build({}).sample(0.0))
        for name in ("theta0", "thetaf", "duration_s"):
            self.on_parameter(name, lambda v, n=name: self._rebuild(n, v),
                              lambda v, n=name: self._check(n, v))
        self.pub = self.create_publisher(JointTrajectory, "reference", control_qos())
        self._layout = reference_layout()
        self._last = (None, None)  # (stamp, serialized message) of the newest answer
        if not self.chained:
            self._state_reader = JointStateReader()  # the stamp and a valid structure
            self.add_input("joint_states", JointState, self._on_state, from_plant=True,
                           raw=True)
        self.get_logger().info(
            f"ready: {self.mode}, {self.trajectory.theta0.tolist()} -> "
            f"{self.trajectory.thetaf.tolist()} rad in {self.trajectory.duration:g} s")

    # ------------------------------------------------------------------ parameters
    def _build(self, changed):
        values = {n: changed.get(n, self.p(n)) for n in ("theta0", "thetaf", "duration_s")}
        return QuinticTrajectory(list(values["theta0"]), list(values["thetaf"]),
                                 values["duration_s"])

    def _check(self, name, value):
        try:
            self._build({name: value})
        except ValueError as exc:
            return str(exc)
        return None

    def _rebuild(self, name, value):
        self.trajectory = self._build({name: value})
        self.get_logger().info(f"trajectory changed ({name} = {value})")

    # ------------------------------------------------------------------ core
    def step(self, stamp_ns: int):
        """The reference at a state stamp (the core call; recorded with keep_history)."""
        ref = self.trajectory.sample(sample_time(stamp_ns, self.period_ns, self.control_period))
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "pos": ref.pos, "vel": ref.vel,
                                 "acc": ref.acc})
        self.last_stamp_ns = stamp_ns
        self.counts["processed"] += 1
        return ref

    def _on_state(self, data):
        try:
            stamp_ns = self._state_reader.read(data)[0]
        except MessageError as exc:
            self.reject(f"joint_states: {exc}")
            return
        if stamp_ns == self._last[0]:
            self.counts["duplicates"] += 1
            self.pub.publish(self._last[1])
            return
        if self._last[0] is not None and stamp_ns < self._last[0]:
            self.count("stale", f"joint_states stamped {stamp_ns} ns is older than "
                       f"{self._last[0]} ns")
            return
        self.emit(stamp_ns, self.step(stamp_ns))

    def emit(self, stamp_ns, ref):
        """Pack (serialized) and publish the reference of one stamp."""
        out = self._layout.encode(stamp_ns, ref.pos, ref.vel, ref.acc)
        self.pub.publish(out)
        self._last = (stamp_ns, out)

    def diagnostic_values(self):
        t = None if self.last_stamp_ns is None else self.last_stamp_ns * 1e-9
        return DiagnosticStatus.OK, "running" if t is not None else "waiting", [
            ("last_sample_time_s", t), ("duration_s", self.trajectory.duration)]


def main(args=None):
    """Run the trajectory node (exit 0; 2 on a bad parameter)."""
    return run_node(TrajectoryNode, "trajectory", args)


if __name__ == "__main__":
    sys.exit(main())
