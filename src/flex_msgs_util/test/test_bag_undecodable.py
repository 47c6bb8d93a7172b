"""Undecodable messages in a bag: every reader skips and counts them and goes on.

A bag records what the wire carried, and a foreign publisher may put bytes on a topic
that are no valid CDR of its type. The bag here is written with BagWriter: valid
JointStates on /joint_states with malformed payloads of several kinds among them (raw
bytes, as a recorder would have written them), and a clean /reference.
"""

import json
import logging
import os

import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from flex_msgs_util.bag import (  # noqa: E402
    BagReader,
    BagWriter,
    bag_info,
    format_bag_info,
    serialize,
)
from flex_msgs_util.msgs import message_to_dict, pack_joint_state, stamp_to_ns  # noqa: E402

JOINTS = ["joint1", "joint2", "joint1_rotor", "joint2_rotor"]
N_VALID = 40


def _state(i):
    return pack_joint_state(JOINTS, position=[0.01 * i, -0.02 * i, 0.0, 1.0],
                            velocity=[1.0, 2.0, 3.0, 4.0], effort=[0.0, 0.1, i, -1.0],
                            stamp_ns=1_000_000 * i)


def _many_names():
    """A JointState with the stack's 14 names, cut inside its names: the C typesupport
    prints "sequence size exceeds remaining buffer" before rclpy raises."""
    names = [f"joint{i}_link_mode_{j}" for i in (1, 2) for j in range(7)]
    return serialize(pack_joint_state(names, position=[0.0] * 14, stamp_ns=3))[:30]


def _malformed():
    """Payloads rmw's CDR reader refuses, each checked here against rclpy itself."""
    good = serialize(_state(7))
    cases = [
        _many_names(),                         # a sequence longer than the buffer
        b"",                                   # nothing at all
        good[:3],                              # cut inside the encapsulation header
        good[:30],                             # cut inside the names
        good[:-9],                             # cut inside the last array
        b"\x00\x01\x00\x00" + b"\xff" * 12,    # a stamp, then a frame id running past the end
        bytes(range(7, 47)),                   # not CDR at all
    ]
    for data in cases:
        with pytest.raises(RuntimeError):  # rclpy's RMWError: "failed to deserialize"
            deserialize_message(data, JointState)
    return cases


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """The bag, the valid messages written (log time -> message dict) and the bad count."""
    path = tmp_path_factory.mktemp("undecodable") / "bag"
    bad = _malformed() * 3
    valid, n_bad = {}, 0
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/reference", "trajectory_msgs/msg/JointTrajectory")
        for i in range(N_VALID):
            t = 1_000_000 * i
            w.write_message("/joint_states", _state(i), t)
            valid[t] = message_to_dict(_state(i))
            if i % 2 == 0 and i // 2 < len(bad):
                w.write("/joint_states", bad[i // 2], t + 500_000)  # between two states
                n_bad += 1
        for i in range(5):
            ref = JointTrajectory()
            ref.header.stamp.nanosec = i
            w.write_message("/reference", ref, 10 * i)
    return path, valid, n_bad


def test_decoded_messages_skip_and_count_and_warn_once(bag, caplog, capfd):
    path, valid, n_bad = bag
    reader = BagReader(path)
    with caplog.at_level(logging.WARNING, logger="flex_msgs_util.bag"):
        got = [(t, lt, message_to_dict(m)) for t, m, lt in reader.decoded_messages()]
    assert capfd.readouterr().err == ""  # nor the typesupport's line per malformed buffer
    states = [(lt, d) for t, lt, d in got if t == "/joint_states"]
    assert states == sorted(valid.items())  # every valid one, in order, nothing else
    assert sum(t == "/reference" for t, _, _ in got) == 5
    assert reader.undecodable == {"/joint_states": n_bad}
    assert reader.undecodable_count == n_bad
    assert [r.getMessage() for r in caplog.records] == [
        f"bag {path}: {n_bad} undecodable messages skipped (/joint_states: {n_bad}; bytes "
        "that are no valid CDR of the topic's type)"]
    # a second pass (one topic) counts nothing twice and warns no more
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="flex_msgs_util.bag"):
        again = [lt for _, _, lt in reader.decoded_messages("/joint_states")]
    assert again == sorted(valid) and reader.undecodable_count == n_bad
    assert caplog.records == []
    # the raw messages are all there, as recorded
    assert reader.count("/joint_states") == N_VALID + n_bad
    assert sum(1 for _ in reader.messages("/joint_states")) == N_VALID + n_bad


def test_a_reader_that_stops_early_counts_what_it_read(bag, caplog):
    path, _, _ = bag
    reader = BagReader(path)
    with caplog.at_level(logging.WARNING, logger="flex_msgs_util.bag"):
        gen = reader.decoded_messages("/joint_states")
        first = [stamp_to_ns(next(gen)[1].header.stamp) for _ in range(3)]
        gen.close()
    assert first == [0, 1_000_000, 2_000_000]
    assert reader.undecodable == {"/joint_states": 1}  # the one between states 0 and 1
    assert len(caplog.records) == 1
    assert "1 undecodable message skipped" in caplog.records[0].getMessage()


def test_bag_info_counts_them_in_both_forms(bag):
    path, _, n_bad = bag
    info = bag_info(path)
    assert info["message_count"] == N_VALID + n_bad + 5
    assert info["undecodable_count"] == n_bad
    assert info["topics"]["/joint_states"]["undecodable"] == n_bad
    assert info["topics"]["/reference"]["undecodable"] == 0
    assert json.loads(json.dumps(info))["undecodable_count"] == n_bad
    text = format_bag_info(info)
    assert f"Undecodable:       {n_bad} (skipped by the readers" in text
    assert (f"Topic: /joint_states | Type: sensor_msgs/msg/JointState | Count: "
            f"{N_VALID + n_bad} | Undecodable: {n_bad} | Frequency:") in text
    assert "Topic: /reference | Type: trajectory_msgs/msg/JointTrajectory | Count: 5 | " \
           "Frequency:" in text
    unchecked = bag_info(path, check_decoding=False)
    assert unchecked["undecodable_count"] is None
    assert "Undecodable:       not checked" in format_bag_info(unchecked)


def test_a_clean_bag_reports_zero(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.write_message("/joint_states", _state(0), 0)
    reader = BagReader(tmp_path / "b")
    assert len(list(reader.decoded_messages())) == 1
    assert reader.undecodable == {} and reader.undecodable_count == 0
    info = bag_info(tmp_path / "b")
    assert info["undecodable_count"] == 0
    assert "Undecodable:       0\n" in format_bag_info(info)


def test_the_typesupport_line_is_held_back_and_other_output_given_back(capfd):
    from flex_msgs_util.bag.cdr import TypesupportStderr

    bad = _many_names()
    with pytest.raises(RuntimeError):
        deserialize_message(bad, JointState)
    printed = capfd.readouterr().err.splitlines()  # why: the typesupport prints (twice)
    assert printed and set(printed) == {"sequence size exceeds remaining buffer"}
    with TypesupportStderr() as quiet:
        with pytest.raises(RuntimeError):
            quiet.call(deserialize_message, bad, JointState)
        assert quiet.call(os.write, 2, b"another line\n") == 13
        msg = quiet.call(deserialize_message, serialize(_state(2)), JointState)
    assert capfd.readouterr().err == "another line\n"
    assert message_to_dict(msg) == message_to_dict(_state(2))
