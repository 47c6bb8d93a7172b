"""The real-time loop with the Foxglove bridge off and on: what watching costs the loop.

:func:`bench_bridge` runs the stack in real time (default: the chained deployment at
1 kHz, recorder on, as ``flexarm bench``'s ``realtime`` runs) through the run script, once
without the bridge (``off``) and once with it (``on``) and a client on this machine
subscribed to every channel the whole run (:class:`flex_foxglove.client.
FoxgloveClient`, standing in for the Foxglove app: the bridge's worst case, as it forwards
only what is watched). Each leaf has the keys of ``flexarm bench``'s real-time leaves
(``on_time``, ``within_two``, ``latency_ms.{p50, p99, max}``, ``rtf``, ``overruns``,
``jitter_p99_ms``, ``outcome``); ``on`` adds ``bridge``: the frames the client received and
what the bridge forwarded and dropped (its last log line). Self-contained, so
``flex_bench.suite`` can call it for its own keys (``realtime.chained.1000`` and
``...bridge_on``, say).

``python -m flex_bench.foxglove [--rate HZ] [--duration S] [--runs N]
[--deployment D] [--json]`` prints the table (or the JSON). Timings on a shared machine are
noisy: the runs alternate off/on, and each figure is the median over ``runs``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["bench_bridge", "format_bridge"]

_STOPPED = re.compile(r"stopped: forwarded (\d+) messages on (\d+) topics, dropped (\d+)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _leaf(summary: dict) -> dict:
    lat = summary.get("latency_ms", {})
    return {"on_time": summary.get("on_time"), "within_two": summary.get("within_two"),
            "latency_ms": {k: lat.get(k) for k in ("p50", "p99", "max")},
            "rtf": summary.get("rtf"), "overruns": summary.get("overruns"),
            "jitter_p99_ms": summary.get("jitter_ms", {}).get("p99"),
            "outcome": summary.get("outcome")}


class _Watcher:
    """A client that subscribes to every channel and reads until stopped (a thread)."""

    def __init__(self, port: int):
        self.port, self.frames, self.error = port, 0, ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        from flex_foxglove.client import FoxgloveClient

        client = None
        try:
            end = time.monotonic() + 300.0
            while client is None and not self._stop.is_set():
                try:
                    client = FoxgloveClient("127.0.0.1", self.port)
                except OSError:
                    if time.monotonic() > end:
                        raise
                    time.sleep(0.1)
            subscribed = set()
            while not self._stop.is_set() and not client.closed:
                new = set(client.channels) - subscribed
                if new:
                    client.poll(0.2)  # the SDK registers a channel just after advertising it
                    client.subscribe(sorted(new))
                    subscribed |= new
                client.poll(0.05)
                self.frames += len(client.messages)
                client.messages.clear()
        except Exception as exc:  # noqa: BLE001 - the server ends with the run
            self.error = " ".join(str(exc).split())
        finally:
            if client is not None:
                client.vanish()

    def stop(self) -> int:
        self._stop.set()
        self._thread.join(timeout=10.0)
        return self.frames


def _one(deployment, rate_hz, duration, workdir, bridge: bool) -> dict:
    from flex_bringup.runner import RunError, run_experiment

    out = Path(tempfile.mkdtemp(prefix=f"bridge-{'on' if bridge else 'off'}-", dir=workdir))
    port = _free_port() if bridge else None
    watcher = _Watcher(port) if bridge else None
    try:
        run_experiment("snhc", DEFAULT_GAINS, "realtime", duration, None, out,
                       deployment=deployment, control_period=1.0 / rate_hz, progress=False,
                       record=True,
                       timeout=120 + 60 * duration, foxglove=port)
    except RunError as exc:
        leaf = {"error": str(exc)}
    else:
        summary = out / "plant_summary.json"
        leaf = (_leaf(json.loads(summary.read_text())) if summary.is_file()
                else {"error": f"no {summary}"})
    if watcher is not None:
        frames = watcher.stop()
        log = out / "logs" / "foxglove_bridge.log"
        m = _STOPPED.search(log.read_text()) if log.is_file() else None
        leaf["bridge"] = {"client_frames": frames,
                          "forwarded": int(m.group(1)) if m else math.nan,
                          "topics": int(m.group(2)) if m else math.nan,
                          "dropped": int(m.group(3)) if m else math.nan}
    return leaf


def _median(leaves: list):
    first = leaves[0]
    if isinstance(first, dict):
        return {k: _median([lf.get(k) for lf in leaves]) for k in first}
    values = [v for v in leaves if isinstance(v, int | float) and not isinstance(v, bool)
              and not (isinstance(v, float) and math.isnan(v))]
    if not values:
        return leaves if len(leaves) > 1 else first
    return float(statistics.median(values))


def bench_bridge(rate_hz: float = 1000, duration: float = 5.0, runs: int = 1, *,
                 deployment: str = "chained", workdir=None, progress: bool = True) -> dict:
    """The real-time loop's figures with the bridge off and on (see the module docstring).

    Parameters
    ----------
    rate_hz : float
        Control rate [Hz].
    duration : float
        Sim time of each run [s].
    runs : int
        Runs of each (alternating off, on); leaves are medians.
    deployment : {'chained', 'composed', 'separate'}
    workdir : path, optional
        Where the runs' folders go (default a new temporary folder).
    progress : bool
        One line per run on stderr.

    Returns
    -------
    dict
        ``{"off": leaf, "on": leaf, "runs": {"off": [...], "on": [...]}, "machine":
        {cores, load_1_5_15}, "config": {...}}``.
    """
    from flex_bringup.domain import choose_domain

    workdir = Path(workdir or tempfile.mkdtemp(prefix="flexarm-bench-bridge-"))
    if not os.environ.get("ROS_DOMAIN_ID"):
        os.environ["ROS_DOMAIN_ID"] = str(choose_domain(None))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["FLEXARM_DOMAIN_CHECKED"] = "1"
    per = {"off": [], "on": []}
    for i in range(int(runs)):
        for key in ("off", "on"):
            per[key].append(_one(deployment, rate_hz, duration, workdir, key == "on"))
            if progress:
                leaf = per[key][-1]
                print(f"bench bridge {key} run {i + 1}: on_time {leaf.get('on_time')}, rtf "
                      f"{leaf.get('rtf')}, latency p99 {leaf.get('latency_ms', {}).get('p99')}"
                      f" ms, {leaf.get('bridge', '')} {leaf.get('error', '')}",
                      file=sys.stderr, flush=True)
    ok = {k: [lf for lf in v if "error" not in lf] or v for k, v in per.items()}
    return {"off": _median(ok["off"]), "on": _median(ok["on"]), "runs": per,
            "machine": {"cores": os.cpu_count(), "load_1_5_15": list(os.getloadavg())},
            "config": {"deployment": deployment, "rate_hz": rate_hz, "duration_s": duration,
                       "runs": runs}}


def _f(v, fmt="{:.3g}"):
    return "-" if not isinstance(v, int | float) or (isinstance(v, float) and math.isnan(v)) \
        else fmt.format(v)


def format_bridge(res: dict) -> str:
    """The result as a Markdown table."""
    c = res["config"]
    lines = [f"{c['deployment']} realtime {c['rate_hz']:g} Hz, {c['duration_s']:g} s, "
             f"{c['runs']} run(s), load {res['machine']['load_1_5_15'][0]:.2f}", "",
             "| bridge | on_time | within_two | latency p50 / p99 / max [ms] | rtf | overruns "
             "| jitter p99 [ms] | client frames | forwarded | dropped |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for key in ("off", "on"):
        v = res[key]
        lat = v.get("latency_ms", {})
        b = v.get("bridge", {})
        lines.append(f"| {key} | {_f(v.get('on_time'), '{:.4f}')} | "
                     f"{_f(v.get('within_two'), '{:.4f}')} | {_f(lat.get('p50'))} / "
                     f"{_f(lat.get('p99'))} / {_f(lat.get('max'))} | "
                     f"{_f(v.get('rtf'), '{:.3f}')} | {_f(v.get('overruns'), '{:.0f}')} | "
                     f"{_f(v.get('jitter_p99_ms'))} | {_f(b.get('client_frames'), '{:.0f}')} "
                     f"| {_f(b.get('forwarded'), '{:.0f}')} | {_f(b.get('dropped'), '{:.0f}')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``python -m flex_bench.foxglove``: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m flex_bench.foxglove",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]")
    ap.add_argument("--duration", type=float, default=5.0, help="sim s per run")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--deployment", default="chained",
                    choices=("chained", "composed", "separate"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = bench_bridge(a.rate, a.duration, a.runs, deployment=a.deployment)
    print(json.dumps(res, indent=2, default=str) if a.json else format_bridge(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
