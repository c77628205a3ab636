"""The picture options shared by ``render``, ``pack --movie`` and ``sweep --gallery``, and the work of
``render`` (an image, a folder of images, a gallery, a turntable). No Qt, no VTK at import time.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from engine.errors import ConfigError

__all__ = ["add_gallery_arguments", "add_movie_arguments", "add_view_arguments", "check_gallery_args",
           "check_movie_args", "finish_movie", "movie_observer", "render_options", "run_render",
           "sweep_gallery"]

DEFAULT_MOVIE_EVERY = 10
DEFAULT_MOVIE_SIZE = ("640", "480")
DEFAULT_TILE = ("400", "400")
DEFAULT_TURNTABLE_FRAMES = 72
DEFAULT_TURNTABLE_FPS = 24.0
#: most frames of a turntable: a tenth of a degree a frame, 2.5 minutes at 24 frames per second
MAX_TURNTABLE_FRAMES = 3600


# ----------------------------------------------------------------------------------------------- options
def add_view_arguments(p: argparse.ArgumentParser, what: str = "") -> None:
    """The camera and colour options of ``render`` (``--color-by``, ``--mode``, ``--view``, ``--balls``,
    ``--parallel``); ``what`` is appended to their help (``" (of the movie)"``)."""
    p.add_argument("--color-by", default="fiber", metavar="MODE",
                   help="fiber | orientation | overlap | force | radius (default fiber)" + what)
    p.add_argument("--mode", default="unwrapped", metavar="MODE",
                   help="unwrapped (chains as stored) | wrapped (cut at the window faces) (default unwrapped)" + what)
    p.add_argument("--view", default="iso", metavar="VIEW", help="iso | x | y | z (default iso)" + what)
    p.add_argument("--balls", action="store_true", help="draw the balls instead of tubes" + what)
    p.add_argument("--parallel", action="store_true", help="parallel projection" + what)


def add_movie_arguments(p: argparse.ArgumentParser) -> None:
    """``pack``'s ``--movie FILE [--movie-every K] [--movie-size W H] [--movie-fps F]`` and the view options."""
    p.add_argument("--movie", metavar="FILE.mp4",
                   help="write a movie of the packing while it runs, off-screen: .mp4 (H.264) or .gif")
    p.add_argument("--movie-every", type=int, metavar="K",
                   help=f"a frame every K steps (default {DEFAULT_MOVIE_EVERY}); step 0 is the first frame")
    p.add_argument("--movie-size", nargs=2, metavar=("W", "H"),
                   help=f"frame size in pixels (default {' '.join(DEFAULT_MOVIE_SIZE)})")
    p.add_argument("--movie-fps", type=float, metavar="F", help="frames per second of the movie (default 10)")
    add_view_arguments(p, " (of the movie)")


def add_gallery_arguments(p: argparse.ArgumentParser) -> None:
    """``--tile W H`` and ``--columns C`` of a gallery."""
    p.add_argument("--tile", nargs=2, metavar=("W", "H"),
                   help=f"size of a gallery tile in pixels (default {' '.join(DEFAULT_TILE)})")
    p.add_argument("--columns", type=int, metavar="C",
                   help="gallery columns (default: a sweep's seeds x values of its last key, else a square)")


def _pair(values: Sequence[str] | None, default: Sequence[str], key: str) -> tuple[int, int]:
    from fiberstudio.jobs.render import check_size

    vals = list(values or default)
    try:
        w, h = (int(v) for v in vals)
    except ValueError:
        raise ConfigError(key, " ".join(vals), "must be two integers W H") from None
    try:
        return check_size((w, h))
    except ConfigError as e:
        raise ConfigError(key, e.value, e.reason) from None


def render_options(args: argparse.Namespace, size: tuple[int, int]) -> Any:
    """The `fiberstudio.movie.RenderOptions` of the parsed view options, validated."""
    from fiberstudio.movie import RenderOptions

    return RenderOptions(color_by=args.color_by, mode=args.mode, size=size, view=args.view, balls=args.balls,
                         parallel=args.parallel).checked()


# -------------------------------------------------------------------------------------------------- pack
def check_movie_args(args: argparse.Namespace) -> dict | None:
    """Validate ``pack``'s movie options before any work; None without ``--movie``.

    Returns
    -------
    dict
        ``path``, ``every``, ``fps`` and ``options`` (a RenderOptions) of the movie.
    """
    from fiberstudio.movie import DEFAULT_FPS, check_every, check_fps, check_movie_path

    if not args.movie:
        for name in ("movie_every", "movie_size", "movie_fps"):
            if getattr(args, name) is not None:
                raise ConfigError(name.replace("_", "-"), getattr(args, name), "needs --movie FILE")
        return None
    check_movie_path(args.movie)
    every = check_every(DEFAULT_MOVIE_EVERY if args.movie_every is None else args.movie_every)
    fps = check_fps(DEFAULT_FPS if args.movie_fps is None else args.movie_fps, "movie-fps")
    size = _pair(args.movie_size, DEFAULT_MOVIE_SIZE, "size")
    return {"path": Path(args.movie), "every": every, "fps": fps, "options": render_options(args, size)}


def movie_observer(spec: dict) -> Any:
    """The movie's writer and observer (`fiberstudio.movie.MovieObserver`) for ``run_pack(observers=...)``."""
    from fiberstudio.movie import MovieObserver, MovieWriter

    writer = MovieWriter(spec["path"], fps=spec["fps"])
    return MovieObserver(writer, spec["options"], spec["every"])


def finish_movie(ob: Any, ok: bool) -> str | None:
    """Complete (``ok``) or abandon the movie of ``ob``; the one line to print, or raise its error."""
    ob.close()
    if not ok:
        ob.writer.abort()
        return None
    if ob.error is not None:
        raise ob.error
    path = ob.writer.close()
    return f"wrote {path} ({ob.writer.n_frames} frames, every {ob.every} steps)"


# ------------------------------------------------------------------------------------------------ render
def run_render(args: argparse.Namespace) -> int:
    """``render`` on one or several states: an image (with the ``--forces``/``--overlaps``/``--fiber`` glyphs),
    a folder of images, a gallery, a turntable."""
    from fiberstudio.gallery import collect, render_batch
    from fiberstudio.jobs.render import check_image_path

    if not (args.output or args.gallery or args.turntable):
        raise ConfigError("output", None, "give -o FILE.png (or -o FOLDER for several states), --gallery SHEET.png "
                          "or --turntable SPIN.mp4")
    if args.gallery:
        check_image_path(args.gallery)
    _check_needs(args)
    if args.columns is not None and args.columns < 1:
        raise ConfigError("columns", args.columns, "must be an integer >= 1")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("workers", args.workers, "must be an integer >= 1")
    batch = collect(args.state)
    n = len(batch.items)
    single_file = args.output is not None and _names_a_file(args)
    _check_render_files(args, batch, single_file)
    one_image = single_file and n == 1 and not batch.sweep and not args.gallery and not args.turntable
    if not one_image and (args.forces is not None or args.overlaps or args.fiber is not None):
        raise ConfigError("forces", None, "the force and overlap glyphs take one state file and -o FILE.png")
    if args.turntable:
        return _turntable(args, batch)
    size_given = args.size is not None
    size = _pair(args.size, ("1024", "768"), "size")
    tile = _pair(args.tile, DEFAULT_TILE, "tile")
    if not args.output and not size_given:
        size = tile  # only the gallery: render at the tile's size
    options = render_options(args, size)
    if one_image:
        return _render_one(args, batch.items[0].state, options)
    if single_file:
        raise ConfigError("output", str(args.output), f"{n} states: -o takes a folder for their images "
                          "(or give --gallery SHEET.png alone)")
    res = render_batch(batch, options, out_dir=args.output, gallery=args.gallery, tile=tile, columns=args.columns,
                       workers=args.workers, quiet=args.quiet)
    how = "on Dask workers" if res["parallel"] else "serially"
    b = res["bounds"]
    if args.output:
        print(f"wrote {len(res['images'])} images ({size[0]}x{size[1]}) to {args.output} {how}, one camera fitted "
              f"to the largest window ({b[1]:g} x {b[3]:g} x {b[5]:g})")
    if res["gallery"] is not None:
        print(f"wrote {res['gallery']} ({n} tiles of {tile[0]}x{tile[1]})")
    return 0


def _check_needs(args: argparse.Namespace) -> None:
    """Refuse the options of an output that is not asked for (``--turntable-frames`` without ``--turntable``,
    ``--tile`` without ``--gallery``), and a frame count outside ``[1, MAX_TURNTABLE_FRAMES]``."""
    for name, needs in (("turntable_frames", "turntable"), ("fps", "turntable"), ("tile", "gallery"),
                        ("columns", "gallery")):
        value = getattr(args, name)
        if value is not None and not getattr(args, needs):
            raise ConfigError(name.replace("_", "-"), " ".join(value) if isinstance(value, list) else value,
                              f"needs --{needs} FILE")
    frames = args.turntable_frames
    if frames is not None and not 1 <= frames <= MAX_TURNTABLE_FRAMES:
        raise ConfigError("turntable-frames", frames, f"must be an integer in [1, {MAX_TURNTABLE_FRAMES}] (frames "
                          "of one orbit)")


def _check_render_files(args: argparse.Namespace, batch: Any, single_file: bool) -> None:
    """Refuse an output that is one of the states read or another output: ``-o`` (a file, or the
    ``<name>.png`` images of a folder), ``--gallery``, ``--turntable``; and a state that is not an ``.npz``."""
    from fiberstudio.commands.common import check_distinct_files, check_npz_file

    outputs: list[tuple[str, Any]] = []
    if args.output is not None:
        if single_file:
            outputs.append(("output", args.output))
        else:  # a folder: gallery.render_batch writes <item name>.png into it
            outputs += [("output", Path(args.output) / f"{it.name}.png") for it in batch.items
                        if it.state is not None]
    outputs += [("gallery", args.gallery), ("turntable", args.turntable)]
    states = [it.state for it in batch.items if it.state is not None]
    check_distinct_files(outputs, [("an input state file", s) for s in states])
    for s in states:
        check_npz_file(s)


def _names_a_file(args: argparse.Namespace) -> bool:
    """``-o`` names an image file: a ``.png``/``.jpg``/``.jpeg`` name, or, for one state file (no glob, no folder)
    and no ``--gallery``/``--turntable``, any name with a suffix that is not a folder (a wrong suffix is then
    refused as an image format)."""
    from fiberstudio.jobs.render import IMAGE_SUFFIXES

    out = Path(args.output)
    if out.suffix.lower() in IMAGE_SUFFIXES:
        return True
    if args.gallery or args.turntable or len(args.state) != 1 or not Path(args.state[0]).is_file():
        return False
    return bool(out.suffix) and not out.is_dir()


def _render_one(args: argparse.Namespace, state: Path, options: Any) -> int:
    """``render STATE -o FILE.png``: one image of one state, with the force and overlap glyphs if asked; the
    state file is read once."""
    from fiberstudio.commands.common import load_state_file
    from fiberstudio.jobs.render import check_image_path, render_system
    from fiberstudio.scene import state_values

    check_image_path(args.output)
    glyphs = args.forces is not None or args.overlaps or args.fiber is not None
    kinds: tuple[str, ...] = ()
    if args.forces is not None:  # a bad kind is refused before the state is read
        from fiberstudio.glyphs import parse_kinds

        kinds = parse_kinds(args.forces)
    system, meta, arrays = load_state_file(state)
    overlay = None
    if glyphs:
        from fiberstudio.glyphs import system_overlay

        overlay = system_overlay(system, meta, kinds, args.overlaps, args.fiber, options.mode, name=str(state))
    size = options.size
    out = render_system(system, args.output, color_by=options.color_by, mode=options.mode, size=size,
                        view=options.view, balls=options.balls, parallel=options.parallel, overlay=overlay,
                        **state_values(system, arrays))
    print(f"wrote {out} ({size[0]}x{size[1]})")
    return 0


def _turntable(args: argparse.Namespace, batch: Any) -> int:
    from fiberstudio.commands.common import load_state_file
    from fiberstudio.movie import check_fps, check_movie_path, write_turntable
    from fiberstudio.scene import state_values

    check_movie_path(args.turntable, "turntable")
    if len(batch.items) != 1 or batch.items[0].state is None:
        raise ConfigError("turntable", str(args.turntable), f"takes one state ({len(batch.items)} given)")
    if args.output or args.gallery:
        raise ConfigError("turntable", str(args.turntable), "give -o or --gallery in a command of their own")
    frames = DEFAULT_TURNTABLE_FRAMES if args.turntable_frames is None else args.turntable_frames
    fps = check_fps(DEFAULT_TURNTABLE_FPS if args.fps is None else args.fps, "fps")
    size = _pair(args.size, ("640", "480"), "size")
    options = render_options(args, size)
    system, _meta, arrays = load_state_file(batch.items[0].state)
    vals = state_values(system, arrays)
    out = write_turntable(system, args.turntable, options, frames=frames, fps=fps, overlap=vals.get("overlap"),
                          force=vals.get("force"), quiet=args.quiet)
    print(f"wrote {out} ({frames} frames, {size[0]}x{size[1]})")
    return 0


# ------------------------------------------------------------------------------------------------- sweep
def check_gallery_args(args: argparse.Namespace) -> None:
    """``--tile`` and ``--columns`` valid (before a sweep runs), and only with ``--gallery``."""
    if not args.gallery:
        for name in ("tile", "columns"):
            if getattr(args, name) is not None:
                raise ConfigError(name, getattr(args, name), "needs --gallery")
        return
    _pair(args.tile, DEFAULT_TILE, "tile")
    if args.columns is not None and args.columns < 1:
        raise ConfigError("columns", args.columns, "must be an integer >= 1")


def sweep_gallery(out: str | Path, args: argparse.Namespace) -> str:
    """The gallery of a finished sweep, ``OUT/gallery.png`` (wrapped, coloured by fiber); the line to print."""
    from fiberstudio.gallery import collect, render_batch
    from fiberstudio.movie import RenderOptions

    tile = _pair(args.tile, DEFAULT_TILE, "tile")
    batch = collect([out])
    res = render_batch(batch, RenderOptions(size=tile, mode="wrapped"), gallery=Path(out) / "gallery.png",
                       tile=tile, columns=args.columns, quiet=args.quiet,
                       echo=None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True)))
    return f"sweep: gallery of {len(batch.items)} realizations in {res['gallery']}"
