"""The named sets against their targets (study.json ``sets.<name>``): claims in
every seed, RMS error over 6 s, repeated trials with the weight bound, Monte Carlo, command
and measurement delay, the 2 ms period, and the linear margins, each measured against SCLC
on the same plant, each with its target and whether it is met."""

from __future__ import annotations

import math

import numpy as np

from .learning import trial_probe
from .tables import _spread
from .trajectories import RepeatedTrajectory

__all__ = ["SET_DELAYS", "TARGETS"]

#: Delays [periods] of the delay targets (offline).
SET_DELAYS = (1, 2, 5, 10)

#: The targets (docs/PARAMETER_SETS.md), by key: text.
TARGETS = {
    "claims": "claims that hold, 12 s: 6 of 6 in every seed",
    "rms_6s": "RMS e1 / e2 over 6 s ≤ SCLC's",
    "trials": "repeated trials: last trial's RMS e ≤ the first's; ‖Ŵ‖, ‖V̂‖ bounded with no "
              "trend over the last 10",
    "monte_carlo": "Monte Carlo: RMS e1 better than SCLC in ≥ 80 % of the plants, 0 "
                   "divergences",
    "delay": "delay of 1, 2, 5, 10 periods (offline): finishes every one, RMS e within 1.5× "
             "of no delay",
    "period_2ms": "2 ms period (the bench's 500 Hz) with 0-2 periods of delay: finishes, RMS "
                  "e within 1.25× of the 1 ms lockstep run",
}


def _e(m):
    return (m.get("e1_rms_rad"), m.get("e2_rms_rad")) if m else (None, None)


def _run_row(r) -> dict:
    m = r.get("metrics") or {}
    e1, e2 = _e(m)
    return dict(outcome=m.get("outcome", "error"), cause=m.get("cause") or r.get("error"),
                t_event_s=m.get("t_diverged_s"), e1_rms_rad=e1, e2_rms_rad=e2)


def _ratio(a, b):
    return a / b if a is not None and b and math.isfinite(a) and math.isfinite(b) else None


def _with_ratios(row, ref):
    row = dict(row)
    for i in (1, 2):
        row[f"e{i}_ratio"] = _ratio(row[f"e{i}_rms_rad"], ref[f"e{i}_rms_rad"])
    return row


def _slope(y):
    """Least-squares slope of y over its index (per trial), and it relative to the mean."""
    y = np.asarray(y, float)
    if y.size < 2 or not np.isfinite(y).all():
        return math.nan, math.nan
    k = np.polyfit(np.arange(y.size), y, 1)[0]
    mean = float(np.mean(np.abs(y)))
    return float(k), float(k / mean) if mean > 0 else 0.0


def _trials(r, spec, bounds) -> dict:
    rows = [dict(t) for t in (r.get("trials") or [])]
    traj = RepeatedTrajectory(spec["repeat"], spec["t_move"], spec["t_hold"])
    for t, p in zip(rows, trial_probe(r.get("probe") or [], traj.trial_windows()),
                    strict=False):
        t.update(p)
    m = r.get("metrics") or {}
    done = [t for t in rows if t["complete"]]
    out = dict(spec=spec, trials=rows, outcome=m.get("outcome", "error"),
               cause=m.get("cause") or r.get("error"), n_complete=len(done))
    if not done:
        out["met"] = False
        return out
    last = done[-10:]
    kw, kw_rel = _slope([t["w_norm_end"] for t in last])
    kv, kv_rel = _slope([t["v_norm_end"] for t in last])
    kd, _ = _slope([t["v_change_end"] for t in last])
    w_bar, v_bar = bounds
    w_max = max(t["w_norm_max"] for t in rows)
    v_max = max(t["v_change_max"] for t in rows)
    out.update(
        e1_first_rad=done[0]["e1_rms_rad"], e2_first_rad=done[0]["e2_rms_rad"],
        e1_last_rad=done[-1]["e1_rms_rad"], e2_last_rad=done[-1]["e2_rms_rad"],
        w_norm_max=w_max, v_change_max=v_max, w_bound=w_bar, v_bound=v_bar,
        within_bound=bool(w_max <= w_bar and v_max <= v_bar), n_trend=len(last),
        w_trend_per_trial=kw, w_trend_rel_per_trial=kw_rel, v_trend_per_trial=kv,
        v_trend_rel_per_trial=kv_rel, v_change_trend_per_trial=kd)
    # "no trend": over the last 10 trials ‖Ŵ‖ and ‖V̂‖ move by less than 1 % of their size
    # per trial (so by less than 10 % over the ten); ‖V̂ − V̂(0)‖ is reported beside
    no_trend = all(abs(x) < 0.01 for x in (kw_rel, kv_rel) if math.isfinite(x))
    out["no_trend"] = bool(no_trend)
    out["met"] = bool(out["outcome"] == "finished" and len(done) == spec["repeat"]
                      and done[-1]["e1_rms_rad"] <= done[0]["e1_rms_rad"]
                      and done[-1]["e2_rms_rad"] <= done[0]["e2_rms_rad"]
                      and out["within_bound"] and no_trend)
    return out


def _mc(mc: dict, name: str) -> dict:
    vals = ((mc.get("metrics") or {}).get(name) or {}).get("e1_rms_rad", {}).get("values")
    base = ((mc.get("metrics") or {}).get("sclc") or {}).get("e1_rms_rad", {}).get("values")
    div = (mc.get("diverged") or {})
    if vals is None or base is None:
        return dict(met=False, error="no Monte Carlo runs")
    pairs = [(a, b) for a, b in zip(vals, base, strict=True) if a is not None and b is not None]
    better = float(np.mean([a < b for a, b in pairs])) if pairs else math.nan
    n = len(vals)
    # a diverged draw of the set counts as not better
    better_all = sum(1 for a, b in zip(vals, base, strict=True)
                     if a is not None and b is not None and a < b) / n if n else math.nan
    ratios = [a / b for a, b in pairs if b > 0]
    out = dict(n_draws=n, diverged=div.get(name), diverged_sclc=div.get("sclc"),
               better_fraction=better_all, better_fraction_of_finished=better,
               median_ratio=float(np.median(ratios)) if ratios else math.nan,
               worst_ratio=float(np.max(ratios)) if ratios else math.nan)
    out["met"] = bool(n and better_all >= 0.8 and div.get(name, 1) == 0)
    return out


def _sets_section(sec, claims, mc, P, bounds_of) -> dict:
    """``sets``: per named set, every target with its numbers and whether it is met."""
    out = {}
    by: dict = {}
    for job, r in sec.get("sets", []):
        name, kind = job["key"][0], job["key"][1]
        by.setdefault(name, {}).setdefault(kind, []).append((job, r))
    for name in P["sets"]:
        d = by.get(name, {})
        base_d = by.get("sclc", {})
        entry: dict = dict(targets={})
        # claims (12 s, every seed)
        c = (claims or {}).get(name) or {}
        entry["claims"] = dict(n_runs=c.get("n_runs"), n_holds=c.get("n_holds"),
                               holds_in={x["id"]: x["holds_in"] for x in c.get("claims", [])},
                               per_seed_holds=c.get("per_seed_holds"),
                               seeds=[o.get("seed") for o in c.get("outcomes", [])])
        entry["claims"]["met"] = bool(
            c and c.get("n_holds") == 6 and c.get("per_seed_holds")
            and all(k == 6 for k in c["per_seed_holds"])
            and len(c["per_seed_holds"]) == c.get("n_runs"))
        # 6 s runs (seeds) against SCLC
        nom = [_run_row(r) for _, r in d.get("nominal", [])]
        bnom = [_run_row(r) for _, r in base_d.get("nominal", [])]
        b = bnom[0] if bnom else {}
        e1 = _spread([x["e1_rms_rad"] for x in nom if x["outcome"] == "finished"])
        e2 = _spread([x["e2_rms_rad"] for x in nom if x["outcome"] == "finished"])
        entry["rms_6s"] = dict(e1_rms_rad=e1, e2_rms_rad=e2, runs=nom, sclc=b,
                               n_finished=e1["n"])
        entry["rms_6s"]["met"] = bool(
            nom and e1["n"] == len(nom) and b.get("e1_rms_rad") is not None
            and e1["max"] <= b["e1_rms_rad"] and e2["max"] <= b["e2_rms_rad"])
        # delays (measurement: the study's delay_periods; command: the reference of the
        # delayed state's stamp, as in the ROS stack) and the 2 ms period
        ref = next((x for x in nom), None)
        for kind in ("measurement", "command"):
            rows, base_rows = {}, {}
            for job, r in d.get(kind, []):
                rows[str(job["key"][2])] = _with_ratios(_run_row(r), ref) if ref else _run_row(r)
            for job, r in base_d.get(kind, []):
                base_rows[str(job["key"][2])] = (_with_ratios(_run_row(r), b) if b
                                                 else _run_row(r))
            ok = bool(rows) and all(
                x["outcome"] == "finished" and x["e1_ratio"] is not None
                and max(x["e1_ratio"], x["e2_ratio"]) <= 1.5 for x in rows.values())
            entry[f"delay_{kind}"] = dict(rows=rows, sclc=base_rows, met=ok)
        rows2, base2 = {}, {}
        for job, r in d.get("period_2ms", []):
            rows2[job["key"][2]] = _with_ratios(_run_row(r), ref) if ref else _run_row(r)
        for job, r in base_d.get("period_2ms", []):
            base2[job["key"][2]] = _with_ratios(_run_row(r), b) if b else _run_row(r)
        entry["period_2ms"] = dict(rows=rows2, sclc=base2, met=bool(rows2) and all(
            x["outcome"] == "finished" and x["e1_ratio"] is not None
            and max(x["e1_ratio"], x["e2_ratio"]) <= 1.25 for x in rows2.values()))
        # repeated trials with the bound
        tr = d.get("trials", [])
        entry["trials"] = (_trials(tr[0][1], P["set_trials"], bounds_of(name)) if tr
                           else dict(met=False))
        entry["monte_carlo"] = _mc(mc, name)
        m = [r for _, r in d.get("margins", [])]
        entry["margins"] = (m[0]["value"] if m and m[0].get("value") is not None
                            else dict(error=m[0]["error"] if m else "not run"))
        t = entry["targets"]
        t["claims"] = entry["claims"]["met"]
        t["rms_6s"] = entry["rms_6s"]["met"]
        t["trials"] = entry["trials"]["met"]
        t["monte_carlo"] = entry["monte_carlo"]["met"]
        t["delay"] = entry["delay_measurement"]["met"]
        t["delay_command"] = entry["delay_command"]["met"]
        t["period_2ms"] = entry["period_2ms"]["met"]
        entry["target_text"] = dict(TARGETS, delay_command=TARGETS["delay"] + " (the delay "
                                    "as the ROS stack has it: a command answering an older "
                                    "state with that state's reference)")
        out[name] = entry
    return out
