"""``fiberstudio render STATE.npz -o FILE.png``: off-screen picture of a saved state (no display needed).

The suffix of FILE picks the format: ``.png``, or ``.jpg``/``.jpeg`` for JPEG; any other is refused.
Several states (files, globs, pack or sweep folders) give a folder of images (``-o FOLDER``) and/or a labelled
gallery (``--gallery SHEET.png``) with one camera for all; ``--turntable SPIN.mp4`` a camera orbit of one state
(`fiberstudio.commands.media`, ``docs/movies.md``).

Refused before anything is written: an output that is a state file it reads or another output (``-o``, the
images of ``-o FOLDER``, ``--gallery``, ``--turntable``), an option of an output not asked for
(``--turntable-frames``/``--fps`` without ``--turntable``, ``--tile``/``--columns`` without ``--gallery``), more
than ``MAX_TURNTABLE_FRAMES`` (3600) frames.
"""

from __future__ import annotations

import argparse
import sys

from fiberstudio.commands.media import (
    DEFAULT_TURNTABLE_FRAMES,
    MAX_TURNTABLE_FRAMES,
    add_gallery_arguments,
    add_view_arguments,
)

HELP = "render state files off-screen to PNG (or JPEG), a gallery or a turntable movie"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``render`` subcommand."""
    p = subparsers.add_parser("render", help=HELP, description=HELP + ". No display is needed.")
    p.add_argument("state", metavar="STATE", nargs="+",
                   help="state file (.npz); several: files, quoted globs, pack folders or sweep folders")
    p.add_argument("-o", "--output", metavar="FILE.png|FOLDER",
                   help="image to write: .png, or .jpg/.jpeg for JPEG; for several states a folder (<name>.png each)")
    add_view_arguments(p)
    p.add_argument("--size", nargs=2, default=None, metavar=("W", "H"),
                   help="image size in pixels (default 1024 768; 640 480 for --turntable; the tile's size for "
                        "--gallery alone)")
    p.add_argument("--forces", nargs="?", const="repulsion,spring,angle", default=None, metavar="KINDS",
                   help="arrows of the forces the state's next packing step applies, per kind: any of repulsion, "
                        "spring, angle, orientation, net, or all (default repulsion,spring,angle)")
    p.add_argument("--overlaps", action="store_true", help="links between the centres of the overlapping pairs")
    p.add_argument("--fiber", type=int, default=None, metavar="I",
                   help="the arrows on fiber I only (default: every ball, up to 5000 balls)")
    p.add_argument("--gallery", metavar="SHEET.png", help="also lay the pictures out in a labelled grid")
    add_gallery_arguments(p)
    p.add_argument("--workers", type=int, metavar="N",
                   help="render on N Dask workers (1: serially; default: one worker per core from 4 "
                        "states, 500,000 balls in all and 4 cores)")
    p.add_argument("--turntable", metavar="SPIN.mp4", help="a movie of the camera orbiting one state (.mp4 or .gif)")
    p.add_argument("--turntable-frames", type=int, metavar="N",
                   help=f"frames of the orbit, 1 to {MAX_TURNTABLE_FRAMES} (default {DEFAULT_TURNTABLE_FRAMES})")
    p.add_argument("--fps", type=float, metavar="F", help="frames per second of --turntable (default 24)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate the options, render, and return 0 (bad input raises ConfigError / StateError)."""
    from fiberstudio.commands.media import run_render

    return run_render(args)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m fiberstudio.commands.render``), with the CLI's error rules."""
    from fiberstudio.commands.common import run_command

    return run_command(register, "render", argv)


if __name__ == "__main__":
    sys.exit(main())
