"""The managed nodes in-process: lifecycle transitions, goals at run time, restarts, lost
states (the hardware path's node-level behaviour, on an executor in this process)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns  # noqa: E402
from flex_msgs_util.names import JOINTS, state_joint_names  # noqa: E402
from flex_msgs_util.qos import control_qos  # noqa: E402
from flex_msgs_util.summer_node import TorqueSummerNode  # noqa: E402
from flex_msgs_util.testing import spin_for, spin_until  # noqa: E402
from flex_trajectory.core import QuinticTrajectory  # noqa: E402
from flex_trajectory.node import TrajectoryNode  # noqa: E402

pytestmark = pytest.mark.ros

PERIOD_NS = 2_000_000
T0_NS = 1_798_000_000_123_456_789  # a driver's wall-clock stamp [ns]


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def _state(stamp_ns, theta=(0.3, -0.2)):
    names = state_joint_names(2)
    pos = np.zeros(len(names))
    pos[0:2] = theta
    pos[2:4] = theta
    return pack_joint_state(names[::-1], pos[::-1], np.zeros(len(names)),
                            np.zeros(len(names)), stamp_ns=stamp_ns)


def _goal(positions, seconds, stamp_ns=0, names=JOINTS):
    msg = JointTrajectory()
    if stamp_ns:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.joint_names = list(names)
    msg.points = [JointTrajectoryPoint(positions=[float(v) for v in positions],
                                       time_from_start=Duration(sec=int(seconds), nanosec=int(
                                           round((seconds - int(seconds)) * 1e9))))]
    return msg


@pytest.fixture
def traj_setup(ros_context, harness):
    executor, io, add = harness
    traj = add(TrajectoryNode(context=ros_context, keep_history=True, parameter_overrides=_params(
        mode="realtime", control_period=PERIOD_NS * 1e-9, **{"source.joint_states": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    goal_pub = io.create_publisher(JointTrajectory, "/trajectory/joint_trajectory", 10)
    out = []
    io.create_subscription(JointTrajectory, "reference", out.append, control_qos())
    assert spin_until(executor, lambda: state_pub.get_subscription_count() >= 1
                      and goal_pub.get_subscription_count() >= 1
                      and io.count_publishers("reference") >= 1)
    return executor, traj, state_pub, goal_pub, out


def _feed(executor, state_pub, out, stamps, theta=(0.3, -0.2)):
    """One state per stamp, each answered before the next (so none is dropped)."""
    for s in stamps:
        n = len(out)
        state_pub.publish(_state(s, theta))
        assert spin_until(executor, lambda n=n: len(out) > n), f"no answer to {s}"


def _row(msg):
    p = msg.points[0]
    return np.array(p.positions), np.array(p.velocities), np.array(p.accelerations)


def test_wall_clock_stamps_start_where_the_arm_is(traj_setup):
    """A driver's wall-clock stamps: the first reference is the measured posture, the
    motion runs on the motion time from that state, never on stamp 0."""
    executor, traj, state_pub, _, out = traj_setup
    stamps = [T0_NS + k * PERIOD_NS for k in range(0, 11)]
    _feed(executor, state_pub, out, stamps)
    pos0, vel0, acc0 = _row(out[0])
    assert pos0.tolist() == [0.3, -0.2] and vel0.tolist() == [0.0, 0.0] == acc0.tolist()
    want = QuinticTrajectory([0.3, -0.2], traj.p("thetaf"), traj.p("duration_s")).sample(
        10 * PERIOD_NS * 1e-9)
    np.testing.assert_allclose(_row(out[-1])[0], want.pos, rtol=0, atol=1e-15)
    assert traj.origin_ns == T0_NS


def test_a_restart_holds_the_measured_posture(traj_setup):
    executor, traj, state_pub, _, out = traj_setup
    _feed(executor, state_pub, out, [T0_NS + k * PERIOD_NS for k in range(0, 500, 50)])
    moved = _row(out[-1])[0]
    assert abs(moved[0] - 0.3) > 1e-4
    _feed(executor, state_pub, out, [T0_NS - 10**9], theta=(0.4, -0.1))  # the clock went back
    assert traj.counts["restarts"] == 1 and traj.origin_ns == T0_NS - 10**9
    pos, vel, _ = _row(out[-1])
    assert pos.tolist() == [0.4, -0.1] and vel.tolist() == [0.0, 0.0]  # holding it
    _feed(executor, state_pub, out, [T0_NS - 10**9 + 400 * PERIOD_NS], theta=(0.4, -0.1))
    assert _row(out[-1])[0].tolist() == [0.4, -0.1]


def test_a_goal_replaces_the_motion_without_a_jump(traj_setup):
    """Mid-motion: position, velocity and acceleration of the reference are continuous
    across the switch; the goal is reached at its time."""
    executor, traj, state_pub, goal_pub, out = traj_setup
    k_switch = 600  # 1.2 s into the paper motion
    _feed(executor, state_pub, out, [T0_NS + k * PERIOD_NS for k in (0, k_switch)])
    goal_pub.publish(_goal([0.8, -0.3], 2.0, names=JOINTS[::-1]))  # by name: reversed
    assert spin_until(executor, lambda: traj.counts["goals_accepted"] == 1)
    before = traj.trajectory.sample(k_switch * PERIOD_NS * 1e-9 - 1e-9)
    after = traj.trajectory.sample(k_switch * PERIOD_NS * 1e-9 + 1e-9)
    for f in ("pos", "vel", "acc"):
        np.testing.assert_allclose(getattr(before, f), getattr(after, f), atol=1e-6)
    t_end = (k_switch * PERIOD_NS) * 1e-9 + 2.0
    _feed(executor, state_pub, out, [T0_NS + int(round(t_end * 1e9)) + PERIOD_NS])
    pos, vel, acc = _row(out[-1])
    np.testing.assert_allclose(pos, [-0.3, 0.8], atol=1e-12)  # reversed names: joint2 first
    assert abs(vel).max() < 1e-12 and abs(acc).max() < 1e-12


@pytest.mark.parametrize("goal, reason", [
    (dict(positions=[0.8, -0.3], seconds=2.0, names=["joint1", "joint3"]), "joint_names"),
    (dict(positions=[0.8, math.nan], seconds=2.0), "not_finite"),
    (dict(positions=[3.5, 0.0], seconds=4.0), "position_limit"),
    (dict(positions=[1.5, 0.0], seconds=0.05), "velocity_limit"),
    (dict(positions=[0.8, -0.3], seconds=0.5, stamp_ns=T0_NS - 10**9), "ends_in_past"),
])
def test_bad_goals_are_refused_with_one_line_and_counted(traj_setup, goal, reason):
    executor, traj, state_pub, goal_pub, out = traj_setup
    _feed(executor, state_pub, out, [T0_NS])
    running = traj.trajectory
    goal_pub.publish(_goal(**goal))
    assert spin_until(executor, lambda: traj.counts["goals_refused"] == 1)
    assert traj.counts[f"goals_refused_{reason}"] == 1 and traj.trajectory is running
    assert traj.last_goal.startswith(f"refused ({reason})")


def test_a_future_stamp_lets_the_motion_go_on_until_then(traj_setup):
    executor, traj, state_pub, goal_pub, out = traj_setup
    _feed(executor, state_pub, out, [T0_NS])
    start = T0_NS + 5 * 10**9  # after the paper motion (4 s): it holds, then moves
    goal_pub.publish(_goal([0.5, 0.1], 1.0, stamp_ns=start))
    assert spin_until(executor, lambda: traj.counts["goals_accepted"] == 1)
    thetaf = np.array(traj.p("thetaf"))
    np.testing.assert_allclose(traj.trajectory.sample(4.9).pos, thetaf, atol=1e-12)
    np.testing.assert_allclose(traj.trajectory.sample(6.0).pos, [0.5, 0.1], atol=1e-12)


def _call(executor, io, srv_type, name, request):
    client = io.create_client(srv_type, name)
    assert spin_until(executor, client.service_is_ready)
    fut = client.call_async(request)
    assert spin_until(executor, fut.done)
    return fut.result()


def test_an_invalid_transition_is_refused_and_the_node_lives_on(ros_context, harness):
    """rclpy#1209: activate from unconfigured would kill the node in Jazzy's rclpy."""
    executor, io, add = harness
    summer = add(TorqueSummerNode(context=ros_context, parameter_overrides=_params(
        autostart=False)))
    res = _call(executor, io, ChangeState, "/torque_summer/change_state",
                ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVATE)))
    assert not res.success
    state = _call(executor, io, GetState, "/torque_summer/get_state", GetState.Request())
    assert state.current_state.label == "unconfigured"
    for tid, label in ((Transition.TRANSITION_CONFIGURE, "inactive"),
                       (Transition.TRANSITION_ACTIVATE, "active"),
                       (Transition.TRANSITION_DEACTIVATE, "inactive"),
                       (Transition.TRANSITION_CLEANUP, "unconfigured")):
        res = _call(executor, io, ChangeState, "/torque_summer/change_state",
                    ChangeState.Request(transition=Transition(id=tid)))
        assert res.success, label
        assert summer.lifecycle_label() == label
    assert not summer._created  # cleanup destroyed what configure made


def test_the_summer_sends_zero_torque_when_deactivated_and_when_states_stop(
        ros_context, harness):
    executor, io, add = harness
    summer = add(TorqueSummerNode(context=ros_context, parameter_overrides=_params(
        mode="realtime", state_timeout=0.05, **{"source.slow_torque": "io",
                                                 "source.fast_torque": "io"})))
    slow = io.create_publisher(JointState, "slow_torque", control_qos())
    fast = io.create_publisher(JointState, "fast_torque", control_qos())
    out = []
    io.create_subscription(JointState, "torque_cmd", out.append, control_qos())
    assert spin_until(executor, lambda: slow.get_subscription_count() >= 1
                      and fast.get_subscription_count() >= 1
                      and io.count_publishers("torque_cmd") >= 1)
    for k in range(3):
        slow.publish(pack_joint_state(JOINTS, effort=[0.2, 0.1], stamp_ns=T0_NS + k))
        fast.publish(pack_joint_state(JOINTS, effort=[0.05, 0.0], stamp_ns=T0_NS + k))
        assert spin_until(executor, lambda k=k: len(out) == k + 1)
    assert list(out[-1].effort) == [0.25, 0.1]
    spin_for(executor, 0.3)  # no input for 0.3 s > state_timeout
    assert len(out) == 4 and list(out[-1].effort) == [0.0, 0.0]
    assert stamp_to_ns(out[-1].header.stamp) == T0_NS + 2 and "state lost" in summer.alarm
    slow.publish(pack_joint_state(JOINTS, effort=[0.2, 0.1], stamp_ns=T0_NS + 10))
    fast.publish(pack_joint_state(JOINTS, effort=[0.05, 0.0], stamp_ns=T0_NS + 10))
    assert spin_until(executor, lambda: len(out) == 5)
    assert list(out[-1].effort) == [0.25, 0.1] and not summer.alarm  # back
    summer.trigger_deactivate()
    assert spin_until(executor, lambda: len(out) == 6)
    assert list(out[-1].effort) == [0.0, 0.0]
