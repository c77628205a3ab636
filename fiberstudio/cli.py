"""The ``fiberstudio`` command line: the parser over the command modules, and the one error handler.

Each subcommand is a module of :mod:`fiberstudio.commands` with ``register(subparsers)`` (listed in
:data:`COMMAND_MODULES`); their shared helpers are in :mod:`fiberstudio.commands.common`. Bad input (a bad key or
value, a missing or corrupt file, an output that cannot be written) prints one line ``error: <key>: <reason>`` and
exits with code 2; a packing that did not converge (or whose overlap stayed too large) exits with 3 after writing
its outputs. A command module that fails to import is an error (a broken install), never a silently missing
subcommand. A ``NUMBA_NUM_THREADS`` numba cannot start with is refused the same way, before numba is imported.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from fiberstudio.commands.common import EXIT_BAD_INPUT, Parser, bad_input_errors, check_numba_env, print_error

#: the subcommands, in the order ``fiberstudio --help`` lists them
COMMAND_MODULES = (
    "fiberstudio.commands.presets",
    "fiberstudio.commands.pack",
    "fiberstudio.commands.render",
    "fiberstudio.commands.export",
    "fiberstudio.commands.gui",
    "fiberstudio.commands.reproduce",
    "fiberstudio.commands.sweep",
    "fiberstudio.commands.fit",
)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand (each command module's ``register``)."""
    p = Parser(prog="fiberstudio", description="Dense hardcore systems of bending fibers (Altendorf & Jeulin 2011).")
    sub = p.add_subparsers(dest="command", parser_class=Parser)
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fiberstudio`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        check_numba_env()  # before anything imports numba, which fails (or crashes) on a bad count
        parser = build_parser()
        if not argv:
            argv = ["gui"]
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except bad_input_errors() as e:
        return print_error(e)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    # run the imported module's main, not this __main__ copy's: the commands raise
    # fiberstudio.commands.common.UsageError, which is the same class either way
    from fiberstudio.cli import main as _main

    sys.exit(_main())

__all__ = ["COMMAND_MODULES", "EXIT_BAD_INPUT", "build_parser", "main"]
