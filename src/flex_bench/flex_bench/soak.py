"""``flexarm soak``: the real-time stack with the recorder for minutes; does anything grow?

Runs the stack through the run script (realtime, chained at 1 kHz, recorder on) for
``minutes`` of wall time, then stops it as Ctrl-C would, and samples the resident memory
(VmRSS) of every process of the run every ``sample_s`` seconds from the moment the plant
started (start-up is not growth). Afterwards it reads the bag: per wall minute, the command
latency on the wire (the DDS source time of ``torque_cmd`` stamped k minus that of
``joint_states`` stamped k) as p50/p99/max, and the states left without a command. Errors
are the plant's stale, future, resend, overrun and watchdog counts, every ERROR line in the
nodes' logs, and the run's outcome. A benchmark command (minutes), not a unit test.

Result (``--json``): ``{config, outcome, rss_mb: {process: {start, end, max, samples}},
rss_drift_mb: {process: end - start}, latency_ms_per_minute: [{minute, p50, p99, max, n,
unanswered}], errors: {...}, plant: {...}}``.
"""

from __future__ import annotations

import json
import os
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["format_soak", "run_soak"]


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _pids(run_dir: Path) -> dict:
    path = run_dir / "pids.txt"
    if not path.is_file():
        return {}
    rows = [line.split() for line in path.read_text().splitlines()]
    return {name: int(pid) for pid, name in rows if name != "process-group"}


def latency_per_minute(bag) -> list[dict]:
    """Wire latency of each command per wall minute, from the bag's publish times."""
    from mcap.reader import make_reader

    from flex_msgs_util.bag import header_stamp_ns

    state_pub, cmd_pub = {}, {}
    for path in sorted(Path(bag).glob("*.mcap")):
        with open(path, "rb") as fh:
            for _, channel, m in make_reader(fh).iter_messages(
                    topics=["/joint_states", "/torque_cmd"]):
                target = state_pub if channel.topic == "/joint_states" else cmd_pub
                stamp = header_stamp_ns(m.data)
                if stamp is not None and stamp not in target:
                    target[stamp] = m.publish_time
    t0 = min(state_pub.values()) if state_pub else 0
    per = {}
    for stamp, t_cmd in cmd_pub.items():
        t_state = state_pub.get(stamp)
        if t_state is not None:  # bucket by wall minute of the state's publication
            per.setdefault(int((t_state - t0) // 60e9), []).append((t_cmd - t_state) * 1e-6)
    missing = {}
    for stamp, t_state in state_pub.items():
        if stamp not in cmd_pub:
            minute = int((t_state - t0) // 60e9)
            missing[minute] = missing.get(minute, 0) + 1
    out = []
    for minute in sorted(set(per) | set(missing)):
        lat = np.asarray(per.get(minute, [np.nan]))
        out.append({"minute": minute, "p50": float(np.nanpercentile(lat, 50)),
                    "p99": float(np.nanpercentile(lat, 99)), "max": float(np.nanmax(lat)),
                    "n": int(np.isfinite(lat).sum()), "unanswered": missing.get(minute, 0)})
    return out


def _watch(thread, out, rss, sample_s, progress, wall, stop):
    """Sample the RSS of the run's processes every ``sample_s`` s while ``thread`` runs;
    stop the run ``wall`` seconds after it started."""
    t0 = time.monotonic()
    last = -sample_s
    started = False
    while thread.is_alive():
        now = time.monotonic() - t0
        if not started:  # the start values are taken once the run runs (imports, designs
            # and buffers of the start-up are not growth)
            logs = [out / "logs" / n for n in ("plant.log", "stack.log")]
            started = any(p.is_file() and "[plant]: started" in p.read_text(errors="replace")
                          for p in logs)
            if not started:
                thread.join(timeout=0.5)
                continue
            t0, now, last = time.monotonic(), 0.0, -sample_s
        if now >= wall and not stop.is_set():
            stop.set()  # the soak's time is up: stop the stack (bag finalised)
        if now - last >= sample_s:
            last = now
            for name, pid in _pids(out).items():
                mb = _rss_mb(pid)
                if mb is not None:
                    rss.setdefault(name, []).append((round(now, 1), mb))
            if progress and rss:
                total = sum(v[-1][1] for v in rss.values())
                print(f"soak: {now:6.0f} s wall, RSS total {total:.0f} MB", file=sys.stderr,
                      flush=True)
        thread.join(timeout=0.5)


def run_soak(minutes: float = 10.0, deployment: str = "chained", rate_hz: float = 1000.0,
             out_dir=None, sample_s: float = 10.0, progress: bool = True) -> dict:
    """Run the soak (see the module docstring) and return its result."""
    from flex_bringup.runner import RunError, run_experiment

    out = Path(out_dir or f"out/soak-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    wall = float(minutes) * 60.0
    duration = wall * 2.0  # sim time: more than the wall minutes can reach; stopped at `wall`
    result = {"config": {"minutes": minutes, "deployment": deployment, "rate_hz": rate_hz,
                         "run_dir": str(out)}}
    rss: dict[str, list] = {}
    box = {}
    stop = threading.Event()

    def run():
        try:
            box["bag"] = run_experiment("snhc", DEFAULT_GAINS, "realtime", duration, None, out,
                                        deployment=deployment, control_period=1.0 / rate_hz,
                                        timeout=wall + 600, progress=False,
                                        stop_event=stop)
        except RunError as exc:
            box["error"] = exc
        except KeyboardInterrupt:  # our own stop at the end of the soak
            box["stopped"] = True

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        _watch(thread, out, rss, sample_s, progress, wall, stop)
    except KeyboardInterrupt:
        stop.set()
        thread.join(timeout=60)
        result["error"] = "interrupted"
    if "error" in box:
        result["error"] = str(box["error"])
    result["rss_mb"] = {k: {"start": v[0][1], "end": v[-1][1], "max": max(m for _, m in v),
                            "samples": v} for k, v in rss.items()}
    result["rss_drift_mb"] = {k: v[-1][1] - v[0][1] for k, v in rss.items()}
    summary = out / "plant_summary.json"
    plant = json.loads(summary.read_text()) if summary.is_file() else {}
    result["plant"] = plant
    # "stopped": the soak ended the run at its time (expected); anything else is reported
    result["outcome"] = plant.get("outcome", "unknown")
    errors = {k: plant.get(k) for k in ("stale", "future", "resends", "overruns",
                                        "watchdog_trips")}
    log_errors = []
    for log in sorted((out / "logs").glob("*.log")):
        log_errors += [f"{log.stem}: {line}" for line in log.read_text(errors="replace")
                       .splitlines() if re.search(r"\[(ERROR|FATAL)\]", line)]
    errors["log_error_lines"] = log_errors
    result["errors"] = errors
    bag = out / "bag"
    result["latency_ms_per_minute"] = latency_per_minute(bag) if bag.is_dir() else []
    (out / "soak.json").write_text(json.dumps(result, indent=2, default=str))
    return result


def format_soak(r: dict) -> str:
    """The soak as a short report."""
    lines = [f"soak: {r['config']['minutes']:g} min, {r['config']['deployment']} at "
             f"{r['config']['rate_hz']:g} Hz: {r['outcome']}", "",
             "| process | RSS start [MB] | end [MB] | drift [MB] |", "|---|---|---|---|"]
    for name, v in r.get("rss_mb", {}).items():
        lines.append(f"| {name} | {v['start']:.1f} | {v['end']:.1f} | "
                     f"{v['end'] - v['start']:+.1f} |")
    lines += ["", "| minute | latency p50 [ms] | p99 | max | commands | unanswered |",
              "|---|---|---|---|---|---|"]
    for m in r.get("latency_ms_per_minute", []):
        lines.append(f"| {m['minute']} | {m['p50']:.3f} | {m['p99']:.3f} | {m['max']:.3f} | "
                     f"{m['n']} | {m['unanswered']} |")
    e = r.get("errors", {})
    lines += ["", "errors: " + ", ".join(f"{k} {v}" for k, v in e.items()
                                         if k != "log_error_lines")
              + f", ERROR log lines {len(e.get('log_error_lines', []))}"]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - the CLI is `flexarm soak`
    print(format_soak(run_soak(float(os.environ.get("SOAK_MINUTES", "1")))))
