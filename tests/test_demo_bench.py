"""The plant pulse demo against the linearised frequencies, and the bench command runs."""

import json
import subprocess
import sys

import numpy as np

from flex_plant_sim.demo import plot_pulse, pulse_response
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


def test_bench_json():
    r = subprocess.run([sys.executable, "-m", "flex_msgs_util.cli", "bench", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["plant_step_substeps_4"]["p50_us"] > 0
    # More substeps cost more: a ratio in one run, robust to machine load.
    assert res["ratios"]["substeps_8_over_4"] > 1.2
