"""The figures of the study (``fig_study_*.png``, drawn from the study.json data; a failing
one is logged, never lost in the study), and the writer of a part run on its own (its JSON
and its figure)."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..compare import _dump_json, to_jsonable
from ..figures import _RC, _STYLES
from ..metrics import T_D, envelope_decay


# ==========================================================================================
# figures
# ==========================================================================================
def _fig(nrows, ncols, height, title):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, height), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    fig.suptitle(title, fontsize=10)
    return fig, axes


_FIGURES = ("_fig_design", "_fig_sensor", "_fig_learning", "_fig_lr", "_fig_trials",
            "_fig_tradeoff", "_fig_mc", "_fig_mc_convergence", "_fig_decay", "_fig_mechanism",
            "_fig_mechanism_ablations", "_fig_set_trials")
_DRAW_ARGS: tuple = ()  # what a forked drawing process reads (inherited, never pickled)


def _draw(name: str):
    """Draw one figure of :data:`_FIGURES` with :data:`_DRAW_ARGS`: (path or None, error)."""
    import matplotlib

    try:
        with matplotlib.rc_context(_RC):
            return globals()[name](*_DRAW_ARGS), None
    except Exception as exc:  # noqa: BLE001 - a figure must not lose the study
        return None, f"{type(exc).__name__}: {exc}"


def _figures(out_dir: Path, data: dict, claim_runs: dict, sec: dict) -> list[Path]:
    """Every study figure that its data allows (a failing one is skipped and logged).

    The figures are independent: with more than one core and no other thread in this
    process, they are drawn by forked processes that inherit the data (matplotlib takes
    1-2 s a figure; 12 figures are about a third of a study's time after its runs).
    """
    import threading

    global _DRAW_ARGS
    _DRAW_ARGS = (out_dir, data, claim_runs, sec)
    drawn = None
    workers = min(len(_FIGURES), os.cpu_count() or 1)
    if workers > 1 and threading.active_count() == 1 and "fork" in mp.get_all_start_methods():
        try:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
                drawn = list(pool.map(_draw, _FIGURES))
        except Exception:  # noqa: BLE001 - a broken pool: draw them here instead
            drawn = None
    if drawn is None:
        drawn = [_draw(name) for name in _FIGURES]
    _DRAW_ARGS = ()
    made = []
    for name, (path, error) in zip(_FIGURES, drawn, strict=True):
        if error is not None:
            data.setdefault("errors", []).append(dict(job=f"figure {name}", error=error))
        elif path is not None:
            made.append(Path(path))
    return made


def _style(k):
    return _STYLES[k % len(_STYLES)]


def _fig_design(out_dir, data, *_):
    d = data.get("design") or {}
    if not d:
        return None
    fig, ax = _fig(1, 2, 2.9, "Fast H∞ design over θ̄2")
    for k, (name, t) in enumerate(d.items()):
        rows = [r for r in (t or {}).get("rows", []) if "gamma_opt" in r]
        if not rows:
            continue
        th = [r["theta2_rad"] for r in rows]
        ax[0, 0].semilogy(th, [r["gamma_opt"] for r in rows], marker="o", ms=3, label=name,
                          **_style(k))
        ax[0, 1].semilogy(th, [max(r["min_zeta_plant_applied"], 1e-9) for r in rows],
                          marker="o", ms=3, label=name, **_style(k))
    ax[0, 0].set_xlabel(r"$\bar\theta_2$ [rad]")
    ax[0, 0].set_ylabel(r"$\gamma_{opt}$")
    ax[0, 0].legend()
    ax[0, 1].set_xlabel(r"$\bar\theta_2$ [rad]")
    ax[0, 1].set_ylabel(r"min $\zeta$, 2-mode fast model, applied $K_m$")
    path = out_dir / "fig_study_design.png"
    fig.savefig(path)
    return path


def _fig_sensor(out_dir, data, *_):
    c = (data.get("sensor") or {}).get("curves") or {}
    if "h_s" not in c:
        return None
    fig, ax = _fig(1, 2, 2.9, "Slow loop on θ (link) or α (rotor), paper gain 752.5 N m s/rad")
    for k, fb in enumerate(("link", "rotor")):
        ax[0, 0].loglog(np.array(c["h_s"]) * 1e6, c[f"{fb}_radius"], label=fb, **_style(k))
        y = np.array(c[f"{fb}_continuous_max_re_per_s"], float)
        ax[0, 1].semilogx(c["K"], y, label=fb, **_style(k))
    ax[0, 0].axhline(1.0, color="0.4", lw=0.8, ls=":")
    ax[0, 0].set_xlabel("sample period h [µs]")
    ax[0, 0].set_ylabel("spectral radius of the 1-period map")
    ax[0, 0].legend()
    ax[0, 1].axhline(0.0, color="0.4", lw=0.8, ls=":")
    ax[0, 1].set_yscale("symlog", linthresh=1.0)
    ax[0, 1].set_xlabel("static gain K on $e_f$ [N m s/rad]")
    ax[0, 1].set_ylabel(r"continuous max Re $\lambda$ [1/s]")
    path = out_dir / "fig_study_sensor.png"
    fig.savefig(path)
    return path


def _series_of(runs):
    for r in runs or []:
        if r.get("series") is not None and "w_norm" in r["series"]:
            return r["series"]
    return None


def _fig_learning(out_dir, data, claim_runs, sec):
    sets = [("tuned, random V̂(0)", _series_of(claim_runs.get("tuned"))),
            ("tuned, V̂(0) = 0", _series_of(claim_runs.get("tuned_v0_zero")))]
    lr = [(job, r) for job, r in sec.get("lr", []) if r.get("series") is not None]
    if lr:
        job, r = max(lr, key=lambda jr: jr[0]["key"] if jr[1].get("metrics") and not
                     jr[1]["metrics"]["diverged"] else -1)
        sets.append((f"tuned, F = G = {job['key']:g}", r["series"]))
    sets = [(n, s) for n, s in sets if s is not None]
    if not sets:
        return None
    fig, ax = _fig(3, 1, 6.0, "Does the NN learn? weight norms and the share of ū from f̂")
    for k, (name, s) in enumerate(sets):
        t = np.asarray(s["t"])
        ax[0, 0].plot(t, s["w_norm"], label=name, **_style(k))
        v = np.asarray(s["v_norm"], float)
        ax[1, 0].plot(t, v - v[np.isfinite(v)][0], label=name, **_style(k))
        fh = np.asarray(s["f_hat"], float)
        ub = np.asarray(s["u_bar"], float)
        win = min(len(t), max(1, int(round(0.5 / max(t[1] - t[0], 1e-9)))))
        num = np.convolve(np.nan_to_num(fh[:, 0]) ** 2, np.ones(win) / win, "same")
        den = np.convolve(np.nan_to_num(ub[:, 0]) ** 2, np.ones(win) / win, "same")
        with np.errstate(invalid="ignore", divide="ignore"):
            ax[2, 0].plot(t, np.sqrt(num / den), label=name, **_style(k))
    ax[0, 0].set_ylabel(r"$\|\hat W\|_F$")
    ax[0, 0].legend()
    ax[1, 0].set_ylabel(r"$\|\hat V\|_F - \|\hat V(0)\|_F$")
    ax[2, 0].set_ylabel(r"RMS $\hat f_1$ / RMS $\bar u_1$ (0.5 s)")
    ax[2, 0].set_xlabel("t [s]")
    path = out_dir / "fig_study_learning.png"
    fig.savefig(path)
    return path


def _fig_lr(out_dir, data, *_):
    rows = (data.get("lr_sweep") or {}).get("rows", [])
    if not rows:
        return None
    fig, ax = _fig(1, 2, 2.9, "Learning-rate sweep F = G (tuned SNHC, seeds)")
    for i in (1, 2):
        a = ax[0, i - 1]
        F = [r["F"] for r in rows if r[f"e{i}_rms_rad"]["n"]]
        med = [1e3 * r[f"e{i}_rms_rad"]["median"] for r in rows if r[f"e{i}_rms_rad"]["n"]]
        lo = [1e3 * r[f"e{i}_rms_rad"]["min"] for r in rows if r[f"e{i}_rms_rad"]["n"]]
        hi = [1e3 * r[f"e{i}_rms_rad"]["max"] for r in rows if r[f"e{i}_rms_rad"]["n"]]
        a.errorbar(F, med, yerr=[np.subtract(med, lo), np.subtract(hi, med)], marker="o",
                   ms=3, capsize=2, **_style(0))
        for r in rows:
            if r["n_diverged"]:
                a.text(r["F"], 0.05, f"{r['n_diverged']}/{r['n']} div.", rotation=90,
                       transform=a.get_xaxis_transform(), fontsize=7, color="#c0392b")
        a.set_xscale("log")
        a.set_xlabel("F = G")
        a.set_ylabel(f"RMS $e_{i}$ [mrad]")
    path = out_dir / "fig_study_lr.png"
    fig.savefig(path)
    return path


def _fig_trials(out_dir, data, *_):
    tr = (data.get("trials") or {}).get("controllers", {})
    if not tr:
        return None
    fig, ax = _fig(1, 2, 2.9, "Repeated go-and-return trials (weights carried over)")
    for k, (name, d) in enumerate(tr.items()):
        rows = [t for t in d.get("trials", []) if t["complete"]]
        for i in (1, 2):
            ax[0, i - 1].plot([t["trial"] for t in rows],
                              [1e3 * t[f"e{i}_rms_rad"] for t in rows], marker="o", ms=3,
                              label=name, **_style(k))
    for i in (1, 2):
        ax[0, i - 1].set_xlabel("trial")
        ax[0, i - 1].set_ylabel(f"RMS $e_{i}$ over the trial [mrad]")
    ax[0, 0].legend()
    path = out_dir / "fig_study_trials.png"
    fig.savefig(path)
    return path


def _fig_tradeoff(out_dir, data, *_):
    curves = (data.get("tradeoff") or {}).get("curves", {})
    if not curves:
        return None
    fig, ax = _fig(1, 2, 2.9, "Equal-effort trade-off (one gain swept per controller)")
    for k, (name, rows) in enumerate(curves.items()):
        ok = [r for r in rows if r.get("outcome") == "finished"]
        u = [r["u_rms_Nm"] for r in ok]
        ax[0, 0].plot(u, [1e3 * r["e_rms_rad"] for r in ok], marker="o", ms=3, label=name,
                      **_style(k))
        ax[0, 1].plot(u, [1e3 * r["residual_vibration_m"] for r in ok], marker="o", ms=3,
                      label=name, **_style(k))
    ax[0, 0].set_xlabel("RMS torque [N m]")
    ax[0, 0].set_ylabel("RMS tracking error [mrad]")
    ax[0, 0].set_yscale("log")
    ax[0, 0].legend()
    ax[0, 1].set_xlabel("RMS torque [N m]")
    ax[0, 1].set_ylabel("residual tip vibration [mm]")
    path = out_dir / "fig_study_tradeoff.png"
    fig.savefig(path)
    return path


#: The Monte Carlo metrics of the box plots and the convergence plot: (key, scale, label).
_MC_KEYS = (("e1_rms_rad", 1e3, "RMS $e_1$ [mrad]"), ("e2_rms_rad", 1e3, "RMS $e_2$ [mrad]"),
            ("delta1_offman_rms_rad", 1e3, r"RMS $\delta_1-\bar\delta_1$ [mrad]"),
            ("v1_offman_rms_after_td_m", 1e3, "residual $v_1$ [mm]"),
            ("v2_offman_rms_after_td_m", 1e3, "residual $v_2$ [mm]"),
            ("u1_rms_Nm", 1.0, "RMS $u_1$ [N m]"))


def _fig_mc(out_dir, data, *_):
    mc = data.get("monte_carlo") or {}
    if not mc.get("metrics"):
        return None
    fig, ax = _fig(2, 3, 5.0, f"Monte Carlo over plant mismatch ({mc['n_draws']} draws)")
    names = list(mc["metrics"])
    for k, (key, sc, lab) in enumerate(_MC_KEYS):
        a = ax[k // 3, k % 3]
        vals = [[sc * v for v in mc["metrics"][n][key]["values"] if v is not None]
                for n in names]
        a.boxplot(vals, tick_labels=names, widths=0.5)
        a.set_ylabel(lab)
    path = out_dir / "fig_study_montecarlo.png"
    fig.savefig(path)
    return path


def _running_median(values, ns=None) -> list:
    """Median of the finite values among the first n draws, for each n of ``ns`` (default
    1 … len(values)); None where none is finite."""
    v = np.array([math.nan if x is None else float(x) for x in values], float)
    ns = range(1, len(v) + 1) if ns is None else ns
    out = []
    for n in ns:
        head = v[:n][np.isfinite(v[:n])]
        out.append(float(np.median(head)) if head.size else None)
    return out


def _fig_mc_convergence(out_dir, data, *_):
    """Each Monte Carlo median (the box plots' metrics) against the number of draws."""
    mc = data.get("monte_carlo") or {}
    if not mc.get("metrics") or mc.get("n_draws", 0) < 2:
        return None
    fig, ax = _fig(2, 3, 5.0, f"Monte Carlo: the median against the number of draws "
                   f"({mc['n_draws']} draws)")
    for k, (key, sc, lab) in enumerate(_MC_KEYS):
        a = ax[k // 3, k % 3]
        for j, name in enumerate(mc["metrics"]):
            vals = mc["metrics"][name][key]["values"]
            med = _running_median(vals)
            n = np.arange(1, len(vals) + 1)
            y = np.array([math.nan if m is None else sc * m for m in med])
            a.plot(n, y, label=name, **_style(j))
            if med and med[-1] is not None:
                a.axhline(sc * med[-1], color=_style(j)["color"], ls=":", lw=0.6)
        a.set_xscale("log")
        a.set_xlabel("draws")
        a.set_ylabel(f"median {lab}")
    ax[0, 0].legend()
    path = out_dir / "fig_study_mc_convergence.png"
    fig.savefig(path)
    return path


def _fig_decay(out_dir, data, claim_runs, sec):
    sets = [(n, _series_e(claim_runs.get(n))) for n in ("tuned", "sclc", "ct_hinf_paper")]
    sets = [(n, s) for n, s in sets if s is not None]
    if not sets:
        return None
    fig, ax = _fig(1, 2, 2.9, "Tracking error after $t_d$: envelope decay fit (4 s to end)")
    for k, (name, s) in enumerate(sets):
        t = np.asarray(s["t"])
        for i in (0, 1):
            e = np.asarray(s["e"])[:, i]
            sel = t >= T_D
            a = ax[0, i]
            a.semilogy(t[sel], 1e3 * np.abs(e[sel]) + 1e-9, label=name, lw=0.8, **{
                kk: v for kk, v in _style(k).items() if kk != "lw"})
            env = envelope_decay(t, e, T_D)
            lam = env["rate_per_s"]
            if math.isfinite(lam):
                peak = float(np.max(np.abs(e[sel & (t < T_D + 2.0)])))
                a.semilogy([T_D, t[-1]], [1e3 * peak, 1e3 * peak * math.exp(-lam * (t[-1] - T_D))],
                           color=_style(k)["color"], ls=":", lw=1.0)
    for i in (0, 1):
        ax[0, i].set_xlabel("t [s]")
        ax[0, i].set_ylabel(f"$|e_{i + 1}|$ [mrad]")
    ax[0, 0].legend()
    path = out_dir / "fig_study_decay.png"
    fig.savefig(path)
    return path


def _fig_mechanism(out_dir, data, claim_runs, sec):
    """One column per trial of the tuned SNHC at F = G = 100: the tracking errors and the
    output-layer norm over the trial (``mech_base``)."""
    spec = (data.get("mechanism") or {}).get("spec")
    runs = [r for job, r in sec.get("mechanism", []) if job["key"] == "mech_base"]
    if not spec or not runs or runs[0].get("series") is None:
        return None
    s = runs[0]["series"]
    t, e, w = (np.asarray(s[k], float) for k in ("t", "e", "w_norm"))
    n, period = spec["repeat"], 2 * (spec["t_move"] + spec["t_hold"])
    fig, ax = _fig(2, n, 4.2, "Tuned SNHC, F = G = 100: each trial (go, hold, return, hold)")
    for k in range(n):
        sel = (t >= k * period) & (t < (k + 1) * period)
        tt = t[sel] - k * period
        if not sel.any():
            for a in ax[:, k]:
                a.text(0.5, 0.5, "not reached:\nthe run stopped", ha="center", va="center",
                       transform=a.transAxes, fontsize=8)
                a.set_axis_off()
            ax[0, k].set_title(f"trial {k + 1}", fontsize=8)
            continue
        ax[0, k].plot(tt, 1e3 * e[sel, 0], label="e1", **_style(0))
        ax[0, k].plot(tt, 1e3 * e[sel, 1], label="e2", **_style(1))
        ax[1, k].plot(tt, w[sel], **_style(0))
        ax[0, k].set_title(f"trial {k + 1}" + ("" if tt[-1] > period - 0.05
                                               else " (stopped)"), fontsize=8)
        ax[1, k].set_xlabel("t in trial [s]")
    ax[0, 0].set_ylabel("e [mrad]")
    ax[0, 0].legend()
    ax[1, 0].set_ylabel(r"$\|\hat W\|_F$")
    path = out_dir / "fig_study_mechanism.png"
    fig.savefig(path)
    return path


def _fig_mechanism_ablations(out_dir, data, *_):
    """RMS e1 and the end-of-trial ‖Ŵ‖ per trial of every ablation of the mechanism."""
    cs = (data.get("mechanism") or {}).get("configs") or {}
    if not cs:
        return None
    fig, ax = _fig(1, 2, 3.2, "Why learning fails: one piece changed at a time (F = G = 100)")
    for k, (name, d) in enumerate(cs.items()):
        tr = d["trials"]
        if not tr:
            continue
        n = [t["trial"] for t in tr]
        ax[0, 0].semilogy(n, [1e3 * t["e1_rms_rad"] for t in tr], marker="o", ms=3,
                          label=name.removeprefix("mech_"), **_style(k))
        ax[0, 1].semilogy(n, [max(t.get("w_norm_end", math.nan), 1e-6) for t in tr],
                          marker="o", ms=3, **_style(k))
    ax[0, 0].set_xlabel("trial")
    ax[0, 0].set_ylabel("RMS e1 over the trial [mrad]")
    ax[0, 0].legend(fontsize=6)
    ax[0, 1].set_xlabel("trial")
    ax[0, 1].set_ylabel(r"$\|\hat W\|_F$ at the trial's end")
    path = out_dir / "fig_study_mechanism_ablations.png"
    fig.savefig(path)
    return path


def _fig_set_trials(out_dir, data, *_):
    """The named sets over their repeated trials: RMS e per trial, the weight norms at each
    trial's end and their proven bounds."""
    sets = {n: s["trials"] for n, s in (data.get("sets") or {}).items()
            if (s.get("trials") or {}).get("trials")}
    if not sets:
        return None
    fig, ax = _fig(1, 2, 3.2, "Named sets over repeated trials (weights carried over)")
    for k, (name, tr) in enumerate(sets.items()):
        rows = tr["trials"]
        n = [t["trial"] for t in rows]
        ax[0, 0].plot(n, [1e3 * t["e1_rms_rad"] for t in rows], marker="o", ms=3,
                      label=f"{name} e1", **_style(2 * k))
        ax[0, 0].plot(n, [1e3 * t["e2_rms_rad"] for t in rows], marker="s", ms=3,
                      label=f"{name} e2", **_style(2 * k + 1))
        ax[0, 1].semilogy(n, [t.get("w_norm_end", math.nan) for t in rows], marker="o", ms=3,
                          label=r"$\|\hat W\|_F$", **_style(0))
        ax[0, 1].semilogy(n, [max(t.get("v_change_end", math.nan), 1e-9) for t in rows],
                          marker="s", ms=3, label=r"$\|\hat V - \hat V(0)\|_F$",
                          **_style(1))
        ax[0, 1].axhline(tr.get("w_bound", math.nan), color="0.3", lw=0.8, ls="--")
        ax[0, 1].axhline(tr.get("v_bound", math.nan), color="0.5", lw=0.8, ls=":")
    ax[0, 0].set_xlabel("trial")
    ax[0, 0].set_ylabel("RMS e over the trial [mrad]")
    ax[0, 0].legend(fontsize=7)
    ax[0, 1].set_xlabel("trial")
    ax[0, 1].set_ylabel("norm at the trial's end (bounds dashed)")
    ax[0, 1].legend(fontsize=7)
    path = out_dir / "fig_study_set_trials.png"
    fig.savefig(path)
    return path


def _series_e(runs):
    for r in runs or []:
        if r.get("series") is not None and "e" in r["series"]:
            return r["series"]
    return None


# ==========================================================================================
# a part run on its own: its JSON and its figure
# ==========================================================================================
def _write_part(out_dir, name, value, fig_fn=None, data_key=None):
    if out_dir is None:
        return value
    import matplotlib

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    value = to_jsonable(value)
    _dump_json(out_dir / f"{name}.json", value)
    if fig_fn is not None:
        with matplotlib.rc_context(_RC):
            path = fig_fn(out_dir, {data_key: value}, {}, {})
        value["figure"] = str(path) if path else None
    return value
