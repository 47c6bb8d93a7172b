"""``flexarm lifecycle list|get|set``: the managed nodes' states, like ``ros2 lifecycle``.

The trajectory, the slow and fast controllers and the torque summer are lifecycle nodes
(:mod:`flex_msgs_util.managed`)::

    flexarm lifecycle list                 every lifecycle node and its state
    flexarm lifecycle get NODE             its state: unconfigured, inactive, active, finalized
    flexarm lifecycle set NODE TRANSITION  configure, activate, deactivate, cleanup, shutdown

NODE may be given with or without the leading ``/``. A transition the node's state does not
allow is refused with one line naming the allowed ones (exit code 2); the node lives on.
"""

from __future__ import annotations

import json

from .ros import _common, _group, _leaf, _run

__all__ = ["add_commands"]


def cmd_list(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.lifecycle_list(**_common(a))
        if a.json:
            print(json.dumps(res, indent=2))
        else:
            for row in res["nodes"]:
                print(f"{row['node']}: {row['state']}")

    return _run(body)


def cmd_get(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.lifecycle_get(a.node, **_common(a))
        print(json.dumps(res, indent=2) if a.json else res["state"])

    return _run(body)


def cmd_set(a) -> int:
    from flex_msgs_util import introspect as ix

    code = {}

    def body():
        res = ix.lifecycle_set(a.node, a.transition, **_common(a))
        if a.json:
            print(json.dumps(res, indent=2))
        elif res["success"]:
            print(f"Transitioning successful: {res['node']} is {res['state']}")
        else:
            print(f"Transitioning failed: {res['node']} is {res['state']} (see its log)")
        code["rc"] = 0 if res["success"] else 1

    rc = _run(body)
    return rc or code.get("rc", 0)


def add_commands(subparsers) -> None:
    """Add ``lifecycle list|get|set``."""
    from flex_msgs_util.introspect import TRANSITION_LABELS

    g = _group(subparsers, "lifecycle", "states and transitions of the managed nodes (like "
               "ros2 lifecycle)")
    _leaf(g, "list", "every lifecycle node of the graph and its state", cmd_list,
          listing=True)
    s = _leaf(g, "get", "a node's lifecycle state", cmd_get)
    s.add_argument("node", help="node name, e.g. /slow_controller or slow_controller")
    s = _leaf(g, "set", "request a transition of a node", cmd_set)
    s.add_argument("node", help="node name, e.g. /slow_controller or slow_controller")
    s.add_argument("transition", choices=TRANSITION_LABELS, help="the transition")
