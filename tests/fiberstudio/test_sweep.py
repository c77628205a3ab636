"""Sweeps: the sweep file format, up-front validation, a real 2-worker LocalCluster, failures, reruns."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.config import Config
from engine.errors import ConfigError
from fiberstudio import cli
from fiberstudio.jobs.sweep import loads_sweep, point_id, realization_state, run_one

BASE = """
[base]
window.size = 30.0
fibers = { count = 6, length = 8.0, radius = 1.5 }
packing.max_steps = 200
estimators = { every = 0, voxel_size = 1.0 }
"""

GRID_SWEEP = "seeds = 2\n" + BASE + """
[grid]
"orientation.beta" = [0.1, 1, 10]
"""

# one point converges, one cannot (tiny stop factor, few steps, the paper's scheme alone), one fails at run time: the
# drawn Weibull radii are too large for the window (the up-front check uses 2 x scale)
FAIL_SWEEP = "seeds = [1, 2]\n" + BASE + """
[zip]
"fibers.radius_mode" = ["fixed", "fixed", "per_fiber"]
"fibers.radius" = [1.5, 1.5, { dist = "weibull", shape = 0.5, scale = 3.7 }]
"fibers.count" = [6, 60, 30]
"packing.stop_factor" = [0.002, 1e-9, 0.002]
"packing.max_steps" = [200, 20, 200]
"packing.schedule" = ["auto", "paper", "auto"]
"""


def _rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _main(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ------------------------------------------------------------------ format


def test_grid_zip_seeds_product():
    sw = loads_sweep("seeds = 3\n" + BASE + """
[grid]
orientation.beta = [0.1, 1.0]
"bending.kappa1" = [1, 10, 100]
[zip]
"fibers.length" = [6.0, 9.0]
"fibers.radius" = [1.0, 1.5]
""")
    assert sw.keys == ["orientation.beta", "bending.kappa1", "fibers.length", "fibers.radius"]
    assert len(sw.points) == 2 * 3 * 2 and sw.seeds == [1, 2, 3]
    assert len(sw.realizations) == 36
    assert len({r.run_id for r in sw.realizations}) == 36
    first = sw.realizations[0]
    assert first.values == {"orientation.beta": 0.1, "bending.kappa1": 1.0, "fibers.length": 6.0, "fibers.radius": 1.0}
    assert first.config.get("orientation.beta") == 0.1 and first.config.seed == 1
    assert first.config.get("window.size") == [30.0, 30.0, 30.0] and first.config.fibers.count == 6
    # the zip lists vary together
    assert {(r.values["fibers.length"], r.values["fibers.radius"]) for r in sw.realizations} == {(6.0, 1.0), (9.0, 1.5)}


def test_point_ids_are_stable_and_normalized():
    a = loads_sweep(BASE + '[grid]\n"orientation.beta" = [1, 10]\n')
    b = loads_sweep(BASE + '[grid]\n"orientation.beta" = [10.0, 1.0, 0.5]\n')
    ids_a = {r.values["orientation.beta"]: r.point_id for r in a.realizations}
    ids_b = {r.values["orientation.beta"]: r.point_id for r in b.realizations}
    assert ids_a[1.0] == ids_b[1.0] and ids_a[10.0] == ids_b[10.0]
    assert point_id({"orientation.beta": 1.0}) == ids_a[1.0]


def test_preset_base_and_list_seeds():
    sw = loads_sweep('preset = "table1-beta1"\nseeds = [7, 3]\n[base]\npacking.max_steps = 5\n'
                     '[grid]\n"fibers.count" = [10, 20]\n')
    cfgs = [r.config for r in sw.realizations]
    assert [c.seed for c in cfgs] == [7, 3, 7, 3]
    assert all(c.get("packing.max_steps") == 5 and c.get("bending.kappa2") == 100.0 for c in cfgs)
    assert [c.fibers.count for c in cfgs] == [10, 10, 20, 20]
    # no seeds: the base seed, one realization per point
    sw = loads_sweep('preset = "table1-beta1"\n')
    assert [r.seed for r in sw.realizations] == [1] and sw.keys == []


def test_base_file_and_dist_subkeys(tmp_path):
    (tmp_path / "base.toml").write_text('seed = 4\n[fibers]\ncount = 5\nlength = { dist = "normal", mean = 8.0, '
                                        'sd = 1.0 }\nradius = 1.0\n[window]\nsize = 30.0\n')
    sw = loads_sweep('base = "base.toml"\n[grid]\n"fibers.length.sd" = [0.5, 2.0]\n[pack]\ncheckpoint_every = 50\n'
                     'exports = ["vtp"]\n', base_dir=tmp_path)
    assert [r.config.get("fibers.length")["sd"] for r in sw.realizations] == [0.5, 2.0]
    assert [r.seed for r in sw.realizations] == [4, 4]
    assert sw.checkpoint_every == 50 and sw.exports == ("vtp",) and sw.snapshot is False


@pytest.mark.parametrize("text, key", [
    ('[grid]\n"orientation.beta" = [1.0, -1.0]\n', "orientation.beta"),
    ('[grid]\n"orientation.betta" = [1.0]\n', "orientation.betta"),
    ('[grid]\n"orientation.beta" = 1.0\n', "orientation.beta"),
    ('[grid]\n"orientation.beta" = []\n', "orientation.beta"),
    ('[grid]\n"seed" = [1, 2]\n', "seed"),
    ('[zip]\n"orientation.beta" = [1.0, 2.0]\n"bending.kappa1" = [1.0]\n', "zip"),
    ('[grid]\n"orientation.beta" = [1.0]\n[zip]\n"orientation.beta" = [2.0]\n', "orientation.beta"),
    ('[grid]\n"orientation.beta" = [1.0, 1]\n', "orientation.beta"),
    ('seeds = 0\n', "seeds"),
    ('seeds = [1, 1]\n', "seeds"),
    ('seeds = "three"\n', "seeds"),
    ('[pack]\ncheckpoint_every = -1\n', "pack.checkpoint_every"),
    ('[pack]\nexports = ["gif"]\n', "pack.exports"),
    ('[pack]\nthreads = 2\n', "pack.threads"),
    ('[orientation]\nbeta = 2.0\n', "orientation"),
    ('[grid]\n"fibers.length.sd" = [1.0]\n', "fibers.length.sd"),
    ('[grid]\n"window.size" = [[30.0, 30.0, 3.0]]\n', "window.size"),
])
def test_bad_sweep_files_name_the_key(text, key):
    if text.startswith("seeds"):  # top-level keys come before the first table
        text, tables = text, BASE
    else:
        text, tables = BASE, text
    with pytest.raises(ConfigError) as e:
        loads_sweep(text + tables)
    assert e.value.key == key


def test_top_level_key_inside_base_gets_a_hint():
    with pytest.raises(ConfigError) as e:
        loads_sweep(BASE + "seeds = 3\n")
    assert e.value.key == "base.seeds" and "before the first [table]" in e.value.reason


def test_bad_base_and_preset():
    with pytest.raises(ConfigError) as e:
        loads_sweep('preset = "nope"\n')
    assert e.value.key == "preset"
    with pytest.raises(ConfigError) as e:
        loads_sweep('[base]\npacking.rho = 2.0\n')
    assert e.value.key == "packing.rho" and "[base]" in e.value.reason
    with pytest.raises(ConfigError) as e:
        loads_sweep('[base]\nfibers = { count = 5, volume_fraction = 0.1 }\n')
    assert e.value.key == "fibers.volume_fraction"
    with pytest.raises(ConfigError) as e:
        loads_sweep("seeds = [1\n", name="s.toml")
    assert e.value.key == "s.toml" and "invalid TOML" in e.value.reason


def test_cli_refuses_a_bad_sweep_with_exit_2(tmp_path, capsys):
    p = _write(tmp_path, BASE + '[grid]\n"packing.rho" = [0.2, 7]\n')
    code, _, err = _main(["sweep", str(p), "-o", str(tmp_path / "out")], capsys)
    assert code == 2
    assert err.startswith("error: packing.rho: must be in [0, 1]")
    assert not (tmp_path / "out").exists()  # refused before anything is written
    code, _, err = _main(["sweep", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "file not found" in err
    p = _write(tmp_path, GRID_SWEEP, "ok.toml")
    code, _, err = _main(["sweep", str(p), "-o", str(tmp_path / "out"), "--workers", "0"], capsys)
    assert code == 2 and err.startswith("error: workers:")


def test_dry_run_lists_realizations(tmp_path, capsys):
    p = _write(tmp_path, GRID_SWEEP)
    code, out, _ = _main(["sweep", str(p), "--dry-run"], capsys)
    assert code == 0
    assert "6 realizations (3 points x 2 seeds)" in out and out.count("-seed") == 6


def test_sweep_command_imports_no_qt_nor_dask():
    import subprocess

    code = ("import sys; import fiberstudio.commands.sweep, fiberstudio.jobs.sweep; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('PySide6', 'pyvistaqt', 'pyqtgraph', 'dask', "
            "'distributed')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------- one realization


def _tiny(seed: int = 1, **packing) -> Config:
    return Config({"seed": seed, "window": {"size": 24.0}, "fibers": {"count": 12, "length": 8.0, "radius": 1.2},
                   "packing": packing, "estimators": {"every": 5, "voxel_size": 1.0}})


def test_run_one_skips_resumes_and_records_errors(tmp_path, one_thread):
    from fiberstudio.jobs.pack import CHECKPOINT, run_pack

    cfg = _tiny()
    ref = run_pack(cfg, tmp_path / "ref", snapshot=False)
    assert ref.status == "converged" and ref.report["steps"] > 3
    rd = tmp_path / "r"
    row = run_one(cfg.to_dict(), str(rd), threads=1)
    assert row["status"] == "converged" and row["action"] == "ran" and row["error"] == ""
    assert row["steps"] == ref.report["steps"] and row["final_kappa1"] == ref.report["final"]["kappa1"]
    assert realization_state(rd, cfg) == "done"
    mtime = (rd / "state.npz").stat().st_mtime_ns
    row = run_one(cfg.to_dict(), str(rd))
    assert row["action"] == "skipped" and (rd / "state.npz").stat().st_mtime_ns == mtime
    # another config in the same folder is not "done": it is redone from scratch
    assert realization_state(rd, _tiny(seed=2)) == "fresh"
    # nor is a run whose end step failed (pack kept the packed state and put the error in the report)
    import json

    rep = json.loads((rd / "report.json").read_text())
    (rd / "report.json").write_text(json.dumps({**rep, "error": "ConfigError: end step"}))
    assert realization_state(rd, cfg) != "done"
    (rd / "report.json").write_text(json.dumps(rep))
    assert realization_state(rd, cfg) == "done"

    # an unfinished realization resumes from its checkpoint and ends exactly like the uninterrupted run
    rd2 = tmp_path / "r2"

    class Stop(Exception):
        pass

    def stop(pk, rec):
        if pk.step_count == 3:
            raise Stop

    with pytest.raises(Stop):
        run_pack(cfg, rd2, snapshot=False, checkpoint_every=1, on_step=stop)
    assert realization_state(rd2, cfg) == "resume"
    row = run_one(cfg.to_dict(), str(rd2), checkpoint_every=1)
    assert row["action"] == "resumed" and row["status"] == "converged"
    with np.load(rd2 / "state.npz") as a, np.load(tmp_path / "ref" / "state.npz") as b:
        assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["r"], b["r"])
        assert np.array_equal(a["hist_total"], b["hist_total"])
    # a stale checkpoint of another config is never resumed
    (rd2 / "report.json").unlink()
    (rd2 / CHECKPOINT).write_bytes(b"garbage")
    assert realization_state(rd2, cfg) == "resume"
    row = run_one(cfg.to_dict(), str(rd2))
    assert row["action"] == "ran" and row["status"] == "converged"  # unreadable checkpoint: started over

    # an exception in the packing is recorded, not raised
    bad = Config({"window": {"size": 30.0}, "fibers": {"count": 30, "length": 8.0, "radius_mode": "per_fiber",
                                                        "radius": {"dist": "weibull", "shape": 0.5, "scale": 3.7}}})
    row = run_one(bad.to_dict(), str(tmp_path / "bad"))
    assert row["status"] == "error" and row["error"].startswith("ConfigError: window.size")
    assert "Traceback" in (tmp_path / "bad" / "error.txt").read_text()
    assert realization_state(tmp_path / "bad", bad) == "fresh"  # redone by the next run


# ------------------------------------------------------- real LocalCluster


def test_sweep_on_local_cluster_then_rerun_skips(tmp_path, capsys):
    p = _write(tmp_path, GRID_SWEEP)
    out = tmp_path / "out"
    argv = ["sweep", str(p), "-o", str(out), "--workers", "2", "--threads", "1", "--dashboard", "none"]
    code, stdout, _ = _main(argv, capsys)
    assert code == 0, stdout
    assert "LocalCluster with 2 process workers" in stdout
    rows = _rows(out)
    assert len(rows) == 6
    assert [r["orientation.beta"] for r in rows] == ["0.1", "0.1", "1.0", "1.0", "10.0", "10.0"]
    assert [r["seed"] for r in rows] == ["1", "2"] * 3
    assert all(r["status"] == "converged" and r["action"] == "ran" and r["error"] == "" for r in rows)
    for r in rows:
        for col in ("steps", "seconds", "final_volume_fraction", "final_kappa1", "final_kappa2", "final_beta",
                    "final_length", "final_radius", "final_max_overlap"):
            assert r[col] != "", col
        rd = out / r["run_dir"]
        assert rd.name == f"{r['point_id']}-seed{r['seed']}"
        for f in ("config.toml", "state.npz", "report.json", "history.csv"):
            assert (rd / f).exists(), f
        rep = json.loads((rd / "report.json").read_text())
        assert rep["seed"] == int(r["seed"]) and int(r["steps"]) == rep["steps"]
        assert float(r["final_kappa1"]) == rep["final"]["kappa1"]
        # what the realization kept of its random walk, for filtering a sweep by it
        st = rep["structure"]
        assert float(r["kept_kappa2"]) == st["kappa2_ratio"] and float(r["kept_beta"]) == st["beta_ratio"]
        assert float(r["volume_fraction_minus_requested"]) == st["volume_fraction_minus_requested"]
        assert r["within_bands"] == str(st["within_bands"])
    assert (out / "sweep.toml").read_text() == GRID_SWEEP
    mtimes = {r["run_dir"]: (out / r["run_dir"] / "state.npz").stat().st_mtime_ns for r in rows}

    # an unfinished realization is redone, the finished ones are skipped
    victim = rows[3]["run_dir"]
    (out / victim / "report.json").unlink()
    code, stdout, _ = _main(argv, capsys)
    assert code == 0
    assert "5 finished already, 1 to run" in stdout
    rows2 = _rows(out)
    assert [r["action"] for r in rows2] == ["skipped"] * 3 + ["ran"] + ["skipped"] * 2
    assert all(r["status"] == "converged" for r in rows2)
    for r in rows2:
        changed = (out / r["run_dir"] / "state.npz").stat().st_mtime_ns != mtimes[r["run_dir"]]
        assert changed == (r["run_dir"] == victim)
    mtimes = {r["run_dir"]: (out / r["run_dir"] / "state.npz").stat().st_mtime_ns for r in rows2}

    # the same command again packs nothing (no cluster is even started)
    code, stdout, _ = _main(argv, capsys)
    assert code == 0 and "6 finished already, 0 to run" in stdout and "LocalCluster" not in stdout
    rows3 = _rows(out)
    assert all(r["action"] == "skipped" and r["status"] == "converged" for r in rows3)
    assert {r["run_dir"]: (out / r["run_dir"] / "state.npz").stat().st_mtime_ns for r in rows3} == mtimes
    for a, b in zip(rows, rows3):
        assert a["final_kappa1"] == b["final_kappa1"] and a["steps"] == b["steps"]


def test_failing_realizations_are_recorded_and_the_rest_finish(tmp_path, capsys):
    p = _write(tmp_path, FAIL_SWEEP)
    out = tmp_path / "out"
    code, stdout, _ = _main(["sweep", str(p), "-o", str(out), "--workers", "2", "--threads", "1",
                             "--dashboard", "none", "--quiet"], capsys)
    assert code == 3  # not every realization converged
    rows = _rows(out)
    assert len(rows) == 6
    assert [r["status"] for r in rows] == ["converged", "converged", "not_converged", "not_converged",
                                           "error", "error"]
    for r in rows[:4]:
        assert r["error"] == "" and (out / r["run_dir"] / "report.json").exists()
    assert [r["steps"] for r in rows[2:4]] == ["20", "20"]
    for r in rows[4:]:
        assert r["error"].startswith("ConfigError: window.size") and "drawn radii" in r["error"]
        assert (out / r["run_dir"] / "error.txt").exists()
        assert json.loads(r["fibers.radius"])["dist"] == "weibull"


def test_the_schedule_is_a_sweep_key(tmp_path, one_thread):
    """``packing.schedule`` varies like any key: named schedules and a table of one's own, each realization
    packed with its own (its config.toml names it, its report.json lists the rounds that ran)."""
    own = '{name = "two", rounds = [{name = "a", steps = 40, stop = "steps"}, {name = "b", steps = 30}]}'
    sw = loads_sweep("seeds = [3]\n" + """
[base]
window.size = [40.0, 200.0, 60.0]
fibers = { count = 40, length = 20.0, radius = 2.0 }
estimators = { every = 0 }
[grid]
"packing.schedule" = ["paper", "auto", """ + own + "]\n")
    assert len(sw.realizations) == 3 and len({rz.point for rz in sw.realizations}) == 3
    out = {}
    for rz in sw.realizations:
        rd = tmp_path / rz.run_id
        row = run_one(rz.config.to_dict(), str(rd))
        rep = json.loads((rd / "report.json").read_text())
        name = rep["schedule"]["name"]
        assert Config(rz.config.to_dict()).get("packing.schedule") in (name, rz.config.get("packing.schedule"))
        out[name] = (row["status"], [r["name"] for r in rep["schedule"]["rounds"] if r["outcome"] != "skipped"])
    assert out["paper"] == ("overlap_too_large", ["paper"])
    assert out["auto"][0] == "converged" and out["auto"][1][0] == "paper" and len(out["auto"][1]) >= 2
    assert out["two"][1] == ["a", "b"]


def test_a_sweep_warns_once_per_point_of_what_pack_warns_of(tmp_path, one_thread):
    """Before running, a sweep says ``fiberstudio pack``'s warning (`engine.report.packing_warning`) once for each
    point that has it, whatever its seeds, naming the point by its swept values; points without one are quiet."""
    from fiberstudio.jobs.sweep import point_warnings, run_sweep

    sw = loads_sweep("seeds = [1, 2]\n" + BASE + '[grid]\n"packing.related_path" = [1, 5]\n'
                     '"fibers.count" = [6, 400]\n')
    lines = point_warnings(sw.realizations)
    assert len(lines) == 3 and all(ln.startswith("sweep: warning: point ") for ln in lines)
    by_point = {ln.split(": ")[2].removeprefix("point "): ln for ln in lines}
    assert set(by_point) == {"packing.related_path=1, fibers.count=6", "packing.related_path=1, fibers.count=400",
                             "packing.related_path=5, fibers.count=400"}
    assert "packing.related_path = 1 lets balls 2 steps" in by_point["packing.related_path=1, fibers.count=6"]
    assert "fibers.count = 400" in by_point["packing.related_path=5, fibers.count=400"]
    said: list[str] = []
    small = loads_sweep("seeds = [1, 2]\n" + BASE.replace("max_steps = 200", "max_steps = 2")
                        + '[grid]\n"packing.related_path" = [1, 5]\n')
    run_sweep(small, tmp_path / "out", workers=0, quiet=False, echo=said.append)
    warned = [s for s in said if s.startswith("sweep: warning:")]
    assert len(warned) == 1 and warned[0].startswith("sweep: warning: point packing.related_path=1: ")
