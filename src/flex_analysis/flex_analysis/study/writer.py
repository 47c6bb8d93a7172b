"""study.json and study.md from the runs of a study: the sections assembled in the schema
of :mod:`flex_analysis.study` (its docstring), the conclusions and the figures, and
:func:`rebuild_report` (all of it again from study_raw.pkl; no run is repeated)."""

from __future__ import annotations

import dataclasses
import datetime
import math
import pickle
import sys
import time
from pathlib import Path

from ..compare import _dump_json, to_jsonable
from ..metrics import DECAY_MIN_SEGMENTS, T_D
from .configs import BASELINE, DT, _by_name
from .estimates import _estimates_markdown, _estimates_section
from .findings import _f, _mrad, conclusions
from .learning import _learning_section, _lr_section, _mechanism_section, _trials_section
from .montecarlo import MC_METRICS, _mc_section, _scenario_section
from .plots import _figures
from .sets import _sets_section
from .tables import _claims_table, _divergence_section, _main_metrics, _tradeoff_section

__all__ = ["SCHEMA_VERSION", "rebuild_report"]


#: Version of the study.json layout (see the module docstring).
SCHEMA_VERSION = 1


# ==========================================================================================
# study.json
# ==========================================================================================
def _log(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def rebuild_report(out_dir, progress: bool = True, figures: bool = True) -> dict:
    """Redo study.json, study.md and (unless not ``figures``) the figures from the runs kept
    in study_raw.pkl (after a change of the metrics' post-processing or of the report, or
    to draw the figures of a study run with ``figures=False``; no run is repeated)."""
    out_dir = Path(out_dir)
    with open(out_dir / "study_raw.pkl", "rb") as fh:
        raw = pickle.load(fh)  # noqa: S301 - our own file
    t0 = time.perf_counter() - raw.get("wall_s", 0.0)
    return _report(out_dir, raw["quick"], raw["jobs"], raw["sizes"], raw["plan"],
                   raw["results"], t0, progress, figures)


def _report(out_dir, quick, jobs, P, plan, results, t0, progress, figures=True) -> dict:
    for job, r in zip(plan, results, strict=True):
        r["seed"] = job.get("seed")
    sec: dict = {}
    for job, r in zip(plan, results, strict=True):
        sec.setdefault(job["section"], []).append((job, r))
    errors = [dict(job=r["job"], error=r["error"]) for r in results if r["error"]]
    data: dict = dict(schema_version=SCHEMA_VERSION, meta=dict(
        quick=bool(quick), jobs=jobs, n_jobs=len(plan),
        started=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        sizes={k: (list(v) if isinstance(v, tuple) else v) for k, v in P.items()},
        dt_s=DT, t_d_s=T_D, baseline=dataclasses.asdict(BASELINE),
        decay_segment_s=2.0, decay_min_segments=DECAY_MIN_SEGMENTS))
    data["errors"] = errors
    # analyses
    data["design"] = {job["key"]: r["value"] for job, r in sec.get("design", [])}
    data["mapping_check"] = _value(sec, "mapping")
    data["sensor"] = _value(sec, "sensor")
    data["sensor"]["curves"] = _value(sec, "curves")
    data["sensor"]["divergence_runs"] = _divergence_section(sec.get("divergence", []))
    data["slow_poles"] = _value(sec, "poles")
    # configurations and claims
    cfg = _by_name()
    claim_runs: dict = {}
    for job, r in sec.get("claims", []):
        claim_runs.setdefault(job["key"], []).append(r)
    base_runs = claim_runs.get("sclc", [])
    base = base_runs[0]["metrics"] if base_runs and base_runs[0].get("metrics") else {}
    data["configs"] = {n: dataclasses.asdict(cfg[n]) for n in (*P["claims"], "sclc",
                                                               "paper_rotor_20us")}
    data["baseline_metrics"] = base
    data["claims"] = {}
    data["config_metrics"] = {}
    data["decay_compare"] = {}
    for name in P["claims"]:
        runs = claim_runs.get(name, [])
        data["claims"][name] = _claims_table(runs, base, cfg[name].label) if base else {}
        data["config_metrics"][name] = _main_metrics(runs)
        data["decay_compare"][name] = [r.get("decay_compare") for r in runs]
    data["decay_compare"]["sclc"] = [r.get("decay_compare") for r in base_runs]
    short = {job["key"]: r for job, r in sec.get("claims_short", [])}
    if short.get("sclc", {}).get("metrics") and short.get("paper_rotor_20us"):
        data["claims"]["paper_rotor_20us"] = _claims_table(
            [short["paper_rotor_20us"]], short["sclc"]["metrics"],
            cfg["paper_rotor_20us"].label + f" ({P['paper_rotor_s']:g} s, vs SCLC at 1 ms "
            f"over the same time)")
        data["config_metrics"]["paper_rotor_20us"] = _main_metrics([short["paper_rotor_20us"]])
        data["baseline_metrics_short"] = short["sclc"]["metrics"]
    # learning
    data["learning"] = _learning_section(claim_runs, sec, P)
    data["lr_sweep"] = _lr_section(sec.get("lr", []))
    data["trials"] = _trials_section(sec.get("trials", []), P)
    data["tradeoff"] = _tradeoff_section(sec.get("tradeoff", []))
    data["monte_carlo"] = _mc_section(sec.get("mc", []), P)
    data["scenarios"] = _scenario_section(sec.get("scenario", []))
    data["mechanism"] = (_mechanism_section(sec.get("mechanism", []),
                                            _value(sec, "mechanism_linear"), P)
                         if "mech_trials" in P else {})
    data["sets"] = (_sets_section(sec, data["claims"], data["monte_carlo"], P, _bounds)
                    if P.get("sets") else {})
    data["estimates"] = (_estimates_section(sec, claim_runs, P) if "est_seeds" in P
                         else {})
    data["conclusions"] = conclusions(data)
    figs = _figures(out_dir, data, claim_runs, sec) if figures else []
    data["figures"] = [str(Path(f).name) for f in figs]
    data["meta"]["wall_s"] = time.perf_counter() - t0
    data = to_jsonable(data)
    _dump_json(out_dir / "study.json", data)
    (out_dir / "study.md").write_text(_markdown(data))
    _log(f"study: wrote {out_dir} in {data['meta']['wall_s']:.0f} s", progress)
    return data


def _bounds(name):
    """(W̄, V̄) of the weight bound of set ``name`` (its configuration's gains)."""
    from flex_slow_nn.factory import nn_gains
    from flex_slow_nn.residual import ResidualGains, weight_bounds

    from .configs import SETS

    c = _by_name()[SETS.get(name, name)]
    g = dataclasses.replace(nn_gains(c.gains), **dict(c.slow_options))
    return weight_bounds(g) if isinstance(g, ResidualGains) else (math.inf, math.inf)


def _value(sec, name):
    items = sec.get(name, [])
    if not items:
        return {}
    r = items[0][1]
    return r["value"] if r["value"] is not None else dict(error=r["error"])


# ==========================================================================================
# study.md
# ==========================================================================================
def _esc(x) -> str:
    return str(x).replace("|", "\\|").replace("\n", " ")


def _markdown(data: dict) -> str:
    m = data["meta"]
    L = [f"# Study: SNHC vs SCLC ({'quick' if m['quick'] else 'full'} plan)", "",
         f"{m['n_jobs']} jobs on {m['jobs']} process(es), {_f(m.get('wall_s'), '.0f')} s "
         f"(started {m['started']}). Schema: `flex_analysis.study` module docstring. Every "
         "number below is in study.json; divergence is the loop's envelope outcome.", "",
         "## Conclusions (generated from the numbers)", ""]
    L += [f"- {_esc(c)}" for c in data.get("conclusions", [])]
    # design
    L += ["", "## Fast design over θ̄2", "",
          "| θ̄2 [rad] | " + " | ".join(f"γ_opt {k}" for k in data.get("design", {}))
          + " | min ζ paper (2-mode, applied K_m) | min ζ tuned (2-mode) |",
          "|---|" + "---:|" * (len(data.get("design", {})) + 2)]
    rows = {k: v.get("rows", []) for k, v in data.get("design", {}).items() if v}
    n = max((len(v) for v in rows.values()), default=0)
    for i in range(n):
        th = next((v[i]["theta2_rad"] for v in rows.values() if i < len(v)), math.nan)
        cells = [_f(th, ".3f")]
        for v in rows.values():
            r = v[i] if i < len(v) else {}
            cells.append("no γ" if "error" in r else _f(r.get("gamma_opt"), ".4g"))
        for k in ("paper", "tuned"):
            r = rows.get(k, [{}] * n)[i] if i < len(rows.get(k, [])) else {}
            cells.append(_f(r.get("min_zeta_plant_applied"), ".2g"))
        L.append("| " + " | ".join(cells) + " |")
    # sensor
    s = data.get("sensor") or {}
    if s.get("rows"):
        L += ["", f"## Sensor choice: stability margins (θ2 = {_f(s['theta2_rad'])} rad, "
              f"h = {_f(s['h_s'] * 1e3, 'g')} ms)", "",
              "| fast | feedback | K limit cont. | K limit sampled | paper K: max Re λ "
              "[1/s] | paper K: radius at h | paper K: h limit [µs] | K h/J | tuned K: "
              "max Re λ | tuned K: radius |", "|---|---|" + "---:|" * 8]
        for r in s["rows"]:
            hl = r["paper_h_limit_s"]
            L.append(f"| {r['fast']} | {r['feedback']} | {_f(r['K_limit_continuous'])} | "
                     f"{_f(r['K_limit_sampled'])} | {_f(r['paper_continuous_max_re_per_s'])} | "
                     f"{_f(r['paper_sampled_radius'], '.4g')} | "
                     f"{_f(None if hl is None else 1e6 * hl)} | "
                     f"{_f(r['paper_K_h_over_J'])} | {_f(r['tuned_continuous_max_re_per_s'])} | "
                     f"{_f(r['tuned_sampled_radius'], '.6f')} |")
    # claims
    L += ["", "## Claims per configuration (against SCLC)", "",
          "Decision rules: `flex_analysis.compare.check_claims`. 'holds in' counts seeds."]
    for name, c in (data.get("claims") or {}).items():
        if not c:
            continue
        L += ["", f"### {_esc(c['label'])} (`{name}`, {c['n_runs']} run(s))", ""]
        for o in c["outcomes"]:
            if o["outcome"] != "finished":
                L.append(f"- seed {o.get('seed')}: {o['outcome']} — {_esc(o.get('cause'))}")
        L += ["", "| claim | holds | holds in | deciding numbers (config [min-max] vs SCLC) |",
              "|---|---|---|---|"]
        for x in c["claims"]:
            verdict = "n/a" if not x["applicable"] else ("**holds**" if x["holds"]
                                                          else "does not hold")
            dec = "; ".join(f"{k}: {_f(v['config']['median'])} "
                            f"[{_f(v['config']['min'])}-{_f(v['config']['max'])}] vs "
                            f"{_f(v['baseline'])}" for k, v in x["deciding"].items())
            L.append(f"| {_esc(x['claim'])} | {verdict} | {x['holds_in']} | {_esc(dec)} |")
    L += _sets_markdown(data)
    L += _estimates_markdown(data, _f, _yes)
    L += _mechanism_markdown(data)
    # learning
    lr = data.get("lr_sweep") or {}
    if lr.get("rows"):
        L += ["", "## Learning-rate sweep (tuned SNHC, F = G)", "",
              "| F | runs | diverged | RMS e1 [mrad] median [min-max] | RMS e2 [mrad] | "
              "f̂ share 1 | ‖Ŵ‖ final |", "|---:|---:|---:|---|---|---:|---:|"]
        for r in lr["rows"]:
            e1, e2 = r["e1_rms_rad"], r["e2_rms_rad"]
            L.append(f"| {_f(r['F'], 'g')} | {r['n']} | {r['n_diverged']} | "
                     f"{_mrad(e1['median'])} [{_mrad(e1['min'])}-{_mrad(e1['max'])}] | "
                     f"{_mrad(e2['median'])} [{_mrad(e2['min'])}-{_mrad(e2['max'])}] | "
                     f"{_f(r['fhat1_share']['median'], '.2g')} | "
                     f"{_f(r['w_norm_final']['median'], '.2g')} |")
    tr = (data.get("trials") or {}).get("controllers", {})
    if tr:
        L += ["", "## Repeated trials (go and return, weights carried over)", "",
              "| controller | trial | RMS e1 [mrad] | RMS e2 [mrad] | f̂ share | ‖Ŵ‖ end |",
              "|---|---:|---:|---:|---:|---:|"]
        for name, d in tr.items():
            for t in d.get("trials", []):
                L.append(f"| {name} | {t['trial']} | {_mrad(t['e1_rms_rad'])} | "
                         f"{_mrad(t['e2_rms_rad'])} | {_f(t['fhat_share'], '.2g')} | "
                         f"{_f(t['w_norm_end'], '.2g')} |")
    to = (data.get("tradeoff") or {}).get("curves", {})
    if to:
        L += ["", "## Equal-effort trade-off (swept gain)", "",
              "| controller | gain | value | outcome | RMS u [N m] | RMS e [mrad] | residual "
              "vibration [mm] |", "|---|---|---:|---|---:|---:|---:|"]
        for c, rows in to.items():
            for r in rows:
                L.append(f"| {c} | {r['gain']} | {_f(r['value'], 'g')} | "
                         f"{r.get('outcome', r.get('error'))} | {_f(r.get('u_rms_Nm'))} | "
                         f"{_mrad(r.get('e_rms_rad'))} | "
                         f"{_f(1e3 * r['residual_vibration_m'] if r.get('residual_vibration_m') is not None else None)} |")  # noqa: E501
    mc = data.get("monte_carlo") or {}
    if mc.get("metrics"):
        fewer = {n: c for n, c in (mc.get("draws_by") or {}).items() if c < mc["n_draws"]}
        note = "".join(f"; {n} on the first {c}" for n, c in fewer.items())
        L += ["", f"## Monte Carlo ({mc['n_draws']} plants{note}; median [quartiles])", "",
              "| metric | " + " | ".join(mc["metrics"]) + " | SNHC better |",
              "|---|" + "---|" * (len(mc["metrics"]) + 1)]
        for key in MC_METRICS:
            cells = []
            for name in mc["metrics"]:
                q = mc["metrics"][name][key]["quartiles"]
                cells.append(f"{_f(q[2])} [{_f(q[1])}-{_f(q[3])}]")
            pb = (mc.get("paired") or {}).get(key, {})
            cells.append(f"{_f(100 * pb['snhc_better_fraction'] if pb else None, '.0f')} %")
            L.append(f"| `{key}` | " + " | ".join(cells) + " |")
    conv = mc.get("convergence") or {}
    if conv.get("n") and conv.get("median"):
        keys = ("e1_rms_rad", "v1_offman_rms_after_td_m", "u1_rms_Nm")
        L += ["", "### Monte Carlo convergence (the median over the first n draws)", "",
              "| n | " + " | ".join(f"{name} `{k}`" for name in conv["median"] for k in keys)
              + " |", "|---:|" + "---:|" * (len(conv["median"]) * len(keys))]
        for j, n in enumerate(conv["n"]):
            cells = [_f(conv["median"][name].get(k, [None] * (j + 1))[j])
                     for name in conv["median"] for k in keys]
            L.append(f"| {n} | " + " | ".join(cells) + " |")
    sc = data.get("scenarios") or {}
    if sc:
        L += ["", "## Scenarios", "", "| scenario | controller | outcome | RMS e1/e2 [mrad] | "
              "residual v1/v2 [mm] | peak u1/u2 [N m] |", "|---|---|---|---|---|---|"]
        for scen, d in sc.items():
            for name, r in d.items():
                L.append(f"| {scen} | {name} | {r.get('outcome', r.get('error'))} | "
                         f"{_mrad(r.get('e1_rms_rad'))} / {_mrad(r.get('e2_rms_rad'))} | "
                         f"{_f(1e3 * r['v1_offman_rms_after_td_m'] if r.get('v1_offman_rms_after_td_m') is not None else None)} / "  # noqa: E501
                         f"{_f(1e3 * r['v2_offman_rms_after_td_m'] if r.get('v2_offman_rms_after_td_m') is not None else None)} | "  # noqa: E501
                         f"{_f(r.get('u1_peak_Nm'))} / {_f(r.get('u2_peak_Nm'))} |")
    if data.get("errors"):
        L += ["", "## Jobs that failed", ""]
        L += [f"- {_esc(e['job'])}: {_esc(e['error'])}" for e in data["errors"]]
    if data.get("figures"):
        L += ["", "## Figures", ""]
        L += [f"![{f}]({f})" for f in data["figures"]]
    return "\n".join(L) + "\n"


def _yes(ok) -> str:
    return "**met**" if ok else "missed"


def _pair(a, b, scale=1e3):
    return f"{_f(None if a is None else scale * a)} / {_f(None if b is None else scale * b)}"


def _sets_markdown(data: dict) -> list[str]:
    L = []
    for name, s in (data.get("sets") or {}).items():
        t, txt = s["targets"], s["target_text"]
        L += ["", f"## The `{name}` set against the targets", "",
              "| target | measured | |", "|---|---|---|"]
        c = s["claims"]
        L.append(f"| {txt['claims']} | {c.get('per_seed_holds')} of 6 per seed "
                 f"(seeds {c.get('seeds')}); holds in: "
                 + ", ".join(f"{k} {v}" for k, v in (c.get("holds_in") or {}).items())
                 + f" | {_yes(t['claims'])} |")
        r = s["rms_6s"]
        b = r.get("sclc") or {}
        L.append(f"| {txt['rms_6s']} | {_mrad(r['e1_rms_rad']['median'])} "
                 f"[{_mrad(r['e1_rms_rad']['min'])}-{_mrad(r['e1_rms_rad']['max'])}] / "
                 f"{_mrad(r['e2_rms_rad']['median'])} [{_mrad(r['e2_rms_rad']['min'])}-"
                 f"{_mrad(r['e2_rms_rad']['max'])}] mrad over {r['n_finished']} seed(s) vs "
                 f"SCLC {_pair(b.get('e1_rms_rad'), b.get('e2_rms_rad'))} | "
                 f"{_yes(t['rms_6s'])} |")
        tr = s["trials"]
        if "e1_first_rad" in tr:
            L.append(f"| {txt['trials']} ({tr['spec']['repeat']} trials) | RMS e1/e2 "
                     f"{_pair(tr['e1_first_rad'], tr['e2_first_rad'])} → "
                     f"{_pair(tr['e1_last_rad'], tr['e2_last_rad'])} mrad; max ‖Ŵ‖ "
                     f"{_f(tr['w_norm_max'], '.3g')} ≤ W̄ = {_f(tr['w_bound'], '.3g')}, max "
                     f"‖V̂ − V̂(0)‖ {_f(tr['v_change_max'], '.3g')} ≤ V̄ = "
                     f"{_f(tr['v_bound'], '.3g')}; trend over the last {tr['n_trend']}: "
                     f"‖Ŵ‖ {_f(100 * tr['w_trend_rel_per_trial'], '+.2g')} %/trial, ‖V̂‖ "
                     f"{_f(100 * tr['v_trend_rel_per_trial'], '+.2g')} %/trial (‖V̂ − V̂(0)‖ "
                     f"{_f(tr['v_change_trend_per_trial'], '+.2g')} per trial) | "
                     f"{_yes(t['trials'])} |")
        else:
            L.append(f"| {txt['trials']} | {tr.get('outcome', 'not run')} | missed |")
        mc = s["monte_carlo"]
        L.append(f"| {txt['monte_carlo']} | better in "
                 f"{_f(100 * mc.get('better_fraction', math.nan), '.1f')} % of "
                 f"{mc.get('n_draws')} (median ratio {_f(mc.get('median_ratio'), '.3f')}, "
                 f"worst {_f(mc.get('worst_ratio'), '.3f')}); diverged {mc.get('diverged')} "
                 f"(SCLC {mc.get('diverged_sclc')}) | {_yes(t['monte_carlo'])} |")
        for kind, key in (("measurement", "delay"), ("command", "delay_command")):
            d = s[f"delay_{kind}"]
            cells = "; ".join(
                f"{k}: {x['outcome'] if x['outcome'] != 'finished' else ''}"
                f"{_pair(x['e1_rms_rad'], x['e2_rms_rad'])} mrad "
                f"(×{_f(x.get('e1_ratio'), '.3g')} / ×{_f(x.get('e2_ratio'), '.3g')})"
                for k, x in d["rows"].items())
            sc = "; ".join(f"{k}: ×{_f(x.get('e1_ratio'), '.3g')} / "
                           f"×{_f(x.get('e2_ratio'), '.3g')}" for k, x in d["sclc"].items())
            L.append(f"| {txt[key]} ({kind} delay) | {cells}; SCLC: {sc} | {_yes(t[key])} |")
        p2 = s["period_2ms"]
        cells = "; ".join(f"{k}: {x['outcome'] if x['outcome'] != 'finished' else ''}"
                          f"{_pair(x['e1_rms_rad'], x['e2_rms_rad'])} mrad "
                          f"(×{_f(x.get('e1_ratio'), '.3g')} / ×{_f(x.get('e2_ratio'), '.3g')})"
                          for k, x in p2["rows"].items())
        L.append(f"| {txt['period_2ms']} | {cells} | {_yes(t['period_2ms'])} |")
        mg = s.get("margins") or {}
        if mg.get("rows"):
            L += ["", f"Linear margins of `{name}` at rest (network at its initial weights, "
                  "which for this set is the loop exactly):", "",
                  "| θ2 [rad] | max Re λ [1/s] | radius 1 ms | radius 2 ms | radius 1 ms, "
                  "1 period late | gain margin (cont. / 1 ms) | period limit [ms] |",
                  "|---:|---:|---:|---:|---:|---|---:|"]
            for r in mg["rows"]:
                L.append(f"| {_f(r['theta2_rad'], '.3f')} | "
                         f"{_f(r['continuous_max_re_per_s'], '.3g')} | "
                         f"{_f(r.get('radius_1ms'), '.6f')} | {_f(r.get('radius_2ms'), '.6f')} "
                         f"| {_f(r.get('radius_delay1_1ms'), '.6f')} | "
                         f"{_f(r['gain_margin_continuous'], '.3g')} / "
                         f"{_f(r['gain_margin_sampled'], '.3g')} | "
                         f"{_f(1e3 * r['h_limit_s'], '.3g')} |")
    return L


def _mechanism_markdown(data: dict) -> list[str]:
    mech = data.get("mechanism") or {}
    if not mech.get("configs"):
        return []
    spec = mech["spec"]
    L = ["", f"## Why learning fails across trials ({spec['repeat']} × (go {spec['t_move']:g} "
         f"s, hold {spec['t_hold']:g} s, return, hold), weights carried over)", "",
         "| configuration | outcome | growing oscillation [rad/s] | per trial: RMS e1/e2 "
         "[mrad], ‖Ŵ‖ end, ‖V̂ − V̂(0)‖ end, f̂ share, spread, max ∂f̂/∂ė [N m s/rad] |",
         "|---|---|---:|---|"]
    for name, d in mech["configs"].items():
        out = d["outcome"] if d["outcome"] == "finished" else (
            f"{d['outcome']} at {_f(d.get('t_event_s'), '.1f')} s")
        cells = "; ".join(
            f"{t['trial']}: {_pair(t['e1_rms_rad'], t['e2_rms_rad'])}, "
            f"{_f(t.get('w_norm_end'), '.2g')}, {_f(t.get('v_change_end'), '.2g')}, "
            f"{_f(t.get('fhat_share'), '.2g')}, {_f(t.get('hidden_spread_mean'), '.2g')}, "
            f"{_f(t.get('nn_velocity_gain_max'), '.2g')}" for t in d["trials"])
        L.append(f"| {_esc(d['label'])} (`{name}`) | {_esc(out)} | "
                 f"{_f(d.get('oscillation_rad_s'), '.3g')} | {cells} |")
    ia = mech.get("integral_action") or {}
    if ia.get("loops"):
        th = ia["theta2_rad"][0]
        L += ["", f"Integral action of the output layer (f̂ ≈ K_I ∫e_f, frozen σ̂), linearised "
              f"at θ2 = {_f(th, '.3g')} rad: largest Re λ [1/s] of the poles below "
              f"{_f(ia['w_slow_rad_s'], 'g')} rad/s (at |λ| [rad/s])", "",
              "| loop | " + " | ".join(f"K_I = {_f(k, 'g')}" for k in ia["K_I"]) + " |",
              "|---|" + "---:|" * len(ia["K_I"])]
        for name, d in ia["loops"].items():
            rows = [r for r in d["rows"] if r["theta2_rad"] == th]
            L.append(f"| {name} | " + " | ".join(
                f"{_f(r['slow_max_re_per_s'], '+.2g')} ({_f(r['slow_at_rad_s'], '.3g')})"
                for r in rows) + " |")
    return L
