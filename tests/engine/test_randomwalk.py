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

from engine import tuning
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

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest's: one numba thread for every test here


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


def _built_volumes(s) -> np.ndarray:
    """Spherocylinder volume of each chain the walk built, its length summed from its centres."""
    out = np.empty(s.n_fibers)
    for f in range(s.n_fibers):
        xf, rf = s.x[s.offsets[f]:s.offsets[f + 1]], float(s.r[s.offsets[f]])
        length = float(np.linalg.norm(np.diff(xf, axis=0), axis=1).sum())
        out[f] = math.pi * rf * rf * length + 4.0 / 3.0 * math.pi * rf ** 3
    return out


def _assert_smallest_count(s, target: float) -> None:
    """The walk's chains hold the target, and all but the last one do not (SPEC 2.2, on the chains built)."""
    cum = np.cumsum(_built_volumes(s))
    assert cum[-1] >= target * (1.0 - 1e-12)
    assert cum[-2] < target


def test_count_from_volume_fraction_random_lengths_and_many_fibers():
    # more than one 4096-fiber chunk; lengths drawn from a distribution, most of them not a whole number of steps
    spec = {"dist": "uniform", "low": 0.5, "high": 1.5}
    phi = 0.006
    cfg = Config({"seed": 4, "window": {"size": 100.0},
                  "fibers": {"volume_fraction": phi, "length": spec, "radius": 0.5}})
    s = random_walk(cfg)
    assert s.n_fibers > 4096
    _assert_smallest_count(s, phi * 1e6)


@pytest.mark.parametrize("fibers", [
    {"length": 10.0, "radius": 1.5},  # 13 steps of 0.75: the chain is 9.75 long
    {"length": 0.5, "radius": 2.0},  # shorter than a step: the walk makes one step of 1
    {"length": 7.3, "radius": {"dist": "gamma", "mean": 1.2, "sd": 0.3}, "radius_mode": "per_fiber"},
])
def test_count_holds_the_request_on_the_chains_the_walk_builds(fibers):
    """The count sums the fibers the walk builds (``floor(2 l / r + 1/2)`` steps of ``r / 2``), not the lengths
    drawn: a request of 30 % is 30 % of the chains' spherocylinders, to one fiber."""
    cfg = Config({"seed": 8, "window": {"size": [30.0, 26.0, 34.0]},
                  "fibers": {"volume_fraction": 0.3, **fibers}, "estimators": {"every": 0}})
    s = random_walk(cfg)
    _assert_smallest_count(s, 0.3 * 30.0 * 26.0 * 34.0)
    from engine.estimators import analytic_volume_fraction

    one = _built_volumes(s).max() / (30.0 * 26.0 * 34.0)
    assert 0.3 <= analytic_volume_fraction(s) < 0.3 + one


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


def test_ar1_filter_has_the_bits_of_scipy_lfilter():
    """The per_point radii's AR(1) recursion against scipy's linear filter (the reference it replaced)."""
    from scipy.signal import lfilter

    from engine.randomwalk import ar1_filter

    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 400))
        a = float(rng.uniform(0.0, 0.9999))
        xi = rng.standard_normal(n) * rng.uniform(0.1, 100.0)
        c = math.sqrt(1.0 - a * a)
        np.testing.assert_array_equal(ar1_filter(xi, a, c), lfilter([c], [1.0, -a], xi))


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


# ----------------------------------------------------------------------------------------------------------------
# bit-exact reference: the walk of SPEC 2.3/2.4 as plain scalar Python


def _scalar_step(m0, mu, k1, k2, u0, u1, h, x):
    """One step: SPEC 2.3 written as scalar Python (Wood's sampler as in ``sampling.vmf_sample_one``)."""
    mx = k1 * m0[0] + k2 * mu[0]
    my = k1 * m0[1] + k2 * mu[1]
    mz = k1 * m0[2] + k2 * mu[2]
    kap = math.sqrt(mx * mx + my * my + mz * mz)
    if kap > 0.0:
        mx, my, mz = mx / kap, my / kap, mz / kap
    else:
        mx, my, mz = m0
    u = 1.0 - u0
    if kap < 1e-12:
        w = 2.0 * u - 1.0
    elif kap < 30.0:
        w = -1.0 + math.log1p(u * math.expm1(2.0 * kap)) / kap
    else:
        uu = max(u, 1e-300)
        w = 1.0 + math.log(uu + (1.0 - uu) * math.exp(-2.0 * kap)) / kap
    w = min(1.0, max(-1.0, w))
    sq = math.sqrt(max(0.0, 1.0 - w * w))
    phi = 2.0 * math.pi * u1
    ax, ay, az = abs(mx), abs(my), abs(mz)
    if ax <= ay and ax <= az:
        tx, ty, tz = 1.0, 0.0, 0.0
    elif ay <= az:
        tx, ty, tz = 0.0, 1.0, 0.0
    else:
        tx, ty, tz = 0.0, 0.0, 1.0
    e1 = (my * tz - mz * ty, mz * tx - mx * tz, mx * ty - my * tx)
    n = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1 = (e1[0] / n, e1[1] / n, e1[2] / n)
    e2 = (my * e1[2] - mz * e1[1], mz * e1[0] - mx * e1[2], mx * e1[1] - my * e1[0])
    c = sq * math.cos(phi)
    d = sq * math.sin(phi)
    v = [w * mm + c * a + d * b for mm, a, b in zip((mx, my, mz), e1, e2)]
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    v = [a / n for a in v]
    return v, [xx + h * a for xx, a in zip(x, v)]


def _scalar_rotation(x, mu, t):
    """SPEC 2.4 (Rodrigues about the first ball), in place on lists of 3-lists."""
    c = [x[-1][k] - x[0][k] for k in range(3)]
    n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    if n == 0.0:
        return
    c = [a / n for a in c]
    v = (c[1] * t[2] - c[2] * t[1], c[2] * t[0] - c[0] * t[2], c[0] * t[1] - c[1] * t[0])
    s = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    cs = c[0] * t[0] + c[1] * t[1] + c[2] * t[2]
    if s < 1e-15:
        if cs > 0.0:
            return
        tx, ty, tz = t
        if abs(tx) <= abs(ty) and abs(tx) <= abs(tz):
            p = (0.0, -tz, ty)
        elif abs(ty) <= abs(tz):
            p = (tz, 0.0, -tx)
        else:
            p = (-ty, tx, 0.0)
        pn = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        kx, ky, kz = p[0] / pn, p[1] / pn, p[2] / pn
        s, cs = 0.0, -1.0
    else:
        kx, ky, kz = v[0] / s, v[1] / s, v[2] / s
    o = 1.0 - cs
    R = ((1.0 + o * (kx * kx - 1.0), -s * kz + o * kx * ky, s * ky + o * kx * kz),
         (s * kz + o * kx * ky, 1.0 + o * (ky * ky - 1.0), -s * kx + o * ky * kz),
         (-s * ky + o * kx * kz, s * kx + o * ky * kz, 1.0 + o * (kz * kz - 1.0)))
    ox, oy, oz = x[0]
    for i in range(len(x)):
        p = (x[i][0] - ox, x[i][1] - oy, x[i][2] - oz)
        x[i] = [(ox, oy, oz)[k] + R[k][0] * p[0] + R[k][1] * p[1] + R[k][2] * p[2] for k in range(3)]
        q = mu[i]
        mu[i] = [R[k][0] * q[0] + R[k][1] * q[1] + R[k][2] * q[2] for k in range(3)]


def _scalar_geometry(x):
    k = len(x)
    d = [0.0] * k
    a = [math.pi] * k
    for i in range(k - 1):
        e = [x[i + 1][j] - x[i][j] for j in range(3)]
        d[i] = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    for i in range(1, k - 1):
        p = [x[i - 1][j] - x[i][j] for j in range(3)]
        q = [x[i + 1][j] - x[i][j] for j in range(3)]
        c = (p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0])
        a[i] = math.atan2(math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]),
                          p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
    return d, a


def scalar_walk(cfg: Config, r: np.ndarray, offsets: np.ndarray):
    """x, mu, d_orig, a_orig of the walk from the engine's streams, ball by ball in plain Python."""
    rngs = streams(cfg.seed)
    nf = len(offsets) - 1
    n = int(offsets[-1])
    mu0 = beta_orientations(rngs[STREAM_ORIENT], nf, cfg.orientation.beta, cfg.axis)
    x0 = rngs[STREAM_START].random((nf, 3)) * np.asarray(cfg.window.size)
    u = rngs[STREAM_WALK].random((n, 2)).tolist()
    k1, k2 = float(cfg.bending.kappa1), float(cfg.bending.kappa2)
    out = [np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n)]
    rr = r.tolist()
    for f in range(nf):
        a, b = int(offsets[f]), int(offsets[f + 1])
        m0 = tuple(mu0[f].tolist())
        xs, mus = [x0[f].tolist()], [list(m0)]
        for i in range(a, b - 1):
            v, xn = _scalar_step(m0, mus[-1], k1, k2, u[i][0], u[i][1], 0.5 * rr[i + 1], xs[-1])
            mus.append(v)
            xs.append(xn)
        if b - a >= 2:
            _scalar_rotation(xs, mus, m0)
        d, ang = _scalar_geometry(xs)
        out[0][a:b], out[1][a:b], out[2][a:b], out[3][a:b] = xs, mus, d, ang
    return out


@pytest.mark.parametrize("over", [
    {},  # fixed radius, 12 fibers: one full group of 8 lanes and a partial one
    {"bending__kappa1": 10.0, "bending__kappa2": 100.0},  # the paper's values: kappa >= 30 branch
    {"bending__kappa1": 0.0, "bending__kappa2": 0.0},  # kappa = 0: uniform steps
    {"bending__kappa1": 1.0, "bending__kappa2": 4.0},  # kappa < 30 branch
    {"bending__kappa1": 1e6, "bending__kappa2": 1e6, "orientation__beta": 10.0},
    {"bending__kappa1": 0.0, "bending__kappa2": 1e6, "orientation__axis": [1.0, 2.0, -0.5]},
    {"fibers__radius_mode": "per_fiber", "fibers__radius": {"dist": "uniform", "low": 0.8, "high": 2.5},
     "fibers__length": {"dist": "gamma", "mean": 15.0, "sd": 9.0}, "fibers__count": 29},  # lanes of unequal length
    {"fibers__radius_mode": "per_point", "fibers__radius": {"dist": "lognormal", "mean": 1.5, "sd": 0.3},
     "fibers__count": 17, "orientation__beta": 0.1},
    {"fibers__length": 0.2, "fibers__count": 9},  # one-ball chains
])
def test_walk_has_the_bits_of_the_scalar_walk(over):
    cfg = small_cfg(**over)
    s = random_walk(cfg)
    x, mu, d, a = scalar_walk(cfg, s.r, s.offsets)
    assert s.x.tobytes() == x.tobytes()
    assert s.mu.tobytes() == mu.tobytes()
    assert s.d_orig.tobytes() == d.tobytes()
    assert s.a_orig.tobytes() == a.tobytes()


def test_parallel_and_serial_walks_same_bits(monkeypatch):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread on this machine")
    cfg = small_cfg(fibers__count=300, fibers__length={"dist": "uniform", "low": 5.0, "high": 40.0},
                    fibers__radius_mode="per_fiber", fibers__radius={"dist": "uniform", "low": 1.0, "high": 1.6},
                    window__size=[90.0, 80.0, 100.0])
    runs = []
    for limit, threads in ((10**12, 1), (0, 1), (0, 2)):
        monkeypatch.setattr(tuning, "WALK_PARALLEL_MIN_BALLS", limit)
        numba.set_num_threads(threads)
        runs.append(random_walk(cfg))
    for s in runs[1:]:
        for u, v in zip(_arrays(runs[0]), _arrays(s)):
            assert u.tobytes() == v.tobytes()
