"""Replaying a recording: re-drive a fresh slow controller from a bag; plot a bag.

One short lockstep run of the whole stack is recorded once (module fixture) and used by
both tests.

Isolation
    The recording and the replay each run in their own rclpy Context initialised with
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` (:func:`_private_context`): the nodes of one
    context still match each other (one DDS participant, intra-process delivery), but no
    other process is discovered. The session's ``ROS_DOMAIN_ID`` (``pid % 100 + 1``, see
    ``conftest.py``) alone is not enough: another pytest session on the machine can land on
    the same domain (or on its ``run_script`` test's domain), and then a foreign plant's
    ``joint_states`` or a foreign ``slow_torque`` with the same stamps would reach these
    nodes (seen: a replay comparing foreign efforts, a recording stuck at step 0).

Re-driving the slow controller
    Only ``/joint_states`` and ``/reference`` of the bag are played (``bag.play``) into a
    fresh ``slow_controller`` node (same controller and gains, lockstep, ``use_sim_time``
    as in :func:`flex_bringup.stack.run_in_process`, inputs from any publisher: the player is
    not the stack's plant or trajectory) in a fresh rclpy Context.
    Its ``slow_torque`` answers are compared, by header stamp, with the recorded ones.

Tolerance: none. The played messages are the recorded CDR bytes, so the node gets the very
float64 states and references the recorded node got; it pairs them by stamp and steps the
same deterministic core (:func:`flex_slow_nn.factory.make_slow_controller`, reset, stepped
with ``dt = control_period``) once per stamp, in stamp order, so the NN weights evolve
identically and every ū_k must be bit-identical (``assert_array_equal``). Nothing in the
slow path depends on wall time or on the node's clock (sim time is ``k * control_period``
from the stamp).
"""

import contextlib
import functools
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from flex_bringup.stack import run_in_process  # noqa: E402
from flex_msgs_util.bag import BagReader, play  # noqa: E402
from flex_msgs_util.msgs import stamp_to_ns  # noqa: E402
from flex_msgs_util.names import JOINTS  # noqa: E402
from flex_msgs_util.qos import control_qos  # noqa: E402

pytestmark = pytest.mark.ros

#: Sim time of the recorded run [s] (SNHC in lockstep: about 4 s of wall time here).
DURATION = 0.4
GAINS = "tuned"
#: Stack controller -> the slow_controller node's ``controller`` parameter.
SLOW_KIND = {"snhc": "nn", "sclc": "computed_torque"}
FIGURES = ("fig05_tracking.png", "fig06_joint_deflection.png", "fig07_first_modes.png",
           "fig08_second_modes.png", "fig09_tip_deflection.png", "fig10_torque.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@functools.cache
def _controller():
    """``'snhc'`` if its H∞ fast controller can be designed here, else ``'sclc'``."""
    try:
        from flex_fast_hinf.core import make_fast_controller
        from flex_plant_sim.params import ArmParams

        make_fast_controller("hinf", GAINS, ArmParams())
    except Exception:  # noqa: BLE001 - any failure: record SCLC instead
        return "sclc"
    return "snhc"


@contextlib.contextmanager
def _private_context():
    """Yield a fresh initialised rclpy Context that discovers no other process.

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is read when the context is initialised, so it is set
    to ``OFF`` only around ``rclpy.init`` and restored at once (other tests keep theirs).
    """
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


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Record one short lockstep run in process; return ``(controller, bag directory)``."""
    controller = _controller()
    with _private_context() as ctx:
        out = run_in_process(controller, GAINS, duration=DURATION, context=ctx,
                             record_dir=tmp_path_factory.mktemp("replay") / "bag")
    assert out.meta["steps"] == round(DURATION / 0.001) and out.outcome == "finished"
    return controller, out.meta["bag"]


def _torques(messages):
    """Group ``(stamp_ns, names, effort)`` tuples by stamp.

    Parameters
    ----------
    messages : iterable of tuple
        In arrival (or log) order.

    Returns
    -------
    stamps : list of int
        Distinct stamps in order of first appearance.
    efforts : dict
        stamp -> effort array (float64) of its first message.
    """
    stamps, efforts = [], {}
    for stamp, names, effort in messages:
        assert names == list(JOINTS), names
        if stamp in efforts:  # a resend is answered from the cache: the same ū
            np.testing.assert_array_equal(effort, efforts[stamp], err_msg=f"stamp {stamp}")
            continue
        stamps.append(stamp)
        efforts[stamp] = effort
    return stamps, efforts


def _entry(msg):
    return stamp_to_ns(msg.header.stamp), list(msg.name), np.array(msg.effort, dtype=float)


def _spin_until(executor, condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not after {timeout} s")
        executor.spin_once(timeout_sec=0.02)


def _redrive(bag, context, slow_kind, gains, expected_stamps):
    """Play the bag's joint_states and reference into a fresh slow_controller.

    Returns
    -------
    list of tuple
        ``(stamp_ns, names, effort)`` of every ``slow_torque`` message received, in order.
    dict
        What ``play`` published per topic.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from flex_slow_nn.node import SlowControllerNode

    params = {"mode": "lockstep", "control_period": 0.001, "arm_params_file": "",
              "use_sim_time": True, "controller": slow_kind, "gains": gains,
              "source.joint_states": "", "source.reference": "", "executor": "single"}
    node = SlowControllerNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    collector = rclpy.create_node("replay_collector", context=context)
    got = []
    sub = collector.create_subscription(JointState, "slow_torque",
                                        lambda m: got.append(_entry(m)), control_qos(depth=1000))
    player = f"replay_player_{os.getpid()}"
    client = collector.create_client(Trigger, f"/{player}/resume")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(collector)
    stop = threading.Event()
    result = {}

    def run():
        try:
            # The bag's log time is sim time: 0.4 s of states at 1 kHz. Played at a tenth of
            # that rate the node keeps up (its inputs keep 10 messages each).
            result["counts"] = play(bag, topics=["/joint_states", "/reference"], rate=0.1,
                                    context=context, start_paused=True, node_name=player,
                                    expect_subscribers=1, subscriber_timeout=20.0,
                                    stop_event=stop)
        except BaseException as exc:  # noqa: BLE001 - reported by the test thread
            result["error"] = exc

    thread = threading.Thread(target=run, name="replay-play", daemon=True)
    try:
        thread.start()

        def matched():  # both ends of every link see each other (nothing sent is lost)
            return (all(n > 0 for _, n in node.input_values())
                    and sub.get_publisher_count() > 0
                    and node.out_pub.get_subscription_count() > 0
                    and client.service_is_ready())

        _spin_until(executor, matched, 20.0, "replay: topics matched")
        future = client.call_async(Trigger.Request())
        _spin_until(executor, future.done, 10.0, "replay: ~/resume answered")
        assert future.result().success
        _spin_until(executor, lambda: not thread.is_alive(), 90.0, "replay: play finished")
        if "error" in result:
            raise result["error"]
        _spin_until(executor, lambda: {s for s, *_ in got} >= set(expected_stamps), 10.0,
                    "replay: every slow_torque answer received")
        end = time.monotonic() + 0.2  # and any late resend answers
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    finally:
        stop.set()
        thread.join(timeout=10.0)
        executor.remove_node(node)
        executor.remove_node(collector)
        node.destroy_node()
        collector.destroy_node()
        executor.shutdown(timeout_sec=1.0)
    assert not thread.is_alive(), "play did not stop"
    return got, result["counts"]


@pytest.mark.timeout(120)
def test_redrive_slow_controller_from_recording(recording):
    """A fresh slow_controller fed the recorded inputs answers bit-identically."""
    controller, bag = recording
    reader = BagReader(bag)
    recorded = [_entry(m) for _, m, _ in reader.decoded_messages(["/slow_torque"])]
    want_stamps, want = _torques(recorded)
    state_stamps = {stamp_to_ns(m.header.stamp)
                    for _, m, _ in reader.decoded_messages(["/joint_states"])}
    # The recorded node answered every distinct state (the last one, never stepped from,
    # too), in stamp order.
    assert want_stamps == sorted(state_stamps)
    assert len(want_stamps) == round(DURATION / 0.001) + 1
    counts = {t.name: t.count for t in reader.topics()}

    with _private_context() as ctx:  # fresh: nothing of the recording's nodes is left
        got_messages, played = _redrive(bag, ctx, SLOW_KIND[controller], GAINS, want_stamps)

    assert played == {"/joint_states": counts["/joint_states"],
                      "/reference": counts["/reference"]}
    got_stamps, got = _torques(got_messages)
    assert got_stamps == want_stamps  # all of them, once each, in order
    np.testing.assert_array_equal(np.array([got[s] for s in got_stamps]),
                                  np.array([want[s] for s in want_stamps]))
    assert np.any(np.array([want[s] for s in want_stamps]) != 0.0)  # not trivially equal


@pytest.mark.timeout(120)
def test_bag_plot_cli_draws_figures_from_a_recording(recording, tmp_path):
    """``flexarm bag plot`` writes Figs. 5-10 and ``bag info --json`` counts the topics."""
    _, bag = recording
    out = tmp_path / "figures"
    cli = [sys.executable, "-m", "flex_cli.main", "bag"]
    proc = subprocess.run([*cli, "plot", str(bag), "--out", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in FIGURES:
        path = out / name
        assert path.is_file(), (name, sorted(p.name for p in out.iterdir()))
        assert path.read_bytes()[:8] == PNG_MAGIC, name
        assert path.stat().st_size > 10_000, (name, path.stat().st_size)

    proc = subprocess.run([*cli, "info", str(bag), "--json"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["complete"]
    for topic in ("/joint_states", "/reference", "/slow_torque"):
        assert info["topics"][topic]["count"] > 0, (topic, info["topics"])
