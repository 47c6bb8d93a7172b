"""Tests of flex_msgs_util.introspect and the ``flexarm topic|node|param`` commands.

Everything runs against live nodes: a talker (JointState at 50 Hz, parameters incl. a
read-only one and one with a range) and a listener (best-effort subscription, a service)
spun by their own executor in a background thread, inspected through the real graph and
parameter services, and one publisher in a separate process. Names carry this process's id;
the ROS domain is the one of the test run (ROS_DOMAIN_ID).
"""

import argparse
import io
import json
import os
import re
import selectors
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from flex_msgs_util import introspect as ix

pytestmark = pytest.mark.ros

PID = os.getpid()
NS = f"/itest{PID}"
TALKER = f"{NS}/talker"
LISTENER = f"{NS}/listener"
CHATTER = f"{NS}/chatter"
RATE_HZ = 50.0
HINT = "is the stack running there? (set ROS_DOMAIN_ID or pass --domain-id)"


def _cli_ros():
    """``flex_cli.ros`` (flex_cli may not be installed: use src/)."""
    try:
        from flex_cli import ros as cli_ros
    except ImportError:
        sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "flex_cli"))
        from flex_cli import ros as cli_ros
    return cli_ros


class Live:
    """The nodes under inspection and their background executor."""

    def __init__(self, context):
        self.context = context
        self.talker = Node("talker", namespace=NS, context=context)
        t = self.talker
        t.declare_parameter("gain", 1.5, ParameterDescriptor(
            description="loop gain",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0)]))
        t.declare_parameter("mode", "lockstep", ParameterDescriptor(read_only=True))
        t.declare_parameter("count", 3, ParameterDescriptor(
            integer_range=[IntegerRange(from_value=0, to_value=100)]))
        t.declare_parameter("names", ["a", "b"])
        t.declare_parameter("limits.max", 0.25)
        t.declare_parameter("limits.enabled", True)
        self.pub = t.create_publisher(JointState, "chatter", 10)
        self.sent = 0
        t.create_timer(1.0 / RATE_HZ, self._tick)

        self.listener = Node("listener", namespace=NS, context=context)
        self.received = 0
        self.listener.create_subscription(JointState, "chatter", self._got,
                                          qos_profile_sensor_data)
        self.listener.create_service(Trigger, "~/reset", lambda req, res: res)

        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.talker)
        self.executor.add_node(self.listener)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        # Not executor.spin(): shutdown() destroys the executor's guard condition after at
        # most its timeout, and a spin still inside spin_once then fails in its thread (a
        # loaded CI run: AttributeError 'NoneType' has no attribute 'trigger').
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _tick(self):
        self.sent += 1
        msg = JointState(name=["j1", "j2"], position=[0.1 * self.sent, 2.0])
        msg.header.stamp = self.talker.get_clock().now().to_msg()
        self.pub.publish(msg)

    def _got(self, _msg):
        self.received += 1

    def close(self):
        self._stop.set()
        self.thread.join(timeout=10.0)
        assert not self.thread.is_alive(), "the spin thread did not stop"
        self.executor.shutdown(timeout_sec=2.0)
        self.talker.destroy_node()
        self.listener.destroy_node()


@pytest.fixture
def live(ros_context):
    stack = Live(ros_context)
    try:
        yield stack
    finally:
        stack.close()


def _docs(text):
    return [d for d in yaml.safe_load_all(text) if d is not None]


# --------------------------------------------------------------------------- topics


def test_topic_list_with_types(live):
    topics = ix.topic_list(show_types=True, context=live.context)
    assert {"name": CHATTER, "types": ["sensor_msgs/msg/JointState"]} in topics
    assert [t["name"] for t in topics] == sorted(t["name"] for t in topics)
    assert not any("/_" in t["name"] for t in topics)
    names = ix.topic_list(context=live.context)
    assert CHATTER in names and "/rosout" in names
    text = ix.format_topic_list(topics)
    assert f"{CHATTER} [sensor_msgs/msg/JointState]" in text.splitlines()


def test_topic_info_counts_and_verbose(live):
    info = ix.topic_info(CHATTER, context=live.context)
    assert info == {"topic": CHATTER, "types": ["sensor_msgs/msg/JointState"],
                    "publisher_count": 1, "subscription_count": 1}
    assert ix.format_topic_info(info).splitlines() == [
        "Type: sensor_msgs/msg/JointState", "Publisher count: 1", "Subscription count: 1"]

    # relative names resolve in the root namespace
    assert ix.topic_info(CHATTER.lstrip("/"), context=live.context)["topic"] == CHATTER

    v = ix.topic_info(CHATTER, verbose=True, context=live.context)
    (pub,), (sub,) = v["publishers"], v["subscriptions"]
    assert (pub["node_name"], pub["node_namespace"], pub["endpoint_type"]) == (
        "talker", NS, "PUBLISHER")
    assert (sub["node_name"], sub["node_namespace"], sub["endpoint_type"]) == (
        "listener", NS, "SUBSCRIPTION")
    assert pub["topic_type"] == "sensor_msgs/msg/JointState"
    assert pub["topic_type_hash"].startswith("RIHS01_")
    for e in (pub, sub):
        assert re.fullmatch(r"[0-9a-f]{2}(\.[0-9a-f]{2}){7,}", e["gid"]), e["gid"]
    assert pub["gid"] != sub["gid"]
    assert pub["qos"]["reliability"] == "RELIABLE"
    assert sub["qos"]["reliability"] == "BEST_EFFORT"  # qos_profile_sensor_data
    assert pub["qos"]["durability"] == "VOLATILE"
    text = ix.format_topic_info(v)
    for line in ("Publisher count: 1", "Subscription count: 1", "Node name: talker",
                 "Node name: listener", f"Node namespace: {NS}", "Endpoint type: SUBSCRIPTION",
                 "  Reliability: BEST_EFFORT", "  Liveliness lease duration: Infinite",
                 f"GID: {pub['gid']}"):
        assert line in text.splitlines(), line


def test_published_rate_counts_the_messages_a_slow_receiver_missed():
    from flex_msgs_util.introspect.subscribe import _published_stats

    ms = 1_000_000
    # 1 kHz publisher (source stamps 1 ms apart, numbers 1..101), every other one received.
    sent = [(k * ms, k + 1) for k in range(0, 101, 2)]
    res = _published_stats(sent)
    assert res["published_hz"] == pytest.approx(1000.0)
    assert res["published"] == 101 and res["missed"] == 50
    # Several writers (numbers not increasing) or no numbers: no claim.
    assert _published_stats([(0, 5), (ms, 1), (2 * ms, 6)]) is None
    assert _published_stats([(0, None), (ms, None)]) is None
    assert _published_stats([(0, 1)]) is None
    text = ix.format_hz({"rate_hz": 500.0, "min_s": 0.002, "max_s": 0.002, "std_dev_s": 0.0,
                         "window": 51, **res})
    assert "published rate: 1000.000 (this tool missed 50 of 101 messages" in text


def test_topic_hz_of_a_50_hz_publisher(live):
    out = io.StringIO()
    res = ix.topic_hz(CHATTER, duration=3.0, out=out, context=live.context)
    assert 0.8 * RATE_HZ <= res["rate_hz"] <= 1.2 * RATE_HZ, res
    assert res["min_s"] <= 1.0 / res["rate_hz"] <= res["max_s"]
    assert res["std_dev_s"] >= 0.0
    assert res["window"] == res["messages"] >= 0.8 * RATE_HZ * 3.0 - 5
    # The publisher's own count agrees at 50 Hz, where nothing is missed.
    assert res["published_hz"] == pytest.approx(RATE_HZ, rel=0.2)
    assert res["missed"] == 0 and res["published"] == res["window"]
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("average rate: ")
    assert re.fullmatch(r"\tmin: \d+\.\d{3}s max: \d+\.\d{3}s std dev: \d+\.\d{5}s window: \d+",
                        lines[1]), lines[1]
    assert len([x for x in lines if x.startswith("average rate")]) >= 2  # one a second

    small = ix.topic_hz(CHATTER, window=5, duration=1.0, quiet=True, context=live.context)
    assert small["window"] == 6 and small["messages"] > 6  # 5 intervals, 6 messages
    assert 0.7 * RATE_HZ <= small["rate_hz"] <= 1.3 * RATE_HZ
    with pytest.raises(ValueError, match="window must be a positive integer"):
        ix.topic_hz(CHATTER, window=0, context=live.context)


def test_topic_echo_once_and_field(live):
    out = io.StringIO()
    assert ix.topic_echo(CHATTER, once=True, out=out, context=live.context) == 1
    assert out.getvalue().endswith("---\n")
    (doc,) = _docs(out.getvalue())
    assert list(doc) == ["header", "name", "position", "velocity", "effort"]
    assert doc["name"] == ["j1", "j2"] and doc["position"][1] == 2.0
    assert set(doc["header"]["stamp"]) == {"sec", "nanosec"}

    out = io.StringIO()
    ix.topic_echo(CHATTER, once=True, field="header.stamp", out=out, context=live.context)
    (stamp,) = _docs(out.getvalue())
    assert set(stamp) == {"sec", "nanosec"} and stamp["sec"] > 0

    out = io.StringIO()
    assert ix.topic_echo(CHATTER, field="position", count=3, out=out,
                         context=live.context) == 3
    positions = _docs(out.getvalue())
    assert len(positions) == 3 and all(p[1] == 2.0 for p in positions)
    firsts = [p[0] for p in positions]
    assert firsts == sorted(firsts) and len(set(firsts)) == 3  # 3 successive messages

    out = io.StringIO()
    ix.topic_echo(CHATTER, once=True, field="name.1", out=out, context=live.context)
    assert out.getvalue() == "j2\n---\n"

    with pytest.raises(ValueError, match=r"no field 'header\.nope': header has fields "
                                         r"stamp, frame_id"):
        ix.topic_echo(CHATTER, once=True, field="header.nope", context=live.context)
    with pytest.raises(ValueError, match="field must be dotted field names"):
        ix.topic_echo(CHATTER, once=True, field="header..stamp", context=live.context)
    with pytest.raises(ValueError, match="conflicts with count=2"):
        ix.topic_echo(CHATTER, once=True, count=2, context=live.context)


# --------------------------------------------------------------------------- nodes


def test_node_list_and_info(live):
    nodes = ix.node_list(context=live.context)
    assert TALKER in nodes and LISTENER in nodes
    assert nodes == sorted(nodes)
    assert not any(n.rsplit("/", 1)[1].startswith("_") for n in nodes)  # tool node hidden
    assert ix.format_node_list(nodes).splitlines() == nodes

    info = ix.node_info(LISTENER, context=live.context)
    assert info["name"] == LISTENER
    assert {"name": CHATTER, "types": ["sensor_msgs/msg/JointState"]} in info["subscribers"]
    assert {"name": "/rosout", "types": ["rcl_interfaces/msg/Log"]} in info["publishers"]
    servers = {s["name"]: s["types"] for s in info["service_servers"]}
    assert servers[f"{LISTENER}/reset"] == ["std_srvs/srv/Trigger"]
    assert servers[f"{LISTENER}/get_parameters"] == ["rcl_interfaces/srv/GetParameters"]
    assert info["action_servers"] == [] and info["action_clients"] == []
    text = ix.format_node_info(info).splitlines()
    assert text[0] == LISTENER
    sub_at = text.index("  Subscribers:")
    assert f"    {CHATTER}: sensor_msgs/msg/JointState" in text[sub_at:text.index("  Publishers:")]
    assert f"    {LISTENER}/reset: std_srvs/srv/Trigger" in text
    assert text[-2:] == ["  Action Servers:", "  Action Clients:"]

    talker = ix.node_info("talker", context=live.context)  # a unique base name is enough
    assert talker["name"] == TALKER
    assert {"name": CHATTER, "types": ["sensor_msgs/msg/JointState"]} in talker["publishers"]


# --------------------------------------------------------------------------- parameters


def test_param_list_get_set(live):
    ctx = live.context
    res = ix.param_list(TALKER, context=ctx)
    assert res["node"] == TALKER
    params = {p["name"]: p for p in res["parameters"]}
    assert {"gain", "mode", "count", "names", "limits.max", "use_sim_time"} <= set(params)
    assert params["gain"]["type"] == "double" and params["gain"]["description"] == "loop gain"
    assert params["mode"]["read_only"] and not params["gain"]["read_only"]
    assert params["names"]["type"] == "string array"
    text = ix.format_param_list(res, show_types=True).splitlines()
    assert text[0] == f"{TALKER}:" and "  gain (type: double)" in text

    got = ix.param_get(TALKER, "gain", context=ctx)
    assert got == {"node": TALKER, "name": "gain", "type": "double", "value": 1.5}
    assert ix.format_param_get(got) == "Double value is: 1.5"
    assert ix.format_param_get(ix.param_get(TALKER, "names", context=ctx)) == (
        "String values are: ['a', 'b']")

    assert ix.param_set(TALKER, "gain", "2.5", context=ctx)["value"] == 2.5
    assert live.talker.get_parameter("gain").value == 2.5  # the node itself changed
    ix.param_set(TALKER, "gain", "3", context=ctx)  # an integer for a double: sent as 3.0
    assert live.talker.get_parameter("gain").value == 3.0
    ix.param_set(TALKER, "names", "[x, y, z]", context=ctx)
    assert live.talker.get_parameter("names").value == ["x", "y", "z"]
    ix.param_set(TALKER, "limits.enabled", "false", context=ctx)
    assert live.talker.get_parameter("limits.enabled").value is False

    with pytest.raises(ix.ParameterRefusedError, match="read-only parameter: mode"):
        ix.param_set(TALKER, "mode", "realtime", context=ctx)
    assert live.talker.get_parameter("mode").value == "lockstep"
    with pytest.raises(ValueError, match=r"refused gain = 20\.0: Parameter gain out of range"):
        ix.param_set(TALKER, "gain", "20", context=ctx)
    assert live.talker.get_parameter("gain").value == 3.0
    with pytest.raises(ValueError, match="refused count = 500: Parameter count out of range"):
        ix.param_set(TALKER, "count", "500", context=ctx)
    with pytest.raises(ValueError, match="refused count = 'many': Wrong parameter type"):
        ix.param_set(TALKER, "count", "many", context=ctx)
    with pytest.raises(LookupError, match=f"node {TALKER} has no parameter 'gian'; "
                                          "did you mean gain"):
        ix.param_get(TALKER, "gian", context=ctx)


def test_parse_parameter_value_like_ros2_param_set():
    p = ix.parse_parameter_value
    assert p("true") is True and p("3") == 3 and p("0.5") == 0.5 and p("1e-3") == 1e-3
    assert isinstance(p("3"), int) and isinstance(p("-2E+2"), float)
    assert p("[1, 2]") == [1, 2] and p("[1, 2.5]") == [1.0, 2.5] and p("[1e-3, 2]") == [1e-3, 2.0]
    assert p("[a, b]") == ["a", "b"] and p("[true, false]") == [True, False]
    assert p("hello world") == "hello world" and p("{a: 1}") == "{a: 1}"
    assert p("[1, a]") == "[1, a]" and p("[") == "["


def test_param_dump_round_trips(live, tmp_path):
    ix.param_set(TALKER, "gain", "4.25", context=live.context)
    dump = ix.param_dump(TALKER, context=live.context)
    text = ix.format_param_dump(dump)
    data = yaml.safe_load(text)
    assert data == dump and list(data) == [TALKER]
    params = data[TALKER]["ros__parameters"]
    assert params["gain"] == 4.25 and params["mode"] == "lockstep" and params["count"] == 3
    assert params["names"] == ["a", "b"]
    assert params["limits"] == {"enabled": True, "max": 0.25}  # dotted names nested
    assert params["use_sim_time"] is False

    # rcl's own parameter-file parser loads it back into a node of that name
    path = tmp_path / "talker.yaml"
    path.write_text(text)
    ctx = Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(path)])
    try:
        node = Node("talker", namespace=NS, context=ctx, start_parameter_services=False,
                    automatically_declare_parameters_from_overrides=True)
        try:
            values = {n: node.get_parameter(n).value
                      for n in ("gain", "mode", "count", "names", "limits.max",
                                "limits.enabled")}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert values == {"gain": 4.25, "mode": "lockstep", "count": 3, "names": ["a", "b"],
                      "limits.max": 0.25, "limits.enabled": True}


# --------------------------------------------------------------------------- errors


def test_nothing_there_errors_name_the_domain(ros_context):
    domain = ros_context.get_domain_id()
    assert domain == int(os.environ["ROS_DOMAIN_ID"])
    topic = f"/nobody{PID}/joint_states"
    expected = f"no publisher on {topic} in domain {domain} within 1 s; {HINT}"
    with pytest.raises(LookupError) as exc:
        ix.topic_echo(topic, once=True, wait=1.0, context=ros_context)
    assert str(exc.value) == expected
    with pytest.raises(LookupError) as exc:
        ix.topic_hz(topic, wait=1.0, context=ros_context)
    assert str(exc.value) == expected
    with pytest.raises(LookupError, match=f"^topic {topic} not found in domain {domain} "):
        ix.topic_info(topic, wait=1.0, context=ros_context)
    with pytest.raises(LookupError) as exc:
        ix.node_info(f"/nobody{PID}/plant", wait=1.0, context=ros_context)
    assert str(exc.value) == (f"node /nobody{PID}/plant not found in domain {domain} "
                              f"within 1 s; {HINT}")
    with pytest.raises(LookupError, match=f"^node /nobody{PID}/plant not found in domain "):
        ix.param_get(f"/nobody{PID}/plant", "gain", wait=1.0, context=ros_context)

    # a private context in another domain: the message names that domain
    other = (domain + 7) % 100 + 1
    with pytest.raises(LookupError, match=f"^no publisher on {topic} in domain {other} "
                                          r"within 0\.5 s;"):
        ix.topic_echo(topic, wait=0.5, domain_id=other)


# --------------------------------------------------------------------------- CLI


def _parser():
    ap = argparse.ArgumentParser(prog="flexarm")
    _cli_ros().add_commands(ap.add_subparsers(dest="cmd", required=True))
    return ap


def _run(capsys, *argv):
    args = _parser().parse_args(list(argv))
    code = args.func(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_topic_and_param_commands(live, capsys):
    # The handlers make their own context: a second participant in this process, so this
    # also exercises discovery between participants.
    code, out, err = _run(capsys, "topic", "list", "-t", "--wait", "15")
    assert code == 0, err
    assert f"{CHATTER} [sensor_msgs/msg/JointState]" in out.splitlines()

    code, out, err = _run(capsys, "topic", "info", CHATTER, "--json", "--wait", "15")
    assert code == 0, err
    assert json.loads(out)["publisher_count"] == 1

    code, out, err = _run(capsys, "topic", "echo", CHATTER, "--once", "--field", "position",
                          "--wait", "15", "--timeout", "15")
    assert code == 0, err
    (position,) = _docs(out)
    assert position[1] == 2.0

    code, out, err = _run(capsys, "topic", "hz", CHATTER, "--duration", "2", "--json",
                          "--wait", "15")
    assert code == 0, err
    assert 0.8 * RATE_HZ <= json.loads(out)["rate_hz"] <= 1.2 * RATE_HZ

    code, out, err = _run(capsys, "param", "get", TALKER, "gain", "--json", "--wait", "15")
    assert (code, json.loads(out)["value"]) == (0, 1.5), err
    code, out, err = _run(capsys, "param", "set", TALKER, "gain", "0.75", "--wait", "15")
    assert (code, out) == (0, "Set parameter successful\n"), err
    assert live.talker.get_parameter("gain").value == 0.75

    code, out, err = _run(capsys, "param", "set", TALKER, "mode", "x", "--wait", "15")
    assert (code, out) == (2, "")
    assert err.startswith("flexarm: error: ") and err.count("\n") == 1
    assert f"node {TALKER} refused mode = 'x': Trying to set a read-only parameter" in err

    code, out, err = _run(capsys, "param", "dump", TALKER, "--wait", "15")
    assert code == 0, err
    assert yaml.safe_load(out)[TALKER]["ros__parameters"]["gain"] == 0.75

    code, out, err = _run(capsys, "node", "info", f"/nobody{PID}", "--wait", "1")
    assert (code, out) == (2, "")
    assert err == (f"flexarm: error: node /nobody{PID} not found in domain "
                   f"{os.environ['ROS_DOMAIN_ID']} within 1 s; {HINT}\n")


def test_cli_options_and_help(capsys):
    ap = _parser()
    a = ap.parse_args(["topic", "hz", "/x"])
    assert (a.window, a.duration, a.wait, a.json) == (10000, 5.0, 5.0, False)
    a = ap.parse_args(["topic", "echo", "/x", "--once", "--field", "header.stamp",
                       "--domain-id", "7"])
    assert (a.once, a.field, a.domain_id) == (True, "header.stamp", 7)
    assert not hasattr(a, "json")  # echo prints YAML only
    for argv in (["topic", "hz", "--help"], ["param", "set", "--help"]):
        with pytest.raises(SystemExit) as exc:
            ap.parse_args(argv)
        assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())  # help wraps at the terminal width
    assert "(default: 10000)" in out and "(default: 5.0)" in out
    assert "--field" not in out  # each subcommand shows its own options only
    for argv in (["topic", "hz", "/x", "--window", "0"], ["node", "list", "--domain-id", "x"],
                 ["topic", "info", "/x", "--once"]):
        with pytest.raises(SystemExit) as exc:
            ap.parse_args(argv)
        assert exc.value.code == 2
    assert "error: unrecognized arguments: --once" in capsys.readouterr().err


# --------------------------------------------------------------------------- other process

_EXTERNAL = textwrap.dedent("""
    import sys
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node(sys.argv[1])
    node.declare_parameter("speed", 2.0)
    pub = node.create_publisher(String, sys.argv[2], 10)
    n = [0]
    def tick():
        n[0] += 1
        pub.publish(String(data=f"word {n[0]}"))
    node.create_timer(0.1, tick)
    print("ready", flush=True)
    rclpy.spin(node)
""")


def _readline(proc, timeout):
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        return proc.stdout.readline() if sel.select(timeout) else ""
    finally:
        sel.close()


def test_node_in_another_process(ros_context):
    name, topic = f"ext_talker{PID}", f"/ext{PID}/words"
    proc = subprocess.Popen([sys.executable, "-c", _EXTERNAL, name, topic],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=dict(os.environ))
    try:
        assert _readline(proc, 60.0).strip() == "ready", "the publisher process did not start"
        deadline = time.monotonic() + 30.0
        topics = []
        while topic not in topics and time.monotonic() < deadline:
            topics = [t["name"] for t in ix.topic_list(show_types=True, wait=20.0,
                                                       context=ros_context)]
        assert topic in topics
        assert ix.topic_info(topic, context=ros_context, wait=20.0)["publisher_count"] == 1
        assert f"/{name}" in ix.node_list(context=ros_context, wait=20.0)

        out = io.StringIO()
        ix.topic_echo(topic, once=True, field="data", out=out, wait=20.0, timeout=20.0,
                      context=ros_context)
        assert re.fullmatch(r"word \d+\n---\n", out.getvalue()), out.getvalue()

        got = ix.param_get(name, "speed", wait=20.0, context=ros_context)
        assert (got["node"], got["value"]) == (f"/{name}", 2.0)
        hz = ix.topic_hz(topic, duration=2.5, quiet=True, wait=20.0, context=ros_context)
        assert 8.0 <= hz["rate_hz"] <= 12.0
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10.0)
