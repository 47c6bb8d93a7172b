"""The ``lifecycle_manager`` node: brings the managed nodes up in order, and runs an
experiment on an external arm.

As nav2's lifecycle manager (``node_names``, ``autostart``), it drives the standard
services of the lifecycle nodes (:mod:`flex_msgs_util.managed`): it configures them all at
once (each designs its controller in its own process; nav2 goes one by one, which here
added the nodes' start-up times: 10 s instead of 5 on a loaded machine) and activates
them one at a time, downstream first (torque_summer, fast_controller, slow_controller,
trajectory), so that when the trajectory starts answering states everything after it
answers too. It deactivates them with the summer first, whose zero torque is the first
thing that happens. On estimates (``flexarm run --sensors FILE``) the state estimator is
one of them (``node_names``): it is activated last (it feeds the trajectory and the
controllers) and deactivated last.

``mode: startup``
    Configure and activate, then exit (0; 2 when a node's configure failed: its reason is
    logged; 1 when a node did not answer). The run script does this before it starts the
    plant.
``mode: external``
    The experiment on an arm driven by another node (``source``: the node that publishes
    ``joint_states`` and reads ``torque_cmd``, e.g. a real arm's driver; on estimates it
    publishes ``sensors`` instead: ``state_topic``). Configure; wait up
    to ``wait`` seconds for the first state from ``source`` (else exit 4 naming it);
    activate (the trajectory holds the measured posture and starts the paper motion from
    it); after ``duration`` seconds of *state* time (the stamps' time, whatever clock they
    come from, from the first state the trajectory answered) deactivate (the summer sends
    zero torque) and exit 0. A controller's fault
    (its diagnostics at ERROR with ``fault: ...``, e.g. the tracking envelope) deactivates
    and exits 3; no state for ``stall_timeout`` exits 4; SIGINT/SIGTERM deactivates and
    exits 130. The run's account (outcome, cause, state time, states seen, wall time) goes
    into its diagnostics (recorded in the bag) and ``summary_file``.
"""

from __future__ import annotations

import json
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flex_msgs_util.names import ESTIMATOR, NODES, SENSORS_TOPIC, STATE_ESTIMATE_TOPIC
from flex_msgs_util.node import EXIT, FlexNode, PeerWatch, SourceGuard, graph_missing, run_node
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import ARRIVAL_DEPTH, control_qos
from flex_msgs_util.wire import read_stamp

__all__ = ["ACTIVATE_ORDER", "CONFIGURE_ORDER", "LifecycleManager", "main"]

#: The managed nodes, in the order of the chain (configure); activation runs downstream
#: first, deactivation starts with the summer (zero torque at once).
CONFIGURE_ORDER = ("trajectory", "slow_controller", "fast_controller", "torque_summer")
#: Every node the manager may run (``node_names``): the estimator only on estimates.
KNOWN = (ESTIMATOR, *CONFIGURE_ORDER)
ACTIVATE_ORDER = ("torque_summer", "fast_controller", "slow_controller", "trajectory",
                  ESTIMATOR)
DEACTIVATE_ORDER = ("torque_summer", "trajectory", "slow_controller", "fast_controller",
                    ESTIMATOR)
#: Seconds a node may take to answer a transition (configure designs gain schedules).
ANSWER_TIMEOUT_S = 120.0


class LifecycleManager(FlexNode):
    """Sequences the managed nodes (see the module docstring)."""

    PARAMS = (
        ParamSpec("node_names", list(CONFIGURE_ORDER), "the managed nodes, in chain order",
                  read_only=True),
        ParamSpec("manager_mode", "startup", "startup: configure and activate, then exit; "
                  "external: run the experiment on the arm of `source`",
                  choices=("startup", "external"), read_only=True),
        ParamSpec("source", "plant", "external: the node that publishes joint_states",
                  read_only=True),
        ParamSpec("state_topic", "joint_states", "external: the topic of source's samples "
                  "(sensors on estimates: the state estimator reads it)",
                  choices=("joint_states", SENSORS_TOPIC), read_only=True),
        ParamSpec("wait", 30.0, "external: seconds to wait for the first state from source",
                  unit="s", lo=0.0, hi=3600.0, read_only=True),
        ParamSpec("duration", 6.0, "external: state time of the experiment after "
                  "activation", unit="s", lo=0.0, hi=1e7, read_only=True),
        ParamSpec("stall_timeout", 5.0, "external: wall seconds without a state before the "
                  "run ends as stalled", unit="s", lo=0.1, hi=3600.0, read_only=True),
        ParamSpec("summary_file", "", "external: write the run's account here as JSON",
                  read_only=True),
        ParamSpec("recorder_node", "", "external: the recorder that must subscribe to every "
                  "control topic before activation ('' = none)", read_only=True),
    )
    #: external: wall seconds the graph must be complete before activation (the last DDS
    #: matches of the recorder and the controllers complete after the graph shows them).
    SETTLE_S = 0.3

    def __init__(self, node_name="lifecycle_manager", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.names = list(self.p("node_names"))
        unknown = sorted(set(self.names) - set(KNOWN))
        if unknown:
            raise ValueError(f"node_names: unknown node(s) {unknown}; expected some of "
                             f"{list(KNOWN)}")
        self.external = self.p("manager_mode") == "external"
        self.outcome, self.cause, self.step_name = "waiting", "", "configure"
        self.first_stamp = self.last_stamp = None
        self.states = 0
        self.t_state_wall = None
        self.t0_wall = time.monotonic()
        self.t_active_wall = None
        self.exit_code = EXIT["ok"]
        self._done = False
        self._lc_clients = {n: (self.create_client(ChangeState, f"{n}/change_state"),
                             self.create_client(GetState, f"{n}/get_state"))
                         for n in self.names}
        self._queue = [("configure", n) for n in KNOWN if n in self.names]
        self._pending = []  # (transition, node, future, sent at) awaiting an answer
        self.estimated = ESTIMATOR in self.names
        self.peers = PeerWatch((*NODES, ESTIMATOR) if self.estimated else NODES,
                               self.get_name())
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 50)
        if self.external:
            self._src = self.p("source")
            self._topic = self.p("state_topic")
            self.state_sub = self.create_subscription(JointState, self._topic,
                                                      self._on_state,
                                                      control_qos(ARRIVAL_DEPTH), raw=True)
            self._guard = SourceGuard(self, self.state_sub, self._topic, self._src)
            # the motion's start: the first state the trajectory answered after activation
            self.create_subscription(JointTrajectory, "reference", self._on_reference,
                                     control_qos(), raw=True)
        self._timer = self.create_timer(0.02, self._advance, clock=self.steady)
        self.get_logger().info(
            f"ready: {self.p('manager_mode')}, nodes {self.names}"
            + (f", source {self._src}, duration {self.p('duration'):g} s" if self.external
               else ""))

    # ------------------------------------------------------------------ inputs
    def _on_state(self, data):
        try:
            stamp = read_stamp(data, "JointState")
        except ValueError:
            return
        if not self._guard.ok():  # only the source's states count
            return
        self.t_state_wall = time.monotonic()
        self.last_stamp = stamp
        if self.first_stamp is None or stamp < self.first_stamp:
            return  # before the motion's start (or a driver's restart: not counted)
        self.states += 1
        self.last_stamp_ns = stamp
        if (stamp - self.first_stamp) * 1e-9 >= self.p("duration") - 1e-9:
            self._finish("finished", "")

    def _on_reference(self, data):
        """The first reference after activation stamps the motion's start."""
        if self.first_stamp is not None or self.step_name not in ("activate", "running"):
            return
        try:
            self.first_stamp = read_stamp(data, "JointTrajectory")
        except ValueError:
            return
        self.states = 1  # the state that reference answered

    def _on_diagnostics(self, msg):
        for peer, reason in self.peers.update(msg):
            if self.step_name == "running":
                self._finish("diverged", f"{peer}: {reason}", EXIT["diverged"])

    # ------------------------------------------------------------------ sequencing
    def _send(self, transition, node):
        client = self._lc_clients[node][0]
        if not client.service_is_ready():
            return False
        tid = {"configure": Transition.TRANSITION_CONFIGURE,
               "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE}[transition]
        fut = client.call_async(ChangeState.Request(transition=Transition(id=tid)))
        self._pending.append((transition, node, fut, time.monotonic()))
        return True

    def _advance(self):
        now = time.monotonic()
        for item in list(self._pending):
            transition, node, fut, sent = item
            if not fut.done():
                if now - sent > ANSWER_TIMEOUT_S:
                    self._fail(f"{node} did not answer {transition} within "
                               f"{ANSWER_TIMEOUT_S:g} s", EXIT["failed"])
                    return
                continue
            self._pending.remove(item)
            ok = fut.result() is not None and fut.result().success
            if not ok and transition != "deactivate":
                code = EXIT["config"] if transition == "configure" else EXIT["failed"]
                self._fail(f"{transition} of {node} failed (its log says why)", code)
                return
            self.get_logger().info(f"{node}: {transition}d")
        if self._pending:
            return
        if self._queue:
            # configure goes to every node at once (each designs its own controller in its
            # own process), and so does deactivate (summer first: its zero torque leads);
            # activate one node at a time, downstream first
            batch = self._queue if self._queue[0][0] != "activate" else self._queue[:1]
            for transition, node in list(batch):
                if self._send(transition, node):
                    self._queue.remove((transition, node))
            if self._queue and not self._pending and now - self.t0_wall > ANSWER_TIMEOUT_S:
                self._fail(f"{self._queue[0][1]} offers no change_state service within "
                           f"{ANSWER_TIMEOUT_S:g} s", EXIT["failed"])
            return
        # the queue is done: the next step
        if self.step_name == "configure":
            if self.external:
                self.step_name = "wait_state"
                self._wait_from = now
                self.get_logger().info(f"configured; waiting up to {self.p('wait'):g} s for "
                                       f"the first state from {self._src}")
            else:
                self._activate(now)
        elif self.step_name == "wait_state":
            if self.last_stamp is not None and self._graph_settled(now):
                self._activate(now)
            elif now - self._wait_from > self.p("wait"):
                if self.last_stamp is None:
                    self._fail(f"no {self._topic} from {self._src} within "
                               f"{self.p('wait'):g} s (is the driver running, on this ROS "
                               "domain?)", EXIT["stalled"])
                else:
                    self._fail(f"the stack's graph is incomplete after {self.p('wait'):g} s: "
                               f"{'; '.join(self._missing)}", EXIT["stalled"])
        elif self.step_name == "activate":
            self.step_name = "running"
            self.t_active_wall = now
            self.outcome = "running"
            if not self.external:
                self.get_logger().info("all nodes active")
                self._done = True
            else:
                self.get_logger().info(f"all nodes active: the motion starts from the "
                                       f"measured posture; {self.p('duration'):g} s of "
                                       "state time")
        elif self.step_name == "running" and self.external:
            last = self.t_state_wall or self.t_active_wall
            if now - last > self.p("stall_timeout"):
                self._finish("stalled", f"no {self._topic} from {self._src} for "
                             f"{self.p('stall_timeout'):g} s", EXIT["stalled"])
        elif self.step_name == "deactivate":
            self._done = True

    def _graph_settled(self, now) -> bool:
        """External: every control topic has its publisher and subscribers (the recorder
        among them), for :attr:`SETTLE_S`: nothing the motion publishes is lost."""
        needs = [("reference", 1, 1), ("slow_torque", 1, 2), ("fast_torque", 1, 1),
                 ("torque_cmd", 1, 1)]
        if self.estimated:  # the estimator reads the samples, the controllers its estimate
            needs += [(self._topic, 1, 1), (STATE_ESTIMATE_TOPIC, 1, 3)]
        else:
            needs.append((self._topic, 1, 3))
        self._missing = graph_missing(self, needs, self.p("recorder_node"))
        if self._missing:
            self._settled_since = None
            return False
        if getattr(self, "_settled_since", None) is None:
            self._settled_since = now
        return now - self._settled_since >= self.SETTLE_S

    def _activate(self, now):
        self.step_name = "activate"
        self._queue = [("activate", n) for n in ACTIVATE_ORDER if n in self.names]

    def _finish(self, outcome, cause, code=EXIT["ok"]):
        """End the run: deactivate everything (summer first), then exit with ``code``."""
        if self.step_name in ("deactivate", "done"):
            return
        self.outcome, self.cause, self.exit_code = outcome, cause, code
        log = self.get_logger().info if outcome == "finished" else self.get_logger().error
        log(f"experiment {outcome}" + (f": {cause}" if cause else "")
            + f"; {self.states} states, {self.state_time():.3f} s of state time")
        self.step_name = "deactivate"
        self._queue = [("deactivate", n) for n in DEACTIVATE_ORDER if n in self.names]
        self._write_summary()
        self.publish_diagnostics()

    def _fail(self, why, code):
        self.get_logger().error(why)
        outcome = "stalled" if code == EXIT["stalled"] else "failed"
        if self.step_name == "running" or self.step_name == "activate":
            self._finish(outcome, why, code)
            return
        self.outcome, self.cause, self.exit_code = outcome, why, code
        self._write_summary()
        self.publish_diagnostics()
        self._done = True

    # ------------------------------------------------------------------ account
    def state_time(self) -> float:
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return (self.last_stamp - self.first_stamp) * 1e-9

    def account(self) -> dict:
        wall = (time.monotonic() - self.t_active_wall) if self.t_active_wall else math.nan
        st = self.state_time()
        return {"mode": "external" if self.external else "startup", "outcome": self.outcome,
                "cause": self.cause, "t_event_s": st, "steps": self.states,
                "sim_time_s": st, "wall_s": wall, "rtf": st / wall if wall > 0 else math.nan,
                "source": getattr(self, "_src", ""), "first_stamp_ns": self.first_stamp,
                "last_stamp_ns": self.last_stamp}

    def _write_summary(self):
        path = self.p("summary_file")
        if path and self.external:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(self.account(), fh, indent=2, default=str)

    @property
    def done(self):
        return self._done and not self._pending and not self._queue

    def diagnostic_values(self):
        a = self.account()
        level = DiagnosticStatus.OK if a["outcome"] in ("waiting", "running", "finished",
                                                        "stopped") else DiagnosticStatus.ERROR
        return level, f"{a['mode']}: {a['outcome']}", [(k, v) for k, v in a.items()]


def main(args=None):
    """Run the lifecycle manager (exit codes: see the module docstring)."""
    return run_node(LifecycleManager, "lifecycle_manager", args)


if __name__ == "__main__":
    sys.exit(main())
