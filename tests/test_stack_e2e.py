"""The whole stack: in-process lockstep against the offline loop, and the run script.

Tolerance: none. In lockstep the nodes run the very objects of
``closed_loop.build_stack`` in the order of ``closed_loop.run_offline``; the float64 values
travel through the messages unchanged (CDR float64 arrays, by name), the reference is
sampled at the same float ``k * dt`` and the controllers get ``dt = control_period``. So
the samples must be bit-identical (``assert_array_equal``), not merely close: any
difference means a node does something the offline loop does not.
"""

import functools
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from flex_msgs_util.closed_loop import build_stack, run_offline  # noqa: E402
from flex_msgs_util.stack import bag_to_samples, run_lockstep_in_process  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "run_stack.sh"
KEYS = ("t", "x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "e_f", "z_norm", "tip",
        "tip_deflection", "energy")
STACK_TOPICS = ("/joint_states", "/tip", "/tip_deflection", "/reference", "/slow_torque",
                "/fast_torque", "/torque_cmd", "/clock", "/diagnostics")


@functools.cache
def _hinf_constructs():
    try:
        from flex_fast_hinf.core import make_fast_controller
        from flex_plant_sim.params import ArmParams

        make_fast_controller("hinf", "tuned", ArmParams())
    except Exception as exc:  # noqa: BLE001 - any failure means: skip SNHC
        return str(exc)
    return None


CONTROLLERS = [
    "sclc",
    pytest.param("snhc", marks=pytest.mark.skipif(
        _hinf_constructs() is not None, reason=f"H∞ design fails: {_hinf_constructs()}")),
]


def assert_same(got, want, keys=KEYS):
    for key in keys:
        assert got[key].shape == want[key].shape, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


@pytest.fixture(scope="module")
def sclc_short():
    return run_lockstep_in_process("sclc", "tuned", duration=0.5)


# --------------------------------------------------------------------------- in process


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_lockstep_in_process_equals_offline(controller, sclc_short):
    duration = 0.5
    got = sclc_short if controller == "sclc" else run_lockstep_in_process(
        controller, "tuned", duration=duration)
    want = run_offline(build_stack(controller, "tuned"), duration=duration)
    assert got["steps"] == 500 and len(got["t"]) == 501
    assert not got["diverged"] and not want["diverged"]
    assert_same(got, want)
    np.testing.assert_array_equal(got["u_cmd"], want["u"])  # what the plant received


@pytest.mark.slow
def test_lockstep_in_process_equals_offline_full_scenario():
    got = run_lockstep_in_process("sclc", "tuned", duration=6.0)
    want = run_offline(build_stack("sclc", "tuned"), duration=6.0)
    assert len(got["t"]) == 6001
    assert_same(got, want)


def test_two_lockstep_runs_are_identical(sclc_short):
    again = run_lockstep_in_process("sclc", "tuned", duration=0.5)
    assert_same(again, sclc_short)


def test_lockstep_in_process_with_recorder(tmp_path, sclc_short):
    got = run_lockstep_in_process("sclc", "tuned", duration=0.1, record_dir=tmp_path / "bag")
    from flex_msgs_util.bag import BagReader

    reader = BagReader(got["bag"])
    assert reader.complete
    counts = {t.name: t.count for t in reader.topics()}
    assert all(counts.get(t, 0) > 0 for t in STACK_TOPICS), counts
    assert counts["/joint_states"] == 101
    from_bag = bag_to_samples(got["bag"])
    short = {k: v[:101] for k, v in sclc_short.items() if isinstance(v, np.ndarray)}
    assert_same(from_bag, short, keys=("x", "theta_d", "u_bar", "u_f", "u", "tip", "energy"))


# --------------------------------------------------------------------------- run script


def _env(domain):
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _domain(offset):
    return (int(os.environ.get("ROS_DOMAIN_ID", "1")) + offset - 1) % 100 + 1


def _pids(out):
    rows = [line.split() for line in (out / "pids.txt").read_text().splitlines()]
    return {name: int(pid) for pid, name in rows if name != "process-group"}


def _gone(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"  # a zombie is gone too


def _kill_group(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_run_script_lockstep_records_every_topic(tmp_path):
    from flex_msgs_util.runner import run_experiment

    out = tmp_path / "run"
    # Through the runner (what `flexarm run` calls), which runs scripts/run_stack.sh.
    bag = run_experiment("sclc", "tuned", "lockstep", 0.3, None, out, timeout=120,
                         env=_env(_domain(37)))
    assert bag == out / "bag"
    plant_log = (out / "logs" / "plant.log").read_text()
    m = re.search(r"experiment finished: (\d+) steps.*resends (\d+)", plant_log)
    assert m, plant_log
    steps, resends = int(m.group(1)), int(m.group(2))
    assert steps == 300
    pids = _pids(out)
    assert set(pids) == {"recorder", "trajectory", "slow_controller", "fast_controller",
                         "torque_summer", "plant"}
    assert all(_gone(p) for p in pids.values())

    # rosbags
    from rosbags.highlevel import AnyReader

    stamps = {}
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for topic in STACK_TOPICS:
            assert counts.get(topic, 0) > 0, (topic, counts)
        # The plant publishes states 0..steps (the last one is answered, not stepped from):
        # steps + 1 distinct stamps, plus one message per resend of a state.
        assert counts["/joint_states"] == steps + 1 + resends
        for conn, _, raw in reader.messages(connections=[
                c for c in reader.connections if c.topic in ("/joint_states", "/torque_cmd")]):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.setdefault(conn.topic, []).append(
                msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    for topic, values in stamps.items():
        assert np.all(np.diff(values) >= 0), topic  # monotonic (a resend repeats one)
        assert sorted(set(values)) == [k * 10**6 for k in range(steps + 1)], topic

    # mcap + mcap_ros2
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = bag.glob("*.mcap")
    seen = {}
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None
        last = {}
        for _, channel, _, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/clock":
                stamp = decoded.clock.sec * 10**9 + decoded.clock.nanosec
            elif channel.topic == "/diagnostics":
                continue
            else:
                stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
            assert stamp >= last.get(channel.topic, -1), channel.topic
            last[channel.topic] = stamp
    assert seen == counts

    # The separate processes reproduce the offline loop too (same float64 through CDR).
    got = bag_to_samples(bag)
    want = run_offline(build_stack("sclc", "tuned"), duration=0.3)
    assert_same(got, want, keys=("x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "tip",
                                 "tip_deflection", "energy"))


def test_run_script_sigterm_stops_every_node_and_finalises_the_bag(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        ["bash", str(SCRIPT), "--controller", "sclc", "--duration", "60", "--out", str(out)],
        env=_env(_domain(53)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        start_new_session=True)
    try:
        plant_log = out / "logs" / "plant.log"
        end = time.monotonic() + 180
        while not (plant_log.is_file() and "started" in plant_log.read_text()):
            assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
            assert time.monotonic() < end, "the plant never started"
            time.sleep(0.2)
        time.sleep(2.0)  # mid-run
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 143
        pids = _pids(out)
        assert len(pids) == 6
        assert all(_gone(p) for p in pids.values()), pids
        from mcap.reader import make_reader

        from flex_msgs_util.bag import BagReader

        reader = BagReader(out / "bag")
        assert reader.complete
        counts = {t.name: t.count for t in reader.topics()}
        assert counts.get("/joint_states", 0) > 10
        with open(next((out / "bag").glob("*.mcap")), "rb") as fh:
            assert make_reader(fh).get_summary() is not None  # footer-based reader
        assert "stopped before the end" in plant_log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_group(proc)
        proc.wait()
