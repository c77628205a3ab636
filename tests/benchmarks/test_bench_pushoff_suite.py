"""Structural tests of the realistic suite against the LAMMPS push-off (``benchmarks/bench_pushoff_suite.py``).

``make test`` does not install LAMMPS, so these check the parts that do not run it: the cases, the counts and the
table, and the note without LAMMPS. The push-off itself is tested in
``test_bench_pushoff.py``.
"""

from __future__ import annotations

import math

from benchmarks import bench_pushoff_suite as S
from benchmarks.realistic import CASES, config


def test_every_case_of_the_suite_is_compared_and_its_radii_mode_reaches_the_push_off():
    """The push-off takes every case: one radius through the single cut-off, varied radii through the typed one."""
    from engine.randomwalk import random_walk

    modes = {config(n).fibers.radius_mode for n in CASES}
    assert modes == {"fixed", "per_fiber", "per_point"}
    for n in CASES:
        if config(n).fibers.radius_mode != "fixed":
            r = random_walk(config(n, 0.5)).r
            assert r.size == 0 or float(r.max()) > float(r.min()), n  # takes the varied-radii input


def _row(fs_s: float, lammps_s: float, hardcore: bool = True, reached: bool = True) -> dict:
    return {"balls": 100, "lammps_ramp": "ramp5", "lammps_s": lammps_s, "lammps_steps": 60, "lammps_reached": reached,
            "lammps_kappa1": 0.5, "lammps_kappa2": 0.9, "lammps_beta": 1.0, "fs_kappa1": 0.6, "fs_beta": 1.0,
            "fs_s": fs_s, "fs_steps": 300, "fs_tenth_steps": 80, "fs_paper_steps": 250,
            "fs_status": "converged", "fs_hardcore": hardcore, "fs_kappa2": 1.0, "fs_over_lammps": fs_s / lammps_s}


def test_summary_counts_a_case_faster_only_when_hardcore_against_a_push_off_that_got_there():
    rows = {"a": _row(0.5, 1.0), "b": _row(3.0, 1.0), "c": _row(0.5, 1.0, hardcore=False),
            "d": _row(0.5, 1.0, reached=False)}
    s = S.summary(rows)
    assert s["cases"] == 4.0 and s["cases_faster"] == 1.0
    assert math.isclose(s["median_fs_over_lammps"], 0.5)
    assert math.isnan(S.summary({})["median_fs_over_lammps"])


def test_report_has_a_line_per_case_and_the_count():
    rows = {"thin-r0.5": _row(2.0, 0.5), "planar-r1": _row(1.0, 0.25, reached=False)}
    lines = S.report(rows, 1.6)
    assert len(lines) == 2 + 2 + 1
    assert lines[2].split()[0] == "thin-r0.5" and "4.00" in lines[2]
    assert lines[2].split("|")[-3:] == ["   0.50 0.60 ", "   0.90 1.00 ", "   1.00 1.00"]  # kappa1, kappa2, beta
    assert "!" in lines[3].split("|")[1]  # the push-off that did not reach 0.1 r_min is marked
    assert "on 0 of 2 cases" in lines[4] and "median ratio 4.00" in lines[4]


def test_run_without_lammps_returns_a_note(monkeypatch):
    from benchmarks import bench_pushoff

    monkeypatch.setattr(bench_pushoff, "find_lammps", lambda: None)
    res = S.run(quick=True)
    assert list(res) == ["note"] and "reference" in res["note"]
