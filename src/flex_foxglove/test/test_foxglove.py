"""The Foxglove bridge from the outside, the monitoring topics, the layout and bad input.

The WebSocket side is checked with :class:`flex_foxglove.client.FoxgloveClient`, a
client written on the standard library (not the SDK whose server it talks to): it connects
to a live lockstep stack started by ``flexarm run --foxglove`` and to ``flexarm bag play
--clock --foxglove``, checks the advertised channels and decodes the forwarded CDR with
rclpy. The live run also has a client that subscribes to every channel and vanishes, and one
that subscribes to an unknown channel: the recording must still equal the offline loop bit
for bit (the lockstep stack is deterministic, tests/test_stack_e2e.py).
"""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("foxglove")

from flex_foxglove.client import FoxgloveClient  # noqa: E402
from flex_foxglove.preview import LAYOUT, layout_topics, load_layout  # noqa: E402
from flex_msgs_util.names import SENSORS_TOPIC, STATE_ESTIMATE_TOPIC, TOPICS  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[3]
FLEXARM = [sys.executable, "-m", "flex_cli.main"]
SCRIPT = ROOT / "src" / "flex_bringup" / "scripts" / "run_stack.sh"
#: Every topic of the stack, fully qualified.
#: The topics of a run on the true state (``sensors`` and ``state_estimate`` exist only on
#: estimates, ``--sensors FILE``).
STACK_TOPICS = sorted(t if t.startswith("/") else f"/{t}" for t in TOPICS
                      if t not in (SENSORS_TOPIC, STATE_ESTIMATE_TOPIC))
DURATION = 1.5


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(port, proc, timeout=120.0) -> FoxgloveClient:
    """A client, once the server listens (the process must still run)."""
    end = time.monotonic() + timeout
    while True:
        try:
            return FoxgloveClient("127.0.0.1", port)
        except OSError:
            if proc.poll() is not None or time.monotonic() > end:
                raise
            time.sleep(0.1)


def stamp_ns(payload, msg_type):
    from rclpy.serialization import deserialize_message

    st = deserialize_message(payload, msg_type).header.stamp
    return st.sec * 1_000_000_000 + st.nanosec


def _kill(proc):
    if proc.poll() is None:
        proc.kill()
    proc.wait()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A lockstep run with the bridge on (the separate deployment: the compiled chained loop
    finishes a short lockstep run before a client has subscribed); a watching client on
    /joint_states, one that subscribes to everything and vanishes, one that asks for an
    unknown channel."""
    port = free_port()
    run_dir = tmp_path_factory.mktemp("foxglove") / "live"
    proc = subprocess.Popen(
        [*FLEXARM, "run", "--deployment", "separate", "--duration", str(DURATION),
         "--run-dir", str(run_dir), "--foxglove", str(port), "--json", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    clients = []
    try:
        client = connect(port, proc)
        clients.append(client)
        advertised = client.wait_for_topics(STACK_TOPICS, timeout=120.0)
        vanisher = FoxgloveClient("127.0.0.1", port)
        vanisher.wait_for_topics(STACK_TOPICS, timeout=10.0)
        vanisher.subscribe(list(vanisher.channels))
        vanisher.poll(0.2)
        vanisher.vanish()
        stranger = FoxgloveClient("127.0.0.1", port)
        clients.append(stranger)
        stranger.wait_for_topics(STACK_TOPICS, timeout=10.0)
        stranger.subscribe([max(stranger.channels) + 1000])
        sub = client.subscribe_topic("/joint_states")
        frames = []
        end = time.monotonic() + 300.0
        while proc.poll() is None and time.monotonic() < end and not client.closed:
            try:
                client.poll(0.05)
                stranger.poll(0.0)
            except Exception:  # noqa: BLE001 - the server went away with the run
                break
            frames += client.take(sub)
        out, err = proc.communicate(timeout=120.0)
    finally:
        _kill(proc)
        for c in clients:
            c.vanish()
    return {"advertised": advertised, "channels": client.topics(), "frames": frames,
            "statuses": stranger.statuses, "code": proc.returncode, "stdout": out,
            "stderr": err, "run_dir": run_dir, "server_info": client.server_info,
            "times": client.times}


def test_live_stack_advertises_every_topic_with_its_ros2_definition(live):
    from flex_msgs_util.msgs import message_definition

    assert live["code"] == 0, live["stderr"][-2000:]
    assert live["advertised"], sorted(live["channels"])
    assert live["server_info"] and "time" in live["server_info"]["capabilities"]
    for topic in STACK_TOPICS:
        ch = live["channels"][topic]
        type_name = TOPICS[topic.lstrip("/") if topic.lstrip("/") in TOPICS else topic][0]
        assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == (
            "cdr", "ros2msg", type_name), ch
        assert ch["schema"] == message_definition(type_name), topic


def test_live_stack_forwards_joint_states_as_raw_cdr_with_sim_time(live):
    from sensor_msgs.msg import JointState

    frames = live["frames"]
    assert len(frames) >= 10, (len(frames), live["stderr"][-2000:])
    stamps = [stamp_ns(payload, JointState) for _, payload in frames]
    # the states go forward (a resent state, state 0 after a slow start, repeats its stamp)
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False)), stamps[:20]
    assert len(set(stamps)) >= 10
    assert [log for log, _ in frames] == stamps  # log time = the message's sim time
    assert stamps[-1] <= int(DURATION * 1e9)
    assert live["times"] and max(live["times"]) <= int(DURATION * 1e9)  # server time: sim


def test_clients_that_vanish_or_ask_for_unknown_channels_change_nothing(live):
    """The run with the bridge and both misbehaving clients equals the offline loop."""
    from flex_bringup.api import load_bag, simulate

    assert live["code"] == 0, live["stderr"][-2000:]
    assert any("nknown channel" in s.get("message", "") for s in live["statuses"]), \
        live["statuses"]
    summary = json.loads(live["stdout"])
    assert summary["outcome"] == "finished"
    recorded, offline = load_bag(live["run_dir"]), simulate("snhc", duration=DURATION)
    assert len(recorded) == len(offline) == int(DURATION * 1000) + 1
    for key in ("stamps_ns", "x", "u_bar", "u_f", "u", "theta_d"):
        np.testing.assert_array_equal(recorded[key], offline[key], err_msg=key)
    from flex_analysis.compare import metrics

    want = metrics(offline)  # the summary's headline numbers (the NN norms are not in a bag)
    for key in ("e{}_rms_rad", "e{}_peak_rad", "delta{}_peak_rad", "v{}_peak_m", "u{}_peak_Nm"):
        for j in (1, 2):
            got = summary["metrics"][key.format(j)]
            assert got == pytest.approx(want[key.format(j)], rel=1e-12), key.format(j)


def test_bag_play_serves_the_recording_with_sim_time(live):
    from sensor_msgs.msg import JointState

    port = free_port()
    bag = live["run_dir"] / "bag"
    proc = subprocess.Popen([*FLEXARM, "bag", "play", str(bag), "--clock", "--foxglove",
                             str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    client = None
    try:
        client = connect(port, proc, timeout=60.0)
        assert client.wait_for_topics(["/joint_states", "/clock", "/deflection"], 30.0), \
            sorted(client.topics())
        for topic in ("/joint_states", "/deflection"):
            ch = client.topics()[topic]
            assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == (
                "cdr", "ros2msg", "sensor_msgs/msg/JointState")
        sub = client.subscribe_topic("/joint_states")
        frames = []
        end = time.monotonic() + 120.0
        # Until the server closes the connection, not until the process ends: frames sent
        # before its end may still be unread (a loaded run missed the last time frame).
        while time.monotonic() < end and not client.closed:
            try:
                client.poll(0.05)
            except Exception:  # noqa: BLE001 - playback ended, the server stopped
                break
            frames += client.take(sub)
        out, err = proc.communicate(timeout=60.0)
    finally:
        _kill(proc)
        if client is not None:
            client.vanish()
    assert proc.returncode == 0, err[-2000:]
    assert "played" in out and "Foxglove bridge forwarded" in err
    assert len(frames) >= 10, len(frames)
    stamps = [stamp_ns(p, JointState) for _, p in frames]
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))  # resends repeat
    assert len(set(stamps)) >= 10
    assert client.times and max(client.times) == int(DURATION * 1e9)  # --clock: sim time


def test_the_layout_draws_from_a_recording(live, tmp_path):
    """Every path of the shipped layout resolves on the recorded messages."""
    from flex_foxglove.preview import render_preview

    res = render_preview(live["run_dir"] / "bag", tmp_path / "preview.png", t=1.0)
    assert Path(res["file"]).stat().st_size > 10_000
    assert min(res["points"].values()) >= 100, res["points"]  # 100 Hz monitors, 1 s


# --------------------------------------------------------------------------- in process


def test_bridge_forwards_bytes_unchanged_and_follows_client_subscriptions(ros_context):
    """Raw CDR in, the same bytes out (those a raw subscription of the test receives); a
    topic is taken from DDS only while watched."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from flex_foxglove.bridge import serve
    from flex_msgs_util.msgs import ns_to_stamp, pack_joint_state
    from flex_msgs_util.node import InfoCallback

    node = rclpy.create_node("fx_source", context=ros_context)
    wire = []  # what DDS delivers, serialized
    node.create_subscription(JointState, "/fx_states", InfoCallback(lambda d, _i: wire.append(d)),
                             100, raw=True)
    own = SingleThreadedExecutor(context=ros_context)
    own.add_node(node)
    pub = node.create_publisher(JointState, "/fx_states", 10)
    clock = node.create_publisher(Clock, "/clock", 10)
    port = free_port()
    try:
        with serve(ros_context, port=port, discovery_period=0.05) as bridge:
            client = FoxgloveClient("127.0.0.1", port)
            assert client.wait_for_topics(["/fx_states", "/clock"], 10.0)
            assert "/fx_states" not in bridge.subscribed  # nobody watches it yet
            sub = client.subscribe_topic("/fx_states")
            assert client.wait_for(bridge.watched, 10.0)
            for k in range(30):
                msg = pack_joint_state(["a", "b"], [k * 0.5, -1.0], stamp_ns=k * 1_000_000)
                pub.publish(msg)
                clock.publish(Clock(clock=ns_to_stamp(k * 1_000_000)))
                time.sleep(0.002)
                client.poll(0.0)
            got = client.collect(sub, 30, timeout=10.0)
            drops = bridge.dropped["/fx_states"]
            assert len(got) + drops == 30, (len(got), drops)
            assert len(got) >= 10
            end = time.monotonic() + 10.0
            while len(wire) < 30 and time.monotonic() < end:
                own.spin_once(timeout_sec=0.05)
            assert len(wire) == 30
            assert all(p in wire for _, p in got)  # byte for byte what DDS delivered
            for log, payload in got:
                msg = deserialize_message(payload, JointState)
                k = round(msg.position[0] / 0.5)
                assert log == k * 1_000_000 == msg.header.stamp.nanosec  # log time = stamp
            assert client.wait_for(lambda: client.times and client.times[-1] == 29_000_000,
                                   5.0), client.times[-5:]
            client.vanish()
            end = time.monotonic() + 10.0
            while "/fx_states" in bridge.subscribed and time.monotonic() < end:
                time.sleep(0.05)
            assert "/fx_states" not in bridge.subscribed  # unwatched: unsubscribed again
            assert bridge.forwarded["/fx_states"] == len(got)
    finally:
        own.shutdown(timeout_sec=1.0)
        node.destroy_node()


@pytest.mark.parametrize("deployment", ["composed", "chained"])
def test_monitoring_topics_carry_e_delta_and_tip_deflection(deployment, tmp_path):
    """``tracking_error`` and ``deflection`` every monitor_period, equal to the recorded
    states' e = θd − θ, ė, δ = α − θ, δ̇, v_i(l) and v̇_i(l)."""
    from flex_bringup.chained import run_chained
    from flex_bringup.stack import run_in_process
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import stamp_to_ns
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.types import state_slices

    run = run_chained if deployment == "chained" else run_in_process
    s = run("snhc", "tuned", 0.4, record_dir=tmp_path / "bag")
    row = {int(v): i for i, v in enumerate(s.stamps_ns)}
    sl = state_slices(s.modes)
    model = ArmModel()
    seen = {"/tracking_error": [], "/deflection": []}
    for topic, msg, _ in BagReader(tmp_path / "bag").decoded_messages(list(seen)):
        k = row[stamp_to_ns(msg.header.stamp)]
        seen[topic].append(k)
        x = s.x[k]
        if topic == "/tracking_error":
            assert list(msg.name) == ["joint1", "joint2"]
            np.testing.assert_array_equal(msg.position, s.theta_d[k] - x[sl["theta"]])
            np.testing.assert_array_equal(msg.velocity, s.theta_d_dot[k] - x[sl["theta_dot"]])
        else:
            assert list(msg.name) == ["joint1", "joint2", "link1_tip", "link2_tip"]
            np.testing.assert_allclose(msg.position[:2], x[sl["alpha"]] - x[sl["theta"]],
                                       rtol=0, atol=1e-15)
            np.testing.assert_allclose(msg.position[2:], s.tip_deflection[k], rtol=1e-12,
                                       atol=1e-15)
            rates = np.zeros_like(x)
            rates[sl["q"]] = x[sl["q_dot"]]
            np.testing.assert_allclose(msg.velocity[:2],
                                       x[sl["alpha_dot"]] - x[sl["theta_dot"]], atol=1e-15)
            np.testing.assert_allclose(msg.velocity[2:], model.tip_deflections(rates),
                                       rtol=1e-12, atol=1e-15)
    answered = len(s) - 1  # the last state is never answered by the slow controller
    want = list(range(0, answered, 10))
    assert seen["/tracking_error"][:len(want)] == want, seen["/tracking_error"][:20]
    assert seen["/deflection"][:len(want)] == want


# --------------------------------------------------------------------------- the layout


def test_layout_is_json_and_names_only_stack_topics():
    layout = load_layout(LAYOUT)  # valid JSON
    named = layout_topics(layout)
    assert named <= set(STACK_TOPICS), named - set(STACK_TOPICS)
    assert {"/arm_markers", "/tracking_error", "/deflection", "/slow_torque",
            "/fast_torque", "/torque_cmd"} <= named
    three_d = [c for k, c in layout["configById"].items() if k.startswith("3D!")]
    assert len(three_d) == 1 and three_d[0]["followTf"] == "base"
    assert three_d[0]["topics"]["/arm_markers"]["visible"] is True
    # the check catches a topic the stack does not publish
    layout["configById"]["Plot!error"]["paths"][0]["value"] = "/tracking_errors.position[0]"
    assert "/tracking_errors" in layout_topics(layout) - set(STACK_TOPICS)


def test_layout_ships_with_the_package():
    setup = (ROOT / "src" / "flex_foxglove" / "setup.py").read_text()
    assert "config/*.json" in setup and LAYOUT.parent.name == "config"


# --------------------------------------------------------------------------- bad input


@pytest.fixture
def busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


def _one_line(res, prefix):
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert len(lines) == 1 and lines[0].startswith(prefix), res.stderr
    assert "Traceback" not in res.stderr
    return lines[0]


def test_bad_port_or_host_is_one_line_and_exit_2(busy_port, tmp_path):
    run = [*FLEXARM, "run", "--duration", "1", "--run-dir", str(tmp_path / "r")]
    line = _one_line(subprocess.run([*run, "--foxglove", str(busy_port)], capture_output=True,
                                    text=True, timeout=120), "flexarm: error: --foxglove:")
    assert f"port {busy_port}" in line and "in use" in line
    assert not (tmp_path / "r").exists()  # refused before anything started
    line = _one_line(subprocess.run([*run, "--foxglove", "0", "--foxglove-host", "192.0.2.1"],
                                    capture_output=True, text=True, timeout=120),
                     "flexarm: error: --foxglove-host:")
    assert "192.0.2.1" in line
    _one_line(subprocess.run([*run, "--foxglove", "70000"], capture_output=True, text=True,
                             timeout=120), "flexarm run: error: argument --foxglove")
    _one_line(subprocess.run([*run, "--foxglove-host", "127.0.0.1"], capture_output=True,
                             text=True, timeout=120), "flexarm: error: --foxglove-host:")
    bag = tmp_path / "nobag"
    line = _one_line(subprocess.run([*FLEXARM, "bag", "play", str(bag), "--foxglove",
                                     str(busy_port)], capture_output=True, text=True,
                                    timeout=120), "flexarm: error: --foxglove:")
    assert "in use" in line


def test_run_script_and_node_refuse_a_port_in_use(busy_port, tmp_path):
    env = dict(os.environ)
    res = subprocess.run(["bash", str(SCRIPT), "--foxglove", str(busy_port), "--out",
                          str(tmp_path / "r")], capture_output=True, text=True, env=env,
                         timeout=120)
    line = _one_line(res, "run_stack: error: --foxglove:")
    assert "in use" in line
    res = subprocess.run([sys.executable, "-m", "flex_foxglove.bridge", "--ros-args",
                          "-p", f"port:={busy_port}"], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 2, res.stderr
    errors = [ln for ln in (res.stdout + res.stderr).splitlines() if "ERROR" in ln]
    assert len(errors) == 1 and "in use" in errors[0], res.stderr
    assert "Traceback" not in res.stderr


# --------------------------------------------------------------------------- Python API


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    return section.split("```python", 1)[1].split("```", 1)[0]


def test_the_readme_python_api_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = _readme_example()
    assert "run_stack(" in code and "simulate(" in code and "load_bag(" in code
    namespace = {}
    exec(compile(code, "README.md (Python API)", "exec"), namespace)  # noqa: S102
    run = namespace["run"]
    assert run.outcome == "finished" and run.bag.is_dir()
    assert Path(run.bag).resolve().is_relative_to(tmp_path.resolve())


def test_import_flex_bringup_stays_cheap_and_ros_free():
    code = ("import sys, flex_bringup; "
            "bad = [m for m in ('rclpy', 'numpy', 'flex_bringup.api') if m in sys.modules]; "
            "assert not bad, bad; "
            "from flex_bringup import simulate, run_stack, load_bag, run_study, Samples; "
            "assert 'rclpy' not in sys.modules; "
            "import flex_bringup.api as api; assert run_study is api.study")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
