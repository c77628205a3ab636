"""Sweeps of issue 21's keys: ``packing.min_gap``, ``analysis.contact_distance`` and ``orientation.tensor`` vary
across realizations, and each realization's own report.json (and contacts CSV) shows its value."""

from __future__ import annotations

import csv
import json

import pytest

from fiberstudio.jobs.sweep import loads_sweep, run_sweep
from tests.naive import smallest_gap as naive_smallest_gap
from tests.systems import one_numba_thread

PLANAR = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]
TILTED = [[0.2, 0.1, 0.0], [0.1, 0.3, 0.0], [0.0, 0.0, 0.5]]

SWEEP = f"""
preset = "table1-beta1"
seeds = [1]

[base.fibers]
count = 8
[base.window]
size = [50, 50, 50]

[grid]
"analysis.contact_distance" = [0.1, 0.6]

[zip]
"packing.min_gap" = [0.0, 0.3]
"orientation.tensor" = [{PLANAR}, {TILTED}]

[pack]
contacts = true
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    with one_numba_thread():
        return run_sweep(loads_sweep(SWEEP), out, workers=0, quiet=True)


def test_each_realization_reports_its_gap_distance_and_tensor(swept):
    from engine.state import load_state

    assert len(swept.rows) == 4 and all(r["status"] == "converged" for r in swept.rows)
    seen = set()
    for row in swept.rows:
        rd = swept.out / row["run_dir"]
        rep = json.loads((rd / "report.json").read_text())
        gap, dist, tensor = row["packing.min_gap"], row["analysis.contact_distance"], row["orientation.tensor"]
        seen.add((gap, dist, json.dumps(tensor)))
        assert rep["requested"]["orientation_tensor"] == tensor
        assert rep["requested"]["beta"] is None
        assert rep["contacts"]["distance"] == dist
        # the gap is kept: checked here by brute force over every pair of non-related balls
        system, _, _ = load_state(rd / "state.npz")
        smallest = naive_smallest_gap(system, related_path=5)
        assert smallest >= gap - 1e-9
        assert rep["final"]["smallest_gap"] == pytest.approx(smallest, abs=1e-9)
        # the realization's config holds the values (config.toml is what the folder was packed with)
        text = (rd / "config.toml").read_text()
        assert f"min_gap = {gap}" in text and f"contact_distance = {dist}" in text
    assert len(seen) == 4


def test_a_larger_contact_distance_finds_at_least_as_many_contacts(swept):
    by = {}
    for row in swept.rows:
        rep = json.loads((swept.out / row["run_dir"] / "report.json").read_text())
        by[(row["packing.min_gap"], row["analysis.contact_distance"])] = rep["contacts"]["count"]
    for gap in (0.0, 0.3):
        assert by[(gap, 0.6)] >= by[(gap, 0.1)]
    # a gap of 0.3 leaves no surfaces within 0.1: no contacts at that distance
    assert by[(0.3, 0.1)] == 0 and by[(0.3, 0.6)] > 0


def test_each_realization_writes_its_contacts_csv(swept):
    for row in swept.rows:
        rd = swept.out / row["run_dir"]
        rep = json.loads((rd / "report.json").read_text())
        with open(rd / "contacts.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == rep["contacts"]["count"]
        assert all(float(r["distance"]) <= row["analysis.contact_distance"] + 1e-12 for r in rows)
        assert all(int(r["fiber_a"]) < int(r["fiber_b"]) for r in rows)


def test_results_csv_has_the_swept_values(swept):
    with open(swept.out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["packing.min_gap"]) for r in rows] == [row["packing.min_gap"] for row in swept.rows]
    assert [json.loads(r["orientation.tensor"]) for r in rows] == [row["orientation.tensor"] for row in swept.rows]


def test_the_pack_table_refuses_a_bad_contacts_option():
    from engine.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        loads_sweep(SWEEP.replace("contacts = true", 'contacts = "yes"'))
    assert e.value.key == "pack.contacts"


def test_the_dask_workers_write_the_contacts_csv_too(tmp_path):
    one = SWEEP.replace('"analysis.contact_distance" = [0.1, 0.6]', '"analysis.contact_distance" = [0.6]')
    one = one.replace('"packing.min_gap" = [0.0, 0.3]', '"packing.min_gap" = [0.3]').replace(
        f'"orientation.tensor" = [{PLANAR}, {TILTED}]', f'"orientation.tensor" = [{TILTED}]')
    res = run_sweep(loads_sweep(one), tmp_path, workers=1, threads=1, quiet=True, dashboard=None)
    (row,) = res.rows
    assert row["status"] == "converged"
    rd = res.out / row["run_dir"]
    rep = json.loads((rd / "report.json").read_text())
    with open(rd / "contacts.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == rep["contacts"]["count"]
    assert rep["requested"]["orientation_tensor"] == TILTED and rep["final"]["smallest_gap"] >= 0.3 - 1e-9
