"""The realistic suite against the LAMMPS push-off (issue 19's speed target).

Issue 19 asks that, on every realistic case, the default schedule reach a converged hardcore state in less wall
time than a LAMMPS "fast push-off" needs to reach a largest overlap of 0.1 r_min on the same chains. This module
runs that comparison on the cases of ``benchmarks/realistic.py`` (every window side times ``BENCH_SCALE``, as
``bench_realistic``), with the push-off of :mod:`benchmarks.bench_pushoff` (the same input, both ramps, the
faster one reported) and Fiber Studio's default schedule on the same random walk, once each (the steps are
exact; the times are one run's, so read the ratios to a factor of about 1.5 on this shared machine).

Where the radii vary (``per_fiber``, ``per_point``), the push-off types its balls by radius bins, with the soft
cut-off ``r_I + r_J`` per pair of types, and stops on each ball's own radius
(:func:`benchmarks.bench_pushoff.lammps_input_radii`). Each row also gives the steps of the paper's round, which
``auto`` runs first and bit for bit wherever the paper's scheme accepts the
run (SPEC 3.8): those steps alone are a floor under Fiber Studio's time to hardcore.

Figures (``run(quick)``; ``quick``: the first two cases at the small scale), for each case ``{case}``:
``{case}_balls``, ``{case}_lammps_s`` / ``_lammps_steps`` (the faster ramp to 0.1 r_min, set-up included),
``{case}_lammps_reached`` (1 if it got there within ``MAX_STEPS``), ``{case}_fs_s`` / ``_fs_steps`` (to
converged and the end step), ``{case}_fs_tenth_steps``, ``{case}_fs_paper_steps`` (the paper's round),
``{case}_fs_over_lammps``, ``{case}_fs_hardcore`` (the independent check), ``{case}_{code}_kappa1`` /
``_kappa2`` / ``_beta`` over the walk's (``code``: ``lammps`` at its 0.1 r_min point, ``fs`` at hardcore);
and ``cases``, ``cases_faster`` (Fiber Studio to hardcore in less time than LAMMPS to 0.1 r_min),
``median_fs_over_lammps``.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.bench_pushoff import NO_LAMMPS, PROTOCOLS, max_overlap, prepare, run_fiberstudio, run_lammps, structure
from benchmarks.realistic import BENCH_SCALE, CASES, config

#: LAMMPS's step cap on a suite case (the push-off reaches 0.1 r_min in 50-110 steps on the issue's cases; a
#: case that needs more than this is reported as not reached).
MAX_STEPS = 20_000
#: The structure figures recorded, each over the walk's.
KEPT = ("kappa1", "kappa2", "beta")


def bench_case(name: str, exe: str, scale: float) -> dict:
    """Both ramps and Fiber Studio's default once on case ``name`` at ``scale``."""
    from engine.randomwalk import random_walk

    cfg = config(name, scale)
    walk = random_walk(cfg)
    rp = int(cfg.packing.related_path)
    ref = structure(walk, cfg.axis)
    ramps = {}
    with tempfile.TemporaryDirectory(prefix="fs-pushoff-suite-") as tmp:
        for proto in PROTOCOLS:
            work = Path(tmp) / proto.name
            work.mkdir()
            r = run_lammps(exe, walk, rp, proto, work, max_steps=MAX_STEPS)
            x = r.pop("x")
            r["max_overlap"] = max_overlap(walk, x, rp)
            final = walk.copy()
            final.x = x
            st = structure(final, cfg.axis)
            r.update({k: st[k] / ref[k] for k in KEPT})
            ramps[proto.name] = r
    reached = {k: v for k, v in ramps.items() if v["reached"]}
    best_name = min(reached or ramps, key=lambda k: (reached or ramps)[k]["run_s"])
    lm = ramps[best_name]
    fs = run_fiberstudio(cfg, walk)
    st = structure(fs.pop("system"), cfg.axis)
    paper = next((st for nm, st, _o in fs["rounds"] if nm == "paper"), 0)
    row = {"balls": walk.n_balls, "lammps_ramp": best_name, "lammps_s": lm["run_s"], "lammps_steps": lm["steps"],
           "lammps_reached": bool(reached), "fs_s": fs["s"], "fs_steps": fs["steps"],
           "fs_tenth_steps": fs["tenth_steps"], "fs_paper_steps": paper, "fs_status": fs["status"],
           "fs_hardcore": fs["hardcore"], "fs_over_lammps": fs["s"] / lm["run_s"]}
    for k in KEPT:
        row[f"lammps_{k}"] = lm[k]
        row[f"fs_{k}"] = st[k] / ref[k]
    print(f"[bench_pushoff_suite {name}: LAMMPS {best_name} {lm['run_s']:.2f} s {lm['steps']} steps"
          f"{'' if reached else ' (not reached)'}; Fiber Studio {fs['s']:.2f} s {fs['steps']} steps "
          f"({fs['status']}, paper round {paper})]", file=sys.stderr, flush=True)
    return row


def summary(rows: dict[str, dict]) -> dict[str, float]:
    """The counts over the compared cases: how many, how many where Fiber Studio is faster, the median ratio."""
    ratios = [r["fs_over_lammps"] for r in rows.values()]
    faster = sum(1 for r in rows.values() if r["fs_hardcore"] and r["lammps_reached"] and r["fs_over_lammps"] < 1.0)
    return {"cases": float(len(rows)), "cases_faster": float(faster),
            "median_fs_over_lammps": statistics.median(ratios) if ratios else float("nan")}


def report(rows: dict[str, dict], scale: float) -> list[str]:
    """The side-by-side table."""
    lines = [f"realistic suite (windows x {scale:g}) against the LAMMPS push-off (the faster of "
             f"{', '.join(p.name for p in PROTOCOLS)} to 0.1 r_min; one run each):",
             f"  {'case':18s} {'balls':>6s} | {'LAMMPS to 0.1':>18s} | {'FS to hardcore':>16s} {'paper':>6s} "
             f"{'to 0.1':>6s} | FS/LMP | kappa1 LMP FS | kappa2 LMP FS | beta LMP FS"]
    for name, r in rows.items():
        lines.append(
            f"  {name:18s} {r['balls']:6d} | {r['lammps_s']:6.2f} s {r['lammps_steps']:6d} st"
            f"{' ' if r['lammps_reached'] else '!'} | {r['fs_s']:6.2f} s {r['fs_steps']:5d} st"
            f"{'' if r['fs_hardcore'] else '!'} {r['fs_paper_steps']:6d} {r['fs_tenth_steps']:6d}"
            f" | {r['fs_over_lammps']:6.2f} |"
            + " |".join(f"   {r[f'lammps_{k}']:4.2f} {r[f'fs_{k}']:4.2f}" for k in KEPT))
    s = summary(rows)
    lines.append(f"  Fiber Studio to hardcore faster than LAMMPS to 0.1 r_min on {s['cases_faster']:.0f} of "
                 f"{s['cases']:.0f} cases (median ratio {s['median_fs_over_lammps']:.2f}); 'paper': the steps of "
                 "auto's first round, the paper's scheme; '!': LAMMPS did not reach 0.1 r_min within "
                 f"{MAX_STEPS} steps, or Fiber Studio's end state overlaps")
    return lines


def run(quick: bool = False) -> dict[str, Any]:
    """The comparison (see the module docstring)."""
    exe = prepare("bench_pushoff_suite")
    if exe is None:
        return {"note": NO_LAMMPS}
    import numba

    names = list(CASES)
    scale = 1.0 if quick else BENCH_SCALE
    if quick:
        names = names[:2]
    rows = {name: bench_case(name, exe, scale) for name in names}
    for line in report(rows, scale):
        print(line, file=sys.stderr)
    out: dict[str, Any] = {"threads": float(numba.get_num_threads())}
    for name, r in rows.items():
        for k in ("balls", "lammps_s", "lammps_steps", "fs_s", "fs_steps", "fs_tenth_steps", "fs_paper_steps",
                  "fs_over_lammps") + tuple(f"{c}_{k}" for c in ("lammps", "fs") for k in KEPT):
            out[f"{name}_{k}"] = float(r[k])
        out[f"{name}_lammps_reached"] = float(r["lammps_reached"])
        out[f"{name}_fs_hardcore"] = "yes" if r["fs_hardcore"] else "no"
    out.update(summary(rows))
    return out
