"""The GUI review's mends, without a window: live forces at most once a frame, the chord orientation tensor, the
state export's target check, one error line, the shared constants and the history's shared radii."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from engine.config import Config
from engine.errors import ConfigError, StateError
from engine.system import FiberSystem
from fiberstudio.gui.events import Command, Generated, RunStopped, cli_message
from fiberstudio.gui.worker import FORCES_SECONDS, PackWorker, Snapshot
from tests.gui.headless import wait_events


def _wait(w: PackWorker, kind: type):
    """The worker's first event of ``kind`` (``tests.gui.headless.wait_events``)."""
    return wait_events(w, lambda ev: isinstance(ev, kind))[-1]


# ------------------------------------------------------------------------------------- live forces (item 1)
def test_live_forces_are_computed_at_most_once_a_frame_and_at_the_stop(monkeypatch):
    """With the forces drawn live, a run of short chunks computes them at most every FORCES_SECONDS (not after
    every chunk); every snapshot that goes out carries them, and the snapshot of the stop gets them too."""
    import engine.stepforces as sf
    from engine.presets import preset

    calls: list[float] = []
    real = sf.step_forces

    def counted(*a, **k):
        calls.append(time.perf_counter())
        return real(*a, **k)

    monkeypatch.setattr(sf, "step_forces", counted)
    w = PackWorker(chunk_seconds=0.003, threads=1)
    w.nice = 0
    chunks = []
    chunk = w._chunk

    def counted_chunk():
        chunks.append(time.perf_counter())
        chunk()

    w._chunk = counted_chunk
    w.start(warmup=False)
    try:
        # 3150 balls (below ALL_BALLS_LIMIT): far from converged after 1 s
        w.submit(Command.GENERATE, preset("table1-beta1").with_values({"fibers.count": 150}))
        _wait(w, Generated)
        w.want_forces = True
        w.submit(Command.RUN)
        seen = []
        t_end = time.perf_counter() + 1.0
        while time.perf_counter() < t_end:
            snap = w.latest()
            if snap is not None and snap.running:
                seen.append(snap)
            time.sleep(0.002)
        w.pause()
        stop = _wait(w, RunStopped)
        last = w.latest()
    finally:
        assert w.shutdown(timeout=30.0)
    assert stop.step > 0 and seen
    assert all(s.forces is not None for s in seen)  # never a live snapshot without its forces
    run_calls = calls[:-1]  # the last one is the stop's
    gaps = np.diff(run_calls)
    assert len(run_calls) >= 3 and gaps.min() >= FORCES_SECONDS - 1e-3, gaps.min()
    assert len(chunks) > 2 * len(calls)  # most chunks went by without computing the forces
    assert not last.running and last.forces is not None and np.array_equal(last.forces.x, last.x)


# ------------------------------------------------------------------------- chord orientation tensor (item 4)
def _fibers(*chains: np.ndarray) -> FiberSystem:
    x = np.concatenate(chains)
    n = x.shape[0]
    offsets = np.concatenate([[0], np.cumsum([c.shape[0] for c in chains])]).astype(np.int64)
    return FiberSystem(x=x, r=np.full(n, 0.1), mu=np.tile([0.0, 0.0, 1.0], (n, 1)), offsets=offsets,
                       box=np.full(3, 10.0), mu0=np.tile([0.0, 0.0, 1.0], (len(chains), 1)), d_orig=np.zeros(n),
                       a_orig=np.full(n, math.pi))


def test_chord_orientation_tensor_is_the_mean_of_the_unit_chords_and_report_json_s():
    from engine.estimators import chord_orientation_tensor, estimate
    from fiberstudio.gui.worker import _orientation_tensors

    s = np.arange(4)[:, None] * 0.3
    along_x = np.array([1.0, 2.0, 3.0]) + s * [1.0, 0.0, 0.0]
    along_z = np.array([4.0, 4.0, 1.0]) + s * [0.0, 0.0, 2.0]  # a longer chord counts once, like a short one
    bent = np.array([[5.0, 5.0, 5.0], [5.5, 5.0, 5.0], [5.5, 5.5, 5.0]])  # chord (1, 1, 0) / sqrt 2
    single = np.array([[8.0, 8.0, 8.0]])  # one ball: no chord, left out
    system = _fibers(along_x, along_z, bent, single)
    want = (np.diag([1.0, 0.0, 1.0]) + 0.5 * np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])) / 3
    got = chord_orientation_tensor(system)
    np.testing.assert_allclose(got, want, atol=1e-15)
    assert estimate(system, full=True)["orientation_tensor"] == got.tolist()  # report.json's, bit for bit
    assert np.isnan(chord_orientation_tensor(_fibers(single, single))).all()

    pk = SimpleNamespace(system=system, config=Config({}))
    final = _orientation_tensors(pk)["orientation_final"]
    assert final == tuple(tuple(float(v) for v in row) for row in got)
    pk.system = _fibers(single, single)
    assert _orientation_tensors(pk) == {"orientation_target": None, "orientation_final": None}


# ------------------------------------------------------------------------------- the state export (item 5)
def test_the_state_export_checks_its_target_like_every_other_job(tmp_path):
    from fiberstudio.gui.exports import export_job

    def runner():
        raise AssertionError("the state is not saved to a bad target")

    cases = {tmp_path / "missing" / "s.npz": "does not exist", tmp_path: "is a directory"}
    (tmp_path / "file").write_text("x")
    cases[tmp_path / "file" / "s.npz"] = "is not a directory"
    for path, words in cases.items():
        with pytest.raises(ConfigError) as e:
            export_job("state", str(path), "wrapped", runner)(object())
        assert e.value.key == str(path) and e.value.value is None and words in e.value.reason


def test_the_voxel_exports_leave_the_default_grid_to_the_writers(monkeypatch, tmp_path):
    import fiberstudio.jobs.export as ex
    from fiberstudio.gui.exports import export_job

    got = []
    monkeypatch.setattr(ex, "export_voxels", lambda system, path, fmt, **kw: got.append((fmt, kw["voxel_size"])))
    pk = SimpleNamespace(system=None, config=Config({}))
    export_job("tiff", str(tmp_path / "a.tif"), "wrapped", lambda: None)(pk)
    pk.config = Config({}).with_values({"estimators.voxel_size": 0.25})
    export_job("vti", str(tmp_path / "a.vti"), "wrapped", lambda: None)(pk)
    assert got == [("tiff", None), ("vti", 0.25)]


# ------------------------------------------------------------------------------------- one error line (item 6)
def test_one_line_for_config_and_state_errors_in_the_record_dialogs_too(tmp_path):
    import fiberstudio.gui.worker as worker
    from fiberstudio.gui.recorder import Recorder

    assert cli_message(ConfigError("packing.rho", 2.0, "must be in [0, 1]\nsee SPEC")) == \
        "packing.rho: must be in [0, 1] see SPEC (got 2.0)"
    assert cli_message(ConfigError("out.npz", None, "cannot write")) == "out.npz: cannot write"
    assert cli_message(StateError("s.npz", "truncated")) == "s.npz: truncated"
    assert worker.cli_message is cli_message and not hasattr(worker, "Event")

    shown = []
    win = SimpleNamespace(view=SimpleNamespace(rendered=[]), show_error=lambda title, text: shown.append(text))
    target = tmp_path / "missing" / "x.mp4"
    assert not Recorder(win).start(target)
    from fiberstudio.movie import MovieWriter

    with pytest.raises(ConfigError) as e:
        MovieWriter(target, fps=20.0, key="record")
    assert shown == [str(e.value)] and "(got " in shown[0]  # the CLI's words, not "(value)"


# ------------------------------------------------------------------------------------ constants (item 8, 7)
def test_the_limits_and_kinds_are_the_engine_s_and_the_step_view_needs_no_vtk():
    import subprocess
    import sys

    import engine.stepforces as sf

    code = ("import sys; import fiberstudio.gui.stepview as v, fiberstudio.gui.worker; "
            "c = v.GlyphChoice().with_kind('net', True); assert c.kinds == ('net',); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('vtk', 'vtkmodules', 'pyvista') "
            "or m == 'fiberstudio.glyphs'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
    from fiberstudio import glyphs
    from fiberstudio.gui import stepview

    assert glyphs.ALL_BALLS_LIMIT is sf.ALL_BALLS_LIMIT and glyphs.GLYPH_KINDS is sf.GLYPH_KINDS
    assert sf.GLYPH_KINDS == (*sf.FORCE_KINDS, "net") and stepview.HISTORY_BALL_LIMIT == sf.ALL_BALLS_LIMIT
    with pytest.raises(ConfigError):
        stepview.GlyphChoice().with_kind("gravity", True)


def test_history_frames_share_unchanged_radii():
    from fiberstudio.gui.stepview import PositionHistory

    h = PositionHistory(3)
    x, r = np.zeros((3, 3)), np.ones(3)
    for step in range(3):
        assert h.record(step, x + step, r, {})
    assert h.frame(1).r is h.frame(0).r and h.frame(2).r is h.frame(0).r
    r[0] = 0.5  # a walk restart changed a radius: a new array, the old frames keep theirs
    assert h.record(3, x, r, {})
    assert h.frame(3).r is not h.frame(2).r and h.frame(3).r[0] == 0.5 and h.frame(2).r[0] == 1.0
    assert h.frame(3).r is not r  # a copy


# -------------------------------------------------------------------------------- a frame's forces (item 13)
def test_a_replayed_frame_s_forces_are_those_of_its_centres_and_radii():
    from engine.presets import preset
    from engine.randomwalk import random_walk
    from engine.stepforces import step_forces
    from fiberstudio.gui.stepdock import frame_forces
    from fiberstudio.gui.stepview import Frame

    cfg = preset("table1-beta1").with_values({"fibers.count": 4})
    s = random_walk(cfg)
    pk = SimpleNamespace(system=s, config=cfg)
    rng = np.random.default_rng(3)
    fr = Frame(5, s.x + rng.normal(0.0, 0.05, s.x.shape), s.r * 1.1, {"rho": 0.3})
    got = frame_forces(pk, fr)
    system = FiberSystem(fr.x, fr.r, s.mu, s.offsets, s.box, s.mu0, s.d_orig, s.a_orig)
    want = step_forces(system, cfg.with_values({"packing.rho": 0.3}))
    for k in ("x", "repulsion", "spring", "angle", "net"):
        np.testing.assert_array_equal(getattr(got, k), getattr(want, k))
    assert not np.array_equal(got.spring, step_forces(s, cfg).spring)  # the frame's, not the packer's


# ---------------------------------------------------------------------------------- the clean key (item 11)
def snapshot(**over) -> Snapshot:
    values = dict(seq=1, gen=1, packer=None, step=0, x=np.zeros((0, 3)), r=np.zeros(0), overlap=np.zeros(0),
                  force=np.zeros(0), overlap_valid=False, status="running", running=False, total=math.nan,
                  repulsion=math.nan, recover=math.nan, max_overlap=0.0, stop_limit=1.0, volume_fraction=math.nan,
                  steps_per_second=0.0, n_hist=0, n_rec=0, end_step_done=False, n_fibers=1, n_balls=2)
    values.update(over)
    return Snapshot(**values)


def test_a_snapshot_s_key_is_the_new_system_s():
    from fiberstudio.gui.events import Loaded
    from fiberstudio.gui.model import AppModel

    snap = snapshot(gen=4, step=7, end_step_done=True)
    assert snap.key == (4, 7, True)
    ev = Loaded(n_fibers=1, n_balls=2, config=Config({}), gen=4, step=7, end_step_done=True, path="/tmp/s.npz")
    assert ev.key == snap.key
    m = AppModel()
    m.apply(ev)
    m.show(snap)
    assert not m.state_dirty
    m.show(snapshot(gen=4, step=8, end_step_done=True))
    assert m.state_dirty
