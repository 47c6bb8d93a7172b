"""``flexarm bag animate``: the GIF's frames show the recorded arm where it was."""

import math
import sys

import numpy as np
import pytest
from PIL import Image, ImageSequence

from flex_analysis.animate import (
    AXES_RECT,
    FIGURE_SIZE_IN,
    AnimateError,
    animate,
    frame_rows,
    render_frame_png,
)
from flex_plant_sim.model import ArmModel
from flex_plant_sim.shape import arm_points

DPI = 80
T_FROM, T_TO = 1.0, 1.5  # the recorded span [s]: link 1 bends most (19 mm) at 1.09 s
COLORS = {"link1": (0x1F, 0x4E, 0x9C), "link2": (0xD3, 0x54, 0x00),
          "payload": (0xC0, 0x39, 0x2B)}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A bag of the offline SCLC loop's states from 1.0 s to 1.5 s (recording started late)."""
    from flex_chain.closed_loop import build_stack, run_offline
    from flex_msgs_util.bag import BagWriter
    from flex_plant_sim.interface import StatePacker

    stack = build_stack("sclc")  # (SNHC builds its H∞ design: 10 s more)
    s = run_offline(stack, T_TO)
    assert s.outcome == "finished"
    keep = s.t >= T_FROM - 1e-9
    path = tmp_path_factory.mktemp("animate") / "snhc_bag"
    packer = StatePacker(s.modes, stack.params.k_s)
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for x, u, ns in zip(s.x[keep], s.u_applied[keep], s.stamps_ns[keep], strict=True):
            w.write_message("/joint_states", packer.pack(x, u, int(ns)), int(ns))
    return path, s.t[keep], s.x[keep], ArmModel(stack.params)


def frames_of(path):
    with Image.open(path) as im:
        durations = []
        frames = []
        for f in ImageSequence.Iterator(im):
            durations.append(f.info.get("duration"))
            frames.append(np.asarray(f.convert("RGB"), dtype=int))
    return frames, durations


def to_pixel(xy, limits, size_px):
    """(column, row) of base-frame points [m] in an image of the figure."""
    xy = np.atleast_2d(xy)
    w, h = size_px
    fx = AXES_RECT[0] + AXES_RECT[2] * (xy[:, 0] - limits[0]) / (limits[1] - limits[0])
    fy = AXES_RECT[1] + AXES_RECT[3] * (xy[:, 1] - limits[2]) / (limits[3] - limits[2])
    return np.stack([fx * w, (1.0 - fy) * h], axis=1)


def color_near(img, px, color, radius=3, tol=60):
    """Whether some pixel within ``radius`` of each (column, row) has about ``color``."""
    mask = np.abs(img - np.array(color)).sum(axis=2) < tol
    out = []
    for c, r in px:
        c0, r0 = int(round(c)), int(round(r))
        win = mask[max(r0 - radius, 0): r0 + radius + 1, max(c0 - radius, 0): c0 + radius + 1]
        out.append(bool(win.any()))
    return np.array(out)


def blob_centre(img, color, tol=60):
    rows, cols = np.nonzero(np.abs(img - np.array(color)).sum(axis=2) < tol)
    return np.array([cols.mean(), rows.mean()])


def check_arm_drawn(img, model, x, limits, scale):
    """The links' colours lie along the projected deflected links, not the other shapes."""
    size = (img.shape[1], img.shape[0])
    p1, p2 = arm_points(model, x, 41, scale)
    inner = slice(6, 35)  # away from the hub and payload markers
    assert color_near(img, to_pixel(p1[inner], limits, size), COLORS["link1"]).all()
    assert color_near(img, to_pixel(p2[inner], limits, size), COLORS["link2"]).all()
    assert color_near(img, to_pixel(p2[-1], limits, size), COLORS["payload"]).all()
    # The true shape (scale 1) and the rigid line are elsewhere: the drawing exaggerates.
    t2 = arm_points(model, x, 41, 1.0)[1]
    mid = slice(25, 35)
    assert np.linalg.norm(t2[mid] - p2[mid], axis=1).min() > 0.03
    assert not color_near(img, to_pixel(t2[mid], limits, size), COLORS["link2"]).any()
    rigid = x.copy()
    rigid[model.slices["q"]] = 0.0
    r2 = arm_points(model, rigid, 41)[1]
    assert not color_near(img, to_pixel(r2[mid], limits, size), COLORS["link2"]).any()


def test_gif_frames_match_the_duration_and_show_the_moving_arm(recorded, tmp_path):
    bag, t, x, model = recorded
    calls = []
    pyplot_before = "matplotlib.pyplot" in sys.modules
    res = animate(bag, tmp_path / "out" / "arm.gif", progress=lambda d, n: calls.append((d, n)),
                  dpi=DPI)
    assert set(res) >= {"file", "frames", "sim_time_s", "exaggeration"}
    assert res["exaggeration"] == 5.0
    assert math.isclose(res["sim_time_s"], T_TO - T_FROM, abs_tol=1e-9)
    n = math.floor(res["sim_time_s"] * 25.0 / 1.0 + 1e-9) + 1
    assert res["frames"] == n == 13
    assert calls == [(i, n) for i in range(1, n + 1)]
    frames, durations = frames_of(res["file"])
    assert len(frames) == n and set(durations) == {40}
    assert frames[0].shape == (FIGURE_SIZE_IN[1] * DPI, FIGURE_SIZE_IN[0] * DPI, 3)
    # The arm moves: every frame differs from the one before, the payload travels.
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        assert (np.abs(a - b).sum(axis=2) > 60).sum() > 50
    limits = res["limits_m"]
    size = (frames[0].shape[1], frames[0].shape[0])
    rows = frame_rows(t, 25.0, 1.0)
    assert rows[0] == 0 and math.isclose(t[rows[-1]], T_FROM + 12 * 0.04, abs_tol=1e-9)
    for i in (0, 6, n - 1):
        check_arm_drawn(frames[i], model, x[rows[i]], limits, 5.0)
    tips = [to_pixel(arm_points(model, x[rows[i]], 2, 5.0)[1][-1], limits, size)[0]
            for i in (0, n - 1)]
    seen = [blob_centre(frames[i], COLORS["payload"]) for i in (0, n - 1)]
    assert np.linalg.norm(tips[1] - tips[0]) > 40  # pixels
    # (the payload colour is also the trace's: the blob centre is near, not at, the tip)
    assert np.linalg.norm(seen[1] - seen[0]) > 30
    assert np.linalg.norm(seen[0] - tips[0]) < 6
    # The last frame's tip trace follows the drawn (exaggerated) tip, not the true one.
    last = frames[-1]
    reddish = (last[:, :, 0] > last[:, :, 1] + 40) & (last[:, :, 0] > last[:, :, 2] + 40)
    drawn = np.array([arm_points(model, x[k], 2, 5.0)[1][-1] for k in range(0, rows[-1], 5)])
    true = np.array([model.tip_position(x[k]) for k in range(0, rows[-1], 5)])
    # (true tips over 10 px from any drawn tip: clear of the trace and the payload's disc)
    d_px = to_pixel(true, limits, size)[:, None] - to_pixel(drawn, limits, size)[None]
    far = np.min(np.linalg.norm(d_px, axis=2), axis=1) > 10
    assert far.sum() > 10

    def near(mask, xy, radius=2):
        out = []
        for c, r in np.rint(to_pixel(xy, limits, size)).astype(int):
            out.append(mask[r - radius: r + radius + 1, c - radius: c + radius + 1].any())
        return np.array(out)

    assert near(reddish, drawn).all()
    assert not near(reddish, true[far]).any()
    # The base stays where the axes put the origin.
    base = to_pixel([0.0, 0.0], limits, size)[0]
    dark = np.abs(frames[0] - 0x26).sum(axis=2) < 40
    r0, c0 = int(round(base[1])), int(round(base[0]))
    assert dark[r0 - 2: r0 + 3, c0 - 2: c0 + 3].all()
    assert ("matplotlib.pyplot" in sys.modules) == pyplot_before  # no pyplot state


def test_speed_fps_and_exaggeration_options(recorded, tmp_path):
    bag, t, x, model = recorded
    res = animate(bag, tmp_path / "fast.gif", fps=10.0, speed=2.5, exaggeration=1.0, dpi=DPI)
    assert res["frames"] == math.floor(0.5 * 10.0 / 2.5 + 1e-9) + 1 == 3
    assert res["exaggeration"] == 1.0
    frames, durations = frames_of(res["file"])
    assert len(frames) == 3 and set(durations) == {100}
    # At true scale the link-2 colour is on the true shape of the last frame's state.
    k = frame_rows(t, 10.0, 2.5)[-1]
    assert math.isclose(t[k], T_FROM + 0.5, abs_tol=1e-9)
    size = (frames[-1].shape[1], frames[-1].shape[0])
    p2 = arm_points(model, x[k], 41, 1.0)[1][6:35]
    assert color_near(frames[-1], to_pixel(p2, res["limits_m"], size), COLORS["link2"]).all()


def test_mp4_without_ffmpeg_is_a_one_line_error(recorded, tmp_path, monkeypatch, capsys):
    from matplotlib import animation

    from flex_cli.main import main

    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    out = tmp_path / "arm.mp4"
    # Checked before any work: even a missing bag gives this error.
    with pytest.raises(ValueError, match="ffmpeg") as exc:
        animate(tmp_path / "no_such_bag", out)
    assert "\n" not in str(exc.value) and isinstance(exc.value, AnimateError)
    assert not out.exists()
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animate(recorded[0], tmp_path / "arm.avi")
    assert main(["bag", "animate", str(recorded[0]), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flexarm: error:") and "ffmpeg" in err[0]
    assert not out.exists()


def test_render_frame_png_draws_the_state_nearest_the_time(recorded, tmp_path):
    bag, t, x, model = recorded
    res = render_frame_png(bag, 1.0904, tmp_path / "png" / "frame.png", dpi=DPI)
    assert math.isclose(res["t"], 1.090, abs_tol=1e-9)
    k = int(np.argmin(np.abs(t - 1.0904)))
    with Image.open(res["file"]) as im:
        assert im.format == "PNG"
        img = np.asarray(im.convert("RGB"), dtype=int)
    check_arm_drawn(img, model, x[k], res["limits_m"], 5.0)
    with pytest.raises(ValueError, match="outside the recording"):
        render_frame_png(bag, 0.5, tmp_path / "early.png")


def test_frame_rows_pick_the_nearest_state():
    t = np.arange(0.0, 1.0001, 0.001) + 3.0
    rows = frame_rows(t, 25.0, 1.0)
    assert len(rows) == 26 and rows[0] == 0 and rows[-1] == len(t) - 1
    assert np.allclose(t[rows] - 3.0, np.arange(26) * 0.04, atol=1e-9)
    assert len(frame_rows(t, 30.0, 2.0)) == math.floor(1.0 * 30 / 2) + 1
    coarse = np.array([0.0, 0.1, 0.2])
    assert list(frame_rows(coarse, 25.0, 1.0)) == [0, 0, 1, 1, 2, 2]  # 0, .04, ... .2
    assert list(frame_rows(np.array([5.0]), 25.0, 1.0)) == [0]


def test_drawn_tip_trace_matches_the_drawn_arm(recorded):
    from flex_analysis.animate import _drawn_tips

    _, _, x, model = recorded
    rows = [0, 90, 300, len(x) - 1]
    for scale in (1.0, 5.0):
        tips = _drawn_tips(model, x[rows], scale)
        for k, tip in zip(rows, tips, strict=True):
            assert np.allclose(tip, arm_points(model, x[k], 2, scale)[1][-1], atol=1e-12)
    assert np.allclose(_drawn_tips(model, x[rows], 1.0),
                       [model.tip_position(x[k]) for k in rows], atol=1e-12)


def test_a_bag_without_states_cannot_be_animated(tmp_path):
    from flex_msgs_util.bag import BagWriter

    with BagWriter(tmp_path / "empty") as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    with pytest.raises(AnimateError, match="no .finite. state"):
        animate(tmp_path / "empty", tmp_path / "a.gif")
    with BagWriter(tmp_path / "other") as w:
        w.add_topic("/reference", "trajectory_msgs/msg/JointTrajectory")
    with pytest.raises(AnimateError, match="no /joint_states"):
        animate(tmp_path / "other", tmp_path / "a.gif")
    assert not (tmp_path / "a.gif").exists()
