"""Print the messages of a live topic as YAML, like ``ros2 topic echo``."""

from __future__ import annotations

import itertools
import math
import os
import sys
import time

from .bag import adapt_qos
from .msgs import MessageError, get_message_class, message_to_yaml, tool_node

__all__ = ["echo", "wait_for_topic"]

_counter = itertools.count()


def _ok(context):
    return context.ok()


def wait_for_topic(node, executor, topic, timeout=None, type_name=None):
    """Spin until ``topic`` has a type in the graph (and a publisher if no type is given).

    Parameters
    ----------
    node : rclpy.node.Node
    executor : rclpy.executors.Executor
        Spun while waiting (``node`` must be added to it).
    topic : str
        Fully qualified topic name.
    timeout : float or None
        Seconds; None waits until the context shuts down.
    type_name : str, optional
        Known type: return as soon as a publisher appears or the timeout passes.

    Returns
    -------
    tuple
        ``(type_name or None, offered QoS profiles)``.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    while _ok(node.context):
        types = dict(node.get_topic_names_and_types()).get(topic)
        offers = [i.qos_profile for i in node.get_publishers_info_by_topic(topic)]
        if types and offers:
            if len(types) != 1 and type_name is None:
                raise MessageError(f"topic {topic} has several types {types}; pass type_name")
            return (type_name or types[0]), offers
        if deadline is not None and time.monotonic() >= deadline:
            return (types[0] if types and len(types) == 1 else type_name), offers
        remaining = 0.05 if deadline is None else min(0.05, max(0.0, deadline - time.monotonic()))
        executor.spin_once(timeout_sec=remaining)
    return type_name, []


def echo(topic, count=None, timeout=None, context=None, out=sys.stdout, type_name=None, *,
         qos=None):
    """Print messages of a live topic as YAML documents (each followed by ``---``).

    Waits for the topic to appear in the graph to learn its type (unless ``type_name`` is
    given) and the QoS its publishers offer, subscribes with a compatible QoS (as the
    recorder does: :func:`flex_msgs_util.bag.adapt_qos`), and prints until ``count``
    messages were printed, ``timeout`` passed or the context shut down.

    Parameters
    ----------
    topic : str
        Topic name (relative names are resolved like a node in the root namespace would).
    count : int, optional
        Stop after this many messages (None: no limit).
    timeout : float, optional
        Overall time limit in seconds, discovery included (None: no limit).
    context : rclpy.context.Context, optional
        An initialised context; default: a private one, initialised and shut down here.
    out : file-like, optional
        Where to print (flushed after each message).
    type_name : str, optional
        ``pkg/msg/Type``; skips waiting for the type in the graph.
    qos : rclpy.qos.QoSProfile, optional
        Subscription QoS, overriding the adaptation to the offered profiles.

    Returns
    -------
    int
        Number of messages printed.

    Raises
    ------
    TimeoutError
        The topic's type could not be learned within ``timeout``.
    MessageError
        Unknown ``type_name``, a type that differs from the graph's, or several types.
    ValueError
        A bad ``count`` or ``timeout``.
    """

    if count is not None and (isinstance(count, bool) or not isinstance(count, int)
                              or count < 1):
        raise ValueError(f"count must be a positive integer or None, got {count!r}")
    if timeout is not None and (isinstance(timeout, bool) or not math.isfinite(timeout)
                                or timeout < 0):
        raise ValueError(f"timeout must be a non-negative number of seconds, got {timeout!r}")
    if type_name is not None:
        get_message_class(type_name)
    start = time.monotonic()
    printed = 0
    with tool_node(f"_flexarm_echo_{os.getpid()}_{next(_counter)}", context) as (
            context, node, executor):
        name = node.resolve_topic_name(topic)
        found, offers = wait_for_topic(node, executor, name, timeout, type_name)
        if found is None:
            raise TimeoutError(f"topic {name} did not appear within {timeout} s "
                               "(pass type_name to subscribe anyway)")
        if type_name is not None and found != type_name:
            raise MessageError(f"topic {name} has type {found}, not {type_name}")
        msg_cls = get_message_class(found)
        sub_qos = qos if qos is not None else adapt_qos(offers, depth=10)

        def callback(msg):
            nonlocal printed
            if count is not None and printed >= count:
                return
            out.write(message_to_yaml(msg))
            out.flush()
            printed += 1

        node.create_subscription(msg_cls, name, callback, sub_qos)
        deadline = None if timeout is None else start + timeout
        while _ok(context) and (count is None or printed < count):
            if deadline is None:
                wait = 0.1
            else:
                wait = deadline - time.monotonic()
                if wait <= 0:
                    break
            executor.spin_once(timeout_sec=min(wait, 0.1))
        return printed
