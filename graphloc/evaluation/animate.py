"""The comparison as a replay (see ``replay`` for what is drawn), as an MP4 and a GIF.

- ``ReplayFigure.draw(t)`` draws the replay at log time ``t``: each estimate's marker where
  its newest state before ``t`` puts it, with the 3-sigma ellipse of that state, in a
  close-up that follows the vehicle over the reference; the overview of the whole drive;
  the error panel filled in up to ``t``; the time bar with the dropouts shaded.
- ``write_video`` draws it at ``fps`` frames per second of video, ``speedup`` seconds of log
  per second of video, into an MP4 (H.264 by the ffmpeg binary that the imageio-ffmpeg
  wheel ships: no system ffmpeg) and a smaller, slower GIF (Pillow, matplotlib's own).

The figure is built without pyplot (as in ``plots``) and drawn by Agg.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from graphloc.errors import ConfigError, GraphlocError
from graphloc.evaluation.replay import (
    MIN_HALF_VIEW,
    Replay,
    ellipse_3sigma,
    frame_times,
    nice_length,
)


class ReplayFigure:
    """The replay's figure. ``draw(t)`` moves everything to log time ``t``; ``render()``
    paints it into the Agg buffer (``frame()``: both, as an RGBA array).

    What does not move is drawn once and kept as a bitmap; each frame paints only the
    moving artists over it (blitting). Redrawing the whole figure, as matplotlib's
    animation writers do per frame, costs 0.6 s a frame here, mostly tick labels: the
    close-up, which follows the vehicle, has a scale bar instead of ticks.
    """

    def __init__(self, replay: Replay, span: tuple[float, float],
                 size: tuple[int, int] = (1280, 720), dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        from graphloc.evaluation.plots import WINDOW_STYLE, _colors

        self.replay, self.span = replay, span
        self.fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi, layout="constrained")
        self.canvas = FigureCanvasAgg(self.fig)
        grid = self.fig.add_gridspec(3, 2, height_ratios=[1, 1, 0.13], width_ratios=[1.3, 1])
        self.ax_map = self.fig.add_subplot(grid[0:2, 0])
        self.ax_all = self.fig.add_subplot(grid[0, 1])
        self.ax_err = self.fig.add_subplot(grid[1, 1])
        self.ax_bar = self.fig.add_subplot(grid[2, :])
        self.colors = dict(zip([tr.label for tr in replay.tracks], _colors(len(replay.tracks)),
                               strict=True))
        self.moving: list = []  # drawn every frame, in this order
        self._draw_still(WINDOW_STYLE)
        self._make_moving()
        self._views = self._view_sizes()
        self.canvas.draw()  # lay out once, then freeze: the panels must not move between
        self.fig.set_layout_engine("none")  # frames as tick labels change
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(self.fig.bbox)
        self.draw(span[0])

    def _add(self, artist: Any) -> Any:
        artist.set_animated(True)  # left out of the still bitmap
        self.moving.append(artist)
        return artist

    def _draw_still(self, window_style: dict) -> None:
        """The overview with the whole paths, the dropout shading, the axes, the legend."""
        ref, t0 = self.replay.reference, self.replay.t0
        handles = []
        if ref is not None:
            (line,) = self.ax_all.plot(ref[:, 1], ref[:, 2], color="0.2", lw=2.5, alpha=0.3,
                                       label="reference")
            handles.append(line)
        for tr in self.replay.tracks:
            self.ax_all.plot(*tr.xy.T, color=self.colors[tr.label], lw=0.8, alpha=0.4)
            handles.append(self.ax_all.plot([], [], self._shape(tr.label), ms=6, mec="k",
                                            mew=0.5, color=self.colors[tr.label],
                                            label=tr.label)[0])
        self.ax_all.set_aspect("equal", adjustable="datalim")
        self.ax_all.grid(True, alpha=0.3)
        self.ax_all.set_title("whole drive; the box is the close-up", fontsize="small")
        self.ax_all.legend(handles=handles, loc="best", fontsize="x-small", ncols=2,
                           framealpha=0.8)
        self.ax_map.set_xticks([])
        self.ax_map.set_yticks([])
        self.ax_map.set_xlabel("close-up, x east / y north; ellipses: 3 sigma", fontsize="small")
        for ax in (self.ax_err, self.ax_bar):
            for a, b in self.replay.windows:
                ax.axvspan(a - t0, b - t0, **window_style)
            ax.set_xlim(self.span[0] - t0, self.span[1] - t0)
        errors = [tr.err for tr in self.replay.tracks if len(tr.err)]
        e = np.concatenate(errors) if errors else np.zeros(0)
        e = e[np.isfinite(e) & (e > 0)]
        if e.size:  # the whole replay's range, fixed: the lines grow into it
            self.ax_err.set_yscale("log")
            self.ax_err.set_ylim(max(e.min(), 1e-3 * e.max()) / 2, 2 * e.max())
        self.ax_err.set_ylabel("horiz. error (m)")
        self.ax_err.grid(True, alpha=0.3)
        self.ax_bar.set_yticks([])
        self.ax_bar.set_xlabel(f"time since {t0:.3f} (s); dropouts shaded red", fontsize="small")

    @staticmethod
    def _shape(label: str) -> str:
        return "s" if label.endswith("(smoothed)") else "o"

    def _make_moving(self) -> None:
        from matplotlib.patches import Ellipse, Rectangle

        ref, t0 = self.replay.reference, self.replay.t0
        if ref is not None:  # in the close-up, which moves, so drawn every frame
            inside = np.zeros(len(ref), bool)
            for a, b in self.replay.windows:
                inside |= (ref[:, 0] >= a) & (ref[:, 0] <= b)
            self._add(self.ax_map.plot(ref[:, 1], ref[:, 2], color="0.2", lw=2.5,
                                       alpha=0.3)[0])
            self._add(self.ax_map.plot(ref[inside, 1], ref[inside, 2], ".", ms=4,
                                       color="tab:red")[0])
        self.markers, self.trails, self.ellipses, self.dots, self.err_lines = {}, {}, {}, {}, {}
        for tr in self.replay.tracks:
            c, label = self.colors[tr.label], tr.label
            self.trails[label] = self._add(self.ax_map.plot([], [], color=c, lw=1.2,
                                                            alpha=0.8)[0])
            self.ellipses[label] = self._add(self.ax_map.add_patch(
                Ellipse((0, 0), 0, 0, fill=False, ec=c, lw=1.3)))
        for tr in self.replay.tracks:  # markers over every trail and ellipse
            c, shape = self.colors[tr.label], self._shape(tr.label)
            self.markers[tr.label] = self._add(self.ax_map.plot([], [], shape, color=c, ms=8,
                                                                mec="k", mew=0.6)[0])
            self.dots[tr.label] = self._add(self.ax_all.plot([], [], shape, color=c, ms=4)[0])
            self.err_lines[tr.label] = self._add(self.ax_err.plot([], [], color=c, lw=1.1)[0])
        axes = self.ax_map.transAxes
        self.scale_bar = self._add(self.ax_map.plot([0.04, 0.2], [0.04, 0.04], color="k",
                                                    lw=3, transform=axes)[0])
        self.scale_text = self._add(self.ax_map.text(0.04, 0.06, "", transform=axes))
        self.clock = self._add(self.ax_map.text(0.02, 0.97, "", transform=axes, va="top",
                                                fontsize="large", weight="bold"))
        self.view_box = self._add(self.ax_all.add_patch(Rectangle((0, 0), 0, 0, fill=False,
                                                                  ec="k", lw=0.8)))
        self.err_cursor = self._add(self.ax_err.axvline(0, color="k", lw=0.8))
        self.bar_done = self._add(self.ax_bar.add_patch(Rectangle(
            (self.span[0] - t0, 0), 0, 1, transform=self.ax_bar.get_xaxis_transform(),
            color="tab:blue", alpha=0.35, lw=0)))
        self.bar_cursor = self._add(self.ax_bar.axvline(0, color="k", lw=1.5))

    def positions(self, t: float) -> dict[str, np.ndarray]:
        """Each track's position at log time ``t`` (its newest state then); hidden ones left
        out."""
        out = {}
        for tr in self.replay.tracks:
            i = tr.index_at(t)
            if i is not None:
                out[tr.label] = tr.xy[i]
        return out

    def _view_sizes(self) -> tuple[np.ndarray, np.ndarray]:
        """The close-up's half-height over time: the farthest marker from their median,
        with room, at least MIN_HALF_VIEW; the widest over +-2 s, so it eases in and out."""
        grid = np.arange(self.span[0] - 2.0, self.span[1] + 3.0, 1.0)
        need = np.full(len(grid), MIN_HALF_VIEW)
        for k, t in enumerate(grid):
            xy = np.array(list(self.positions(t).values()))
            if len(xy):
                far = np.max(np.linalg.norm(xy - np.median(xy, axis=0), axis=1))
                need[k] = max(MIN_HALF_VIEW, 1.3 * far)
        widest = np.array([need[max(k - 2, 0):k + 3].max() for k in range(len(need))])
        return grid, widest

    def draw(self, t: float) -> None:
        """Move every marker, ellipse, trail, panel and cursor to log time ``t``."""
        where = self.positions(t)
        for tr in self.replay.tracks:
            label, i = tr.label, tr.index_at(t)
            xy = ([tr.xy[i, 0]], [tr.xy[i, 1]]) if i is not None else ([], [])
            self.markers[label].set_data(*xy)
            self.dots[label].set_data(*xy)
            self.trails[label].set_data(*tr.xy[tr.t <= t].T)
            ell = self.ellipses[label]
            ell.set_visible(i is not None and tr.cov_xy is not None)
            if i is not None and tr.cov_xy is not None:  # visible
                ell.width, ell.height, ell.angle = ellipse_3sigma(tr.cov_xy[i])
                ell.set_center(tr.xy[i])
            done = tr.err_t <= t
            self.err_lines[label].set_data(tr.err_t[done] - self.replay.t0, tr.err[done])
        if where:  # the close-up follows the markers' median, on one scale for x and y
            centre = np.median(np.array(list(where.values())), axis=0)
            half = float(np.interp(t, *self._views))
            w, h = self.ax_map.get_position().size * self.fig.get_size_inches()
            half_x = half * w / h
            self.ax_map.set_xlim(centre[0] - half_x, centre[0] + half_x)
            self.ax_map.set_ylim(centre[1] - half, centre[1] + half)
            self.view_box.set_bounds(centre[0] - half_x, centre[1] - half, 2 * half_x, 2 * half)
            length = nice_length(0.25 * 2 * half_x)
            self.scale_bar.set_xdata([0.04, 0.04 + length / (2 * half_x)])
            self.scale_text.set_text(f"{length:g} m")
        x = t - self.replay.t0
        self.err_cursor.set_xdata([x, x])
        self.bar_cursor.set_xdata([x, x])
        self.bar_done.set_width(t - self.span[0])
        self.clock.set_text(f"t = {x:.1f} s")

    def render(self) -> None:
        """Paint the still bitmap, then the moving artists over it."""
        self.canvas.restore_region(self.background)
        for artist in self.moving:
            artist.axes.draw_artist(artist)

    def frame(self, t: float) -> np.ndarray:
        """The picture at log time ``t``: (height, width, 4) RGBA bytes."""
        self.draw(t)
        self.render()
        return np.asarray(self.canvas.buffer_rgba()).copy()


@dataclass
class Video:
    mp4: Path
    gif: Path | None
    frames: int
    fps: float
    size: tuple[int, int]
    span: tuple[float, float]  # absolute stamps
    speedup: float
    files: dict[str, str] = field(default_factory=dict)

    @property
    def seconds(self) -> float:
        return self.frames / self.fps


def ffmpeg_exe() -> str:
    """The ffmpeg binary of the imageio-ffmpeg wheel (an extra: ``graphloc[animate]``)."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise GraphlocError("the replay needs imageio-ffmpeg: pip install 'graphloc[animate]'",
                            key="--animate") from None
    return imageio_ffmpeg.get_ffmpeg_exe()


def write_video(
    replay: Replay,
    mp4: str | Path,
    gif: str | Path | None = None,
    *,
    speedup: float = 10.0,
    fps: float = 25.0,
    span: tuple[float, float] | None = None,
    size: tuple[int, int] = (1280, 720),
    gif_fps: float = 12.5,
    gif_width: int = 640,
    progress: Callable[[int, int], None] | None = None,
) -> Video:
    """Draw the replay over ``span`` (absolute stamps; default ``replay.default_span()``)
    into ``mp4`` (H.264, ``size`` pixels, both even) and, if given, ``gif`` (``gif_width``
    pixels wide, ``gif_fps``, at the same speed-up). ``progress(done, total)`` per frame."""
    if speedup <= 0 or fps <= 0:
        raise ConfigError("speed-up and frame rate must be > 0", key="--speed")
    if size[0] % 2 or size[1] % 2:
        raise ConfigError(f"{size[0]}x{size[1]}: H.264 needs an even width and height",
                          key="--size")
    ffmpeg_exe()  # says how to get it, before any drawing
    import imageio_ffmpeg

    span = replay.default_span() if span is None else span
    times = frame_times(span, speedup, fps)
    figure = ReplayFigure(replay, span, size)
    every = max(1, round(fps / gif_fps))  # the GIF keeps every n-th frame, at n / fps each
    gif_frames: list = []
    mp4 = Path(mp4)
    mp4.parent.mkdir(parents=True, exist_ok=True)
    # imageio-ffmpeg's writer takes the blitted Agg buffer as it is; matplotlib's own
    # FFMpegWriter.grab_frame would redraw the whole figure for each frame.
    encoder = imageio_ffmpeg.write_frames(str(mp4), size, pix_fmt_in="rgba", fps=fps,
                                          codec="libx264", macro_block_size=2,
                                          ffmpeg_log_level="error",
                                          output_params=["-preset", "veryfast"])
    encoder.send(None)  # starts ffmpeg
    try:
        for k, t in enumerate(times):
            rgba = figure.frame(float(t))
            encoder.send(rgba)
            if gif is not None and k % every == 0:
                gif_frames.append(_gif_frame(rgba, gif_width))
            if progress is not None:
                progress(k + 1, len(times))
    finally:
        encoder.close()
    if gif is not None:
        gif = Path(gif)
        gif_frames[0].save(gif, save_all=True, append_images=gif_frames[1:], loop=0,
                           duration=round(1000 * every / fps))
    video = Video(mp4, gif, len(times), fps, size, span, speedup)
    video.files = {"replay_mp4": str(mp4), **({"replay_gif": str(gif)} if gif else {})}
    return video


def _gif_frame(rgba: np.ndarray, width: int) -> Any:
    """A frame, ``width`` pixels wide, on a 64-colour palette (GIF has 256 at most).
    Bilinear and the fast octree: 40 ms a frame (Lanczos and median cut: 120)."""
    from PIL import Image

    image = Image.fromarray(rgba[..., :3])
    height = round(image.height * width / image.width)
    small = image.resize((width, height), Image.Resampling.BILINEAR, reducing_gap=2.0)
    return small.quantize(colors=64, method=Image.Quantize.FASTOCTREE)
