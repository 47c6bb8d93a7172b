"""The ``fast_controller`` node: the fast (vibration) torque u_f.

It wraps the controller of :func:`flex_fast_hinf.core.make_fast_controller` (the object the
offline loop uses): ``hinf`` (SNHC: scheduled H∞ state feedback), ``lqr`` (SCLC) or
``none`` (u_f = 0). Subscribes ``joint_states`` and ``slow_torque``, pairs them by stamp and
answers each stamp exactly once with ``fast_torque`` (sensor_msgs/JointState, names
``joint1``, ``joint2``, effort = u_f [N m]) stamped like the state; a repeated ū_k (the plant
resent state k and the slow controller answered it again) republishes the cached u_f,k.
The plant state is rebuilt by name; dt = control_period. The inputs arrive and
``fast_torque`` leaves as serialized CDR (:mod:`flex_msgs_util.wire`; the topics stay
typed). Diagnostics carry ``gamma``, the
γ of the H∞ design in use (NaN for LQR).
"""

from __future__ import annotations

import copy
import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from flex_msgs_util.managed import PairingNode
from flex_msgs_util.names import DEFAULT_GAINS, FAST_CONTROLLERS, GAIN_SETS
from flex_msgs_util.node import run_node, source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import control_qos
from flex_msgs_util.wire import torque_layout, torque_reader
from flex_plant_sim.interface import ARM_PARAMS, load_arm, state_reader
from flex_plant_sim.types import ArmState, state_slices

from .core import make_fast_controller

__all__ = ["FastControllerNode", "main"]


class FastControllerNode(PairingNode):
    """Fast controller node (see the module docstring)."""

    PARAMS = (*ARM_PARAMS,
              ParamSpec("controller", "hinf", "fast controller: hinf (SNHC), lqr (SCLC) or "
                        "none (u_f = 0)", choices=FAST_CONTROLLERS, read_only=True),
              ParamSpec("gains", DEFAULT_GAINS, "controller parameter set", choices=GAIN_SETS,
                        read_only=True),
              source_param("joint_states"), source_param("slow_torque"))
    slots = ("state", "slow")
    primary = "slow"
    watch_slot = "state"

    def __init__(self, node_name="fast_controller", **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.arm = load_arm(self)
        self.kind, self.gains = self.p("controller"), self.p("gains")
        self.controller = make_fast_controller(self.kind, self.gains, self.arm)
        self.controller.reset()
        self.warm_up("the fast controller", self._warm_step)
        self._init_pairing()
        self._state_reader = state_reader(self.arm.modes)
        self._slow_reader = torque_reader()
        self._layout = torque_layout()
        self.out_pub = self.create_publisher(JointState, "fast_torque", control_qos())
        self.add_paired_input("state", "joint_states", JointState, self._state,
                              from_plant=True)
        self.add_paired_input("slow", "slow_torque", JointState, self._slow)
        self.get_logger().info(f"ready: {self.mode}, controller {self.kind}, gains "
                               f"{self.gains}, {self.arm.modes} modes/link")

    def _warm_step(self):
        """One step of a copy of the controller, off the manifold (every kernel runs)."""
        n = state_slices(self.arm.modes)["alpha_dot"].stop
        x = np.zeros(n)
        x[2] = 1e-3  # q11 off its quasi-steady value
        copy.deepcopy(self.controller).step(ArmState.from_vector(x, self.arm.modes),
                                            np.array([0.1, 0.0]), self.control_period)

    def _state(self, data, _stamp_ns):
        return ArmState.from_vector(self._state_reader.read(data)[1], self.arm.modes)

    def _slow(self, data, _stamp_ns):
        return self._slow_reader.read(data)[1]

    def step(self, stamp_ns, state, u_bar):
        """The core call: u_f [N m] for one stamp (recorded with keep_history)."""
        u_f = self.controller.step(state, u_bar, self.control_period)
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "u_f": u_f.copy(),
                                 "gamma": float(getattr(self.controller, "gamma", math.nan))})
        return u_f

    def pack(self, stamp_ns, u_f) -> bytes:
        """The ``fast_torque`` message of u_f (serialized)."""
        return self._layout.encode(stamp_ns, u_f)

    def compute(self, stamp_ns, state, u_bar):
        return self.pack(stamp_ns, self.step(stamp_ns, state, u_bar))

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
