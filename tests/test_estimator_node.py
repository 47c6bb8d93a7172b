"""The state_estimator node in-process: against its core, its start, its refusals, its
faults (node-level; the stack on estimates end to end is tests/test_estimates_stack.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flex_estimator.core import StateEstimator  # noqa: E402
from flex_estimator.node import StateEstimatorNode  # noqa: E402
from flex_msgs_util.msgs import stamp_to_ns  # noqa: E402
from flex_msgs_util.node import ConfigureFailed  # noqa: E402
from flex_msgs_util.qos import control_qos  # noqa: E402
from flex_msgs_util.testing import spin_until  # noqa: E402
from flex_plant_sim.interface import SensorPacker, state_vector_from_msg  # noqa: E402
from flex_plant_sim.model import ArmModel  # noqa: E402
from flex_plant_sim.sensors import SensorModel, load_sensors  # noqa: E402
from flex_plant_sim.sim import Simulator  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "src" / "flex_plant_sim" / "config"
QUANSER = CONFIG / "sensors_quanser_2dsfl.yaml"
ENCODERS = CONFIG / "sensors_encoders_only.yaml"
DT = 1e-3
PERIOD_NS = 1_000_000
T0_NS = 1_798_000_000_123_456_789  # a driver's wall-clock stamp [ns]


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def _samples(n, theta0=(0.0, 0.0)):
    """n sensor samples of the plant under torque pulses: (y, u_applied) per sample, and the
    channel names (the plant's own arm, the Quanser-like file's seeded noise)."""
    model = ArmModel()
    sim = Simulator(model)
    x0 = np.zeros(model.nx)
    x0[model.slices["theta"]] = x0[model.slices["alpha"]] = theta0
    sim.reset(x0)
    sensors = SensorModel(model, load_sensors(QUANSER))
    rng = sensors.rng()
    out, u = [], np.zeros(2)
    for k in range(n):
        out.append((sensors.measure(sim.x, u, rng), u.copy()))
        u = np.array([0.15, 0.05]) if k < n // 2 else np.array([-0.1, 0.0])
        sim.step(u, DT)
    return out, sensors.names


@pytest.fixture
def estimator_setup(ros_context, harness):
    def make(**kw):
        executor, io, add = harness
        params = {"sensors_file": str(QUANSER), "source.sensors": "io", **kw}
        node = add(StateEstimatorNode(context=ros_context, keep_history=True,
                                      parameter_overrides=_params(**params)))
        pub = io.create_publisher(JointState, "sensors", control_qos())
        out = []
        io.create_subscription(JointState, "state_estimate", out.append, control_qos())
        assert spin_until(executor, lambda: pub.get_subscription_count() >= 1
                          and io.count_publishers("state_estimate") >= 1)
        return executor, node, pub, out

    return make


def _feed(executor, pub, out, msgs):
    for msg in msgs:
        n = len(out)
        pub.publish(msg)
        assert spin_until(executor, lambda n=n: len(out) > n), "no estimate"


def test_the_node_gives_the_cores_estimate_and_answers_a_resend_from_its_cache(
        estimator_setup):
    """Lockstep: the same estimate, bit for bit, as the core fed the same samples (started
    at the encoders' posture); the channels arrive in another order than the file's (by
    name); a resent sample is answered again without a second step."""
    executor, node, pub, out = estimator_setup()
    samples, names = _samples(200)
    order = names[::-1]  # another order on the wire
    packer = SensorPacker(order)
    perm = [names.index(c) for c in order]
    msgs = [packer.pack(y[perm], u, k * PERIOD_NS) for k, (y, u) in enumerate(samples)]
    _feed(executor, pub, out, msgs)
    core = StateEstimator(ArmModel(), load_sensors(QUANSER), DT)
    core.reset(core.initial_state(samples[0][0]))
    want = np.array([core.step(y, u) for y, u in samples])
    got = np.array([state_vector_from_msg(m, 2) for m in out])
    np.testing.assert_array_equal(got, want)
    assert [stamp_to_ns(m.header.stamp) for m in out] == [k * PERIOD_NS for k in range(200)]
    # the rotors' effort is the sample's torque, as in joint_states
    rotor = [list(out[-1].name).index(f"joint{i}_rotor") for i in (1, 2)]
    np.testing.assert_array_equal(np.array(out[-1].effort)[rotor], samples[-1][1])
    steps = len(node.history)
    _feed(executor, pub, out, [msgs[-1]])  # the plant's resend
    assert len(node.history) == steps and node.counts["duplicates"] == 1
    np.testing.assert_array_equal(state_vector_from_msg(out[-1], 2), want[-1])


def test_the_node_predicts_over_the_measured_interval(estimator_setup):
    """A driver's clock: wall-clock stamps with ±30 % jitter and a lost sample; the node's
    estimate is the core's stepped over the measured intervals (the gaps' own gains)."""
    executor, node, pub, out = estimator_setup(mode="realtime", max_gap=4)
    samples, names = _samples(150, theta0=(0.3, -0.2))
    rng = np.random.default_rng(2)
    stamps = [T0_NS]
    for _ in range(len(samples) - 1):
        stamps.append(stamps[-1] + int(PERIOD_NS * (1 + rng.uniform(-0.3, 0.3))))
    keep = [k for k in range(len(samples)) if k not in (60, 61, 62)]  # 3 lost on the way
    packer = SensorPacker(names)
    _feed(executor, pub, out, [packer.pack(samples[k][0], samples[k][1], stamps[k])
                               for k in keep])
    core = StateEstimator(ArmModel(), load_sensors(QUANSER), DT, max_gap=4)
    core.reset(core.initial_state(samples[0][0]))
    want, prev = [], None
    for k in keep:
        dt = (None if prev is None or stamps[k] - prev == PERIOD_NS
              else (stamps[k] - prev) * 1e-9)
        want.append(core.step(samples[k][0], samples[k][1], dt=dt))
        prev = stamps[k]
    got = np.array([state_vector_from_msg(m, 2) for m in out])
    np.testing.assert_array_equal(got, np.array(want))
    # it started where the encoders are, not at zero
    np.testing.assert_allclose(got[0, :2], [0.3, -0.2], atol=2 * np.pi / 4096 / 50)
    assert node.counts["intervals_out_of_band"] == 1 and node.counts["starts"] == 1


def test_a_stamp_that_goes_back_starts_again_at_the_encoders(estimator_setup):
    executor, node, pub, out = estimator_setup(mode="realtime")
    samples, names = _samples(40, theta0=(0.3, -0.2))
    packer = SensorPacker(names)
    _feed(executor, pub, out, [packer.pack(y, u, T0_NS + k * PERIOD_NS)
                               for k, (y, u) in enumerate(samples)])
    later, _ = _samples(1, theta0=(0.5, 0.1))  # the driver restarted elsewhere
    _feed(executor, pub, out, [packer.pack(later[0][0], np.zeros(2), T0_NS - 10**9)])
    assert node.counts["restarts"] == 1 and node.counts["starts"] == 2
    np.testing.assert_allclose(state_vector_from_msg(out[-1], 2)[:2], [0.5, 0.1],
                               atol=2 * np.pi / 4096 / 50)


def test_a_non_finite_estimate_is_a_fault(estimator_setup):
    executor, node, pub, out = estimator_setup()
    samples, names = _samples(3)
    packer = SensorPacker(names)
    _feed(executor, pub, out, [packer.pack(y, u, k * PERIOD_NS)
                               for k, (y, u) in enumerate(samples)])
    huge = np.full(len(names), 1e308)
    with np.errstate(over="ignore", invalid="ignore"):
        pub.publish(packer.pack(huge, np.zeros(2), 3 * PERIOD_NS))
        assert spin_until(executor, lambda: bool(node.fault))
    assert "state estimate not finite at stamp 3000000 ns" in node.fault
    status = node.diagnostics_status()
    assert status.level == DiagnosticStatus.ERROR and status.message.startswith("fault: ")
    n = len(out)
    pub.publish(packer.pack(samples[0][0], np.zeros(2), 4 * PERIOD_NS))
    executor.spin_once(timeout_sec=0.2)
    assert len(out) == n  # no answer after a fault


def test_encoders_only_are_refused_unless_allowed(ros_context, harness):
    executor, io, add = harness
    with pytest.raises(ConfigureFailed, match=r"cannot see what the controllers need: "
                                              r"link 1's quasi-static deflection"):
        StateEstimatorNode(context=ros_context, parameter_overrides=_params(
            sensors_file=str(ENCODERS)))
    node = add(StateEstimatorNode(context=ros_context, parameter_overrides=_params(
        sensors_file=str(ENCODERS), allow_unobservable=True)))
    assert node.configured and node.active
    status = node.diagnostics_status()
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.WARN
    assert "link 2's quasi-static deflection" in values["observability"]
    assert values["link_loads_seen"] == "none"


@pytest.mark.parametrize("params, text", [
    ([f"sensors_file:={ENCODERS}"], "cannot see what the controllers need"),
    (["sensors_file:=/no/such.yaml"], "sensor file '/no/such.yaml': no such file"),
    ([], "sensors_file: expected a sensor YAML file"),
])
def test_the_executable_alone_refuses_in_one_line_with_exit_2(params, text):
    env = dict(os.environ, RCUTILS_COLORIZED_OUTPUT="0", ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    args = [sys.executable, "-m", "flex_estimator.node", "--ros-args"]
    for p in params:
        args += ["-p", p]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    errors = [line for line in (r.stdout + r.stderr).splitlines() if "[ERROR]" in line]
    assert len(errors) == 1 and text in errors[0], errors
    assert "Traceback" not in r.stderr


def test_the_chained_mode_subscribes_nothing_and_packs_what_a_loop_computed(ros_context):
    """chained=True: the loop steps the filter itself (the node's core or its kernel), the
    publisher side packs: the same bytes as the node's own answer."""
    from flex_estimator.kernels import estimator_step
    from flex_plant_sim.interface import StatePacker

    node = StateEstimatorNode(context=ros_context, chained=True, parameter_overrides=_params(
        sensors_file=str(QUANSER)))
    try:
        assert node.configured and not node._inputs  # no subscription
        est = node.estimator
        y, u = _samples(2)[0][1]  # the torque of the pulse
        assert u.any()
        est.reset(est.initial_state(y))
        out = np.empty(est.nz)
        estimator_step(*est.kernel_arrays(), est.z, y, u, False, out)
        x_hat = out[:est.nx]
        packed = node.pack(5 * PERIOD_NS, x_hat, u)
        assert packed == StatePacker(2, ArmModel().params.k_s).encode(x_hat, u, 5 * PERIOD_NS)
        assert node.pack(5 * PERIOD_NS, x_hat) != packed  # default torque 0 in the rotors
    finally:
        node.destroy_node()
