"""The stack on estimates end to end (``flexarm run --sensors FILE``): the plant publishes
what a real arm measures, the state estimator turns it into the state the trajectory and
the controllers read, the metrics stay on the true state.

Targets of issue 22 checked here (SNHC, ``residual`` gains, the Quanser-like sensor file,
lockstep, 2 s): RMS tracking error within 1.3x of the run on the true state (the offline
loop, which lockstep equals bit for bit: tests/test_stack_e2e.py) and the estimate error of
q within 10 % of q's RMS. The estimator's design (matrix exponentials, Riccati equations)
rounds differently with another BLAS thread count at 1e-16 (its gains at 1e-10 relative):
the nodes run single-threaded (the run script sets OPENBLAS_NUM_THREADS=1), this process
may not, so the core is compared with the recorded estimate to 1e-7 (measured: 8e-10), two
run-script runs with each other bit for bit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from flex_analysis.compare import metrics  # noqa: E402
from flex_analysis.recording import bag_to_samples  # noqa: E402
from flex_chain.closed_loop import build_stack, run_offline  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
QUANSER = ROOT / "src" / "flex_plant_sim" / "config" / "sensors_quanser_2dsfl.yaml"
FLEXARM = [sys.executable, "-m", "flex_cli.main"]
DURATION = 2.0


def _env():
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # the run picks a free domain
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _run(run_dir, *args):
    r = subprocess.run([*FLEXARM, "run", "--sensors", str(QUANSER), "--duration",
                        str(DURATION), "--run-dir", str(run_dir), "--quiet", "--json", *args],
                       env=_env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("estimates") / "run"
    return _run(run_dir), run_dir


@pytest.fixture(scope="module")
def true_state():
    """The run on the true state (the offline loop = lockstep, bit for bit)."""
    return metrics(run_offline(build_stack("snhc", "residual"), DURATION), manifold=False)


def _read(bag, topic):
    """{stamp: message} of a topic (the first of each stamp)."""
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import stamp_to_ns

    out = {}
    for _, msg, _ in BagReader(bag).decoded_messages([topic]):
        out.setdefault(stamp_to_ns(msg.header.stamp), msg)
    return out


def test_lockstep_on_estimates_meets_the_targets(lockstep, true_state):
    summary, _ = lockstep
    assert summary["outcome"] == "finished", summary["cause"]
    assert summary["config"]["sensors"] == str(QUANSER)
    m, est = summary["metrics"], summary["estimate"]
    for i in (1, 2):
        ratio = m[f"e{i}_rms_rad"] / true_state[f"e{i}_rms_rad"]
        assert ratio <= 1.3, (i, ratio)
    assert est["q_rms_error_ratio"] <= 0.10, est
    assert est["rows"] == summary["samples"] == 2001
    assert est["observability"] == "ok" and est["residual_rms"] < 3.0


def test_the_controllers_read_the_estimate(lockstep, true_state):
    """Not the true state: the commands differ from the run on the true state, and the
    motion starts at the first estimate's link angles (the trajectory holds the posture it
    reads)."""
    _, run_dir = lockstep
    s = bag_to_samples(run_dir / "bag")
    assert s.estimated and np.isfinite(s.x_hat).all()
    np.testing.assert_array_equal(s.theta_d[0], s.x_hat[0, :2])
    assert not np.array_equal(s.theta_d[0], s.x[0, :2])  # the true start is exactly 0
    offline = run_offline(build_stack("snhc", "residual"), DURATION)
    assert np.abs(s.u - offline.u).max() > 1e-6


def test_the_plant_publishes_what_the_sensor_model_gives(lockstep):
    """Every state's sample is SensorModel.measure of the recorded true state with the
    applied torque, the file's seeded noise drawn once per state in order; the torque
    rides in the motor encoders' effort."""
    from flex_plant_sim.interface import TORQUE_CHANNELS, state_vector_from_msg
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.sensors import SensorModel, load_sensors

    _, run_dir = lockstep
    states, sensors = _read(run_dir / "bag", "/joint_states"), _read(run_dir / "bag",
                                                                      "/sensors")
    assert sorted(sensors) == sorted(states) and len(states) == 2001
    model = SensorModel(ArmModel(), load_sensors(QUANSER))
    rng = model.rng()
    rotors = ["joint1_rotor", "joint2_rotor"]
    for stamp in sorted(states):
        js, msg = states[stamp], sensors[stamp]
        x = state_vector_from_msg(js, 2)
        u = [js.effort[list(js.name).index(r)] for r in rotors]
        assert list(msg.name) == model.names
        np.testing.assert_array_equal(msg.position, model.measure(x, np.array(u), rng))
        effort = dict(zip(msg.name, msg.effort, strict=True))
        assert [effort[c] for c in TORQUE_CHANNELS] == u
        assert all(v == 0.0 for c, v in effort.items() if c not in TORQUE_CHANNELS)


def test_the_recorded_estimate_is_the_cores(lockstep):
    """The estimator node's output is StateEstimator fed the recorded samples (started at
    the encoders' posture): to 1e-7 of each coordinate's range (the BLAS threads, module
    docstring: measured 8e-10; a wrong channel, torque, interval or start is off by 1e-3 to
    1)."""
    from flex_estimator.core import StateEstimator
    from flex_plant_sim.interface import state_vector_from_msg
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.sensors import load_sensors

    _, run_dir = lockstep
    sensors, estimates = (_read(run_dir / "bag", t) for t in ("/sensors", "/state_estimate"))
    assert sorted(estimates) == sorted(sensors)
    core = StateEstimator(ArmModel(), load_sensors(QUANSER), 1e-3)
    names = core.sensors.names
    got, want = [], []
    for k, stamp in enumerate(sorted(sensors)):
        msg = sensors[stamp]
        pos = dict(zip(msg.name, msg.position, strict=True))
        eff = dict(zip(msg.name, msg.effort, strict=True))
        y = np.array([pos[n] for n in names])
        u = np.array([eff["joint1_motor_encoder"], eff["joint2_motor_encoder"]])
        if k == 0:
            core.reset(core.initial_state(y))
        want.append(core.step(y, u))
        got.append(state_vector_from_msg(estimates[stamp], 2))
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(0) + 1e-12  # each coordinate's range over the run
    assert (np.abs(got - want) / scale).max() < 1e-7


def test_the_composed_deployment_gives_the_same_run(lockstep, tmp_path):
    """Composed (one process, the estimator built by stack.build_nodes, the state readers
    remapped per node) and separate give the same run, bit for bit."""
    _, run_dir = lockstep
    _run(tmp_path / "composed", "--deployment", "composed")
    a, b = bag_to_samples(run_dir / "bag"), bag_to_samples(tmp_path / "composed" / "bag")
    for key in ("x", "x_hat", "theta_d", "u_bar", "u_f", "u"):
        np.testing.assert_array_equal(getattr(b, key), getattr(a, key), err_msg=key)


def test_realtime_on_estimates(tmp_path, true_state):
    """Realtime, separate: every node its own process on a steady timer. A loaded machine
    answers late and loses samples (the estimator predicts over the gaps): the run still
    finishes, the estimate holds its target, the tracking stays near the true state's."""
    summary = _run(tmp_path / "rt", "--mode", "realtime")
    assert summary["outcome"] == "finished", summary["cause"]
    assert summary["estimate"]["q_rms_error_ratio"] <= 0.10, summary["estimate"]
    for i in (1, 2):
        assert summary["metrics"][f"e{i}_rms_rad"] <= 1.5 * true_state[f"e{i}_rms_rad"]


def test_the_chained_deployment_runs_the_estimator_inside_its_loop(lockstep, tmp_path,
                                                                    true_state):
    """Chained (one process, the compiled loop): the sensors' reading and the estimator's
    step happen in the kernel, the bag still carries ``sensors`` and ``state_estimate`` for
    every state. The recorded readings are the sensor model's of the recorded states (the
    file's noise row by row), the run is the compiled offline loop's on estimates (the same
    kernels: equal up to the BLAS rounding of the estimator's design, module docstring),
    and the targets hold."""
    from flex_chain.estimation import Estimation
    from flex_plant_sim.interface import state_vector_from_msg
    from flex_plant_sim.model import ArmModel

    summary = _run(tmp_path / "chained", "--deployment", "chained")
    assert summary["outcome"] == "finished", summary["cause"]
    assert summary["estimate"]["q_rms_error_ratio"] <= 0.10, summary["estimate"]
    # the estimator's residual diagnostics, from the kernel's estimates (about 1 when the
    # filter fits the sensors; null before the tap kept them)
    est = summary["estimate"]
    assert est["observability"] == "ok" and 0.1 < est["residual_rms"] < 3.0, est
    assert est["residual_max"] >= est["residual_rms"], est
    for i in (1, 2):
        assert summary["metrics"][f"e{i}_rms_rad"] <= 1.3 * true_state[f"e{i}_rms_rad"]
    bag = tmp_path / "chained" / "bag"
    states, sensors = _read(bag, "/joint_states"), _read(bag, "/sensors")
    estimates = _read(bag, "/state_estimate")
    assert sorted(sensors) == sorted(states) == sorted(estimates) and len(states) == 2001
    est = Estimation(ArmModel(), ArmModel(), QUANSER, 1e-3)
    est.start(len(states))
    for k, stamp in enumerate(sorted(states)):
        js = states[stamp]
        x = state_vector_from_msg(js, 2)
        u = np.array([js.effort[list(js.name).index(r)]
                      for r in ("joint1_rotor", "joint2_rotor")])
        np.testing.assert_array_equal(sensors[stamp].position, est.read(x, k, u),
                                      err_msg=f"state {k}")
    got = bag_to_samples(bag)
    # the separate deployment (this module's lockstep run): the same run, bit for bit
    separate = bag_to_samples(lockstep[1] / "bag")
    for key in ("x", "x_hat", "theta_d", "u_bar", "u_f", "u"):
        np.testing.assert_array_equal(getattr(got, key), getattr(separate, key), err_msg=key)
    # the offline loop on estimates (its motion from the first estimate's posture too)
    want = run_offline(build_stack("snhc", "residual", sensors=QUANSER), DURATION)
    for key in ("x", "x_hat", "theta_d", "u"):
        a, b = getattr(got, key), getattr(want, key)
        scale = np.abs(b).max(0) + 1e-12
        assert (np.abs(a - b) / scale).max() < 1e-7, key


def test_chained_realtime_on_estimates_records_every_state(tmp_path):
    """Chained, real time: the loop ends on a state it never answers; its sensors reading
    still goes out (from the same noise row), so every state in the bag has one and the
    run ends with exit 0 (a NaN reading there stopped the publisher side)."""
    summary = _run(tmp_path / "rt", "--deployment", "chained", "--mode", "realtime")
    assert summary["outcome"] == "finished", summary["cause"]
    bag = tmp_path / "rt" / "bag"
    states, sensors = _read(bag, "/joint_states"), _read(bag, "/sensors")
    assert sorted(sensors) == sorted(states) and len(states) == summary["samples"]
    assert all(np.isfinite(m.position).all() for m in sensors.values())
    assert summary["estimate"]["q_rms_error_ratio"] <= 0.10, summary["estimate"]
