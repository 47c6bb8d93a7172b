"""``flexarm run``: the whole stack, recorded, summarised and plotted."""

from __future__ import annotations

import json
import math
import time

from flex_foxglove.options import add_foxglove_options, checked
from flex_msgs_util.names import DEFAULT_GAINS, DEPLOYMENTS, EXECUTORS, GAIN_SETS, MODES

from .common import UserError, add_common, note, subparser

__all__ = ["add_commands", "cpu_arg", "duration_arg", "rate_arg", "rt_priority_arg"]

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


def fraction_arg(hi: float):
    """argparse type: a fraction in [0, hi]."""
    import argparse

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and 0.0 <= value <= hi):
            raise argparse.ArgumentTypeError(f"expected a fraction in [0, {hi:g}], got "
                                             f"{text!r}")
        return value

    return parse


def theta_arg(text: str) -> list:
    """argparse type: two link angles 'T1,T2' [rad], finite, within ±π."""
    import argparse

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 2 or not all(math.isfinite(v) and abs(v) <= math.pi for v in values):
        raise argparse.ArgumentTypeError(f"expected two link angles T1,T2 in [-pi, pi] rad, "
                                         f"got {text!r}")
    return values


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


def cmd_run(a) -> int:
    """``flexarm run``: :func:`flex_bringup.api.run_stack` with the command's options, then
    the summary on stdout and the exit code of the outcome."""
    from flex_bringup import runner
    from flex_bringup.api import run_stack
    from flex_bringup.runs import exit_code, format_summary

    if a.mode is None:  # an external arm runs on its own clock
        a.mode = "realtime" if a.plant == "external" else "lockstep"
    if a.plant == "external":
        if not a.source:
            raise UserError("--plant external: expected --source NODE, the node that "
                            "publishes joint_states (the arm's driver)")
        if a.mode != "realtime":
            raise UserError("--plant external: the arm runs on its own clock; expected "
                            f"--mode realtime, got {a.mode}")
        if a.deployment != "separate":
            raise UserError("--plant external: expected --deployment separate (the other "
                            f"deployments hold the simulator in their process), got "
                            f"{a.deployment}")
    elif a.source:
        raise UserError("--source: only with --plant external")
    if a.allow_unobservable and not a.sensors:
        raise UserError("--allow-unobservable: only with --sensors FILE")
    if a.stamps == "clock" and a.mode != "realtime":
        raise UserError("--stamps clock (the simulator as a driver): expected --mode "
                        f"realtime, got {a.mode}")
    foxglove = checked(a)  # a port in use, a bad host: one line (exit 2)
    if foxglove is not None:
        note(a, f"flexarm run: Foxglove bridge on ws://{foxglove[1]}:{foxglove[0]} (open "
             "Foxglove on it; layout src/flex_foxglove/config/foxglove_layout.json)")
    t0 = time.monotonic()
    try:
        run = run_stack(
            a.controller, a.gains, a.mode, a.duration, deployment=a.deployment, out=a.out,
            run_dir=a.run_dir, force=a.force, params=a.params, plant_params=a.plant_params,
            control_period=1.0 / a.rate, timeout=a.timeout, executor=a.executor,
            rt_priority=a.rt_priority, cpu=a.cpu, progress=not a.quiet,
            foxglove=None if foxglove is None else foxglove[0],
            foxglove_host=None if foxglove is None else foxglove[1], figures=True,
            on_start=lambda d: note(a, f"flexarm run: {d}"), plant=a.plant,
            source=a.source or "", wait=a.wait, stamps=a.stamps, jitter=a.jitter,
            drop_rate=a.drop_rate, repeat_rate=a.repeat_rate, theta0=a.theta0,
            sensors=a.sensors, allow_unobservable=a.allow_unobservable)
    except runner.RunError as exc:
        raise UserError(str(exc), exc.code) from None
    note(a, f"flexarm run: done in {time.monotonic() - t0:.1f} s")
    print(json.dumps(run.summary, indent=2) if a.json else format_summary(run.summary))
    return exit_code(run.outcome)


def add_commands(sub) -> None:
    """Register ``run``."""
    p = subparser(sub, "run", "run the whole ROS 2 stack, record every topic, summarise, "
                  "plot")
    p.add_argument("--controller", choices=["snhc", "sclc"], default="snhc",
                   help="SNHC (NN + H∞) or SCLC (computed torque + LQR)")
    p.add_argument("--gains", choices=GAIN_SETS, default=DEFAULT_GAINS,
                   help="controller parameter set (docs/PARAMETER_SETS.md)")
    p.add_argument("--mode", choices=MODES, default=None,
                   help="timing mode (default: lockstep; realtime with --plant external)")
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
                        "default in --mode realtime: 50, as ros2_control_node's thread, for "
                        "the chained loop and for every process of the separate stack, "
                        "recorder included; else 0; refused without CAP_SYS_NICE: a warning "
                        "in the log)")
    p.add_argument("--cpu", type=cpu_arg, default=None, metavar="K",
                   help="pin the control loop to CPU K (-1 = any; default: the last CPU "
                        "when the loop gets a SCHED_FIFO priority by default, else any)")
    g = p.add_argument_group("an external arm, and the simulator as a driver "
                             "(docs/HARDWARE.md)")
    g.add_argument("--plant", choices=("sim", "external"), default="sim",
                   help="sim: the simulator; external: the arm of --source (no simulator)")
    g.add_argument("--source", metavar="NODE", default=None,
                   help="--plant external: the node that publishes joint_states and reads "
                        "torque_cmd (the arm's driver)")
    g.add_argument("--wait", type=duration_arg, default=30.0, metavar="S",
                   help="--plant external: seconds to wait for the first state (then exit "
                        "4 naming the node)")
    g.add_argument("--stamps", choices=("sim", "clock"), default="sim",
                   help="the simulator's stamps: sim (k x period) or clock (as a driver: "
                        "its ROS clock, its own timer, the newest command; realtime)")
    g.add_argument("--jitter", type=fraction_arg(0.9), default=0.0, metavar="J",
                   help="--stamps clock: period jitter, each period x (1 + U(-J, J))")
    g.add_argument("--drop-rate", type=fraction_arg(0.5), default=0.0, metavar="P",
                   help="--stamps clock: share of states not published")
    g.add_argument("--repeat-rate", type=fraction_arg(0.5), default=0.0, metavar="P",
                   help="--stamps clock: share of states published twice")
    g.add_argument("--theta0", type=theta_arg, default=None, metavar="T1,T2",
                   help="the simulator's initial link angles [rad] (default 0,0)")
    g = p.add_argument_group("on estimates: what a real arm measures (docs/SENSORS.md)")
    g.add_argument("--sensors", metavar="FILE", default=None,
                   help="a sensor YAML (src/flex_plant_sim/config/sensors_*.yaml): the plant "
                        "(or the --plant external driver) publishes the sensors, the state "
                        "estimator estimates the state the controllers read; the metrics "
                        "stay on the true state, summary.json's 'estimate' rates the "
                        "estimate")
    g.add_argument("--allow-unobservable", action="store_true",
                   help="with --sensors: run even when the sensors cannot see the modes "
                        "the controllers need (encoders only), on the model alone")
    add_foxglove_options(p, "every topic of the run, live,")
    add_common(p)
    p.set_defaults(func=cmd_run)
