"""The replay: a frame drawn at a known time puts every marker and 3-sigma ellipse where
hand computation says, the video decodes with the frame count and size asked for, and the
replay data survives its file."""

from __future__ import annotations

import numpy as np
import pytest

from graphloc.errors import GraphlocError
from graphloc.evaluation.animate import ReplayFigure, write_video
from graphloc.evaluation.replay import (
    MAX_HOLD,
    Replay,
    Track,
    ellipse_3sigma,
    frame_times,
    parse_span,
)

T0 = 1000.0  # the log's start


def _replay() -> Replay:
    """Two estimators 10 Hz over 0-20 s: "east" at x = 2 t, y = 0 with covariance
    diag(4, 1) m^2; "north" at x = 0, y = 30 + t with covariance [[2, 1], [1, 2]] m^2;
    GNSS withheld over 8-12 s; a reference at 1 Hz on the east track."""
    t = T0 + np.arange(0, 20.001, 0.1)
    s = t - T0
    east = Track("east", t, np.column_stack([2 * s, 0 * s]),
                 np.tile(np.diag([4.0, 1.0]), (len(t), 1, 1)), t[::10], 0.1 + 0.01 * s[::10])
    north = Track("north (smoothed)", t, np.column_stack([0 * s, 30 + s]),
                  np.tile([[2.0, 1.0], [1.0, 2.0]], (len(t), 1, 1)), t[::10], 0.2 + 0 * s[::10])
    ref_t = T0 + np.arange(0, 21.0)
    reference = np.column_stack([ref_t, 2 * (ref_t - T0), 0 * ref_t])
    return Replay([east, north], reference, [(T0 + 8, T0 + 12)], T0)


def test_ellipse_axes_are_three_sigma_along_the_eigenvectors():
    # diag(4, 1): sigma 2 m along x, 1 m along y -> full axes 12 m and 6 m, at 0 degrees.
    assert ellipse_3sigma(np.diag([4.0, 1.0])) == pytest.approx((12.0, 6.0, 0.0), abs=1e-9)
    # [[2, 1], [1, 2]]: eigenvalues 3 (along x = y) and 1 -> 6 sqrt(3), 6, at 45 degrees.
    w, h, angle = ellipse_3sigma(np.array([[2.0, 1.0], [1.0, 2.0]]))
    assert (w, h) == pytest.approx((6 * np.sqrt(3), 6.0))
    assert angle % 180 == pytest.approx(45.0)


def test_a_marker_shows_the_newest_state_and_hides_after_max_hold():
    east = _replay().tracks[0]
    assert east.index_at(T0 + 3.55) == 35  # the state of 3.5 s: what was known by 3.55 s
    assert east.index_at(T0 - 0.01) is None  # before its first state
    assert east.index_at(T0 + 20 + MAX_HOLD + 0.1) is None  # long silent: no estimate shown
    assert east.index_at(T0 + 20 + MAX_HOLD - 0.1) == len(east.t) - 1


def test_a_frame_at_a_known_time_puts_each_marker_at_its_position():
    replay = _replay()
    figure = ReplayFigure(replay, (T0, T0 + 20), size=(640, 360))
    rgba = figure.frame(T0 + 5.0)
    # By hand: at 5 s east is at (10, 0), north at (0, 35).
    expected = {"east": (10.0, 0.0), "north (smoothed)": (0.0, 35.0)}
    for label, xy in expected.items():
        x, y = figure.markers[label].get_data()
        assert (x[0], y[0]) == pytest.approx(xy, abs=1e-9)
        ellipse = figure.ellipses[label]
        assert ellipse.center == pytest.approx(xy, abs=1e-9)
        # And the picture has the marker's colour at that point of the close-up.
        px, py = figure.ax_map.transData.transform(xy)
        pixel = rgba[int(round(rgba.shape[0] - py)), int(round(px)), :3] / 255.0
        assert pixel == pytest.approx(figure.colors[label][:3], abs=0.06), label
    assert (figure.ellipses["east"].width, figure.ellipses["east"].height) == pytest.approx(
        (12.0, 6.0))
    # The error panel holds the errors measured up to 5 s (0..5 s at 1 Hz), not later ones.
    err_x, err_y = figure.err_lines["east"].get_data()
    np.testing.assert_allclose(err_x, np.arange(0, 6.0))
    np.testing.assert_allclose(err_y, 0.1 + 0.01 * np.arange(0, 6.0))
    # Both markers are inside the close-up.
    (x0, x1), (y0, y1) = figure.ax_map.get_xlim(), figure.ax_map.get_ylim()
    assert x0 < 0 < 10 < x1 and y0 < 0 < 35 < y1


def test_frame_times_and_the_default_span():
    np.testing.assert_allclose(frame_times((0.0, 10.0), speedup=2.0, fps=10.0),
                               np.arange(0, 10.0001, 0.2))
    # The dropout 8-12 s with 30 s either side, clipped to the states' 0-20 s.
    assert _replay().default_span() == (T0, T0 + 20)
    assert parse_span("2-7.5", T0) == (T0 + 2, T0 + 7.5)
    with pytest.raises(GraphlocError, match="--span"):
        parse_span("7-2", T0)


def test_the_replay_data_survives_its_file(tmp_path):
    replay = _replay()
    back = Replay.load(replay.save(tmp_path / "replay.npz"))
    assert [tr.label for tr in back.tracks] == ["east", "north (smoothed)"]
    assert back.windows == replay.windows and back.t0 == T0
    for a, b in zip(replay.tracks, back.tracks, strict=True):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_allclose(a.cov_xy, b.cov_xy, rtol=1e-6)  # stored as float32
        np.testing.assert_allclose(a.err, b.err, rtol=1e-6)
    np.testing.assert_array_equal(back.reference, replay.reference)
    with pytest.raises(GraphlocError, match="nope.npz"):
        Replay.load(tmp_path / "nope.npz")


def test_the_video_decodes_with_the_frames_and_size_asked_for(tmp_path):
    imageio_ffmpeg = pytest.importorskip(
        "imageio_ffmpeg", reason="the replay's ffmpeg: pip install 'graphloc[animate]'")
    from PIL import Image

    video = write_video(_replay(), tmp_path / "r.mp4", tmp_path / "r.gif", speedup=4.0,
                        fps=10.0, span=(T0 + 2, T0 + 12), size=(320, 180), gif_fps=5.0,
                        gif_width=160)
    # 10 s of log at 4x and 10 fps: a frame every 0.4 s of log, 0 to 10 s -> 26 frames.
    assert video.frames == 26 and video.seconds == pytest.approx(2.6)
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "r.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (320, 180)
    frames = list(reader)
    assert len(frames) == 26 and all(len(f) == 320 * 180 * 3 for f in frames)
    # The GIF keeps every second frame (10 fps -> 5 fps), 160 px wide, at 200 ms each.
    with Image.open(tmp_path / "r.gif") as gif:
        assert gif.n_frames == 13 and gif.size == (160, 90)
        assert gif.info["duration"] == 200
