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

Goals at run time, the JointTrajectoryController way (:mod:`flex_trajectory.goals`): a
``trajectory_msgs/JointTrajectory`` on ``~/joint_trajectory`` (joints by name, one or more
points with ``time_from_start``, velocities and accelerations if given) is planned as
quintic segments from the running reference (no jump in position, velocity or
acceleration) and replaces the running motion at its start: a zero ``header.stamp`` means
now (the newest state), a future one lets the running motion go on until then. A goal that
ends in the past, names unknown joints, holds non-finite values or leaves the limits
(``position_limit``, ``velocity_limit``, checked on the planned reference) is refused with
one log line and counted (``goals_refused``, per reason); the node answers with its
diagnostics at once (``goals_accepted``, ``goals_refused``, ``last_goal``).

Parameters ``thetaf`` [rad] and ``duration_s`` [s] may change at run time: a new paper
goal from the running reference (invalid values are refused with the core's message).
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

from .core import QuinticTrajectory
from .goals import GoalRefused, JointLimits, goal_points, point_goal, replace_goal
from .interface import reference_layout, sample_time
from .piecewise import PiecewiseQuintic

__all__ = ["SCENARIOS", "TrajectoryNode", "main"]

_PAPER = QuinticTrajectory.paper_scenario()
#: What the node does on activation: the paper's motion from the measured posture, or hold.
SCENARIOS = ("paper", "hold")


class TrajectoryNode(ManagedNode):
    """Reference publisher (see the module docstring)."""

    #: ``on_new_trajectory(trajectory)``, called before an accepted goal replaces the
    #: running trajectory (the chained deployment's loop takes its program); it may raise
    #: ValueError to refuse it.
    on_new_trajectory = None

    PARAMS = (
        ParamSpec("thetaf", _PAPER.thetaf.tolist(), "goal link angles of the paper scenario",
                  unit="rad", length=len(JOINTS)),
        ParamSpec("duration_s", _PAPER.duration, "motion time t_d of the paper scenario",
                  unit="s", lo=1e-6, hi=1e6),
        ParamSpec("scenario", "paper", "on activation: the paper's motion to thetaf from the "
                  "measured posture, or hold the measured posture until a goal arrives",
                  choices=SCENARIOS, read_only=True),
        ParamSpec("position_limit", math.pi, "goals: |θd| limit of the planned reference "
                  "(the arm's joint range)", unit="rad", lo=1e-6, hi=100.0, read_only=True),
        ParamSpec("velocity_limit", 10.0, "goals: |θ̇d| limit of the planned reference",
                  unit="rad/s", lo=1e-6, hi=1e4, read_only=True),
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
        self.warm_up("the trajectory", self._warm)
        self.pub = self.create_publisher(JointTrajectory, "reference", control_qos())
        self._layout = reference_layout()
        self._last = (None, None)  # (stamp, serialized message) of the newest answer
        self.limits = JointLimits.symmetric(len(JOINTS), self.p("position_limit"),
                                            self.p("velocity_limit"))
        self.last_goal = ""
        self.create_subscription(JointTrajectory, "~/joint_trajectory", self._on_goal, 10)
        if not self.chained:
            self._state_reader = JointStateReader([("position", JOINTS)])
            self.add_input("joint_states", JointState, self._on_state, from_plant=True,
                           raw=True)
        self.get_logger().info(
            f"ready: {self.mode}, scenario {self.p('scenario')}: from the measured posture "
            f"to {self.p('thetaf')} rad in {self.p('duration_s'):g} s")

    def _warm(self):
        """Plan and sample a paper goal once (loads every kernel the node calls)."""
        hold = PiecewiseQuintic.hold([0.0] * len(JOINTS))
        replace_goal(hold, 0.0, point_goal([0.1] * len(JOINTS), 1.0)).sample(0.5)
        QuinticTrajectory([0.0] * len(JOINTS), [0.1] * len(JOINTS), 1.0).sample(0.5)

    def cleanup_hook(self):
        self.trajectory = None

    def activate(self):
        self._pending_start = True  # the next state is the start: hold where the arm is

    # ------------------------------------------------------------------ parameters
    def _check(self, name, value):
        values = {n: self.p(n) for n in ("thetaf", "duration_s")}
        values[name] = value
        try:
            QuinticTrajectory([0.0] * len(JOINTS), list(values["thetaf"]),
                              values["duration_s"])
        except ValueError as exc:
            return str(exc)
        return None

    def _retarget(self, name, value):
        """A new paper goal from the running reference (the next state is "now")."""
        if self.trajectory is None:
            return  # not started: the motion starts from the measured posture with it
        thetaf = value if name == "thetaf" else self.p("thetaf")
        duration = value if name == "duration_s" else self.p("duration_s")
        self.accept_goal(point_goal(list(thetaf), float(duration)), 0.0,
                         f"{name} = {value}")

    # ------------------------------------------------------------------ core
    def begin(self, stamp_ns: int, theta, hold: bool = False) -> None:
        """Start at ``stamp_ns`` from the measured link angles ``theta`` [rad]: hold them,
        and with ``scenario: paper`` (and not ``hold``) run the paper's motion from them."""
        theta = np.array(theta, dtype=float)
        self.origin_ns, self.theta_start = int(stamp_ns), theta
        self._pending_start = False
        self.trajectory = PiecewiseQuintic.hold(theta)
        what = "holding"
        if not hold and self.p("scenario") == "paper":
            goal = point_goal(list(self.p("thetaf")), float(self.p("duration_s")))
            self.trajectory = replace_goal(self.trajectory, 0.0, goal)
            what = f"to {list(self.p('thetaf'))} rad in {self.p('duration_s'):g} s"
        self.get_logger().info(f"motion from {np.round(theta, 6).tolist()} rad at stamp "
                               f"{stamp_ns} ns: {what}")

    def accept_goal(self, points, start_in: float, what: str) -> bool:
        """Replace the running motion with a goal (see the module docstring); False and a
        counted, logged refusal when it is refused."""
        tau_now = self.motion_time(self._last[0])
        try:
            new = replace_goal(self.trajectory, tau_now, points, start_in=start_in,
                               limits=self.limits)
            if self.on_new_trajectory is not None:  # a loop that samples a program
                self.on_new_trajectory(new)
        except GoalRefused as exc:
            return self.refuse_goal(exc.reason, f"{what}: {exc}")
        except ValueError as exc:  # the loop cannot take it (e.g. its program's size)
            return self.refuse_goal("loop", f"{what}: {exc}")
        self.trajectory = new
        self.counts["goals_accepted"] += 1
        end = self.trajectory.end
        goal = np.round(self.trajectory.sample(end).pos, 6).tolist()
        self.last_goal = f"accepted: {what}, to {goal} rad at motion time {end:.3f} s"
        self.get_logger().info(f"goal {self.last_goal}")
        self.publish_diagnostics()
        return True

    def refuse_goal(self, reason: str, text: str) -> bool:
        self.counts["goals_refused"] += 1
        self.counts[f"goals_refused_{reason}"] += 1
        self.last_goal = f"refused ({reason}): {text}"
        self.get_logger().warning(f"goal {self.last_goal}")
        self.publish_diagnostics()
        return False

    def _on_goal(self, msg):
        """A goal on ``~/joint_trajectory`` (typed: goals are rare)."""
        from flex_msgs_util.msgs import stamp_to_ns

        if not self.active or self.trajectory is None or self._last[0] is None:
            self.refuse_goal("not_running", "joint_trajectory: no motion is running yet "
                             "(the node answers goals once active and a state arrived)")
            return
        try:
            stamp = stamp_to_ns(msg.header.stamp)
            points = goal_points(
                list(msg.joint_names),
                [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points],
                [list(p.positions) for p in msg.points],
                [list(p.velocities) for p in msg.points],
                [list(p.accelerations) for p in msg.points])
        except GoalRefused as exc:
            self.refuse_goal(exc.reason, f"joint_trajectory: {exc}")
            return
        except (ValueError, MessageError) as exc:
            self.refuse_goal("malformed", f"joint_trajectory: {exc}")
            return
        start_in = 0.0 if stamp == 0 else (stamp - self._last[0]) * 1e-9
        self.accept_goal(points, start_in, f"joint_trajectory of {len(msg.points)} "
                         f"point(s), stamp {'now' if stamp == 0 else stamp}")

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
        end = math.nan if self.trajectory is None else self.trajectory.end
        return DiagnosticStatus.OK, "running" if started else "waiting", [
            ("motion_time_s", tau), ("origin_ns", self.origin_ns), ("motion_end_s", end),
            ("goals_accepted", self.counts["goals_accepted"]),
            ("goals_refused", self.counts["goals_refused"]), ("last_goal", self.last_goal),
            ("restarts", self.counts["restarts"])]


def main(args=None):
    """Run the trajectory node (exit 0; 2 on a bad parameter)."""
    return run_node(TrajectoryNode, "trajectory", args)


if __name__ == "__main__":
    sys.exit(main())
