"""Across machines, over DDS: the stack split over two network namespaces joined by a veth.

Set-up (:func:`link`)
    Two fresh network namespaces, ``flexarm-a-<pid>-<n>`` ("host A") and
    ``flexarm-b-<pid>-<n>`` ("host B"), joined by a veth pair with private addresses
    10.237.<x>.1/24 (A) and 10.237.<x>.2/24 (B), ``lo`` and the veths up, multicast on.
    Each namespace has its own network stack, so the veth is the only way between the two
    sides: every state and every command of the closed loop crosses it over UDP (the veth's
    packet counters are checked; Fast DDS's shared-memory transport is not used between the
    namespaces either, as it is not between two hosts). Nothing starts before both veth
    ends are operationally up (:func:`wait_running`: Fast DDS ignores an interface that is
    not RUNNING when a participant is created, for good).

Discovery (the same settings as on two real hosts, docs/MULTIHOST.md)
    ``multicast``
        ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` on both sides: the default SPDP multicast
        (239.255.0.1, UDP 7400 + 250 * domain) crosses the veth.
    ``static-peers``
        ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (rmw_fastrtps then opens no multicast
        locator at all) and ``ROS_STATIC_PEERS=<the other side's address>``: unicast
        discovery only, for networks that block multicast.
    ``LOCALHOST`` alone, our scripts' default, does not cross the link (the negative
    control :func:`test_localhost_range_does_not_cross_the_link`).

Tests
    :func:`test_discovery_across_the_link` is the cheap one: a talker in A, a listener in B,
    one message received. If it fails, the link or DDS discovery is broken, not the stack.
    :func:`test_closed_loop_across_the_link` runs the plant and the recorder in A and the
    four controller nodes in B (one process each, started in the run script's order) in
    lockstep for :data:`DURATION` s of sim time with SCLC, and checks: the plant finished
    ``DURATION / 0.001`` steps, the bag reproduces the offline loop bit for bit (``x``,
    ``u``), and the traffic went over the veth. The plant's command round-trip latency
    (state published -> its command received, both on the plant's own steady clock: no clock
    synchronisation between the sides is involved) and steps/s are printed (``pytest -s``),
    recorded with ``record_property`` (``--junitxml``) and written to
    ``<tmp_path>/multihost.json``. ``one-host`` is the same run in this namespace without any
    veth (``LOCALHOST``), the comparison of docs/MULTIHOST.md. The plant runs with a longer
    stall timeout (:data:`PLANT_OVERRIDES`): on a loaded machine the first answer can take
    more than the default 5 s, with or without the link.

Skips
    Not root, no ``ip`` (iproute2), or ``ip netns add`` / ``ip netns exec`` / a veth pair
    failing (no CAP_SYS_ADMIN / CAP_NET_ADMIN, e.g. an unprivileged container): skipped with
    the reason. The namespaces are always removed (their processes, from ``ip netns pids``,
    killed first); the fixture fails if one of them is still listed afterwards.

Domain: ``223 + pid % 10`` in the namespaces (215..222 are two other tests'). Their UDP ports
(7400 + 250 * domain + ...) lie above Linux's ephemeral range (32768-60999, which domains
102-214 fall into: a port some socket already holds moves a participant to another port, and
unicast peers miss it), and away from the other tests' domains 1..100 (the namespaces share
/dev/shm, where Fast DDS names its shared-memory ports by port number). The ``one-host`` run
takes a free domain (:func:`flex_bringup.domain.choose_domain`).
"""

import contextlib
import dataclasses
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / ".venv" / "bin"
PYTHON = str(BIN / "python") if (BIN / "python").exists() else sys.executable
STACK_YAML = ROOT / "src" / "flex_bringup" / "config" / "stack.yaml"

#: Sim time of the closed-loop run [s] and its control period [s].
DURATION = 0.5
CONTROL_PERIOD = 0.001
CONTROLLER = "sclc"
GAINS = "tuned"
#: Host A: the plant and the recorder; host B: the four controller nodes.
CONTROLLERS = ("trajectory", "slow_controller", "fast_controller", "torque_summer")
#: Nodes whose inputs from the other controllers are matched before the plant starts.
WITH_INPUTS = ("slow_controller", "fast_controller", "torque_summer")
#: The plant's lockstep stall timeout for these runs [s] (default 5). On a heavily loaded
#: machine the first command was seen to take longer than 5 s (the torque summer answered,
#: the recorder got it, the plant not yet: a match still completing), on one host as on the
#: veth; the plant keeps resending state 0 every 0.5 s meanwhile, so a late match only costs
#: wall time. Written to a third params file, after the generated one.
PLANT_OVERRIDES = {"stall_timeout": 60.0}
#: Generous limits for a loaded 2-core machine (no wall-clock assertion is made).
READY_TIMEOUT = 180.0
RUN_TIMEOUT = 300.0 + 50.0 * DURATION
STOP_TIMEOUT = 15.0
#: How long the listener waits for a message across the link (normally well under 2 s).
DISCOVERY_TIMEOUT = 60.0
#: How long the negative control listens (SPDP announces every few seconds).
NEGATIVE_WAIT = 8.0

FINISHED = re.compile(
    r"\[plant\]: experiment finished; (\d+) steps, sim ([\d.]+) s in ([\d.]+) s wall"
    r".*?latency p50 ([\d.]+) ms, p99 ([\d.]+) ms.*?resends (\d+)")

_SERIAL = itertools.count(1)

#: Which environment variables set the discovery; each side's own values replace them.
_DISCOVERY_VARS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")


# --------------------------------------------------------------------------- the link


def _ip(*args: str) -> subprocess.CompletedProcess:
    """Run ``ip ARGS`` (never raises for a non-zero exit: the caller looks at it)."""
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=60,
                          check=False)


def _ip_ok(*args: str) -> None:
    """Run ``ip ARGS``; raise RuntimeError with its stderr if it fails."""
    r = _ip(*args)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def netns_list() -> set:
    """Names of the network namespaces ``ip netns list`` shows."""
    out = _ip("netns", "list").stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def netns_pids(ns: str) -> list:
    """Pids of the processes in namespace ``ns``."""
    return [int(p) for p in _ip("netns", "pids", ns).stdout.split() if p.isdigit()]


def kill_namespace(ns: str, grace: float = 5.0) -> None:
    """SIGTERM every process in ``ns``, SIGKILL what is left after ``grace`` s."""
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 5.0)):
        pids = netns_pids(ns)
        if not pids:
            return
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        end = time.monotonic() + wait
        while netns_pids(ns) and time.monotonic() < end:
            time.sleep(0.1)


def wait_running(ns: str, dev: str, timeout: float = 10.0) -> None:
    """Wait until ``dev`` in ``ns`` is operationally up (IFF_RUNNING).

    Fast DDS lists the interfaces once, when a participant is created, and skips those not
    RUNNING: a node started in the ~0.1-0.7 s between ``ip link set up`` and the kernel's
    link-watch marking the veth running never announces the veth's address and is never
    discovered from the other side (seen here: about one start in three). Reading
    ``operstate`` also makes the kernel apply the pending state change at once.
    """
    end = time.monotonic() + timeout
    while True:
        r = subprocess.run(["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/operstate"],
                           capture_output=True, text=True, timeout=30, check=False)
        if r.stdout.strip() == "up":
            return
        if time.monotonic() > end:
            raise RuntimeError(f"{dev} in {ns} not up after {timeout:g} s: operstate "
                               f"{r.stdout.strip() or r.stderr.strip()!r}")
        time.sleep(0.05)


@dataclasses.dataclass
class Link:
    """Two namespaces ("hosts") and the veth pair between them."""

    ns_a: str
    ns_b: str
    dev_a: str
    dev_b: str
    addr_a: str
    addr_b: str

    def counters(self) -> dict:
        """Packets sent and received on A's end of the veth (``tx``, ``rx``)."""
        out = _ip("-n", self.ns_a, "-j", "-s", "link", "show", "dev", self.dev_a).stdout
        stats = json.loads(out)[0]["stats64"]
        return {"tx": int(stats["tx"]["packets"]), "rx": int(stats["rx"]["packets"])}


def _skip_unless_possible() -> None:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add; CI runs as root)")
    if shutil.which("ip") is None:
        pytest.skip("the `ip` command (iproute2) is missing")


@pytest.fixture
def link():
    """Yield a :class:`Link`: namespaces A and B joined by a veth pair, both ends up.

    Skips where namespaces or veths cannot be made. Afterwards every process in the two
    namespaces is killed and the namespaces are deleted, whatever happened.
    """
    _skip_unless_possible()
    pid, serial = os.getpid(), next(_SERIAL)
    tag = f"{pid}-{serial}"
    ns_a, ns_b = f"flexarm-a-{tag}", f"flexarm-b-{tag}"
    dev_a, dev_b = f"fxa{pid}x{serial}"[:15], f"fxb{pid}x{serial}"[:15]
    net = f"10.237.{(pid + serial) % 250 + 1}"
    assert not netns_list() & {ns_a, ns_b}, f"{ns_a} or {ns_b} exists already"
    created = []
    try:
        for ns in (ns_a, ns_b):
            r = _ip("netns", "add", ns)
            if r.returncode != 0:
                pytest.skip(f"`ip netns add` failed (no CAP_SYS_ADMIN?): {r.stderr.strip()}")
            created.append(ns)
        r = _ip("netns", "exec", ns_a, "true")
        if r.returncode != 0:
            pytest.skip(f"`ip netns exec` failed (cannot mount /sys?): {r.stderr.strip()}")
        r = _ip("link", "add", dev_a, "netns", ns_a, "type", "veth", "peer", "name", dev_b,
                "netns", ns_b)
        if r.returncode != 0:
            pytest.skip(f"cannot create a veth pair (no veth support?): {r.stderr.strip()}")
        for ns, dev, host in ((ns_a, dev_a, 1), (ns_b, dev_b, 2)):
            _ip_ok("-n", ns, "addr", "add", f"{net}.{host}/24", "dev", dev)
            _ip_ok("-n", ns, "link", "set", "dev", "lo", "up")
            _ip_ok("-n", ns, "link", "set", "dev", dev, "multicast", "on")
            _ip_ok("-n", ns, "link", "set", "dev", dev, "up")
        for ns, dev in ((ns_a, dev_a), (ns_b, dev_b)):
            wait_running(ns, dev)
        yield Link(ns_a, ns_b, dev_a, dev_b, f"{net}.1", f"{net}.2")
    finally:
        for ns in created:
            kill_namespace(ns)
        for ns in created:
            _ip("netns", "del", ns)  # the veth pair goes with its namespaces
        left = netns_list() & {ns_a, ns_b}
        assert not left, f"network namespaces left behind: {sorted(left)}"


# --------------------------------------------------------------------------- processes


def discovery_env(mode: str, peer: str = "") -> dict:
    """The discovery variables of one side: ``multicast``, ``static-peers`` (``peer`` = the
    other side's address) or ``localhost`` (our scripts' default)."""
    if mode == "multicast":
        return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    if mode == "static-peers":
        return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": peer}
    if mode == "localhost":
        return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    raise ValueError(mode)


def node_env(domain: int, discovery: dict, log_dir: Path) -> dict:
    """The environment of a node process: this one's, with the run's domain, discovery and
    logging (unbuffered, uncoloured, one BLAS thread) like the run script."""
    env = {k: v for k, v in os.environ.items() if k not in _DISCOVERY_VARS}
    env.update(ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(log_dir),
               RCUTILS_COLORIZED_OUTPUT="0", RCUTILS_LOGGING_BUFFERED_STREAM="1",
               PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
    env.update(discovery)
    return env


def namespace_domain() -> int:
    """The ROS domain of a run inside the namespaces (see the module docstring)."""
    return 223 + os.getpid() % 10


class Procs:
    """The processes of one test, each in a namespace (or this one), logging to a file."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs = {}  # name -> Popen

    def start(self, name: str, ns: str | None, cmd: list, env: dict) -> subprocess.Popen:
        """Start ``cmd`` as ``name`` (in namespace ``ns`` via ``ip netns exec``)."""
        full = (["ip", "netns", "exec", ns] if ns else []) + [str(c) for c in cmd]
        with open(self.log(name), "wb") as fh:
            proc = subprocess.Popen(full, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                    cwd=self.log_dir, start_new_session=True)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> Path:
        """The log file of process ``name``."""
        return self.log_dir / f"{name}.log"

    def text(self, name: str) -> str:
        """What process ``name`` has logged so far."""
        path = self.log(name)
        return path.read_text(errors="replace") if path.is_file() else ""

    def tail(self, name: str, lines: int = 15) -> str:
        """The last lines of ``name``'s log, for a failure message."""
        return f"--- {name}.log ---\n" + "\n".join(self.text(name).splitlines()[-lines:])

    def wait_line(self, name: str, node: str, text: str, timeout: float) -> None:
        """Wait until ``name``'s log has the rclpy line ``[node]: text``."""
        want = f"[{node}]: {text}"
        end = time.monotonic() + timeout
        while want not in self.text(name):
            rc = self.procs[name].poll()
            assert rc is None, f"{name} exited ({rc}) before '{want}'\n{self.tail(name)}"
            assert time.monotonic() < end, f"no '{want}' after {timeout:g} s\n{self.tail(name)}"
            time.sleep(0.1)

    def stop(self, *names: str) -> None:
        """SIGINT ``names`` (all if none given), SIGKILL after :data:`STOP_TIMEOUT` s."""
        procs = [self.procs[n] for n in (names or self.procs)]
        for proc in procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
        end = time.monotonic() + STOP_TIMEOUT
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# --------------------------------------------------------------------------- discovery

TALKER = r"""
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("multihost_talker")
pub = node.create_publisher(String, "multihost_chatter", 10)
print("talker up", flush=True)
i = 0
try:
    while rclpy.ok():
        pub.publish(String(data=f"hello {i} from {sys.argv[1]}"))
        i += 1
        rclpy.spin_once(node, timeout_sec=0.1)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""

LISTENER = r"""
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("multihost_listener")
got = []
node.create_subscription(String, "multihost_chatter", lambda m: got.append(m.data), 10)
t0 = time.monotonic()
end = t0 + float(sys.argv[1])
while not got and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
t_got = time.monotonic()
# Node names travel on ros_discovery_info, which may arrive after the first data sample
# (seen: data after 0.20 s, the name not yet known): give the graph a few seconds.
graph_end = time.monotonic() + 10.0
seen = "multihost_talker" in node.get_node_names()
while got and not seen and time.monotonic() < graph_end:
    rclpy.spin_once(node, timeout_sec=0.1)
    seen = "multihost_talker" in node.get_node_names()
if got:
    print(f"received {got[0]!r} after {t_got - t0:.2f} s; talker in graph: {seen}")
else:
    print(f"nothing received in {sys.argv[1]} s; talker in graph: {seen}")
sys.exit(0 if got else 1)
"""


def _talk(link: Link, tmp_path: Path, mode: str, wait: float):
    """Talker in A, listener in B, both with ``mode``'s discovery; return the listener's
    exit code, its output and the veth packets that crossed meanwhile."""
    procs = Procs(tmp_path)
    domain = namespace_domain()
    ros_logs = tmp_path / "ros"
    ros_logs.mkdir(exist_ok=True)
    before = link.counters()
    try:
        procs.start("talker", link.ns_a, [PYTHON, "-c", TALKER, link.ns_a],
                    node_env(domain, discovery_env(mode, link.addr_b), ros_logs))
        listener = procs.start(
            "listener", link.ns_b, [PYTHON, "-c", LISTENER, str(wait)],
            node_env(domain, discovery_env(mode, link.addr_a), ros_logs))
        try:
            rc = listener.wait(timeout=wait + 120)
        except subprocess.TimeoutExpired:
            rc = None
        after = link.counters()
        return rc, procs.text("listener").strip(), {k: after[k] - before[k] for k in after}
    finally:
        procs.stop()


@pytest.mark.parametrize("mode", ["multicast", "static-peers"])
def test_discovery_across_the_link(link, tmp_path, mode):
    """A talker in A reaches a listener in B over the veth, by multicast discovery
    (``SUBNET``) or by unicast to ``ROS_STATIC_PEERS`` (``LOCALHOST``, no multicast)."""
    rc, out, crossed = _talk(link, tmp_path, mode, DISCOVERY_TIMEOUT)
    print(f"\nmultihost discovery ({mode}, domain {namespace_domain()}, {link.addr_a} -> "
          f"{link.addr_b}): {out}; veth packets {crossed}")
    assert rc == 0, (f"{mode}: no message from namespace A in namespace B within "
                     f"{DISCOVERY_TIMEOUT:g} s (DDS discovery over the veth failed): {out}")
    assert "talker in graph: True" in out, out
    assert crossed["tx"] > 0 and crossed["rx"] > 0, crossed


def test_localhost_range_does_not_cross_the_link(link, tmp_path):
    """``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` without peers (the run script's default)
    stays on its own host: the reason docs/MULTIHOST.md changes it."""
    rc, out, _ = _talk(link, tmp_path, "localhost", NEGATIVE_WAIT)
    assert rc == 1 and "nothing received" in out, out


# --------------------------------------------------------------------------- closed loop


def write_params(tmp_path: Path, bag: Path) -> list:
    """Generate the run's params.yaml; return the ``--params-file`` arguments: stack.yaml
    first when it exists, then params.yaml (like the run script), then the test's
    :data:`PLANT_OVERRIDES`."""
    from flex_bringup.config import write_params_file

    params = tmp_path / "params.yaml"
    subprocess.run([PYTHON, "-m", "flex_bringup.config", "--controller", CONTROLLER,
                    "--gains", GAINS, "--mode", "lockstep", "--duration", str(DURATION),
                    "--control-period", str(CONTROL_PERIOD), "--recorder", "recorder",
                    "--bag", str(bag), "--deployment", "separate", "--out", str(params)],
                   cwd=ROOT, check=True, timeout=120, capture_output=True)
    overrides = tmp_path / "overrides.yaml"
    # The nodes are started one by one here, as a user's ``ros2 run`` would, with no
    # lifecycle manager: each configures and activates itself (the run script's params.yaml
    # sets autostart false because its manager sequences them).
    write_params_file(overrides, {"plant": PLANT_OVERRIDES,
                                  **{n: {"autostart": True} for n in CONTROLLERS}},
                      header="tests/test_multihost.py")
    args = ["--params-file", str(STACK_YAML)] if STACK_YAML.is_file() else []
    return [*args, "--params-file", str(params), "--params-file", str(overrides)]


def run_split_stack(tmp_path: Path, ns_a: str | None, ns_b: str | None, env_a: dict,
                    env_b: dict, link: Link | None = None) -> dict:
    """Run the stack, the plant and the recorder in ``ns_a`` and the controllers in ``ns_b``
    (None: this namespace); return the plant's figures, the bag and the veth packets."""
    bag = tmp_path / "bag"
    ros_args = ["--ros-args", *write_params(tmp_path, bag)]
    procs = Procs(tmp_path)
    try:
        procs.start("recorder", ns_a, [BIN / "recorder", *ros_args], env_a)
        procs.wait_line("recorder", "recorder", "recording to", READY_TIMEOUT)
        for name in CONTROLLERS:
            procs.start(name, ns_b, [BIN / name, *ros_args], env_b)
        for name in CONTROLLERS:
            procs.wait_line(name, name, "ready", READY_TIMEOUT)
        for name in WITH_INPUTS:
            procs.wait_line(name, name, "inputs connected", READY_TIMEOUT)
        before = link.counters() if link else None
        plant = procs.start("plant", ns_a, [BIN / "plant", *ros_args], env_a)
        end = time.monotonic() + READY_TIMEOUT + RUN_TIMEOUT
        while plant.poll() is None:
            for name in ("recorder", *CONTROLLERS):
                rc = procs.procs[name].poll()
                assert rc is None, f"{name} exited ({rc}) during the run\n{procs.tail(name)}"
            assert time.monotonic() < end, (
                f"plant not finished after {READY_TIMEOUT + RUN_TIMEOUT:g} s (did it see the "
                f"other side? see test_discovery_across_the_link)\n{procs.tail('plant')}")
            time.sleep(0.2)
        crossed = None
        if link:
            after = link.counters()
            crossed = {k: after[k] - before[k] for k in after}
        assert plant.returncode == 0, f"plant exit code {plant.returncode}\n{procs.tail('plant')}"
        procs.stop(*CONTROLLERS)
        time.sleep(0.3)  # the last messages reach the recorder
        procs.stop("recorder")
        assert "closed:" in procs.text("recorder"), procs.tail("recorder")
    finally:
        procs.stop()
    m = FINISHED.search(procs.text("plant"))
    assert m, procs.tail("plant")
    steps, sim, wall = int(m.group(1)), float(m.group(2)), float(m.group(3))
    return {"steps": steps, "sim_s": sim, "wall_s": wall,
            "steps_per_s": steps / wall if wall > 0 else float("nan"),
            "latency_p50_ms": float(m.group(4)), "latency_p99_ms": float(m.group(5)),
            "resends": int(m.group(6)), "veth_packets": crossed, "bag": bag}


@pytest.mark.slow
@pytest.mark.parametrize("where", ["multicast", "static-peers", "one-host"])
def test_closed_loop_across_the_link(request, tmp_path, record_property, where):
    """Plant + recorder in A, the controllers in B, in lockstep over the veth: the plant
    finishes every step, the bag equals the offline loop bit for bit, the latency is
    reported. ``one-host``: the same run in this namespace (the comparison)."""
    from flex_analysis.recording import bag_to_samples
    from flex_chain.closed_loop import build_stack, run_offline

    ros_logs = tmp_path / "ros"
    ros_logs.mkdir()
    if where == "one-host":
        from flex_bringup.domain import choose_domain, release_domain

        link, ns_a, ns_b = None, None, None
        domain = choose_domain()
        request.addfinalizer(lambda: release_domain(domain))  # held while the nodes run
        env_a = env_b = node_env(domain, discovery_env("localhost"), ros_logs)
    else:
        link = request.getfixturevalue("link")
        ns_a, ns_b, domain = link.ns_a, link.ns_b, namespace_domain()
        env_a = node_env(domain, discovery_env(where, link.addr_b), ros_logs)
        env_b = node_env(domain, discovery_env(where, link.addr_a), ros_logs)
    got = run_split_stack(tmp_path, ns_a, ns_b, env_a, env_b, link)

    n_steps = int(round(DURATION / CONTROL_PERIOD))
    report = {k: v for k, v in got.items() if k != "bag"}
    report.update(where=where, domain=domain, controller=CONTROLLER, duration_s=DURATION)
    print(f"\nmultihost {where} (domain {domain}): {got['steps']} steps, latency p50 "
          f"{got['latency_p50_ms']:.3f} ms, p99 {got['latency_p99_ms']:.3f} ms, "
          f"{got['steps_per_s']:.1f} steps/s ({got['wall_s']:.2f} s wall), resends "
          f"{got['resends']}, veth packets {got['veth_packets']}")
    (tmp_path / "multihost.json").write_text(json.dumps(report, indent=1) + "\n")
    for key in ("steps", "latency_p50_ms", "latency_p99_ms", "steps_per_s", "resends"):
        record_property(f"multihost_{where}_{key}", got[key])

    assert got["steps"] == n_steps, got
    if link is not None:
        # every state went A -> B and every command B -> A (plus the recorder's topics)
        assert got["veth_packets"]["tx"] >= n_steps, got["veth_packets"]
        assert got["veth_packets"]["rx"] >= n_steps, got["veth_packets"]
    want = run_offline(build_stack(CONTROLLER, GAINS), duration=DURATION, dt=CONTROL_PERIOD)
    samples = bag_to_samples(got["bag"])
    assert len(samples) == n_steps + 1, len(samples)
    for key in ("x", "u"):
        np.testing.assert_array_equal(np.asarray(getattr(samples, key)),
                                      np.asarray(getattr(want, key)), err_msg=key)
