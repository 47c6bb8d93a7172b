"""Goals at run time, the JointTrajectoryController way (ROS-free core).

A goal is the content of a ``trajectory_msgs/JointTrajectory`` as plain values: joint
names, and per point a ``time_from_start`` [s], positions [rad] and optionally velocities
[rad/s] and accelerations [rad/s²]. :func:`goal_points` checks it and puts its columns in
the arm's joint order (by name); :func:`plan_goal` plans quintic segments through the
points from a given reference state and checks the *planned* reference against the joint
limits; :func:`replace_goal` does both from the running trajectory, so that a new goal
replaces the running one without a jump in position, velocity or acceleration.

Rules (the JTC's, except where said):

* Points are passed rest to rest (velocity and acceleration 0 at every point) unless
  velocities are given; accelerations not given are 0 (not the JTC's: it interpolates
  positions-only points linearly and position-velocity points with cubics, which step the
  velocity or the acceleration at the points; a flexible arm wants a smooth reference). A
  field is given for every point or for none (an empty field of a point means "not
  given").
* The trajectory ends at rest: a nonzero velocity or acceleration at the last point is
  refused (the reference is held at the last position, as the JTC holds it; planning an
  extra segment to rest would move the arm past the goal for a time nobody chose).
* ``time_from_start`` is > 0 and strictly increasing (the goal starts at 0 from the running
  reference, so a point at 0 would be a step).
* A goal that ends at or before now (start + last time_from_start <= 0, times relative to
  now) is refused; one whose start is in the past but which ends in the future starts now
  from the running reference and keeps the points' times (points already past are
  dropped), as the JTC samples such a goal.
* Limits are checked on the planned reference, at its exact extrema (segments can
  overshoot between points), with a slack of 1e-12 (relative, at least 1e-12 absolute) for
  rounding; a goal right at a limit is accepted.
* At most :data:`MAX_POINTS` points (a trajectory program holds
  :data:`~flex_trajectory.kernels.SEGMENTS_CAPACITY` segments, one of them the running
  trajectory's).

Every refusal is a :class:`GoalRefused`: a one-line message naming the field and the value,
and a short :attr:`~GoalRefused.reason` (one of :data:`REASONS`) to count it under.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flex_msgs_util.names import JOINTS

from .kernels import SEGMENTS_CAPACITY
from .piecewise import PiecewiseQuintic

__all__ = ["JOINTS", "MAX_POINTS", "REASONS", "GoalPoints", "GoalRefused", "JointLimits",
           "check_limits", "goal_points", "plan_goal", "point_goal", "replace_goal"]

#: Points a goal may have: one segment each, plus the running trajectory's one kept segment.
MAX_POINTS = SEGMENTS_CAPACITY - 1
#: The reasons of :class:`GoalRefused` (counter names).
REASONS = ("joint_names", "lengths", "not_finite", "times", "final_state", "too_many_points",
           "ends_in_past", "position_limit", "velocity_limit")
#: Slack of the limit checks (relative to the limit, at least this absolute).
LIMIT_SLACK = 1e-12


class GoalRefused(ValueError):
    """A goal that is not followed: ``str(exc)`` is the one-line reason (field and value),
    :attr:`reason` one of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        if reason not in REASONS:
            raise ValueError(f"reason must be one of {REASONS}, got {reason!r}")
        super().__init__(message)
        self.reason = reason


def _fmt(x) -> str:
    return f"{float(x):.6g}"


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Position range and speed limit per joint.

    Parameters
    ----------
    lower, upper : array_like, shape (n,)
        Position range [rad]; default ±π (the arm's joint range).
    velocity : array_like, shape (n,)
        Speed limit |θ̇| [rad/s]; default 10.

    Raises
    ------
    ValueError
        Non-finite values, shapes that differ, lower >= upper or velocity <= 0.
    """

    lower: np.ndarray = field(default_factory=lambda: np.full(2, -math.pi))
    upper: np.ndarray = field(default_factory=lambda: np.full(2, math.pi))
    velocity: np.ndarray = field(default_factory=lambda: np.full(2, 10.0))

    def __post_init__(self):
        arrays = {}
        for name in ("lower", "upper", "velocity"):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim != 1 or arr.size == 0 or not np.isfinite(arr).all():
                raise ValueError(f"{name} must be a 1-D array of finite numbers, got "
                                 f"{arr.tolist()}")
            arr.setflags(write=False)
            arrays[name] = arr
            object.__setattr__(self, name, arr)
        if not arrays["lower"].shape == arrays["upper"].shape == arrays["velocity"].shape:
            raise ValueError(f"lower, upper, velocity must have one shape, got "
                             f"{[a.shape for a in arrays.values()]}")
        if not np.all(arrays["lower"] < arrays["upper"]):
            raise ValueError(f"lower must be < upper, got {arrays['lower'].tolist()}, "
                             f"{arrays['upper'].tolist()}")
        if not np.all(arrays["velocity"] > 0.0):
            raise ValueError(f"velocity must be > 0, got {arrays['velocity'].tolist()}")

    @classmethod
    def symmetric(cls, n: int = 2, position: float = math.pi,
                  velocity: float = 10.0) -> JointLimits:
        """|θ| <= ``position`` [rad] and |θ̇| <= ``velocity`` [rad/s] for ``n`` joints."""
        return cls(np.full(n, -position), np.full(n, position), np.full(n, velocity))


@dataclass(frozen=True, eq=False)
class GoalPoints:
    """A checked goal, columns in the arm's joint order.

    Attributes
    ----------
    joints : tuple of str
        The joint order of the columns.
    times : numpy.ndarray, shape (m,)
        time_from_start of each point [s], > 0, strictly increasing.
    positions : numpy.ndarray, shape (m, n)
        [rad].
    velocities, accelerations : numpy.ndarray, shape (m, n), or None
        [rad/s], [rad/s²]; None when not given (0 at every point).
    """

    joints: tuple
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None


def _rows(name, value, m, width, names, optional):
    """A (m, width) float array from per-point sequences; None for an optional field that
    no point gives."""
    if value is None:
        if optional:
            return None
        raise GoalRefused("lengths", f"{name}: not given")
    rows = list(value)
    if optional and not rows:
        return None
    if len(rows) != m:
        raise GoalRefused("lengths", f"{name}: {len(rows)} rows for {m} points")
    sizes = [len(r) for r in rows]
    if optional and all(s == 0 for s in sizes):
        return None
    for i, s in enumerate(sizes):
        if s != width:
            given = sum(1 for s in sizes if s)
            if optional and s == 0:
                raise GoalRefused("lengths", f"{name}: given for {given} of {m} points (give "
                                             f"them for every point or for none)")
            raise GoalRefused("lengths", f"{name}: point {i} has {s} values for {width} "
                                         f"joint names")
    try:
        arr = np.array(rows, dtype=float).reshape(m, width)
    except (TypeError, ValueError):
        raise GoalRefused("not_finite", f"{name}: not numbers ({rows!r})") from None
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        i, c = bad[0]
        raise GoalRefused("not_finite", f"{name}[{i}][{names[c]!r}] is not finite "
                                        f"({arr[i, c]})")
    return arr


def goal_points(joint_names: Sequence[str], times_from_start, positions, velocities=None,
                accelerations=None, *, joints: Sequence[str] = JOINTS) -> GoalPoints:
    """Check a goal and put its columns in the order of ``joints`` (mapped by name).

    Parameters
    ----------
    joint_names : sequence of str
        The goal's joint names, in any order; exactly the names of ``joints``.
    times_from_start : sequence of float, length m
        Each point's time from the goal's start [s].
    positions : sequence of m sequences
        Each point's positions [rad], in the order of ``joint_names``.
    velocities, accelerations : sequence of m sequences, optional
        [rad/s], [rad/s²] likewise; None, or every row empty, means not given.
    joints : sequence of str, keyword-only
        The arm's joints (default ``flex_msgs_util.names.JOINTS``: joint1, joint2).

    Returns
    -------
    GoalPoints

    Raises
    ------
    GoalRefused
        Joint names unknown, missing or repeated; no points or more than
        :data:`MAX_POINTS`; lengths that disagree (a field given for some points only);
        non-finite values; times not > 0 or not strictly increasing; a nonzero velocity
        or acceleration at the last point.
    """
    names = [str(j) for j in joint_names]
    joints = tuple(joints)
    for j in names:
        if names.count(j) > 1:
            raise GoalRefused("joint_names", f"joint_names: {j!r} is given "
                                             f"{names.count(j)} times")
        if j not in joints:
            raise GoalRefused("joint_names", f"joint_names: unknown joint {j!r} (the arm's "
                                             f"joints are {', '.join(joints)})")
    for j in joints:
        if j not in names:
            raise GoalRefused("joint_names", f"joint_names: joint {j!r} missing from "
                                             f"{names} (a goal gives every joint)")
    try:
        times = [float(t) for t in times_from_start]
    except (TypeError, ValueError):
        raise GoalRefused("not_finite", f"time_from_start: not numbers "
                                        f"({times_from_start!r})") from None
    m = len(times)
    if m == 0:
        raise GoalRefused("lengths", "points: the goal has no points")
    if m > MAX_POINTS:
        raise GoalRefused("too_many_points", f"points: {m} points, at most {MAX_POINTS} (a "
                                             f"trajectory program holds {SEGMENTS_CAPACITY} "
                                             f"segments)")
    width = len(names)
    pos = _rows("positions", positions, m, width, names, optional=False)
    vel = _rows("velocities", velocities, m, width, names, optional=True)
    acc = _rows("accelerations", accelerations, m, width, names, optional=True)
    for i, t in enumerate(times):
        if not math.isfinite(t):
            raise GoalRefused("not_finite", f"time_from_start[{i}] is not finite ({t})")
    if not times[0] > 0.0:
        raise GoalRefused("times", f"time_from_start[0] = {_fmt(times[0])} s: must be > 0 "
                                   f"(the goal starts from the running reference at 0)")
    for i in range(1, m):
        if not times[i] > times[i - 1]:
            raise GoalRefused("times", f"time_from_start[{i}] = {_fmt(times[i])} s is not "
                                       f"after time_from_start[{i - 1}] = "
                                       f"{_fmt(times[i - 1])} s (times must increase)")
    order = [names.index(j) for j in joints]
    pos, vel, acc = (None if a is None else a[:, order] for a in (pos, vel, acc))
    for name, arr, unit in (("velocities", vel, "rad/s"), ("accelerations", acc, "rad/s^2")):
        if arr is not None and arr[-1].any():
            c = int(np.flatnonzero(arr[-1])[0])
            raise GoalRefused("final_state", f"{name}[{m - 1}][{joints[c]!r}] = "
                                             f"{_fmt(arr[-1, c])} {unit}: the last point must "
                                             f"be at rest (the reference is held there)")
    arrays = [np.array(times), pos, vel, acc]
    for a in arrays:
        if a is not None:
            a.setflags(write=False)
    return GoalPoints(joints, *arrays)


def point_goal(positions, duration: float, *, joints: Sequence[str] = JOINTS) -> GoalPoints:
    """One point ``positions`` [rad] at ``time_from_start = duration`` [s], rest to rest
    (the paper's scenario: ``point_goal(thetaf, duration_s)``; ``flexarm goal``).

    Raises
    ------
    GoalRefused
        As :func:`goal_points`.
    """
    return goal_points(joints, [duration], [list(np.atleast_1d(positions))], joints=joints)


def check_limits(trajectory: PiecewiseQuintic, limits: JointLimits | None = None, *,
                 joints: Sequence[str] = JOINTS) -> None:
    """Refuse a trajectory whose exact extrema leave the limits.

    Raises
    ------
    GoalRefused
        ``position_limit`` or ``velocity_limit``, naming the joint, the value reached, its
        motion time and the limit.
    ValueError
        Limits for another number of joints.
    """
    limits = JointLimits.symmetric(trajectory.n) if limits is None else limits
    if limits.lower.size != trajectory.n:
        raise ValueError(f"limits: {limits.lower.size} joints for a trajectory of "
                         f"{trajectory.n}")
    pk = trajectory.peaks()

    def slack(x):
        return LIMIT_SLACK * max(1.0, abs(float(x)))

    for c, j in enumerate(joints[:trajectory.n]):
        lo, hi = limits.lower[c], limits.upper[c]
        for value, when in ((pk.pos_min[c], pk.t_pos_min[c]), (pk.pos_max[c], pk.t_pos_max[c])):
            if value < lo - slack(lo) or value > hi + slack(hi):
                raise GoalRefused("position_limit", f"positions: {j} reaches {_fmt(value)} "
                                                    f"rad at {_fmt(when)} s, outside its "
                                                    f"limits [{_fmt(lo)}, {_fmt(hi)}] rad")
        vmax = limits.velocity[c]
        if pk.vel_max[c] > vmax + slack(vmax):
            raise GoalRefused("velocity_limit", f"velocities: {j} reaches "
                                                f"{_fmt(pk.vel_max[c])} rad/s at "
                                                f"{_fmt(pk.t_vel_max[c])} s, beyond its limit "
                                                f"{_fmt(vmax)} rad/s")


def plan_goal(points: GoalPoints, start, *, start_in: float = 0.0,
              limits: JointLimits | None = None,
              compiled: bool | None = None) -> PiecewiseQuintic:
    """Plan a checked goal from a reference state.

    Parameters
    ----------
    points : GoalPoints
        From :func:`goal_points`.
    start : Reference or (pos, vel, acc)
        The reference state [rad, rad/s, rad/s²] at τ = 0 of the result, which is
        ``max(start_in, 0)`` s from now (the running reference sampled there).
    start_in : float, keyword-only
        The goal's start relative to now [s]: header.stamp − now, 0 for a zero stamp;
        > 0 a future start, < 0 a start in the past (its points keep their times from
        that start: those already past are dropped).
    limits : JointLimits, keyword-only
        Default ±π rad and 10 rad/s per joint.
    compiled : bool or None, keyword-only
        As :class:`PiecewiseQuintic`.

    Returns
    -------
    PiecewiseQuintic
        τ = 0 at ``max(start_in, 0)`` s from now, starting at ``start``.

    Raises
    ------
    GoalRefused
        ``ends_in_past`` (start_in + last time_from_start <= 0), ``position_limit``,
        ``velocity_limit``.
    ValueError
        A non-finite ``start_in``, a ``start`` of the wrong shape or non-finite.
    """
    start_in = float(start_in)
    if not math.isfinite(start_in):
        raise ValueError(f"start_in must be finite, got {start_in}")
    end = start_in + float(points.times[-1])
    if not end > 0.0:
        raise GoalRefused("ends_in_past", f"time_from_start: the goal ends {_fmt(abs(end))} s "
                                          f"in the past (start {_fmt(start_in)} s from now, last "
                                          f"time_from_start {_fmt(points.times[-1])} s)")
    times = points.times + min(start_in, 0.0)
    keep = times > 0.0
    vel, acc = (None if a is None else a[keep] for a in (points.velocities,
                                                         points.accelerations))
    traj = PiecewiseQuintic.through(times[keep], points.positions[keep], vel, acc,
                                    start=start, compiled=compiled)
    check_limits(traj, limits, joints=points.joints)
    return traj


def replace_goal(current: PiecewiseQuintic, tau_now: float, points: GoalPoints, *,
                 start_in: float = 0.0,
                 limits: JointLimits | None = None) -> PiecewiseQuintic:
    """The running trajectory with a new goal from its start on, without a jump.

    The goal starts at τ_s = ``tau_now + max(start_in, 0)`` (in ``current``'s motion
    time) from ``current.sample(τ_s)``; until then ``current`` goes on (a future stamp
    lets the running motion go on, or hold, until then).

    Parameters
    ----------
    current : PiecewiseQuintic
        The running trajectory (e.g. :meth:`PiecewiseQuintic.hold` of the measured
        posture after activation).
    tau_now : float
        Now, in ``current``'s motion time [s].
    points, start_in, limits
        As :func:`plan_goal`.

    Returns
    -------
    PiecewiseQuintic
        In ``current``'s motion time: ``current`` from the segment active just before
        ``tau_now`` to τ_s, bit for bit, the goal from τ_s on. With ``start_in <= 0`` it
        has at most 1 + len(points) segments, so it fits a program of
        :data:`~flex_trajectory.kernels.SEGMENTS_CAPACITY`.

    Raises
    ------
    GoalRefused
        As :func:`plan_goal`, and ``too_many_points`` when a future start keeps so many
        running segments that the result exceeds the capacity.
    """
    tau_now = float(tau_now)
    tau_s = tau_now + max(float(start_in), 0.0)
    start = current.sample(tau_s)
    goal = plan_goal(points, start, start_in=start_in, limits=limits,
                     compiled=current.compiled)
    out = current.splice(tau_s, goal, since=tau_now)
    if len(out) > SEGMENTS_CAPACITY:
        raise GoalRefused("too_many_points", f"points: {len(goal)} segments after "
                                             f"{len(out) - len(goal)} of the running "
                                             f"trajectory until the start exceed the "
                                             f"{SEGMENTS_CAPACITY} a program holds")
    return out
