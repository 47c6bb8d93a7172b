"""Does the NN learn: the learning section of the study (weight norms, the share of ū from
f̂, the spread of the hidden units), the learning-rate sweep (:func:`lr_sweep`) and the
repeated go-and-return trials with the weights carried over (:func:`repeated_trials`)."""

from __future__ import annotations

import math
import os

import numpy as np

from ..metrics import T_D
from .configs import DT, _by_name
from .plots import _fig_lr, _fig_trials, _write_part
from .runs import _job, _run_pool
from .tables import _spread
from .trajectories import QuinticReference

__all__ = ["lr_sweep", "repeated_trials", "trial_probe"]


# ==========================================================================================
# sections of the study
# ==========================================================================================
def _learning_section(claim_runs, sec, P) -> dict:
    """Does the NN learn: weight norms, the share of ū from f̂, hidden-unit spread."""
    out = dict(configs={})
    for name in ("tuned", "tuned_v0_zero", "tuned_f100", "rotor", "nn_lqr", "nn_hinf_paper",
                 "paper", "residual", "residual_link_rate"):
        runs = claim_runs.get(name)
        if not runs:
            continue
        ms = [r["metrics"] for r in runs if r.get("metrics")]
        row = {k: _spread([m.get(k) for m in ms]) for k in (
            "fhat1_share", "fhat2_share", "fhat1_share_after_td", "fhat2_share_after_td",
            "w_norm_final", "w_norm_max", "v_norm_final", "v_norm_initial", "z_norm_max")}
        s0 = runs[0].get("series")
        if s0 is not None and "v_norm" in s0:
            v = np.asarray(s0["v_norm"], float)
            fin = v[np.isfinite(v)]
            row["v_norm_change"] = float(fin[-1] - fin[0]) if fin.size else math.nan
        out["configs"][name] = row
    out["hidden_units"] = _hidden_unit_check()
    return out


def _hidden_unit_check() -> dict:
    """V̂(0) = 0 keeps the hidden units identical; a random V̂(0) separates them: the
    spread max − min of σ(V̂ᵀx) after 2 s of a synthetic tracking error on the paper's
    reference (tuned gains)."""
    from types import SimpleNamespace

    from flex_slow_nn.core import NNController, NNGains
    from flex_slow_nn.factory import TUNED_NN_GAINS

    out = {}
    traj = QuinticReference()
    for tag, seed in (("v0_zero", None), ("v0_random", 0)):
        gains = dict(TUNED_NN_GAINS)
        gains["v_init"] = 0.0 if seed is None else gains["v_init"]
        c = NNController(NNGains(**gains), seed=seed)
        x = None
        for k in range(2000):
            t = k * 1e-3
            ref = traj.sample(t)
            e = np.array([0.01 * math.sin(3 * t), -0.005 * math.cos(2 * t)])
            e_dot = np.array([0.03 * math.cos(3 * t), 0.01 * math.sin(2 * t)])
            c.step(SimpleNamespace(theta=ref.pos - e, theta_dot=ref.vel - e_dot), ref, 1e-3)
            x = np.concatenate(([1.0], e, e_dot, ref.pos, ref.vel, ref.acc))
        out[tag] = dict(hidden_spread=c.hidden_spread(x), w_norm=c.w_norm, v_norm=c.v_norm)
    return out


def _lr_section(res: list[tuple]) -> dict:
    by: dict = {}
    for job, r in res:
        by.setdefault(job["key"], []).append((job, r))
    rows = []
    for rate in sorted(by):
        runs = [r for _, r in by[rate]]
        fin = [r for r in runs if r.get("metrics") and not r["metrics"]["diverged"]]
        row = dict(F=rate, G=rate, n=len(runs), n_diverged=len(runs) - len(fin),
                   causes=sorted({r["metrics"]["cause"] for r in runs
                                  if r.get("metrics") and r["metrics"]["diverged"]}))
        for k in ("e1_rms_rad", "e2_rms_rad", "e1_rms_after_td_rad", "e2_rms_after_td_rad",
                  "fhat1_share", "fhat2_share", "w_norm_final", "u1_rms_Nm"):
            row[k] = _spread([r["metrics"].get(k) for r in fin])
        rows.append(row)
    stable = [r["F"] for r in rows if r["n_diverged"] == 0]
    unstable = [r["F"] for r in rows if r["n_diverged"] > 0]
    return dict(rows=rows, largest_stable_F=max(stable) if stable else math.nan,
                smallest_diverging_F=min(unstable) if unstable else math.nan)


def trial_probe(probe_rows, windows) -> list[dict]:
    """Per trial window (t0, t1), from the probe rows (t, ‖Ŵ‖, ‖V̂ − V̂(0)‖, spread,
    velocity gain) of :class:`flex_analysis.study.runs._Probe`: ‖Ŵ‖ and ‖V̂ − V̂(0)‖ at the
    trial's end and their maxima, the mean hidden-unit spread, and the largest velocity
    gain the network added, max |∂f̂/∂ė| [N m s/rad]."""
    arr = np.asarray(probe_rows, float).reshape(-1, 5)
    out = []
    for a, b in windows:
        sel = (arr[:, 0] >= a) & (arr[:, 0] < b)
        if not sel.any():
            break
        p = arr[sel]
        out.append(dict(w_norm_end=float(p[-1, 1]), w_norm_max=float(np.nanmax(p[:, 1])),
                        v_change_end=float(p[-1, 2]), v_change_max=float(np.nanmax(p[:, 2])),
                        hidden_spread_mean=float(np.nanmean(p[:, 3])),
                        nn_velocity_gain_max=float(np.nanmax(p[:, 4]))))
    return out


def _oscillation(series, t_end, span=4.0):
    """Dominant angular frequency [rad/s] of e1 over the last ``span`` s before ``t_end``
    (detrended; NaN when too short)."""
    t = np.asarray(series["t"], float)
    e = np.asarray(series["e"], float)[:, 0]
    sel = (t > t_end - span) & (t < t_end) & np.isfinite(e)
    if sel.sum() < 32:
        return math.nan
    y = e[sel] - np.polyval(np.polyfit(t[sel], e[sel], 2), t[sel])
    spec = np.abs(np.fft.rfft(y * np.hanning(y.size)))
    f = np.fft.rfftfreq(y.size, float(t[1] - t[0]))
    return float(2 * math.pi * f[1 + int(np.argmax(spec[1:]))])


def _mechanism_section(res, lin, P) -> dict:
    """Why learning fails across trials: per ablation of :data:`~flex_analysis.study.configs.
    MECHANISM` the per-trial tracking error, weight norms, f̂ share, hidden-unit spread and
    the velocity gain the network adds, the outcome, the frequency of the growing
    oscillation, and the integral-action analysis (:func:`~flex_analysis.study.linear.
    integral_action`)."""
    from .configs import _by_name
    from .trajectories import RepeatedTrajectory

    cfg = _by_name()
    spec = P["mech_trials"]
    traj = RepeatedTrajectory(spec["repeat"], spec["t_move"], spec["t_hold"])
    out = dict(spec=spec, configs={}, integral_action=lin)
    for job, r in res:
        name = job["key"]
        rows = [dict(t) for t in (r.get("trials") or [])]
        probe = trial_probe(r.get("probe") or [], traj.trial_windows())
        for t, p in zip(rows, probe, strict=False):
            t.update(p)
        m = r.get("metrics") or {}
        t_end = m.get("t_diverged_s") if m.get("diverged") else traj.duration
        d = dict(label=cfg[name].label, trials=rows, error=r["error"],
                 outcome=m.get("outcome", "error"), cause=m.get("cause"),
                 t_event_s=m.get("t_diverged_s"),
                 oscillation_rad_s=(_oscillation(r["series"], t_end or traj.duration)
                                    if r.get("series") else math.nan))
        done = [t for t in rows if t["complete"]]
        if done:
            d["e1_first_rad"], d["e1_last_rad"] = done[0]["e1_rms_rad"], done[-1]["e1_rms_rad"]
        out["configs"][name] = d
    return out


def _trials_section(res, P) -> dict:
    out = dict(spec=P["trials"], controllers={})
    for job, r in res:
        rows = r.get("trials") or []
        d = dict(trials=rows, error=r["error"],
                 outcome=r["metrics"]["outcome"] if r.get("metrics") else "error")
        complete = [t for t in rows if t["complete"]]
        if len(complete) >= 2:
            for i in (1, 2):
                a, b = complete[0][f"e{i}_rms_rad"], complete[-1][f"e{i}_rms_rad"]
                d[f"e{i}_first_rad"], d[f"e{i}_last_rad"] = a, b
                d[f"e{i}_change_pct"] = 100.0 * (b - a) / a if a > 0 else math.nan
        out["controllers"][job["key"]] = d
    return out


# ==========================================================================================
# the parts as commands of their own
# ==========================================================================================
def repeated_trials(out_dir=None, n_trials: int = 10, configs=("sclc", "tuned_v0_zero",
                                                                 "tuned"),
                    t_move: float = T_D, t_hold: float = 1.0, seed: int = 0,
                    jobs: int | None = os.cpu_count(), progress: bool = True,
                    thetaf=(math.pi / 2, math.pi / 6)) -> dict:
    """Repeated go-and-return trials with the controllers' state (the NN weights) carried
    over: one run per configuration of ``n_trials`` × (move θ0 → θf in ``t_move``, hold
    ``t_hold``, move back, hold) on :class:`~flex_analysis.study.trajectories.RepeatedTrajectory`.

    Returns
    -------
    dict
        ``spec`` and ``controllers``: per configuration ``trials`` (per trial RMS e_i over
        the trial and over its holds, ‖Ŵ‖ and ‖V̂‖ at its end, the RMS share of f̂ in ū),
        ``e{i}_first_rad``, ``e{i}_last_rad``, ``e{i}_change_pct``, ``outcome``. With
        ``out_dir``: written to trials.json with fig_study_trials.png.
    """
    cfg = _by_name()
    spec = dict(repeat=int(n_trials), t_move=float(t_move), t_hold=float(t_hold),
                thetaf=[float(v) for v in thetaf])
    dur = spec["repeat"] * 2 * (t_move + t_hold)
    plan = [_job(cfg[n], dur, seed=seed, trajectory=spec, trials=True, cost=dur / DT,
                 section="trials", key=n, tag="trials") for n in configs]
    res = _run_pool(plan, max(1, int(jobs or 1)), progress, "trials")
    out = _trials_section(list(zip(plan, res, strict=True)), dict(trials=spec))
    return _write_part(out_dir, "trials", out, _fig_trials, "trials")


def lr_sweep(out_dir=None, rates=(0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 600.0, 1000.0),
             seeds=(0, 1, 2, 3, 4), duration: float = 8.0, jobs: int | None = os.cpu_count(),
             progress: bool = True) -> dict:
    """Learning-rate sweep of the tuned SNHC (F = G = each rate, each seed of V̂(0)).

    Returns per rate the seed spread of the RMS errors, the f̂ share and ‖Ŵ‖, the diverged
    count and causes, and the largest rate with no diverged seed.
    """
    cfg = _by_name()
    plan = [_job(cfg["tuned"], duration, seed=sd, slow_options=dict(F=r, G=r),
                 cost=duration / DT, section="lr", key=r, tag=f"F{r:g}")
            for r in rates for sd in seeds]
    res = _run_pool(plan, max(1, int(jobs or 1)), progress, "lr sweep")
    out = _lr_section(list(zip(plan, res, strict=True)))
    return _write_part(out_dir, "lr_sweep", out, _fig_lr, "lr_sweep")
