"""The stack in one process, over topics (the ``composed`` deployment), and its samples.

:func:`build_nodes` creates the five node classes (and optionally the recorder) on one
context with a run's parameters (:func:`flex_bringup.config.run_overrides`), and the state
estimator when the run is on estimates (its ``sensors_file`` is set: the trajectory and the
controllers then read its ``state_estimate`` as their ``joint_states``, remapped per node);
:func:`run_in_process` spins them on one executor until the plant's run ends and returns
the run's :class:`flex_chain.samples.Samples`, assembled from the nodes' histories by
stamp. :func:`main` is the ``composed_stack`` executable: the same five nodes in one
process, configured by ``--ros-args --params-file`` like the separate executables.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time

import numpy as np
import rclpy
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from flex_chain.samples import Samples
from flex_msgs_util.names import ESTIMATOR, NODES, RECORDER, STATE_ESTIMATE_TOPIC
from flex_msgs_util.node import (
    CONFIG_ERRORS,
    EXIT,
    ConfigureFailed,
    init_ros,
    make_executor,
    one_line,
)

from .config import STATE_READERS, node_classes, run_overrides

__all__ = ["build_nodes", "main", "run_in_process", "samples_from_nodes", "settle_recorder"]


#: Node-local ROS arguments of the state readers on estimates.
ESTIMATE_REMAP = ["--ros-args", "-r", f"joint_states:={STATE_ESTIMATE_TOPIC}"]


def _estimator(classes, context, overrides, kw):
    """The state estimator when the run is on estimates, else None.

    Its own ``sensors_file`` decides (from ``overrides``, or from the ``--ros-args`` of the
    process): it is built with ``autostart`` false, kept only with a sensor file, and then
    configured and activated here, as every node of an in-process deployment is.
    """
    values = dict((overrides or {}).get(ESTIMATOR, {}))
    if overrides is not None and ESTIMATOR not in overrides:
        return None
    values["autostart"] = False
    node = classes[ESTIMATOR](context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()], **kw)
    if not node.p("sensors_file"):
        node.destroy_node()
        return None
    try:
        node.trigger_configure()
        if not node.configured:
            raise ConfigureFailed(node.configure_error or "configure failed")
        node.trigger_activate()
    except BaseException:
        node.destroy_node()
        raise
    return node


def build_nodes(context, overrides: dict | None = None, *, keep_history: bool = False,
                chained: bool = False, recorder: bool = False) -> dict:
    """The stack's nodes on ``context``: name -> node (the plant last, so it finds the
    others' endpoints at once). ``overrides``: node -> {parameter: value} (None: the
    process's ``--ros-args`` only). On estimates (the estimator's ``sensors_file``) the
    state estimator comes first, and the trajectory and the controllers read its
    ``state_estimate`` as their ``joint_states`` (:data:`ESTIMATE_REMAP`)."""
    classes = node_classes()
    names = [n for n in NODES[1:]] + ([RECORDER] if recorder else []) + ["plant"]
    nodes = {}
    try:
        kw = {"keep_history": keep_history, "chained": chained}
        estimator = _estimator(classes, context, overrides, kw)
        if estimator is not None:
            nodes[ESTIMATOR] = estimator
        for name in names:
            values = (overrides or {}).get(name, {})
            params = [Parameter(k, value=v) for k, v in values.items()]
            node_kw = {} if name == RECORDER else dict(kw)
            if estimator is not None and name in STATE_READERS:
                node_kw["cli_args"] = ESTIMATE_REMAP
            nodes[name] = classes[name](context=context, parameter_overrides=params,
                                        **node_kw)
        plant = nodes["plant"]
        if bool(plant.p("sensors_file")) != (estimator is not None):
            raise ValueError(
                "sensors_file: the plant's and the state estimator's go together (set both "
                "for a run on estimates, or neither), got plant "
                f"{plant.p('sensors_file')!r}, estimator "
                f"{'' if estimator is None else estimator.p('sensors_file')!r}")
    except Exception:
        for node in nodes.values():
            node.destroy_node()
        raise
    return nodes


def samples_from_nodes(nodes: dict, dt: float, meta: dict | None = None) -> Samples:
    """Join the nodes' histories (``keep_history``) by stamp into :class:`Samples`."""
    plant = nodes["plant"]
    by = {n: {h["stamp"]: h for h in nodes[n].history} for n in NODES[1:]}
    rows = {k: [] for k in ("t", "stamps_ns", "x", "u_applied", "theta_d", "theta_d_dot",
                            "u_bar", "u_f", "u", "e_f", "z_norm", "w_norm", "v_norm",
                            "f_hat")}
    est = nodes.get(ESTIMATOR)
    by_est = {h["stamp"]: h["x_hat"] for h in est.history} if est is not None else None
    if by_est is not None:
        rows["x_hat"] = []
    nan2 = np.full(2, np.nan)
    period_ns = plant.period_ns
    origin = plant.history[0]["stamp"] if plant.history else 0  # the motion's start
    for h in plant.history:
        s = h["stamp"]
        rows["stamps_ns"].append(s)
        k, rest = divmod(s - origin, period_ns)
        rows["t"].append(k * dt if rest == 0 else (s - origin) * 1e-9)
        rows["x"].append(h["x"])
        rows["u_applied"].append(h["u_applied"])
        r, sl = by["trajectory"].get(s), by["slow_controller"].get(s)
        f, u = by["fast_controller"].get(s), by["torque_summer"].get(s)
        rows["theta_d"].append(r["pos"] if r else nan2)
        rows["theta_d_dot"].append(r["vel"] if r else nan2)
        rows["u_bar"].append(sl["u_bar"] if sl else nan2)
        for key in ("e_f", "f_hat"):
            rows[key].append(sl[key] if sl else nan2)
        for key in ("z_norm", "w_norm", "v_norm"):
            rows[key].append(sl[key] if sl else math.nan)
        rows["u_f"].append(f["u_f"] if f else nan2)
        rows["u"].append(u["u"] if u else nan2)
        if by_est is not None:
            rows["x_hat"].append(by_est.get(s, np.full(len(h["x"]), np.nan)))
    loop = plant.loop
    return Samples.from_rows(rows, plant.model.m, model=plant.model,
                             outcome=loop.status if loop.ended else "stopped",
                             cause=loop.cause, t_event_s=loop.t_event_s,
                             meta={**(meta or {}), **loop.summary(time.monotonic_ns())})


def settle_recorder(rec, plant, ex, timeout: float = 2.0) -> bool:
    """Publish the plant's diagnostics once more after its run ended and spin ``ex`` until
    the recorder has recorded them (True) or ``timeout`` [s] passed: a bag's outcome is the
    plant's last diagnostics, and the ones its end published may still be in flight."""
    count = rec.counts.get("/diagnostics", 0)
    plant.publish_diagnostics()
    deadline = time.monotonic() + timeout
    got = False
    while time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.02)
        now = rec.counts.get("/diagnostics", 0)
        if now > count:  # it arrived: take what follows at once, then stop
            got, count = True, now
            deadline = min(deadline, time.monotonic() + 0.05)
    return got


def run_in_process(controller: str = "sclc", gains: str = "tuned", duration: float = 6.0,
                   mode: str = "lockstep", params_file=None, record_dir=None, context=None,
                   *, control_period: float = 0.001, executor: str = "single",
                   timeout: float | None = None, extra: dict | None = None,
                   sensors: str = "", allow_unobservable: bool = False) -> Samples:
    """Run the whole stack in this process (one executor, over topics); return its samples.

    Parameters
    ----------
    controller, gains, mode, duration, params_file, control_period, executor
        As :func:`flex_bringup.config.run_overrides`.
    record_dir : path, optional
        Record every topic into this bag directory (the recorder runs on the same executor).
    context : rclpy.context.Context, optional
        An initialised context (not shut down here); default a private one.
    timeout : float, optional
        Wall-clock limit [s] (default 60 s + 50 ms per step); TimeoutError beyond it.
    extra : dict, optional
        node -> {parameter: value} merged into the run's parameters.
    sensors, allow_unobservable
        On estimates: a sensor YAML (:func:`flex_bringup.config.run_overrides`); the
        samples then carry the estimate in ``x_hat``.

    Returns
    -------
    Samples
        ``meta`` holds the plant loop's summary (steps, rtf, latency, ...) and, with
        ``record_dir``, ``bag``.
    """
    own = context is None
    if own:
        context = rclpy.context.Context()
        rclpy.init(context=context)
    overrides = run_overrides(controller, gains, mode, duration, str(params_file or ""),
                              control_period=control_period, executor=executor,
                              recorder=RECORDER if record_dir else "", bag=str(record_dir or ""),
                              deployment="composed", extra=extra, sensors=str(sensors or ""),
                              allow_unobservable=allow_unobservable)
    n_steps = int(round(duration / control_period))
    timeout = 60.0 + 0.05 * n_steps if timeout is None else timeout
    nodes, ex = {}, None
    try:
        nodes = build_nodes(context, overrides, keep_history=True, recorder=bool(record_dir))
        plant = nodes["plant"]
        ex = make_executor(executor, context)
        for node in nodes.values():
            ex.add_node(node)
        t0 = time.monotonic()
        while not plant.loop.ended:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"run not finished after {timeout:.0f} s (plant at step "
                                   f"{plant.loop.k}, {plant.loop.status})")
        meta = {"deployment": "composed", "controller": controller, "gains": gains}
        if record_dir:
            rec = nodes[RECORDER]
            end = time.monotonic() + 3.0  # let the recorder take the last messages
            want = plant.loop.counts["published"]
            while time.monotonic() < end and rec.counts.get("/torque_cmd", 0) < want:
                ex.spin_once(timeout_sec=0.02)
            settle_recorder(rec, plant, ex)
            meta["bag"] = rec.close()
        return samples_from_nodes(nodes, control_period, meta)
    finally:
        for node in reversed(list(nodes.values())):
            if ex is not None:
                ex.remove_node(node)
            node.destroy_node()
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        if own:
            rclpy.try_shutdown(context=context)


def process_main(name: str, args, body, *, chained: bool = False) -> int:
    """The shared ``main`` of the in-process deployments.

    SIGINT/SIGTERM set a stop event (rclpy's own handlers are off), the five nodes are
    built from ``--ros-args`` and added to one executor, ``body(nodes, ex, stop, cleanup)``
    runs the deployment and returns the exit code; the callables it appends to
    ``cleanup`` run first in the teardown, which always runs. A bad parameter is one
    logged line and exit code 2.
    """
    stop = threading.Event()

    def on_signal(_signum, _frame):
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    nodes, ex, cleanup = {}, None, []
    try:
        try:
            init_ros(args, signal_handler_options=SignalHandlerOptions.NO)  # RosArgsError
            nodes = build_nodes(None, chained=chained)
        except CONFIG_ERRORS as exc:
            rclpy.logging.get_logger(name).error(one_line(exc))
            return EXIT["config"]
        ex = make_executor(nodes["plant"].p("executor"))
        for node in nodes.values():
            ex.add_node(node)
        return body(nodes, ex, stop, cleanup)
    finally:
        for fn in cleanup:
            fn()
        for node in reversed(list(nodes.values())):
            if ex is not None:
                ex.remove_node(node)
            node.destroy_node()
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)


def _composed(nodes, ex, stop, _cleanup) -> int:
    plant = nodes["plant"]
    while not stop.is_set() and rclpy.ok() and not plant.done:
        ex.spin_once(timeout_sec=0.1)
    return int(plant.exit_code)


def main(args=None) -> int:
    """``composed_stack``: the five nodes in one process on one executor, until the plant's
    run ends or SIGINT/SIGTERM; exit code the plant's (0, 3 diverged, 4 stalled; 2 on a bad
    parameter)."""
    return process_main("composed_stack", args, _composed)


if __name__ == "__main__":
    sys.exit(main())
