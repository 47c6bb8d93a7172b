"""A run's folder, summary and checks (flex_bringup.runs), without running a stack."""

import pytest

from flex_bringup.runs import (
    RunInputError,
    bag_complete,
    exit_code,
    format_summary,
    prepare_run_dir,
)


def test_a_diverged_run_summary_says_its_metrics_are_not_a_result():
    s = {"config": {"controller": "snhc", "gains": "paper", "mode": "lockstep",
                    "deployment": "separate"},
         "outcome": "diverged", "t_event_s": 0.006, "samples": 7,
         "cause": "torque command joint2 = 3.563 N m beyond the 2 N m limit",
         "metrics": {"e1_rms_rad": 2.3e-7}, "stack": {"steps": 6}, "run_dir": "/x"}
    text = format_summary(s)
    assert text.splitlines()[0].endswith(
        "DIVERGED at t = 0.006 s: torque command joint2 = 3.563 N m beyond the 2 N m limit")
    assert "only the 7 samples before the stop: not a result" in text
    s.update(outcome="finished", samples=6001, stack={"steps": 6000})
    assert "not a result" not in format_summary(s)
    assert "not recorded" not in format_summary(s)


def test_a_summary_says_when_the_bag_lost_states():
    s = {"config": {"controller": "snhc", "gains": "tuned", "mode": "realtime",
                    "deployment": "chained"},
         "outcome": "finished", "t_event_s": 12.0, "samples": 3440, "cause": "",
         "metrics": {"e1_rms_rad": 1.1e-2}, "stack": {"steps": 12000.0}, "run_dir": "/x"}
    assert "the bag holds 3440 of 12001 states: 8561 were not recorded" in format_summary(s)


def test_bag_complete_counts_the_distinct_states_of_a_bag(tmp_path):
    """bag_complete: distinct /joint_states stamps in the bag per state of the run."""
    from flex_msgs_util.bag import BagWriter
    from flex_msgs_util.msgs import pack_joint_state

    with BagWriter(tmp_path / "bag") as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k in (0, 1, 1, 2, 4):  # a resent state counts once; state 3 is missing
            msg = pack_joint_state(["joint1"], [0.0], stamp_ns=k * 1_000_000)
            w.write_message("/joint_states", msg, k * 1_000_000)
    assert bag_complete(tmp_path / "bag", steps=4) == 4 / 5
    assert bag_complete(tmp_path / "nothing", steps=4) == 0.0


def test_a_run_folder_is_fresh_and_latest_points_to_it(tmp_path):
    first = prepare_run_dir(tmp_path / "out")
    second = prepare_run_dir(tmp_path / "out")
    assert first != second and first.is_dir() and second.is_dir()
    assert (tmp_path / "out" / "latest").resolve() == second.resolve()


def test_a_non_empty_run_dir_is_refused_unless_forced(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "old.txt").write_text("x")
    with pytest.raises(RunInputError, match="exists and is not empty"):
        prepare_run_dir(tmp_path / "out", d)
    assert prepare_run_dir(tmp_path / "out", d, force=True) == d
    assert not (d / "old.txt").exists()


def test_exit_codes_follow_the_outcome():
    assert [exit_code(o) for o in ("finished", "diverged", "stalled", "stopped", "failed")] == [
        0, 3, 4, 1, 1]
