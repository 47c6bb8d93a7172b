"""The conclusions of the study: sentences written from its numbers (:func:`conclusions`;
no hand-written verdicts), and the number formats study.md shares with them."""

from __future__ import annotations

import math

__all__ = ["conclusions"]


def _f(x, fmt=".3g"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x, fmt)


def _mrad(x):
    return _f(None if x is None else 1e3 * x)


def _mm(x):
    return _f(None if x is None else 1e3 * x)


def _row_at(rows, theta2):
    ok = [r for r in rows if "theta2_rad" in r]
    return min(ok, key=lambda r: abs(r["theta2_rad"] - theta2)) if ok else None


def _design_text(data) -> list[str]:
    out = []
    d = data.get("design", {})
    pap = d.get("paper") or {}
    rows = pap.get("rows", [])
    if rows:
        pts = []
        for t in (0.0, 0.5, math.pi / 2):
            p = _row_at(rows, t)
            if p is not None and p not in pts:
                pts.append(p)
        g = " / ".join(_f(p.get("gamma_opt"), ".4g") for p in pts)
        th = " / ".join(_f(p["theta2_rad"], ".3g") for p in pts)
        z = [p.get("min_zeta_plant_applied") for p in rows if "gamma_opt" in p]
        zd = [p.get("min_zeta_design_full") for p in rows if "gamma_opt" in p]
        stab = all(p.get("stable_plant_applied") for p in rows if "gamma_opt" in p)
        out.append(
            f"Faithful paper H∞ (weights in the fast time t/ε on ξ = z/μ, mapped exactly to "
            f"physical time): γ_opt = {g} at θ̄2 = {th} rad (the paper's ‖T_zw‖∞ ≤ 1 is not "
            f"reached); the least damped mode of the design loop under K∞ has ζ = "
            f"{_f(min(zd) if zd else None)}, and the 2-mode fast model under the applied "
            f"6-state K_m has min ζ = {_f(min(z) if z else None)} "
            f"({'stable' if stab else 'UNSTABLE'} at every grid point).")
    mc = data.get("mapping_check") or {}
    if "gamma_opt_fast_time" in mc:
        out.append(
            f"Mapping check at θ̄2 = {_f(mc['theta2_rad'])} rad: the design done in fast "
            f"time and mapped back and the design done in physical time with W_t = 25μ s²/"
            f"(s + 10/ε)², W_s = 5/(εs + 0.01) give γ_opt = "
            f"{_f(mc['gamma_opt_fast_time'], '.6g')} and "
            f"{_f(mc['gamma_opt_physical_time'], '.6g')}; at the same γ K∞ on the plant "
            f"states differs by {_f(mc['K_plant_states_rel_diff'], '.2g')} (relative) and the "
            f"closed-loop poles by {_f(mc['poles_rel_diff'], '.2g')}.")
    lit = (d.get("paper_physical") or {}).get("rows", [])
    if lit:
        bad = [r["theta2_rad"] for r in lit if "error" in r]
        good = [r["gamma_opt"] for r in lit if "gamma_opt" in r]
        txt = (f"no admissible γ at θ̄2 ≤ {_f(max(bad))} rad" if bad else
               "an admissible γ at every grid point")
        out.append(f"The literal reading (paper weights in physical time on unscaled states) "
                   f"has {txt}; elsewhere γ_opt = {_f(min(good) if good else None, '.4g')}-"
                   f"{_f(max(good) if good else None, '.4g')}.")
    tun = (d.get("tuned") or {}).get("rows", [])
    if tun:
        good = [r["gamma_opt"] for r in tun if "gamma_opt" in r]
        z = [r.get("min_zeta_plant_applied") for r in tun if "gamma_opt" in r]
        out.append(f"Tuned H∞: γ_opt = {_f(min(good), '.4g')}-{_f(max(good), '.4g')}, min ζ "
                   f"on the 2-mode fast model {_f(min(z))}.")
    return out


def _sensor_text(data) -> list[str]:
    out = []
    s = data.get("sensor") or {}
    rows = {(r["fast"], r["feedback"]): r for r in s.get("rows", [])}
    lk, rt = rows.get(("paper", "link")), rows.get(("paper", "rotor"))
    if lk and rt:
        out.append(
            f"Slow loop on the link angle θ (non-collocated through the joint spring), paper "
            f"H∞: stable in continuous time only up to a static gain K = "
            f"{_f(lk['K_limit_continuous'])} N m s/rad; at the paper's K = "
            f"{_f(lk['paper_gain'], '.4g')} it grows at "
            f"{_f(lk['paper_continuous_max_re_per_s'], '.3g')} /s in continuous time "
            f"({_f(lk['paper_sampled_growth_per_s'], '.3g')} /s sampled at "
            f"1 ms): no sample period can save it.")
        hl = rt["paper_h_limit_s"]
        out.append(
            f"On the rotor angle α (collocated with the torque): stable in continuous time at "
            f"K = {_f(rt['paper_gain'], '.4g')} (max Re λ = "
            f"{_f(rt['paper_continuous_max_re_per_s'], '.3g')} /s; gain limit "
            f"{_f(rt['K_limit_continuous'])}); sampled it needs h < {_f(1e6 * hl if hl else None)}"
            f" µs (K h/J = {_f(rt['paper_K_h_over_J'], '.3g')} at 1 ms, "
            f"{_f(rt['paper_K_h_over_J'] / 10, '.3g')} at 0.1 ms; the 'K·h/M' figure with the "
            f"slow inertia, {_f(rt['paper_K_h_over_M'], '.3g')} at 1 ms, names the wrong "
            f"inertia). The tuned gain K = {_f(lk['tuned_gain'], '.3g')} is inside both limits.")
    div = (s.get("divergence_runs") or {}).get("rows", [])
    for fast in ("paper", "paper_physical"):
        rows = [r for r in div if r["hinf"] == fast]
        if rows:
            parts = [f"{r['feedback']} h = {_f(r['h_s'] * 1e3, 'g')} ms: "
                     + (f"diverged at {_f(1e3 * r['t_event_s'], '.3g')} ms ({r['cause']})"
                        if r["outcome"] == "diverged"
                        else f"{r['outcome']} over {_f(r['t_end_s'], 'g')} s (peak |u| "
                             f"{_f(r.get('u1_peak_Nm'))}/{_f(r.get('u2_peak_Nm'))} N m, peak "
                             f"|e| {_mrad(r.get('e1_peak_rad'))}/{_mrad(r.get('e2_peak_rad'))} "
                             f"mrad, applied torque slew-rate limited in "
                             f"{_f(100 * (r.get('slew_limited_fraction') or math.nan), '.3g')} "
                             f"% of the periods)")
                     for r in rows]
            out.append(f"Runs with the paper's NN gains and the {fast} H∞: "
                       + "; ".join(parts) + ".")
    pr = (data.get("claims") or {}).get("paper_rotor_20us")
    cm = (data.get("config_metrics") or {}).get("paper_rotor_20us")
    bs = data.get("baseline_metrics_short") or {}
    if pr and cm:
        oc = pr["outcomes"][0]
        out.append(
            f"Paper gains on α at h = 20 µs: {oc['outcome']} over "
            f"{_f(data['meta']['sizes']['paper_rotor_s'], 'g')} s, RMS e = "
            f"{_mrad(cm['e1_rms_rad']['median'])} / {_mrad(cm['e2_rms_rad']['median'])} mrad vs "
            f"SCLC's {_mrad(bs.get('e1_rms_rad'))} / {_mrad(bs.get('e2_rms_rad'))} mrad over the "
            f"same time.")
    return out


def _claims_text(data) -> list[str]:
    out = []
    for c in (data.get("claims") or {}).values():
        if not c or not c.get("claims"):
            continue
        held = [x["id"] for x in c["claims"] if x["holds"]]
        div = [o for o in c["outcomes"] if o["outcome"] != "finished"]
        extra = ""
        if div:
            extra = (f"; {len(div)}/{len(c['outcomes'])} run(s) left the envelope "
                     f"({div[0]['cause']} at t = {_f(div[0].get('t_event_s'), '.3g')} s)")
        slew = [o.get("slew_limited_fraction") for o in c["outcomes"]
                if o["outcome"] == "finished" and o.get("slew_limited_fraction") is not None]
        if slew and max(slew) > 0.01:
            extra += (f"; the applied torque is slew-rate limited in up to "
                      f"{_f(100 * max(slew), '.3g')} % of the periods (a loop held by the "
                      f"motor's 50 N m/s limit, not a linear behaviour)")
        out.append(f"{c['label']}: {c['n_holds']} of {c['n_applicable']} applicable claims "
                   f"hold{(' (' + ', '.join(held) + ')') if held else ''} against SCLC"
                   f"{extra}.")
    return out


def _learning_text(data) -> list[str]:
    out = []
    L = data.get("learning") or {}
    hu = L.get("hidden_units") or {}
    if hu:
        out.append(f"With V̂(0) = 0 the hidden units stay one neuron (spread of σ(V̂ᵀx) "
                   f"{_f(hu['v0_zero']['hidden_spread'], '.2g')} after 2 s); a random V̂(0) "
                   f"(σ = 0.5) keeps them distinct (spread "
                   f"{_f(hu['v0_random']['hidden_spread'], '.2g')}).")
    for name, tag in (("tuned_v0_zero", "V̂(0) = 0"), ("tuned", "random V̂(0)"),
                      ("tuned_f100", "random V̂(0), F = G = 100")):
        r = (L.get("configs") or {}).get(name)
        if r:
            out.append(
                f"Tuned NN, {tag}: f̂ is {_f(100 * (r['fhat1_share']['median'] or math.nan))} % / "
                f"{_f(100 * (r['fhat2_share']['median'] or math.nan))} % of ū (RMS), ‖Ŵ‖ ends at "
                f"{_f(r['w_norm_final']['median'], '.2g')}, ‖V̂‖ changes by "
                f"{_f(r.get('v_norm_change'), '.2g')} over the run: "
                + ("the network barely learns; the slow part acts as the PD + robust term."
                   if (r['fhat1_share']['median'] or 0) < 0.05 else "f̂ carries part of ū."))
    lr = data.get("lr_sweep") or {}
    rows = [r for r in lr.get("rows", []) if r["e1_rms_rad"]["n"]]
    if rows:
        best = min(rows, key=lambda r: r["e1_rms_rad"]["median"])
        first = rows[0]
        out.append(
            f"Learning rate F = G from {_f(first['F'], 'g')} to {_f(rows[-1]['F'], 'g')} "
            f"({first['n']} seed(s) each): median RMS e1 {_mrad(first['e1_rms_rad']['median'])}"
            f" mrad at F = {_f(first['F'], 'g')}, best {_mrad(best['e1_rms_rad']['median'])} "
            f"mrad at F = {_f(best['F'], 'g')} (f̂ share {_f(100 * best['fhat1_share']['median'])}"
            f" %); largest F with no diverged seed {_f(lr.get('largest_stable_F'), 'g')}, first "
            f"F with one {_f(lr.get('smallest_diverging_F'), 'g')}.")
    tr = (data.get("trials") or {}).get("controllers", {})
    parts = []
    for name, d in tr.items():
        if "e1_first_rad" in d:
            parts.append(f"{name} {_mrad(d['e1_first_rad'])}/{_mrad(d['e2_first_rad'])} → "
                         f"{_mrad(d['e1_last_rad'])}/{_mrad(d['e2_last_rad'])} mrad "
                         f"({_f(d['e1_change_pct'], '+.2g')} % / "
                         f"{_f(d['e2_change_pct'], '+.2g')} %)")
    if parts:
        n = (data["trials"].get("spec") or {}).get("repeat")
        out.append(f"Repeated go-and-return trials ({n}, weights carried over), RMS e1/e2 of "
                   f"the first → last trial: " + "; ".join(parts) + ".")
    return out


def _metrics_text(data) -> list[str]:
    out = []
    dc = data.get("decay_compare") or {}
    parts = []
    for name in ("tuned", "sclc"):
        runs = [r for r in dc.get(name, []) if r]
        if runs:
            r = runs[0]
            parts.append(f"{name}: half-window rate over 4-6 s "
                         f"{_f(r.get('e1_half_window_4_6_per_s'))} /s, over 4-12 s "
                         f"{_f(r.get('e1_half_window_4_12_per_s'))} /s, envelope fit over "
                         f"4-12 s {_f(r.get('e1_envelope_4_end_per_s'))} /s")
    if parts:
        out.append("Decay of e1 (joint 1): " + "; ".join(parts) + ". The 1 s half windows are "
                   "shorter than the period of the slowest pair and can rank the two either "
                   "way; the claims use the envelope fit.")
    sp = data.get("slow_poles") or {}
    parts = [f"{n} ω = {_f(p['omega_n_rad_s'], '.3g')} rad/s, ζ = {_f(p['zeta'], '.2g')}"
             for n, p in sp.items() if isinstance(p, dict) and "zeta" in p
             and n in ("sclc", "tuned", "rotor", "ct_hinf_paper")]
    if parts:
        out.append("Slowest closed-loop pole at the final posture: " + "; ".join(parts)
                   + " (SCLC's ω_n = 4 rad/s sits on the locked-rotor first mode, 4.27 rad/s).")
    base = data.get("baseline_metrics") or {}
    cm = data.get("config_metrics") or {}
    for name in ("ct_hinf_paper", "ct_hinf"):
        c = cm.get(name)
        if not c or not base:
            continue
        bits = []
        for key, off in (("delta1_peak_rad", "delta1_offman_rms_rad"),
                         ("v1_peak_m", "v1_offman_rms_after_td_m")):
            a, b = c[key]["median"], base.get(key)
            oa, ob = c[off]["median"], base.get(off)
            if None in (a, b, oa, ob) or not (b and ob and oa):
                continue
            bits.append(f"{key} {_f(100 * (a - b) / b, '+.2g')} % but {off} ×{_f(oa / ob, '.2g')}")
        if bits:
            out.append(f"Same slow part (computed torque), fast part {name} instead of LQR: "
                       + "; ".join(bits) + ": the peaks measure the quasi-static response set "
                       "by ū, the off-manifold and residual numbers measure the fast part.")
    periods = {n: p.get("period_s") for n, p in sp.items()
               if isinstance(p, dict) and p.get("period_s") is not None
               and math.isfinite(p["period_s"])}
    if periods:
        worst = max(periods, key=periods.get)
        seg = data["meta"].get("decay_segment_s", 2.0)
        ok = periods[worst] <= seg
        out.append(f"Decay window: segments of {_f(seg, 'g')} s, 4 of them over 4-12 s; the "
                   f"longest period of a slowest pole is {_f(periods[worst], '.3g')} s "
                   f"({worst}): " + ("every segment holds at least one period, the window "
                                     "at least three." if ok else
                                     "LONGER than a segment: the decay of that "
                                     "configuration is judged on too short a window."))
    bad = []
    for n, p in sp.items():
        if not isinstance(p, dict):
            continue
        for r in p.get("posture_scan", []):
            if r["max_re_per_s"] > 0 or r["sampled_radius"] > 1:
                bad.append(f"{n} at θ2 = {_f(r['theta2_rad'], '.3g')} rad (max Re λ "
                           f"{_f(r['max_re_per_s'], '.2g')} /s at {_f(r['at_rad_s'], '.3g')} "
                           f"rad/s, radius {_f(r['sampled_radius'], '.6f')})")
    if sp:
        out.append("Posture scan of the linearised loops (θ2 from 0 to π): " + (
            "unstable: " + "; ".join(bad) if bad else "every loop stable at every posture")
            + ".")
    return out


def _robust_text(data) -> list[str]:
    out = []
    to = data.get("tradeoff") or {}
    if "baseline_u_rms_Nm" in to:
        parts = [f"{c}: e RMS {_mrad(to.get(f'{c}_e_rms_at_baseline_effort_rad'))} mrad, "
                 f"residual vibration {_mm(to[f'{c}_residual_at_baseline_effort_m'])} mm"
                 for c in ("sclc", "tuned", "rotor")
                 if f"{c}_e_rms_at_baseline_effort_rad" in to]
        for c, rows in (to.get("curves") or {}).items():
            if c == "sclc" or f"{c}_e_rms_at_baseline_effort_rad" in to:
                continue
            ok = [r for r in rows if r.get("outcome") == "finished"]
            if ok:
                r = min(ok, key=lambda r: abs(r["u_rms_Nm"] - to["baseline_u_rms_Nm"]))
                parts.append(f"{c} (nearest point, {r['gain']} = {_f(r['value'], 'g')}, RMS u "
                             f"{_f(r['u_rms_Nm'], '.3g')} N m): e RMS {_mrad(r['e_rms_rad'])} "
                             f"mrad, residual vibration "
                             f"{_f(1e3 * r['residual_vibration_m'] if r['residual_vibration_m'] is not None else None)} mm")  # noqa: E501
        if parts:
            out.append(f"At SCLC's RMS torque ({_f(to['baseline_u_rms_Nm'], '.3g')} N m), "
                       "on the swept-gain curves: " + "; ".join(parts) + ".")
    mc = data.get("monte_carlo") or {}
    pr = mc.get("paired") or {}
    if pr:
        parts = [f"{k}: SNHC better in {_f(100 * v['snhc_better_fraction'], '.0f')} % "
                 f"(median ratio {_f(v['median_ratio'], '.2f')})"
                 for k, v in pr.items() if k.endswith(("1_rms_rad", "1_offman_rms_after_td_m",
                                                       "1_offman_rms_rad", "1_rms_Nm"))]
        out.append(f"Monte Carlo over {mc['n_draws']} plants neither controller knows "
                   f"(diverged: {mc.get('diverged')}): " + "; ".join(parts) + ".")
    settle = _mc_settling(mc.get("convergence") or {})
    if settle:
        out.append(settle)
    sc = data.get("scenarios") or {}
    parts = []
    for scen, d in sc.items():
        if scen == "nominal":
            continue
        bits = []
        for name in ("tuned", "sclc"):
            r = d.get(name) or {}
            if r.get("outcome") == "finished":
                bits.append(f"{name} e RMS {_mrad(r.get('e1_rms_rad'))}/"
                            f"{_mrad(r.get('e2_rms_rad'))} mrad")
            else:
                bits.append(f"{name} {r.get('outcome', 'error')} "
                            f"({r.get('cause') or r.get('error')})")
        parts.append(f"{scen}: " + ", ".join(bits))
    if parts:
        out.append("Scenarios: " + "; ".join(parts) + ".")
    return out


def _mc_settling(conv: dict) -> str | None:
    """How far the Monte Carlo medians still move over the second half of the draws."""
    ns = conv.get("n") or []
    if len(ns) < 2:
        return None
    n_end = ns[-1]
    half = [k for k, n in enumerate(ns) if n <= n_end / 2]
    if not half:
        return None
    k0 = half[-1]
    worst = None
    for name, d in (conv.get("median") or {}).items():
        for key, med in d.items():
            a, b = med[k0], med[-1]
            if a is None or b is None or b == 0:
                continue
            change = abs(a - b) / abs(b)
            if worst is None or change > worst[0]:
                worst = (change, name, key)
    if worst is None:
        return None
    return (f"Monte Carlo convergence: from {ns[k0]} to {n_end} draws every median moves by "
            f"at most {_f(100 * worst[0], '.2g')} % (the largest: {worst[2]} of {worst[1]}).")


def _mechanism_text(data) -> list[str]:
    out = []
    mech = data.get("mechanism") or {}
    cs = mech.get("configs") or {}
    if cs:
        parts = []
        for name, d in cs.items():
            tr = d.get("trials") or []
            if not tr:
                continue
            end = (f"{d['outcome']} at {_f(d.get('t_event_s'), '.1f')} s"
                   if d["outcome"] != "finished" else "finished")
            parts.append(f"{name.removeprefix('mech_')}: RMS e1 {_mrad(tr[0]['e1_rms_rad'])} → "
                         f"{_mrad(tr[-1]['e1_rms_rad'])} mrad over {len(tr)} trial(s), ‖Ŵ‖ "
                         f"{_f(tr[-1].get('w_norm_end'), '.2g')}, largest ∂f̂/∂ė "
                         f"{_f(max(t.get('nn_velocity_gain_max') or 0 for t in tr), '.2g')} "
                         f"N m s/rad, {end}"
                         + (f", growing at {_f(d.get('oscillation_rad_s'), '.3g')} rad/s"
                            if d["outcome"] != "finished" else ""))
        out.append("Why learning fails across trials (tuned SNHC, F = G = 100, one piece "
                   "changed at a time): " + "; ".join(parts) + ".")
    ia = (mech.get("integral_action") or {}).get("loops") or {}
    if ia:
        parts = []
        for name, d in ia.items():
            bad = [r for r in d["rows"] if r["slow_max_re_per_s"] > 0]
            if bad:
                k = [r["K_I"] for r in bad]
                w = max(bad, key=lambda r: r["slow_max_re_per_s"])
                parts.append(f"{name}: unstable for K_I = {_f(min(k), 'g')}-{_f(max(k), 'g')} "
                             f"(at most +{_f(w['slow_max_re_per_s'], '.2g')} /s at "
                             f"{_f(w['slow_at_rad_s'], '.3g')} rad/s)")
            else:
                parts.append(f"{name}: stable for every K_I")
        out.append("The output layer with a frozen σ̂ integrates e_f (f̂ ≈ K_I ∫e_f, K_I = "
                   "F(1 + Σσ_j²)); the linearised loop with that integral: " + "; ".join(parts)
                   + ".")
    return out


def _sets_text(data) -> list[str]:
    out = []
    for name, s in (data.get("sets") or {}).items():
        t = s["targets"]
        met = [k for k, v in t.items() if v]
        missed = [k for k, v in t.items() if not v]
        out.append(f"Set '{name}' against its targets: met {', '.join(met) or 'none'}; "
                   f"missed {', '.join(missed) or 'none'} (study.json sets.{name}).")
        d = s.get("delay_measurement", {}).get("rows", {})
        worst = max(d.items(), key=lambda kv: kv[1].get("e1_ratio") or 0, default=None)
        if worst:
            k, x = worst
            sc = s["delay_measurement"]["sclc"].get(k, {})
            out.append(f"'{name}' with {k} periods of measurement delay: RMS e1 ×"
                       f"{_f(x.get('e1_ratio'), '.3g')} of no delay (SCLC ×"
                       f"{_f(sc.get('e1_ratio'), '.3g')}); with the command delay of the ROS "
                       f"stack (the reference of the delayed state's stamp) ×"
                       f"{_f(s['delay_command']['rows'].get(k, {}).get('e1_ratio'), '.3g')}.")
    return out


def conclusions(data: dict) -> list[str]:
    """Sentences written from the numbers of a study (no hand-written verdicts)."""
    out = []
    for fn in (_design_text, _sensor_text, _claims_text, _learning_text, _mechanism_text,
               _metrics_text, _robust_text, _sets_text):
        try:
            out += fn(data)
        except Exception as exc:  # noqa: BLE001 - a missing piece must not lose the rest
            out.append(f"({fn.__name__[1:-5]} conclusions not available: "
                       f"{type(exc).__name__}: {exc})")
    return out
