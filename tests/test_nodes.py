"""The stack nodes one at a time, in-process, with fake inputs (and some as processes)."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from flex_fast_hinf.node import FastControllerNode  # noqa: E402
from flex_msgs_util.msgs import ns_to_stamp, pack_joint_state, stamp_to_ns  # noqa: E402
from flex_msgs_util.names import JOINTS, state_joint_names  # noqa: E402
from flex_msgs_util.qos import control_qos  # noqa: E402
from flex_msgs_util.summer_node import TorqueSummerNode  # noqa: E402
from flex_msgs_util.testing import spin_for, spin_until  # noqa: E402
from flex_plant_sim.node import PlantNode  # noqa: E402
from flex_slow_nn.node import SlowControllerNode  # noqa: E402
from flex_trajectory.core import QuinticTrajectory  # noqa: E402
from flex_trajectory.node import TrajectoryNode  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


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


def _values(status):
    return {kv.key: kv.value for kv in status.values}


def _plant(ros_context, add, **kw):
    defaults = dict(min_state_subscribers=1, wait_for_graph=False, resend_timeout=60.0,
                    stall_timeout=0.0, executor="single")
    defaults.update(kw)
    defaults.setdefault("source.torque_cmd", "io")
    return add(PlantNode(context=ros_context, keep_history=True,
                         parameter_overrides=_params(**defaults)))


# --------------------------------------------------------------------------- plant


def test_plant_rejects_bad_commands_and_never_integrates_them(ros_context, harness):
    executor, io, add = harness
    plant = _plant(ros_context, add)
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    states = []
    io.create_subscription(JointState, "joint_states", states.append, control_qos())
    assert spin_until(executor, lambda: plant.loop.running and states
                      and plant.cmd_sub.get_publisher_count() >= 1)
    assert stamp_to_ns(states[0].header.stamp) == 0
    assert list(states[0].name) == state_joint_names(2)
    x0 = plant.sim.x.copy()
    bad = [
        _raw_torque(JOINTS, [math.nan, 0.0], 0),                  # non-finite
        _raw_torque(["joint1", "elbow"], [0.1, 0.0], 0),          # unknown / missing name
        _raw_torque(JOINTS, [0.1], 0),                            # wrong length
        _raw_torque([*JOINTS, "joint3"], [0.1, 0.0, 0.0], 0),     # extra joint
    ]
    for i, msg in enumerate(bad, start=1):
        cmd.publish(msg)
        assert spin_until(executor, lambda i=i: plant.rejected == i), f"bad command {i}"
    cmd.publish(pack_joint_state(JOINTS, effort=[0.1, 0.0], stamp_ns=5 * PERIOD_NS))
    assert spin_until(executor, lambda: plant.counts["future"] == 1)  # answers no state yet
    spin_for(executor, 0.1)
    assert plant.loop.k == 0 and np.array_equal(plant.sim.x, x0)
    assert len(states) == 1  # nothing stepped, nothing published

    cmd.publish(pack_joint_state(["joint2", "joint1"], effort=[0.0, 0.04], stamp_ns=0))
    assert spin_until(executor, lambda: plant.loop.k == 1 and len(states) == 2)
    assert stamp_to_ns(states[1].header.stamp) == PERIOD_NS
    rotor = [list(states[1].name).index(f"{j}_rotor") for j in JOINTS]
    np.testing.assert_allclose([states[1].effort[i] for i in rotor], [0.04, 0.0])  # by name
    cmd.publish(pack_joint_state(JOINTS, effort=[0.2, 0.0], stamp_ns=0))  # old stamp
    assert spin_until(executor, lambda: plant.counts["stale"] == 1)
    assert plant.loop.k == 1 and plant.rejected == len(bad)

    status = plant.publish_diagnostics().status[0]
    values = _values(status)
    assert values["rejected"] == str(len(bad)) and values["stale"] == "1"
    assert status.level == DiagnosticStatus.WARN  # rejected messages are worth a warning


def test_plant_refuses_commands_from_a_stranger(ros_context, harness):
    """Command authority: only the configured summer may drive the arm (by node name via
    the graph); a stranger's command is refused, counted and never integrated."""
    executor, io, add = harness
    plant = _plant(ros_context, add, **{"source.torque_cmd": "torque_summer"})
    summer = add(Node("torque_summer", context=ros_context))
    stranger = add(Node("intruder", context=ros_context))
    ok = summer.create_publisher(JointState, "torque_cmd", control_qos())
    states = []
    io.create_subscription(JointState, "joint_states", states.append, control_qos())
    assert spin_until(executor, lambda: plant.loop.running and states
                      and plant.cmd_sub.get_publisher_count() >= 1)
    ok.publish(pack_joint_state(JOINTS, effort=[0.01, 0.0], stamp_ns=0))
    assert spin_until(executor, lambda: plant.loop.k == 1)
    bad = stranger.create_publisher(JointState, "torque_cmd", control_qos())
    assert spin_until(executor, lambda: plant.cmd_sub.get_publisher_count() >= 2)
    for _ in range(5):
        bad.publish(pack_joint_state(JOINTS, effort=[0.03, 0.0], stamp_ns=PERIOD_NS))
        ok.publish(pack_joint_state(JOINTS, effort=[0.01, 0.0], stamp_ns=PERIOD_NS))
        spin_for(executor, 0.05)
    assert spin_until(executor, lambda: plant.counts["refused"] >= 10)
    assert plant.loop.k == 1  # while a stranger publishes nothing on the topic is taken
    guard = plant._source_guards["torque_cmd"]
    assert "/intruder" in guard.reason
    stranger.destroy_publisher(bad)
    assert spin_until(executor, lambda: plant.cmd_sub.get_publisher_count() == 1)
    spin_for(executor, guard.REFRESH_S + 0.1)
    ok.publish(pack_joint_state(JOINTS, effort=[0.02, 0.0], stamp_ns=PERIOD_NS))
    assert spin_until(executor, lambda: plant.loop.k == 2 and len(states) == 3)  # again
    rotor = [list(states[-1].name).index(f"{j}_rotor") for j in JOINTS]
    assert [states[-1].effort[i] for i in rotor] == [0.02, 0.0]


def test_plant_counts_every_bad_command_on_arrival_in_realtime(ros_context, harness):
    """A burst of malformed commands in realtime: every one is counted (the plant's command
    input keeps every arrival, it does not drop all but the newest)."""
    executor, io, add = harness
    plant = _plant(ros_context, add, mode="realtime")
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    io.create_subscription(JointState, "joint_states", lambda m: None, control_qos())
    assert spin_until(executor, lambda: plant.loop.running
                      and plant.cmd_sub.get_publisher_count() >= 1)
    for _ in range(9):
        for _ in range(10):  # ten at once: more than one period's worth
            cmd.publish(_raw_torque(JOINTS, [math.nan, 0.0], 0))
        spin_for(executor, 0.05)
    spin_until(executor, lambda: plant.rejected == 90)
    spin_for(executor, 0.2)
    assert plant.rejected == 90, plant.rejected


def test_no_node_asks_for_deadline_events(ros_context):
    """The EventsExecutor of rclpy 7.1.6 can deadlock on a deadline QoS event
    (rmw_fastrtps#890): no stack endpoint sets a deadline (misses are counted from the gaps
    between stamps instead)."""
    from flex_bringup.config import node_classes
    from flex_msgs_util.names import ESTIMATOR

    sensors = str(Path(__file__).resolve().parents[1] / "src" / "flex_plant_sim" / "config"
                  / "sensors_quanser_2dsfl.yaml")
    for name, cls in node_classes().items():
        if name == "recorder":
            continue
        extra = {"sensors_file": sensors} if name == ESTIMATOR else {}
        node = cls(context=ros_context, parameter_overrides=_params(mode="realtime", **extra))
        try:
            for ep in list(node.publishers) + list(node.subscriptions):
                assert ep.qos_profile.deadline.nanoseconds in (0, 2**63 - 1), (name, ep)
        finally:
            node.destroy_node()


def test_a_destroyed_managed_node_leaves_the_graph(ros_context):
    """rclpy 7.1.6's LifecycleNode keeps its state machine, and with it the rcl node, after
    destroy_node: the node stayed in the graph until the context shut down, and a later run
    on the domain was refused. ManagedNode destroys the state machine too."""
    probe = rclpy.create_node("graph_probe", context=ros_context)
    try:
        node = TrajectoryNode("traj_to_destroy", context=ros_context)
        deadline = time.monotonic() + 5.0
        while "traj_to_destroy" not in probe.get_node_names() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "traj_to_destroy" in probe.get_node_names()
        node.destroy_node()
        deadline = time.monotonic() + 5.0
        while "traj_to_destroy" in probe.get_node_names() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "traj_to_destroy" not in probe.get_node_names()
    finally:
        probe.destroy_node()


def test_refused_realtime_settings_give_one_clear_line():
    from flex_msgs_util.node import apply_realtime

    lines = []

    class Logger:
        def warning(self, text):
            lines.append(text)

    text = apply_realtime(0, 4095, Logger())  # a CPU this machine does not have
    assert "cannot pin to CPU 4095" in text and len(lines) == 1
    assert lines[0].startswith("real-time settings refused:")


_WHOLE_PROCESS_PROBE = """
import json, os, sys, threading
from flex_msgs_util.node import apply_realtime
stop = threading.Event()
before = [threading.Thread(target=stop.wait) for _ in range(2)]
for t in before:
    t.start()
text = apply_realtime(1, 0, whole_process=sys.argv[1] == "1")
later = threading.Thread(target=stop.wait)
later.start()
tids = [int(t) for t in os.listdir("/proc/self/task")]
policy = {t: os.sched_getscheduler(t) for t in tids}
cpus = {t: sorted(os.sched_getaffinity(t)) for t in tids}
stop.set()
print(json.dumps({"refused": text, "main": os.sched_getscheduler(0), "fifo": os.SCHED_FIFO,
                  "before": [policy[t.native_id] for t in before],
                  "later": policy[later.native_id],
                  "cpus_before": [cpus[t.native_id] for t in before],
                  "cpus_main": sorted(os.sched_getaffinity(0)), "ncpu": os.cpu_count()}))
"""


@pytest.mark.parametrize("whole", [True, False])
def test_realtime_settings_of_a_whole_process_reach_its_running_threads(whole):
    """A node's process of its own puts every thread under SCHED_FIFO and on its CPU (the
    DDS threads the executor waits for): threads already running get it, threads started
    later inherit it; the calling thread alone (the chained loop) leaves the others as they
    are."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _WHOLE_PROCESS_PROBE, "1" if whole else "0"],
                         capture_output=True, text=True, timeout=60, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if got["refused"]:
        pytest.skip(f"SCHED_FIFO refused here: {got['refused']}")
    fifo = got["fifo"]
    assert got["main"] == fifo and got["later"] == fifo
    assert got["cpus_main"] == [0]  # and pinned to CPU 0, as asked
    if whole:
        assert got["before"] == [fifo, fifo]
        assert got["cpus_before"] == [[0], [0]]
    else:
        assert fifo not in got["before"]
        if got["ncpu"] > 1:
            assert all(len(c) > 1 for c in got["cpus_before"])


def test_plant_parameters_that_must_not_change_are_read_only(ros_context, harness):
    executor, io, add = harness
    plant = _plant(ros_context, add)
    for name, value in (("watchdog_timeout", 60.0), ("mode", "realtime"),
                        ("source.torque_cmd", ""), ("duration", 1.0)):
        result = plant.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and "read-only" in result.reason.lower(), name
    assert plant.p("watchdog_timeout") == 0.1


def test_plant_watchdog_zeroes_torque_in_realtime(ros_context, harness):
    executor, io, add = harness
    plant = _plant(ros_context, add, mode="realtime", watchdog_timeout=0.1)
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    feeding = {"on": True}

    def answer(msg):
        if feeding["on"]:
            cmd.publish(pack_joint_state(JOINTS, effort=[0.05, -0.02],
                                         stamp_ns=stamp_to_ns(msg.header.stamp)))

    io.create_subscription(JointState, "joint_states", answer, control_qos())
    assert spin_until(executor, lambda: plant.loop.running)
    assert spin_until(executor, lambda: not plant.loop.watchdog_active and plant.loop.k > 5)
    assert spin_until(executor, lambda: np.allclose(plant.loop.u_applied, [0.05, -0.02]))
    feeding["on"] = False
    t_off = time.monotonic()
    assert spin_until(executor, lambda: plant.loop.watchdog_active, timeout=5.0)
    k = plant.loop.k
    assert spin_until(executor, lambda: plant.loop.k > k + 2)
    np.testing.assert_array_equal(plant.loop.u_applied, [0.0, 0.0])
    print(f"watchdog zeroed the torque {time.monotonic() - t_off:.3f} s after the last "
          "command (timeout 0.1 s)")
    assert plant.loop.counts["watchdog_trips"] == 1
    status = plant.publish_diagnostics().status[0]
    assert status.level == DiagnosticStatus.WARN and status.message == "watchdog: torque zeroed"
    feeding["on"] = True
    assert spin_until(executor, lambda: not plant.loop.watchdog_active, timeout=5.0)
    assert spin_until(executor, lambda: np.allclose(plant.loop.u_applied, [0.05, -0.02]))


def test_plant_ends_the_run_on_a_fault_reported_in_diagnostics(ros_context, harness):
    executor, io, add = harness
    plant = _plant(ros_context, add, min_state_subscribers=0)
    io.create_publisher(JointState, "torque_cmd", control_qos())  # the handshake wants one
    slow = add(Node("slow_controller", context=ros_context))
    diag = slow.create_publisher(DiagnosticArray, "diagnostics", 10)
    assert spin_until(executor, lambda: plant.loop.running)
    assert spin_until(executor, lambda: diag.get_subscription_count() >= 1)
    diag.publish(DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.ERROR, name="slow_controller",
        message="fault: tracking error joint1 = 0.7 rad beyond ±0.5 rad")]))
    assert spin_until(executor, lambda: plant.loop.ended)
    assert plant.loop.status == "diverged" and "tracking error" in plant.loop.cause
    assert plant.exit_code == 3


# --------------------------------------------------------------------------- controllers


def test_slow_controller_pairs_by_stamp_dedupes_and_faults_on_the_envelope(ros_context,
                                                                         harness):
    executor, io, add = harness
    slow = add(SlowControllerNode(context=ros_context, keep_history=True, parameter_overrides=
                                  _params(controller="computed_torque", tracking_error_max=0.5,
                                          **{"source.joint_states": "io",
                                             "source.reference": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    ref_pub = io.create_publisher(JointTrajectory, "reference", control_qos())
    out, diags = [], []
    io.create_subscription(JointState, "slow_torque", out.append, control_qos())
    io.create_subscription(DiagnosticArray, "diagnostics", diags.append, 10)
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
    assert stamp_to_ns(out[0].header.stamp) == s and list(out[0].name) == list(JOINTS)
    state_pub.publish(_state_msg(s))  # the plant's resend: cached answer, no second step
    ref_pub.publish(_reference_msg(s))
    assert spin_until(executor, lambda: len(out) == 2)
    spin_for(executor, 0.1)
    assert len(out) == 2 and len(slow.history) == 1 and slow.counts["duplicates"] == 2
    assert list(out[1].effort) == list(out[0].effort)

    # The same inputs through the core directly give the same torque (dt = control_period).
    from flex_plant_sim.interface import arm_state_from_msg
    from flex_plant_sim.params import ArmParams
    from flex_slow_nn.factory import make_slow_controller
    from flex_trajectory.interface import reference_from_msg

    core = make_slow_controller("computed_torque", "tuned", ArmParams())
    u = core.step(arm_state_from_msg(_state_msg(s), 2), reference_from_msg(
        _reference_msg(s), 0.007), 0.001)
    np.testing.assert_array_equal(np.asarray(out[0].effort), u)

    bad = _state_msg(8 * PERIOD_NS)
    bad.position[0] = math.nan
    state_pub.publish(bad)
    assert spin_until(executor, lambda: slow.rejected == 1)

    # A tracking error beyond the envelope: diagnostics ERROR at once, and no answer.
    s2 = 10 * PERIOD_NS
    state_pub.publish(_state_msg(s2))
    ref_pub.publish(_reference_msg(s2, pos=(0.9, 0.25)))  # e1 = 0.8 rad
    assert spin_until(executor, lambda: any(
        d.status[0].name == "slow_controller" and d.status[0].level == DiagnosticStatus.ERROR
        for d in diags))
    spin_for(executor, 0.1)
    assert len(out) == 2 and "tracking error joint1" in slow.fault


def test_warm_up_runs_the_kernels_on_a_copy_and_leaves_the_controllers_as_built(ros_context,
                                                                               caplog):
    """The nodes step a copy of their controller at start-up (the first kernel call costs
    up to 1 s); the controller itself must then answer exactly as a freshly built one."""
    from flex_fast_hinf.core import make_fast_controller
    from flex_plant_sim.params import ArmParams
    from flex_plant_sim.types import ArmState
    from flex_slow_nn.factory import SensorView, make_slow_controller
    from flex_trajectory.core import Reference

    # the tuned set: its NN adapts at rest too, so a state left behind would show
    slow = SlowControllerNode(context=ros_context, parameter_overrides=_params(gains="tuned"))
    fast = FastControllerNode(context=ros_context, parameter_overrides=_params(gains="tuned"))
    try:
        x = np.zeros(16)
        x[2] = 2e-3
        state = ArmState.from_vector(x, 2)
        ref = Reference(0.0, np.array([0.1, 0.05]), np.zeros(2), np.zeros(2))
        fresh_slow = make_slow_controller("nn", "tuned", ArmParams())
        fresh_slow.reset()
        fresh_fast = make_fast_controller("hinf", "tuned", ArmParams())
        fresh_fast.reset()
        for _ in range(3):  # the NN adapts: a state left behind by the warm-up would show
            u_node = slow.controller.step(SensorView(state), ref, 1e-3)
            u_fresh = fresh_slow.step(SensorView(state), ref, 1e-3)
            np.testing.assert_array_equal(u_node, u_fresh)
            np.testing.assert_array_equal(fast.controller.step(state, u_node, 1e-3),
                                          fresh_fast.step(state, u_fresh, 1e-3))
        assert not np.array_equal(u_node, make_slow_controller("nn", "tuned", ArmParams())
                                  .step(SensorView(state), ref, 1e-3))  # state matters
    finally:
        slow.destroy_node()
        fast.destroy_node()


def test_fast_controller_matches_state_and_slow_torque_by_stamp(ros_context, harness):
    executor, io, add = harness
    fast = add(FastControllerNode(context=ros_context, keep_history=True, parameter_overrides=
                                  _params(controller="lqr", **{"source.joint_states": "io",
                                                               "source.slow_torque": "io"})))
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
    status = fast.publish_diagnostics().status[0]
    assert _values(status)["controller"] == "lqr" and _values(status)["gamma"] == "nan"
    assert status.level == DiagnosticStatus.OK  # a byte, not an int (that serializes junk)


def test_trajectory_node_loads_its_kernel_at_start_up_not_on_state_0():
    """The trajectory's first sample loads its numba kernel from the on-disk cache (1.0-1.8 s
    measured in a fresh process); paid on state 0, it delayed the answer past the plant's
    0.5 s resend timeout, so every lockstep run published and recorded state 0 twice. The
    node pays it in ``setup`` (``warm_up``). A fresh process: in this one another test may
    have loaded the kernel already."""
    from flex_trajectory import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed: no kernel to load")
    code = textwrap.dedent("""
        import rclpy, rclpy.context
        from flex_trajectory import kernels
        from flex_trajectory.node import TrajectoryNode
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx)
        try:
            before = len(kernels.quintic_into.signatures)
            node = TrajectoryNode(context=ctx, keep_history=True)
            after = len(kernels.quintic_into.signatures)
            print(before, after, node.counts["processed"], len(node.history),
                  node.last_stamp_ns)
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    """)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    # no kernel before the node, one after it, and the warm-up left no trace in the node
    assert res.stdout.split() == ["0", "1", "0", "0", "None"], res.stdout + res.stderr[-2000:]


def test_trajectory_answers_each_state_at_its_stamp(ros_context, harness):
    """State-driven: one reference per state, sampled at the state's stamp (never the wall
    clock) from the motion's origin, the first state; the motion starts at the measured
    posture; the plant's resend republishes the same reference."""
    executor, io, add = harness
    traj = add(TrajectoryNode(context=ros_context, keep_history=True,
                              parameter_overrides=_params(**{"source.joint_states": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    out = []
    io.create_subscription(JointTrajectory, "reference", out.append, control_qos())
    assert spin_until(executor, lambda: state_pub.get_subscription_count() >= 1
                      and io.count_publishers("reference") >= 1)
    for k in (0, 1234, 1234, 2000):  # 1234 twice: the plant's resend
        state_pub.publish(_state_msg(k * PERIOD_NS))
        spin_for(executor, 0.3 if k == 1234 else 0.05)  # wall time passes: no effect
    assert spin_until(executor, lambda: len(out) == 4)
    assert [stamp_to_ns(m.header.stamp) for m in out] == [0, 1234 * PERIOD_NS,
                                                          1234 * PERIOD_NS, 2000 * PERIOD_NS]
    assert len(traj.history) == 3 and traj.counts["duplicates"] == 1
    theta0 = [0.1, 0.2]  # _state_msg's posture: the first reference is exactly it
    assert list(out[0].points[0].positions) == theta0
    paper = QuinticTrajectory.paper_scenario()
    want = QuinticTrajectory(theta0, paper.thetaf, paper.duration).sample(1234 * 0.001)
    assert list(out[1].joint_names) == ["joint1", "joint2"]
    assert list(out[1].points[0].positions) == want.pos.tolist()
    assert list(out[1].points[0].accelerations) == want.acc.tolist()


def test_torque_summer_matches_stamps(ros_context, harness):
    executor, io, add = harness
    summer = add(TorqueSummerNode(context=ros_context, parameter_overrides=_params(
        **{"source.slow_torque": "io", "source.fast_torque": "io"})))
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


def test_a_bad_parameter_value_is_refused_with_its_name(ros_context):
    with pytest.raises(ValueError, match=r"parameter 'mode' of node 'trajectory': expected "
                                         r"one of 'lockstep', 'realtime'; got 'fast'"):
        TrajectoryNode(context=ros_context, parameter_overrides=_params(mode="fast"))
    node = TrajectoryNode(context=ros_context, parameter_overrides=_params(duration_s=3))
    try:  # an integer where a double is declared is accepted (YAML writes 3 for 3.0)
        assert node.p("duration_s") == 3.0
        node.begin(0, [0.0, 0.0])
        assert node.trajectory.end == 3.0
        r = node.set_parameters([Parameter("thetaf", value=[0.0])])[0]
        assert not r.successful and "thetaf" in r.reason
    finally:
        node.destroy_node()


# --------------------------------------------------------------------------- processes


def _env():
    env = dict(os.environ)
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def test_bad_arm_params_file_exits_2_with_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "flex_plant_sim.node", "--ros-args", "-p",
         "arm_params_file:=/nonexistent.yaml"],
        capture_output=True, text=True, timeout=60, env=_env(), cwd=tmp_path)
    assert proc.returncode == 2
    text = proc.stdout + proc.stderr
    assert "parameter file '/nonexistent.yaml': no such file" in text
    assert "Traceback" not in text
    errors = [line for line in text.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "[plant]" in errors[0]


def test_bad_parameter_file_value_exits_2_with_one_line(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**/torque_summer:\n  ros__parameters:\n    torque_limit: -3.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "flex_msgs_util.summer_node", "--ros-args", "--params-file",
         str(f)], capture_output=True, text=True, timeout=60, env=_env(), cwd=tmp_path)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2 and "Traceback" not in text
    assert "parameter 'torque_limit'" in text and "-3" in text


#: Every executable whose main starts rclpy from ``--ros-args`` (setup.py entry points).
ROS_EXECUTABLES = ["plant", "trajectory", "slow_controller", "fast_controller", "torque_summer",
                   "recorder", "foxglove_bridge", "composed_stack", "chained_stack"]


def _run_with_ros_args(exe, *ros_args, cwd):
    path = Path(sys.executable).parent / exe
    if not path.exists():
        pytest.skip(f"{path} not installed")
    return subprocess.run([str(path), "--ros-args", *ros_args], capture_output=True,
                          text=True, timeout=120, env=_env(), cwd=cwd)


def _assert_one_error_line(proc, exe, *needles):
    """Exit code 2 and one line: an ERROR of the executable's logger naming the problem."""
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2, text
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    assert "[ERROR]" in lines[0] and f"[{exe}]" in lines[0], text
    for needle in needles:
        assert needle in lines[0], (needle, text)


@pytest.mark.parametrize("exe", ROS_EXECUTABLES)
def test_a_malformed_override_is_one_line_and_exit_2(exe, tmp_path):
    proc = _run_with_ros_args(exe, "-p", "duration:=", cwd=tmp_path)
    _assert_one_error_line(proc, exe, "'-p duration:='", "expected -p name:=value")


MALFORMED_ROS_ARGS = {
    "unknown flag": (["--bogus", "-x"], ["unknown", "--bogus -x"]),
    "-p without a rule": (["-p"], ["-p", "expected -p name:=value"]),
    "--param without :=": (["--param", "duration"], ["'--param duration'", "name:=value"]),
    "a YAML value cut short": (["-p", "theta0:=[1,"], ["'-p theta0:=[1,'"]),
    "--params-file without a path": (["--params-file"], ["--params-file", "expected"]),
    "missing params file": (["--params-file", "{tmp}/missing.yaml"],
                            ["{tmp}/missing.yaml", "no such file"]),
    "malformed params file": (["--params-file", "{tmp}/bad.yaml"],
                              ["{tmp}/bad.yaml", "line 1", "expected"]),
    "a remap without :=": (["-r", "joint_states"], ["'-r joint_states'", "expected -r"]),
    "an unknown log level": (["--log-level", "loud"], ["'--log-level loud'", "debug"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED_ROS_ARGS))
def test_malformed_ros_args_are_one_line_and_exit_2(case, tmp_path):
    (tmp_path / "bad.yaml").write_text("plant: [\n")
    args, needles = MALFORMED_ROS_ARGS[case]
    fill = lambda s: s.replace("{tmp}", str(tmp_path))  # noqa: E731
    proc = _run_with_ros_args("plant", *map(fill, args), cwd=tmp_path)
    _assert_one_error_line(proc, "plant", *map(fill, needles))


@pytest.mark.parametrize("exe", ["plant", "trajectory", "slow_controller", "fast_controller",
                                 "torque_summer", "recorder"])
def test_node_executables_print_help_and_exit(exe):
    path = Path(sys.executable).parent / exe
    if not path.exists():
        pytest.skip(f"{path} not installed")
    proc = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout and "parameters" in proc.stdout
    assert "default" in proc.stdout


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_node_process_stops_within_two_seconds_of_a_signal(tmp_path, sig):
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
        t0 = time.monotonic()
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
        took = time.monotonic() - t0
        print(f"stopped {took:.2f} s after {sig.name}")
        assert took < 2.0
        assert "Traceback" not in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_signal_during_construction_stops_at_once(tmp_path):
    """The fast controller spends seconds on its gain schedule: a SIGTERM then must not wait
    for it to finish."""
    proc = subprocess.Popen([sys.executable, "-m", "flex_fast_hinf.node"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env(), cwd=tmp_path)
    try:
        line, end = "", time.monotonic() + 60
        while "starting" not in line and time.monotonic() < end:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "node exited before it started"
        time.sleep(0.5)  # the design is under way (it takes seconds)
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert time.monotonic() - t0 < 2.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
