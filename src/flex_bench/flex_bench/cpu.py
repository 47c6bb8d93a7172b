"""CPU of the transport and of the separate stack, measured (part of ``flexarm bench``).

Two measurements, both on the running machine (nothing here is a bound or a pass/fail):

* :func:`bench_transport_floor` -- the CPU a message costs between two rclpy processes
  (EventsExecutor, Fast DDS, the stack's control QoS, a 10-joint ``sensor_msgs/JointState``
  at ``rate_hz``), typed and as serialized bytes: ``publish_us`` is the CPU time of the
  publishing thread per ``publish`` call (``time.thread_time_ns`` around the call),
  ``receive_us`` the CPU time of the whole receiving process per message received
  (``time.process_time_ns`` over windows of messages: the executor's wake-ups, the DDS
  threads and the callback). p50 over the messages (publish) and the windows (receive).
* :func:`bench_separate_cpu` -- a real-time run of the separate deployment through the run
  script, with the CPU time of every stack process (``/proc/<pid>/stat`` utime + stime of
  the recorder and the five nodes, children included) over the run (from the plant's
  first answer to state 0 to its exit, see :class:`ProcessCpu`) divided by its steps
  (``cpu_per_period_ms``), beside the floor of the run's actual message pattern
  (``floor_ms`` = publishes per period x raw publish floor + receives per period x raw
  receive floor; the pattern is read from the bag's per-topic counts and the graph's
  subscriber counts, recorder included, see :func:`message_pattern`). The floor is
  measured right before the run: on a machine shared with other work it moves by up to 2x
  within minutes. Beside it ``floor_at_rate_ms``: the same pattern at a floor measured at
  the run's own rate. A message costs more the longer its process slept before it (the
  caches are cold after a sleep on a shared machine: measured 2-3x more at 250 Hz than at
  1 kHz, docs/PERFORMANCE.md, "Where the separate
  deployment's CPU goes"), so the 1 kHz floor understates a 250 Hz run.
  Per process: ``cpu_per_period_ms_by_process`` and ``cpu_ms_per_s_by_process`` (CPU per
  wall second of the window), with ``steps_per_s`` (steps per wall second).
* :func:`fit_cpu` -- a part per period and a per-second constant per process, fitted to
  the runs at two (or more) rates: ``cpu_ms_per_s = per_period_ms * steps_per_s +
  constant_ms_per_s``. A timer, a polling loop or protocol traffic that runs by the second
  shows as a constant; so does a per-message cost that falls with the rate (cold caches),
  which is why the constant is read beside the floor at the run's rate.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["FLOOR_JOINTS", "PROCESSES", "REALTIME_START", "GraphProbe", "ProcessCpu",
           "bench_separate_cpu", "bench_transport_floor", "cpu_leaf", "fit_cpu", "floor_ms",
           "message_pattern", "pattern_by_process", "proc_cpu_s"]

#: The plant's log line of a real-time run's first answer to state 0 (its clock starts).
REALTIME_START = "the real-time clock starts"
#: The processes of the separate deployment, as the run script names them in pids.txt.
PROCESSES = ("plant", "trajectory", "slow_controller", "fast_controller", "torque_summer",
             "recorder")

#: Joints of the floor's JointState (as the design note's measurement).
FLOOR_JOINTS = 10
#: Messages per receive window (the receive figure is the p50 over windows).
RECEIVE_WINDOW = 100
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

_RECEIVER = r"""
import json, os, sys, time
import rclpy
from flex_msgs_util.node import make_executor
from flex_msgs_util.qos import control_qos
from sensor_msgs.msg import JointState
n, window = int(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node("bench_floor_rx")
marks = {"typed": [], "raw": []}
for kind in marks:
    node.create_subscription(JointState, f"bench_floor_{kind}", lambda _m, m=marks[kind]:
                             m.append(time.process_time_ns()), control_qos(),
                             raw=kind == "raw")
ex = make_executor("events")
ex.add_node(node)
print("ready", flush=True)
count, idle = 0, time.monotonic()
while rclpy.ok() and min(len(m) for m in marks.values()) < n:
    ex.spin_once(timeout_sec=0.1)
    total = sum(len(m) for m in marks.values())
    if total != count:
        count, idle = total, time.monotonic()
    elif time.monotonic() - idle > 3.0 and count:
        break
out = {kind: [(m[i + window] - m[i]) / window / 1e3 for i in range(0, len(m) - window, window)]
       for kind, m in marks.items()}
print(json.dumps(out), flush=True)
os._exit(0)  # the figures are out; no need to wait for the DDS teardown
"""


def _floor_message(joints: int):
    from flex_msgs_util.msgs import pack_joint_state
    from flex_msgs_util.names import state_joint_names

    names = state_joint_names((joints - 4) // 2)
    rng = np.random.default_rng(0)
    return pack_joint_state(names, *rng.normal(size=(3, len(names))), stamp_ns=0)


def bench_transport_floor(n: int = 2000, rate_hz: float = 1000.0,
                          joints: int = FLOOR_JOINTS) -> dict:
    """CPU per message of the transport, typed and raw (see the module docstring).

    One receiver process subscribes to a typed and a raw topic; this process publishes
    ``n`` messages (plus a window that warms the path up) on the typed one, then on the raw
    one, so each figure is taken while only its kind flows.

    Parameters
    ----------
    n : int
        Messages per measurement.
    rate_hz : float
        Publish rate [Hz].
    joints : int
        Joints of the JointState (position, velocity and effort each).

    Returns
    -------
    dict
        ``{"publish_us": {"typed", "raw"}, "receive_us": {"typed", "raw"}}``, p50 [µs].
    """
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    from flex_msgs_util.bag.cdr import serialize
    from flex_msgs_util.qos import control_qos

    n = int(n)
    window = max(10, min(RECEIVE_WINDOW, n // 5))
    rx = subprocess.Popen([sys.executable, "-c", _RECEIVER, str(n), str(window)],
                          stdout=subprocess.PIPE, text=True)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_floor_tx", context=ctx)
    msg = _floor_message(int(joints))
    payloads = {"typed": msg, "raw": serialize(msg)}
    pubs = {k: node.create_publisher(JointState, f"bench_floor_{k}", control_qos())
            for k in payloads}
    cpu = {}
    try:
        if rx.stdout.readline().strip() != "ready":
            raise RuntimeError("bench: the floor receiver did not start")
        end = time.monotonic() + 30.0
        while min(p.get_subscription_count() for p in pubs.values()) < 1:
            if time.monotonic() > end:
                raise RuntimeError("bench: the floor receiver was not discovered in 30 s")
            time.sleep(0.02)
        time.sleep(0.2)  # both sides of the match
        period = 1.0 / float(rate_hz)
        for kind, payload in payloads.items():
            pub, cpu[kind] = pubs[kind], []
            deadline = time.monotonic()
            for _ in range(n + window):  # the receiver needs n of each
                deadline += period
                wait = deadline - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                t0 = time.thread_time_ns()
                pub.publish(payload)
                cpu[kind].append(time.thread_time_ns() - t0)
            time.sleep(0.05)
        out, _ = rx.communicate(timeout=30.0)
        got = json.loads(out.strip().splitlines()[-1])
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    res = {"publish_us": {}, "receive_us": {}}
    for kind in payloads:
        res["publish_us"][kind] = float(np.percentile(np.asarray(cpu[kind][window:]) * 1e-3,
                                                      50))
        per = got[kind]
        res["receive_us"][kind] = float(np.percentile(per, 50)) if per else math.nan
    return res


# --------------------------------------------------------------------------- process CPU


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime [s] of a process (all its threads), None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime (fields 14, 15)


def _read_pids(path: Path) -> dict[str, int]:
    out = {}
    try:
        for line in path.read_text().splitlines():
            pid, name = line.split(maxsplit=1)
            if name != "process-group":
                out[name] = int(pid)
    except (OSError, ValueError):
        pass
    return out


class ProcessCpu:
    """Samples the CPU time of a run's stack processes in a thread.

    The processes come from the run folder's ``pids.txt`` (the run script's), the start
    from a line of the plant's log (``marker``: ``started`` by default; in real time
    :data:`REALTIME_START`, the first answer to state 0), the end from the plant process's
    exit: the window holds the whole run of the plant loop and none of the start-up (numba
    loads, gain schedule, discovery; in real time also the 0.4-1.4 s of resending state 0
    until every node has answered once, which the plant's rtf leaves out too). Each
    process's CPU over the window is its last sample minus its first; the plant's last
    sample is at most :attr:`PERIOD_S` before its exit.

    Parameters
    ----------
    run_dir : path
        The run folder (``pids.txt``, ``logs/plant.log``).
    main : str
        The name in ``pids.txt`` of the process holding the plant loop.
    marker : str
        The text of the plant's log line that starts the window.
    """

    PERIOD_S = 0.02

    def __init__(self, run_dir, main: str = "plant", marker: str = "[plant]: started"):
        self.run_dir = Path(run_dir)
        self.main = main
        self.marker = marker
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.window_s = math.nan
        self.on_start = None  # called once the run started (in the sampling thread)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> ProcessCpu:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _started(self) -> bool:
        try:
            text = (self.run_dir / "logs" / f"{self.main}.log").read_text(errors="replace")
        except OSError:
            return False
        return self.marker in text

    def _sample(self, pids) -> dict[str, float]:
        out = {}
        for name, pid in pids.items():
            total = proc_cpu_s(pid)
            if total is None:
                continue
            out[name] = total + sum(proc_cpu_s(c) or 0.0 for c in _children(pid))
        return out

    def _run(self):
        while not self._stop.is_set() and not self._started():
            time.sleep(self.PERIOD_S)
        if self._stop.is_set():
            return
        pids = _read_pids(self.run_dir / "pids.txt")
        t0 = time.monotonic()
        self.first = self._sample(pids)
        self.last = dict(self.first)
        if self.on_start is not None:
            self.on_start()
        while not self._stop.is_set():
            now = self._sample(pids)
            self.last.update(now)
            if self.main not in now:  # the plant's process ended: the run is over
                break
            time.sleep(self.PERIOD_S)
        self.window_s = time.monotonic() - t0

    def cpu_s(self) -> dict[str, float]:
        """CPU time [s] of each process over the window."""
        return {n: self.last[n] - self.first[n] for n in self.first if n in self.last}


# --------------------------------------------------------------------------- pattern


class GraphProbe:
    """Counts the subscriptions per topic of a domain's ROS graph, in a thread.

    The probe node joins the domain at :meth:`start` (before the stack, so discovery is
    complete when it matters) and, while :meth:`watch` is on, takes a snapshot every
    :attr:`PERIOD_S`; :attr:`subscribers` is the largest count seen per topic (this probe
    excluded), :attr:`subscriber_nodes` and :attr:`publisher_nodes` the node names seen
    per topic. It subscribes to nothing, so it adds no message to the run.
    """

    PERIOD_S = 0.5

    def __init__(self, domain: int):
        self.domain = int(domain)
        self.subscribers: dict[str, int] = {}
        self.subscriber_nodes: dict[str, set] = {}
        self.publisher_nodes: dict[str, set] = {}
        self.error = ""
        self.watching = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> GraphProbe:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self):
        try:
            import rclpy
            from rclpy.context import Context

            ctx = Context()
            rclpy.init(context=ctx, domain_id=self.domain)
            node = rclpy.create_node("_flexarm_bench_graph", context=ctx)
        except Exception as exc:  # noqa: BLE001 - reported by the caller
            self.error = str(exc)
            return
        try:
            while not self._stop.wait(self.PERIOD_S):
                if not self.watching.is_set():
                    continue
                for topic, _types in node.get_topic_names_and_types():
                    subs = [i.node_name for i in node.get_subscriptions_info_by_topic(topic)
                            if i.node_name != node.get_name()]
                    self.subscribers[topic] = max(len(subs), self.subscribers.get(topic, 0))
                    self.subscriber_nodes.setdefault(topic, set()).update(subs)
                    self.publisher_nodes.setdefault(topic, set()).update(
                        i.node_name for i in node.get_publishers_info_by_topic(topic))
        except Exception as exc:  # noqa: BLE001 - reported by the caller
            self.error = str(exc)
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)


def message_pattern(topic_counts: dict, subscribers: dict, steps: int) -> dict:
    """Messages per control period of a run: publishes and receives.

    Parameters
    ----------
    topic_counts : dict
        Topic -> messages published over the run (e.g. a bag's per-topic counts).
    subscribers : dict
        Topic -> subscriptions in the graph (each one receives every message).
    steps : int
        Control periods of the run.

    Returns
    -------
    dict
        ``publishes`` and ``receives`` per period, and ``per_topic``: topic ->
        ``[publishes, subscribers]``.
    """
    if steps <= 0:
        raise ValueError(f"steps must be > 0, got {steps}")
    pubs = recv = 0.0
    per = {}
    for topic, count in sorted(topic_counts.items()):
        n_sub = int(subscribers.get(topic, 0))
        pubs += count / steps
        recv += count * n_sub / steps
        per[topic] = [count / steps, n_sub]
    return {"publishes": pubs, "receives": recv, "per_topic": per}


def pattern_by_process(topic_counts: dict, publishers: dict, subscribers: dict,
                       steps: int, processes=PROCESSES) -> dict:
    """Messages per control period of each process: what it publishes and receives.

    In the separate deployment a process holds one node of the same name, so a topic's
    messages count as publishes of its publisher nodes and as receives of its subscriber
    nodes.

    Parameters
    ----------
    topic_counts : dict
        Topic -> messages published over the run (the bag's counts).
    publishers, subscribers : dict
        Topic -> node names publishing / subscribing it (:class:`GraphProbe`).
    steps : int
        Control periods of the run.
    processes : sequence of str
        The names to report (each gets a row, zeros if it has no topic).

    Returns
    -------
    dict
        name -> ``{"publishes", "receives"}`` per period.
    """
    if steps <= 0:
        raise ValueError(f"steps must be > 0, got {steps}")
    out = {n: {"publishes": 0.0, "receives": 0.0} for n in processes}
    for topic, count in topic_counts.items():
        for name in publishers.get(topic, ()):
            if name in out:
                out[name]["publishes"] += count / steps
        for name in subscribers.get(topic, ()):
            if name in out:
                out[name]["receives"] += count / steps
    return out


def floor_ms(pattern: dict, floor: dict) -> float:
    """The floor of a message pattern [ms per period]: publishes x raw publish floor +
    receives x raw receive floor (``floor`` as :func:`bench_transport_floor` returns)."""
    return (pattern["publishes"] * floor["publish_us"]["raw"]
            + pattern["receives"] * floor["receive_us"]["raw"]) * 1e-3


def _bag_topic_counts(bag_dir: Path) -> dict:
    from flex_msgs_util.bag import BagReader

    with BagReader(bag_dir) as reader:
        return {t.name: int(t.count) for t in reader.topics()}


def bench_separate_cpu(rate_hz: float, duration: float, workdir, floor: dict | None = None,
                       *, controller: str = "snhc", record: bool = True,
                       mode: str = "realtime", floor_n: int = 1000,
                       floor_at_rate: dict | bool | None = None,
                       rt_priority: int | None = None) -> dict:
    """A real-time run of the separate deployment with its CPU per period and its floor.

    Parameters
    ----------
    rate_hz : float
        Control rate [Hz] (the control period is its inverse).
    duration : float
        Sim time [s].
    workdir : path
        The run folder goes below it.
    floor : dict, optional
        :func:`bench_transport_floor`'s result. Without it a floor is measured right before
        the run (``floor_n`` messages each): on a shared machine the floor moves by up to
        2x within minutes, so the bound is best taken next to the run it bounds.
    floor_n : int
        Messages of that adjacent floor measurement.
    floor_at_rate : dict or bool, optional
        The floor at the run's rate (:func:`bench_transport_floor` with ``rate_hz``):
        given, or True to measure it right before the run (``floor_n`` messages each);
        None or False: ``floor_at_rate_ms`` is NaN.
    controller : {'snhc', 'sclc'}
    record : bool
        Recorder on (its process counts like every other).
    mode : {'realtime', 'lockstep'}
        Lockstep answers every state (the full message pattern, no overload): the CPU of
        the glue around the transport, without the effects of a saturated machine.
    rt_priority : int, optional
        ``--rt-priority`` of the run: None the run's default (SCHED_FIFO 50 on every
        thread of every stack process in real time), 0 normal scheduling (to compare).

    Returns
    -------
    dict
        The plant's run statistics (``plant_summary.json``) plus ``cpu_per_period_ms``,
        ``cpu_ms_per_process`` (per period; ``cpu_per_period_ms_by_process`` is the same
        with every name of :data:`PROCESSES`), ``cpu_ms_per_s_by_process`` (CPU per wall
        second of the window), ``steps_per_s``, ``floor_ms``, ``floor`` (the transport
        floor it was computed with), ``floor_at_rate_ms`` and ``floor_at_rate``,
        ``messages_per_period`` (``publishes``, ``receives``), and per process
        ``messages_per_period_by_process`` and ``floor_at_rate_ms_by_process``; ``error``
        if the run failed.
    """
    from flex_bringup.domain import choose_domain
    from flex_bringup.runner import RunError, run_experiment

    if floor is None:
        floor = bench_transport_floor(floor_n)
    if floor_at_rate is True:
        floor_at_rate = bench_transport_floor(floor_n, rate_hz=rate_hz)
    out = Path(tempfile.mkdtemp(prefix=f"separate-{mode}-{int(rate_hz)}-", dir=workdir))
    domain = int(os.environ.get("ROS_DOMAIN_ID") or choose_domain(None))
    cpu = ProcessCpu(out, marker=REALTIME_START if mode == "realtime" else "[plant]: started")
    graph = GraphProbe(domain).start()
    cpu.on_start = graph.watching.set
    cpu.start()
    try:
        run_experiment(controller, DEFAULT_GAINS, mode, duration, None, out,
                       deployment="separate", control_period=1.0 / rate_hz, progress=False,
                       record=record, timeout=120 + 60 * duration, domain=domain,
                       rt_priority=rt_priority)
    except RunError as exc:
        return {"error": str(exc)}
    finally:
        cpu.stop()
        graph.stop()
    summary = out / "plant_summary.json"
    if not summary.is_file():
        return {"error": f"no {summary}"}
    s = json.loads(summary.read_text())
    steps = int(s.get("steps") or 0)
    if record:
        from flex_bringup.runs import bag_complete

        s["bag_complete"] = bag_complete(out / "bag", steps)
    per_proc = cpu.cpu_s()
    if steps <= 0 or not per_proc:
        return {**s, "error": "no steps or no CPU samples"}
    s["cpu_per_period_ms"] = sum(per_proc.values()) / steps * 1e3
    s["cpu_ms_per_process"] = {n: v / steps * 1e3 for n, v in sorted(per_proc.items())}
    s["cpu_window_s"] = cpu.window_s
    window = cpu.window_s if cpu.window_s > 0 else math.nan
    s["steps_per_s"] = steps / window
    s["cpu_per_period_ms_by_process"] = {n: per_proc[n] / steps * 1e3 if n in per_proc
                                         else math.nan for n in PROCESSES}
    s["cpu_ms_per_s_by_process"] = {n: per_proc[n] / window * 1e3 if n in per_proc
                                    else math.nan for n in PROCESSES}
    s["floor_ms"] = math.nan
    s["floor"] = floor
    s["floor_at_rate_ms"] = math.nan
    s["floor_at_rate"] = floor_at_rate or None
    if record and graph.subscribers:
        counts = _bag_topic_counts(out / "bag")
        pattern = message_pattern(counts, graph.subscribers, steps)
        s["messages_per_period"] = {"publishes": pattern["publishes"],
                                    "receives": pattern["receives"]}
        s["message_pattern"] = pattern["per_topic"]
        s["floor_ms"] = floor_ms(pattern, floor)
        by_proc = pattern_by_process(counts, graph.publisher_nodes, graph.subscriber_nodes,
                                     steps)
        s["messages_per_period_by_process"] = by_proc
        if floor_at_rate:
            s["floor_at_rate_ms"] = floor_ms(pattern, floor_at_rate)
            s["floor_at_rate_ms_by_process"] = {n: floor_ms(p, floor_at_rate)
                                                for n, p in by_proc.items()}
    elif record:
        s["error"] = f"no graph snapshot {graph.error}".strip()
    return s


def cpu_leaf(s: dict) -> dict:
    """The bench keys of :func:`bench_separate_cpu`'s result (NaN when missing):
    ``cpu_per_period_ms``, ``floor_ms``, ``floor_at_rate_ms``,
    ``messages_per_period.{publishes, receives}``, ``steps_per_s`` and, for every name of
    :data:`PROCESSES`, ``cpu_per_period_ms_by_process.<name>``,
    ``cpu_ms_per_s_by_process.<name>`` and ``floor_at_rate_ms_by_process.<name>`` (the
    process's own publishes and receives at the floor of the run's rate)."""
    nan = math.nan
    msgs = s.get("messages_per_period") or {}

    def by_process(key):
        given = s.get(key) or {}
        return {n: float(given.get(n, nan)) for n in PROCESSES}

    return {"cpu_per_period_ms": float(s.get("cpu_per_period_ms", nan)),
            "floor_ms": float(s.get("floor_ms", nan)),
            "floor_at_rate_ms": float(s.get("floor_at_rate_ms", nan)),
            "messages_per_period": {"publishes": float(msgs.get("publishes", nan)),
                                    "receives": float(msgs.get("receives", nan))},
            "steps_per_s": float(s.get("steps_per_s", nan)),
            "cpu_per_period_ms_by_process": by_process("cpu_per_period_ms_by_process"),
            "cpu_ms_per_s_by_process": by_process("cpu_ms_per_s_by_process"),
            "floor_at_rate_ms_by_process": by_process("floor_at_rate_ms_by_process")}


def fit_cpu(points) -> dict:
    """A part per period and a per-second constant per process, fitted to runs at several
    rates: ``cpu_ms_per_s = per_period_ms * steps_per_s + constant_ms_per_s``.

    Parameters
    ----------
    points : sequence of dict
        One per run (or per rate: medians), each with ``steps_per_s`` [1/s] and
        ``cpu_ms_per_s_by_process`` (name -> CPU [ms] per wall second), as
        :func:`cpu_leaf` gives them. Runs with a NaN for a process are left out of that
        process's fit.

    Returns
    -------
    dict
        name -> ``{"per_period_ms", "constant_ms_per_s"}`` (least squares over the points,
        ``numpy.polyfit`` of degree 1; through both points when there are two), for every
        process of the points plus ``"total"`` (their sum); NaN for a process with fewer
        than two distinct step rates.
    """
    pts = list(points)
    names = []
    for p in pts:
        for n in p.get("cpu_ms_per_s_by_process") or {}:
            if n not in names:
                names.append(n)
    out = {}
    for name in [*names, "total"]:
        xs, ys = [], []
        for p in pts:
            x = float(p.get("steps_per_s", math.nan))
            cpu = p.get("cpu_ms_per_s_by_process") or {}
            y = (float(sum(cpu[n] for n in names if n in cpu)) if name == "total"
                 else float(cpu.get(name, math.nan)))
            if name == "total" and any(math.isnan(float(cpu.get(n, math.nan)))
                                       for n in names):
                y = math.nan
            if math.isfinite(x) and math.isfinite(y):
                xs.append(x)
                ys.append(y)
        if len(set(xs)) < 2:
            out[name] = {"per_period_ms": math.nan, "constant_ms_per_s": math.nan}
            continue
        slope, intercept = np.polyfit(np.asarray(xs), np.asarray(ys), 1)
        out[name] = {"per_period_ms": float(slope), "constant_ms_per_s": float(intercept)}
    return out
