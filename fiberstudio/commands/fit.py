"""``fiberstudio fit CENTERLINES -o fit.toml``: fit the model to measured fiber centre lines (docs/fit.md).

Reads a CSV (``fiber_id,x,y,z[,radius]``) or a VTP of polylines (optional ``radius`` point array), estimates
the model's parameters (`fiberstudio.jobs.fit.fit_centrelines`), writes the fitted config as TOML (atomically)
and prints the table: measured, fitted, the calibration's random walk and a packed realization (default
schedule ``auto``; ``--no-pack`` skips it). Bad input is one line ``error: <key>: <reason>`` and exit code 2, and so
is ``-o`` naming the input file, or ``--radius`` for a file that has radii (it would change nothing).
"""

from __future__ import annotations

import argparse
import math
import sys

from fiberstudio.commands.common import UsageError, check_distinct_files, run_command, set_threads
from fiberstudio.outputs import check_target

HELP = "fit the model to measured fiber centre lines (CSV or VTP); write the fitted config"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``fit`` subcommand."""
    p = subparsers.add_parser("fit", help=HELP, description=HELP + ". See docs/fit.md.")
    p.add_argument("centrelines", metavar="CENTERLINES",
                   help="centre lines: .csv with columns fiber_id,x,y,z[,radius], or .vtp polylines "
                        "(optional point array radius); unwrapped (continuous) lines")
    p.add_argument("-o", "--out", metavar="FIT.toml", required=True, help="the fitted config to write (TOML)")
    p.add_argument("--window", nargs=3, metavar=("X", "Y", "Z"),
                   help="the sample's window sides (default: the VTP's window field, else the bounding box)")
    p.add_argument("--radius", metavar="R",
                   help="the fibers' radius for a file without radii (default: twice the median point spacing); "
                        "refused for a file with a radius column or array")
    p.add_argument("--no-pack", action="store_true", help="do not pack a realization of the fitted config")
    p.add_argument("--seed", type=int, default=0, help="seed of the calibration, the config and the packing")
    p.add_argument("--threads", type=int, help="numba threads (results do not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _positive(text: str, key: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(key, f"must be a number > 0 (got {text!r})") from None
    if not math.isfinite(v) or v <= 0:
        raise UsageError(key, f"must be a finite number > 0 (got {text!r})")
    return v


def run(args: argparse.Namespace) -> int:
    """Check the arguments, fit, write the config, print the table; returns 0."""
    window = [_positive(v, "window") for v in args.window] if args.window else None
    radius = _positive(args.radius, "radius") if args.radius is not None else None
    if args.seed < 0:
        raise UsageError("seed", f"must be >= 0 (got {args.seed})")
    check_distinct_files([("out", args.out)], [("the input centre lines", args.centrelines)])
    out = check_target(args.out, key="out")
    set_threads(args.threads)
    from engine.config import save_toml
    from engine.errors import ConfigError
    from fiberstudio.jobs.fit import fit_centrelines

    res = fit_centrelines(args.centrelines, window, pack=not args.no_pack, seed=args.seed,
                          progress=None if args.quiet else True, radius=radius)
    try:
        save_toml(res.config, out)
    except OSError as e:
        raise ConfigError(str(out), None, f"cannot write ({e.strerror or e})") from None
    print(res.table())
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m fiberstudio.commands.fit``)."""
    return run_command(register, "fit", argv)


if __name__ == "__main__":
    sys.exit(main())
