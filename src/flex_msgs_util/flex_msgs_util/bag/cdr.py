"""CDR payloads: :func:`serialize` (exact-length ``rclpy`` serialization),
:func:`header_stamp_ns` (the leading stamp of a CDR buffer, read by hand) and
:class:`TypesupportStderr` (the typesupport's own line about a malformed buffer, held back).
"""

from __future__ import annotations

import os
import struct
import sys
import tempfile


def serialize(msg):
    """CDR-serialize a message with ``rclpy.serialization``, trimmed to its exact length.

    ``rclpy.serialization.serialize_message`` (rmw_fastrtps, Jazzy) returns a buffer of the
    *estimated* size, which for some types is longer than the CDR data, with uninitialised
    trailing bytes (``trajectory_msgs/JointTrajectory``: 4 more; a ``sensor_msgs/JointState``
    with only ``effort``: 8 more). ROS readers ignore them but ``rosbags`` rejects the message
    ("CDR message size mismatch"), and what a subscription receives is the exact length.

    The true end is the shortest prefix that deserializes to the same message. "Deserializes"
    alone is not enough: a prefix cut right after a sequence length can deserialize without
    an error into another message (rclpy prints "sequence size exceeds remaining buffer").
    One check when the buffer is exact, else a bisection. A message that does not equal
    itself (a NaN) is trimmed to the shortest of the last 8 lengths that deserializes.

    Returns
    -------
    bytes
    """
    from rclpy.serialization import deserialize_message, serialize_message

    raw = serialize_message(msg)
    cls = type(msg)
    comparable = msg == msg

    def ok(k):
        try:
            back = deserialize_message(raw[:k], cls)
        except Exception:  # noqa: BLE001 - rclpy raises RMWError (not exported) when short
            return False
        return back == msg if comparable else True

    if not ok(len(raw) - 1):
        return raw
    # invariant: raw[:lo] is too short, raw[:hi] is the message
    lo, hi = (3 if comparable else max(3, len(raw) - 9)), len(raw) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return raw[:hi]


# XCDR1 encapsulation identifiers (the first 2 bytes of every serialized ROS 2 message):
# CDR_BE = 0x0000, CDR_LE = 0x0001. rmw_fastrtps and rmw_cyclonedds (Jazzy) write these;
# the XCDR2 ones (0x0006/0x0007...) may put a 4-byte DHEADER before the first member.
_STAMP_FORMATS = {b"\x00\x00": struct.Struct(">iI"), b"\x00\x01": struct.Struct("<iI")}


def header_stamp_ns(data):
    """The stamp [ns] at the start of a CDR message, read without deserializing it.

    For messages whose first field is a ``builtin_interfaces/Time`` (directly, as in
    ``rosgraph_msgs/Clock``, or as the stamp of a leading ``std_msgs/Header``). No library
    reads a single field out of a CDR buffer, so this is hand-written: after the 4-byte
    encapsulation header (2 bytes representation id, 2 bytes options) comes ``int32 sec``
    then ``uint32 nanosec``, both 4-byte aligned relative to the end of that header, in the
    byte order the representation id names (0x0001 little endian, 0x0000 big endian).

    Parameters
    ----------
    data : bytes-like
        The serialized message (encapsulation header included).

    Returns
    -------
    int or None
        ``sec * 1e9 + nanosec``; None for another encapsulation (e.g. XCDR2), a buffer
        shorter than 12 bytes, a negative ``sec`` or ``nanosec`` >= 1e9.
    """
    fmt = _STAMP_FORMATS.get(bytes(data[:2]))
    if fmt is None or len(data) < 12:
        return None
    sec, nanosec = fmt.unpack_from(data, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


#: What the generated C typesupport (rosidl_typesupport_fastrtps_c/cpp) prints with
#: ``fprintf(stderr, ...)`` when a sequence length runs past the end of the buffer, before
#: rclpy raises RMWError for the same buffer.
TYPESUPPORT_LINE = b"sequence size exceeds remaining buffer"


class TypesupportStderr:
    """Run deserializations with file descriptor 2 diverted, and give back what was written
    there except :data:`TYPESUPPORT_LINE`.

    No API silences that line: the C typesupport writes it to ``stderr`` itself, once per
    malformed buffer, so a bag with 100 of them printed 100 lines besides the one warning
    of its reader. This is hand-written because no library offers it: around each
    :meth:`call` fd 2 points to a temporary file (``os.dup2``, about 1 µs per call); what
    landed there, the typesupport's line removed, is written back to the real fd 2 at once.
    Output another thread writes to fd 2 during a call is delayed by that call, not lost.
    Use as a context manager (one per pass); if fd 2 cannot be duplicated, calls run as
    they are.
    """

    def __enter__(self):
        try:
            sys.stderr.flush()
            self._saved = os.dup(2)
        except (OSError, ValueError, AttributeError):
            self._saved = None
            return self
        self._tmp = tempfile.TemporaryFile()
        return self

    def call(self, fn, *args):
        """``fn(*args)`` with fd 2 diverted (its return value or exception)."""
        if self._saved is None:
            return fn(*args)
        tmp = self._tmp.fileno()
        os.dup2(tmp, 2)
        try:
            return fn(*args)
        finally:
            os.dup2(self._saved, 2)
            if os.fstat(tmp).st_size:
                self._give_back(tmp)

    def _give_back(self, tmp):
        os.lseek(tmp, 0, os.SEEK_SET)
        text = b"".join(iter(lambda: os.read(tmp, 65536), b""))
        os.ftruncate(tmp, 0)
        os.lseek(tmp, 0, os.SEEK_SET)
        kept = b"".join(line for line in text.splitlines(keepends=True)
                        if line.rstrip(b"\r\n") != TYPESUPPORT_LINE)
        if kept:
            os.write(self._saved, kept)

    def __exit__(self, *exc):
        if self._saved is not None:
            os.close(self._saved)
            self._tmp.close()
        return False
