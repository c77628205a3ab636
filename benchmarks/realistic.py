"""The realistic-input suite (issue 19): configurations unlike the paper's, packed with the defaults.

It spans radius 0.5-5, windows 20-200 (cubic and not), aspect ratio 3-60, beta 0.05-20, kappa2 10-1000, the
three radius modes with distributions, and volume fractions 0.1-0.51. ``tests/engine/test_realistic.py`` packs the
small versions in ``make test``; ``python -m benchmarks --only realistic`` packs them larger (every window side
times ``BENCH_SCALE``: about 4x the balls) and prints each case's time to converge and its steps against the
paper's scheme alone.

Each case must, with the default schedule (``auto``): converge; be hardcore by the independent KD-tree check
(``fiberstudio.reproduce.check``); keep its structure within the bands of ``engine.report`` (kappa2-hat at
least 0.6 of the walk's, kappa1-hat at least a quarter, beta-hat within 30 % of the walk's for beta <= 1 and at
least half of it for beta > 1, the measured volume fraction within a point of the request).
"""

from __future__ import annotations

import copy
import time
from typing import Any

BENCH_SCALE = 1.6


def _case(seed: int, window: float | list[float], vf: float, length: Any, radius: Any, *, beta: float = 1.0,
          kappa1: float = 10.0, kappa2: float = 100.0, mode: str | None = None, axis: str | None = None) -> dict:
    w = window if isinstance(window, list) else [float(window)] * 3
    d: dict = {"seed": seed, "window": {"size": w},
               "fibers": {"volume_fraction": vf, "length": length, "radius": radius},
               "orientation": {"beta": beta}, "bending": {"kappa1": kappa1, "kappa2": kappa2}}
    if mode:
        d["fibers"]["radius_mode"] = mode
    if axis:
        d["orientation"]["axis"] = axis
    return d


LOGNORMAL = {"dist": "lognormal", "mean": 1.5, "sd": 0.3}
CASES: dict[str, dict] = {
    # radius 0.5 in a window of 20, aspect ratio 11
    "thin-r0.5": _case(11, 20.0, 0.30, 10.0, 0.5),
    # radius 5 in a 120 x 80 x 60 window, fibers aligned with x
    "thick-r5-box": _case(12, [120.0, 80.0, 60.0], 0.20, 60.0, 5.0, beta=0.3, axis="x"),
    # per_point lognormal radii in a non-cubic window, wiggly fibers (kappa2 = 10)
    "per-point-lognormal": _case(15, [40.0, 50.0, 60.0], 0.35, 30.0, dict(LOGNORMAL), kappa2=10.0, mode="per_point"),
    # per_fiber gamma radii, normal lengths
    "per-fiber-gamma": _case(16, 50.0, 0.40, {"dist": "normal", "mean": 25.0, "sd": 5.0},
                             {"dist": "gamma", "mean": 2.0, "sd": 0.4}, beta=0.3, mode="per_fiber"),
    # planar (beta = 10), radius 1
    "planar-r1": _case(17, 30.0, 0.30, 20.0, 1.0, beta=10.0),
    # strongly aligned (beta = 0.05) in a tall window
    "aligned-0.05": _case(18, [30.0, 30.0, 90.0], 0.40, 40.0, 1.5, beta=0.05),
    # aspect ratio 25 at 35 %
    "chi25-35": _case(19, 60.0, 0.35, 96.0, 2.0),
    # no main-orientation tie, little memory
    "wiggly": _case(20, 40.0, 0.25, 30.0, 1.5, kappa1=0.0, kappa2=10.0),
    # aspect ratio 41, dilute
    "thin-long-chi41": _case(21, 25.0, 0.10, 40.0, 0.5),
    # uniform lengths 10-40 in a non-cubic window, beta = 2
    "uniform-lengths": _case(23, [50.0, 35.0, 70.0], 0.30, {"dist": "uniform", "low": 10.0, "high": 40.0}, 2.0,
                             beta=2.0),
    # aspect ratio 60, stiff (kappa2 = 300)
    "chi60-stiff": _case(24, 60.0, 0.15, 118.0, 1.0, kappa2=300.0),
    # girdle beta = 20
    "girdle-beta20": _case(35, 40.0, 0.25, 40.0, 1.0, beta=20.0),
    # aspect ratio 25 at 50 %
    "chi25-50": _case(43, 60.0, 0.50, 91.68, 1.91),
    # short fibers (aspect ratio 5) in a 200 x 200 x 100 window: the paper's criterion is met early there
    "r5-window200": _case(44, [200.0, 200.0, 100.0], 0.25, 40.0, 5.0),
    # aspect ratio 3, aligned
    "stubby-chi3": _case(46, [36.0, 30.0, 30.0], 0.35, 12.0, 3.0, beta=0.3, kappa2=30.0),
    # stiff short fibers (kappa2 = 1000, joints of about 2.6 degrees), per_point gamma radii: the paper's first
    # steps kink them, auto's restart round keeps them
    "stiff-k2-1000": _case(61, 25.0, 0.33, 5.0, {"dist": "gamma", "mean": 0.85, "sd": 0.17}, beta=1.85, axis="y",
                           kappa1=3.0, kappa2=1000.0, mode="per_point"),
    # thick stiff fibers (kappa2 = 640) with per_point lognormal radii in a large window, aligned
    "stiff-thick-k2-640": _case(62, 171.66, 0.125, 23.5, {"dist": "lognormal", "mean": 4.78, "sd": 0.86},
                                beta=0.112, kappa1=0.0, kappa2=640.0, mode="per_point"),
    # short planar fibers of uniform lengths, kappa2 = 430
    "stiff-planar-k2-430": _case(63, 44.47, 0.2, {"dist": "uniform", "low": 4.06, "high": 9.48},
                                 {"dist": "normal", "mean": 1.48, "sd": 0.36}, beta=7.7, axis="y", kappa1=3.0,
                                 kappa2=430.0, mode="per_point"),
}


def config(name: str, scale: float = 1.0):
    """The configuration of a case; ``scale`` multiplies every window side (the same fibers, more of them)."""
    from engine.config import Config

    d = copy.deepcopy(CASES[name])
    d["window"]["size"] = [float(w) * scale for w in d["window"]["size"]]
    d["estimators"] = {"every": 0}
    return Config(d)


def pack(cfg, schedule: str | None = None) -> dict:
    """Walk, pack (the config's schedule, or ``schedule``) and check one case; returns its figures."""
    from engine.packer import Packer
    from engine.randomwalk import random_walk
    from engine.report import build_report
    from engine.runner import Runner
    from fiberstudio.reproduce.check import overlap_check

    system = random_walk(cfg)
    initial = None
    pk = Packer(system, cfg)
    initial = dict(pk.history.records[0])
    t0 = time.perf_counter()
    run = Runner(pk, schedule)
    status = run.run()
    seconds = time.perf_counter() - t0
    rep = build_report(run, initial=initial)
    s = pk.system
    chk = overlap_check(s.x, s.r, s.offsets, s.box, int(cfg.packing.related_path), float(cfg.packing.softshell))
    return {"status": str(status), "seconds": seconds, "steps": pk.step_count, "n_balls": s.n_balls,
            "independent_max_overlap": chk["max_overlap"], "independent_pairs": chk["overlap_pairs"],
            "structure": rep.get("structure"),
            "rounds": [(e["name"], e["steps"], e["outcome"]) for e in run.log if e["outcome"] != "skipped"]}
