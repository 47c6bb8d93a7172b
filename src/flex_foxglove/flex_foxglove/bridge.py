"""The ``foxglove_bridge`` node: the running stack live in Foxglove, on the official SDK.

A WebSocket server of the Foxglove SDK (``foxglove-sdk``, subprotocol ``foxglove.sdk.v1``)
beside the stack, in the manner of ROS's ``foxglove_bridge``:

Channels
    Every topic of the graph (scanned every ``discovery_period`` seconds, as the recorder
    does; topics that appear later are picked up) with a single type is advertised as a
    channel with message encoding ``cdr`` and its ROS 2 message definition as schema
    (encoding ``ros2msg``, the text rosbag2 writes: :func:`flex_msgs_util.msgs.
    message_definition`). ``exclude`` (fnmatch patterns) leaves topics out.

Forwarding
    A topic is subscribed only while a client is subscribed to its channel (nothing is
    taken from DDS for a topic nobody watches), with a raw subscription: the serialized CDR
    is handed to the SDK as received, never deserialized. The log time of a message is its
    sim time: its header stamp (or ``/clock``'s time) read from the first 12 bytes
    (:func:`flex_msgs_util.bag.header_stamp_ns`), else the newest sim time seen; a stamp
    on the system clock (the nodes' diagnostics) counts as unstamped. ``/clock`` is always
    subscribed: the server advertises the ``time`` capability and sends the newest sim time
    to the clients (at most every :data:`TIME_PERIOD_S` of wall time), so Foxglove's clock
    is the stack's sim time, live and with ``bag play --clock``.

Never in the way of the control loop
    The bridge is its own process in every deployment (the run script starts it beside the
    nodes), runs niced (``nice``), and its subscriptions are best-effort with depth
    ``depth``: a writer never waits for it, and when the bridge falls behind DDS overwrites
    the oldest sample instead of queueing. What is lost that way is counted per topic from
    the gaps in the publication sequence numbers (topics with one publisher) and reported
    in the bridge's ``diagnostics`` (1 Hz) and in its last log line. A slow client loses the
    oldest messages of its send queue (``backlog`` messages, the SDK's own dropping).

A client that connects and vanishes, or subscribes to an unknown channel, is the SDK's
business (it answers the latter with a status message); the stack sees nothing of it.

Bad input: a port in use or a host that cannot be bound is one log line and exit code 2
(:func:`flex_foxglove.options.check_endpoint` words it; ``flexarm`` and the run
script check before they start anything). ``main`` runs the node with
:func:`flex_msgs_util.node.run_node`.
"""

from __future__ import annotations

import collections
import contextlib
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
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from flex_msgs_util.bag import header_stamp_ns
from flex_msgs_util.msgs import MessageError, get_message_class, message_definition
from flex_msgs_util.names import CLOCK_TOPIC
from flex_msgs_util.node import InfoCallback, check_specs, declare_specs
from flex_msgs_util.params import ConfigError, ParamSpec
from flex_msgs_util.recorder_node import SYSTEM_TIME_WINDOW_S, stamped_type

from .options import DEFAULT_HOST, DEFAULT_PORT, SUBPROTOCOL, check_endpoint

__all__ = ["FoxgloveBridge", "main", "serve"]

#: Shortest wall time between two time messages to the clients [s].
TIME_PERIOD_S = 0.02
#: Period of the check that turns client subscriptions into ROS subscriptions [s].
RECONCILE_PERIOD_S = 0.05
DIAGNOSTICS_PERIOD_S = 1.0


def _reason(exc) -> str:
    return " ".join(str(getattr(exc, "strerror", None) or exc).split())


def _best_effort(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


class _Listener:
    """The SDK's server listener: client subscriptions, counted per topic (SDK thread)."""

    def __init__(self, bridge):
        self.bridge = bridge

    def on_subscribe(self, client, channel):
        self.bridge._want(channel.topic, +1)

    def on_unsubscribe(self, client, channel):
        self.bridge._want(channel.topic, -1)


class FoxgloveBridge(Node):
    """A Foxglove WebSocket server for every topic of the graph (see the module docstring).

    A plain rclpy Node (not a FlexNode: it is no part of the control path). Parameters:
    :attr:`PARAMS`.

    Parameters
    ----------
    node_name : str, optional
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    flex_msgs_util.params.ConfigError
        A parameter outside its schema, a port in use, a host that cannot be bound.
    """

    PARAMS = (
        ParamSpec("port", DEFAULT_PORT, "TCP port of the WebSocket server (0 = any free "
                  "port; the log says which)", lo=0, hi=65535, read_only=True),
        ParamSpec("host", DEFAULT_HOST, "address the server listens on (0.0.0.0 = every "
                  "interface: anyone on the network can watch)", read_only=True),
        ParamSpec("discovery_period", 0.2, "time between scans of the graph for new topics",
                  unit="s", lo=0.01, hi=10.0),
        ParamSpec("exclude", ["/parameter_events"],
                  "topics not to advertise (fnmatch patterns of fully qualified names)"),
        ParamSpec("depth", 10, "history depth of each best-effort subscription (older "
                  "samples are overwritten, counted as dropped)", lo=1, hi=1000,
                  read_only=True),
        ParamSpec("backlog", 1024, "messages queued per client before the oldest is dropped "
                  "(the SDK's send queue)", lo=1, hi=1_000_000, read_only=True),
        ParamSpec("nice", 10, "niceness the foxglove_bridge executable adds to its process "
                  "(the control loop goes first)", lo=0, hi=19, read_only=True),
    )

    #: Executor of ``main``: the EventsExecutor (a third of the CPU per message).
    executor_kind = "events"
    #: run_node() stops on ``done``; the bridge runs until a signal or ROS shutdown.
    done = False
    exit_code = 0

    @classmethod
    def param_specs(cls) -> tuple:
        """Every parameter of the bridge (:class:`flex_msgs_util.params.ParamSpec`)."""
        return tuple(cls.PARAMS)

    def __init__(self, node_name="foxglove_bridge", **kwargs):
        super().__init__(node_name, **kwargs)
        self._server = None
        self._closed = False
        self._timers = []
        self._subs = {}  # topic -> raw subscription
        try:
            self._setup()
        except Exception:
            self.destroy_node()
            raise

    def _setup(self):
        import foxglove
        from foxglove.websocket import Capability

        self._specs = declare_specs(self, self.param_specs())
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.host = str(self.get_parameter("host").value)
        port = int(self.get_parameter("port").value)
        check_endpoint(self.host, port)
        self._depth = int(self.get_parameter("depth").value)
        self._lock = threading.Lock()
        self._wanted = collections.Counter()  # topic -> client subscriptions (SDK thread)
        self._channels = {}  # topic -> foxglove.Channel
        self._types = {}  # topic -> type name
        self._stamped = {}  # topic -> its messages start with a stamp
        self._single = {}  # topic -> has exactly one publisher (sequence gaps are drops)
        self._last_seq = {}
        self.forwarded = collections.Counter()
        self.dropped = collections.Counter()
        self._warned = set()
        self._sim_now = 0
        self._sent_time = (0, -1)  # (monotonic ns, sim ns) of the last time message
        self._window_ns = int(SYSTEM_TIME_WINDOW_S * 1e9)
        self._fx = foxglove
        self._fx_context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="flexarm", host=self.host, port=port, capabilities=[Capability.Time],
                server_listener=_Listener(self), context=self._fx_context,
                message_backlog_size=int(self.get_parameter("backlog").value))
        except RuntimeError as exc:  # a race with check_endpoint, or what it cannot see
            raise ConfigError(f"port: cannot listen on {self.host}:{port} "
                              f"({' '.join(str(exc).split())})") from None
        self.port = int(self._server.port)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        period = float(self.get_parameter("discovery_period").value)
        self._discovery_timer = self.create_timer(period, self.discover, clock=steady)
        self._timers = [self._discovery_timer,
                        self.create_timer(RECONCILE_PERIOD_S, self.reconcile, clock=steady),
                        self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics,
                                          clock=steady)]
        self.get_logger().info(f"listening on {self.url} (subprotocol {SUBPROTOCOL}; "
                               "open it in Foxglove with the layout "
                               "flex_foxglove/config/foxglove_layout.json)")
        self.discover()

    # ------------------------------------------------------------------ parameters
    def _check_parameters(self, params):
        reason = check_specs(self, self._specs, params)
        return SetParametersResult(successful=not reason, reason=reason)

    def _apply_parameters(self, params):
        for p in params:
            if p.name == "discovery_period" and not self._closed:
                self._discovery_timer.timer_period_ns = int(float(p.value) * 1e9)

    # ------------------------------------------------------------------ state
    @property
    def url(self) -> str:
        """``ws://host:port`` of the server."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def channels(self) -> dict:
        """Advertised topics: topic -> type name (a new dict)."""
        return dict(self._types)

    @property
    def subscribed(self) -> list:
        """Topics the bridge takes from DDS now (the clients' subscriptions, and /clock)."""
        return sorted(self._subs)

    @property
    def sim_time_ns(self) -> int:
        """Newest sim time seen [ns] (0 before any)."""
        return self._sim_now

    @property
    def closed(self) -> bool:
        """True once the server is stopped."""
        return self._closed

    def watched(self) -> bool:
        """True once a client's subscription is served: a topic a client subscribed to has
        a ROS subscription matched to at least one publisher."""
        with self._lock:
            wanted = [t for t, n in self._wanted.items() if n > 0]
        return any(t in self._subs and self._subs[t].get_publisher_count() > 0
                   for t in wanted)

    def _warn_once(self, key, text):
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    # ------------------------------------------------------------------ graph -> channels
    def _excluded(self, topic):
        patterns = self.get_parameter("exclude").value or []
        return any(fnmatch.fnmatchcase(topic, p) for p in patterns)

    def discover(self):
        """Scan the graph once: advertise every new topic, refresh the publisher counts."""
        if self._closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._types:
                self._single[topic] = self.count_publishers(topic) == 1
                continue
            if self._excluded(topic) or not self.count_publishers(topic):
                continue  # only subscribers so far (e.g. our own): nothing to show yet
            if len(types) != 1:
                self._warn_once(("types", topic), f"not advertising {topic}: several types "
                                f"{types}")
                continue
            try:
                msg_cls = get_message_class(types[0])
                schema = message_definition(types[0]).encode("utf-8")
            except MessageError as exc:
                self._warn_once(("type", topic), f"not advertising {topic}: {exc}")
                continue
            self._channels[topic] = self._fx.Channel(
                topic, schema=self._fx.Schema(name=types[0], encoding="ros2msg", data=schema),
                message_encoding="cdr", context=self._fx_context)
            self._types[topic] = types[0]
            self._stamped[topic] = stamped_type(msg_cls)
            self._single[topic] = self.count_publishers(topic) == 1
            self.get_logger().info(f"advertising {topic} [{types[0]}]")
        if CLOCK_TOPIC in self._types and CLOCK_TOPIC not in self._subs:
            self._subscribe(CLOCK_TOPIC)  # always: the clients' time

    # ------------------------------------------------------------------ clients -> ROS
    def _want(self, topic, delta):
        with self._lock:
            self._wanted[topic] = max(0, self._wanted[topic] + delta)

    def reconcile(self):
        """Subscribe to the topics clients watch, unsubscribe from the others (executor
        thread: the SDK's callbacks only count); send the newest sim time if unsent."""
        if self._closed:
            return
        if self._sim_now != self._sent_time[1]:  # the newest time after a burst
            self._server.broadcast_time(self._sim_now)
            self._sent_time = (time.monotonic_ns(), self._sim_now)
        with self._lock:
            wanted = {t for t, n in self._wanted.items() if n > 0}
        wanted.add(CLOCK_TOPIC)
        for topic in wanted - set(self._subs):
            if topic in self._types:
                self._subscribe(topic)
        for topic in set(self._subs) - wanted:
            self.destroy_subscription(self._subs.pop(topic))
            self.get_logger().info(f"unsubscribed {topic} (no client watches it)")

    def _subscribe(self, topic):
        msg_cls = get_message_class(self._types[topic])
        self._last_seq.pop(topic, None)  # a gap while nobody watched is no drop
        callback = InfoCallback(functools.partial(self._on_message, topic,
                                                  self._channels[topic]))
        self._subs[topic] = self.create_subscription(msg_cls, topic, callback,
                                                     _best_effort(self._depth), raw=True)
        if topic != CLOCK_TOPIC:
            self.get_logger().info(f"subscribed {topic} (best effort, depth {self._depth})")

    # ------------------------------------------------------------------ forwarding
    def _on_message(self, topic, channel, data, info):
        if self._closed:
            return
        stamp = header_stamp_ns(data) if self._stamped[topic] else None
        if stamp is not None and abs(stamp - time.time_ns()) <= self._window_ns:
            stamp = None  # a node on the system clock (diagnostics): not sim time
        if stamp is None:
            stamp = self._sim_now
        elif stamp > self._sim_now:
            self._sim_now = stamp
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if seq and self._single.get(topic):
            last = self._last_seq.get(topic)
            if last is not None and seq > last + 1:
                self.dropped[topic] += seq - last - 1
            self._last_seq[topic] = seq
        channel.log(data, log_time=stamp)
        self.forwarded[topic] += 1
        now = time.monotonic_ns()
        if self._sim_now != self._sent_time[1] and now - self._sent_time[0] >= TIME_PERIOD_S * 1e9:
            self._server.broadcast_time(self._sim_now)
            self._sent_time = (now, self._sim_now)

    def summary_line(self) -> str:
        """What the bridge forwarded and dropped, on one line."""
        fwd, drop = sum(self.forwarded.values()), sum(self.dropped.values())
        worst = ", ".join(f"{t} {n}" for t, n in self.dropped.most_common(3))
        return (f"forwarded {fwd} messages on {len(self.forwarded)} topics, dropped {drop}"
                + (f" ({worst})" if worst else "") + f"; {len(self._types)} channels")

    def publish_diagnostics(self):
        """Publish the bridge's DiagnosticArray (channels, subscriptions, forwarded,
        dropped per topic)."""
        status = DiagnosticStatus(name=self.get_name(), hardware_id=self.url,
                                  level=DiagnosticStatus.OK, message=self.summary_line())
        with self._lock:
            watched = sum(1 for n in self._wanted.values() if n > 0)
        values = [("url", self.url), ("channels", len(self._types)),
                  ("watched_topics", watched), ("subscribed", len(self._subs)),
                  ("forwarded", sum(self.forwarded.values())),
                  ("dropped", sum(self.dropped.values())),
                  ("sim_time_s", f"{self._sim_now * 1e-9:.6f}")]
        values += [(f"dropped {t}", n) for t, n in sorted(self.dropped.items())]
        values += [(f"forwarded {t}", n) for t, n in sorted(self.forwarded.items())]
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # ------------------------------------------------------------------ shutdown
    def close(self) -> str:
        """Stop the server and the subscriptions; log and return the summary line.
        Idempotent."""
        if self._closed:
            return ""
        self._closed = True
        for timer in self._timers:
            timer.cancel()
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        if self._server is None:
            return ""
        if self._sim_now != self._sent_time[1]:  # the newest sim time, throttled until now
            self._server.broadcast_time(self._sim_now)
            self._sent_time = (time.monotonic_ns(), self._sim_now)
            time.sleep(0.05)  # the SDK sends from its own thread: let it go out
        self._server.stop()
        line = self.summary_line()
        self.get_logger().info(f"stopped: {line}")
        return line

    def destroy_node(self):
        """Stop the server, then destroy the node."""
        self.close()
        return super().destroy_node()


@contextlib.contextmanager
def serve(context, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, **params):
    """Run a bridge on ``context`` in a background thread (its own executor) while the
    ``with`` block runs; yield the node. Used by ``flexarm bag play --foxglove``.

    Parameters
    ----------
    context : rclpy.context.Context
        Initialised (not shut down here).
    port, host
        As the node's parameters.
    **params
        Other parameters of :class:`FoxgloveBridge` (``depth``, ``exclude``, ...).

    Raises
    ------
    flex_msgs_util.params.ConfigError
        As :class:`FoxgloveBridge`.
    """
    from rclpy.parameter import Parameter

    from flex_msgs_util.node import make_executor

    overrides = [Parameter(k, value=v) for k, v in dict(params, port=port, host=host).items()]
    node = FoxgloveBridge(context=context, parameter_overrides=overrides)
    executor = make_executor(FoxgloveBridge.executor_kind, context)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, name="foxglove_bridge", daemon=True)
    thread.start()
    try:
        yield node
        _settle(node)
    finally:
        stop.set()
        thread.join(timeout=5.0)
        node.close()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown(timeout_sec=1.0)


def _settle(node, quiet_s: float = 0.2, limit_s: float = 3.0) -> None:
    """Let the bridge forward what was published before the ``with`` block ended: wait
    until it forwarded nothing for ``quiet_s`` (at most ``limit_s``). Without this wait a
    bag's last messages, and the sim time they carry, could still be in DDS when the server
    stopped (a client once saw 1.495 s as the last time of a 1.5 s bag)."""
    end = time.monotonic() + limit_s
    seen = sum(node.forwarded.values())
    while time.monotonic() < end:
        time.sleep(quiet_s)
        now = sum(node.forwarded.values())
        if now == seen:
            return
        seen = now


def _niced():
    node = FoxgloveBridge()
    inc = int(node.get_parameter("nice").value)
    if inc:
        try:
            os.nice(inc)
        except OSError as exc:
            node.get_logger().warning(f"nice: cannot add {inc} ({_reason(exc)})")
    return node


_niced.param_specs = FoxgloveBridge.param_specs  # node_help (--help) lists them


def main(args=None):
    """Run the bridge until SIGINT/SIGTERM (exit 0); a bad parameter, a port in use or a host
    that cannot be bound is one log line and exit code 2."""
    from flex_msgs_util.node import run_node

    return run_node(_niced, "foxglove_bridge", args)


if __name__ == "__main__":
    sys.exit(main())
