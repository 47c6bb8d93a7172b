"""The hardware path end to end: the stack on an arm it does not simulate.

A minimal driver written here (its own rigid-joint model, not our plant: a fixed inertia
matrix, viscous friction, no flexibility) publishes ``sensor_msgs/JointState`` as a real
arm's driver does: stamped with its ROS clock (wall time since the epoch), from its own
500 Hz timer, its joints in its own order, starting at rest at θ = [0.3, −0.2] rad, and
applies the newest ``torque_cmd``. ``flexarm run --plant external --source arm_driver``
then runs the paper motion from the measured posture, deactivates at the end (zero
torque) and summarises the bag. With ``sensors`` it also publishes what a real arm
measures (docs/SENSORS.md: motor encoders of 4096 counts before gears of 100:1 and 50:1,
base strain gauges, which read only noise on its rigid links) and ``--sensors FILE`` runs
the stack on its estimates.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
FLEXARM = [str(ROOT / ".venv" / "bin" / "flexarm")]
CONFIG = ROOT / "src" / "flex_plant_sim" / "config"

DRIVER = textwrap.dedent('''
    """A minimal arm driver: rigid joints, wall-clock stamps, its own joint order."""
    import sys, time
    import numpy as np
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import JointState

    theta0 = [float(v) for v in sys.argv[1].split(",")]
    rate = float(sys.argv[2])
    sensed = len(sys.argv) > 3 and sys.argv[3] == "sensors"
    STEP = 2 * np.pi / (4096 * np.array([100.0, 50.0]))  # its motor encoders [rad]
    GAUGE = np.array([1.2071e-6, 5.410e-7])  # its gauges' noise [strain]
    SENSORS = ["link2_strain", "joint2_motor_encoder", "link1_strain",
               "joint1_motor_encoder"]  # its own order
    noise = np.random.default_rng(4)
    M = np.array([[0.19, 0.076], [0.076, 0.058]])  # its own rigid arm [kg m^2]
    B = 0.01  # viscous friction [N m s/rad]
    NAMES = ["joint2", "link2_mode2", "joint1_rotor", "link1_mode1", "joint1",
             "joint2_rotor", "link2_mode1", "link1_mode2"]  # its own order

    rclpy.init()
    node = Node("arm_driver")
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
    pub = node.create_publisher(JointState, "joint_states", qos)
    sensor_pub = node.create_publisher(JointState, "sensors", qos) if sensed else None
    theta, omega, u = np.array(theta0), np.zeros(2), np.zeros(2)
    state = {"last": None, "cmd_t": 0.0, "n": 0}

    def on_cmd(msg):
        names = list(msg.name)
        u[:] = [msg.effort[names.index("joint1")], msg.effort[names.index("joint2")]]
        state["cmd_t"] = time.monotonic()

    node.create_subscription(JointState, "torque_cmd", on_cmd, qos)

    def tick():
        now = time.monotonic()
        if state["last"] is not None:
            dt = now - state["last"]
            torque = u if now - state["cmd_t"] < 0.2 else np.zeros(2)  # its own watchdog
            omega[:] = omega + dt * np.linalg.solve(M, torque - B * omega)
            theta[:] = theta + dt * omega
        state["last"] = now
        value = {"joint1": (theta[0], omega[0]), "joint2": (theta[1], omega[1]),
                 "joint1_rotor": (theta[0], omega[0]), "joint2_rotor": (theta[1], omega[1])}
        msg = JointState()
        msg.header.stamp = node.get_clock().now().to_msg()  # the wall clock, as drivers do
        msg.name = NAMES
        msg.position = [float(value.get(n, (0.0, 0.0))[0]) for n in NAMES]
        msg.velocity = [float(value.get(n, (0.0, 0.0))[1]) for n in NAMES]
        msg.effort = [float(u[0]) if n == "joint1_rotor" else float(u[1])
                      if n == "joint2_rotor" else 0.0 for n in NAMES]
        if sensor_pub is not None:  # what it measures, stamped like the state
            enc = STEP * np.round(theta / STEP)
            strain = GAUGE * noise.standard_normal(2)
            reading = {"joint1_motor_encoder": (enc[0], u[0]),
                       "joint2_motor_encoder": (enc[1], u[1]),
                       "link1_strain": (strain[0], 0.0), "link2_strain": (strain[1], 0.0)}
            s = JointState()
            s.header.stamp = msg.header.stamp
            s.name = SENSORS
            s.position = [float(reading[n][0]) for n in SENSORS]
            s.effort = [float(reading[n][1]) for n in SENSORS]
            sensor_pub.publish(s)
        pub.publish(msg)

    node.create_timer(1.0 / rate, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
''')


def _env(domain):
    """The test's domain, whose lock the test holds (the run takes it as checked)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), RCUTILS_COLORIZED_OUTPUT="0",
               FLEXARM_DOMAIN_CHECKED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


@pytest.fixture
def domain():
    """A free domain of this worker's pool, locked for the test."""
    from flex_bringup.domain import choose_domain, release_domain

    dom = choose_domain()
    try:
        yield dom
    finally:
        release_domain(dom)


def _driver(tmp_path, domain, theta0=(0.3, -0.2), rate=500.0, sensors=False):
    script = tmp_path / "arm_driver.py"
    script.write_text(DRIVER)
    log = open(tmp_path / "driver.log", "w")  # noqa: SIM115 - closed by the caller's kill
    return subprocess.Popen([sys.executable, str(script), ",".join(map(str, theta0)),
                             str(rate), *(["sensors"] if sensors else [])], env=_env(domain),
                            stdout=log, stderr=subprocess.STDOUT)


def _run_external(run_dir, domain, source, *extra):
    """``flexarm run --plant external --source SOURCE`` at 500 Hz for 2 s (``extra``
    options too); asserts exit 0 and a finished run, returns the summary."""
    r = subprocess.run([*FLEXARM, "run", "--plant", "external", "--source", source, *extra,
                        "--rate", "500", "--duration", "2", "--run-dir", str(run_dir),
                        "--quiet", "--json"], env=_env(domain), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    summary = json.loads(r.stdout)
    assert summary["outcome"] == "finished", summary["cause"]
    return summary


def _stop(proc):
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def test_an_external_driver_is_controlled_from_where_its_arm_is(tmp_path, domain):
    """Wall-clock stamps, 500 Hz of its own, its own joint order, at rest at [0.3, -0.2]:
    the first reference is the measured posture, the motion is tracked, the run ends with
    zero torque and a summary."""
    from flex_analysis.recording import bag_to_samples
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import stamp_to_ns, unpack_by_name

    driver = _driver(tmp_path, domain)
    try:
        run_dir = tmp_path / "run"
        summary = _run_external(run_dir, domain, "arm_driver")
        assert summary["config"]["plant"] == "external"
        s = bag_to_samples(run_dir / "bag")
        # the first reference is the measured posture, exactly (no step, ever)
        np.testing.assert_allclose(s.theta_d[0], s.x[0, :2], rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.x[0, :2], [0.3, -0.2], atol=2e-3)  # at rest there
        assert s.t[0] == 0.0 and 1.99 <= s.t[-1] <= 2.5  # motion time from its start (a gap)
        stamps = np.asarray(s.stamps_ns)
        assert stamps[0] > 1e18  # wall-clock stamps (ns since the epoch)
        # the motion is followed: the reference left the start, the arm went with it (a
        # loaded machine answers fewer states: rows without a reference are NaN)
        answered = np.isfinite(s.theta_d[:, 0])
        assert answered.sum() >= 100, answered.sum()
        moved = abs(s.theta_d[answered][-1] - s.theta_d[0])
        assert moved.max() > 0.05
        e = (s.theta_d - s.x[:, :2])[answered]
        assert np.sqrt(np.mean(e**2, axis=0)).max() < 0.1 * moved.max() + 5e-3
        # the last command is the summer's zero torque (deactivation), stamped like the
        # newest state it had answered
        reader = BagReader(run_dir / "bag")
        cmds = [m for _, m, _ in reader.decoded_messages(["/torque_cmd"])]
        assert len(cmds) > 10
        last = cmds[-1]
        assert list(unpack_by_name(last, ["joint1", "joint2"], "effort")) == [0.0, 0.0]
        assert stamp_to_ns(last.header.stamp) >= max(stamp_to_ns(m.header.stamp)
                                                     for m in cmds[:-1])
    finally:
        _stop(driver)


def test_the_simulator_as_a_driver_is_an_external_arm(tmp_path, domain):
    """Our plant in driver style (``stamps: clock``, node name ``plant``, started alone)
    driven by ``--plant external --source plant``: the stack waits for its states, the
    plant waits for the stack's graph, the run finishes with the manager's account (the
    driver's own diagnostics, still 'running', are not the run's outcome) and tracks."""
    log = open(tmp_path / "plant.log", "w")  # noqa: SIM115 - closed with the process
    plant = subprocess.Popen([str(Path(sys.executable).parent / "plant"), "--ros-args",
                              "-p", "mode:=realtime", "-p", "stamps:=clock",
                              "-p", "control_period:=0.002", "-p", "duration:=120.0"],
                             env=_env(domain), stdout=log, stderr=subprocess.STDOUT)
    try:
        summary = _run_external(tmp_path / "run", domain, "plant")
        # (after the 2 s the stack sends zero torque mid-motion: the simulated arm coasts
        # on and may reach its joint limit later, which is the driver's own business)
        m = summary["metrics"]
        assert max(m["e1_rms_rad"], m["e2_rms_rad"]) < 0.02, m
    finally:
        _stop(plant)
        log.close()


#: The driver's sensors as a sensor file: the Quanser-like one without its 1 kHz rate (the
#: driver runs at 500 Hz).
DRIVER_SENSORS = """\
sensors:
  seed: 1
  motor_encoders: {counts: 4096, gear: [100.0, 50.0]}
  strain_gauges: {half_thickness: 7.673e-4, noise_fraction: 0.01,
                  reference_strain: [1.2071e-4, 5.410e-5]}
"""


def test_an_external_driver_is_controlled_on_its_sensors(tmp_path, domain):
    """--plant external --sensors FILE: the estimator reads the driver's sensors (its
    source is the driver), the controllers read the estimate, the motion starts at the
    estimated posture and is tracked (the driver's rigid links: q = 0, so only that the
    chain runs and tracks is checked)."""
    sensor_file = tmp_path / "driver_sensors.yaml"
    sensor_file.write_text(DRIVER_SENSORS)
    driver = _driver(tmp_path, domain, sensors=True)
    try:
        run_dir = tmp_path / "run"
        summary = _run_external(run_dir, domain, "arm_driver", "--sensors", str(sensor_file))
        assert summary["config"]["sensors"] == str(sensor_file)
        params = (run_dir / "params.yaml").read_text()
        assert "source.sensors: 'arm_driver'" in params
        assert params.count("source.joint_states: 'state_estimator'") == 3
        from flex_analysis.recording import bag_to_samples

        s = bag_to_samples(run_dir / "bag")
        answered = np.isfinite(s.theta_d[:, 0])
        assert answered.sum() >= 100, answered.sum()
        assert np.isfinite(s.x_hat[answered]).all()
        # the motion starts at the estimated posture: the driver's, to its encoders' step
        np.testing.assert_array_equal(s.theta_d[0], s.x_hat[0, :2])
        np.testing.assert_allclose(s.x_hat[0, :2], [0.3, -0.2], atol=2e-3)
        moved = abs(s.theta_d[answered][-1] - s.theta_d[0])
        assert moved.max() > 0.05
        e = (s.theta_d - s.x[:, :2])[answered]  # on the driver's own (true) angles
        assert np.sqrt(np.mean(e**2, axis=0)).max() < 0.1 * moved.max() + 5e-3
        assert summary["estimate"]["observability"] == "ok"
    finally:
        _stop(driver)


def test_no_driver_exits_4_naming_it(tmp_path, domain):
    t0 = time.monotonic()
    r = subprocess.run([*FLEXARM, "run", "--plant", "external", "--source", "arm_driver",
                        "--wait", "3", "--duration", "1", "--run-dir", str(tmp_path / "run"),
                        "--quiet"], env=_env(domain), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 4, (r.returncode, r.stderr[-2000:])
    assert "no joint_states from arm_driver within 3 s" in r.stderr
    assert time.monotonic() - t0 < 240


@pytest.mark.parametrize("args, text", [
    (["--plant", "external"], "expected --source NODE"),
    (["--plant", "external", "--source", "x", "--mode", "lockstep"], "expected --mode realtime"),
    (["--plant", "external", "--source", "x", "--deployment", "chained"],
     "expected --deployment separate"),
    (["--source", "x"], "only with --plant external"),
    (["--stamps", "clock"], "expected --mode realtime"),
    (["--theta0", "0.3"], "expected two link angles"),
    (["--jitter", "2"], "expected a fraction in [0, 0.9]"),
    (["--allow-unobservable"], "only with --sensors FILE"),
    (["--sensors", "/no/such.yaml"], "sensor file '/no/such.yaml': no such file"),
    (["--sensors", str(CONFIG / "sensors_encoders_only.yaml")],
     "cannot see what the controllers need"),
    (["--sensors", str(CONFIG / "sensors_quanser_2dsfl.yaml"), "--rate", "500"],
     "sample_rate: expected 500 Hz"),
])
def test_bad_hardware_options_are_one_line(tmp_path, args, text):
    r = subprocess.run([*FLEXARM, "run", *args, "--run-dir", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and text in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
