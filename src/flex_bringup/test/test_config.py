"""Generated files stay in sync with the node schemas; a run's parameters load in the nodes."""

from pathlib import Path

import pytest

from flex_bringup.config import interfaces_md, node_classes, run_overrides, stack_yaml

ROOT = Path(__file__).resolve().parents[3]


def test_stack_yaml_is_generated_from_the_schemas():
    shipped = (ROOT / "src" / "flex_bringup" / "config" / "stack.yaml").read_text()
    assert shipped == stack_yaml(), ("config/stack.yaml is stale: run python -m "
                                     "flex_bringup.config --stack-yaml > "
                                     "src/flex_bringup/config/stack.yaml")


def test_interfaces_doc_is_generated_from_the_schemas():
    shipped = (ROOT / "docs" / "interfaces.md").read_text()
    assert shipped == interfaces_md(), ("docs/interfaces.md is stale: run python -m "
                                        "flex_bringup.config --docs docs/interfaces.md")


def test_every_parameter_of_every_node_is_in_stack_yaml_with_its_default():
    import yaml

    data = yaml.safe_load(stack_yaml())
    for name, cls in node_classes().items():
        section = data[f"/**/{name}"]["ros__parameters"]
        for spec in cls.param_specs():
            assert spec.name in section, (name, spec.name)
            assert section[spec.name] == spec.default, (name, spec.name)


def test_run_overrides_refuse_bad_choices_with_the_option_name():
    with pytest.raises(ValueError, match="controller: expected one of 'snhc', 'sclc'"):
        run_overrides(controller="pid")
    with pytest.raises(ValueError, match="deployment"):
        run_overrides(deployment="cloud")


def test_an_external_arm_gets_the_summer_saturated_at_its_torque_limit(tmp_path):
    """No simulator checks the actuator's limit on an external arm: the summer saturates u
    at the arm's torque_max (the parameter file's; the paper's 2 N m by default)."""
    out = run_overrides("snhc", mode="realtime", plant="external", source="arm_driver")
    assert "plant" not in out and out["torque_summer"]["torque_limit"] == 2.0
    arm = tmp_path / "arm.yaml"
    arm.write_text("torque_max: 0.5\n")
    out = run_overrides("snhc", mode="realtime", params_file=str(arm), plant="external",
                        source="arm_driver")
    assert out["torque_summer"]["torque_limit"] == 0.5
    assert "torque_limit" not in run_overrides("snhc")["torque_summer"]  # the plant limits


def test_the_realtime_loop_asks_for_sched_fifo(monkeypatch):
    """Like ros2_control_node's thread (priority 50): the chained loop on the last CPU, the
    separate stack's processes on any CPU."""
    import os

    from flex_bringup.config import REALTIME_PRIORITY, realtime_defaults

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert REALTIME_PRIORITY == 50
    assert realtime_defaults("realtime", "chained") == (50, 1)
    # the separate stack: the same priority in every process, on any CPU
    assert realtime_defaults("realtime", "separate") == (50, -1)
    for mode, dep in (("lockstep", "chained"), ("realtime", "composed"),
                      ("lockstep", "separate")):
        assert realtime_defaults(mode, dep) == (0, -1), (mode, dep)
    assert realtime_defaults("realtime", "chained", 0) == (0, -1)  # off: no pinning either
    assert realtime_defaults("realtime", "chained", 20, -1) == (20, -1)
    assert realtime_defaults("realtime", "separate", 30, 0) == (30, 0)  # as asked
    # what the nodes get: the loop's priority and CPU in every node that answers it
    ov = run_overrides("snhc", "tuned", "realtime", 1.0, deployment="chained",
                       recorder="recorder", bag="/tmp/b")
    assert ov["plant"]["rt_priority"] == 50 and ov["plant"]["cpu"] == 1
    # the chained recorder lives in the loop's process: no `cpu` (it would pin them all);
    # a recorder process of its own gets the next CPU
    assert "cpu" not in ov["recorder"]
    ov = run_overrides("snhc", "tuned", "realtime", 1.0, recorder="recorder", bag="/tmp/b",
                       rt_priority=10, cpu=1)
    assert ov["recorder"]["cpu"] == 0
    # separate: the recorder takes the loop's priority, or it starves at a saturating rate
    assert ov["recorder"]["rt_priority"] == 10
    ov = run_overrides("snhc", "tuned", "realtime", 1.0, recorder="recorder", bag="/tmp/b")
    assert ov["plant"]["rt_priority"] == 50 and ov["recorder"]["rt_priority"] == 50
    assert ov["plant"]["cpu"] == -1 and "cpu" not in ov["recorder"]
    ov = run_overrides("snhc", "tuned", "realtime", 1.0, deployment="chained",
                       recorder="recorder", bag="/tmp/b")
    assert "rt_priority" not in ov["recorder"]  # in the loop's process, its threads normal
    assert "rt_priority" not in run_overrides("snhc", "tuned", "realtime", 1.0,
                                              deployment="composed")["plant"]
    assert "rt_priority" not in run_overrides("snhc", "tuned", "lockstep", 1.0)["plant"]
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert realtime_defaults("realtime", "chained") == (50, -1)  # one CPU: nothing to pin
    with pytest.raises(ValueError, match=r"rt_priority: expected 0..99"):
        realtime_defaults("realtime", "chained", 100)
    with pytest.raises(ValueError, match=r"cpu: expected a CPU number or -1"):
        realtime_defaults("realtime", "chained", 50, -3)


def test_run_options_refuse_a_bad_priority_or_cpu_with_one_line(tmp_path):
    import subprocess
    import sys

    from flex_cli.run import cpu_arg, rt_priority_arg

    assert rt_priority_arg("0") == 0 and rt_priority_arg("99") == 99 and cpu_arg("-1") == -1
    for bad in ("100", "-1", "x"):
        with pytest.raises(Exception, match="expected a SCHED_FIFO priority 0..99"):
            rt_priority_arg(bad)
    r = subprocess.run([sys.executable, "-m", "flex_cli.main", "run", "--cpu", "-2",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--cpu: expected a CPU number or -1 (any)" in r.stderr
    assert "Traceback" not in r.stderr and not any(tmp_path.iterdir())
    script = ROOT / "src/flex_bringup/scripts/run_stack.sh"
    r = subprocess.run(["bash", str(script), "--rt-priority", "120", "--out",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--rt-priority: expected 0..99 or auto" in r.stderr


@pytest.mark.ros
def test_a_runs_parameters_load_into_every_node(ros_context):
    """Every value the run script writes passes the node's own schema."""
    from rclpy.parameter import Parameter

    ov = run_overrides("snhc", "paper", "realtime", 2.0, recorder="recorder", bag="/tmp/x")
    classes = node_classes()
    for name in ("trajectory", "torque_summer"):
        node = classes[name](context=ros_context, parameter_overrides=[
            Parameter(k, value=v) for k, v in ov[name].items()])
        try:
            assert node.p("mode") == "realtime"
        finally:
            node.destroy_node()
    plant_specs = {s.name for s in classes["plant"].param_specs()} | {"use_sim_time"}
    for name in ("plant", "slow_controller", "fast_controller"):
        specs = {s.name for s in classes[name].param_specs()} | {"use_sim_time"}
        assert set(ov[name]) <= specs, (name, set(ov[name]) - specs)
    assert ov["plant"]["duration"] == 2.0 and "duration" in plant_specs


QUANSER = str(ROOT / "src" / "flex_plant_sim" / "config" / "sensors_quanser_2dsfl.yaml")


@pytest.mark.parametrize("deployment", ["separate", "composed"])
def test_a_run_on_estimates_wires_the_estimator_between_the_sensors_and_the_controllers(
        deployment):
    """The plant publishes the sensors and waits for their reader, not for readers of its
    joint_states; the estimator reads them; the three state readers take the estimate;
    the separate deployment's manager sequences the estimator too."""
    from flex_msgs_util.names import ESTIMATOR

    ov = run_overrides("snhc", deployment=deployment, sensors=QUANSER,
                       allow_unobservable=True)
    assert ov["plant"]["sensors_file"] == QUANSER and ov["plant"]["min_state_subscribers"] == 0
    est = ov[ESTIMATOR]
    assert est["sensors_file"] == QUANSER and est["allow_unobservable"] is True
    assert est["arm_params_file"] == ov["slow_controller"]["arm_params_file"]
    for node in ("trajectory", "slow_controller", "fast_controller"):
        assert ov[node]["source.joint_states"] == ESTIMATOR
    if deployment == "separate":
        assert est["autostart"] is False
        assert ESTIMATOR in ov["lifecycle_manager"]["node_names"]
    else:
        assert "autostart" not in est and "lifecycle_manager" not in ov
    plain = run_overrides("snhc", deployment=deployment)
    assert ESTIMATOR not in plain and "sensors_file" not in plain["plant"]
    assert "source.joint_states" not in plain["trajectory"]


def test_an_external_arm_on_estimates_reads_the_drivers_sensors():
    from flex_msgs_util.names import ESTIMATOR

    ov = run_overrides("snhc", mode="realtime", plant="external", source="arm_driver",
                       sensors=QUANSER)
    assert "plant" not in ov
    assert ov[ESTIMATOR]["source.sensors"] == "arm_driver"
    assert ov["slow_controller"]["source.joint_states"] == ESTIMATOR
    assert ov["lifecycle_manager"]["state_topic"] == "sensors"
    # chained: the sensors and the estimator run inside the loop's process (its nodes)
    ov = run_overrides("snhc", deployment="chained", sensors=QUANSER)
    assert ov["plant"]["sensors_file"] == ov[ESTIMATOR]["sensors_file"] == str(QUANSER)


def test_a_sensor_file_is_checked_before_the_run(tmp_path):
    from flex_bringup.config import check_sensors

    assert check_sensors(QUANSER).ok
    with pytest.raises(ValueError, match=r"cannot see what the controllers need"):
        check_sensors(QUANSER.replace("quanser_2dsfl", "encoders_only"))
    assert not check_sensors(QUANSER.replace("quanser_2dsfl", "encoders_only"),
                             allow_unobservable=True).ok
    bad = tmp_path / "no_motor.yaml"
    bad.write_text("motor_encoders: {enabled: false}\nlink_encoders: {counts: 4096}\n")
    with pytest.raises(ValueError, match=r"motor_encoders.enabled: expected true"):
        check_sensors(str(bad))
    with pytest.raises(ValueError, match=r"sample_rate: expected 500 Hz"):
        check_sensors(QUANSER, control_period=0.002)
