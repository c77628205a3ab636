"""What every subcommand shares: usage errors, threads, the config of the arguments, report and error printing.

Each module in :mod:`fiberstudio.commands` adds one subcommand (``register(subparsers)``) and imports its helpers
from here, never from another command module or from :mod:`fiberstudio.cli`. Nothing here imports Qt, numba or
the jobs at import time, so that ``fiberstudio --help`` stays fast and headless.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

#: exit code of bad input (a bad key or value, a missing or corrupt file, an output that cannot be written)
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad command-line usage, reported as ``error: <key>: <reason>``."""

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        self.value = None
        super().__init__(f"{key}: {reason}")


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (``error: <command>: <message>``) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(self.prog.split()[-1] if " " in self.prog else "arguments", message)


#: the most numba threads ``NUMBA_NUM_THREADS`` may ask for: this many, or 8 per core where that is more (numba
#: itself takes any count > 0: 8192 threads ran on 2 cores, 100000 crashed the process with a segmentation fault)
MAX_NUMBA_THREADS = 1024


def max_numba_threads() -> int:
    """The largest ``NUMBA_NUM_THREADS`` the CLI accepts: :data:`MAX_NUMBA_THREADS`, or 8 per core if more."""
    return max(MAX_NUMBA_THREADS, 8 * (os.cpu_count() or 1))


def check_numba_env(environ: Mapping[str, str] | None = None) -> None:
    """Refuse a ``NUMBA_NUM_THREADS`` that numba cannot start with, before numba is imported.

    ``environ`` defaults to ``os.environ``, which is then checked only while numba is not imported yet.

    numba reads the variable when it is first imported: ``0`` or a negative count raises a ``ValueError`` (a
    traceback from deep inside the import), a non-integer prints a warning with a traceback and is then ignored,
    a huge count crashes the process. Unset, the count is the number of cores.

    Raises
    ------
    UsageError
        Key ``NUMBA_NUM_THREADS``: not an integer in ``[1, max_numba_threads()]``.
    """
    if environ is None:
        if "numba" in sys.modules:  # read already: the count in use works
            return
        environ = os.environ
    text = environ.get("NUMBA_NUM_THREADS")
    if text is None:
        return
    top = max_numba_threads()
    try:
        n = int(text.strip())
    except ValueError:
        n = None
    if n is None or not 1 <= n <= top:
        raise UsageError("NUMBA_NUM_THREADS", f"the environment variable must be an integer in [1, {top}] "
                         f"(numba threads per process; unset: one per core) (got {text!r})")


def set_threads(n: int | None) -> None:
    """``--threads N``: numba's thread count for this process; refused outside ``[1, cores]`` (key ``threads``)."""
    if n is None:
        return
    from engine.tuning import set_threads as _set

    _set(n)


def error_line(e: BaseException) -> str:
    """The one line printed for bad input: ``error: <key>: <reason>[ (got <value>)]``.

    :class:`engine.errors.ConfigError`, :class:`engine.errors.StateError` and :class:`UsageError` build their own
    ``<key>: <reason>`` text; an :class:`OSError` is named by its file.
    """
    if isinstance(e, OSError) and not hasattr(e, "key"):
        where = e.filename if e.filename is not None else "io"
        text = f"{where}: {e.strerror or e}"
    else:
        text = str(e)
    return ("error: " + text).replace("\n", " ")


def print_error(e: BaseException) -> int:
    """Print :func:`error_line` to stderr and return :data:`EXIT_BAD_INPUT`."""
    print(error_line(e), file=sys.stderr)
    return EXIT_BAD_INPUT


def bad_input_errors() -> tuple[type[BaseException], ...]:
    """The exception types that are bad input (one line, exit 2), never a traceback."""
    from engine.errors import ConfigError, StateError

    return ConfigError, StateError, UsageError, OSError


def run_command(register: Callable[[argparse._SubParsersAction], None], name: str,
                argv: list[str] | None = None) -> int:
    """Run one subcommand stand-alone (``python -m fiberstudio.commands.NAME ...``) with the CLI's error rules."""
    parser = Parser(prog="fiberstudio")
    register(parser.add_subparsers(dest="command", required=True, parser_class=Parser))
    try:
        check_numba_env()
        args = parser.parse_args([name, *(sys.argv[1:] if argv is None else argv)])
        return int(args.func(args) or 0)
    except bad_input_errors() as e:
        return print_error(e)


# ---------------------------------------------------------------- inputs and outputs


def check_distinct_files(outputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
                         inputs: Iterable[tuple[str, str | os.PathLike[str] | None]] = ()) -> None:
    """Refuse, before anything is written, an output that is one of the inputs or another output.

    Parameters
    ----------
    outputs : iterable of (option, path)
        Every file the command will write, each with the option that names it (``"tiff"``, ``"out"``); a file an
        option writes besides its own (the ``.json`` header of ``--raw``) is listed under that option. A None
        path is skipped.
    inputs : iterable of (what, path)
        The files it reads (``"the input state file"``); None paths are skipped.

    Raises
    ------
    UsageError
        Keyed by the option of the later output: ``<path> is the input ...`` or ``<path> is also written by
        --<option>``.
    """
    from fiberstudio.outputs import same_file

    ins = [(what, p) for what, p in inputs if p is not None]
    seen: list[tuple[str, str | os.PathLike[str]]] = []
    for key, path in outputs:
        if path is None:
            continue
        for what, p in ins:
            if same_file(path, p):
                raise UsageError(key, f"{str(path)!r} is {what}: writing it would replace it; name another "
                                      "output file")
        for other, p in seen:
            if same_file(path, p):
                also = "the same option" if other == key else f"--{other}"
                raise UsageError(key, f"{str(path)!r} is also written by {also}; give each output a file of "
                                      "its own")
        seen.append((key, path))


#: the first bytes of a zip archive (an .npz): a local file header, or the end record of an empty archive
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def check_npz_file(path: str | os.PathLike[str]) -> None:
    """Refuse a file that is not a zip archive (an ``.npz``) before numpy reads it: numpy would try it as a
    pickle and answer with its ``allow_pickle`` advice.

    Raises
    ------
    engine.errors.StateError
        Keyed by the path: ``not a readable .npz state file (...)``. A missing file or a folder is left to
        `engine.state.load_state`, which names it.
    """
    from engine.errors import StateError

    p = Path(path)
    if not p.is_file():
        return
    try:
        with open(p, "rb") as fh:
            head = fh.read(6)
    except OSError as e:
        raise StateError(str(p), f"cannot read: {e.strerror or e}") from None
    if head[:4] in _ZIP_MAGIC:
        return
    if not head:
        why = "an empty file"
    elif head == b"\x93NUMPY":
        why = "a single .npy array, not an .npz archive"
    else:
        why = "not a zip archive of arrays"
    raise StateError(str(p), f"not a readable .npz state file ({why})")


def load_state_file(path: str | os.PathLike[str]) -> tuple[Any, dict, dict]:
    """`engine.state.load_state`, with one plain line for a file that is not an ``.npz`` (:func:`check_npz_file`),
    never numpy's advice on unpickling."""
    from engine.errors import StateError
    from engine.state import load_state

    check_npz_file(path)
    try:
        return load_state(path)
    except StateError as e:
        if "allow_pickle" in e.reason or "pickled" in e.reason:
            raise StateError(e.path, "not a readable .npz state file (it holds pickled Python objects, which "
                             "are never loaded)") from None
        raise


# ---------------------------------------------------------------- the config of ``CONFIG.toml | --preset``


def add_config_arguments(p: argparse.ArgumentParser, *, schedule: bool = True) -> None:
    """The arguments that name a configuration: ``CONFIG.toml``, ``--preset``, ``--seed``, ``--set``, ``--schedule``."""
    p.add_argument("config", nargs="?", help="CONFIG.toml")
    p.add_argument("--preset", help="a named preset instead of a file (see `fiberstudio presets`)")
    p.add_argument("--seed", type=int, help="override the seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, dotted (packing.max_steps=0); repeatable")
    if schedule:
        p.add_argument("--schedule", metavar="NAME|FILE",
                       help="packing schedule: auto (default), paper, dense, ... or a TOML file of rounds "
                            "(sets packing.schedule)")


def config_from_args(args: argparse.Namespace) -> Any:
    """The :class:`engine.config.Config` of CONFIG.toml or --preset, with ``--set``, ``--seed``, ``--schedule``."""
    from engine.config import apply_overrides, load_toml
    from engine.presets import preset

    if args.config and args.preset:
        raise UsageError("preset", "give a CONFIG.toml or --preset, not both")
    if args.preset:
        cfg = preset(args.preset)
    elif args.config:
        cfg = load_toml(args.config)
    else:
        raise UsageError("config", "give a CONFIG.toml or --preset NAME")
    if args.set:
        cfg = apply_overrides(cfg, args.set)
    if args.seed is not None:
        cfg = cfg.with_values({"seed": args.seed})
    if getattr(args, "schedule", None):
        cfg = cfg.with_values({"packing.schedule": schedule_arg(args.schedule)})
    from engine.schedule import check_round_values

    check_round_values(cfg.to_dict())  # before the random walk (the runner checks it again at its start)
    return cfg


def schedule_arg(text: str) -> str | dict:
    """``--schedule NAME|FILE``: a named schedule, or the schedule table of a TOML file."""
    from pathlib import Path

    from engine.schedule import SCHEDULES, check_schedule, load_schedule_file

    if text in SCHEDULES:
        return text
    if text.endswith(".toml") or Path(text).exists():
        return load_schedule_file(text)
    return check_schedule(text, "schedule")  # the one-line error naming the schedules


# ---------------------------------------------------------------- the report of a packing


def print_report(rep: dict, out: Any) -> None:
    """Print the summary of a packing's ``report.json``: status, requested/initial/final, structure, schedule."""

    def f(v, fmt="{:.4g}"):
        return "-" if v is None else fmt.format(v)

    q, i, fi = rep["requested"], rep["initial"], rep["final"]
    print(f"status {rep['status']} after {rep['steps']} steps in {rep['seconds']:.2f} s "
          f"({rep['n_fibers']} fibers, {rep['n_balls']} balls) -> {out}")
    print(f"{'':<16}{'requested':>12}{'initial':>12}{'final':>12}")
    for k in ("volume_fraction", "length", "radius", "kappa1", "kappa2", "beta"):
        print(f"{k:<16}{f(q.get(k)):>12}{f(i.get(k)):>12}{f(fi.get(k)):>12}")
    print(f"max overlap {f(fi.get('max_overlap'))} ({fi.get('overlap_pairs')} pairs), "
          f"aspect ratio {f(fi.get('aspect_ratio'))}")
    st = rep.get("structure")
    if st:
        from engine.report import structure_line

        print(structure_line(st))
        if st.get("note"):  # engine.report.structure_advice, written by build_report
            print("note: " + st["note"])
    sch = rep.get("schedule") or {}
    ran = [r for r in sch.get("rounds", []) if r.get("outcome") != "skipped"]
    if ran:
        print(f"schedule {sch.get('name')}: " + ", ".join(f"{r['name']} {r['steps']} steps ({r['outcome']})"
                                                          for r in ran))
    if rep.get("status_reason"):
        print(f"reason: {rep['status_reason']}")
    if rep["status"] == "not_converged":
        from engine.report import beyond_densest_packing

        if beyond_densest_packing((rep.get("requested") or {}).get("volume_fraction")):
            print("hint: no hardcore packing holds this request (see the warning before the run): a lower "
                  "fibers.volume_fraction or fewer fibers")
        else:
            print(f"hint: the step budget ran out after {rep['steps']} steps with overlaps left: a larger "
                  "packing.max_steps (--set packing.max_steps=N) gives the schedule's rounds more steps")
    if rep["status"] == "overlap_too_large":
        # the paper's stop limit counts fibers, not overlapping balls: dilute or short-fiber systems meet it early
        hint = ("; packing.schedule = \"auto\" (the default) goes on with pushes that resolve them"
                if sch.get("name") != "auto" else "")
        print("hint: the stop rule (total force below packing.stop_factor x window side x fibers) was met with "
              f"overlaps left{hint}")
