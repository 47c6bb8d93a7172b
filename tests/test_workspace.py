"""Checks of the workspace scaffolding: ament_python packages, pins, scripts, colcon."""

import ast
import configparser
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

# package -> its console scripts (name -> "module:function")
ENTRY_POINTS = {
    "flex_plant_sim": {"plant": "flex_plant_sim.node:main"},
    "flex_trajectory": {"trajectory": "flex_trajectory.node:main"},
    "flex_slow_nn": {"slow_controller": "flex_slow_nn.node:main"},
    "flex_fast_hinf": {"fast_controller": "flex_fast_hinf.node:main"},
    "flex_estimator": {"state_estimator": "flex_estimator.node:main"},
    "flex_msgs_util": {
        "torque_summer": "flex_msgs_util.summer_node:main",
        "recorder": "flex_msgs_util.recorder_node:main",
    },
    "flex_chain": {},
    "flex_analysis": {},
    "flex_foxglove": {"foxglove_bridge": "flex_foxglove.bridge:main"},
    "flex_bringup": {
        "composed_stack": "flex_bringup.stack:main",
        "chained_stack": "flex_bringup.chained:main",
        "lifecycle_manager": "flex_bringup.lifecycle_manager:main",
    },
    "flex_bench": {},
    "flex_cli": {"flexarm": "flex_cli.main:main"},
}
PACKAGES = sorted(ENTRY_POINTS)
# package -> the workspace packages it depends on (the one-way graph of
# tests/test_architecture.py, which also checks them against the imports).
from test_architecture import ALLOWED as WORKSPACE_DEPS  # noqa: E402

DEP_TAGS = ("depend", "exec_depend", "build_depend", "build_export_depend")
#: Packages that need no rclpy (what a Dask worker of the study imports).
ROS_FREE_PACKAGES = {"flex_chain", "flex_analysis"}


def _package_xml(pkg):
    return ET.parse(SRC / pkg / "package.xml").getroot()


def _setup_kwargs(pkg):
    """Return the literal keyword arguments of setup() in setup.py, without running it."""
    tree = ast.parse((SRC / pkg / "setup.py").read_text())
    names = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    names[target.id] = node.value.value
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            kwargs = {}
            for kw in node.keywords:
                if isinstance(kw.value, ast.Name) and kw.value.id in names:
                    kwargs[kw.arg] = names[kw.value.id]
                else:
                    try:
                        kwargs[kw.arg] = ast.literal_eval(kw.value)
                    except ValueError:
                        kwargs[kw.arg] = kw.value
            return kwargs
    raise AssertionError(f"{pkg}/setup.py has no setup() call")


def test_src_holds_exactly_the_workspace_packages():
    found = sorted(p.parent.name for p in SRC.glob("*/package.xml"))
    assert found == PACKAGES


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml(pkg):
    root = _package_xml(pkg)
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == pkg
    assert root.findtext("export/build_type") == "ament_python"
    deps = {e.text for tag in DEP_TAGS for e in root.iter(tag)}
    assert ("rclpy" in deps) == (pkg not in ROS_FREE_PACKAGES)
    assert deps & set(PACKAGES) == WORKSPACE_DEPS[pkg]
    assert "python3-pytest" in {e.text for e in root.iter("test_depend")}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_setup_cfg_script_dirs(pkg):
    cfg = configparser.ConfigParser(interpolation=None)
    assert cfg.read(SRC / pkg / "setup.cfg")
    assert cfg.get("develop", "script_dir") == f"$base/lib/{pkg}"
    assert cfg.get("install", "install_scripts") == f"$base/lib/{pkg}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_resource_marker_and_python_package(pkg):
    assert (SRC / pkg / "resource" / pkg).is_file()
    assert (SRC / pkg / pkg / "__init__.py").is_file()


@pytest.mark.parametrize("pkg", PACKAGES)
def test_setup_py_entry_points(pkg):
    kwargs = _setup_kwargs(pkg)
    assert kwargs["name"] == pkg
    scripts = kwargs["entry_points"]["console_scripts"]
    declared = {}
    for spec in scripts:
        name, _, target = (s.strip() for s in spec.partition("="))
        module, _, func = target.partition(":")
        assert module == pkg or module.startswith(pkg + "."), spec
        assert func, spec
        declared[name] = target
    assert declared == ENTRY_POINTS[pkg]


def _pins(path):
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)(\[[A-Za-z0-9_,-]+\])?==(\S+)", line)
        assert m, f"{path.name}: not pinned with ==: {line!r}"
        pins[re.sub(r"[-_.]+", "-", m.group(1)).lower()] = m.group(3)
    return pins


def test_requirements_are_pinned_and_agree_with_constraints():
    req = _pins(ROOT / "requirements.txt")
    con = _pins(ROOT / "constraints.txt")
    assert "ros-jazzy-rclpy" in req and "ros-jazzy-common-interfaces" in req
    for name, version in req.items():
        assert con.get(name) == version, f"{name}: {version} vs constraints {con.get(name)}"
    assert not any(name.startswith("flex-") for name in con)
    assert con["ros-rclpy"].startswith("7."), "ros-rclpy must stay on the Jazzy (7.x) line"


def test_colcon_meta_is_valid_json():
    data = json.loads((ROOT / "colcon.meta").read_text())
    assert isinstance(data.get("names", {}), dict)


@pytest.mark.parametrize("script", ["scripts/setup.sh", "scripts/test.sh", ".ci/run"])
def test_shell_scripts_are_executable_bash(script):
    path = ROOT / script
    assert path.stat().st_mode & 0o111, f"{script} is not executable"
    subprocess.run(["bash", "-n", str(path)], check=True)


def test_pytest_markers_declared(pytestconfig):
    markers = {m.split(":", 1)[0].strip() for m in pytestconfig.getini("markers")}
    assert {"slow", "ros"} <= markers


def _colcon():
    venv_colcon = Path(sys.executable).parent / "colcon"
    if venv_colcon.exists():
        return str(venv_colcon)
    return shutil.which("colcon")


def test_colcon_lists_the_ament_python_packages():
    colcon = _colcon()
    if colcon is None:
        pytest.skip("colcon not found")
    out = subprocess.run(
        [colcon, "--log-base", "/dev/null", "list", "--base-paths", "src", "--topological-order"],
        cwd=ROOT, check=True, capture_output=True, text=True, timeout=120,
    ).stdout
    rows = [line.split("\t") for line in out.splitlines() if line.strip()]
    assert sorted(r[0] for r in rows) == PACKAGES
    assert {r[0]: r[2] for r in rows} == {p: "(ros.ament_python)" for p in PACKAGES}
    order = [r[0] for r in rows]
    for pkg, deps in WORKSPACE_DEPS.items():
        assert all(order.index(d) < order.index(pkg) for d in deps), order


def test_colcon_accepts_the_dependency_graph():
    """The declared graph has a topological order (colcon rejects cycles)."""
    colcon = ROOT / ".venv" / "bin" / "colcon"
    if not colcon.exists():
        pytest.skip("colcon not installed in .venv")
    r = subprocess.run([str(colcon), "list", "--topological-order", "--names-only",
                        "--base-paths", "src"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "flex_msgs_util"
    assert r.stdout.split()[-1] == "flex_cli"


def test_run_script_is_installed_for_ros2_run():
    """setup.py installs run_stack.sh into lib/flex_bringup, where `ros2 run` looks."""
    kwargs = _setup_kwargs("flex_bringup")
    text = (SRC / "flex_bringup" / "setup.py").read_text()
    assert "('lib/' + package_name, ['scripts/run_stack.sh'])" in text, kwargs["name"]
    installed = ROOT / "install" / "flex_bringup" / "lib" / "flex_bringup" / "run_stack.sh"
    if (ROOT / "install").is_dir():
        assert installed.is_file()


def test_the_run_script_defaults_to_the_default_gain_set():
    """``run_stack.sh`` (bash) starts with the same gain set as ``flexarm run`` and the
    nodes (flex_msgs_util.names.DEFAULT_GAINS)."""
    import re

    from flex_msgs_util.names import DEFAULT_GAINS

    text = (SRC / "flex_bringup" / "scripts" / "run_stack.sh").read_text()
    assert re.search(rf"^controller=snhc; gains={DEFAULT_GAINS};", text, re.M)
