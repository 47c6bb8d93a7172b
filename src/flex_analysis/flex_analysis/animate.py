"""``flexarm bag animate``: the bending arm of a recorded run, as a GIF or MP4.

:func:`animate` reads the plant states of a bag's ``/joint_states`` (by joint name), samples
them at ``fps / speed`` frames per sim second and draws each frame with matplotlib (Agg
canvas, no pyplot, a private rc context): both links through their deflected points
(:func:`flex_plant_sim.shape.arm_points`, bending exaggerated ``exaggeration`` times, said in
the title), the hubs and the payload, the undeformed (rigid) arm at the same joint angles as
a faint ghost, the trace of the drawn tip so far, and the sim time with the true tip
deflections. The axes are equal and fixed over the whole animation (the box of everything
drawn). :func:`render_frame_png` draws one such frame to a PNG (docs/arm_frame.png).

GIFs are written with :class:`matplotlib.animation.PillowWriter` (Pillow comes with
matplotlib); MP4 with :class:`matplotlib.animation.FFMpegWriter`, only if ``ffmpeg`` is on
the PATH.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

__all__ = ["AXES_RECT", "DEFAULT_EXAGGERATION", "FIGURE_SIZE_IN", "AnimateError", "animate",
           "frame_rows", "render_frame_png"]

#: Default factor on the link deflections in the drawing (at true scale a 19 mm bend of a
#: 0.5 m link is about 5 pixels of a 450-pixel frame).
DEFAULT_EXAGGERATION = 5.0
#: Figure size (width, height) [in].
FIGURE_SIZE_IN = (5.0, 5.0)
#: The axes' box in figure fractions (left, bottom, width, height); the axis limits have
#: the same aspect ratio, so the data are drawn at equal scale in x and y.
AXES_RECT = (0.13, 0.09, 0.83, 0.81)
_GIF_DPI = 90
_PNG_DPI = 110
_POINTS_PER_LINK = 30
_COLORS = {"link1": "#1f4e9c", "link2": "#d35400", "joint": "#262626", "payload": "#c0392b",
           "rigid": "#8c8c8c", "trace": "#c0392b"}
_RC = {"font.size": 8, "axes.titlesize": 9, "axes.linewidth": 0.7, "legend.fontsize": 7,
       "grid.linestyle": ":", "grid.linewidth": 0.5, "savefig.bbox": None,
       "savefig.facecolor": "white", "figure.facecolor": "white"}


class AnimateError(ValueError):
    """A request that cannot be animated (bad output type, no ffmpeg, no states): one line
    (``flexarm bag animate`` prints it and exits with ``code``, 2)."""

    code = 2


@dataclasses.dataclass
class _Run:
    """The recorded plant states of a bag and the model to draw them with."""

    t: np.ndarray  # (N,) sim time [s]
    x: np.ndarray  # (N, nx)
    model: object


def _read_run(bag, params=None) -> _Run:
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import MessageError, stamp_to_ns
    from flex_plant_sim.interface import state_vector_from_msg
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.params import ArmParams

    reader = BagReader(bag)
    if "/joint_states" not in {t.name for t in reader.topics()}:
        raise AnimateError(f"bag {bag} has no /joint_states: nothing to animate")
    states, modes = {}, None
    for _, msg, _ in reader.decoded_messages(["/joint_states"]):
        if modes is None:
            modes = sum(1 for n in msg.name if n.startswith("link1_mode"))
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp in states:  # a resent state counts once
            continue
        try:
            states[stamp] = state_vector_from_msg(msg, modes)
        except MessageError:
            if all(map(math.isfinite, [*msg.position, *msg.velocity])):
                raise
            # the non-finite last state of a diverged run: nothing to draw
    if not states:
        raise AnimateError(f"bag {bag}: /joint_states holds no (finite) state: nothing to "
                           "animate")
    stamps = sorted(states)
    params = ArmParams(modes=modes) if params is None else params
    if params.modes != modes:
        params = dataclasses.replace(params, modes=modes)
    return _Run(np.array(stamps, dtype=np.int64) * 1e-9,
                np.array([states[s] for s in stamps]), ArmModel(params))


def _drawn_tips(model, x, scale):
    """Tip of the drawn arm (deflections times ``scale``) for every row of ``x`` [m]."""
    s, m, l = model.slices, model.m, model.params.length
    th, q = x[:, s["theta"]], scale * x[:, s["q"]]
    v1, v2 = q[:, :m] @ model.link1.phi_l, q[:, m:] @ model.link2.phi_l
    b2 = th[:, 0] + th[:, 1] + q[:, :m] @ model.link1.dphi_l
    c1, s1, c2, s2 = np.cos(th[:, 0]), np.sin(th[:, 0]), np.cos(b2), np.sin(b2)
    return np.stack([l * c1 - v1 * s1 + l * c2 - v2 * s2,
                     l * s1 + v1 * c1 + l * s2 + v2 * c2], axis=1)


def _limits(run, rows, scale):
    """Fixed axis limits (xmin, xmax, ymin, ymax) [m] holding the drawn arm of ``rows``
    and the origin, with the aspect ratio of the axes' box."""
    from flex_plant_sim.shape import arm_points, rigid_points

    pts = [np.zeros((1, 2)), _drawn_tips(run.model, run.x, scale)]
    for k in rows:
        pts.extend(arm_points(run.model, run.x[k], 8, scale))
        pts.extend(rigid_points(run.model, run.x[k]))
    pts = np.vstack(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.06 + 0.05 * float(np.max(hi - lo))
    lo, hi = lo - pad, hi + pad
    box = (AXES_RECT[2] * FIGURE_SIZE_IN[0]) / (AXES_RECT[3] * FIGURE_SIZE_IN[1])  # w / h
    w, h = hi - lo
    if w / h < box:
        grow = (box * h - w) / 2.0
        lo[0], hi[0] = lo[0] - grow, hi[0] + grow
    else:
        grow = (w / box - h) / 2.0
        lo[1], hi[1] = lo[1] - grow, hi[1] + grow
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def _figure(dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _styles():
    c = _COLORS
    return {
        "rigid": dict(color=c["rigid"], lw=1.2, ls="--", alpha=0.55, marker="o", ms=3,
                      label="rigid (same joint angles)", zorder=2),
        "trace": dict(color=c["trace"], lw=0.8, alpha=0.6, label="tip trace", zorder=3),
        "link1": dict(color=c["link1"], lw=3.2, solid_capstyle="round", label="link 1",
                      zorder=4),
        "link2": dict(color=c["link2"], lw=3.2, solid_capstyle="round", label="link 2",
                      zorder=4),
        "joints": dict(ls="none", marker="o", ms=7, color=c["joint"], zorder=5),
        "payload": dict(ls="none", marker="o", ms=9, color=c["payload"], zorder=6),
        "base": dict(ls="none", marker="s", ms=11, color=c["joint"], zorder=4.5),
    }


def _static_axes(fig, limits, title):
    """The axes of a frame with what never changes: limits, labels, title, grid, legend."""
    from matplotlib.lines import Line2D

    ax = fig.add_axes(AXES_RECT)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_autoscale_on(False)
    ax.set_xlabel("x [m]", labelpad=1)
    ax.set_ylabel("y [m]", labelpad=1)
    ax.set_title(title)
    ax.grid(True, zorder=0)
    st = _styles()
    ax.legend(handles=[Line2D([], [], **st[k]) for k in ("rigid", "trace", "link1", "link2")],
              loc="upper right", handlelength=1.8)
    return ax


class _Arm:
    """The artists of the arm on an axes, moved to a recorded state by :meth:`draw`."""

    def __init__(self, ax, run, scale):
        self.run, self.scale = run, scale
        self.tips = _drawn_tips(run.model, run.x, scale)
        st = _styles()
        self.lines = {k: ax.plot([], [], **st[k])[0] for k in st}
        self.lines["base"].set_data([0.0], [0.0])
        self.label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left",
                             family="monospace", fontsize=7.5, zorder=7,
                             bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.8",
                                       alpha=0.85))

    def draw(self, k):
        from flex_plant_sim.shape import arm_points, rigid_points

        run, model, ln = self.run, self.run.model, self.lines
        x = run.x[k]
        p1, p2 = arm_points(model, x, _POINTS_PER_LINK, self.scale)
        r1, r2 = rigid_points(model, x)
        ln["link1"].set_data(p1[:, 0], p1[:, 1])
        ln["link2"].set_data(p2[:, 0], p2[:, 1])
        ln["joints"].set_data([p1[0, 0], p1[-1, 0]], [p1[0, 1], p1[-1, 1]])
        ln["payload"].set_data([p2[-1, 0]], [p2[-1, 1]])
        ln["rigid"].set_data([0.0, r1[-1, 0], r2[-1, 0]], [0.0, r1[-1, 1], r2[-1, 1]])
        ln["trace"].set_data(self.tips[: k + 1, 0], self.tips[: k + 1, 1])
        v = 1e3 * model.tip_deflections(x)
        self.label.set_text(f"t = {run.t[k]:7.3f} s\n"
                            f"v1(l) = {v[0]:+6.1f} mm\nv2(l) = {v[1]:+6.1f} mm")


def _background_artist(rgba):
    """An artist pasting an RGBA image (top row first) of the figure's size at its origin,
    pixel for pixel (``figimage`` would resample it every frame)."""
    from matplotlib.artist import Artist

    class Background(Artist):
        def __init__(self):
            super().__init__()
            self.set_zorder(-1)
            self._rgba = np.ascontiguousarray(rgba[::-1])  # the renderer's rows go up

        def draw(self, renderer):
            gc = renderer.new_gc()
            renderer.draw_image(gc, 0, 0, self._rgba)
            gc.restore()

    return Background()


def _movie_figure(run, scale, limits, title, dpi):
    """A figure for the movie writers: the static axes rendered once into a background
    image, and above it a bare axes (same box and limits) with only the arm, so a frame
    draws a few lines and one text instead of ticks, labels and legend."""
    static = _figure(dpi)
    _static_axes(static, limits, title)
    static.canvas.draw()
    background = np.asarray(static.canvas.buffer_rgba()).copy()
    fig = _figure(dpi)
    fig.add_artist(_background_artist(background))
    ax = fig.add_axes(AXES_RECT)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_autoscale_on(False)
    ax.set_axis_off()
    return fig, _Arm(ax, run, scale)


def _title(bag, scale, title=None):
    how = "true shape" if scale == 1.0 else f"deflection ×{scale:g}"
    return f"{Path(bag).name if title is None else title}: {how}"


def _check_positive(value, name, allow_zero=False):
    v = float(value)
    if not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
        raise AnimateError(f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0,"
                           f" got {value!r}")
    return v


def _writer(out, fps):
    """The movie writer for ``out``'s suffix (before any work is done)."""
    from matplotlib import animation

    suffix = Path(out).suffix.lower()
    if suffix == ".gif":
        return _gif_writer_class()(fps=fps)
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise AnimateError(f"cannot write {out}: MP4 needs ffmpeg, which is not on the "
                               "PATH (install ffmpeg, or write a .gif)")
        # yuv420p (what players expect) needs even frame sizes: pad by a pixel if odd.
        return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=[
            "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p"])
    raise AnimateError(f"cannot write {out}: expected a .gif or .mp4 file name")


def _gif_writer_class():
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class GifWriter(PillowWriter):
        """PillowWriter keeping each frame as a palette image (a third of the memory)."""

        def grab_frame(self, **savefig_kwargs):
            super().grab_frame(**savefig_kwargs)
            frames = getattr(self, "_frames", None)
            if frames and frames[-1].mode == "RGB":
                frames[-1] = frames[-1].quantize(colors=255, method=Image.Quantize.FASTOCTREE)

    return GifWriter


def frame_rows(t, fps, speed):
    """Rows of the states shown by each frame: frame i shows sim time t0 + i·speed/fps.

    Parameters
    ----------
    t : ndarray (N,)
        Sim times of the states [s], increasing.
    fps : float
        Frames per second of the animation [1/s].
    speed : float
        Sim seconds per animation second.

    Returns
    -------
    ndarray of int
        ⌊(t_N − t_0)·fps/speed⌋ + 1 rows, each the state nearest its frame time.
    """
    span = float(t[-1] - t[0])
    n = int(math.floor(span * fps / speed + 1e-9)) + 1
    times = t[0] + np.arange(n) * (speed / fps)
    right = np.clip(np.searchsorted(t, times), 1, max(len(t) - 1, 1))
    left = right - 1
    if len(t) == 1:
        return np.zeros(n, dtype=int)
    nearer_left = (times - t[left]) <= (t[right] - times)
    return np.where(nearer_left, left, right)


def animate(bag, out, fps=25.0, speed=1.0, progress=None, params=None, *,
            exaggeration=DEFAULT_EXAGGERATION, dpi=_GIF_DPI, title=None) -> dict:
    """Render the deformed arm of a recorded run to a GIF or MP4.

    Parameters
    ----------
    bag : str or Path
        Bag folder or ``.mcap`` file holding ``/joint_states``.
    out : str or Path
        ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg) file to write; its folder is created.
    fps : float
        Frames per second of the animation [1/s].
    speed : float
        Sim seconds per second of animation (2 = twice as fast as real time).
    progress : callable, optional
        ``progress(done, total)`` after each frame.
    params : ArmParams, optional
        The recorded arm's parameters (default Table I); the modes per link are the bag's.
    exaggeration : float
        Factor on the link deflections in the drawing (>= 0; 1 = true shape).
    dpi : float
        Pixels per inch of the frames (the figure is :data:`FIGURE_SIZE_IN`).
    title : str, optional
        Start of the title (default the bag's name); the exaggeration is appended.

    Returns
    -------
    dict
        ``file`` (str), ``frames`` (⌊T·fps/speed⌋ + 1 for a recording spanning T sim
        seconds), ``sim_time_s`` (T [s]), ``exaggeration`` and ``limits_m`` (the fixed axis
        limits ``[xmin, xmax, ymin, ymax]`` [m]).

    Raises
    ------
    AnimateError (a ValueError)
        Not a .gif or .mp4 name, an MP4 without ffmpeg, a bad number, a bag without states.
    """
    import matplotlib

    fps = _check_positive(fps, "fps")
    speed = _check_positive(speed, "speed")
    scale = _check_positive(exaggeration, "exaggeration", allow_zero=True)
    writer = _writer(out, fps)
    run = _read_run(bag, params)
    rows = frame_rows(run.t, fps, speed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    limits = _limits(run, rows, scale)
    total = len(rows)
    with matplotlib.rc_context(_RC):
        fig, arm = _movie_figure(run, scale, limits, _title(bag, scale, title), dpi)
        with writer.saving(fig, str(out), dpi):
            for i, k in enumerate(rows):
                arm.draw(k)
                writer.grab_frame()
                if progress is not None:
                    progress(i + 1, total)
    return {"file": str(out), "frames": total, "sim_time_s": float(run.t[-1] - run.t[0]),
            "exaggeration": scale, "limits_m": list(limits)}


def render_frame_png(bag, t, out_png, *, exaggeration=DEFAULT_EXAGGERATION, params=None,
                     dpi=_PNG_DPI, title=None) -> dict:
    """Draw the arm of a recorded run at one sim time to a PNG (as a frame of :func:`animate`).

    Parameters
    ----------
    bag : str or Path
        Bag folder or ``.mcap`` file holding ``/joint_states``.
    t : float
        Sim time [s] within the recording; the nearest state is drawn (the tip trace up to
        it). The axis limits are those of the whole recording at 25 frames per second.
    out_png : str or Path
        PNG file to write; its folder is created.
    exaggeration : float
        Factor on the link deflections (1 = true shape).
    params : ArmParams, optional
        The recorded arm's parameters (default Table I).
    dpi : float
        Pixels per inch (the figure is :data:`FIGURE_SIZE_IN`).
    title : str, optional
        Start of the title (default the bag's name); the exaggeration is appended.

    Returns
    -------
    dict
        ``file``, ``t`` (the drawn state's sim time [s]), ``exaggeration``, ``limits_m``.
    """
    import matplotlib

    scale = _check_positive(exaggeration, "exaggeration", allow_zero=True)
    run = _read_run(bag, params)
    t = float(t)
    if not (math.isfinite(t) and run.t[0] - 1e-9 <= t <= run.t[-1] + 1e-9):
        raise AnimateError(f"t = {t!r} s is outside the recording "
                           f"[{run.t[0]:.3f}, {run.t[-1]:.3f}] s")
    k = int(np.argmin(np.abs(run.t - t)))
    limits = _limits(run, frame_rows(run.t, 25.0, 1.0), scale)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(_RC):
        fig = _figure(dpi)
        _Arm(_static_axes(fig, limits, _title(bag, scale, title)), run, scale).draw(k)
        fig.savefig(str(out_png), dpi=dpi, format="png")
    return {"file": str(out_png), "t": float(run.t[k]), "exaggeration": scale,
            "limits_m": list(limits)}
