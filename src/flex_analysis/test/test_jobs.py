"""Tests of flex_analysis.jobs: the one job runner (order, back ends, failures), the hash of a
job and its code version, the result cache, estimates and progress."""

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flex_analysis import jobs as J


# ---------------------------------------------------------------------------------------
# job functions (module level: the pool pickles them by reference)
# ---------------------------------------------------------------------------------------
def _record(job):
    """Appends the job's id to its log file (what ran, in what order), then sleeps."""
    with open(job["log"], "a") as fh:
        fh.write(f"{job['id']}\n")
    time.sleep(job.get("sleep", 0.0))
    if job.get("raise"):
        raise RuntimeError(f"job {job['id']} asked to fail")
    return dict(id=job["id"], square=job["id"] ** 2, error=job.get("error"))


def _ran(log):
    p = Path(log)
    return [int(x) for x in p.read_text().split()] if p.exists() else []


def _plan(tmp_path, costs, **kw):
    log = str(tmp_path / "ran.log")
    return [dict(id=k, cost=c, log=log, **kw) for k, c in enumerate(costs)], log


# ---------------------------------------------------------------------------------------
# the scheduler address
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("good", ["tcp://127.0.0.1:8786", "tcp://node-7.lab:1", "local:2",
                                  "local:16", "tcp://[::1]:8786"])
def test_parse_scheduler_accepts_tcp_and_local(good):
    assert J.parse_scheduler(good) == good


@pytest.mark.parametrize("bad", ["tcp://host", "tcp://host:0", "tcp://host:70000", "local:0",
                                 "local:x", "local:", "http://host:8786", "127.0.0.1:8786",
                                 ""])
def test_parse_scheduler_names_the_bad_value_and_what_is_expected(bad):
    with pytest.raises(J.JobsError) as info:
        J.parse_scheduler(bad)
    text = str(info.value)
    assert repr(bad) in text and "tcp://HOST:PORT" in text and "local:N" in text


# ---------------------------------------------------------------------------------------
# order: longest first, results in plan order
# ---------------------------------------------------------------------------------------
def test_serial_runs_longest_first_and_returns_plan_order(tmp_path):
    plan, log = _plan(tmp_path, [1.0, 5.0, 3.0, 5.0])
    with J.Runner(workers=1, progress=False) as r:
        out = r.map(_record, plan)
    assert _ran(log) == [1, 3, 2, 0]  # by cost, ties in plan order
    assert [o["id"] for o in out] == [0, 1, 2, 3]
    assert r.last == dict(jobs=4, cached=0, run=4, failed=0)


def test_pool_results_do_not_depend_on_which_worker_finished_first(tmp_path):
    # job 0 is the longest by cost but the fastest to finish; job 1 the slowest
    log = str(tmp_path / "ran.log")
    plan = [dict(id=0, cost=9.0, log=log, sleep=0.0), dict(id=1, cost=1.0, log=log, sleep=1.0),
            dict(id=2, cost=5.0, log=log, sleep=0.2)]
    with J.Runner(workers=2, progress=False) as r:
        out = r.map(_record, plan)
    assert [o["id"] for o in out] == [0, 1, 2]
    assert [o["square"] for o in out] == [0, 1, 4]
    assert sorted(_ran(log)) == [0, 1, 2]


def test_a_raising_job_becomes_the_callers_failure_result(tmp_path):
    plan, _ = _plan(tmp_path, [1.0, 1.0])
    plan[1]["raise"] = True
    for workers in (1, 2):
        with J.Runner(workers=workers, progress=False) as r:
            out = r.map(_record, plan, failure=lambda job, text: dict(id=job["id"], error=text,
                                                                      failed=True))
        assert out[0]["error"] is None
        assert out[1]["failed"] and "RuntimeError: job 1 asked to fail" in out[1]["error"]
        assert r.last["failed"] == 1


def test_a_worker_with_other_code_gives_a_failure_not_a_number(tmp_path, monkeypatch):
    plan, _ = _plan(tmp_path, [1.0])
    real = J._execute

    def other_code(fn, job):
        code, res, text, s = real(fn, job)
        return "0" * 64, res, text, s

    monkeypatch.setattr(J, "_execute", other_code)
    with J.Runner(workers=1, progress=False, cache=tmp_path / "c") as r:
        out = r.map(_record, plan)
    assert "runs other code" in out[0]["error"] and "same commit" in out[0]["error"]
    assert len(J.Cache(tmp_path / "c")) == 0  # never cached


# ---------------------------------------------------------------------------------------
# the hash and the code version
# ---------------------------------------------------------------------------------------
def test_hash_leaves_out_the_meta_keys_and_follows_every_other_field():
    job = dict(config=dict(name="tuned", dt=1e-3), seed=3, duration=6.0, params=None)
    h = J.job_hash(_record, job)
    assert J.job_hash(_record, dict(job, cost=7.0, section="mc", key=["a", 1],
                                    label="x")) == h
    assert J.job_hash(_record, dict(job, seed=4)) != h
    assert J.job_hash(_record, dict(job, duration=6.000000001)) != h
    assert J.job_hash(_record, dict(job, config=dict(name="tuned", dt=1e-3 * 2))) != h
    assert J.job_hash(_record, dict(job, extra=None)) != h
    assert J.job_hash(_record, job, code="0" * 64) != h  # other code, other key
    # tuples and lists are the same plain data; keys in any order
    assert J.job_hash(_record, dict(a=(1, 2), b=1)) == J.job_hash(_record, dict(b=1, a=[1, 2]))
    assert J.job_hash(_record, dict(x=math.nan)) == J.job_hash(_record, dict(x=float("nan")))
    with pytest.raises(J.JobsError, match="plain data"):
        J.job_hash(_record, dict(params=object()))


def test_code_version_reads_the_sources_a_job_reaches(tmp_path, monkeypatch):
    from flex_analysis.study import runs

    names = {n for n, _ in J._closure(runs.__name__, None)}
    # the cores a study job runs ...
    assert {"flex_analysis.study.runs", "flex_chain.closed_loop", "flex_analysis.metrics",
            "flex_chain.compiled", "flex_chain.kernels",
            "flex_plant_sim.sim", "flex_plant_sim.compiled", "flex_slow_nn.core",
            "flex_fast_hinf.synthesis", "flex_trajectory.core"} <= names
    # ... and not the report writer, the runner, nor anything that imports ROS
    assert not names & {"flex_analysis.study.writer", "flex_analysis.study.plots",
                        "flex_analysis.jobs", "flex_msgs_util.node", "flex_msgs_util.msgs",
                        "flex_plant_sim.node", "flex_plant_sim.interface"}
    # a change of a source the job imports changes the version
    mod = tmp_path / "jobmod_cv.py"
    mod.write_text("from flex_plant_sim.params import ArmParams\n\n\n"
                   "def fn(job):\n    return ArmParams().to_dict()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import jobmod_cv

    v1 = J.code_version(jobmod_cv.fn)
    assert {"jobmod_cv", "flex_plant_sim.params"} <= {n for n, _ in J._closure(
        "jobmod_cv", mod.as_posix())}
    mod.write_text(mod.read_text() + "# changed\n")
    for f in (J._closure, J._code_version, J._imports):
        f.cache_clear()
    assert J.code_version(jobmod_cv.fn) != v1


# ---------------------------------------------------------------------------------------
# the cache
# ---------------------------------------------------------------------------------------
def test_a_rerun_computes_only_what_is_missing(tmp_path):
    plan, log = _plan(tmp_path, [1.0, 2.0, 3.0])
    cache = tmp_path / "cache"
    with J.Runner(workers=1, progress=False, cache=cache) as r:
        first = r.map(_record, plan)
        assert sorted(_ran(log)) == [0, 1, 2]
        again = r.map(_record, plan)
        assert r.last == dict(jobs=3, cached=3, run=0, failed=0)
        assert again == first and sorted(_ran(log)) == [0, 1, 2]  # nothing ran
        plan[1] = dict(plan[1], cost=99.0, section="s")  # meta only: still cached
        r.map(_record, plan)
        assert r.last["run"] == 0
        plan[2] = dict(plan[2], seed=1)  # a changed job runs again, alone
        r.map(_record, plan)
        assert r.last["run"] == 1 and _ran(log)[-1] == 2
    # no cache: everything runs
    with J.Runner(workers=1, progress=False) as r:
        r.map(_record, plan)
        assert r.last["run"] == 3
    # the index has each computed job's cost and time
    lines = (cache / "index.jsonl").read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(x)["seconds"] >= 0 for x in lines)


def test_failed_results_are_not_cached(tmp_path):
    plan, log = _plan(tmp_path, [1.0, 1.0])
    plan[0]["error"] = "it did not converge"
    plan[1]["raise"] = True
    with J.Runner(workers=1, progress=False, cache=tmp_path / "c") as r:
        r.map(_record, plan)
        r.map(_record, plan)
    assert _ran(log) == [0, 1, 0, 1]


def test_cache_survives_a_broken_file_and_refuses_a_bad_folder(tmp_path):
    c = J.Cache(tmp_path / "c")
    c.put("ab" * 32, dict(x=1))
    assert c.get("ab" * 32) == dict(x=1) and c.get("cd" * 32) is None
    c.path("cd" * 32).write_bytes(b"not a pickle")
    assert c.get("cd" * 32) is None
    c.path("ef" * 32).write_bytes(c.path("ab" * 32).read_bytes())  # a file under another key
    assert c.get("ef" * 32) is None
    f = tmp_path / "a_file"
    f.write_text("")
    with pytest.raises(J.JobsError, match="expected a writable folder") as info:
        J.Cache(f / "sub")
    assert str(f / "sub") in str(info.value)


# ---------------------------------------------------------------------------------------
# estimates and progress
# ---------------------------------------------------------------------------------------
def test_makespan_is_longest_first_on_the_workers():
    assert J.estimate_makespan([5, 3, 3, 1], 2) == 6
    assert J.estimate_makespan([10, 1, 1], 4) == 10
    assert J.estimate_makespan([1] * 7, 1) == 7
    assert J.estimate_makespan([], 2) == 0


def test_estimate_uses_the_rate_the_cache_measured(tmp_path):
    plan, _ = _plan(tmp_path, [2.0, 2.0, 4.0])
    with J.Runner(workers=2, progress=False, cache=tmp_path / "c") as r:
        est = r.estimate(_record, plan)
        assert (est["to_run"], est["cached"], est["basis"]) == (3, 0, "the default rate")
        assert est["seconds"] == pytest.approx(4.0 * J.DEFAULT_SECONDS_PER_COST)
        r.cache.put("00" * 32, {}, cost=10.0, seconds=5.0)  # 0.5 s per unit of cost
        r.map(_record, plan[:1])
        est = r.estimate(_record, plan)
    assert (est["to_run"], est["cached"]) == (2, 1)
    assert "last 2 jobs" in est["basis"]
    assert est["seconds"] == pytest.approx(4.0 * est["seconds_per_cost"])
    line = J.format_estimate("study", est, " (quick plan)")
    assert line.startswith("study: 3 jobs (quick plan), 1 in the cache; 2 to run on 2 workers")


def test_progress_line_counts_and_estimates(capsys, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(J.time, "monotonic", lambda: clock[0])
    bar = J.Progress(5, "study", cost_total=8.0, cached=1)
    clock[0] += 10.0
    bar.update("a done", cost=2.0)
    assert bar.eta() == pytest.approx(30.0)  # 6 of 8 left at 5 s per unit
    bar.update("b FAILED", cost=2.0, failed=True)
    err = capsys.readouterr().err
    assert "study [" in err and "2/5 (1 cached)" in err and "ETA 30 s" in err
    assert "3/5 (1 cached, 1 failed)" in err and "ETA 10 s" in err


def test_the_default_pool_imports_no_dask(tmp_path):
    code = (
        "import sys\n"
        "from flex_analysis import compare as report, jobs\n"
        "plan = [report.make_job(c, 'tuned', 0.01) for c in ('snhc', 'sclc')]\n"
        "out = jobs.run_jobs(report.run_case, plan, workers=2, progress=False)\n"
        "assert [r['error'] for r in out] == [None, None], out\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_sigterm_stops_a_plan_like_ctrl_c_and_ends_the_pool(tmp_path):
    (tmp_path / "slow_jobs.py").write_text(
        "import time\n\n\ndef nap(job):\n    time.sleep(job['s'])\n    return {}\n")
    code = (
        "import multiprocessing, sys, time\n"
        "import slow_jobs\n"
        "from flex_analysis import jobs\n"
        "t0 = time.monotonic()\n"
        "try:\n"
        "    jobs.run_jobs(slow_jobs.nap, [dict(s=60.0)] * 3, workers=2, progress=False)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', len(multiprocessing.active_children()),\n"
        "          round(time.monotonic() - t0))\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(tmp_path)))
    time.sleep(6.0)  # imports, the pool started, both workers inside a 60 s job
    p.terminate()
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    word, children, seconds = out.split()
    assert word == "interrupted" and children == "0"  # no worker left behind
    assert int(seconds) < 30  # it did not wait for the jobs
