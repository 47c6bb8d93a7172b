"""Names every package of the stack shares: joints, nodes, topics and configuration choices.

This is the one place where the choice sets live (timing modes, deployments, gain sets,
controllers, slow-loop feedback); node parameters, the run script's options and the CLI all
take them from here, and :func:`flex_msgs_util.params.check_choice` words every refusal the
same way.
"""

from __future__ import annotations

__all__ = [
    "CLOCK_TOPIC",
    "CONTROLLERS",
    "DEPLOYMENTS",
    "EXECUTORS",
    "FAST_CONTROLLERS",
    "FEEDBACK",
    "DEFAULT_GAINS",
    "ESTIMATOR",
    "GAIN_SETS",
    "JOINTS",
    "MODES",
    "NODES",
    "PRODUCERS",
    "RECORDER",
    "SENSORS_TOPIC",
    "SLOW_CONTROLLERS",
    "STATE_ESTIMATE_TOPIC",
    "TOPICS",
    "modal_joint_names",
    "rotor_joint_names",
    "state_joint_names",
]

#: The two actuated joints (names of every torque message and of the reference).
JOINTS = ("joint1", "joint2")
#: Timing modes: ``lockstep`` (the plant waits for the answer to each state) or ``realtime``
#: (a steady timer steps the plant with the newest command).
MODES = ("lockstep", "realtime")
#: Deployments of the same node classes: one process per node over topics, every node in one
#: process over topics, or one real-time loop calling the cores in sequence.
DEPLOYMENTS = ("separate", "composed", "chained")
#: Controller parameter sets: the paper's values as published, our tuned NN, and the residual
#: NN on the nominal inverse dynamics with the faithful H∞ (docs/PARAMETER_SETS.md).
GAIN_SETS = ("paper", "tuned", "residual")
#: The set a run uses unless told otherwise (docs/PARAMETER_SETS.md: the one that meets
#: the residual set's targets; `tuned` and `paper` stay selectable).
DEFAULT_GAINS = "residual"
#: Composite controllers: slow and fast parts.
CONTROLLERS = {"snhc": ("nn", "hinf"), "sclc": ("computed_torque", "lqr")}
#: Slow controllers (``pd``: the NN's PD + robust term with the network off, an ablation).
SLOW_CONTROLLERS = ("nn", "computed_torque", "pd")
#: Fast controllers (``none``: u_f = 0, an ablation).
FAST_CONTROLLERS = ("hinf", "lqr", "none")
#: What the slow loop closes on: the link angle θ or the rotor angle α (both are θ̄ to O(μ)).
FEEDBACK = ("link", "rotor")
#: rclpy executors a node can spin on.
EXECUTORS = ("single", "events")

#: The five control nodes, in the order of the control chain.
NODES = ("plant", "trajectory", "slow_controller", "fast_controller", "torque_summer")
#: The recorder node's name.
RECORDER = "recorder"
#: The state estimator node (runs only on estimates: ``flexarm run --sensors FILE``; it is
#: not one of :data:`NODES`, which every run has).
ESTIMATOR = "state_estimator"
#: What a real arm measures (the plant with a sensor file, or an arm's driver).
SENSORS_TOPIC = "sensors"
#: The estimated state, in the layout of ``joint_states`` (the controllers read it under
#: that name: ``joint_states:=state_estimate``).
STATE_ESTIMATE_TOPIC = "state_estimate"
CLOCK_TOPIC = "/clock"

#: Topic -> (message type, publishing node, subscribing nodes, what it carries).
TOPICS = {
    "joint_states": ("sensor_msgs/msg/JointState", "plant",
                     ("trajectory", "slow_controller", "fast_controller"),
                     "plant state: θ, α, q and their rates; efforts k_s δ, motor torque "
                     "(on estimates: the true state, recorded for evaluation, read by no "
                     "controller)"),
    "sensors": ("sensor_msgs/msg/JointState", "plant (with sensors_file) or a driver",
                ("state_estimator",),
                "what a real arm measures, one name per channel (joint<i>_motor_encoder, "
                "joint<i>_link_encoder [rad], link<i>_strain, link<i>_tip_accel) in "
                "position; the applied motor torque [N m] in the effort of "
                "joint<i>_motor_encoder (docs/SENSORS.md)"),
    "state_estimate": ("sensor_msgs/msg/JointState", "state_estimator",
                       ("trajectory, slow_controller, fast_controller (as joint_states)",),
                       "the estimated state in the layout of joint_states, stamped like the "
                       "sensor sample"),
    "reference": ("trajectory_msgs/msg/JointTrajectory", "trajectory", ("slow_controller",),
                  "θd, θ̇d, θ̈d at the stamp of the state it answers"),
    "slow_torque": ("sensor_msgs/msg/JointState", "slow_controller",
                    ("fast_controller", "torque_summer"), "ū [N m] (effort)"),
    "fast_torque": ("sensor_msgs/msg/JointState", "fast_controller", ("torque_summer",),
                    "u_f [N m] (effort)"),
    "torque_cmd": ("sensor_msgs/msg/JointState", "torque_summer", ("plant",),
                   "u = ū + u_f [N m] (effort), stamped like the state it answers"),
    "tip": ("geometry_msgs/msg/PointStamped", "plant", (),
            "end-effector (link 2 tip) position in frame base [m]"),
    "link1_tip": ("geometry_msgs/msg/PointStamped", "plant", (),
                  "link 1 tip position in frame base [m]"),
    "deflection": ("sensor_msgs/msg/JointState", "plant", (),
                   "joint1, joint2: δ = α − θ [rad], δ̇; link1_tip, link2_tip: tip deflection "
                   "v_i(l) [m], v̇_i(l) (position, velocity), every monitor_period"),
    "tracking_error": ("sensor_msgs/msg/JointState", "slow_controller", (),
                       "joint1, joint2: e = θd − θ [rad] (position), ė = θ̇d − θ̇ [rad/s] "
                       "(velocity), every monitor_period"),
    "arm_markers": ("visualization_msgs/msg/MarkerArray", "plant", (),
                    "the deformed arm (line strips, joints, payload) in frame base"),
    "diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "every node", ("plant",),
                    "per node: level, rate, counters, latency; faults at once"),
    CLOCK_TOPIC: ("rosgraph_msgs/msg/Clock", "plant", ("recorder, tools (no stack node)",),
                  "sim time (the stamp of the newest state)"),
}

#: Control inputs and the node allowed to publish each (command authority, see
#: :class:`flex_msgs_util.node.SourceGuard`).
PRODUCERS = {topic: spec[1] for topic, spec in TOPICS.items()
             if topic in ("joint_states", "reference", "slow_torque", "fast_torque",
                          "torque_cmd")}
PRODUCERS["sensors"] = "plant"


def rotor_joint_names() -> list[str]:
    """Names of the rotor (motor side) joints in ``joint_states``."""
    return [f"{j}_rotor" for j in JOINTS]


def modal_joint_names(modes: int) -> list[str]:
    """Names of the modal coordinates q_ij in ``joint_states``, link-major."""
    return [f"link{i}_mode{j}" for i in (1, 2) for j in range(1, int(modes) + 1)]


def state_joint_names(modes: int) -> list[str]:
    """Joint names of ``joint_states`` for ``modes`` modes per link, in published order."""
    return [*JOINTS, *rotor_joint_names(), *modal_joint_names(modes)]
