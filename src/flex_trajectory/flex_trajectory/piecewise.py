"""Piecewise-quintic joint trajectories (ROS-free core).

A :class:`PiecewiseQuintic` is a sequence of quintic segments in the *motion time* τ [s]
(the trajectory's own clock; the caller maps stamps to τ). Segment ``i`` starts at
``starts[i]``, lasts ``durations[i]`` and meets full boundary conditions (position,
velocity and acceleration of every joint at both ends), so a trajectory planned through
points is continuous in position, velocity and acceleration; the jerk may jump.

Two segment forms, both sampled by :mod:`flex_trajectory.kernels` (program kind 3):

* the rest-to-rest *blend* from (θ0, 0, 0) to (θ0 + Δ, 0, 0),
  θ(τ) = θ0 + (10 s³ − 15 s⁴ + 6 s⁵) Δ, s = (τ − start)/T, written with the very
  expressions of :class:`~flex_trajectory.core.QuinticTrajectory`, so the paper's scenario
  as a one-point goal samples the same floats, bit for bit;
* the general *polynomial* θ(τ) = Σ_j c_j x^j, x = τ − start, for any boundary velocities
  and accelerations (c0 = p0, c1 = v0, c2 = a0/2 exactly, so a replacement starts at the
  running reference's state to the last bit).

Sampling rule: the active segment at τ is the last one that starts at or before τ (the
first one before the trajectory starts). A segment sampled outside [0, T] gives its value
at the nearer end with zero velocity and acceleration: before the first segment the
trajectory holds its start position; after the last one it holds its end position, at rest
(a trajectory therefore ends at rest: :meth:`PiecewiseQuintic.through` refuses a nonzero
final velocity or acceleration, as the JointTrajectoryController holds the last position).

Only numpy is used; nothing here imports ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P

from .core import Reference, _check
from .kernels import FORM_BLEND, FORM_POLY, piecewise_program

__all__ = ["Peaks", "PiecewiseQuintic", "quintic_segment"]

#: Inverse of the end-condition matrix of a quintic in s ∈ [0, 1] whose first three
#: coefficients are fixed: rows s^3, s^4, s^5 of [[1, 1, 1], [3, 4, 5], [6, 12, 20]]^-1
#: (its determinant is 2, so these entries are exact in binary; written out rather than
#: solved with numpy.linalg.solve so that the rest-to-rest case gives 10 Δ, -15 Δ, 6 Δ
#: exactly; the tests check the segments against an independent linear solve).
_END_INVERSE = np.array([[10.0, -4.0, 0.5], [-15.0, 7.0, -1.0], [6.0, -3.0, 0.5]])


def _state(start, n=None):
    """(p0, v0, a0) float arrays of one shape from a Reference or a 3-sequence."""
    if isinstance(start, Reference):
        p, v, a = start.pos, start.vel, start.acc
    else:
        try:
            p, v, a = start
        except (TypeError, ValueError):
            raise ValueError(f"start must be a Reference or (pos, vel, acc), got {start!r}"
                             ) from None
    p = _check(p, "start pos", shape=None if n is None else (n,))
    v = _check(v, "start vel", shape=p.shape)
    a = _check(a, "start acc", shape=p.shape)
    return p, v, a


def quintic_segment(p0, v0, a0, p1, v1, a1, duration):
    """The data of one quintic segment meeting the boundary conditions at both ends.

    Parameters
    ----------
    p0, v0, a0 : numpy.ndarray, shape (n,)
        Position [rad], velocity [rad/s] and acceleration [rad/s²] at the start.
    p1, v1, a1 : numpy.ndarray, shape (n,)
        The same at the end.
    duration : float
        Segment length T [s], > 0.

    Returns
    -------
    form : int
        :data:`~flex_trajectory.kernels.FORM_BLEND` when both ends are at rest (all
        velocities and accelerations exactly 0), else
        :data:`~flex_trajectory.kernels.FORM_POLY`.
    data : numpy.ndarray, shape (6, n)
        [θ0, Δ, 0, 0, 0, 0] (blend, Δ = p1 − p0) or [c0, ..., c5] of Σ c_j x^j, x the time
        since the segment's start [s] (c_j in rad/s^j).
    """
    p0, v0, a0, p1, v1, a1 = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p1, v1, a1))
    T = float(duration)
    data = np.zeros((6, p0.size))
    if not (v0.any() or a0.any() or v1.any() or a1.any()):
        data[0] = p0
        data[1] = p1 - p0  # the subtraction QuinticTrajectory makes (the same Δ)
        return FORM_BLEND, data
    # In s = x / T: b0 = p0, b1 = v0 T, b2 = a0 T²/2; the end conditions fix b3..b5.
    b1, b2 = v0 * T, 0.5 * a0 * T**2
    rhs = np.stack([p1 - p0 - b1 - b2, v1 * T - b1 - 2.0 * b2, a1 * T**2 - 2.0 * b2])
    b345 = _END_INVERSE @ rhs
    data[0], data[1], data[2] = p0, v0, 0.5 * a0
    data[3:] = b345 / np.array([T**3, T**4, T**5])[:, None]
    return FORM_POLY, data


@dataclass(frozen=True, eq=False)
class Peaks:
    """Extreme values of a trajectory per joint, over all its segments (exact up to the
    rounding of the polynomial roots), with the motion times [s] where they occur.

    Attributes
    ----------
    pos_min, pos_max : numpy.ndarray, shape (n,)
        Smallest and largest position [rad].
    t_pos_min, t_pos_max : numpy.ndarray, shape (n,)
        Where they occur [s].
    vel_max : numpy.ndarray, shape (n,)
        Largest speed |velocity| [rad/s].
    t_vel_max : numpy.ndarray, shape (n,)
        Where it occurs [s].
    """

    pos_min: np.ndarray
    t_pos_min: np.ndarray
    pos_max: np.ndarray
    t_pos_max: np.ndarray
    vel_max: np.ndarray
    t_vel_max: np.ndarray


class PiecewiseQuintic:
    """Piecewise-quintic joint trajectory in the motion time τ (see the module docstring).

    Build one with :meth:`hold`, :meth:`rest_to_rest`, :meth:`through` or :meth:`splice`;
    the constructor takes the segments as arrays (the layout of
    :func:`flex_trajectory.kernels.piecewise_program`).

    Parameters
    ----------
    forms : array_like of int, shape (m,)
        Segment forms (0 blend, 1 polynomial).
    starts : array_like, shape (m,)
        Segment starts [s], strictly increasing.
    durations : array_like, shape (m,)
        Segment lengths T [s], > 0.
    data : array_like, shape (m, 6, n)
        Segment data (see :func:`quintic_segment`).
    compiled : bool or None, keyword-only
        Sample with the numba kernel :func:`flex_trajectory.kernels.sample_program` (None:
        when numba works), the one a compiled loop calls on :meth:`program`; False: the
        numpy expressions of this module (the reference the tests hold the kernel to).

    Raises
    ------
    ValueError
        Shapes that disagree, non-finite values, starts not increasing, a duration <= 0,
        an unknown form or a blend segment with nonzero rows 2-5; the message names the
        argument.
    """

    def __init__(self, forms, starts, durations, data, *, compiled: bool | None = None):
        from . import kernels

        forms = np.asarray(forms)
        starts = _check(starts, "starts")
        m = starts.size
        durations = _check(durations, "durations", shape=(m,), positive=True)
        if forms.shape != (m,) or not ((forms == FORM_BLEND) | (forms == FORM_POLY)).all():
            raise ValueError(f"forms must be {m} values of {FORM_BLEND} (blend) or "
                             f"{FORM_POLY} (polynomial), got {forms.tolist()}")
        data = np.array(data, dtype=float)
        if data.ndim != 3 or data.shape[:2] != (m, 6) or data.shape[2] < 1:
            raise ValueError(f"data must have shape ({m}, 6, n), got {data.shape}")
        if not np.isfinite(data).all():
            raise ValueError("data must be finite")
        if m > 1 and not np.all(np.diff(starts) > 0.0):
            raise ValueError(f"starts must increase strictly, got {starts.tolist()}")
        blend = forms == FORM_BLEND
        if np.any(data[blend, 2:] != 0.0):
            raise ValueError("data: a blend segment holds [theta0, delta, 0, 0, 0, 0]")
        self._forms = forms.astype(np.int64)
        self._starts, self._durations, self._data = starts, durations, data
        for a in (self._forms, self._starts, self._durations, self._data):
            a.setflags(write=False)
        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        self._compiled = kernels.AVAILABLE if compiled is None else bool(compiled)
        self._prog = self.program() if self._compiled else None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def hold(cls, position, *, compiled: bool | None = None) -> PiecewiseQuintic:
        """Hold ``position`` [rad] at rest for every τ (one blend segment with Δ = 0)."""
        p = _check(position, "position")
        z = np.zeros_like(p)
        return cls([FORM_BLEND], [0.0], [1.0], quintic_segment(p, z, z, p, z, z, 1.0)[1][None],
                   compiled=compiled)

    @classmethod
    def rest_to_rest(cls, theta0, thetaf, duration, *,
                     compiled: bool | None = None) -> PiecewiseQuintic:
        """The rest-to-rest quintic θ0 → θf in ``duration`` [s] from τ = 0 (the samples of
        :class:`~flex_trajectory.core.QuinticTrajectory` with the same arguments)."""
        theta0 = _check(theta0, "theta0")
        z = np.zeros_like(theta0)
        return cls.through([duration], [thetaf], start=(theta0, z, z), compiled=compiled)

    @classmethod
    def through(cls, times, positions, velocities=None, accelerations=None, *, start,
                compiled: bool | None = None) -> PiecewiseQuintic:
        """Quintic segments from ``start`` at τ = 0 through every point at its time.

        Parameters
        ----------
        times : array_like, shape (m,)
            Times of the points [s], > 0 and strictly increasing.
        positions : array_like, shape (m, n)
            Positions at the points [rad].
        velocities : array_like, shape (m, n), optional
            Velocities at the points [rad/s]; None: 0 at every point (rest to rest through
            every point; the JointTrajectoryController interpolates positions-only points
            linearly instead, with velocity steps a flexible arm must not get).
        accelerations : array_like, shape (m, n), optional
            Accelerations at the points [rad/s²]; None: 0 at every point.
        start : Reference or (pos, vel, acc), keyword-only
            The state at τ = 0 [rad, rad/s, rad/s²] (the running reference, so that the
            trajectory starts without a jump).
        compiled : bool or None, keyword-only
            As the constructor.

        Raises
        ------
        ValueError
            Wrong shapes, non-finite values, times not > 0 or not increasing, or a nonzero
            velocity or acceleration at the last point (the trajectory must end at rest:
            it is held there).
        """
        p0, v0, a0 = _state(start)
        n = p0.size
        times = _check(times, "times")
        m = times.size
        if not (times[0] > 0.0 and np.all(np.diff(times) > 0.0)):
            raise ValueError(f"times must be > 0 and increase strictly, got {times.tolist()}")
        fields = {}
        for name, value in (("positions", positions), ("velocities", velocities),
                            ("accelerations", accelerations)):
            try:
                arr = np.zeros((m, n)) if value is None else np.array(value, dtype=float)
            except (TypeError, ValueError):
                arr = np.empty(0)
            if arr.shape != (m, n):
                raise ValueError(f"{name} must have shape ({m}, {n}), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} must be finite")
            fields[name] = arr
        pos, vel, acc = fields["positions"], fields["velocities"], fields["accelerations"]
        if vel[-1].any() or acc[-1].any():
            raise ValueError(f"velocities, accelerations: the last point must be at rest, got "
                             f"{vel[-1].tolist()} rad/s, {acc[-1].tolist()} rad/s^2")
        starts = np.concatenate(([0.0], times[:-1]))
        durations = np.diff(np.concatenate(([0.0], times)))
        forms, data = [], []
        for j in range(m):
            s = (p0, v0, a0) if j == 0 else (pos[j - 1], vel[j - 1], acc[j - 1])
            form, d = quintic_segment(*s, pos[j], vel[j], acc[j], durations[j])
            forms.append(form)
            data.append(d)
        return cls(forms, starts, durations, np.array(data), compiled=compiled)

    def splice(self, tau, other: PiecewiseQuintic, *, since=None) -> PiecewiseQuintic:
        """This trajectory until ``tau`` [s], then ``other`` with its τ = 0 at ``tau``.

        The segments of this trajectory active in (``since`` − 0, ``tau``) are kept: the one
        active just before ``since`` up to the one active just before ``tau``, cut there;
        earlier ones are dropped. The result equals this trajectory from the start of the
        first kept segment to ``tau``, bit for bit (a loop still sampling a little before
        ``since`` sees this trajectory), and
        ``other(τ − tau)`` from ``tau`` on (``other``'s segment starts shifted by ``tau``:
        a rounding of their sum when ``tau`` is not 0). When ``other`` starts from
        ``self.sample(tau)``, the result is continuous in position, velocity and
        acceleration at ``tau``.

        Parameters
        ----------
        tau : float
            Switch time, in this trajectory's motion time [s].
        other : PiecewiseQuintic
            What follows, in its own motion time (its first segment starts at τ >= 0).
        since : float or None, keyword-only
            The earliest time [s] the result must still equal this trajectory (now, when
            ``tau`` is in the future); None: ``tau`` (one kept segment at most, so the
            result has at most ``1 + len(other)`` segments).

        Raises
        ------
        ValueError
            Non-finite ``tau`` or ``since``, ``since > tau``, ``other`` with another
            number of joints or a first segment starting before its τ = 0.
        """
        tau = _check(tau, "tau", shape=())
        since = tau if since is None else _check(since, "since", shape=())
        if since > tau:
            raise ValueError(f"since must be <= tau = {tau}, got {since}")
        if other.n != self.n:
            raise ValueError(f"other has {other.n} joints, this trajectory {self.n}")
        if other._starts[0] < 0.0:
            raise ValueError(f"other starts at {other._starts[0]} s < 0")
        # the kept segments: from the last one starting before since to the last one
        # starting before tau
        first = max(int(np.searchsorted(self._starts, since, side="left")) - 1, 0)
        last = int(np.searchsorted(self._starts, tau, side="left"))
        keep = np.arange(first, last)
        return PiecewiseQuintic(
            np.concatenate((self._forms[keep], other._forms)),
            np.concatenate((self._starts[keep], tau + other._starts)),
            np.concatenate((self._durations[keep], other._durations)),
            np.concatenate((self._data[keep], other._data)), compiled=self._compiled)

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of joints."""
        return self._data.shape[2]

    def __len__(self) -> int:
        """Number of segments."""
        return self._starts.size

    @property
    def starts(self) -> np.ndarray:
        """Segment starts [s] (read-only)."""
        return self._starts

    @property
    def durations(self) -> np.ndarray:
        """Segment lengths T [s] (read-only)."""
        return self._durations

    @property
    def forms(self) -> np.ndarray:
        """Segment forms, 0 blend or 1 polynomial (read-only)."""
        return self._forms

    @property
    def compiled(self) -> bool:
        """Whether :meth:`sample` runs the numba kernel."""
        return self._compiled

    @property
    def end(self) -> float:
        """Motion time [s] at which the last segment ends (held at rest from then on)."""
        return float(self._starts[-1] + self._durations[-1])

    def __repr__(self) -> str:
        return (f"PiecewiseQuintic({len(self)} segments, {self.n} joints, "
                f"tau {self._starts[0]:g} .. {self.end:g} s)")

    # ------------------------------------------------------------------ sampling
    def program(self, *, origin: float = 0.0, capacity: int | None = None) -> np.ndarray:
        """This trajectory as a program of :mod:`flex_trajectory.kernels` (kind 3).

        Parameters
        ----------
        origin : float, keyword-only
            The loop time [s] of τ = 0: the program samples τ = t − origin (0: the loop's
            time is the motion time, so the floats are the motion time's own).
        capacity : int or None, keyword-only
            Segments the array holds, padded with NaN (e.g.
            :data:`~flex_trajectory.kernels.SEGMENTS_CAPACITY`, for a buffer that is
            overwritten in place); None: exactly ``len(self)``.

        Raises
        ------
        ValueError
            More segments than ``capacity``.
        """
        return piecewise_program(self._forms, self._starts, self._durations, self._data,
                                 origin=origin, capacity=capacity)

    def sample(self, tau) -> Reference:
        """Evaluate the trajectory at the motion time ``tau``.

        Parameters
        ----------
        tau : float
            Motion time [s], finite.

        Returns
        -------
        Reference
            Position [rad], velocity [rad/s] and acceleration [rad/s²] at ``tau`` (its
            ``t`` is ``tau``).

        Raises
        ------
        ValueError
            If ``tau`` is not a finite scalar.
        """
        if type(tau) is not float or not math.isfinite(tau):  # noqa: E721 - the fast path
            tau = _check(tau, "tau", shape=())
        out = np.empty((3, self.n))
        if self._prog is not None:
            from .kernels import sample_program

            sample_program(self._prog, 0, tau, out)
            return Reference._trusted(tau, out[0], out[1], out[2])
        i = max(int(np.searchsorted(self._starts, tau, side="right")) - 1, 0)
        x = tau - self._starts[i]
        td = float(self._durations[i])
        d = self._data[i]
        if self._forms[i] == FORM_BLEND:
            # QuinticTrajectory.sample's numpy expressions, to the letter
            if x <= 0.0:
                s = 0.0
            elif x >= td:
                s = 1.0
            else:
                s = x / td
            blend = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
            d_blend = 30.0 * s**2 * (1.0 - s) ** 2
            dd_blend = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
            return Reference._trusted(tau, d[0] + blend * d[1], (d_blend / td) * d[1],
                                      (dd_blend / td**2) * d[1])
        clamped = x < 0.0 or x > td
        x = min(max(x, 0.0), td)
        c0, c1, c2, c3, c4, c5 = d
        out[0] = c0 + x * (c1 + x * (c2 + x * (c3 + x * (c4 + x * c5))))
        if clamped:
            out[1:] = 0.0
        else:
            out[1] = c1 + x * (2.0 * c2 + x * (3.0 * c3 + x * (4.0 * c4 + x * (5.0 * c5))))
            out[2] = 2.0 * c2 + x * (6.0 * c3 + x * (12.0 * c4 + x * (20.0 * c5)))
        return Reference._trusted(tau, out[0], out[1], out[2])

    # ------------------------------------------------------------------ extrema
    def _normalised(self) -> np.ndarray:
        """Coefficients b (m, 6, n) of every segment in s = x / T: θ = Σ b_j s^j."""
        b = self._data * (self._durations[:, None] ** np.arange(6))[:, :, None]
        blend = self._forms == FORM_BLEND
        delta = self._data[blend, 1]
        b[blend] = np.stack([self._data[blend, 0], 0.0 * delta, 0.0 * delta, 10.0 * delta,
                             -15.0 * delta, 6.0 * delta], axis=1)
        return b

    def peaks(self) -> Peaks:
        """Extreme positions and speeds per joint over the whole trajectory.

        Each segment is searched over the part of it that is sampled (up to the next
        segment's start, or its end): the extrema of a polynomial on an interval are at
        its ends or at real roots of its derivative, so overshoot between points is found
        exactly, not only at the points. The holds before the first and after the last
        segment add no new values (at rest, at the end positions).
        """
        m, n = len(self), self.n
        T = self._durations
        reach = T.copy()
        reach[:-1] = np.minimum(T[:-1], np.diff(self._starts))
        u_end = np.repeat(reach / T, n)  # per (segment, joint) row
        pos_c = self._normalised().transpose(0, 2, 1).reshape(m * n, 6)  # θ(s)
        vel_c = pos_c[:, 1:] * np.arange(1.0, 6.0)  # dθ/ds
        acc_c = vel_c[:, 1:] * np.arange(1.0, 5.0)  # d²θ/ds²
        u_pos = _candidates(vel_c, u_end)
        u_vel = _candidates(acc_c, u_end)
        pos = P.polyval(u_pos, pos_c.T[:, :, None], tensor=False).reshape(m, n, -1)
        vel = np.abs(P.polyval(u_vel, vel_c.T[:, :, None], tensor=False)
                     / np.repeat(T, n)[:, None]).reshape(m, n, -1)
        t_pos = (self._starts[:, None, None] + u_pos.reshape(m, n, -1) * T[:, None, None])
        t_vel = (self._starts[:, None, None] + u_vel.reshape(m, n, -1) * T[:, None, None])

        def pick(values, times, arg):
            flat = values.transpose(1, 0, 2).reshape(n, -1)  # joint x (segment, candidate)
            k = arg(flat, axis=1)
            return (flat[np.arange(n), k], times.transpose(1, 0, 2).reshape(n, -1)[
                np.arange(n), k])

        return Peaks(*pick(pos, t_pos, np.argmin), *pick(pos, t_pos, np.argmax),
                     *pick(vel, t_vel, np.argmax))


def _candidates(deriv, u_end):
    """Where a polynomial's extrema on [0, u_end] can be, per row: the ends and the real
    parts of the roots of its derivative ``deriv`` (rows of coefficients, low to high)
    inside (0, u_end). A root with a small imaginary part from rounding is tried too (any
    extra candidate is still a point of the segment, so it never overstates a peak);
    roots outside are replaced by the end 0."""
    roots = _roots(deriv).real
    inside = np.isfinite(roots) & (roots > 0.0) & (roots < u_end[:, None])
    return np.concatenate([np.zeros((deriv.shape[0], 1)), u_end[:, None],
                           np.where(inside, roots, 0.0)], axis=1)


def _roots(c):
    """Roots of every row of ``c`` (K, L) (polynomial coefficients, low to high), padded
    with NaN to L - 1 per row: the eigenvalues of the companion matrix, as
    numpy.polynomial.polynomial.polyroots computes them, but stacked per degree so that
    numpy.linalg.eigvals solves them all in one call (polyroots one by one takes about
    0.2 ms each, a second for a goal of 255 points)."""
    K, L = c.shape
    out = np.full((K, L - 1), np.nan, dtype=complex)
    nonzero = c != 0.0
    degree = np.where(nonzero.any(axis=1), L - 1 - np.argmax(nonzero[:, ::-1], axis=1), 0)
    for d in range(1, L):
        rows = np.flatnonzero(degree == d)
        if rows.size == 0:
            continue
        comp = np.zeros((rows.size, d, d))  # polycompanion's matrix, one per row
        comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        comp[:, :, -1] = -c[rows, :d] / c[rows, d : d + 1]
        out[rows, :d] = np.linalg.eigvals(comp)
    return out
