"""Estimators of SPEC 4 (engine/estimators.py) on systems with known answers."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from engine.config import Config
from engine.estimators import (
    analytic_volume_fraction,
    aspect_ratio,
    beta_mle,
    chords,
    estimate,
    fiber_lengths,
    kappa_hats,
    mean_length,
    mean_radius,
    orientation_tensor,
    overlap_pairs,
    overlap_stats,
    segment_orientation_tensor,
    voxel_volume_fraction,
)
from engine.sampling import beta_orientations
from engine.system import FiberSystem


def build(chains, radii, box):
    """FiberSystem from a list of (k_i, 3) centre arrays and per-chain radius (number or array)."""
    x = np.vstack(chains)
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in chains])])
    r = np.concatenate([np.full(len(c), rr) if np.isscalar(rr) else np.asarray(rr) for c, rr in zip(chains, radii)])
    n, nf = len(x), len(chains)
    mu0 = np.tile([0.0, 0.0, 1.0], (nf, 1))
    return FiberSystem(x=x, r=r, mu=np.tile([0.0, 0.0, 1.0], (n, 1)), offsets=offsets,
                       box=np.asarray(box, dtype=np.float64), mu0=mu0, d_orig=np.zeros(n), a_orig=np.full(n, math.pi))


def straight(x0, direction, k, step):
    d = np.asarray(direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    return np.asarray(x0, dtype=np.float64) + step * np.arange(k + 1)[:, None] * d


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def test_straight_fibers():
    rng = np.random.default_rng(1)
    r, k = 2.0, 12
    chains = [straight(rng.uniform(0, 50, 3), rng.standard_normal(3), k, r / 2) for _ in range(10)]
    s = build(chains, [r] * 10, (50.0, 50.0, 50.0))
    k1, k2 = kappa_hats(s)
    assert k1 > 1e12 and k2 > 1e12  # inf, or very large from rounding
    np.testing.assert_allclose(fiber_lengths(s), k * r / 2, rtol=1e-12)
    assert mean_length(s) == pytest.approx(k * r / 2, rel=1e-12)
    assert mean_radius(s) == r
    assert aspect_ratio(s) == pytest.approx((2 * r + k * r / 2) / (2 * r), rel=1e-12)


def test_kappa_hats_closed_form_for_a_zigzag():
    # one fiber whose segments alternate between two directions at +-t from the chord
    t = 0.2
    a = np.array([math.sin(t), 0.0, math.cos(t)])
    b = np.array([-math.sin(t), 0.0, math.cos(t)])
    segs = [a, b] * 5
    x = np.vstack([np.zeros(3), np.cumsum(segs, axis=0)])
    s = build([x], [0.5], (100.0, 100.0, 100.0))
    # chord along z; |mu - mubar|^2 = 2 - 2 cos t; |mu_i - mu_i+1|^2 = 4 sin^2 t
    k1, k2 = kappa_hats(s)
    assert k1 == pytest.approx(1.0 / (2 - 2 * math.cos(t)), rel=1e-10)
    assert k2 == pytest.approx(2.0 / (4 * math.sin(t) ** 2), rel=1e-10)


def test_lengths_use_unwrapped_centres():
    # a chain crossing the boundary many times: length is still the polyline length
    x = straight([9.0, 9.0, 9.0], [1.0, 0.3, 0.0], 80, 0.5)
    s = build([x], [1.0], (10.0, 10.0, 10.0))
    assert fiber_lengths(s)[0] == pytest.approx(40.0, rel=1e-12)
    np.testing.assert_allclose(chords(s)[0], unit([1.0, 0.3, 0.0]), atol=1e-12)


@pytest.mark.parametrize("beta", [0.1, 1.0, 10.0])
def test_beta_mle_recovers_beta(beta):
    d = beta_orientations(np.random.default_rng(77), 5000, beta)
    assert beta_mle(d) == pytest.approx(beta, rel=0.05)
    # axial: flipping any subset of directions changes nothing
    flip = np.where(np.random.default_rng(1).random(5000) < 0.5, -1.0, 1.0)
    assert beta_mle(d * flip[:, None]) == pytest.approx(beta_mle(d), rel=1e-6)


def test_beta_mle_other_axis_and_likelihood_maximum():
    axis = unit([1.0, -1.0, 0.5])
    d = beta_orientations(np.random.default_rng(5), 5000, 0.3, tuple(axis))
    b = beta_mle(d, tuple(axis))
    assert b == pytest.approx(0.3, rel=0.05)
    # b maximises the likelihood of SPEC 4 (checked on a grid, independent of the optimiser)
    u2 = (d @ axis) ** 2

    def ll(beta):
        return len(u2) * math.log(beta) - 1.5 * np.sum(np.log1p((beta * beta - 1) * u2))

    grid = np.exp(np.linspace(math.log(b) - 0.2, math.log(b) + 0.2, 41))
    assert ll(b) >= max(ll(g) for g in grid) - 1e-6


def test_voxel_volume_fraction_single_ball():
    box = (20.0, 20.0, 20.0)
    r = 5.0
    s = build([np.array([[3.0, 17.5, 10.0]])], [r], box)  # crosses two faces
    ref = 4.0 / 3.0 * math.pi * r**3 / 8000.0
    assert voxel_volume_fraction(s, voxel_size=0.25) == pytest.approx(ref, rel=0.01)
    assert voxel_volume_fraction(s) == pytest.approx(ref, rel=0.03)  # default voxel r/5
    # the analytic fraction of a one-ball fiber is the ball volume
    assert analytic_volume_fraction(s) == pytest.approx(ref, rel=1e-12)


def test_voxel_volume_fraction_union_of_two_overlapping_balls():
    r, dd = 4.0, 4.0
    box = (24.0, 24.0, 24.0)
    s = build([np.array([[10.0, 12.0, 12.0]]), np.array([[14.0, 12.0, 12.0]])], [r, r], box)
    lens = math.pi * (4 * r + dd) * (2 * r - dd) ** 2 / 12  # volume of the lens of two equal balls
    ref = (2 * 4 / 3 * math.pi * r**3 - lens) / 24.0**3
    assert voxel_volume_fraction(s, voxel_size=0.2) == pytest.approx(ref, rel=0.01)


def test_orientation_tensor_known_directions():
    z = np.tile([0.0, 0.0, 1.0], (10, 1))
    np.testing.assert_allclose(orientation_tensor(z), np.diag([0.0, 0.0, 1.0]), atol=1e-15)
    np.testing.assert_allclose(orientation_tensor(-z), np.diag([0.0, 0.0, 1.0]), atol=1e-15)
    iso = beta_orientations(np.random.default_rng(3), 40000, 1.0)
    A = orientation_tensor(iso)
    np.testing.assert_allclose(A, np.eye(3) / 3, atol=0.01)
    assert np.trace(A) == pytest.approx(1.0, abs=1e-12)
    # half x, half y
    d = np.vstack([np.tile([1.0, 0, 0], (3, 1)), np.tile([0, -1.0, 0], (3, 1))])
    np.testing.assert_allclose(orientation_tensor(d), np.diag([0.5, 0.5, 0.0]), atol=1e-15)
    # weights
    np.testing.assert_allclose(orientation_tensor(d, np.array([1, 1, 1, 0, 0, 0.0])), np.diag([1.0, 0, 0]), atol=1e-15)


def test_segment_orientation_tensor_length_weighted():
    # an L-shaped chain: 3 x-segments of length 1 and 1 z-segment of length 1, plus a separate z fiber
    a = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [3, 0, 1.0]])
    b = straight([5.0, 5.0, 5.0], [0, 0, 1.0], 2, 2.0)  # 2 segments of length 2
    s = build([a, b], [0.5, 0.5], (50.0, 50.0, 50.0))
    # total length 8: x has 3, z has 5
    np.testing.assert_allclose(segment_orientation_tensor(s), np.diag([3 / 8, 0, 5 / 8]), atol=1e-14)
    est = estimate(s, full=True)
    ch = np.array([unit([3, 0, 1.0]), [0, 0, 1.0]])
    np.testing.assert_allclose(est["orientation_tensor"], orientation_tensor(ch), atol=1e-14)


def brute_overlaps(s, softshell, related_path):
    out = []
    for i, j in itertools.combinations(range(s.n_balls), 2):
        if s.fiber_id[i] == s.fiber_id[j] and abs(i - j) <= related_path:
            continue
        d = s.x[i] - s.x[j]
        d -= s.box * np.round(d / s.box)
        ov = softshell * (s.r[i] + s.r[j]) - math.sqrt(d @ d)
        if ov > 0:
            out.append(((i, j), ov))
    return out


@pytest.mark.parametrize("softshell, related_path", [(1.0, 5), (0.8, 2), (1.2, 0)])
def test_overlap_stats_vs_brute_force(softshell, related_path):
    rng = np.random.default_rng(11)
    box = (15.0, 12.0, 18.0)
    chains = []
    for _ in range(12):
        st = rng.standard_normal((7, 3))
        st = 0.6 * st / np.linalg.norm(st, axis=1, keepdims=True)
        chains.append(rng.uniform(-15, 30, 3) + np.vstack([np.zeros(3), np.cumsum(st, axis=0)]))
    radii = [rng.uniform(0.7, 1.2, size=8) for _ in range(12)]
    s = build(chains, radii, box)
    ref = brute_overlaps(s, softshell, related_path)
    assert len(ref) > 5
    mo, cnt = overlap_stats(s, softshell, related_path)
    assert cnt == len(ref)
    assert mo == pytest.approx(max(o for _, o in ref), rel=1e-12)
    pairs, ovs = overlap_pairs(s, softshell, related_path)
    got = {tuple(p): o for p, o in zip(pairs.tolist(), ovs.tolist())}
    assert set(got) == {p for p, _ in ref}
    for p, o in ref:
        assert got[p] == pytest.approx(o, rel=1e-12)


def test_aspect_ratio_formula_mixed_radii():
    a = straight([0, 0, 0], [1, 0, 0], 10, 1.0)  # l = 10, r = 2: (4 + 10) / 4
    b = straight([0, 20, 0], [0, 1, 0], 6, 0.5)  # l = 3, r = 1: (2 + 3) / 2
    s = build([a, b], [2.0, 1.0], (60.0, 60.0, 60.0))
    assert aspect_ratio(s) == pytest.approx(0.5 * (14 / 4 + 5 / 2), rel=1e-12)
    v = math.pi * 4 * 10 + 4 / 3 * math.pi * 8 + math.pi * 1 * 3 + 4 / 3 * math.pi
    assert analytic_volume_fraction(s) == pytest.approx(v / 60.0**3, rel=1e-12)


def test_estimate_keys_and_empty_system():
    s = build([straight([1, 1, 1], [0, 0, 1], 4, 0.5)], [1.0], (10.0, 10.0, 10.0))
    est = estimate(s, full=True)
    for k in ("volume_fraction", "length", "radius", "kappa1", "kappa2", "beta", "volume_fraction_analytic",
              "aspect_ratio", "max_overlap", "overlap_pairs", "orientation_tensor", "segment_orientation_tensor"):
        assert k in est
    empty = FiberSystem(x=np.zeros((0, 3)), r=np.zeros(0), mu=np.zeros((0, 3)), offsets=np.zeros(1, dtype=np.int64),
                        box=np.full(3, 10.0), mu0=np.zeros((0, 3)), d_orig=np.zeros(0), a_orig=np.zeros(0))
    e = estimate(empty, full=True)
    assert e["volume_fraction"] == 0.0 and e["volume_fraction_analytic"] == 0.0
    assert e["max_overlap"] == 0.0 and e["overlap_pairs"] == 0


# ----------------------------------------------------------------------------------------------------------------
# the fast paths give the bits of the plain NumPy / SciPy formulas of SPEC 4


def reference_geometry(s):
    """NumPy formulas: cumulative polyline lengths, unit chords, kappa sums over unit segment vectors."""
    seg_len = np.linalg.norm(np.diff(s.x, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    lengths = cum[s.offsets[1:] - 1] - cum[s.offsets[:-1]]
    c = s.x[s.offsets[1:] - 1] - s.x[s.offsets[:-1]]
    n = np.linalg.norm(c, axis=1, keepdims=True)
    ch = np.where(n > 0, c / np.maximum(n, 1e-300), 0.0)
    d = np.diff(s.x, axis=0)
    keep = np.ones(len(d), dtype=bool)
    keep[s.offsets[1:-1] - 1] = False
    d = d[keep]
    seg = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    nseg = np.diff(s.offsets) - 1
    fid = np.repeat(np.arange(s.n_fibers), nseg)
    s1 = np.bincount(fid, weights=((seg - ch[fid]) ** 2).sum(axis=1), minlength=s.n_fibers)
    same = fid[1:] == fid[:-1]
    s2 = np.bincount(fid[1:][same], weights=((seg[1:] - seg[:-1]) ** 2).sum(axis=1)[same], minlength=s.n_fibers)
    ok1, ok2 = nseg >= 1, nseg >= 2
    var1 = np.mean(s1[ok1] / nseg[ok1]) if ok1.any() else math.nan
    var2 = np.mean(s2[ok2] / (nseg[ok2] - 1)) if ok2.any() else math.nan
    k1 = math.inf if var1 == 0 else 1.0 / var1
    k2 = math.inf if var2 == 0 else 2.0 / var2
    return lengths, ch, k1, k2


def reference_beta(directions, axis=(0.0, 0.0, 1.0)):
    from scipy.optimize import minimize_scalar

    d = np.asarray(directions, dtype=np.float64)
    n = np.linalg.norm(d, axis=1)
    d = d[n > 0] / n[n > 0, None]
    u2 = np.clip((d @ np.asarray(axis) / np.linalg.norm(axis)) ** 2, 0.0, 1.0)

    def neg(t):
        return -(len(u2) * t - 1.5 * float(np.sum(np.log1p((math.exp(2.0 * t) - 1.0) * u2))))

    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        res = minimize_scalar(neg, bounds=(-12.0, 12.0), method="bounded", options={"xatol": 1e-10})
        if abs(res.x) > 11.5:  # at the edge: the wider search over log beta in [-30, 30]
            res = minimize_scalar(neg, bounds=(-30.0, 30.0), method="bounded", options={"xatol": 1e-10})
    return float(math.exp(res.x))


def random_fibers(rng, n_fibers, kmax, box, spread=3.0):
    """Random chains (some of one ball, some with repeated centres), unwrapped up to ``spread`` windows away."""
    box = np.asarray(box, dtype=np.float64)
    chains, radii = [], []
    for f in range(n_fibers):
        k = int(rng.integers(1, kmax + 1))
        steps = rng.standard_normal((k - 1, 3))
        steps *= rng.uniform(0.2, 1.0) / np.maximum(np.linalg.norm(steps, axis=1, keepdims=True), 1e-12)
        if f % 5 == 0 and k > 2:
            steps[rng.integers(0, k - 1)] = 0.0  # two balls at the same place
        x0 = rng.uniform(-spread, spread + 1.0, 3) * box
        chains.append(x0 + np.vstack([np.zeros(3), np.cumsum(steps, axis=0)]))
        radii.append(rng.uniform(0.3, 1.0, size=k))
    return build(chains, radii, box)


def test_fiber_geometry_equals_numpy_formulas():
    rng = np.random.default_rng(12)
    for n_fibers, kmax in ((1, 1), (1, 2), (7, 3), (40, 25), (300, 60)):
        s = random_fibers(rng, n_fibers, kmax, (9.0, 13.0, 7.5))
        lengths, ch, k1, k2 = reference_geometry(s)
        np.testing.assert_array_equal(fiber_lengths(s), lengths)
        np.testing.assert_array_equal(chords(s), ch)
        got = kappa_hats(s)
        assert (got[0] == k1 or (math.isnan(got[0]) and math.isnan(k1))) and (
            got[1] == k2 or (math.isnan(got[1]) and math.isnan(k2)))


def accurate_neg_loglik(t, d, axis):
    """-(m t - 3/2 sum log(sin^2 + e^2t cos^2)): SPEC 4's likelihood with the sine from the cross product."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    u2 = (d @ a) ** 2
    w2 = np.sum(np.cross(d, a) ** 2, axis=1)
    return -(len(u2) * t - 1.5 * float(np.sum(np.log(w2 + math.exp(2.0 * t) * u2))))


@pytest.mark.parametrize("seed", range(4))
def test_beta_mle_agrees_with_scipys_bounded_brent(seed):
    """An independent optimiser (SciPy's bounded Brent search on the likelihood itself, ``xatol`` 1e-10) finds
    the same maximum for beta in [e^-5, e^5]: to 1e-5, since its ``log1p((beta^2 - 1) u^2)`` loses digits for
    chords near the axis (1 - u^2 by subtraction); the next test holds the maximum to 1e-10."""
    rng = np.random.default_rng(seed)
    for n in (1, 2, 3, 10, 100, 2000):
        beta = float(np.exp(rng.uniform(-5.0, 5.0)))
        axis = tuple(unit(rng.standard_normal(3)))
        d = beta_orientations(rng, n, beta, axis)
        assert beta_mle(d, axis) == pytest.approx(reference_beta(d, axis), rel=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_beta_mle_is_the_maximum_over_the_whole_config_range(seed):
    """beta from 1e-6 to 1e6: no step either way raises the likelihood (evaluated with the sine from the cross
    product, so it keeps its digits next to the axis, where the SciPy reference loses them)."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(40):
        n = int(rng.integers(1, 3000))
        beta = float(np.exp(rng.uniform(math.log(1e-6), math.log(1e6))))
        axis = tuple(unit(rng.standard_normal(3)))
        d = beta_orientations(rng, n, beta, axis)
        t = math.log(beta_mle(d, axis))
        f0 = accurate_neg_loglik(t, d, axis)
        for h in (-1e-3, -1e-6, 1e-6, 1e-3):
            assert accurate_neg_loglik(t + h, d, axis) >= f0 - 1e-10 * abs(f0)


@pytest.mark.parametrize("cos2", [0.01, 0.2, 1.0 / 3.0, 0.5, 0.9])
def test_beta_mle_closed_form_for_one_polar_angle(cos2):
    """Directions on one cone about the axis: the score ``m - 3 sum f`` vanishes at f = 1/3, so
    beta_hat = sqrt((1 - u^2) / (2 u^2)) (1/sqrt(2) at 45 degrees, 1 at the magic angle's u^2 = 1/3)."""
    phi = np.random.default_rng(4).uniform(0.0, 2.0 * math.pi, 50)
    s = math.sqrt(1.0 - cos2)
    d = np.column_stack([s * np.cos(phi), s * np.sin(phi), np.full(50, math.sqrt(cos2))])
    assert beta_mle(d) == pytest.approx(math.sqrt((1.0 - cos2) / (2.0 * cos2)), rel=1e-12)


def test_beta_mle_degenerate_directions():
    import warnings

    from engine.estimators import BETA_LOG_BOUND

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no warning for the user from degenerate chords
        assert beta_mle(np.tile([0.0, 0.0, 1.0], (5, 1))) == math.exp(-BETA_LOG_BOUND)  # all on the axis
        assert beta_mle(np.tile([1.0, 0.0, 0.0], (5, 1))) == math.exp(BETA_LOG_BOUND)  # all perpendicular
        assert beta_mle(np.array([[1.0, 1.0, 0.0]])) == math.exp(BETA_LOG_BOUND)
    assert math.isnan(beta_mle(np.zeros((3, 3))))


def test_estimate_equals_numpy_formulas():
    rng = np.random.default_rng(13)
    s = random_fibers(rng, 60, 30, (12.0, 10.0, 11.0))
    axis = (0.3, -0.2, 1.0)
    est = estimate(s, axis, 0.25, full=True)
    lengths, ch, k1, k2 = reference_geometry(s)
    r = np.add.reduceat(s.r, s.offsets[:-1]) / np.diff(s.offsets)
    assert est["length"] == float(lengths.mean())
    assert est["radius"] == float(s.r.mean())
    assert (est["kappa1"], est["kappa2"]) == (k1, k2)
    assert est["beta"] == beta_mle(ch, axis)
    assert est["beta"] == pytest.approx(reference_beta(ch, axis), rel=1e-7)
    # radii vary along these chains: each fiber is a tube of varying radius (trapezoids of pi r^2, end caps)
    v = []
    for f in range(s.n_fibers):
        xf, rf = s.x[s.offsets[f]:s.offsets[f + 1]], s.r[s.offsets[f]:s.offsets[f + 1]]
        d = np.linalg.norm(np.diff(xf, axis=0), axis=1)
        side = np.sum(0.5 * (rf[:-1] ** 2 + rf[1:] ** 2) * d)
        v.append(math.pi * side + 2.0 / 3.0 * math.pi * (rf[0] ** 3 + rf[-1] ** 3))
    assert est["volume_fraction_analytic"] == pytest.approx(sum(v) / np.prod(s.box), rel=1e-12)
    assert est["aspect_ratio"] == float(np.mean((2.0 * r + lengths) / (2.0 * r)))
    assert est["volume_fraction"] == voxel_volume_fraction(s, 0.25)
    _, ov = overlap_pairs(s)
    assert (est["max_overlap"], est["overlap_pairs"]) == (float(ov.max()), int(ov.size))
    assert est["orientation_tensor"] == orientation_tensor(ch[np.linalg.norm(ch, axis=1) > 0]).tolist()


@pytest.mark.parametrize("softshell, related_path", [(1.0, 5), (0.8, 2), (1.2, 0), (1.0, -1)])
def test_overlap_stats_equal_overlap_pairs_any_threads(softshell, related_path):
    import numba

    rng = np.random.default_rng(14)
    s = random_fibers(rng, 200, 20, (14.0, 16.0, 15.0))
    _, ov = overlap_pairs(s, softshell, related_path)
    assert ov.size > 50
    old = numba.get_num_threads()
    try:
        for n_threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(n_threads)
            assert overlap_stats(s, softshell, related_path) == (float(ov.max()), int(ov.size))
    finally:
        numba.set_num_threads(old)


@pytest.mark.parametrize("beta", [1e-6, 1e-5, 2e5, 1e6])
def test_beta_mle_reaches_the_ends_of_the_config_range(beta):
    """The config allows beta in (0, 1e6]; the search used to stop at exp(+-12) (6.1e-6 .. 1.63e5), so these
    came back capped. 4000 directions: the MLE's relative sd is about sqrt(2 / n) ~ 2 %."""
    from engine.sampling import beta_orientations

    d = beta_orientations(np.random.default_rng(11), 4000, beta, (0.0, 0.0, 1.0))
    assert abs(math.log(beta_mle(d, (0.0, 0.0, 1.0)) / beta)) < 0.1


def test_requested_volume_fraction_is_the_expected_fiber_volume():
    """With spread radii, count x E[pi r^2 l + 4/3 pi r^3] / |W| (not the volume of the mean fiber, which was
    0.452 against 0.591 drawn for the case that found it): it agrees with the drawn fibers' analytic volume
    fraction within their sampling error, and for fixed sizes it is the spherocylinder formula exactly."""
    from engine.config import Config
    from engine.randomwalk import fiber_volume, random_walk
    from engine.report import requested

    fixed = Config({"window": {"size": 100.0}, "fibers": {"count": 100, "length": 50.0, "radius": 5.0}})
    assert requested(fixed)["volume_fraction"] == 100 * fiber_volume(50.0, 5.0) / 100.0**3
    cfg = Config({"seed": 3, "window": {"size": 200.0},
                  "fibers": {"count": 4000, "length": {"dist": "gamma", "mean": 30, "sd": 20},
                             "radius": {"dist": "lognormal", "mean": 1.5, "sd": 0.75}, "radius_mode": "per_fiber"}})
    want = requested(cfg)["volume_fraction"]
    got = analytic_volume_fraction(random_walk(cfg))
    assert abs(got / want - 1.0) < 0.06
    mean_fiber = 4000 * fiber_volume(30.0, 1.5) / 200.0**3
    assert want > 1.2 * mean_fiber


@pytest.mark.parametrize("corr", [0.5, 10.0, 1000.0])
@pytest.mark.parametrize("dist", ["gamma", "lognormal"])
def test_requested_volume_fraction_of_per_point_radii(dist, corr):
    """A ``per_point`` chain steps ``r_i / 2``, so its balls are fewer where they are large: its tube lies between
    ``pi l E[r^2]`` (radii correlated along the chain) and ``pi l E[r^3] / E[r]`` (uncorrelated; 1 + 2 cv^2 more
    for gamma radii, 10.6 % at cv 0.23). The requested figure of a fiber count agrees with the volume of 3000
    chains the walk draws on its own streams to their sampling error, and goes between the two bounds."""
    from engine import distributions
    from engine.config import Config
    from engine.randomwalk import random_walk
    from engine.report import requested

    spec = {"dist": dist, "mean": 1.3, "sd": 0.3}
    cfg = Config({"seed": 5, "window": {"size": 150.0},
                  "fibers": {"count": 3000, "length": 35.0, "radius": spec, "radius_mode": "per_point",
                             "radius_correlation": corr}})
    want = requested(cfg)["volume_fraction"]
    got = analytic_volume_fraction(random_walk(cfg))
    assert abs(got / want - 1.0) < 0.03  # two samples of 2000 and 3000 chains: 1.4 % sd where each has one radius
    r1, r2, r3 = (distributions.moment(spec, k) for k in (1, 2, 3))
    low, high = (3000 * (math.pi * v * 35.0 + 4 / 3 * math.pi * r3) / 150.0**3 for v in (r2, r3 / r1))
    assert 0.99 * low < want < 1.01 * high
    if corr == 1000.0:
        assert want < low + 0.5 * (high - low)
    if corr == 0.5:
        assert want > low + 0.5 * (high - low)


def test_fiber_volume_is_the_spherocylinder_for_one_radius_and_the_tube_for_varying_radii():
    """SPEC 2.2's spherocylinder for a fiber of one radius (the same bits as pi r^2 l + 4/3 pi r^3 of the mean
    radius), and for a straight chain whose radius grows linearly the frustum's closed form plus its end caps,
    to the trapezoid rule's error pi h (r1 - r2)^2 / 6 / n^2."""
    from engine.estimators import fiber_volumes
    from engine.system import FiberSystem

    def chain(r, step):
        n = len(r)
        x = np.zeros((n, 3))
        x[:, 2] = np.arange(n) * step
        mu = np.tile([0.0, 0.0, 1.0], (n, 1))
        return FiberSystem(x=x, r=np.asarray(r, dtype=np.float64), mu=mu, offsets=np.array([0, n]),
                           box=np.array([1e3, 1e3, 1e3]), mu0=mu[:1], d_orig=np.zeros(n), a_orig=np.full(n, math.pi))

    s = chain(np.full(41, 1.7), 0.85)
    r = np.add.reduceat(s.r, s.offsets[:-1]) / np.diff(s.offsets)
    length = 40 * 0.85
    assert fiber_volumes(s)[0] == (math.pi * r * r * length + 4.0 / 3.0 * math.pi * r**3)[0]
    r1, r2, h = 1.0, 3.0, 20.0
    for n in (10, 100, 1000):
        s = chain(np.linspace(r1, r2, n + 1), h / n)
        exact = math.pi * h / 3.0 * (r1 * r1 + r1 * r2 + r2 * r2) + 2.0 / 3.0 * math.pi * (r1**3 + r2**3)
        assert abs(fiber_volumes(s)[0] - exact) <= math.pi * h * (r2 - r1) ** 2 / 6.0 / n**2 * (1 + 1e-9)


@pytest.mark.parametrize("mode, radius", [("fixed", 1.5), ("per_fiber", {"dist": "lognormal", "mean": 1.5, "sd": 0.4}),
                                          ("per_point", {"dist": "lognormal", "mean": 1.5, "sd": 0.4})])
def test_the_walk_holds_the_requested_volume_fraction_in_every_radius_mode(mode, radius):
    """fibers.volume_fraction counts the fibers' own volumes in every radius mode: the walk's summed fiber
    volume is the request (to one fiber and the rounding of the chain lengths to whole steps), and the packed
    voxel image holds it within a point. (per_point used to count every fiber at the mean radius: 36.75 %
    for a request of 35 %, and 38.5 % measured after packing.)"""
    from engine.estimators import analytic_volume_fraction
    from engine.packer import Packer
    from engine.randomwalk import random_walk
    from engine.runner import Runner

    cfg = Config({"seed": 7, "window": {"size": [30.0, 36.0, 40.0]},
                  "fibers": {"volume_fraction": 0.3, "length": 20.0, "radius": radius, "radius_mode": mode},
                  "estimators": {"every": 0}})
    s = random_walk(cfg)
    vol = np.prod(s.box)
    from engine.estimators import fiber_volumes

    v = fiber_volumes(s)
    assert analytic_volume_fraction(s) == pytest.approx(0.3, rel=0.02, abs=v.max() / vol)
    pk = Packer(s, cfg)
    assert Runner(pk).run() == "converged"
    assert abs(voxel_volume_fraction(pk.system) - 0.3) <= 0.01


def test_requested_volume_fraction_of_long_per_point_fibers_is_bounded_and_scales():
    """Chains longer than the expectation draws (20,000 balls) are drawn that long and scaled by their length: for
    fibers 1500 correlation lengths long the requested figure agrees with the tube of the walk's own 30 chains
    (30,000 balls each), and ten times the length is ten times the figure."""
    from engine.config import Config
    from engine.randomwalk import random_walk
    from engine.report import requested

    spec = {"dist": "gamma", "mean": 1.3, "sd": 0.3}
    cfg = Config({"seed": 6, "window": {"size": 1000.0},
                  "fibers": {"count": 30, "length": 2e4, "radius": spec, "radius_mode": "per_point"}})
    want = requested(cfg)["volume_fraction"]
    got = analytic_volume_fraction(random_walk(cfg))
    assert abs(got / want - 1.0) < 0.01
    longer = requested(cfg.with_values({"fibers.length": 2e5}))["volume_fraction"]
    assert longer / want == pytest.approx(10.0, rel=0.01)
