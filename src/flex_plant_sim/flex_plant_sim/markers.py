"""RViz / Foxglove markers of the deformed arm (``visualization_msgs/MarkerArray``).

:func:`arm_marker_array` draws the state of :func:`flex_plant_sim.shape.arm_points` in the
plane z = 0 of frame ``base``: one marker per part, namespace :data:`NAMESPACE`, stable ids
(:data:`MARKER_IDS`), action ADD, lifetime 0 (forever) and ``frame_locked`` false, so each
new array replaces the previous one in place.

=========  ============  ==========================================================
id         type          what
=========  ============  ==========================================================
0 link1    LINE_STRIP    link 1, hub to elbow, through its deflected points
1 link2    LINE_STRIP    link 2, elbow to payload
2 joints   SPHERE_LIST   the two hubs: base (origin) and elbow (link 1's tip)
3 payload  SPHERE        the payload at link 2's tip
4 rigid    LINE_STRIP    faint ghost: the undeformed arm at the same joint angles
=========  ============  ==========================================================

:class:`MarkerArrayLayout` gives the same message as serialized CDR (what the plant
publishes): building the typed array costs about 0.9 ms and serializing it 0.3 ms, a
third of the plant's CPU per second at 30 Hz on a shared machine; the layout's bytes are
built once and each call writes the stamps and coordinates into a copy.
"""

from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from flex_msgs_util.msgs import ns_to_stamp

from .shape import arm_points, rigid_points

__all__ = ["MARKER_IDS", "NAMESPACE", "POINTS_PER_LINK", "MarkerArrayLayout",
           "arm_marker_array"]

#: Namespace of every marker.
NAMESPACE = "flexarm"
#: Marker id of each part of the arm.
MARKER_IDS = {"link1": 0, "link2": 1, "joints": 2, "payload": 3, "rigid": 4}
#: Points of each link's line strip (hub and tip included).
POINTS_PER_LINK = 20

_LINK_WIDTH = 0.012  # line width [m]
_RIGID_WIDTH = 0.005
_JOINT_DIAMETER = 0.04  # [m]
_PAYLOAD_DIAMETER = 0.05
_COLORS = {
    "link1": (0.12, 0.31, 0.61, 1.0),
    "link2": (0.85, 0.45, 0.10, 1.0),
    "joints": (0.20, 0.20, 0.20, 1.0),
    "payload": (0.75, 0.15, 0.15, 1.0),
    "rigid": (0.55, 0.55, 0.55, 0.35),
}


def _marker(part, kind, stamp_ns, frame_id, pts, scale):
    m = Marker()
    m.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
    m.ns = NAMESPACE
    m.id = MARKER_IDS[part]
    m.type = kind
    m.action = Marker.ADD
    m.pose = Pose(orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
    m.scale = Vector3(x=scale, y=scale, z=scale)
    m.color = ColorRGBA(**dict(zip("rgba", _COLORS[part], strict=True)))
    m.lifetime = Duration(sec=0, nanosec=0)
    m.frame_locked = False
    if kind == Marker.SPHERE:
        m.pose.position = Point(x=float(pts[0][0]), y=float(pts[0][1]), z=0.0)
    else:
        m.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in pts]
    return m


def arm_marker_array(model, x, stamp_ns, frame_id="base", deflection_scale=1.0) -> MarkerArray:
    """The markers of the arm in state ``x``.

    Parameters
    ----------
    model : ArmModel
        The plant's model.
    x : array_like (8 + 4m,)
        Plant state (layout of :func:`flex_plant_sim.types.state_slices`).
    stamp_ns : int
        Stamp of every marker: the state's sim time [ns].
    frame_id : str
        Frame of the points (the arm's base; z = 0 is the arm's plane).
    deflection_scale : float
        Exaggeration of the link bending (factor on q, see
        :func:`flex_plant_sim.shape.arm_points`); the elbow sphere and the payload follow
        the drawn (exaggerated) links. The rigid ghost does not depend on it.

    Returns
    -------
    MarkerArray
        Five markers, ids and types of the module table, in id order. Line strip points
        are those of :func:`arm_points` with :data:`POINTS_PER_LINK` points per link [m].
    """
    return _array(stamp_ns, str(frame_id), *_parts(model, x, deflection_scale))


def _parts(model, x, deflection_scale):
    """The points of each marker, in the module table's order (each an (n, 2) array)."""
    link1, link2 = arm_points(model, x, POINTS_PER_LINK, deflection_scale)
    rigid1, rigid2 = rigid_points(model, x, 2)
    return (link1, link2, np.array([link1[0], link1[-1]]), np.array([link2[-1]]),
            np.array([rigid1[0], rigid1[-1], rigid2[-1]]))


def _array(stamp_ns, frame_id, link1, link2, joints, payload, rigid) -> MarkerArray:
    head = (stamp_ns, frame_id)
    out = MarkerArray()
    out.markers = [
        _marker("link1", Marker.LINE_STRIP, *head, link1, _LINK_WIDTH),
        _marker("link2", Marker.LINE_STRIP, *head, link2, _LINK_WIDTH),
        _marker("joints", Marker.SPHERE_LIST, *head, joints, _JOINT_DIAMETER),
        _marker("payload", Marker.SPHERE, *head, payload, _PAYLOAD_DIAMETER),
        _marker("rigid", Marker.LINE_STRIP, *head, rigid, _RIGID_WIDTH),
    ]
    return out


#: The stamp written into the layout's prototype, found again in its bytes.
_MARK_SEC, _MARK_NANOSEC = 1_234_567_890, 987_654_321
_TIME = struct.Struct("<iI")


class MarkerArrayLayout:
    """:func:`arm_marker_array` as serialized CDR, from bytes built once.

    The message has a fixed shape (five markers, fixed point counts and frame id), so only
    the five stamps and the x, y of the points change. The constructor serializes a
    prototype whose stamps and coordinates are distinct marker values (with rclpy's
    serializer) and finds each marker value's place in the bytes; :meth:`encode` writes
    the values of a state into a copy. ``rclpy.serialization.deserialize_message`` of its
    bytes equals :func:`arm_marker_array` of the same arguments.

    Parameters
    ----------
    frame_id : str
        Frame of every marker (the arm's base).
    """

    def __init__(self, frame_id: str = "base"):
        from rclpy.serialization import serialize_message

        self.frame_id = str(frame_id)
        counts = (POINTS_PER_LINK, POINTS_PER_LINK, 2, 1, 3)  # points of each marker
        n = 2 * sum(counts)
        # distinct values no coordinate, scale or color of the prototype has
        marks = 7.0e11 + 1024.0 * np.arange(1, n + 1)
        parts, i = [], 0
        for c in counts:
            parts.append(marks[i:i + 2 * c].reshape(c, 2))
            i += 2 * c
        stamp = _MARK_SEC * 1_000_000_000 + _MARK_NANOSEC
        data = serialize_message(_array(stamp, self.frame_id, *parts))
        self._template = bytes(data)
        self._stamps = _find(data, _TIME.pack(_MARK_SEC, _MARK_NANOSEC), len(counts))
        # float64 values sit at 8-byte boundaries counted from the end of the 4-byte
        # encapsulation header: a view from byte 4 reaches every one of them
        self._idx = np.empty(n, dtype=np.intp)
        for k, v in enumerate(marks):
            (off,) = _find(data, struct.pack("<d", v), 1)
            if (off - 4) % 8:
                raise RuntimeError(f"marker value {k} at byte {off}: not 8-aligned")
            self._idx[k] = (off - 4) // 8
        self._n_doubles = (len(data) - 4) // 8

    def encode(self, model, x, stamp_ns, deflection_scale: float = 1.0) -> bytes:
        """The serialized ``visualization_msgs/MarkerArray`` of the arm in state ``x``
        (arguments as :func:`arm_marker_array`)."""
        sec, nanosec = _stamp_parts(stamp_ns)
        values = np.concatenate([p.ravel() for p in _parts(model, x, deflection_scale)])
        buf = bytearray(self._template)
        np.frombuffer(buf, "<f8", self._n_doubles, 4)[self._idx] = values
        for off in self._stamps:
            _TIME.pack_into(buf, off, sec, nanosec)
        return bytes(buf)


def _stamp_parts(stamp_ns):
    t = ns_to_stamp(stamp_ns)
    return t.sec, t.nanosec


def _find(data: bytes, pattern: bytes, expected: int) -> list:
    """Every offset of ``pattern`` in ``data``; exactly ``expected`` of them."""
    found, at = [], data.find(pattern)
    while at >= 0:
        found.append(at)
        at = data.find(pattern, at + 1)
    if len(found) != expected:
        raise RuntimeError(f"marker layout: {len(found)} places of a marker value, "
                           f"expected {expected}")
    return found
