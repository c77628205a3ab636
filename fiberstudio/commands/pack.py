"""``fiberstudio pack CONFIG.toml -o OUT``: random walk and force-biased packing; writes config, state, report, history.

A packing that did not converge (or whose overlap stayed too large) exits with 3 after writing its outputs.

What ``pack`` never does to a file (each refusal is one line, exit 2, before anything is written):

* write an output (``--contacts``, ``--movie``) over the input config, the ``--schedule`` file, another output,
  or a file pack itself writes in ``OUT`` (config.toml, state.npz, report.json, history.csv, checkpoint.npz,
  snapshot.png, the ``--export`` files);
* replace an input config that is ``OUT/config.toml`` itself (unless pack would write it unchanged);
* start afresh over a run it could go on from (``OUT/checkpoint.npz``; ``--resume OUT`` continues it), or pack
  into a non-empty folder that holds no Fiber Studio run (no ``report.json``), unless ``--overwrite``;
* ``--resume`` a folder without a checkpoint (that would pack it from the start again).

A finished run's folder may be packed into again (``make run`` does): that run is replaced, but only once the
new run has a file to keep (its first checkpoint, or its results), so an interrupted run (Ctrl-C: exit 130;
SIGTERM: exit 143) never leaves a mix of two runs, and says in one line what ``OUT`` holds and how to resume it.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fiberstudio.commands.common import UsageError, add_config_arguments, config_from_args, print_report, set_threads
from fiberstudio.commands.media import add_movie_arguments, check_movie_args, finish_movie, movie_observer

HELP = "random walk + force-biased packing; writes config, state, report, history"
#: exit codes of a run stopped by SIGINT and by SIGTERM (128 + the signal, as a shell reports a killed process)
EXIT_INTERRUPTED, EXIT_TERMINATED = 128 + signal.SIGINT, 128 + signal.SIGTERM


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``pack`` subcommand."""
    p = subparsers.add_parser("pack", help=HELP, description=HELP + ".")
    add_config_arguments(p)
    p.add_argument("-o", "--out", help="output folder: a new or empty one, or a finished run's (which is replaced)")
    p.add_argument("--threads", type=int, help="numba threads (results do not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--checkpoint-every", type=int, metavar="N", help="write OUT/checkpoint.npz every N steps")
    p.add_argument("--resume", metavar="OUT", help="continue the run in OUT from its last checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in OUT even when it holds a run that --resume could continue (its "
                        "checkpoint is removed) or files of no Fiber Studio run: OUT's files named like pack's "
                        "outputs (config.toml, state.npz, report.json, history.csv, checkpoint.npz, snapshot.png, "
                        "fibers.*, contacts.csv) are replaced or removed, all others kept; never the input config")
    p.add_argument("--export", metavar="LIST",
                   help="also write centre lines/meshes/images: vtp,csv,stl,ply,tiff,vti,raw")
    p.add_argument("--no-snapshot", action="store_true", help="do not render snapshot.png")
    p.add_argument("--contacts", metavar="FILE.csv",
                   help="also write one row per fiber-fiber contact (fibers, balls, point, surface distance) "
                        "at analysis.contact_distance")
    add_movie_arguments(p)
    p.set_defaults(func=run)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, taken as the interrupt it is: the run stops as on Ctrl-C."""


class _Signals:
    """SIGINT and SIGTERM while ``pack`` runs: raise at once (``KeyboardInterrupt``, :class:`_Terminated`), and
    again at the next packing step (:meth:`check`) if the first was lost: an exception raised inside a callback
    of numba's compiler (llvmlite's, through ctypes) is printed and dropped, and the run would go on.

    Attributes
    ----------
    got : int or None
        The last signal received.
    """

    def __init__(self) -> None:
        self.got: int | None = None

    def _raise(self) -> None:
        raise _Terminated if self.got == signal.SIGTERM else KeyboardInterrupt

    def handler(self, signum: int, frame: Any) -> None:
        self.got = signum
        if signum == signal.SIGTERM:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
        self._raise()

    def check(self, packer: Any = None, rec: Any = None) -> None:
        """``run_pack``'s ``on_step``: raise a signal that was received but did not stop the run."""
        if self.got is not None:
            self._raise()

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        """:meth:`handler` for SIGINT and SIGTERM inside; outside the main thread, where no handler can be set,
        the signals keep their own. An interrupt dropped in a callback is not printed (:meth:`check` raises it)."""
        try:
            old = {sig: signal.signal(sig, self.handler) for sig in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:  # not the main thread
            yield
            return
        old_hook = sys.unraisablehook

        def hook(unraisable: Any) -> None:
            if not isinstance(unraisable.exc_value, KeyboardInterrupt):
                old_hook(unraisable)

        sys.unraisablehook = hook
        try:
            yield
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            sys.unraisablehook = old_hook

    def quiet_exit(self) -> None:
        """After a signal stopped the run, the process ends: what Python can only print on the way out (the
        ``__del__`` of a compiler object the interrupt left half-built) is not printed after the one line."""
        if self.got is not None:
            sys.unraisablehook = lambda unraisable: None


def run(args: argparse.Namespace) -> int:
    """Validate the options (a bad config fails before numba and scipy are imported), pack, print the report."""
    cfg = None if args.resume else config_from_args(args) if (args.config or args.preset) else None
    from fiberstudio.jobs.pack import PackInterrupted, exit_code, interrupt_of, parse_exports, run_pack

    set_threads(args.threads)
    exports = parse_exports(args.export)
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise UsageError("checkpoint-every", f"must be >= 0 (got {args.checkpoint_every})")
    movie = check_movie_args(args)  # a bad or unwritable movie path fails before any work
    observers = [movie_observer(movie)] if movie else []
    signals = _Signals()
    try:
        with signals.installed():
            res = _pack(args, cfg, exports, observers, run_pack, signals.check)
    except BaseException as e:
        if observers:
            finish_movie(observers[0], ok=False)
        if interrupt_of(e) is None:
            raise
        # one line: where it stopped, what OUT holds and (with a checkpoint) the --resume command
        term = signals.got == signal.SIGTERM
        text = f" {e}" if isinstance(e, PackInterrupted) else ": nothing was written"
        if observers:
            text += "; the movie was not written"
        print(f"{'terminated (SIGTERM)' if term else 'interrupted'}{text}", file=sys.stderr)
        signals.quiet_exit()
        return EXIT_TERMINATED if term else EXIT_INTERRUPTED
    print_report(res.report, res.out)
    if observers:
        print(finish_movie(observers[0], ok=True))  # a movie that failed half-way: its one error line, exit 2
    if signals.got is not None:  # lost in a callback after the last step: the run finished all the same
        term = signals.got == signal.SIGTERM
        print(f"{'terminated (SIGTERM)' if term else 'interrupted'} after the run finished: {res.out} holds its "
              "complete results", file=sys.stderr)
        return EXIT_TERMINATED if term else EXIT_INTERRUPTED
    return exit_code(res.status)


def _guard(args: argparse.Namespace) -> Any:
    """The :class:`fiberstudio.jobs.pack.OutputGuard` of the arguments: the input files, the output files."""
    from fiberstudio.jobs.pack import OutputGuard

    inputs: dict[str, str] = {}
    if args.config and not args.resume:
        inputs["config"] = args.config
    if args.schedule and Path(args.schedule).is_file():
        inputs["schedule"] = args.schedule
    outputs = {"movie": args.movie} if args.movie else {}
    return OutputGuard(inputs=inputs, outputs=outputs, overwrite=args.overwrite)


def _pack(args: argparse.Namespace, cfg: Any, exports: tuple[str, ...], observers: list, run_pack: Any,
          on_step: Any = None) -> Any:
    """Resume or start the packing (``run_pack``'s result)."""
    if args.resume:
        if args.config or args.preset or args.set or args.seed is not None or args.schedule:
            raise UsageError("resume", "takes only the output folder; the config is read from OUT/config.toml")
        if args.overwrite:
            raise UsageError("overwrite", "starts a new run; it cannot be given with --resume")
        return run_pack(None, args.resume, quiet=args.quiet, checkpoint_every=args.checkpoint_every or 0,
                        resume=True, snapshot=not args.no_snapshot, exports=exports, observers=observers,
                        contacts=args.contacts, guard=_guard(args), on_step=on_step)
    if not args.out:
        raise UsageError("out", "give an output folder with -o OUT")
    if cfg is None:
        cfg = config_from_args(args)
    return run_pack(cfg, args.out, quiet=args.quiet, checkpoint_every=args.checkpoint_every or 0,
                    snapshot=not args.no_snapshot, exports=exports, observers=observers, contacts=args.contacts,
                    warn=lambda text: print(f"warning: {text}", file=sys.stderr), guard=_guard(args),
                    on_step=on_step)
