"""Off-screen rendering of a fiber system to PNG or JPEG (no display needed, no Qt).

The scene (`fiberstudio.scene.Scene`) is drawn in an off-screen pyvista plotter (VTK picks EGL or OSMesa
when there is no X display) on a white background with the window outline, lit by one headlight, and the
frame is written as an 8-bit RGB PNG (or, for a ``.jpg``/``.jpeg`` name, a JPEG of quality 95) of exactly
the requested size. The camera looks at the window plus
everything displayed: ``iso`` from the (+x, +y, +z) octant with z up, ``x``/``y``/``z`` along the axis
(from +x, -y and +z).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    # no display: go straight to EGL instead of letting VTK try X first and print "bad X server connection"
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import pyvista as pv  # noqa: E402
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy  # noqa: E402
from vtkmodules.vtkCommonDataModel import vtkImageData  # noqa: E402
from vtkmodules.vtkIOImage import vtkJPEGWriter, vtkPNGWriter  # noqa: E402

from engine.errors import ConfigError  # noqa: E402
from engine.system import FiberSystem  # noqa: E402
from fiberstudio.outputs import check_target, vtk_quiet, write_output  # noqa: E402
from fiberstudio.scene import Scene, check_color_by, check_mode, state_values  # noqa: E402

__all__ = ["IMAGE_SUFFIXES", "VIEWS", "check_image_path", "check_size", "check_view", "render_image", "render_state",
           "render_system", "setup_camera", "tube_sides", "write_image", "write_png"]

#: view name -> (direction from the focal point to the camera, view up)
VIEWS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "iso": ((1.0, 1.0, 1.0), (0.0, 0.0, 1.0)),
    "x": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "y": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    "z": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
}

MAX_SIZE = 16384
#: file name suffix (lower case) -> image format of `render_system`
IMAGE_SUFFIXES = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}
JPEG_QUALITY = 95
#: above this many balls the renders use 8-sided tubes instead of 12
AUTO_SIDES_BALLS = 25_000


def check_view(view: str) -> str:
    """Return ``view`` if known, else raise ``ConfigError("view", ...)``."""
    if view not in VIEWS:
        raise ConfigError("view", view, "unknown view; one of " + ", ".join(VIEWS))
    return view


def check_size(size: Any) -> tuple[int, int]:
    """``(width, height)`` as two ints in ``[1, 16384]``, else ``ConfigError("size", ...)``."""
    try:
        w, h = size
        ok = all(not isinstance(v, bool) and int(v) == v for v in (w, h))
    except (TypeError, ValueError):
        ok = False
    if not ok or not (1 <= int(w) <= MAX_SIZE and 1 <= int(h) <= MAX_SIZE):
        raise ConfigError("size", size, f"must be two integers W H in [1, {MAX_SIZE}]")
    return int(w), int(h)


def check_image_path(path: str | os.PathLike[str]) -> str:
    """The image format (``"png"`` or ``"jpeg"``) of a file name, else ``ConfigError("output", ...)``."""
    suffix = Path(path).suffix
    fmt = IMAGE_SUFFIXES.get(suffix.lower())
    if fmt is None:
        what = f"unsupported image format {suffix!r}" if suffix else "no image suffix"
        raise ConfigError("output", str(path), f"{what}; name the file .png, .jpg or .jpeg")
    return fmt


def tube_sides(n_balls: int) -> int:
    """Sides of the tubes of a render of ``n_balls`` balls: 12, or 8 above `AUTO_SIDES_BALLS` balls."""
    return 12 if n_balls <= AUTO_SIDES_BALLS else 8


def setup_camera(plotter: Any, scene: Scene, view: str = "iso", parallel: bool = False,
                 bounds: Sequence[float] | None = None) -> None:
    """Point the plotter's camera at the scene from a named view and fit everything in.

    ``bounds`` (6 floats: x0, x1, y0, y1, z0, z1) is what the camera is fitted to; default: the scene's bounds.
    """
    direction, up = VIEWS[check_view(view)]
    b = np.array(scene.bounds() if bounds is None else bounds, dtype=np.float64)
    centre = 0.5 * (b[0::2] + b[1::2])
    d = np.asarray(direction, dtype=np.float64)
    # the renderer's camera, not ``plotter.camera``: a first access of that resets the camera with a render
    cam = plotter.renderer.camera
    cam.focal_point = tuple(centre)
    cam.position = tuple(centre + d / np.linalg.norm(d) * float(np.linalg.norm(b[1::2] - b[0::2]) + 1.0))
    cam.up = up
    if parallel:
        plotter.enable_parallel_projection()
    plotter.renderer.ResetCamera(*b)
    cam.Zoom(1.15)
    cam.is_set = True  # set up: pyvista's own default position must not replace it


def rendering_problem() -> str | None:
    """Why off-screen rendering cannot work here, in one line (the OpenGL/EGL libraries VTK loads are missing),
    or None. VTK crashes the process (a segmentation fault) without them, so every render asks first; the
    answer is cached for the process (``fiberstudio.sysprobe``'s loader check, a few milliseconds)."""
    global _PROBLEM
    if _PROBLEM is None:
        from fiberstudio.sysprobe import describe_missing, missing_runtime

        libs = missing_runtime()
        _PROBLEM = f"off-screen rendering is not available: {describe_missing(libs)}" if libs else ""
    return _PROBLEM or None


_PROBLEM: str | None = None


def render_image(system: FiberSystem, *, color_by: str = "fiber", mode: str = "unwrapped",
                 size: tuple[int, int] = (1024, 768), view: str = "iso", balls: bool = False,
                 overlap: np.ndarray | None = None, force: np.ndarray | None = None, parallel: bool = False,
                 background: str = "white", n_sides: int | None = None, overlay: Any = None) -> np.ndarray:
    """Render off-screen and return the frame as an (height, width, 3) uint8 array (top row first).

    Parameters are those of `render_system`.
    """
    check_color_by(color_by)
    check_mode(mode)
    check_view(view)
    w, h = check_size(size)
    problem = rendering_problem()
    if problem:
        raise RuntimeError(problem)
    if n_sides is None:
        n_sides = tube_sides(system.n_balls)
    scene = Scene(system, color_by=color_by, mode=mode, balls=balls, overlap=overlap, force=force, n_sides=n_sides)
    plotter = pv.Plotter(off_screen=True, window_size=(w, h), lighting="none")
    try:
        plotter.add_light(pv.Light(light_type="headlight", intensity=1.0))
        plotter.set_background(background)
        scene.add_to(plotter)
        if overlay is not None:
            overlay(plotter)  # e.g. the force glyphs (fiberstudio.glyphs.state_overlay)
        setup_camera(plotter, scene, view, parallel)
        scene.order_for_camera(plotter.camera.position)  # the same picture, fewer hidden fragments shaded
        img = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    img = np.ascontiguousarray(np.asarray(img)[..., :3], dtype=np.uint8)
    if img.shape[:2] != (h, w):  # a HiDPI or clamped off-screen buffer: refuse rather than write a wrong size
        raise RuntimeError(f"off-screen frame is {img.shape[1]}x{img.shape[0]}, asked {w}x{h}")
    return img


def encode_image(img: np.ndarray, fmt: str = "png") -> bytes:
    """An (h, w, 3) uint8 image (top row first) encoded as PNG or JPEG, in memory.

    Encoding in memory keeps libpng/libjpeg and VTK from printing their own errors when a disk is full: the
    bytes are written by Python, whose OSError is reported as one line.
    """
    h, w = img.shape[:2]
    data = vtkImageData()
    data.SetDimensions(w, h, 1)
    flat = np.ascontiguousarray(img[::-1]).reshape(-1, img.shape[2])
    arr = numpy_to_vtk(flat, deep=True)
    arr.SetName("rgb")
    data.GetPointData().SetScalars(arr)
    if fmt == "png":
        writer = vtkPNGWriter()
    elif fmt == "jpeg":
        writer = vtkJPEGWriter()
        writer.SetQuality(JPEG_QUALITY)
        writer.ProgressiveOff()
    else:
        raise ConfigError("format", fmt, "unknown image format; png or jpeg")
    writer.WriteToMemoryOn()
    writer.SetInputData(data)
    with vtk_quiet():
        writer.Write()
    result = writer.GetResult()
    if writer.GetErrorCode() != 0 or result is None or result.GetNumberOfTuples() == 0:
        raise RuntimeError(f"{writer.GetClassName()} could not encode the image (error code {writer.GetErrorCode()})")
    return vtk_to_numpy(result).tobytes()


def write_image(img: np.ndarray, path: str | os.PathLike[str], fmt: str | None = None) -> Path:
    """Write an (h, w, 3) uint8 image (top row first) atomically, as PNG or JPEG.

    ``fmt`` defaults to the format of the file name: JPEG for ``.jpg``/``.jpeg``, else PNG.
    """
    if fmt is None:
        fmt = IMAGE_SUFFIXES.get(Path(path).suffix.lower(), "png")
    check_target(path)
    buf = encode_image(img, fmt)
    return write_output(path, lambda name: Path(name).write_bytes(buf))


def write_png(img: np.ndarray, path: str | os.PathLike[str]) -> Path:
    """Write an (h, w, 3) uint8 image (top row first) as PNG (JPEG for a ``.jpg``/``.jpeg`` name), atomically."""
    return write_image(img, path)


def render_system(system: FiberSystem, path: str | os.PathLike[str], *, color_by: str = "fiber",
                  mode: str = "unwrapped", size: tuple[int, int] = (1024, 768), view: str = "iso",
                  balls: bool = False, overlap: np.ndarray | None = None, force: np.ndarray | None = None,
                  parallel: bool = False, background: str = "white", n_sides: int | None = None,
                  overlay: Any = None) -> Path:
    """Render a system off-screen to a PNG or JPEG file.

    Parameters
    ----------
    system : FiberSystem
    path : str or Path
        Target ``.png``, ``.jpg`` or ``.jpeg`` (written atomically; the suffix picks the format).
    color_by : str, default "fiber"
        One of `fiberstudio.scene.COLOR_MODES`.
    mode : {"unwrapped", "wrapped"}
    size : (int, int), default (1024, 768)
        Width and height in pixels.
    view : {"iso", "x", "y", "z"}
    balls : bool, default False
        Draw the balls (sphere splats) instead of tubes.
    overlap, force : ndarray, optional
        Per-ball values for the ``overlap``/``force`` colour modes.
    parallel : bool, default False
        Parallel projection instead of perspective.
    background : str, default "white"
    n_sides : int, optional
        Sides of the tubes; by default 12, or 8 above `AUTO_SIDES_BALLS` balls (indistinguishable at that
        scale, a third less geometry for the software rasteriser).
    overlay : callable, optional
        ``overlay(plotter)`` adds more actors before the camera is set (``render --forces``:
        `fiberstudio.glyphs.state_overlay`).

    Returns
    -------
    Path

    Raises
    ------
    ConfigError
        Bad option (keys ``color_by``, ``mode``, ``view``, ``size``), a file name that is not ``.png``,
        ``.jpg`` or ``.jpeg`` (key ``output``) or an unwritable target (key = the path).
    """
    fmt = check_image_path(path)
    check_target(path)
    img = render_image(system, color_by=color_by, mode=mode, size=size, view=view, balls=balls,
                       overlap=overlap, force=force, parallel=parallel, background=background, n_sides=n_sides,
                       overlay=overlay)
    return write_image(img, path, fmt)


def render_state(state_path: str | os.PathLike[str], png_path: str | os.PathLike[str], **kw: Any) -> Path:
    """Load a state file (`engine.state.load_state`) and render it with `render_system`.

    Per-ball ``overlap``/``force`` arrays stored in the state are used unless given in ``kw``.
    """
    from engine.state import load_state

    system, _meta, arrays = load_state(state_path)
    for k, v in state_values(system, arrays).items():
        if kw.get(k) is None:
            kw[k] = v
    return render_system(system, png_path, **kw)
