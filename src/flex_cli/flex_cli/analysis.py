"""``flexarm modes|pulse|design|compare|sweep|bench``: the analyses without ROS."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from flex_msgs_util.names import GAIN_SETS

from .common import add_common, add_runner_options, make_runner, note, subparser

__all__ = ["add_commands"]


def _params(path, modes=None):
    from flex_plant_sim.params import load_params

    p = load_params(path)
    return dataclasses.replace(p, modes=modes) if modes else p


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _modes_grid(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer 2..61, got {text!r}") from None
    if not 2 <= v <= 61:
        raise argparse.ArgumentTypeError(f"expected an integer 2..61, got {text!r}")
    return v


def _modes(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer 1..4, got {text!r}") from None
    if not 1 <= v <= 4:
        raise argparse.ArgumentTypeError(f"expected an integer 1..4, got {text!r}")
    return v


def _json(obj):
    from flex_analysis.compare import to_jsonable

    return json.dumps(to_jsonable(obj), indent=2)


def cmd_modes(a) -> int:
    from flex_plant_sim.linear import natural_frequencies
    from flex_plant_sim.model import ArmModel

    p = _params(a.params, a.modes)
    w = natural_frequencies(ArmModel(p), a.theta2, locked_rotors=a.locked_rotors)
    out = {"theta2_rad": a.theta2, "locked_rotors": a.locked_rotors, "modes_per_link": p.modes,
           "frequencies_rad_s": w.tolist()}
    if a.json:
        print(_json(out))
    else:
        print(f"natural frequencies at rest, θ2 = {a.theta2:g} rad"
              f"{', rotors locked' if a.locked_rotors else ''} [rad/s]:")
        print("  " + ", ".join(f"{v:.4f}" for v in w))
    return 0


def cmd_pulse(a) -> int:
    from flex_analysis.pulse import plot_pulse

    path = plot_pulse(Path(a.out), _params(a.params), torque=a.torque, width=a.width)
    print(_json({"figure": str(path)}) if a.json else f"wrote {path}")
    return 0


def cmd_design(a) -> int:
    """The H∞ design over the θ̄2 grid (γ_opt, damping of every mode) and its detail at
    ``--theta2``; a design that does not exist is a result (exit 0), not an error."""
    from flex_fast_hinf.design import (
        HinfWeights,
        LQRWeights,
        design_hinf,
        design_lqr,
        design_model,
        design_table,
    )

    p = _params(a.params)
    sp = design_model(p)
    w = {"paper": HinfWeights.paper, "tuned": HinfWeights.tuned,
         "residual": HinfWeights.paper}[a.gains]()
    table = design_table(a.gains, p, n_grid=a.grid)
    out = {"theta2_rad": a.theta2, "weights": w.name, "mu": sp.mu, "epsilon": sp.epsilon,
           "grid": table}
    try:
        d = design_hinf(sp, a.theta2, w)
        out["hinf"] = {"gamma_opt": d.gamma_opt, "gamma": d.gamma,
                       "closed_loop_hinf_norm_independent": d.hinf_norm, "K_inf": d.K,
                       "K_m": d.K_m, "closed_loop_poles": d.poles}
    except RuntimeError as exc:  # no admissible design: a result, reported, not an error
        out["hinf"] = {"error": str(exc)}
    lq = design_lqr(sp, a.theta2, LQRWeights())
    out["lqr"] = {"K": lq.K, "closed_loop_poles": lq.poles}
    if a.json:
        print(_json(out))
        return 0
    print(f"H∞ design, {w.name} weights ({table['weights'].get('time_scale', '')}), "
          f"μ = {sp.mu:.4g}, ε = {sp.epsilon:.4g}")
    print(f"{'θ̄2 [rad]':>9s} {'γ_opt':>9s} {'γ':>9s} {'‖T_zw‖∞':>9s} {'min ζ design':>13s} "
          f"{'min ζ plant':>12s} {'stable':>7s}")
    for r in table["rows"]:
        if "error" in r:
            print(f"{r['theta2_rad']:9.3f}  no design: {r['error'][:70]}")
            continue
        print(f"{r['theta2_rad']:9.3f} {r['gamma_opt']:9.4g} {r['gamma']:9.4g} "
              f"{r['hinf_norm']:9.4g} {r.get('min_zeta_design_applied', math.nan):13.3g} "
              f"{r.get('min_zeta_plant_applied', math.nan):12.3g} "
              f"{str(r.get('stable_plant_applied', '')):>7s}")
    h = out["hinf"]
    if "error" in h:
        print(f"at θ̄2 = {a.theta2:g} rad: no design: {h['error']}")
    else:
        print(f"at θ̄2 = {a.theta2:g} rad: γ_opt {h['gamma_opt']:.4g}, γ {h['gamma']:.4g}, "
              f"independent ‖T_zw‖∞ {h['closed_loop_hinf_norm_independent']:.4g}")
    return 0


def cmd_compare(a) -> int:
    from flex_analysis import compare as report

    if a.offline:
        print("flexarm compare: --offline is deprecated and ignored (compare always runs "
              "offline)", file=sys.stderr)

    with make_runner(a, Path(a.out)) as runner:
        summary = report.compare(Path(a.out), gains=a.gains, duration=a.duration,
                                 also_paper=not a.no_paper, progress=not a.quiet,
                                 runner=runner)
    if a.json:
        print(_json(summary))
    else:
        for g, v in summary["sets"].items():
            print(f"gain set '{g}':")
            for c in v["claims"]:
                verdict = "holds" if c["holds"] else "does not hold"
                print(f"  {c['claim']}: {verdict}")
            for name, e in v["errors"].items():
                print(f"  {name} failed: {e}")
        print(f"report: {a.out}/summary.md")
    return 0


def cmd_sweep(a) -> int:
    from flex_analysis import sweep

    with make_runner(a, Path(a.out)) as runner:
        summary = sweep.run_sweep(Path(a.out), duration=a.duration, progress=not a.quiet,
                                  runner=runner)
    print(_json(summary) if a.json else f"sweep written to {a.out} "
          f"({len(summary.get('rows', []))} runs): see {a.out}/sweep.md")
    return 0


def cmd_bench(a) -> int:
    from flex_bench import suite as bench

    if a.hardware:
        from flex_bench import hardware

        note(a, "bench: the hardware path's figures (about four minutes)")
        res = hardware.run_hardware(progress=not a.quiet)
        if a.out:
            Path(a.out).write_text(_json(res))
        print(_json(res) if a.json else hardware.format_hardware(res))
        return 0
    note(a, "bench: measuring (--quick: a few minutes; the full set: about half an hour)")
    res = bench.run_benchmarks(quick=a.quick, runs=a.runs, progress=not a.quiet)
    if a.out:
        Path(a.out).write_text(_json(res))
    print(_json(res) if a.json else bench.format_results(res))
    return 0


def cmd_soak(a) -> int:
    from flex_bench import soak

    note(a, f"soak: {a.minutes:g} min of the realtime stack ({a.deployment}, {a.rate:g} Hz)")
    res = soak.run_soak(a.minutes, a.deployment, a.rate, a.out, progress=not a.quiet)
    print(_json(res) if a.json else soak.format_soak(res))
    return 0 if res.get("outcome") in ("finished", "stopped") and not res.get("error") else 1


def add_commands(sub) -> None:
    """Register the analysis commands."""
    p = subparser(sub, "modes", "natural frequencies of the arm linearised at rest")
    p.add_argument("--theta2", type=_finite, default=0.0, metavar="RAD", help="θ2 [rad]")
    p.add_argument("--locked-rotors", action="store_true", help="rotors held (α fixed)")
    p.add_argument("--modes", type=_modes, default=None, metavar="N",
                   help="assumed modes per link (default: the parameter file's)")
    p.add_argument("--params", metavar="FILE", help="arm parameter YAML")
    add_common(p)
    p.set_defaults(func=cmd_modes)

    p = subparser(sub, "pulse", "open-loop torque pulse at joint 1 (PNG of the deflections)")
    p.add_argument("--out", default="out", metavar="DIR", help="folder of the PNG")
    p.add_argument("--params", metavar="FILE", help="arm parameter YAML")
    p.add_argument("--torque", type=_finite, default=0.1, help="pulse height [N m]")
    p.add_argument("--width", type=_finite, default=0.2, help="pulse length [s]")
    add_common(p)
    p.set_defaults(func=cmd_pulse)

    p = subparser(sub, "design", "the fast H∞ design over the θ̄2 grid (γ_opt, damping of "
                  "every closed-loop mode) and its detail at θ̄2")
    p.add_argument("--theta2", type=_finite, default=0.0, metavar="RAD", help="θ̄2 [rad]")
    p.add_argument("--grid", type=_modes_grid, default=13, metavar="N",
                   help="θ̄2 points over [0, π]")
    p.add_argument("--gains", choices=GAIN_SETS, default="tuned", help="weight set")
    p.add_argument("--params", metavar="FILE", help="arm parameter YAML")
    add_common(p)
    p.set_defaults(func=cmd_design)

    p = subparser(sub, "compare", "SNHC vs SCLC offline on the paper scenario (report, "
                  "Figs. 4-10)")
    p.add_argument("--out", default="out/compare", metavar="DIR", help="report folder")
    p.add_argument("--gains", choices=GAIN_SETS, default="tuned", help="main parameter set")
    p.add_argument("--duration", type=_finite, default=6.0, metavar="S", help="sim time [s]")
    p.add_argument("--no-paper", action="store_true", help="skip the paper's parameter set")
    # The old spelling: compare has only ever run offline. Accepted, with a note.
    p.add_argument("--offline", action="store_true", help=argparse.SUPPRESS)
    add_runner_options(p, 2)
    add_common(p)
    p.set_defaults(func=cmd_compare)

    p = subparser(sub, "sweep", "robustness sweep: payload, k_s, EI, 3 modes per link")
    p.add_argument("--out", default="out/sweep", metavar="DIR", help="report folder")
    p.add_argument("--duration", type=_finite, default=6.0, metavar="S", help="sim time [s]")
    add_runner_options(p, 2)
    add_common(p)
    p.set_defaults(func=cmd_sweep)

    p = subparser(sub, "soak", "the realtime stack with the recorder for minutes: RSS of every "
                  "process, latency per minute, errors")
    p.add_argument("--minutes", type=_finite, default=10.0, help="wall time of the run [min]")
    p.add_argument("--deployment", choices=("separate", "composed", "chained"),
                   default="chained", help="deployment of the stack")
    p.add_argument("--rate", type=_finite, default=1000.0, help="control rate [Hz]")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder (default out/soak-<date-time>)")
    add_common(p)
    p.set_defaults(func=cmd_soak)

    p = subparser(sub, "bench", "performance benchmarks: message floor, offline, lockstep and "
                  "realtime of every deployment")
    p.add_argument("--quick", action="store_true", help="a smaller set (a few minutes)")
    p.add_argument("--hardware", action="store_true",
                   help="instead: the hardware path's figures (clock stamps, a misbehaving "
                   "driver, another start, a second goal, a lost state; docs/HARDWARE.md)")
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="runs of each measurement (default 3; 1 with --quick)")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the JSON here")
    add_common(p)
    p.set_defaults(func=cmd_bench)
