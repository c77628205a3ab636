"""The paper's round of ``auto`` traced over many configurations: when does the paper's scheme accept a run?

``python -m benchmarks.paper_rounds [--save DIR] SET ...`` packs every configuration of the named sets with the
default schedule and keeps, for each, the paper round's per-step largest overlap and total force, whether the
paper's round alone accepted the run (and at which step) and the rounds that ran. The sets:

* ``presets``: the Table I presets and ``chi25-iso``, and Table I with seeds 2-5 at beta 0.1, 1 and 10;
* ``realistic``: the 18 cases of ``benchmarks/realistic.py`` (their test size);
* ``rcSEED``: the 14 configurations ``benchmarks.random_configs.draw`` gives for ``SEED``;
* ``outSEED``: the 12 of ``benchmarks.random_configs.draw_outside`` (beyond the issue's ranges).

It prints one line a run and, at the end, how many runs the paper's round accepted and at which steps (the
median, the 90th percentile and the largest; how many after step 200 and after step 1000). docs/schedules.md
section 3 ("The paper's round where its overlap stops falling") and docs/pushoff.md section 5 quote the 294 runs
of ``presets realistic rc101 rc202 ... rc909 rc1111 ... rc1717 out1 out2 out3``. ``--save DIR`` writes each
trace as ``DIR/NAME.npz`` (``mo``, ``tot``, ``limit``, ``acc_limit``, ``accepted``, ``log`` as JSON), and a run
whose file exists is read from it instead of packed again.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

#: the seeds of the random samples the docs quote
QUOTED_SETS = ("presets", "realistic", *(f"rc{s}" for s in (101, 202, 303, 404, 505, 606, 707, 808, 909, 1111,
                                                             1212, 1313, 1414, 1515, 1616, 1717)),
               "out1", "out2", "out3")


def configs(which: str) -> Iterator[tuple[str, Any]]:
    """``(name, config)`` of a set (see the module docstring); the config is a preset's name or a TOML-like dict."""
    from benchmarks.random_configs import draw, draw_outside
    from benchmarks.realistic import CASES

    if which == "presets":
        for k in ("table1-beta0.1", "table1-beta1", "table1-beta10", "chi25-iso"):
            yield k, k
        for seed in (2, 3, 4, 5):
            for beta in (0.1, 1.0, 10.0):
                yield f"t1-s{seed}-b{beta}", {"seed": seed, "window": {"size": [100.0] * 3},
                                              "fibers": {"count": 100, "length": 50.0, "radius": 5.0},
                                              "orientation": {"beta": beta},
                                              "bending": {"kappa1": 10.0, "kappa2": 100.0}, "estimators": {"every": 0}}
    elif which == "realistic":
        for k, d in CASES.items():
            d = copy.deepcopy(d)
            d["estimators"] = {"every": 0}
            yield k, d
    elif which.startswith("rc") and which[2:].isdigit():
        rng = np.random.default_rng(int(which[2:]))
        for i in range(14):
            yield f"{which}-{i}", draw(rng)
    elif which.startswith("out") and which[3:].isdigit():
        rng = np.random.default_rng(int(which[3:]))
        for i in range(12):
            yield f"{which}-{i}", draw_outside(rng)
    else:
        raise ValueError(f"unknown set {which!r}: presets, realistic, rcSEED or outSEED")


def trace(cfg: Any) -> dict:
    """Pack ``cfg`` (an ``engine.config.Config``) with its schedule and return the paper round's trace: ``mo`` and
    ``tot`` (per step), ``limit`` (the stop limit), ``acc_limit`` (the acceptance limit, a length),
    ``accepted`` (the paper's round alone ended the run converged), ``log`` (the rounds that ran: name, steps,
    outcome), ``status`` and ``seconds``."""
    from engine.packer import Packer
    from engine.randomwalk import random_walk
    from engine.runner import Runner

    pk = Packer(random_walk(cfg), cfg)
    acc = float(cfg.packing.max_overlap) * float(pk.system.r.min())
    run = Runner(pk)
    t0 = time.perf_counter()
    status = run.run()
    seconds = time.perf_counter() - t0
    ran = [e for e in run.log if e["outcome"] != "skipped"]
    log = [(e["name"], int(e["steps"]), e["outcome"]) for e in ran]
    a, n0 = (int(ran[0]["start"]), int(ran[0]["steps"])) if ran else (0, 0)
    h = pk.history  # one record a step, of the configuration the step started from
    return {"mo": np.asarray(h.max_overlap[a:a + n0], dtype=np.float64),
            "tot": np.asarray(h.total[a:a + n0], dtype=np.float64), "limit": float(pk.stop_limit()),
            "acc_limit": acc, "accepted": len(log) == 1 and str(status) == "converged", "log": log,
            "status": str(status), "seconds": seconds}


def summary(runs: dict[str, dict]) -> dict[str, float]:
    """How many runs the paper's round accepted, and at which steps (its steps, from the log)."""
    steps = np.array([r["log"][0][1] for r in runs.values() if r["accepted"]], dtype=np.float64)
    out = {"runs": float(len(runs)), "accepted": float(steps.size)}
    if steps.size:
        out.update(median_steps=float(np.median(steps)), p90_steps=float(np.percentile(steps, 90)),
                   max_steps=float(steps.max()), after_200=float(np.sum(steps > 200)),
                   after_1000=float(np.sum(steps > 1000)))
    return out


def _load(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {"mo": z["mo"], "tot": z["tot"], "limit": float(z["limit"]), "acc_limit": float(z["acc_limit"]),
                "accepted": bool(z["accepted"]), "log": [tuple(e) for e in json.loads(str(z["log"]))],
                "status": str(z["status"]) if "status" in z.files else "", "seconds": math.nan}


def main(argv: list[str] | None = None) -> int:
    from engine.config import Config
    from engine.presets import preset
    from engine.tuning import set_threads

    ap = argparse.ArgumentParser(prog="python -m benchmarks.paper_rounds", description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="*", default=list(QUOTED_SETS), help="presets, realistic, rcSEED, outSEED "
                    "(default: the sets the docs quote, 294 runs)")
    ap.add_argument("--save", help="folder of the traces (read back where they exist)")
    ap.add_argument("--threads", type=int, default=2, help="numba threads (default 2)")
    args = ap.parse_args(argv)
    set_threads(args.threads)
    save = Path(args.save) if args.save else None
    if save:
        save.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict] = {}
    for which in args.sets:
        for name, d in configs(which):
            f = save / f"{name}.npz" if save else None
            if f is not None and f.exists():
                runs[name] = _load(f)
                continue
            cfg = preset(d) if isinstance(d, str) else Config(d)
            r = trace(cfg)
            runs[name] = r
            if f is not None:
                np.savez(f, mo=r["mo"], tot=r["tot"], limit=r["limit"], acc_limit=r["acc_limit"],
                         accepted=r["accepted"], log=json.dumps(r["log"]), status=r["status"])
            print(name, r["status"], f"{r['seconds']:.1f}s", r["log"], "accepted" if r["accepted"] else "",
                  flush=True)
    s = summary(runs)
    print(f"{s['runs']:.0f} runs; the paper's round accepted {s['accepted']:.0f}"
          + (f", at step {s['median_steps']:.0f} in the median, {s['p90_steps']:.0f} at the 90th percentile, "
             f"{s['max_steps']:.0f} at most; {s['after_200']:.0f} after step 200, {s['after_1000']:.0f} after step "
             "1000" if s["accepted"] else ""), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
