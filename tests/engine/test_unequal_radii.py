"""The engine on unequal radii and non-cubic windows, against brute force and closed forms (issue 19).

Every test here fails for one of the mutations that used to pass the whole suite: ``r_p + r_q`` -> ``2 r_p``
in the overlap, ``r_min`` -> ``r_max`` in ``F_max`` or in the acceptance limit, ``s_W = box.min()`` in the stop
limit, and the report's ``initial`` filled with the final estimates.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.config import Config
from engine.estimators import estimate
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.report import build_report
from engine.runner import Runner
from engine.system import FiberSystem
from tests.naive import max_overlap, reference_shrink, reference_step, stop_limit

WINDOW = [20.0, 30.0, 45.0]
MODES = {
    "per_fiber": {"radius": {"dist": "uniform", "low": 0.8, "high": 2.4}, "radius_mode": "per_fiber"},
    "per_point": {"radius": {"dist": "lognormal", "mean": 1.4, "sd": 0.45}, "radius_mode": "per_point",
                  "radius_correlation": 3.0},
}


def cfg_of(mode: str, **packing) -> Config:
    return Config({"seed": 31, "window": {"size": WINDOW},
                   "fibers": {"count": 14, "length": 14.0, **MODES[mode]},
                   "bending": {"kappa1": 5.0, "kappa2": 50.0}, "packing": packing, "estimators": {"every": 0}})


def two_balls(r1: float, r2: float, dist: float, box=(20.0, 30.0, 45.0)) -> FiberSystem:
    """Two single-ball fibers on the x axis, ``dist`` apart."""
    x = np.array([[5.0, 10.0, 10.0], [5.0 + dist, 10.0, 10.0]])
    z = np.tile([0.0, 0.0, 1.0], (2, 1))
    return FiberSystem(x=x, r=np.array([r1, r2]), mu=z.copy(), offsets=np.array([0, 1, 2]),
                       box=np.asarray(box, dtype=np.float64), mu0=z.copy(), d_orig=np.zeros(2),
                       a_orig=np.full(2, math.pi))


@pytest.mark.parametrize("mode", list(MODES))
def test_one_step_equals_the_brute_force_step(mode):
    """One packing step on chains of unequal radii in a [20, 30, 45] window equals SPEC 3's step in plain numpy
    over all pairs (repulsion with r_p + r_q, springs, angles, F_max from the smallest radius)."""
    cfg = cfg_of(mode)
    s = random_walk(cfg)
    assert s.r.max() > 1.5 * s.r.min()
    rng = np.random.default_rng(5)
    s.x += rng.normal(scale=0.2, size=s.x.shape)
    p = cfg.packing
    ref = reference_step(s.x.copy(), s.r, s.offsets, s.d_orig, s.a_orig, s.box, softshell=p.softshell,
                         related_path=p.related_path, rho=p.rho, ds=p.spring_friction[0], de=p.spring_friction[1],
                         as_deg=p.angle_friction_deg[0], ae_deg=p.angle_friction_deg[1], max_step=p.max_step)
    assert ref["overlap_pairs"] > 5
    pk = Packer(s, cfg)
    rec = pk.step(1)
    np.testing.assert_allclose(pk.system.x, ref["x"], rtol=0, atol=1e-11)
    assert rec.max_overlap == pytest.approx(ref["max_overlap"], rel=1e-11)
    assert rec.overlap_pairs == ref["overlap_pairs"]


def test_the_overlap_of_two_unequal_balls_is_their_radii_sum_less_their_distance():
    """Radii 1 and 3, centres 3 apart: overlap 1 (not 2 x 1 - 3 < 0, nor 2 x 3 - 3 = 3); the step moves each by
    half of it, apart along the line."""
    s = two_balls(1.0, 3.0, 3.0)
    cfg = Config({"window": {"size": WINDOW}, "fibers": {"count": 2, "length": 1.0, "radius": 3.0},
                  "packing": {"max_step": 10.0}, "estimators": {"every": 0}})
    pk = Packer(s, cfg)
    assert pk.overlap_now() == (pytest.approx(1.0, rel=1e-12), 1)
    x0 = s.x.copy()
    rec = pk.step(1)
    assert rec.max_overlap == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(pk.system.x - x0, [[-0.5, 0, 0], [0.5, 0, 0]], atol=1e-12)
    assert pk.overlap_now() == (0.0, 0)


@pytest.mark.parametrize("mode", list(MODES))
def test_overlap_now_equals_brute_force(mode):
    cfg = cfg_of(mode)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(6)
    s = pk.system
    mo, cnt = max_overlap(s.x, s.r, s.offsets, s.box, cfg.packing.related_path)
    got = pk.overlap_now()
    assert got[0] == pytest.approx(mo, rel=1e-12) and got[1] == cnt and cnt > 0


def test_f_max_is_max_step_times_the_smallest_radius():
    """Radii 0.5 and 3 overlapping by 3.4: the repulsion (1.7 each) is capped at max_step x r_min = 0.05 exactly."""
    s = two_balls(0.5, 3.0, 0.1)
    cfg = Config({"window": {"size": WINDOW}, "fibers": {"count": 2, "length": 1.0, "radius": 3.0},
                  "packing": {"max_step": 0.1}, "estimators": {"every": 0}})
    x0 = s.x.copy()
    Packer(s, cfg).step(1)
    moved = np.linalg.norm(s.x - x0, axis=1)
    np.testing.assert_allclose(moved, 0.1 * 0.5, rtol=1e-12)


@pytest.mark.parametrize("gap, status", [(-0.09, "converged"), (-0.2, "overlap_too_large")])
def test_acceptance_limit_is_max_overlap_times_the_smallest_radius(gap, status):
    """Balls of radii 1 and 3 overlapping by 0.09 or 0.2: the acceptance limit is 0.1 x r_min = 0.1 (with r_max it
    would be 0.3 and both would pass). A schedule of one round that stops at once puts the state to the test."""
    s = two_balls(1.0, 3.0, 4.0 + gap)
    sched = {"name": "one step", "rounds": [{"name": "a", "steps": 1, "stop": "steps"}]}
    cfg = Config({"window": {"size": WINDOW}, "fibers": {"count": 2, "length": 1.0, "radius": 3.0},
                  "packing": {"max_step": 1e-9, "schedule": sched}, "estimators": {"every": 0}})
    pk = Packer(s, cfg)
    run = Runner(pk, auto_finish=False)
    run.run()
    run.last_converged = True  # the round "met its stop": the acceptance test decides
    assert run.acceptance_limit() == pytest.approx(0.1 * 1.0)
    assert run.finish() == status


@pytest.mark.parametrize("mode", list(MODES))
def test_shrink_end_step_is_r_minus_half_the_overlap_and_leaves_none(mode):
    cfg = cfg_of(mode)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(40)
    s = pk.system
    r0 = s.r.copy()
    want = reference_shrink(s.x, s.r, s.offsets, s.box, cfg.packing.related_path)
    hit = want < r0
    assert hit.any() and (~hit).any()
    pk.end_step("shrink")
    np.testing.assert_allclose(s.r[hit], want[hit], rtol=1e-11)
    assert np.array_equal(s.r[~hit], r0[~hit])  # other balls untouched
    assert max_overlap(s.x, s.r, s.offsets, s.box, cfg.packing.related_path) == (0.0, 0)


def test_stop_limit_uses_the_cube_root_of_the_window_volume():
    cfg = cfg_of("per_fiber")
    pk = Packer(random_walk(cfg), cfg)
    want = stop_limit(WINDOW, pk.system.n_fibers, cfg.packing.stop_factor)
    assert pk.stop_limit() == pytest.approx(want, rel=1e-14)
    assert want == pytest.approx(0.002 * 30.0 * 14)  # (20 x 30 x 45)^(1/3) = 30, not the side 20


@pytest.mark.parametrize("mode", list(MODES))
def test_the_report_initial_block_is_the_random_walk(mode):
    """report.json's ``initial`` are the estimators of the random walk of the same seed (computed here again),
    not the final ones."""
    cfg = cfg_of(mode).with_values({"estimators.voxel_size": 0.5})
    walk = estimate(random_walk(cfg), cfg.axis, 0.5, full=True)
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk)
    run.run()
    rep = build_report(run)
    for k, v in rep["initial"].items():
        assert np.asarray(v) == pytest.approx(np.asarray(walk[k]), rel=1e-12), k
    assert rep["final"]["volume_fraction"] != pytest.approx(rep["initial"]["volume_fraction"], rel=1e-3)


def test_structure_advice_of_a_report_with_missing_estimates():
    """report.json writes a missing estimate (NaN) as null: the CLI's note on the structure bands still prints."""
    from engine.report import structure, structure_advice

    st = structure({"kappa1": 10.0, "kappa2": 100.0, "beta": 1.0}, {"kappa1": None, "kappa2": 10.0, "beta": 1.0},
                   {"beta": 1.0, "volume_fraction": 0.3})
    st["kappa1_ratio"] = None  # as read back from report.json
    text = structure_advice(st, {"beta": 1.0})
    assert "schedule bending" in text and "schedule bending" not in structure_advice(st, {"beta": 1.0}, "bending")
    assert "kappa2-hat 0.10" in text and "kappa1-hat -" in text  # the walk had one: its loss is a miss


def test_a_band_the_walk_has_no_value_for_is_not_judged():
    """Chains of one step have no joint, so no kappa-hat: those bands are not judged (and no schedule bending
    is suggested), while a value the walk had and the packing lost is a miss."""
    from engine.report import structure, structure_advice

    q = {"beta": 1.0, "volume_fraction": 0.3}
    walk = {"kappa1": None, "kappa2": float("nan"), "beta": 1.0, "volume_fraction_analytic": 0.301}
    st = structure(walk, {"kappa1": None, "kappa2": None, "beta": 1.02, "volume_fraction": 0.298}, q)
    assert st["within_bands"] and structure_advice(st, q) == ""
    lost = structure({**walk, "beta": 1.0}, {"kappa1": None, "kappa2": None, "beta": None, "volume_fraction": 0.298}, q)
    assert not lost["within"]["beta"] and lost["within"]["kappa2"]


def test_a_lost_orientation_names_the_orient_schedule_for_every_beta():
    """beta-hat outside its band: schedule orient is named for aligned (beta <= 1) as for planar requests, and not
    to a run that used it."""
    from engine.report import structure, structure_advice

    walk = {"kappa1": 10.0, "kappa2": 100.0, "beta": 0.0114}
    for beta, now, word in ((0.01, 0.0257, "keeps the orientations closer"), (10.0, 2.0, "holds planar")):
        q = {"beta": beta, "volume_fraction": 0.3}
        st = structure({**walk, "beta": walk["beta"] if beta < 1 else 9.7},
                       {"kappa1": 9.0, "kappa2": 95.0, "beta": now, "volume_fraction": 0.299}, q)
        assert not st["within"]["beta"], beta
        assert word in structure_advice(st, q) and "orient" not in structure_advice(st, q, "orient")


def test_the_volume_fraction_note_names_its_cause():
    """A missed volume fraction band is explained: whole fibers that overshoot the request (few large fibers in a
    small window), or the balls' union below the spherocylinder volume the count uses (with the request that
    makes up for it), or chains stretched."""
    from engine.report import structure, structure_advice

    walk = {"kappa1": 3.0, "kappa2": 100.0, "beta": 1.0}
    q = {"beta": 1.0, "volume_fraction": 0.256}
    few = structure({**walk, "volume_fraction_analytic": 0.3552}, {**walk, "volume_fraction": 0.3490}, q)
    assert not few["within"]["volume_fraction"]
    assert few["counted_volume_fraction_minus_requested"] == pytest.approx(0.3552 - 0.256)
    assert "whole fibers counted hold 35.52 %" in structure_advice(few, q)
    q = {"beta": 1.0, "volume_fraction": 0.491}
    union = structure({**walk, "volume_fraction_analytic": 0.4894}, {**walk, "volume_fraction": 0.4777}, q)
    text = structure_advice(union, q)
    assert "volume fraction -1.33 points" in text and f"volume_fraction = {0.491 ** 2 / 0.4777:.3f}" in text
    q = {"beta": 1.0, "volume_fraction": 0.30}
    up = structure({**walk, "volume_fraction_analytic": 0.301}, {**walk, "volume_fraction": 0.312}, q)
    assert "stretched" in structure_advice(up, q)
    ok = structure({**walk, "volume_fraction_analytic": 0.301}, {**walk, "volume_fraction": 0.297}, q)
    assert structure_advice(ok, q) == ""
    gone = structure({**walk, "volume_fraction_analytic": 0.301}, {**walk, "volume_fraction": None}, q)
    assert "no measured volume fraction" in structure_advice(gone, q)


def test_the_report_counts_what_the_fiber_count_holds():
    """``initial.volume_fraction_analytic`` is the walk's fiber volume over |W| (the request rounded to whole
    fibers), summed here from the walk's chains independently of the estimators."""
    cfg = Config({"seed": 4, "window": {"size": [30.0, 24.0, 28.0]},
                  "fibers": {"volume_fraction": 0.12, "length": 40.0, "radius": 2.0}, "estimators": {"every": 0}})
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk)
    run.run()
    rep = build_report(run)
    s = random_walk(cfg)
    vol = 0.0
    for f in range(s.n_fibers):
        xf, rf = s.x[s.offsets[f]:s.offsets[f + 1]], float(s.r[s.offsets[f]])
        length = float(np.linalg.norm(np.diff(xf, axis=0), axis=1).sum())
        vol += math.pi * rf * rf * length + 4.0 / 3.0 * math.pi * rf ** 3
    assert rep["initial"]["volume_fraction_analytic"] == pytest.approx(vol / (30.0 * 24.0 * 28.0), rel=1e-9)
    st = rep["structure"]
    assert st["counted_volume_fraction_minus_requested"] == pytest.approx(vol / (30.0 * 24.0 * 28.0) - 0.12, rel=1e-9)
    # five fibers of 2.7 % each: the count overshoots 12 % by more than a point, and report.json says so
    assert not st["within"]["volume_fraction"] and "the whole fibers counted hold" in st["note"]


def test_straight_fibers_beyond_the_random_rod_limit_are_told_so():
    """Stiff fibers (kappa2 far above the fiber's steps) asked isotropic at phi x chi above 5.4 cannot stay
    straight: the note says so, with the volume fraction that would fit; bent or aligned requests are not told."""
    from engine.report import structure, structure_advice

    walk = {"kappa1": 3000.0, "kappa2": 1e5, "beta": 1.0}
    now = {"kappa1": 30.0, "kappa2": 448.0, "beta": 1.0, "volume_fraction": 0.297}
    q = {"beta": 1.0, "volume_fraction": 0.3, "length": 45.0, "radius": 1.0, "kappa1": 10.0, "kappa2": 1e5}
    st = structure(walk, now, q)
    text = structure_advice(st, q)
    assert "Philipse" in text and "has 7.0" in text and "about 0.23" in text
    for other in ({**q, "kappa2": 50.0}, {**q, "beta": 0.1}, {**q, "volume_fraction": 0.2}):
        assert "Philipse" not in structure_advice(structure(walk, now, other), other), other
    semi = {**q, "length": 100.0, "radius": 1.5, "kappa2": 300.0, "volume_fraction": 0.5}  # 133 steps: it bends
    assert "Philipse" not in structure_advice(structure(walk, now, semi), semi)
