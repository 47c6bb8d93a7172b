"""Serialized CDR of the control-path messages, encoded and decoded without ROS.

The control path (``joint_states``, ``reference``, ``slow_torque``, ``fast_torque``,
``torque_cmd``) sends bytes (``publisher.publish(bytes)``) and receives bytes
(``create_subscription(..., raw=True)``); the publishers stay typed, so every tool sees
``sensor_msgs/JointState`` and ``trajectory_msgs/JointTrajectory`` as before. This module
turns those bytes into arrays and back; ``rclpy.serialization`` is its test oracle.

The format (XCDR1 as rmw_fastrtps writes it): a 4-byte encapsulation header (``00 01 00
00``: little-endian CDR; big-endian buffers, which no x86/ARM host writes, are refused
with a clear error), then the fields in order; a
``uint32`` length before every string (the length counts the terminating NUL) and every
sequence; every primitive aligned to its size counted from the end of the header (float64
to 8; an empty float64 sequence has no padding). Padding bytes carry no information (rclpy's
own ``serialize_message`` leaves them uninitialised; a subscription receives zeros); this
module writes zeros and never reads them.

Encode
    :class:`JointStateLayout` and :class:`TrajectoryLayout` are preassembled messages with
    fixed names and frame id: the bytes are built once, and :meth:`JointStateLayout.encode`
    writes the stamp (``struct.pack_into``) and the values (one numpy assignment through a
    view of the template) and returns a copy. A layout is not thread-safe: one per
    publishing thread.
Decode
    :func:`decode_joint_state` and :func:`decode_joint_trajectory` read any valid message of
    the type (the general CDR reader; what ``deserialize_message`` gives, as plain data).
    :class:`JointStateReader` and :class:`TrajectoryReader` are what the nodes use: they
    read chosen fields of chosen joints **by name** and check them (lengths, duplicates,
    finite values). The first message is read with the general reader, which also learns its
    layout (where the values are, and every byte that is not a value, a stamp or padding);
    each following buffer with the same length and the same structural bytes (same frame id,
    same names in the same order, same array lengths) is read on the fast path: a few slice
    comparisons, one ``numpy.frombuffer`` gather and one finiteness check. Anything else
    (another frame id, joints in another order, extra joints: a typed publisher of another
    tool) goes through the general reader again and becomes the learned layout.
Errors
    A malformed buffer (truncated, an encapsulation other than CDR, a length running past
    the end, a string without its NUL, invalid UTF-8, ``nanosec`` out of range, a wanted
    joint missing or duplicated, a wrong array length, a non-finite value) raises
    :class:`flex_msgs_util.errors.MessageError` naming the field; the nodes count it as
    rejected and never use it. Bytes after the end of the message are ignored (as rclpy
    does: its own serializer leaves up to 8 there).
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .errors import MessageError
from .names import JOINTS

__all__ = [
    "JOINT_STATE_FIELDS",
    "JointStateData",
    "JointStateLayout",
    "JointStateReader",
    "POINT_FIELDS",
    "PointData",
    "PointStampedLayout",
    "TrajectoryData",
    "TrajectoryLayout",
    "TrajectoryReader",
    "clock_bytes",
    "decode_joint_state",
    "decode_joint_trajectory",
    "read_stamp",
    "torque_layout",
    "torque_reader",
]

#: The per-joint float64 sequences of ``sensor_msgs/JointState``, in wire order.
JOINT_STATE_FIELDS = ("position", "velocity", "effort")
#: The float64 sequences of ``trajectory_msgs/JointTrajectoryPoint``, in wire order.
POINT_FIELDS = ("positions", "velocities", "accelerations", "effort")

_NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_ORIGIN = 4  # alignment counts from the end of the encapsulation header
_LE_HEADER = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")


# --------------------------------------------------------------------------- stamps


def _stamp_parts(stamp_ns) -> tuple[int, int]:
    """``(sec, nanosec)`` of an integer stamp [ns] (floor division, as ROS)."""
    if isinstance(stamp_ns, bool):
        raise MessageError(f"stamp_ns must be an integer number of nanoseconds, got "
                           f"{stamp_ns!r}")
    try:
        ns = operator.index(stamp_ns)
    except TypeError:
        raise MessageError(f"stamp_ns must be an integer number of nanoseconds, got "
                           f"{stamp_ns!r}") from None
    sec, nanosec = divmod(ns, _NS_PER_S)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise MessageError(f"stamp_ns {ns} is out of range for builtin_interfaces/Time.sec")
    return sec, nanosec


def _stamp_ns(what: str, sec: int, nanosec: int) -> int:
    if nanosec >= _NS_PER_S:
        raise MessageError(f"{what}.header.stamp.nanosec must be in [0, 1e9), got {nanosec}")
    return sec * _NS_PER_S + nanosec


def _check_encapsulation(buf, what: str) -> None:
    if bytes(buf[:2]) != _LE_HEADER[:2] or len(buf) < 4:
        raise MessageError(f"{what}: encapsulation {bytes(buf[:4]).hex(' ') or 'missing'} is "
                           "not little-endian CDR (expected 00 01 and 2 option bytes, as "
                           "rmw_fastrtps and rmw_cyclonedds write on x86 and ARM hosts)")


def read_stamp(buf, what: str = "message") -> int:
    """The header stamp [ns] of a serialized message that starts with a ``std_msgs/Header``.

    Parameters
    ----------
    buf : bytes-like
        The serialized message, encapsulation header included.
    what : str
        The type's name for the error text.

    Raises
    ------
    MessageError
        Not CDR, shorter than a stamp, or ``nanosec`` out of ``[0, 1e9)``.
    """
    _check_encapsulation(buf, what)
    if len(buf) < 12:
        raise MessageError(f"{what}.header.stamp: truncated ({len(buf)} bytes, a stamp needs "
                           "12)")
    sec, nanosec = _TIME.unpack_from(buf, 4)
    return _stamp_ns(what, sec, nanosec)


# --------------------------------------------------------------------------- general reader


class _Cursor:
    """Reads CDR primitives in order; records the structural byte ranges it passes."""

    def __init__(self, buf, what: str):
        _check_encapsulation(buf, what)
        self.buf, self.what, self.end = buf, what, len(buf)
        self.pos = _ORIGIN
        self.spans = [(0, _ORIGIN)]  # bytes that must match for the fast path

    def _align(self, n: int) -> None:
        self.pos = _ORIGIN + -(-(self.pos - _ORIGIN) // n) * n

    def _need(self, n: int, field: str) -> None:
        if self.pos + n > self.end:
            raise MessageError(f"{self.what}.{field}: truncated (needs {n} bytes at offset "
                               f"{self.pos}, the buffer has {self.end})")

    def _struct(self, a: int, b: int) -> None:
        if self.spans[-1][1] == a:
            self.spans[-1] = (self.spans[-1][0], b)
        else:
            self.spans.append((a, b))

    def u32(self, field: str) -> int:
        """A ``uint32`` length (structural)."""
        self._align(4)
        self._need(4, field)
        (v,) = _U32.unpack_from(self.buf, self.pos)
        self._struct(self.pos, self.pos + 4)
        self.pos += 4
        return v

    def time(self, field: str) -> tuple[int, int]:
        """``(int32 sec, uint32 nanosec)`` (a value, not structural)."""
        self._align(4)
        self._need(8, field)
        v = _TIME.unpack_from(self.buf, self.pos)
        self.pos += 8
        return v

    def count(self, field: str, min_size: int) -> int:
        """A sequence length, checked against what the buffer can still hold."""
        n = self.u32(field)
        if n * min_size > self.end - self.pos:
            raise MessageError(f"{self.what}.{field}: length {n} runs past the end of the "
                               f"{self.end}-byte buffer")
        return n

    def string(self, field: str) -> str:
        n = self.u32(field)
        if n == 0:
            return ""
        self._need(n, field)
        raw = bytes(self.buf[self.pos:self.pos + n])
        if raw[-1] != 0:
            raise MessageError(f"{self.what}.{field}: string of length {n} is not "
                               "NUL-terminated")
        try:
            text = raw[:-1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise MessageError(f"{self.what}.{field}: not UTF-8 ({exc.reason} at byte "
                               f"{exc.start})") from None
        self._struct(self.pos, self.pos + n)
        self.pos += n
        return text

    def strings(self, field: str) -> list[str]:
        n = self.count(field, 4)
        return [self.string(f"{field}[{i}]") for i in range(n)]

    def doubles(self, field: str) -> tuple[int, int]:
        """A float64 sequence: ``(offset of its first value, length)``; values skipped."""
        n = self.count(field, 8)
        if n:
            self._align(8)
            self._need(8 * n, field)
        offset = self.pos
        self.pos += 8 * n
        return offset, n

    def values(self, offset: int, n: int) -> np.ndarray:
        return np.frombuffer(self.buf, "<f8", n, offset).astype(np.float64)


class _Parsed(NamedTuple):
    """A parsed message: its data, the layout of its values and its structural bytes."""

    stamp_ns: int
    frame_id: str
    names: list
    arrays: dict  # field path -> (offset, length)
    spans: list
    cursor: _Cursor


def _parse_joint_state(buf) -> _Parsed:
    c = _Cursor(buf, "JointState")
    stamp = _stamp_ns("JointState", *c.time("header.stamp"))
    frame_id = c.string("header.frame_id")
    names = c.strings("name")
    arrays = {f: c.doubles(f) for f in JOINT_STATE_FIELDS}
    return _Parsed(stamp, frame_id, names, arrays, c.spans, c)


def _parse_trajectory(buf) -> tuple[_Parsed, list]:
    c = _Cursor(buf, "JointTrajectory")
    stamp = _stamp_ns("JointTrajectory", *c.time("header.stamp"))
    frame_id = c.string("header.frame_id")
    names = c.strings("joint_names")
    n_points = c.count("points", 5 * 4)  # 4 empty sequences + a Duration
    arrays, durations = {}, []
    for k in range(n_points):
        for f in POINT_FIELDS:
            arrays[(k, f)] = c.doubles(f"points[{k}].{f}")
        durations.append(c.time(f"points[{k}].time_from_start"))
    return _Parsed(stamp, frame_id, names, arrays, c.spans, c), durations


class JointStateData(NamedTuple):
    """A ``sensor_msgs/JointState`` as plain data (stamp [ns], float64 arrays)."""

    stamp_ns: int
    frame_id: str
    name: tuple
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class PointData(NamedTuple):
    """A ``trajectory_msgs/JointTrajectoryPoint`` as plain data."""

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    time_from_start_ns: int


class TrajectoryData(NamedTuple):
    """A ``trajectory_msgs/JointTrajectory`` as plain data (stamp [ns])."""

    stamp_ns: int
    frame_id: str
    joint_names: tuple
    points: tuple


def decode_joint_state(buf) -> JointStateData:
    """Any serialized ``sensor_msgs/JointState`` as :class:`JointStateData`.

    The values are returned as they are (a typed subscription would give the same): no check
    of lengths, names or finiteness; use :class:`JointStateReader` for that.

    Raises
    ------
    MessageError
        The bytes are no valid CDR JointState (the text names the field).
    """
    p = _parse_joint_state(buf)
    arrays = [p.cursor.values(*p.arrays[f]) for f in JOINT_STATE_FIELDS]
    return JointStateData(p.stamp_ns, p.frame_id, tuple(p.names), *arrays)


def decode_joint_trajectory(buf) -> TrajectoryData:
    """Any serialized ``trajectory_msgs/JointTrajectory`` as :class:`TrajectoryData`.

    Raises
    ------
    MessageError
        The bytes are no valid CDR JointTrajectory (the text names the field), or a
        ``time_from_start.nanosec`` is out of range.
    """
    p, durations = _parse_trajectory(buf)
    points = []
    for k, (sec, nanosec) in enumerate(durations):
        if nanosec >= _NS_PER_S:
            raise MessageError(f"JointTrajectory.points[{k}].time_from_start.nanosec must "
                               f"be in [0, 1e9), got {nanosec}")
        arrays = [p.cursor.values(*p.arrays[(k, f)]) for f in POINT_FIELDS]
        points.append(PointData(*arrays, sec * _NS_PER_S + nanosec))
    return TrajectoryData(p.stamp_ns, p.frame_id, tuple(p.names), tuple(points))


# --------------------------------------------------------------------------- readers


def _index(names, what: str, field: str) -> dict:
    index = {}
    for i, name in enumerate(names):
        if name in index:
            raise MessageError(f"joint {name!r} appears more than once in {what}.{field}")
        index[name] = i
    return index


class _LearnedReader:
    """The fast path shared by the readers: the learned layout of the last good message."""

    what = "message"

    def __init__(self):
        self._len = -1
        self._spans = ()
        self._base = self._span = 0
        self._idx = np.zeros(0, dtype=np.intp)
        self.learned = 0  # messages read on the general path (layout changes)

    def _slots(self, parsed: _Parsed) -> list[int]:  # pragma: no cover - abstract
        """Byte offsets of the wanted values, in output order (checks the message)."""
        raise NotImplementedError

    def _parse(self, buf) -> _Parsed:  # pragma: no cover - abstract
        raise NotImplementedError

    def _general(self, buf) -> tuple[int, np.ndarray]:
        parsed = self._parse(buf)
        slots = self._slots(parsed)
        self.learned += 1
        if slots:
            base = min(slots)
            idx = np.array([(s - base) // 8 for s in slots], dtype=np.intp)
            span = int(idx.max()) + 1
        else:
            base, idx, span = _ORIGIN, np.zeros(0, dtype=np.intp), 0
        values = np.frombuffer(buf, "<f8", span, base)[idx].astype(np.float64)
        self._check_finite(parsed, values)
        self._len, self._base, self._idx, self._span = len(buf), base, idx, span
        self._spans = tuple((a, b, bytes(buf[a:b])) for a, b in parsed.spans)
        return parsed.stamp_ns, values

    def _check_finite(self, parsed, values) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def read(self, buf) -> tuple[int, np.ndarray]:
        """``(stamp_ns, values)`` of one serialized message (see the subclass).

        Raises
        ------
        MessageError
            Malformed bytes or a message that breaks the reader's checks (named).
        """
        if len(buf) == self._len:
            for a, b, seg in self._spans:
                if buf[a:b] != seg:
                    break
            else:
                sec, nanosec = _TIME.unpack_from(buf, 4)
                if nanosec >= _NS_PER_S:
                    raise MessageError(f"{self.what}.header.stamp.nanosec must be in "
                                       f"[0, 1e9), got {nanosec}")
                values = np.frombuffer(buf, "<f8", self._span, self._base)[self._idx]
                # the sum is finite if every value is (a huge finite sum that overflows
                # goes to the general path, which checks each value)
                if math.isfinite(sum(values.tolist())):
                    return sec * _NS_PER_S + nanosec, values
        return self._general(buf)


def _wanted(wanted, what):
    out = []
    for field, names in wanted:
        if isinstance(names, str) or not isinstance(names, Sequence):
            raise MessageError(f"{what} reader: names of {field!r} must be a sequence of "
                               f"str, got {names!r}")
        out.append((field, tuple(names)))
    return tuple(out)


class JointStateReader(_LearnedReader):
    """Chosen fields of chosen joints of serialized ``sensor_msgs/JointState``, by name.

    Parameters
    ----------
    wanted : sequence of (field, names)
        What to read, in output order: e.g. ``[("position", ["joint1", "joint2"])]``;
        ``field`` one of :data:`JOINT_STATE_FIELDS`. Empty: only the stamp and the
        structure are read (and checked).
    exact : sequence of str, optional
        The message must name exactly these joints (any order), e.g. the torque messages.

    Notes
    -----
    As :func:`flex_msgs_util.msgs.unpack_by_name`: any joint order, extra joints allowed
    (unless ``exact``), duplicated names refused, every field read must have one value per
    name, and every value read must be finite.
    """

    what = "JointState"

    def __init__(self, wanted=(), exact=None):
        super().__init__()
        self.wanted = _wanted(wanted, self.what)
        for field, _ in self.wanted:
            if field not in JOINT_STATE_FIELDS:
                raise MessageError(f"field must be one of {JOINT_STATE_FIELDS}, got "
                                   f"{field!r}")
        self.exact = None if exact is None else sorted(exact)

    def _parse(self, buf):
        return _parse_joint_state(buf)

    def _slots(self, p):
        index = _index(p.names, self.what, "name")
        if self.exact is not None and sorted(p.names) != self.exact:
            raise MessageError(f"{self.what}.name {p.names}: expected exactly the joints "
                               f"{self.exact}")
        slots = []
        for field, names in self.wanted:
            offset, n = p.arrays[field]
            if n != len(p.names):
                raise MessageError(f"{self.what}.{field} has length {n}, expected "
                                   f"{len(p.names)} (one per name)")
            for name in names:
                i = index.get(name)
                if i is None:
                    raise MessageError(f"joint {name!r} missing from {self.what}.name "
                                       f"{p.names}")
                slots.append(offset + 8 * i)
        return slots

    def _check_finite(self, p, values):
        k = 0
        for field, names in self.wanted:
            for name in names:
                if not np.isfinite(values[k]):
                    raise MessageError(f"{self.what}.{field}[{name!r}] is not finite "
                                       f"({values[k]})")
                k += 1


class TrajectoryReader(_LearnedReader):
    """Positions, velocities and accelerations of chosen joints of a serialized one-point
    ``trajectory_msgs/JointTrajectory`` (the ``reference``), by name.

    :meth:`read` returns ``(stamp_ns, values)`` with ``values`` the positions, then the
    velocities, then the accelerations of ``names`` (``3 * len(names)`` floats).

    Raises (from :meth:`read`)
    --------------------------
    MessageError
        Not exactly one point, a joint missing or duplicated, a field whose length differs
        from the number of joint names, a non-finite value, malformed bytes.
    """

    what = "JointTrajectory"
    fields = POINT_FIELDS[:3]

    def __init__(self, names):
        super().__init__()
        self.names = _wanted([("joint_names", names)], self.what)[0][1]

    def _parse(self, buf):
        return _parse_trajectory(buf)[0]

    def _slots(self, p):
        n_points = len(p.arrays) // len(POINT_FIELDS)
        if n_points != 1:
            raise MessageError(f"reference: expected exactly one point, got {n_points}")
        index = _index(p.names, self.what, "joint_names")
        slots = []
        for field in self.fields:
            offset, n = p.arrays[(0, field)]
            if n != len(p.names):
                raise MessageError(f"reference: {field} has {n} values for "
                                   f"{len(p.names)} joint names")
            for name in self.names:
                i = index.get(name)
                if i is None:
                    raise MessageError(f"reference: joint {name!r} missing from "
                                       f"joint_names {p.names}")
                slots.append(offset + 8 * i)
        return slots

    def _check_finite(self, p, values):
        k = 0
        for field in self.fields:
            for name in self.names:
                if not np.isfinite(values[k]):
                    raise MessageError(f"reference: {field}[{name!r}] is not finite "
                                       f"({values[k]})")
                k += 1


# --------------------------------------------------------------------------- writers


def _names(names) -> tuple:
    if isinstance(names, str) or not isinstance(names, Sequence | np.ndarray):
        raise MessageError(f"names must be a sequence of joint-name strings, got {names!r}")
    out = []
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name:
            raise MessageError(f"names[{i}] must be a non-empty string, got {name!r}")
        if name in out:
            raise MessageError(f"joint name {name!r} appears more than once in names")
        out.append(name)
    return tuple(out)


class _Writer:
    """Builds a little-endian CDR template."""

    def __init__(self):
        self.buf = bytearray(_LE_HEADER)

    def _align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - _ORIGIN) % n)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def time(self) -> int:
        self._align(4)
        at = len(self.buf)
        self.buf += bytes(8)
        return at

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.buf += data

    def doubles(self, n: int) -> int:
        self.u32(n)
        if n:
            self._align(8)
        at = len(self.buf)
        self.buf += bytes(8 * n)
        return at


class _Template:
    """A preassembled message: stamp at offset 4, the values in 8-byte slots."""

    def __init__(self, writer: _Writer, slots: list, labels: list):
        self._buf = writer.buf
        self._base = min(slots)
        self._idx = np.array([(s - self._base) // 8 for s in slots], dtype=np.intp)
        self._view = np.frombuffer(self._buf, "<f8", int(self._idx.max()) + 1, self._base)
        self._labels = labels  # (field, joint) of each value, for the error text
        self.count = len(slots)
        self.size = len(self._buf)

    def encode_flat(self, stamp_ns, values) -> bytes:
        """The message with ``stamp_ns`` [ns] and ``values`` (every value, in the order of
        the layout's fields, joint by joint within a field).

        Raises
        ------
        MessageError
            A bad stamp, a wrong number of values, or a non-finite value (named).
        """
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (self.count,):
            raise MessageError(f"values: expected {self.count} floats, got shape {v.shape}")
        if not math.isfinite(sum(v.tolist())):  # NaN or ±inf somewhere (or an overflow)
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size == 0:  # finite values whose sum overflows: fine
                return self._write(stamp_ns, v)
            i = int(bad[0])
            field, name = self._labels[i]
            raise MessageError(f"{field}[{name!r}] is not finite ({v[i]})")
        return self._write(stamp_ns, v)

    def _write(self, stamp_ns, v) -> bytes:
        sec, nanosec = _stamp_parts(stamp_ns)
        _TIME.pack_into(self._buf, 4, sec, nanosec)
        self._view[self._idx] = v
        return bytes(self._buf)

    def _encode(self, stamp_ns, arrays, fields, n) -> bytes:
        if len(arrays) != len(fields):
            raise MessageError(f"expected {len(fields)} arrays ({', '.join(fields)}), got "
                               f"{len(arrays)}")
        parts = []
        for field, a in zip(fields, arrays, strict=True):
            a = np.asarray(a, dtype=np.float64)
            if a.shape != (n,):
                raise MessageError(f"{field} has shape {a.shape}, expected ({n},) (one per "
                                   "name)")
            parts.append(a)
        return self.encode_flat(stamp_ns, np.concatenate(parts) if parts else ())


class JointStateLayout(_Template):
    """A preassembled serialized ``sensor_msgs/JointState`` with fixed names.

    Parameters
    ----------
    names : sequence of str
        Joint names (unique, non-empty), in wire order.
    fields : sequence of str
        The fields that carry one value per name (in wire order); the others are empty,
        as ``pack_joint_state(names, effort=...)`` leaves them.
    frame_id : str
        Header frame id.
    """

    def __init__(self, names, fields=JOINT_STATE_FIELDS, frame_id: str = ""):
        self.names = _names(names)
        self.fields = tuple(fields)
        unknown = [f for f in self.fields if f not in JOINT_STATE_FIELDS]
        if unknown or not self.fields or len(set(self.fields)) != len(self.fields):
            raise MessageError(f"fields must be distinct ones of {JOINT_STATE_FIELDS}, got "
                               f"{fields!r}")
        self.fields = tuple(f for f in JOINT_STATE_FIELDS if f in self.fields)
        n = len(self.names)
        if n == 0:
            raise MessageError("names must not be empty")
        w = _Writer()
        w.time()
        w.string(str(frame_id))
        w.u32(n)
        for name in self.names:
            w.string(name)
        slots, labels = [], []
        for f in JOINT_STATE_FIELDS:
            at = w.doubles(n if f in self.fields else 0)
            if f in self.fields:
                slots += [at + 8 * i for i in range(n)]
                labels += [(f, name) for name in self.names]
        super().__init__(w, slots, labels)

    def encode(self, stamp_ns, *arrays) -> bytes:
        """The message with ``stamp_ns`` [ns] and one array per field of the layout (in the
        order of :attr:`fields`, one value per name).

        Raises
        ------
        MessageError
            A bad stamp, a wrong number or shape of arrays, a non-finite value (named).
        """
        return self._encode(stamp_ns, arrays, self.fields, len(self.names))


class TrajectoryLayout(_Template):
    """A preassembled serialized one-point ``trajectory_msgs/JointTrajectory``.

    The point has positions [rad], velocities [rad/s] and accelerations [rad/s²], one per
    joint name, an empty effort and ``time_from_start`` 0 (as
    ``flex_trajectory.interface.pack_reference`` builds it).
    """

    fields = POINT_FIELDS[:3]

    def __init__(self, names, frame_id: str = ""):
        self.names = _names(names)
        n = len(self.names)
        if n == 0:
            raise MessageError("names must not be empty")
        w = _Writer()
        w.time()
        w.string(str(frame_id))
        w.u32(n)
        for name in self.names:
            w.string(name)
        w.u32(1)  # one point
        slots, labels = [], []
        for f in POINT_FIELDS:
            at = w.doubles(n if f in self.fields else 0)
            if f in self.fields:
                slots += [at + 8 * i for i in range(n)]
                labels += [(f, name) for name in self.names]
        w.time()  # time_from_start = 0
        super().__init__(w, slots, labels)

    def encode(self, stamp_ns, positions, velocities, accelerations) -> bytes:
        """The message with ``stamp_ns`` [ns] and the point's three arrays.

        Raises
        ------
        MessageError
            A bad stamp, a wrong shape, a non-finite value (named).
        """
        return self._encode(stamp_ns, (positions, velocities, accelerations), self.fields,
                            len(self.names))


class PointStampedLayout(_Template):
    """A preassembled serialized ``geometry_msgs/PointStamped`` with a fixed frame id: the
    header, then the point's x, y, z [m] (float64, aligned to 8)."""

    fields = ("x", "y", "z")

    def __init__(self, frame_id: str = "base"):
        w = _Writer()
        w.time()
        w.string(str(frame_id))
        w._align(8)
        at = len(w.buf)
        w.buf += bytes(24)
        super().__init__(w, [at, at + 8, at + 16], [("point", f) for f in self.fields])

    def encode(self, stamp_ns, x: float, y: float, z: float = 0.0) -> bytes:
        """The message with ``stamp_ns`` [ns] and the point (x, y, z) [m].

        Raises
        ------
        MessageError
            A bad stamp or a non-finite coordinate (named).
        """
        return self.encode_flat(stamp_ns, (x, y, z))


def clock_bytes(stamp_ns) -> bytes:
    """The serialized ``rosgraph_msgs/Clock`` of a sim time [ns] (its one field, a Time)."""
    sec, nanosec = _stamp_parts(stamp_ns)
    return _LE_HEADER + _TIME.pack(sec, nanosec)


# --------------------------------------------------------------------------- the stack's


def torque_layout() -> JointStateLayout:
    """The layout of ``slow_torque``, ``fast_torque`` and ``torque_cmd``: names ``joint1``,
    ``joint2``, effort = torque [N m], position and velocity empty (one per publisher)."""
    return JointStateLayout(JOINTS, ("effort",))


def torque_reader() -> JointStateReader:
    """A reader of a torque message: the effort [N m] of ``joint1``, ``joint2``, which must be
    exactly the message's joints (any order); one per subscription (each learns its
    publisher's layout)."""
    return JointStateReader([("effort", JOINTS)], exact=JOINTS)
