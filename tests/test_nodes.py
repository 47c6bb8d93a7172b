"""The stack nodes one at a time, in-process, with fake inputs (and two as processes)."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from flex_fast_hinf.node import FastControllerNode  # noqa: E402
from flex_msgs_util.msgs import ns_to_stamp, pack_joint_state, stamp_to_ns  # noqa: E402
from flex_msgs_util.stack import (  # noqa: E402
    CLOCK_QOS,
    JOINTS,
    control_qos,
    state_joint_names,
)
from flex_msgs_util.summer_node import TorqueSummerNode  # noqa: E402
from flex_plant_sim.node import PlantNode  # noqa: E402
from flex_slow_nn.node import SlowControllerNode  # noqa: E402
from flex_trajectory.core import QuinticTrajectory  # noqa: E402
from flex_trajectory.node import TrajectoryNode  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def spin_until(executor, predicate, timeout=10.0):
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


@pytest.fixture
def harness(ros_context):
    """An executor on the test context and a plain node for fake inputs/outputs."""
    executor = SingleThreadedExecutor(context=ros_context)
    io = Node("io", context=ros_context)
    executor.add_node(io)
    nodes = [io]

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    yield executor, io, add
    for node in reversed(nodes):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown(timeout_sec=1.0)


def _raw_torque(names, effort, stamp_ns):
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.effort = [float(v) for v in effort]
    return msg


def _state_msg(stamp_ns, theta=(0.1, 0.2), modes=2, reverse=False):
    """A joint_states message at rest at theta (joints in reverse order if asked)."""
    names = state_joint_names(modes)
    pos = np.zeros(len(names))
    pos[0:2] = theta
    pos[2:4] = theta  # rotors aligned: no joint deflection
    vel = np.zeros(len(names))
    vel[0] = 0.05
    if reverse:
        names, pos, vel = names[::-1], pos[::-1], vel[::-1]
    return pack_joint_state(names, pos, vel, np.zeros(len(names)), stamp_ns=stamp_ns)


def _reference_msg(stamp_ns, pos=(0.15, 0.25)):
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = ["joint2", "joint1"]  # by name, not by position
    msg.points = [JointTrajectoryPoint(positions=[pos[1], pos[0]], velocities=[0.0, 0.0],
                                       accelerations=[0.0, 0.0])]
    return msg


def _diag_values(msg):
    status = msg.status[0]
    return status, {kv.key: kv.value for kv in status.values}


# --------------------------------------------------------------------------- plant


def test_plant_rejects_bad_commands_and_never_integrates_them(ros_context, harness):
    executor, io, add = harness
    plant = add(PlantNode(context=ros_context, keep_history=True, parameter_overrides=_params(
        min_state_subscribers=1, wait_for_graph=False, resend_timeout=60.0)))
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    states, diags = [], []
    io.create_subscription(JointState, "joint_states", states.append, control_qos())
    io.create_subscription(ClockMsg, "/clock", lambda m: None, CLOCK_QOS)
    io.create_subscription(DiagnosticArray, "diagnostics", diags.append, 10)
    assert spin_until(executor, lambda: plant.started and states)
    assert stamp_to_ns(states[0].header.stamp) == 0
    assert list(states[0].name) == state_joint_names(2)
    x0 = plant.sim.x.copy()

    bad = [
        _raw_torque(JOINTS, [math.nan, 0.0], 0),                  # non-finite
        _raw_torque(["joint1", "elbow"], [0.1, 0.0], 0),          # unknown / missing name
        _raw_torque(JOINTS, [0.1], 0),                            # wrong length
        _raw_torque([*JOINTS, "joint3"], [0.1, 0.0, 0.0], 0),     # extra joint
        _raw_torque(JOINTS, [0.1, 0.0], 5 * PERIOD_NS),           # answers no state yet
    ]
    for i, msg in enumerate(bad, start=1):
        cmd.publish(msg)
        assert spin_until(executor, lambda i=i: plant.rejected == i), f"bad command {i}"
    spin_for(executor, 0.1)
    assert plant.k == 0 and np.array_equal(plant.sim.x, x0)
    assert len(states) == 1  # nothing stepped, nothing published

    cmd.publish(pack_joint_state(["joint2", "joint1"], effort=[0.0, 0.2], stamp_ns=0))
    assert spin_until(executor, lambda: plant.k == 1 and len(states) == 2)
    assert stamp_to_ns(states[1].header.stamp) == PERIOD_NS
    np.testing.assert_array_equal(plant.history[0]["u_cmd"], [0.2, 0.0])  # by name
    cmd.publish(pack_joint_state(JOINTS, effort=[0.2, 0.0], stamp_ns=0))  # old stamp
    assert spin_until(executor, lambda: plant.stale == 1)
    assert plant.k == 1 and plant.rejected == len(bad)

    plant.publish_diagnostics()
    assert spin_until(executor, lambda: any(
        d.status[0].name.startswith("plant") for d in diags))
    status, values = _diag_values([d for d in diags if d.status[0].name.startswith("plant")][-1])
    assert values["rejected"] == str(len(bad))
    assert values["stale_commands"] == "1"
    assert status.level == DiagnosticStatus.WARN  # rejected messages are worth a warning


def test_plant_watchdog_zeroes_torque_in_realtime(ros_context, harness):
    executor, io, add = harness
    plant = add(PlantNode(context=ros_context, parameter_overrides=_params(
        mode="realtime", min_state_subscribers=1, wait_for_graph=False,
        watchdog_timeout=0.1)))
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    feeding = {"on": True}
    diags = []

    def answer(msg):
        if feeding["on"]:
            cmd.publish(pack_joint_state(JOINTS, effort=[0.05, -0.02],
                                         stamp_ns=stamp_to_ns(msg.header.stamp)))

    io.create_subscription(JointState, "joint_states", answer, control_qos())
    io.create_subscription(DiagnosticArray, "diagnostics", diags.append, 10)
    assert spin_until(executor, lambda: plant.started)
    assert spin_until(executor, lambda: not plant.watchdog_active and plant.k > 5)
    np.testing.assert_array_equal(plant.sim.u_applied, [0.05, -0.02])

    feeding["on"] = False
    assert spin_until(executor, lambda: plant.watchdog_active, timeout=5.0)
    k = plant.k
    assert spin_until(executor, lambda: plant.k > k + 2)
    np.testing.assert_array_equal(plant.sim.u_applied, [0.0, 0.0])
    assert plant.watchdog_trips == 1
    msg = plant.publish_diagnostics()
    status, values = _diag_values(msg)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == "watchdog: torque zeroed"
    assert values["watchdog"] == "torque zeroed"
    assert float(values["latency_p50_ms"]) > 0

    feeding["on"] = True
    assert spin_until(executor, lambda: not plant.watchdog_active, timeout=5.0)
    k = plant.k
    assert spin_until(executor, lambda: plant.k > k + 2)
    np.testing.assert_array_equal(plant.sim.u_applied, [0.05, -0.02])
    assert plant.summary()["late_periods"] >= 0


# --------------------------------------------------------------------------- controllers


def test_slow_controller_dedupes_by_stamp_and_answers_with_the_state_stamp(ros_context,
                                                                            harness):
    executor, io, add = harness
    slow = add(SlowControllerNode(context=ros_context, keep_history=True,
                                  parameter_overrides=_params(controller="computed_torque")))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    ref_pub = io.create_publisher(JointTrajectory, "reference", control_qos())
    out = []
    io.create_subscription(JointState, "slow_torque", out.append, control_qos())
    assert spin_until(executor, lambda: state_pub.get_subscription_count() >= 1
                      and ref_pub.get_subscription_count() >= 1
                      and io.count_publishers("slow_torque") >= 1)

    s = 7 * PERIOD_NS
    ref_pub.publish(_reference_msg(9 * PERIOD_NS))   # another stamp: no answer
    state_pub.publish(_state_msg(s, reverse=True))   # joints found by name
    spin_for(executor, 0.2)
    assert out == []
    ref_pub.publish(_reference_msg(s))
    assert spin_until(executor, lambda: len(out) == 1)
    assert stamp_to_ns(out[0].header.stamp) == s
    assert list(out[0].name) == list(JOINTS)
    assert len(slow.history) == 1

    state_pub.publish(_state_msg(s))  # the plant's resend: cached answer, no second step
    ref_pub.publish(_reference_msg(s))
    assert spin_until(executor, lambda: len(out) == 2)
    spin_for(executor, 0.1)
    assert len(out) == 2 and len(slow.history) == 1 and slow.duplicates == 2
    assert list(out[1].effort) == list(out[0].effort)

    # The same inputs through the core directly give the same torque (dt = control_period).
    from flex_msgs_util.stack import arm_state_from_msg, reference_from_msg
    from flex_plant_sim.params import ArmParams
    from flex_slow_nn.factory import make_slow_controller

    core = make_slow_controller("computed_torque", "tuned", ArmParams())
    u = core.step(arm_state_from_msg(_state_msg(s), 2), reference_from_msg(
        _reference_msg(s), 0.007), 0.001)
    np.testing.assert_array_equal(np.asarray(out[0].effort), u)

    bad = _state_msg(8 * PERIOD_NS)
    bad.position[0] = math.nan
    state_pub.publish(bad)
    assert spin_until(executor, lambda: slow.rejected == 1)
    assert slow.publish_diagnostics().status[0].values


def test_fast_controller_matches_state_and_slow_torque_by_stamp(ros_context, harness):
    executor, io, add = harness
    fast = add(FastControllerNode(context=ros_context, keep_history=True,
                                  parameter_overrides=_params(controller="lqr")))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    slow_pub = io.create_publisher(JointState, "slow_torque", control_qos())
    out = []
    io.create_subscription(JointState, "fast_torque", out.append, control_qos())
    assert spin_until(executor, lambda: state_pub.get_subscription_count() >= 1
                      and slow_pub.get_subscription_count() >= 1
                      and io.count_publishers("fast_torque") >= 1)
    state_pub.publish(_state_msg(5 * PERIOD_NS))
    slow_pub.publish(pack_joint_state(JOINTS, effort=[0.1, 0.0], stamp_ns=4 * PERIOD_NS))
    spin_for(executor, 0.2)
    assert out == []
    slow_pub.publish(pack_joint_state(JOINTS, effort=[0.1, 0.0], stamp_ns=5 * PERIOD_NS))
    assert spin_until(executor, lambda: len(out) == 1)
    assert stamp_to_ns(out[0].header.stamp) == 5 * PERIOD_NS
    assert len(fast.history) == 1
    status, values = _diag_values(fast.publish_diagnostics())
    assert values["controller"] == "lqr" and values["gamma"] == "nan"
    assert status.level == DiagnosticStatus.OK  # a byte, not an int (that serializes junk)


def test_trajectory_samples_each_clock_tick_once(ros_context, harness):
    executor, io, add = harness
    traj = add(TrajectoryNode(context=ros_context, keep_history=True))
    clock = io.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
    out = []
    io.create_subscription(JointTrajectory, "reference", out.append, control_qos())
    assert spin_until(executor, lambda: clock.get_subscription_count() >= 1
                      and io.count_publishers("reference") >= 1)
    for k in (0, 1234, 1234, 2000):  # 1234 twice: the plant's resend
        clock.publish(ClockMsg(clock=ns_to_stamp(k * PERIOD_NS)))
    assert spin_until(executor, lambda: len(out) == 4)
    assert [stamp_to_ns(m.header.stamp) for m in out] == [0, 1234 * PERIOD_NS,
                                                          1234 * PERIOD_NS, 2000 * PERIOD_NS]
    assert len(traj.history) == 3 and traj.duplicates == 1
    want = QuinticTrajectory.paper_scenario().sample(1234 * 0.001)  # t = k * dt exactly
    assert list(out[1].joint_names) == ["joint1", "joint2"]
    assert list(out[1].points[0].positions) == want.pos.tolist()
    assert list(out[1].points[0].accelerations) == want.acc.tolist()


def test_torque_summer_matches_stamps(ros_context, harness):
    executor, io, add = harness
    summer = add(TorqueSummerNode(context=ros_context))
    slow_pub = io.create_publisher(JointState, "slow_torque", control_qos())
    fast_pub = io.create_publisher(JointState, "fast_torque", control_qos())
    out = []
    io.create_subscription(JointState, "torque_cmd", out.append, control_qos())
    assert spin_until(executor, lambda: slow_pub.get_subscription_count() >= 1
                      and fast_pub.get_subscription_count() >= 1
                      and io.count_publishers("torque_cmd") >= 1)
    slow_pub.publish(pack_joint_state(JOINTS, effort=[0.5, -0.25], stamp_ns=3 * PERIOD_NS))
    fast_pub.publish(pack_joint_state(JOINTS, effort=[0.1, 0.1], stamp_ns=4 * PERIOD_NS))
    spin_for(executor, 0.2)
    assert out == []
    fast_pub.publish(pack_joint_state(["joint2", "joint1"], effort=[0.5, 0.125],
                                      stamp_ns=3 * PERIOD_NS))
    assert spin_until(executor, lambda: len(out) == 1)
    assert stamp_to_ns(out[0].header.stamp) == 3 * PERIOD_NS
    assert list(out[0].effort) == [0.625, 0.25]
    fast_pub.publish(_raw_torque(JOINTS, [math.inf, 0.0], 6 * PERIOD_NS))
    assert spin_until(executor, lambda: summer.rejected == 1)
    assert len(out) == 1


# --------------------------------------------------------------------------- processes


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT / "src" / p) for p in ("flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                                         "flex_fast_hinf", "flex_msgs_util")]
        + [env.get("PYTHONPATH", "")])
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def test_bad_arm_params_file_exits_nonzero_with_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "flex_plant_sim.node", "--ros-args", "-p",
         "arm_params_file:=/nonexistent.yaml"],
        capture_output=True, text=True, timeout=60, env=_env(), cwd=tmp_path)
    assert proc.returncode != 0
    text = proc.stdout + proc.stderr
    assert "parameter file '/nonexistent.yaml': no such file" in text
    assert "Traceback" not in text
    errors = [line for line in text.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "[plant]" in errors[0]


def test_node_process_exits_0_on_sigterm(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "flex_msgs_util.summer_node"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env(), cwd=tmp_path)
    try:
        line = ""
        end = time.monotonic() + 60
        while "ready" not in line and time.monotonic() < end:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "node exited before it was ready"
        assert "ready" in line
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        rest = proc.stdout.read()
        assert "Traceback" not in rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
