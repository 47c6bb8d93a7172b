"""Tests of flex_analysis.compare (metrics, claims, figures, Fig. 4) and .sweep."""

import json
import math

import numpy as np
import pytest

from flex_analysis import compare as R
from flex_analysis import sweep as S
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.singular import SingularPerturbation

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic(m=2, T=6.0, dt=1e-3, A=(2e-3, 1e-3), f=1.0, delta_peak=(3e-3, -5e-3),
              q_const=0.02, u_amp=(0.4, 0.2), v_amp=(0.01, 0.004), extras=False):
    """A samples dict with known answers (only the keys a recording has)."""
    t = np.arange(0.0, T + dt / 2, dt)
    n = len(t)
    theta_d = np.stack([np.pi / 2 * np.minimum(t / 4, 1), np.pi / 6 * np.minimum(t / 4, 1)], 1)
    e = np.stack([A[0] * np.sin(2 * np.pi * f * t), A[1] * np.sin(2 * np.pi * f * t)], 1)
    theta = theta_d - e
    bump = np.exp(-((t - 2.0) ** 2) / 0.05)
    delta = np.stack([delta_peak[0] * bump, delta_peak[1] * bump], 1)
    q = np.zeros((n, 2 * m))
    q[:, 0] = q_const  # q11
    q[:, m] = -q_const / 2  # q21
    if m >= 2:
        q[:, 1] = 1e-4 * np.cos(2 * np.pi * 3 * t)  # q12, RMS 1e-4/√2
    x = np.zeros((n, 8 + 4 * m))
    x[:, :2] = theta
    x[:, 2:2 + 2 * m] = q
    x[:, 2 + 2 * m:4 + 2 * m] = theta + delta
    u = np.stack([u_amp[0] * np.sign(np.sin(2 * np.pi * t + 0.1)), np.full(n, u_amp[1])], 1)
    v = np.stack([v_amp[0] * np.sin(2 * np.pi * 2 * t), v_amp[1] * np.sin(2 * np.pi * 2 * t)],
                 1)
    s = dict(t=t, x=x, theta_d=theta_d, u=u, u_bar=u * 0.9, u_f=u * 0.1, tip_deflection=v)
    if extras:
        s.update(e_f=np.zeros((n, 2)), z_norm=np.zeros(n), energy=np.zeros(n), diverged=False,
                 modes=m)
    return s


# ---------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------
def test_metrics_known_answers():
    A = (2e-3, 1e-3)
    m = R.metrics(synthetic(A=A))  # no 'modes', 'diverged', e_f, z_norm, energy
    assert m["modes"] == 2 and m["diverged"] is False and math.isnan(m["t_diverged_s"])
    for i, a in enumerate(A, start=1):
        assert m[f"e{i}_rms_rad"] == pytest.approx(a / math.sqrt(2), rel=1e-3)
        assert m[f"e{i}_peak_rad"] == pytest.approx(a, rel=1e-5)
        assert m[f"e{i}_final_rad"] == pytest.approx(0.0, abs=1e-12)  # sin(12π) = 0
        assert m[f"e{i}_rms_after_td_rad"] == pytest.approx(a / math.sqrt(2), rel=2e-3)
        assert m[f"e{i}_p2p_after_td_rad"] == pytest.approx(2 * a, rel=1e-5)
        # a sinusoid never settles and its envelope does not decay
        assert math.isnan(m[f"e{i}_settle_1pct_s"])
        assert abs(m[f"e{i}_decay_rate_per_s"]) < 1e-3
    assert m["delta1_peak_rad"] == pytest.approx(3e-3, rel=1e-9)
    assert m["delta2_peak_rad"] == pytest.approx(5e-3, rel=1e-9)
    # RMS of a Gaussian bump a·exp(−(t−2)²/c) over 6 s: a (√(π c/2) / 6)^½
    assert m["delta1_rms_rad"] == pytest.approx(3e-3 * (math.sqrt(math.pi * 0.025) / 6) ** 0.5,
                                                rel=1e-4)
    assert m["delta1_rms_after_td_rad"] < 1e-12
    assert m["q11_peak_sqrtkg_m"] == pytest.approx(0.02)
    assert m["q11_rms_sqrtkg_m"] == pytest.approx(0.02)
    assert m["q21_rms_sqrtkg_m"] == pytest.approx(0.01)
    assert m["q12_rms_sqrtkg_m"] == pytest.approx(1e-4 / math.sqrt(2), rel=1e-3)
    assert m["q22_peak_sqrtkg_m"] == 0.0
    assert m["v1_peak_m"] == pytest.approx(0.01, rel=1e-5)
    assert m["v2_rms_m"] == pytest.approx(0.004 / math.sqrt(2), rel=1e-3)
    assert m["v1_rms_after_td_m"] == pytest.approx(0.01 / math.sqrt(2), rel=2e-3)
    assert m["u1_peak_Nm"] == pytest.approx(0.4)
    assert m["u1_rms_Nm"] == pytest.approx(0.4, rel=1e-3)  # square wave
    assert m["u2_rms_Nm"] == pytest.approx(0.2)
    assert m["t_end_s"] == pytest.approx(6.0)


def test_metrics_decay_and_settling_of_an_exponential():
    s = synthetic()
    t = s["t"]
    tau = 0.25
    e = np.where(t < 4.0, 1e-2 * np.sin(np.pi * t / 4), 5e-3 * np.exp(-(t - 4) / tau))
    s["x"][:, 0] = s["theta_d"][:, 0] - e
    m = R.metrics(s)
    assert m["e1_decay_rate_per_s"] == pytest.approx(1 / tau, rel=1e-3)
    # |e| peaks at 1e-2 (t = 2); below 1e-4 once 5e-3 exp(−(t−4)/τ) < 1e-4
    assert m["e1_settle_1pct_s"] == pytest.approx(4 + tau * math.log(50), abs=2e-3)
    assert m["e1_p2p_after_td_rad"] == pytest.approx(5e-3, rel=1e-2)
    # a growing error has a negative rate
    s["x"][:, 0] = s["theta_d"][:, 0] - 1e-3 * np.exp(0.5 * t) * np.sin(2 * np.pi * 4 * t)
    assert R.metrics(s)["e1_decay_rate_per_s"] == pytest.approx(-0.5, rel=0.05)


def test_metrics_other_mode_counts_and_divergence():
    s = synthetic(m=1)
    s["diverged"] = True
    m = R.metrics(s)
    assert m["modes"] == 1 and "q12_rms_sqrtkg_m" not in m
    assert m["diverged"] is True and m["t_diverged_s"] == pytest.approx(6.0)
    m3 = R.metrics(synthetic(m=3, extras=True))
    assert m3["modes"] == 3 and m3["q13_peak_sqrtkg_m"] == 0.0
    assert m3["q21_peak_sqrtkg_m"] == pytest.approx(0.01)
    bad = synthetic()
    bad["x"] = bad["x"][:, :15]
    with pytest.raises(ValueError, match="8 \\+ 4m"):
        R.metrics(bad)
    with pytest.raises(KeyError, match="theta_d"):
        R.metrics({k: v for k, v in synthetic().items() if k != "theta_d"})


# ---------------------------------------------------------------------------------------
# claims
# ---------------------------------------------------------------------------------------
def _m(scale=1.0, lam=1.0, modes=2, diverged=False, segments=4):
    m = dict(modes=modes, diverged=diverged, t_diverged_s=1.5 if diverged else math.nan,
             decay_segments=segments, decay_segment_s=2.0)
    for i in (1, 2):
        m[f"e{i}_decay_env_per_s"] = lam
        m[f"e{i}_rms_after_td_rad"] = 1e-3 * scale
        m[f"e{i}_peak_rad"] = 3e-3 * scale
        m[f"delta{i}_peak_rad"] = 2e-3 * scale
        m[f"delta{i}_offman_rms_rad"] = 1e-3 * scale
        m[f"delta{i}_offman_rms_after_td_rad"] = 5e-4 * scale
        for j in range(1, modes + 1):
            m[f"q{i}{j}_peak_sqrtkg_m"] = 1e-2 * scale
            m[f"q{i}{j}_offman_rms_sqrtkg_m"] = 5e-3 * scale
            m[f"q{i}{j}_offman_rms_after_td_sqrtkg_m"] = 2e-3 * scale
        m[f"v{i}_peak_m"] = 1e-2 * scale
        m[f"v{i}_offman_rms_m"] = 4e-3 * scale
        m[f"v{i}_offman_rms_after_td_m"] = 1e-3 * scale
        m[f"u{i}_peak_Nm"] = 0.5 * scale
        m[f"u{i}_rms_Nm"] = 0.2 * scale
    return m


def _by_id(claims):
    return {c["id"]: c for c in claims}


def test_claims_hold_when_snhc_is_better_everywhere():
    c = _by_id(R.check_claims(_m(0.5, lam=3.0), _m(1.0, lam=0.1)))
    assert set(c) == {"tracking", "deflection", "mode1", "mode2", "tip", "torque"}
    assert all(v["holds"] and v["applicable"] for v in c.values())
    assert ("link 1: RMS off-manifold 0.002 vs 0.004, residual after t_d 0.0005 vs 0.001"
            in c["tip"]["numbers"])
    assert "peak v 0.005 vs 0.01" in c["tip"]["numbers"]  # peaks beside, not deciding
    assert c["deflection"]["deciding"] == ["delta{i}_offman_rms_rad",
                                           "delta{i}_offman_rms_after_td_rad"]
    # and none when SCLC is better
    c = _by_id(R.check_claims(_m(1.0, lam=0.1), _m(0.5, lam=3.0)))
    assert not any(v["holds"] for v in c.values())


def test_claims_need_both_joints_and_every_criterion():
    a, b = _m(0.5, lam=3.0), _m(1.0, lam=0.1)
    a["delta2_offman_rms_after_td_rad"] = 5.0  # joint 2's residual deflection worse
    a["u1_peak_Nm"] = 10.0  # joint 1's peak torque worse
    a["e2_decay_env_per_s"] = 0.05  # joint 2 decays slower
    a["v1_offman_rms_m"] = math.nan  # undecidable
    a["q11_peak_sqrtkg_m"] = 1.0  # a worse peak does not decide the mode claims
    c = _by_id(R.check_claims(a, b))
    assert not c["deflection"]["holds"] and not c["torque"]["holds"]
    assert not c["tracking"]["holds"] and not c["tip"]["holds"]
    assert c["mode1"]["holds"] and c["mode2"]["holds"]
    assert "✗" in c["deflection"]["numbers"]
    # faster decay but a larger residual error fails too
    a, b = _m(0.5, lam=3.0), _m(1.0, lam=0.1)
    a["e1_rms_after_td_rad"] = 1.0
    assert not _by_id(R.check_claims(a, b))["tracking"]["holds"]
    # a window after t_d shorter than 3 segments cannot judge decay
    c = _by_id(R.check_claims(_m(0.5, lam=3.0, segments=1), _m(1.0, lam=0.1, segments=1)))
    assert not c["tracking"]["applicable"] and "run too short" in c["tracking"]["numbers"]


def test_claims_second_modes_and_divergence():
    c = _by_id(R.check_claims(_m(0.5, lam=3.0, modes=1), _m(1.0, lam=0.1, modes=1)))
    assert not c["mode2"]["applicable"] and not c["mode2"]["holds"]
    assert "not applicable" in c["mode2"]["numbers"]
    assert c["mode1"]["holds"]
    c = _by_id(R.check_claims(_m(0.5, lam=3.0, diverged=True), _m(1.0, lam=0.1)))
    assert not any(v["holds"] for v in c.values())
    assert "SNHC diverged at t = 1.5 s" in c["tip"]["numbers"]
    c = _by_id(R.check_claims(_m(2.0, lam=0.1), _m(1.0, lam=3.0, diverged=True)))
    assert all(v["holds"] for v in c.values())


# ---------------------------------------------------------------------------------------
# figures and report files
# ---------------------------------------------------------------------------------------
def _is_png(path, min_bytes=10_000):
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and len(data) > min_bytes


def test_plot_figures_writes_pngs(tmp_path):
    small = dict(T=1.0, dt=5e-3)
    runs = {"SNHC": synthetic(**small), "SCLC": synthetic(A=(4e-3, 3e-3), extras=True, **small)}
    paths = R.plot_figures(runs, tmp_path / "figs")
    names = [p.name for p in paths]
    assert names == ["fig05_tracking.png", "fig06_joint_deflection.png",
                     "fig07_first_modes.png", "fig08_second_modes.png",
                     "fig09_tip_deflection.png", "fig10_torque.png"]
    assert all(_is_png(p) for p in paths)
    # one-mode runs have no second modal coordinates: no Fig. 8
    one = {"SNHC": synthetic(m=1, **small)}
    assert "fig08_second_modes.png" not in [p.name for p in R.plot_figures(one, tmp_path / "b")]


def test_plot_figures_with_a_diverged_run(tmp_path):
    good = synthetic(T=1.0, dt=5e-3)
    bad = synthetic(T=1.0, dt=5e-3)
    cut = len(bad["t"]) // 2
    bad = {k: v[:cut] for k, v in bad.items()}
    bad["x"] = bad["x"] * np.linspace(1, 1e6, cut)[:, None]
    bad["diverged"] = True
    paths = R.plot_figures({"SNHC": bad, "SCLC": good}, tmp_path)
    assert len(paths) == 6 and all(_is_png(p) for p in paths)


def test_write_report(tmp_path):
    runs = {"SNHC": synthetic(T=1.0, dt=5e-3), "SCLC": synthetic(T=1.0, dt=5e-3, A=(4e-3, 1e-3))}
    mets = {k: R.metrics(v) for k, v in runs.items()}
    claims = R.check_claims(mets["SNHC"], mets["SCLC"])
    files = R.write_report(tmp_path, runs, claims, mets, extra={"note": "synthetic"})
    assert {f.name for f in files} >= {"metrics.json", "metrics.md", "claims.md",
                                       "fig05_tracking.png"}
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["metrics"]["SCLC"]["e1_peak_rad"] == pytest.approx(4e-3, rel=1e-4)
    assert data["metrics"]["SNHC"]["e1_settle_1pct_s"] is None  # NaN → null
    assert data["extra"]["note"] == "synthetic"
    # the claims can be re-decided from the JSON (NaN stored as null)
    again = R.check_claims(data["metrics"]["SNHC"], data["metrics"]["SCLC"])
    assert [c["holds"] for c in again] == [c["holds"] for c in claims]
    md = (tmp_path / "metrics.md").read_text()
    assert "| metric | SNHC | SCLC |" in md and "`e1_rms_rad`" in md
    cl = (tmp_path / "claims.md").read_text()
    assert sum(line.startswith("| SNHC") for line in cl.splitlines()) == 6
    assert "| claim | holds | numbers |" in cl


# ---------------------------------------------------------------------------------------
# Fig. 4
# ---------------------------------------------------------------------------------------
def _fast_freqs(modes, theta2):
    """Natural frequencies of the undamped fast model, from the eigenvalues of A_f."""
    import dataclasses

    sp = SingularPerturbation(ArmModel(dataclasses.replace(ArmParams(), modes=modes)))
    A, _ = sp.fast_matrices(np.array([0.0, theta2]))
    return np.unique(np.round(np.abs(np.linalg.eigvals(A).imag), 6))


@pytest.mark.parametrize("theta2", [0.0, math.pi / 6])
def test_neglected_mode_uncertainty_small_low_large_at_the_neglected_modes(theta2):
    u = R.neglected_mode_uncertainty(theta2=theta2)
    w, sig = u["w"], u["sigma"]
    assert np.all(sig[w < 5.0] < 0.1)
    f1, f2 = _fast_freqs(1, theta2), _fast_freqs(2, theta2)
    # the modes of the two-mode model with no counterpart (within 10 %) in the one-mode model
    new = [f for f in f2 if np.min(np.abs(f1 - f) / f) > 0.10]
    assert len(new) >= 2
    for f in new:
        band = (w > 0.97 * f) & (w < 1.03 * f)
        assert sig[band].max() > 3.0, f"σ̄ small near the neglected mode at {f:.1f} rad/s"


def test_plot_fig4(tmp_path):
    res = R.plot_fig4(tmp_path)
    assert _is_png(res["path"]) and res["path"].name == "fig04_uncertainty.png"
    assert set(res["covers"]) == {"paper", "paper_physical", "tuned"}
    # |25 s²/(s+10)²| ≤ 25 on the jω axis, and σ̄ has resonance peaks far above 25
    peak = max(v[0] for v in res["sigma_max"].values())
    assert peak > 25.0
    assert res["covers"]["paper"] is False
    w_peak = [v[1] for v in res["sigma_max"].values()]
    assert any(lo <= wp <= hi for wp in w_peak for lo, hi in res["fail_bands"]["paper"])
    # at low frequency the paper's weight is above σ̄: no failure band below 5 rad/s
    assert all(lo > 5.0 for lo, _ in res["fail_bands"]["paper"])
    assert res["covers"]["paper_physical"] is False


def test_wt_magnitude_matches_the_formula():
    from flex_fast_hinf.design import HinfWeights, design_model

    w = np.array([1.0, 10.0, 100.0])
    mag = R._wt_mag(HinfWeights.paper_physical(), w)
    expect = 25 * w**2 / (w**2 + 100.0)  # |25 (jω)² / (jω + 10)²|
    assert mag == pytest.approx(expect, rel=1e-9)
    eps = design_model(ArmParams()).epsilon
    we = eps * w  # the paper's weights are functions of the fast-time p = ε s
    assert R._wt_mag(HinfWeights.paper(), w) == pytest.approx(25 * we**2 / (we**2 + 100.0),
                                                               rel=1e-9)


# ---------------------------------------------------------------------------------------
# evidence, sweep
# ---------------------------------------------------------------------------------------
def test_sampled_data_gain_of_the_paper_set():
    # slow inertia at θ = 0 of two uniform 0.1 kg, 0.5 m links, a 0.1 kg / 0.005 kg m²
    # payload and 0.02 kg m² rotors, written out by hand
    L, ml, mp, Ip, J = 0.5, 0.1, 0.1, 0.005, 0.02
    D = ml * L**2 / 3 + mp * L**2 + Ip
    B = L * (ml * L / 2 + mp * L)
    A = ml * L**2 / 3 + D + (ml + mp) * L**2
    M = np.array([[A + 2 * B + J, D + B], [D + B, D + J]])
    g = R.sampled_data_gain("paper")
    assert g["M_min_kgm2"] == pytest.approx(np.linalg.eigvalsh(M)[0], rel=1e-6)
    assert g["K_Nms_per_rad"] == pytest.approx(2.5 + 15 * 50)
    assert g["K_h_over_M"] > 2.0  # the paper's set is beyond the sampled-data limit
    assert R.sampled_data_gain("tuned")["K_h_over_M"] < 2.0


def test_case_params():
    p = ArmParams()
    assert S.case_params("payload_2x").m_p == pytest.approx(2 * p.m_p)
    assert S.case_params("payload_0x").m_p == 0.0
    assert S.case_params("ks_-30%").k_s == pytest.approx(0.7 * p.k_s)
    assert S.case_params("EI_+30%").EI == pytest.approx(1.3 * p.EI)
    assert S.case_params("modes_3").modes == 3
    assert S.case_params("nominal") == p
    with pytest.raises(ValueError, match="case"):
        S.case_params("nope")


def test_sweep_tiny(tmp_path):
    res = S.run_sweep(tmp_path, duration=0.05, jobs=2, cases=["nominal", "payload_3x"],
                      progress=False)
    data = json.loads((tmp_path / "sweep.json").read_text())
    rows = {(r["case"], r["controller"]): r for r in data["rows"]}
    assert set(rows) == {(c, k) for c in ("nominal", "payload_3x") for k in ("SNHC", "SCLC")}
    assert rows[("nominal", "SCLC")]["error"] is None  # SCLC always builds
    for r in rows.values():
        if r["error"] is None:
            assert r["metrics"]["t_end_s"] == pytest.approx(0.05)
            assert r["metrics"]["e1_rms_rad"] >= 0.0
    assert data["cases"]["payload_3x"]["params"]["m_p"] == pytest.approx(0.3)
    md = (tmp_path / "sweep.md").read_text()
    assert md.count("| nominal |") == 2 and md.count("| payload × 3 |") == 2
    pngs = [f for f in res["files"] if f.endswith(".png")]
    assert len(pngs) == len(S.SWEEP_METRICS)
    assert all(_is_png(tmp_path / p.split("/")[-1], 5_000) for p in pngs)


def test_compare_tiny(tmp_path):
    s = R.compare(tmp_path, duration=0.05, also_paper=True, jobs=2, progress=False)
    assert set(s["sets"]) == {"tuned", "paper"}
    for g in ("tuned", "paper"):
        for f in ("metrics.json", "metrics.md", "claims.md", "fig05_tracking.png"):
            assert (tmp_path / g / f).is_file()
        data = json.loads((tmp_path / g / "metrics.json").read_text())
        assert "SCLC" in data["metrics"]
        assert data["metrics"]["SCLC"]["t_end_s"] == pytest.approx(0.05)
        # a run that could not be built is listed, not dropped silently
        assert set(data["metrics"]) | set(data["extra"]["errors"]) == {"SNHC", "SCLC"}
    ev = s["sets"]["paper"]["evidence"]["SNHC"]["K_h_over_M_at_start"]
    assert ev["K_Nms_per_rad"] == pytest.approx(752.5)
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "fig04_uncertainty.png").is_file()
    assert s["fig4"]["covers"]["paper"] is False


# ---------------------------------------------------------------------------------------
# valid metrics: envelope decay, off the quasi-steady manifold, the NN's share
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("lam, period", [(0.6, 1.75), (0.36, 1.6), (-0.2, 1.0), (1.5, 0.3)])
def test_envelope_decay_of_a_damped_oscillation(lam, period):
    t = np.arange(0.0, 12.0 + 5e-4, 1e-3)
    e = 3e-3 * np.exp(-lam * (t - 4.0)) * np.cos(2 * np.pi * t / period + 0.4)
    res = R.envelope_decay(t, e, 4.0, segment=2.0)
    assert res["segments"] == 4
    assert res["rate_per_s"] == pytest.approx(lam, abs=0.03 * max(abs(lam), 0.3))
    assert res["r2"] > 0.98
    # a window shorter than 3 segments is not judged
    assert math.isnan(R.envelope_decay(t[t <= 8.0], e[t <= 8.0], 4.0)["rate_per_s"])


def test_half_window_rate_depends_on_the_phase_and_the_envelope_fit_does_not():
    """A 1.75 s oscillation decaying at 0.36 /s: over 4-6 s the 1 s half windows see its
    phase as much as its decay (measured 0.31-0.54 /s over the phases); the envelope fit
    over 4-12 s gives 0.33-0.36 /s for every phase."""
    t = np.arange(0.0, 12.0 + 5e-4, 1e-3)
    short, env = [], []
    for ph in np.linspace(0.0, 3.0, 7):
        e = 3e-3 * np.exp(-0.36 * (t - 4.0)) * np.cos(2 * np.pi * t / 1.75 + ph)
        short.append(R._decay_rate(t[t <= 6.0], e[t <= 6.0], 4.0))
        env.append(R.envelope_decay(t, e, 4.0)["rate_per_s"])
    assert np.ptp(short) > 0.15
    assert np.ptp(env) < 0.05 and np.all(np.abs(np.array(env) - 0.36) < 0.04)


def test_off_manifold_metrics_remove_the_quasi_steady_part():
    """q = q̄ + a sin ωt, δ = δ̄ + b sin ωt with q̄, δ̄ from SingularPerturbation.manifold:
    the off-manifold RMS is the sinusoid's, whatever the (large) quasi-static part."""
    p = ArmParams()
    model = ArmModel(p)
    sp = SingularPerturbation(model)
    t = np.arange(0.0, 6.0 + 5e-4, 2e-3)
    n = len(t)
    theta = np.stack([0.3 + 0.1 * t, 0.2 + 0.0 * t], 1)
    theta_dot = np.stack([np.full(n, 0.1), np.zeros(n)], 1)
    u_bar = np.stack([0.05 + 0.02 * np.sin(t), -0.02 + 0.0 * t], 1)
    a, b, w = 2e-4, 1e-4, 2 * np.pi * 7.0
    x = np.zeros((n, model.nx))
    sl = model.slices
    for k in range(n):
        q_bar, d_bar = sp.manifold(theta[k], theta_dot[k], u_bar[k])
        q = q_bar.copy()
        q[0] += a * np.sin(w * t[k])
        x[k, sl["theta"]] = theta[k]
        x[k, sl["q"]] = q
        x[k, sl["alpha"]] = theta[k] + d_bar + b * np.sin(w * t[k])
        x[k, sl["theta_dot"]] = theta_dot[k]
    s = dict(t=t, x=x, theta_d=theta, u=u_bar, u_bar=u_bar, u_f=np.zeros((n, 2)),
             tip_deflection=np.array([model.tip_deflections(r) for r in x]), modes=2,
             f_hat=0.25 * u_bar)
    m = R.metrics(s, params=p)
    assert m["q11_offman_rms_sqrtkg_m"] == pytest.approx(a / np.sqrt(2), rel=2e-3)
    assert m["q12_offman_rms_sqrtkg_m"] < 1e-12
    assert m["delta1_offman_rms_rad"] == pytest.approx(b / np.sqrt(2), rel=2e-3)
    assert m["delta2_offman_rms_rad"] == pytest.approx(b / np.sqrt(2), rel=2e-3)
    v = model.link1.phi_l[0] * a
    assert m["v1_offman_rms_m"] == pytest.approx(abs(v) / np.sqrt(2), rel=2e-3)
    assert m["v1_offman_rms_after_td_m"] == pytest.approx(abs(v) / np.sqrt(2), rel=5e-3)
    # the quasi-static part dominates the raw numbers the peaks report
    assert m["delta1_peak_rad"] > 4 * b  # measured 5.9 b
    assert m["fhat1_share"] == pytest.approx(0.25) and m["fhat2_share"] == pytest.approx(0.25)


def test_metrics_leave_out_a_state_nothing_answered():
    """A real-time run's last state has no reference or torque (the run is over): the
    metrics cover the other states instead of turning into NaN (summary.json had nulls)."""
    A = (2e-3, 1e-3)
    whole = R.metrics(synthetic(A=A))
    s = synthetic(A=A)
    s["theta_d"][-1] = np.nan
    s["u"][-1] = np.nan
    m = R.metrics(s)
    for i, a in enumerate(A, start=1):
        assert m[f"e{i}_rms_rad"] == pytest.approx(a / math.sqrt(2), rel=1e-3)
        assert m[f"e{i}_rms_after_td_rad"] == pytest.approx(whole[f"e{i}_rms_after_td_rad"],
                                                           rel=1e-3)
        assert math.isfinite(m[f"e{i}_final_rad"])
        assert m[f"e{i}_peak_rad"] == pytest.approx(a, rel=1e-5)
    assert m["u1_rms_Nm"] == pytest.approx(0.4, rel=1e-3)
    assert m["u2_rms_Nm"] == pytest.approx(0.2)
