"""Robustness sweep: both controllers (tuned gains) on perturbed plants, nominal designs.

Each case changes the *plant* only; the controllers keep their nominal design models
(``build_stack(..., params=perturbed, design_params=nominal)``):

============  =========================================================================
case          plant
============  =========================================================================
payload_0x    payload mass m_p and inertia I_p × 0 (no payload)
nominal       Table I (payload × 1)
payload_2x    m_p and I_p × 2 (a heavier payload of the same shape: inertia scales too)
payload_3x    m_p and I_p × 3
ks_-30%       joint stiffness k_s × 0.7
ks_+30%       k_s × 1.3
EI_-30%       flexural rigidity EI × 0.7
EI_+30%       EI × 1.3
modes_3       3 assumed modes per link (the designs keep their 1-mode fast model and read
              the first modal coordinate of each link)
============  =========================================================================

Runs go to the job runner (:mod:`flex_analysis.jobs`: a pool of ``jobs`` processes or Dask,
each result cached); each job returns only the metrics of its run (small to pickle).
Outputs in ``out_dir``: sweep.json (every metric of every run, the case parameters, timing,
errors), sweep.md (table of the main metrics) and one PNG per main
metric (``sweep_<metric>.png``, x = case, bars for both controllers, one panel per
joint/link).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from flex_plant_sim.params import ArmParams

from .compare import _RC, _STYLES, _dump_json, make_job, run_case, run_jobs, to_jsonable
from .jobs import format_estimate, make_runner

__all__ = ["CASES", "SWEEP_METRICS", "case_params", "run_sweep"]

#: Case name -> (short description, field scalings / settings applied to the plant).
CASES: dict[str, tuple[str, dict]] = {
    "payload_0x": ("payload × 0", {"m_p": 0.0, "I_p": 0.0}),
    "nominal": ("nominal", {}),
    "payload_2x": ("payload × 2", {"m_p": 2.0, "I_p": 2.0}),
    "payload_3x": ("payload × 3", {"m_p": 3.0, "I_p": 3.0}),
    "ks_-30%": ("$k_s$ −30 %", {"k_s": 0.7}),
    "ks_+30%": ("$k_s$ +30 %", {"k_s": 1.3}),
    "EI_-30%": ("EI −30 %", {"EI": 0.7}),
    "EI_+30%": ("EI +30 %", {"EI": 1.3}),
    "modes_3": ("3 modes/link", {"modes": "=3"}),
}

#: Main metrics of the table and plots: (key pattern with {i}, title, unit, display scale,
#: display unit).
SWEEP_METRICS = (
    ("e{i}_rms_rad", "RMS tracking error", "rad", 1e3, "mrad"),
    ("e{i}_p2p_after_td_rad", "Tracking error p2p after $t_d$", "rad", 1e3, "mrad"),
    ("delta{i}_peak_rad", "Peak joint deflection", "rad", 1e3, "mrad"),
    ("v{i}_peak_m", "Peak tip deflection", "m", 1e3, "mm"),
    ("v{i}_rms_after_td_m", "Residual tip vibration (RMS after $t_d$)", "m", 1e3, "mm"),
    ("u{i}_peak_Nm", "Peak torque", "N m", 1.0, "N m"),
    ("u{i}_rms_Nm", "RMS torque", "N m", 1.0, "N m"),
)

_CONTROLLERS = ("snhc", "sclc")


def case_params(case: str, nominal: ArmParams | None = None) -> ArmParams:
    """The plant of ``case`` (see :data:`CASES`): scalings of ``nominal``'s fields."""
    nominal = nominal if nominal is not None else ArmParams()
    if case not in CASES:
        raise ValueError(f"case: expected one of {list(CASES)}, got {case!r}")
    changes = {}
    for field, v in CASES[case][1].items():
        if isinstance(v, str) and v.startswith("="):
            changes[field] = type(getattr(nominal, field))(v[1:])
        else:
            changes[field] = getattr(nominal, field) * v
    return dataclasses.replace(nominal, **changes)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def run_sweep(out_dir, duration: float = 6.0, jobs: int = 2, cases=None,
              controllers=_CONTROLLERS, gains: str = "tuned", progress: bool = True, *,
              scheduler: str | None = None, cache=True, runner=None) -> dict:
    """Run every case for both controllers and write the table and plots.

    Parameters
    ----------
    out_dir : path
        Created if missing.
    duration : float
        Length of each run [s].
    jobs : int
        Local worker processes (``ProcessPoolExecutor``; ≤ 1 runs in this process).
    cases : list of str, optional
        Case names of :data:`CASES` (default all, in that order).
    controllers : sequence of {'snhc', 'sclc'}
    gains : {'tuned', 'paper'}
    progress : bool
        Text progress bar on stderr.
    scheduler : str, optional
        Dask instead of the local pool: ``tcp://HOST:PORT`` or ``local:N``
        (:mod:`flex_analysis.jobs`).
    cache : bool or path
        The result cache: True ``out_dir/cache``, a folder, or False (run everything).
    runner : flex_analysis.jobs.Runner, optional
        Run on this runner instead (left open).

    Returns
    -------
    dict
        ``rows`` (one per case × controller: case, controller, metrics or error, timing),
        ``files``, ``wall_s``.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = list(CASES) if cases is None else list(cases)
    nominal = ArmParams()
    plants = {c: case_params(c, nominal) for c in cases}
    plan = [make_job(ctrl, gains, duration, plants[c], nominal, 1e-3, "metrics")
            for c in cases for ctrl in controllers]
    keys = [(c, ctrl) for c in cases for ctrl in controllers]
    own = runner is None
    runner = make_runner(out_dir, jobs, scheduler, cache, progress) if own else runner
    with runner if own else contextlib.nullcontext(runner):
        if progress:
            _log(format_estimate("sweep", runner.estimate(run_case, plan),
                                 f" ({len(cases)} cases × {len(controllers)} controllers, "
                                 f"{duration:g} s)"))
        results = run_jobs(plan, progress=progress, label="sweep", runner=runner,
                           labels=[f"{c}/{ctrl}" for c, ctrl in keys])
    rows = []
    for (case, ctrl), res in zip(keys, results, strict=True):
        rows.append(dict(case=case, controller=ctrl.upper(), error=res["error"],
                         build_s=res["build_s"], run_s=res["run_s"],
                         metrics=res.get("metrics")))
    summary = dict(duration_s=duration, gains=gains, cases={
        c: dict(description=CASES[c][0], params=plants[c].to_dict()) for c in cases},
        rows=rows)
    files = [out_dir / "sweep.json", out_dir / "sweep.md"]
    (out_dir / "sweep.md").write_text(_table(rows, cases, controllers, duration, gains))
    files += _plots(rows, cases, controllers, out_dir)
    summary["files"] = [str(f) for f in files]
    summary["wall_s"] = time.perf_counter() - t0
    _dump_json(out_dir / "sweep.json", summary)
    if progress:
        _log(f"sweep: wrote {out_dir} in {summary['wall_s']:.1f} s")
    return to_jsonable(summary)


def _fmt(v, scale):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "nan"
    return f"{v * scale:.3g}"


def _table(rows, cases, controllers, duration, gains):
    head = ["case", "controller"]
    for pat, _title, _, _, dunit in SWEEP_METRICS:
        for i in (1, 2):
            head.append(f"{pat.format(i=i).rsplit('_', 1)[0]} [{dunit}]")
    head += ["diverged", "run [s]"]
    lines = [f"# Robustness sweep ({gains} gains, {duration:g} s runs)", "",
             "The plant is perturbed, the controllers keep their nominal designs. Metric "
             "definitions: flex_analysis.compare.metrics.", "",
             "| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    for r in rows:
        cells = [CASES[r["case"]][0].replace("$", ""), r["controller"]]
        m = r["metrics"]
        if m is None:
            cells += ["—"] * (len(head) - 4) + [f"failed: {r['error']}"[:80], "—"]
        else:
            for pat, _, _, scale, _ in SWEEP_METRICS:
                cells += [_fmt(m.get(pat.format(i=i)), scale) for i in (1, 2)]
            div = (f"yes (t = {m['t_diverged_s']:.3g} s)" if m["diverged"] else "no")
            cells += [div, f"{r['build_s'] + r['run_s']:.1f}"]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _plots(rows, cases, controllers, out_dir):
    """One PNG per main metric: joint/link 1 (top) and 2 (bottom), bars per controller.

    A diverged or failed run gets no bar (its numbers over a truncated run mean nothing) but
    a note at the foot of its slot; the scale turns logarithmic when the healthy bars span
    more than two decades.
    """
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    paths = []
    ctrls = [c.upper() for c in controllers]
    by = {(r["case"], r["controller"]): r for r in rows}
    x = np.arange(len(cases))
    width = 0.8 / max(len(ctrls), 1)
    ticks = [_tick_label(c) for c in cases]
    with matplotlib.rc_context(_RC):
        for pat, title, _, scale, dunit in SWEEP_METRICS:
            fig = Figure(figsize=(7.0, 4.6), layout="constrained")
            axes = fig.subplots(2, 1, sharex=True)
            what = "Link" if pat.startswith("v") else "Joint"
            for i, ax in enumerate(axes, start=1):
                healthy = []
                notes = []
                for k, ctrl in enumerate(ctrls):
                    st = _STYLES[k % len(_STYLES)]
                    pos = x + (k - (len(ctrls) - 1) / 2) * width
                    vals = []
                    for c, p in zip(cases, pos, strict=True):
                        m = by[(c, ctrl)]["metrics"]
                        v = m.get(pat.format(i=i)) if m else None
                        if m is None:
                            notes.append((p, "failed", st["color"]))
                            v = None
                        elif m["diverged"]:
                            notes.append((p, f"diverged {m['t_diverged_s']:.2g} s",
                                          st["color"]))
                            v = None
                        ok = v is not None and math.isfinite(v)
                        vals.append(v * scale if ok else np.nan)
                        if ok and v > 0:
                            healthy.append(v * scale)
                    ax.bar(pos, vals, width * 0.9, color=st["color"], edgecolor="k",
                           linewidth=0.4)
                if healthy and max(healthy) > 100 * min(healthy):
                    ax.set_yscale("log")
                for p, text, color in notes:
                    ax.text(p, 0.03, text, transform=ax.get_xaxis_transform(), rotation=90,
                            ha="center", va="bottom", fontsize=6.5, color=color)
                ax.set_ylabel(f"{what} {i} [{dunit}]")
                ax.grid(axis="x", visible=False)
                ax.tick_params(axis="x", which="both", length=0)
                ax.set_xlim(-0.6, len(cases) - 0.4)
            axes[-1].set_xticks(x, ticks)
            axes[0].legend([Patch(facecolor=_STYLES[k % len(_STYLES)]["color"], edgecolor="k",
                                  linewidth=0.4) for k in range(len(ctrls))], ctrls,
                           loc="upper left", ncols=len(ctrls))
            fig.suptitle(f"Robustness sweep — {title}", fontsize=10)
            name = pat.replace("{i}", "").replace("%", "pct")
            path = Path(out_dir) / f"sweep_{name}.png"
            fig.savefig(path)
            paths.append(path)
    return paths


def _tick_label(case):
    text = CASES[case][0]
    if case == "modes_3":
        return "3 modes\nper link"
    return text.replace(" ", "\n", 1) if len(text) > 8 else text


def _main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="robustness sweep of SNHC and SCLC")
    ap.add_argument("out_dir")
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cases", nargs="*", choices=list(CASES))
    a = ap.parse_args(argv)
    run_sweep(a.out_dir, a.duration, a.jobs, a.cases)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
