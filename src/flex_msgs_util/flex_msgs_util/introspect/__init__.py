"""Inspect a running stack like the ``ros2`` CLI: topics, nodes and parameters.

``ros2cli`` cannot be installed in this environment, so these functions (and the
``flexarm topic|node|param`` commands built on them, :mod:`flex_cli.ros`) are the
window into a live graph. They use rclpy's graph API and the standard parameter services
(``rcl_interfaces/srv/ListParameters``, ``DescribeParameters``, ``GetParameters``,
``SetParameters`` through :class:`rclpy.parameter_client.AsyncParameterClient`).

* :func:`topic_list`, :func:`topic_info`, :func:`topic_hz`, :func:`topic_echo`
* :func:`node_list`, :func:`node_info`
* :func:`param_list`, :func:`param_get`, :func:`param_set`, :func:`param_dump`
* :func:`lifecycle_list`, :func:`lifecycle_get`, :func:`lifecycle_set` (the lifecycle
  services of ``rclpy.lifecycle`` nodes)
* ``format_*``: the human-readable text of each result, in the ``ros2`` layout.

Every function works through a hidden tool node (``_flexarm_<tool>_<pid>_<n>``, not shown by
:func:`node_list` and left out of endpoint counts) on a private context in the domain of
``ROS_DOMAIN_ID`` (or ``domain_id``), or on a given context.

Discovery takes time (there is no daemon holding the graph, as ``ros2`` has): each function
waits up to ``wait`` seconds for what it needs (a node, a topic, a publisher), then
``settle`` seconds for the graph to stop changing. Listings (:func:`topic_list`,
:func:`node_list`, the counts of :func:`topic_info`) also observe the graph for at least
``discovery`` seconds when the tool joins with a new participant: a Fast DDS participant
learns of the others only at their next announcement (every 3 s), so processes of the stack
are discovered one by one over ~3 s. When what was asked for does not appear, a one-line
:class:`NotFoundError` names the domain, e.g. ``no publisher on /joint_states in domain 42
within 5 s; is the stack running there? (set ROS_DOMAIN_ID or pass --domain-id)``.

Modules: :mod:`~flex_msgs_util.introspect.topics` (:func:`topic_list`, :func:`topic_info`),
:mod:`~flex_msgs_util.introspect.subscribe` (:func:`topic_hz`, :func:`topic_echo`),
:mod:`~flex_msgs_util.introspect.nodes`, :mod:`~flex_msgs_util.introspect.parameters`, on
:mod:`~flex_msgs_util.introspect.session` (the tool node, the discovery waits) and
:mod:`~flex_msgs_util.introspect.errors`. Every public name is re-exported here: import
from ``flex_msgs_util.introspect``.
"""

from __future__ import annotations

from .errors import (
    IntrospectError,
    NotFoundError,
    ParameterRefusedError,
    UsageError,
    WaitTimeoutError,
)
from .lifecycle import TRANSITION_LABELS, lifecycle_get, lifecycle_list, lifecycle_set
from .nodes import format_node_info, format_node_list, node_info, node_list
from .parameters import (
    format_param_dump,
    format_param_get,
    format_param_list,
    param_dump,
    param_get,
    param_list,
    param_set,
    parse_parameter_value,
)
from .session import DEFAULT_DISCOVERY as DEFAULT_DISCOVERY
from .session import DEFAULT_SETTLE, DEFAULT_WAIT
from .subscribe import DEFAULT_WINDOW, format_hz, topic_echo, topic_hz
from .topics import format_topic_info, format_topic_list, topic_info, topic_list

__all__ = [
    "DEFAULT_SETTLE",
    "DEFAULT_WAIT",
    "DEFAULT_WINDOW",
    "TRANSITION_LABELS",
    "IntrospectError",
    "NotFoundError",
    "ParameterRefusedError",
    "UsageError",
    "WaitTimeoutError",
    "format_hz",
    "format_node_info",
    "format_node_list",
    "format_param_dump",
    "format_param_get",
    "format_param_list",
    "format_topic_info",
    "format_topic_list",
    "lifecycle_get",
    "lifecycle_list",
    "lifecycle_set",
    "node_info",
    "node_list",
    "param_dump",
    "param_get",
    "param_list",
    "param_set",
    "parse_parameter_value",
    "topic_echo",
    "topic_hz",
    "topic_info",
    "topic_list",
]
