"""Run the stack through the run script (``flexarm run``), with progress, and stop it cleanly.

:func:`run_experiment` picks the run's domain (:mod:`flex_bringup.domain`), starts the run
script in a new session (its own process group), follows the run's sim time on ``/clock``
(a small rclpy node in this process) to print progress on stderr, and waits. SIGINT and
SIGTERM to this process are forwarded to the script as SIGTERM, which stops every node and
finalises the bag; if the script does not end within a grace period, or the wall-clock
``timeout`` passes, its whole process group is killed, so no node outlives the call.

Where the script is found (:func:`find_run_script`): ``$FLEXARM_ROOT`` if set, else the
first parent folder of this module holding ``src/flex_bringup/scripts/run_stack.sh`` (the
editable install) or ``lib/flex_bringup/run_stack.sh`` (colcon's install).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["RunError", "find_run_script", "run_experiment"]

#: Seconds the script gets to stop the nodes after SIGTERM before its group is killed.
STOP_GRACE_S = 30.0
_CANDIDATES = (Path("src") / "flex_bringup" / "scripts" / "run_stack.sh",
               Path("lib") / "flex_bringup" / "run_stack.sh")


class RunError(RuntimeError):
    """The run script failed; ``code`` is its exit code, the text names the log folder."""

    def __init__(self, text: str, code: int = 1):
        super().__init__(text)
        self.code = code


def find_run_script() -> Path:
    """Path of the run script (see the module docstring).

    Raises
    ------
    FileNotFoundError
        Neither ``FLEXARM_ROOT`` nor a parent folder of this module holds it.
    """
    roots = ([Path(os.environ["FLEXARM_ROOT"])] if os.environ.get("FLEXARM_ROOT")
             else list(Path(__file__).resolve().parents))
    for root in roots:
        for rel in _CANDIDATES:
            if (root / rel).is_file():
                return root / rel
    raise FileNotFoundError(f"run_stack.sh not found above {Path(__file__).resolve().parent}"
                            "; set FLEXARM_ROOT to the flexarm repository")


def _stderr_fd():
    try:
        return sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # replaced stderr (e.g. captured)
        return 2


def _kill_group(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


class _ClockWatch:
    """Follows ``/clock`` on the run's domain in a thread; ``sim_s`` is the newest sim time."""

    def __init__(self, domain: int):
        self.sim_s = None
        self._stop = threading.Event()
        self._domain = domain
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            import rclpy
            from rclpy.context import Context
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock

            ctx = Context()
            rclpy.init(context=ctx, domain_id=self._domain)
            node = rclpy.create_node("_flexarm_run_monitor", context=ctx)

            def on_clock(msg):
                self.sim_s = msg.clock.sec + msg.clock.nanosec * 1e-9

            node.create_subscription(Clock, "/clock", on_clock, QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE))
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            while not self._stop.is_set():
                ex.spin_once(timeout_sec=0.1)
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
        except Exception:  # noqa: BLE001 - progress is optional; the run goes on without it
            pass

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=3.0)


def _progress_line(sim_s, duration, t0, t_first, period=0.001):
    wall = time.monotonic() - t0
    if sim_s is None or t_first is None:
        return f"run: starting ({wall:5.1f} s)"
    run_wall = max(time.monotonic() - t_first[0], 1e-6)
    rate = (sim_s - t_first[1]) / run_wall  # sim s per wall s
    eta = (duration - sim_s) / rate if rate > 0 else float("inf")
    return (f"run: sim {sim_s:7.3f} / {duration:g} s | {rate / period:7.1f} steps/s at "
            f"{period * 1e3:g} ms | rtf {rate:6.3f} | ETA {eta:5.0f} s")


def run_experiment(controller: str = "snhc", gains: str = DEFAULT_GAINS, mode: str = "lockstep",
                   duration: float = 6.0, params_file=None, out_dir=None, *,
                   deployment: str = "separate", control_period: float | None = None,
                   timeout: float | None = None, executor: str | None = None,
                   rt_priority: int | None = None, cpu: int | None = None,
                   domain: int | None = None,
                   progress: bool = True, record: bool = True, stop_event=None,
                   foxglove: int | None = None, foxglove_host: str | None = None,
                   plant_params_file=None, plant: str = "sim", source: str = "",
                   wait: float | None = None, stamps: str = "sim", jitter: float = 0.0,
                   drop_rate: float = 0.0, repeat_rate: float = 0.0,
                   theta0=None, sensors=None, allow_unobservable: bool = False) -> Path:
    """Run one experiment through the run script; return the bag directory.

    Parameters
    ----------
    controller, gains, mode, deployment, executor
        As the run script's options.
    duration : float
        Sim time [s].
    params_file : path, optional
        Arm parameter YAML (default: ``ArmParams`` defaults).
    plant_params_file : path, optional
        The arm the plant simulates when it differs from ``params_file`` (the one the
        controllers are designed on).
    out_dir : path
        Run folder (bag in ``out_dir/bag``, logs in ``out_dir/logs``, ``env.sh``,
        ``pids.txt``, ``params.yaml``).
    timeout : float, optional
        Wall-clock limit [s] of the run (default the script's: 120 s + 50 s per sim s).
    domain : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID`` if set, else a free one is picked).
    progress : bool
        Print sim time, steps/s, real-time factor and ETA on stderr about once a second.
    stop_event : threading.Event, optional
        Set it to stop the run as a signal would; with it, no signal handlers are installed
        (for a run started from a thread).
    rt_priority, cpu : int, optional
        The control loop's SCHED_FIFO priority (0 = normal) and CPU (-1 = any); None: the
        defaults of :func:`flex_bringup.config.realtime_defaults` (priority 50 on the last
        CPU for the chained deployment in realtime, normal scheduling otherwise).
    foxglove : int, optional
        Start the Foxglove bridge beside the nodes on this port (0 = any free port; None =
        no bridge); ``foxglove_host`` its address (default 127.0.0.1).
    plant : {'sim', 'external'}
        ``external``: no simulator; the arm of the node ``source`` (its driver), waited for
        up to ``wait`` s (default 30). Without ``domain`` or ``ROS_DOMAIN_ID`` the run uses
        domain 0, where a driver started without one publishes.
    stamps, jitter, drop_rate, repeat_rate, theta0
        The simulator in hardware style (``stamps='clock'``) and its misbehaviour, and its
        initial link angles [rad].
    sensors : path, optional
        A sensor YAML: the stack on estimates (the run script's ``--sensors``);
        ``allow_unobservable`` its ``--allow-unobservable``.

    Raises
    ------
    RunError
        The script exited non-zero (``code``: 1 failure, 2 bad argument, 3 diverged,
        4 stalled, 124 timeout).
    KeyboardInterrupt
        After SIGINT/SIGTERM, once the script stopped the nodes (the bag is finalised).
    """
    from .domain import choose_domain, held_domains, held_lock_fd, release_domain

    script = find_run_script()
    out_dir = Path(out_dir).resolve()
    requested = str(domain) if domain is not None else os.environ.get("ROS_DOMAIN_ID")
    if plant == "external" and not requested:
        requested = "0"  # the driver's domain when nobody said otherwise
    chosen = False
    if os.environ.get("FLEXARM_DOMAIN_CHECKED") == "1" and requested:
        dom = int(requested)  # the caller checked (and holds) it already, e.g. the benchmark
    else:
        before = held_domains()
        try:
            dom = choose_domain(requested, allow=(source,) if source else ())
        except (ValueError, OSError) as exc:
            raise RunError(str(exc), 2) from None
        chosen = dom not in before  # a lock the caller holds stays the caller's
    try:
        cmd = ["bash", str(script), "--controller", controller, "--gains", gains, "--mode", mode,
               "--deployment", deployment, "--duration", repr(float(duration)),
               "--out", str(out_dir)]
        if params_file:
            cmd += ["--params", str(Path(params_file).resolve())]
        if plant_params_file:
            cmd += ["--plant-params", str(Path(plant_params_file).resolve())]
        if control_period is not None:
            cmd += ["--control-period", repr(float(control_period))]
        if timeout:
            cmd += ["--timeout", repr(float(timeout))]
        if executor:
            cmd += ["--executor", executor]
        if rt_priority is not None:  # None: the script's auto (config.realtime_defaults)
            cmd += ["--rt-priority", str(int(rt_priority))]
        if cpu is not None:
            cmd += ["--cpu", str(int(cpu))]
        if not record:
            cmd += ["--no-record"]
        if plant != "sim":
            cmd += ["--plant", plant, "--source", str(source)]
            if wait is not None:
                cmd += ["--wait", repr(float(wait))]
        if stamps != "sim":
            cmd += ["--stamps", stamps]
        for flag, value in (("--jitter", jitter), ("--drop-rate", drop_rate),
                            ("--repeat-rate", repeat_rate)):
            if value:
                cmd += [flag, repr(float(value))]
        if theta0 is not None:
            cmd += ["--theta0", ",".join(repr(float(v)) for v in theta0)]
        if sensors:
            cmd += ["--sensors", str(Path(sensors).resolve())]
            if allow_unobservable:
                cmd += ["--allow-unobservable"]
        if foxglove is not None:
            cmd += ["--foxglove", str(int(foxglove))]
            if foxglove_host:
                cmd += ["--foxglove-host", str(foxglove_host)]
        env = dict(os.environ, ROS_DOMAIN_ID=str(dom), FLEXARM_DOMAIN_CHECKED="1")
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        interrupted = []

        def on_signal(signum, _frame):
            interrupted.append(signum)

        previous = ({} if stop_event is not None else
                    {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)})
        watch = _ClockWatch(dom) if progress else None
        lock = held_lock_fd(dom)  # every process of the run inherits the domain's lock
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=_stderr_fd(), env=env,
                                start_new_session=True,
                                pass_fds=() if lock is None else (lock,))
        t0, t_first, last_print = time.monotonic(), None, 0.0
        outer = None if not timeout else float(timeout) + STOP_GRACE_S + 300.0
        tty = sys.stderr.isatty()
        try:
            rc = None
            while rc is None:
                try:
                    rc = proc.wait(timeout=0.25)
                except subprocess.TimeoutExpired:
                    pass
                if interrupted or (stop_event is not None and stop_event.is_set()):
                    proc.send_signal(signal.SIGTERM)
                    try:
                        proc.wait(timeout=STOP_GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                    raise KeyboardInterrupt
                if outer is not None and time.monotonic() - t0 > outer:
                    proc.send_signal(signal.SIGTERM)
                    try:
                        proc.wait(timeout=STOP_GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                    rc = 124
                if watch is not None and time.monotonic() - last_print >= 1.0:
                    if watch.sim_s is not None and t_first is None:
                        t_first = (time.monotonic(), watch.sim_s)
                    line = _progress_line(watch.sim_s, duration, t0, t_first,
                                          control_period or 0.001)
                    sys.stderr.write(("\r" + line.ljust(90)) if tty else line + "\n")
                    sys.stderr.flush()
                    last_print = time.monotonic()
            if watch is not None and tty:
                sys.stderr.write("\n")
        finally:
            if watch is not None:
                watch.stop()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            _kill_group(proc)  # anything left in the script's process group
            for s, handler in previous.items():
                signal.signal(s, handler)
        if rc in (3, 4):
            return out_dir / "bag"  # the run ended early but completely: the caller reports it
        if rc != 0:
            raise RunError(f"run_stack.sh exited with code {rc}; logs in {out_dir / 'logs'}", rc)
        return out_dir / "bag"
    finally:
        if chosen:  # the script's processes inherited the lock: it ends with the last one
            release_domain(dom)
