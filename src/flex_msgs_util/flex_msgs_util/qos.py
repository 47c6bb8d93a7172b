"""QoS profiles of the stack, and why.

Control topics (``joint_states``, ``reference``, ``slow_torque``, ``fast_torque``,
``torque_cmd``): reliable, volatile, keep-last :data:`CONTROL_DEPTH`.

* Reliable: lockstep must lose nothing (the plant waits for the answer to every state).
* Small depth: only the newest few samples matter (lockstep has one in flight, realtime
  wants the newest, not a backlog).
* Volatile: a late joiner must not act on old states.

In realtime the control-path *subscriptions* of the controllers keep only the newest sample
(:data:`REALTIME_DEPTH`): a node that fell behind answers the newest state instead of
working through a backlog, which would only add latency. The plant's ``torque_cmd``
subscription keeps :data:`ARRIVAL_DEPTH` in both modes, so that every command that arrives
is seen and counted (rejected, stale, refused), not only the newest; the plant applies the
newest.

No deadline QoS: a missing state is counted by the consumers from the gaps between stamps
(the EventsExecutor of rclpy 7.1.6 can deadlock on a deadline event, rmw_fastrtps#890).

Monitoring topics (``tip``, ``link1_tip``, ``deflection``, ``tracking_error``,
``arm_markers``) and ``/clock``: reliable,
keep-last 10, volatile. ``diagnostics``: the rclpy default profile (reliable, depth 10).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "ARRIVAL_DEPTH",
    "CLOCK_QOS",
    "CONTROL_DEPTH",
    "MONITOR_QOS",
    "REALTIME_DEPTH",
    "control_qos",
    "subscription_qos",
]

#: Depth of every control-path publisher (and of lockstep subscriptions).
CONTROL_DEPTH = 10
#: Depth of the controllers' control-path subscriptions in realtime.
REALTIME_DEPTH = 1
#: Depth of the plant's command input (every arrival is seen and counted; stale ones are
#: dropped by stamp at once, so a backlog costs nothing).
ARRIVAL_DEPTH = 100


def control_qos(depth: int = CONTROL_DEPTH) -> QoSProfile:
    """Reliable, volatile, keep-last ``depth``."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def subscription_qos(lockstep: bool, keep_all_arrivals: bool = False) -> QoSProfile:
    """QoS of a control-path subscription in a timing mode (see the module docstring).

    ``keep_all_arrivals``: keep :data:`CONTROL_DEPTH` in realtime too (the plant's command
    input, so that every arriving message is seen and counted).
    """
    if keep_all_arrivals:
        return control_qos(ARRIVAL_DEPTH)
    if lockstep:
        return control_qos()
    return control_qos(REALTIME_DEPTH)


CLOCK_QOS = control_qos()
MONITOR_QOS = control_qos()
