"""The ``torque_summer`` node: the composite torque u = ū + u_f.

It wraps :class:`flex_msgs_util.summer.TorqueSummer` (the object the offline loop uses).
Subscribes ``slow_torque`` (ū) and ``fast_torque`` (u_f), pairs them by header stamp (a few
stamps buffered per input, each stamp answered once) and publishes ``torque_cmd``
(sensor_msgs/JointState, names ``joint1``, ``joint2``, effort = u [N m]) with that stamp,
the stamp of the plant state the command answers. A repeated u_f,k (the plant resent state
k) republishes the cached command. Inputs arrive and the command leaves as serialized CDR
(:mod:`flex_msgs_util.wire`; the topics stay typed), read by joint name. Malformed inputs
are rejected and counted; inputs from any node but ``source.slow_torque`` /
``source.fast_torque`` are refused and counted.

A lifecycle node (:mod:`flex_msgs_util.managed`): it answers only while active. Whenever it
stops commanding in real time, it says so with a zero torque: on ``deactivate`` (and on
shutdown, e.g. a signal, which deactivates first), and when no ``fast_torque`` arrived for
``state_timeout`` (the states were lost, or a controller stopped: the controllers then
report ERROR). The zero command carries the stamp of the newest input, so a driver that
applies the newest command (and the simulator, which accepts a command for the newest
state it answered) applies it at once.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from .managed import PairingNode
from .node import run_node, source_param
from .params import ParamSpec
from .qos import control_qos
from .summer import TorqueSummer
from .wire import torque_layout, torque_reader

__all__ = ["TorqueSummerNode", "main"]


class TorqueSummerNode(PairingNode):
    """u = ū + u_f, paired by stamp (see the module docstring)."""

    PARAMS = (
        ParamSpec("torque_limit", 0.0, "saturation of u per joint (0 = none; the plant "
                  "enforces the actuator limits itself)", unit="N m", lo=0.0, hi=1e6,
                  read_only=True),
        source_param("slow_torque"),
        source_param("fast_torque"),
    )
    slots = ("slow", "fast")
    primary = "fast"
    watch_slot = "fast"

    def __init__(self, node_name="torque_summer", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        limit = self.p("torque_limit")
        self.summer = TorqueSummer(limit or None)
        self._init_pairing()
        self._layout = torque_layout()
        self.out_pub = self.create_publisher(JointState, "torque_cmd", control_qos())
        for slot, topic in (("slow", "slow_torque"), ("fast", "fast_torque")):
            reader = torque_reader()  # one per input: each learns its publisher's layout
            self.add_paired_input(slot, topic, JointState,
                                  lambda data, _stamp, r=reader: r.read(data)[1])
        self.get_logger().info(f"ready: {self.mode}, torque limit {limit:g} N m")

    def send_zero(self, why: str) -> None:
        """Publish u = 0, stamped like the newest input (see the module docstring)."""
        stamp = max(self._last_in.values(), default=self.last_stamp_ns or 0)
        self.out_pub.publish(self._layout.encode(stamp, [0.0, 0.0]))
        self.counts["zero_commands"] += 1
        self.get_logger().warning(f"zero torque sent ({why})")

    def deactivate(self):
        super().deactivate()
        if not self.lockstep:  # a lockstep plant holds nothing: its state was answered
            self.send_zero("deactivated")

    def on_input_lost(self, seconds):
        self.alarm = f"state lost: no fast_torque input for {seconds:g} s: zero torque"
        self.send_zero(f"no input for {seconds:g} s")
        self.publish_diagnostics()

    def step(self, stamp_ns, u_bar, u_f):
        """The core call: u [N m] for one stamp (recorded with ``keep_history``)."""
        u = self.summer.step(u_bar, u_f)
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "u": u.copy()})
        return u

    def pack(self, stamp_ns, u) -> bytes:
        """The ``torque_cmd`` message of u (serialized)."""
        return self._layout.encode(stamp_ns, u)

    def compute(self, stamp_ns, u_bar, u_f):
        return self.pack(stamp_ns, self.step(stamp_ns, u_bar, u_f))

    def diagnostic_values(self):
        return DiagnosticStatus.OK, "running", [
            ("torque_limit", self.summer.torque_limit or 0.0),
            ("zero_commands", self.counts["zero_commands"]), *self.pairing_values()]


def main(args=None):
    """Run the torque summer node (exit 0; 2 on a bad parameter)."""
    return run_node(TorqueSummerNode, "torque_summer", args)


if __name__ == "__main__":
    sys.exit(main())
