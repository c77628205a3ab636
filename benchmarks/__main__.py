"""Benchmark suite: ``python -m benchmarks [--quick] [--json] [--only NAME ...] [--plot PATH]``.

Every ``benchmarks/bench_*.py`` module is imported and its ``run(quick: bool) -> dict[str, float]`` is
called; the figures are printed as a table (``--json``: one JSON object ``{module: {figure: value}}``).
A full run of ``bench_engine`` also writes the scaling plot (default ``docs/scaling.png``).

``python -m benchmarks step --state FILE.npz --steps N [--json]`` times N full packing steps on a saved
state and prints ``{"ns_per_ball_step": ..., "n_balls": ...}``.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import pkgutil
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_PLOT = HERE.parent / "docs" / "scaling.png"


def modules() -> list[str]:
    """Names of the ``bench_*`` modules, sorted."""
    return sorted(m.name for m in pkgutil.iter_modules([str(HERE)]) if m.name.startswith("bench_"))


def _fmt(v: object) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if v != 0 and (abs(v) >= 1e6 or abs(v) < 1e-3):
            return f"{v:.4g}"
        return f"{v:.4g}" if abs(v) < 100 else f"{v:.1f}"
    return str(v)


def run_all(quick: bool, only: list[str] | None, plot: str | None) -> dict[str, dict]:
    results: dict[str, dict] = {}
    for name in modules():
        short = name[len("bench_"):]
        if only and name not in only and short not in only:
            continue
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
            kwargs = {}
            if "plot" in inspect.signature(mod.run).parameters and not quick:
                kwargs["plot"] = plot
            res = mod.run(quick, **kwargs)
        except Exception as e:  # one broken benchmark must not hide the others
            traceback.print_exc()
            res = {"error": f"{type(e).__name__}: {e}"}
        res = dict(res)
        res["_seconds"] = time.perf_counter() - t0
        results[name] = res
        print(f"[{name} done in {res['_seconds']:.1f} s]", file=sys.stderr, flush=True)
    return results


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 (got {v})")
    return v


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "step":
        ap = argparse.ArgumentParser(prog="python -m benchmarks step", description="time packing steps on a state")
        ap.add_argument("--state", required=True, help="state file (.npz) written by Packer.save / fiberstudio pack")
        ap.add_argument("--steps", type=_positive_int, default=20, help="steps to time (at least 1; default 20)")
        ap.add_argument("--json", action="store_true")
        a = ap.parse_args(argv[1:])
        from benchmarks.bench_engine import run_step_file
        from engine.errors import ConfigError, StateError

        try:
            res = run_step_file(a.state, a.steps)
        except (StateError, ConfigError, OSError) as e:  # a bad state file: one line, no traceback
            print(f"python -m benchmarks step: error: {e}", file=sys.stderr)
            return 2
        if a.json:
            print(json.dumps(res))
        else:
            for k, v in res.items():
                print(f"{k}: {_fmt(v)}")
        return 0
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a fast subset")
    ap.add_argument("--json", action="store_true", help="print every figure as JSON")
    ap.add_argument("--only", nargs="*", help="module names (bench_engine or engine, ...)")
    ap.add_argument("--plot", default=str(DEFAULT_PLOT), help="scaling plot path (full runs; '' for none)")
    a = ap.parse_args(argv)
    known = modules()
    unknown = [m for m in a.only or [] if m not in known and f"bench_{m}" not in known]
    if unknown:
        names = ", ".join(m[len("bench_"):] for m in known)
        ap.error(f"--only: no benchmark module {', '.join(map(repr, unknown))} (known: {names})")
    results = run_all(a.quick, a.only, a.plot or None)
    if a.json:
        print(json.dumps(results, indent=2, default=float))
    else:
        for name, res in results.items():
            print(f"\n== {name}")
            width = max((len(k) for k in res), default=10)
            for k, v in res.items():
                print(f"  {k:<{width}}  {_fmt(v)}")
    return 1 if any("error" in r for r in results.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
