"""``flexarm topic|node|param``: the live graph, in the shape of the ``ros2`` CLI.

There is no ``ros2`` command in this environment, so these subcommands (built on
:mod:`flex_msgs_util.introspect`) are the window into a running stack::

    flexarm topic list [-t]          flexarm node list [-a]
    flexarm topic info T [-v]        flexarm node info N
    flexarm topic hz T [--window N] [--duration S]
    flexarm topic echo T [--once] [--field F] [--count N]
    flexarm param list N [-t] | get N P | set N P V | dump N

Every subcommand takes ``--domain-id`` (default: ``ROS_DOMAIN_ID``, else 0) and ``--wait``
(seconds to wait for discovery; listings observe the graph for min(3.5 s, wait), as the
processes of a stack are discovered one by one); the structured ones take ``--json``. Human
output goes to stdout; an error (nothing found in the domain, a refused parameter, a bad
field...) is one line ``flexarm: error: ...`` on stderr with exit code 2. Ctrl-C ends
``topic echo`` (exit code 130) and ``topic hz --duration 0`` (which then prints its
result). rclpy is imported and initialised only when a subcommand runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["add_commands"]

#: Discovery wait [s] of every subcommand (as flex_msgs_util.introspect.DEFAULT_WAIT).
WAIT = 5.0
#: Minimum observation time [s] of a listing (as flex_msgs_util.introspect.DEFAULT_DISCOVERY).
DISCOVERY = 3.5
_FMT = argparse.ArgumentDefaultsHelpFormatter


def _err(msg) -> None:
    text = " ".join(str(msg).split())
    print(f"flexarm: error: {text}", file=sys.stderr)


def _seconds(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(
            f"expected a non-negative number of seconds, got {text!r}")
    return value


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _domain_id(text):
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f"expected a ROS domain id in 0..232, got {text!r}")
    return value


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _print_json(value) -> None:
    print(json.dumps(_jsonable(value), indent=2))


def _common(a) -> dict:
    """Keyword arguments every introspect call takes, from the parsed options."""
    return {"wait": a.wait, "domain_id": getattr(a, "domain_id", None)}


def _run(fn) -> int:
    """Run a handler body; map the tools' errors to one stderr line and exit code 2."""
    from flex_msgs_util.introspect import IntrospectError
    from flex_msgs_util.msgs import MessageError

    try:
        fn()
    except (IntrospectError, MessageError) as exc:
        _err(exc)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


# --------------------------------------------------------------------------- handlers


def cmd_topic_list(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        topics = ix.topic_list(show_types=a.show_types or a.json,
                               include_hidden=a.include_hidden, **_common(a))
        print(json.dumps(topics, indent=2) if a.json else ix.format_topic_list(topics))

    return _run(body)


def cmd_topic_info(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        info = ix.topic_info(a.topic, verbose=a.verbose, **_common(a))
        if a.json:
            _print_json(info)
        else:
            print(ix.format_topic_info(info))

    return _run(body)


def cmd_topic_hz(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.topic_hz(a.topic, window=a.window, duration=a.duration or None,
                          out=sys.stdout, quiet=a.json, **_common(a))
        if a.json:
            _print_json(res)

    return _run(body)


def cmd_topic_echo(a) -> int:
    from flex_msgs_util import introspect as ix

    return _run(lambda: ix.topic_echo(a.topic, once=a.once, field=getattr(a, "field", None),
                                      count=getattr(a, "count", None),
                                      timeout=getattr(a, "timeout", None), out=sys.stdout,
                                      **_common(a)))


def cmd_node_list(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        nodes = ix.node_list(include_hidden=a.all, **_common(a))
        print(json.dumps(nodes, indent=2) if a.json else ix.format_node_list(nodes))

    return _run(body)


def cmd_node_info(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        info = ix.node_info(a.node, include_hidden=a.include_hidden, **_common(a))
        print(json.dumps(info, indent=2) if a.json else ix.format_node_info(info))

    return _run(body)


def cmd_param_list(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.param_list(a.node, **_common(a))
        if a.json:
            _print_json(res)
        else:
            print(ix.format_param_list(res, show_types=a.param_type))

    return _run(body)


def cmd_param_get(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.param_get(a.node, a.name, **_common(a))
        if a.json:
            _print_json(res)
        else:
            print(ix.format_param_get(res))

    return _run(body)


def cmd_param_set(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        ix.param_set(a.node, a.name, a.value, **_common(a))
        print("Set parameter successful")

    return _run(body)


def cmd_param_dump(a) -> int:
    from flex_msgs_util import introspect as ix

    def body():
        res = ix.param_dump(a.node, **_common(a))
        if a.json:
            _print_json(res)
        else:
            sys.stdout.write(ix.format_param_dump(res))

    return _run(body)


# --------------------------------------------------------------------------- parser


def _leaf(sub, name, help_text, func, json_option=True, listing=False):
    """A leaf subcommand with the options every one of them has."""
    s = sub.add_parser(name, help=help_text, description=help_text, formatter_class=_FMT)
    s.add_argument("--domain-id", type=_domain_id, default=argparse.SUPPRESS, metavar="N",
                   help="ROS domain to inspect (default: the ROS_DOMAIN_ID environment "
                        "variable, else 0)")
    wait_help = ("seconds to wait for discovery; a listing observes the graph for "
                 f"min({DISCOVERY:g}, S) s, as processes are discovered one by one"
                 if listing else
                 "seconds to wait for discovery (the node, topic or publisher needed)")
    s.add_argument("--wait", type=_seconds, default=WAIT, metavar="S", help=wait_help)
    if json_option:
        s.add_argument("--json", action="store_true", help="print JSON instead of text")
    s.set_defaults(func=func)
    return s


def _group(subparsers, name, help_text):
    g = subparsers.add_parser(name, help=help_text, description=help_text, formatter_class=_FMT)
    return g.add_subparsers(dest=f"{name}_cmd", required=True, metavar="COMMAND")


def add_commands(subparsers) -> None:
    """Add the ``topic``, ``node`` and ``param`` subcommands to an argparse subparsers object.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From ``parser.add_subparsers()``; each leaf sets ``func(args) -> int``.
    """
    t = _group(subparsers, "topic", "inspect live topics (like ros2 topic)")
    s = _leaf(t, "list", "list the topics of the graph", cmd_topic_list, listing=True)
    s.add_argument("-t", "--show-types", action="store_true", help="show each topic's type")
    s.add_argument("--include-hidden", action="store_true",
                   help="also list hidden topics (a name part starting with _)")
    s = _leaf(t, "info", "type and publisher/subscription counts of a topic", cmd_topic_info,
              listing=True)
    s.add_argument("topic", help="topic name, e.g. /joint_states")
    s.add_argument("-v", "--verbose", action="store_true",
                   help="every endpoint: node, type, GID and QoS profile")
    s = _leaf(t, "hz", "measure the rate of a topic (receive times; the publisher's rate "
              "from the DDS sequence numbers when this tool misses messages)", cmd_topic_hz)
    s.add_argument("topic", help="topic name, e.g. /joint_states")
    s.add_argument("--window", type=_positive_int, default=10000, metavar="N",
                   help="number of most recent intervals the statistics use")
    s.add_argument("--duration", type=_seconds, default=5.0, metavar="S",
                   help="seconds to measure (0: until Ctrl-C)")
    s = _leaf(t, "echo", "print the messages of a topic as YAML", cmd_topic_echo,
              json_option=False)
    s.add_argument("topic", help="topic name, e.g. /joint_states")
    s.add_argument("--once", action="store_true", help="print one message and exit")
    s.add_argument("--field", metavar="F", default=argparse.SUPPRESS,
                   help="print only this field, dotted, e.g. header.stamp or position.0 "
                        "(default: the whole message)")
    s.add_argument("--count", type=_positive_int, metavar="N", default=argparse.SUPPRESS,
                   help="exit after N messages (default: no limit)")
    s.add_argument("--timeout", type=_seconds, default=argparse.SUPPRESS, metavar="S",
                   help="give up S seconds after subscribing (default: wait for ever)")

    n = _group(subparsers, "node", "inspect live nodes (like ros2 node)")
    s = _leaf(n, "list", "list the nodes of the graph", cmd_node_list, listing=True)
    s.add_argument("-a", "--all", action="store_true",
                   help="also list hidden nodes (name starting with _)")
    s = _leaf(n, "info", "topics, services and actions of a node", cmd_node_info)
    s.add_argument("node", help="node name, e.g. /plant (a unique base name is enough)")
    s.add_argument("--include-hidden", action="store_true",
                   help="also list hidden topics and services")

    p = _group(subparsers, "param", "inspect and set node parameters (like ros2 param)")
    s = _leaf(p, "list", "list the parameters of a node", cmd_param_list)
    s.add_argument("node", help="node name, e.g. /plant")
    s.add_argument("-t", "--param-type", action="store_true", help="show each type")
    s = _leaf(p, "get", "print a parameter's value", cmd_param_get)
    s.add_argument("node", help="node name, e.g. /plant")
    s.add_argument("name", help="parameter name")
    s = _leaf(p, "set", "set a parameter (the value is parsed as YAML)", cmd_param_set,
              json_option=False)
    s.add_argument("node", help="node name, e.g. /plant")
    s.add_argument("name", help="parameter name")
    s.add_argument("value", help="new value as YAML: true, 3, 0.5, [1.0, 2.0], text")
    s = _leaf(p, "dump", "print all parameters as a --params-file YAML", cmd_param_dump)
    s.add_argument("node", help="node name, e.g. /plant")
