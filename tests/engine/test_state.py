"""State files (engine/state.py): exact round trip, and clear StateErrors for bad files."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from engine.config import Config
from engine.errors import StateError
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.state import load_state, save_state

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest's: one numba thread for every test here


CFG = {"seed": 8, "window": {"size": [20.0, 22.0, 24.0]}, "fibers": {"count": 10, "length": 8.0, "radius": 1.2},
       "estimators": {"every": 0, "voxel_size": 1.0}}
FIELDS = ("x", "r", "mu", "offsets", "box", "mu0", "d_orig", "a_orig")


@pytest.fixture
def system():
    return random_walk(Config(CFG))


@pytest.fixture
def good_file(tmp_path, system):
    p = tmp_path / "state.npz"
    save_state(p, system, meta={"step": 3}, arrays={"extra": np.arange(4)})
    return p


def test_round_trip_exact(tmp_path, system):
    p = tmp_path / "s.npz"
    meta = {"step": 12, "seed": 8, "status": "running", "text": "a\nb"}
    save_state(p, system, meta=meta, arrays={"hist_total": np.linspace(0, 1, 5)})
    s2, meta2, arrays = load_state(p)
    for k in FIELDS:
        a, b = getattr(system, k), getattr(s2, k)
        assert a.dtype == b.dtype and a.shape == b.shape, k
        assert a.tobytes() == b.tobytes(), k
    assert s2.x.dtype == np.float64 and s2.offsets.dtype == np.int64
    assert meta2 == meta
    np.testing.assert_array_equal(arrays["hist_total"], np.linspace(0, 1, 5))
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary file


def test_spec_layout(good_file, system):
    with np.load(good_file) as z:
        assert z["x"].shape == (system.n_balls, 3) and z["x"].dtype == np.float64
        assert z["r"].shape == (system.n_balls,) and z["r"].dtype == np.float64
        assert z["offsets"].shape == (system.n_fibers + 1,) and z["offsets"].dtype == np.int64
        assert z["box"].shape == (3,) and z["box"].dtype == np.float64


def test_packer_round_trip(tmp_path):
    cfg = Config(CFG)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(7)
    pk.save(str(tmp_path / "p.npz"))
    pk2 = Packer.load(str(tmp_path / "p.npz"))
    assert pk2.step_count == 7 and pk2.converged == pk.converged and pk2.failed == pk.failed
    assert pk2.config == pk.config
    assert pk2.system.x.tobytes() == pk.system.x.tobytes()
    assert pk2.history.total == pk.history.total


def test_minimal_foreign_file_loads(tmp_path, system):
    # only the four arrays of SPEC 5: the rest is derived from the centres
    p = tmp_path / "min.npz"
    np.savez(p, x=system.x, r=system.r, offsets=system.offsets, box=system.box)
    s2, meta, _ = load_state(p)
    assert meta == {}
    np.testing.assert_allclose(s2.d_orig, system.d_orig, rtol=1e-12)
    np.testing.assert_allclose(s2.a_orig, system.a_orig, atol=1e-9)


def _expect_error(path, *words):
    with pytest.raises(StateError) as e:
        load_state(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "\n" not in msg
    for w in words:
        assert w in msg.lower(), msg
    return e.value


def test_missing_file(tmp_path):
    _expect_error(tmp_path / "nope.npz", "not found")


def test_directory(tmp_path):
    _expect_error(tmp_path, "directory")


@pytest.mark.parametrize("seed", range(4))
def test_random_bytes(tmp_path, seed):
    p = tmp_path / "junk.npz"
    p.write_bytes(np.random.default_rng(seed).bytes(5000))
    _expect_error(p)


def test_empty_file(tmp_path):
    p = tmp_path / "empty.npz"
    p.write_bytes(b"")
    _expect_error(p)


@pytest.mark.parametrize("frac", [0.5, 0.1, 0.9, 0.99])
def test_truncated(tmp_path, good_file, frac):
    data = good_file.read_bytes()
    p = tmp_path / "cut.npz"
    p.write_bytes(data[: int(len(data) * frac)])
    _expect_error(p)


def test_zip_with_garbage_member(tmp_path, good_file):
    # a valid zip whose x.npy member is corrupt
    import zipfile

    p = tmp_path / "bad_member.npz"
    with zipfile.ZipFile(good_file) as zin, zipfile.ZipFile(p, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "x.npy":
                data = data[:20] + b"\x00garbage" * 10
            zout.writestr(item, data)
    _expect_error(p)


def _rewrite(tmp_path, good_file, **changes):
    with np.load(good_file) as z:
        d = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    p = tmp_path / "edited.npz"
    np.savez(p, **d)
    return p


@pytest.mark.parametrize("key", ["x", "r", "offsets", "box"])
def test_missing_key(tmp_path, good_file, key):
    err = _expect_error(_rewrite(tmp_path, good_file, **{key: None}), key)
    assert "missing" in err.reason


def test_wrong_shapes_and_values(tmp_path, good_file, system):
    n = system.n_balls
    bad = [
        {"x": np.zeros((n, 2))},
        {"x": np.zeros(n * 3)},
        {"x": np.zeros((n, 3), dtype=np.int64)},
        {"r": np.ones(n + 1)},
        {"r": np.ones((n, 1))},
        {"r": -np.ones(n)},
        {"box": np.ones(2)},
        {"box": np.array([1.0, 0.0, 1.0])},
        {"box": np.array([1.0, np.nan, 1.0])},
        {"offsets": np.array([0, n + 5])},
        {"offsets": np.array([1, n])},
        {"offsets": np.array([0.0, n])},
        {"offsets": np.array([0, 5, 5, n])},
        {"x": np.full((n, 3), np.nan)},
        {"r": np.full(n, np.inf)},
        {"meta_json": np.array("{not json")},
        {"meta_json": np.array("[1, 2]")},
    ]
    for change in bad:
        p = _rewrite(tmp_path, good_file, **change)
        err = _expect_error(p)
        assert err.reason, change


def test_pickled_object_array_is_refused(tmp_path, system):
    p = tmp_path / "obj.npz"
    np.savez(p, x=np.array([object()] * 3, dtype=object), r=system.r, offsets=system.offsets, box=system.box)
    _expect_error(p)


def test_plain_npy_file_is_refused(tmp_path, system):
    p = tmp_path / "x.npz"
    buf = io.BytesIO()
    np.save(buf, system.x)
    p.write_bytes(buf.getvalue())
    _expect_error(p)


def test_packer_load_with_broken_history_is_a_state_error(tmp_path, good_file):
    # a state whose history columns are incomplete must not crash Packer.load with a KeyError
    cfg = Config(CFG)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(2)
    pk.save(str(tmp_path / "p.npz"))
    for change in ({"hist_total": None}, {"hist_total": np.zeros((2, 2))}, {"hist_repulsion": np.zeros(5)},
                   {"rec_step": np.zeros(3, dtype=np.int64)}):
        p = _rewrite(tmp_path, tmp_path / "p.npz", **change)
        with pytest.raises(StateError) as e:
            Packer.load(str(p))
        assert "hist" in str(e.value) or "rec_" in str(e.value)


def test_meta_is_json(good_file):
    with np.load(good_file) as z:
        assert json.loads(str(z["meta_json"])) == {"step": 3}
    assert math.isfinite(float(np.load(good_file)["x"].sum()))


def test_a_newer_format_version_and_a_text_file_are_refused_in_one_line(tmp_path, good_file):
    from engine.state import FORMAT_VERSION

    with np.load(good_file) as z:
        arrays = {k: z[k] for k in z.files}
    assert int(arrays["format_version"]) == FORMAT_VERSION
    newer = tmp_path / "newer.npz"
    np.savez(newer, **{**arrays, "format_version": np.array(FORMAT_VERSION + 98, dtype=np.int64)})
    with pytest.raises(StateError) as e:
        load_state(newer)
    assert "format_version 99" in str(e.value) and "newer" in str(e.value)
    text = tmp_path / "config.toml"
    text.write_text("seed = 1\n", encoding="utf-8")
    with pytest.raises(StateError) as e:
        load_state(text)
    assert "not an .npz archive" in str(e.value) and "allow_pickle" not in str(e.value)
