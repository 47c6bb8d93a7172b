"""What every node of the stack shares: parameters from a schema, counters, diagnostics,
command authority, pairing by stamp and ``main``.

* :class:`FlexNode` declares its parameters from :class:`flex_msgs_util.params.ParamSpec`
  rows (:data:`COMMON_PARAMS` plus the node class's ``PARAMS``), counts processed,
  rejected, stale, duplicate and refused messages (logged, throttled to one line a second
  per kind), publishes ``diagnostics`` on a steady (wall) timer and at once on a fault
  (:meth:`FlexNode.report_fault`).
* :class:`SourceGuard` is the command authority: a consumer accepts an input only while
  every publisher matched to its subscription belongs to the configured producer node
  (``source.<topic>`` parameters; see the class for why by node name).
* :class:`StampMatcher`: inputs paired by header stamp, each stamp answered once, a repeated
  input answered again from a cache (the plant's resend); the lifecycle-managed nodes that
  pair them are in :mod:`flex_msgs_util.managed`.
* :func:`run_node` is the ``main`` of every node; :func:`make_executor` builds the chosen
  executor (``single`` or ``events``).
"""

from __future__ import annotations

import ast
import collections
import inspect
import os
import re
import signal
import sys
import threading
import time

import rclpy
import rclpy.exceptions
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from .msgs import ns_to_stamp
from .names import EXECUTORS, MODES, PRODUCERS
from .params import ConfigError, ParamSpec, check_choice
from .qos import subscription_qos

__all__ = [
    "COMMON_PARAMS",
    "CONFIG_ERRORS",
    "EXIT",
    "ConfigureFailed",
    "ROS_ARG_FORMS",
    "FlexNode",
    "InfoCallback",
    "PeerWatch",
    "RosArgsError",
    "SourceGuard",
    "StampMatcher",
    "apply_realtime",
    "check_specs",
    "declare_specs",
    "graph_missing",
    "init_ros",
    "make_executor",
    "node_help",
    "run_node",
    "source_param",
]

#: Process exit codes of the nodes, the run script and ``flexarm`` (docs/RUNNING.md, "Exit codes").
EXIT = {"ok": 0, "failed": 1, "config": 2, "diverged": 3, "stalled": 4, "timeout": 124,
        "sigint": 130, "sigterm": 143}

#: Parameters of every stack node.
COMMON_PARAMS = (
    ParamSpec("mode", "lockstep", "timing mode", choices=MODES, read_only=True),
    ParamSpec("control_period", 0.001, "control period", unit="s", lo=1e-5, hi=1.0,
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "wall seconds between diagnostics messages",
              unit="s", lo=0.01, hi=3600.0),
    ParamSpec("executor", "events", "rclpy executor of the node's process (main)",
              choices=EXECUTORS, read_only=True),
    ParamSpec("rt_priority", 0, "SCHED_FIFO priority: of every thread of the node's own "
              "process (main), of the loop thread in the chained deployment (0 = normal "
              "scheduling)", lo=0, hi=99, read_only=True),
    ParamSpec("cpu", -1, "CPU the node's process is pinned to (-1 = any)", lo=-1, hi=1023,
              read_only=True),
)


def apply_realtime(priority: int, cpu: int, logger=None, *, whole_process: bool = False) -> str:
    """Put the calling thread (or every thread of the process) under SCHED_FIFO at
    ``priority`` (0: leave it) and pin it (or them) to ``cpu`` (-1: leave it), with
    os.sched_setscheduler / os.sched_setaffinity.

    ``whole_process`` True also sets the threads that already run (``/proc/self/task``):
    the middleware's receive and event threads, which a node's executor waits for. A
    SCHED_FIFO executor over normal-priority DDS threads starves them once the cores are
    busy (measured in docs/PERFORMANCE.md); threads started later inherit the policy.

    Returns '' or the one-line reason why it was refused (also logged as a warning).
    """

    problems = []
    tids = [0]  # 0: the calling thread
    if whole_process:
        try:
            tids += [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            pass  # no /proc: the calling thread only

    def each_thread(call):
        for tid in tids:
            try:
                call(tid)
            except ProcessLookupError:
                continue  # the thread ended meanwhile

    if cpu is not None and cpu >= 0:
        try:
            each_thread(lambda tid: os.sched_setaffinity(tid, {int(cpu)}))
        except (OSError, ValueError) as exc:
            problems.append(f"cannot pin to CPU {cpu} ({exc.strerror or exc})")
    if priority:
        param = os.sched_param(int(priority))
        try:
            each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, param))
        except (OSError, ValueError) as exc:
            problems.append(f"cannot use SCHED_FIFO priority {priority} "
                            f"({getattr(exc, 'strerror', None) or exc}; needs CAP_SYS_NICE "
                            "or root)")
    text = "; ".join(problems)
    if text and logger is not None:
        logger.warning(f"real-time settings refused: {text}")
    return text


def source_param(topic: str) -> ParamSpec:
    """The ``source.<topic>`` parameter: the node allowed to publish an input topic."""
    return ParamSpec(f"source.{topic}", PRODUCERS.get(topic, ""),
                     f"node allowed to publish {topic} ('' = any publisher)", read_only=True)


# --------------------------------------------------------------------------- callbacks


class InfoCallback:
    """A subscription callback that receives ``(msg, info)`` under every executor.

    rclpy decides from the callback's signature whether to pass the message info; the
    EventsExecutor of rclpy 7.1.6 then calls a two-argument callback with ONE tuple
    ``(msg, info)`` (a plain two-argument function dies with "SystemError: null argument to
    internal routine"). This object declares two parameters to rclpy and accepts both call
    forms.
    """

    __signature__ = inspect.Signature([
        inspect.Parameter("msg", inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter("info", inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        if len(args) == 1:
            args = args[0]
        msg, info = args
        return self.fn(msg, info)


# --------------------------------------------------------------------------- authority


class SourceGuard:
    """Command authority on one input: accept only what the configured producer publishes.

    rclpy 7.1.6's message info has no publisher GID, so a message cannot be traced to its
    writer. The guard binds by node name through the ROS graph instead, and is fail-safe:
    the input is accepted only while (1) every publisher endpoint of the topic in the graph
    belongs to the allowed node and (2) the number of writers DDS matched to the
    subscription equals the number of those endpoints (a writer that DDS matched but the
    graph does not know yet, e.g. a stranger just joining, also blocks). While a stranger
    publishes, nothing on the topic is accepted: the plant then holds zero torque through
    its watchdog (realtime) or stalls and ends the run naming the stranger (lockstep).
    Node names are not authenticated: DDS Security (SROS2) would do that, but the Fast DDS of
    the PyPI wheels is built without it (docs/SECURITY.md); the run script refuses to start
    where a node with a stack name already exists, and two publishers with the allowed name
    on one topic block the input too.

    The graph is read again only when the matched-writer count changes, or at most every
    :attr:`REFRESH_S` seconds while refusing, so the check costs a counter read per message.
    """

    REFRESH_S = 0.5

    def __init__(self, node: Node, subscription, topic: str, allowed: str):
        self.node = node
        self.subscription = subscription
        self.topic = node.resolve_topic_name(topic)
        ns = node.get_namespace().rstrip("/")
        self.allowed = "" if not allowed else (
            allowed if allowed.startswith("/") else f"{ns}/{allowed}")
        self._count = None
        self._ok = not self.allowed
        self._checked = 0.0
        self.reason = ""
        self.strangers: list[str] = []

    def ok(self) -> bool:
        """True if messages on the topic are currently accepted."""
        if not self.allowed:
            return True
        count = self.subscription.get_publisher_count()
        now = time.monotonic()
        if count != self._count or (not self._ok and now - self._checked > self.REFRESH_S):
            self._count = count
            self._checked = now
            self._evaluate(count)
        return self._ok

    def _evaluate(self, count):
        infos = self.node.get_publishers_info_by_topic(self.topic)
        names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
        strangers = sorted({n for n in names if n != self.allowed})
        own = sum(1 for n in names if n == self.allowed)
        if strangers:
            self._ok = False
            self.reason = (f"{self.topic}: publisher(s) {', '.join(strangers)} not allowed "
                           f"(only {self.allowed})")
        elif own > 1:
            self._ok = False
            self.reason = (f"{self.topic}: {own} publishers named {self.allowed} "
                           "(two stacks on one domain?)")
        elif count > own:
            self._ok = False
            self.reason = (f"{self.topic}: {count} matched writer(s) but {own} known "
                           f"publisher(s) of {self.allowed} (a stranger not yet in the graph)")
        else:
            self._ok = True
            self.reason = ""
        self.strangers = strangers


# --------------------------------------------------------------------------- matching


class StampMatcher:
    """Pair several inputs by header stamp; answer every stamp once.

    Parameters
    ----------
    slots : sequence of str
        Input names, e.g. ``('state', 'reference')``.
    depth : int
        Pending stamps kept per slot and answers cached (oldest dropped first).
    """

    def __init__(self, slots, depth: int = 16):
        self.slots = tuple(slots)
        self.depth = int(depth)
        self._pending = {s: collections.OrderedDict() for s in self.slots}
        self._answers = collections.OrderedDict()
        self.dropped = 0  # pending inputs dropped unmatched
        self.last_answered = None

    def answered(self, stamp_ns: int) -> bool:
        """True if this stamp was answered already (or is older than the last answer)."""
        return stamp_ns in self._answers or (
            self.last_answered is not None and stamp_ns < self.last_answered)

    def cached(self, stamp_ns: int):
        """The cached answer of a stamp (None if none)."""
        return self._answers.get(stamp_ns)

    def put(self, slot: str, stamp_ns: int, value):
        """Store one input; return the tuple of all slots' values once complete, else None.

        A stamp already answered returns None (the caller republishes :meth:`cached`).
        """
        if self.answered(stamp_ns):
            return None
        pending = self._pending[slot]
        pending[stamp_ns] = value
        pending.move_to_end(stamp_ns)
        while len(pending) > self.depth:
            pending.popitem(last=False)
            self.dropped += 1
        if all(stamp_ns in self._pending[s] for s in self.slots):
            values = tuple(self._pending[s].pop(stamp_ns) for s in self.slots)
            for s in self.slots:  # older stamps can never be answered any more
                p = self._pending[s]
                for old in [k for k in p if k < stamp_ns]:
                    del p[old]
                    self.dropped += 1
            return values
        return None

    def remember(self, stamp_ns: int, answer) -> None:
        """Cache the answer of a stamp."""
        self._answers[stamp_ns] = answer
        while len(self._answers) > self.depth:
            self._answers.popitem(last=False)
        if self.last_answered is None or stamp_ns > self.last_answered:
            self.last_answered = stamp_ns


# --------------------------------------------------------------------------- graph


def graph_missing(node: Node, needs, recorder: str = "") -> list[str]:
    """What of ``needs`` the ROS graph still lacks (empty: all there).

    Parameters
    ----------
    node : Node
        Asks the graph.
    needs : iterable of tuple
        ``(topic, publishers, subscribers)``: at least that many publisher and subscriber
        endpoints (by node, the recorder not counted) on each topic.
    recorder : str
        A recorder node that must subscribe to every topic of ``needs`` ('' = none).
    """
    out = []
    for topic, n_pub, n_sub in needs:
        name = node.resolve_topic_name(topic)
        pubs = [i.node_name for i in node.get_publishers_info_by_topic(name)
                if i.node_name != recorder]
        subs = [i.node_name for i in node.get_subscriptions_info_by_topic(name)]
        if len(pubs) < n_pub or len([s for s in subs if s != recorder]) < n_sub:
            out.append(f"{topic}: {len(pubs)}/{n_pub} publisher(s), "
                       f"{len([s for s in subs if s != recorder])}/{n_sub} subscriber(s)")
        if recorder and recorder not in subs:
            out.append(f"{recorder} on {topic}")
    return out


class PeerWatch:
    """The diagnostics of the other stack nodes: who reported a fault, who went silent.

    Parameters
    ----------
    names : sequence of str
        The peers to watch, in the order of the control chain.
    own : str
        This node's name (its own diagnostics are ignored).
    """

    def __init__(self, names, own: str):
        self.names = [n for n in names if n != own]
        self.seen = {}  # name -> (monotonic s, DiagnosticStatus)

    def update(self, msg) -> list[tuple[str, str]]:
        """Take a DiagnosticArray; return ``[(peer, reason)]`` of the faults it reports."""
        faults = []
        for status in msg.status:
            if status.name not in self.names:
                continue
            self.seen[status.name] = (time.monotonic(), status)
            if status.level == DiagnosticStatus.ERROR and status.message.startswith("fault:"):
                faults.append((status.name, status.message[6:].strip()))
        return faults

    def explain(self, stamp_ns: int, period_s: float) -> str:
        """Which peer is silent (no diagnostics for 3 periods + 1 s) or behind ``stamp_ns``."""
        now = time.monotonic()
        silent = []
        for name in self.names:
            seen = self.seen.get(name)
            if seen is None:
                silent.append(f"{name} (no diagnostics received)")
            elif now - seen[0] > 3 * period_s + 1.0:
                silent.append(f"{name} (no diagnostics for {now - seen[0]:.1f} s)")
        if silent:
            return "silent node(s): " + ", ".join(silent)
        for name in self.names:
            values = {kv.key: kv.value for kv in self.seen[name][1].values}
            if values.get("last_stamp_ns") != str(stamp_ns):
                return f"no answer from {name} (its last answer: {values.get('last_stamp_ns')})"
        return ""


# --------------------------------------------------------------------------- base node


def _fmt(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


_PTYPE = {"bool": Parameter.Type.BOOL, "int": Parameter.Type.INTEGER,
          "double": Parameter.Type.DOUBLE, "string": Parameter.Type.STRING,
          "double[]": Parameter.Type.DOUBLE_ARRAY, "string[]": Parameter.Type.STRING_ARRAY}


def declare_specs(node: Node, specs) -> dict:
    """Declare ``specs`` (:class:`ParamSpec` rows) on ``node``; return them by name.

    Values from parameter files or ``-p`` are checked first with :meth:`ParamSpec.check`
    (a ConfigError names the parameter, the node, what is expected and what was given) and
    converted to the declared type, so ``duration: 2`` in YAML is accepted for a double. To
    validate later changes, call :func:`check_specs` from an on-set-parameters callback.
    """
    specs = {s.name: s for s in specs}
    where = f" of node '{node.get_name()}'"
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps them there
    for spec in specs.values():
        given = overrides.get(spec.name)
        if given is not None:
            value = spec.check(given.value, where)
            overrides[spec.name] = Parameter(spec.name, _PTYPE[spec.kind], value)
        node.declare_parameter(spec.name, spec.default, spec.descriptor())
    return specs


def check_specs(node: Node, specs: dict, params) -> str:
    """The refusal text for a parameter change that breaks the schema ('' if none)."""
    where = f" of node '{node.get_name()}'"
    for p in params:
        spec = specs.get(p.name)
        if spec is not None:
            try:
                spec.check(p.value, where)
            except ConfigError as exc:
                return str(exc)
    return ""


class _FlexCore:
    """What every stack node shares, whatever its rclpy base (:class:`FlexNode` on a plain
    ``Node``, :class:`flex_msgs_util.managed.ManagedNode` on a ``LifecycleNode``):
    parameters from a schema, counters, diagnostics, guarded inputs.

    Subclasses set ``PARAMS`` (their own :class:`ParamSpec` rows) and implement
    :meth:`setup`; :meth:`param_specs` is the node's whole schema (used for the docs and
    ``config/stack.yaml``).
    """

    PARAMS: tuple = ()
    #: Chained deployment: the node's control-path subscriptions are not created; a loop
    #: calls its core and hands it the results to publish (see flex_chain.chain).
    chained = False
    #: Lifecycle: True while the node may answer (a plain node is always active).
    active = True

    @classmethod
    def param_specs(cls) -> tuple:
        """Every parameter of this node class (common ones first)."""
        return COMMON_PARAMS + tuple(cls.PARAMS)

    def _flex_init(self, keep_history: bool, chained: bool) -> None:
        """Declare the schema and the common state (called right after the rclpy base's
        ``__init__``)."""
        self.chained = bool(chained)
        self._declare_schema()
        self._init_common(keep_history)

    def setup(self) -> None:
        """Declare nothing (done from the schema); create the node's entities (override)."""

    # ------------------------------------------------------------------ parameters
    def _declare_schema(self):
        self._specs = declare_specs(self, self.param_specs())
        self._param_hooks = {}
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def p(self, name: str):
        """The current value of a declared parameter."""
        return self.get_parameter(name).value

    def on_parameter(self, name, apply, check=None):
        """Register ``apply(value)`` after a change of ``name`` (``check(value)`` -> error
        text or None, before; the schema's own check runs first)."""
        self._param_hooks[name] = (apply, check)

    def _check_parameters(self, params):
        reason = check_specs(self, self._specs, params)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        for p in params:
            hook = self._param_hooks.get(p.name)
            if hook and hook[1] is not None:
                reason = hook[1](p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params):
        for p in params:
            hook = self._param_hooks.get(p.name)
            if hook:
                hook[0](p.value)

    # ------------------------------------------------------------------ common state
    def _init_common(self, keep_history):
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.keep_history = bool(keep_history)
        self.history = []
        self.counts = collections.Counter()  # processed, rejected, stale, refused, ...
        self.mode = self.p("mode")
        self.lockstep = self.mode == "lockstep"
        self.control_period = float(self.p("control_period"))
        self.period_ns = int(round(self.control_period * 1e9))
        self.fault = ""
        self.alarm = ""  # an ERROR that does not end a run (e.g. states lost)
        self.configured = True  # a managed node: False until configured
        self.last_stamp_ns = None  # stamp of the newest state answered (or published)
        self._source_guards = {}
        self._inputs = []
        self.inputs_connected = False
        self._inputs_timer = None
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self._diag_last = (time.monotonic_ns(), 0)
        self._diag_timer = self.create_timer(float(self.p("diagnostics_period")),
                                             self.publish_diagnostics, clock=self.steady)
        self.on_parameter("diagnostics_period", self._set_diag_period)

    def _set_diag_period(self, value):
        self._diag_timer.timer_period_ns = int(float(value) * 1e9)

    @property
    def processed(self) -> int:
        """Messages processed (answers published, states stepped)."""
        return self.counts["processed"]

    @property
    def rejected(self) -> int:
        """Malformed messages rejected (never used)."""
        return self.counts["rejected"]

    def sub_qos(self, keep_all_arrivals: bool = False):
        """QoS of a control-path subscription in this node's mode (flex_msgs_util.qos)."""
        return subscription_qos(self.lockstep, keep_all_arrivals)

    # ------------------------------------------------------------------ inputs
    def add_input(self, topic: str, msg_type, callback, *, from_plant: bool = False,
                  keep_all_arrivals: bool = False, info: bool = False, raw: bool = False):
        """Subscribe to a control input, guarded by the ``source.<topic>`` authority.

        ``callback(msg)`` (``callback(msg, info)`` with ``info``) runs only for accepted
        messages; refused ones are counted and logged. With ``raw`` the subscription is
        raw: ``msg`` is the serialized CDR (``bytes``, decoded with
        :mod:`flex_msgs_util.wire`); the subscription keeps its type, so the graph, the
        publisher count of the authority and every tool see the same type. Inputs not fed
        by the plant are watched until matched; the node then logs ``inputs connected``
        (the run script waits for that line before it starts the plant).
        """
        allowed = self.p(f"source.{topic}") if f"source.{topic}" in self._specs else ""
        holder = {}

        def guarded(msg, msg_info=None):
            if not self.active:  # a managed node answers only while active
                self.counts["inactive"] += 1
                return None
            guard = holder["guard"]
            if not guard.ok():
                self.count("refused", f"refused {topic} message: {guard.reason}")
                return None
            return callback(msg, msg_info) if info else callback(msg)

        cb = InfoCallback(guarded) if info else guarded
        sub = self.create_subscription(msg_type, topic, cb,
                                       self.sub_qos(keep_all_arrivals), raw=raw)
        holder["guard"] = self._source_guards[topic] = SourceGuard(self, sub, topic, allowed)
        self._inputs.append((topic, sub, from_plant))
        if self._inputs_timer is None:
            self._inputs_timer = self.create_timer(0.05, self._check_inputs,
                                                   clock=self.steady)
        return sub

    def _check_inputs(self):
        own = [(n, s) for n, s, from_plant in self._inputs if not from_plant]
        if all(s.get_publisher_count() > 0 for _, s in own):
            self.inputs_connected = True
            self._inputs_timer.cancel()
            names = ", ".join(n for n, _ in own) or "none besides the plant's"
            self.get_logger().info(f"inputs connected: {names}")

    def input_values(self) -> list:
        """``(publishers <input>, n)`` for the diagnostics."""
        return [(f"publishers {n}", s.get_publisher_count()) for n, s, _ in self._inputs]

    # ------------------------------------------------------------------ counters
    def count(self, kind: str, text: str | None = None, n: int = 1) -> None:
        """Count a message of ``kind``; log ``text`` as a warning (one per second per kind)."""
        self.counts[kind] += n
        if text:
            self.get_logger().warning(f"{text} ({self.counts[kind]} {kind} so far)",
                                      throttle_duration_sec=1.0)

    def reject(self, text: str) -> None:
        """Count a malformed (rejected) message and warn, throttled."""
        self.count("rejected", f"rejected message: {text}")

    def warm_up(self, what: str, fn) -> None:
        """Call ``fn()`` once, before any input exists, and log how long it took.

        A process's first call into a numba kernel loads its machine code from the on-disk
        cache: measured 0.1-1 s for the slow controller. Paid here, it delays the node's
        start-up (the plant's handshake waits for it); paid on the first message, it delayed
        the answer to state 0 by seconds (2 s of resends in every lockstep run; an unpowered
        arm in real time). ``fn`` must leave the node's state untouched (call a copy).
        """
        t0 = time.monotonic()
        fn()
        self.get_logger().info(f"warmed up {what} in {time.monotonic() - t0:.3f} s")

    def report_fault(self, reason: str) -> None:
        """Enter the fault state: diagnostics ERROR at once (the plant stops on it)."""
        if not self.fault:
            self.fault = reason
            self.get_logger().error(f"fault: {reason}")
        self.publish_diagnostics()

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> tuple:
        """``(level, message, [(key, value), ...])`` of the node (override); ``level`` a
        ``DiagnosticStatus`` constant (bytes) or an int 0..3."""
        return DiagnosticStatus.OK, "ok", []

    def diagnostics_status(self) -> DiagnosticStatus:
        """This node's DiagnosticStatus now (level, message, counters, node values)."""
        now = time.monotonic_ns()
        then, then_count = self._diag_last
        rate = (self.processed - then_count) / max((now - then) * 1e-9, 1e-9)
        self._diag_last = (now, self.processed)
        if self.configured:
            level, message, values = self.diagnostic_values()
        else:
            level, message, values = DiagnosticStatus.OK, "unconfigured", []
        if isinstance(level, int):  # the field is a 'byte': an int would serialize garbage
            level = bytes([level])
        if self.fault:
            level, message = DiagnosticStatus.ERROR, f"fault: {self.fault}"
        elif self.alarm:
            level, message = DiagnosticStatus.ERROR, self.alarm
        elif self.configured and not self.active:
            message = f"inactive ({message})"
        elif level == DiagnosticStatus.OK and (self.rejected or self.counts["refused"]):
            level = DiagnosticStatus.WARN
            message = (f"{message}; {self.rejected} rejected, {self.counts['refused']} "
                       "refused")
        status = DiagnosticStatus(level=level, name=self.get_name(), message=message,
                                  hardware_id=self.get_fully_qualified_name())
        counters = [(k, self.counts[k]) for k in ("processed", "rejected", "stale",
                                                   "duplicates", "refused", "gaps")]
        common = [("mode", self.mode), ("lifecycle", self.lifecycle_label()),
                  ("rate_hz", rate), *counters, ("last_stamp_ns", self.last_stamp_ns),
                  *self.input_values()]
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in common + list(values)]
        return status

    def lifecycle_label(self) -> str:
        """The lifecycle state's label (a plain node is always ``active``)."""
        return "active"

    def diagnostics_stamp(self):
        """Header stamp of the diagnostics: sim time, the stamp of the newest state the node
        answered (0 before any). The state stamps are the stack's time base, so no node
        needs ``/clock`` (the stack runs them with ``use_sim_time`` false: four fewer
        receivers of every ``/clock`` message)."""
        return ns_to_stamp(self.last_stamp_ns or 0)

    def publish_diagnostics(self) -> DiagnosticArray:
        """Publish the node's DiagnosticArray."""
        msg = DiagnosticArray(status=[self.diagnostics_status()])
        msg.header.stamp = self.diagnostics_stamp()
        self._diag_pub.publish(msg)
        return msg

    # ------------------------------------------------------------------ main loop
    @property
    def done(self) -> bool:
        """True when the node wants its process to exit (the plant after its run)."""
        return False

    exit_code = 0


class FlexNode(_FlexCore, Node):
    """Base of the unmanaged stack nodes (the plant, the recorder): a plain rclpy ``Node``
    that creates its entities at construction (:meth:`setup`).

    Parameters
    ----------
    node_name : str
    keep_history : bool
        Keep every output in :attr:`history` (in-process runs and tests).
    chained : bool
        Chained deployment: no control-path subscriptions (a loop calls the core).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``namespace``, ...).
    """

    def __init__(self, node_name, *, keep_history: bool = False, chained: bool = False,
                 **kwargs):
        Node.__init__(self, node_name, **kwargs)
        try:
            self._flex_init(keep_history, chained)
            self.setup()
        except Exception:
            self.destroy_node()
            raise


# --------------------------------------------------------------------------- main


#: Errors that mean "bad configuration": one log line, exit code 2, no traceback.
CONFIG_ERRORS = (ValueError, RuntimeError, rclpy.exceptions.ParameterException)


class ConfigureFailed(RuntimeError):
    """A managed node's configure failed at start-up (``autostart``); the node has logged
    the reason already, so :func:`run_node` only exits with code 2."""


def one_line(exc) -> str:
    """An exception's text on one line (its type name if it has no text)."""
    return " ".join(str(exc).split()) or type(exc).__name__


class RosArgsError(ValueError):
    """rcl refused the ``--ros-args`` (or failed to start): one line naming the argument."""


#: The expected form of each ``--ros-args`` flag, for the error texts.
ROS_ARG_FORMS = {
    "-p": "-p name:=value", "--param": "--param name:=value",
    "--params-file": "--params-file FILE", "-r": "-r from:=to", "--remap": "--remap from:=to",
    "-e": "-e PATH", "--enclave": "--enclave PATH",
    "--log-level": "--log-level LEVEL or NAME:=LEVEL",
    "--log-file-name": "--log-file-name NAME",
}
_LEVELS = "debug, info, warn, error, fatal"
_PARAMS_FILE_FORM = ("a YAML mapping NODE (or /**): ros__parameters: {name: value}")
_RCL_LOCATION = re.compile(r",?\s*at /\S+:\d+")


def _ros_args_text(text: str) -> str:
    """rcl's error text of a failed ``rcl_init`` as one line that names the argument and
    the expected form (rcl's own text has C source locations and sometimes a newline)."""
    text = " ".join(_RCL_LOCATION.sub("", text).split())
    text = text.removeprefix("failed to initialize rcl: ")
    detail = ""
    if ". Error: " in text:
        text, detail = text.split(". Error: ", 1)
        detail = "" if detail == "error not set" else detail.rstrip(". ")
    m = re.fullmatch(r"Couldn't parse trailing (?:log level flag: ')?(\S+?)'? flag\b.*", text)
    if m:
        flag = m.group(1)
        return (f"bad --ros-args: {flag} without its argument (expected "
                f"{ROS_ARG_FORMS.get(flag, flag + ' VALUE')})")
    m = re.fullmatch(r"Couldn't parse params file: '--params-file (.*)'", text)
    if m:
        path = m.group(1)
        if not os.path.exists(path):
            return f"bad --ros-args: --params-file {path}: no such file"
        why = f" ({detail})" if detail else ""
        return (f"bad --ros-args: --params-file {path}: not a parameters file{why}; expected "
                f"{_PARAMS_FILE_FORM}")
    m = re.fullmatch(r"Couldn't parse (parameter override|remap) rule: '(\S+) (.*)'", text)
    if m:  # (rcl's detail is its lexer's state: nothing a user can act on)
        flag = m.group(2)
        return (f"bad --ros-args: '{flag} {m.group(3)}': not a {m.group(1)}; expected "
                f"{ROS_ARG_FORMS.get(flag, flag)}"
                + (" (the value in YAML)" if m.group(1) == "parameter override" else ""))
    m = re.fullmatch(r"Couldn't parse log level: '(.*)'", text)
    if m:
        return (f"bad --ros-args: '{m.group(1)}': not a log level; expected "
                f"{ROS_ARG_FORMS['--log-level']}, LEVEL one of {_LEVELS}")
    return f"ROS could not start: {text}" + (f" ({detail})" if detail else "")


def init_ros(args=None, **kwargs) -> None:
    """``rclpy.init(args=args, **kwargs)`` with malformed ``--ros-args`` as one line.

    rcl parses ``--ros-args`` inside ``rclpy.init``: a malformed one (``-p name:=``, an
    unknown flag, ``-p`` without a rule, a missing or malformed ``--params-file``) raised
    an rcl traceback, and rcl also logged "Failed to parse global arguments" on its own
    logger. This raises :class:`RosArgsError` with one line naming the argument and the
    form rcl expects, and keeps rcl's extra line quiet (its logger at FATAL during the
    call; restored unless the arguments set its level).

    Raises
    ------
    RosArgsError
        rcl refused the arguments or failed to start (the text says which).
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.logging import LoggingSeverity, get_logger_level, set_logger_level

    before = get_logger_level("rcl")
    set_logger_level("rcl", LoggingSeverity.FATAL)
    try:
        rclpy.init(args=args, **kwargs)
    except _rclpy.UnknownROSArgsError as exc:
        try:
            unknown = " ".join(ast.literal_eval(str(exc)))
        except (ValueError, SyntaxError, TypeError):
            unknown = str(exc)
        raise RosArgsError(f"bad --ros-args: unknown argument(s) {unknown} (expected "
                           "-p/--param name:=value, --params-file FILE, -r/--remap "
                           "from:=to, --log-level LEVEL, -e/--enclave PATH)") from None
    except _rclpy.RCLError as exc:
        raise RosArgsError(_ros_args_text(str(exc))) from None
    finally:
        if get_logger_level("rcl") == LoggingSeverity.FATAL:
            set_logger_level("rcl", before)


def make_executor(kind: str = "events", context=None):
    """A ``SingleThreadedExecutor`` (``'single'``) or the ``EventsExecutor`` (``'events'``).

    Both are single-threaded; the EventsExecutor costs about a third of the CPU per received
    message (measured: 122-142 µs against 322-351 µs for a 12-name JointState).
    """
    check_choice("executor", kind, EXECUTORS)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def node_help(factory, name: str) -> str:
    """The ``--help`` text of a node executable: usage and every parameter with its default."""
    mod = sys.modules.get(getattr(factory, "__module__", ""))
    doc = ((mod.__doc__ if mod is not None else None) or factory.__doc__ or "").strip()
    lines = [f"usage: {name} [--ros-args [-p NAME:=VALUE]... [--params-file FILE]...]", "",
             doc.splitlines()[0] if doc else "", "",
             "parameters (set with -p NAME:=VALUE or a --params-file):"]
    specs = factory.param_specs() if hasattr(factory, "param_specs") else ()
    for spec in specs:
        ro = ", read-only" if spec.read_only else ""
        unit = f" [{spec.unit}]" if spec.unit else ""
        lines.append(f"  {spec.name} ({spec.kind}{ro}, default {spec.default_yaml()}): "
                     f"{spec.description}{unit}; {spec.expected()}")
    return "\n".join(lines)


def run_node(factory, name: str, args=None) -> int:
    """Run one node until SIGINT/SIGTERM, ROS shutdown or ``node.done``; return the exit code.

    A signal during construction (the fast controller's gain schedule takes seconds) stops
    at once; afterwards it ends the spin loop within 0.1 s plus the running callback. A
    configuration error (a bad parameter, malformed ``--ros-args``: :func:`init_ros`) is
    logged as one line and gives exit code 2, without a traceback.

    Parameters
    ----------
    factory : callable
        Builds the node (``PlantNode`` etc.), called after ``rclpy.init``.
    name : str
        Logger name for errors raised before the node exists.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``); None = ``sys.argv``.
    """
    argv = list(sys.argv[1:] if args is None else args)
    user = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if "-h" in user or "--help" in user:
        print(node_help(factory, name))
        return 0
    stop = threading.Event()
    spinning = threading.Event()

    def on_signal(signum, _frame):
        stop.set()
        if not spinning.is_set():
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = executor = None
    try:
        try:
            init_ros(args, signal_handler_options=SignalHandlerOptions.NO)
        except RosArgsError as exc:
            rclpy.logging.get_logger(name).error(str(exc))
            return EXIT["config"]
        rclpy.logging.get_logger(name).info("starting (a signal now stops at once)")
        try:
            node = factory()
        except KeyboardInterrupt:
            return 0
        except ConfigureFailed:
            return EXIT["config"]  # the node logged why, in one line
        except CONFIG_ERRORS as exc:
            rclpy.logging.get_logger(name).error(one_line(exc))
            return EXIT["config"]
        kind = (node.p("executor") if isinstance(node, _FlexCore)
                else getattr(node, "executor_kind", "single"))
        # A process of its own: every thread of it (the DDS threads the executor waits for
        # too) under the node's real-time settings.
        if isinstance(node, _FlexCore):
            apply_realtime(node.p("rt_priority"), node.p("cpu"), node.get_logger(),
                           whole_process=True)
        elif getattr(node, "rt_priority", 0):  # the recorder (pins itself: its `cpu`)
            apply_realtime(int(node.rt_priority), -1, node.get_logger(), whole_process=True)
        executor = make_executor(kind)
        executor.add_node(node)
        spinning.set()
        while not stop.is_set() and rclpy.ok() and not node.done:
            executor.spin_once(timeout_sec=0.1)
        return int(node.exit_code)
    except KeyboardInterrupt:
        return 0
    finally:
        spinning.set()  # a late signal must not raise inside the clean-up
        if node is not None:
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
