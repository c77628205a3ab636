"""The packer at the edges of its input: the smallest window the config accepts, a diverging packing."""

from __future__ import annotations

import numpy as np

from engine.config import Config
from engine.packer import Packer
from engine.presets import preset
from engine.randomwalk import random_walk
from engine.system import FiberSystem


def _min_image_max_overlap(s: FiberSystem, related_path: int) -> float:
    """Largest overlap of any non-related pair, by brute force over every pair (minimum image)."""
    d = s.x[:, None, :] - s.x[None, :, :]
    d -= s.box * np.round(d / s.box)
    dist = np.sqrt((d * d).sum(axis=-1))
    idx = np.arange(s.n_balls)
    related = (s.fiber_id[:, None] == s.fiber_id[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    ov = s.r[:, None] + s.r[None, :] - dist
    ov[related] = -np.inf
    return float(ov.max())


def test_repulsion_end_step_on_the_smallest_window_the_config_accepts():
    """A window side of exactly twice the interaction distance is valid; the repulsion end step's reach (grown
    by END_GAP so that no overlap is left) used to be refused there, after the packing, with every output lost."""
    cfg = Config({"seed": 4, "window": {"size": [20.0, 20.0, 300.0]},
                  "fibers": {"count": 3, "length": 40.0, "radius": 5.0}, "bending": {"kappa1": 100.0},
                  "orientation": {"beta": 0.01},
                  "packing": {"end_step": "repulsion", "stop_factor": 0.02}})
    pk = Packer(random_walk(cfg), cfg)
    pk.run()
    assert pk.converged
    assert _min_image_max_overlap(pk.system, 5) > 0.0  # the end step has something to do
    assert pk.finish() == "converged"
    assert pk.end_step_done
    assert _min_image_max_overlap(pk.system, 5) <= 0.0
    assert pk.overlap_now()[0] == 0.0
    assert pk._cut_grow == 1.0  # the grown reach is for the end step alone


def test_diverging_packing_stops_as_numerical_error_with_the_reason():
    """A collective translation gain far beyond the stable range makes the fibers run away until the list's 8-bit
    image shifts cannot hold them. That is a diverging packing: status numerical_error, the last step's centres
    kept (finite), and a reason naming the keys to lower; it used to be a ValueError traceback."""
    cfg = preset("table1-beta1").with_values({"packing.translation_gain": 100.0, "packing.max_step": 10.0,
                                              "estimators.every": 0})
    pk = Packer(random_walk(cfg), cfg)
    status = pk.run(max_steps=3000)
    assert status == "numerical_error"
    assert pk.step_count < 3000
    assert "packing.translation_gain" in pk.status_reason and "periods apart" in pk.status_reason
    assert np.isfinite(pk.system.x).all()
    x = pk.system.x.copy()
    assert pk.step(5) is None  # no further steps after the error
    assert np.array_equal(pk.system.x, x)
    assert pk.finish() == "numerical_error"


def test_a_state_with_corrupt_metadata_types_is_refused_in_one_line(tmp_path):
    """A checkpoint whose metadata has a field of the wrong type (``{"step": "abc"}``) used to give a ValueError
    traceback on resume; it is a StateError naming the field."""
    import json

    import pytest

    from engine.errors import StateError

    cfg = preset("table1-beta1")
    pk = Packer(random_walk(cfg), cfg)
    pk.step(3)
    good = tmp_path / "good.npz"
    pk.save(str(good))
    assert Packer.load(str(good)).step_count == 3
    with np.load(good) as z:
        files = {k: z[k] for k in z.files}
    meta = json.loads(str(files["meta_json"]))
    for key, bad in (("step", "abc"), ("step", -1), ("step", True), ("status", "bogus"), ("seconds", "1"),
                     ("end_step_done", 1), ("config_toml", 5), ("seed", 2**64)):
        files["meta_json"] = np.array(json.dumps({**meta, key: bad}))
        path = tmp_path / f"bad_{key}.npz"
        np.savez(path, **files)
        with pytest.raises(StateError, match=f"corrupt metadata: {key} must be"):
            Packer.load(str(path))


def test_cli_reports_why_a_diverging_packing_stopped(tmp_path):
    """``fiberstudio pack`` on a diverging run: exit 3 (not converged), every output written, and the reason in
    report.json and on the console, with no traceback."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "fiberstudio", "pack", "--preset", "table1-beta1", "-o", str(out),
                          "--quiet", "--no-snapshot", "--set", "packing.translation_gain=100",
                          "--set", "packing.max_step=10"], capture_output=True, text=True, timeout=300)
    assert "Traceback" not in res.stderr
    assert res.returncode != 0 and res.returncode != 2
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "numerical_error"
    assert "packing.translation_gain" in rep["status_reason"]
    assert "reason: " in res.stdout and "diverged" in res.stdout
    for name in ("state.npz", "history.csv", "config.toml"):
        assert (out / name).is_file()


def test_a_failed_state_write_keeps_the_old_file_and_leaves_no_tmp(tmp_path, monkeypatch):
    import errno

    import pytest

    from engine import state as st

    cfg = preset("table1-beta1")
    pk = Packer(random_walk(cfg), cfg)
    path = tmp_path / "s.npz"
    pk.save(str(path))
    before = path.read_bytes()
    pk.step(2)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(st.np, "savez", full)
    with pytest.raises(OSError):
        pk.save(str(path))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz"]


def test_max_overlap_zero_is_refused_since_no_packing_could_pass():
    """Acceptance needs the largest overlap strictly below max_overlap x r_min (SPEC 3.6): 0 could never pass,
    not even with no overlap at all, so it is refused with the key named."""
    import pytest

    from engine.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        Config({"packing": {"max_overlap": 0.0}})
    assert e.value.key == "packing.max_overlap"
    assert Config({"packing": {"max_overlap": 1e-9}}).packing.max_overlap == 1e-9
