"""Taking messages in batches: PolledSubscription, and the recorder's ``take_period``."""

import os
import time

import pytest
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flex_msgs_util.bag import BagReader
from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns
from flex_msgs_util.recorder_node import RecorderNode
from flex_msgs_util.take import PolledSubscription
from flex_msgs_util.testing import spin_for, spin_until, wait_until

PREFIX = f"/take{os.getpid()}"


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_polled_subscription_is_outside_every_executor_and_takes_in_order(ros_context):
    node = rclpy.create_node("take_node", context=ros_context)
    topic = f"{PREFIX}/strings"
    try:
        sub = PolledSubscription(node, String, topic, QoSProfile(depth=50))
        assert sub.topic_name == topic
        assert list(node.subscriptions) == []  # nothing for an executor to wait on
        pub = node.create_publisher(String, topic, QoSProfile(depth=50))
        assert wait_until(lambda: sub.get_publisher_count() == 1, 10.0)
        assert sub.take() is None
        for i in range(30):
            pub.publish(String(data=str(i)))
        got = []
        deadline = time.monotonic() + 10.0
        while len(got) < 30 and time.monotonic() < deadline:
            item = sub.take()
            if item is None:
                time.sleep(0.01)
                continue
            data, info = item
            assert isinstance(data, bytes)  # serialized CDR, as recorded
            got.append((deserialize_message(data, String).data, info))
        assert [g[0] for g in got] == [str(i) for i in range(30)]
        received = [g[1]["received_timestamp"] for g in got]
        assert received == sorted(received) and abs(received[0] - time.time_ns()) < 60e9
        assert sub.take() is None
        sub.destroy()
        sub.destroy()  # idempotent
        assert sub.take() is None
        assert wait_until(lambda: pub.get_subscription_count() == 0, 10.0)
    finally:
        node.destroy_node()


def test_polled_subscription_wants_a_qos_profile():
    with pytest.raises(TypeError, match="qos_profile: expected an rclpy.qos.QoSProfile"):
        PolledSubscription(None, String, "/x", 10)


@pytest.mark.ros
@pytest.mark.timeout(120)
@pytest.mark.parametrize("log_time", ["sim", "receive"])
def test_recorder_takes_in_batches_and_close_takes_what_is_left(ros_context, tmp_path,
                                                                 log_time):
    """Messages between two takes wait in the reader; close() records the last batch."""
    out = tmp_path / f"take_{log_time}"
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("discovery_period", value=0.05),
        Parameter("take_period", value=0.05), Parameter("log_time", value=log_time)])
    talker = rclpy.create_node("take_talker", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    topics = [f"{PREFIX}/a_{log_time}", f"{PREFIX}/b_{log_time}"]
    sent = []
    try:
        pubs = [talker.create_publisher(JointState, t, QoSProfile(depth=100)) for t in topics]
        assert spin_until(executor, lambda: all(
            recorder.subscription(t) is not None and p.get_subscription_count() > 0
            for t, p in zip(topics, pubs, strict=True)), 20.0)
        assert not any(s.topic_name in topics for s in recorder.subscriptions)
        spin_for(executor, 0.2)
        # first batch: the take timer records it while the executor spins
        for i in range(10):
            pubs[i % 2].publish(pack_joint_state(["j"], [0.0], stamp_ns=(i + 1) * 1_000_000))
            sent.append((topics[i % 2], (i + 1) * 1_000_000))
            time.sleep(0.002)
        assert spin_until(executor, lambda: sum(recorder.counts.values()) >= 10, 10.0)
        # second batch: nothing spins, so only close() can take it
        for i in range(10, 60):
            pubs[i % 2].publish(pack_joint_state(["j"], [0.0], stamp_ns=(i + 1) * 1_000_000))
            sent.append((topics[i % 2], (i + 1) * 1_000_000))
            time.sleep(0.002)
        time.sleep(0.2)  # delivered into the reader's history, not taken
        assert sum(recorder.counts.get(t, 0) for t in topics) == 10
    finally:
        recorder.destroy_node()
        executor.remove_node(talker)
        talker.destroy_node()
        executor.shutdown()
    reader = BagReader(out)
    assert reader.complete
    rows = [(t, stamp_to_ns(m.header.stamp), log) for t, m, log in reader.decoded_messages(topics)]
    assert sorted((t, s) for t, s, _ in rows) == sorted(sent)
    logs = sorted(log for _, _, log in rows)
    if log_time == "sim":
        assert all(s == log for _, s, log in rows)
    else:
        # the DDS receive times, 2 ms apart, not the time of the take that got them
        assert len(set(logs)) == 60
        gaps = sorted(b - a for a, b in zip(logs[:-1], logs[1:], strict=True))
        assert gaps[len(gaps) // 2] > 1_000_000
        assert logs[-1] - logs[10] > 60_000_000  # the second batch spans its ~100 ms
