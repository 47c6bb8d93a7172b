"""The whole stack: every deployment against the offline loop, and the run script.

Tolerance: none in lockstep. The nodes run the very objects of ``closed_loop.build_stack``
in the order of ``closed_loop.run_offline`` (through the same ``PlantLoop``); the float64
values travel through the messages unchanged (CDR float64 arrays, by name), the reference
is sampled at the same float ``k * dt`` and the controllers get ``dt = control_period``. So
the samples must be bit-identical (``assert_array_equal``): any difference means a node
does something the offline loop does not.

In-process runs use a private context with discovery off (:func:`private_context`), so no
other process on the machine can reach them.
"""

import collections
import contextlib
import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from flex_analysis.recording import bag_to_samples  # noqa: E402
from flex_bringup.chained import run_chained  # noqa: E402
from flex_bringup.stack import run_in_process  # noqa: E402
from flex_chain.closed_loop import build_stack, run_offline  # noqa: E402
from flex_trajectory.core import QuinticTrajectory  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "src" / "flex_bringup" / "scripts" / "run_stack.sh"
KEYS = ("t", "stamps_ns", "x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "u_applied",
        "tip", "tip_deflection", "energy")
STACK_TOPICS = ("/joint_states", "/tip", "/link1_tip", "/reference", "/slow_torque",
                "/fast_torque", "/torque_cmd", "/clock", "/diagnostics")
FLEXARM = [sys.executable, "-m", "flex_cli.main"]


@contextlib.contextmanager
def private_context():
    """A fresh initialised rclpy Context that discovers no other process."""
    import rclpy
    import rclpy.context

    key = "ROS_AUTOMATIC_DISCOVERY_RANGE"
    saved = os.environ.get(key)
    os.environ[key] = "OFF"
    try:
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx)
    finally:
        if saved is None:
            del os.environ[key]
        else:
            os.environ[key] = saved
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def assert_same(got, want, keys=KEYS, n=None):
    for key in keys:
        a, b = np.asarray(got[key]), np.asarray(want[key])
        if n is not None:
            a, b = a[:n], b[:n]
        assert a.shape == b.shape, (key, a.shape, b.shape)
        np.testing.assert_array_equal(a, b, err_msg=key)


@functools.cache
def offline(controller, duration):
    return run_offline(build_stack(controller, "tuned"), duration=duration)


@pytest.fixture(scope="module")
def sclc_short():
    with private_context() as ctx:
        return run_in_process("sclc", "tuned", duration=0.5, context=ctx, executor="events")


# --------------------------------------------------------------------------- in process


@pytest.mark.parametrize("controller", ["sclc", "snhc"])
def test_composed_lockstep_equals_offline(controller, sclc_short):
    if controller == "sclc":
        got = sclc_short
    else:
        with private_context() as ctx:
            got = run_in_process(controller, "tuned", duration=0.5, context=ctx)
    want = offline(controller, 0.5)
    assert got.meta["steps"] == 500 and len(got) == 501
    assert got.outcome == want.outcome == "finished"
    assert_same(got, want)


def test_chained_lockstep_equals_offline():
    with private_context() as ctx:
        got = run_chained("snhc", "tuned", duration=0.5, context=ctx)
    assert got.meta["publish_dropped"] == 0
    assert_same(got, offline("snhc", 0.5))


@pytest.mark.slow
def test_lockstep_equals_offline_full_scenario():
    with private_context() as ctx:
        got = run_chained("sclc", "tuned", duration=6.0, context=ctx)
    assert len(got) == 6001
    assert_same(got, offline("sclc", 6.0))


def test_two_lockstep_runs_are_identical(sclc_short):
    with private_context() as ctx:
        again = run_in_process("sclc", "tuned", duration=0.5, context=ctx, executor="single")
    assert_same(again, sclc_short)


def test_chained_realtime_on_time_equals_lockstep():
    """One time base: in realtime every command answers the state it is applied to (the
    chained loop computes it within the period), so the run equals lockstep exactly."""
    with private_context() as ctx:
        got = run_chained("sclc", "tuned", duration=0.4, mode="realtime", context=ctx)
    assert got.outcome == "finished"
    if got.meta["on_time"] < 1.0:
        pytest.skip(f"a period was late on this machine (on_time {got.meta['on_time']})")
    # realtime ends after publishing the last state, so its command row stays empty
    assert np.isnan(got.u[-1]).all()
    assert_same(got, offline("sclc", 0.4), keys=("x", "u_applied"))
    assert_same(got.rows(len(got) - 1), offline("sclc", 0.4), keys=("u", "u_bar", "theta_d"),
                n=len(got) - 1)


def test_composed_realtime_follows_the_state_not_the_wall_clock():
    """Realtime over topics: the reference answers each state's stamp; commands lag by the
    measured delay only (the old stack sampled the reference on the wall clock)."""
    with private_context() as ctx:
        got = run_in_process("sclc", "tuned", duration=0.3, mode="realtime", context=ctx,
                             executor="events")
    assert got.outcome == "finished", got.cause
    want = offline("sclc", 0.3)
    # The reference of every row is the offline one at the same stamp: one time base.
    ok = ~np.isnan(got.theta_d[:, 0])
    assert ok.mean() > 0.9
    np.testing.assert_array_equal(got.theta_d[ok], want.theta_d[: len(got)][ok])
    e_rt = got.theta_d[ok] - got.x[ok, :2]
    e_ls = want.theta_d[: len(got)][ok] - want.x[: len(got)][ok, :2]
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    print(f"realtime composed: on_time {got.meta['on_time']:.3f}, within_two "
          f"{got.meta['within_two']:.3f}, rtf {got.meta['rtf']:.3f}, RMS e "
          f"{rms(e_rt):.3e} vs lockstep {rms(e_ls):.3e}")
    assert abs(rms(e_rt) - rms(e_ls)) <= 0.25 * rms(e_ls) + 1e-4


def test_in_process_with_recorder_gives_a_sim_time_bag(tmp_path, sclc_short):
    with private_context() as ctx:
        got = run_in_process("sclc", "tuned", duration=0.1, record_dir=tmp_path / "bag",
                             context=ctx)
    from flex_msgs_util.bag import BagReader, bag_info

    reader = BagReader(got.meta["bag"])
    assert reader.complete
    counts = {t.name: t.count for t in reader.topics()}
    assert all(counts.get(t, 0) > 0 for t in STACK_TOPICS), counts
    # 101 states; a state resent in lockstep (no answer within 0.5 s on a loaded machine)
    # is recorded again with the same stamp, so the count guarantees at least 101 messages
    # and exactly 101 distinct stamps (bag_to_samples' rows)
    assert counts["/joint_states"] >= 101
    from_bag = bag_to_samples(got.meta["bag"])
    assert len(from_bag) == 101
    info = bag_info(got.meta["bag"])
    assert info["duration_s"] == pytest.approx(0.1, abs=0.011)  # sim time, not wall time
    assert_same(from_bag, sclc_short, keys=("x", "theta_d", "u_bar", "u_f", "u", "u_applied",
                                            "tip", "energy"), n=101)


def _can_use_sched_fifo() -> bool:
    import threading

    from flex_msgs_util.node import apply_realtime

    ok = []

    def probe():  # a thread of its own: the policy is per thread and ends with it
        ok.append(apply_realtime(1, -1) == "")  # what the chained loop thread calls

    th = threading.Thread(target=probe)
    th.start()
    th.join()
    return ok[0]


def test_the_chained_realtime_default_sends_every_period_under_sched_fifo(tmp_path):
    """By default the real-time chained loop asks for SCHED_FIFO (ros2_control's thread
    priority); granted, its control topics go to DDS every period (up to 1 kHz), else at
    100 Hz. The bag holds every period either way."""
    fifo = _can_use_sched_fifo()
    with private_context() as ctx:
        got = run_chained("sclc", "tuned", duration=0.3, mode="realtime", context=ctx,
                          record_dir=tmp_path / "bag")
    assert got.outcome == "finished" and got.meta["records_dropped"] == 0
    assert got.meta["publish_rate_hz"] == (1000.0 if fifo else 100.0)
    if fifo:  # every period sent (a late publisher side drops, and counts, what it skips)
        assert got.meta["published_periods"] + got.meta["publish_dropped"] >= len(got) - 1
    from flex_msgs_util.bag import BagReader

    counts = {t.name: t.count for t in BagReader(got.meta["bag"]).topics()}
    assert counts["/joint_states"] == len(got)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_chained_bag_holds_every_period(tmp_path, mode):
    """The chained loop writes its records into the bag itself: every state and every
    command, whatever it publishes to DDS (realtime under normal scheduling: 100 Hz)."""
    with private_context() as ctx:
        got = run_chained("snhc", "tuned", duration=0.3, mode=mode, context=ctx,
                          record_dir=tmp_path / "bag",
                          extra={"plant": {"rt_priority": 0, "cpu": -1}})
    from flex_msgs_util.bag import BagReader

    assert got.outcome == "finished" and got.meta["records_dropped"] == 0
    counts = {t.name: t.count for t in BagReader(got.meta["bag"]).topics()}
    states = len(got)  # 301
    assert counts["/joint_states"] == states
    answered = states if mode == "lockstep" else states - 1  # realtime ends on a state
    for topic in ("/reference", "/slow_torque", "/fast_torque", "/torque_cmd"):
        assert counts[topic] == answered, (topic, counts)
    assert counts["/diagnostics"] >= 1 and counts["/clock"] == 31
    if mode == "realtime":
        assert got.meta["publish_rate_hz"] == 100.0
        assert got.meta["published_periods"] < states  # fewer sent than recorded
    from_bag = bag_to_samples(got.meta["bag"])
    assert from_bag.outcome == "finished"
    assert_same(from_bag, got, keys=("x", "u_applied", "theta_d"), n=answered)
    assert_same(from_bag.rows(answered), got.rows(answered), keys=("u_bar", "u_f", "u"))


def _rms_e(samples, t0=0.0, t1=np.inf):
    """RMS of the link-angle tracking error θd − θ over t0 <= t < t1 [rad] (both joints)."""
    t = np.asarray(samples.t)
    sel = (t >= t0) & (t < t1) & np.isfinite(samples.theta_d[:, 0])
    e = samples.theta_d[sel] - samples.x[sel, 0:2]
    return np.sqrt(np.mean(e**2, axis=0))


def test_chained_realtime_with_the_clock_as_stamps_tracks_as_the_sim_stamps_do():
    """A driver's stamps (the ROS clock, the loop's own timer) in the chained loop: the
    stamps are wall-clock time one period apart, the motion time starts at the first state
    and the tracking is the lockstep run's (the physics runs over the measured periods)."""
    with private_context() as ctx:
        got = run_chained("sclc", "tuned", duration=1.0, mode="realtime", context=ctx,
                          extra={"plant": {"stamps": "clock", "rt_priority": 0, "cpu": -1}})
    assert got.outcome == "finished", got.meta.get("cause")
    stamps = np.asarray(got.stamps_ns)
    assert stamps[0] > 1_700_000_000 * 10**9  # the epoch's clock, not k x period
    # wall-clock stamps, increasing, and the motion time is measured on them (their spacing
    # is the machine's: a loaded CI machine gave a median of 1.25 ms, so no bound on it)
    assert (np.diff(stamps) > 0).all()
    np.testing.assert_allclose(got.t, (stamps - stamps[0]) * 1e-9, rtol=0, atol=1e-9)
    assert got.t[0] == 0.0 and abs(got.t[-1] - 1.0) < 0.01
    lockstep = offline("sclc", 1.0)
    ratio = _rms_e(got) / _rms_e(lockstep)
    assert (ratio < 1.25).all() and (ratio > 0.8).all(), ratio


def _send_goal_at(ctx, motion_time_s, positions, seconds, sent):
    """A thread that sends one goal to /trajectory/joint_trajectory once the references
    reach ``motion_time_s`` (its own node and executor on ``ctx``)."""
    import threading

    from builtin_interfaces.msg import Duration
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from flex_msgs_util.msgs import stamp_to_ns
    from flex_msgs_util.names import JOINTS
    from flex_msgs_util.qos import control_qos

    node = rclpy_node("goal_sender", ctx)
    pub = node.create_publisher(JointTrajectory, "/trajectory/joint_trajectory", 10)
    first = []

    def on_ref(msg):
        stamp = stamp_to_ns(msg.header.stamp)
        first.append(stamp) if not first else None
        if not sent and (stamp - first[0]) * 1e-9 >= motion_time_s:
            goal = JointTrajectory(joint_names=list(JOINTS))
            sec = int(seconds)
            goal.points = [JointTrajectoryPoint(positions=list(positions), time_from_start=(
                Duration(sec=sec, nanosec=int(round((seconds - sec) * 1e9)))))]
            pub.publish(goal)
            sent.append((stamp - first[0]) * 1e-9)

    node.create_subscription(JointTrajectory, "reference", on_ref, control_qos())
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    thread = threading.Thread(target=ex.spin, daemon=True)
    thread.start()
    return ex, node


def rclpy_node(name, ctx):
    from rclpy.node import Node

    return Node(name, context=ctx)


def test_a_second_goal_is_followed_by_the_chained_loop():
    """A second goal after the paper motion (the JTC way, on ~/joint_trajectory) reaches
    the compiled loop through its second program buffer: the reference goes on without a
    jump, reaches the goal at its time, and the tracking over it is the first motion's
    (RMS within 1.5x, the hardware path's target)."""
    goal, seconds, sent = (1.0, 0.2), 3.0, []
    with private_context() as ctx:
        # 2 s after the first motion: its residual oscillation (time constant about 1.4 s)
        # has mostly decayed; right after it, it dominates the RMS (docs/HARDWARE.md)
        ex, node = _send_goal_at(ctx, 6.0, goal, seconds, sent)
        try:
            got = run_chained("snhc", "residual", duration=9.5, mode="realtime", context=ctx,
                              extra={"plant": {"rt_priority": 0, "cpu": -1}})
        finally:
            ex.shutdown(timeout_sec=1.0)
            node.destroy_node()
    assert got.outcome == "finished", got.meta.get("cause")
    assert sent, "no reference reached the goal sender"
    t, ref = np.asarray(got.t), np.asarray(got.theta_d)
    ok = np.isfinite(ref[:, 0])
    t, ref = t[ok], ref[ok]
    # the new motion started after the goal was sent (the drain is a few periods behind;
    # the 1 s bound only catches a goal taken at some later, unrelated moment)
    paper = QuinticTrajectory.paper_scenario()
    paper_pos = np.array([paper.sample(v).pos for v in t])
    left = np.abs(ref - paper_pos).max(axis=1) > 1e-9
    assert left.any(), "the reference never left the paper motion"
    t_switch = t[np.argmax(left)]
    assert sent[0] <= t_switch < sent[0] + 1.0, (sent, t_switch)
    # no jump: the largest step of the reference is the kind of step of a smooth motion
    steps = np.abs(np.diff(ref, axis=0)).max(axis=1)
    assert steps.max() < 5e-3 * 1.0, steps.max()  # < 5 rad/s at 1 ms
    # the goal is reached at its time and held
    end = t >= t_switch + seconds + 0.01
    assert end.any()
    np.testing.assert_allclose(ref[end], np.tile(goal, (end.sum(), 1)), atol=1e-9)
    first = _rms_e(got, 0.0, paper.duration)
    second = _rms_e(got, t_switch, t_switch + seconds)
    assert (second <= 1.5 * np.maximum(first, 1e-4)).all(), (first, second)


# --------------------------------------------------------------------------- run script


def dom_pool():
    """This worker's pool of domains (flex_msgs_util.testing)."""
    from flex_bringup.domain import domain_pool

    return domain_pool(os.environ.get("FLEXARM_DOMAINS"))


def _env(**kw):
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # the run script picks a free domain
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(kw)
    return env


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


def _wait_for(path, text, proc, timeout=240):
    end = time.monotonic() + timeout
    while not (path.is_file() and text in path.read_text()):
        assert proc.poll() is None, (proc.stderr.read() or b"").decode()[-3000:]
        assert time.monotonic() < end, f"{text!r} never appeared in {path}"
        time.sleep(0.2)


def test_run_script_lockstep_records_every_topic(tmp_path):
    from flex_bringup.runner import run_experiment

    out = tmp_path / "run"
    bag = run_experiment("sclc", "tuned", "lockstep", 0.3, None, out, timeout=300,
                         progress=False)
    assert bag == out / "bag"
    plant_log = (out / "logs" / "plant.log").read_text()
    m = re.search(r"experiment finished; (\d+) steps.*resends (\d+)", plant_log)
    assert m, plant_log
    steps, resends = int(m.group(1)), int(m.group(2))
    assert steps == 300
    pids = _pids(out)
    assert set(pids) == {"recorder", "lifecycle_manager", "trajectory", "slow_controller",
                         "fast_controller",
                         "torque_summer", "plant"}
    assert all(_gone(p) for p in pids.values())
    assert "ROS_DOMAIN_ID=" in (out / "env.sh").read_text()

    from rosbags.highlevel import AnyReader

    stamps = {}
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for topic in STACK_TOPICS:
            assert counts.get(topic, 0) > 0, (topic, counts)
        # states 0..steps (the last one is answered, not stepped from), plus resends
        assert counts["/joint_states"] == steps + 1 + resends
        for conn, _, raw in reader.messages(connections=[
                c for c in reader.connections if c.topic in ("/joint_states", "/torque_cmd")]):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.setdefault(conn.topic, []).append(
                msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    for topic, values in stamps.items():
        assert sorted(set(values)) == [k * 10**6 for k in range(steps + 1)], topic
    # Each state is on the wire once; a state is there again only after a resend the plant
    # logs, and never state 0: the nodes pay their one-off start-up costs (the first call
    # into each numba kernel, up to 1.8 s) before the handshake, so the first answer comes
    # well within the 0.5 s resend timeout (it used to be recorded twice in every run).
    resent = [int(k) for k in re.findall(r"no answer to state (\d+) ", plant_log)]
    assert 0 not in resent, plant_log
    assert collections.Counter(stamps["/joint_states"]) == {
        k * 10**6: 1 + resent.count(k) for k in range(steps + 1)}

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = bag.glob("*.mcap")
    seen = {}
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert (summary.statistics.message_end_time - summary.statistics.message_start_time
                ) <= 0.31e9  # log time is sim time
        for _, channel, _, _ in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    # a topic the recorder subscribed to that carried nothing (e.g. a lifecycle node's
    # transition_event when its transitions came before the match) has a channel and no
    # message; the footer reader lists topics by their messages
    assert seen == {topic: n for topic, n in counts.items() if n}

    # The separate processes reproduce the offline loop too (same float64 through CDR).
    got = bag_to_samples(bag)
    assert_same(got, offline("sclc", 0.3), keys=("x", "theta_d", "theta_d_dot", "u_bar",
                                                 "u_f", "u", "u_applied", "tip", "energy"))


def test_run_script_composed_deployment_equals_offline(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(["bash", str(SCRIPT), "--controller", "sclc", "--duration", "0.2",
                           "--deployment", "composed", "--out", str(out)], env=_env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert set(_pids(out)) == {"recorder", "stack"}
    assert_same(bag_to_samples(out / "bag"), offline("sclc", 0.2),
                keys=("x", "theta_d", "u_bar", "u_f", "u"))


def test_flexarm_run_with_the_paper_gains_reports_the_divergence(tmp_path):
    """Divergence is a result: one line, summary.json and figures, exit code 3."""
    proc = subprocess.run([*FLEXARM, "run", "--gains", "paper", "--duration", "0.3",
                           "--run-dir", str(tmp_path / "run"), "--quiet"], env=_env(),
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 3, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    head = proc.stdout.splitlines()[0]
    assert "DIVERGED at t = " in head and "limit" in head, head
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["schema"] == "flexarm.run/1"
    assert summary["outcome"] == "diverged" and 0 < summary["t_event_s"] < 0.05
    assert summary["metrics"]["diverged"] is True
    assert (tmp_path / "run" / "figures" / "fig05_tracking.png").is_file()


def test_a_hung_controller_ends_the_run_naming_it(tmp_path):
    """Lockstep: a controller that stops answering (SIGSTOP) ends the run as stalled after
    the plant's stall timeout, the log names the silent node, exit code 4."""
    out = tmp_path / "run"
    proc = subprocess.Popen(["bash", str(SCRIPT), "--controller", "sclc", "--duration", "60",
                             "--out", str(out)], env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for(out / "logs" / "plant.log", "started", proc)
        time.sleep(1.0)
        os.kill(_pids(out)["slow_controller"], signal.SIGSTOP)
        rc = proc.wait(timeout=120)
        assert rc == 4, proc.stderr.read().decode()[-3000:]
        log = (out / "logs" / "plant.log").read_text()
        assert "experiment stalled" in log and "slow_controller" in log.split(
            "experiment stalled")[1].splitlines()[0]
        assert all(_gone(p) for p in _pids(out).values())
    finally:
        for pid in _pids(out).values() if (out / "pids.txt").is_file() else ():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
        _kill_group(proc)
        proc.wait()


def test_flexarm_run_sigterm_stops_every_node_and_finalises_the_bag(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([*FLEXARM, "run", "--controller", "sclc", "--duration", "60",
                             "--run-dir", str(run_dir), "--quiet"], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        _wait_for(run_dir / "logs" / "plant.log", "started", proc)
        time.sleep(1.5)  # mid-run
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
        pids = _pids(run_dir)
        # the recorder, the lifecycle manager, the four managed nodes and the plant
        assert len(pids) == 7 and all(_gone(p) for p in pids.values()), pids
        from mcap.reader import make_reader

        from flex_msgs_util.bag import BagReader

        reader = BagReader(run_dir / "bag")
        assert reader.complete
        assert {t.name: t.count for t in reader.topics()}.get("/joint_states", 0) > 10
        with open(next((run_dir / "bag").glob("*.mcap")), "rb") as fh:
            assert make_reader(fh).get_summary() is not None  # footer-based reader
        assert "experiment stopped" in (run_dir / "logs" / "plant.log").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_group(proc)
        proc.wait()


def test_two_runs_started_at_once_never_share_a_domain(tmp_path):
    """Both probe an empty domain before the other's nodes are up; the domain's lock lets
    one run and refuses the other with one line (exit 2). Before it, a clean-clone CI run
    stalled at step 0 while its bag recorded the other run's states."""
    only = dom_pool()[0]
    env = _env(FLEXARM_DOMAINS=str(only))
    procs = [subprocess.Popen(["bash", str(SCRIPT), "--controller", "sclc", "--duration", "0.1",
                               "--out", str(tmp_path / f"run{i}")], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    try:
        errs = [p.communicate(timeout=300)[1] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 2], (codes, [e[-2000:] for e in errs])
    ran, refused = (0, 1) if codes[0] == 0 else (1, 0)
    errors = [line for line in errs[refused].splitlines() if "error" in line]
    assert len(errors) == 1 and str(only) in errors[0] and "another" in errors[0], errors
    assert f"ROS_DOMAIN_ID={only}" in errs[ran]
    states = bag_to_samples(tmp_path / f"run{ran}" / "bag")
    assert states.outcome == "finished" and len(states) == 101


def test_run_script_refuses_a_domain_with_another_stack(tmp_path):
    """Two stacks on one domain would mix: a domain with a node named like a stack node is
    refused with one line (exit 2) before anything starts."""
    # 215..232: outside Linux's ephemeral port range (domains 102..214 put DDS ports there);
    # 215..218 is this test's, 219..222 the walkthrough's, 223..232 the multi-host tests'
    # (pytest-xdist may run them at once)
    domain = str(os.getpid() % 4 + 215)
    env = _env(ROS_DOMAIN_ID=domain, FLEXARM_DOMAIN_WAIT="3.5")  # the probe finds it
    squatter = subprocess.Popen([sys.executable, "-c", (
        "import rclpy, time\nrclpy.init()\nn = rclpy.create_node('plant')\n"
        "print('up', flush=True)\ntime.sleep(120)\n")], env=env, stdout=subprocess.PIPE,
        text=True)
    try:
        assert squatter.stdout.readline().strip() == "up"
        proc = subprocess.run(["bash", str(SCRIPT), "--duration", "0.1", "--out",
                               str(tmp_path / "run")], env=env, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2
        errors = [line for line in proc.stderr.splitlines() if "error" in line]
        assert len(errors) == 1 and f"domain {domain}" in errors[0] and "plant" in errors[0]
        assert not (tmp_path / "run" / "pids.txt").exists() or not _pids(tmp_path / "run")
    finally:
        squatter.kill()
        squatter.wait()
