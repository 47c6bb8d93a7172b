"""The SNHC-vs-SCLC comparison report: run both controllers and write metrics, claims and
figures.

Public API
----------
Here:

- :func:`write_report` — metrics.json, metrics.md, claims.md and the figures;
- :func:`compare` — run SNHC and SCLC (both gain sets) in parallel and write it all;
- :func:`run_job` / :func:`run_jobs` (a process pool with a :class:`Progress` bar),
  :func:`sampled_data_gain`, :func:`to_jsonable`.

From the modules of the pieces, re-exported here (``flex_analysis.compare.<name>`` keeps
working):

- :func:`metrics` (:mod:`flex_analysis.metrics`) — the numbers of one run (flat dict, unit
  in every key name, see :data:`UNITS`) of a *samples* dict (its keys are described in
  that module), with :func:`~flex_analysis.metrics.envelope_decay` and
  :func:`~flex_analysis.metrics.manifold_series`;
- :func:`check_claims` (:mod:`flex_analysis.claims`) — the paper's claims, one by one,
  decided on two metric dicts;
- :func:`plot_figures` (:mod:`flex_analysis.figures`) — Figs. 5-10 of the paper (all runs
  overlaid); :func:`plot_fig4` and :func:`neglected_mode_uncertainty` — Fig. 4, the
  multiplicative uncertainty of the neglected modes against |W_t(jω)|.

matplotlib is imported lazily (Agg canvas, no pyplot) so that worker processes which only
run simulations or compute metrics do not pay for it.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from flex_plant_sim.params import ArmParams

from .claims import check_claims
from .figures import FIGURE_FILES, neglected_mode_uncertainty, plot_fig4, plot_figures
from .metrics import T_D, UNITS, _peak, metrics

# isort: split
# Names that lived here before the split and that other modules and the tests import from
# flex_analysis.compare (sweep.py: _RC, _STYLES), re-exported.
from .figures import _RC, _STYLES, _wt_mag  # noqa: F401
from .jobs import Progress  # noqa: F401
from .metrics import (  # noqa: F401
    DECAY_MIN_SEGMENTS,
    DECAY_SEGMENT,
    _decay_rate,
    envelope_decay,
    manifold_series,
)

__all__ = [
    "DT",
    "FIGURE_FILES",
    "T_D",
    "UNITS",
    "check_claims",
    "compare",
    "metrics",
    "neglected_mode_uncertainty",
    "plot_fig4",
    "plot_figures",
    "run_job",
    "write_report",
]

#: Control period of the offline runs [s].
DT = 1e-3


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------
# report files
# ------------------------------------------------------------------------------------------
def to_jsonable(obj):
    """Convert numpy arrays and scalars, paths and nested containers to JSON-ready values.

    Non-finite floats become None (JSON has no NaN: "never" / "not defined", see the
    metric docs); complex numbers become [real, imag] pairs.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, complex | np.complexfloating):
        return [to_jsonable(obj.real), to_jsonable(obj.imag)]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _dump_json(path, obj):
    Path(path).write_text(json.dumps(to_jsonable(obj), indent=2, ensure_ascii=False) + "\n")


def _cell(v):
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _md_items(d, depth=0) -> list[str]:
    """Nested bullet list of a dict (numbers with 4 significant digits)."""
    out = []
    pad = "  " * depth
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.append(f"{pad}- **{k}**:")
            out += _md_items(v, depth + 1)
        else:
            if isinstance(v, dict):
                txt = "—"
            elif isinstance(v, list | tuple):
                txt = ", ".join(_cell(x) for x in v)
            else:
                txt = _cell(v) if v is not None else "—"
            out.append(f"{pad}- **{k}**: {_md_escape(txt)}")
    return out


def _md_escape(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def write_report(out_dir, runs: dict, claims: list, metrics_by_name: dict,
                 extra: dict | None = None) -> list[Path]:
    """Write metrics.json, metrics.md, claims.md and Figs. 5-10 into ``out_dir``.

    Parameters
    ----------
    runs : dict
        Run name -> samples (for the figures; may be empty: no figures then).
    claims : list of dict
        :func:`check_claims` output (may be empty).
    metrics_by_name : dict
        Run name -> :func:`metrics` dict; the Markdown table has one column per run.
    extra : dict, optional
        Further evidence (JSON-able); stored under ``extra`` in metrics.json and listed in
        an "Evidence" section of metrics.md.

    Returns
    -------
    list of Path
        Every file written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(metrics_by_name)
    _dump_json(out_dir / "metrics.json",
               dict(metrics=metrics_by_name, claims=claims, units=UNITS, extra=extra or {}))
    keys: list[str] = []
    for m in metrics_by_name.values():
        keys += [k for k in m if k not in keys]
    lines = ["# Metrics", "",
             "Units are in the key names (`_rad`, `_m`, `_Nm`, `_s`, `_per_s`, `_sqrtkg_m` = "
             "kg^0.5 m for the mass-normalised modal coordinates). RMS = sqrt(∫y² dt / T), "
             "peak = max |y|, 'after_td' = over t > t_d.", "",
             "| metric | " + " | ".join(names) + " |",
             "|---|" + "---:|" * len(names)]
    for k in keys:
        lines.append(f"| `{k}` | " + " | ".join(_cell(metrics_by_name[n].get(k, ""))
                                                for n in names) + " |")
    if extra:
        lines += ["", "## Evidence", ""] + _md_items(to_jsonable(extra))
    (out_dir / "metrics.md").write_text("\n".join(lines) + "\n")
    cl = ["# The paper's claims", ""]
    if not claims:
        why = (extra or {}).get("claims", "needs both an SNHC and an SCLC run")
        cl += [f"Not evaluated: {_md_escape(why)}", ""]
    cl += ["| claim | holds | numbers |", "|---|---|---|"]
    for c in claims:
        holds = ("n/a" if not c.get("applicable", True)
                 else ("**holds**" if c["holds"] else "does not hold"))
        cl.append(f"| {_md_escape(c['claim'])} | {holds} | {_md_escape(c['numbers'])} |")
    if claims:
        cl += ["", "Decision rules (SNHC vs SCLC, strict inequalities, 'both' = joints or "
               "links 1 and 2):", ""]
        cl += [f"- {_md_escape(c['claim'])}: {c.get('rule', '')}" for c in claims]
    (out_dir / "claims.md").write_text("\n".join(cl) + "\n")
    written = [out_dir / "metrics.json", out_dir / "metrics.md", out_dir / "claims.md"]
    if runs:
        written += plot_figures(runs, out_dir)
    return written


# ------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------
def run_job(controller: str, gains: str, duration: float, params: ArmParams | None = None,
            design_params: ArmParams | None = None, dt: float = DT,
            want: str = "samples") -> dict:
    """Build and run one closed loop (never raises).

    Returns
    -------
    dict
        ``samples`` (or ``metrics`` when ``want == 'metrics'``), ``build_s``, ``run_s``,
        ``error`` (None or the exception text).
    """
    from flex_chain.closed_loop import build_stack, run_offline

    res = dict(controller=controller, gains=gains, error=None, build_s=math.nan,
               run_s=math.nan)
    t0 = time.perf_counter()
    try:
        stack = build_stack(controller, gains, params=params, design_params=design_params)
        t1 = time.perf_counter()
        res["build_s"] = t1 - t0
        samples = run_offline(stack, duration, dt)
        res["run_s"] = time.perf_counter() - t1
        if want == "metrics":
            res["metrics"] = metrics(samples)
        else:
            res["samples"] = samples
    except Exception as exc:  # noqa: BLE001 - reported, not raised: the report goes on
        res["error"] = f"{type(exc).__name__}: {exc}"
    return res


def run_case(job: dict) -> dict:
    """The job function of compare and sweep: :func:`run_job` of a plain job.

    ``job`` keys: ``controller``, ``gains``, ``duration`` [s], ``params`` and
    ``design_params`` (ArmParams dicts or None), ``dt`` [s], ``want`` ('samples' or
    'metrics'); ``cost`` orders the submission (:mod:`flex_analysis.jobs`).
    """
    params = ArmParams(**job["params"]) if job.get("params") else None
    design = ArmParams(**job["design_params"]) if job.get("design_params") else None
    return run_job(job["controller"], job["gains"], float(job["duration"]), params, design,
                   float(job.get("dt", DT)), job.get("want", "samples"))


def make_job(controller: str, gains: str, duration: float, params: ArmParams | None = None,
             design_params: ArmParams | None = None, dt: float = DT,
             want: str = "samples") -> dict:
    """The plain job of :func:`run_case` (parameters as dicts, cost in control periods)."""
    return dict(controller=controller, gains=gains, duration=float(duration),
                params=params.to_dict() if params is not None else None,
                design_params=design_params.to_dict() if design_params is not None else None,
                dt=float(dt), want=want, cost=float(duration) / float(dt))


def _failure(job, text) -> dict:
    return dict(controller=job["controller"], gains=job["gains"], error=text,
                build_s=math.nan, run_s=math.nan)


def run_jobs(jobs_spec: list, jobs: int = 2, progress: bool = True, label: str = "runs",
             labels: list[str] | None = None, runner=None) -> list[dict]:
    """Run :func:`run_case` for each job (a :func:`make_job` dict, or a :func:`run_job`
    argument tuple) through the job runner (:mod:`flex_analysis.jobs`: ``runner``, or a
    local pool of ``jobs`` processes, ≤ 1 in this process), longest first.

    Results come back in the order of ``jobs_spec``; ``labels`` name the jobs on the
    progress line (default controller/gains).
    """
    from .jobs import run_jobs as _run

    plan = [s if isinstance(s, dict) else make_job(*s) for s in jobs_spec]
    labels = labels or [f"{j['controller']}/{j['gains']}" for j in plan]
    for j, lab in zip(plan, labels, strict=True):
        j["label"] = lab
    return _run(run_case, plan, runner=runner, workers=jobs, label=label, progress=progress,
                name=lambda job, res: _note(res, job["label"]), failure=_failure)


def _note(res, what):
    if res["error"]:
        return f"{what} FAILED"
    return f"{what} ({res['build_s'] + res['run_s']:.1f} s)"


def sampled_data_gain(gains: str, z_norm: float = 0.0, params: ArmParams | None = None,
                      h: float = DT) -> dict:
    """Sampled-data figures K·h/M and K·h/J of the NN's effective gain on e_f.

    K = max_i K_D,i + K_z,i (‖Ẑ‖_F + Z_M) [N m s/rad] (the gains of ``gains``), M the
    smallest eigenvalue of the slow inertia M11(0, 0) + J [kg m²] of ``params``, J the
    rotor inertia I_r N² [kg m²], h the control period [s]. A velocity gain on an inertia
    sampled with a zero-order hold is unstable once K·h/inertia exceeds about 2. Which
    inertia binds depends on the sensor (docs/STUDY.md, "Sensor choice"): closed on the
    rotor angle α the gain acts on the rotor, K·h/J (≈ 38 with the paper's gains at 1 ms;
    the measured limit is h ≈ 44 µs); closed on the link angle θ the loop is unstable in
    continuous time above K ≈ 2.5 N m s/rad whatever h, so no K·h figure explains it.
    """
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.singular import SingularPerturbation
    from flex_slow_nn.factory import nn_gains

    params = params if params is not None else ArmParams()
    g = nn_gains(gains)
    K = float(np.max(np.asarray(g.K_D) + np.asarray(g.K_z) * (float(z_norm) + g.Z_M)))
    M = float(np.min(np.linalg.eigvalsh(
        SingularPerturbation(ArmModel(params)).slow_mass(np.zeros(2)))))
    J = params.J_rotor
    return dict(K_Nms_per_rad=K, M_min_kgm2=M, J_kgm2=J, h_s=h, K_h_over_M=K * h / M,
                K_h_over_J=K * h / J, z_norm=float(z_norm))


def _evidence(name, samples, gains):
    """Run evidence: max |u|, divergence time; for SNHC K·h/M at ‖Ẑ‖ = 0 and max ‖Ẑ‖.

    ``samples`` None (the run failed to build) gives the figures that need no run.
    """
    ev: dict = {}
    if samples is not None:
        m = metrics(samples)
        ev.update(max_abs_u_Nm=_peak(np.asarray(samples["u"])), diverged=m["diverged"],
                  t_diverged_s=m["t_diverged_s"], t_end_s=m["t_end_s"])
    if name == "SNHC":
        ev["K_h_over_M_at_start"] = sampled_data_gain(gains, 0.0)
        z = np.asarray(samples.get("z_norm", []) if samples is not None else [], float)
        if z.size and np.isfinite(z).any():
            ev["K_h_over_M_at_max_znorm"] = sampled_data_gain(gains, float(np.nanmax(z)))
    return ev


def compare(out_dir, gains: str = "tuned", duration: float = 6.0, also_paper: bool = True,
            jobs: int = 2, progress: bool = True, *, scheduler: str | None = None,
            cache=True, runner=None) -> dict:
    """Run SNHC and SCLC on the nominal plant and write the full report.

    Runs ``gains`` (and, with ``also_paper``, the paper's set too) for both controllers
    through the job runner (:mod:`flex_analysis.jobs`: a pool of ``jobs`` processes, or Dask
    at ``scheduler``; ``cache``: True ``out_dir/cache``, a folder, or False); samples come
    back to this process (``runner``: a :class:`flex_analysis.jobs.Runner` to use instead,
    left open). For each gain set
    ``g`` writes ``out_dir/g/`` (metrics.json, metrics.md, claims.md, figures; a diverged
    run is kept and marked, a run that failed to build is listed under ``errors``), and
    ``out_dir/fig04_uncertainty.png`` and ``out_dir/summary.json``.

    The evidence of each set (in its metrics.md and metrics.json ``extra``): max |u|, the
    time of divergence, and K·h/M of the NN's effective e_f gain K = K_D + K_z(‖Ẑ‖ + Z_M),
    at ‖Ẑ‖ = 0 and at the largest ‖Ẑ‖ of the run, M = smallest eigenvalue of the slow
    inertia at θ = 0, h = the control period.

    Returns
    -------
    dict
        Per gain set: claims, metrics, errors, files, timing; ``fig4``; ``wall_s``.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sets = [gains] + (["paper"] if also_paper and gains != "paper" else [])
    # SCLC has one parameter set (the paper gives none): run it once, report it in every set.
    spec = [(c, g, duration) for g in sets for c in ("snhc", "sclc")
            if c == "snhc" or g == sets[0]]
    from .jobs import format_estimate, make_runner

    plan = [make_job(*s) for s in spec]
    own = runner is None
    runner = make_runner(out_dir, jobs, scheduler, cache, progress) if own else runner
    with runner if own else contextlib.nullcontext(runner):
        if progress:
            _log(format_estimate("compare", runner.estimate(run_case, plan),
                                 f" (runs of {duration:g} s)"))
        results = run_jobs(plan, progress=progress, label="compare", runner=runner)
    summary: dict = dict(out_dir=str(out_dir), duration_s=duration, sets={})
    for g in sets:
        runs, mets, errors, timing = {}, {}, {}, {}
        for (c, gg, _), res in zip(spec, results, strict=True):
            if gg != g and c != "sclc":
                continue
            name = c.upper()
            timing[name] = dict(build_s=res["build_s"], run_s=res["run_s"])
            if res["error"]:
                errors[name] = res["error"]
                _log(f"compare: {name}/{g} failed: {res['error']}")
                continue
            runs[name] = res["samples"]
            mets[name] = metrics(res["samples"])
        claims = (check_claims(mets["SNHC"], mets["SCLC"]) if len(mets) == 2 else [])
        extra = dict(gain_set=g, errors=errors, timing_s=timing,
                     evidence={n: _evidence(n, runs.get(n), g) for n in ("SNHC", "SCLC")})
        if not claims:
            extra["claims"] = "not evaluated: " + "; ".join(f"{k} {v}" for k, v in
                                                           errors.items())
        files = write_report(out_dir / g, runs, claims, mets, extra)
        summary["sets"][g] = dict(claims=claims, metrics=mets, errors=errors, timing_s=timing,
                                  evidence=extra["evidence"], files=[str(f) for f in files])
    try:
        fig4 = plot_fig4(out_dir)
    except Exception as exc:  # noqa: BLE001 - report it, keep the rest
        fig4 = dict(error=f"{type(exc).__name__}: {exc}")
    summary["fig4"] = fig4
    summary["wall_s"] = time.perf_counter() - t0
    _dump_json(out_dir / "summary.json", summary)
    (out_dir / "summary.md").write_text(_summary_md(summary))
    if progress:
        _log(f"compare: wrote {out_dir} in {summary['wall_s']:.1f} s")
    return to_jsonable(summary)


def _summary_md(summary) -> str:
    """Short Markdown overview of a :func:`compare` run."""
    lines = [f"# SNHC vs SCLC ({summary['duration_s']:g} s runs)", ""]
    for g, v in summary["sets"].items():
        lines += [f"## Gain set '{g}' (details: {g}/metrics.md, {g}/claims.md)", ""]
        for name, err in v["errors"].items():
            lines.append(f"- {name} failed to run: {_md_escape(err)}")
        for name, ev in v["evidence"].items():
            if ev.get("diverged"):
                lines.append(f"- {name} diverged at t = {ev['t_diverged_s']:.4g} s "
                             f"(max |u| = {ev['max_abs_u_Nm']:.3g} N m)")
            khm = ev.get("K_h_over_M_at_start")
            if khm:
                lines.append(f"- {name}: K·h/M = {khm['K_h_over_M']:.3g} at ‖Ẑ‖ = 0 "
                             f"(K = {khm['K_Nms_per_rad']:.4g} N m s/rad, "
                             f"M = {khm['M_min_kgm2']:.4g} kg m², h = {khm['h_s']:g} s)")
        for c in v["claims"]:
            mark = "n/a" if not c["applicable"] else ("holds" if c["holds"] else "does not hold")
            lines.append(f"- {c['claim']}: **{mark}**")
        if not v["claims"]:
            lines.append("- claims not evaluated (both runs are needed)")
        lines.append("")
    f4 = summary["fig4"]
    lines += ["## Fig. 4 (fig04_uncertainty.png)", ""]
    if "error" in f4:
        lines.append(f"- failed: {_md_escape(f4['error'])}")
    else:
        for k, ok in f4["covers"].items():
            bands = ", ".join(f"{lo:.3g}–{hi:.3g}" for lo, hi in f4["fail_bands"][k])
            lines.append(f"- W_t ({k}) {'covers' if ok else 'does not cover'} σ̄(Δ_m)"
                         + ("" if ok else f"; fails at ω ∈ {bands} rad/s"))
        lines.append(f"- added damping ζ = {f4['zeta']:g}; θ̄2 = "
                     + ", ".join(f"{t:.3g}" for t in f4["theta2"]) + " rad")
    lines += ["", f"Wall time {summary['wall_s']:.1f} s."]
    return "\n".join(lines) + "\n"


def _main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="SNHC vs SCLC comparison report")
    ap.add_argument("out_dir")
    ap.add_argument("--gains", default="tuned", choices=("paper", "tuned"))
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--no-paper", action="store_true", help="skip the paper's gain set")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    s = compare(a.out_dir, a.gains, a.duration, not a.no_paper, a.jobs)
    for g, v in s["sets"].items():
        for c in v["claims"]:
            _log(f"[{g}] {'HOLDS' if c['holds'] else 'no   '} {c['claim']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
