"""The benchmark's CPU measurements (flex_bench.cpu); no timing is asserted."""

import math
import subprocess
import sys
import time

import pytest

from flex_bench import cpu as bench_cpu


def test_the_message_pattern_counts_every_subscriber():
    pattern = bench_cpu.message_pattern({"/a": 100, "/b": 50, "/c": 7},
                                        {"/a": 3, "/b": 1}, 100)
    assert pattern["publishes"] == pytest.approx(1.57)
    assert pattern["receives"] == pytest.approx(3.5)  # /c has no subscriber
    assert pattern["per_topic"]["/a"] == [1.0, 3]
    floor = {"publish_us": {"raw": 50.0, "typed": 1e9}, "receive_us": {"raw": 100.0,
                                                                       "typed": 1e9}}
    assert bench_cpu.floor_ms(pattern, floor) == pytest.approx((1.57 * 50 + 3.5 * 100) / 1e3)
    with pytest.raises(ValueError, match="steps must be > 0"):
        bench_cpu.message_pattern({"/a": 1}, {}, 0)


def test_each_process_counts_what_its_node_publishes_and_receives():
    counts = {"/joint_states": 1000, "/reference": 1000, "/clock": 100, "/rosout": 7}
    publishers = {"/joint_states": {"plant"}, "/reference": {"trajectory"},
                  "/clock": {"plant"}, "/rosout": {"plant", "trajectory"}}
    subscribers = {"/joint_states": {"trajectory", "slow_controller", "recorder"},
                   "/reference": {"slow_controller", "recorder"}, "/clock": {"recorder"}}
    got = bench_cpu.pattern_by_process(counts, publishers, subscribers, 1000)
    assert set(got) == set(bench_cpu.PROCESSES)
    # /rosout: 7 messages in all, counted for both of its publishers (an upper bound)
    assert got["plant"] == {"publishes": pytest.approx(1.107), "receives": 0.0}
    assert got["trajectory"] == {"publishes": pytest.approx(1.007), "receives": 1.0}
    assert got["slow_controller"] == {"publishes": 0.0, "receives": 2.0}
    assert got["recorder"] == {"publishes": 0.0, "receives": pytest.approx(2.1)}
    assert got["torque_summer"] == {"publishes": 0.0, "receives": 0.0}
    # per process, the same floor arithmetic as the whole stack's; together they give the
    # stack's receives, and its publishes once each topic has a single publisher
    whole = bench_cpu.message_pattern(counts, {t: len(v) for t, v in subscribers.items()},
                                      1000)
    assert sum(p["receives"] for p in got.values()) == pytest.approx(whole["receives"])
    with pytest.raises(ValueError, match="steps must be > 0"):
        bench_cpu.pattern_by_process(counts, publishers, subscribers, 0)


def test_proc_cpu_reads_what_the_process_itself_counts():
    import os

    before_own = time.process_time()
    before = bench_cpu.proc_cpu_s(os.getpid())
    end = time.process_time() + 0.3
    while time.process_time() < end:
        pass
    used = bench_cpu.proc_cpu_s(os.getpid()) - before
    assert used == pytest.approx(time.process_time() - before_own, abs=0.03)
    assert bench_cpu.proc_cpu_s(2**22 + 12345) is None  # no such process


_BURNER = r"""
import os, sys, time
print("up", flush=True)
sys.stdin.readline()  # the run 'starts' once the test wrote the log line
t0 = os.times()
end = time.process_time() + 0.4
while time.process_time() < end:
    pass
t1 = os.times()
print(t1.user + t1.system - t0.user - t0.system, flush=True)
"""


def test_process_cpu_covers_the_run_from_its_start_to_the_plants_exit(tmp_path):
    """A fake run: the 'plant' burns 0.4 s of CPU after its 'started' line and exits; the
    sampler's figure is what the process itself measured over that time."""
    logs = tmp_path / "logs"
    logs.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", _BURNER], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "up"
        (tmp_path / "pids.txt").write_text(f"1 process-group\n{proc.pid} plant\n")
        cpu = bench_cpu.ProcessCpu(tmp_path).start()
        time.sleep(0.2)
        assert cpu.first == {}  # not started yet: nothing sampled
        (logs / "plant.log").write_text("[INFO] [1.0] [plant]: started (realtime)\n")
        time.sleep(0.2)
        proc.stdin.write("go\n")
        proc.stdin.flush()
        own = float(proc.stdout.readline())
        proc.wait(timeout=10)
        cpu._thread.join(timeout=5)
        cpu.stop()
    finally:
        if proc.poll() is None:
            proc.kill()
    got = cpu.cpu_s()["plant"]
    assert got == pytest.approx(own, abs=0.05)  # clock ticks of 10 ms, one sample late
    assert cpu.window_s > 0.4


def test_in_real_time_the_window_starts_with_the_first_answer(tmp_path):
    """The 'started' line alone does not start a real-time window: the plant resends state
    0 until the first answer, and that start-up is left out (as the plant's rtf does)."""
    logs = tmp_path / "logs"
    logs.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", _BURNER], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "up"
        (tmp_path / "pids.txt").write_text(f"1 process-group\n{proc.pid} plant\n")
        cpu = bench_cpu.ProcessCpu(tmp_path, marker=bench_cpu.REALTIME_START).start()
        (logs / "plant.log").write_text("[INFO] [1.0] [plant]: started (realtime): "
                                        "publishing state 0\n")
        time.sleep(0.3)
        assert cpu.first == {}  # started, but no answer yet: no window
        with open(logs / "plant.log", "a") as fh:
            fh.write("[INFO] [1.5] [plant]: first answer to state 0 after 0.500 s: the "
                     "real-time clock starts\n")
        time.sleep(0.2)
        assert "plant" in cpu.first
        proc.stdin.write("go\n")
        proc.stdin.flush()
        own = float(proc.stdout.readline())
        proc.wait(timeout=10)
        cpu._thread.join(timeout=5)
        cpu.stop()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert cpu.cpu_s()["plant"] == pytest.approx(own, abs=0.05)


@pytest.mark.ros
def test_the_transport_floor_is_measured_typed_and_raw():
    res = bench_cpu.bench_transport_floor(n=300)
    assert set(res) == {"publish_us", "receive_us"}
    for key in res:
        assert set(res[key]) == {"typed", "raw"}
        assert all(v > 0 and math.isfinite(v) for v in res[key].values())


LEAF_KEYS = {"cpu_per_period_ms", "floor_ms", "floor_at_rate_ms", "messages_per_period",
             "steps_per_s", "cpu_per_period_ms_by_process", "cpu_ms_per_s_by_process",
             "floor_at_rate_ms_by_process"}


def test_cpu_leaf_gives_the_bench_keys_even_for_a_failed_run():
    leaf = bench_cpu.cpu_leaf({"error": "boom"})
    assert set(leaf) == LEAF_KEYS
    assert math.isnan(leaf["cpu_per_period_ms"]) and math.isnan(leaf["floor_ms"])
    for key in ("cpu_per_period_ms_by_process", "cpu_ms_per_s_by_process",
                "floor_at_rate_ms_by_process"):
        assert set(leaf[key]) == set(bench_cpu.PROCESSES)  # every process, NaN
        assert all(math.isnan(v) for v in leaf[key].values())
    ok = bench_cpu.cpu_leaf({"cpu_per_period_ms": 2.0, "floor_ms": 1.5,
                             "messages_per_period": {"publishes": 5.3, "receives": 13.0},
                             "cpu_ms_per_s_by_process": {"plant": 200.0}})
    assert ok["cpu_per_period_ms"] == 2.0 and ok["floor_ms"] == 1.5
    assert ok["messages_per_period"] == {"publishes": 5.3, "receives": 13.0}
    assert ok["cpu_ms_per_s_by_process"]["plant"] == 200.0
    assert math.isnan(ok["cpu_ms_per_s_by_process"]["recorder"])  # not in the run


# A made-up stack: per process, a part per period [ms] and a constant [ms per wall s].
_TRUE = {"plant": (0.09, 210.0), "trajectory": (0.13, 62.0), "recorder": (0.0, 5.0)}


def _run(steps_per_s, noise=0.0):
    """The leaf of a run at ``steps_per_s`` of the made-up stack (``noise`` ms/s added)."""
    return bench_cpu.cpu_leaf({"steps_per_s": steps_per_s, "cpu_ms_per_s_by_process": {
        n: a * steps_per_s + c + noise for n, (a, c) in _TRUE.items()}})


def test_the_fit_recovers_the_part_per_period_and_the_constant_of_each_process():
    fit = bench_cpu.fit_cpu([_run(250.0), _run(498.0)])  # a lagging run: its real rate
    for name, (a, c) in _TRUE.items():
        assert fit[name]["per_period_ms"] == pytest.approx(a, abs=1e-9)
        assert fit[name]["constant_ms_per_s"] == pytest.approx(c, abs=1e-6)
    # the processes of PROCESSES that ran nowhere have no fit
    assert math.isnan(fit["fast_controller"]["per_period_ms"])
    # runs scattered symmetrically about the line at each rate: least squares gives it back
    fit = bench_cpu.fit_cpu([_run(250.0, 7.0), _run(250.0, -7.0), _run(1000.0, 3.0),
                             _run(1000.0, -3.0), _run(500.0)])
    assert fit["trajectory"]["per_period_ms"] == pytest.approx(0.13, abs=1e-9)
    assert fit["trajectory"]["constant_ms_per_s"] == pytest.approx(62.0, abs=1e-6)
    # the total: the processes' sums (only when every process of the stack was measured)
    both = [_run(250.0), _run(500.0)]
    for leaf in both:
        leaf["cpu_ms_per_s_by_process"] = {n: leaf["cpu_ms_per_s_by_process"][n]
                                           for n in _TRUE}
    fit = bench_cpu.fit_cpu(both)
    assert fit["total"]["per_period_ms"] == pytest.approx(0.22, abs=1e-9)
    assert fit["total"]["constant_ms_per_s"] == pytest.approx(277.0, abs=1e-6)


def test_the_fit_needs_two_rates_and_skips_failed_runs():
    failed = bench_cpu.cpu_leaf({"error": "boom"})
    fit = bench_cpu.fit_cpu([_run(250.0), _run(250.0, 1.0), failed])
    assert all(math.isnan(v) for e in fit.values() for v in e.values())
    fit = bench_cpu.fit_cpu([_run(250.0), failed, _run(500.0)])
    assert fit["plant"]["constant_ms_per_s"] == pytest.approx(210.0, abs=1e-6)


def test_the_bench_reports_the_fit_of_every_pair_of_adjacent_rates():
    from flex_bench.suite import separate_cpu_fit

    runs = {250: [_run(250.0, 2.0), _run(250.0, -2.0)], 500: [_run(500.0), _run(500.0)],
            1000: [_run(990.0), _run(990.0)]}
    fit, spread = separate_cpu_fit(runs)
    assert set(fit["separate"]) == {"250_500", "500_1000"}
    for key in ("250_500", "500_1000"):
        assert set(fit["separate"][key]) == {*bench_cpu.PROCESSES, "total"}
        entry = fit["separate"][key]["trajectory"]
        assert entry["per_period_ms"] == pytest.approx(0.13, abs=1e-9)
        assert entry["constant_ms_per_s"] == pytest.approx(62.0, abs=1e-6)
    # one fit per round: through (250, y + 2 or y - 2) and (500, y), the constant is 62 +- 4
    lo, hi = spread["separate"]["250_500"]["trajectory"]["constant_ms_per_s"]
    assert lo == pytest.approx(58.0) and hi == pytest.approx(66.0)


def test_the_bench_table_shows_the_cpu_of_each_process_and_its_fit():
    from flex_bench.suite import _median_tree, format_results, separate_cpu_fit

    def realtime(leaf):
        nan = math.nan
        return {"on_time": 1.0, "within_two": 1.0, "latency_ms": {"p50": 1, "p99": 2, "max": 3},
                "rtf": 1.0, "overruns": 0, "bag_complete": 1.0, **leaf,
                "floor_ms": 1.0, "cpu_per_period_ms": 2.0, "floor_at_rate_ms": nan}

    runs = {250: [realtime(_run(250.0))], 500: [realtime(_run(500.0))]}
    res = {"machine": {"cores": 2, "cpu": "x", "load_1_5_15": [1, 1, 1], "date": "d"},
           "runs": 1, "floor": {"one_hop_ms": {"p50": 0.2, "p99": 0.3}},
           "offline": {"rtf": 40.0, "solve_ivp_ratio": 200.0}, "chain_us": 15.0,
           "python_chain_us": 80.0, "lockstep": {},
           "realtime": {"separate": {str(r): _median_tree(v)[0] for r, v in runs.items()}}}
    res["cpu_fit"], fit_spread = separate_cpu_fit(runs)
    res["spread"] = {"floor": {"one_hop_ms": {"p50": [0.2, 0.2]}},
                     "offline": {"rtf": [40, 40], "solve_ivp_ratio": [200, 200]},
                     "chain_us": [15, 15], "lockstep": {}, "cpu_fit": fit_spread}
    text = format_results(res)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()
            if line.startswith("| ")}
    for name in (*bench_cpu.PROCESSES, "total"):
        assert name in rows
    # trajectory at 250 Hz: 0.13 * 250 + 62 = 94.5 ms/s; its fit 0.13 ms / 62 ms/s
    assert "| 94 (" in rows["trajectory"] or "| 95 (" in rows["trajectory"]
    assert "0.130 / 62" in rows["trajectory"]
