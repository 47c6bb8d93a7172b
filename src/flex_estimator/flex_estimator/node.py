"""The ``state_estimator`` node: the state the controllers use, from what a real arm measures.

It wraps :class:`flex_estimator.core.StateEstimator` (the θ2-scheduled Kalman filter with
disturbance states). Subscribes ``sensors`` (sensor_msgs/JointState from the plant's
``sensors_file`` or an arm's driver: one name per channel, read by name in any order, the
reading in ``position``, the applied torque [N m] in the effort of
``joint<i>_motor_encoder``; :mod:`flex_plant_sim.interface`, docs/SENSORS.md), steps the
filter once per sample and publishes the estimate on ``state_estimate``
(sensor_msgs/JointState in exactly the layout of the plant's ``joint_states``:
:class:`flex_plant_sim.interface.StatePacker`; the rotors' effort is the sample's applied
torque) stamped like the sample. The controllers read it as their ``joint_states``
(``-r joint_states:=state_estimate``, ``source.joint_states: state_estimator``), so they do
not change. Input and output travel as serialized CDR (:mod:`flex_msgs_util.wire`); the
topics stay typed. The input's publisher must be ``source.sensors`` (command authority).

A lifecycle node (:mod:`flex_msgs_util.managed`), one input: a :class:`~flex_msgs_util.
managed.PairingNode` with a single slot, which gives it what the controllers have: a
repeated sample (the plant's resend, a driver's repeat) republishes the cached estimate
without stepping the filter again, a stamp that goes back (a driver restart) is counted and
logged, the intervals between samples are measured and counted outside [0.5, 2] periods,
and no sample for ``state_timeout`` (real time) is an ERROR in diagnostics.

* configure: read the arm and the sensor file (one line naming the field when it is bad),
  check what the sensors can see (:func:`flex_estimator.core.check_observability`) and
  design the schedule. A sensor set that cannot see the modes the controllers need
  (encoders only) is refused with one line (exit 2 when started alone), unless
  ``allow_unobservable`` is true: then it runs on what it can see and says what is lost in
  its log and diagnostics (WARN).
* activate: the next sample starts the filter at rest at the posture the encoders read
  (:meth:`flex_estimator.core.StateEstimator.initial_state`; no prediction before it); a
  source restart starts it there again.
* every sample: predict over the measured interval since the previous one, bounded to the
  estimator's band around ``control_period``, a longer gap (samples lost: a driver's
  drops, a subscriber that fell behind) in steps inside the band and corrected with the
  gain of that gap (``measured_interval``, ``max_gap``: :meth:`flex_estimator.core.
  StateEstimator.step`; an interval of exactly one period is the one-period step, so
  lockstep stays bit for bit), correct with the sample, publish. A non-finite estimate is
  a fault (diagnostics ERROR ``fault: ...``; the plant ends the run as diverged) and the
  node answers no more.

Diagnostics: ``sensors`` (the channels), ``observability`` (``ok`` or what is lost),
``residual_rms``/``residual_max`` (the noise-weighted residual y − C x̂ − bias of the
estimate, RMS over channels: about 1 when the filter fits the sensors), the disturbance
estimates, the interval counters of the pairing nodes and ``rate_hz``.

Chained deployment (``chained=True``): no subscriptions; the loop calls the filter's kernel
itself (:meth:`flex_estimator.core.StateEstimator.kernel_arrays`) and the publisher side
calls :meth:`StateEstimatorNode.pack`.
"""

from __future__ import annotations

import copy
import math
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from flex_msgs_util.managed import PairingNode
from flex_msgs_util.names import ESTIMATOR, SENSORS_TOPIC, STATE_ESTIMATE_TOPIC
from flex_msgs_util.node import run_node, source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.qos import control_qos
from flex_plant_sim.interface import (
    ARM_PARAMS,
    StatePacker,
    load_arm,
    load_sensor_file,
    sensor_reader,
)
from flex_plant_sim.model import ArmModel

from .core import StateEstimator

__all__ = ["StateEstimatorNode", "main"]


class StateEstimatorNode(PairingNode):
    """State estimator node (see the module docstring)."""

    PARAMS = (*ARM_PARAMS,
              ParamSpec("sensors_file", "", "sensor YAML the samples come from (its channels, "
                        "noise and rate: flex_plant_sim/config/sensors_*.yaml; required)",
                        read_only=True),
              ParamSpec("allow_unobservable", False, "run even when the sensors cannot see "
                        "the modes the controllers need (encoders only): on the model "
                        "alone, the loss in the log and diagnostics", read_only=True),
              ParamSpec("measured_interval", True, "predict over the measured interval "
                        "between samples (in [0.5, 2] control periods; a longer gap in steps "
                        "of at most 2, with the gain of that gap); false: always one "
                        "control period", read_only=True),
              ParamSpec("max_gap", 20, "realtime: the longest gap between samples with a "
                        "gain of its own, designed at configure (about 0.1 s per period; a "
                        "longer gap uses it; lockstep loses no sample: 1)", unit="periods",
                        lo=1, hi=StateEstimator.MAX_GAP, read_only=True),
              source_param(SENSORS_TOPIC))
    slots = ("sensors",)
    primary = "sensors"
    watch_slot = "sensors"

    def __init__(self, node_name=ESTIMATOR, **kwargs):
        super().__init__(node_name, **kwargs)

    def setup(self):
        self.arm = load_arm(self)
        path = self.p("sensors_file")
        if not path:
            raise ValueError("sensors_file: expected a sensor YAML file (e.g. "
                             "src/flex_plant_sim/config/sensors_quanser_2dsfl.yaml), got ''")
        cfg = load_sensor_file(path, self.control_period)  # SensorError: one line
        max_gap = 1 if self.lockstep or not self.p("measured_interval") else self.p("max_gap")
        self.estimator = StateEstimator(ArmModel(self.arm), cfg, self.control_period,
                                        allow_unobservable=self.p("allow_unobservable"),
                                        max_gap=int(max_gap))
        est = self.estimator
        if est.gap_limit:
            self.get_logger().warning(f"max_gap: gains up to a gap of {est.max_gap} periods "
                                      f"only ({est.gap_limit})")
        self.names = list(est.sensors.names)
        self.ny = est.ny
        self.lost = est.observability.message()
        if self.lost:
            self.get_logger().warning(f"allow_unobservable: running on what the sensors can "
                                      f"see; {self.lost}")
        self._r_inv_sd = 1.0 / np.sqrt(np.diag(est.sensors.R))
        self.packer = StatePacker(self.arm.modes, self.arm.k_s)
        self._zero = np.zeros(2)
        self._u = self._zero
        self._start = True  # the next sample starts the filter at the encoders' posture
        self._prev_stamp = None
        self._measured = bool(self.p("measured_interval"))
        self.residual_rms = math.nan
        self.residual_max = 0.0
        self.warm_up("the estimator", self._warm)
        self._init_pairing()
        self._reader = sensor_reader(self.names)
        self.out_pub = self.create_publisher(JointState, STATE_ESTIMATE_TOPIC, control_qos())
        self.add_paired_input("sensors", SENSORS_TOPIC, JointState, self._sample,
                              from_plant=True)
        self.get_logger().info(
            f"ready: {self.mode}, sensors {', '.join(self.names)} from {cfg.source}, "
            f"{self.arm.modes} modes/link, link loads seen "
            f"{[i + 1 for i in est.loads]}, observability "
            f"{'ok' if not self.lost else 'LOST (allow_unobservable)'}")

    def _warm(self):
        """Both steps (one period, measured interval) of a copy: every kernel loads now."""
        est = copy.deepcopy(self.estimator)
        y = est.sensors.ideal(np.zeros(est.nx), self._zero)
        est.step(y, self._zero)
        est.step(y, self._zero, dt=1.5 * self.control_period)

    # ------------------------------------------------------------------ lifecycle
    def activate(self):
        self._start = True
        self._prev_stamp = None

    def restart(self, slot, stamp_ns, last_ns):
        super().restart(slot, stamp_ns, last_ns)
        self._start = True  # a driver restart: start again where its encoders are
        self._prev_stamp = None

    # ------------------------------------------------------------------ core
    def _sample(self, data, _stamp_ns):
        return self._reader.read(data)[1]

    def step(self, stamp_ns, y, u, dt=None):
        """The core call: the estimate x̂ (nx,) of the sample ``y`` with the torque ``u``
        [N m] applied over the interval ``dt`` [s] that ended at it (None: one control
        period); the first sample after activation starts the filter (recorded with
        keep_history)."""
        est = self.estimator
        if self._start:
            est.reset(est.initial_state(y))
            self._start = False
            self.counts["starts"] += 1
            dt = None
        x_hat = est.step(y, u, dt=dt)
        self._u = u
        if self.keep_history:
            self.history.append({"stamp": stamp_ns, "x_hat": x_hat.copy(), "y": y.copy(),
                                 "u": u.copy()})
        return x_hat

    def pack(self, stamp_ns, x_hat, u_applied=None) -> bytes:
        """The ``state_estimate`` message of the estimate x̂ (serialized, the layout of
        ``joint_states``); the rotors' effort is ``u_applied`` [N m] (default: zero)."""
        return self.packer.encode(x_hat, self._zero if u_applied is None else u_applied,
                                  stamp_ns)

    def compute(self, stamp_ns, values):
        if self.fault:  # no answer after a fault: the plant ends the run at this state
            return None
        y, u = values[:self.ny], values[self.ny:]
        dt = None
        prev = self._prev_stamp
        if prev is not None and self._measured and stamp_ns - prev != self.period_ns:
            dt = (stamp_ns - prev) * 1e-9
        x_hat = self.step(stamp_ns, y, u, dt)
        if not np.all(np.isfinite(x_hat)):
            self.report_fault(f"state estimate not finite at stamp {stamp_ns} ns (sample "
                              f"{np.round(y, 9).tolist()})")
            return None
        self._prev_stamp = stamp_ns
        self.note_residual(y, x_hat)
        return self.pack(stamp_ns, x_hat, u)

    def note_residual(self, y, x_hat) -> None:
        """Update ``residual_rms`` (a running mean over about 100 samples) and
        ``residual_max`` with the noise-weighted residual (y − C x̂ − bias) / σ of one sample
        ``y`` (ny,) [output units] and its state estimate ``x_hat`` (nx,); the chained loop's
        estimate tap calls it for every estimate the kernel made."""
        est = self.estimator
        i, w = est._weights(x_hat[1])
        C = (1.0 - w) * est.C[i] + w * est.C[i + 1]
        r = (y - C @ x_hat - est.bias) * self._r_inv_sd
        rms = float(np.sqrt(np.mean(r * r)))
        a = 0.01  # about the last 100 samples
        self.residual_rms = rms if not math.isfinite(self.residual_rms) else (
            (1.0 - a) * self.residual_rms + a * rms)
        self.residual_max = max(self.residual_max, rms)

    def diagnostic_values(self):
        est = self.estimator
        d = est.disturbances
        values = [("sensors", " ".join(self.names)),
                  ("observability", "ok" if not self.lost else self.lost),
                  ("link_loads_seen", " ".join(str(i + 1) for i in est.loads) or "none"),
                  ("residual_rms", self.residual_rms), ("residual_max", self.residual_max),
                  ("torque_disturbance_Nm", " ".join(f"{v:.6g}" for v in d[:2])),
                  ("measured_interval", self._measured),
                  ("starts", self.counts["starts"]), *self.pairing_values()]
        if self.lost:
            return DiagnosticStatus.WARN, "estimating on what the sensors can see", values
        return DiagnosticStatus.OK, "estimating", values


def main(args=None):
    """Run the state estimator node (exit 0; 2 on a bad parameter or sensor file, or a
    sensor set that cannot see the modes without allow_unobservable)."""
    return run_node(StateEstimatorNode, ESTIMATOR, args)


if __name__ == "__main__":
    sys.exit(main())
