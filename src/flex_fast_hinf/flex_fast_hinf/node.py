"""The ``fast_controller`` node: the fast (vibration) torque u_f.

It wraps the controller of :func:`flex_fast_hinf.core.make_fast_controller` (the object the
offline loop uses): ``hinf`` (SNHC: scheduled H∞ state feedback) or ``lqr`` (SCLC).

Topics
    subscribes ``joint_states`` and ``slow_torque``; publishes ``fast_torque``
    (sensor_msgs/JointState, names ``joint1``, ``joint2``, effort = u_f [N m]) stamped with
    the stamp of the state it answers; ``diagnostics`` (rate, compute time, rejected and
    duplicate messages, ``gamma`` = the γ of the H∞ design in use, NaN for LQR).

Matching (both modes)
    u_f,k is computed once the state and ū with the SAME stamp have both arrived (a few
    stamps buffered per input), exactly once per stamp; a repeated ū_k (the plant resent
    state k and the slow controller answered it again) republishes the cached u_f,k. The
    plant state is rebuilt BY NAME; dt = control_period.

Parameters (besides mode, control_period, arm_params_file, modes, diagnostics_period)
    controller : str, read-only
        ``'hinf'`` or ``'lqr'``.
    gains : str, read-only
        ``'paper'`` or ``'tuned'`` (the H∞ weight set).

QoS: reliable, volatile, keep-last 10 (in realtime the subscriptions keep only the newest
sample, and ``joint_states`` carries a deadline of 5 periods, misses counted); see
:mod:`flex_msgs_util.stack`.
"""

from __future__ import annotations

import math
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from flex_msgs_util.msgs import pack_joint_state
from flex_msgs_util.stack import (
    JOINTS,
    PairingNode,
    control_qos,
    run_node,
    unpack_torque,
)

from .core import make_fast_controller

__all__ = ["FAST_CONTROLLERS", "FastControllerNode", "main"]

FAST_CONTROLLERS = ("hinf", "lqr")


class FastControllerNode(PairingNode):
    """Fast controller node (see the module docstring)."""

    slots = ("state", "slow")
    primary = "slow"

    def __init__(self, node_name="fast_controller", *, keep_history=False, **kwargs):
        super().__init__(node_name, arm=True, keep_history=keep_history, **kwargs)

    def setup(self):
        kind, gains = self.controller_choice(FAST_CONTROLLERS, "fast")
        self.controller = make_fast_controller(kind, gains, self.arm_params)
        self.controller.reset()
        self.modes = self.arm_params.modes
        self._init_pairing()
        self.out_pub = self.create_publisher(JointState, "fast_torque", control_qos())
        self.subscribe_joint_states()
        self.add_input("slow_torque", self.create_subscription(
            JointState, "slow_torque", lambda m: self.receive("slow", m, self._slow),
            self.sub_qos()))
        self.get_logger().info(f"ready: {self.mode}, controller {kind}, gains {gains}, "
                               f"{self.modes} modes/link")

    @staticmethod
    def _slow(msg, _stamp_ns):
        return unpack_torque(msg)[1]

    def compute(self, stamp_ns, state, u_bar):
        u_f = self.controller.step(state, u_bar, self.control_period)
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "u_f": u_f.copy(),
                                 "gamma": float(self.controller.gamma)})
        return pack_joint_state(JOINTS, effort=u_f, stamp_ns=stamp_ns)

    def diagnostic_values(self):
        gamma = float(getattr(self.controller, "gamma", math.nan))
        values = [("controller", self.kind), ("gains", self.gains), ("gamma", gamma),
                  *self.pairing_values()]
        return DiagnosticStatus.OK, f"{self.kind} running", values


def main(args=None):
    """Run the fast controller node (exit 0; 2 on a bad parameter or a failed design)."""
    return run_node(FastControllerNode, "fast_controller", args)


if __name__ == "__main__":
    sys.exit(main())
