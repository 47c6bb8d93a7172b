"""The compiled chain samples a piecewise-quintic goal (trajectory program kind 3).

The paper's scenario planned as a goal (one point at 4 s from the simulator's start at rest)
runs the whole compiled offline loop to the very floats of today's run (kind 0), and a
second goal replacing the first mid-run runs the compiled loop to the floats of the Python
reference loop.
"""

import numpy as np
import pytest

from flex_chain.closed_loop import build_stack, run_offline
from flex_trajectory.goals import plan_goal, point_goal, replace_goal
from flex_trajectory.kernels import AVAILABLE

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not available")

FIELDS = ("t", "stamps_ns", "x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "u_applied",
          "e_f", "z_norm", "w_norm", "v_norm", "f_hat", "tip", "tip_deflection", "energy")


def assert_identical(got, want):
    assert len(got) == len(want)
    assert (got.outcome, got.cause) == (want.outcome, want.cause)
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(got[f]), np.asarray(want[f]), err_msg=f)


def paper_goal():
    z = np.zeros(2)
    return plan_goal(point_goal([np.pi / 2.0, np.pi / 6.0], 4.0), (z, z, z))


def test_the_paper_scenario_as_a_goal_is_todays_run_bit_for_bit():
    want = run_offline(build_stack("snhc", "tuned"), 6.0, 1e-3, engine="compiled")
    stack = build_stack("snhc", "tuned", trajectory=paper_goal())
    assert stack.trajectory.program()[0] == 3
    got = run_offline(stack, 6.0, 1e-3, engine="compiled")
    assert got.outcome == "finished" and len(got) == 6001
    assert_identical(got, want)


def test_a_second_goal_mid_run_is_sampled_by_the_compiled_loop_as_in_python():
    traj = replace_goal(paper_goal(), 4.5, point_goal([0.8, -0.3], 3.0))
    got = run_offline(build_stack("snhc", "tuned", trajectory=traj), 8.0, 1e-3,
                      engine="compiled")
    want = run_offline(build_stack("snhc", "tuned", trajectory=traj), 8.0, 1e-3,
                       engine="reference")
    assert got.outcome == "finished"
    assert_identical(got, want)
    theta_d = np.asarray(got["theta_d"])
    t = np.asarray(got["t"])
    np.testing.assert_allclose(theta_d[t >= 7.5][-1], [0.8, -0.3], atol=1e-12)
    np.testing.assert_allclose(theta_d[np.argmin(np.abs(t - 4.5))], [np.pi / 2, np.pi / 6],
                               atol=1e-12)
    # the arm followed the second goal
    assert np.abs(theta_d - np.asarray(got["x"])[:, :2]).max() < 0.05
