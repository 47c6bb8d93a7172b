"""The ``recorder`` node: records every topic of the graph into an MCAP bag.

Topics are discovered with ``get_topic_names_and_types()`` every ``discovery_period``
seconds (no fixed list: topics that appear later are picked up). A topic is subscribed once
it has a publisher and a single type; the subscription is raw (serialized CDR is written as
received, never deserialized) with a QoS adapted to the offered ones
(:func:`flex_msgs_util.bag.adapt_qos`: reliable only if every publisher is reliable,
transient-local only if every publisher is, depth 100). The offered profiles go into the
bag's channel metadata (``offered_qos_profiles``), so playback can offer the same.

Log time (parameter ``log_time``)
    ``sim`` (default): a message's log time is its own stamp when its type starts with a
    ``std_msgs/Header`` (JointState, JointTrajectory, PointStamped, DiagnosticArray, ...)
    or is ``rosgraph_msgs/Clock`` (its ``clock``), read from the first 12 CDR bytes
    (:func:`flex_msgs_util.bag.header_stamp_ns`) without deserializing; any other message
    (``rcl_interfaces/Log``, ``visualization_msgs/MarkerArray``, ...) gets the newest sim
    time seen so far on any topic (0 before any). A stamp within
    :data:`SYSTEM_TIME_WINDOW_S` of the recorder's system clock comes from a node on system
    time, not sim time (in this stack: the plant's and, in realtime mode, every node's
    diagnostics), and is treated like a message without a stamp (logged once per topic).
    So a bag of a 6 s simulated run spans 6 s, ``bag info`` reports sim seconds and
    ``bag play --clock`` publishes sim time. Messages of different topics may arrive with
    log times slightly out of order; the bag allows it and its readers sort.
    ``receive``: the receive time on the node's clock (``self.get_clock().now()``), as
    rosbag2 records (use it for a recording where every node runs on system time).

    The recorder itself runs on system time (``use_sim_time`` false): in lockstep the
    plant sends ``/clock`` only after the recorder has subscribed. Its timers use the
    steady clock, so it also works with ``use_sim_time`` true. ``publish_time`` is always
    the DDS source timestamp of the sample (the publisher's wall clock).

Crash safety
    The bag is written by :class:`flex_msgs_util.bag.BagWriter`: a SIGKILL loses at most
    ``max_unflushed_s`` of data and leaves a folder with ``metadata.yaml``;
    :func:`flex_msgs_util.bag.reindex` completes the file.

Taking in batches (parameter ``take_period``)
    The subscriptions are :class:`flex_msgs_util.take.PolledSubscription`: no executor
    wakes for a message. A steady-clock timer takes what has arrived on every topic each
    ``take_period`` (5 ms) and records the batch in the order of its DDS receive times, so
    a message without a stamp still gets the newest sim time received before it, and with
    ``log_time: receive`` the log time is the DDS receive time. In a 500 Hz run the
    recorder receives about 3000 messages a second; a wake-up per message cost it
    320-333 ms of CPU a second, batches every 5 or 10 ms 150-210 (docs/PERFORMANCE.md).
    The messages wait in the reader's history (depth 100: 100 ms of a 1 kHz topic, twenty
    takes) and :meth:`RecorderNode.close` takes the last batch before it finalises the bag.
    ``take_period: 0`` restores a callback per message.

Off the critical path
    Parameter ``cpu`` pins every thread of the recorder's process to one CPU
    (``os.sched_setaffinity``; meant for the recorder's own process: in a composed process
    it pins everything); a refusal is one warning line. Writing costs no per-message
    syscall: messages collect in the open chunk, which is compressed and handed to the OS
    when it is full or ``max_unflushed_s`` old.

The node publishes nothing on the control path; it publishes ``diagnostics``
(``diagnostic_msgs/DiagnosticArray``) at 1 Hz with the per-topic message counts.
:meth:`RecorderNode.close` (also run by ``destroy_node``) finalises the bag. ``main`` runs it
with :func:`flex_msgs_util.node.run_node` on :attr:`RecorderNode.executor_kind` and turns
SIGINT/SIGTERM into a clean stop that finalises the MCAP before the process exits (exit code
0); a bad parameter is one log line and exit code 2.
"""

from __future__ import annotations

import fnmatch
import functools
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from .bag import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_MAX_UNFLUSHED_S,
    BagError,
    BagWriter,
    adapt_qos,
    header_stamp_ns,
    qos_profile_to_yaml,
)
from .msgs import MessageError, get_message_class
from .node import InfoCallback, check_specs, declare_specs
from .params import ParamSpec
from .take import PolledSubscription

__all__ = ["DEFAULT_EXCLUDE", "DEFAULT_TAKE_PERIOD_S", "LOG_TIMES", "MAX_TAKE_PERIOD_S",
           "SUBSCRIPTION_DEPTH", "SYSTEM_TIME_WINDOW_S", "RecorderNode", "main",
           "stamped_type"]

DEFAULT_EXCLUDE = ["/rosout", "/parameter_events"]
SUBSCRIPTION_DEPTH = 100
#: Default ``take_period`` [s]: 200 wake-ups a second instead of one per message (about
#: 3000 a second in a 500 Hz run). Under SCHED_FIFO a batch delays the loop's threads of
#: its priority, so it is kept short (about 0.5 ms at 500 Hz; 10 ms batches answered fewer
#: states within two periods, docs/PERFORMANCE.md). At 1 kHz a topic holds 5 of its 100
#: places between takes.
DEFAULT_TAKE_PERIOD_S = 0.005
#: Largest ``take_period`` [s]: a 1 kHz topic must not fill its depth between two takes.
MAX_TAKE_PERIOD_S = 0.05
DIAGNOSTICS_PERIOD_S = 1.0
#: Choices of the ``log_time`` parameter.
LOG_TIMES = ("sim", "receive")
#: A header stamp closer than this [s] to the recorder's system clock is system time.
SYSTEM_TIME_WINDOW_S = 86_400.0


def default_output():
    """A rosbag2-style default bag name in the working directory."""
    return os.path.abspath(time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


def _incompatible(requested, offered):
    """Why a subscription with ``requested`` QoS gets nothing from an ``offered`` one."""
    if (requested.reliability == ReliabilityPolicy.RELIABLE
            and offered.reliability != ReliabilityPolicy.RELIABLE):
        return "reliability"
    if (requested.durability == DurabilityPolicy.TRANSIENT_LOCAL
            and offered.durability != DurabilityPolicy.TRANSIENT_LOCAL):
        return "durability"
    return None


def stamped_type(msg_cls):
    """Whether serialized messages of ``msg_cls`` start with a stamp (sim log time).

    True if the class's first slot is a ``std_msgs/Header`` (whose first field is its
    stamp) or the class is ``rosgraph_msgs/Clock`` (first field ``clock``). Decided from the
    rosidl slot types, so no message is deserialized.
    """
    slots = getattr(msg_cls, "SLOT_TYPES", ())
    if not slots:
        return False
    first = slots[0]
    full = "/".join([*getattr(first, "namespaces", []), getattr(first, "name", "")])
    if full == "std_msgs/msg/Header":
        return True
    module = getattr(msg_cls, "__module__", "")
    return (full == "builtin_interfaces/msg/Time" and module.startswith("rosgraph_msgs.")
            and msg_cls.__name__ == "Clock")


class RecorderNode(Node):
    """Record all (non-excluded) topics into a rosbag2-style MCAP bag directory.

    A plain rclpy Node (not a FlexNode: it has no control-path role, mode or period). Its
    parameters are :attr:`PARAMS` (see :meth:`param_specs`); the read-only ones are fixed
    at start-up.

    Parameters
    ----------
    node_name : str, optional
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``namespace``, ...).

    Raises
    ------
    flex_msgs_util.params.ConfigError
        A parameter value outside its schema (the text names it).
    flex_msgs_util.bag.BagError
        An unusable ``output`` (exists and is not empty, ...).
    """

    PARAMS = (
        ParamSpec("output", "", "bag directory to create ('' = rosbag2_<date>-<time> in the "
                  "working directory)", read_only=True),
        ParamSpec("discovery_period", 0.2, "time between scans of the graph for new topics",
                  unit="s", lo=0.01, hi=10.0),
        ParamSpec("exclude", list(DEFAULT_EXCLUDE),
                  "topics not to record (fnmatch patterns of fully qualified names)"),
        ParamSpec("log_time", "sim", "log time of a message: 'sim' (its header stamp or "
                  "clock, else the newest sim time) or 'receive' (node clock at receipt)",
                  choices=LOG_TIMES, read_only=True),
        ParamSpec("max_unflushed_s", DEFAULT_MAX_UNFLUSHED_S, "loss bound of a hard kill: a "
                  "chunk is written once it spans this much log time or is this old",
                  unit="s", lo=0.01, hi=60.0, read_only=True),
        ParamSpec("chunk_size", DEFAULT_CHUNK_SIZE, "uncompressed MCAP chunk size", unit="B",
                  lo=1024, hi=2**30, read_only=True),
        ParamSpec("cpu", -1, "CPU to pin the recorder's process to (-1 = no pinning)",
                  lo=-1, hi=1023, read_only=True),
        ParamSpec("rt_priority", 0, "SCHED_FIFO priority of every thread of the recorder's "
                  "own process, given by main (0 = normal scheduling)", lo=0, hi=99,
                  read_only=True),
        ParamSpec("take_period", DEFAULT_TAKE_PERIOD_S, "time between takes of what has "
                  "arrived on every topic (0 = a callback per message)", unit="s", lo=0.0,
                  hi=MAX_TAKE_PERIOD_S, read_only=True),
    )

    #: Executor of ``main`` (run_node reads it): the EventsExecutor costs about a third of
    #: the CPU per message of the SingleThreadedExecutor, and the raw callback works on it
    #: through InfoCallback.
    executor_kind = "events"

    @classmethod
    def param_specs(cls) -> tuple:
        """Every parameter of the recorder (:class:`flex_msgs_util.params.ParamSpec`)."""
        return tuple(cls.PARAMS)

    def __init__(self, node_name="recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        self._writer = None
        self._closed = False
        self._subs = {}  # topic -> (subscription, requested qos)
        self._offers_seen = {}  # topic -> (matched, graph) publisher counts last checked
        self._timers = []
        self._lock = threading.Lock()
        try:
            self._setup()
        except Exception:
            self.destroy_node()
            raise

    def _setup(self):
        self._specs = declare_specs(self, self.param_specs())
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.log_time = self.get_parameter("log_time").value
        self._sim = self.log_time == "sim"
        self._sim_now = 0  # newest sim time seen [ns]
        self._system_window_ns = int(SYSTEM_TIME_WINDOW_S * 1e9)
        self._stamped = {}  # topic -> its type starts with a stamp
        self._injected = set()  # topics written from in-process records (inject)
        self._warned = set()
        self._errors = 0
        self._dropped = 0
        self.pinned_cpu = self._pin(int(self.get_parameter("cpu").value))
        output = self.get_parameter("output").value or default_output()
        self._writer = BagWriter(
            output, chunk_size=int(self.get_parameter("chunk_size").value),
            max_unflushed_s=float(self.get_parameter("max_unflushed_s").value))
        self.output = str(self._writer.directory)
        self._started_ns = time.monotonic_ns()
        self._last_diag = (self._started_ns, 0)
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = float(self.get_parameter("discovery_period").value)
        self._discovery_timer = self.create_timer(period, self.discover, clock=steady)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics,
                                             clock=steady)
        self._timers = [self._discovery_timer, self._diag_timer]
        self.rt_priority = int(self.get_parameter("rt_priority").value)
        self.take_period = float(self.get_parameter("take_period").value)
        self._takes = 0
        if self.take_period > 0.0:
            self._timers.append(self.create_timer(self.take_period, self.take_all,
                                                  clock=steady))
        self.get_logger().info(f"recording to {self.output} (log time: {self.log_time})")
        self.discover()

    # ------------------------------------------------------------------ parameters
    def _check_parameters(self, params):
        reason = check_specs(self, self._specs, params)
        return SetParametersResult(successful=not reason, reason=reason)

    def _apply_parameters(self, params):
        for p in params:
            if p.name == "discovery_period" and not self._closed:
                self._discovery_timer.timer_period_ns = int(float(p.value) * 1e9)

    def _pin(self, cpu):
        """Pin every thread of this process to ``cpu``; warn once and go on if refused."""
        if cpu < 0:
            return None
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            tids = [0]  # no /proc: the calling thread (and the threads it starts later)
        try:
            for tid in tids:
                try:
                    os.sched_setaffinity(tid, {cpu})
                except ProcessLookupError:
                    continue  # the thread ended meanwhile
        except (OSError, AttributeError) as exc:  # AttributeError: not Linux
            text = " ".join(str(exc).split()) or type(exc).__name__
            self.get_logger().warning(f"cpu: cannot pin the recorder to CPU {cpu} ({text}); "
                                      "recording unpinned")
            return None
        self.get_logger().info(f"pinned {len(tids)} thread(s) to CPU {cpu}")
        return cpu

    # ------------------------------------------------------------------ state
    @property
    def counts(self):
        """Messages recorded per topic (a new dict)."""
        return self._writer.counts

    @property
    def topics(self):
        """Topics subscribed so far."""
        return sorted(self._subs)

    @property
    def closed(self):
        """True once the bag is finalised."""
        return self._closed

    @property
    def sim_time_ns(self):
        """Newest sim time seen [ns] (0 before any; log_time 'sim' only)."""
        return self._sim_now

    def subscription(self, topic):
        """The raw subscription of a recorded topic (None if not subscribed)."""
        entry = self._subs.get(topic)
        return None if entry is None else entry[0]

    def _warn_once(self, key, text, level="warning"):
        if key not in self._warned:
            self._warned.add(key)
            getattr(self.get_logger(), level)(text)

    # ------------------------------------------------------------------ discovery
    def _excluded(self, topic):
        patterns = self.get_parameter("exclude").value or []
        return any(fnmatch.fnmatchcase(topic, p) for p in patterns)

    def discover(self):
        """Scan the graph once and subscribe to every new recordable topic."""
        if self._closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs:
                self._check_offers(topic)
                continue
            if topic in self._injected or self._excluded(topic):
                continue
            if len(types) != 1:
                self._warn_once(("types", topic, tuple(types)),
                                f"not recording {topic}: several types {types}")
                continue
            type_name = types[0]
            try:
                msg_cls = get_message_class(type_name)
            except MessageError as exc:
                self._warn_once(("type", topic), f"not recording {topic}: {exc}")
                continue
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            if not offers:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            qos = adapt_qos(offers, depth=SUBSCRIPTION_DEPTH)
            try:
                self._writer.add_topic(topic, type_name, qos_profile_to_yaml(offers))
            except (BagError, MessageError) as exc:
                self._warn_once(("add", topic), f"not recording {topic}: {exc}")
                continue
            self._stamped[topic] = stamped_type(msg_cls)
            if self.take_period > 0.0:
                sub = PolledSubscription(self, msg_cls, topic, qos)
            else:
                # InfoCallback: the EventsExecutor passes (data, info) as one tuple.
                callback = InfoCallback(functools.partial(self._on_message, topic))
                sub = self.create_subscription(msg_cls, topic, callback, qos, raw=True)
            self._subs[topic] = (sub, qos)
            self.get_logger().info(
                f"recording {topic} [{type_name}] ({len(offers)} publisher(s), "
                f"{qos.reliability.name.lower()}, {qos.durability.name.lower()})")

    def _check_offers(self, topic):
        sub, requested = self._subs[topic]
        # The graph is asked again only when the number of matched publishers changed: a
        # query per topic per scan (five scans a second) was most of the recorder's cost
        # while nothing changed. A publisher with an incompatible offer is never matched,
        # so it is caught when the graph's publisher count changes instead.
        key = (sub.get_publisher_count(), self.count_publishers(topic))
        if self._offers_seen.get(topic) == key:
            return
        self._offers_seen[topic] = key
        for info in self.get_publishers_info_by_topic(topic):
            why = _incompatible(requested, info.qos_profile)
            if why is not None:
                self._warn_once(("qos", topic, str(info.endpoint_gid)),
                                f"{topic}: a publisher that appeared later offers "
                                f"incompatible {why}; its messages are not recorded")

    # ------------------------------------------------------------------ recording
    def _sim_log_time(self, topic, data):
        stamp = header_stamp_ns(data) if self._stamped.get(topic) else None
        if stamp is not None and abs(stamp - time.time_ns()) <= self._system_window_ns:
            self._warn_once(("system-stamp", topic),
                            f"{topic}: header stamps on the system clock (not sim time) are "
                            "logged at the newest sim time", level="info")
            stamp = None
        if stamp is None:
            return self._sim_now
        if stamp > self._sim_now:
            self._sim_now = stamp
        return stamp

    def take_all(self) -> int:
        """Take and record what has arrived on every topic; return how many messages.

        The timer of ``take_period`` calls it, and :meth:`close` once more before the
        subscriptions go, so nothing that arrived is lost. The batch is recorded in the
        order of its DDS receive times across topics, the order callbacks would have run in
        (a message without a stamp gets the newest sim time received before it).
        """
        with self._lock:
            if self._closed:
                return 0
            return self._take_all()

    def _take_all(self) -> int:
        batch = []
        for topic, (sub, _) in list(self._subs.items()):
            if not isinstance(sub, PolledSubscription):
                continue
            while (got := sub.take()) is not None:
                data, info = got
                batch.append((info.get("received_timestamp", 0), len(batch), topic, data,
                              info))
        batch.sort()
        for _, _, topic, data, info in batch:
            self._on_message(topic, data, info, received=True)
        self._takes += 1
        return len(batch)

    def _on_message(self, topic, data, info, received=False):
        if self._closed:
            self._dropped += 1
            return
        if self._sim:
            log_time = self._sim_log_time(topic, data)
        elif received and info.get("received_timestamp", 0) > 0 \
                and not self.get_clock().ros_time_is_active:
            # Taken in a batch: the DDS receive time (system clock, as the node clock is
            # without sim time), not the time of the take.
            log_time = info["received_timestamp"]
        else:
            log_time = self.get_clock().now().nanoseconds
        publish_time = info.get("source_timestamp") if isinstance(info, dict) else None
        if not publish_time or publish_time < 0:
            publish_time = time.time_ns()
        try:
            self._writer.write(topic, data, log_time, publish_time)
        except Exception as exc:  # noqa: BLE001 - keep recording the other topics
            self._errors += 1
            self._warn_once(("write", topic, type(exc)), f"write to {topic} failed: {exc}")

    def inject(self, topic: str, type_name: str, offered_qos) -> None:
        """Record ``topic`` from in-process records instead of a subscription.

        A loop in this process (the chained deployment) hands every message of the topic
        to :meth:`write_injected` as it produces it, so the bag holds all of them even when
        the loop publishes to DDS at a lower rate or drops publishes to keep time (as a
        rosbag2 recorder composed into the process of the nodes it records). The channel,
        schema and ``offered_qos_profiles`` are those a subscription would have recorded.

        Parameters
        ----------
        topic : str
            Fully qualified topic name.
        type_name : str
            ``'pkg/msg/Type'``.
        offered_qos : sequence of rclpy.qos.QoSProfile
            The QoS of the topic's publishers (for the bag's metadata).
        """
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.output} is closed; cannot inject {topic!r}")
            self._injected.add(topic)
        self._writer.add_topic(topic, type_name, qos_profile_to_yaml(list(offered_qos)))
        self._stamped[topic] = stamped_type(get_message_class(type_name))
        with self._lock:  # not while a batch is being taken (take_all holds the lock)
            entry = self._subs.pop(topic, None)
            if entry is not None and isinstance(entry[0], PolledSubscription):
                entry[0].destroy()
        if entry is not None and not isinstance(entry[0], PolledSubscription):
            self.destroy_subscription(entry[0])  # subscribed before the injection

    def write_injected(self, topic: str, data, stamp_ns: int) -> bool:
        """Write one serialized message of an injected topic (any thread).

        ``stamp_ns`` is the message's sim-time stamp (its log time with ``log_time: sim``;
        with ``receive`` the node clock is used, as for received messages). Returns False
        (and counts it) once the bag is closed.
        """
        if self._closed:
            self._dropped += 1
            return False
        if self._sim:
            log_time = int(stamp_ns)
            if log_time > self._sim_now:
                self._sim_now = log_time
        else:
            log_time = self.get_clock().now().nanoseconds
        try:
            self._writer.write(topic, data, log_time, time.time_ns())
        except BagError:
            if self._closed:  # closed meanwhile by another thread
                self._dropped += 1
                return False
            raise
        return True

    @property
    def injected(self) -> list:
        """Topics written from in-process records."""
        return sorted(self._injected)

    def publish_diagnostics(self):
        """Publish the recorder's DiagnosticArray (counts, rate, output)."""
        counts = self._writer.counts
        total = sum(counts.values())
        now_ns = time.monotonic_ns()
        then_ns, then_total = self._last_diag
        rate = (total - then_total) / max((now_ns - then_ns) * 1e-9, 1e-9)
        self._last_diag = (now_ns, total)
        status = DiagnosticStatus()
        status.name = f"{self.get_name()}: bag"
        status.hardware_id = ""
        ok = self._errors == 0 and not any(k[0] == "qos" for k in self._warned)
        status.level = DiagnosticStatus.OK if ok else DiagnosticStatus.WARN
        status.message = (f"{'closed' if self._closed else 'recording'} {len(counts)} topics, "
                          f"{total} messages" + ("" if ok else f", {self._errors} errors"))
        values = [("output", self.output), ("topics", len(counts)), ("messages", total),
                  ("rate_hz", f"{rate:.1f}"), ("log_time", self.log_time),
                  ("sim_time_s", f"{self._sim_now * 1e-9:.6f}"),
                  ("chunks_flushed", self._writer.flush_count),
                  ("unflushed", self._writer.unflushed_count),
                  ("cpu", "-" if self.pinned_cpu is None else self.pinned_cpu),
                  ("take_period_s", self.take_period), ("takes", self._takes),
                  ("write_errors", self._errors), ("dropped_after_close", self._dropped)]
        values += [(f"count {t}", c) for t, c in sorted(counts.items())]
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)

    # ------------------------------------------------------------------ shutdown
    def close(self):
        """Stop recording and finalise the bag (summary, footer, metadata.yaml). Idempotent.

        Returns
        -------
        str or None
            The bag directory (None if the node failed before creating it).
        """
        with self._lock:
            if self._closed:
                return getattr(self, "output", None)
            if self._writer is not None:
                self._take_all()  # what arrived since the last take goes into the bag
            self._closed = True
        for timer in self._timers:
            timer.cancel()
        for sub, _ in list(self._subs.values()):
            if isinstance(sub, PolledSubscription):
                sub.destroy()
            else:
                self.destroy_subscription(sub)
        if self._writer is None:
            return None
        self._writer.close()
        self.get_logger().info(
            f"bag {self.output} closed: {self._writer.message_count} messages on "
            f"{len(self._subs)} topics")
        return self.output

    #: run_node() stops on ``done``; the recorder runs until a signal or ROS shutdown.
    done = False
    exit_code = 0

    def destroy_node(self):
        """Finalise the bag, then destroy the node."""
        self.close()
        return super().destroy_node()


def main(args=None):
    """Run the recorder until SIGINT/SIGTERM or ROS shutdown; finalise the bag; return 0.

    A bad parameter (e.g. an unusable ``output``) logs one line and returns 2.
    """
    from .node import run_node

    return run_node(RecorderNode, "recorder", args)


if __name__ == "__main__":
    sys.exit(main())
