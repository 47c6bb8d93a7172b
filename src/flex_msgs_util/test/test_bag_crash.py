"""Crash safety of bags: the flush bounds of BagWriter, a SIGKILLed recorder, reindex.

Files are read back with ``rosbags`` and ``mcap.reader.make_reader``, which share no code
with the writer; the killed recorder is a real subprocess killed with SIGKILL.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from mcap.reader import make_reader
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader, AnyReaderError
from sensor_msgs.msg import JointState

from flex_msgs_util.bag import BagError, BagReader, BagWriter, bag_info, reindex, serialize
from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns, unpack_by_name
from flex_msgs_util.testing import wait_until

ROOT = Path(__file__).resolve().parents[3]
PREFIX = f"/c{os.getpid()}"
#: Delivery and scheduling margin [s] on top of max_unflushed_s in the kill test.
DELIVERY_MARGIN_S = 0.3


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT / "src" / "flex_msgs_util")] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def _js(i, stamp_ns):
    return pack_joint_state(["joint1", "joint2"], position=[float(i), 0.0], stamp_ns=stamp_ns)


def _readable_count(path, tmp_path):
    """Messages a reader gets from a copy of the file as it is on disk now."""
    copy = tmp_path / f"copy_{time.monotonic_ns()}.mcap"
    shutil.copy(path, copy)
    try:
        return BagReader(copy).count()
    finally:
        copy.unlink()


def _metadata(bag):
    with open(Path(bag) / "metadata.yaml", encoding="utf-8") as fh:
        return yaml.safe_load(fh)["rosbag2_bagfile_information"]


# --------------------------------------------------------------------------- BagWriter bounds


def test_metadata_yaml_exists_from_creation(tmp_path):
    writer = BagWriter(tmp_path / "fresh")
    try:
        meta = _metadata(tmp_path / "fresh")
        assert meta["relative_file_paths"] == ["fresh_0.mcap"]
        assert meta["message_count"] == 0 and meta["topics_with_message_count"] == []
    finally:
        writer.close()


def test_open_chunk_is_flushed_after_max_unflushed_wall_time(tmp_path):
    """One message and then silence: the watcher thread hands its chunk to the OS."""
    writer = BagWriter(tmp_path / "idle", max_unflushed_s=0.2)
    try:
        writer.add_topic("/js", "sensor_msgs/msg/JointState")
        writer.write("/js", serialize(_js(0, 5)), 5)
        assert writer.unflushed_count == 1
        # Never flushed without the time bound: the chunk is far from full (256 KiB).
        assert wait_until(lambda: _readable_count(writer.path, tmp_path) == 1, 20.0)
        assert writer.unflushed_count == 0
        # metadata.yaml follows (what is on disk), without any further write.
        assert wait_until(lambda: _metadata(tmp_path / "idle")["message_count"] == 1, 20.0)
        meta = _metadata(tmp_path / "idle")
        assert meta["topics_with_message_count"][0]["topic_metadata"]["name"] == "/js"
    finally:
        writer.close()


def test_metadata_refreshed_while_recording_keeps_the_offered_qos_without_parsing_it(
        tmp_path, monkeypatch):
    """metadata.yaml is rewritten several times a second while recording; each topic's
    offered QoS profiles are parsed once, when the topic is added (a refresh that parsed
    them again cost the recorder tens of ms per second of pure-Python YAML)."""
    from flex_msgs_util.bag import metadata as metadata_module

    qos = (QoSProfile(depth=7), QoSProfile(depth=100))
    writer = BagWriter(tmp_path / "qos", max_unflushed_s=0.05)
    try:
        writer.add_topic("/js", "sensor_msgs/msg/JointState", list(qos))
        writer.add_topic("/free", "sensor_msgs/msg/JointState")  # no profile: ''
        parsed_text = []
        original = metadata_module._parse_qos_list

        def watch(text, *args):
            if isinstance(text, str) and text:
                parsed_text.append(text)
            return original(text, *args)

        monkeypatch.setattr(metadata_module, "_parse_qos_list", watch)
        for k in range(5):
            writer.write("/js", serialize(_js(k, k)), k * 1_000_000)
            time.sleep(0.08)  # the watcher flushes and refreshes metadata.yaml meanwhile
        assert wait_until(lambda: _metadata(tmp_path / "qos")["message_count"] == 5, 20.0)
        by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                    for t in _metadata(tmp_path / "qos")["topics_with_message_count"]}
        assert [p["depth"] for p in by_topic["/js"]] == [7, 100]
        assert by_topic["/free"] == []
        assert parsed_text == []
    finally:
        writer.close()
    # and the closed bag says the same
    by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                for t in _metadata(tmp_path / "qos")["topics_with_message_count"]}
    assert [p["depth"] for p in by_topic["/js"]] == [7, 100]


def test_chunk_is_flushed_once_it_spans_max_unflushed_log_time(tmp_path):
    """Log time crossing the bound flushes at once, in write() (wall bound out of reach)."""
    writer = BagWriter(tmp_path / "span", max_unflushed_s=30.0)
    try:
        writer.add_topic("/js", "sensor_msgs/msg/JointState")
        for k in range(30):  # log times 0 .. 29 s: the chunk spans less than 30 s
            writer.write("/js", serialize(_js(k, k)), k * 1_000_000_000)
        assert _readable_count(writer.path, tmp_path) == 0
        writer.write("/js", serialize(_js(30, 30)), 30 * 1_000_000_000)
        assert _readable_count(writer.path, tmp_path) == 31
        assert writer.flush_count == 1
    finally:
        writer.close()


def test_writes_do_not_touch_the_file_until_a_chunk_closes(tmp_path):
    """No per-message write/flush to the OS: the file does not grow while a chunk fills."""
    writer = BagWriter(tmp_path / "cheap", chunk_size=64 * 1024 * 1024, max_unflushed_s=60.0)
    try:
        writer.add_topic("/js", "sensor_msgs/msg/JointState")
        data = serialize(_js(1, 1))
        size0 = os.stat(writer.path).st_size
        for k in range(2000):
            writer.write("/js", data, 1_000_000 + k)
        assert os.stat(writer.path).st_size == size0
        writer.flush()
        assert os.stat(writer.path).st_size > size0
        assert _readable_count(writer.path, tmp_path) == 2000
    finally:
        writer.close()


def test_bag_writer_throughput(tmp_path):
    """Messages/s BagWriter sustains for a stack-sized JointState (printed with -s)."""
    names = [f"j{i}" for i in range(12)]
    msg = pack_joint_state(names, position=[0.1] * 12, velocity=[0.2] * 12,
                           effort=[0.3] * 12, stamp_ns=1)
    data = serialize(msg)
    n = 20_000
    writer = BagWriter(tmp_path / "rate")
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    t0 = time.perf_counter()
    for k in range(n):  # 1 kHz of sim time: 20 s of log time, 40 chunks by the time bound
        writer.write("/joint_states", data, k * 1_000_000, 1)
    elapsed = time.perf_counter() - t0
    writer.close()
    rate = n / elapsed
    print(f"\nBagWriter: {n} JointState messages ({len(data)} B) in {elapsed:.3f} s = "
          f"{rate:,.0f} messages/s, {writer.flush_count} chunks")
    reader = BagReader(tmp_path / "rate")
    assert reader.complete and reader.topics()[0].count == n
    assert writer.flush_count >= 39  # the 0.5 s log-time bound closed the chunks


# --------------------------------------------------------------------------- SIGKILL


@pytest.mark.ros
@pytest.mark.timeout(240)
@pytest.mark.parametrize("log_time", ["sim", "receive"])
def test_sigkilled_recorder_loses_at_most_max_unflushed(ros_context, tmp_path, log_time):
    """Kill -9 the recorder under a steady ~200 Hz publisher: bound the loss; reindex."""
    out = tmp_path / "killed"
    topic = f"{PREFIX}/steady_{log_time}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flex_msgs_util.recorder_node", "--ros-args",
         "-p", f"output:={out}", "-p", "discovery_period:=0.05",
         "-p", "max_unflushed_s:=0.5", "-p", f"log_time:={log_time}"],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node(f"steady_talker_{log_time}", context=ros_context)
    sent = []  # (index, stamp_ns)
    try:
        pub = node.create_publisher(JointState, topic, QoSProfile(depth=100))
        assert wait_until(lambda: pub.get_subscription_count() > 0, 60.0), \
            "recorder process did not subscribe"
        t0 = time.monotonic_ns()
        i = 0
        # Stamps: a sim clock that starts near 0 and runs at wall rate.
        while time.monotonic_ns() - t0 < 3_000_000_000:
            stamp = 1_000_000_000 + time.monotonic_ns() - t0
            pub.publish(_js(i, stamp))
            sent.append((i, stamp))
            i += 1
            time.sleep(0.005)
        stamp = 1_000_000_000 + time.monotonic_ns() - t0
        pub.publish(_js(i, stamp))
        sent.append((i, stamp))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
    log = proc.stdout.read()
    assert proc.returncode == -signal.SIGKILL, log

    # the killed bag: metadata.yaml present, no footer (footer-based readers refuse it)
    meta = _metadata(out)
    mcap_file = out / "killed_0.mcap"
    assert meta["relative_file_paths"] == [mcap_file.name]
    with open(mcap_file, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - any error
        list(make_reader(fh).iter_messages())
    with pytest.raises(AnyReaderError, match="magic"), AnyReader([out]) as r:
        list(r.messages())

    # what the stream fallback reads: a gap-free run of what was sent, up to near the kill
    reader = BagReader(out)
    assert not reader.complete
    got = [(round(unpack_by_name(msg, ["joint1"], "position")[0]),
            stamp_to_ns(msg.header.stamp), log_t)
           for _, msg, log_t in reader.decoded_messages([topic])]
    assert got, log
    indices = [g[0] for g in got]
    assert indices == list(range(indices[0], indices[0] + len(got)))
    stamps = dict(sent)
    assert all(stamps[k] == s for k, s, _ in got)
    if log_time == "sim":
        assert [g[2] for g in got] == [g[1] for g in got]  # log time = header stamp
    loss_s = (sent[-1][1] - max(g[1] for g in got)) * 1e-9
    rate = (len(sent) - 1) / ((sent[-1][1] - sent[0][1]) * 1e-9)
    print(f"\nSIGKILL ({log_time} log time): {len(got)} of {len(sent)} messages readable, "
          f"loss {loss_s:.3f} s of {rate:.0f} Hz data (bound 0.5 s + {DELIVERY_MARGIN_S} s "
          "margin)")
    assert loss_s <= 0.5 + DELIVERY_MARGIN_S
    # refreshed while recording; it describes data on disk
    on_disk = {t["topic_metadata"]["name"]: t["message_count"]
               for t in meta["topics_with_message_count"]}
    assert 0 < on_disk[topic] <= len(got)

    # reindex: complete file, fresh metadata.yaml, original kept
    result = reindex(out)
    assert result["rewritten"] == [str(mcap_file)]
    assert Path(result["originals"][0]) == out / "killed_0.mcap.orig"
    assert (out / "killed_0.mcap.orig").is_file()
    assert result["topics"][topic] == len(got)
    with open(mcap_file, "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    assert counts[topic] == len(got)
    with AnyReader([out]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        back = [(round(r.deserialize(raw, c.msgtype).position[0]), t)
                for c, t, raw in r.messages(connections=conns)]
    assert back == [(k, log_t) for k, _, log_t in got]
    assert _metadata(out)["message_count"] == result["message_count"]
    assert bag_info(out)["complete"]


# --------------------------------------------------------------------------- reindex


def _write_time_ordered(directory, n=200, chunk_size=1024):
    with BagWriter(directory, chunk_size=chunk_size, max_unflushed_s=60.0) as writer:
        writer.add_topic("/js", "sensor_msgs/msg/JointState")
        writer.add_topic("/other", "sensor_msgs/msg/JointState")
        for i in range(n):
            t = 1_000_000_000 + 10_000_000 * i
            writer.write("/js" if i % 3 else "/other", serialize(_js(i, t)), t, t - 7)


def test_reindex_file_truncated_mid_chunk(tmp_path):
    _write_time_ordered(tmp_path / "full")
    src = tmp_path / "full" / "full_0.mcap"
    data = src.read_bytes()
    with open(src, "rb") as fh:
        reader = make_reader(fh)
        chunks = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        original = [(ch.topic, m.log_time, m.publish_time, m.data)
                    for _, ch, m in reader.iter_messages(log_time_order=True)]
    k = len(chunks) // 2
    cut = chunks[k].chunk_start_offset + chunks[k].chunk_length // 2  # inside chunk k
    # the writer wrote in time order: chunks 0 .. k-1 hold exactly the messages up to
    expected = [m for m in original if m[1] <= chunks[k - 1].message_end_time]
    assert 0 < len(expected) < len(original)

    bag = tmp_path / "cut"
    bag.mkdir()
    (bag / "cut_0.mcap").write_bytes(data[:cut])
    result = reindex(bag)
    assert result["truncated"] and result["message_count"] == len(expected)
    assert (bag / "cut_0.mcap.orig").read_bytes() == data[:cut]
    with open(bag / "cut_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(expected)
        got = [(ch.topic, m.log_time, m.publish_time, m.data)
               for _, ch, m in reader.iter_messages(log_time_order=True)]
    assert got == expected
    with AnyReader([bag]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == {
            t: sum(1 for m in expected if m[0] == t) for t in ("/js", "/other")}
        assert [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()] == [
            (m[0], m[1], m[3]) for m in expected]
    meta = _metadata(bag)
    assert meta["message_count"] == len(expected)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == expected[0][1]
    assert meta["duration"]["nanoseconds"] == expected[-1][1] - expected[0][1]
    # complete now: a second reindex rewrites nothing
    again = reindex(bag)
    assert again["rewritten"] == [] and again["message_count"] == len(expected)


def test_reindex_bare_file_and_existing_orig(tmp_path):
    _write_time_ordered(tmp_path / "full", n=60)
    data = (tmp_path / "full" / "full_0.mcap").read_bytes()
    loose = tmp_path / "loose"
    loose.mkdir()
    f = loose / "part.mcap"
    f.write_bytes(data[: len(data) * 3 // 4])
    result = reindex(f)
    assert result["rewritten"] == [str(f)] and result["message_count"] > 0
    assert _metadata(loose)["relative_file_paths"] == ["part.mcap"]
    with AnyReader([loose]) as r:
        assert sum(1 for _ in r.messages()) == result["message_count"]
    # an unfinished file whose .orig exists already is refused (nothing overwritten)
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"part\.mcap\.orig already exists"):
        reindex(f)
    assert f.read_bytes() == data[: len(data) // 2]


def test_reindex_replaces_a_broken_metadata_yaml(tmp_path):
    _write_time_ordered(tmp_path / "b", n=30)
    (tmp_path / "b" / "metadata.yaml").write_text("rosbag2_bagfile_information: [", "utf-8")
    with pytest.raises(BagError, match="not valid YAML"):
        BagReader(tmp_path / "b")
    result = reindex(tmp_path / "b")
    assert result["rewritten"] == []  # the file was complete
    assert BagReader(tmp_path / "b").count() == 30
    assert _metadata(tmp_path / "b")["message_count"] == 30
