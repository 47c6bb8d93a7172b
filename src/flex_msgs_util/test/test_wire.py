"""Tests of flex_msgs_util.wire: the control-path CDR codec against rclpy's serializer.

The oracle is ``rclpy.serialization``: ``serialize_message`` trimmed to the exact length
(the shortest prefix that deserializes to the same message: what a subscription receives)
and ``deserialize_message``. rclpy leaves its padding bytes uninitialised, so a byte of
ours may differ from the oracle's only where the oracle itself does not read it (writing
our byte into the oracle's buffer still deserializes to the same message), and ours are
zero there. No ROS context is needed.
"""

import math
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flex_msgs_util.bag.cdr import serialize
from flex_msgs_util.msgs import MessageError, ns_to_stamp, pack_joint_state, unpack_by_name
from flex_msgs_util.names import JOINTS, state_joint_names
from flex_msgs_util.wire import (
    JointStateLayout,
    JointStateReader,
    TrajectoryLayout,
    TrajectoryReader,
    decode_joint_state,
    decode_joint_trajectory,
    read_stamp,
)

STAMPS = [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, -1, -2_500_000_001,
          (2**31 - 1) * 10**9 + 999_999_999]


def _exact(msg) -> bytes:
    """serialize_message trimmed to the shortest prefix that deserializes to ``msg``
    (searched over every length: independent of the code under test; compared by repr,
    which is exact for floats and equal for NaN)."""
    raw = serialize_message(msg)
    cls = type(msg)
    for k in range(4, len(raw) + 1):
        try:
            if repr(deserialize_message(raw[:k], cls)) == repr(msg):
                return raw[:k]
        except Exception:  # noqa: BLE001, S112 - RMWError when truncated
            continue
    raise AssertionError("the oracle's buffer does not deserialize to the message")


def assert_wire_equal(ours: bytes, msg) -> None:
    """``ours`` is the oracle's exact serialization of ``msg`` up to rclpy's padding."""
    ref = _exact(msg)
    assert isinstance(ours, bytes)
    assert len(ours) == len(ref), (len(ours), len(ref))
    cls = type(msg)
    for i in (i for i in range(len(ref)) if ours[i] != ref[i]):
        probe = bytearray(ref)
        probe[i] = ours[i]
        assert deserialize_message(bytes(probe), cls) == msg, f"byte {i} is not padding"
        assert ours[i] == 0, f"padding byte {i} is {ours[i]}, not 0"
    assert deserialize_message(ours, cls) == msg


def _reference_msg(stamp_ns, pos, vel, acc, names=JOINTS, frame_id=""):
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(names)
    msg.points = [JointTrajectoryPoint(positions=list(pos), velocities=list(vel),
                                       accelerations=list(acc), time_from_start=Duration())]
    return msg


# --------------------------------------------------------------------------- encode


@pytest.mark.parametrize("modes", [1, 2, 3, 4])
def test_state_layout_bytes_equal_rclpy(modes):
    names = state_joint_names(modes)
    layout = JointStateLayout(names)
    rng = np.random.default_rng(modes)
    for stamp in STAMPS:
        p, v, e = rng.normal(size=(3, len(names))) * 10.0 ** rng.integers(-300, 300)
        ours = layout.encode(stamp, p, v, e)
        assert_wire_equal(ours, pack_joint_state(names, p, v, e, stamp_ns=stamp))
    assert layout.size == len(ours)


def test_torque_layout_bytes_equal_rclpy():
    layout = JointStateLayout(JOINTS, ("effort",))
    rng = np.random.default_rng(7)
    for stamp in STAMPS:
        u = rng.normal(size=2)
        assert_wire_equal(layout.encode(stamp, u), pack_joint_state(JOINTS, effort=u,
                                                                    stamp_ns=stamp))
    # the special values that must survive bit for bit
    for u in ([0.0, -0.0], [5e-324, -1.7976931348623157e308]):
        ours = layout.encode(3, u)
        assert_wire_equal(ours, pack_joint_state(JOINTS, effort=u, stamp_ns=3))
        assert [math.copysign(1, x) for x in decode_joint_state(ours).effort] == [
            math.copysign(1, x) for x in u]


@pytest.mark.parametrize("frame_id", ["", "b", "base", "base_link"])
def test_layouts_with_a_frame_id_and_field_subsets_equal_rclpy(frame_id):
    """Every alignment of the arrays (the frame id shifts them) and every field subset."""
    rng = np.random.default_rng(len(frame_id))
    for fields in (("position",), ("velocity", "effort"), ("position", "effort")):
        layout = JointStateLayout(["a", "bb", "ccc"], fields, frame_id=frame_id)
        arrays = rng.normal(size=(len(fields), 3))
        kw = dict(zip(fields, arrays, strict=True))
        want = pack_joint_state(["a", "bb", "ccc"], **kw, stamp_ns=42, frame_id=frame_id)
        assert_wire_equal(layout.encode(42, *arrays), want)
    ref = TrajectoryLayout(["j1", "joint_two", "x"], frame_id=frame_id)
    pos, vel, acc = rng.normal(size=(3, 3))
    assert_wire_equal(ref.encode(-7, pos, vel, acc),
                      _reference_msg(-7, pos, vel, acc, ["j1", "joint_two", "x"], frame_id))


def test_reference_layout_bytes_equal_rclpy():
    layout = TrajectoryLayout(JOINTS)
    rng = np.random.default_rng(3)
    for stamp in STAMPS:
        pos, vel, acc = rng.normal(size=(3, 2))
        assert_wire_equal(layout.encode(stamp, pos, vel, acc),
                          _reference_msg(stamp, pos, vel, acc))


def test_cdr_serialize_is_what_a_subscription_receives():
    """bag.cdr.serialize trims rclpy's estimate (8 bytes too long for a torque message)."""
    for msg in (pack_joint_state(JOINTS, effort=[1.0, 2.0], stamp_ns=5), JointState(),
                _reference_msg(1, [1, 2], [3, 4], [5, 6])):
        assert serialize(msg) == _exact(msg)
        assert len(serialize_message(msg)) >= len(_exact(msg))


def test_encode_refuses_bad_values_naming_the_field_and_joint():
    layout = JointStateLayout(state_joint_names(2))
    n = len(layout.names)
    ok = np.zeros(n)
    bad = ok.copy()
    bad[3] = math.nan
    with pytest.raises(MessageError, match=r"velocity\['joint2_rotor'\] is not finite"):
        layout.encode(0, ok, bad, ok)
    bad[3] = -math.inf
    with pytest.raises(MessageError, match=r"effort\['joint2_rotor'\] is not finite"):
        layout.encode(0, ok, ok, bad)
    with pytest.raises(MessageError, match=r"position has shape \(3,\), expected \(8,\)"):
        layout.encode(0, ok[:3], ok, ok)
    with pytest.raises(MessageError, match="expected 3 arrays"):
        layout.encode(0, ok, ok)
    with pytest.raises(MessageError, match="stamp_ns must be an integer"):
        layout.encode(0.5, ok, ok, ok)
    with pytest.raises(MessageError, match="out of range"):
        layout.encode(2**31 * 10**9, ok, ok, ok)
    with pytest.raises(MessageError, match="'joint1' appears more than once"):
        JointStateLayout(["joint1", "joint1"])
    with pytest.raises(MessageError, match="fields must be distinct"):
        JointStateLayout(JOINTS, ("effort", "torque"))
    ref = TrajectoryLayout(JOINTS)
    with pytest.raises(MessageError, match=r"accelerations\['joint2'\] is not finite"):
        ref.encode(0, [0, 0], [0, 0], [0, math.inf])
    # a refused encode leaves the template as it was
    good = layout.encode(9, ok + 1, ok + 2, ok + 3)
    with pytest.raises(MessageError):
        layout.encode(10, ok, bad, ok)
    assert layout.encode(9, ok + 1, ok + 2, ok + 3) == good


# --------------------------------------------------------------------------- decode


def _foreign_states(rng):
    """Valid JointStates other tools could publish: any frame, order, extra joints,
    missing fields, lengths that disagree with the names."""
    names = state_joint_names(2)
    out = []
    for frame in ("", "base", "a_much_longer_frame_id_"):
        order = list(rng.permutation(len(names)))
        shuffled = [names[i] for i in order]
        extra = [*shuffled, "gripper"]
        vals = rng.normal(size=(3, len(extra)))
        out.append(pack_joint_state(extra, *vals, stamp_ns=int(rng.integers(0, 10**12)),
                                    frame_id=frame))
        out.append(pack_joint_state(shuffled, vals[0][:-1], stamp_ns=17, frame_id=frame))
    odd = JointState()
    odd.name = ["joint1", "joint2"]
    odd.position = [1.0, 2.0, 3.0]  # disagrees with the names: a reader refuses it
    odd.effort = [math.nan]
    out.append(odd)
    out.append(JointState())
    return out


def _same_state(data, msg):
    from flex_msgs_util.msgs import stamp_to_ns

    assert data.stamp_ns == stamp_to_ns(msg.header.stamp)
    assert data.frame_id == msg.header.frame_id
    assert list(data.name) == list(msg.name)
    for f in ("position", "velocity", "effort"):
        np.testing.assert_array_equal(getattr(data, f), np.asarray(getattr(msg, f)))


def test_decode_joint_state_equals_deserialize_message():
    rng = np.random.default_rng(11)
    for msg in _foreign_states(rng):
        for buf in (_exact(msg), serialize_message(msg)):  # exact and rclpy's padded one
            _same_state(decode_joint_state(buf), deserialize_message(buf, JointState))
    layout = JointStateLayout(state_joint_names(3))
    p, v, e = rng.normal(size=(3, 10))
    buf = layout.encode(-5, p, v, e)
    _same_state(decode_joint_state(buf), deserialize_message(buf, JointState))


def test_decode_joint_trajectory_equals_deserialize_message():
    msg = _reference_msg(10**10 + 7, [0.1, 0.2, 0.3], [1, 2, 3], [4, 5, 6],
                         ["j3", "joint1", "joint2"], frame_id="map")
    second = JointTrajectoryPoint(positions=[1.0], velocities=[], accelerations=[],
                                  effort=[9.0, 8.0], time_from_start=Duration(sec=2,
                                                                              nanosec=5))
    msg.points.append(second)
    for m in (msg, JointTrajectory(), _reference_msg(0, [1, 2], [3, 4], [5, 6])):
        for buf in (_exact(m), serialize_message(m)):
            data = decode_joint_trajectory(buf)
            back = deserialize_message(buf, JointTrajectory)
            assert data.stamp_ns == back.header.stamp.sec * 10**9 + back.header.stamp.nanosec
            assert data.frame_id == back.header.frame_id
            assert list(data.joint_names) == list(back.joint_names)
            assert len(data.points) == len(back.points)
            for got, want in zip(data.points, back.points, strict=True):
                for f in ("positions", "velocities", "accelerations", "effort"):
                    np.testing.assert_array_equal(getattr(got, f),
                                                  np.asarray(getattr(want, f)))
                assert got.time_from_start_ns == (want.time_from_start.sec * 10**9
                                                  + want.time_from_start.nanosec)


STATE_WANT = [("position", [*JOINTS, "joint1_rotor"]), ("velocity", ["link2_mode2", "joint2"])]


def test_reader_reads_by_name_on_both_paths_like_unpack_by_name():
    """Our own layout (fast path after the first) and foreign typed layouts (general path)
    give what deserialize_message + unpack_by_name give."""
    reader = JointStateReader(STATE_WANT)
    rng = np.random.default_rng(5)
    layout = JointStateLayout(state_joint_names(2))
    names = state_joint_names(2)
    bufs = [layout.encode(k * 1000, *rng.normal(size=(3, 8))) for k in range(4)]
    msgs = [m for m in _foreign_states(rng)[:6:2]]  # full fields, shuffled, extra joint
    bufs += [_exact(m) for m in msgs] + [bufs[0]]
    for buf in bufs:
        msg = deserialize_message(buf, JointState)
        want = np.concatenate([unpack_by_name(msg, n, f) for f, n in STATE_WANT])
        stamp, got = reader.read(buf)
        assert stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        np.testing.assert_array_equal(got, want)
    # general path for the first buffer of each layout only: ours, 3 foreign, ours again
    assert reader.learned == 5
    assert names == list(deserialize_message(bufs[0], JointState).name)


def test_torque_reader_wants_exactly_the_two_joints_in_any_order():
    reader = JointStateReader([("effort", JOINTS)], exact=JOINTS)
    buf = _exact(pack_joint_state(["joint2", "joint1"], effort=[0.5, -0.25], stamp_ns=3))
    assert reader.read(buf)[0] == 3
    np.testing.assert_array_equal(reader.read(buf)[1], [-0.25, 0.5])
    for names, effort, match in (
            ([*JOINTS, "joint3"], [0.1, 0.2, 0.3], "expected exactly the joints"),
            (["joint1", "elbow"], [0.1, 0.2], "expected exactly the joints"),
            (["joint1"], [0.1], "expected exactly the joints")):
        msg = JointState(name=names, effort=effort)
        with pytest.raises(MessageError, match=match):
            reader.read(_exact(msg))
    short = JointState(name=list(JOINTS), effort=[0.1])
    with pytest.raises(MessageError, match=r"JointState\.effort has length 1, expected 2"):
        reader.read(_exact(short))


def test_trajectory_reader_reads_by_name_and_checks_the_point():
    reader = TrajectoryReader(JOINTS)
    ours = TrajectoryLayout(JOINTS).encode(8, [1, 2], [3, 4], [5, 6])
    theirs = _exact(_reference_msg(9, [20, 10, 0], [40, 30, 0], [60, 50, 0],
                                   ["joint2", "joint1", "wrist"], frame_id="base"))
    assert reader.read(ours)[0] == 8
    np.testing.assert_array_equal(reader.read(ours)[1], [1, 2, 3, 4, 5, 6])
    stamp, got = reader.read(theirs)
    assert stamp == 9
    np.testing.assert_array_equal(got, [10, 20, 30, 40, 50, 60])
    assert reader.learned == 2
    two = _reference_msg(1, [1, 2], [3, 4], [5, 6])
    two.points.append(two.points[0])
    for msg, match in (
            (two, "expected exactly one point, got 2"),
            (JointTrajectory(), "expected exactly one point, got 0"),
            (_reference_msg(1, [1, 2], [3], [5, 6]), "velocities has 1 values for 2 joint"),
            (_reference_msg(1, [1, 2], [3, 4], [5, 6], ["joint1", "elbow"]),
             "joint 'joint2' missing from joint_names"),
            (_reference_msg(1, [1, 2], [3, 4], [5, 6], ["joint1", "joint1"]),
             "'joint1' appears more than once"),
            (_reference_msg(1, [1, math.nan], [3, 4], [5, 6]),
             r"positions\['joint2'\] is not finite")):
        with pytest.raises(MessageError, match=match):
            reader.read(_exact(msg))


# --------------------------------------------------------------------------- malformed


def _set_double(buf, offset, value):
    b = bytearray(buf)
    struct.pack_into("<d", b, offset, value)
    return bytes(b)


def test_non_finite_values_are_refused_on_the_fast_path_with_their_name():
    names = state_joint_names(2)
    layout = JointStateLayout(names)
    reader = JointStateReader([("position", names), ("velocity", names)])
    good = layout.encode(1000, np.arange(8.0), np.arange(8.0), np.zeros(8))
    reader.read(good)  # learned: the next buffers take the fast path
    msg = pack_joint_state(names, np.arange(8.0), np.arange(8.0), np.zeros(8), stamp_ns=1000)
    for field, joint in (("position", "joint1"), ("velocity", "link2_mode2"),
                         ("position", "joint2_rotor")):
        for bad in (math.nan, math.inf, -math.inf):
            getattr(msg, field)[names.index(joint)] = bad
            buf = _exact(msg)
            assert len(buf) == len(good)
            with pytest.raises(MessageError, match=rf"JointState\.{field}\['{joint}'\] is not "
                               "finite"):
                reader.read(buf)
            getattr(msg, field)[names.index(joint)] = 1.0
    effort_nan = _exact(pack_joint_state(names, np.arange(8.0), np.arange(8.0),
                                         np.zeros(8), stamp_ns=1000))
    assert reader.read(effort_nan)[0] == 1000  # a field not read is not checked (as today)
    assert reader.learned == 1 + 9  # each refusal went through the general path


def test_bad_stamps_are_refused_on_both_paths():
    layout = JointStateLayout(JOINTS, ("effort",))
    reader = JointStateReader([("effort", JOINTS)], exact=JOINTS)
    good = layout.encode(5, [1.0, 2.0])
    reader.read(good)
    bad = bytearray(good)
    struct.pack_into("<I", bad, 8, 1_000_000_000)
    for r in (reader, JointStateReader([("effort", JOINTS)])):  # fast, then general path
        with pytest.raises(MessageError, match=r"header\.stamp\.nanosec must be in \[0, 1e9\), "
                           "got 1000000000"):
            r.read(bytes(bad))
    with pytest.raises(MessageError, match="nanosec"):
        read_stamp(bytes(bad))
    assert read_stamp(good) == 5
    with pytest.raises(MessageError, match="truncated"):
        read_stamp(good[:11])


def test_every_truncation_is_refused():
    names = state_joint_names(2)
    state = JointStateLayout(names).encode(1, *np.ones((3, 8)))
    ref = TrajectoryLayout(JOINTS).encode(1, [1, 2], [3, 4], [5, 6])
    torque = JointStateLayout(JOINTS, ("effort",)).encode(1, [1, 2])
    cases = [(state, JointStateReader([("effort", names)]), decode_joint_state),
             (torque, JointStateReader([("effort", JOINTS)], exact=JOINTS),
              decode_joint_state),
             (ref, TrajectoryReader(JOINTS), decode_joint_trajectory)]
    for buf, reader, decode in cases:
        reader.read(buf)
        for k in range(len(buf)):
            with pytest.raises(MessageError):
                decode(buf[:k])
            with pytest.raises(MessageError):
                reader.read(buf[:k])


def test_garbage_and_flipped_bytes_never_raise_anything_but_message_error():
    """Random buffers and single-byte corruptions of good ones: a MessageError, or (when
    rclpy also reads the result) the values rclpy reads."""
    rng = np.random.default_rng(2024)
    names = state_joint_names(2)
    good = JointStateLayout(names).encode(77, *rng.normal(size=(3, 8)))
    readers = [JointStateReader([("position", names)]), JointStateReader()]
    for r in readers:
        r.read(good)
    for _ in range(300):
        n = int(rng.integers(0, 400))
        junk = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        if rng.random() < 0.5 and n >= 4:
            junk = b"\x00\x01\x00\x00" + junk[4:]
        for fn in (decode_joint_state, decode_joint_trajectory, *(r.read for r in readers)):
            try:
                fn(junk)
            except MessageError:
                pass
    for i in range(len(good)):
        flipped = bytearray(good)
        flipped[i] ^= 0xFF
        flipped = bytes(flipped)
        try:
            data = decode_joint_state(flipped)
        except MessageError:
            continue
        try:
            back = deserialize_message(flipped, JointState)
        except Exception:  # noqa: BLE001, S112 - rclpy refuses it too
            continue
        if data.stamp_ns >= 0 and back.header.stamp.nanosec < 10**9:
            _same_state(data, back)


def test_other_encapsulations_are_refused_by_name():
    good = JointStateLayout(JOINTS, ("effort",)).encode(1, [1, 2])
    for head in (b"\x00\x00", b"\x00\x07", b"\x01\x00"):
        buf = head + good[2:]
        with pytest.raises(MessageError, match="encapsulation .* is not little-endian CDR"):
            decode_joint_state(buf)
        with pytest.raises(MessageError, match="encapsulation"):
            JointStateReader([("effort", JOINTS)]).read(buf)
    with pytest.raises(MessageError, match="encapsulation missing"):
        decode_joint_state(b"")


def test_lengths_running_past_the_end_are_named():
    good = JointStateLayout(JOINTS, ("effort",)).encode(1, [1, 2])
    names_count = bytearray(good)
    struct.pack_into("<I", names_count, 20, 10**6)  # the name sequence's length
    with pytest.raises(MessageError, match=r"JointState\.name: length 1000000 runs past"):
        decode_joint_state(bytes(names_count))
    string_len = bytearray(good)
    struct.pack_into("<I", string_len, 24, 400)  # name[0]'s length
    with pytest.raises(MessageError, match=r"JointState\.name\[0\]: truncated"):
        decode_joint_state(bytes(string_len))
    no_nul = bytearray(good)
    no_nul[34] = ord("x")  # the NUL of "joint1"
    with pytest.raises(MessageError, match=r"name\[0\]: string of length 7 is not NUL"):
        decode_joint_state(bytes(no_nul))
    not_utf8 = bytearray(good)
    not_utf8[28] = 0xFF
    with pytest.raises(MessageError, match=r"name\[0\]: not UTF-8"):
        decode_joint_state(bytes(not_utf8))


def test_point_stamped_and_clock_bytes_are_rclpys():
    """The plant's monitoring messages as the chained bag writes them: exactly what a
    subscription receives of the typed message (rclpy's serializer, trimmed to the end)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    from flex_msgs_util.msgs import ns_to_stamp
    from flex_msgs_util.wire import PointStampedLayout, clock_bytes

    layout = PointStampedLayout("base")
    for stamp, p in ((0, (0.0, 0.0, 0.0)), (1_234_567_891, (0.5, -0.25, 1e-9)),
                     (6_000_000_000, (1e3, 2.5, -3.0))):
        msg = PointStamped()
        msg.header.stamp = ns_to_stamp(stamp)
        msg.header.frame_id = "base"
        msg.point.x, msg.point.y, msg.point.z = p
        data = layout.encode(stamp, *p)
        assert_wire_equal(data, msg)
        back = deserialize_message(data, PointStamped)
        assert (back.point.x, back.point.y, back.point.z) == p
        assert_wire_equal(clock_bytes(stamp), Clock(clock=ns_to_stamp(stamp)))
    with pytest.raises(MessageError, match="point"):
        layout.encode(0, 0.0, float("nan"))
