"""The package graph runs one way, and the cores never import ROS (read from the sources).

The allowed graph is written down once, here, as data (docs/ARCHITECTURE.md shows it):
flex_msgs_util at the bottom (rclpy and message packages only), the four domain packages
above it, the ROS-free composition (flex_chain) and analysis (flex_analysis) above them,
the Foxglove bridge beside, then the deployments (flex_bringup), the benchmarks and the
command line (flex_cli) on top. Every import of every module (at any depth, also inside
functions) is read with ``ast`` and checked against it; each package.xml must declare
exactly the workspace packages its modules import.
"""

import ast
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

#: package -> the workspace packages it may import (the one-way graph).
ALLOWED = {
    "flex_msgs_util": set(),
    "flex_trajectory": {"flex_msgs_util"},
    "flex_plant_sim": {"flex_msgs_util"},
    "flex_fast_hinf": {"flex_msgs_util", "flex_plant_sim"},
    "flex_slow_nn": {"flex_msgs_util", "flex_plant_sim", "flex_trajectory"},
    "flex_estimator": {"flex_msgs_util", "flex_plant_sim"},
    "flex_chain": {"flex_msgs_util", "flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                   "flex_fast_hinf", "flex_estimator"},
    "flex_analysis": {"flex_msgs_util", "flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                      "flex_fast_hinf", "flex_estimator", "flex_chain"},
    "flex_foxglove": {"flex_msgs_util"},
    "flex_bringup": {"flex_msgs_util", "flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                     "flex_fast_hinf", "flex_estimator", "flex_chain", "flex_analysis",
                     "flex_foxglove"},
    "flex_bench": {"flex_msgs_util", "flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                   "flex_chain", "flex_foxglove", "flex_bringup"},
    "flex_cli": {"flex_msgs_util", "flex_plant_sim", "flex_fast_hinf", "flex_analysis",
                 "flex_foxglove", "flex_bringup", "flex_bench"},
}
PACKAGES = tuple(ALLOWED)
#: Modules that may talk ROS (rclpy, message packages); every other module is a ROS-free
#: core. flex_msgs_util's ROS-free modules are listed instead (it is the ROS layer).
ROS_MODULES = {
    "flex_plant_sim": {"node", "interface", "markers"},
    "flex_trajectory": {"node", "interface"},
    "flex_slow_nn": {"node"},
    "flex_fast_hinf": {"node"},
    "flex_estimator": {"node"},
    # the ROS side of the analysis: bags decoded with their message types
    "flex_analysis": {"recording", "animate"},
}
#: Packages that are the ROS side as a whole (nodes, deployments, tools on rclpy).
ROS_PACKAGES = {"flex_foxglove", "flex_bringup", "flex_bench", "flex_cli"}
MSGS_UTIL_ROS_FREE = {"errors", "names", "stats", "summer", "wire"}
#: What a ROS-free core may import from flex_msgs_util (itself ROS-free).
ROS_FREE_SHARED = {f"flex_msgs_util.{m}" for m in MSGS_UTIL_ROS_FREE}
ROS_PREFIXES = ("rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs",
                "geometry_msgs", "trajectory_msgs", "diagnostic_msgs", "rosgraph_msgs",
                "visualization_msgs", "std_srvs", "rosidl", "ament_index_python")


def imports_of(source: str, package: str, module: str, is_pkg: bool = False) -> set[str]:
    """Absolute names of every import in a module's source (relative ones resolved).

    ``module`` is dotted below ``package`` ("bag.writer"); ``is_pkg`` marks a
    subpackage's ``__init__`` (module "bag"), whose level-1 imports stay inside it.
    """
    parts = [package, *module.split(".")]
    here = parts if is_pkg else parts[:-1]  # the package a level-1 import starts from
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 >= len(here):
                    raise ValueError(f"{package}.{module}: relative import beyond the package")
                base = ".".join(here[: len(here) - (node.level - 1)])
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            out.add(name)
    return out


def violations(package: str, module: str, source: str, is_pkg: bool = False) -> list[str]:
    """Imports of one module that break the graph or the ROS-free rule (the rule of a
    subpackage's modules is that of its top name: "bag.writer" counts as "bag")."""
    bad = []
    names = imports_of(source, package, module, is_pkg)
    module = module.split(".")[0]
    for name in names:
        top = name.split(".")[0]
        if top in ALLOWED and top != package and top not in ALLOWED[package]:
            bad.append(f"{package}.{module} imports {name} (not allowed: {package} -> {top})")
    ros_free = (module in MSGS_UTIL_ROS_FREE if package == "flex_msgs_util"
                else package not in ROS_PACKAGES and module not in ROS_MODULES.get(package, ()))
    if ros_free:
        for name in names:
            if name.startswith(ROS_PREFIXES):
                bad.append(f"{package}.{module} is a ROS-free core but imports {name}")
            if name.startswith("flex_msgs_util") and name not in ROS_FREE_SHARED \
                    and package != "flex_msgs_util":
                bad.append(f"{package}.{module} is a ROS-free core but imports {name}")
    return bad


def modules(package):
    """(dotted module below the package, source, is a subpackage __init__) of every .py
    file of the package, subpackages included (the package's own __init__ is "__init__")."""
    root = SRC / package / package
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:  # e.g. flex_chain's hash-named kernel copies
            continue
        rel = path.relative_to(root).with_suffix("")
        is_pkg = rel.name == "__init__" and rel.parent != Path(".")
        name = ".".join(rel.parent.parts) if is_pkg else ".".join(rel.parts)
        yield name, path.read_text(), is_pkg


def test_subpackages_are_read():
    names = {m for m, _, _ in modules("flex_msgs_util")}
    assert {"bag", "bag.writer", "introspect"} <= names


@pytest.mark.parametrize("package", PACKAGES)
def test_every_import_follows_the_graph(package):
    bad = [v for m, src, pkg in modules(package) for v in violations(package, m, src, pkg)]
    assert not bad, "\n".join(bad)


def test_the_check_fails_on_an_upward_import():
    upward = "def f():\n    from flex_chain.closed_loop import run_offline\n"
    assert violations("flex_plant_sim", "sim", upward)
    assert violations("flex_msgs_util", "node", "import flex_plant_sim.params\n")
    assert violations("flex_trajectory", "core", "import rclpy\n")
    assert violations("flex_plant_sim", "loop", "from flex_msgs_util.node import FlexNode\n")
    assert not violations("flex_plant_sim", "loop", "from flex_msgs_util.stats import X\n")
    assert not violations("flex_cli", "main", "import flex_plant_sim\n")
    assert violations("flex_chain", "chain", "import rclpy\n")
    assert violations("flex_analysis", "metrics", "from flex_msgs_util.bag import BagReader\n")
    assert not violations("flex_analysis", "recording", "from flex_msgs_util.bag import X\n")
    assert violations("flex_bringup", "api", "from flex_cli.run import cmd_run\n")
    assert violations("flex_bench", "cpu", "from flex_cli.main import main\n")
    # relative imports resolve inside the package
    assert imports_of("from .core import a\nfrom . import b\n", "flex_slow_nn", "node") == {
        "flex_slow_nn.core", "flex_slow_nn"}
    # ... and inside subpackages, at any level
    src = "from .errors import E\nfrom ..msgs import m\n"
    assert imports_of(src, "flex_msgs_util", "bag.writer") == {
        "flex_msgs_util.bag.errors", "flex_msgs_util.msgs"}
    assert imports_of(src, "flex_msgs_util", "bag", is_pkg=True) == {
        "flex_msgs_util.bag.errors", "flex_msgs_util.msgs"}
    with pytest.raises(ValueError, match="beyond the package"):
        imports_of("from ... import x\n", "flex_plant_sim", "sub.mod")
    assert violations("flex_trajectory", "sub.core", "import rclpy\n")


def _declared(package):
    root = ET.parse(SRC / package / "package.xml").getroot()
    tags = ("depend", "exec_depend", "build_depend", "build_export_depend")
    return {e.text.strip() for t in tags for e in root.findall(t)} & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_declares_exactly_what_the_package_imports(package):
    used = set()
    for m, src, pkg in modules(package):
        used |= {n.split(".")[0] for n in imports_of(src, package, m, pkg)}
    used = (used & set(PACKAGES)) - {package}
    assert _declared(package) == used, (package, _declared(package), used)


def test_graph_is_acyclic_and_the_cli_is_on_top():
    seen, order = set(), []

    def visit(p, stack=()):
        assert p not in stack, f"cycle {stack + (p,)}"
        if p in seen:
            return
        for d in ALLOWED[p]:
            visit(d, stack + (p,))
        seen.add(p)
        order.append(p)

    for p in PACKAGES:
        visit(p)
    assert order[0] == "flex_msgs_util" and order[-1] == "flex_cli"
    assert not any("flex_cli" in deps for deps in ALLOWED.values())
    # nothing below the deployments imports them, nothing below the CLI imports it
    assert all("flex_bringup" not in ALLOWED[p] for p in ("flex_chain", "flex_analysis",
                                                          "flex_foxglove"))


def test_the_docs_show_the_same_graph():
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    for package, deps in ALLOWED.items():
        line = f"| {package} | " + (", ".join(sorted(deps)) or "(none)") + " |"
        assert line in text, textwrap.shorten(line, 200)


def _module_level_imports(package: str) -> dict[str, set[str]]:
    """Per module of ``package``: the modules of the same package it imports at module
    level (imports inside functions are deferred on purpose and cannot form a cycle at
    import time)."""
    out = {}
    for name, source, is_pkg in modules(package):
        tree = ast.parse(source)
        top = ast.Module(body=[n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)],
                         type_ignores=[])
        names = imports_of(ast.unparse(top), package, name, is_pkg)
        out[name] = {n[len(package) + 1:] for n in names if n.startswith(package + ".")}
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_level_import_cycle(package):
    graph = _module_level_imports(package)
    for name in graph:  # resolve "from .x import y" (module x) and "from . import x"
        graph[name] = {d if d in graph else d.rsplit(".", 1)[0] for d in graph[name]}
    state = {}

    def visit(node, path):
        state[node] = "open"
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                raise AssertionError("import cycle: " + " -> ".join([*path, node, dep]))
            if dep not in state:
                visit(dep, [*path, node])
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


def test_the_cli_command_modules_do_not_import_the_entry_point():
    graph = _all_imports("flex_cli")
    users = sorted(m for m, deps in graph.items() if m != "__main__" and "main" in deps)
    assert users == []
    assert "common" in graph and graph["common"] == set()


def _all_imports(package: str) -> dict[str, set[str]]:
    """Per module of ``package``: the modules of the same package it imports, at any depth
    (inside functions too)."""
    out = {}
    for name, source, is_pkg in modules(package):
        names = imports_of(source, package, name, is_pkg)
        out[name] = {n[len(package) + 1:] for n in names if n.startswith(package + ".")}
    for name in out:
        out[name] = {d if d in out else d.rsplit(".", 1)[0] for d in out[name]} - {name}
    return out


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_circle_check_finds_a_function_level_circle():
    assert _circles({"bench": {"cpu"}, "cpu": {"bench"}, "x": set()}) == [["bench", "cpu"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circle_at_any_depth(package):
    """Two modules that import each other, even inside functions, are one concern in two
    files (``bench`` and ``bench_cpu`` were such a pair)."""
    graph = _all_imports(package)
    # a subpackage's __init__ re-exports its modules; its modules may import its siblings
    graph = {k: {d for d in v if not (k.startswith(d + ".") or d.startswith(k + "."))}
             for k, v in graph.items()}
    assert not _circles(graph), _circles(graph)


#: At most this many modules in one folder of a package (a flat list past it hides where a
#: change belongs).
MAX_MODULES_PER_FOLDER = 15


@pytest.mark.parametrize("package", PACKAGES)
def test_no_folder_is_a_long_flat_list(package):
    root = SRC / package / package
    for folder in [root, *[p for p in root.rglob("*") if p.is_dir() and p.name != "__pycache__"]]:
        n = len([p for p in folder.glob("*.py") if p.name not in ("__init__.py", "__main__.py")])
        assert n <= MAX_MODULES_PER_FOLDER, f"{folder.relative_to(SRC)} holds {n} modules"

