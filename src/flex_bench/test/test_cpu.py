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


@pytest.mark.ros
def test_the_transport_floor_is_measured_typed_and_raw():
    res = bench_cpu.bench_transport_floor(n=300)
    assert set(res) == {"publish_us", "receive_us"}
    for key in res:
        assert set(res[key]) == {"typed", "raw"}
        assert all(v > 0 and math.isfinite(v) for v in res[key].values())


def test_cpu_leaf_gives_the_bench_keys_even_for_a_failed_run():
    leaf = bench_cpu.cpu_leaf({"error": "boom"})
    assert set(leaf) == {"cpu_per_period_ms", "floor_ms", "messages_per_period"}
    assert math.isnan(leaf["cpu_per_period_ms"]) and math.isnan(leaf["floor_ms"])
    ok = bench_cpu.cpu_leaf({"cpu_per_period_ms": 2.0, "floor_ms": 1.5,
                             "messages_per_period": {"publishes": 5.3, "receives": 13.0}})
    assert ok == {"cpu_per_period_ms": 2.0, "floor_ms": 1.5,
                  "messages_per_period": {"publishes": 5.3, "receives": 13.0}}
