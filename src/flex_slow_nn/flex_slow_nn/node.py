"""The ``slow_controller`` node: the slow (rigid-motion) torque ū.

It wraps the controller of :func:`flex_slow_nn.factory.make_slow_controller` (the object the
offline loop uses): ``nn`` (SNHC: Lewis NN), ``computed_torque`` (SCLC) or ``pd`` (the NN
off). Subscribes ``joint_states`` and ``reference``, pairs them by stamp (a few stamps
buffered per input) and answers each stamp exactly once with ``slow_torque``
(sensor_msgs/JointState, names ``joint1``, ``joint2``, effort = ū [N m]) stamped like the
state; a repeated state (the plant's resend) republishes the cached ū without stepping the
controller again (its weights advance once per period). The controller is stepped with
dt = control_period and sees the link angles θ or, with ``feedback: rotor``, the rotor
angles α. The inputs arrive and ``slow_torque`` leaves as serialized CDR
(:mod:`flex_msgs_util.wire`; the topics stay typed), read by joint name.

Envelope: a tracking error |θd − θ| beyond ``tracking_error_max`` is a fault: diagnostics
ERROR at once, no answer any more, and the plant ends the run as diverged at that state.

Monitoring: every ``monitor_period`` of sim time the node publishes ``tracking_error``
(sensor_msgs/JointState, names ``joint1``, ``joint2``, position e = θd − θ [rad], velocity
ė = θ̇d − θ̇ [rad/s], stamped like the state), which no other topic carries in a form a plot
can show. :meth:`SlowControllerNode.step` keeps the error of a monitored stamp and
:meth:`SlowControllerNode.pack` publishes it beside ū, so the chained deployment (its loop
calls ``step``, its publisher side ``pack``) publishes it off the loop as the others do.
"""

from __future__ import annotations

import collections
import copy
import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flex_msgs_util.managed import PairingNode
from flex_msgs_util.names import DEFAULT_GAINS, FEEDBACK, GAIN_SETS, JOINTS, SLOW_CONTROLLERS
from flex_msgs_util.node import run_node, source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import MONITOR_QOS, control_qos
from flex_msgs_util.wire import JointStateLayout, torque_layout
from flex_plant_sim.envelope import Envelope
from flex_plant_sim.interface import ARM_PARAMS, load_arm, state_reader
from flex_plant_sim.types import ArmState, state_slices
from flex_trajectory.core import Reference
from flex_trajectory.interface import reference_from_values, reference_reader, sample_time

from .factory import SensorView, make_slow_controller

__all__ = ["MONITOR_BACKLOG", "SlowControllerNode", "main"]

#: Monitored stamps kept until their ``tracking_error`` is published (more than the chained
#: publisher side's lag in periods, flex_bringup.chained.QUEUE_PERIODS).
MONITOR_BACKLOG = 4096


class SlowControllerNode(PairingNode):
    """Slow controller node (see the module docstring)."""

    PARAMS = (*ARM_PARAMS,
              ParamSpec("controller", "nn", "slow controller: nn (SNHC), computed_torque "
                        "(SCLC) or pd (NN off)", choices=SLOW_CONTROLLERS, read_only=True),
              ParamSpec("gains", DEFAULT_GAINS, "controller parameter set", choices=GAIN_SETS,
                        read_only=True),
              ParamSpec("feedback", "link", "what the slow loop closes on: link angle θ or "
                        "rotor angle α", choices=FEEDBACK, read_only=True),
              ParamSpec("nn_seed", -1, "seed of random initial NN weights V̂(0) (-1 = the "
                        "set's default)", lo=-1, hi=2**31 - 1, read_only=True),
              ParamSpec("tracking_error_max", 0.5, "tracking envelope |θd − θ|", unit="rad",
                        lo=1e-6, hi=1e3, read_only=True),
              ParamSpec("monitor_period", 0.01, "sim time between tracking_error messages",
                        unit="s", lo=1e-5, hi=10.0, read_only=True),
              source_param("joint_states"), source_param("reference"))
    slots = ("state", "reference")
    primary = "state"
    watch_slot = "state"

    def __init__(self, node_name="slow_controller", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.arm = load_arm(self)
        self.kind, self.gains, self.feedback = (self.p("controller"), self.p("gains"),
                                                self.p("feedback"))
        seed = self.p("nn_seed")
        options = {"seed": seed} if seed >= 0 and self.kind in ("nn", "pd") else {}
        self.controller = make_slow_controller(self.kind, self.gains, self.arm, **options)
        self.controller.reset()
        self.warm_up("the slow controller", self._warm_step)
        self.envelope = Envelope(tracking_error=self.p("tracking_error_max"))
        self._init_pairing()
        self._state_reader = state_reader(self.arm.modes)
        self._ref_reader = reference_reader()
        self._layout = torque_layout()
        self._error_layout = JointStateLayout(JOINTS, fields=("position", "velocity"))
        self.out_pub = self.create_publisher(JointState, "slow_torque", control_qos())
        self.error_pub = self.create_publisher(JointState, "tracking_error", MONITOR_QOS)
        self._monitor_every = max(1, int(round(self.p("monitor_period")
                                               / self.control_period)))
        # (stamp, e, ė) of monitored stamps: step() appends (the chained loop thread),
        # pack() takes (the publisher side, which may lag the loop by up to 2000 periods in
        # lockstep); bounded above that, so stamps never packed cannot pile up.
        self._monitored = collections.deque(maxlen=MONITOR_BACKLOG)
        self.add_paired_input("state", "joint_states", JointState, self._state,
                              from_plant=True)
        self.add_paired_input("reference", "reference", JointTrajectory, self._reference)
        self.get_logger().info(f"ready: {self.mode}, controller {self.kind}, gains "
                               f"{self.gains}, feedback {self.feedback}, {self.arm.modes} "
                               "modes/link")

    def _warm_step(self):
        """One step of a copy of the controller (a reference off the state, so the NN
        adapts: every kernel of a real step runs)."""
        n = state_slices(self.arm.modes)["alpha_dot"].stop
        state = ArmState.from_vector(np.zeros(n), self.arm.modes)
        ref = Reference(0.0, np.array([0.1, 0.05]), np.zeros(2), np.zeros(2))
        copy.deepcopy(self.controller).step(SensorView(state, self.feedback), ref,
                                            self.control_period)

    def activate(self):
        self._origin_ns = None  # the first state after activation: motion time 0

    def restart(self, slot, stamp_ns, last_ns):
        super().restart(slot, stamp_ns, last_ns)
        self._origin_ns = None

    def _t(self, stamp_ns):
        """Motion time [s] of a stamp (from the first state after activation; it labels
        the state and the fault messages, the laws use ``control_period``)."""
        if getattr(self, "_origin_ns", None) is None:
            self._origin_ns = stamp_ns
        return sample_time(stamp_ns - self._origin_ns, self.period_ns, self.control_period)

    def _state(self, data, stamp_ns):
        x = self._state_reader.read(data)[1]
        return ArmState.from_vector(x, self.arm.modes, self._t(stamp_ns))

    def _reference(self, data, stamp_ns):
        return reference_from_values(self._ref_reader.read(data)[1], self._t(stamp_ns))

    def step(self, stamp_ns, state, reference):
        """The core call: ū [N m] for one stamp; a tracking error beyond the envelope is
        reported as a fault (recorded with keep_history)."""
        u_bar = self.controller.step(SensorView(state, self.feedback), reference,
                                     self.control_period)
        e = reference.pos - state.theta
        if (stamp_ns // self.period_ns) % self._monitor_every == 0:
            self._monitored.append((stamp_ns, e, reference.vel - state.theta_dot))
        why = self.envelope.check_tracking(e)
        if why:
            self.report_fault(f"{why} at t = {state.t:.3f} s")
        if self.keep_history:
            c = self.controller
            self.history.append({
                "stamp": stamp_ns, "u_bar": u_bar.copy(),
                "z_norm": float(getattr(c, "z_norm", math.nan)),
                "e_f": np.asarray(getattr(c, "e_f", [math.nan, math.nan]), float),
                "w_norm": float(getattr(c, "w_norm", math.nan)),
                "v_norm": float(getattr(c, "v_norm", math.nan)),
                "f_hat": np.asarray(getattr(c, "f_hat", [math.nan, math.nan]), float)})
        return u_bar

    def pack(self, stamp_ns, u_bar) -> bytes:
        """The ``slow_torque`` message of ū (serialized); at a monitored stamp, first
        publishes its ``tracking_error`` (kept by :meth:`step`)."""
        queue = self._monitored
        while queue and queue[0][0] < stamp_ns:  # stamps never packed (dropped periods)
            queue.popleft()
        if queue and queue[0][0] == stamp_ns:
            _, e, e_dot = queue.popleft()
            self.error_pub.publish(self._error_layout.encode(stamp_ns, e, e_dot))
        return self._layout.encode(stamp_ns, u_bar)

    def compute(self, stamp_ns, state, reference):
        if self.fault:  # no answer after a fault: the plant ends the run at this state
            return None
        u_bar = self.step(stamp_ns, state, reference)
        return None if self.fault else self.pack(stamp_ns, u_bar)

    def diagnostic_values(self):
        z = float(getattr(self.controller, "z_norm", math.nan))
        values = [("controller", self.kind), ("gains", self.gains),
                  ("feedback", self.feedback), ("z_norm", z), *self.pairing_values()]
        return DiagnosticStatus.OK, f"{self.kind} running", values


def main(args=None):
    """Run the slow controller node (exit 0; 2 on a bad parameter)."""
    return run_node(SlowControllerNode, "slow_controller", args)


if __name__ == "__main__":
    sys.exit(main())
