"""The recorder node: on the EventsExecutor, its parameter schema, CPU pinning, main."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flex_msgs_util.bag import BagReader
from flex_msgs_util.msgs import pack_joint_state, stamp_to_ns, unpack_by_name
from flex_msgs_util.node import InfoCallback
from flex_msgs_util.params import ConfigError, ParamSpec
from flex_msgs_util.recorder_node import RecorderNode
from flex_msgs_util.testing import spin_for, spin_until

ROOT = Path(__file__).resolve().parents[3]
PREFIX = f"/r{os.getpid()}"


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT / "src" / "flex_msgs_util")] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


# --------------------------------------------------------------------------- EventsExecutor


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_plain_two_argument_callback_gets_no_info_under_events_executor(ros_context):
    """Why InfoCallback exists: rclpy 7.1.6's EventsExecutor cannot call fn(msg, info)."""
    node = rclpy.create_node("plain_cb", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    executor.add_node(node)
    plain_calls, wrapped_calls, errors = [], [], []

    def plain(msg, info):
        plain_calls.append((msg, info))

    try:
        node.create_subscription(String, f"{PREFIX}/plain", plain, 10)
        pub = node.create_publisher(String, f"{PREFIX}/plain", 10)
        deadline = time.monotonic() + 10.0
        while not errors and not plain_calls and time.monotonic() < deadline:
            pub.publish(String(data="x"))
            try:
                executor.spin_once(timeout_sec=0.05)
            except SystemError as exc:
                errors.append(exc)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert plain_calls == []
    assert errors and "null argument" in str(errors[0])

    # the same callback wrapped in InfoCallback gets (msg, info) on a fresh executor
    node = rclpy.create_node("wrapped_cb", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    executor.add_node(node)
    try:
        node.create_subscription(String, f"{PREFIX}/wrapped", InfoCallback(
            lambda msg, info: wrapped_calls.append((msg, info))), 10)
        pub = node.create_publisher(String, f"{PREFIX}/wrapped", 10)
        deadline = time.monotonic() + 10.0
        while not wrapped_calls and time.monotonic() < deadline:
            pub.publish(String(data="y"))
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
    msg, info = wrapped_calls[0]
    assert msg.data == "y"
    assert abs(info["source_timestamp"] - time.time_ns()) < 60_000_000_000


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_recorder_records_under_events_executor(ros_context, tmp_path):
    out = tmp_path / "events"
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("discovery_period", value=0.05)])
    talker = rclpy.create_node("events_talker", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(talker)
    topic = f"{PREFIX}/events_js"
    try:
        spin_for(executor, 0.2)
        # created after the recorder started: found by its (steady-clock) discovery timer
        pub = talker.create_publisher(JointState, topic, QoSProfile(depth=50))
        assert spin_until(executor, lambda: recorder.subscription(topic) is not None
                          and pub.get_subscription_count() > 0, 20.0)
        spin_for(executor, 0.2)
        for i in range(20):
            pub.publish(pack_joint_state(["joint1"], [float(i)], stamp_ns=(i + 1) * 1_000_000))
        assert spin_until(executor, lambda: recorder.counts.get(topic, 0) >= 20, 10.0)
    finally:
        recorder.destroy_node()
        executor.remove_node(talker)
        talker.destroy_node()
        executor.shutdown()
    reader = BagReader(out)
    assert reader.complete
    got = [(round(unpack_by_name(m, ["joint1"], "position")[0]), stamp_to_ns(m.header.stamp), t)
           for _, m, t in reader.decoded_messages([topic])]
    assert [g[0] for g in got] == list(range(20))
    assert all(stamp == log for _, stamp, log in got)  # sim log time = header stamp


# --------------------------------------------------------------------------- parameters


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_recorder_parameters_come_from_the_schema(ros_context, tmp_path):
    specs = RecorderNode.param_specs()
    assert all(isinstance(s, ParamSpec) for s in specs)
    assert [s.name for s in specs] == ["output", "discovery_period", "exclude", "log_time",
                                       "max_unflushed_s", "chunk_size", "cpu", "rt_priority",
                                       "take_period"]
    assert RecorderNode.executor_kind in ("single", "events")
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "p")),
        Parameter("discovery_period", value=2)])  # an integer for a double: accepted
    try:
        for spec in specs:
            d = recorder.describe_parameter(spec.name)
            assert d.read_only == spec.read_only, spec.name
            assert d.description.startswith(spec.description), spec.name
        assert recorder.get_parameter("discovery_period").value == 2.0
        refused = recorder.set_parameters([Parameter("discovery_period", value=50.0)])[0]
        assert not refused.successful and "discovery_period" in refused.reason
        # the node's own on-set check is the schema's (rclpy's range check runs before it)
        own = recorder._check_parameters([Parameter("discovery_period", value=50.0)])
        assert not own.successful
        assert own.reason == ("parameter 'discovery_period' of node 'recorder': expected a "
                              "number in [0.01, 10] [s]; got 50")
        ok = recorder.set_parameters([Parameter("discovery_period", value=0.5)])[0]
        assert ok.successful and recorder._discovery_timer.timer_period_ns == 500_000_000
        assert not recorder.set_parameters([Parameter("log_time", value="receive")])[0] \
            .successful  # read-only
    finally:
        recorder.destroy_node()
    for name, value, text in (("log_time", "wall", "one of 'sim', 'receive'"),
                              ("max_unflushed_s", 0.0, "in [0.01, 60]"),
                              ("cpu", -2, "in [-1, 1023]")):
        with pytest.raises(ConfigError, match=f"parameter '{name}'.*{re.escape(text)}"):
            RecorderNode(context=ros_context, parameter_overrides=[
                Parameter("output", value=str(tmp_path / name)), Parameter(name, value=value)])
        assert not (tmp_path / name).exists()


# --------------------------------------------------------------------------- main, CPU


def _allowed_cpus(pid):
    """The union of the CPU affinity of every thread of ``pid`` (from /proc)."""
    cpus = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except OSError:
            continue
        line = next(x for x in status.splitlines() if x.startswith("Cpus_allowed_list:"))
        found = set()
        for part in line.split(":", 1)[1].strip().split(","):
            lo, _, hi = part.partition("-")
            found |= set(range(int(lo), int(hi or lo) + 1))
        cpus.append(found)
    return cpus


def _start(out, *params):
    args = [sys.executable, "-m", "flex_msgs_util.recorder_node", "--ros-args",
            "-p", f"output:={out}"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_recorder_main_cpu_pinning_and_bad_parameter(tmp_path):
    allowed = sorted(os.sched_getaffinity(0))
    target, unusable = allowed[-1], allowed[-1] + 1
    pinned = _start(tmp_path / "pinned", f"cpu:={target}")
    refused = _start(tmp_path / "refused", f"cpu:={unusable}")
    bad = _start(tmp_path / "bad", "log_time:=wall")
    procs = (pinned, refused, bad)
    try:
        bad_out, _ = bad.communicate(timeout=60)
        assert bad.returncode == 2, bad_out
        errors = [line for line in bad_out.splitlines() if "log_time" in line]
        assert len(errors) == 1 and "expected one of 'sim', 'receive'; got 'wall'" in errors[0]
        assert not (tmp_path / "bad").exists()
        # metadata.yaml appears when the bag is created, after the pinning
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not all(
                (tmp_path / n / "metadata.yaml").is_file() for n in ("pinned", "refused")):
            time.sleep(0.05)
        time.sleep(0.3)  # the executor and DDS threads are running by now
        assert all(cpus == {target} for cpus in _allowed_cpus(pinned.pid))
        assert len(_allowed_cpus(pinned.pid)) > 1  # every thread, not only the main one
        assert all(cpus == set(allowed) for cpus in _allowed_cpus(refused.pid))
        for proc in (pinned, refused):
            proc.send_signal(signal.SIGTERM)
        outputs = [p.communicate(timeout=60)[0] for p in (pinned, refused)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert pinned.returncode == 0 and refused.returncode == 0, outputs
    assert f"to CPU {target}" in outputs[0]
    warnings = [line for line in outputs[1].splitlines() if "cannot pin" in line]
    assert len(warnings) == 1 and "WARN" in warnings[0], outputs[1]
    assert f"CPU {unusable}" in warnings[0]
    for name in ("pinned", "refused"):
        assert BagReader(tmp_path / name).complete
