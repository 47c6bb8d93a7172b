"""Lifecycle-managed stack nodes: :class:`ManagedNode` and :class:`PairingNode`.

The trajectory, the slow and fast controllers and the torque summer are rclpy lifecycle
nodes (``rclpy.lifecycle.LifecycleNode``: the standard ``~/change_state``,
``~/get_state``, ``~/get_available_states``, ``~/get_available_transitions`` services and
``~/transition_event``), as ros2_control's controllers are:

* construction declares the parameters only (their schema, checked at once: a bad
  parameter file still stops start-up with one line);
* ``configure`` reads the parameters, builds and checks the controller, designs its gains
  and creates the node's publishers, subscriptions and timers (:meth:`ManagedNode.setup`);
  a failure leaves the node unconfigured with one log line;
* ``activate`` lets the node answer (:meth:`ManagedNode.activate`: the trajectory holds
  the measured posture); ``deactivate`` stops it answering (:meth:`ManagedNode.deactivate`:
  the summer sends zero torque); ``cleanup`` destroys what ``configure`` created;
  ``shutdown`` from any state deactivates first.

A node started alone (``ros2 run``, its executable) configures and activates itself when
its ``autostart`` parameter is true (the default, as nav2's lifecycle manager does); the
run script and ``flexarm run`` set it false and sequence the nodes themselves
(:mod:`flex_bringup.lifecycle_manager`).

A transition that is not allowed from the current state is refused with one log line and
the node lives on: in Jazzy's rclpy such a ``change_state`` request raises ``RCLError``
inside the service callback and kills the node (rclpy#1209, fixed only on rolling);
:meth:`ManagedNode._LifecycleNodeMixin__change_state` checks the transition first.

:class:`PairingNode` answers each stamp once from inputs paired by stamp, counts a stamp
that goes back on an input as a restart of its source (it starts pairing over), and
watches its inputs: no input for ``state_timeout`` (real time only) raises the node's
``on_input_lost`` (the summer: zero torque; the controllers: ERROR in diagnostics).
"""

from __future__ import annotations

import time

import lifecycle_msgs.msg
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from .msgs import MessageError, stamp_to_ns
from .node import CONFIG_ERRORS, ConfigureFailed, StampMatcher, _FlexCore, one_line
from .params import ParamSpec
from .stats import DurationStats
from .wire import read_stamp

__all__ = ["MANAGED_PARAMS", "ManagedNode", "PairingNode", "TRANSITIONS"]

#: Parameters of every managed node.
MANAGED_PARAMS = (
    ParamSpec("autostart", True, "configure and activate at start-up (false: wait for a "
              "lifecycle manager, e.g. the run script, to do it)", read_only=True),
    ParamSpec("state_timeout", 0.05, "real time: no input for this long is a lost state "
              "(the summer sends zero torque, the controllers report ERROR; 0 = off)",
              unit="s", lo=0.0, hi=60.0, read_only=True),
)

#: Transition labels of ``flexarm lifecycle set`` -> lifecycle_msgs Transition ids.
TRANSITIONS = {
    "configure": lifecycle_msgs.msg.Transition.TRANSITION_CONFIGURE,
    "cleanup": lifecycle_msgs.msg.Transition.TRANSITION_CLEANUP,
    "activate": lifecycle_msgs.msg.Transition.TRANSITION_ACTIVATE,
    "deactivate": lifecycle_msgs.msg.Transition.TRANSITION_DEACTIVATE,
    "shutdown": lifecycle_msgs.msg.Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
}


class ManagedNode(_FlexCore, LifecycleNode):
    """Base of the lifecycle-managed stack nodes (see the module docstring).

    Subclasses implement :meth:`setup` (everything ``configure`` creates) and may
    implement :meth:`activate`, :meth:`deactivate` and :meth:`cleanup_hook`.

    Parameters
    ----------
    node_name : str
    keep_history : bool
        Keep every output in :attr:`history` (in-process runs and tests).
    chained : bool
        Chained deployment: no control-path subscriptions (a loop calls the core).
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.
    """

    active = False
    _configuring = False  # True while configure creates the node's entities

    @classmethod
    def param_specs(cls) -> tuple:
        return super().param_specs() + MANAGED_PARAMS

    def __init__(self, node_name, *, keep_history: bool = False, chained: bool = False,
                 **kwargs):
        self._created = []
        LifecycleNode.__init__(self, node_name, **kwargs)
        self._created = []  # entities configure created (cleanup destroys them)
        self.configure_error = ""
        try:
            self._flex_init(keep_history, chained)
            self.configured = False
            if self.p("autostart"):
                self.trigger_configure()
                if not self.configured:
                    raise ConfigureFailed(self.configure_error or "configure failed")
                self.trigger_activate()
            else:
                self.get_logger().info("unconfigured: autostart is false, waiting for a "
                                       "lifecycle manager to configure and activate it")
        except BaseException:
            self.destroy_node()
            raise

    # ------------------------------------------------------------------ entities
    def create_publisher(self, *args, **kwargs) -> Publisher:
        pub = super().create_publisher(*args, **kwargs)
        if self._configuring:
            self._created.append(pub)
        return pub

    def create_subscription(self, *args, **kwargs) -> Subscription:
        sub = super().create_subscription(*args, **kwargs)
        if self._configuring:
            self._created.append(sub)
        return sub

    def create_timer(self, *args, **kwargs) -> Timer:
        timer = super().create_timer(*args, **kwargs)
        if self._configuring:
            self._created.append(timer)
        return timer

    def _destroy_created(self) -> None:
        for entity in reversed(self._created):
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
        self._created = []
        self._inputs = []
        self._source_guards = {}
        self._inputs_timer = None
        self.inputs_connected = False

    # ------------------------------------------------------------------ hooks
    def activate(self) -> None:
        """Start answering (override: e.g. hold the measured posture)."""

    def deactivate(self) -> None:
        """Stop answering (override: e.g. send zero torque)."""

    def cleanup_hook(self) -> None:
        """Forget what configure built, besides the entities (override)."""

    # ------------------------------------------------------------------ transitions
    def _LifecycleNodeMixin__change_state(self, transition_id: int):
        """Refuse, with one log line, a transition the current state does not allow.

        rclpy#1209: in Jazzy an invalid transition requested through ``~/change_state``
        raises ``RCLError`` in the service callback and kills the node. The transitions
        allowed now are read from the state machine before asking it.
        """
        allowed = {t[0] for t in self._state_machine.available_transitions}
        if transition_id not in allowed:
            label = next((k for k, v in TRANSITIONS.items() if v == transition_id),
                         str(transition_id))
            self.get_logger().warning(
                f"transition {label!r} refused: not allowed from state "
                f"{self.lifecycle_label()!r} (allowed: "
                f"{', '.join(sorted(t[1] for t in self._state_machine.available_transitions))})")
            return TransitionCallbackReturn.FAILURE
        change = super()._LifecycleNodeMixin__change_state
        return change(transition_id)

    def lifecycle_label(self) -> str:
        return self._state_machine.current_state[1]

    def on_configure(self, state) -> TransitionCallbackReturn:
        self._configuring = True
        try:
            self.setup()
        except CONFIG_ERRORS as exc:
            self.configure_error = one_line(exc)
            self.get_logger().error(f"configure failed: {self.configure_error}")
            self._configuring = False
            self._destroy_created()
            self.cleanup_hook()
            return TransitionCallbackReturn.FAILURE
        finally:
            self._configuring = False
        self.configure_error = ""
        self.configured = True
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.fault = self.alarm = ""
        self.activate()
        self.active = True
        self.get_logger().info("activated")
        self.publish_diagnostics()
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.deactivate()
        self.get_logger().info("deactivated")
        self.publish_diagnostics()
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._destroy_created()
        self.cleanup_hook()
        self.configured = False
        self.get_logger().info("cleaned up")
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self.deactivate()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        """Deactivate first (a signal or the end of a run: the summer's zero torque goes out
        before its publisher is gone)."""
        if getattr(self, "active", False) and getattr(self, "configured", False):
            self.active = False
            try:
                self.deactivate()
            except Exception as exc:  # noqa: BLE001 - shutting down: log and go on
                self.get_logger().error(f"deactivate on shutdown failed: {one_line(exc)}")
        result = super().destroy_node()
        # rclpy 7.1.6's LifecycleNode does not destroy its state machine, which holds the
        # rcl node: the node stayed in the graph until the context shut down (a test that
        # built and destroyed nodes in-process left them on its domain, and the next run
        # there was refused as "already has stack nodes"). Destroy it here.
        machine = getattr(self, "_state_machine", None)
        if machine is not None:
            machine.destroy_when_not_in_use()
        return result


class PairingNode(ManagedNode):
    """A managed node that answers each stamp once, from inputs paired by stamp.

    Subclasses set :attr:`slots` (the matched inputs) and :attr:`primary` (the input whose
    repetition makes the node publish its cached answer again: the last one to arrive in
    lockstep), call :meth:`add_paired_input` for each and implement :meth:`compute`
    ``(stamp_ns, *values) -> bytes, message or None``; ``self.out_pub`` is the output
    publisher. The inputs arrive serialized (raw subscriptions, read with
    :mod:`flex_msgs_util.wire`); the answer is published and cached as ``compute`` returns
    it (the stack's nodes return bytes). A gap of more than one period between consecutive
    answered stamps is counted (``gaps``: states the node never saw or could not pair).

    Any clock: the stamps may come from any clock (the simulator's ``k * period`` from 0, a
    driver's wall clock, sim time). A stamp on :attr:`watch_slot` older than the last one
    answered is a restart of its source (a driver restarted): counted (``restarts``),
    logged, and the pairing starts over (a single publisher's messages arrive in order, so
    this never happens otherwise; a resend repeats the stamp, it does not go back). The
    interval between answered stamps is measured (``interval_p50_ms``,
    ``interval_p99_ms``) and an interval outside [0.5, 2] control periods is counted
    (``intervals_out_of_band``); the laws that integrate keep ``dt = control_period``
    (measured as good as the measured interval under ±30 % jitter: docs/HARDWARE.md).

    Watch: :attr:`watch_slot` names the input whose arrival is watched in real time: none
    for ``state_timeout`` calls :meth:`on_input_lost` once (and :meth:`on_input_back` when
    it returns).
    """

    slots: tuple = ()
    primary: str = ""
    watch_slot: str = ""
    #: Intervals inside [lo, hi] control periods count as in the band.
    BAND = (0.5, 2.0)

    def _init_pairing(self):
        self._slot_types = {}
        self.matcher = StampMatcher(self.slots)
        self.compute_stats = DurationStats()
        self.interval_stats = DurationStats()
        self._last_in = {}  # slot -> newest stamp seen on it
        self._watch = None
        self.input_lost = False
        timeout = float(self.p("state_timeout"))
        if self.watch_slot and timeout > 0 and not self.lockstep and not self.chained:
            self._watch = self.create_timer(timeout, self._on_watch, clock=self.steady)
            self._watch.cancel()  # armed by the first input

    def cleanup_hook(self):
        self._watch = None

    def add_paired_input(self, slot, topic, msg_type, parse, *, from_plant=False):
        """Subscribe ``topic`` (raw) as the input ``slot``; ``parse(data, stamp_ns)`` ->
        value, with ``data`` the serialized message (``bytes``)."""
        self._slot_types[slot] = msg_type.__name__
        if self.chained:
            return None
        return self.add_input(topic, msg_type, lambda m: self.receive(slot, m, parse),
                              from_plant=from_plant, raw=True)

    # ------------------------------------------------------------------ watch
    def _on_watch(self):
        self._watch.cancel()
        if not self.active or self.input_lost:
            return
        self.input_lost = True
        self.on_input_lost(float(self.p("state_timeout")))

    def on_input_lost(self, seconds: float) -> None:
        """No input on :attr:`watch_slot` for ``seconds`` (override)."""
        self.alarm = f"state lost: no {self.watch_slot} input for {seconds:g} s"
        self.get_logger().error(self.alarm)
        self.publish_diagnostics()

    def on_input_back(self) -> None:
        """Inputs returned after :meth:`on_input_lost` (override)."""
        self.get_logger().info(f"{self.watch_slot} inputs back: answering again")
        self.alarm = ""
        self.publish_diagnostics()

    def deactivate(self):
        if self._watch is not None:
            self._watch.cancel()
        self.input_lost = False
        self.alarm = ""

    # ------------------------------------------------------------------ inputs
    def receive(self, slot, msg, parse):
        """Handle one input message (serialized ``bytes``, or a typed message): dedupe,
        parse (reject on error), pair, answer."""
        t_in = time.monotonic_ns()
        try:
            stamp_ns = (read_stamp(msg, self._slot_types.get(slot, "message"))
                        if isinstance(msg, bytes)
                        else stamp_to_ns(msg.header.stamp))
        except MessageError as exc:
            self.reject(f"{slot}: {exc}")
            return
        if slot == self.watch_slot:
            last = self.matcher.last_answered
            if last is not None and stamp_ns < last:
                self.restart(slot, stamp_ns, last)
            if self._watch is not None:
                self._watch.reset()
                if self.input_lost:
                    self.input_lost = False
                    self.on_input_back()
        self._last_in[slot] = stamp_ns
        if self.matcher.answered(stamp_ns):
            self.counts["duplicates"] += 1
            cached = self.matcher.cached(stamp_ns)
            if slot == self.primary and cached is not None:
                self.out_pub.publish(cached)
            return
        try:
            value = parse(msg, stamp_ns)
        except (MessageError, ValueError) as exc:
            self.reject(f"{slot}: {exc}")
            return
        values = self.matcher.put(slot, stamp_ns, value)
        if values is None:
            return
        last = self.matcher.last_answered
        try:
            out = self.compute(stamp_ns, *values)
        except (ValueError, FloatingPointError) as exc:
            self.reject(f"{slot} stamped {stamp_ns} ns: {exc}")
            return
        if out is None:
            return
        self.out_pub.publish(out)
        self.matcher.remember(stamp_ns, out)
        self.last_stamp_ns = stamp_ns
        if last is not None:
            self._interval(stamp_ns - last)
        self.counts["processed"] += 1
        self.compute_stats.add(time.monotonic_ns() - t_in)

    def _interval(self, interval_ns: int) -> None:
        if interval_ns > self.period_ns:
            self.counts["gaps"] += interval_ns // self.period_ns - 1
        self.interval_stats.add(interval_ns)
        lo, hi = self.BAND
        if not lo * self.period_ns <= interval_ns <= hi * self.period_ns:
            self.counts["intervals_out_of_band"] += 1

    def restart(self, slot, stamp_ns, last_ns) -> None:
        """A stamp on ``slot`` older than the last one answered: its source restarted
        (count, log, start pairing over)."""
        self.count("restarts", f"{slot} stamped {stamp_ns} ns is older than the last "
                   f"answered {last_ns} ns: its source restarted; pairing starts over")
        self.matcher = StampMatcher(self.slots)
        self._last_in = {}

    def compute(self, stamp_ns, *values):  # pragma: no cover - abstract
        raise NotImplementedError

    def pairing_values(self):
        """Diagnostics shared by the pairing nodes."""
        c = self.compute_stats.summary_ms()
        iv = self.interval_stats.summary_ms()
        return [("compute_p50_ms", c["p50"]), ("compute_max_ms", c["max"]),
                ("unmatched_dropped", self.matcher.dropped),
                ("interval_p50_ms", iv["p50"]), ("interval_p99_ms", iv["p99"]),
                ("intervals_out_of_band", self.counts["intervals_out_of_band"]),
                ("restarts", self.counts["restarts"])]
