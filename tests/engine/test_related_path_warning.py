"""A ``packing.related_path`` too small for any accepted packing is warned of before packing
(``engine.report.related_path_warning``, part of ``packing_warning``).

A chain steps ``r / 2``, so the first balls that repel along a fiber (``related_path + 1`` steps apart) are at
most ``(related_path + 1) r / 2`` apart: a straight chain is their farthest. The floor is checked against the
brute-force overlap of straight chains (``tests/naive.py``), and the warning against a packing that runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.config import Config
from engine.report import packing_warning, related_path_floor, related_path_warning
from tests.naive import max_overlap


def straight_chain(n: int, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One straight chain of ``n`` balls of radius ``r``, ``r / 2`` apart, in a box far larger than it."""
    x = np.zeros((n, 3))
    x[:, 0] = 0.5 * r * np.arange(n)
    return x, np.full(n, r), np.array([0, n]), np.full(3, 100.0 * n * r)


@pytest.mark.parametrize("softshell", [0.6, 0.9, 1.0, 1.1, 1.4])
@pytest.mark.parametrize("max_overlap_limit", [0.02, 0.1, 0.3, 0.9])
def test_the_floor_is_where_a_straight_chain_can_first_be_accepted(softshell, max_overlap_limit):
    """Below the floor even the straightest chain overlaps itself by at least the acceptance limit; from it on,
    the straight chain is accepted (brute force over every non-related pair, radius 1.7)."""
    r = 1.7
    x, rr, off, box = straight_chain(24, r)
    floor = related_path_floor(softshell, max_overlap_limit)
    for rp in range(0, 10):
        worst, _pairs = max_overlap(x, rr, off, box, related_path=rp, softshell=softshell)
        assert (worst < max_overlap_limit * r) == (rp >= floor), (rp, worst, floor)


def cfg(**packing) -> Config:
    return Config({"window": {"size": 30.0}, "fibers": {"count": 5, "length": 20.0, "radius": 1.0},
                   "packing": packing})


def test_the_warning_names_the_key_its_value_and_the_floor():
    for rp in (0, 1, 2):
        text = related_path_warning(cfg(related_path=rp))
        assert text.startswith(f"packing.related_path = {rp} ") and "use at least 3" in text
        assert f"{rp + 1} step" in text and f"at least {2.0 - 0.5 * (rp + 1):g} r" in text
        assert packing_warning(cfg(related_path=rp)) == text
    assert "1 step apart" in related_path_warning(cfg(related_path=0))
    for rp in (3, 5, 40):
        assert related_path_warning(cfg(related_path=rp)) == "" and packing_warning(cfg(related_path=rp)) == ""
    # a larger softshell or a stricter limit raises the floor; a looser limit lowers it
    assert "use at least 4" in related_path_warning(cfg(related_path=3, softshell=1.1))
    assert related_path_warning(cfg(related_path=2, max_overlap=0.6)) == ""
    assert "packing.max_overlap = 0.6" in related_path_warning(cfg(related_path=1, max_overlap=0.6))


def test_fibers_too_short_to_hold_a_repelling_pair_are_not_warned():
    """Length 0.5 at radius 1: floor(2 l / r + 1/2) + 1 = 2 balls, so with related_path 1 no pair of a fiber
    repels; length 1: 3 balls, and the pair 2 steps apart does."""
    short = Config({"window": {"size": 30.0}, "fibers": {"count": 5, "length": 0.5, "radius": 1.0},
                    "packing": {"related_path": 1}})
    assert related_path_warning(short) == ""
    assert related_path_warning(short.with_values({"fibers.length": 1.0})) != ""


def test_per_fiber_radii_and_a_density_warning_together():
    c = Config({"window": {"size": 20.0}, "fibers": {"count": 400, "length": 8.0, "radius": 1.5},
                "packing": {"related_path": 2}})
    text = packing_warning(c)
    assert "fibers.count = 400" in text and "; packing.related_path = 2 " in text
    pf = Config({"window": {"size": 40.0}, "fibers": {"count": 10, "length": 20.0, "radius_mode": "per_fiber",
                                                      "radius": {"dist": "gamma", "mean": 1.5, "sd": 0.3}},
                 "packing": {"related_path": 1}})
    assert related_path_warning(pf).startswith("packing.related_path = 1 ")


def test_a_warned_run_is_accepted_only_with_its_fibers_stretched_as_the_warning_says():
    """Straight, dilute fibers (kappa2 1e4, 3 fibers in a window of 60) under the default schedule: below the
    floor the run converges only by pulling its chains apart, each by at least the stretch the warning names (the
    k edges between the first repelling pair must span 2 r - max_overlap r); at the floor it is accepted as
    walked. The stretch is measured independently, as the largest edge length over the walk's."""
    import re

    from engine.packer import Packer
    from engine.randomwalk import random_walk
    from engine.runner import Runner

    base = {"seed": 5, "window": {"size": 60.0}, "fibers": {"count": 3, "length": 12.0, "radius": 1.0},
            "bending": {"kappa1": 0.0, "kappa2": 1e4}, "estimators": {"every": 0}}
    for rp in (0, 1, 2, 3):
        c = Config({**base, "packing": {"related_path": rp}})
        text = related_path_warning(c)
        pk = Packer(random_walk(c), c)
        status = Runner(pk).run()
        s = pk.system
        edge = np.linalg.norm(np.diff(s.x, axis=0), axis=1)[np.diff(s.fiber_id) == 0]
        strain = float(edge.max() / s.d_orig[np.nonzero(np.diff(s.fiber_id) == 0)[0]].max() - 1.0)
        worst, _ = max_overlap(s.x, s.r, s.offsets, s.box, related_path=rp)
        if rp < 3:
            said = float(re.search(r"stretch by at least (\d+) %", text).group(1)) / 100.0
            assert said == pytest.approx((2.0 - 0.1) / (0.5 * (rp + 1)) - 1.0, abs=0.005)
            assert str(status) != "converged" or strain >= said - 0.005, (rp, strain, said)
            assert str(status) == "converged" and worst == 0.0  # auto gets there, stretched
        else:
            assert text == "" and str(status) == "converged" and worst == 0.0 and strain < 0.01
