"""Tests of flex_msgs_util.bag (writer, reader, info, play), the recorder node and echo.

Bags written by BagWriter are read back with two readers that share no code with it:
``rosbags.highlevel.AnyReader`` and ``mcap.reader`` + ``mcap_ros2.decoder``. The ROS tests
use a private rclpy Context, SingleThreadedExecutors and topic names unique to this
process (other test runs may share the ROS domain).
"""

import io
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PointStamped
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.duration import Duration as RclDuration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flex_msgs_util.bag import (
    BagError,
    BagReader,
    BagWriter,
    adapt_qos,
    bag_info,
    format_bag_info,
    play,
    qos_profile_to_yaml,
    qos_profiles_from_yaml,
    serialize,
)
from flex_msgs_util.echo import echo
from flex_msgs_util.msgs import (
    message_to_dict,
    pack_joint_state,
    stamp_to_ns,
    unpack_by_name,
)
from flex_msgs_util.recorder_node import RecorderNode

ROOT = Path(__file__).resolve().parents[3]
JOINTS = ["joint1", "joint2", "joint1_rotor", "joint2_rotor"]
PREFIX = f"/t{os.getpid()}"  # topic names unique to this test process
RELIABLE_YAML = qos_profile_to_yaml(QoSProfile(depth=10))
BEST_EFFORT_YAML = qos_profile_to_yaml(
    QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))


# --------------------------------------------------------------------------- helpers


def _joint_state(i):
    return pack_joint_state(JOINTS, position=[i, -i, 0.5 * i, 1e-3 * i],
                            velocity=[1.0, 2.0, 3.0, 4.0], effort=[0.0, 0.1, i, -1.0],
                            stamp_ns=1_000_000_000 + 10_000_000 * i)


def _trajectory(i):
    msg = JointTrajectory()
    msg.header.stamp = Time(sec=1, nanosec=i)
    msg.joint_names = ["joint1", "joint2"]
    msg.points = [JointTrajectoryPoint(positions=[0.01 * i, 0.02 * i], velocities=[1.0, 2.0],
                                       accelerations=[0.0, -1.0],
                                       time_from_start=Duration(sec=0, nanosec=i))]
    return msg


def _point(i):
    msg = PointStamped()
    msg.header.stamp = Time(sec=2, nanosec=i)
    msg.header.frame_id = "world"
    msg.point.x, msg.point.y, msg.point.z = float(i), 2.0 * i, -1.0
    return msg


TOPICS = {
    "/joint_states": ("sensor_msgs/msg/JointState", _joint_state, 60, RELIABLE_YAML),
    "/reference": ("trajectory_msgs/msg/JointTrajectory", _trajectory, 30, RELIABLE_YAML),
    "/tip": ("geometry_msgs/msg/PointStamped", _point, 20, BEST_EFFORT_YAML),
}


def _write_sample_bag(directory, chunk_size=4096):
    """Write the TOPICS sample; return {topic: [(log_time, message dict), ...]}."""
    expected = {t: [] for t in TOPICS}
    with BagWriter(directory, chunk_size=chunk_size) as writer:
        for topic, (type_name, _, _, qos) in TOPICS.items():
            writer.add_topic(topic, type_name, qos)
        events = []
        for topic, (_, _, n, _) in TOPICS.items():
            period = 1_000_000_000 // n  # 1 s of data per topic
            events += [(5_000_000_000 + k * period, topic, k) for k in range(n)]
        for log_time, topic, k in sorted(events):
            msg = TOPICS[topic][1](k)
            writer.write(topic, serialize(msg), log_time, log_time - 1000)
            expected[topic].append((log_time, message_to_dict(msg)))
        assert writer.counts == {t: v[2] for t, v in TOPICS.items()}
    return expected


def _plain(obj):
    """A decoded message of a third-party reader -> nested plain dict/list/number."""
    if hasattr(obj, "__dataclass_fields__"):
        return {k: _plain(getattr(obj, k)) for k in obj.__dataclass_fields__
                if k != "__msgtype__"}
    if hasattr(obj, "__slots__") and not isinstance(obj, str | bytes):
        return {k: _plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, np.ndarray):
        return [_plain(x) for x in obj.tolist()]
    if isinstance(obj, list | tuple):
        return [_plain(x) for x in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _spin_until(executor, predicate, timeout, step=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return predicate()


def _spin_for(executor, seconds, step=0.01):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=step)


@pytest.fixture
def ros_context():
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


# --------------------------------------------------------------------------- writer + readers


def test_bag_is_read_identically_by_rosbags_and_mcap(tmp_path):
    bag = tmp_path / "sample"
    expected = _write_sample_bag(bag)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "sample_0.mcap"]

    # rosbags AnyReader on the bag directory (it also checks each type hash against the
    # hash of the definition it parsed from the schema).
    got = {t: [] for t in TOPICS}
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            t: v[2] for t, v in TOPICS.items()}
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: v[0] for t, v in TOPICS.items()}
        tip = next(c for c in reader.connections if c.topic == "/tip")
        assert tip.ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        for conn, log_time, raw in reader.messages():
            got[conn.topic].append((log_time, _plain(reader.deserialize(raw, conn.msgtype))))
    assert got == expected

    # mcap reader + mcap_ros2 decoder on the .mcap file.
    got = {t: [] for t in TOPICS}
    with open(bag / "sample_0.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {s.name for s in summary.schemas.values()} == {v[0] for v in TOPICS.values()}
        assert len(summary.chunk_indexes) > 1
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert profiles == yaml.safe_load(TOPICS[channel.topic][3])
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        counts = summary.statistics.channel_message_counts
        assert {summary.channels[c].topic: n for c, n in counts.items()} == {
            t: v[2] for t, v in TOPICS.items()}
        last = -1
        for _, channel, message, decoded in reader.iter_decoded_messages():
            assert message.log_time >= last
            last = message.log_time
            assert message.publish_time == message.log_time - 1000
            got[channel.topic].append((message.log_time, _plain(decoded)))
    assert got == expected

    # metadata.yaml
    with open(bag / "metadata.yaml", encoding="utf-8") as fh:
        meta = yaml.safe_load(fh)["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["sample_0.mcap"]
    assert meta["message_count"] == 110 and meta["files"][0]["message_count"] == 110
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 5_000_000_000
    last_time = max(v[-1][0] for v in expected.values())
    assert meta["duration"]["nanoseconds"] == last_time - 5_000_000_000
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for topic, (type_name, _, n, qos) in TOPICS.items():
        entry = by_topic[topic]
        assert entry["message_count"] == n
        assert entry["topic_metadata"]["type"] == type_name
        assert entry["topic_metadata"]["serialization_format"] == "cdr"
        assert entry["topic_metadata"]["offered_qos_profiles"] == yaml.safe_load(qos)
        assert entry["topic_metadata"]["type_description_hash"].startswith("RIHS01_")


def test_bag_reader_reads_back(tmp_path):
    expected = _write_sample_bag(tmp_path / "b")
    for path in (tmp_path / "b", tmp_path / "b" / "b_0.mcap"):
        reader = BagReader(path)
        assert reader.complete
        assert reader.topics() == sorted((t, v[0], v[2]) for t, v in TOPICS.items())
        got = [(m.topic, m.log_time_ns, message_to_dict(reader.deserialize(m.data, m.type_name)))
               for m in reader.messages()]
        flat = sorted(((t, lt, d) for t, v in expected.items() for lt, d in v),
                      key=lambda x: x[1])
        assert [g[1] for g in got] == sorted(g[1] for g in got)
        assert sorted(got, key=lambda x: (x[1], x[0])) == sorted(flat, key=lambda x: (x[1], x[0]))
        only = [m.topic for m in reader.messages(["/tip"])]
        assert only == ["/tip"] * 20
        with pytest.raises(BagError, match="'/nope' not in bag"):
            list(reader.messages("/nope"))


def test_bag_info(tmp_path):
    _write_sample_bag(tmp_path / "b")
    info = bag_info(tmp_path / "b")
    assert info["complete"] and info["message_count"] == 110
    assert info["start_ns"] == 5_000_000_000
    for topic, (type_name, _, n, _) in TOPICS.items():
        t = info["topics"][topic]
        assert (t["type"], t["count"]) == (type_name, n)
        assert t["frequency_hz"] == pytest.approx(1e9 / (1_000_000_000 // n), rel=1e-12)
    text = format_bag_info(info)
    assert "Messages:          110" in text
    assert "Topic: /reference | Type: trajectory_msgs/msg/JointTrajectory | Count: 30" in text


def test_writer_rejects_bad_use(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path / "full")
    writer = BagWriter(tmp_path / "w")
    writer.add_topic("/a", "sensor_msgs/msg/JointState")
    assert writer.add_topic("/a", "sensor_msgs/msg/JointState") == 1
    with pytest.raises(BagError, match="'/a' already added with type"):
        writer.add_topic("/a", "geometry_msgs/msg/PointStamped")
    with pytest.raises(BagError, match="offered_qos_profiles of topic '/b'"):
        writer.add_topic("/b", "geometry_msgs/msg/PointStamped", "just a string")
    with pytest.raises(BagError, match="'/nope' was not added"):
        writer.write("/nope", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError, match="log_time_ns must be in"):
        writer.write("/a", b"\x00\x01\x00\x00", -1)
    with pytest.raises(BagError, match="log_time_ns must be an integer"):
        writer.write("/a", b"\x00\x01\x00\x00", 1.5)
    with pytest.raises(BagError, match="must be bytes"):
        writer.write("/a", JointState(), 1)
    writer.write("/a", serialize(_joint_state(1)), 10)
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(BagError, match="closed"):
        writer.write("/a", serialize(_joint_state(1)), 11)
    assert BagReader(tmp_path / "w").topics()[0].count == 1


def test_serialize_is_exact_cdr():
    """rclpy's serialize_message pads some types (JointTrajectory) past the CDR end."""
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from flex_msgs_util.msgs import message_definition

    store = get_typestore(Stores.EMPTY)
    for msg in (_trajectory(3), _joint_state(2), _point(1)):
        type_name = f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"
        store.register(get_types_from_msg(message_definition(type_name), type_name))
        raw, exact = serialize_message(msg), serialize(msg)
        assert raw.startswith(exact) and len(raw) - 7 <= len(exact)
        assert message_to_dict(deserialize_message(exact, type(msg))) == message_to_dict(msg)
        with pytest.raises(Exception):  # noqa: B017 - rclpy's RMWError is not exported
            deserialize_message(exact[:-1], type(msg))  # exact is the shortest valid prefix
        decoded = store.deserialize_cdr(exact, type_name)  # strict about the length
        assert _plain(decoded) == message_to_dict(msg)


def test_qos_yaml_round_trip():
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=7,
                   reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL,
                   deadline=RclDuration(seconds=1, nanoseconds=5),
                   lifespan=RclDuration(nanoseconds=2**63 - 1),
                   liveliness=LivelinessPolicy.AUTOMATIC)
    text = qos_profile_to_yaml([q, QoSProfile(depth=1)])
    items = yaml.safe_load(text)
    assert items[0] == {
        "history": "keep_last", "depth": 7, "reliability": "best_effort",
        "durability": "transient_local", "deadline": {"sec": 1, "nsec": 5},
        "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "automatic",
        "liveliness_lease_duration": {"sec": 0, "nsec": 0},
        "avoid_ros_namespace_conventions": False}
    back = qos_profiles_from_yaml(text)
    assert len(back) == 2
    assert (back[0].depth, back[0].reliability, back[0].durability) == (
        7, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
    assert back[0].deadline.nanoseconds == 1_000_000_005
    # older rosbag2 wrote integers
    assert qos_profiles_from_yaml("- {history: 1, depth: 3, reliability: 2, durability: 2, "
                                  "liveliness: 1}")[0].reliability == ReliabilityPolicy.BEST_EFFORT
    with pytest.raises(BagError, match="reliability: unknown value 'sometimes'"):
        qos_profiles_from_yaml("- {reliability: sometimes}")
    # adaptation: reliable / transient-local only if every offer is
    reliable_tl = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    a = adapt_qos([reliable_tl, reliable_tl], depth=50)
    assert (a.reliability, a.durability, a.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 50)
    b = adapt_qos([reliable_tl, q])
    assert (b.reliability, b.durability) == (ReliabilityPolicy.BEST_EFFORT,
                                             DurabilityPolicy.TRANSIENT_LOCAL)
    c = adapt_qos([reliable_tl, QoSProfile(depth=1)])
    assert (c.reliability, c.durability) == (ReliabilityPolicy.RELIABLE,
                                             DurabilityPolicy.VOLATILE)


# --------------------------------------------------------------------------- unfinished files

_KILLED_WRITER = textwrap.dedent("""
    import os, sys
    from rclpy.serialization import serialize_message
    from flex_msgs_util.bag import BagWriter
    from flex_msgs_util.msgs import pack_joint_state
    # max_unflushed_s large: only full chunks reach the file (the time bound has own tests)
    writer = BagWriter(sys.argv[1], chunk_size=2048, max_unflushed_s=60.0)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(200):
        msg = pack_joint_state(["joint1", "joint2"], [float(i), 0.0], stamp_ns=i)
        writer.write("/joint_states", serialize_message(msg), 1000 + i)
    sys.stdout.write(str(len(serialize_message(msg))))
    sys.stdout.flush()
    os._exit(0)  # hard exit: no close(), no summary, no footer
""")


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT / "src" / "flex_msgs_util")] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def test_hard_killed_writer_leaves_readable_chunks(tmp_path):
    bag = tmp_path / "killed"
    out = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(bag)], env=_env(),
                         capture_output=True, text=True, timeout=120, check=True)
    size = int(out.stdout)
    with open(bag / "metadata.yaml", encoding="utf-8") as fh:  # written at creation
        meta = yaml.safe_load(fh)["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["killed_0.mcap"]
    mcap_file = bag / "killed_0.mcap"
    # mcap's footer-based reader refuses the unfinished file ...
    with open(mcap_file, "rb") as fh, pytest.raises((McapError, struct.error, OSError)):
        list(make_reader(fh).iter_messages())
    # ... the stream fallback reads every complete chunk.
    reader = BagReader(bag)
    assert not reader.complete
    (info,) = reader.topics()
    per_chunk = 2048 // (size + 31) + 2  # message record = payload + 31 bytes of header
    assert 200 - per_chunk <= info.count < 200
    msgs = list(reader.messages())
    assert len(msgs) == info.count
    for i, m in enumerate(msgs):  # a prefix of what was written, in order
        assert m.log_time_ns == 1000 + i
        assert unpack_by_name(reader.deserialize(m.data, m.type_name), ["joint1"],
                              "position")[0] == i
    assert meta["message_count"] <= info.count  # it describes data on disk, at most
    assert not bag_info(bag)["complete"]


def test_truncated_copies_read_as_prefixes(tmp_path):
    """Cut a finished file at many offsets: each copy yields a prefix of the messages."""
    _write_sample_bag(tmp_path / "full", chunk_size=1024)
    src = tmp_path / "full" / "full_0.mcap"
    complete = [(m.topic, m.log_time_ns, m.data) for m in BagReader(src).messages()]
    data = src.read_bytes()
    previous = 0
    for cut in np.linspace(100, len(data) - 1, 12).astype(int):
        part = tmp_path / f"cut_{cut}.mcap"
        part.write_bytes(data[:cut])
        reader = BagReader(part)
        assert not reader.complete
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert len(got) >= previous
        previous = len(got)
        # chunks hold time-ordered runs, so a complete-chunk prefix is a time prefix
        assert got == complete[: len(got)]
    assert previous > len(complete) // 2


def test_copy_of_open_bag_is_readable(tmp_path):
    """While the writer is open, the file on disk already has every completed chunk."""
    writer = BagWriter(tmp_path / "open", chunk_size=1024)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(100):
        writer.write("/joint_states", serialize(_joint_state(i)), i)
    shutil.copy(writer.path, tmp_path / "copy.mcap")
    writer.close()
    copy = BagReader(tmp_path / "copy.mcap")
    assert not copy.complete
    assert 50 < copy.topics()[0].count < 100


def test_unfinished_file_is_yielded_in_log_time_order(tmp_path):
    """Log times written out of order come back sorted from the stream fallback too."""
    rng = np.random.default_rng(3)
    log_times = [int(t) for t in rng.permutation(200) * 1000]
    writer = BagWriter(tmp_path / "shuffled", chunk_size=1024)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i, t in enumerate(log_times):
        writer.write_message("/joint_states", _joint_state(i), t)
    shutil.copy(writer.path, tmp_path / "open.mcap")
    writer.close()
    for path, complete in ((tmp_path / "open.mcap", False), (tmp_path / "shuffled", True)):
        reader = BagReader(path)
        assert reader.complete is complete
        got = [m.log_time_ns for m in reader.messages()]
        assert got == sorted(got) and len(got) > 100
        assert set(got) <= set(log_times)


# --------------------------------------------------------------------------- ROS: recorder


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_recorder_discovers_late_topics_and_records_everything(ros_context, tmp_path):
    ctx = ros_context
    out = tmp_path / "rec"
    recorder = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("discovery_period", value=0.05),
        Parameter("log_time", value="receive")])  # the talker stamps with its wall clock
    talker = rclpy.create_node("talker", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(talker)
    topic, be_topic, latched = f"{PREFIX}/late_js", f"{PREFIX}/be_js", f"{PREFIX}/latched"
    try:
        _spin_for(executor, 0.3)
        assert recorder.topics and topic not in recorder.topics  # only what exists
        # a transient-local topic published once *before* the recorder subscribes
        tl = talker.create_publisher(
            JointState, latched, QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        tl.publish(_joint_state(99))
        pub = talker.create_publisher(JointState, topic, 10)
        be = talker.create_publisher(
            JointState, be_topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))

        def matched():
            subs = [recorder.subscription(t) for t in (topic, be_topic)]
            return (all(s is not None and s.get_publisher_count() > 0 for s in subs)
                    and pub.get_subscription_count() > 0 and be.get_subscription_count() > 0)

        assert _spin_until(executor, matched, 10.0), recorder.topics
        sent = {"n": 0}

        def tick():  # 100 Hz talker; counts only after the recorder matched
            if sent["n"] < 100:
                msg = _joint_state(sent["n"])
                msg.header.stamp = talker.get_clock().now().to_msg()
                pub.publish(msg)
                be.publish(msg)
                sent["n"] += 1

        talker.create_timer(0.01, tick)
        assert _spin_until(executor, lambda: sent["n"] >= 100, 10.0)
        assert _spin_until(executor, lambda: recorder.counts.get(topic, 0) >= 100, 5.0)
        _spin_for(executor, 0.2)
        assert recorder.subscription(be_topic).qos_profile.reliability == \
            ReliabilityPolicy.BEST_EFFORT
        assert recorder.subscription(latched).qos_profile.durability == \
            DurabilityPolicy.TRANSIENT_LOCAL
    finally:
        recorder.destroy_node()  # finalises the bag
        talker.destroy_node()
        executor.shutdown()
    assert recorder.closed

    reader = BagReader(out)
    assert reader.complete
    counts = {t.name: t.count for t in reader.topics()}
    assert counts[topic] == 100 == sent["n"]
    assert counts[be_topic] == 100  # same process: nothing is lost even best effort
    assert counts[latched] == 1
    assert f"{PREFIX}/rosout" not in counts and "/rosout" not in counts
    qos = yaml.safe_load(reader.offered_qos_profiles(be_topic))
    assert [q["reliability"] for q in qos] == ["best_effort"]
    stamps, logs, positions = [], [], []
    for _, msg, log_time in reader.decoded_messages([topic]):
        stamps.append(stamp_to_ns(msg.header.stamp))
        logs.append(log_time)
        positions.append(unpack_by_name(msg, ["joint1"], "position")[0])
    assert positions == list(range(100))
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert all(b >= a for a, b in zip(logs, logs[1:], strict=False))
    assert all(log >= s for s, log in zip(stamps, logs, strict=True))  # received after sent
    with open(out / "metadata.yaml", encoding="utf-8") as fh:
        meta = yaml.safe_load(fh)["rosbag2_bagfile_information"]
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]} == counts


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_recorder_warns_once_about_a_late_publisher_with_an_incompatible_offer(ros_context,
                                                                               tmp_path):
    """The recorder subscribed reliable; a best-effort publisher that joins later cannot
    be matched, and the recorder says so once (it rechecks the offers when the number of
    publishers in the graph changes, not on every scan)."""
    ctx = ros_context
    recorder = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "rec")),
        Parameter("discovery_period", value=0.05)])
    talker = rclpy.create_node("talker_qos", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(talker)
    topic = f"{PREFIX}/offers"
    try:
        pub = talker.create_publisher(JointState, topic, 10)  # reliable
        assert _spin_until(executor, lambda: recorder.subscription(topic) is not None
                           and pub.get_subscription_count() > 0, 10.0)
        assert recorder.subscription(topic).qos_profile.reliability == \
            ReliabilityPolicy.RELIABLE
        _spin_for(executor, 0.3)  # scans with nothing new: no warning
        assert not [k for k in recorder._warned if k[0] == "qos"]
        talker.create_publisher(JointState, topic, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        assert _spin_until(executor, lambda: any(k[0] == "qos" and k[1] == topic
                                                 for k in recorder._warned), 10.0)
        _spin_for(executor, 0.3)
        assert len([k for k in recorder._warned if k[0] == "qos"]) == 1
        assert recorder.subscription(topic).get_publisher_count() == 1  # never matched
    finally:
        recorder.destroy_node()
        talker.destroy_node()
        executor.shutdown()


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_recorder_publishes_diagnostics(ros_context, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    ns = f"diag{os.getpid()}"
    recorder = RecorderNode(context=ros_context, namespace=ns, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "d"))])
    listener = rclpy.create_node("listener", context=ros_context)
    got = []
    listener.create_subscription(DiagnosticArray, f"/{ns}/diagnostics", got.append, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(listener)
    try:
        assert _spin_until(executor, lambda: got, 5.0)
    finally:
        recorder.destroy_node()
        listener.destroy_node()
        executor.shutdown()
    status = got[0].status[0]
    assert status.name == "recorder: bag"
    values = {kv.key: kv.value for kv in status.values}
    assert values["output"] == str(tmp_path / "d")
    assert "messages" in values and "rate_hz" in values


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_recorder_main_stops_cleanly_on_sigterm(ros_context, tmp_path):
    out = tmp_path / "main_bag"
    topic = f"{PREFIX}/main_js"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flex_msgs_util.recorder_node", "--ros-args",
         "-p", f"output:={out}", "-p", "discovery_period:=0.05",
         "-p", f"exclude:=['/rosout', '/parameter_events', '{PREFIX}/ignored']"],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node("main_talker", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        pub = node.create_publisher(JointState, topic, 10)
        ignored = node.create_publisher(JointState, f"{PREFIX}/ignored", 10)
        assert _spin_until(executor, lambda: pub.get_subscription_count() > 0, 60.0), \
            "recorder process did not subscribe"
        _spin_for(executor, 0.5)  # let the recorder's side of the match settle too
        for i in range(20):
            pub.publish(_joint_state(i))
            ignored.publish(_joint_state(i))
            _spin_for(executor, 0.01)
        _spin_for(executor, 0.5)
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
        executor.shutdown()
    log = proc.stdout.read()
    assert rc == 0, log
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)
    with open(out / "main_bag_0.mcap", "rb") as fh:  # footer-based reader accepts it
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    reader = BagReader(out)
    assert reader.complete
    counts = {t.name: t.count for t in reader.topics()}
    assert counts[topic] == 20, log
    assert f"{PREFIX}/ignored" not in counts
    assert (out / "metadata.yaml").is_file()


# --------------------------------------------------------------------------- ROS: echo, play


class _Spinner:
    """Spin some nodes in a background thread (their own executor) until stopped."""

    def __init__(self, context, *nodes):
        self.executor = SingleThreadedExecutor(context=context)
        for n in nodes:
            self.executor.add_node(n)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.01)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_echo_prints_yaml_documents(ros_context):
    topic = f"{PREFIX}/echo_tip"
    talker = rclpy.create_node("echo_talker", context=ros_context)
    pub = talker.create_publisher(PointStamped, topic, 10)
    sent = []

    def tick():
        msg = _point(len(sent))
        pub.publish(msg)
        sent.append(msg.point.x)

    talker.create_timer(0.02, tick)
    out = io.StringIO()
    try:
        with _Spinner(ros_context, talker):
            printed = echo(topic, count=3, timeout=20.0, context=ros_context, out=out)
    finally:
        talker.destroy_node()
    assert printed == 3
    text = out.getvalue()
    assert text.count("---\n") == 3
    docs = [d for d in yaml.safe_load_all(text) if d is not None]
    assert len(docs) == 3
    xs = [d["point"]["x"] for d in docs]
    assert xs == [xs[0], xs[0] + 1, xs[0] + 2]  # consecutive messages, in order
    assert docs[0]["header"]["frame_id"] == "world"


@pytest.mark.ros
@pytest.mark.timeout(30)
def test_echo_unknown_topic_times_out(ros_context):
    with pytest.raises(TimeoutError, match="did not appear"):
        echo(f"{PREFIX}/nobody_publishes", count=1, timeout=0.3, context=ros_context,
             out=io.StringIO())


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_play_subset_at_double_rate_with_clock(ros_context, tmp_path):
    from rosgraph_msgs.msg import Clock

    bag = tmp_path / "to_play"
    a, b, c = f"{PREFIX}/play_a", f"{PREFIX}/play_b", f"{PREFIX}/play_c"
    expected = {a: [], b: []}
    times = []
    with BagWriter(bag) as writer:
        writer.add_topic(a, "sensor_msgs/msg/JointState", RELIABLE_YAML)
        writer.add_topic(b, "geometry_msgs/msg/PointStamped", RELIABLE_YAML)
        writer.add_topic(c, "geometry_msgs/msg/PointStamped", RELIABLE_YAML)
        for i in range(40):  # 0.8 s of recording: a every 20 ms, b every 40 ms
            t = 7_000_000_000 + 20_000_000 * i
            writer.write(a, serialize(_joint_state(i)), t)
            expected[a].append(i)
            times.append(t)
            if i % 2 == 0:
                writer.write(b, serialize(_point(i)), t + 1)
                expected[b].append(i)
                times.append(t + 1)
            writer.write(c, serialize(_point(i)), t + 2)

    listener = rclpy.create_node("play_listener", context=ros_context)
    got = {a: [], b: [], c: [], "/clock": []}
    arrivals = []
    reliable = QoSProfile(depth=100)

    def on_a(msg):
        got[a].append(round(unpack_by_name(msg, ["joint1"], "position")[0]))
        arrivals.append(time.monotonic())

    def on_b(msg):
        got[b].append(round(msg.point.x))

    listener.create_subscription(JointState, a, on_a, reliable)
    listener.create_subscription(PointStamped, b, on_b, reliable)
    listener.create_subscription(PointStamped, c, lambda m: got[c].append(m), reliable)
    listener.create_subscription(Clock, "/clock", lambda m: got["/clock"].append(
        stamp_to_ns(m.clock)), reliable)
    try:
        with _Spinner(ros_context, listener):
            counts = play(bag, topics=[a, b], rate=2.0, clock=True, context=ros_context,
                          expect_subscribers=1, subscriber_timeout=10.0)
            deadline = time.monotonic() + 5.0
            while len(got[a]) < 40 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
    finally:
        listener.destroy_node()
    assert counts == {a: 40, b: 20, "/clock": 60}
    assert got[a] == expected[a] and got[b] == expected[b]
    assert got[c] == []  # not in the subset
    clock = [t for t in got["/clock"] if t >= 7_000_000_000]  # other runs may publish /clock
    assert clock == times
    # /a spans 0.78 s of log time: at rate 2 its messages arrive over 0.39 s
    recorded = (20_000_000 * 39) * 1e-9
    assert arrivals[-1] - arrivals[0] == pytest.approx(recorded / 2, abs=0.1)


def test_play_rejects_bad_arguments(tmp_path):
    _write_sample_bag(tmp_path / "b")
    with pytest.raises(BagError, match="rate must be a positive"):
        play(tmp_path / "b", rate=0)
    with pytest.raises(BagError, match="clock must be"):
        play(tmp_path / "b", clock="yes")
    with pytest.raises(BagError, match="'/nope' not in bag"):
        play(tmp_path / "b", topics=["/nope"])


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_play_start_paused_then_loop_until_stopped(ros_context, tmp_path):
    from std_srvs.srv import Trigger

    bag = tmp_path / "loop"
    topic = f"{PREFIX}/loop_js"
    with BagWriter(bag) as writer:
        writer.add_topic(topic, "sensor_msgs/msg/JointState", RELIABLE_YAML)
        for i in range(5):
            writer.write_message(topic, _joint_state(i), 1_000_000 * i)
    listener = rclpy.create_node("loop_listener", context=ros_context)
    got = []
    stop = threading.Event()

    def on_msg(msg):
        got.append(round(unpack_by_name(msg, ["joint1"], "position")[0]))
        if len(got) >= 12:
            stop.set()

    listener.create_subscription(JointState, topic, on_msg, QoSProfile(depth=100))
    player = f"player{os.getpid()}"
    client = listener.create_client(Trigger, f"/{player}/resume")
    result = {}

    def run():
        result["counts"] = play(bag, loop=True, context=ros_context, start_paused=True,
                                node_name=player, stop_event=stop, expect_subscribers=1,
                                subscriber_timeout=10.0)

    thread = threading.Thread(target=run, daemon=True)
    try:
        with _Spinner(ros_context, listener):
            thread.start()
            assert client.wait_for_service(timeout_sec=10.0)
            time.sleep(0.5)
            assert got == []  # paused: nothing published yet
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + 10.0
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            assert future.done() and future.result().success
            thread.join(timeout=20.0)
            assert not thread.is_alive(), "play did not stop on stop_event"
    finally:
        stop.set()
        listener.destroy_node()
    assert got[:12] == [0, 1, 2, 3, 4] * 2 + [0, 1]
    assert result["counts"][topic] >= 12
