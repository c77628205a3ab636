"""``fiberstudio sweep SWEEP.toml -o OUT``: many packings over a parameter grid, on Dask.

By default on an embedded ``dask.distributed`` LocalCluster of process
workers (``--workers N``); with ``--scheduler ADDRESS`` on an existing Dask
cluster. The sweep file format is documented in ``docs/sweeps.md``. This
module imports neither Dask nor Qt at import time.

Refused before anything is written (one line, exit 2): a bad ``--dashboard``
address, a missing ``--scheduler`` file, and an ``OUT`` holding the results of
another sweep (``--overwrite`` replaces them; a rerun or an extension of the
same sweep goes on). A Ctrl-C prints one line, ``interrupted: ...``, and exits 130.
"""

from __future__ import annotations

import argparse
import sys

from fiberstudio.commands.media import add_gallery_arguments, check_gallery_args, sweep_gallery

HELP = "run many packings over a grid of config values (on a local or an existing Dask cluster)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` subcommand."""
    p = subparsers.add_parser("sweep", help=HELP, description=HELP + ". See docs/sweeps.md for the file format.")
    p.add_argument("sweep", metavar="SWEEP.toml",
                   help="sweep file: base config or preset, [grid], [zip], seeds, [pack]")
    p.add_argument("-o", "--out", help="output folder (OUT/results.csv, OUT/runs/<point-id>-seed<k>/)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster process workers (default: the number of cores); "
                        "with --scheduler: wait until N workers are connected")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster: scheduler address tcp://host:8786 or a scheduler file .json")
    p.add_argument("--threads", type=int, metavar="T",
                   help="numba threads per packing (default: cores // workers on a LocalCluster; "
                        "the workers' own setting with --scheduler)")
    p.add_argument("--dashboard", default=":8787", metavar="ADDR",
                   help="LocalCluster dashboard address (default :8787, ':0' a free port, 'none' off)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no messages")
    p.add_argument("--dry-run", action="store_true",
                   help="validate the sweep and list its realizations (and what a run would do); pack nothing")
    p.add_argument("--overwrite", action="store_true",
                   help="run even where OUT holds the results of another sweep: replace its results.csv and "
                        "sweep.toml and repack its realizations of another config (other run folders are kept); "
                        "without it such a folder is refused (a rerun or an extension of the same sweep is not)")
    p.add_argument("--gallery", action="store_true",
                   help="when the sweep ends, lay its realizations out in OUT/gallery.png, labelled")
    add_gallery_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate everything up front, then run the sweep; 0 if every realization converged, else 3."""
    from engine.errors import ConfigError
    from fiberstudio.commands.common import max_numba_threads
    from fiberstudio.jobs.sweep import check_dashboard, check_scheduler, dry_run, load_sweep, run_sweep

    for name in ("workers", "threads"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(name, v, "must be >= 1")
    if args.threads is not None and args.threads > max_numba_threads():
        raise ConfigError("threads", args.threads, f"must be at most {max_numba_threads()} (numba threads per "
                          "packing)")
    check_gallery_args(args)
    check_scheduler(args.scheduler)
    dash = None if args.scheduler else check_dashboard(args.dashboard)  # the LocalCluster's, before any work
    sweep = load_sweep(args.sweep)
    if args.dry_run:
        from fiberstudio.jobs.sweep import label, survey

        rows = dry_run(sweep, args.out)
        print(f"{len(rows)} realizations ({len(sweep.points)} points x {len(sweep.seeds)} seeds)")
        for r in rows:
            state = {"done": "skip (finished)", "resume": "resume from checkpoint", "fresh": "run"}[r["state"]]
            print(f"{r['run_id']:<22} {state:<24} {label(r['values'])}")
        problem = survey(sweep, args.out)[1] if args.out else None
        if problem is not None:
            print(f"note: {args.out} {problem}" if not args.overwrite else
                  f"note: --overwrite: {args.out} {problem.split(';')[0]}: a run replaces them")
        return 0
    if not args.out:
        raise ConfigError("out", None, "give an output folder with -o OUT")
    try:
        res = run_sweep(sweep, args.out, workers=args.workers, scheduler=args.scheduler, threads=args.threads,
                        dashboard=dash, quiet=args.quiet, overwrite=args.overwrite)
    except KeyboardInterrupt:
        from fiberstudio.jobs.sweep import quiet_dask

        quiet_dask()
        print(f"interrupted: the finished realizations are kept in {args.out}; run the same command again to "
              "resume (finished ones are skipped, unfinished ones resume from a checkpoint where there is one)",
              file=sys.stderr, flush=True)
        return 130
    if args.gallery:
        line = sweep_gallery(res.out, args)
        if not args.quiet:
            print(line)
    return res.exit_code
