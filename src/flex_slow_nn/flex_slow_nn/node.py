"""The ``slow_controller`` node: the slow (rigid-motion) torque ū.

It wraps the controller of :func:`flex_slow_nn.factory.make_slow_controller` (the object the
offline loop uses): ``nn`` (SNHC: Lewis NN) or ``computed_torque`` (SCLC).

Topics
    subscribes ``joint_states`` and ``reference``; publishes ``slow_torque``
    (sensor_msgs/JointState, names ``joint1``, ``joint2``, effort = ū [N m]) stamped with
    the stamp of the state it answers; ``diagnostics`` (rate, compute time, rejected and
    duplicate messages, ``z_norm`` = ‖Ẑ‖ of the NN, deadline misses).

The plant state is rebuilt BY NAME (:func:`flex_msgs_util.stack.arm_state_from_msg`); the
controller is stepped with dt = control_period.

Timing modes
    lockstep
        ū_k is computed once the state and the reference with the SAME stamp have both
        arrived (a few stamps are buffered per input), exactly once per stamp. A repeated
        state (the plant's resend) republishes the cached ū_k without stepping the
        controller again (its weights must advance once per period).
    realtime
        ū is computed on every new ``joint_states`` with the newest reference received
        (none yet: nothing is published, counted as ``no_reference``).

Parameters (besides mode, control_period, arm_params_file, modes, diagnostics_period)
    controller : str, read-only
        ``'nn'`` or ``'computed_torque'``.
    gains : str, read-only
        ``'paper'`` or ``'tuned'`` (the NN gain set).

QoS: reliable, volatile, keep-last 10 (in realtime the subscriptions keep only the newest
sample, and ``joint_states`` carries a deadline of 5 periods, misses counted); see
:mod:`flex_msgs_util.stack`.
"""

from __future__ import annotations

import math
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns
from flex_msgs_util.stack import (
    JOINTS,
    PairingNode,
    control_qos,
    reference_from_msg,
    run_node,
    sim_time,
)

from .factory import make_slow_controller

__all__ = ["SLOW_CONTROLLERS", "SlowControllerNode", "main"]

SLOW_CONTROLLERS = ("nn", "computed_torque")


class SlowControllerNode(PairingNode):
    """Slow controller node (see the module docstring)."""

    primary = "state"

    def __init__(self, node_name="slow_controller", *, keep_history=False, **kwargs):
        super().__init__(node_name, arm=True, keep_history=keep_history, **kwargs)

    def setup(self):
        kind, gains = self.controller_choice(SLOW_CONTROLLERS, "slow")
        self.controller = make_slow_controller(kind, gains, self.arm_params)
        self.controller.reset()
        self.modes = self.arm_params.modes
        self.slots = ("state", "reference") if self.lockstep else ("state",)
        self._init_pairing()
        self.newest_reference = None
        self.no_reference = 0
        self.out_pub = self.create_publisher(JointState, "slow_torque", control_qos())
        self.subscribe_joint_states()
        self.add_input("reference", self.create_subscription(
            JointTrajectory, "reference", self._on_reference, self.sub_qos()))
        self.get_logger().info(f"ready: {self.mode}, controller {kind}, gains {gains}, "
                               f"{self.modes} modes/link")

    def _t(self, stamp_ns):
        return sim_time(stamp_ns, self.period_ns, self.control_period)

    def _reference(self, msg, stamp_ns):
        return reference_from_msg(msg, self._t(stamp_ns))

    def _on_reference(self, msg):
        if self.lockstep:
            self.receive("reference", msg, self._reference)
            return
        try:
            self.newest_reference = self._reference(msg, stamp_to_ns(msg.header.stamp))
        except ValueError as exc:  # MessageError is a ValueError
            self.reject(f"reference: {exc}")

    def compute(self, stamp_ns, state, reference=None):
        if reference is None:
            reference = self.newest_reference
            if reference is None:
                self.no_reference += 1
                return None
        u_bar = self.controller.step(state, reference, self.control_period)
        if self.keep_history:
            self.history.append({
                "stamp": stamp_ns, "u_bar": u_bar.copy(),
                "z_norm": float(getattr(self.controller, "z_norm", math.nan)),
                "e_f": getattr(self.controller, "e_f", [math.nan, math.nan])})
        return pack_joint_state(JOINTS, effort=u_bar, stamp_ns=stamp_ns)

    def diagnostic_values(self):
        z = float(getattr(self.controller, "z_norm", math.nan))
        values = [("controller", self.kind), ("gains", self.gains), ("z_norm", z),
                  ("no_reference", self.no_reference), *self.pairing_values()]
        return DiagnosticStatus.OK, f"{self.kind} running", values


def main(args=None):
    """Run the slow controller node (exit 0; 2 on a bad parameter)."""
    return run_node(SlowControllerNode, "slow_controller", args)


if __name__ == "__main__":
    sys.exit(main())
