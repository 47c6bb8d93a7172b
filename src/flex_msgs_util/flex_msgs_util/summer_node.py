"""The ``torque_summer`` node: the composite torque u = ū + u_f.

It wraps :class:`flex_msgs_util.closed_loop.TorqueSummer` (the object the offline loop
uses). Subscribes ``slow_torque`` (ū) and ``fast_torque`` (u_f), pairs them by header stamp
(a few stamps buffered per input, each stamp answered once) and publishes ``torque_cmd``
(sensor_msgs/JointState, names ``joint1``, ``joint2``, effort = u [N m]) with that stamp,
i.e. the stamp of the plant state the command answers. A repeated u_f,k (the plant resent
state k) republishes the cached command. Malformed inputs (names other than exactly
``joint1``/``joint2``, wrong lengths, non-finite values) are rejected and counted.

Parameters: mode, control_period, diagnostics_period (see
:class:`flex_msgs_util.stack.FlexNode`) and ``torque_limit`` [N m] (0 = none; clips u per
joint, like the plant's limit).

QoS: reliable keep-last 10 volatile on all three topics; in realtime the subscriptions keep
only the newest sample (see :mod:`flex_msgs_util.stack`).
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from .closed_loop import TorqueSummer
from .msgs import pack_joint_state
from .stack import JOINTS, PairingNode, control_qos, run_node, unpack_torque

__all__ = ["TorqueSummerNode", "main"]


class TorqueSummerNode(PairingNode):
    """u = ū + u_f, paired by stamp (see the module docstring)."""

    slots = ("slow", "fast")
    primary = "fast"

    def __init__(self, node_name="torque_summer", *, keep_history=False, **kwargs):
        super().__init__(node_name, keep_history=keep_history, **kwargs)

    def setup(self):
        limit = self.param("torque_limit", 0.0, "limit of u per joint [N m] (0 = none)",
                           fp_range=(0.0, 1e6))
        self.summer = TorqueSummer(limit or None)
        self.on_parameter("torque_limit", self._set_limit)
        self._init_pairing()
        self.out_pub = self.create_publisher(JointState, "torque_cmd", control_qos())
        self.add_input("slow_torque", self.create_subscription(
            JointState, "slow_torque", lambda m: self.receive("slow", m, self._torque),
            self.sub_qos()))
        self.add_input("fast_torque", self.create_subscription(
            JointState, "fast_torque", lambda m: self.receive("fast", m, self._torque),
            self.sub_qos()))
        self.get_logger().info(f"ready: {self.mode}, torque limit {limit:g} N m")

    def _set_limit(self, value):
        self.summer.torque_limit = float(value) or None

    @staticmethod
    def _torque(msg, _stamp_ns):
        return unpack_torque(msg)[1]

    def compute(self, stamp_ns, u_bar, u_f):
        u = self.summer.step(u_bar, u_f)
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "u": u.copy()})
        return pack_joint_state(JOINTS, effort=u, stamp_ns=stamp_ns)

    def diagnostic_values(self):
        return DiagnosticStatus.OK, "running", [("torque_limit", self.summer.torque_limit or 0.0),
                              *self.pairing_values()]


def main(args=None):
    """Run the torque summer node (exit 0; 2 on a bad parameter)."""
    return run_node(TorqueSummerNode, "torque_summer", args)


if __name__ == "__main__":
    sys.exit(main())
