"""Robustness: the Monte Carlo over plant mismatch neither controller knows
(:data:`MC_RANGES`, :func:`mc_draw`, :func:`monte_carlo`) and the torque-limit,
sensor-noise and one-period-delay scenarios (:data:`SCENARIOS`)."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from flex_plant_sim.params import ArmParams

from .configs import DT, _by_name
from .plots import _fig_mc, _running_median, _write_part
from .runs import _job, _run_pool

__all__ = ["MC_METRICS", "MC_RANGES", "SCENARIOS", "mc_draw", "monte_carlo"]


#: Plant mismatch of the Monte Carlo (neither controller knows it): field → (low, high) of a
#: uniform draw; scalings of Table I except the rotor friction (absolute values).
MC_RANGES = {"payload_scale": (0.5, 2.0), "k_s_scale": (0.8, 1.2), "EI_scale": (0.8, 1.2),
             "rotor_viscous": (0.0, 0.02), "rotor_coulomb": (0.0, 0.01)}

#: The robustness scenarios (optional in the brief; run by the study).
SCENARIOS = {
    "nominal": {},
    "torque_limit": dict(torque_max=0.15, stop_on_saturation=False),
    "sensor_noise": dict(noise=dict(angle=1e-4, rate=1e-3, modal=1e-4, modal_rate=1e-2,
                                    seed=7)),
    "delay_1": dict(delay_periods=1),
}


def mc_draw(k: int, nominal: ArmParams | None = None, seed: int = 2024) -> ArmParams:
    """Plant ``k`` of the Monte Carlo (:data:`MC_RANGES`, ``default_rng((seed, k))``)."""
    nominal = nominal if nominal is not None else ArmParams()
    rng = np.random.default_rng((seed, k))
    r = {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in MC_RANGES.items()}
    return dataclasses.replace(nominal, m_p=nominal.m_p * r["payload_scale"],
                               I_p=nominal.I_p * r["payload_scale"],
                               k_s=nominal.k_s * r["k_s_scale"], EI=nominal.EI * r["EI_scale"],
                               rotor_viscous=r["rotor_viscous"],
                               rotor_coulomb=r["rotor_coulomb"])


MC_METRICS = ("e1_rms_rad", "e2_rms_rad", "e1_rms_after_td_rad", "e2_rms_after_td_rad",
              "delta1_offman_rms_rad", "delta2_offman_rms_rad", "v1_offman_rms_after_td_m",
              "v2_offman_rms_after_td_m", "u1_rms_Nm", "u2_rms_Nm")


def _mc_section(res, P) -> dict:
    vals: dict = {}
    outcomes: dict = {}
    for job, r in res:
        name, k = job["key"]
        m = r.get("metrics")
        outcomes.setdefault(name, []).append("error" if m is None else m["outcome"])
        for key in MC_METRICS:
            vals.setdefault(name, {}).setdefault(key, {})[k] = (
                m.get(key) if m and not m["diverged"] else None)
    out = dict(n_draws=P["mc_draws"], ranges=MC_RANGES, metrics={}, paired={},
               draws_by={n: len(v) for n, v in outcomes.items()},
               diverged={n: sum(o != "finished" for o in v) for n, v in outcomes.items()},
               draws=[{k: v for k, v in mc_draw(k).to_dict().items()
                       if k in ("m_p", "I_p", "k_s", "EI", "rotor_viscous", "rotor_coulomb")}
                      for k in range(P["mc_draws"])])
    for name, d in vals.items():
        out["metrics"][name] = {}
        for key, by in d.items():
            v = [by[k] for k in sorted(by)]
            arr = np.array([x for x in v if x is not None], float)
            q = (np.percentile(arr, [0, 25, 50, 75, 100]).tolist() if arr.size
                 else [math.nan] * 5)
            out["metrics"][name][key] = dict(values=v, quartiles=q)
    out["convergence"] = _convergence(vals, P["mc_draws"])
    out["paired_by"] = {}
    for name in vals:
        if name == "sclc" or "sclc" not in vals:
            continue
        paired = out["paired_by"].setdefault(name, {})
        for key in MC_METRICS:
            a, b = vals[name][key], vals["sclc"][key]
            pairs = [(a[k], b[k]) for k in a if a[k] is not None and b.get(k) is not None]
            if pairs:
                ratio = np.array([x / y for x, y in pairs if y > 0])
                paired[key] = dict(
                    n=len(pairs), snhc_better_fraction=float(np.mean([x < y for x, y in pairs])),
                    median_ratio=float(np.median(ratio)) if ratio.size else math.nan)
    out["paired"] = out["paired_by"].get("tuned", {})
    return out


def _convergence(vals: dict, n_draws: int) -> dict:
    """Each median of :data:`MC_METRICS` over the first n draws, n on a 1-2-5 grid up to
    ``n_draws`` (the convergence plot draws every n); None for n beyond the draws a
    configuration ran (an ablation on the first plants only)."""
    ns = sorted({n for n in (5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000) if n < n_draws}
                | {n_draws})
    median = {name: {key: [m if n <= len(by) else None  # None past a config's draws
                           for n, m in zip(ns, _running_median([by[k] for k in sorted(by)],
                                                               ns), strict=True)]
                     for key, by in d.items()} for name, d in vals.items()}
    return dict(n=ns, median=median)


def _scenario_section(res) -> dict:
    out: dict = {}
    keys = ("e1_rms_rad", "e2_rms_rad", "v1_offman_rms_after_td_m", "v2_offman_rms_after_td_m",
            "u1_rms_Nm", "u2_rms_Nm", "u1_peak_Nm", "u2_peak_Nm")
    for job, r in res:
        scen, name = job["key"]
        m = r.get("metrics")
        row = dict(error=r["error"])
        if m:
            row.update(outcome=m["outcome"], cause=m["cause"], t_event_s=m["t_diverged_s"],
                       **{k: m.get(k) for k in keys})
        out.setdefault(scen, {})[name] = row
    return out


# ==========================================================================================
# the Monte Carlo as a command of its own
# ==========================================================================================
def monte_carlo(out_dir=None, n_draws: int = 1000, duration: float = 6.0,
                configs=("tuned", "sclc"), jobs: int | None = os.cpu_count(),
                progress: bool = True) -> dict:
    """Monte Carlo over plant mismatch neither controller knows (:data:`MC_RANGES`): the
    plant is :func:`mc_draw`, the controllers keep the nominal design; SNHC's V̂(0) seed is
    the draw number."""
    cfg = _by_name()
    nominal = ArmParams()
    plan = [_job(cfg[n], duration, seed=k, params=mc_draw(k), design_params=nominal,
                 cost=duration / DT, section="mc", key=(n, k), tag=f"mc{k}")
            for k in range(n_draws) for n in configs]
    res = _run_pool(plan, max(1, int(jobs or 1)), progress, "monte carlo")
    out = _mc_section(list(zip(plan, res, strict=True)), dict(mc_draws=n_draws))
    return _write_part(out_dir, "monte_carlo", out, _fig_mc, "monte_carlo")
