"""``fiberstudio pack CONFIG.toml -o OUT``: random walk and force-biased packing; writes config, state, report, history.

A packing that did not converge (or whose overlap stayed too large) exits with 3 after writing its outputs.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from fiberstudio.commands.common import UsageError, add_config_arguments, config_from_args, print_report, set_threads
from fiberstudio.commands.media import add_movie_arguments, check_movie_args, finish_movie, movie_observer

HELP = "random walk + force-biased packing; writes config, state, report, history"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``pack`` subcommand."""
    p = subparsers.add_parser("pack", help=HELP, description=HELP + ".")
    add_config_arguments(p)
    p.add_argument("-o", "--out", help="output folder")
    p.add_argument("--threads", type=int, help="numba threads (results do not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--checkpoint-every", type=int, metavar="N", help="write OUT/checkpoint.npz every N steps")
    p.add_argument("--resume", metavar="OUT", help="continue the run in OUT from its last checkpoint")
    p.add_argument("--export", metavar="LIST",
                   help="also write centre lines/meshes/images: vtp,csv,stl,ply,tiff,vti,raw")
    p.add_argument("--no-snapshot", action="store_true", help="do not render snapshot.png")
    p.add_argument("--contacts", metavar="FILE.csv",
                   help="also write one row per fiber-fiber contact (fibers, balls, point, surface distance) "
                        "at analysis.contact_distance")
    add_movie_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate the options (a bad config fails before numba and scipy are imported), pack, print the report."""
    cfg = None if args.resume else config_from_args(args) if (args.config or args.preset) else None
    from fiberstudio.jobs.pack import exit_code, parse_exports, run_pack

    set_threads(args.threads)
    exports = parse_exports(args.export)
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise UsageError("checkpoint-every", f"must be >= 0 (got {args.checkpoint_every})")
    movie = check_movie_args(args)  # a bad or unwritable movie path fails before any work
    observers = [movie_observer(movie)] if movie else []
    try:
        res = _pack(args, cfg, exports, observers, run_pack)
    except BaseException:
        if observers:
            finish_movie(observers[0], ok=False)
        raise
    print_report(res.report, res.out)
    if observers:
        print(finish_movie(observers[0], ok=True))  # a movie that failed half-way: its one error line, exit 2
    return exit_code(res.status)


def _pack(args: argparse.Namespace, cfg: Any, exports: tuple[str, ...], observers: list, run_pack: Any) -> Any:
    """Resume or start the packing (``run_pack``'s result)."""
    if args.resume:
        if args.config or args.preset or args.set or args.seed is not None or args.schedule:
            raise UsageError("resume", "takes only the output folder; the config is read from OUT/config.toml")
        return run_pack(None, args.resume, quiet=args.quiet, checkpoint_every=args.checkpoint_every or 0,
                        resume=True, snapshot=not args.no_snapshot, exports=exports, observers=observers,
                        contacts=args.contacts)
    if not args.out:
        raise UsageError("out", "give an output folder with -o OUT")
    if cfg is None:
        cfg = config_from_args(args)
    return run_pack(cfg, args.out, quiet=args.quiet, checkpoint_every=args.checkpoint_every or 0,
                    snapshot=not args.no_snapshot, exports=exports, observers=observers, contacts=args.contacts,
                    warn=lambda text: print(f"warning: {text}", file=sys.stderr))
