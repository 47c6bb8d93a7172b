"""Tests of flex_analysis.study: the linearised loop, the sensor margins, trajectories, the
run worker, the claims aggregation, and a tiny end-to-end study."""

import argparse
import json
import math

import numpy as np
import pytest

from flex_analysis import study as S
from flex_chain.closed_loop import loop_spectral_radius
from flex_plant_sim.params import ArmParams
from flex_plant_sim.types import ArmState
from flex_slow_nn.factory import SensorView
from flex_trajectory.core import QuinticTrajectory

ONE = ArmParams(modes=1)  # 1-mode plants keep the tests short


def _one_period_radius(stack, theta2, h, eps=1e-7):
    """Nonlinear one-period map through the real simulator (RK4 substeps) and the
    controllers with the stack's sensor view, differentiated by central differences."""
    sim, fast, slow = stack.sim, stack.fast, stack.slow
    model = sim.model
    n_c = len(getattr(fast, "x_w", ()))
    x0 = np.zeros(model.nx + n_c)
    x0[1] = theta2
    x0[model.slices["alpha"]] = x0[model.slices["theta"]]
    ref = S._Ref(0.0, x0[:2].copy(), np.zeros(2), np.zeros(2))

    def step(z):
        slow.reset()
        fast.reset()
        x = z[: model.nx]
        if n_c:
            fast.x_w = z[model.nx:].copy()
        st = ArmState.from_vector(x, model.m)
        u_bar = slow.step(SensorView(st, stack.feedback), ref, h)
        u = u_bar + fast.step(st, u_bar, h)
        sim.reset(x)
        out = sim.step(u, h)
        return np.concatenate([out, fast.x_w]) if n_c else out

    J = np.array([(step(x0 + e) - step(x0 - e)) / (2 * eps)
                  for e in np.eye(len(x0)) * eps]).T
    slow.reset()
    fast.reset()
    sim.reset()
    return float(np.abs(np.linalg.eigvals(J)).max())


@pytest.fixture(scope="module")
def tuned_stack():
    return S.make_stack(S._by_name()["tuned"], seed=0)


def test_linearised_loop_matches_the_nonlinear_one_period_map(tuned_stack):
    lin = S.linearise_loop(tuned_stack, 0.0)
    r_lin = float(np.abs(S.discrete_eigs(lin, 1e-3)).max())
    # the package's own check (link feedback, RK4 simulator) and ours agree
    r_pkg, _, _ = loop_spectral_radius(tuned_stack, 0.0)
    assert r_lin == pytest.approx(r_pkg, abs=2e-6)
    assert r_lin < 1.0
    # continuous poles are the h → 0 limit of the sampled ones (the slow and flexible modes)
    pc = S.continuous_poles(lin)
    h = 1e-5
    pd = np.log(S.discrete_eigs(lin, h).astype(complex)) / h
    for p in pc[np.abs(pc) < 200]:
        assert np.min(np.abs(pd - p)) < 1e-3 * max(abs(p), 1.0)


def test_rotor_feedback_is_collocated_and_link_feedback_is_not():
    """The paper's gain 752.5 on e_f: on θ unstable in continuous time (any period); on α
    stable in continuous time, sampled stable only below h ≈ 2 J / K."""
    paper = S._by_name()["paper"]
    link = S.make_stack(paper)
    rotor = S.make_stack(paper.with_(feedback="rotor"))
    lin_l, lin_r = S.linearise_loop(link, 0.0), S.linearise_loop(rotor, 0.0)
    assert S._effective_gain(link.slow) == pytest.approx(752.5)
    assert S.continuous_poles(lin_l).real.max() > 100.0  # grows at ~2.8e3 /s
    assert S.continuous_poles(lin_r).real.max() < 0.0
    for h in (1e-3, 1e-4):
        assert np.abs(S.discrete_eigs(lin_r, h)).max() > 1.0
    assert np.abs(S.discrete_eigs(lin_r, 1e-5)).max() < 1.0
    h_lim = S._period_limit(lin_r)
    J = ArmParams().J_rotor
    assert 0.5 * 2 * J / 752.5 < h_lim < 1.2 * 2 * J / 752.5
    assert math.isnan(S._period_limit(lin_l))  # unstable already at 0.1 µs
    # the nonlinear one-period map through the simulator sees the same radius on α
    r_lin = float(np.abs(S.discrete_eigs(lin_r, 1e-4)).max())
    assert _one_period_radius(rotor, 0.0, 1e-4) == pytest.approx(r_lin, rel=1e-4)
    # the static gain limit on θ is a few N m s/rad (the audit's "about 3"; measured 2.45)
    K_lim, _ = S._gain_limit(lin_l, 752.5)
    assert 1.0 < K_lim < 5.0
    assert S.continuous_poles(lin_l, 0.8 * K_lim / 752.5).real.max() < 0
    assert S.continuous_poles(lin_l, 1.2 * K_lim / 752.5).real.max() > 0


def test_quintic_reference_equals_the_trajectory_package():
    ref, pkg = S.QuinticReference(), QuinticTrajectory.paper_scenario()
    for t in (-1.0, 0.0, 0.7, 2.0, 3.999, 4.0, 9.0):
        a, b = ref.sample(t), pkg.sample(t)
        for f in ("pos", "vel", "acc"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-14, atol=1e-15)


def test_repeated_trajectory_goes_and_returns():
    tr = S.RepeatedTrajectory(3, t_move=2.0, t_hold=0.5)
    assert tr.duration == pytest.approx(15.0) and len(tr.trial_windows()) == 3
    th0, thf = np.zeros(2), np.array([np.pi / 2, np.pi / 6])
    for k in range(3):
        t0 = k * tr.period
        np.testing.assert_allclose(tr.sample(t0).pos, th0, atol=1e-12)
        np.testing.assert_allclose(tr.sample(t0 + 2.2).pos, thf, atol=1e-12)
        np.testing.assert_allclose(tr.sample(t0 + 4.7).pos, th0, atol=1e-12)
    # continuous with zero rate at every switch
    for t in (2.0, 2.5, 4.5, 5.0):
        a, b = tr.sample(t - 1e-9), tr.sample(t + 1e-9)
        np.testing.assert_allclose(a.pos, b.pos, atol=1e-8)
        assert np.abs(b.vel).max() < 1e-6


def test_run_case_reports_metrics_outcomes_and_errors():
    cfg = S._by_name()["paper"]
    res = S.run_case(S._job(cfg, 0.05, params=ONE, series=["e"], every=1))
    assert res["error"] is None
    m = res["metrics"]
    assert m["diverged"] and m["outcome"] == "diverged" and m["t_diverged_s"] < 0.05
    assert res["series"]["e"].shape[1] == 2
    bad = S.run_case(S._job(cfg.with_(hinf="nope"), 0.05, params=ONE))
    assert bad["metrics"] is None and "hinf" in bad["error"]


def _metric(scale, lam=1.0):
    m = dict(modes=2, diverged=False, t_diverged_s=math.nan, decay_segments=4,
             decay_segment_s=2.0, outcome="finished", cause="")
    for i in (1, 2):
        m[f"e{i}_decay_env_per_s"] = lam
        for k in ("e{i}_rms_after_td_rad", "delta{i}_offman_rms_rad",
                  "delta{i}_offman_rms_after_td_rad", "v{i}_offman_rms_m",
                  "v{i}_offman_rms_after_td_m", "u{i}_peak_Nm", "u{i}_rms_Nm",
                  "q{i}1_offman_rms_sqrtkg_m", "q{i}1_offman_rms_after_td_sqrtkg_m",
                  "q{i}2_offman_rms_sqrtkg_m", "q{i}2_offman_rms_after_td_sqrtkg_m"):
            m[k.format(i=i)] = scale
    return m


def test_claims_table_holds_only_in_every_seed():
    base = _metric(1.0, lam=0.5)
    runs = [dict(metrics=_metric(0.5, lam=1.0), error=None, seed=s) for s in range(3)]
    t = S._claims_table(runs, base, "x")
    assert t["n_holds"] == 6 and all(c["holds_in"] == "3/3" for c in t["claims"])
    runs[1]["metrics"]["delta2_offman_rms_rad"] = 2.0  # one seed worse on one number
    t = S._claims_table(runs, base, "x")
    c = {x["id"]: x for x in t["claims"]}
    assert not c["deflection"]["holds"] and c["deflection"]["holds_in"] == "2/3"
    spread = c["deflection"]["deciding"]["delta2_offman_rms_rad"]
    assert spread["config"]["max"] == 2.0 and spread["baseline"] == 1.0
    assert c["tip"]["holds"]


def test_cli_registers_study():
    from flex_cli.study import add_commands, summary_lines

    ap = argparse.ArgumentParser()
    add_commands(ap.add_subparsers(dest="cmd"))
    a = ap.parse_args(["study", "--out", "x", "--quick", "--jobs", "2", "--json"])
    assert (a.out, a.quick, a.jobs, a.json) == ("x", True, 2, True)
    with pytest.raises(SystemExit):
        ap.parse_args(["study", "--jobs", "0"])
    lines = summary_lines(dict(meta=dict(quick=True, n_jobs=3, wall_s=1.0), conclusions=["c"],
                               claims={"tuned": dict(n_holds=1, n_applicable=6, claims=[
                                   dict(id="torque", holds=True)])}))
    assert "tuned: 1/6 claims hold (torque)" in "\n".join(lines)


@pytest.mark.slow
def test_tiny_study_writes_its_schema(tmp_path, monkeypatch):
    orig = S._sizes

    def tiny(quick):
        P = orig(True)
        P.update(claims_s=0.2, claims=("paper", "tuned"), lr_rates=(1.0,), lr_s=0.1,
                 trials=dict(repeat=2, t_move=0.05, t_hold=0.02), trial_configs=("tuned",),
                 tradeoff_s=0.1, omega_n=(4.0,), K_D=(2.5,), mc_draws=1, mc_s=0.1,
                 scen_s=0.1, paper_rotor_s=0.002, n_grid=2, div_s=0.01, set_s=0.1,
                 set_delays=(1,), set_trials=dict(repeat=2, t_move=0.05, t_hold=0.02),
                 mech_trials=dict(repeat=2, t_move=0.05, t_hold=0.02),
                 mech_configs=("mech_base",), mech_theta2=(0.0,), pole_scan=(0.0,),
                 est_mc_draws=1)
        return P

    monkeypatch.setattr(S, "_sizes", tiny)
    monkeypatch.setattr(S, "SCENARIOS", {"nominal": {}, "delay_1": dict(delay_periods=1)})
    d = S.study(tmp_path, quick=True, jobs=1, progress=False)
    on_disk = json.loads((tmp_path / "study.json").read_text())
    assert on_disk["schema_version"] == S.SCHEMA_VERSION
    for key in ("meta", "design", "mapping_check", "sensor", "slow_poles", "configs",
                "claims", "config_metrics", "learning", "lr_sweep", "trials", "tradeoff",
                "monte_carlo", "scenarios", "mechanism", "sets", "estimates", "conclusions",
                "figures", "errors"):
        assert key in on_disk, key
    est = on_disk["estimates"]
    assert set(est["targets"]) == {"rms_ratio", "claims", "q_error", "monte_carlo",
                                   "encoders_only"}
    assert est["encoders_only"]["refused"] and "cannot see" in est["encoders_only"]["reason"]
    main = est["sensor_sets"]["motor_link_gauges"]
    assert main["outcomes"][0]["outcome"] == "finished" and main["estimate_error"]["rows"] > 0
    assert est["monte_carlo"]["n_draws"] == 1
    s = on_disk["sets"]["residual"]
    for key in ("claims", "rms_6s", "trials", "monte_carlo", "delay_measurement",
                "delay_command", "period_2ms", "margins"):
        assert key in s and key in s["targets"] or key == "margins" or key.startswith(
            "delay_"), key
    assert set(s["targets"]) == {"claims", "rms_6s", "trials", "monte_carlo", "delay",
                                 "delay_command", "period_2ms"}
    assert s["margins"]["rows"] and "mech_base" in on_disk["mechanism"]["configs"]
    assert d["claims"]["paper"]["outcomes"][0]["outcome"] == "diverged"
    assert len(d["claims"]["paper"]["claims"]) == 6
    assert d["conclusions"] and (tmp_path / "study.md").read_text().startswith("# Study")
    assert len(d["figures"]) >= 5 and all((tmp_path / f).is_file() for f in d["figures"])
    # --no-figures: the same report from the same runs, without the figures
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "study_raw.pkl").write_bytes((tmp_path / "study_raw.pkl").read_bytes())
    d2 = S.rebuild_report(bare, progress=False, figures=False)
    assert d2["figures"] == [] and not list(bare.glob("*.png"))
    for key in ("claims", "monte_carlo", "sets", "estimates", "mechanism", "conclusions"):
        assert json.dumps(d2[key], sort_keys=True) == json.dumps(d[key], sort_keys=True)


def test_repeated_trials_carry_the_weights_over(tmp_path):
    res = S.repeated_trials(tmp_path, n_trials=2, configs=("tuned",), t_move=0.2, t_hold=0.05,
                            jobs=1, progress=False, thetaf=(0.02, 0.01))
    d = res["controllers"]["tuned"]
    assert d["outcome"] == "finished" and [t["trial"] for t in d["trials"]] == [1, 2]
    assert all(t["complete"] for t in d["trials"])
    # the second trial starts from the weights the first one left
    assert d["trials"][1]["w_norm_end"] != d["trials"][0]["w_norm_end"]
    assert (tmp_path / "trials.json").is_file() and res["figure"].endswith(".png")
    lr = S.lr_sweep(None, rates=(1.0,), seeds=(0, 1), duration=0.05, jobs=1, progress=False)
    assert lr["rows"][0]["n"] == 2 and lr["largest_stable_F"] == 1.0
