"""What every subcommand shares: usage errors, threads, the config of the arguments, report and error printing.

Each module in :mod:`fiberstudio.commands` adds one subcommand (``register(subparsers)``) and imports its helpers
from here, never from another command module or from :mod:`fiberstudio.cli`. Nothing here imports Qt, numba or
the jobs at import time, so that ``fiberstudio --help`` stays fast and headless.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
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
        args = parser.parse_args([name, *(sys.argv[1:] if argv is None else argv)])
        return int(args.func(args) or 0)
    except bad_input_errors() as e:
        return print_error(e)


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
