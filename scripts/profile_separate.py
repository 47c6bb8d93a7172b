#!/usr/bin/env python3
"""Where the separate deployment's CPU goes: the measurements of docs/PERFORMANCE.md.

Run with the worktree's interpreter (``.venv/bin/python scripts/profile_separate.py ...``)
and a private domain (``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).

``threads RUN_DIR``
    While a run of the run script goes on (``flexarm run --out RUN_DIR ...``), the CPU
    [ms per wall s] and the wake-ups (voluntary context switches) per second of every
    thread of every stack process, over a window that starts once the plant logged
    ``started``. Thread names: the process's own name is its main thread (the executor),
    ``dds.shm.*`` / ``dds.udp.*`` Fast DDS's receive threads (shared memory, UDP),
    ``dds.ev.*`` its event thread (heartbeats, acknacks, NACK suppression), ``dds.asyn.*``
    its asynchronous writer. CPU from ``/proc/<pid>/task/<tid>/schedstat`` (ns).
``cold``
    The same work (the trajectory node's answer to one state, in this process: read, sample,
    encode, publish to no subscriber) called back to back and after sleeps of 1-10 ms: its
    thread CPU time per call. No DDS traffic is involved; what grows with the sleep is the
    cost of cold caches on a shared machine.
``feed RATE SECONDS``
    A stand-in plant (node ``plant``): ``joint_states`` as serialized CDR at RATE Hz for
    SECONDS, counting the ``reference`` answers; to feed one node (``trajectory``) alone.
    ``--burst N`` sends N states back to back every N / RATE s (the same messages per
    second, fewer wake-ups). ``--pid PID``: the fed node's CPU and wake-ups per thread over
    the feed's middle (from 2 s after the start to 2 s before the end), as ``threads``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

# --------------------------------------------------------------------------- threads


def _run_dir(path: Path) -> Path:
    """The run folder: PATH itself, or the newest folder below it holding pids.txt."""
    if (path / "pids.txt").is_file():
        return path
    runs = sorted((p.parent for p in path.glob("*/pids.txt")), key=lambda p: p.stat().st_mtime)
    return runs[-1] if runs else path


def _pids(run: Path) -> dict:
    out = {}
    for line in (run / "pids.txt").read_text().splitlines():
        pid, name = line.split(maxsplit=1)
        if name != "process-group":
            out[name] = int(pid)
    return out


def thread_sample(pid: int) -> dict:
    """tid -> (name, CPU ns, voluntary context switches) of every thread of a process."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        base = Path(f"/proc/{pid}/task/{tid}")
        try:
            ns = int((base / "schedstat").read_text().split()[0])
            name = (base / "comm").read_text().strip()
            switches = next(int(line.split()[1]) for line in
                            (base / "status").read_text().splitlines()
                            if line.startswith("voluntary_ctxt_switches"))
        except (OSError, ValueError, StopIteration):
            continue
        out[int(tid)] = (name, ns, switches)
    return out


def thread_rows(first: dict, last: dict, wall: float) -> list[dict]:
    """Per thread between two :func:`thread_sample` calls ``wall`` seconds apart: CPU [ms
    per s] and wake-ups per second, the busiest first."""
    rows = []
    for tid, (comm, ns, sw) in last.items():
        _, ns0, sw0 = first.get(tid, (comm, 0, 0))
        rows.append({"thread": comm, "tid": tid, "cpu_ms_per_s": (ns - ns0) / wall / 1e6,
                     "wakeups_per_s": (sw - sw0) / wall})
    rows.sort(key=lambda r: -r["cpu_ms_per_s"])
    return rows


def cmd_threads(args) -> int:
    root = Path(args.run_dir)
    deadline = time.monotonic() + args.timeout
    while True:
        run = _run_dir(root)
        log = run / "logs" / "plant.log"
        if log.is_file() and "[plant]: started" in log.read_text(errors="replace"):
            break
        if time.monotonic() > deadline:
            print(f"error: no '[plant]: started' in {log} after {args.timeout:g} s",
                  file=sys.stderr)
            return 1
        time.sleep(0.05)
    time.sleep(args.delay)
    pids = _pids(run)
    t0, first = time.monotonic(), {n: thread_sample(p) for n, p in pids.items()}
    time.sleep(args.window)
    t1, last = time.monotonic(), {n: thread_sample(p) for n, p in pids.items()}
    wall = t1 - t0
    table = {}
    for name in pids:
        rows = thread_rows(first[name], last[name], wall)
        table[name] = rows
        total = sum(r["cpu_ms_per_s"] for r in rows)
        print(f"{name} (pid {pids[name]}): {total:.1f} ms/s, {len(rows)} threads")
        for r in rows:
            if r["cpu_ms_per_s"] >= 0.5:
                print(f"    {r['thread']:18s} {r['cpu_ms_per_s']:7.1f} ms/s "
                      f"{r['wakeups_per_s']:7.0f} wake-ups/s")
    if args.json:
        Path(args.json).write_text(json.dumps({"window_s": wall, "processes": table},
                                              indent=1))
    return 0


# --------------------------------------------------------------------------- cold


def cmd_cold(args) -> int:
    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter

    from flex_plant_sim.interface import StatePacker
    from flex_plant_sim.params import ArmParams
    from flex_trajectory.node import TrajectoryNode

    rclpy.init()
    node = TrajectoryNode(parameter_overrides=[Parameter("mode", value="realtime"),
                                               Parameter("control_period", value=0.001)])
    params = ArmParams()
    packer = StatePacker(params.modes, params.k_s)
    x, u = np.zeros(2 * (4 + 2 * params.modes)), np.zeros(2)
    k = 0
    try:
        for rnd in range(args.rounds):
            for gap_ms in args.gaps:
                times = []
                for _ in range(args.n):
                    if gap_ms:
                        time.sleep(gap_ms * 1e-3)
                    k += 1
                    data = packer.encode(x, u, k * 1_000_000)
                    t0 = time.thread_time_ns()
                    node._on_state(data)
                    times.append(time.thread_time_ns() - t0)
                us = np.asarray(times[args.n // 10:]) * 1e-3
                print(f"round {rnd} after {gap_ms:4.1f} ms asleep: p50 "
                      f"{np.percentile(us, 50):6.1f} us, p90 {np.percentile(us, 90):6.1f} us "
                      "of thread CPU per answer", flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- feed


def cmd_feed(args) -> int:
    import numpy as np
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from flex_msgs_util.node import make_executor
    from flex_msgs_util.qos import control_qos
    from flex_plant_sim.interface import StatePacker
    from flex_plant_sim.params import ArmParams

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("plant")
    params = ArmParams()
    packer = StatePacker(params.modes, params.k_s)
    pub = node.create_publisher(JointState, "joint_states", control_qos())
    got = [0]
    node.create_subscription(JointTrajectory, "reference",
                             lambda _m: got.__setitem__(0, got[0] + 1), control_qos(100),
                             raw=True)
    executor = make_executor("events")
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    sent = 0
    try:
        end = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)  # the subscriber's graph learns this node (its source guard)
        print("feeding", flush=True)
        watcher = None
        if args.pid:
            def watch():
                time.sleep(2.0)
                window = max(args.seconds - 4.0, 0.5)
                first = thread_sample(args.pid)
                time.sleep(window)
                rows = thread_rows(first, thread_sample(args.pid), window)
                print(f"pid {args.pid}: {sum(r['cpu_ms_per_s'] for r in rows):.1f} ms/s; "
                      + "; ".join(f"{r['thread']} {r['cpu_ms_per_s']:.1f} ms/s "
                                  f"{r['wakeups_per_s']:.0f} wake-ups/s" for r in rows
                                  if r["cpu_ms_per_s"] >= 0.5), flush=True)

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
        x, u = np.zeros(2 * (4 + 2 * params.modes)), np.zeros(2)
        period_ns = int(round(1e9 / args.rate))
        k0 = int(time.monotonic()) * 1_000_000_000  # stamps grow from feed to feed
        t = time.monotonic()
        stop_at = t + args.seconds
        while t < stop_at:
            t += args.burst / args.rate
            wait = t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            for _ in range(args.burst):
                pub.publish(packer.encode(x, u, k0 + sent * period_ns))
                sent += 1
        time.sleep(0.2)
        if watcher is not None:
            watcher.join(5.0)
    finally:
        stop.set()
        spinner.join(1.0)
        print(f"sent {sent} states, received {got[0]} references", flush=True)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("threads", help="CPU and wake-ups per thread of a running stack")
    p.add_argument("run_dir", help="the run's --out folder (or the run folder itself)")
    p.add_argument("--window", type=float, default=8.0, help="measured wall time [s]")
    p.add_argument("--delay", type=float, default=2.0,
                   help="wall time [s] after the plant's 'started' before the window")
    p.add_argument("--timeout", type=float, default=300.0,
                   help="give up after this long without 'started' [s]")
    p.add_argument("--json", default="", help="also write the table to this file")
    p.set_defaults(fn=cmd_threads)
    p = sub.add_parser("cold", help="the same work after sleeps of different lengths")
    p.add_argument("--gaps", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0, 10.0],
                   help="sleeps before each call [ms]")
    p.add_argument("--n", type=int, default=600, help="calls per sleep length")
    p.add_argument("--rounds", type=int, default=2)
    p.set_defaults(fn=cmd_cold)
    p = sub.add_parser("feed", help="a stand-in plant publishing joint_states")
    p.add_argument("rate", type=float, help="states per second [Hz]")
    p.add_argument("seconds", type=float, help="how long [s]")
    p.add_argument("--burst", type=int, default=1, help="states sent back to back")
    p.add_argument("--pid", type=int, default=0,
                   help="also the CPU per thread of this process (the fed node)")
    p.set_defaults(fn=cmd_feed)
    args = parser.parse_args(argv)
    for name, lo in (("rate", 1e-3), ("seconds", 1e-3), ("window", 1e-3), ("burst", 1),
                     ("n", 20), ("rounds", 1)):
        value = getattr(args, name, None)
        if value is not None and not value >= lo:
            parser.error(f"--{name}: expected >= {lo:g}, got {value}")
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
