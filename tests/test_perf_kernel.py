"""Exactness of the fused step's angle-friction shortcut (issue 6): the cosine bounds of
``forces.angle_limits`` must give the same bits as taking every joint's angle from atan2. No timed
assertions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import forces
from engine.config import Config
from engine.packer import Packer
from engine.randomwalk import random_walk


def _friction(x: float, xs: float, xe: float) -> float:
    if x < xs:
        return 0.0
    if x > xe:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (x - xs) / (xe - xs))


def _packer(seed: int = 3, jitter: float = 0.3) -> Packer:
    cfg = Config({"seed": seed, "window": {"size": 40.0}, "fibers": {"count": 30, "length": 20.0, "radius": 1.5},
                  "bending": {"kappa1": 5.0, "kappa2": 50.0}, "estimators": {"every": 0}})
    system = random_walk(cfg)
    rng = np.random.default_rng(seed)
    system.x += rng.normal(scale=jitter, size=system.x.shape)  # folded and opened joints, overlaps
    return Packer(system, cfg)


def _run_kernel(pk: Packer, alim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One fused serial step of ``pk``'s configuration with the given angle bounds; returns (x_new, part)."""
    s = pk.system
    p = pk.config.packing
    pk._ensure_list(p.softshell, p.related_path)
    vl = pk._vl
    ds, de = p.spring_friction
    as_, ae = (math.radians(v) for v in p.angle_friction_deg)
    lo, hi = forces.spring_bounds(float(ds))
    x_new = np.empty_like(s.x)
    part = np.zeros_like(pk._part)
    forces.step_ser(s.x, s.r, s.fiber_id, s.offsets, s.d_orig, s.a_orig, alim, vl.rpos, vl.rcnt,
                    vl.run_q, vl.run_m, s.box, float(p.softshell), 5, float(p.rho), float(ds), float(de),
                    float(as_), float(ae), lo, hi, float(p.max_step) * float(s.r.min()), 0.0, False, pk._rot,
                    pk._centre, pk._x_build, x_new, part)
    return x_new, part


@pytest.mark.parametrize("seed,jitter", [(3, 0.3), (4, 0.05), (5, 1.0)])
def test_angle_bounds_give_the_bits_of_the_exact_angle(seed, jitter):
    """The fused step with the cosine bounds equals, bit for bit, the step that takes every joint's angle
    from atan2 (bounds that never decide)."""
    pk = _packer(seed, jitter)
    p = pk.config.packing
    as_, ae = (math.radians(v) for v in p.angle_friction_deg)
    alim = np.empty((pk.system.n_balls, 2), dtype=np.float32)
    forces.angle_limits(pk.system.a_orig, as_, ae, alim)
    never = np.empty_like(alim)
    never[:, 0] = 2.0
    never[:, 1] = -2.0
    for _ in range(3):
        xa, pa = _run_kernel(pk, alim)
        xb, pb = _run_kernel(pk, never)
        assert np.array_equal(xa, xb) and np.array_equal(pa, pb)
        pk.step(1)


def test_angle_bounds_are_conservative_near_the_friction_break_points():
    """Joints whose angle is from 3e-10 to 1e-3 rad off ``alpha0 - ae`` or ``alpha0 - as``: whenever a bound
    decides, the exact friction (from atan2) is that value."""
    rng = np.random.default_rng(1)
    as_, ae = math.radians(0.1), math.radians(0.2)
    a0 = np.concatenate([rng.uniform(0.01, math.pi, 2000), [math.pi, math.pi - 1e-12, 1e-3, ae, as_]])
    alim = np.empty((a0.size, 2), dtype=np.float32)
    forces.angle_limits(a0, as_, ae, alim)
    ones = zeros = 0
    for i, alpha0 in enumerate(a0):
        for target in (alpha0 - ae, alpha0 - as_):
            for off in (-1e-3, -1e-5, -1e-6, -1e-8, -1e-9, -3e-10, 0.0, 3e-10, 1e-9, 1e-8, 1e-6, 1e-5, 1e-3):
                alpha = min(max(target + off, 0.0), math.pi)
                la, lb = rng.uniform(0.2, 3.0, 2)
                u = np.array([la, 0.0, 0.0])
                v = lb * np.array([math.cos(alpha), math.sin(alpha), 0.0])
                dot = float(u[0] * v[0] + u[1] * v[1] + u[2] * v[2])
                sab = math.sqrt(float(u @ u) * float(v @ v))
                c = np.cross(u, v)
                exact = _friction(alpha0 - math.atan2(math.sqrt(float(c @ c)), dot), as_, ae)
                if dot > float(alim[i, 0]) * sab:
                    assert exact == 1.0
                    ones += 1
                elif dot < float(alim[i, 1]) * sab:
                    assert exact == 0.0
                    zeros += 1
    assert ones > 2000 and zeros > 2000  # the bounds do decide most joints a little away from the ramp
