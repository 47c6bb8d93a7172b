"""One run per ROS domain: the domain lock, the test workers' pools, and a bag that holds
another stack's messages.

A clean-clone CI run had two pytest workers' runs on one domain: the pool meant for each
worker reached both from pytest's main process, and a probe cannot see a run that starts
at the same moment. One run stalled at step 0 while its bag recorded the other's 813
states, and `flexarm run` summarised that as finished (exit 0). These tests hold each of
the three defences to what it must do.
"""

import copy
import json
import os
import subprocess
import sys

import pytest

from flex_bringup import domain as dom
from flex_bringup.runs import check_bag_against_plant
from flex_chain.closed_loop import build_stack, run_offline

_HOLDER = """
import sys, time
from flex_bringup.domain import hold_domain
print(hold_domain(int(sys.argv[1])), flush=True)
time.sleep(120)
"""


def _pool():
    """Two domains of this worker's pool (flex_msgs_util.testing): no other test's."""
    return dom.domain_pool(os.environ.get("FLEXARM_DOMAINS"))[:2]


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXARM_LOCK_DIR", str(tmp_path / "locks"))
    yield tmp_path / "locks"
    for d in list(dom._HELD):
        dom.release_domain(d)


def _holder(domain):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(domain)], env=dict(os.environ),
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "True"
    return proc


def test_a_domain_another_run_holds_is_refused_with_its_lock_named(lock_dir, monkeypatch):
    a, b = _pool()
    holder = _holder(a)
    try:
        with pytest.raises(ValueError, match=f"domain {a} is in use by another flexarm run"):
            dom.choose_domain(str(a), wait=0.2)
        assert a not in dom._HELD
        # an unset ROS_DOMAIN_ID skips it and takes the free one
        monkeypatch.setenv("FLEXARM_DOMAINS", f"{a},{b}")
        assert dom.choose_domain(None, wait=0.2) == b
        assert b in dom._HELD
        dom.release_domain(b)
        monkeypatch.setenv("FLEXARM_DOMAINS", str(a))
        with pytest.raises(ValueError, match=rf"locked by another flexarm run: \[{a}\]\)"):
            dom.choose_domain(None, wait=0.2)
    finally:
        holder.kill()
        holder.wait()
    # the kernel released the killed holder's lock: the domain is free again
    assert dom.choose_domain(str(a), wait=0.2) == a


def test_a_child_given_the_lock_holds_it_after_the_parent_let_go(lock_dir):
    a, _ = _pool()
    assert dom.hold_domain(a) and dom.hold_domain(a)  # holding it already: True
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                             pass_fds=(dom.held_lock_fd(a),))
    try:
        dom.release_domain(a)
        assert dom.held_lock_fd(a) is None
        assert not dom.hold_domain(a)  # the child still holds it
    finally:
        child.kill()
        child.wait()
    assert dom.hold_domain(a)


def test_the_lock_directory_cannot_be_made_gives_one_line(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("FLEXARM_LOCK_DIR", str(blocker / "locks"))
    out = subprocess.run([sys.executable, "-m", "flex_bringup.domain", "--wait", "0.1"],
                         env=dict(os.environ), capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.startswith("error: ") and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("workers", [2, 3])
def test_each_xdist_worker_gets_its_own_pool_even_when_the_main_process_set_one(workers):
    """pytest's main process imports the test set-up first and sets a pool; its workers
    inherit it and must replace it with their own, disjoint blocks (a user's pool stays)."""
    code = ("import os, flex_msgs_util.testing; "
            "print(os.environ['ROS_DOMAIN_ID'], os.environ['FLEXARM_DOMAINS'])")
    env = {k: v for k, v in os.environ.items()
           if k not in ("FLEXARM_DOMAINS", "_FLEXARM_DOMAINS_SET", "PYTEST_XDIST_WORKER",
                        "PYTEST_XDIST_WORKER_COUNT")}
    env["ROS_DOMAIN_ID"] = "42"
    main = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, check=True).stdout.split()
    env.update(ROS_DOMAIN_ID=main[0], FLEXARM_DOMAINS=main[1],
               _FLEXARM_DOMAINS_SET=main[1], PYTEST_XDIST_WORKER_COUNT=str(workers))
    seen = []
    for i in range(workers):
        env["PYTEST_XDIST_WORKER"] = f"gw{i}"
        own, pool = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                   text=True, check=True).stdout.split()
        block = {int(own), *dom.domain_pool(pool)}
        assert int(own) not in dom.domain_pool(pool)
        seen.append(block)
    for i in range(workers):
        for j in range(i + 1, workers):
            assert not seen[i] & seen[j], (i, j)
    env.update(PYTEST_XDIST_WORKER="gw1", FLEXARM_DOMAINS="150-160")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[1] == "150-160"


@pytest.fixture(scope="module")
def samples_04():
    """A finished 0.4 s run: 401 states."""
    s = run_offline(build_stack("sclc", "tuned"), duration=0.4)
    assert s.outcome == "finished" and len(s) == 401
    return s


def _with_plant(tmp_path, **plant):
    (tmp_path / "plant_summary.json").write_text(json.dumps(plant))
    return tmp_path


def test_a_bag_with_states_the_plant_never_made_is_not_the_runs_record(samples_04, tmp_path):
    s = copy.copy(samples_04)  # the check sets outcome, cause and t_event_s only
    check_bag_against_plant(s, _with_plant(tmp_path, outcome="stalled", steps=0,
                                           t_event_s=0.0, cause="no command answering state 0"))
    assert s.outcome == "stalled" and s.t_event_s == 0.0
    assert s.cause.startswith("no command answering state 0; the bag holds 401 states")
    assert "another stack" in s.cause
    # the plant finished too, but made fewer steps than the bag holds: failed
    s = copy.copy(samples_04)
    check_bag_against_plant(s, _with_plant(tmp_path, outcome="finished", steps=300))
    assert s.outcome == "failed" and "300 steps" in s.cause


def test_a_bag_that_agrees_with_its_plant_is_left_alone(samples_04, tmp_path):
    s = copy.copy(samples_04)
    before = (s.outcome, s.cause, s.t_event_s)
    check_bag_against_plant(s, _with_plant(tmp_path, outcome="finished", steps=400))
    check_bag_against_plant(s, tmp_path / "no-such-run")  # no plant summary
    (tmp_path / "plant_summary.json").write_text("{not json")
    check_bag_against_plant(s, tmp_path)
    assert (s.outcome, s.cause, s.t_event_s) == before


def test_a_finished_bag_whose_plant_stalled_takes_the_plants_outcome(samples_04, tmp_path):
    s = copy.copy(samples_04)
    check_bag_against_plant(s, _with_plant(tmp_path, outcome="diverged", steps=400,
                                           t_event_s=0.25, cause="|theta1| > pi"))
    assert s.outcome == "diverged" and s.t_event_s == 0.25 and "|theta1| > pi" in s.cause


@pytest.mark.parametrize("caller_holds", [True, False])
def test_a_run_gives_back_only_the_lock_it_took(lock_dir, tmp_path, monkeypatch, caller_holds):
    """A benchmark holds its domain across runs: a run on it must not release it; a run
    that chose its own domain releases it when it ends (here: refused by the script)."""
    from flex_bringup.runner import RunError, run_experiment

    a, _ = _pool()
    monkeypatch.delenv("FLEXARM_DOMAIN_CHECKED", raising=False)
    if caller_holds:
        assert dom.hold_domain(a)
    with pytest.raises(RunError) as err:
        run_experiment("no-such-controller", out_dir=tmp_path / "run", domain=a,
                       progress=False)
    assert err.value.code == 2
    assert (a in dom.held_domains()) is caller_holds


@pytest.mark.parametrize("value", ["abc", "0", "-1", "nan", "inf"])
def test_a_bad_probe_wait_is_one_line_naming_it(monkeypatch, value):
    monkeypatch.setenv("FLEXARM_DOMAIN_WAIT", value)
    with pytest.raises(ValueError, match="FLEXARM_DOMAIN_WAIT: expected a discovery time > 0"):
        dom.probe_wait()
    assert dom.probe_wait(0.5) == 0.5  # an explicit wait wins
    out = subprocess.run([sys.executable, "-m", "flex_bringup.domain"], env=dict(os.environ),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "FLEXARM_DOMAIN_WAIT" in out.stderr and repr(value) in out.stderr
