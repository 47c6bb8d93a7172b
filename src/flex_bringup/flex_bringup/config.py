"""A run's configuration: the per-node parameters of one experiment, in one place.

:func:`run_overrides` turns the run's choices (controller, gains, mode, duration, ...) into
the parameters of each node; the in-process stacks pass them as ``parameter_overrides``, and
the run script writes them as a ``--params-file`` (``python -m flex_bringup.config ...``),
so a run is configured the same way in every deployment. :func:`stack_yaml` is
``config/stack.yaml``: every node's defaults, generated from the node schemas, and
:func:`parameter_tables` the Markdown of docs/interfaces.md.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from flex_msgs_util.names import (
    CONTROLLERS,
    DEFAULT_GAINS,
    DEPLOYMENTS,
    ESTIMATOR,
    EXECUTORS,
    GAIN_SETS,
    MODES,
)
from flex_msgs_util.params import check_choice, markdown_table, yaml_section

#: The lifecycle-managed nodes (flex_msgs_util.managed), in chain order (and the state
#: estimator, on estimates).
MANAGED = ("trajectory", "slow_controller", "fast_controller", "torque_summer")
#: The nodes that read ``joint_states``: on estimates they read ``state_estimate`` under that
#: name (``-r joint_states:=state_estimate``) from the estimator.
STATE_READERS = ("trajectory", "slow_controller", "fast_controller")

__all__ = ["MANAGED", "STATE_READERS", "check_arm_files", "check_sensors",
           "documented_classes", "interfaces_md", "node_classes", "parameter_tables",
           "realtime_defaults", "run_overrides", "stack_yaml", "topic_table",
           "write_params_file"]


def node_classes() -> dict:
    """Node name -> node class, for every node of the stack (imports rclpy)."""
    from flex_estimator.node import StateEstimatorNode
    from flex_fast_hinf.node import FastControllerNode
    from flex_msgs_util.recorder_node import RecorderNode
    from flex_msgs_util.summer_node import TorqueSummerNode
    from flex_plant_sim.node import PlantNode
    from flex_slow_nn.node import SlowControllerNode
    from flex_trajectory.node import TrajectoryNode

    return {"plant": PlantNode, "trajectory": TrajectoryNode,
            "slow_controller": SlowControllerNode, "fast_controller": FastControllerNode,
            "torque_summer": TorqueSummerNode, ESTIMATOR: StateEstimatorNode,
            "recorder": RecorderNode}


def documented_classes() -> dict:
    """:func:`node_classes` and the tools beside the stack (the Foxglove bridge): every node
    of ``config/stack.yaml`` and of the parameter tables."""
    from flex_foxglove.bridge import FoxgloveBridge

    from .lifecycle_manager import LifecycleManager

    return {**node_classes(), "lifecycle_manager": LifecycleManager,
            "foxglove_bridge": FoxgloveBridge}


def run_overrides(controller: str = "snhc", gains: str = DEFAULT_GAINS, mode: str = "lockstep",
                  duration: float = 6.0, params_file: str = "", *,
                  control_period: float = 0.001, executor: str = "events",
                  recorder: str = "", bag: str = "", slow: str = "", fast: str = "",
                  feedback: str = "link", deployment: str = "separate",
                  summary_file: str = "", rt_priority: int | None = None,
                  cpu: int | None = None,
                  foxglove_port: int = -1, foxglove_host: str = "127.0.0.1",
                  plant_params_file: str = "", plant: str = "sim", source: str = "",
                  wait: float = 30.0, stamps: str = "sim", jitter: float = 0.0,
                  drop_rate: float = 0.0, repeat_rate: float = 0.0,
                  theta0=None, sensors: str = "", allow_unobservable: bool = False,
                  extra: dict | None = None) -> dict:
    """The parameters of every node for one run: node name -> {parameter: value}.

    Parameters
    ----------
    controller : {'snhc', 'sclc'}
    gains : {'paper', 'tuned', 'residual'}
    mode : {'lockstep', 'realtime'}
    duration : float
        Sim time [s].
    params_file : str
        Arm parameter YAML ('' = Table I), given to every node that uses the model (the
        arm the controllers are designed on).
    plant_params_file : str
        The arm the plant simulates, when it differs from the one the controllers believe
        in ('' = ``params_file``): model error through the stack.
    control_period : float
        [s].
    executor : {'single', 'events'}
    recorder : str
        Name of the recorder node the plant waits for ('' = none); ``bag`` its output.
    slow, fast : str
        Override the controller's slow / fast part (ablations).
    feedback : {'link', 'rotor'}
    deployment : {'separate', 'composed', 'chained'}
    summary_file : str
        Where the plant writes its run statistics as JSON ('' = nowhere).
    rt_priority, cpu : int or None
        SCHED_FIFO priority and CPU of every node that answers the loop (none runs at a
        lower priority than the loop); the recorder, which answers nothing, gets the next
        CPU when there is more than one, and in the separate deployment the same priority.
        None (default): :func:`realtime_defaults`.
    foxglove_port, foxglove_host : int, str
        The Foxglove bridge's port and address (``foxglove_bridge`` section; port -1 = no
        bridge in this run).
    plant : {'sim', 'external'}
        ``sim``: the simulator; ``external``: the arm of ``source`` (a driver node), the
        stack without the simulator, run by :mod:`flex_bringup.lifecycle_manager`
        (``wait``: seconds for its first state); the summer then saturates u at the arm's
        ``torque_max``.
    stamps, jitter, drop_rate, repeat_rate : str, float
        The simulator's stamps (``clock``: hardware style) and its misbehaviour.
    theta0 : sequence of float, optional
        The simulator's initial link angles [rad] (default [0, 0]).
    sensors : str
        A sensor YAML ('' = none): the stack on estimates. The plant publishes ``sensors``
        (its ``sensors_file``; an external arm's driver publishes them itself), the state
        estimator (the ``state_estimator`` section) reads them and publishes
        ``state_estimate``, which the trajectory and the controllers read as their
        ``joint_states`` (the deployment remaps it: :data:`STATE_READERS`) from
        ``source.joint_states: state_estimator``. ``allow_unobservable`` is the
        estimator's option of that name.
    extra : dict, optional
        node -> {parameter: value} merged last.
    """
    check_choice("controller", controller, tuple(CONTROLLERS))
    check_choice("gains", gains, GAIN_SETS)
    check_choice("mode", mode, MODES)
    check_choice("executor", executor, EXECUTORS)
    check_choice("deployment", deployment, DEPLOYMENTS)
    check_choice("plant", plant, ("sim", "external"))
    if plant == "external":
        if mode != "realtime":
            raise ValueError("--plant external: the arm runs on its own clock; expected "
                             f"--mode realtime, got {mode!r}")
        if deployment != "separate":
            raise ValueError("--plant external: expected --deployment separate (the other "
                             f"deployments hold the simulator in their process), got "
                             f"{deployment!r}")
        if not source:
            raise ValueError("--source: expected the name of the node that publishes "
                             "joint_states (the arm's driver)")
    slow_kind, fast_kind = CONTROLLERS[controller]
    # No node needs /clock: the state stamps are the time base (diagnostics carry the
    # newest answered stamp), so none subscribes to it (messages cut: docs/PERFORMANCE.md).
    common = {"mode": mode, "control_period": float(control_period), "executor": executor,
              "use_sim_time": False}
    arm = {"arm_params_file": str(params_file or "")}
    plant_arm = {"arm_params_file": str(plant_params_file or params_file or "")}
    out = {
        "plant": {**common, **plant_arm, "use_sim_time": False, "duration": float(duration),
                  "recorder_node": recorder, "summary_file": str(summary_file),
                  # the plant sees its own matches; give the other side of each match (and
                  # the controllers' mutual ones) time to complete
                  "start_delay": 0.3 if deployment == "separate" else 0.1},
        "trajectory": dict(common),
        "slow_controller": {**common, **arm, "controller": slow or slow_kind, "gains": gains,
                            "feedback": feedback},
        "fast_controller": {**common, **arm, "controller": fast or fast_kind, "gains": gains},
        "torque_summer": dict(common),
    }
    if stamps != "sim" or jitter or drop_rate or repeat_rate:
        out["plant"].update(stamps=stamps, period_jitter=float(jitter),
                            drop_rate=float(drop_rate), repeat_rate=float(repeat_rate))
    if theta0 is not None:
        out["plant"]["theta0"] = [float(v) for v in theta0]
    managed = MANAGED
    if sensors:
        out["plant"].update(sensors_file=str(sensors), min_state_subscribers=0)
        out[ESTIMATOR] = {**common, **arm, "sensors_file": str(sensors),
                          "allow_unobservable": bool(allow_unobservable)}
        for node in STATE_READERS:
            out[node]["source.joint_states"] = ESTIMATOR
        managed = (*MANAGED, ESTIMATOR)
    if deployment == "separate":  # the run script sequences them (lifecycle manager)
        for node in managed:
            out[node]["autostart"] = False
        out["lifecycle_manager"] = {**common, "manager_mode": "startup"}
        if sensors:
            out["lifecycle_manager"]["node_names"] = list(managed)
    if plant == "external":
        del out["plant"]
        if sensors:  # the driver publishes the sensors; the controllers read the estimate
            out[ESTIMATOR]["source.sensors"] = str(source)
        else:
            for node in STATE_READERS:
                out[node]["source.joint_states"] = str(source)
        # No simulator enforces the actuator's limit: the summer saturates u at the arm's
        # torque_max (its parameter file; the paper's 2 N m), the driver's own limit behind.
        from flex_plant_sim.params import load_params

        limit = load_params(params_file or None).torque_max
        if math.isfinite(limit) and limit > 0:
            out["torque_summer"]["torque_limit"] = float(limit)
        out["lifecycle_manager"].update(manager_mode="external", source=str(source),
                                        wait=float(wait), duration=float(duration),
                                        summary_file=str(summary_file),
                                        recorder_node=str(recorder))
        if sensors:
            out["lifecycle_manager"]["state_topic"] = "sensors"
    rt_priority, cpu = realtime_defaults(mode, deployment, rt_priority, cpu)
    if rt_priority or cpu >= 0:
        for node in ("plant", "trajectory", "slow_controller", "fast_controller",
                     "torque_summer", ESTIMATOR):
            if node in out:
                out[node].update(rt_priority=int(rt_priority), cpu=int(cpu))
    if recorder:
        # The recorder runs on wall time: on sim time its discovery timer would wait for the
        # first /clock, which the plant sends only once the recorder subscribed. Log times
        # in the bag are the messages' own sim-time stamps.
        out[recorder] = {"use_sim_time": False, "output": str(bag)}
        ncpu = os.cpu_count() or 1
        # Its own process only: the chained deployment's recorder shares the loop's process
        # (and, run in-process, the caller's), where its `cpu` would pin every thread.
        if cpu >= 0 and ncpu > 1 and deployment != "chained":
            out[recorder]["cpu"] = (int(cpu) + 1) % ncpu
        if rt_priority and deployment == "separate":
            # The loop's priority: under SCHED_FIFO processes a recorder at normal priority
            # (or one below) gets only what they leave, too little to keep the bag complete
            # when the machine is busy (27 % of the messages at 1 kHz, 95 % at 500 Hz on a
            # loaded host, docs/PERFORMANCE.md).
            out[recorder]["rt_priority"] = int(rt_priority)
    if foxglove_port >= 0:
        # Like the recorder, on wall time: its timers must run before the first /clock.
        out["foxglove_bridge"] = {"use_sim_time": False, "port": int(foxglove_port),
                                  "host": str(foxglove_host)}
    for node, values in (extra or {}).items():
        out.setdefault(node, {}).update(values)
    return out


#: SCHED_FIFO priority the real-time chained loop and separate stack ask for by default:
#: that of ros2_control_node's control thread (its ``thread_priority`` parameter).
REALTIME_PRIORITY = 50


def realtime_defaults(mode: str, deployment: str, rt_priority: int | None = None,
                      cpu: int | None = None) -> tuple[int, int]:
    """The control loop's SCHED_FIFO priority and CPU: as given, or for None the default.

    The chained deployment in real time is one control loop, as ros2_control's
    controller manager, and gets its defaults: SCHED_FIFO priority
    :data:`REALTIME_PRIORITY`, and the last CPU when there is more than one (the
    executor, DDS and recorder threads keep the others; on 2 cores a normal-priority loop
    loses 1-3 % of its periods to them, measured in docs/PERFORMANCE.md). The separate
    deployment in real time gets the same priority in every process of the stack, each
    with all of its threads (the executor and the DDS threads it waits for; the recorder
    too), on any CPU: at 500 Hz on 2 cores that answers 99.5-99.8 % of the states within
    two periods on a quiet machine, against 61-96 % under normal scheduling
    (docs/PERFORMANCE.md). Every other run: 0 (normal scheduling) and -1 (any CPU).
    Refused settings (no CAP_SYS_NICE) are logged as a warning and the run goes on with
    normal scheduling.

    Raises
    ------
    ValueError
        A priority outside 0..99 or a CPU below -1, naming the option.
    """
    realtime = mode == "realtime" and deployment in ("chained", "separate")
    if rt_priority is None:
        rt_priority = REALTIME_PRIORITY if realtime else 0
    if not 0 <= int(rt_priority) <= 99:
        raise ValueError(f"rt_priority: expected 0..99 (0 = normal scheduling), got "
                         f"{rt_priority!r}")
    if cpu is None:
        ncpu = os.cpu_count() or 1
        loop = mode == "realtime" and deployment == "chained"
        cpu = ncpu - 1 if loop and rt_priority and ncpu > 1 else -1
    if int(cpu) < -1:
        raise ValueError(f"cpu: expected a CPU number or -1 (any), got {cpu!r}")
    return int(rt_priority), int(cpu)


def check_arm_files(params_file: str = "", plant_params_file: str = "") -> None:
    """Load the controllers' arm file and the plant's (``--plant-params``); ParamError (a
    ValueError) names the file and field, ValueError says when the plant's mode count
    differs from the controllers' (they read the state in their own layout)."""
    from flex_plant_sim.params import load_params

    design = load_params(params_file or None)
    if plant_params_file:
        plant = load_params(plant_params_file)
        if plant.modes != design.modes:
            raise ValueError(f"--plant-params {plant_params_file}: modes = {plant.modes}, "
                             f"expected the controllers' {design.modes} (the state layout "
                             "they read; model error goes in payload, k_s, EI, friction)")


def check_sensors(sensors: str, params_file: str = "", *, control_period: float = 0.001,
                  allow_unobservable: bool = False):
    """A run's sensor file, checked before any process starts: the file (one line naming
    the field), its rate against ``control_period`` [s] and what it can see of the
    controllers' arm (``params_file``), as the plant and the estimator will check it.

    Returns
    -------
    flex_estimator.core.Observability

    Raises
    ------
    ValueError
        :class:`flex_plant_sim.sensors.SensorError`, or
        :class:`flex_estimator.core.UnobservableError` without ``allow_unobservable``
        (one line: what cannot be seen and why).
    """
    from flex_estimator.core import check_observability
    from flex_plant_sim.interface import load_sensor_file
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.params import load_params
    from flex_plant_sim.sensors import SensorModel

    cfg = load_sensor_file(sensors, control_period)
    model = ArmModel(load_params(params_file or None))
    return check_observability(model, SensorModel(model, cfg, compiled=False),
                               allow_unobservable=allow_unobservable)


def _yaml_scalar(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    return "'" + str(value).replace("'", "''") + "'"


def write_params_file(path, overrides: dict, header: str = "") -> None:
    """Write ``overrides`` (from :func:`run_overrides`) as a ``--params-file``."""
    lines = [f"# {line}" for line in header.splitlines()]
    for node, values in overrides.items():
        lines += [f"/**/{node}:", "  ros__parameters:"]
        lines += [f"    {k}: {_yaml_scalar(v)}" for k, v in values.items()]
    text = "\n".join(lines) + "\n"
    if path in (None, "-"):
        sys.stdout.write(text)
    else:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)


def stack_yaml() -> str:
    """``config/stack.yaml``: every parameter of every node with its default and meaning."""
    head = ("# Defaults of every node of the flexarm stack, GENERATED from the node schemas\n"
            "# (python -m flex_bringup.config --stack-yaml; a test keeps it in sync). The\n"
            "# sections start with '/**/' so they match under any namespace. The run script\n"
            "# passes this file first, then the run's own params.yaml (the later file wins).\n")
    sections = [yaml_section(name, cls.param_specs())
                for name, cls in documented_classes().items()]
    return head + "\n".join(sections) + "\n"


def parameter_tables() -> str:
    """Markdown tables of every node's parameters (docs/interfaces.md)."""
    return "\n\n".join(markdown_table(name, cls.param_specs())
                       for name, cls in documented_classes().items()) + "\n"


def topic_table() -> str:
    """Markdown table of the stack's topics (from :data:`flex_msgs_util.names.TOPICS`)."""
    from flex_msgs_util.names import TOPICS

    rows = ["| topic | type | published by | subscribed by | carries |",
            "|---|---|---|---|---|"]
    for topic, (typ, pub, subs, what) in TOPICS.items():
        name = topic if topic.startswith("/") else f"/{topic}"
        rows.append(f"| `{name}` | `{typ}` | {pub} | {', '.join(subs) or 'recorder'} | "
                    f"{what} |")
    return "\n".join(rows) + "\n"


def interfaces_md() -> str:
    """docs/interfaces.md: the topic table and every node's parameters, generated."""
    return ("# Interfaces of the flexarm stack (GENERATED)\n\n"
            "Generated from `flex_msgs_util.names.TOPICS` and the node schemas by "
            "`python -m flex_bringup.config --docs docs/interfaces.md`; a test keeps it in "
            "sync. Names are the defaults (remappable with `--ros-args`); QoS: "
            "`flex_msgs_util.qos`.\n\n## Topics\n\n" + topic_table()
            + "\n## Parameters\n\nSet with `-p name:=value` or a `--params-file` (layout: "
            "`config/stack.yaml`); read-only ones only at start-up.\n\n"
            + parameter_tables())


def _auto_int(text: str) -> int | None:
    """An integer option that also takes 'auto' (None: :func:`realtime_defaults`)."""
    return None if text == "auto" else int(text)


def main(argv=None) -> int:
    """``python -m flex_bringup.config``: write a run's params file, or the generated docs."""
    ap = argparse.ArgumentParser(prog="python -m flex_bringup.config", description=__doc__)
    ap.add_argument("--controller", default="snhc")
    ap.add_argument("--gains", default=DEFAULT_GAINS)
    ap.add_argument("--mode", default="lockstep")
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--params", default="")
    ap.add_argument("--plant-params", default="", help="the plant's own arm file")
    ap.add_argument("--control-period", type=float, default=0.001)
    ap.add_argument("--executor", default="events")
    ap.add_argument("--deployment", default="separate")
    ap.add_argument("--recorder", default="")
    ap.add_argument("--bag", default="")
    ap.add_argument("--summary-file", default="", help="the plant's statistics (JSON)")
    ap.add_argument("--rt-priority", type=_auto_int, default=None, help="'auto' = default")
    ap.add_argument("--cpu", type=_auto_int, default=None, help="'auto' = default")
    ap.add_argument("--foxglove-port", type=int, default=-1, help="-1 = no bridge")
    ap.add_argument("--foxglove-host", default="127.0.0.1")
    ap.add_argument("--plant", default="sim", help="sim or external")
    ap.add_argument("--source", default="", help="external: the driver node")
    ap.add_argument("--wait", type=float, default=30.0, help="external: s for a first state")
    ap.add_argument("--stamps", default="sim", help="the simulator's stamps: sim or clock")
    ap.add_argument("--jitter", type=float, default=0.0)
    ap.add_argument("--drop-rate", type=float, default=0.0)
    ap.add_argument("--repeat-rate", type=float, default=0.0)
    ap.add_argument("--theta0", default="", help="the simulator's start 'T1,T2' [rad]")
    ap.add_argument("--sensors", default="", help="a sensor YAML: the stack on estimates")
    ap.add_argument("--allow-unobservable", action="store_true",
                    help="the estimator runs on what the sensors can see")
    ap.add_argument("--out", default="-", help="file to write ('-' = stdout)")
    ap.add_argument("--stack-yaml", action="store_true", help="print config/stack.yaml")
    ap.add_argument("--tables", action="store_true", help="print the parameter tables")
    ap.add_argument("--docs", metavar="FILE", help="write docs/interfaces.md to FILE")
    a = ap.parse_args(argv)
    if a.stack_yaml:
        sys.stdout.write(stack_yaml())
        return 0
    if a.tables:
        sys.stdout.write(parameter_tables())
        return 0
    if a.docs:
        with open(a.docs, "w", encoding="utf-8") as fh:
            fh.write(interfaces_md())
        return 0
    try:
        check_arm_files(a.params, a.plant_params)
        if a.sensors:
            check_sensors(a.sensors, a.params, control_period=a.control_period,
                          allow_unobservable=a.allow_unobservable)
        ov = run_overrides(a.controller, a.gains, a.mode, a.duration, a.params,
                           control_period=a.control_period, executor=a.executor,
                           recorder=a.recorder, bag=a.bag, deployment=a.deployment,
                           summary_file=a.summary_file, rt_priority=a.rt_priority,
                           cpu=a.cpu, foxglove_port=a.foxglove_port,
                           foxglove_host=a.foxglove_host, plant_params_file=a.plant_params,
                           plant=a.plant, source=a.source, wait=a.wait, stamps=a.stamps,
                           jitter=a.jitter, drop_rate=a.drop_rate,
                           repeat_rate=a.repeat_rate,
                           theta0=[float(v) for v in a.theta0.split(",")] if a.theta0
                           else None, sensors=a.sensors,
                           allow_unobservable=a.allow_unobservable)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_params_file(a.out, ov, header="generated by flex_bringup.config: this run's "
                      "choices (after config/stack.yaml)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
