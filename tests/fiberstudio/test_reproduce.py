"""``fiberstudio reproduce table1 --quick`` and ``reproduce fig7 --quick`` against the paper's numbers.

Each band below says why it is as wide as it is. The quick versions run one
seed (seed 1), so the bands must hold for a single realization of 100 fibers,
not only for a mean; docs/reproduction.md has the multi-seed numbers.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from fiberstudio.cli import main

pytestmark = pytest.mark.slow

# Table I of the paper (SPEC 6)
PAPER = {
    0.1: {"volume_fraction": 0.4394, "length": 50.66, "radius": 4.99, "kappa1": 9.91, "kappa2": 96.32, "beta": 0.134},
    1.0: {"volume_fraction": 0.4390, "length": 50.75, "radius": 4.98, "kappa1": 8.21, "kappa2": 80.95, "beta": 0.87},
    10.0: {"volume_fraction": 0.4410, "length": 50.90, "radius": 4.98, "kappa1": 8.03, "kappa2": 82.39, "beta": 5.6},
}
REQUESTED_VF = 0.44483


def _rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k, v in list(r.items()):
            try:
                r[k] = float(v)
            except (TypeError, ValueError):
                pass
    return rows


@pytest.fixture(scope="module")
def table1(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "table1", "--quick", "--quiet", "-o", str(out)]) == 0
    rows = _rows(out / "table1" / "runs.csv")
    return {"out": out / "table1", "rows": {(r["schedule"], r["beta_requested"]): r for r in rows}}


@pytest.fixture(scope="module")
def fig7(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("reproduce7")
    assert main(["reproduce", "fig7", "--quick", "--quiet", "-o", str(out)]) == 0
    return {"out": out / "fig7", "json": json.loads((out / "fig7" / "fig7.json").read_text()),
            "runs": _rows(out / "fig7" / "fig7_runs.csv")}


def test_table1_outputs_written(table1):
    d = table1["out"]
    for name in ("table1.md", "table1.csv", "table1_schedules.md", "table1_schedules.csv", "runs.csv"):
        assert (d / name).stat().st_size > 0, name
    md = (d / "table1.md").read_text()
    assert "beta = 10 + orientation force" in md  # the fourth column
    reports = list((d / "runs").glob("*/report.json"))
    assert len(reports) == len(table1["rows"])
    rep = json.loads(reports[0].read_text())
    assert {"status", "steps", "requested", "initial", "final", "schedule", "independent_check"} <= set(rep)


@pytest.mark.parametrize("beta", [0.1, 1.0, 10.0])
def test_table1_paper_model(table1, beta):
    r = table1["rows"][("paper", beta)]
    p = PAPER[beta]
    # The paper's model must give an accepted hardcore packing of the Table I system.
    assert r["status"] == "converged"
    # Independent KD-tree check after the shrink end step: no overlapping non-related pair at all.
    assert r["independent_max_overlap_rp5"] == 0.0 and r["independent_overlap_pairs_rp5"] == 0
    # Density: the paper got 43.90-44.10 % for 44.48 % requested. Ours is 0.5-0.8 points lower over seeds 1-5
    # (43.15-43.38 %, sd 0.1-0.2: the fibers shorten by up to 1 % where the paper's got longer,
    # docs/reproduction.md); band: paper -1.5 .. +0.6 points.
    assert p["volume_fraction"] - 0.015 <= r["volume_fraction"] <= p["volume_fraction"] + 0.006
    # Length: the paper's fibers got 1.3-1.8 % longer, ours come out within -1.5 % .. +1 % of 50; band 49 .. 51.5.
    assert 49.0 <= r["length"] <= 51.5
    # Radius: the shrink end step removes at most 0.05 r_min; the paper's 4.98-4.99 and ours both sit in 4.95 .. 5.
    assert 4.95 <= r["radius"] <= 5.0
    # beta-hat: the MLE from 100 chords has a relative sd of about 15-20 % (the sd over seeds is 0.02 / 0.2 / 0.7),
    # so the band is the paper's value -35 % .. +45 % (beta = 1 comes out 1.0-1.3 for our seeds vs 0.87).
    assert 0.65 * p["beta"] <= r["beta"] <= 1.45 * p["beta"]
    # kappa1-hat: paper 9.91 / 8.21 / 8.03; ours over seeds 1-5 9.44 +- 1.41 / 7.57 +- 0.41 / 7.64 +- 0.65:
    # band paper +- 3 (about two single-seed sd at beta = 0.1).
    assert abs(r["kappa1"] - p["kappa1"]) <= 3.0
    # kappa2-hat: paper 96.3 / 81.0 / 82.4; ours over seeds 1-5 89.6 +- 5.2 / 79.3 +- 3.4 / 78.7 +- 4.4, once the
    # angle force opens sharp folds instead of closing them (docs/reproduction.md). Band: paper -22 % .. +12 %,
    # the mean minus 2.5 sd at beta = 0.1 and 1. The engine before that fix gave 40-60 and fails this band.
    assert 0.78 * p["kappa2"] <= r["kappa2"] <= 1.12 * p["kappa2"]


@pytest.mark.parametrize("beta", [0.1, 1.0, 10.0])
def test_table1_bending_held_closer(table1, beta):
    r = table1["rows"][("bending", beta)]
    assert r["status"] == "converged"
    assert r["independent_max_overlap_rp5"] == 0.0
    # The target: final kappa2-hat >= 90 for the Table I runs (paper 81-96).
    assert r["kappa2"] >= 90.0
    # It must not buy that with density: within the paper's distance to the request (0.6 points) of 44.48 %.
    assert abs(r["volume_fraction"] - REQUESTED_VF) <= 0.006
    # Length within 3 % of 50 (the paper's fibers: +1.3-1.8 %), radius as above.
    assert 48.5 <= r["length"] <= 51.5 and 4.95 <= r["radius"] <= 5.0


def test_table1_orientation_force(table1):
    r = table1["rows"][("orient", 10.0)]
    p = PAPER[10.0]
    assert r["status"] == "converged"
    assert r["independent_max_overlap_rp5"] == 0.0
    # The target: beta-hat stays at 9 or more for beta = 10 (the paper got 5.6).
    assert r["beta"] >= 9.0
    # Density at least as close to the request as the paper's (|44.10 - 44.48| = 0.38 points), up to the
    # single-seed spread: over seeds 1-5 the schedule gives 44.51-44.91 % (mean 44.69, sd 0.14; seed 1 44.91),
    # so one seed may lie 0.1 point beyond the paper's distance.
    assert abs(r["volume_fraction"] - REQUESTED_VF) <= abs(p["volume_fraction"] - REQUESTED_VF) + 0.001
    # kappa2 at least as close to 100 as the paper's 82.39.
    assert r["kappa2"] >= p["kappa2"]
    # kappa1 at least as close to 10 as the paper's 8.03, up to the single-seed spread: over seeds 1-5 the
    # schedule gives 8.37 +- 0.49 (seed 1: 8.02; docs/reproduction.md), so one seed must reach 8.03 - 0.5. Without
    # the collective translation the same orientation force gives 5.7 +- 0.2, far below this band.
    assert r["kappa1"] >= p["kappa1"] - 0.5


def test_fig7_quick(fig7):
    d = fig7["out"]
    for name in ("fig7.png", "fig7.svg", "fig7.md", "fig7.csv", "fig7_runs.csv"):
        assert (d / name).stat().st_size > 0, name
    pts = fig7["json"]["points"]
    pt = next(p for p in pts if p["beta"] == 0.1 and p["aspect_ratio"] == 9)
    best = pt["best"]
    assert best is not None and best["accepted"]
    # The target for the quick point: at or above 70 % (the paper's maximum is 72.0075 %),
    # measured on the voxel image after the end step.
    assert best["vf_final"] >= 0.70
    # Zero overlap by the independent KD-tree check, for the SPEC relation and for the schedule's own (stricter) one.
    assert best["indep_max_overlap_rp5"] == 0.0 and best["indep_pairs_rp5"] == 0
    assert best["indep_max_overlap_own"] == 0.0 and best["indep_pairs_own"] == 0
    # The structure survives: aspect ratio within 5 % of 9 (shrink and length changes), beta-hat near 0.1.
    assert abs(best["aspect_ratio_final"] - 9.0) <= 0.45
    assert 0.07 <= best["beta_hat"] <= 0.2
    assert math.isfinite(best["kappa2"])
    # every sub-run wrote its report.json
    assert all((Path(r["dir"]) / "report.json").exists() for r in fig7["runs"])


def test_reproduce_run_uses_the_engine_schedule_names(tmp_path, capsys):
    """``reproduce run --schedule NAME`` packs through the engine schedule of that name; without it, the
    preset's own packing.schedule (auto); an unknown name is one line naming the schedules."""
    assert main(["reproduce", "run", "--preset", "table1-beta0.1", "--schedule", "fast", "-o",
                 str(tmp_path / "f")]) == 0
    rep = json.loads((tmp_path / "f" / "report.json").read_text())
    assert rep["schedule"]["name"] == "fast" and rep["schedule"]["definition"]["overrides"] == {"related_path": 3}
    assert rep["independent_check"]["related_path_3"]["overlap_pairs"] == 0
    assert main(["reproduce", "run", "--preset", "table1-beta0.1", "-o", str(tmp_path / "a")]) == 0
    assert json.loads((tmp_path / "a" / "report.json").read_text())["schedule"]["name"] == "auto"
    capsys.readouterr()
    assert main(["reproduce", "run", "--preset", "table1-beta0.1", "--schedule", "fastest", "-o",
                 str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fastest" in err[0] and "auto" in err[0] and "dense" in err[0]


@pytest.mark.parametrize("argv, word", [
    (["table1", "--set", "packing.max_steps=5"], "set"), (["table1", "--schedule", "paper"], "schedule"),
    (["table1", "--seed", "3"], "seed"), (["table1", "--preset", "table1-beta1"], "preset"),
    (["fig6", "--schedules", "paper"], "schedules"), (["fig7", "--seeds", "2"], "seeds")])
def test_an_option_that_would_do_nothing_for_the_name_is_refused_before_any_run(tmp_path, capsys, argv, word):
    """``reproduce table1 --set packing.max_steps=5`` ignored the option and started the 65-run job."""
    out = tmp_path / "o"
    assert main(["reproduce", *argv, "--quiet", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {word}:" in err[0] and argv[0] in err[0]
    assert not out.exists()
