"""Tests of flex_trajectory.core: the quintic reference of the paper's scenario."""

import numpy as np
import pytest

from flex_trajectory.core import QuinticTrajectory, Reference, paper_scenario

THETA0 = np.array([0.3, -0.2, 1.0])
THETAF = np.array([-0.5, 0.7, 1.0])
TD = 2.5


@pytest.fixture
def traj():
    return QuinticTrajectory(THETA0, THETAF, TD)


def test_paper_scenario_values():
    for tr in (QuinticTrajectory.paper_scenario(), paper_scenario()):
        np.testing.assert_array_equal(tr.theta0, [0.0, 0.0])
        np.testing.assert_allclose(tr.thetaf, [np.pi / 2, np.pi / 6], rtol=0, atol=1e-15)
        assert tr.duration == 4.0
        ref = tr.sample(4.0)
        assert isinstance(ref, Reference)
        assert ref.pos.shape == ref.vel.shape == ref.acc.shape == (2,)


def test_boundary_conditions(traj):
    start, end = traj.sample(0.0), traj.sample(TD)
    np.testing.assert_allclose(start.pos, THETA0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(end.pos, THETAF, rtol=0, atol=1e-15)
    for ref in (start, end):
        np.testing.assert_allclose(ref.vel, 0.0, atol=1e-15)
        np.testing.assert_allclose(ref.acc, 0.0, atol=1e-15)
    assert start.t == 0.0 and end.t == TD


def test_coefficients_match_independent_boundary_value_solve(traj):
    # Solve the 6 rest-to-rest conditions for the quintic's coefficients with a linear
    # system (independent of the closed form in the code) and compare at many times.
    def rows(t):
        p = np.array([t**k for k in range(6)])
        v = np.array([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
        a = np.array([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
        return p, v, a

    p0, v0, a0 = rows(0.0)
    pf, vf, af = rows(TD)
    lhs = np.vstack([p0, v0, a0, pf, vf, af])
    for j in range(THETA0.size):
        rhs = np.array([THETA0[j], 0.0, 0.0, THETAF[j], 0.0, 0.0])
        c = np.linalg.solve(lhs, rhs)
        for t in np.linspace(0.0, TD, 37):
            p, v, a = rows(t)
            ref = traj.sample(t)
            assert ref.pos[j] == pytest.approx(p @ c, abs=1e-12)
            assert ref.vel[j] == pytest.approx(v @ c, abs=1e-12)
            assert ref.acc[j] == pytest.approx(a @ c, abs=1e-11)


def test_closed_form_facts(traj):
    # Symmetry of the minimum-jerk quintic: half-way at t_d/2 with peak speed 15/8 |d|/t_d
    # and zero acceleration; peak acceleration 10/sqrt(3) |d|/t_d^2 at s = 1/2 -+ sqrt(3)/6.
    delta = THETAF - THETA0
    mid = traj.sample(TD / 2)
    np.testing.assert_allclose(mid.pos, THETA0 + delta / 2, atol=1e-15)
    np.testing.assert_allclose(mid.vel, 15.0 / 8.0 * delta / TD, atol=1e-15)
    np.testing.assert_allclose(mid.acc, 0.0, atol=1e-14)
    s_star = 0.5 - np.sqrt(3.0) / 6.0
    np.testing.assert_allclose(traj.sample(s_star * TD).acc, 10.0 / np.sqrt(3.0) * delta / TD**2,
                               rtol=1e-12, atol=1e-15)
    grid = np.linspace(0.0, TD, 2001)
    vel = np.array([traj.sample(t).vel for t in grid])
    assert np.max(np.abs(vel[:, 0])) == pytest.approx(15.0 / 8.0 * abs(delta[0]) / TD, rel=1e-9)


@pytest.mark.parametrize("t", np.linspace(0.01, TD - 0.01, 41))
def test_derivatives_against_central_differences(traj, t):
    h = 1e-5
    lo, hi, mid = traj.sample(t - h), traj.sample(t + h), traj.sample(t)
    np.testing.assert_allclose((hi.pos - lo.pos) / (2 * h), mid.vel, rtol=0, atol=1e-8)
    np.testing.assert_allclose((hi.vel - lo.vel) / (2 * h), mid.acc, rtol=0, atol=1e-8)


def test_derivatives_across_the_ends_by_differences(traj):
    # Through t = 0 and t = t_d the reference joins a held segment. Near the ends the
    # quintic behaves as 10 |s|^3 |d| (the jerk jumps, 60 |d| / t_d^3), so differences
    # straddling an end see only the leading terms: |pos(h) - pos(-h)| / 2h = 5 h^2 |d| / t_d^3
    # and |vel(h) - vel(-h)| / 2h = 15 h |d| / t_d^3, i.e. velocity and acceleration 0 there.
    delta = np.abs(THETAF - THETA0)
    for h in (1e-3, 1e-4):
        for t in (0.0, TD):
            lo, hi = traj.sample(t - h), traj.sample(t + h)
            d_pos = np.abs(hi.pos - lo.pos) / (2 * h)
            d_vel = np.abs(hi.vel - lo.vel) / (2 * h)
            np.testing.assert_allclose(d_pos, 5 * h**2 * delta / TD**3, rtol=2e-2, atol=1e-12)
            np.testing.assert_allclose(d_vel, 15 * h * delta / TD**3, rtol=2e-2, atol=1e-12)


def test_continuity_at_td(traj):
    eps = 1e-9
    before, at, after = traj.sample(TD - eps), traj.sample(TD), traj.sample(TD + eps)
    for a, b in ((before, at), (at, after)):
        np.testing.assert_allclose(a.pos, b.pos, atol=1e-12)
        np.testing.assert_allclose(a.vel, b.vel, atol=1e-12)
        np.testing.assert_allclose(a.acc, b.acc, atol=1e-7)


@pytest.mark.parametrize("t", [TD, TD + 1e-6, TD + 1.0, 1e6])
def test_held_after_td(traj, t):
    ref = traj.sample(t)
    np.testing.assert_array_equal(ref.pos, THETAF)
    np.testing.assert_array_equal(ref.vel, 0.0)
    np.testing.assert_array_equal(ref.acc, 0.0)
    assert ref.t == t


@pytest.mark.parametrize("t", [-1e-9, -1.0, -1e6])
def test_held_before_start(traj, t):
    ref = traj.sample(t)
    np.testing.assert_array_equal(ref.pos, THETA0)
    np.testing.assert_array_equal(ref.vel, 0.0)
    np.testing.assert_array_equal(ref.acc, 0.0)


def test_monotone_between_ends(traj):
    grid = np.linspace(0.0, TD, 501)
    pos = np.array([traj.sample(t).pos for t in grid])
    sign = np.sign(THETAF - THETA0)
    assert np.all(np.diff(pos, axis=0) * sign >= -1e-15)


def test_sample_returns_immutable_reference(traj):
    ref = traj.sample(1.0)
    with pytest.raises(ValueError):
        ref.pos[0] = 1.0
    with pytest.raises(AttributeError):
        ref.t = 2.0
    # mutating the constructor inputs or the returned copies does not change the trajectory
    theta0 = np.array([0.0, 0.0])
    tr = QuinticTrajectory(theta0, [1.0, 1.0], 1.0)
    theta0[0] = 5.0
    tr.theta0[1] = 5.0
    np.testing.assert_array_equal(tr.sample(0.0).pos, [0.0, 0.0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"theta0": [0.0, np.nan], "thetaf": [1.0, 1.0], "duration": 1.0}, "theta0"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, np.inf], "duration": 1.0}, "thetaf"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0, 1.0], "duration": 1.0}, "thetaf"),
        ({"theta0": [[0.0, 0.0]], "thetaf": [1.0, 1.0], "duration": 1.0}, "theta0"),
        ({"theta0": [], "thetaf": [], "duration": 1.0}, "theta0"),
        ({"theta0": ["a", 0.0], "thetaf": [1.0, 1.0], "duration": 1.0}, "theta0"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "duration": 0.0}, "duration"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "duration": -2.0}, "duration"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "duration": np.inf}, "duration"),
        ({"theta0": [0.0, 0.0], "thetaf": [1.0, 1.0], "duration": [1.0, 2.0]}, "duration"),
    ],
)
def test_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        QuinticTrajectory(**kwargs)


@pytest.mark.parametrize("t", [np.nan, np.inf, -np.inf, [1.0, 2.0], "x"])
def test_sample_rejects_bad_time(traj, t):
    with pytest.raises(ValueError, match=r"^t\b"):
        traj.sample(t)


def test_reference_validation():
    with pytest.raises(ValueError, match=r"^vel\b"):
        Reference(0.0, [0.0, 0.0], [0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"^acc\b"):
        Reference(0.0, [0.0, 0.0], [0.0, 0.0], [np.nan, 0.0])
    with pytest.raises(ValueError, match=r"^t\b"):
        Reference(np.nan, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])


# --------------------------------------------------------------------------- compiled
def test_the_kernel_equals_the_numpy_expressions():
    """The numba quintic (what every deployment samples) against this module's numpy
    expressions: equal to rounding (numba's s**3 is not CPython's pow, last bits differ)."""
    from flex_trajectory.kernels import AVAILABLE

    if not AVAILABLE:
        pytest.skip("numba not available")
    a = QuinticTrajectory([0.3, -1.0], [1.9, 0.5], 2.5)
    b = QuinticTrajectory([0.3, -1.0], [1.9, 0.5], 2.5, compiled=False)
    diff = 0.0
    for t in np.concatenate([np.linspace(-1.0, 3.5, 4001), [0.0, 2.5, 1e-12, 2.5 - 1e-12]]):
        x, y = a.sample(float(t)), b.sample(float(t))
        for f in ("pos", "vel", "acc"):
            np.testing.assert_allclose(getattr(x, f), getattr(y, f), rtol=1e-14, atol=1e-15)
            diff = max(diff, float(np.abs(getattr(x, f) - getattr(y, f)).max()))
    assert diff < 1e-14
    assert a.sample(2.5).vel.tolist() == [0.0, 0.0]  # held exactly at the goal


def test_programs_sample_like_the_objects():
    from flex_trajectory.kernels import AVAILABLE, sample_program, table_program

    if not AVAILABLE:
        pytest.skip("numba not available")
    traj = QuinticTrajectory.paper_scenario()
    prog = traj.program()
    out = np.empty((3, 2))
    ts = [k * 1e-3 for k in range(0, 6000, 37)]
    for k, t in enumerate(ts):
        assert sample_program(prog, k, t, out)
        ref = traj.sample(t)
        assert out[0].tolist() == ref.pos.tolist() and out[2].tolist() == ref.acc.tolist()
    samples = [traj.sample(t) for t in ts]
    table = table_program([s.pos for s in samples], [s.vel for s in samples],
                          [s.acc for s in samples])
    for k in range(len(ts)):
        assert sample_program(table, k, -1.0, out)  # a table is read by row, not by time
        assert out[1].tolist() == samples[k].vel.tolist()
    assert not sample_program(table, len(ts), 0.0, out)  # no such row
    assert not sample_program(np.array([9.0, 2.0]), 0, 0.0, out)  # no such kind
    with pytest.raises(ValueError, match="pos, vel, acc"):
        table_program(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((2, 2)))
