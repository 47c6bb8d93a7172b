"""``flexarm bench``: what the stack costs and how well it keeps time, measured.

Timings on a shared 2-core machine are noisy: every figure is the median of several runs,
with the spread (min, max) beside it; nothing here is a pass/fail bound, and no unit test
asserts a timing. The JSON (``--json``) has exactly these measurement keys::

    floor.one_hop_ms.{p50, p99}          two-process ping-pong of the joint_states JointState with
                                         the stack's QoS and executor (half the round trip)
    floor.publish_us.{typed, raw}        CPU per publish (publishing thread) and per message
    floor.receive_us.{typed, raw}        received (receiving process), p50: a 10-joint
                                         JointState at 1 kHz between two processes
                                         (flex_bench.cpu)
    offline.rtf                          sim s per wall s of the SNHC paper scenario, no ROS
    offline.solve_ivp_ratio              wall time of a plain scipy solve_ivp (LSODA) of the
                                         same plant and controller, per simulated second,
                                         divided by ours
    chain_us                             CPU (thread time) of one control period of the
                                         compiled chain (reference → slow → fast → sum and
                                         the tracking envelope, the Python call included),
                                         p50 over the SNHC scenario's states [µs]; beside it
                                         python_chain_us, the Python chain's
    lockstep.<deployment>.{rtf, bag_complete}        deployment in separate, composed,
                                         chained; recorder on
    realtime.<deployment>.<rate_hz>.{on_time, within_two, latency_ms.{p50, p99, max},
                                     rtf, overruns, bag_complete}   rates 250, 500, 1000
                                         (chained also 5000); recorder on
    realtime.separate.<rate_hz>.{cpu_per_period_ms, floor_ms,
                                 messages_per_period.{publishes, receives}}
                                         CPU of every stack process per control period, and
                                         the floor of the run's message pattern (publishes x
                                         raw publish floor + receives x raw receive floor)
    realtime.separate.<rate_hz>.{floor_at_rate_ms, steps_per_s,
                                 cpu_per_period_ms_by_process.<process>,
                                 cpu_ms_per_s_by_process.<process>,
                                 floor_at_rate_ms_by_process.<process>}
                                         the same pattern at a floor measured at the run's
                                         rate (a message costs more after a longer sleep);
                                         steps per wall second; the CPU per period and per
                                         wall second of each process (plant, trajectory,
                                         slow_controller, fast_controller, torque_summer,
                                         recorder) and the floor of its own publishes and
                                         receives at the run's rate
    cpu_fit.separate.<lo>_<hi>.<process or total>.{per_period_ms, constant_ms_per_s}
                                         per process, CPU per wall second fitted as a part
                                         per period plus a constant, through the runs at
                                         two adjacent rates (flex_bench.cpu.fit_cpu)

plus ``machine`` (cores, load, kernel, python, date) and ``spread`` (the same tree with
``[min, max]`` over the runs). ``on_time``: the share of periods stepped with the command
answering the state stepped from; ``within_two``: answered within two periods (lag ≤ 1);
``bag_complete``: the states in the bag (distinct ``/joint_states`` stamps) per state of
the run. Chained entries add ``chain_us`` (the run's p50), ``publish_rate_hz`` and
``publish_dropped`` (periods the publisher side did not send). ``--quick`` runs a smaller
set (one run each; real time: separate at 250, 500 and 1000 Hz, chained at 1000 and
5000 Hz; every lockstep deployment) in about three to five minutes.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["format_results", "run_benchmarks"]

DEPLOYMENTS = ("separate", "composed", "chained")
RATES = (250, 500, 1000)
#: Real-time rates [Hz] per deployment: the full set and ``--quick``'s (the chained loop
#: also at 5 kHz, a 0.2 ms period).
FULL_RATES = {"separate": RATES, "composed": RATES, "chained": (*RATES, 5000)}
QUICK_RATES = {"separate": RATES, "chained": (1000, 5000)}
QUICK_DEPLOYMENTS = tuple(QUICK_RATES)


def _log(progress, msg):
    if progress:
        print(f"bench: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- floor

_PONG = r"""
import sys
import rclpy
from flex_msgs_util.node import make_executor
from flex_msgs_util.qos import control_qos
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("bench_pong")
pub = node.create_publisher(JointState, "bench_pong", control_qos())
node.create_subscription(JointState, "bench_ping", pub.publish, control_qos())
ex = make_executor(sys.argv[1])
ex.add_node(node)
print("ready", flush=True)
while rclpy.ok():
    ex.spin_once(timeout_sec=0.1)
"""


def bench_floor(n: int = 1000, executor: str = "events") -> dict:
    """One hop [ms] (p50, p99): half the round trip of ``n`` JointStates to another process."""
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    from flex_msgs_util.msgs import pack_joint_state
    from flex_msgs_util.names import state_joint_names
    from flex_msgs_util.node import make_executor
    from flex_msgs_util.qos import control_qos

    pong = subprocess.Popen([sys.executable, "-c", _PONG, executor], stdout=subprocess.PIPE,
                            text=True)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_ping", context=ctx)
    got = []
    pub = node.create_publisher(JointState, "bench_ping", control_qos())
    node.create_subscription(JointState, "bench_pong",
                             lambda _m: got.append(time.perf_counter_ns()), control_qos())
    ex = make_executor(executor, ctx)
    ex.add_node(node)
    names = state_joint_names(2)
    z = np.zeros(len(names))
    msg = pack_joint_state(names, z, z, z, stamp_ns=0)
    rtt = []
    try:
        assert pong.stdout.readline().strip() == "ready"
        end = time.monotonic() + 30
        while pub.get_subscription_count() < 1 or node.count_publishers("bench_pong") < 1:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                raise RuntimeError("bench: the pong process was not discovered in 30 s")
        time.sleep(0.5)  # both sides of both matches
        for i in range(n + 20):
            before = len(got)
            t0 = time.perf_counter_ns()
            pub.publish(msg)
            limit = time.monotonic() + 1.0
            while len(got) == before and time.monotonic() < limit:
                ex.spin_once(timeout_sec=0.05)
            if len(got) > before and i >= 20:  # the first ones warm the path up
                rtt.append(got[-1] - t0)
    finally:
        pong.kill()
        pong.wait()
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    half = np.asarray(rtt) * 0.5e-6
    return {"p50": float(np.percentile(half, 50)), "p99": float(np.percentile(half, 99))}


# --------------------------------------------------------------------------- offline


def bench_offline(duration: float = 6.0, ivp_periods: int = 100) -> dict:
    """``rtf`` of the offline SNHC run, and ``solve_ivp_ratio``: plain LSODA over the same
    periods (same plant, same controller, torque held per period) against ours."""
    from scipy.integrate import solve_ivp

    from flex_chain.closed_loop import build_stack, run_offline
    from flex_plant_sim.types import ArmState
    from flex_slow_nn.factory import SensorView

    stack = build_stack("snhc", "tuned")
    run_offline(stack, duration=0.05)  # warm (caches, first calls)
    t0 = time.perf_counter()
    s = run_offline(stack, duration=duration)
    ours = (time.perf_counter() - t0) / max(len(s) - 1, 1)  # wall per period
    model, dt = stack.sim.model, 1e-3
    stack.slow.reset()
    stack.fast.reset()
    x = np.zeros(model.nx)
    t0 = time.perf_counter()
    for k in range(ivp_periods):
        state = ArmState.from_vector(x, model.m, k * dt)
        ref = stack.trajectory.sample(k * dt)
        u_bar = stack.slow.step(SensorView(state), ref, dt)
        u = u_bar + stack.fast.step(state, u_bar, dt)
        sol = solve_ivp(lambda _t, y, u=u: model.accel(y, u), (0.0, dt), x, method="LSODA",
                        rtol=1e-8, atol=1e-10)
        x = sol.y[:, -1]
    ivp = (time.perf_counter() - t0) / ivp_periods
    return {"rtf": dt / ours, "solve_ivp_ratio": ivp / ours}


# --------------------------------------------------------------------------- the stack


def bench_stack(deployment: str, mode: str, rate_hz: float, duration: float,
                record: bool, workdir: Path) -> dict:
    """Run the stack through the run script; return the plant's run statistics (with
    ``bag_complete`` when recorded; chained runs add ``chained``: the publisher side and
    the chain's CPU per period)."""
    from flex_bringup.runner import RunError, run_experiment
    from flex_bringup.runs import bag_complete

    out = Path(tempfile.mkdtemp(prefix=f"{deployment}-{mode}-{int(rate_hz)}-", dir=workdir))
    try:
        run_experiment("snhc", DEFAULT_GAINS, mode, duration, None, out, deployment=deployment,
                       control_period=1.0 / rate_hz, progress=False, record=record,
                       timeout=120 + 60 * duration)
    except RunError as exc:
        return {"error": str(exc)}
    summary = out / "plant_summary.json"
    if not summary.is_file():
        return {"error": f"no {summary}"}
    s = json.loads(summary.read_text())
    if record:
        s["bag_complete"] = bag_complete(out / "bag", s.get("steps", 0))
    return s


def bench_chain(duration: float = 6.0) -> dict:
    """CPU of one control period of the compiled chain (reference → slow → fast → sum and
    the tracking envelope, the Python call included): thread time per call [µs] over the
    states of the default SNHC scenario, and the Python chain's over the same states."""
    from flex_chain.chain import ControlChain
    from flex_chain.closed_loop import build_stack, run_offline
    from flex_chain.compiled import CompiledChain
    from flex_slow_nn.factory import SensorView

    states = run_offline(build_stack("snhc", "tuned"), duration).x
    dt, period_ns = 1e-3, 1_000_000
    a, b = build_stack("snhc", "tuned"), build_stack("snhc", "tuned")
    cc = CompiledChain(lambda: a.trajectory, a.slow, a.fast, a.summer, 2, dt, period_ns,
                       a.envelope)
    py = ControlChain(lambda _s, t: b.trajectory.sample(t),
                      lambda _s, st, ref: b.slow.step(SensorView(st), ref, dt),
                      lambda _s, st, ub: b.fast.step(st, ub, dt),
                      lambda _s, ub, uf: b.summer.step(ub, uf), 2, dt, period_ns, b.envelope)
    out = {}
    for name, chain in (("compiled", cc), ("python", py)):
        times = np.empty(len(states))
        for k, x in enumerate(states):
            t0 = time.thread_time_ns()
            chain.answer(k * period_ns, x)
            times[k] = time.thread_time_ns() - t0
        out[name] = float(np.percentile(times, 50) * 1e-3)
    return {"chain_us": out["compiled"], "python_chain_us": out["python"]}


def _realtime_leaf(s: dict) -> dict:
    if "error" in s:
        nan = math.nan
        return {"on_time": nan, "within_two": nan, "latency_ms": {"p50": nan, "p99": nan,
                                                                   "max": nan},
                "rtf": nan, "overruns": nan, "bag_complete": nan, "error": s["error"]}
    lat = s["latency_ms"]
    leaf = {"on_time": s["on_time"], "within_two": s["within_two"],
            "latency_ms": {"p50": lat["p50"], "p99": lat["p99"], "max": lat["max"]},
            "rtf": s["rtf"], "overruns": s["overruns"],
            "jitter_p99_ms": s["jitter_ms"]["p99"], "outcome": s["outcome"],
            "bag_complete": s.get("bag_complete", math.nan)}
    _chained_keys(s, leaf)
    return leaf


def _chained_keys(s: dict, leaf: dict) -> None:
    """The chained run's publisher side and chain CPU, when it has them."""
    ch = s.get("chained")
    if ch:
        leaf["chain_us"] = ch.get("chain_us", {}).get("p50", math.nan)
        leaf["publish_rate_hz"] = ch.get("publish_rate_hz", math.nan)
        leaf["publish_dropped"] = ch.get("publish_dropped", math.nan)


def _median_tree(trees: list):
    """Median of numeric leaves over runs, and the [min, max] spread tree."""
    first = trees[0]
    if isinstance(first, dict):
        med, spr = {}, {}
        for k in first:
            if k in ("error", "outcome"):
                med[k] = [t.get(k) for t in trees]
                continue
            med[k], spr[k] = _median_tree([t[k] for t in trees])
        return med, spr
    values = [float(v) for v in trees if v is not None and not
              (isinstance(v, float) and math.isnan(v))]
    if not values:
        return math.nan, [math.nan, math.nan]
    return float(statistics.median(values)), [min(values), max(values)]


def machine() -> dict:
    """Where the benchmark ran: cores, load, CPU model, kernel, python, date."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count(), "load_1_5_15": list(os.getloadavg()), "cpu": model,
            "kernel": platform.release(), "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%d %H:%M")}


def run_benchmarks(quick: bool = False, runs: int | None = None, progress: bool = True,
                   workdir=None) -> dict:
    """Run every benchmark (see the module docstring); return the result tree."""
    from flex_bringup.domain import choose_domain

    runs = runs or (1 if quick else 3)
    workdir = Path(workdir or tempfile.mkdtemp(prefix="flexarm-bench-"))
    if not os.environ.get("ROS_DOMAIN_ID"):
        os.environ["ROS_DOMAIN_ID"] = str(choose_domain(None))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["FLEXARM_DOMAIN_CHECKED"] = "1"
    res = {"machine": machine()}
    _log(progress, f"domain {os.environ['ROS_DOMAIN_ID']}, {runs} run(s) each, "
         f"work in {workdir}")
    from .cpu import bench_separate_cpu, bench_transport_floor, cpu_leaf

    floors = []
    for i in range(runs):
        floors.append({"one_hop_ms": bench_floor(300 if quick else 1000),
                       **bench_transport_floor(500 if quick else 2000)})
        _log(progress, f"floor run {i + 1}: {floors[-1]}")
    offline = []
    for i in range(runs):
        offline.append(bench_offline(2.0 if quick else 6.0, 50 if quick else 100))
        _log(progress, f"offline run {i + 1}: {offline[-1]}")
    chain = []
    for i in range(runs):
        chain.append(bench_chain(2.0 if quick else 6.0))
        _log(progress, f"chain run {i + 1}: {chain[-1]}")
    lock = {d: [] for d in DEPLOYMENTS}
    for d in DEPLOYMENTS:
        for i in range(runs):
            s = bench_stack(d, "lockstep", 1000, 1.0 if quick else 3.0, True, workdir)
            lock[d].append({"rtf": s.get("rtf", math.nan),
                            "bag_complete": s.get("bag_complete", math.nan)})
            _chained_keys(s, lock[d][-1])
            _log(progress, f"lockstep {d} run {i + 1}: rtf {s.get('rtf')}, bag complete "
                 f"{s.get('bag_complete')} {s.get('error', '')}")
    rates = {d: (QUICK_RATES if quick else FULL_RATES)[d] for d in
             (QUICK_DEPLOYMENTS if quick else DEPLOYMENTS)}
    deps = tuple(rates)
    real = {d: {r: [] for r in rates[d]} for d in deps}
    for d in deps:
        for r in rates[d]:
            for i in range(runs):
                if d == "separate":  # the same run, with the CPU of its processes (and
                    # the floor measured next to it: the machine's load moves it)
                    s = bench_separate_cpu(r, 2.0 if quick else 5.0, workdir,
                                           floor_n=500 if quick else 1000,
                                           floor_at_rate=True)
                    real[d][r].append({**_realtime_leaf(s), **cpu_leaf(s)})
                else:
                    s = bench_stack(d, "realtime", r, 2.0 if quick else 5.0, True, workdir)
                    real[d][r].append(_realtime_leaf(s))
                leaf = real[d][r][-1]
                _log(progress, f"realtime {d} {r} Hz run {i + 1}: on_time "
                     f"{leaf['on_time']}, within_two {leaf['within_two']}, rtf {leaf['rtf']}"
                     f", latency p50 {leaf['latency_ms']['p50']} ms, bag complete "
                     f"{leaf['bag_complete']} {leaf.get('error', '')}")
    spread = {}
    res["floor"], spread["floor"] = _median_tree(floors)
    res["offline"], spread["offline"] = _median_tree(offline)
    med, spr = _median_tree(chain)
    res["chain_us"], spread["chain_us"] = med["chain_us"], spr["chain_us"]
    res["python_chain_us"], spread["python_chain_us"] = (med["python_chain_us"],
                                                         spr["python_chain_us"])
    res["lockstep"], spread["lockstep"] = {}, {}
    for d in DEPLOYMENTS:
        res["lockstep"][d], spread["lockstep"][d] = _median_tree(lock[d])
    res["realtime"], spread["realtime"] = {}, {}
    for d in deps:
        res["realtime"][d], spread["realtime"][d] = {}, {}
        for r in rates[d]:
            res["realtime"][d][str(r)], spread["realtime"][d][str(r)] = _median_tree(
                real[d][r])
    if "separate" in real:
        res["cpu_fit"], spread["cpu_fit"] = separate_cpu_fit(real["separate"])
    res["spread"] = spread
    res["runs"] = runs
    return res


def separate_cpu_fit(runs_by_rate: dict) -> tuple[dict, dict]:
    """The per-process fit of the separate runs (``cpu_fit.separate``) and its spread.

    Parameters
    ----------
    runs_by_rate : dict
        rate [Hz] -> list of run leaves (:func:`flex_bench.cpu.cpu_leaf` keys).

    Returns
    -------
    fit, spread : dict
        ``{"separate": {"<lo>_<hi>": {process: {per_period_ms, constant_ms_per_s}}}}``
        for each pair of adjacent rates, fitted through every run of the two rates; the
        spread is ``[min, max]`` of the same fit through the i-th run of each rate.
    """
    from .cpu import fit_cpu

    rates = sorted(runs_by_rate, key=float)
    fit, spr = {}, {}
    for lo, hi in zip(rates, rates[1:], strict=False):
        key = f"{int(float(lo))}_{int(float(hi))}"
        fit[key] = fit_cpu([*runs_by_rate[lo], *runs_by_rate[hi]])
        rounds = [fit_cpu([a, b])
                  for a, b in zip(runs_by_rate[lo], runs_by_rate[hi], strict=False)]
        spr[key] = _median_tree(rounds)[1] if rounds else {}
    return {"separate": fit}, {"separate": spr}


def _f(v, fmt="{:.3g}"):
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return fmt.format(v)


def format_results(res: dict) -> str:
    """The benchmark as a Markdown table (medians, spread in brackets)."""
    sp = res["spread"]
    m = res["machine"]
    lines = [f"machine: {m['cores']} cores ({m['cpu']}), load {m['load_1_5_15'][0]:.2f}, "
             f"{res['runs']} run(s) each, {m['date']}", "",
             "| measure | value | spread |", "|---|---|---|"]
    fl = res["floor"]["one_hop_ms"]
    lines.append(f"| floor one hop p50 / p99 [ms] | {_f(fl['p50'])} / {_f(fl['p99'])} | "
                 f"{_f(sp['floor']['one_hop_ms']['p50'][0])}-"
                 f"{_f(sp['floor']['one_hop_ms']['p50'][1])} |")
    for key, label in (("publish_us", "publish"), ("receive_us", "receive")):
        for kind in ("typed", "raw"):
            v, spr = res["floor"].get(key, {}), sp["floor"].get(key, {})
            if kind in v:
                lines.append(f"| floor {label} CPU per message, {kind} [µs] | {_f(v[kind])} | "
                             f"{_f(spr[kind][0])}-{_f(spr[kind][1])} |")
    lines.append(f"| offline rtf | {_f(res['offline']['rtf'])} | "
                 f"{_f(sp['offline']['rtf'][0])}-{_f(sp['offline']['rtf'][1])} |")
    lines.append(f"| offline solve_ivp ratio | {_f(res['offline']['solve_ivp_ratio'])} | "
                 f"{_f(sp['offline']['solve_ivp_ratio'][0])}-"
                 f"{_f(sp['offline']['solve_ivp_ratio'][1])} |")
    lines.append(f"| control period (chain) CPU p50 [µs] | {_f(res['chain_us'])} | "
                 f"{_f(sp['chain_us'][0])}-{_f(sp['chain_us'][1])} (Python chain "
                 f"{_f(res['python_chain_us'])}) |")
    for d, v in res["lockstep"].items():
        lines.append(f"| lockstep {d} rtf (bag complete {_f(v['bag_complete'], '{:.4f}')}) | "
                     f"{_f(v['rtf'])} | {_f(sp['lockstep'][d]['rtf'][0])}"
                     f"-{_f(sp['lockstep'][d]['rtf'][1])} |")
    lines += ["", "| realtime | rate [Hz] | on_time | within_two | latency p50 / p99 / max "
              "[ms] | rtf | overruns | bag complete | CPU / floor (floor at the run's rate) "
              "per period [ms] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for d, rates in res["realtime"].items():
        for r, v in rates.items():
            lat = v["latency_ms"]
            cpu = (f"{_f(v['cpu_per_period_ms'])} / {_f(v['floor_ms'])}"
                   f" ({_f(v.get('floor_at_rate_ms', math.nan))} at rate)"
                   if "cpu_per_period_ms" in v else "-")
            lines.append(f"| {d} | {r} | {_f(v['on_time'], '{:.4f}')} | "
                         f"{_f(v['within_two'], '{:.4f}')} | {_f(lat['p50'])} / "
                         f"{_f(lat['p99'])} / {_f(lat['max'])} | {_f(v['rtf'], '{:.4f}')} | "
                         f"{_f(v['overruns'], '{:.0f}')} | "
                         f"{_f(v.get('bag_complete', math.nan), '{:.4f}')} | {cpu} |")
    lines += _format_process_cpu(res)
    return "\n".join(lines)


def _format_process_cpu(res: dict) -> list:
    """The separate deployment's CPU per process: per wall second at each rate, and the fit
    of a part per period plus a constant."""
    sep = res.get("realtime", {}).get("separate") or {}
    fits = res.get("cpu_fit", {}).get("separate") or {}
    if not sep:
        return []
    procs = list(next(iter(sep.values())).get("cpu_ms_per_s_by_process", {}))
    if not procs:
        return []
    head = " | ".join(f"{r} Hz [ms/s] (CPU / floor at rate per period [ms])" for r in sep)
    fit_head = " | ".join(f"{k.replace('_', '/')} Hz: per period [ms] / constant [ms/s]"
                          for k in fits)
    lines = ["", f"| separate: CPU per process | {head} | {fit_head} |",
             "|---|" + "---|" * (len(sep) + len(fits))]
    for p in [*procs, "total"]:
        cells = []
        for v in sep.values():
            keys = ("cpu_ms_per_s_by_process", "cpu_per_period_ms_by_process",
                    "floor_at_rate_ms_by_process")
            per_s, per_period, floor = (
                sum(v.get(k, {}).values()) if p == "total" else v.get(k, {}).get(p, math.nan)
                for k in keys)
            cells.append(f"{_f(per_s, '{:.0f}')} ({_f(per_period, '{:.2f}')} / "
                         f"{_f(floor, '{:.2f}')})")
        for f in fits.values():
            e = f.get(p, {})
            cells.append(f"{_f(e.get('per_period_ms', math.nan), '{:.3f}')} / "
                         f"{_f(e.get('constant_ms_per_s', math.nan), '{:.0f}')}")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines
