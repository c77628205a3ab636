"""The realistic-input suite (``benchmarks/realistic.py``): configurations unlike the paper's, packed with the
defaults, each converged, hardcore by the independent KD-tree check, with its structure within the bands."""

from __future__ import annotations

import pytest

from benchmarks.realistic import CASES, config, pack
from engine.report import BAND_KAPPA1, BAND_KAPPA2, BAND_VOLUME_FRACTION


def test_the_suite_spans_the_issue_ranges():
    cfgs = [config(n) for n in CASES]
    radii = [c.fibers.radius if not isinstance(c.fibers.radius, dict) else c.fibers.radius.get("mean") for c in cfgs]
    sides = [w for c in cfgs for w in c.window.size]
    assert min(radii) <= 0.5 and max(radii) >= 5.0
    assert min(sides) <= 20.0 and max(sides) >= 200.0
    assert any(len(set(c.window.size)) > 1 for c in cfgs)
    betas = [c.orientation.beta for c in cfgs]
    assert min(betas) <= 0.05 and max(betas) >= 20.0
    assert {c.fibers.radius_mode for c in cfgs} == {"fixed", "per_fiber", "per_point"}
    vfs = [c.fibers.volume_fraction for c in cfgs]
    assert min(vfs) <= 0.1 and max(vfs) >= 0.5
    k2 = [c.bending.kappa2 for c in cfgs]
    assert min(k2) <= 10.0 and max(k2) >= 1000.0


@pytest.mark.parametrize("name", list(CASES))
def test_the_default_schedule_packs_it_hardcore_and_keeps_the_structure(name):
    cfg = config(name)
    assert cfg.get("packing.schedule") == "auto"
    r = pack(cfg)
    assert r["status"] == "converged", r["rounds"]
    assert r["independent_pairs"] == 0 and r["independent_max_overlap"] == 0.0
    st = r["structure"]
    assert st["kappa2_ratio"] >= BAND_KAPPA2, st
    assert st["kappa1_ratio"] >= BAND_KAPPA1, st
    if cfg.orientation.beta <= 1.0:
        assert abs(st["beta_ratio"] - 1.0) <= 0.3, st
    else:
        assert st["beta_ratio"] >= 0.5, st
    assert abs(st["volume_fraction_minus_requested"]) <= BAND_VOLUME_FRACTION, st
    assert st["within_bands"]
