"""The random walk of SPEC 2 (engine/randomwalk.py).

The main reference is an un-rotated walk recomputed here in plain numpy from
the same uniforms (the engine's documented random streams), rotated with our
own Rodrigues formula: positions, edge lengths and joint angles must agree.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from engine.config import Config
from engine.randomwalk import (
    STREAM_ORIENT,
    STREAM_START,
    STREAM_WALK,
    fiber_volume,
    random_walk,
    streams,
)
from engine.sampling import beta_orientations


@pytest.fixture(autouse=True)
def one_thread():
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def small_cfg(**over) -> Config:
    d = {"seed": 17, "window": {"size": [40.0, 50.0, 60.0]},
         "fibers": {"count": 12, "length": 20.0, "radius": 1.5},
         "orientation": {"beta": 0.5}, "bending": {"kappa1": 2.0, "kappa2": 15.0},
         "estimators": {"every": 0}}
    for k, v in over.items():
        top, sub = k.split("__")
        d.setdefault(top, {})[sub] = v
    return Config(d)


def fiber_slices(s):
    return [slice(int(a), int(b)) for a, b in zip(s.offsets[:-1], s.offsets[1:])]


def angles(x):
    """Joint angles of one chain (numpy), in [0, pi]."""
    a = x[:-2] - x[1:-1]
    b = x[2:] - x[1:-1]
    c = np.linalg.norm(np.cross(a, b), axis=1)
    return np.arctan2(c, (a * b).sum(axis=1))


def rodrigues(a, b):
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    c = float(a @ b)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def reference_walk(cfg: Config, counts: np.ndarray, r: np.ndarray):
    """Un-rotated walk of SPEC 2.3 in numpy, from the engine's streams; returns (x_unrot, mu0, x0)."""
    rngs = streams(cfg.seed)
    nf = len(counts)
    mu0 = beta_orientations(rngs[STREAM_ORIENT], nf, cfg.orientation.beta, cfg.axis)
    x0 = rngs[STREAM_START].random((nf, 3)) * np.asarray(cfg.window.size)
    u = rngs[STREAM_WALK].random((int(counts.sum()), 2))
    k1, k2 = cfg.bending.kappa1, cfg.bending.kappa2
    out = np.empty((int(counts.sum()), 3))
    start = 0
    for f in range(nf):
        mu = mu0[f].copy()
        out[start] = x0[f]
        for i in range(start, start + counts[f] - 1):
            m = k1 * mu0[f] + k2 * mu
            kap = np.linalg.norm(m)
            m = m / kap if kap > 0 else mu0[f]
            up = 1.0 - u[i, 0]
            w = 2 * up - 1 if kap < 1e-12 else -1.0 + math.log1p(up * math.expm1(2 * kap)) / kap
            w = min(1.0, max(-1.0, w))
            # perpendicular basis as documented: cross with the axis of the smallest |component|
            t = np.zeros(3)
            t[int(np.argmin(np.abs(m)))] = 1.0
            e1 = np.cross(m, t)
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(m, e1)
            phi = 2 * math.pi * u[i, 1]
            sw = math.sqrt(max(0.0, 1 - w * w))
            v = w * m + sw * math.cos(phi) * e1 + sw * math.sin(phi) * e2
            mu = v / np.linalg.norm(v)
            out[i + 1] = out[i] + 0.5 * r[i + 1] * mu
        start += counts[f]
    return out, mu0, x0


def test_matches_numpy_reference_and_rotation_keeps_shape():
    cfg = small_cfg()
    s = random_walk(cfg)
    counts = np.diff(s.offsets)
    ref, mu0, x0 = reference_walk(cfg, counts, s.r)
    np.testing.assert_allclose(s.mu0, mu0, atol=1e-15)
    for f, sl in enumerate(fiber_slices(s)):
        xr = ref[sl]
        # the engine rotated the reference chain about its first ball so that the chord is mu0
        np.testing.assert_allclose(s.x[sl][0], x0[f], atol=1e-12)
        R = rodrigues(xr[-1] - xr[0], mu0[f])
        np.testing.assert_allclose(s.x[sl], x0[f] + (xr - x0[f]) @ R.T, atol=1e-9)
        # joint angles and edge lengths are those of the un-rotated walk
        np.testing.assert_allclose(s.a_orig[sl][1:-1], angles(xr), atol=1e-9)
        np.testing.assert_allclose(s.d_orig[sl][:-1], np.linalg.norm(np.diff(xr, axis=0), axis=1), atol=1e-12)


@pytest.mark.parametrize("beta, k1, k2", [(1.0, 10.0, 100.0), (0.1, 0.0, 0.0), (10.0, 0.0, 50.0), (1.0, 1e5, 0.0)])
def test_chords_equal_mu0_and_geometry(beta, k1, k2):
    cfg = small_cfg(orientation__beta=beta, bending__kappa1=k1, bending__kappa2=k2)
    s = random_walk(cfg)
    for f, sl in enumerate(fiber_slices(s)):
        x = s.x[sl]
        c = x[-1] - x[0]
        np.testing.assert_allclose(c / np.linalg.norm(c), s.mu0[f], atol=1e-12)
        # edges have length r_{i+1}/2 (after the rotation, which keeps lengths)
        e = np.linalg.norm(np.diff(x, axis=0), axis=1)
        np.testing.assert_allclose(e, s.r[sl][1:] / 2.0, rtol=1e-12)
        np.testing.assert_allclose(s.d_orig[sl][:-1], e, rtol=1e-12)
        assert s.d_orig[sl][-1] == 0.0
        # a_orig is the angle of the stored (rotated) chain, and pi on the ends
        np.testing.assert_allclose(s.a_orig[sl][1:-1], angles(x), atol=1e-9)
        assert s.a_orig[sl][0] == pytest.approx(math.pi) and s.a_orig[sl][-1] == pytest.approx(math.pi)
        # local directions are the unit edge vectors
        np.testing.assert_allclose(s.mu[sl][1:], np.diff(x, axis=0) / e[:, None], atol=1e-9)
    assert np.all(s.a_orig >= 0) and np.all(s.a_orig <= math.pi + 1e-15)


def test_starts_uniform_in_window_and_lengths():
    cfg = small_cfg()
    s = random_walk(cfg)
    starts = s.x[s.offsets[:-1]]
    assert np.all(starts >= 0) and np.all(starts < s.box)
    # fixed radius: round(2 l / r) steps of r/2, so |polyline length - l| <= r/4
    seg = np.linalg.norm(np.diff(s.x, axis=0), axis=1)
    for sl in fiber_slices(s):
        length = seg[sl.start:sl.stop - 1].sum()
        assert sl.stop - sl.start == round(2 * 20.0 / 1.5) + 1
        assert abs(length - 20.0) <= 1.5 / 4 + 1e-12


# ----------------------------------------------------------------------------------------------------------------
# fiber count from a volume fraction


def smallest_count(phi, v, vol):
    n = 0
    while n * v < phi * vol:
        n += 1
    return n


@pytest.mark.parametrize("phi", [0.44483, 0.4, 0.1, 0.445, 0.01, 0.0])
def test_count_from_volume_fraction_table1(phi):
    cfg = Config({"window": {"size": 100.0}, "fibers": {"volume_fraction": phi, "length": 50.0, "radius": 5.0},
                  "estimators": {"every": 0}})
    s = random_walk(cfg)
    v = math.pi * 25 * 50 + 4 / 3 * math.pi * 125
    assert fiber_volume(50.0, 5.0) == pytest.approx(v, rel=1e-14)
    assert s.n_fibers == smallest_count(phi, v, 1e6)
    if phi == 0.44483:
        assert s.n_fibers == 100  # Table I


def test_count_from_volume_fraction_random_lengths_and_many_fibers():
    # more than one 4096-fiber chunk; lengths drawn from a distribution
    spec = {"dist": "uniform", "low": 0.5, "high": 1.5}
    phi = 0.006
    cfg = Config({"seed": 4, "window": {"size": 100.0},
                  "fibers": {"volume_fraction": phi, "length": spec, "radius": 0.5}})
    s = random_walk(cfg)
    # the engine draws the lengths from its length stream; redo the sum with those draws
    from engine import distributions
    from engine.randomwalk import STREAM_LENGTH

    rng = streams(4)[STREAM_LENGTH]
    ls = np.concatenate([distributions.sample(spec, rng, 4096) for _ in range(3)])
    cum = np.cumsum(math.pi * 0.25 * ls + 4 / 3 * math.pi * 0.125)
    n = int(np.argmax(cum >= phi * 1e6)) + 1
    assert cum[-1] >= phi * 1e6 and n > 4096
    assert s.n_fibers == n


def test_count_given_directly():
    s = random_walk(small_cfg(fibers__count=7))
    assert s.n_fibers == 7 and s.offsets[0] == 0 and s.offsets[-1] == s.n_balls


# ----------------------------------------------------------------------------------------------------------------
# radius modes


def test_per_fiber_radii():
    spec = {"dist": "uniform", "low": 1.0, "high": 2.0}
    cfg = Config({"seed": 2, "window": {"size": 60.0},
                  "fibers": {"count": 300, "length": 8.0, "radius": spec, "radius_mode": "per_fiber"}})
    s = random_walk(cfg)
    rf = np.array([s.r[sl][0] for sl in fiber_slices(s)])
    for sl in fiber_slices(s):
        assert np.all(s.r[sl] == s.r[sl][0])  # one draw per fiber
        e = np.linalg.norm(np.diff(s.x[sl], axis=0), axis=1)
        np.testing.assert_allclose(e, s.r[sl][0] / 2, rtol=1e-12)
    assert np.all((rf >= 1.0) & (rf <= 2.0))
    assert rf.std() > 0.2  # really varies between fibers (U(1,2) has sd 0.289)
    assert abs(rf.mean() - 1.5) < 4 * 0.289 / math.sqrt(300)


def test_per_point_radii_smooth_with_requested_marginal():
    c = 2.0
    spec = {"dist": "normal", "mean": 1.0, "sd": 0.1}
    cfg = Config({"seed": 6, "window": {"size": 80.0},
                  "fibers": {"count": 200, "length": 60.0, "radius": spec, "radius_mode": "per_point",
                             "radius_correlation": c}})
    s = random_walk(cfg)
    assert np.all(s.r > 0)
    # marginal mean (SE ~ 0.1 * sqrt((1+a)/(1-a)) / sqrt(N) < 0.002)
    assert s.r.mean() == pytest.approx(1.0, abs=0.01)
    assert s.r.std() == pytest.approx(0.1, rel=0.1)
    # lag-1 autocorrelation within the chains: exp(-1/(2c)) for steps of r/2 and correlation length c r
    a, b = [], []
    for sl in fiber_slices(s):
        rr = s.r[sl]
        a.append(rr[:-1])
        b.append(rr[1:])
        e = np.linalg.norm(np.diff(s.x[sl], axis=0), axis=1)
        np.testing.assert_allclose(e, rr[1:] / 2, rtol=1e-12)  # step i -> i+1 has length r_{i+1}/2
        assert abs(e.sum() - 60.0) <= rr.max() / 4 + 1e-9  # the count closest to l
    a = np.concatenate(a) - 1.0
    b = np.concatenate(b) - 1.0
    rho1 = (a * b).mean() / math.sqrt((a * a).mean() * (b * b).mean())
    assert rho1 == pytest.approx(math.exp(-1 / (2 * c)), abs=0.03)
    # and not white noise: radii do vary along a chain
    assert np.std(s.r[fiber_slices(s)[0]]) > 0.01


# ----------------------------------------------------------------------------------------------------------------
# determinism


def _arrays(s):
    return (s.x, s.r, s.mu, s.offsets, s.mu0, s.d_orig, s.a_orig)


def test_same_seed_identical_different_seed_differs():
    a = random_walk(small_cfg())
    b = random_walk(small_cfg())
    for u, v in zip(_arrays(a), _arrays(b)):
        assert u.tobytes() == v.tobytes()
    c = random_walk(Config({**small_cfg().to_dict(), "seed": 18}))
    assert not np.array_equal(a.x, c.x)
    assert not np.array_equal(a.mu0, c.mu0)


def test_thread_count_does_not_change_the_walk():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread on this machine")
    cfg = small_cfg(fibers__count=40)
    numba.set_num_threads(1)
    a = random_walk(cfg)
    numba.set_num_threads(2)
    b = random_walk(cfg)
    for u, v in zip(_arrays(a), _arrays(b)):
        assert u.tobytes() == v.tobytes()
