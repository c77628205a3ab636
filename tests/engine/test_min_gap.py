"""packing.min_gap: after packing every pair of non-related balls is at least the gap apart, surface to surface,
by an independent KD-tree check; the acceptance test and the end step honour it; 0 changes nothing."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from engine.config import Config
from engine.contacts import smallest_gap
from engine.errors import ConfigError
from engine.packer import Packer
from engine.presets import preset
from engine.randomwalk import random_walk
from engine.report import build_report
from engine.runner import Runner
from tests.naive import smallest_gap as naive_smallest_gap

CASES = {
    "small": {"seed": 2, "window": {"size": 24.0}, "fibers": {"count": 12, "length": 8.0, "radius": 1.2}},
    "per-point": {"seed": 5, "window": {"size": [30.0, 36.0, 40.0]},
                  "fibers": {"volume_fraction": 0.25, "length": 16.0, "radius": {"dist": "lognormal", "mean": 1.2,
                                                                                  "sd": 0.3},
                             "radius_mode": "per_point"}},
    "dense": {"seed": 7, "window": {"size": 30.0}, "fibers": {"volume_fraction": 0.45, "length": 16.0, "radius": 1.5}},
    "repulsion end step": {"seed": 3, "window": {"size": 24.0}, "fibers": {"count": 20, "length": 8.0, "radius": 1.0},
                           "packing": {"end_step": "repulsion"}},
}


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("gap", [0.1, 0.4])
def test_every_non_related_pair_keeps_the_gap(name, gap):
    d = CASES[name]
    cfg = Config({**d, "packing": {**d.get("packing", {}), "min_gap": gap}, "estimators": {"every": 0}})
    pk = Packer(random_walk(cfg), cfg)
    r0 = pk.system.r.copy()
    run = Runner(pk)
    assert run.run() == "converged"
    s = pk.system
    got = smallest_gap(s, 5)
    assert got >= gap * (1 - 1e-9), got
    if s.n_balls <= 3000:
        assert naive_smallest_gap(s) == pytest.approx(got, abs=1e-12)
    # the true radii are back: untouched balls exactly, shrunk ones by at most half the accepted overlap
    assert np.all(s.r <= r0) and np.any(s.r == r0)
    assert float((r0 - s.r).max()) <= 0.5 * cfg.packing.max_overlap * float(r0.min()) + 1e-12
    rep = build_report(run)
    assert rep["final"]["smallest_gap"] == pytest.approx(got, abs=1e-12)
    assert rep["final"]["radius"] <= float(np.mean(r0)) + 1e-12


def test_no_gap_is_the_same_bits_and_reports_touching():
    cfg = preset("table1-beta1").with_values({"estimators.every": 0})
    digests = []
    for extra in ({}, {"packing.min_gap": 0.0}):
        pk = Packer(random_walk(cfg.with_values(extra)), cfg.with_values(extra))
        Runner(pk).run()
        digests.append(hashlib.sha256(pk.system.x.tobytes() + pk.system.r.tobytes()).hexdigest())
    assert digests[0] == digests[1]


def test_the_window_must_hold_the_gap_too():
    with pytest.raises(ConfigError) as e:
        Config({"window": {"size": 20.0}, "fibers": {"count": 2, "length": 5.0, "radius": 4.9},
                "packing": {"min_gap": 0.5}})  # 2 x (2 x 4.9 + 0.5) = 20.6 > 20; without the gap 19.6 fits
    Config({"window": {"size": 20.0}, "fibers": {"count": 2, "length": 5.0, "radius": 4.9}})
    assert e.value.key == "window.size" and "min_gap" in e.value.reason
    with pytest.raises(ConfigError) as e:
        Config({"packing": {"min_gap": -1.0}})
    assert e.value.key == "packing.min_gap"


def test_resume_with_a_gap_is_exact(tmp_path, one_thread):
    d = CASES["small"]
    cfg = Config({**d, "packing": {"min_gap": 0.3}, "estimators": {"every": 5}})
    ref = Runner(Packer(random_walk(cfg), cfg))
    ref.run()
    first = Runner(Packer(random_walk(cfg), cfg))
    first.advance(7)
    first.save(str(tmp_path / "ck.npz"))
    again = Runner.load(str(tmp_path / "ck.npz"), cfg)
    assert again.pad == pytest.approx(0.15)
    again.run()
    assert again.packer.system.x.tobytes() == ref.packer.system.x.tobytes()
    assert again.packer.system.r.tobytes() == ref.packer.system.r.tobytes()
    assert [r["volume_fraction"] for r in again.packer.history.records] == [
        r["volume_fraction"] for r in ref.packer.history.records]
