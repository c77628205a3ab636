"""``fiberstudio reproduce NAME -o OUT``: the paper's tables and figures, measured (docs/reproduction.md)."""

from __future__ import annotations

import argparse
import sys
import time

#: most seeds of ``--seeds N`` (table1 packs every seed once per beta, each run a full packing of minutes)
MAX_SEEDS = 1000

HELP = "reproduce the paper's Table I and Figs. 1, 6-10 (tables as Markdown/CSV, figures as PNG/SVG)"


def register(subparsers: argparse._SubParsersAction) -> None:
    from engine.schedule import SCHEDULES
    from fiberstudio.reproduce import NAMES

    p = subparsers.add_parser("reproduce", help=HELP, description=HELP + ".")
    p.add_argument("name", choices=NAMES + ("all", "run"), metavar="NAME",
                   help="one of " + ", ".join(NAMES) + ", all; or 'run' to pack one preset with a schedule")
    p.add_argument("-o", "--out", required=True,
                   help="output folder (OUT/<name>/ is created; 'run' writes into OUT itself)")
    p.add_argument("--quick", action="store_true", help="a reduced version (the one the tests run)")
    p.add_argument("--seeds", type=int, metavar="N", help=f"table1/fig6: number of seeds (1..N, N <= {MAX_SEEDS})")
    p.add_argument("--schedules", "--protocols", dest="schedules", metavar="LIST",
                   help="fig7/fig8/fig10: comma-separated schedules (" + ", ".join(SCHEDULES) + ")")
    p.add_argument("--preset", help="for 'run': the preset to pack")
    p.add_argument("--schedule", "--protocol", dest="schedule", metavar="NAME|FILE",
                   help="for 'run': the schedule, a name or a TOML file (default: the preset's packing.schedule)")
    p.add_argument("--seed", type=int, help="for 'run': override the seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="for 'run': override a config key of the preset (dotted); repeatable")
    p.add_argument("--threads", type=int, help="numba threads")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate the options, then reproduce; an output that cannot be written is a one-line error."""
    try:
        return _run(args)
    except OSError as e:
        raise _output_error(e, args.out) from None


def _output_error(e: OSError, out: str) -> Exception:
    """``error: <path>: <reason>`` for an output file or folder that cannot be written."""
    from engine.errors import ConfigError

    path = e.filename if e.filename is not None else out
    return ConfigError(str(path), None, f"cannot write ({e.strerror or e})")


def _run(args: argparse.Namespace) -> int:
    from engine.errors import ConfigError
    from engine.schedule import SCHEDULES
    from fiberstudio.commands.common import set_threads
    from fiberstudio.reproduce import NAMES, module

    set_threads(args.threads)
    protos = None
    if args.schedules:
        protos = tuple(t.strip() for t in args.schedules.split(",") if t.strip())
        for t in protos:
            if t not in SCHEDULES:
                raise ConfigError("schedules", t, "unknown schedule; one of " + ", ".join(SCHEDULES))
    if args.seeds is not None and not 1 <= args.seeds <= MAX_SEEDS:
        # ConfigError, not cli.UsageError: under `python -m fiberstudio.cli` that class is another copy
        raise ConfigError("seeds", args.seeds, f"must be in [1, {MAX_SEEDS}] (--seeds N runs the seeds 1..N)")
    if args.name == "run":
        return _run_one(args)
    # options that would do nothing for this NAME: refused rather than ignored (the job may run for an hour)
    for opt, given in (("--preset", args.preset), ("--schedule", args.schedule), ("--seed", args.seed),
                       ("--set", args.set)):
        if given not in (None, []):
            raise ConfigError(opt.lstrip("-"), given, f"is for 'reproduce run' only, not for {args.name!r}")
    if protos and args.name not in ("all", "fig7", "fig8", "fig10"):
        raise ConfigError("schedules", args.schedules, f"is for fig7, fig8 and fig10 (and all), not for {args.name!r}")
    if args.seeds is not None and args.name not in ("all", "table1", "fig6", "fig9"):
        raise ConfigError("seeds", args.seeds, f"is for table1, fig6 and fig9 (and all), not for {args.name!r}")
    names = NAMES if args.name == "all" else (args.name,)
    done = set()
    for name in names:
        mod = module(name)
        if mod.__name__ in done:  # fig6 and fig9 come from the same runs
            continue
        done.add(mod.__name__)
        kw = {"quick": args.quick, "quiet": args.quiet}
        if args.seeds and name in ("table1", "fig6", "fig9"):
            kw["seeds"] = tuple(range(1, args.seeds + 1))
        if protos and name in ("fig7", "fig8", "fig10"):
            kw["schedules"] = protos
        t0 = time.perf_counter()
        res = mod.run(args.out, **kw)
        print(f"{name}: done in {time.perf_counter() - t0:.1f} s -> {args.out}/{mod.__name__.rsplit('.', 1)[1]}")
        for line in res.get("lines", []):
            print("  " + line)
    return 0


def _run_one(args: argparse.Namespace) -> int:
    from engine.errors import ConfigError
    from engine.presets import preset
    from fiberstudio.commands.common import print_report
    from fiberstudio.jobs.pack import exit_code
    from fiberstudio.reproduce.packing import SCHEDULES, run_schedule, schedule

    if not args.preset:
        raise ConfigError("preset", None, "'reproduce run' needs --preset NAME")
    cfg = preset(args.preset)
    if args.set:
        from engine.config import apply_overrides

        cfg = apply_overrides(cfg, args.set)
    if args.seed is not None:
        cfg = cfg.with_values({"seed": args.seed})
    from pathlib import Path

    from engine.schedule import load_schedule_file

    if args.schedule is None:
        proto = schedule(cfg.get("packing.schedule"))
    elif args.schedule in SCHEDULES:
        proto = schedule(args.schedule)
    elif args.schedule.endswith(".toml") or Path(args.schedule).exists():
        proto = schedule(load_schedule_file(args.schedule))
    else:
        proto = schedule(args.schedule)  # the one-line error naming the schedules

    Path(args.out).mkdir(parents=True, exist_ok=True)  # an unwritable OUT fails now, not after the packing
    res = run_schedule(cfg, proto, args.out, keep_state=True)
    print_report(res.report, res.out)
    chk = res.report["independent_check"]
    for k, v in chk.items():
        print(f"independent check ({k}): max overlap {v['max_overlap']:.3g}, {v['overlap_pairs']} pairs")
    rounds = res.report["schedule"]["rounds"]
    print(f"schedule {proto.name}: " + ", ".join(
        f"{r['name']} {r['steps']} steps ({r['outcome']})" for r in rounds if r["outcome"] != "skipped"),
        file=sys.stdout)
    return exit_code(res.status)
