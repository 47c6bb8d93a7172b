"""Lifecycle nodes of a live graph, like ``ros2 lifecycle``: their states and transitions.

Through the standard services of ``rclpy.lifecycle`` nodes (``lifecycle_msgs/srv``
``GetState``, ``ChangeState``, ``GetAvailableTransitions`` on ``<node>/get_state``,
``<node>/change_state``, ``<node>/get_available_transitions``):

* :func:`lifecycle_list`: every node that offers ``~/get_state``, with its state label;
* :func:`lifecycle_get`: one node's state (``unconfigured``, ``inactive``, ``active``,
  ``finalized``);
* :func:`lifecycle_set`: request a transition by label (``configure``, ``activate``,
  ``deactivate``, ``cleanup``, ``shutdown``); a transition the node's state does not allow
  is refused with one line naming the allowed ones (the request is not sent).

The node may be given with or without its leading ``/``.
"""

from __future__ import annotations

import time

from .errors import NotFoundError, UsageError, WaitTimeoutError
from .session import DEFAULT_WAIT, _Session

__all__ = ["TRANSITION_LABELS", "lifecycle_get", "lifecycle_list", "lifecycle_set"]

#: The labels ``lifecycle_set`` takes (``shutdown`` picks the one of the current state).
TRANSITION_LABELS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


def _client(session, srv_type, node, service):
    client = session.node.create_client(srv_type, f"{node}/{service}")
    deadline = time.monotonic() + session.wait
    while not client.service_is_ready():
        if time.monotonic() >= deadline or not session.ok():
            session.node.destroy_client(client)
            raise NotFoundError(f"node {node} offers no {service} service (not a lifecycle "
                                f"node?) {session.hint()}")
        session.spin(0.05)
    return client


def _state(session, node) -> str:
    from lifecycle_msgs.srv import GetState

    client = _client(session, GetState, node, "get_state")
    try:
        res = session.wait_future(client.call_async(GetState.Request()),
                                  f"get_state of {node}")
    finally:
        session.node.destroy_client(client)
    return res.current_state.label


def _lifecycle_nodes(session) -> list[str]:
    """Nodes that offer ``~/get_state`` (of type lifecycle_msgs/srv/GetState)."""
    out = []
    for name, types in session.node.get_service_names_and_types():
        if name.endswith("/get_state") and "lifecycle_msgs/srv/GetState" in types:
            node = name[: -len("/get_state")]
            if node and not node.rsplit("/", 1)[-1].startswith("_"):
                out.append(node)
    return sorted(out)


def lifecycle_list(*, wait=DEFAULT_WAIT, context=None, domain_id=None) -> dict:
    """The lifecycle nodes of the graph and their states, like ``ros2 lifecycle nodes``
    (with each node's state).

    Returns
    -------
    dict
        ``nodes``: ``[{"node", "state"}]`` sorted by name.

    Raises
    ------
    NotFoundError
        No lifecycle node appeared within ``wait``.
    """
    with _Session("lifecycle", context, domain_id, wait) as s:
        found = s.poll(lambda: tuple(_lifecycle_nodes(s)) or None, complete=True)
        if not found:
            raise NotFoundError(f"no lifecycle node {s.hint()}")
        return {"nodes": [{"node": n, "state": _state(s, n)} for n in found]}


def lifecycle_get(node, *, wait=DEFAULT_WAIT, context=None, domain_id=None) -> dict:
    """One node's lifecycle state, like ``ros2 lifecycle get NODE``.

    Returns
    -------
    dict
        ``node`` (full name) and ``state`` (its label).
    """
    with _Session("lifecycle", context, domain_id, wait) as s:
        full = s.find_node(node)
        return {"node": full, "state": _state(s, full)}


def lifecycle_set(node, transition, *, wait=DEFAULT_WAIT, context=None,
                  domain_id=None) -> dict:
    """Request a transition of a node, like ``ros2 lifecycle set NODE TRANSITION``.

    Parameters
    ----------
    node : str
        Full node name, or a base name unique in the graph (with or without ``/``).
    transition : str
        One of :data:`TRANSITION_LABELS`.

    Returns
    -------
    dict
        ``node``, ``transition``, ``success`` (the node's answer), ``state`` (after).

    Raises
    ------
    UsageError
        An unknown transition, or one the node's current state does not allow (the text
        names the allowed ones; nothing is sent).
    """
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions

    if transition not in TRANSITION_LABELS:
        raise UsageError(f"transition must be one of {', '.join(TRANSITION_LABELS)}, got "
                         f"{transition!r}")
    with _Session("lifecycle", context, domain_id, wait) as s:
        full = s.find_node(node)
        client = _client(s, GetAvailableTransitions, full, "get_available_transitions")
        try:
            res = s.wait_future(client.call_async(GetAvailableTransitions.Request()),
                                f"get_available_transitions of {full}")
        finally:
            s.node.destroy_client(client)
        allowed = {t.transition.label: t.transition.id for t in res.available_transitions}
        label = transition
        if transition == "shutdown":  # unconfigured_shutdown, inactive_shutdown, ...
            label = next((k for k in allowed if k.endswith("shutdown")), transition)
        if label not in allowed:
            state = _state(s, full)
            raise UsageError(f"transition {transition!r} is not allowed from state {state!r} "
                             f"of {full} (allowed: {', '.join(sorted(allowed)) or 'none'})")
        client = _client(s, ChangeState, full, "change_state")
        try:
            req = ChangeState.Request(transition=Transition(id=allowed[label], label=label))
            res = s.wait_future(client.call_async(req), f"change_state of {full}")
        finally:
            s.node.destroy_client(client)
        if res is None:
            raise WaitTimeoutError(f"change_state of {full} got no answer")
        return {"node": full, "transition": transition, "success": bool(res.success),
                "state": _state(s, full)}
