"""The ``reference`` message (trajectory_msgs/JointTrajectory) to and from :class:`Reference`.

Header stamped with the stamp of the state it answers; ``joint_names`` ``[joint1, joint2]``;
one point with positions [rad], velocities [rad/s], accelerations [rad/s²] and
time_from_start 0. Readers find the joints by name. On the control path it travels
serialized (:mod:`flex_msgs_util.wire`): :func:`reference_layout` writes it,
:func:`reference_reader` and :func:`reference_from_values` read it back;
:func:`pack_reference` and :func:`reference_from_msg` are the typed equivalents.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flex_msgs_util.msgs import MessageError, ns_to_stamp
from flex_msgs_util.names import JOINTS
from flex_msgs_util.wire import TrajectoryLayout, TrajectoryReader

from .core import Reference

__all__ = ["pack_reference", "reference_from_msg", "reference_from_values",
           "reference_layout", "reference_reader", "sample_time"]


def sample_time(stamp_ns: int, period_ns: int, period_s: float) -> float:
    """Sim time [s] of a stamp: ``k * period_s`` when the stamp is ``k * period_ns``.

    This is the very float expression of the offline loop (``t = k * dt``), so the trajectory
    is sampled at bit-identical times; other stamps give ``stamp_ns * 1e-9``.
    """
    k, rest = divmod(int(stamp_ns), int(period_ns))
    return k * period_s if rest == 0 else stamp_ns * 1e-9


def pack_reference(stamp_ns: int, ref: Reference) -> JointTrajectory:
    """The ``reference`` message of one sample."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = list(JOINTS)
    msg.points = [JointTrajectoryPoint(
        positions=ref.pos.tolist(), velocities=ref.vel.tolist(),
        accelerations=ref.acc.tolist(), time_from_start=DurationMsg())]
    return msg


def reference_layout() -> TrajectoryLayout:
    """The preassembled serialized ``reference``: ``encode(stamp_ns, pos, vel, acc)`` ->
    bytes equal to the serialized :func:`pack_reference` (one per publishing thread)."""
    return TrajectoryLayout(JOINTS)


def reference_reader() -> TrajectoryReader:
    """A reader of serialized ``reference`` messages: ``read(data)`` -> ``(stamp_ns,
    values)``, the positions, velocities and accelerations of joint1, joint2 found by name
    (one per subscription; MessageError on not exactly one point, a joint missing, wrong
    lengths, non-finite values)."""
    return TrajectoryReader(JOINTS)


def reference_from_values(values, t: float) -> Reference:
    """:class:`Reference` at time ``t`` [s] from :func:`reference_reader`'s values (finite
    float64, checked by the reader: built without :class:`Reference`'s checks again)."""
    return Reference._trusted(float(t), values[0:2], values[2:4], values[4:6])


def reference_from_msg(msg, t: float) -> Reference:
    """:class:`Reference` at time ``t`` [s] from a ``reference`` message, by joint name.

    Raises
    ------
    MessageError
        Not exactly one point, a joint missing, wrong lengths or non-finite values.
    """
    names = list(msg.joint_names)
    if len(msg.points) != 1:
        raise MessageError(f"reference: expected exactly one point, got {len(msg.points)}")
    p = msg.points[0]
    out = []
    for field in ("positions", "velocities", "accelerations"):
        values = list(getattr(p, field))
        if len(values) != len(names):
            raise MessageError(f"reference: {field} has {len(values)} values for "
                               f"{len(names)} joint names")
        row = []
        for j in JOINTS:
            if j not in names:
                raise MessageError(f"reference: joint {j!r} missing from joint_names {names}")
            v = float(values[names.index(j)])
            if not math.isfinite(v):
                raise MessageError(f"reference: {field}[{j!r}] is not finite ({v})")
            row.append(v)
        out.append(np.array(row))
    return Reference(t=t, pos=out[0], vel=out[1], acc=out[2])
