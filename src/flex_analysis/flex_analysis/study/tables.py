"""The per-configuration tables of the study: the claims of a configuration against the
baseline over its seeds (each seed decided by :func:`flex_analysis.claims.check_claims`),
the spread of its main metrics, the divergence runs of the paper's gains and the
equal-effort trade-off curves."""

from __future__ import annotations

import math

import numpy as np

from ..claims import check_claims


def _spread(values) -> dict:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], float)
    if not v.size:
        return dict(min=math.nan, median=math.nan, max=math.nan, n=0)
    return dict(min=float(v.min()), median=float(np.median(v)), max=float(v.max()),
                n=int(v.size))


def _claims_table(runs: list[dict], base: dict, label: str) -> dict:
    """Claims of one configuration (one run per seed) against the baseline's metrics."""
    per_seed, outcomes = [], []
    for r in runs:
        if r["error"] or r["metrics"] is None:
            outcomes.append(dict(seed=r.get("seed"), outcome="error", cause=r["error"]))
            continue
        m = r["metrics"]
        outcomes.append(dict(seed=r.get("seed"), outcome=m["outcome"], cause=m["cause"],
                             t_event_s=m["t_diverged_s"],
                             slew_limited_fraction=m.get("slew_limited_fraction"),
                             saturated_fraction=m.get("saturated_fraction")))
        per_seed.append(check_claims(m, base))
    claims = []
    if per_seed:
        for k, c0 in enumerate(per_seed[0]):
            cs = [ps[k] for ps in per_seed]
            app = [c for c in cs if c["applicable"]]
            n_hold = sum(c["holds"] for c in app)
            deciding = {}
            for pat in c0["deciding"]:
                for i in (1, 2):
                    key = pat.format(i=i)
                    deciding[key] = dict(
                        config=_spread([r["metrics"].get(key) for r in runs
                                        if r["metrics"] is not None]),
                        baseline=base.get(key))
            claims.append(dict(id=c0["id"], claim=c0["claim"], rule=c0["rule"],
                               applicable=bool(app),
                               holds=bool(app) and n_hold == len(app),
                               holds_in=f"{n_hold}/{len(app)}", numbers=c0["numbers"],
                               deciding=deciding))
    return dict(label=label, n_runs=len(runs), outcomes=outcomes, claims=claims,
                per_seed_holds=[sum(c["holds"] for c in ps) for ps in per_seed],
                n_holds=sum(c["holds"] for c in claims),
                n_applicable=sum(c["applicable"] for c in claims))


def _main_metrics(runs):
    keys = ("e1_rms_rad", "e2_rms_rad", "e1_rms_after_td_rad", "e2_rms_after_td_rad",
            "e1_decay_env_per_s", "e2_decay_env_per_s", "delta1_peak_rad", "delta2_peak_rad",
            "delta1_offman_rms_rad", "delta2_offman_rms_rad", "v1_peak_m", "v2_peak_m",
            "v1_offman_rms_after_td_m", "v2_offman_rms_after_td_m", "u1_rms_Nm", "u2_rms_Nm",
            "u1_peak_Nm", "u2_peak_Nm", "uf1_rms_Nm", "uf2_rms_Nm", "fhat1_share",
            "fhat2_share", "w_norm_final", "v_norm_final", "z_norm_max",
            "slew_limited_fraction", "saturated_fraction", "u_cmd_minus_applied_rms_Nm")
    ms = [r["metrics"] for r in runs if r.get("metrics")]
    return {k: _spread([m.get(k) for m in ms]) for k in keys}


def _divergence_section(res) -> dict:
    rows = []
    for job, r in res:
        fb, h, fast = job["key"]
        m = r.get("metrics") or {}
        rows.append(dict(feedback=fb, h_s=h, hinf=fast, outcome=m.get("outcome", "error"),
                         cause=m.get("cause", r["error"]), t_event_s=m.get("t_diverged_s"),
                         t_end_s=m.get("t_end_s"), error=r["error"],
                         e1_peak_rad=m.get("e1_peak_rad"), e2_peak_rad=m.get("e2_peak_rad"),
                         u1_peak_Nm=m.get("u1_peak_Nm"), u2_peak_Nm=m.get("u2_peak_Nm"),
                         uf1_rms_Nm=m.get("uf1_rms_Nm"),
                         slew_limited_fraction=m.get("slew_limited_fraction")))
    return dict(rows=sorted(rows, key=lambda r: (r["hinf"], r["feedback"], -r["h_s"])))


# ==========================================================================================
# the equal-effort trade-off
# ==========================================================================================
def _combo(m, stem, unit):
    a, b = m.get(f"{stem}1{unit}"), m.get(f"{stem}2{unit}")
    if a is None or b is None:
        return math.nan
    return float(math.sqrt(0.5 * (a * a + b * b)))


def _tradeoff_section(res) -> dict:
    curves: dict = {}
    for job, r in res:
        ctrl, gname, g = job["key"]
        m = r.get("metrics")
        row = dict(gain=gname, value=g, error=r["error"])
        if m:
            row.update(outcome=m["outcome"], e_rms_rad=_combo(m, "e", "_rms_rad"),
                       e_rms_after_td_rad=_combo(m, "e", "_rms_after_td_rad"),
                       residual_vibration_m=_combo(m, "v", "_offman_rms_after_td_m"),
                       delta_offman_rms_rad=_combo(m, "delta", "_offman_rms_rad"),
                       u_rms_Nm=_combo(m, "u", "_rms_Nm"))
        curves.setdefault(ctrl, []).append(row)
    for rows in curves.values():
        rows.sort(key=lambda r: r["value"])
    out = dict(curves=curves)
    base = [r for r in curves.get("sclc", []) if r.get("value") == 4.0 and "u_rms_Nm" in r]
    if base:
        u0 = base[0]["u_rms_Nm"]
        out["baseline_u_rms_Nm"] = u0
        for ctrl in curves:
            pts = [(r["u_rms_Nm"], r["e_rms_rad"], r["residual_vibration_m"])
                   for r in curves[ctrl] if r.get("outcome") == "finished"]
            pts.sort()
            if len(pts) >= 2 and pts[0][0] <= u0 <= pts[-1][0]:
                us = [p[0] for p in pts]
                out[f"{ctrl}_e_rms_at_baseline_effort_rad"] = float(
                    np.interp(u0, us, [p[1] for p in pts]))
                out[f"{ctrl}_residual_at_baseline_effort_m"] = float(
                    np.interp(u0, us, [p[2] for p in pts]))
    return out
