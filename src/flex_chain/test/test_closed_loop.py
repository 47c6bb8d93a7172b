"""Closed-loop facts of both composites on the full plant (offline loop, no ROS)."""

import numpy as np
import pytest

from flex_chain.closed_loop import build_stack, loop_spectral_radius, run_offline


@pytest.mark.parametrize("controller", ["snhc", "sclc"])
def test_sampled_loop_is_stable_with_tuned_sets(controller):
    stack = build_stack(controller, "tuned")
    for theta2 in (0.0, 0.5):
        radius, _, _ = loop_spectral_radius(stack, theta2)
        assert radius < 1.0


def test_paper_nn_gains_are_unstable_on_the_link_and_stable_on_the_rotor():
    """The paper's effective e_f gain (752.5 N m s/rad) closed on the link angle θ is
    non-collocated through the joint spring: unstable at 1 ms and still at 20 µs (the
    study: at any period). Closed on the rotor angle α (collocated with the torque) only
    the sampling limit K h / J ≈ 2 remains (h ≈ 44 µs with J = 0.02 kg m²): unstable at
    1 ms, stable at 20 µs. Measured radii: θ 24.4 / 1.059, α 44.4 / 0.99999942."""
    link = build_stack("snhc", "paper")
    rotor = build_stack("snhc", "paper", feedback="rotor")
    assert loop_spectral_radius(link, 0.0)[0] > 1.5
    assert loop_spectral_radius(link, 0.0, dt=2e-5)[0] > 1.01
    assert loop_spectral_radius(rotor, 0.0)[0] > 1.5
    assert loop_spectral_radius(rotor, 0.0, dt=2e-5)[0] < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("controller, bound", [("snhc", 0.03), ("sclc", 0.015)])
def test_closed_loop_tracks_paper_scenario(controller, bound):
    """Measured over 6 s: SNHC max |e| 0.0195 rad (final 4.1e-3, 1.9e-3), SCLC 7.3e-3 rad
    (final 6.6e-4, 4.7e-4); bounds are 1.5-2x those, final errors below 0.01 rad."""
    out = run_offline(build_stack(controller, "tuned"), duration=6.0)
    assert not out["diverged"]
    e = out["theta_d"] - out["x"][:, :2]
    print(controller, "max |e|", np.abs(e).max(), "final", np.abs(e[-1]))
    assert np.abs(e).max() < bound
    assert np.abs(e[-1]).max() < 0.01
    # Joint deflections stay small (rad) and torques bounded (N m).
    delta = out["x"][:, 6:8] - out["x"][:, :2]
    assert np.abs(delta).max() < 0.01 and np.abs(out["u"]).max() < 1.0


def test_snhc_run_is_deterministic():
    a = run_offline(build_stack("snhc", "tuned"), duration=0.4)
    b = run_offline(build_stack("snhc", "tuned"), duration=0.4)
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["u"], b["u"])
    assert np.abs(a["u"]).max() > 0
