"""The residual set in closed loop: its weights stay inside the bound its tuning law proves
over repeated trials, with no trend, and its loop is stable where the link-rate variant is
not (the facts of docs/STUDY.md section 10, checked on the plant, not on the formula)."""

import math

import numpy as np
import pytest

from flex_analysis.study.configs import _by_name
from flex_analysis.study.learning import trial_probe
from flex_analysis.study.linear import discrete_eigs, linearise_loop
from flex_analysis.study.runs import _job, run_case
from flex_analysis.study.trajectories import RepeatedTrajectory
from flex_slow_nn.residual import ResidualGains, weight_bounds

#: 3 go-and-return trials of 3 s moves (a harder motion than the paper's 4 s, so the
#: network has more to learn in a short run).
SPEC = dict(repeat=3, t_move=3.0, t_hold=0.5)


def _trials(**slow_options):
    cfg = _by_name()["residual"]
    dur = SPEC["repeat"] * 2 * (SPEC["t_move"] + SPEC["t_hold"])
    r = run_case(_job(cfg, dur, seed=0, trajectory=SPEC, trials=True, probe=20,
                      slow_options=slow_options or None))
    assert r["error"] is None, r["error"]
    windows = RepeatedTrajectory(SPEC["repeat"], SPEC["t_move"], SPEC["t_hold"]).trial_windows()
    return r, trial_probe(r["probe"], windows)


@pytest.mark.slow
def test_weights_stay_bounded_without_trend_over_repeated_trials():
    r, probe = _trials()
    assert r["outcome"] == "finished", r["cause"]
    w_bar, v_bar = weight_bounds(ResidualGains())
    assert max(p["w_norm_max"] for p in probe) <= w_bar
    assert max(p["v_change_max"] for p in probe) <= v_bar
    w = [p["w_norm_end"] for p in probe]
    assert w[-1] > 0.0  # it learned
    assert abs(w[-1] - w[-2]) <= 0.01 * w[-2]  # no trend: the last trial ends where it began
    # the same trials with (almost) no leakage: the weights grow trial after trial and leave
    # the bound of the set's κ, so the assertions above can fail
    _, loose = _trials(kappa=1e-6)
    w_loose = [p["w_norm_end"] for p in loose]
    assert w_loose[-1] > w_bar and w_loose[-1] > 1.2 * w_loose[-2]


def test_the_rotor_rate_keeps_the_joint_modes_stable_where_the_link_rate_does_not():
    # sampled loop at 1 ms, at rest at θ2 = π/3 (beyond the scenario's π/6): the link-rate
    # variant (β = 0) is unstable at the joint mode, the set (β = 0.5) is not
    by = _by_name()
    from flex_analysis.study.configs import make_stack

    radius = {}
    for name in ("residual", "residual_link_rate"):
        lin = linearise_loop(make_stack(by[name], seed=0), math.pi / 3)
        ev = discrete_eigs(lin, 1e-3)
        k = int(np.argmax(np.abs(ev)))
        radius[name] = (abs(ev[k]), abs(np.angle(ev[k])) / 1e-3)
    assert radius["residual"][0] < 1.0
    assert radius["residual_link_rate"][0] > 1.0 and radius["residual_link_rate"][1] > 500.0
