"""The controllers on estimates offline: the plant's sensors and the estimator between the
plant and the chain, compiled and in the Python reference loop."""

import numpy as np
import pytest

from flex_chain.closed_loop import build_stack, run_offline
from flex_estimator.core import UnobservableError
from flex_plant_sim.sensors import shipped_sensor_file

GAUGES = shipped_sensor_file("motor_link_gauges")


def _rms(a):
    return np.sqrt(np.mean(np.asarray(a) ** 2, axis=0))


def test_the_compiled_loop_on_estimates_equals_the_reference_loop():
    """The compiled loop calls the same sensor and estimator kernels in the same order as
    the Python loop (PlantLoop + ControlChain + Estimation): bit for bit."""
    ref = run_offline(build_stack("snhc", "residual", sensors=GAUGES), 0.5, engine="reference")
    got = run_offline(build_stack("snhc", "residual", sensors=GAUGES), 0.5, engine="compiled")
    assert ref.meta["engine"] == "reference" and got.meta["engine"] == "compiled"
    for field in ("x", "x_hat", "u", "theta_d", "u_applied"):
        np.testing.assert_array_equal(getattr(got, field), getattr(ref, field), err_msg=field)
    assert got.estimated and np.isfinite(got.x_hat).all()


def test_snhc_on_estimates_tracks_as_on_the_true_state_and_sees_the_modes():
    """The paper scenario: RMS e within 1.3x of the run on the true state, the modal
    coordinates estimated within 10 % of their RMS (the targets), and the estimate is not
    the true state (the controllers did see the sensors)."""
    true = run_offline(build_stack("snhc", "residual"), 6.0)
    est = run_offline(build_stack("snhc", "residual", sensors=GAUGES), 6.0)
    assert est.outcome == "finished" and not true.estimated
    ratio = _rms(est.theta_d - est.x[:, :2]) / _rms(true.theta_d - true.x[:, :2])
    assert ratio.max() <= 1.3, ratio
    q, qh = est.x[:, 2:6], est.x_hat[:, 2:6]
    err = np.sqrt(np.mean((qh - q) ** 2)) / np.sqrt(np.mean(q ** 2))
    assert err <= 0.1, err
    assert np.abs(est.x_hat - est.x).max() > 1e-6  # an estimate, not the state


def test_the_estimate_starts_from_the_first_reading():
    """A start away from zero: the first estimate is the posture the encoders read (within
    a count of the link encoders, 2π/4096 rad), so the motion starts where the arm is."""
    s = run_offline(build_stack("snhc", "residual", sensors=GAUGES, theta0=[0.3, -0.2]), 0.2)
    assert s.outcome == "finished"
    count = 2 * np.pi / 4096
    np.testing.assert_allclose(s.x_hat[0, :2], [0.3, -0.2], rtol=0, atol=count)
    zero = run_offline(build_stack("snhc", "residual", sensors=GAUGES), 0.2)
    assert np.abs(zero.x_hat[0, :2]).max() < count  # from zero, it reads zero


def test_encoders_only_is_refused_with_a_reason():
    with pytest.raises(UnobservableError, match="cannot see what the controllers need"):
        build_stack("snhc", "residual", sensors=shipped_sensor_file("encoders_only"))
    stack = build_stack("snhc", "residual", sensors=shipped_sensor_file("encoders_only"),
                        allow_unobservable=True)
    assert not stack.estimation.estimator.observability.ok
