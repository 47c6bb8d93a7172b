"""``flexarm goal THETA1 THETA2 [--duration S]``: send one goal to the running trajectory.

A ``trajectory_msgs/JointTrajectory`` with one point (the link angles [rad] at
``time_from_start`` = S) and a zero ``header.stamp`` ("now"), on
``/trajectory/joint_trajectory``, as a JointTrajectoryController takes it. The trajectory
node plans it from the running reference (no jump) or refuses it with a reason; the command
waits for its answer in the node's diagnostics and prints it: exit 0 accepted, 2 refused
(the reason on stderr, one line), 2 when no trajectory node answers in the domain.
"""

from __future__ import annotations

import math
import sys
import time

from .common import UserError, add_common, subparser

__all__ = ["add_commands", "send_goal"]


def _angle(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a link angle [rad], got {text!r}")
    return value


def _seconds(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= 1e5):
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 1e5], got {text!r}")
    return value


def send_goal(theta, duration: float, *, node: str = "/trajectory", wait: float = 5.0,
              domain_id: int | None = None) -> dict:
    """Publish one goal to ``node``'s ``~/joint_trajectory`` and wait for its verdict.

    Returns
    -------
    dict
        ``accepted`` (bool), ``text`` (the node's account: its ``last_goal``), ``node``.

    Raises
    ------
    UserError
        No trajectory node subscribed within ``wait`` s, or none answered.
    """
    import rclpy
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from flex_msgs_util.names import JOINTS

    name = node.rsplit("/", 1)[-1]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        io = rclpy.create_node(f"_flexarm_goal_{int(time.time() * 1e3) % 10**9}",
                               context=ctx, start_parameter_services=False)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(io)
        topic = f"{node.rstrip('/')}/joint_trajectory"
        if not topic.startswith("/"):
            topic = "/" + topic
        pub = io.create_publisher(JointTrajectory, topic, 10)
        seen = []

        def on_diag(msg):
            for st in msg.status:
                if st.name == name:
                    seen.append({kv.key: kv.value for kv in st.values})

        io.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        end = time.monotonic() + wait
        while pub.get_subscription_count() < 1 or not seen:
            if time.monotonic() > end:
                where = "domain " + str(ctx.get_domain_id())
                raise UserError(f"no trajectory node subscribed to {topic} in {where} within "
                                f"{wait:g} s; is the stack running there? (set "
                                "ROS_DOMAIN_ID or pass --domain-id)")
            ex.spin_once(timeout_sec=0.05)
        before = seen[-1]
        msg = JointTrajectory()  # header.stamp 0: "now"
        msg.joint_names = list(JOINTS)
        sec = int(duration)
        msg.points = [JointTrajectoryPoint(
            positions=[float(v) for v in theta],
            time_from_start=Duration(sec=sec, nanosec=int(round((duration - sec) * 1e9))))]
        pub.publish(msg)
        counts = (before.get("goals_accepted"), before.get("goals_refused"))
        end = time.monotonic() + wait
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            now = seen[-1]
            if (now.get("goals_accepted"), now.get("goals_refused")) != counts:
                accepted = now.get("goals_accepted") != counts[0]
                return {"accepted": accepted, "text": now.get("last_goal", ""),
                        "node": node}
        raise UserError(f"{node} did not answer the goal within {wait:g} s")
    finally:
        rclpy.try_shutdown(context=ctx)


def cmd_goal(a) -> int:
    res = send_goal([a.theta1, a.theta2], a.duration, node=a.node, wait=a.wait,
                    domain_id=getattr(a, "domain_id", None))
    if a.json:
        import json

        print(json.dumps(res, indent=2))
    elif res["accepted"]:
        print(f"goal {res['text']}")
    if not res["accepted"]:
        print(f"flexarm: error: goal {res['text']}", file=sys.stderr)
        return 2
    return 0


def add_commands(sub) -> None:
    """Register ``goal``."""
    p = subparser(sub, "goal", "send one goal to the running trajectory (from where the "
                  "reference is, no jump; refused with a reason)")
    p.add_argument("theta1", type=_angle, help="joint 1 link angle [rad]")
    p.add_argument("theta2", type=_angle, help="joint 2 link angle [rad]")
    p.add_argument("--duration", type=_seconds, default=4.0, metavar="S",
                   help="time from now to reach it [s]")
    p.add_argument("--node", default="/trajectory", help="the trajectory node")
    p.add_argument("--wait", type=_seconds, default=5.0, metavar="S",
                   help="seconds to wait for the node and its answer")
    add_common(p)
    p.set_defaults(func=cmd_goal)
