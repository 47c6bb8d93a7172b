"""``flexarm run``: the whole stack, recorded, summarised and plotted."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

from flex_msgs_util.names import DEFAULT_GAINS, DEPLOYMENTS, EXECUTORS, GAIN_SETS, MODES

from .cli_common import EXIT, UserError, add_common, note, subparser
from .config import realtime_defaults
from .foxglove_options import add_foxglove_options, checked

__all__ = ["add_commands", "duration_arg", "prepare_run_dir", "rate_arg", "run_summary"]

SUMMARY_SCHEMA = "flexarm.run/1"
MAX_DURATION_S = 1e5
#: Control rates ``--rate`` accepts [Hz]: the ``control_period`` range [1e-5, 1] s.
RATE_RANGE_HZ = (1.0, 1e5)


def duration_arg(text: str) -> float:
    """argparse type: a finite duration in (0, 1e5] s."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(
            f"expected a duration in (0, {MAX_DURATION_S:g}] s, got {text!r}")
    return value


def rate_arg(text: str) -> float:
    """argparse type: a control rate [Hz] in :data:`RATE_RANGE_HZ` (control_period = 1/HZ)."""
    import argparse

    lo, hi = RATE_RANGE_HZ
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and lo <= value <= hi):
        raise argparse.ArgumentTypeError(
            f"expected a control rate in [{lo:g}, {hi:g}] Hz (the control period is 1/HZ), "
            f"got {text!r}")
    return value


def rt_priority_arg(text: str) -> int:
    """argparse type: a SCHED_FIFO priority 0..99 (0 = normal scheduling)."""
    import argparse

    if not (text.strip().isdigit() and 0 <= int(text) <= 99):
        raise argparse.ArgumentTypeError(
            f"expected a SCHED_FIFO priority 0..99 (0 = normal scheduling), got {text!r}")
    return int(text)


def cpu_arg(text: str) -> int:
    """argparse type: a CPU number, or -1 for any CPU."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = -2
    if value < -1:
        raise argparse.ArgumentTypeError(f"expected a CPU number or -1 (any), got {text!r}")
    return value


def prepare_run_dir(out: str, run_dir: str | None, force: bool) -> Path:
    """The folder of a new run: ``run_dir`` exactly, else ``out/<date-time>/`` with
    ``out/latest`` pointing to it. A non-empty existing ``run_dir`` is refused (UserError)
    unless ``force``, which removes it first."""
    if run_dir:
        path = Path(run_dir)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            if not force:
                raise UserError(f"--run-dir {path} exists and is not empty (pass --force to "
                                "replace it, or leave --run-dir out for a fresh folder)")
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        path.mkdir(parents=True, exist_ok=True)
        return path
    base = Path(out)
    if base.exists() and not base.is_dir():
        raise UserError(f"--out {base} exists and is not a folder")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path, n = base / stamp, 1
    while path.exists():
        n += 1
        path = base / f"{stamp}-{n}"
    path.mkdir(parents=True)
    latest = base / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        latest.symlink_to(path.name, target_is_directory=True)
    except OSError:
        pass  # a file system without symlinks: the run folder is printed anyway
    return path


def _plant_stats(samples) -> dict:
    keys = ("steps", "sim_time_s", "rtf", "stale", "future", "resends", "overruns",
            "missed_periods", "watchdog_trips", "on_time", "within_two", "latency_p50_ms",
            "latency_p99_ms", "latency_max_ms")
    plant = samples.meta.get("plant", {})
    out = {}
    for k in keys:
        v = plant.get(k)
        try:
            out[k] = float(v) if v not in (None, "None") else None
        except ValueError:
            out[k] = v
    return out


def check_bag_against_plant(samples, run_dir: Path) -> None:
    """Hold the bag's account of a run to the plant's own (``plant_summary.json``).

    The bag records what a domain carried. If another stack published there (two runs on
    one domain), it holds states this plant never made, and the other plant's diagnostics:
    a clean-clone CI run recorded a "finished" run of 813 states whose plant had stalled at
    step 0. So a bag with more states than the plant's steps + 1, or that says finished
    while the plant says otherwise, is not this run's record: ``samples`` then takes the
    plant's outcome (``failed`` if the plant finished) and a cause that says why.

    Parameters
    ----------
    samples : Samples
        Read from the run's bag; ``outcome``/``cause``/``t_event_s`` are updated in place.
    run_dir : Path
        The run folder; without a readable ``plant_summary.json`` (a plant that was
        killed writes none) nothing is checked.
    """
    try:
        plant = json.loads((Path(run_dir) / "plant_summary.json").read_text())
    except (OSError, ValueError):
        return
    if not isinstance(plant, dict):
        return
    steps, outcome = plant.get("steps"), plant.get("outcome")
    extra = isinstance(steps, int) and len(samples) > steps + 1
    masked = samples.outcome == "finished" and outcome not in (None, "finished")
    if not (extra or masked):
        return
    own = plant.get("cause") or outcome
    samples.cause = (f"{own}; the bag holds {len(samples)} states and says "
                     f"{samples.outcome}, the plant made {steps} steps and says {outcome}: "
                     "another stack published on this run's domain, so the bag is not this "
                     "run's record")
    samples.outcome = outcome if outcome in ("diverged", "stalled") else "failed"
    t_event = plant.get("t_event_s")
    samples.t_event_s = float(t_event) if isinstance(t_event, int | float) else math.nan


def run_summary(samples, config: dict, run_dir: Path, figures: list) -> dict:
    """The ``summary.json`` of a run (schema ``flexarm.run/1``, README)."""
    from .report import metrics, to_jsonable

    m = metrics(samples) if len(samples) else {}
    return to_jsonable({
        "schema": SUMMARY_SCHEMA, "run_dir": str(run_dir), "bag": str(run_dir / "bag"),
        "config": config, "outcome": samples.outcome, "cause": samples.cause,
        "t_event_s": samples.t_event_s, "samples": len(samples), "metrics": m,
        "stack": _plant_stats(samples), "figures": [str(f) for f in figures]})


def _fmt(v, scale=1.0, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}g}"


def format_summary(s: dict) -> str:
    """The human summary of a run (a small table)."""
    c, m, st = s["config"], s["metrics"], s["stack"]
    rate = c.get("rate_hz") or 1000.0
    at = "" if rate == 1000.0 else f" at {rate:g} Hz"
    head = (f"{c['controller'].upper()} ({c['gains']}), {c['mode']}{at}, {c['deployment']}: "
            f"{s['outcome'].upper()}")
    if s["outcome"] != "finished":
        head += f" at t = {s['t_event_s']:.3f} s: {s['cause']}"
    rows = [("RMS tracking error [mrad]", "e{}_rms_rad", 1e3),
            ("peak tracking error [mrad]", "e{}_peak_rad", 1e3),
            ("peak joint deflection [mrad]", "delta{}_peak_rad", 1e3),
            ("peak tip deflection [mm]", "v{}_peak_m", 1e3),
            ("peak torque [N m]", "u{}_peak_Nm", 1.0)]
    lines = [head, ""]
    if s["outcome"] != "finished":
        lines += [f"(the metrics cover only the {s['samples']} samples before the stop: not a "
                  "result to compare)", ""]
    steps = st.get("steps")
    if s["outcome"] == "finished" and steps and s["samples"] < steps + 1:
        lost = int(steps) + 1 - s["samples"]
        lines += [f"(the bag holds {s['samples']} of {int(steps) + 1} states: {lost} were not "
                  "recorded - logs/ says why; the metrics cover the recorded states and may "
                  "miss a peak)", ""]
    lines += [f"| {'metric':30s} | {'joint 1':>9s} | {'joint 2':>9s} |",
             f"|{'-' * 32}|{'-' * 11}|{'-' * 11}|"]
    for label, key, scale in rows:
        lines.append(f"| {label:30s} | {_fmt(m.get(key.format(1)), scale):>9s} | "
                     f"{_fmt(m.get(key.format(2)), scale):>9s} |")
    lines += ["", f"stack: {_fmt(st.get('steps'), digits=6)} steps, rtf {_fmt(st.get('rtf'))}, "
              f"latency p50 {_fmt(st.get('latency_p50_ms'))} ms p99 "
              f"{_fmt(st.get('latency_p99_ms'))} ms, stale {_fmt(st.get('stale'), digits=6)}, "
              f"overruns {_fmt(st.get('overruns'), digits=6)}",
              f"files: {s['run_dir']}/ (summary.json, figures/, bag/, logs/, env.sh)"]
    return "\n".join(lines)


def _plant_params(path, design):
    """The plant's arm of ``--plant-params`` (``design`` without it). A bad file is one
    line (ParamError, exit 2); so is a mode count that differs from the controllers' arm,
    whose state layout they read."""
    from flex_plant_sim.params import load_params

    if not path:
        return design
    plant = load_params(path)
    if plant.modes != design.modes:
        raise UserError(f"--plant-params {path}: modes = {plant.modes}, expected the "
                        f"controllers' {design.modes} (the state layout they read; model "
                        "error goes in payload, k_s, EI, friction)")
    return plant


def cmd_run(a) -> int:
    """Run the stack through the run script, then summarise and plot the recording."""
    from flex_plant_sim.params import load_params

    from . import report, runner
    from .samples import bag_to_samples

    params = load_params(a.params)  # a bad file stops here with one line (exit 2)
    foxglove = checked(a)  # a port in use, a bad host: one line (exit 2)
    plant = _plant_params(a.plant_params, params)
    run_dir = prepare_run_dir(a.out, a.run_dir, a.force)
    config = {"controller": a.controller, "gains": a.gains, "mode": a.mode,
              "deployment": a.deployment, "duration_s": a.duration,
              "params_file": a.params or "", "plant_params_file": a.plant_params or "",
              "executor": a.executor, "rate_hz": a.rate}
    config["rt_priority"], config["cpu"] = realtime_defaults(a.mode, a.deployment,
                                                             a.rt_priority, a.cpu)
    note(a, f"flexarm run: {run_dir}")
    if foxglove is not None:
        note(a, f"flexarm run: Foxglove bridge on ws://{foxglove[1]}:{foxglove[0]} (open "
             "Foxglove on it; layout src/flex_bringup/config/foxglove_layout.json)")
    t0 = time.monotonic()
    try:
        bag = runner.run_experiment(
            a.controller, a.gains, a.mode, a.duration, a.params, run_dir,
            deployment=a.deployment, control_period=1.0 / a.rate, timeout=a.timeout,
            executor=a.executor, rt_priority=a.rt_priority, cpu=a.cpu, progress=not a.quiet,
            foxglove=None if foxglove is None else foxglove[0],
            foxglove_host=None if foxglove is None else foxglove[1],
            plant_params_file=a.plant_params)
    except runner.RunError as exc:
        raise UserError(str(exc), exc.code) from None
    note(a, f"flexarm run: stack done in {time.monotonic() - t0:.1f} s; summarising")
    samples = bag_to_samples(bag, plant)  # tips and energy of the arm that was simulated
    check_bag_against_plant(samples, run_dir)
    samples.to_npz(run_dir / "samples.npz")
    figures = report.plot_figures({a.controller.upper(): samples}, run_dir / "figures")
    env = run_dir / "env.sh"
    if env.is_file():  # "export ROS_DOMAIN_ID=42 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"
        for word in env.read_text().split():
            if word.startswith("ROS_DOMAIN_ID="):
                config["domain_id"] = int(word.split("=", 1)[1])
    summary = run_summary(samples, config, run_dir, figures)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2) if a.json else format_summary(summary))
    if samples.outcome == "diverged":
        return EXIT["diverged"]
    if samples.outcome == "stalled":
        return EXIT["stalled"]
    return EXIT["ok"] if samples.outcome == "finished" else EXIT["failed"]


def add_commands(sub) -> None:
    """Register ``run``."""
    p = subparser(sub, "run", "run the whole ROS 2 stack, record every topic, summarise, "
                  "plot")
    p.add_argument("--controller", choices=["snhc", "sclc"], default="snhc",
                   help="SNHC (NN + H∞) or SCLC (computed torque + LQR)")
    p.add_argument("--gains", choices=GAIN_SETS, default=DEFAULT_GAINS,
                   help="controller parameter set (README: 'paper', 'tuned', 'residual')")
    p.add_argument("--mode", choices=MODES, default="lockstep", help="timing mode")
    p.add_argument("--deployment", choices=DEPLOYMENTS, default="separate",
                   help="process per node, all in one process, or one chained loop")
    p.add_argument("--duration", type=duration_arg, default=6.0, metavar="S",
                   help="sim time of the run [s]")
    p.add_argument("--rate", type=rate_arg, default=1000.0, metavar="HZ",
                   help="control rate [Hz]: the control period is 1/HZ (the rates of "
                        "'flexarm bench': 250, 500, 1000, 5000)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="arm parameter YAML of every node (default: the paper's Table I)")
    p.add_argument("--plant-params", metavar="FILE", default=None,
                   help="the arm the plant simulates, when it differs from the one the "
                        "controllers are designed on (--params): payload, k_s, EI, friction "
                        "(default: the same arm)")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="parent folder: the run goes to DIR/<date-time>/, DIR/latest points "
                        "to it")
    p.add_argument("--run-dir", default=None, metavar="DIR",
                   help="write the run exactly here instead (must be empty unless --force)")
    p.add_argument("--force", action="store_true", help="replace a non-empty --run-dir")
    p.add_argument("--timeout", type=duration_arg, default=None, metavar="S",
                   help="wall-clock limit of the run (default 120 s + 50 s per sim second)")
    p.add_argument("--executor", choices=EXECUTORS, default="events",
                   help="rclpy executor of the nodes")
    p.add_argument("--rt-priority", type=rt_priority_arg, default=None, metavar="N",
                   help="SCHED_FIFO priority 0..99 of the control loop (0 = normal; "
                        "default: 50 for --deployment chained --mode realtime, as "
                        "ros2_control_node's thread, else 0; refused without CAP_SYS_NICE: "
                        "a warning in the log)")
    p.add_argument("--cpu", type=cpu_arg, default=None, metavar="K",
                   help="pin the control loop to CPU K (-1 = any; default: the last CPU "
                        "when the loop gets a SCHED_FIFO priority by default, else any)")
    add_foxglove_options(p, "every topic of the run, live,")
    add_common(p)
    p.set_defaults(func=cmd_run)
