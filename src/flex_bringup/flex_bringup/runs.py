"""A run's folder, its summary and the checks of its record (the logic under ``flexarm run``).

:func:`flex_bringup.api.run_stack` and the ``flexarm run`` command both use these: the
folder of a new run (:func:`prepare_run_dir`), the bag held to the plant's own account
(:func:`check_bag_against_plant`), how complete a bag is (:func:`bag_complete`), the
``summary.json`` of a run (:func:`run_summary`, schema :data:`SUMMARY_SCHEMA`), its human
form (:func:`format_summary`) and the exit code of an outcome (:func:`exit_code`).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

__all__ = ["EXIT", "SUMMARY_SCHEMA", "RunInputError", "bag_complete",
           "check_bag_against_plant", "domain_of", "exit_code", "format_summary",
           "plant_params", "prepare_run_dir", "run_summary"]

SUMMARY_SCHEMA = "flexarm.run/1"
#: Exit codes of flexarm, the run script and the plant (docs/RUNNING.md, "Exit codes").
EXIT = {"ok": 0, "failed": 1, "usage": 2, "diverged": 3, "stalled": 4, "timeout": 124,
        "interrupted": 130}


class RunInputError(ValueError):
    """Bad input to a run (a folder, a file): one line naming it; ``code`` the exit code."""

    def __init__(self, text: str, code: int = 2):
        super().__init__(text)
        self.code = code


def prepare_run_dir(out, run_dir=None, force: bool = False) -> Path:
    """The folder of a new run: ``run_dir`` exactly, else ``out/<date-time>/`` with
    ``out/latest`` pointing to it.

    Raises
    ------
    RunInputError
        ``run_dir`` exists and is not empty (and not ``force``, which removes it first), or
        ``out`` is not a folder.
    """
    if run_dir:
        path = Path(run_dir)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            if not force:
                raise RunInputError(f"--run-dir {path} exists and is not empty (pass --force "
                                    "to replace it, or leave --run-dir out for a fresh folder)")
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        path.mkdir(parents=True, exist_ok=True)
        return path
    base = Path(out)
    if base.exists() and not base.is_dir():
        raise RunInputError(f"--out {base} exists and is not a folder")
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


def plant_params(path, design):
    """The arm the plant simulates: ``path`` (a YAML file), else ``design``.

    Raises
    ------
    flex_plant_sim.params.ParamError
        A bad file (the message names the field).
    RunInputError
        Its mode count differs from the controllers' arm, whose state layout they read.
    """
    from flex_plant_sim.params import load_params

    if not path:
        return design
    plant = load_params(str(path))
    if plant.modes != design.modes:
        raise RunInputError(f"--plant-params {path}: modes = {plant.modes}, expected the "
                            f"controllers' {design.modes} (the state layout they read; model "
                            "error goes in payload, k_s, EI, friction)")
    return plant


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


def check_bag_against_plant(samples, run_dir) -> None:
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
    run_dir : path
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
    # The simulator counts every state it made; the lifecycle manager of an external arm's
    # run counts the ones it saw (a loaded machine drops some): a lower bound only.
    extra = (isinstance(steps, int) and len(samples) > steps + 1
             and plant.get("mode") != "external")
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


def bag_complete(bag_dir, steps: int) -> float:
    """States in a bag (distinct ``/joint_states`` stamps) per state of the run (steps + 1);
    0.0 for a bag that cannot be read."""
    from flex_msgs_util.bag import BagReader, header_stamp_ns

    try:
        reader = BagReader(bag_dir)
        if "/joint_states" not in {t.name for t in reader.topics()}:
            return 0.0
        stamps = {header_stamp_ns(m.data) for m in reader.messages("/joint_states")}
    except Exception:  # noqa: BLE001 - an unreadable bag holds nothing
        return 0.0
    return len(stamps - {None}) / (int(steps) + 1)


def domain_of(run_dir) -> int | None:
    """The ROS domain a run used (from its ``env.sh``), None if it wrote none."""
    env = Path(run_dir) / "env.sh"
    if env.is_file():  # "export ROS_DOMAIN_ID=42 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"
        for word in env.read_text().split():
            if word.startswith("ROS_DOMAIN_ID="):
                return int(word.split("=", 1)[1])
    return None


def _number(text):
    """A diagnostics value as a number (None when absent or not a number)."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def run_summary(samples, config: dict, run_dir, figures: list) -> dict:
    """The ``summary.json`` of a run (schema :data:`SUMMARY_SCHEMA`, docs/RUNNING.md).

    ``metrics`` are taken on the true state (``x``: the plant's ``joint_states``), also on
    estimates; there ``estimate`` says how well the estimate the controllers read followed
    it (:func:`flex_analysis.metrics.estimate_metrics`) and what the estimator said of
    itself in its last diagnostics (``observability``: ``ok`` or what it could not see,
    ``residual_rms``, ``gaps``, ...); absent without estimates.
    """
    from flex_analysis.compare import metrics, to_jsonable
    from flex_analysis.metrics import estimate_metrics

    run_dir = Path(run_dir)
    m = metrics(samples) if len(samples) else {}
    extra = {}
    est = estimate_metrics(samples) if len(samples) else {}
    diag = samples.meta.get("estimator")
    if diag:  # what the estimator said of itself (recorded in its last diagnostics)
        est = {**est, "observability": diag.get("observability", ""),
               **{k: _number(diag.get(k)) for k in ("residual_rms", "residual_max", "gaps",
                                                    "intervals_out_of_band", "restarts")}}
    if est:
        extra["estimate"] = est
    if samples.meta.get("x_is_estimate"):
        extra["metrics_on"] = "estimate (no true state recorded)"
    return to_jsonable({
        "schema": SUMMARY_SCHEMA, "run_dir": str(run_dir), "bag": str(run_dir / "bag"),
        "config": config, "outcome": samples.outcome, "cause": samples.cause,
        "t_event_s": samples.t_event_s, "samples": len(samples), "metrics": m,
        "stack": _plant_stats(samples), "figures": [str(f) for f in figures],
        "undecodable": samples.meta.get("undecodable", {}),
        "undecodable_count": sum(samples.meta.get("undecodable", {}).values()), **extra})


def exit_code(outcome: str) -> int:
    """The exit code of a run's outcome (0 finished, 3 diverged, 4 stalled, 1 else)."""
    return {"finished": EXIT["ok"], "diverged": EXIT["diverged"],
            "stalled": EXIT["stalled"]}.get(outcome, EXIT["failed"])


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
