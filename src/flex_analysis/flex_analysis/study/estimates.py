"""The controllers on estimates (study.json ``estimates``): what the paper's claims become
when the controllers see what a real arm measures, through one state estimator.

Both SNHC (the ``residual`` set) and SCLC run on the estimates of the same estimator
(:class:`flex_chain.estimation.Estimation`: the plant's sensors of a shipped sensor file,
the θ2-scheduled Kalman filter on the design arm), with the sensor set of the targets:
motor and link encoders (4096 counts/rev) and base strain gauges with noise at 1 % of the
paper scenario's peak strain (``sensors_motor_link_gauges.yaml``); the Quanser-like set
(motor encoders and gauges only) runs beside it. Every target is measured against the run
on the true state or against SCLC on the same estimates, and says whether it is met.
"""

from __future__ import annotations

import math

import numpy as np

from ..claims import check_claims
from .configs import BASELINE, _by_name
from .montecarlo import mc_draw
from .runs import _job
from .tables import _spread

__all__ = ["ESTIMATE_SENSORS", "ESTIMATE_TARGETS", "estimate_configs"]

#: The sensor file of the targets, and the other shipped one of a real arm.
ESTIMATE_SENSORS = ("motor_link_gauges", "quanser")

#: The targets, by key: text.
ESTIMATE_TARGETS = {
    "rms_ratio": "SNHC on estimates vs on the true state: RMS e ≤ 1.3×",
    "claims": "the paper's six claims, SNHC vs SCLC, both on estimates: 6 of 6",
    "q_error": "estimate error of q, RMS over the run: ≤ 10 % of q's RMS",
    "monte_carlo": "Monte Carlo of the residual set on estimates (the study's perturbed "
                   "plants): better than SCLC in ≥ 80 %, 0 divergences",
    "encoders_only": "encoders only: refused with a reason, or run with the loss reported",
}


def estimate_configs(sensors: str = ESTIMATE_SENSORS[0]) -> dict:
    """The configurations on estimates of a sensor file: name -> Config."""
    cfg = _by_name()
    return {f"residual_est_{sensors}": cfg["residual"].with_(
                name=f"residual_est_{sensors}", sensors=sensors,
                label=f"residual SNHC on estimates ({sensors})"),
            f"sclc_est_{sensors}": BASELINE.with_(
                name=f"sclc_est_{sensors}", sensors=sensors,
                label=f"SCLC on estimates ({sensors})")}


def _estimate_jobs(P: dict) -> list[dict]:
    """The runs of the section: per sensor set the claims runs (12 s, every seed of the
    set) of both controllers on estimates, and on the targets' set the Monte Carlo's first
    ``est_mc_draws`` plants."""
    jobs = []
    for sensors in ESTIMATE_SENSORS:
        for name, c in estimate_configs(sensors).items():
            seeds = P["est_seeds"] if c.seeded else (None,)
            for sd in seeds:
                jobs.append(_job(c, P["claims_s"], seed=sd, cost=P["claims_s"] / c.dt,
                                 section="estimates", key=("claims", name, sd)))
    from flex_plant_sim.params import ArmParams

    design = ArmParams()  # the controllers' and the estimator's arm: nominal
    for k in range(P["est_mc_draws"]):
        plant = mc_draw(k)
        for name, c in estimate_configs(ESTIMATE_SENSORS[0]).items():
            jobs.append(_job(c, P["mc_s"], seed=k, params=plant, design_params=design,
                             cost=P["mc_s"] / c.dt, section="estimates", key=("mc", name, k),
                             tag=f"mc{k}"))
    return jobs


def _e(r):
    m = r.get("metrics") or {}
    return m.get("e1_rms_rad"), m.get("e2_rms_rad")


def _refusal(sensors: str = "encoders_only") -> dict:
    """What the estimator says of a sensor set that cannot see the modes: the refusal, and
    what it reports when told to go on."""
    from flex_estimator.core import StateEstimator, UnobservableError
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.sensors import load_sensors, shipped_sensor_file

    model, cfg = ArmModel(), load_sensors(shipped_sensor_file(sensors))
    out = dict(sensors=sensors)
    try:
        StateEstimator(model, cfg, 1e-3)
        out.update(refused=False, reason="")
    except UnobservableError as exc:  # the file's name, not this machine's path
        out.update(refused=True, reason=str(exc).replace(str(shipped_sensor_file(sensors)),
                                                         shipped_sensor_file(sensors).name))
    try:
        est = StateEstimator(model, cfg, 1e-3, allow_unobservable=True)
        out["loss_reported"] = est.observability.message()
    except Exception as exc:  # noqa: BLE001 - reported
        out["loss_reported"] = f"{type(exc).__name__}: {exc}"
    return out


def _estimates_section(sec: dict, claim_runs: dict, P: dict) -> dict:
    """``estimates``: per sensor set the claims of SNHC vs SCLC on estimates, the RMS ratio
    to the true-state runs, the estimate errors; the Monte Carlo; the encoders-only check;
    ``targets`` and ``target_text``."""
    by: dict = {}
    for job, r in sec.get("estimates", []):
        kind, name, k = job["key"]
        by.setdefault(kind, {}).setdefault(name, []).append((k, r))
    true_res = [r for r in claim_runs.get("residual", []) if r.get("metrics")]
    out: dict = dict(sensor_sets={}, target_text=ESTIMATE_TARGETS, targets={})
    for sensors in ESTIMATE_SENSORS:
        snhc, sclc = estimate_configs(sensors)
        runs = [r for _, r in sorted(by.get("claims", {}).get(snhc, []),
                                     key=lambda kr: -1 if kr[0] is None else kr[0])]
        base = [r for _, r in by.get("claims", {}).get(sclc, [])]
        base_m = base[0].get("metrics") if base else None
        per_seed, outcomes, ratios = [], [], []
        for i, r in enumerate(runs):
            m = r.get("metrics")
            outcomes.append(dict(seed=r.get("seed"), outcome=(m or {}).get("outcome", "error"),
                                 cause=(m or {}).get("cause") or r.get("error")))
            if m and base_m:
                per_seed.append(sum(bool(c["holds"]) for c in check_claims(m, base_m)))
            truth = true_res[i] if i < len(true_res) else None
            if m and truth is not None:
                ratios.append([a / b if a is not None and b else math.nan
                               for a, b in zip(_e(r), _e(truth), strict=True)])
        err = [r.get("estimate") or {} for r in runs]
        q_ratio = [e.get("q", {}).get("ratio") for e in err if e.get("q")]
        row = dict(
            snhc=snhc, sclc=sclc, outcomes=outcomes, per_seed_holds=per_seed,
            claims=(check_claims(runs[0]["metrics"], base_m)
                    if runs and runs[0].get("metrics") and base_m else []),
            rms_ratio=dict(per_seed=ratios,
                           max=float(np.nanmax(ratios)) if ratios else math.nan),
            e_rms=dict(snhc=[list(_e(r)) for r in runs], sclc=list(_e(base[0])) if base
                       else None, true=[list(_e(r)) for r in true_res]),
            estimate_error=err[0] if err else {},
            q_error_ratio=dict(per_seed=q_ratio, max=max(q_ratio) if q_ratio else math.nan))
        out["sensor_sets"][sensors] = row
    main = out["sensor_sets"][ESTIMATE_SENSORS[0]]
    t = out["targets"]
    t["rms_ratio"] = bool(main["rms_ratio"]["per_seed"]) and main["rms_ratio"]["max"] <= 1.3
    t["claims"] = bool(main["per_seed_holds"]) and all(h == 6 for h in main["per_seed_holds"])
    t["q_error"] = bool(main["q_error_ratio"]["per_seed"]) and main["q_error_ratio"]["max"] <= 0.1
    mc = _mc(by.get("mc", {}), *estimate_configs(ESTIMATE_SENSORS[0]))
    out["monte_carlo"] = mc
    t["monte_carlo"] = mc["met"]
    out["encoders_only"] = _refusal()
    eo = out["encoders_only"]
    t["encoders_only"] = bool(eo.get("refused") and eo.get("reason")) or bool(
        eo.get("loss_reported"))
    return out


def _mc(by: dict, snhc: str, sclc: str) -> dict:
    a = {k: r for k, r in by.get(snhc, [])}
    b = {k: r for k, r in by.get(sclc, [])}
    draws = sorted(set(a) & set(b))
    div = {n: sum(1 for k in draws if ((d[k].get("metrics") or {}).get("outcome")
                                       != "finished")) for n, d in ((snhc, a), (sclc, b))}
    better, ratios = 0, []
    for k in draws:
        ea, eb = _e(a[k])[0], _e(b[k])[0]
        fa = (a[k].get("metrics") or {}).get("outcome") == "finished"
        if fa and ea is not None and eb:
            ratios.append(ea / eb)
            better += int(ea < eb)
    n = len(draws)
    frac = better / n if n else math.nan
    return dict(n_draws=n, better_fraction=frac, diverged=div.get(snhc),
                diverged_sclc=div.get(sclc),
                ratio=_spread(ratios) if ratios else None,
                met=bool(n and frac >= 0.8 and div.get(snhc) == 0))


def _estimates_markdown(data: dict, fmt, yes) -> list[str]:
    """The section of study.md (``fmt``, ``yes``: the writer's number and verdict texts)."""
    e = data.get("estimates") or {}
    if not e:
        return []
    t, txt = e["targets"], e["target_text"]
    main = e["sensor_sets"][ESTIMATE_SENSORS[0]]
    L = ["", "## The controllers on estimates", "",
         "SNHC (`residual`) and SCLC both answer the estimates of one state estimator (the "
         "plant's sensors, a θ2-scheduled Kalman filter on the design arm); sensors: motor "
         "and link encoders (4096 counts/rev) and base strain gauges with noise at 1 % of "
         "the paper scenario's peak strain. docs/SENSORS.md has the sensor files.", "",
         "| target | measured | |", "|---|---|---|"]
    L.append(f"| {txt['rms_ratio']} | max {fmt(main['rms_ratio']['max'], '.3f')} over "
             f"{len(main['rms_ratio']['per_seed'])} seed(s) (per seed e1, e2: "
             + "; ".join(f"{fmt(a, '.3f')}, {fmt(b, '.3f')}"
                         for a, b in main["rms_ratio"]["per_seed"]) + f") | "
             f"{yes(t['rms_ratio'])} |")
    L.append(f"| {txt['claims']} | {main['per_seed_holds']} of 6 per seed | "
             f"{yes(t['claims'])} |")
    err = main["estimate_error"]

    def pct(group):
        return fmt(100 * (err.get(group) or {}).get("ratio", math.nan), ".2g")

    L.append(f"| {txt['q_error']} | max {fmt(100 * main['q_error_ratio']['max'], '.2f')} % "
             f"(θ {pct('theta')} %, θ̇ {pct('theta_dot')} %, q̇ {pct('q_dot')} %) | "
             f"{yes(t['q_error'])} |")
    mc = e["monte_carlo"]
    L.append(f"| {txt['monte_carlo']} | better in {fmt(100 * mc['better_fraction'], '.1f')} % "
             f"of {mc['n_draws']} plants; divergences {mc['diverged']} (SCLC "
             f"{mc['diverged_sclc']}); median ratio "
             f"{fmt((mc['ratio'] or {}).get('median'), '.3f')} | {yes(t['monte_carlo'])} |")
    eo = e["encoders_only"]
    L.append(f"| {txt['encoders_only']} | "
             + (f"refused: {eo['reason']}" if eo.get("refused") else "not refused")
             + f"; run anyway, it reports: {eo.get('loss_reported')} | "
             f"{yes(t['encoders_only'])} |")
    for sensors in ESTIMATE_SENSORS[1:]:
        s = e["sensor_sets"][sensors]
        L += ["", f"With the `{sensors}` sensors: RMS e ratio max "
              f"{fmt(s['rms_ratio']['max'], '.3f')}, claims {s['per_seed_holds']} of 6 per "
              f"seed, q estimate error max {fmt(100 * s['q_error_ratio']['max'], '.2f')} %."]
    return L
