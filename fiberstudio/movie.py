"""Movies of a packing and turntables of a state, rendered off-screen (no display, no Qt).

* :class:`MovieWriter` writes frames to an MP4 (H.264 through imageio-ffmpeg, which ships its own ffmpeg) or a
  GIF (Pillow), chosen by the file's suffix. Frames go to a temporary file next to the target, renamed onto it
  when the movie is complete: a failure or an interrupt never leaves a half-written file under the target's
  name.
* :class:`FrameRenderer` holds one off-screen plotter and one `fiberstudio.scene.Scene` for a whole movie:
  between frames the centres, radii and per-ball values are written into the scene's arrays in place
  (``Scene.update``: ``points[:] = ...`` then ``Modified()``; the tube mesh is rewritten in place, its topology
  kept). The camera is fitted once, to the first frame. Lines of text (step, forces, volume fraction, the
  round) are drawn over the picture.
* :class:`MovieObserver` is a `engine.runner.Observer`: it writes a frame when the first round starts (the
  initial state) and after every K-th step, so a run of S steps from step 0 gives ``S // K + 1`` frames (a
  resumed run starts with its first step); the schedule's rounds are named in a banner as they start.
* :func:`write_turntable`: a camera orbit of one state about the window's vertical axis.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engine.errors import ConfigError
from engine.files import temporary_path
from engine.runner import Observer, Runner
from engine.system import FiberSystem
from fiberstudio.outputs import check_target
from fiberstudio.progress import ProgressBar

__all__ = ["DEFAULT_FPS", "MOVIE_SUFFIXES", "FrameRenderer", "MovieObserver", "MovieWriter", "RenderOptions",
           "check_every", "check_movie_path", "write_turntable"]

#: file name suffix (lower case) -> movie format
MOVIE_SUFFIXES = {".mp4": "mp4", ".gif": "gif"}
DEFAULT_FPS = 10.0
#: H.264 quality of imageio-ffmpeg (0-10; 10 best)
MP4_QUALITY = 7
#: frames a round's banner stays on after the round started
BANNER_FRAMES = 8
#: above this many balls a movie's tubes have 8 sides and rings about 1.5 radii apart (`movie_detail`)
MOVIE_DETAIL_BALLS = 10_000
TEXT_COLOR = (0.08, 0.08, 0.08)
BANNER_COLOR = (0.75, 0.1, 0.1)


# ---------------------------------------------------------------------------------------------- validation
def check_movie_path(path: str | os.PathLike[str], key: str = "movie") -> str:
    """The movie format (``"mp4"`` or ``"gif"``) of a writable target, else ``ConfigError(key, ...)``.

    Checked before any work: the suffix, that the folder exists and takes a new file, that the target is
    not a directory.
    """
    p = Path(path)
    fmt = MOVIE_SUFFIXES.get(p.suffix.lower())
    if fmt is None:
        what = f"unsupported movie format {p.suffix!r}" if p.suffix else "no movie suffix"
        raise ConfigError(key, str(path), f"{what}; name the file .mp4 or .gif")
    check_target(path, key=key, probe=True)
    return fmt


def check_every(every: Any, key: str = "movie-every") -> int:
    """``every`` as an int >= 1, else ``ConfigError(key, ...)``."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or int(every) < 1:
        raise ConfigError(key, every, "must be an integer >= 1 (a frame every K steps)")
    return int(every)


def check_fps(fps: Any, key: str = "fps") -> float:
    """``fps`` as a float in (0, 100], else ``ConfigError(key, ...)``."""
    try:
        v = float(fps)
    except (TypeError, ValueError):
        v = math.nan
    if not (0.0 < v <= 100.0):
        raise ConfigError(key, fps, "must be a number of frames per second in (0, 100]")
    return v


# -------------------------------------------------------------------------------------------------- writer
class MovieWriter:
    """Frames to an MP4 or GIF file, written atomically.

    Parameters
    ----------
    path : str or Path
        Target ``.mp4`` or ``.gif``; checked at once (`check_movie_path`).
    fps : float
        Frames per second.
    key : str
        Key of the one-line errors (``error: <key>: <reason>``).

    Every frame takes the size of the first; a frame of another size is cropped or padded (white). MP4 frames
    with an odd side get one white row or column (H.264 wants even sizes). Use as a context manager: an
    exception inside aborts the movie (the temporary file is removed), a normal exit completes it.
    """

    def __init__(self, path: str | os.PathLike[str], fps: float = DEFAULT_FPS, key: str = "movie") -> None:
        self.key = key
        self.fmt = check_movie_path(path, key)
        self.path = Path(path)
        self.fps = check_fps(fps)
        self.tmp = temporary_path(self.path, self.path.suffix.lower())
        self.n_frames = 0
        self.size: tuple[int, int] | None = None  # (width, height) of the frames written
        self._writer: Any = None
        self._closed = False
        self.aborted = False

    def _open(self) -> None:
        import imageio.v2 as iio

        if self.fmt == "mp4":
            self._writer = iio.get_writer(str(self.tmp), format="FFMPEG", mode="I", fps=self.fps, codec="libx264",
                                          quality=MP4_QUALITY, pixelformat="yuv420p", macro_block_size=2,
                                          ffmpeg_log_level="error")
        else:
            # Pillow's GIF writer: duration per frame in ms, loop forever
            self._writer = iio.get_writer(str(self.tmp), format="GIF", mode="I", duration=1000.0 / self.fps,
                                          loop=0)

    def _fit(self, img: np.ndarray) -> np.ndarray:
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[2] < 3:
            raise ValueError(f"a frame must be an (h, w, 3) image, got shape {img.shape}")
        img = np.ascontiguousarray(img[..., :3], dtype=np.uint8)
        if self.size is None:
            h, w = img.shape[:2]
            if self.fmt == "mp4":
                w, h = w + w % 2, h + h % 2
            self.size = (w, h)
        w, h = self.size
        if img.shape[:2] != (h, w):
            out = np.full((h, w, 3), 255, dtype=np.uint8)
            hh, ww = min(h, img.shape[0]), min(w, img.shape[1])
            out[:hh, :ww] = img[:hh, :ww]
            img = out
        return img

    def append(self, img: np.ndarray) -> None:
        """Add one (h, w, 3) uint8 frame (top row first).

        Raises
        ------
        ConfigError
            The movie cannot be written (a full disk, the encoder failed); the temporary file is removed.
        """
        if self._closed:
            raise RuntimeError("the movie is closed")
        frame = self._fit(img)
        try:
            if self._writer is None:
                self._open()
            self._writer.append_data(frame)
        except Exception as e:  # imageio/ffmpeg raise OSError, RuntimeError or their own errors
            self.abort()
            raise ConfigError(self.key, None, f"cannot write {str(self.path)!r}: {_one_line(e)}") from None
        self.n_frames += 1

    def close(self) -> Path:
        """Complete the movie and rename it onto the target; returns the target's path.

        Raises
        ------
        ConfigError
            No frame was written, or the encoder failed (nothing is left at the target then).
        """
        if self.aborted:
            raise ConfigError(self.key, str(self.path), "the movie was abandoned after an error; nothing written")
        if self._closed:
            return self.path
        if self.n_frames == 0:
            self.abort()
            raise ConfigError(self.key, str(self.path), "no frame to write")
        try:
            self._writer.close()
            self._writer = None
            os.replace(self.tmp, self.path)
        except Exception as e:
            self.abort()
            raise ConfigError(self.key, None, f"cannot write {str(self.path)!r}: {_one_line(e)}") from None
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Give up: close the encoder and remove the temporary file (the target is left as it was)."""
        self._closed = self.aborted = True
        w, self._writer = self._writer, None
        if w is not None:
            with contextlib.suppress(Exception):
                w.close()
        with contextlib.suppress(OSError):
            self.tmp.unlink()

    def __enter__(self) -> MovieWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1] if text else ''}".strip().rstrip(":")


# ------------------------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class RenderOptions:
    """The camera and colour options of ``fiberstudio render``, for movies and batches."""

    color_by: str = "fiber"
    mode: str = "unwrapped"
    size: tuple[int, int] = (640, 480)
    view: str = "iso"
    balls: bool = False
    parallel: bool = False
    background: str = "white"

    def checked(self) -> RenderOptions:
        """The options, validated (``ConfigError`` keyed ``color_by``, ``mode``, ``view`` or ``size``)."""
        from fiberstudio.jobs.render import check_size, check_view
        from fiberstudio.scene import check_color_by, check_mode

        check_color_by(self.color_by)
        check_mode(self.mode)
        check_view(self.view)
        check_size(self.size)
        return self


def movie_detail(system: FiberSystem) -> tuple[int, int]:
    """Tube sides and ring stride of a movie frame (those of the GUI's live view)."""
    from fiberstudio.tubes import ring_stride

    if system.n_balls <= MOVIE_DETAIL_BALLS:
        return 12, 1
    d = np.asarray(system.d_orig, dtype=np.float64)
    d = d[d > 0]  # bond lengths (0 where a fiber ends)
    return 8, ring_stride(float(np.median(system.r)), float(np.median(d)) if d.size else 0.0, apart=1.5)


class FrameRenderer:
    """One off-screen plotter and scene for a series of frames of the same fibers.

    Parameters
    ----------
    system : FiberSystem
        The fibers (their topology is kept; `frame` moves them).
    options : RenderOptions
    bounds : sequence of 6 floats, optional
        What the camera is fitted to (default: the scene's bounds at the first frame, window included).
    n_sides : int, optional
        Tube sides. Default: as the GUI's live view, 12 sides with a ring at every ball, and above
        `MOVIE_DETAIL_BALLS` balls 8 sides with rings about 1.5 radii apart (a quarter of the triangles, the
        same look at the scale a whole window is seen at).
    multi_samples : int, default 0
        Multisample anti-aliasing. Off for movies: under software OpenGL (llvmpipe) the default 8 samples
        make a frame of 20,000 balls cost 4 times as much (385 against 95 ms at 640 x 480). Galleries ask for
        pyvista's default (None), as ``fiberstudio render`` uses.
    """

    def __init__(self, system: FiberSystem, options: RenderOptions = RenderOptions(), *,
                 bounds: Sequence[float] | None = None, n_sides: int | None = None,
                 multi_samples: int | None = 0, overlap: np.ndarray | None = None,
                 force: np.ndarray | None = None) -> None:
        import pyvista as pv
        from vtkmodules.vtkRenderingCore import vtkTextActor

        from fiberstudio.jobs.render import rendering_problem
        from fiberstudio.scene import Scene

        self.options = options.checked()
        problem = rendering_problem()
        if problem:
            raise RuntimeError(problem)
        sides, stride = (n_sides, 1) if n_sides is not None else movie_detail(system)
        o = self.options
        self.scene = Scene(system, color_by=o.color_by, mode=o.mode, balls=o.balls, overlap=overlap, force=force,
                           n_sides=sides, ring_stride=stride)
        w, h = o.size
        self.plotter = pv.Plotter(off_screen=True, window_size=(w, h), lighting="none")
        if multi_samples is not None:
            self.plotter.render_window.SetMultiSamples(int(multi_samples))
        self.plotter.add_light(pv.Light(light_type="headlight", intensity=1.0))
        self.plotter.set_background(o.background)
        self.scene.add_to(self.plotter)
        self._fit_camera(bounds)
        font = max(10, min(22, int(round(h / 32))))
        self.font_size = font
        self.text = vtkTextActor()
        self.banner = vtkTextActor()
        for actor, color, bold in ((self.text, TEXT_COLOR, False), (self.banner, BANNER_COLOR, True)):
            tp = actor.GetTextProperty()
            tp.SetFontSize(font)
            tp.SetColor(*color)
            tp.SetBold(bold)
            tp.SetFontFamilyToArial()
            tp.SetBackgroundColor(1.0, 1.0, 1.0)
            tp.SetBackgroundOpacity(0.75)
            actor.SetInput("")
            self.plotter.renderer.AddViewProp(actor)
        self.text.GetTextProperty().SetVerticalJustificationToTop()
        self.text.SetDisplayPosition(8, h - 8)
        self.banner.SetDisplayPosition(8, 8)
        self.n_frames = 0

    def _fit_camera(self, bounds: Sequence[float] | None) -> None:
        from fiberstudio.jobs.render import setup_camera

        setup_camera(self.plotter, self.scene, self.options.view, self.options.parallel, bounds=bounds)
        self._order()

    def _order(self) -> None:
        if not self.scene.balls:
            self.scene.order_for_camera(self.plotter.renderer.camera.position)

    def orbit(self, degrees: float) -> None:
        """Turn the camera ``degrees`` about the view-up axis through the focal point."""
        self.plotter.renderer.camera.Azimuth(float(degrees))
        self.plotter.renderer.ResetCameraClippingRange()
        self._order()

    def frame(self, x: np.ndarray | None = None, *, r: np.ndarray | None = None, overlap: np.ndarray | None = None,
              force: np.ndarray | None = None, text: Sequence[str] = (), banner: str = "") -> np.ndarray:
        """Move the fibers (if ``x`` is given, in place), draw the text and return the frame.

        Returns
        -------
        ndarray (h, w, 3) uint8, top row first.
        """
        if x is not None:
            self.scene.update(x, r=r, overlap=overlap, force=force)
        self.text.SetInput("\n".join(text))
        self.banner.SetInput(banner)
        if self.n_frames:
            self.plotter.render()  # the first is pyvista's own, in screenshot()
        img = np.ascontiguousarray(np.asarray(self.plotter.screenshot(return_img=True))[..., :3], dtype=np.uint8)
        w, h = self.options.size
        if img.shape[:2] != (h, w):
            raise RuntimeError(f"off-screen frame is {img.shape[1]}x{img.shape[0]}, asked {w}x{h}")
        self.n_frames += 1
        return img

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.plotter.close()


# ---------------------------------------------------------------------------------------------- observer
def _fmt(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(float(v)) else f"{float(v):.3g}"


class MovieObserver(Observer):
    """Writes a frame of the packing when the first round starts and after every ``every``-th step.

    Parameters
    ----------
    writer : MovieWriter
    options : RenderOptions
    every : int
        A frame after every step whose number is a multiple of ``every``.
    overlay : bool
        Draw the step, the forces, the largest overlap, the volume fraction and the round over the picture.

    A frame that cannot be rendered or written stops the movie (the writer is aborted, nothing is left at its
    target) but never the packing: the error is kept in :attr:`error` for the caller to report.
    """

    def __init__(self, writer: MovieWriter, options: RenderOptions = RenderOptions(), every: int = 10, *,
                 overlay: bool = True) -> None:
        self.writer = writer
        self.options = options.checked()
        self.every = check_every(every)
        self.overlay = bool(overlay)
        self.renderer: FrameRenderer | None = None
        self.error: ConfigError | None = None
        self.steps: list[int] = []  # the step of every frame written
        self.named: list[tuple[int, str]] = []  # (step, name) of every round started
        self._banner = ""
        self._banner_left = 0
        self._x_prev: np.ndarray | None = None
        self._round = ""

    @property
    def active(self) -> bool:
        return self.error is None

    # -- observer hooks
    def round_started(self, runner: Runner, index: int, rnd: Any) -> None:
        n = len(runner.rounds)
        self._round = f"{rnd.name} ({index + 1}/{n})" if n > 1 else str(rnd.name)
        self._banner = f"round {rnd.name} starts at step {runner.packer.step_count}"
        self._banner_left = BANNER_FRAMES
        self.named.append((runner.packer.step_count, str(rnd.name)))
        if not self.steps:
            self.capture(runner)  # the initial state

    def step(self, runner: Runner, record: Any) -> None:
        pk = runner.packer
        if self.options.color_by == "force" and (pk.step_count + 1) % self.every == 0:
            self._x_prev = np.array(pk.system.x, copy=True)
        if pk.step_count % self.every == 0 or not self.steps:  # (a resumed run: its first step too)
            self.capture(runner, record)

    def finished(self, runner: Runner, status: Any) -> None:
        if not self.steps:  # no step was made (packing.max_steps = 0): the state as it is
            self.capture(runner)

    # -- frames
    def lines(self, runner: Runner, record: Any = None) -> list[str]:
        """The overlay's lines for the packer's current state."""
        from engine.estimators import analytic_volume_fraction

        pk = runner.packer
        rec = record if record is not None else pk.last
        out = [f"step {pk.step_count}" + (f"   round {self._round}" if self._round else "")]
        if rec is not None:
            out.append(f"force {_fmt(rec.total)} (stop {_fmt(pk.stop_limit())}): repulsion {_fmt(rec.repulsion)}, "
                       f"recover {_fmt(rec.recover)}")
            rmin = float(pk.system.r.min()) if pk.system.n_balls else math.nan
            out.append(f"largest overlap {_fmt(rec.max_overlap / rmin)} r_min, {rec.overlap_pairs} pairs")
        else:
            out.append("force - (no step yet)")
        vf = math.nan
        for r in reversed(pk.history.records):
            v = r.get("volume_fraction")
            if v is not None and math.isfinite(v):
                vf = float(v)
                break
        if math.isfinite(vf):
            out.append(f"volume fraction {100.0 * vf:.1f} %")
        else:
            out.append(f"volume fraction {100.0 * analytic_volume_fraction(pk.system):.1f} % (sum of fibers)")
        return out

    def capture(self, runner: Runner, record: Any = None) -> None:
        """Render the packer's current state and append it to the movie (nothing once the movie failed)."""
        if self.error is not None:
            return
        pk = runner.packer
        s = pk.system
        try:
            force = None
            if self.options.color_by == "force":
                prev = self._x_prev
                force = (np.linalg.norm(s.x - prev, axis=1) if prev is not None and prev.shape == s.x.shape
                         else np.zeros(s.n_balls))
            text = self.lines(runner, record) if self.overlay else []
            banner = ""
            if self.overlay and self._banner_left > 0:
                banner = self._banner
                self._banner_left -= 1
            if self.renderer is None:
                self.renderer = FrameRenderer(s, self.options, force=force)
                img = self.renderer.frame(None, text=text, banner=banner)
            else:
                img = self.renderer.frame(s.x, r=s.r, force=force, text=text, banner=banner)
            self.writer.append(img)
        except ConfigError as e:
            self._fail(e)
            return
        except Exception as e:  # rendering failed: the movie stops, the packing goes on
            self._fail(ConfigError(self.writer.key, None, f"cannot render a frame: {_one_line(e)}"))
            return
        self.steps.append(pk.step_count)

    def _fail(self, e: ConfigError) -> None:
        self.error = e
        self.writer.abort()
        self.close()

    def close(self) -> None:
        """Release the off-screen plotter (the writer is the caller's to close)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


# --------------------------------------------------------------------------------------------- turntable
def write_turntable(system: FiberSystem, path: str | os.PathLike[str], options: RenderOptions = RenderOptions(),
                    *, frames: int = 72, fps: float = 24.0, overlap: np.ndarray | None = None,
                    force: np.ndarray | None = None, quiet: bool = True) -> Path:
    """A full camera orbit (``frames`` frames, 360 degrees about the view-up axis) of one state.

    Raises
    ------
    ConfigError
        Bad options, a bad or unwritable target (key ``turntable``), ``frames`` < 1.
    """
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ConfigError("frames", frames, "must be an integer >= 1")
    options = options.checked()
    writer = MovieWriter(path, fps=fps, key="turntable")
    bar = ProgressBar(int(frames), quiet=quiet, unit="frame")
    rend = None
    try:
        with writer:
            rend = FrameRenderer(system, options, overlap=overlap, force=force)
            step = 360.0 / int(frames)
            for i in range(int(frames)):
                if i:
                    rend.orbit(step)
                writer.append(rend.frame())
                bar.done()
    finally:
        if rend is not None:
            rend.close()
        bar.close()
    return writer.path
