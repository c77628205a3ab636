"""Closed-form pieces of the force kernels (SPEC 3.2, 3.4): the angle spring's z0 and the friction factor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.forces import angle_z0, friction

ALPHAS = np.concatenate([
    [1e-9, 1e-6, 1e-3, 0.1],
    np.linspace(0.05, math.pi - 0.05, 61),
    [math.pi / 2, math.pi - 0.1, math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9],
])
HS = [1e-3, 0.1, 0.5, 1.0, 2.5, 7.0, 100.0]


def test_z0_solves_the_angle_equation():
    worst = 0.0
    for a0 in ALPHAS:
        for h1 in HS:
            for h2 in HS:
                z0 = angle_z0(h1, h2, float(a0))
                assert math.isfinite(z0) and z0 > 0.0, (a0, h1, h2, z0)
                got = math.atan(h1 / z0) + math.atan(h2 / z0)
                worst = max(worst, abs(got - a0))
                assert got == pytest.approx(a0, abs=1e-9), (a0, h1, h2, z0)
    assert worst < 1e-9


def test_z0_random_inputs():
    rng = np.random.default_rng(4)
    for _ in range(5000):
        a0 = rng.uniform(0.0, math.pi)
        if a0 == 0.0:
            continue
        h1, h2 = np.exp(rng.uniform(-5, 5, size=2))
        z0 = angle_z0(float(h1), float(h2), float(a0))
        assert math.atan(h1 / z0) + math.atan(h2 / z0) == pytest.approx(a0, abs=1e-9)


def test_z0_geometric_angle():
    # place x1, x2 on a line and x at height z0 above the foot m: the joint angle is alpha0
    rng = np.random.default_rng(5)
    for _ in range(500):
        a0 = float(rng.uniform(0.01, math.pi - 0.01))
        h1, h2 = rng.uniform(0.1, 3.0, size=2)
        z0 = angle_z0(float(h1), float(h2), a0)
        x1 = np.array([-h1, 0.0, 0.0])
        x2 = np.array([h2, 0.0, 0.0])
        x = np.array([0.0, z0, 0.0])
        a = x1 - x
        b = x2 - x
        ang = math.atan2(np.linalg.norm(np.cross(a, b)), a @ b)
        assert ang == pytest.approx(a0, abs=1e-9)


def test_z0_monotone_in_alpha():
    # a straighter target angle means a lower apex
    z = [angle_z0(1.0, 2.0, float(a)) for a in np.linspace(0.1, math.pi - 0.1, 200)]
    assert np.all(np.diff(z) < 0)


def test_z0_is_zero_at_pi():
    for h1, h2 in [(1.0, 1.0), (0.3, 5.0), (1e-3, 1e3)]:
        assert angle_z0(h1, h2, math.pi) == 0.0
    # and continuous there
    assert angle_z0(1.0, 1.0, math.pi - 1e-12) == pytest.approx(0.0, abs=1e-11)


def test_z0_symmetric_closed_form():
    # h1 = h2 = h: z0 = h / tan(alpha0 / 2)
    for a0 in np.linspace(0.1, math.pi - 0.1, 30):
        assert angle_z0(2.0, 2.0, float(a0)) == pytest.approx(2.0 / math.tan(a0 / 2), rel=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# friction factor


@pytest.mark.parametrize("xs, xe", [(0.05, 0.10), (0.0, 1.0), (math.radians(0.1), math.radians(0.2)), (2.0, 5.0)])
def test_friction_break_points(xs, xe):
    assert friction(-1.0, xs, xe) == 0.0
    assert friction(-1e-300, xs, xe) == 0.0
    assert friction(-abs(xe) - 1, xs, xe) == 0.0  # signed argument: negative values give 0
    assert friction(xs - 1e-9 * (xe - xs), xs, xe) == 0.0
    assert friction(xs, xs, xe) == pytest.approx(0.0, abs=1e-15)
    assert friction(0.5 * (xs + xe), xs, xe) == pytest.approx(0.5, abs=1e-12)
    assert friction(xe, xs, xe) == pytest.approx(1.0, abs=1e-15)
    assert friction(xe + 1e-9, xs, xe) == 1.0
    assert friction(1e300, xs, xe) == 1.0
    # closed form between the break points, continuity and monotonicity
    t = np.linspace(xs, xe, 101)
    f = np.array([friction(float(v), xs, xe) for v in t])
    np.testing.assert_allclose(f, 0.5 - 0.5 * np.cos(np.pi * (t - xs) / (xe - xs)), atol=1e-12)
    assert np.all(np.diff(f) >= -1e-15)
    eps = 1e-7 * (xe - xs)
    assert abs(friction(xs + eps, xs, xe) - friction(xs - eps, xs, xe)) < 1e-6
    assert abs(friction(xe + eps, xs, xe) - friction(xe - eps, xs, xe)) < 1e-6
    # quarter points
    assert friction(xs + 0.25 * (xe - xs), xs, xe) == pytest.approx(0.5 - 0.5 * math.cos(math.pi / 4), abs=1e-12)
