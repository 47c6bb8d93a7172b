"""Tests of flex_trajectory.piecewise and flex_trajectory.goals: piecewise-quintic goals.

Facts checked against independent methods: each segment against a 6x6 boundary-value solve
(numpy.linalg.solve, not the planner's closed form), the derivatives against differences of
the sampled positions, the extrema against dense sampling, and the paper's scenario against
:class:`QuinticTrajectory` bit for bit.
"""

import math

import numpy as np
import pytest

from flex_trajectory.core import QuinticTrajectory, Reference
from flex_trajectory.goals import (
    MAX_POINTS,
    REASONS,
    GoalRefused,
    JointLimits,
    check_limits,
    goal_points,
    plan_goal,
    point_goal,
    replace_goal,
)
from flex_trajectory.kernels import AVAILABLE, SEGMENTS_CAPACITY, sample_program
from flex_trajectory.piecewise import PiecewiseQuintic

needs_numba = pytest.mark.skipif(not AVAILABLE, reason="numba not available")

JOINTS = ("joint1", "joint2")
PAPER_THETAF = [np.pi / 2.0, np.pi / 6.0]
PAPER_TIMES = [k * 0.001 for k in range(6001)]

# A goal with velocities and accelerations at its points, from a moving start.
START = (np.array([0.1, -0.3]), np.array([0.2, -0.1]), np.array([0.5, 0.3]))
TIMES = [0.8, 1.7, 3.0]
POS = [[0.6, 0.2], [1.0, -0.4], [0.4, 0.1]]
VEL = [[0.5, 0.0], [-0.3, 0.2], [0.0, 0.0]]
ACC = [[0.1, -1.0], [0.0, 0.5], [0.0, 0.0]]


def sample_all(traj, taus):
    refs = [traj.sample(float(t)) for t in taus]
    return (np.array([r.pos for r in refs]), np.array([r.vel for r in refs]),
            np.array([r.acc for r in refs]))


def solve_quintic(s0, s1, T):
    """Coefficients (6, n) of the quintic through (p, v, a) = s0 at 0 and s1 at T, by a
    linear solve of the six boundary conditions (independent of the planner)."""
    def rows(t):
        return np.array([[t**k for k in range(6)],
                         [k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)],
                         [k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)]])

    lhs = np.vstack([rows(0.0), rows(T)])
    rhs = np.vstack([np.asarray(s0, float), np.asarray(s1, float)])
    return np.linalg.solve(lhs, rhs)


def poly_eval(c, x, d=0):
    """The d-th derivative of Σ c_k x^k (c: (6, n))."""
    return np.array([np.polynomial.polynomial.polyval(
        x, np.polynomial.polynomial.polyder(c[:, j], d) if d else c[:, j])
        for j in range(c.shape[1])])


def independent_segments(start, times, pos, vel, acc):
    """[(t0, T, coefficients)] of every segment of a goal, solved independently."""
    pts = [tuple(np.asarray(x, float) for x in start)] + [
        (np.asarray(pos[i], float), np.asarray(vel[i], float), np.asarray(acc[i], float))
        for i in range(len(times))]
    t = [0.0, *times]
    return [(t[i], t[i + 1] - t[i], solve_quintic(pts[i], pts[i + 1], t[i + 1] - t[i]))
            for i in range(len(times))]


def derivative_bounds(segments):
    """Upper bounds of |velocity|, |acceleration|, |jerk| over the segments (from the
    independent coefficients: Σ |k-th derivative coefficient| T^j)."""
    out = np.zeros(3)
    for _, T, c in segments:
        for d in (1, 2, 3):
            dc = np.polynomial.polynomial.polyder(c, d)
            bound = np.abs(dc) * (T ** np.arange(dc.shape[0]))[:, None]
            out[d - 1] = max(out[d - 1], bound.sum(axis=0).max())
    return out


@pytest.fixture
def goal():
    return goal_points(JOINTS, TIMES, POS, VEL, ACC)


@pytest.fixture
def traj(goal):
    return plan_goal(goal, START)


# --------------------------------------------------------------------------- paper scenario
@pytest.mark.parametrize("theta0", [[0.0, 0.0], [0.3, -0.2]])
@pytest.mark.parametrize("compiled", [None, False])
def test_the_paper_scenario_is_the_quintic_bit_for_bit(theta0, compiled):
    """A one-point goal at duration_s from (θ_measured, 0, 0) samples the very floats of
    QuinticTrajectory(θ_measured, θf, 4) at t = k * 1 ms, k = 0..6000 (numba kernel and
    numpy expressions alike), planned fresh or replacing the hold of the measured
    posture at τ = 0."""
    if compiled is None and not AVAILABLE:
        pytest.skip("numba not available")
    want = QuinticTrajectory(theta0, PAPER_THETAF, 4.0, compiled=compiled)
    z = np.zeros(2)
    fresh = plan_goal(point_goal(PAPER_THETAF, 4.0), (np.array(theta0), z, z),
                      compiled=compiled)
    replaced = replace_goal(PiecewiseQuintic.hold(theta0, compiled=compiled), 0.0,
                            point_goal(PAPER_THETAF, 4.0))
    rest = PiecewiseQuintic.rest_to_rest(theta0, PAPER_THETAF, 4.0, compiled=compiled)
    for got in (fresh, replaced, rest):
        assert len(got) == 1
        for t in PAPER_TIMES:
            a, b = want.sample(t), got.sample(t)
            assert b.t == t
            assert a.pos.tolist() == b.pos.tolist(), t
            assert a.vel.tolist() == b.vel.tolist(), t
            assert a.acc.tolist() == b.acc.tolist(), t


@needs_numba
def test_the_paper_scenarios_program_samples_as_kind_0_bit_for_bit():
    """The kind-3 program (compact and padded to the default capacity) read by the
    compiled chain's kernel gives the floats of today's kind-0 program."""
    kind0 = QuinticTrajectory.paper_scenario().program()
    traj = plan_goal(point_goal(PAPER_THETAF, 4.0), (np.zeros(2), np.zeros(2), np.zeros(2)))
    out0, out3 = np.empty((3, 2)), np.empty((3, 2))
    for prog in (traj.program(), traj.program(capacity=SEGMENTS_CAPACITY)):
        assert prog[0] == 3
        for k, t in enumerate(PAPER_TIMES):
            assert sample_program(kind0, k, t, out0) and sample_program(prog, k, t, out3)
            assert out0.tolist() == out3.tolist(), t


# --------------------------------------------------------------------------- segments
def test_segments_are_the_independent_boundary_value_solution(traj):
    segs = independent_segments(START, TIMES, POS, VEL, ACC)
    assert len(traj) == len(segs)
    for t0, T, c in segs:
        for x in np.linspace(0.0, T, 41)[:-1]:  # [start, end): this segment is active
            ref = traj.sample(t0 + x)
            for d, got in enumerate((ref.pos, ref.vel, ref.acc)):
                np.testing.assert_allclose(got, poly_eval(c, x, d), rtol=0, atol=1e-12)


def test_every_point_is_passed_at_its_time_with_its_velocity_and_acceleration(traj):
    for i, t in enumerate(TIMES):
        ref = traj.sample(t)
        np.testing.assert_allclose(ref.pos, POS[i], rtol=0, atol=1e-14)
        np.testing.assert_allclose(ref.vel, VEL[i], rtol=0, atol=1e-14)
        np.testing.assert_allclose(ref.acc, ACC[i], rtol=0, atol=1e-13)
        # the given velocity is the slope of the sampled positions there (central difference)
        h = 1e-5
        slope = (traj.sample(t + h).pos - traj.sample(t - h).pos) / (2 * h)
        if i < len(TIMES) - 1:
            np.testing.assert_allclose(slope, VEL[i], rtol=0, atol=1e-8)


def test_the_start_is_the_given_state_exactly(traj):
    ref = traj.sample(0.0)
    for got, want in zip((ref.pos, ref.vel, ref.acc), START, strict=True):
        assert got.tolist() == want.tolist()


def _jumps(traj, t, h):
    lo, hi = traj.sample(t - h), traj.sample(t + h)
    return [float(np.abs(getattr(hi, f) - getattr(lo, f)).max()) for f in ("pos", "vel", "acc")]


def test_continuous_in_position_velocity_acceleration_at_every_boundary(traj):
    """Across each point, and into the hold after the last one, the samples at t ± h differ
    by no more than 2 h times a bound of the next derivative (a jump would stay finite as
    h -> 0)."""
    bounds = derivative_bounds(independent_segments(START, TIMES, POS, VEL, ACC))
    for t in TIMES:
        for h in (1e-6, 1e-9):
            for jump, bound, rounding in zip(_jumps(traj, t, h), bounds, (1e-14, 1e-13, 1e-12),
                                             strict=True):
                assert jump <= 2 * h * bound + rounding, (t, h)


def test_the_check_sees_an_acceleration_jump():
    """The continuity bound of the test above fails on a reference whose acceleration
    jumps (two rest-to-rest quintics glued mid-motion), so it can fail."""
    a = PiecewiseQuintic.through([1.0], [[1.0, 0.0]], start=(np.zeros(2), np.zeros(2),
                                                               np.zeros(2)))
    b = PiecewiseQuintic.through([1.0], [[1.5, 0.0]], start=(a.sample(0.3).pos, np.zeros(2),
                                                               np.zeros(2)))
    glued = a.splice(0.3, b)
    jumps = _jumps(glued, 0.3, 1e-9)
    assert jumps[1] > 0.1 and jumps[2] > 1.0


def test_derivatives_are_the_differences_of_the_samples(traj):
    h = 1e-5
    for t in np.linspace(0.05, TIMES[-1] - 0.05, 47):
        if min(abs(t - p) for p in TIMES) < 2 * h:
            continue
        lo, mid, hi = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        np.testing.assert_allclose((hi.pos - lo.pos) / (2 * h), mid.vel, rtol=0, atol=1e-8)
        np.testing.assert_allclose((hi.vel - lo.vel) / (2 * h), mid.acc, rtol=0, atol=1e-7)


def test_held_before_the_start_and_after_the_end(traj):
    for tau in (-1e-9, -1.0, -1e6):
        ref = traj.sample(tau)
        assert ref.pos.tolist() == START[0].tolist()
        assert ref.vel.tolist() == [0.0, 0.0] and ref.acc.tolist() == [0.0, 0.0]
    last = traj.sample(TIMES[-1]).pos
    np.testing.assert_allclose(last, POS[-1], rtol=0, atol=1e-14)
    for tau in (TIMES[-1] + 1e-9, 10.0, 1e6):
        ref = traj.sample(tau)
        assert ref.pos.tolist() == last.tolist()
        assert ref.vel.tolist() == [0.0, 0.0] and ref.acc.tolist() == [0.0, 0.0]
    assert traj.end == TIMES[-1]


def test_rest_to_rest_through_every_point_without_velocities():
    """No velocities: each piece is the minimum-jerk quintic between consecutive points
    (QuinticTrajectory's), at rest at every point and monotone in between."""
    times, pos = [1.0, 2.5, 3.0], [[0.5, -0.5], [0.2, 0.4], [0.2, 1.0]]
    p0 = np.array([0.0, 0.1])
    traj = plan_goal(goal_points(JOINTS, times, pos), (p0, np.zeros(2), np.zeros(2)))
    ends = [p0, *map(np.array, pos)]
    t = [0.0, *times]
    for i in range(len(times)):
        piece = QuinticTrajectory(ends[i], ends[i + 1], t[i + 1] - t[i], compiled=False)
        grid = np.linspace(t[i], t[i + 1], 101)
        got = sample_all(traj, grid[:-1])
        want = sample_all(piece, grid[:-1] - t[i])
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-13)
        sign = np.sign(ends[i + 1] - ends[i])
        assert np.all(np.diff(got[0], axis=0) * sign >= -1e-15)
        at = traj.sample(t[i + 1])
        np.testing.assert_allclose(at.vel, 0.0, atol=1e-15)
        np.testing.assert_allclose(at.acc, 0.0, atol=1e-15)


def test_velocities_without_accelerations_use_zero_acceleration():
    traj = plan_goal(goal_points(JOINTS, [1.0, 2.0], [[0.5, 0.5], [1.0, 0.0]],
                                 [[0.4, -0.2], [0.0, 0.0]]), (np.zeros(2),) * 3)
    ref = traj.sample(1.0)
    np.testing.assert_allclose(ref.vel, [0.4, -0.2], atol=1e-14)
    np.testing.assert_allclose(ref.acc, 0.0, atol=1e-13)


def test_joints_are_mapped_by_name():
    a = goal_points(["joint2", "joint1"], TIMES, [p[::-1] for p in POS], [v[::-1] for v in VEL],
                    [x[::-1] for x in ACC])
    b = goal_points(JOINTS, TIMES, POS, VEL, ACC)
    for f in ("positions", "velocities", "accelerations"):
        assert getattr(a, f).tolist() == getattr(b, f).tolist()


def test_empty_optional_fields_mean_not_given():
    g = goal_points(JOINTS, [1.0, 2.0], [[0.1, 0.2], [0.3, 0.4]], [[], []], [[], []])
    assert g.velocities is None and g.accelerations is None


def test_hold_is_exact():
    hold = PiecewiseQuintic.hold([0.3, -0.2])
    for tau in (-5.0, 0.0, 0.5, 1.0, 3.0, 1e9):
        ref = hold.sample(tau)
        assert ref.pos.tolist() == [0.3, -0.2]
        assert ref.vel.tolist() == [0.0, 0.0] and ref.acc.tolist() == [0.0, 0.0]


# --------------------------------------------------------------------------- replacement
@pytest.mark.parametrize("tau_s", [0.37, 0.8, 2.2])
def test_a_replacing_goal_starts_without_a_jump(traj, tau_s):
    """Replace the running goal mid-motion (nonzero velocity and acceleration): the result
    is the running trajectory before the switch (bit for bit), starts at its state at the
    switch (bit for bit), and jumps across it by no more than the derivative bounds allow;
    the jerk may jump."""
    new = goal_points(JOINTS, [1.2, 2.0], [[-0.5, 0.8], [0.0, 0.3]])
    out = replace_goal(traj, tau_s, new)
    at = traj.sample(tau_s)
    got = out.sample(tau_s)
    for f in ("pos", "vel", "acc"):
        assert getattr(got, f).tolist() == getattr(at, f).tolist()
    # the running segment active just before the switch is kept up to it
    kept_from = traj.starts[traj.starts < tau_s][-1]
    assert len(out) == 3
    for tau in np.linspace(kept_from, tau_s, 50, endpoint=False):
        a, b = traj.sample(float(tau)), out.sample(float(tau))
        assert a.pos.tolist() == b.pos.tolist() and a.acc.tolist() == b.acc.tolist()
    start = (at.pos, at.vel, at.acc)
    segs = independent_segments(START, TIMES, POS, VEL, ACC) + [
        (tau_s + t0, T, c) for t0, T, c in independent_segments(
            start, [1.2, 2.0], [[-0.5, 0.8], [0.0, 0.3]], [[0, 0]] * 2, [[0, 0]] * 2)]
    bounds = derivative_bounds(segs)
    for h in (1e-6, 1e-9):
        for jump, bound, rounding in zip(_jumps(out, tau_s, h), bounds, (1e-14, 1e-13, 1e-12),
                                         strict=True):
            assert jump <= 2 * h * bound + rounding
    # the new goal's points are passed at their times after the switch
    np.testing.assert_allclose(out.sample(tau_s + 1.2).pos, [-0.5, 0.8], atol=1e-12)
    np.testing.assert_allclose(out.sample(tau_s + 5.0).pos, [0.0, 0.3], atol=1e-12)


def test_a_future_start_lets_the_running_trajectory_go_on_until_then(traj):
    out = replace_goal(traj, 0.5, point_goal([0.0, 0.0], 1.0), start_in=1.0)
    for tau in np.linspace(0.5, 1.5, 30, endpoint=False):
        assert out.sample(float(tau)).pos.tolist() == traj.sample(float(tau)).pos.tolist()
    assert out.starts[-1] == 1.5
    np.testing.assert_allclose(out.sample(2.5).pos, 0.0, atol=1e-14)


def test_a_start_in_the_past_keeps_the_points_times_and_drops_past_points():
    """Stamped 1.5 s ago with points at 1, 2, 3 s: the first point is past, the motion
    starts now from the running reference and reaches the others 0.5 and 1.5 s from now."""
    hold = PiecewiseQuintic.hold([0.0, 0.0])
    g = goal_points(JOINTS, [1.0, 2.0, 3.0], [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
    out = replace_goal(hold, 10.0, g, start_in=-1.5)
    assert out.starts.tolist() == [0.0, 10.0, 10.5]
    np.testing.assert_allclose(out.sample(10.5).pos, [0.2, 0.2], atol=1e-14)
    np.testing.assert_allclose(out.sample(11.5).pos, [0.3, 0.3], atol=1e-14)
    assert out.sample(10.0).pos.tolist() == [0.0, 0.0]


def test_repeated_replacements_keep_the_program_small():
    traj = PiecewiseQuintic.hold([0.0, 0.0])
    rng = np.random.default_rng(4)
    tau = 0.0
    for _ in range(20):
        g = goal_points(JOINTS, [0.6, 1.1], rng.uniform(-1, 1, (2, 2)))
        before = traj.sample(tau)
        traj = replace_goal(traj, tau, g)
        after = traj.sample(tau)
        assert before.pos.tolist() == after.pos.tolist()
        assert before.vel.tolist() == after.vel.tolist()
        assert before.acc.tolist() == after.acc.tolist()
        assert len(traj) <= 3
        tau += rng.uniform(0.1, 1.5)


# --------------------------------------------------------------------------- limits
def test_peaks_are_the_extrema_of_dense_samples(traj):
    """The exact extrema bound the dense samples, and exceed them by no more than the
    curvature allows between grid points (max |f''| step² / 8)."""
    grid = np.linspace(-0.1, TIMES[-1] + 0.1, 40001)
    step = grid[1] - grid[0]
    _, a_max, j_max = derivative_bounds(independent_segments(START, TIMES, POS, VEL, ACC))
    tol_pos, tol_vel = a_max * step**2 / 8 + 1e-12, j_max * step**2 / 8 + 1e-12
    pos, vel, _ = sample_all(traj, grid)
    pk = traj.peaks()
    np.testing.assert_array_less(pos.max(axis=0), pk.pos_max + 1e-12)
    np.testing.assert_array_less(pk.pos_max, pos.max(axis=0) + tol_pos)
    np.testing.assert_array_less(pk.pos_min, pos.min(axis=0) + 1e-12)
    np.testing.assert_array_less(pos.min(axis=0), pk.pos_min + tol_pos)
    np.testing.assert_array_less(np.abs(vel).max(axis=0), pk.vel_max + 1e-12)
    np.testing.assert_array_less(pk.vel_max, np.abs(vel).max(axis=0) + tol_vel)
    assert tol_pos < 1e-6 and tol_vel < 1e-4  # far below what a missed peak would be
    for j in range(2):  # and they occur where they say
        assert traj.sample(float(pk.t_pos_max[j])).pos[j] == pytest.approx(pk.pos_max[j],
                                                                            abs=1e-12)
        assert traj.sample(float(pk.t_pos_min[j])).pos[j] == pytest.approx(pk.pos_min[j],
                                                                            abs=1e-12)
        assert abs(traj.sample(float(pk.t_vel_max[j])).vel[j]) == pytest.approx(
            pk.vel_max[j], abs=1e-12)


def test_peaks_ignore_the_part_of_a_segment_cut_by_a_splice():
    """A motion to 3 rad replaced half-way by one to 1.5 rad never reaches 3 rad: the kept
    segment is searched only up to the switch."""
    a = PiecewiseQuintic.rest_to_rest([0.0, 0.0], [3.0, 0.0], 2.0)
    s = a.sample(1.0)
    out = a.splice(1.0, PiecewiseQuintic.through([1.0], [[1.5, 0.0]],
                                                 start=(s.pos, s.vel, s.acc)))
    dense = sample_all(out, np.linspace(0.0, 3.0, 30001))[0][:, 0].max()
    assert dense < 2.5
    assert out.peaks().pos_max[0] == pytest.approx(dense, abs=1e-6)


def test_an_overshoot_between_points_is_refused():
    """Every point is inside ±π, but the velocity given at the middle point carries the
    planned reference past π between the points: the limit check finds it."""
    times, pos, vel = [1.0, 2.0], [[3.0, 0.0], [3.1, 0.0]], [[2.0, 0.0], [0.0, 0.0]]
    start = (np.array([2.5, 0.0]), np.zeros(2), np.zeros(2))
    assert np.abs(pos).max() < math.pi
    g = goal_points(JOINTS, times, pos, vel)
    unchecked = PiecewiseQuintic.through(g.times, g.positions, g.velocities, start=start)
    dense = sample_all(unchecked, np.linspace(0.0, 2.0, 20001))[0][:, 0].max()
    assert dense > math.pi + 0.05
    with pytest.raises(GoalRefused) as exc:
        plan_goal(g, start)
    assert exc.value.reason == "position_limit"
    value = float(str(exc.value).split(" reaches ")[1].split(" rad")[0])
    assert value == pytest.approx(dense, abs=1e-5)
    assert str(exc.value).startswith("positions: joint1 reaches")


def test_a_velocity_peak_between_rest_points_is_refused():
    """6 rad in 1 s rest to rest: the points' mean speed is 6 rad/s, the quintic's peak
    15/8 * 6 = 11.25 rad/s > 10 rad/s at the middle."""
    start = (np.array([-3.0, 0.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(GoalRefused, match=r"^velocities: joint1 reaches 11\.25 rad/s at 0\.5 s"
                       ) as exc:
        plan_goal(point_goal([3.0, 0.0], 1.0), start)
    assert exc.value.reason == "velocity_limit"
    plan_goal(point_goal([3.0, 0.0], 1.2), start)  # 9.375 rad/s peak: accepted
    plan_goal(point_goal([3.0, 0.0], 1.0), start, limits=JointLimits.symmetric(velocity=11.3))


def test_a_goal_right_at_the_limit_is_accepted():
    traj = plan_goal(point_goal([math.pi, -math.pi], 2.0), (np.zeros(2),) * 3)
    check_limits(traj)
    limits = JointLimits([-1.0, -2.0], [0.5, 2.0], [1.0, 1.0])
    with pytest.raises(GoalRefused, match=r"^positions: joint1 reaches 0\.6 rad at 2 s, "
                                          r"outside its limits \[-1, 0\.5\] rad$"):
        plan_goal(point_goal([0.6, 0.0], 2.0), (np.zeros(2),) * 3, limits=limits)


# --------------------------------------------------------------------------- refusals
GOOD = {"joint_names": JOINTS, "times_from_start": [1.0, 2.0],
        "positions": [[0.1, 0.2], [0.3, 0.4]]}


@pytest.mark.parametrize("change, reason, message", [
    ({"joint_names": ["joint1", "joint3"]}, "joint_names",
     r"^joint_names: unknown joint 'joint3' \(the arm's joints are joint1, joint2\)$"),
    ({"joint_names": ["joint1"], "positions": [[0.1], [0.3]]}, "joint_names",
     r"^joint_names: joint 'joint2' missing from \['joint1'\]"),
    ({"joint_names": ["joint1", "joint1"]}, "joint_names",
     r"^joint_names: 'joint1' is given 2 times$"),
    ({"positions": [[0.1, 0.2], [0.3, 0.4, 0.5]]}, "lengths",
     r"^positions: point 1 has 3 values for 2 joint names$"),
    ({"times_from_start": [1.0, 2.0, 3.0]}, "lengths", r"^positions: 2 rows for 3 points$"),
    ({"velocities": [[0.1, 0.2], []]}, "lengths",
     r"^velocities: given for 1 of 2 points \(give them for every point or for none\)$"),
    ({"accelerations": [[0.1, 0.2]]}, "lengths", r"^accelerations: 1 rows for 2 points$"),
    ({"times_from_start": [], "positions": []}, "lengths", r"^points: the goal has no points$"),
    ({"positions": [[0.1, 0.2], [math.nan, 0.4]]}, "not_finite",
     r"^positions\[1\]\['joint1'\] is not finite \(nan\)$"),
    ({"velocities": [[0.1, math.inf], [0.0, 0.0]]}, "not_finite",
     r"^velocities\[0\]\['joint2'\] is not finite \(inf\)$"),
    ({"times_from_start": [1.0, math.inf]}, "not_finite",
     r"^time_from_start\[1\] is not finite \(inf\)$"),
    ({"times_from_start": [0.0, 2.0]}, "times", r"^time_from_start\[0\] = 0 s: must be > 0"),
    ({"times_from_start": [-1.0, 2.0]}, "times", r"^time_from_start\[0\] = -1 s: must be > 0"),
    ({"times_from_start": [1.5, 1.5]}, "times",
     r"^time_from_start\[1\] = 1\.5 s is not after time_from_start\[0\] = 1\.5 s"),
    ({"velocities": [[0.1, 0.2], [0.0, 0.5]]}, "final_state",
     r"^velocities\[1\]\['joint2'\] = 0\.5 rad/s: the last point must be at rest"),
    ({"velocities": [[0.1, 0.2], [0.0, 0.0]], "accelerations": [[0, 0], [-2.0, 0]]},
     "final_state", r"^accelerations\[1\]\['joint1'\] = -2 rad/s\^2: the last point must be"),
    ({"times_from_start": [0.01 * (k + 1) for k in range(MAX_POINTS + 1)],
      "positions": [[0.0, 0.0]] * (MAX_POINTS + 1)}, "too_many_points",
     rf"^points: {MAX_POINTS + 1} points, at most {MAX_POINTS} \(a trajectory program holds "
     rf"{SEGMENTS_CAPACITY} segments\)$"),
])
def test_each_refusal_names_the_field_and_the_value(change, reason, message):
    kwargs = {**GOOD, **change}
    goal_points(**GOOD)  # the unchanged goal is accepted
    with pytest.raises(GoalRefused, match=message) as exc:
        goal_points(**kwargs)
    assert exc.value.reason == reason and reason in REASONS
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("start_in, ok", [(-2.5, False), (-2.0, False), (-1.999, True),
                                          (0.0, True), (5.0, True)])
def test_a_goal_that_ends_in_the_past_is_refused(start_in, ok):
    g = goal_points(**GOOD)
    start = (np.array([0.3, 0.4]), np.zeros(2), np.zeros(2))
    if ok:
        plan_goal(g, start, start_in=start_in)
        return
    with pytest.raises(GoalRefused, match=r"^time_from_start: the goal ends [0-9.]+ s in the "
                                          r"past \(start -2\.?5? s from now, last "
                                          r"time_from_start 2 s\)$") as exc:
        plan_goal(g, start, start_in=start_in)
    assert exc.value.reason == "ends_in_past"


def test_a_goal_of_max_points_fits_the_program_after_a_replacement():
    times = [0.05 * (k + 1) for k in range(MAX_POINTS)]
    pos = [[0.1 * math.sin(0.1 * k), 0.0] for k in range(MAX_POINTS - 1)] + [[0.0, 0.0]]
    out = replace_goal(PiecewiseQuintic.hold([0.0, 0.0]), 0.5, goal_points(JOINTS, times, pos))
    assert len(out) == SEGMENTS_CAPACITY
    out.program(capacity=SEGMENTS_CAPACITY)
    with pytest.raises(ValueError, match="capacity"):
        out.program(capacity=SEGMENTS_CAPACITY - 1)


def test_bad_arguments_of_the_core_name_the_argument():
    z = np.zeros(2)
    with pytest.raises(ValueError, match=r"^times must be > 0"):
        PiecewiseQuintic.through([1.0, 0.5], [[0, 0], [0, 0]], start=(z, z, z))
    with pytest.raises(ValueError, match=r"^positions must have shape \(1, 2\)"):
        PiecewiseQuintic.through([1.0], [[0, 0, 0]], start=(z, z, z))
    with pytest.raises(ValueError, match=r"^velocities, accelerations: the last point must"):
        PiecewiseQuintic.through([1.0], [[0, 0]], [[1.0, 0]], start=(z, z, z))
    with pytest.raises(ValueError, match=r"^start vel"):
        PiecewiseQuintic.through([1.0], [[0, 0]], start=(z, [np.nan, 0.0], z))
    with pytest.raises(ValueError, match=r"^tau\b"):
        PiecewiseQuintic.hold(z).sample(np.nan)
    with pytest.raises(ValueError, match=r"^start_in must be finite"):
        plan_goal(goal_points(**GOOD), (z, z, z), start_in=math.nan)
    with pytest.raises(ValueError, match=r"^starts must increase"):
        PiecewiseQuintic([0, 0], [0.0, 0.0], [1.0, 1.0], np.zeros((2, 6, 2)))
    ref = plan_goal(goal_points(**GOOD), Reference(0.0, z, z, z)).sample(1.0)
    np.testing.assert_allclose(ref.pos, [0.1, 0.2], atol=1e-15)


# --------------------------------------------------------------------------- kernel
def _random_trajectory(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 6))
    times = np.cumsum(rng.uniform(0.2, 1.5, m))
    pos = rng.uniform(-1.0, 1.0, (m, 2))
    vel = rng.uniform(-1.0, 1.0, (m, 2))
    acc = rng.uniform(-2.0, 2.0, (m, 2))
    vel[-1] = acc[-1] = 0.0
    if seed % 3 == 0:
        vel = acc = None  # rest to rest: blend segments
    start = (rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2))
    traj = PiecewiseQuintic.through(times, pos, vel, acc, start=start, compiled=False)
    if seed % 2:  # and a replacement on top
        tau = float(rng.uniform(0.0, times[-1]))
        s = traj.sample(tau)
        goal = PiecewiseQuintic.through([0.7, 1.9], rng.uniform(-1, 1, (2, 2)),
                                        start=(s.pos, s.vel, s.acc), compiled=False)
        traj = traj.splice(tau, goal)
    return traj


@needs_numba
@pytest.mark.parametrize("seed", range(8))
def test_the_kernel_equals_the_numpy_reference_over_whole_trajectories(seed):
    ref = _random_trajectory(seed)
    kern = PiecewiseQuintic(ref.forms, ref.starts, ref.durations, ref._data, compiled=True)
    edges = np.concatenate([ref.starts, ref.starts + ref.durations])
    taus = np.concatenate([np.linspace(-0.5, ref.end + 0.5, 3001), edges,
                           np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)])
    want = np.stack(sample_all(ref, taus), axis=1)  # (taus, 3, n)
    got = np.stack(sample_all(kern, taus), axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    assert np.abs(got - want).max() < 1e-14
    prog = ref.program(capacity=SEGMENTS_CAPACITY)
    shifted = ref.program(origin=2.5)
    out = np.empty((3, 2))
    direct, moved = np.empty_like(got), np.empty_like(got)
    for i, tau in enumerate(taus):
        assert sample_program(prog, 7, float(tau), direct[i])  # k is not read for kind 3
        assert sample_program(shifted, 0, float(tau) + 2.5, out)  # the origin shifts τ
        moved[i] = out
    assert direct.tolist() == got.tolist()
    smooth = np.abs(taus - ref.starts[0]) > 1e-9  # (not at the step of a moving start)
    np.testing.assert_allclose(moved[smooth], got[smooth], rtol=1e-12, atol=1e-10)


@needs_numba
def test_a_fixed_capacity_program_is_overwritten_in_place():
    """The run-time swap: a buffer of the default capacity written with one trajectory
    and then another samples each in turn (the padding is never read)."""
    a = _random_trajectory(1)
    b = _random_trajectory(2)
    buf = a.program(capacity=SEGMENTS_CAPACITY)
    out = np.empty((3, 2))
    for traj in (a, b, a):
        buf[:] = traj.program(capacity=SEGMENTS_CAPACITY)
        for tau in np.linspace(-0.5, traj.end + 0.5, 301):
            assert sample_program(buf, 0, float(tau), out)
            s = traj.sample(float(tau))
            np.testing.assert_allclose(out, [s.pos, s.vel, s.acc], rtol=1e-14, atol=1e-14)


@needs_numba
def test_the_kernel_refuses_a_program_it_cannot_read():
    good = _random_trajectory(3).program(capacity=8)
    out = np.empty((3, 2))
    assert sample_program(good, 0, 0.0, out)
    for i, value in ((3, 0.0), (3, 9.0), (5 + 0, 7.0)):  # count 0, count > capacity, form
        bad = good.copy()
        bad[i] = value
        assert not sample_program(bad, 0, 0.0, out)
    assert not sample_program(good[:-1], 0, 0.0, out)  # shorter than its capacity
    nan_t = good.copy()
    assert sample_program(nan_t, 0, math.nan, out) and np.isnan(out[0]).all()
