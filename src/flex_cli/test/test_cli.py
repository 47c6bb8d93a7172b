"""Parameter files and the ``flexarm`` command line: help, output and clean errors.

Every bad input gives ONE line on stderr naming the bad value and what is expected, exit
code 2, and no traceback (subprocesses, as a user runs them).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flex_plant_sim.params import ArmParams, ParamError, load_params

REPO = Path(__file__).resolve().parents[3]
SHIPPED = REPO / "src" / "flex_plant_sim" / "config" / "arm.yaml"


def flexarm(*args):
    return subprocess.run(
        [sys.executable, "-m", "flex_cli.main", *args], capture_output=True, text=True,
        timeout=120,
    )


def test_shipped_file_is_table_one():
    assert load_params(SHIPPED) == ArmParams()
    assert ArmParams().I_p == 0.005 and ArmParams().k_s == 100.0


@pytest.mark.parametrize(
    "text, field",
    [
        ("k_s: -5\n", "k_s"),
        ("EI: stiff\n", "EI"),
        ("modes: 7\n", "modes"),
        ("modes: 1.5\n", "modes"),
        ("rho: .nan\n", "rho"),
        ("colour: red\n", "colour"),
        ("arm: {length: 0}\n", "length"),
        ("[1, 2]\n", "mapping"),
        ("k_s: [1\n", "invalid YAML"),
        ("k_s: 1e9x\n", "k_s"),
    ],
)
def test_bad_files_name_the_field(tmp_path, text, field):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ParamError, match=field):
        load_params(f)
    r = flexarm("modes", "--json", "--params", str(f))
    assert r.returncode == 2
    assert field in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_missing_file(tmp_path):
    r = flexarm("modes", "--params", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


def test_modes_json_is_the_only_stdout():
    r = flexarm("modes", "--json", "--theta2", "1.5707963", "--locked-rotors")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    w = out["frequencies_rad_s"]
    assert w == sorted(w) and len(w) == 6 and w[0] > 0  # locked: no rigid-body mode
    r = flexarm("modes", "--json", "--modes", "1")
    w = json.loads(r.stdout)["frequencies_rad_s"]
    assert len(w) == 6 and w[0] == w[1] == 0.0


def test_design_json_reports_a_verified_design():
    r = flexarm("design", "--json", "--theta2", "0.5")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    h = d["hinf"]
    assert h["closed_loop_hinf_norm_independent"] <= h["gamma"] * (1 + 1e-6)
    assert h["gamma_opt"] <= h["gamma"]
    assert len(h["K_inf"]) == 2 and all(p[0] < 0 for p in h["closed_loop_poles"])
    assert 0 < d["epsilon"] < 1


def test_run_with_a_bad_params_file_fails_cleanly(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("k_s: -1\n")
    r = flexarm("run", "--params", str(f), "--out", str(tmp_path / "out"), "--duration", "0.1")
    assert r.returncode == 2 and "k_s" in r.stderr and "Traceback" not in r.stderr


def one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_yaml_1e9_is_a_number_not_a_string(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("k_s: 1e3\ntorque_max: 2e0\n")
    p = load_params(f)
    assert p.k_s == 1000.0 and p.torque_max == 2.0


def test_binary_params_file_is_one_line(tmp_path):
    f = tmp_path / "bin.yaml"
    f.write_bytes(bytes(range(256)) * 4)
    one_line_error(flexarm("modes", "--params", str(f)), "bin.yaml", "not a text")


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "1e9", "abc"])
def test_bad_durations_are_one_line(tmp_path, value):
    one_line_error(flexarm("run", "--duration", value, "--out", str(tmp_path)), "--duration",
                   repr(value))
    assert not any(tmp_path.iterdir())  # nothing was started or written


@pytest.mark.parametrize("value", ["0", "-5", "0.5", "1e6", "nan", "inf", "fast"])
def test_bad_rates_are_one_line(tmp_path, value):
    one_line_error(flexarm("run", "--rate", value, "--out", str(tmp_path)), "--rate",
                   repr(value), "Hz")
    assert not any(tmp_path.iterdir())  # nothing was started or written


@pytest.mark.parametrize("rate, period", [("250", 0.004), ("500", 0.002), ("1000", 0.001),
                                          ("5000", 0.0002)])
def test_run_rate_is_the_control_period_the_stack_gets(tmp_path, monkeypatch, rate, period):
    """``flexarm run --rate HZ`` hands the run script control_period = 1/HZ (the stack is
    not started here: the run stops at the call)."""
    from flex_bringup import runner
    from flex_cli import main as cli

    seen = {}

    def fake(*args, **kwargs):
        seen.update(kwargs)
        raise runner.RunError("stopped by the test", 1)

    monkeypatch.setattr(runner, "run_experiment", fake)
    code = cli.main(["run", "--rate", rate, "--run-dir", str(tmp_path / "r"), "--quiet"])
    assert code == 1 and seen["control_period"] == period


@pytest.mark.parametrize("args, needle", [
    (["--rate", "abc"], "--rate: expected a control rate in [1, 100000] Hz, got 'abc'"),
    (["--rate", "2e5"], "--rate: expected a control rate"),
    (["--rate", "500", "--control-period", "0.002"], "give one of them, not both")])
def test_the_run_script_refuses_bad_rates_in_one_line(tmp_path, args, needle):
    script = REPO / "src" / "flex_bringup" / "scripts" / "run_stack.sh"
    r = subprocess.run(["bash", str(script), *args, "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=60)
    one_line_error(r, needle)
    assert not (tmp_path / "run").exists()


def test_an_existing_run_dir_is_refused_unless_forced(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "keep.txt").write_text("x")
    one_line_error(flexarm("run", "--run-dir", str(run), "--duration", "0.1"), str(run),
                   "--force")
    assert (run / "keep.txt").exists()


@pytest.mark.parametrize("args, needles", [
    (["bag", "play", "BAG", "--rate", "0"], ["--rate", "'0'"]),
    (["bag", "play", "BAG", "--rate", "-2"], ["--rate"]),
    (["echo", "/joint_states", "--count", "-1"], ["--count", "'-1'"]),
    (["echo", "/joint_states", "--count", "0"], ["--count"]),
    (["bag", "info", "BAG", "--rate", "3"], ["unrecognized arguments: --rate"]),
    (["modes", "--modes", "7"], ["--modes", "1..4"]),
    (["design", "--theta2", "nan"], ["--theta2"]),
    (["run", "--mode", "fast"], ["--mode", "'fast'"]),
    (["nosuchcommand"], ["invalid choice: 'nosuchcommand'"]),
    (["modes", "--domain-id", "999"], ["--domain-id", "0..232"]),
])
def test_usage_errors_are_one_line(tmp_path, args, needles):
    args = [str(tmp_path) if a == "BAG" else a for a in args]
    one_line_error(flexarm(*args), *needles)


def test_bag_errors_are_one_line(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    one_line_error(flexarm("bag", "info", str(empty)), str(empty))
    bad = tmp_path / "badmeta"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    one_line_error(flexarm("bag", "info", str(bad)), "metadata.yaml")
    rnd = tmp_path / "random.mcap"
    rnd.write_bytes(bytes(range(256)) * 8)
    one_line_error(flexarm("bag", "info", str(rnd)), "not an MCAP file")
    zero = tmp_path / "zero.mcap"
    zero.write_bytes(b"")
    one_line_error(flexarm("bag", "info", str(zero)), "empty")
    run = tmp_path / "out"
    (run / "bag").mkdir(parents=True)
    (run / "bag" / "x_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    one_line_error(flexarm("bag", "info", str(run)), "did you mean", str(run / "bag"))
    one_line_error(flexarm("bag", "reindex", str(rnd)), "not an MCAP file")


def test_design_reports_its_result_and_exits_0_even_without_a_design():
    """A design that does not exist is a result to print, not an error (exit 0)."""
    r = flexarm("design", "--gains", "paper", "--theta2", "0.1")
    assert r.returncode == 0 and "Traceback" not in r.stderr
    assert "no design" in r.stdout or "γ_opt" in r.stdout


@pytest.mark.parametrize("cmd", [["run"], ["bag", "play"], ["bag", "animate"], ["topic", "hz"],
                                 ["param", "set"], ["compare"], ["sweep"], ["modes"],
                                 ["design"], ["bench"]])
def test_every_command_has_help_with_defaults(cmd):
    r = flexarm(*cmd, "--help")
    assert r.returncode == 0, r.stderr
    assert "usage: flexarm" in r.stdout and "--domain-id" in r.stdout
    if cmd[0] in ("run", "compare", "sweep"):
        assert "(default: " in r.stdout


def test_modes_prints_a_summary_and_json_on_request():
    r = flexarm("modes")
    assert r.returncode == 0 and "natural frequencies" in r.stdout
    with pytest.raises(json.JSONDecodeError):
        json.loads(r.stdout)
    r = flexarm("modes", "--json")
    assert json.loads(r.stdout)["modes_per_link"] == 2


def test_compare_offline_is_the_old_spelling(monkeypatch, capsys, tmp_path):
    """``compare --offline`` (the old spelling) runs compare with a deprecation note."""
    from flex_analysis import compare as report
    from flex_cli import main as cli

    calls = []

    def fake_compare(out, **kw):
        calls.append((out, kw))
        return {"sets": {}}

    monkeypatch.setattr(report, "compare", fake_compare)
    assert cli.main(["compare", "--offline", "--out", str(tmp_path / "c")]) == 0
    assert len(calls) == 1
    err = capsys.readouterr().err
    assert "--offline is deprecated and ignored" in err
    assert cli.main(["compare", "--out", str(tmp_path / "d")]) == 0
    assert "deprecated" not in capsys.readouterr().err


@pytest.mark.parametrize("text, needle", [("k_s: -1\n", "k_s"), ("modes: 3\n", "modes = 3"),
                                          (None, "no such file")])
def test_bad_plant_params_are_one_line_and_start_nothing(tmp_path, text, needle):
    f = tmp_path / "plant.yaml"
    if text is not None:
        f.write_text(text)
    out = tmp_path / "out"
    line = one_line_error(flexarm("run", "--plant-params", str(f), "--out", str(out),
                                  "--duration", "0.1"), needle)
    assert str(f) in line
    assert not out.exists()  # refused before a run folder or a node


def test_plant_params_reach_the_plant_only(tmp_path):
    # the run script's parameter writer: the plant loads the perturbed arm, the controllers
    # the design arm; a bad plant file is refused there too (exit 2, one line)
    from flex_bringup.config import main, run_overrides

    ov = run_overrides("snhc", "residual", params_file="design.yaml",
                       plant_params_file="plant.yaml")
    assert ov["plant"]["arm_params_file"] == "plant.yaml"
    for node in ("slow_controller", "fast_controller"):
        assert ov[node]["arm_params_file"] == "design.yaml"
    assert run_overrides(params_file="d.yaml")["plant"]["arm_params_file"] == "d.yaml"
    heavy = tmp_path / "heavy.yaml"
    heavy.write_text("m_p: 0.2\nk_s: 90\n")
    written = tmp_path / "params.yaml"
    assert main(["--gains", "residual", "--plant-params", str(heavy), "--out",
                 str(written)]) == 0
    text = written.read_text()
    assert text.count(str(heavy)) == 1 and "/**/plant:" in text
    bad = tmp_path / "bad.yaml"
    bad.write_text("EI: stiff\n")
    r = subprocess.run([sys.executable, "-m", "flex_bringup.config", "--plant-params",
                        str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "EI" in r.stderr and "Traceback" not in r.stderr


def test_run_script_refuses_a_bad_plant_file_with_one_line(tmp_path):
    script = REPO / "src" / "flex_bringup" / "scripts" / "run_stack.sh"
    bad = tmp_path / "bad.yaml"
    bad.write_text("k_s: -1\n")
    for args, needle in ((["--plant-params", str(tmp_path / "nope.yaml")], "no such file"),
                         (["--plant-params", str(bad)], "k_s"),
                         (["--gains", "robust"], "--gains")):
        r = subprocess.run(["bash", str(script), *args, "--out", str(tmp_path / "o"),
                            "--no-record"], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "ROS_DOMAIN_ID": "187"})
        lines = [x for x in r.stderr.splitlines() if "error" in x]
        assert r.returncode == 2, r.stderr
        assert len(lines) == 1 and needle in lines[0], r.stderr
        assert "Traceback" not in r.stderr
