"""The plant's message interface: ``joint_states`` to and from the state vector, by name,
and the arm-parameter parameters every node that needs the model declares.

``joint_states`` (sensor_msgs/JointState), stamped with sim time ``k * period``:

* ``joint1``, ``joint2``: θ [rad], θ̇ [rad/s], effort = joint spring torque k_s δ [N m];
* ``joint1_rotor``, ``joint2_rotor``: α [rad], α̇ [rad/s], effort = the motor torque applied
  over the period that ended at this state [N m];
* ``link{i}_mode{j}``: q_ij, q̇_ij, effort 0.

Consumers read it by joint name (any order, extra joints allowed). On the control path it
travels serialized: :meth:`StatePacker.encode` writes the bytes from a preassembled layout
and :func:`state_reader` reads the state vector out of any valid JointState
(:mod:`flex_msgs_util.wire`); :meth:`StatePacker.pack` and :func:`state_vector_from_msg`
are the typed equivalents (tools, bags, tests).

``deflection`` (sensor_msgs/JointState, a monitoring topic stamped like the state, every
``monitor_period``; :class:`DeflectionPacker`):

* ``joint1``, ``joint2``: joint deflection δ = α − θ [rad], δ̇ [rad/s];
* ``link1_tip``, ``link2_tip``: link tip deflection v_i(l) [m], v̇_i(l) [m/s];

no efforts. What a plot shows directly (``joint_states`` has only k_s δ, and no tip
deflection at all).

``sensors`` (sensor_msgs/JointState, stamped like the state it measures; with the plant's
``sensors_file``, or from a real arm's driver; :class:`SensorPacker`,
:func:`sensor_reader`, docs/SENSORS.md): one name per channel of
:class:`flex_plant_sim.sensors.SensorModel` (``joint<i>_motor_encoder``,
``joint<i>_link_encoder`` [rad], ``link<i>_strain`` [gain · strain], ``link<i>_tip_accel``
[gain · m/s²]), the reading in ``position``; ``effort`` of ``joint<i>_motor_encoder`` = the
motor torque applied over the period that ended at this sample [N m] (as the rotors'
effort in ``joint_states``), 0 for the other channels; no velocities.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flex_msgs_util.msgs import ns_to_stamp, pack_joint_state, unpack_by_name
from flex_msgs_util.names import (
    JOINTS,
    modal_joint_names,
    rotor_joint_names,
    state_joint_names,
)
from flex_msgs_util.node import source_param
from flex_msgs_util.params import ParamSpec
from flex_msgs_util.wire import JointStateLayout, JointStateReader

from .params import ArmParams, load_params
from .types import ArmState, state_slices

__all__ = ["ARM_PARAMS", "DEFLECTION_NAMES", "DeflectionPacker", "PLANT_PARAMS",
           "SensorPacker", "StatePacker", "TORQUE_CHANNELS", "arm_state_from_msg", "load_arm",
           "load_sensor_file", "point_stamped", "sensor_reader", "state_reader",
           "state_vector_from_msg"]

#: Joint names of the ``deflection`` message, in order.
DEFLECTION_NAMES = (*JOINTS, "link1_tip", "link2_tip")
#: The ``sensors`` channels whose effort carries the applied motor torque, per joint.
TORQUE_CHANNELS = tuple(f"{j}_motor_encoder" for j in JOINTS)

#: The parameters of every node that uses the arm model.
ARM_PARAMS = (
    ParamSpec("arm_params_file", "", "arm parameter YAML file ('' = the paper's Table I)",
              read_only=True),
    ParamSpec("modes", 0, "assumed modes per link (0 = from the parameter file)", lo=0, hi=4,
              read_only=True),
)


#: The plant node's own parameters (besides the common ones of every node).
PLANT_PARAMS = (
    *ARM_PARAMS,
    ParamSpec("substeps", 4, "RK4 substeps per control period", lo=1, hi=1000,
              read_only=True),
    ParamSpec("theta0", [0.0, 0.0], "initial link angles θ(0), at rest (the rotors at the "
              "same angles: δ = 0, q = 0)", unit="rad", length=len(JOINTS), read_only=True),
    ParamSpec("stamps", "sim", "sim: state k stamped k * control_period (lockstep or "
              "realtime); clock: hardware style, as a driver (realtime only: stamps from the "
              "ROS clock, states from its own timer over the measured interval, the newest "
              "command applied, no wait for an answer)", choices=("sim", "clock"),
              read_only=True),
    ParamSpec("period_jitter", 0.0, "stamps clock: each timer period is control_period * "
              "(1 + U(-j, j))", lo=0.0, hi=0.9, read_only=True),
    ParamSpec("drop_rate", 0.0, "stamps clock: share of states stepped but not published",
              lo=0.0, hi=0.5, read_only=True),
    ParamSpec("repeat_rate", 0.0, "stamps clock: share of states published twice",
              lo=0.0, hi=0.5, read_only=True),
    ParamSpec("driver_seed", 0, "stamps clock: seed of the jitter, drops and repeats",
              lo=0, hi=2**31 - 1, read_only=True),
    ParamSpec("duration", 0.0, "sim time of the experiment (0 = forever)", unit="s",
              lo=0.0, hi=1e7, read_only=True),
    ParamSpec("watchdog_timeout", 0.1, "realtime: wall time without a fresh "
              "command before the torque is zeroed", unit="s", lo=0.001, hi=10.0,
              read_only=True),
    ParamSpec("resend_timeout", 0.5, "lockstep: wall time without an answer "
              "before the state is published again", unit="s", lo=0.01, hi=60.0,
              read_only=True),
    ParamSpec("stall_timeout", 5.0, "lockstep: wall time without an answer before "
              "the run ends as stalled (0 = never)", unit="s", lo=0.0, hi=3600.0,
              read_only=True),
    ParamSpec("tracking_error_max", 0.5, "tracking envelope (checked by the slow "
              "controller; recorded here for the summary)", unit="rad", lo=1e-6,
              hi=1e3, read_only=True),
    ParamSpec("min_state_subscribers", 3, "joint_states subscribers (recorder not "
              "counted) to wait for before state 0", lo=0, hi=1000),
    ParamSpec("recorder_node", "", "recorder node to wait for ('' = none)"),
    ParamSpec("wait_for_graph", True, "also wait until reference, slow_torque and "
              "fast_torque each have their publisher and subscribers"),
    ParamSpec("start_delay", 0.0, "wall time between a complete handshake and "
              "state 0", unit="s", lo=0.0, hi=60.0),
    ParamSpec("exit_when_finished", True, "exit the process when the run ended"),
    ParamSpec("clock_period", 0.01, "sim time between /clock messages", unit="s",
              lo=1e-5, hi=10.0, read_only=True),
    ParamSpec("monitor_period", 0.01, "sim time between tip, link1_tip and deflection "
              "messages", unit="s", lo=1e-5, hi=10.0, read_only=True),
    ParamSpec("marker_period", 1.0 / 30.0, "sim time between arm_markers messages (the "
              "deformed arm for RViz/Foxglove)", unit="s", lo=1e-3, hi=10.0, read_only=True),
    ParamSpec("summary_file", "", "write the run's statistics here as JSON when it ends "
              "('' = no file)", read_only=True),
    ParamSpec("sensors_file", "", "sensor YAML (flex_plant_sim/config/sensors_*.yaml): "
              "also publish what a real arm measures on `sensors`, seeded noise from the "
              "file ('' = no sensors topic; docs/SENSORS.md)", read_only=True),
    ParamSpec("min_sensor_subscribers", 1, "sensors subscribers (recorder not counted) to "
              "wait for before state 0, with sensors_file (the state estimator)", lo=0,
              hi=1000),
    ParamSpec("publish_rate", 0.0, "chained deployment: rate of the control topics on DDS "
              "(0 = every period in lockstep; in realtime every period up to 1 kHz when the "
              "loop runs under SCHED_FIFO, else 100 Hz; the bag gets every period at any "
              "rate)", unit="Hz", lo=0.0, hi=1e6, read_only=True),
    source_param("torque_cmd"),
)


def point_stamped(p, stamp_ns: int, frame_id: str = "base"):
    """A ``geometry_msgs/PointStamped`` of a planar point [m] (z = 0)."""
    from geometry_msgs.msg import PointStamped

    pt = PointStamped()
    pt.header.stamp = ns_to_stamp(stamp_ns)
    pt.header.frame_id = frame_id
    pt.point.x, pt.point.y = float(p[0]), float(p[1])
    return pt


def load_arm(node) -> ArmParams:
    """The arm parameters of a node that declared :data:`ARM_PARAMS` (ParamError names the
    file and field)."""
    path = node.get_parameter("arm_params_file").value
    modes = int(node.get_parameter("modes").value)
    params = load_params(path or None)
    return dataclasses.replace(params, modes=modes) if modes else params


class StatePacker:
    """Packs plant state vectors into ``joint_states`` messages (indices computed once).

    :meth:`encode` gives the serialized message (a preassembled layout: not thread-safe,
    one packer per publishing thread), :meth:`pack` the typed one; both carry the same
    values.
    """

    def __init__(self, modes: int, k_s: float):
        sl = state_slices(modes)
        self.names = state_joint_names(modes)
        a = sl["alpha"].start
        self._pos = np.array([0, 1, a, a + 1, *range(sl["q"].start, sl["q"].stop)])
        self._vel = self._pos + sl["theta_dot"].start
        self._n_modal = 2 * modes
        self._k_s = float(k_s)
        n = len(self.names)
        self.layout = JointStateLayout(self.names)
        # [position | velocity | effort] of every joint, in wire order: one gather from x
        self._gather = np.concatenate([self._pos, self._vel])
        self._flat = np.zeros(3 * n)
        self._n = n

    def encode(self, x, u_applied, stamp_ns: int) -> bytes:
        """The serialized ``joint_states`` of state ``x`` with the applied torque [N m].

        Raises
        ------
        flex_msgs_util.msgs.MessageError
            A non-finite value (named) or a bad stamp.
        """
        x = np.asarray(x, dtype=float)
        n, flat = self._n, self._flat
        flat[:2 * n] = x[self._gather]
        flat[2 * n:2 * n + 2] = self._k_s * (x[self._pos[2:4]] - x[:2])
        flat[2 * n + 2:2 * n + 4] = u_applied  # the modal efforts stay 0
        return self.layout.encode_flat(stamp_ns, flat)

    def pack(self, x, u_applied, stamp_ns: int):
        """The ``joint_states`` message of state ``x`` with the applied torque [N m]."""
        x = np.asarray(x, dtype=float)
        effort = np.concatenate([self._k_s * (x[self._pos[2:4]] - x[:2]),
                                 np.asarray(u_applied, float), np.zeros(self._n_modal)])
        return pack_joint_state(self.names, x[self._pos], x[self._vel], effort,
                                stamp_ns=stamp_ns)


class DeflectionPacker:
    """Packs the ``deflection`` message of a state: δ, δ̇ of the joints, v_i(l), v̇_i(l) of the
    link tips (see the module docstring).

    Parameters
    ----------
    modes : int
        Assumed modes per link.
    tip_deflections : callable
        ``x -> [v1(l), v2(l)]`` [m] of a state vector (the simulator's); linear in q, so
        applied to a vector holding q̇ in q's place it gives the rates.
    """

    def __init__(self, modes: int, tip_deflections):
        sl = state_slices(modes)
        self._theta, self._alpha, self._q = sl["theta"], sl["alpha"], sl["q"]
        self._theta_dot, self._alpha_dot, self._q_dot = (sl["theta_dot"], sl["alpha_dot"],
                                                         sl["q_dot"])
        self._n = 2 * (4 + 2 * modes)
        self._tip = tip_deflections
        self._layout = None  # built on first use (one per packer: not thread-safe)

    def values(self, x):
        """``(position, velocity)``: [δ1, δ2, v1(l), v2(l)], [δ̇1, δ̇2, v̇1(l), v̇2(l)]."""
        x = np.asarray(x, dtype=float)
        rates = np.zeros(self._n)
        rates[self._q] = x[self._q_dot]
        pos = np.concatenate([x[self._alpha] - x[self._theta], self._tip(x)])
        vel = np.concatenate([x[self._alpha_dot] - x[self._theta_dot], self._tip(rates)])
        return pos, vel

    def pack(self, x, stamp_ns: int):
        """The ``deflection`` message of state ``x``."""
        pos, vel = self.values(x)
        return pack_joint_state(DEFLECTION_NAMES, pos, vel, stamp_ns=stamp_ns)

    def encode(self, x, stamp_ns: int) -> bytes:
        """The ``deflection`` message of state ``x``, serialized (what :meth:`pack` gives,
        as bytes)."""
        if self._layout is None:
            self._layout = JointStateLayout(DEFLECTION_NAMES, ("position", "velocity"))
        pos, vel = self.values(x)
        return self._layout.encode(stamp_ns, pos, vel)


def load_sensor_file(path, dt: float | None = None):
    """The :class:`flex_plant_sim.sensors.SensorConfig` of a sensor file for the stack.

    Besides :func:`flex_plant_sim.sensors.load_sensors`' checks: the motor encoders must be
    on (the ``sensors`` topic carries the applied torque in their effort) and, with ``dt``
    [s], the file's ``sample_rate`` must match the control period.

    Raises
    ------
    flex_plant_sim.sensors.SensorError
        One line naming the file and the field.
    """
    from .sensors import SensorError, load_sensors

    cfg = load_sensors(path)
    if not cfg.motor_encoders.enabled:
        raise SensorError(f"{cfg.source}: motor_encoders.enabled: expected true (the sensors "
                          f"topic carries the applied torque in the effort of "
                          f"{', '.join(TORQUE_CHANNELS)}), got false")
    if dt is not None:
        cfg.check_period(float(dt))
    return cfg


class SensorPacker:
    """Packs sensor samples into ``sensors`` messages (module docstring), serialized.

    Parameters
    ----------
    names : sequence of str
        Channel names (:attr:`flex_plant_sim.sensors.SensorModel.names`), in wire order;
        must include :data:`TORQUE_CHANNELS`.
    """

    def __init__(self, names):
        self.names = tuple(names)
        missing = [c for c in TORQUE_CHANNELS if c not in self.names]
        if missing:
            raise ValueError(f"sensor channels {list(self.names)}: expected "
                             f"{', '.join(missing)} (the applied torque rides on them)")
        self.layout = JointStateLayout(self.names, ("position", "effort"))
        self._torque = np.array([self.names.index(c) for c in TORQUE_CHANNELS])
        self._effort = np.zeros(len(self.names))

    def encode(self, y, u_applied, stamp_ns: int) -> bytes:
        """The serialized ``sensors`` message of the readings ``y`` [output units] with the
        applied torque ``u_applied`` [N m]."""
        effort = self._effort
        effort[self._torque] = u_applied
        return self.layout.encode(stamp_ns, y, effort)

    def pack(self, y, u_applied, stamp_ns: int):
        """The typed ``sensors`` message (what :meth:`encode` gives)."""
        effort = np.zeros(len(self.names))
        effort[self._torque] = np.asarray(u_applied, float)
        return pack_joint_state(self.names, np.asarray(y, float), effort=effort,
                                stamp_ns=stamp_ns)


def sensor_reader(names) -> JointStateReader:
    """A reader of serialized ``sensors``: ``read(data)`` -> ``(stamp_ns, v)`` with
    ``v[:ny]`` the readings of ``names`` (in that order, by name: any order on the wire,
    extra channels allowed) and ``v[ny:]`` the applied torque [N m] of joint1, joint2 (the
    effort of :data:`TORQUE_CHANNELS`). One per subscription."""
    return JointStateReader([("position", list(names)), ("effort", list(TORQUE_CHANNELS))])


def state_reader(modes: int) -> JointStateReader:
    """A reader of serialized ``joint_states``: ``read(data)`` -> ``(stamp_ns, x)`` with
    ``x`` the plant state vector (layout of :func:`state_slices`), read by name (any order,
    extra joints allowed; a joint missing, wrong lengths or a non-finite value raise a
    named MessageError). One per subscription."""
    order = [*JOINTS, *modal_joint_names(modes), *rotor_joint_names()]
    return JointStateReader([("position", order), ("velocity", order)])


def state_vector_from_msg(msg, modes: int) -> np.ndarray:
    """The plant state vector (layout of :func:`state_slices`) from ``joint_states``, by name.

    Raises
    ------
    flex_msgs_util.msgs.MessageError
        A joint missing, wrong lengths or a non-finite value (named).
    """
    modal, rotors = modal_joint_names(modes), rotor_joint_names()
    parts = []
    for field in ("position", "velocity"):
        parts += [unpack_by_name(msg, JOINTS, field), unpack_by_name(msg, modal, field),
                  unpack_by_name(msg, rotors, field)]
    return np.concatenate(parts)


def arm_state_from_msg(msg, modes: int, t: float = 0.0) -> ArmState:
    """:class:`ArmState` at time ``t`` [s] from a ``joint_states`` message, by name."""
    return ArmState.from_vector(state_vector_from_msg(msg, modes), modes, t)
