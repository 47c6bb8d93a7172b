"""The pulse demo and the benchmark's parts (no timing is asserted: the machine is shared)."""

import math

import numpy as np

from flex_analysis.pulse import plot_pulse, pulse_response
from flex_bench import suite as bench
from flex_plant_sim.linear import natural_frequencies
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams


def test_pulse_rings_at_the_first_flexible_frequency(tmp_path):
    r = pulse_response(duration=3.0)
    tip = r["tip_deflection"][:, 0]
    t = r["t"]
    after = t > 0.5
    y = tip[after] - tip[after].mean()
    crossings = t[after][1:][np.diff(np.sign(y)) != 0]
    period = 2 * np.mean(np.diff(crossings))
    w_first = natural_frequencies(ArmModel(ArmParams()), 0.0)[2]  # after the two zeros
    assert abs(2 * np.pi / period - w_first) / w_first < 0.03
    path = plot_pulse(tmp_path, duration=0.5)
    assert path.stat().st_size > 10_000


def test_the_benchmark_tree_has_the_issues_keys_and_medians():
    runs = [{"a": {"p50": 1.0, "p99": 4.0}, "rtf": 2.0},
            {"a": {"p50": 3.0, "p99": 2.0}, "rtf": math.nan},
            {"a": {"p50": 2.0, "p99": 3.0}, "rtf": 4.0}]
    med, spread = bench._median_tree(runs)
    assert med == {"a": {"p50": 2.0, "p99": 3.0}, "rtf": 3.0}  # NaN runs left out
    assert spread["a"]["p50"] == [1.0, 3.0] and spread["rtf"] == [2.0, 4.0]
    leaf = bench._realtime_leaf({"on_time": 0.9, "within_two": 1.0, "rtf": 0.99,
                                 "overruns": 3, "outcome": "finished",
                                 "latency_ms": {"p50": 1, "p99": 2, "max": 3},
                                 "jitter_ms": {"p99": 0.1}})
    assert set(leaf) >= {"on_time", "within_two", "latency_ms", "rtf", "overruns"}
    assert set(leaf["latency_ms"]) == {"p50", "p99", "max"}


def test_the_message_floor_is_measured_between_two_processes():
    hop = bench.bench_floor(n=30)
    assert set(hop) == {"p50", "p99"} and 0 < hop["p50"] <= hop["p99"]


def test_offline_speed_and_the_solve_ivp_comparison_are_measured():
    res = bench.bench_offline(duration=0.2, ivp_periods=5)
    assert set(res) == {"rtf", "solve_ivp_ratio"}
    assert res["rtf"] > 0 and res["solve_ivp_ratio"] > 0


def test_the_chain_cpu_is_measured_for_both_chains():
    res = bench.bench_chain(duration=0.2)
    assert set(res) == {"chain_us", "python_chain_us"}
    assert res["chain_us"] > 0 and res["python_chain_us"] > 0
