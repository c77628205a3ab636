"""The Python API (`fiberstudio.api`, docs/api.md): the page's examples run as doctests, and each call is checked
against something independent of it (the pack command's own files, brute-force voxel and contact checks, meshio
reading the mesh back)."""

from __future__ import annotations

import doctest
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"fibers.count": 8, "window.size": [50, 50, 50], "orientation.beta": 0.3}


@pytest.fixture(scope="module")
def fs():
    import fiberstudio

    return fiberstudio


@pytest.fixture(scope="module")
def small(fs):
    return fs.preset("table1-beta1").with_values(SMALL)


@pytest.fixture(scope="module")
def res(fs, small):
    from tests.systems import one_numba_thread

    with one_numba_thread():
        return fs.pack(small, progress=False)


def test_the_api_page_runs_as_a_doctest(one_thread):
    failures, attempted = doctest.testfile(str(ROOT / "docs" / "api.md"), module_relative=False,
                                           optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                                           raise_on_error=False, verbose=False)
    assert attempted >= 40
    assert failures == 0


def test_import_fiberstudio_stays_light_and_loads_the_api_on_first_use():
    code = ("import sys, fiberstudio as fs; heavy = sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'numba', 'scipy', 'engine', 'pyvista', 'vtkmodules', 'PySide6'}); "
            "print(heavy, 'fiberstudio.api' in sys.modules); fs.preset; "
            "print('fiberstudio.api' in sys.modules, sorted(set(fs.__all__) - set(dir(fs))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split("\n")[:2] == ["[] False", "True []"]


def test_every_public_name_is_documented_on_the_page(fs):
    page = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    for name in fs.__all__:
        if name.startswith("_") or name == "__version__":
            continue
        assert f"fs.{name}" in page or f"`{name}" in page, name
        assert getattr(fs, name).__doc__, name


def test_pack_is_the_pack_commands_job(fs, small, res, tmp_path):
    """``Result.save`` writes the pack command's files, with the same state and report as ``run_pack``."""
    from engine.state import load_state
    from fiberstudio.jobs.pack import run_pack

    with_cli = run_pack(small, tmp_path / "cli", snapshot=False)
    out = res.save(tmp_path / "api", snapshot=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in (tmp_path / "cli").iterdir())
    a, _, _ = load_state(out / "state.npz")
    b, _, _ = load_state(tmp_path / "cli" / "state.npz")
    assert np.array_equal(a.x, b.x) and np.array_equal(a.r, b.r)
    rep_a = json.loads((out / "report.json").read_text())
    rep_b = json.loads((tmp_path / "cli" / "report.json").read_text())
    for rep in (rep_a, rep_b):
        rep.pop("seconds"), rep.pop("wall_seconds")
    assert rep_a == rep_b
    assert (out / "config.toml").read_text() == (tmp_path / "cli" / "config.toml").read_text()
    assert with_cli.status == res.status == "converged"
    # the pack command's folder rules: a finished run's folder is replaced, a folder of other files is not
    assert res.save(tmp_path / "api", snapshot=False) == out
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine", encoding="utf-8")
    with pytest.raises(fs.ConfigError) as e:
        res.save(mine, snapshot=False)
    assert e.value.key == "out" and "--overwrite" in e.value.reason
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    res.save(mine, snapshot=False, overwrite=True)
    assert (mine / "notes.txt").read_text(encoding="utf-8") == "mine" and (mine / "state.npz").is_file()


def test_same_seed_same_packing_whatever_the_threads(fs, small, res):
    two = fs.pack(small, progress=False, threads=2)
    assert np.array_equal(two.system.centres, res.system.centres)
    other = fs.pack(small, progress=False, seed=7, threads=1)
    assert other.config.seed == 7 and not np.array_equal(other.system.centres[:5], res.system.centres[:5])


def test_pack_takes_a_dict_a_preset_name_and_a_schedule(fs, tmp_path):
    d = fs.pack({"seed": 3, "window": {"size": [30, 30, 30]}, "fibers": {"count": 3, "length": 10, "radius": 2},
                 "packing": {"max_steps": 0}}, progress=False)
    assert d.status == "random_walk" and d.ok and d.report["steps"] == 0
    by_name = fs.pack("fig1", progress=False)
    assert by_name.status == "random_walk" and by_name.report["n_fibers"] == 10
    paper = fs.pack(fs.preset("table1-beta1").with_values(SMALL), schedule="paper", progress=False)
    assert paper.config.packing.schedule == "paper"
    assert paper.report["schedule"]["name"] == "paper"


def test_bad_input_raises_config_error_naming_the_key(fs, small, res):
    with pytest.raises(fs.ConfigError) as e:
        fs.pack(small, schedule="no-such-schedule", progress=False)
    assert e.value.key.startswith("packing.schedule") or e.value.key == "schedule"
    with pytest.raises(fs.ConfigError) as e:
        fs.pack(small, threads=0, progress=False)
    assert e.value.key == "threads"
    with pytest.raises(fs.ConfigError) as e:
        fs.pack(42, progress=False)  # type: ignore[arg-type]
    assert e.value.key == "config"
    with pytest.raises(fs.ConfigError) as e:
        res.voxels(-1.0)
    assert e.value.key == "voxel_size"
    with pytest.raises(fs.ConfigError) as e:
        res.plot(backend="vtk")
    assert e.value.key == "backend"
    with pytest.raises(fs.ConfigError) as e:
        fs.load("/nonexistent/run")
    assert "state.npz" in e.value.reason


def test_system_holds_the_packers_arrays_read_only(res):
    s = res.system
    pk = res._runner.packer.system
    assert np.array_equal(s.centres, pk.x) and np.array_equal(s.radii, pk.r) and np.array_equal(s.box, pk.box)
    assert np.array_equal(np.diff(s.offsets), np.bincount(s.fiber_id))
    assert np.allclose(np.linalg.norm(s.orientations, axis=1), 1.0)
    for a in (s.centres, s.radii, s.offsets, s.fiber_id, s.orientations, s.box):
        assert not a.flags.writeable
    x, r = s.fiber(-1)
    assert x.shape == (s.offsets[-1] - s.offsets[-2], 3)
    with pytest.raises(IndexError):
        s.fiber(s.n_fibers)


def test_voxels_agree_with_a_brute_force_point_in_ball_test(res):
    s = res.system
    h = 1.0
    img = res.voxels(h)
    n = np.array(img.shape[::-1])  # nx, ny, nz
    rng = np.random.default_rng(0)
    idx = rng.integers(0, n, size=(3000, 3))  # (ix, iy, iz)
    centres = (idx + 0.5) * (s.box / n)
    d = centres[:, None, :] - s.centres[None, :, :]
    d -= s.box * np.round(d / s.box)
    inside = np.linalg.norm(d, axis=2) <= s.radii[None, :]
    want = np.where(inside.any(axis=1), s.fiber_id[np.argmax(inside, axis=1)] + 1, 0)
    got = img[idx[:, 2], idx[:, 1], idx[:, 0]]
    assert (got == want).mean() > 0.998  # a voxel centre on a ball's surface may round either way
    assert set(np.unique(res.voxels(h, labels=False)).tolist()) <= {0, 1}


def test_contact_voxels_lie_around_the_contact_points(res):
    s = res.system
    img = res.voxels(1.0, contacts=True, contact_radius=1.5)
    value = s.n_fibers + 1
    marked = np.argwhere(img == value)[:, ::-1]  # (ix, iy, iz)
    assert marked.size
    n = np.array(img.shape[::-1])
    pts = (marked + 0.5) * (s.box / n)
    cps = np.array([c.point for c in res.contacts()])
    d = pts[:, None, :] - cps[None, :, :]
    d -= s.box * np.round(d / s.box)
    assert np.linalg.norm(d, axis=2).min(axis=1).max() <= 1.5 + 1e-9
    plain = res.voxels(1.0)
    assert np.array_equal(plain[img != value], img[img != value])  # nothing else changed
    binary = res.voxels(1.0, labels=False, contacts=True)
    assert set(np.unique(binary).tolist()) == {0, 1, 2}


def test_contacts_are_the_reports(res):
    rep = res.report["contacts"]
    found = res.contacts()
    assert len(found) == rep["count"]
    per = np.zeros(res.system.n_fibers, dtype=int)
    for c in found:
        per[c.fiber_a] += 1
        per[c.fiber_b] += 1
    assert np.bincount(per).tolist() == rep["per_fiber_histogram"]
    assert len(res.contacts(0.0)) <= len(found) <= len(res.contacts(2.0))


def test_mesh_is_closed_tubes_around_the_fibers(res):
    mesh = res.mesh(n_sides=8)
    assert mesh.is_all_triangles and mesh.n_open_edges == 0
    s = res.system
    lo, hi = s.centres.min(axis=0) - s.radii.max(), s.centres.max(axis=0) + s.radii.max()
    b = np.array(mesh.bounds).reshape(3, 2)
    assert np.all(b[:, 0] >= lo - 1e-6) and np.all(b[:, 1] <= hi + 1e-6)
    wrapped = res.mesh(wrapped=True)
    wb = np.array(wrapped.bounds).reshape(3, 2)
    assert np.all(wb[:, 0] >= -s.radii.max() - 1e-6) and np.all(wb[:, 1] <= s.box + s.radii.max() + 1e-6)


def test_plot_renders_off_screen_and_picks_the_notebook_backend(fs, res):
    from fiberstudio.api import plot_backend

    img = res.plot(backend="image", size=(200, 150))
    assert img.shape == (150, 200, 3) and img.dtype == np.uint8
    assert (img < 250).any() and (img == 255).any()  # fibers on a white background
    assert plot_backend(None, in_notebook=False) == "image"
    assert plot_backend(None, in_notebook=True, have_trame=True) == "trame"
    assert plot_backend(None, in_notebook=True, have_trame=False) == "static"
    assert plot_backend("static", in_notebook=False) == "static"


def test_abaqus_sets_count_the_label_images_voxels(res, tmp_path):
    import meshio

    path = res.abaqus(tmp_path / "m.inp", voxel_size=2.5, fiber_sets=True, contacts=True)
    img = res.voxels(2.5, contacts=True)
    m = meshio.read(path)
    sets = {k: np.concatenate([np.asarray(a) for a in v if a is not None]) for k, v in m.cell_sets.items()}
    value = res.system.n_fibers + 1
    assert sets["MATRIX"].size == int((img == 0).sum())
    assert sets["CONTACT"].size == int((img == value).sum())
    assert sets["FIBERS"].size == int(((img > 0) & (img != value)).sum())
    for f in range(res.system.n_fibers):
        assert sets.get(f"FIBER_{f}", np.zeros(0)).size == int((img == f + 1).sum())


def test_load_reads_a_pack_folder_and_a_state(fs, res, tmp_path):
    out = res.save(tmp_path / "run", snapshot=False)
    back = fs.load(out)
    assert back.report == json.loads((out / "report.json").read_text())
    assert back.config == res.config and back.status == res.status
    (out / "report.json").unlink()  # without its report, the state's report is made anew
    again = fs.load(out / "state.npz")
    assert again.report["final"]["volume_fraction"] == pytest.approx(res.report["final"]["volume_fraction"])


def test_sweep_runs_in_process_and_each_run_is_a_pack_folder(fs, tmp_path):
    spec = {"preset": "fig1", "base": {"fibers": {"count": 2}}, "grid": {"orientation.beta": [0.5, 2.0]},
            "seeds": [1, 2]}
    sw = fs.sweep(spec, tmp_path / "sw", progress=False)
    assert len(sw.rows) == 4 and sw.counts == {"random_walk": 4} and sw.exit_code == 0
    for row in sw.rows:
        run = fs.load(sw.out / row["run_dir"])
        assert run.config.orientation.beta == row["orientation.beta"] and run.config.seed == row["seed"]
    again = fs.sweep(spec, tmp_path / "sw", progress=False)
    assert again.ran == 0 and again.skipped == 4
    # another sweep into that folder is refused, and goes through with overwrite=True
    other = {**spec, "grid": {"orientation.beta": [3.0]}, "seeds": [1]}
    before = (sw.out / "results.csv").read_bytes()
    with pytest.raises(fs.ConfigError):
        fs.sweep(other, tmp_path / "sw", progress=False)
    assert (sw.out / "results.csv").read_bytes() == before
    third = fs.sweep(other, tmp_path / "sw", progress=False, overwrite=True)
    assert len(third.rows) == 1 and third.rows[0]["orientation.beta"] == 3.0
    with pytest.raises(fs.ConfigError):
        fs.sweep(spec, tmp_path / "sw", workers=-1)
    with pytest.raises(fs.ConfigError) as e:
        fs.sweep({**spec, "grid": {"orientation.nope": [1]}}, tmp_path / "bad")
    assert e.value.key == "orientation.nope"


def test_pack_warns_of_a_request_no_hardcore_packing_holds(fs, small):
    """``fs.pack`` warns (UserWarning) as ``fiberstudio pack`` does, before packing, and not for a request that
    fits."""
    with pytest.warns(UserWarning, match=r"fibers.volume_fraction = 0.95 .* 90.7 %"):
        res = fs.pack(small.with_values({"fibers.count": None, "fibers.volume_fraction": 0.95,
                                         "packing.max_steps": 2}), progress=False)
    assert res.report["status"] != "converged"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        fs.pack(small.with_values({"packing.max_steps": 2}), progress=False)
    with pytest.warns(UserWarning, match=r"packing.related_path = 1 .* stretch by at least 90 %"):
        fs.pack(small.with_values({"packing.related_path": 1, "packing.max_steps": 2}), progress=False)
