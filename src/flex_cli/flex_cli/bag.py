"""``flexarm bag info|play|plot|reindex|animate`` and ``flexarm echo``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from flex_foxglove.options import add_foxglove_options, checked

from .common import UserError, add_common, note, subparser

__all__ = ["add_commands"]


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected finite seconds >= 0, got {text!r}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


class _Bar:
    """``label done/total`` on stderr, at most ten times a second (skipped with --quiet)."""

    def __init__(self, args, label):
        self.args, self.label, self.last = args, label, 0.0
        self.tty = sys.stderr.isatty()

    def __call__(self, done, total):
        now = time.monotonic()
        if getattr(self.args, "quiet", False) or (now - self.last < 0.1 and done < total):
            return
        if not self.tty and now - self.last < 2.0 and done < total:
            return
        self.last = now
        pct = 100.0 * done / total if total else 100.0
        line = f"{self.label}: {done}/{total} ({pct:5.1f} %)"
        sys.stderr.write(("\r" + line) if self.tty else line + "\n")
        if self.tty and done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def cmd_info(a) -> int:
    from flex_msgs_util import bag

    info = bag.bag_info(a.path)
    print(json.dumps(_jsonable(info), indent=2) if a.json else bag.format_bag_info(info))
    return 0


def _jsonable(obj):
    from flex_analysis.compare import to_jsonable

    return to_jsonable(obj)


def cmd_play(a) -> int:
    from flex_msgs_util import bag

    foxglove = checked(a)  # a port in use, a bad host: one line, exit 2, before anything
    kwargs = dict(topics=a.topics or None, rate=a.rate, loop=a.loop, clock=a.clock,
                  expect_subscribers=a.wait_for_subscribers,
                  subscriber_timeout=a.subscriber_timeout if a.wait_for_subscribers else None,
                  delay=a.delay, progress=_Bar(a, "play"))
    try:
        if foxglove is None:
            counts = bag.play(a.path, **kwargs)
        else:
            counts = _play_with_foxglove(a, foxglove, kwargs)
    except TimeoutError as exc:
        raise UserError(str(exc)) from None
    total = sum(counts.values())
    if a.json:
        print(json.dumps(counts, indent=2))
    else:
        print(f"played {total} messages on {len(counts)} topics: "
              + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


def _settled(predicate, seconds: float = 0.3):
    """A predicate that is true once ``predicate()`` has been true for ``seconds`` (the
    other side of a fresh DDS match completes meanwhile, so the first messages arrive)."""
    since = []

    def ready():
        if not predicate():
            since.clear()
            return False
        since[:] = since or [time.monotonic()]
        return time.monotonic() - since[0] >= seconds

    return ready


def _play_with_foxglove(a, foxglove, kwargs) -> dict:
    """Play the bag with a Foxglove bridge in this process: once a client watches a topic
    (at most ``--subscriber-timeout`` s, then anyway), like a live run."""
    import rclpy
    from rclpy.context import Context

    from flex_foxglove.bridge import serve
    from flex_msgs_util import bag

    bag.BagReader(a.path)  # a bad path stops here with one line, before any server starts
    port, host = foxglove
    context = Context()
    rclpy.init(context=context)
    try:
        with serve(context, port=port, host=host) as bridge:
            note(a, f"bag play: Foxglove bridge on {bridge.url}; playing once a client "
                 f"watches a topic (at most {a.subscriber_timeout:g} s, then anyway)")
            counts = bag.play(a.path, context=context, ready=_settled(bridge.watched),
                              ready_timeout=a.subscriber_timeout, **kwargs)
            note(a, f"bag play: Foxglove bridge {bridge.summary_line()}")
    finally:
        rclpy.try_shutdown(context=context)
    return counts


def cmd_plot(a) -> int:
    from flex_analysis import compare as report
    from flex_analysis.recording import bag_to_samples

    note(a, f"bag plot: reading {a.path}")
    samples = bag_to_samples(a.path)
    note(a, f"bag plot: {len(samples)} states; drawing")
    files = report.plot_figures({Path(a.path).resolve().name: samples}, Path(a.out))
    print(json.dumps([str(f) for f in files], indent=2) if a.json
          else "\n".join(str(f) for f in files))
    return 0


def cmd_reindex(a) -> int:
    from flex_msgs_util import bag

    res = bag.reindex(a.path)
    print(json.dumps(_jsonable(res), indent=2) if a.json else
          f"reindexed {a.path}: " + ", ".join(f"{k} {v}" for k, v in res.items()
                                              if not isinstance(v, dict | list)))
    return 0


def cmd_animate(a) -> int:
    from flex_analysis.animate import animate

    res = animate(a.path, a.out, fps=a.fps, speed=a.speed, progress=_Bar(a, "animate"))
    print(json.dumps(_jsonable(res), indent=2) if a.json else f"wrote {res['file']} "
          f"({res['frames']} frames)")
    return 0


def cmd_echo(a) -> int:
    from flex_msgs_util.echo import echo

    try:
        n = echo(a.topic, count=a.count, timeout=a.timeout)
    except TimeoutError as exc:
        import os

        raise UserError(f"{exc}; no publisher in domain {os.environ.get('ROS_DOMAIN_ID', 0)} "
                        "(is the stack running there? source the run's env.sh)") from None
    return 0 if n or a.count is None else 1


def add_commands(sub) -> None:
    """Register ``bag`` (with its own subcommands) and ``echo``."""
    p = subparser(sub, "bag", "inspect, replay, plot, repair or animate a recording")
    bsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    q = subparser(bsub, "info", "what is in a bag (like ros2 bag info)")
    q.add_argument("path", help="bag folder or .mcap file")
    add_common(q)
    q.set_defaults(func=cmd_info)

    q = subparser(bsub, "play", "republish a bag's messages with their recorded timing")
    q.add_argument("path", help="bag folder or .mcap file")
    q.add_argument("--rate", type=_positive, default=1.0, help="speed factor")
    q.add_argument("--loop", action="store_true", help="start over at the end")
    q.add_argument("--clock", action="store_true",
                   help="publish /clock with the recorded (sim) time")
    q.add_argument("--topics", nargs="*", metavar="TOPIC", help="only these topics")
    q.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="wait until every topic has N matched subscribers")
    q.add_argument("--subscriber-timeout", type=_positive, default=30.0, metavar="S",
                   help="give up waiting for the subscribers after S seconds (with "
                        "--foxglove: for a Foxglove client, then play anyway)")
    q.add_argument("--delay", type=_nonneg, default=0.0, metavar="S",
                   help="seconds to wait before the first message")
    add_foxglove_options(q, "the played messages")
    add_common(q)
    q.set_defaults(func=cmd_play)

    q = subparser(bsub, "plot", "the paper-style figures of a recorded run")
    q.add_argument("path", help="bag folder or .mcap file")
    q.add_argument("--out", default="out/bag_figures", metavar="DIR", help="figure folder")
    add_common(q)
    q.set_defaults(func=cmd_plot)

    q = subparser(bsub, "reindex", "rewrite an unfinished or truncated bag into a complete one")
    q.add_argument("path", help="bag folder or .mcap file")
    add_common(q)
    q.set_defaults(func=cmd_reindex)

    q = subparser(bsub, "animate", "render the bending arm over time to a GIF or MP4")
    q.add_argument("path", help="bag folder or .mcap file")
    q.add_argument("--out", default="arm.gif", metavar="FILE", help=".gif or .mp4 to write")
    q.add_argument("--fps", type=_positive, default=25.0, help="frames per second")
    q.add_argument("--speed", type=_positive, default=1.0,
                   help="sim seconds per second of animation")
    add_common(q)
    q.set_defaults(func=cmd_animate)

    p = subparser(sub, "echo", "print a live topic as YAML (same as `topic echo`)")
    p.add_argument("topic")
    p.add_argument("--count", type=_count, default=None, metavar="N",
                   help="stop after N messages (default: run until Ctrl-C)")
    p.add_argument("--timeout", type=_nonneg, default=None, metavar="S",
                   help="give up after S seconds")
    add_common(p, json_flag=False)
    p.set_defaults(func=cmd_echo)
