"""A recorded run with a foreign publisher's malformed messages in it: every reader of the
stack skips and counts them, and gives what it gives for the clean recording.

The bag of a short in-process run is copied with BagWriter, byte for byte, with malformed
``sensor_msgs/JointState`` CDR written among the states on ``/joint_states`` (what the
recorder writes when a foreign publisher named ``plant`` sends bytes that are no valid
CDR). Readers: ``bag_to_samples`` (the run summary's, ``load_bag``'s and ``bag plot``'s
source), the summary itself, ``flexarm bag plot`` and ``bag info`` as processes,
``animate`` and the Foxglove layout preview.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")

from flex_analysis.recording import bag_to_samples  # noqa: E402
from flex_msgs_util.bag import BagReader, BagWriter  # noqa: E402

pytestmark = pytest.mark.ros

FLEXARM = [sys.executable, "-m", "flex_cli.main"]
KEYS = ("t", "stamps_ns", "x", "theta_d", "theta_d_dot", "u_bar", "u_f", "u", "u_applied",
        "tip", "tip_deflection", "energy")


def _malformed(good: bytes) -> list:
    """Bytes rmw refuses as a JointState: cut short at three places, a frame id running
    past the end, no CDR at all (their stamps read as valid ones: the hand-read stamp
    cannot tell them from states)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    cases = [good[:30], good[:-9], good[:12] + b"\xff\xff\xff\x7f" + good[16:],
             bytes(range(5, 45)), b""]
    for data in cases:
        with pytest.raises(RuntimeError):  # rclpy's RMWError: "failed to deserialize"
            deserialize_message(data, JointState)
    return cases


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """(clean bag, doctored copy, number of malformed messages in it)."""
    import rclpy
    import rclpy.context

    from flex_bringup.stack import run_in_process

    tmp = tmp_path_factory.mktemp("undecodable")
    saved = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"  # nobody else can reach this run
    try:
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx)
        try:
            run = run_in_process("sclc", "tuned", duration=0.1, record_dir=tmp / "clean",
                                 context=ctx, timeout=600)
        finally:
            rclpy.try_shutdown(context=ctx)
    finally:
        if saved is None:
            del os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved
    clean = run.meta["bag"]
    reader = BagReader(clean)
    n_bad = 0
    with BagWriter(tmp / "doctored") as w:
        for t in reader.topics():
            w.add_topic(t.name, t.type, reader.offered_qos_profiles(t.name))
        states = 0
        for m in reader.messages():
            w.write(m.topic, m.data, m.log_time_ns)
            if m.topic == "/joint_states":
                states += 1
                if states % 20 == 1:  # state 0 and every 20th: five bad ones after it
                    for bad in _malformed(m.data):
                        w.write(m.topic, bad, m.log_time_ns)
                        n_bad += 1
    return clean, tmp / "doctored", n_bad


def _assert_same(got, want):
    for key in KEYS:
        np.testing.assert_array_equal(np.asarray(getattr(got, key)),
                                      np.asarray(getattr(want, key)), err_msg=key)
    assert (got.outcome, got.cause) == (want.outcome, want.cause)


def test_bag_to_samples_and_load_bag_skip_and_count_them(bags):
    from flex_bringup.api import load_bag

    clean, doctored, n_bad = bags
    want = bag_to_samples(clean)
    assert len(want) == 101 and want.meta["undecodable"] == {}
    got = bag_to_samples(doctored)
    _assert_same(got, want)
    assert got.meta["undecodable"] == {"/joint_states": n_bad}
    _assert_same(load_bag(doctored), want)


def test_the_run_summary_is_written_from_the_doctored_bag(bags, tmp_path):
    from flex_bringup.runs import check_bag_against_plant, run_summary

    clean, doctored, n_bad = bags
    config = {"controller": "sclc", "gains": "tuned", "mode": "lockstep"}
    summaries = []
    for bag in (clean, doctored):
        samples = bag_to_samples(bag)
        check_bag_against_plant(samples, tmp_path)
        samples.to_npz(tmp_path / "samples.npz")
        summaries.append(run_summary(samples, config, tmp_path, []))
    # the same summary, and the doctored one counts what it skipped
    _, doctored_bad = summaries[1].pop("undecodable"), summaries[1].pop("undecodable_count")
    assert summaries[0].pop("undecodable") == {} and summaries[0].pop("undecodable_count") == 0
    assert summaries[1] == summaries[0]
    assert doctored_bad == n_bad > 0
    assert summaries[1]["samples"] == 101 and summaries[1]["outcome"] == "finished"


def _flexarm(*args):
    return subprocess.run([*FLEXARM, *args], capture_output=True, text=True, timeout=300)


def test_flexarm_bag_plot_warns_once_and_plots(bags, tmp_path):
    _, doctored, n_bad = bags
    res = _flexarm("bag", "plot", str(doctored), "--out", str(tmp_path / "fig"), "--json")
    assert res.returncode == 0, res.stderr
    warnings = [line for line in res.stderr.splitlines() if "undecodable message" in line]
    assert warnings == [f"bag {doctored}: {n_bad} undecodable messages skipped "
                        f"(/joint_states: {n_bad}; bytes that are no valid CDR of the "
                        "topic's type)"], res.stderr
    assert "Traceback" not in res.stderr
    assert "sequence size exceeds" not in res.stderr  # the C typesupport's line, held back
    files = json.loads(res.stdout)
    assert files and all(os.path.getsize(f) > 0 for f in files)


def test_flexarm_bag_info_counts_them(bags):
    clean, doctored, n_bad = bags
    info = json.loads(_flexarm("bag", "info", "--json", str(doctored)).stdout)
    assert info["undecodable_count"] == n_bad
    assert info["topics"]["/joint_states"]["undecodable"] == n_bad
    assert info["topics"]["/joint_states"]["count"] == 101 + n_bad
    assert all(t["undecodable"] == 0 for name, t in info["topics"].items()
               if name != "/joint_states")
    text = _flexarm("bag", "info", str(doctored)).stdout
    assert f"Undecodable:       {n_bad} (skipped by the readers" in text
    assert json.loads(_flexarm("bag", "info", "--json", str(clean)).stdout)[
        "undecodable_count"] == 0


def test_animate_and_the_layout_preview_skip_them(bags, tmp_path):
    from flex_analysis.animate import animate
    from flex_foxglove.preview import render_preview

    clean, doctored, _ = bags
    a = [animate(b, tmp_path / f"{i}.gif", fps=10) for i, b in enumerate((clean, doctored))]
    assert a[1]["frames"] == a[0]["frames"] and a[1]["sim_time_s"] == a[0]["sim_time_s"]
    p = [render_preview(b, tmp_path / f"{i}.png", t=0.1) for i, b in enumerate((clean, doctored))]
    assert p[1]["points"] == p[0]["points"]
