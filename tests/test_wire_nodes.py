"""The nodes on serialized CDR: what they send, what they take from typed publishers, and
what they refuse.

Every control-path node publishes bytes (``publish(bytes)``) on a typed publisher and reads
its inputs from raw subscriptions. The oracle for what they send is rclpy: the bytes
deserialize to the message the typed code builds (``pack_joint_state``, ``pack_reference``,
``StatePacker.pack``) and have its exact length (``bag.cdr.serialize``). Malformed bytes on
any input are counted as ``rejected`` and never used; a plain typed publisher (another tool)
is understood, whatever its joint order, frame id or extra joints.
"""

import math
import struct

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from flex_fast_hinf.node import FastControllerNode  # noqa: E402
from flex_msgs_util.bag.cdr import serialize  # noqa: E402
from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns  # noqa: E402
from flex_msgs_util.names import JOINTS, state_joint_names  # noqa: E402
from flex_msgs_util.qos import control_qos  # noqa: E402
from flex_msgs_util.summer_node import TorqueSummerNode  # noqa: E402
from flex_msgs_util.testing import spin_for, spin_until  # noqa: E402
from flex_plant_sim.interface import StatePacker  # noqa: E402
from flex_plant_sim.node import PlantNode  # noqa: E402
from flex_slow_nn.node import SlowControllerNode  # noqa: E402
from flex_trajectory.core import QuinticTrajectory  # noqa: E402
from flex_trajectory.interface import pack_reference  # noqa: E402
from flex_trajectory.node import TrajectoryNode  # noqa: E402

pytestmark = pytest.mark.ros

PERIOD_NS = 1_000_000


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def _state(stamp_ns, names=None, theta=(0.1, 0.2), extra=(), frame_id=""):
    """A joint_states message at rest (joints in the given order, plus extra joints)."""
    canonical = state_joint_names(2)
    names = list(names or canonical)
    pos = {n: 0.0 for n in canonical}
    pos.update({"joint1": theta[0], "joint2": theta[1], "joint1_rotor": theta[0],
                "joint2_rotor": theta[1], "link1_mode1": 1e-3})
    vel = {n: 0.0 for n in canonical}
    vel["joint1"] = 0.05
    names += list(extra)
    return pack_joint_state(names, [pos.get(n, 7.0) for n in names],
                            [vel.get(n, -7.0) for n in names], [0.0] * len(names),
                            stamp_ns=stamp_ns, frame_id=frame_id)


def _bad_bytes(good: bytes) -> list:
    """Malformed serializations of a message: truncated, garbage, bad nanosec, another
    encapsulation, a string length past the end."""
    nanosec = bytearray(good)
    struct.pack_into("<I", nanosec, 8, 1_500_000_000)
    encaps = b"\x00\x07" + good[2:]
    long_name = bytearray(good)
    struct.pack_into("<I", long_name, 24, 10_000)
    rng = np.random.default_rng(1)
    return [good[:-1], good[:len(good) // 2], good[:11], b"",
            bytes(rng.integers(0, 256, len(good), dtype=np.uint8)),
            b"\x00\x01\x00\x00" + bytes(rng.integers(0, 256, 60, dtype=np.uint8)),
            bytes(nanosec), encaps, bytes(long_name)]


def _wait_matched(executor, io, pubs, outputs):
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                      and all(io.count_publishers(t) >= 1 for t in outputs))


# --------------------------------------------------------------------------- what they send


def test_every_control_topic_is_sent_as_the_typed_code_would_serialize_it(ros_context,
                                                                           harness):
    """Three lockstep periods of the five nodes (composed), every output also taken raw by
    a test node: the bytes are the exact serialization of the message the typed code builds
    from the same values."""
    executor, io, add = harness
    got = {t: [] for t in ("joint_states", "reference", "slow_torque", "fast_torque",
                           "torque_cmd")}
    for topic in got:
        io.create_subscription(JointTrajectory if topic == "reference" else JointState,
                               topic, got[topic].append, control_qos(), raw=True)
    traj = add(TrajectoryNode(context=ros_context, keep_history=True))
    slow = add(SlowControllerNode(context=ros_context, keep_history=True, parameter_overrides=
                                  _params(controller="computed_torque")))
    fast = add(FastControllerNode(context=ros_context, keep_history=True,
                                  parameter_overrides=_params(controller="lqr")))
    summer = add(TorqueSummerNode(context=ros_context, keep_history=True))
    plant = add(PlantNode(context=ros_context, keep_history=True, parameter_overrides=_params(
        duration=0.003, min_state_subscribers=3, stall_timeout=0.0, executor="single")))
    assert spin_until(executor, lambda: plant.loop.ended, timeout=30.0)
    assert plant.loop.status == "finished" and plant.loop.k == 3
    spin_for(executor, 0.1)

    packer = StatePacker(2, plant.model.params.k_s)
    typed = {
        "joint_states": [packer.pack(h["x"], h["u_applied"], h["stamp"])
                         for h in plant.history],
        "reference": [pack_reference(h["stamp"], traj.trajectory.sample(h["stamp"] * 1e-9))
                      for h in traj.history],
        "slow_torque": [pack_joint_state(JOINTS, effort=h["u_bar"], stamp_ns=h["stamp"])
                        for h in slow.history],
        "fast_torque": [pack_joint_state(JOINTS, effort=h["u_f"], stamp_ns=h["stamp"])
                        for h in fast.history],
        "torque_cmd": [pack_joint_state(JOINTS, effort=h["u"], stamp_ns=h["stamp"])
                       for h in summer.history],
    }
    for topic, msgs in typed.items():
        assert len(got[topic]) == len(msgs) >= 3, topic  # (the last state may be answered)
        for ours, want in zip(got[topic], msgs, strict=True):
            assert isinstance(ours, bytes)
            assert len(ours) == len(serialize(want)), topic
            assert deserialize_message(ours, type(want)) == want, topic
    assert [stamp_to_ns(deserialize_message(b, JointState).header.stamp)
            for b in got["torque_cmd"]][:3] == [0, PERIOD_NS, 2 * PERIOD_NS]
    assert plant.rejected == slow.rejected == fast.rejected == summer.rejected == 0


# --------------------------------------------------------------------------- typed in


def test_a_typed_publisher_of_another_layout_is_understood(ros_context, harness):
    """The fast controller fed typed messages by plain publishers: a state with the joints
    shuffled, a frame id and an extra joint gives the same u_f as our own bytes."""
    executor, io, add = harness
    fast = add(FastControllerNode(context=ros_context, keep_history=True, parameter_overrides=
                                  _params(controller="lqr", **{"source.joint_states": "io",
                                                               "source.slow_torque": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    slow_pub = io.create_publisher(JointState, "slow_torque", control_qos())
    out = []
    io.create_subscription(JointState, "fast_torque", out.append, control_qos())
    _wait_matched(executor, io, [state_pub, slow_pub], ["fast_torque"])
    shuffled = state_joint_names(2)[::-1]
    layouts = [_state(1 * PERIOD_NS), _state(2 * PERIOD_NS, names=shuffled,
                                            extra=["gripper"], frame_id="base_link")]
    for k, msg in enumerate(layouts, start=1):
        state_pub.publish(msg)  # typed
        torque = JointState(name=["joint2", "joint1"], effort=[0.0, 0.1])
        torque.header.stamp = msg.header.stamp
        slow_pub.publish(torque)  # typed, joints in the other order
        assert spin_until(executor, lambda k=k: len(out) == k)
    assert fast.rejected == 0
    assert list(out[0].effort) == list(out[1].effort)  # the same state, read by name
    assert stamp_to_ns(out[1].header.stamp) == 2 * PERIOD_NS
    assert fast._state_reader.learned == 2  # each layout learned once


# --------------------------------------------------------------------------- malformed


def test_plant_rejects_malformed_command_bytes_and_never_integrates_them(ros_context,
                                                                         harness):
    executor, io, add = harness
    plant = add(PlantNode(context=ros_context, keep_history=True, parameter_overrides=_params(
        min_state_subscribers=1, wait_for_graph=False, resend_timeout=60.0,
        stall_timeout=0.0, executor="single", **{"source.torque_cmd": "io"})))
    cmd = io.create_publisher(JointState, "torque_cmd", control_qos())
    states = []
    io.create_subscription(JointState, "joint_states", states.append, control_qos())
    assert spin_until(executor, lambda: plant.loop.running and states
                      and plant.cmd_sub.get_publisher_count() >= 1)
    x0 = plant.sim.x.copy()
    good = serialize(pack_joint_state(JOINTS, effort=[0.01, 0.0], stamp_ns=0))
    nan = bytearray(good)
    struct.pack_into("<d", nan, len(good) - 8, math.nan)  # effort['joint2']
    bad = [*_bad_bytes(good), bytes(nan)]
    for i, data in enumerate(bad, start=1):
        cmd.publish(data)
        assert spin_until(executor, lambda i=i: plant.rejected == i), f"bad command {i}"
    spin_for(executor, 0.1)
    assert plant.loop.k == 0 and np.array_equal(plant.sim.x, x0) and len(states) == 1
    cmd.publish(good)  # the good one after all of them is taken
    assert spin_until(executor, lambda: plant.loop.k == 1)
    assert plant.rejected == len(bad)
    np.testing.assert_array_equal(plant.history[-1]["u_applied"], [0.01, 0.0])


def test_trajectory_rejects_malformed_state_bytes(ros_context, harness):
    executor, io, add = harness
    traj = add(TrajectoryNode(context=ros_context, keep_history=True,
                              parameter_overrides=_params(**{"source.joint_states": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    out = []
    io.create_subscription(JointTrajectory, "reference", out.append, control_qos())
    _wait_matched(executor, io, [state_pub], ["reference"])
    good = serialize(_state(3 * PERIOD_NS))
    bad = _bad_bytes(good)
    for i, data in enumerate(bad, start=1):
        state_pub.publish(data)
        assert spin_until(executor, lambda i=i: traj.rejected == i), f"bad state {i}"
    state_pub.publish(good)
    assert spin_until(executor, lambda: len(out) == 1)
    assert traj.rejected == len(bad) and len(traj.history) == 1
    # the first good state starts the motion: its reference is the measured posture
    assert list(out[0].points[0].positions) == list(_state(3 * PERIOD_NS).position[0:2])
    assert list(out[0].points[0].velocities) == [0.0, 0.0]
    assert traj.origin_ns == 3 * PERIOD_NS


@pytest.mark.parametrize("slot", ["state", "reference"])
def test_slow_controller_rejects_malformed_input_bytes(ros_context, harness, slot):
    executor, io, add = harness
    slow = add(SlowControllerNode(context=ros_context, keep_history=True, parameter_overrides=
                                  _params(controller="computed_torque",
                                          **{"source.joint_states": "io",
                                             "source.reference": "io"})))
    state_pub = io.create_publisher(JointState, "joint_states", control_qos())
    ref_pub = io.create_publisher(JointTrajectory, "reference", control_qos())
    out = []
    io.create_subscription(JointState, "slow_torque", out.append, control_qos())
    _wait_matched(executor, io, [state_pub, ref_pub], ["slow_torque"])
    stamp = 4 * PERIOD_NS
    good_state = serialize(_state(stamp))
    good_ref = serialize(pack_reference(stamp, QuinticTrajectory.paper_scenario().sample(
        0.004)))
    pub, good, other_pub, other = ((state_pub, good_state, ref_pub, good_ref)
                                   if slot == "state" else
                                   (ref_pub, good_ref, state_pub, good_state))
    other_pub.publish(other)
    bad = _bad_bytes(good)
    for i, data in enumerate(bad, start=1):
        pub.publish(data)
        assert spin_until(executor, lambda i=i: slow.rejected == i), f"bad {slot} {i}"
    spin_for(executor, 0.05)
    assert out == [] and slow.history == []  # nothing was paired, nothing stepped
    pub.publish(good)
    assert spin_until(executor, lambda: len(out) == 1)
    assert slow.rejected == len(bad) and len(slow.history) == 1


@pytest.mark.parametrize("node_cls,slot_topics", [
    (FastControllerNode, ("joint_states", "slow_torque")),
    (TorqueSummerNode, ("slow_torque", "fast_torque"))])
def test_torque_consumers_reject_malformed_input_bytes(ros_context, harness, node_cls,
                                                       slot_topics):
    executor, io, add = harness
    sources = {f"source.{t}": "io" for t in slot_topics}
    extra = {"controller": "lqr"} if node_cls is FastControllerNode else {}
    node = add(node_cls(context=ros_context, keep_history=True,
                        parameter_overrides=_params(**sources, **extra)))
    output = "fast_torque" if node_cls is FastControllerNode else "torque_cmd"
    pubs = [io.create_publisher(JointState, t, control_qos()) for t in slot_topics]
    out = []
    io.create_subscription(JointState, output, out.append, control_qos())
    _wait_matched(executor, io, pubs, [output])
    stamp = 6 * PERIOD_NS
    torque = serialize(pack_joint_state(JOINTS, effort=[0.2, -0.1], stamp_ns=stamp))
    goods = [serialize(_state(stamp)) if t == "joint_states" else torque
             for t in slot_topics]
    rejected = 0
    for pub, good in zip(pubs, goods, strict=True):
        dup = JointState(name=["joint1", "joint1"], effort=[0.1, 0.2])  # typed, duplicated
        dup.header.stamp.nanosec = stamp
        for data in [*_bad_bytes(good), serialize(dup)]:
            pub.publish(data)
            rejected += 1
            assert spin_until(executor, lambda r=rejected: node.rejected == r), data[:16]
    spin_for(executor, 0.05)
    assert out == [] and node.history == []
    for pub, good in zip(pubs, goods, strict=True):
        pub.publish(good)
    assert spin_until(executor, lambda: len(out) == 1)
    assert node.rejected == rejected and len(node.history) == 1


# --------------------------------------------------------------------------- cut messages


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_no_stack_node_receives_clock_and_diagnostics_carry_sim_time(ros_context, harness,
                                                                       mode):
    """The state stamps are the time base: the nodes of a run do not subscribe to /clock
    (the plant still publishes it for the recorder and the tools) and stamp their
    diagnostics with the newest state they answered."""
    from flex_bringup.config import run_overrides
    from flex_bringup.stack import build_nodes

    executor, io, add = harness
    nodes = build_nodes(ros_context, run_overrides("sclc", "tuned", mode, 0.01))
    for node in nodes.values():
        add(node)
    spin_for(executor, 0.3)
    subs = io.get_subscriptions_info_by_topic("/clock")
    assert [f"{i.node_name}" for i in subs] == []
    assert io.count_publishers("/clock") == 1  # the plant's
    slow = nodes["slow_controller"]
    assert slow.publish_diagnostics().header.stamp.nanosec == 0  # nothing answered yet
    slow.last_stamp_ns = 1_234_000_000
    stamp = slow.publish_diagnostics().header.stamp
    assert (stamp.sec, stamp.nanosec) == (1, 234_000_000)


def test_the_deflection_message_serialized_is_the_typed_one():
    """The plant sends ``deflection`` as bytes (the chained bag writes them as they are):
    the same message as the typed DeflectionPacker.pack, every value and name."""
    from flex_plant_sim.interface import DeflectionPacker
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.sim import Simulator

    sim = Simulator(ArmModel())
    packer = DeflectionPacker(2, sim.tip_deflections)
    rng = np.random.default_rng(4)
    for k in range(5):
        x = rng.normal(0.0, 0.1, sim.model.nx)
        typed = packer.pack(x, k * 1_000_000)
        back = deserialize_message(packer.encode(x, k * 1_000_000), JointState)
        assert list(back.name) == list(typed.name)
        assert back.header.stamp == typed.header.stamp
        for f in ("position", "velocity", "effort"):
            assert list(getattr(back, f)) == list(getattr(typed, f)), f
