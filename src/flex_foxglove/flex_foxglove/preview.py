"""The shipped Foxglove layout, read and drawn from a bag (a mock of its panels, not Foxglove).

:data:`LAYOUT` is ``config/foxglove_layout.json``: a 3D panel on ``/arm_markers`` (display
frame ``base``) and plots of message paths. This module reads that file the way the layout
is meant (:func:`layout_topics`, :func:`plot_paths`; the message-path subset the layout uses,
``/topic.field.field[index]``, by :func:`parse_path` and :func:`evaluate`) and
:func:`render_preview` draws each panel with matplotlib from a recorded bag, at the panels'
places in the layout's split tree, with a banner saying that it is a mock: no Foxglove runs
here. Because every path is evaluated on the recorded messages, drawing it also checks that
each plotted path resolves to data.

``python -m flex_foxglove.preview BAG --out FILE.png [--t S]`` draws one (the
docs/FOXGLOVE.md's picture).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

__all__ = ["LAYOUT", "evaluate", "layout_topics", "load_layout", "parse_path", "plot_paths",
           "render_preview"]

#: The shipped layout.
LAYOUT = Path(__file__).resolve().parents[1] / "config" / "foxglove_layout.json"
_PATH = re.compile(r"^(/[A-Za-z0-9_/]+)((?:\.[A-Za-z_]\w*(?:\[-?\d+\])?)+)$")
_FIELD = re.compile(r"\.([A-Za-z_]\w*)(?:\[(-?\d+)\])?")
BANNER = ("MOCK of the shipped Foxglove layout ({layout}), drawn with matplotlib from the "
          "recorded topics of {bag} at t = {t:.2f} s - not a screenshot of Foxglove")


def load_layout(path=LAYOUT) -> dict:
    """The layout JSON (``configById``, ``layout``, ...)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def parse_path(path: str):
    """``'/topic.a.b[1]'`` -> ``('/topic', [('a', None), ('b', 1)])``.

    Raises
    ------
    ValueError
        Not of that form (the layout uses no other message-path syntax).
    """
    m = _PATH.match(path)
    if not m:
        raise ValueError(f"message path {path!r}: expected /topic.field[.field][index]")
    fields = [(name, int(idx) if idx else None) for name, idx in _FIELD.findall(m.group(2))]
    return m.group(1), fields


def evaluate(msg, fields):
    """The value of parsed ``fields`` in a message (AttributeError/IndexError if absent)."""
    for name, idx in fields:
        msg = getattr(msg, name)
        if idx is not None:
            msg = msg[idx]
    return msg


def plot_paths(layout: dict) -> dict:
    """Plot panel id -> ``[(path, label), ...]``."""
    out = {}
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            out[pid] = [(p["value"], p.get("label", p["value"])) for p in cfg.get("paths", [])]
    return out


def layout_topics(layout: dict) -> set:
    """Every topic the layout names (3D panels' topics, plot paths' topics)."""
    topics = set()
    for pid, cfg in layout["configById"].items():
        if pid.startswith("3D!"):
            topics |= set(cfg.get("topics", {}))
    for paths in plot_paths(layout).values():
        topics |= {parse_path(p)[0] for p, _ in paths}
    return topics


def _rects(node, rect):
    """Panel id -> (left, bottom, width, height) of the layout's split tree in ``rect``."""
    if isinstance(node, str):
        return {node: rect}
    x, y, w, h = rect
    f = float(node.get("splitPercentage", 50.0)) / 100.0
    if node["direction"] == "row":  # first on the left
        a, b = (x, y, w * f, h), (x + w * f, y, w * (1 - f), h)
    else:  # column: first on top
        a, b = (x, y + h * (1 - f), w, h * f), (x, y, w, h * (1 - f))
    return {**_rects(node["first"], a), **_rects(node["second"], b)}


def _stamp_s(msg) -> float:
    st = msg.header.stamp
    return st.sec + st.nanosec * 1e-9


def render_preview(bag, out_png, t: float | None = None, layout_path=LAYOUT) -> dict:
    """Draw the layout's panels from a bag, up to sim time ``t`` (default: the end).

    Parameters
    ----------
    bag : path
        A recorded run's bag.
    out_png : path
        The PNG to write.
    t : float, optional
        Sim time [s] of the 3D panel's arm and the plots' right edge.
    layout_path : path
        The layout file.

    Returns
    -------
    dict
        ``file``, ``t``, and ``points``: plot path -> number of values drawn (each path of
        the layout must resolve on the bag's messages).

    Raises
    ------
    ValueError
        A plot path that resolves on no recorded message, or a bag without the 3D panel's
        topic before ``t``.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from flex_msgs_util.bag import BagReader

    layout = load_layout(layout_path)
    paths = plot_paths(layout)
    parsed = {p: parse_path(p) for series in paths.values() for p, _ in series}
    marker_topic = next(iter(layout["configById"]["3D!arm"]["topics"]))
    reader = BagReader(bag)
    wanted = sorted({topic for topic, _ in parsed.values()} | {marker_topic})
    series = {p: ([], []) for p in parsed}
    markers, end = None, 0.0
    for topic, msg, _ in reader.decoded_messages(wanted):
        ts = _stamp_s(msg) if topic != marker_topic else (
            _stamp_s(msg.markers[0]) if msg.markers else 0.0)
        if t is not None and ts > t + 1e-9:
            continue
        end = max(end, ts)
        if topic == marker_topic:
            markers = msg
            continue
        for p, (ptopic, fields) in parsed.items():
            if ptopic == topic:
                series[p][0].append(ts)
                series[p][1].append(float(evaluate(msg, fields)))
    empty = [p for p, (ts, _) in series.items() if not ts]
    if empty:
        raise ValueError(f"{bag}: no recorded values for the layout's path(s) {empty}")
    if markers is None:
        raise ValueError(f"{bag}: no {marker_topic} message before t = {t}")
    t = end if t is None else t
    fig = Figure(figsize=(13.0, 7.0), dpi=100)
    fig.text(0.5, 0.985, BANNER.format(layout=Path(layout_path).name, bag=Path(bag).name, t=t),
             ha="center", va="top", fontsize=8.5, color="#a03000")
    rects = _rects(layout["layout"], (0.0, 0.0, 1.0, 0.96))
    for pid, (x, y, w, h) in rects.items():
        ax = fig.add_axes((x + 0.05 * w + 0.02, y + 0.045 + 0.1 * h, w * 0.92 - 0.02,
                           h * 0.8 - 0.075))
        cfg = layout["configById"][pid]
        ax.set_title(cfg.get("title", pid), fontsize=8)
        ax.tick_params(labelsize=7)
        if pid.startswith("3D!"):
            _draw_markers(ax, markers)
            ax.set_xlabel(f"x in {cfg.get('followTf', '?')} [m]", fontsize=7)
            ax.set_ylabel("y [m]", fontsize=7)
            continue
        for p, label in paths[pid]:
            ax.plot(series[p][0], series[p][1], lw=0.9, label=label)
        ax.set_xlim(0.0, max(t, 1e-3))
        ax.grid(True, lw=0.4, ls=":")
        ax.legend(fontsize=7, loc="best")
        ax.set_xlabel("sim time (header.stamp) [s]", fontsize=7)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    return {"file": str(out_png), "t": t,
            "points": {p: len(v[0]) for p, v in series.items()}}


def _draw_markers(ax, array):
    """The MarkerArray in the xy plane: line strips as lines, spheres as dots (their colours
    and sizes)."""
    from visualization_msgs.msg import Marker

    for m in array.markers:
        color = (m.color.r, m.color.g, m.color.b, m.color.a)
        if m.type == Marker.SPHERE:
            pts = [(m.pose.position.x, m.pose.position.y)]
        else:
            pts = [(p.x, p.y) for p in m.points]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        if m.type == Marker.LINE_STRIP:
            ax.plot(xs, ys, color=color, lw=max(0.8, m.scale.x * 250))
        else:
            ax.scatter(xs, ys, color=color, s=(m.scale.x * 400) ** 2 / 4, zorder=3)
    ax.set_aspect("equal")
    ax.set_xlim(-0.35, 1.05)
    ax.set_ylim(-0.25, 1.05)
    ax.grid(True, lw=0.4, ls=":")


def main(argv=None) -> int:
    """``python -m flex_foxglove.preview BAG --out FILE.png [--t S]``."""
    ap = argparse.ArgumentParser(prog="python -m flex_foxglove.preview",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--out", default="foxglove_preview.png")
    ap.add_argument("--t", type=float, default=None, help="sim time [s] (default: the end)")
    a = ap.parse_args(argv)
    try:
        res = render_preview(a.bag, a.out, a.t)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {res['file']} (t = {res['t']:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
