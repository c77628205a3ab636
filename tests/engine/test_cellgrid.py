"""Neighbour search (engine/cellgrid.py) and a fiber meeting itself through the periodic boundary."""

from __future__ import annotations

import itertools
import math

import numba
import numpy as np
import pytest

from engine.cellgrid import CellGrid, brute_force_pairs, grid_dims, periodic_distance
from engine.config import Config
from engine.errors import ConfigError
from engine.packer import Packer
from engine.system import FiberSystem
from engine.verlet import RUN_GAP, VerletList

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: one numba thread


def my_pairs(x, box, cutoff):
    """Independent O(N^2) reference: minimum over the 27 images of every difference."""
    box = np.asarray(box, dtype=np.float64)
    n = len(x)
    d = x[:, None, :] - x[None, :, :]
    d = d - box * np.round(d / box)
    best = np.full((n, n), np.inf)
    for s in itertools.product((-1, 0, 1), repeat=3):
        e = d + np.array(s) * box
        best = np.minimum(best, np.sqrt((e * e).sum(axis=-1)))
    i, j = np.nonzero(np.triu(best < cutoff, k=1))
    return np.stack([i, j], axis=1).astype(np.int64)


def check(x, box, cutoff):
    got = CellGrid(x, np.asarray(box, dtype=np.float64), cutoff).pairs()
    ref = brute_force_pairs(x, np.asarray(box, dtype=np.float64), cutoff)
    assert got.dtype == np.int64 and got.shape[1] == 2
    assert got.tolist() == ref.tolist()  # exactly: same pairs, once each, sorted
    assert ref.tolist() == my_pairs(x, box, cutoff).tolist()
    return got


CASES = [
    # (box, cutoff, n): cells per axis = floor(box / cutoff)
    ((10.0, 10.0, 10.0), 1.0, 300),  # 10 cells
    ((2.0, 2.0, 2.0), 1.0, 60),  # exactly 2 cells on every axis
    ((3.0, 3.0, 3.0), 1.0, 80),  # exactly 3 cells
    ((2.0, 3.0, 7.5), 1.0, 120),  # 2, 3 and 7 cells, non-cubic
    ((5.0, 6.0, 11.0), 2.5, 40),  # 2 cells on x (side = cutoff) and on y (side > cutoff)
    ((2.2, 2.9, 2.0), 1.0, 70),  # 2 cells of side 1.1, 1.45 and 1.0
    ((13.0, 4.1, 6.0), 2.05, 90),  # radii near the limit (4.1 = 2 x cutoff)
]


@pytest.mark.parametrize("box, cutoff, n", CASES)
def test_pairs_equal_brute_force(box, cutoff, n):
    rng = np.random.default_rng(n)
    box_a = np.asarray(box)
    for trial in range(3):
        x = rng.random((n, 3)) * box_a
        got = check(x, box, cutoff)
        if trial == 0:
            assert len(got) > 0
    # the case really has the cell counts it claims (cells at least cutoff wide, at least 2 per axis)
    dims = grid_dims(box_a, cutoff)
    assert dims.tolist() == [max(2, int(math.floor(b / cutoff))) for b in box]
    assert np.all(box_a / dims >= cutoff)


@pytest.mark.parametrize("box, cutoff, n", CASES[:4])
def test_unwrapped_coordinates_far_outside(box, cutoff, n):
    rng = np.random.default_rng(7)
    box_a = np.asarray(box)
    x = rng.random((n, 3)) * box_a
    shifts = rng.integers(-1000, 1000, size=(n, 3)) * box_a  # exact multiples: same wrapped points
    xs = x + shifts
    got = CellGrid(xs, box_a, cutoff).pairs()
    assert got.tolist() == CellGrid(x, box_a, cutoff).pairs().tolist()
    assert got.tolist() == my_pairs(x, box, cutoff).tolist()
    # and a few points at non-integer offsets far away, against brute force on the same input
    x2 = x + rng.uniform(-50, 50, size=(n, 3)) * box_a
    check(x2, box, cutoff)


def test_points_exactly_on_faces():
    # binary fractions: all distances exact; a lattice of points on cell faces and window faces
    box = (8.0, 8.0, 4.0)  # cutoff 2: 4, 4, 2 cells
    g = np.array([0.0, 0.5, 2.0, 3.5, 4.0, 6.0, 7.5, 8.0, -2.0, 10.0])
    gz = np.array([0.0, 2.0, 4.0, 1.5, -4.0])
    x = np.array(list(itertools.product(g, g, gz)), dtype=np.float64)
    check(x, box, 2.0)
    check(x, box, 1.75)
    # exactly 2 cells
    x2 = np.array(list(itertools.product([0.0, 1.0, 2.0, 0.5, 1.5], repeat=3)), dtype=np.float64)
    check(x2, (2.0, 2.0, 2.0), 1.0)
    check(x2, (2.0, 2.0, 2.0), 0.75)


def test_pair_at_exact_cutoff_is_excluded():
    box = np.array([4.0, 4.0, 4.0])
    x = np.array([[0.5, 0.5, 0.5], [2.5, 0.5, 0.5], [3.75, 0.5, 0.5]])  # distances 2, 1.25 (wrapped: 0.75+0.5)
    assert CellGrid(x, box, 2.0).pairs().tolist() == [[0, 2], [1, 2]]



@pytest.mark.parametrize("parallel", [False, True])
def test_touching_balls_are_not_an_overlapping_pair(parallel):
    """A distance whose square is below (r_p + r_q)^2 by rounding only, with sqrt equal to r_p + r_q, is contact,
    not overlap: it is counted nowhere (the report once said "max overlap 0 (1 pairs)" after the end step)."""
    from engine.cellgrid import find_overlaps

    rp = 2.0924042183036358
    reach = rp + rp
    a, b = 2.5083568042893307, 3.3497414517354636
    d2 = a * a + b * b
    assert d2 < reach * reach and math.sqrt(d2) == reach  # the rounding case this test is about
    box = np.array([40.0, 40.0, 40.0])
    r = np.array([rp, rp])
    offsets = np.array([0, 1, 2])
    for q in ([a, b, 0.0], [a * (1 - 1e-9), b * (1 - 1e-9), 0.0]):
        x = np.array([[0.0, 0.0, 0.0], q])
        got = find_overlaps(x, r, box, offsets, pairs=True, parallel=parallel)
        want = reach - float(np.linalg.norm(x[1] - x[0]))  # the independent distance
        assert int(got.partners.sum()) == int(want > 0.0) == len(got.pairs)
        assert float(got.per_ball.max()) == max(want, 0.0)



def test_the_step_counts_touching_balls_as_find_overlaps_does():
    """The step's overlap count (history.csv's overlap_pairs) and find_overlaps agree on a touching pair."""
    rp = 2.0924042183036358
    a, b = 2.5083568042893307, 3.3497414517354636  # |d|^2 below (2 rp)^2 by rounding, sqrt equal to 2 rp
    h = 0.5 * rp
    for scale in (1.0, 1.0 - 1e-9):  # touching, then overlapping by about 4e-9
        x = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -h], [a * scale, b * scale, 0.0], [a * scale, b * scale, h]])
        z = np.array([0.0, 0.0, 1.0])
        s = FiberSystem(x=x, r=np.full(4, rp), mu=np.tile(z, (4, 1)), offsets=np.array([0, 2, 4]),
                        box=np.array([40.0, 40.0, 40.0]), mu0=np.array([-z, z]),
                        d_orig=np.array([h, 0.0, h, 0.0]), a_orig=np.full(4, math.pi))
        want = int(2 * rp - float(np.linalg.norm(x[2] - x[0])) > 0.0)
        from engine.cellgrid import find_overlaps

        assert int(find_overlaps(s.x, s.r, s.box, s.offsets).partners.sum()) == want
        rec = packer_for(s, 1).step(1)
        assert rec.overlap_pairs == want


def test_window_below_twice_cutoff_is_an_error():
    with pytest.raises(ConfigError) as e:
        grid_dims(np.array([10.0, 3.9, 10.0]), 2.0)
    assert e.value.key == "window.size"


def test_empty_and_single():
    box = np.array([5.0, 5.0, 5.0])
    assert CellGrid(np.zeros((0, 3)), box, 1.0).pairs().shape == (0, 2)
    assert CellGrid(np.zeros((1, 3)), box, 1.0).pairs().shape == (0, 2)
    # coincident points are a pair
    assert CellGrid(np.ones((2, 3)), box, 1.0).pairs().tolist() == [[0, 1]]


def test_periodic_distance_vs_27_images():
    rng = np.random.default_rng(3)
    for box in ([10.0, 10.0, 10.0], [3.0, 7.0, 1.5]):
        box = np.asarray(box)
        a = rng.uniform(-30, 30, size=(500, 3))
        b = rng.uniform(-30, 30, size=(500, 3))
        d = (a - b) - box * np.round((a - b) / box)
        ref = np.full(500, np.inf)
        for s in itertools.product((-1, 0, 1), repeat=3):
            e = d + np.array(s) * box
            ref = np.minimum(ref, np.sqrt((e * e).sum(axis=1)))
        np.testing.assert_allclose(periodic_distance(a, b, box), ref, rtol=1e-12, atol=1e-9)
        assert np.all(periodic_distance(a, b, box) <= 0.5 * np.linalg.norm(box) + 1e-12)
    # broadcasting: one point against many
    assert periodic_distance(np.zeros(3), np.array([[9.0, 0, 0], [0, 0, 5.0]]), np.full(3, 10.0)).tolist() == [1, 5]


# ----------------------------------------------------------------------------------------------------------------
# a fiber that meets itself through the boundary


def straight_fiber(box, r, n, direction, start):
    direction = np.asarray(direction, dtype=np.float64)
    direction /= np.linalg.norm(direction)
    x = np.asarray(start) + 0.5 * r * np.arange(n)[:, None] * direction
    d_orig = np.full(n, 0.5 * r)
    d_orig[-1] = 0.0
    return FiberSystem(x=x, r=np.full(n, r), mu=np.tile(direction, (n, 1)), offsets=np.array([0, n]),
                       box=np.asarray(box, dtype=np.float64), mu0=direction[None, :], d_orig=d_orig,
                       a_orig=np.full(n, math.pi))


def brute_repulsion(s: FiberSystem, related_path: int, softshell: float = 1.0):
    """Repulsion of SPEC 3.1 by an O(N^2) numpy scan (minimum image over unwrapped centres)."""
    n = s.n_balls
    d = s.x[:, None, :] - s.x[None, :, :]
    d -= s.box * np.round(d / s.box)
    dist = np.sqrt((d * d).sum(axis=-1))
    idx = np.arange(n)
    related = (s.fiber_id[:, None] == s.fiber_id[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    ov = np.maximum(0.0, softshell * (s.r[:, None] + s.r[None, :]) - dist)
    ov[related] = 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(ov > 0, 0.5 * ov / dist, 0.0)
    f = (w[:, :, None] * d).sum(axis=1)
    return f, ov


def packer_for(s: FiberSystem, related_path: int) -> Packer:
    cfg = Config({"seed": 1, "window": {"size": s.box.tolist()},
                  "fibers": {"count": 1, "length": 10.0, "radius": float(s.r.max())},
                  "packing": {"rho": 0.0, "related_path": related_path, "max_step": 100.0},
                  "estimators": {"every": 0, "voxel_size": 1.0}})
    return Packer(s, cfg)


def test_fiber_meets_itself_through_the_boundary():
    box = (20.0, 20.0, 20.0)
    # 61 balls, 0.5 apart: 30 long along x (box 20) with a tilt that shifts z by 0.6 per period
    s = straight_fiber(box, 1.0, 61, (20.0, 0.0, 0.6), (1.0, 10.0, 10.0))
    f_ref, ov = brute_repulsion(s, 5)
    touching = ov.max(axis=1) > 0
    near, far = np.nonzero(touching)[0].min(), np.nonzero(touching)[0].max()
    assert near < 10 and far > 50  # the near end meets the far end through the boundary
    assert 0 < touching.sum() < 61
    x_before = s.x.copy()
    pk = packer_for(s, 5)
    mo, cnt = pk.overlap_now()
    assert mo == pytest.approx(ov.max(), rel=1e-12)
    assert cnt == int(np.count_nonzero(np.triu(ov > 0)))
    pk.step(1)
    disp = pk.system.x - x_before
    moved = np.linalg.norm(disp, axis=1) > 0
    # exactly the balls with a non-related overlapping partner move, and they move by the repulsion
    assert moved.tolist() == touching.tolist()
    np.testing.assert_allclose(disp, f_ref, atol=1e-12)
    assert pk.history.repulsion[-1] == pytest.approx(np.linalg.norm(f_ref, axis=1).sum(), rel=1e-12)


def test_related_balls_never_repel():
    box = (20.0, 20.0, 20.0)
    s = straight_fiber(box, 1.0, 61, (20.0, 0.0, 0.6), (1.0, 10.0, 10.0))
    x_before = s.x.copy()
    pk = packer_for(s, 100)  # every ball of the fiber is related to every other
    assert pk.overlap_now() == (0.0, 0)
    pk.step(1)
    assert np.array_equal(pk.system.x, x_before)
    assert pk.history.repulsion[-1] == 0.0


def test_related_path_boundary():
    # balls 0.5 apart, radius 1: index distance 3 (1.5 apart) overlaps; related_path 2 lets them repel
    s = straight_fiber((20.0, 20.0, 20.0), 1.0, 12, (1.0, 0.0, 0.0), (5.0, 5.0, 5.0))
    f_ref, ov = brute_repulsion(s, 2)
    assert ov.max() == pytest.approx(0.5)
    x_before = s.x.copy()
    pk = packer_for(s, 2)
    pk.step(1)
    np.testing.assert_allclose(pk.system.x - x_before, f_ref, atol=1e-12)
    # end balls are pushed outward, along the fiber
    assert (pk.system.x - x_before)[0, 0] < 0 and (pk.system.x - x_before)[-1, 0] > 0


def test_repulsion_random_systems_vs_brute_force():
    rng = np.random.default_rng(12)
    cases = [((12.0, 12.0, 12.0), 12, 8), ((8.0, 13.0, 9.5), 15, 5), ((8.0, 8.0, 8.0), 6, 20),
             ((4.0, 5.0, 6.5), 6, 5), ((4.0, 4.0, 4.0), 4, 4)]  # tiny windows: 2 x cutoff and a little more
    for box, nf, k in cases:
        # random chains with unwrapped coordinates, radii between 0.8 and 1
        xs, offs, rs = [], [0], []
        for _ in range(nf):
            x0 = rng.uniform(-20, 20, size=3)
            steps = rng.standard_normal((k - 1, 3))
            steps = 0.45 * steps / np.linalg.norm(steps, axis=1, keepdims=True)
            xs.append(np.vstack([x0, x0 + np.cumsum(steps, axis=0)]))
            rs.append(rng.uniform(0.8, 1.0, size=k))
            offs.append(offs[-1] + k)
        x = np.vstack(xs)
        n = len(x)
        s = FiberSystem(x=x, r=np.concatenate(rs), mu=np.tile([0, 0, 1.0], (n, 1)), offsets=np.array(offs),
                        box=np.asarray(box), mu0=np.tile([0, 0, 1.0], (nf, 1)), d_orig=np.zeros(n),
                        a_orig=np.full(n, math.pi))
        f_ref, _ = brute_repulsion(s, 3)
        x_before = s.x.copy()
        pk = packer_for(s, 3)
        pk.step(1)
        np.testing.assert_allclose(pk.system.x - x_before, f_ref, atol=1e-11)


# ----------------------------------------------------------------------------------------------------------------
# the run-length Verlet list of the packer (VerletList) against brute force


def random_chains(rng, box, n_fibers, k, step=0.5, spread=20.0):
    """Random-walk chains of ``k`` balls ``step`` apart, started anywhere in [-spread, spread)^3 (unwrapped)."""
    xs = []
    for _ in range(n_fibers):
        st = rng.standard_normal((k - 1, 3))
        st = step * st / np.linalg.norm(st, axis=1, keepdims=True)
        x0 = rng.uniform(-spread, spread, size=3)
        xs.append(np.vstack([x0, x0 + np.cumsum(st, axis=0)]))
    offsets = np.arange(n_fibers + 1, dtype=np.int64) * k
    fiber_id = np.repeat(np.arange(n_fibers, dtype=np.int64), k)
    return np.vstack(xs), np.asarray(box, dtype=np.float64), offsets, fiber_id


def covered(vl, n):
    """Per ball: the covered partners in list order and their image shifts (as the force kernel decodes them)."""
    out = []
    for p in range(n):
        a = int(vl.rpos[p])
        qs, ks = [], []
        for r in range(a, a + int(vl.rcnt[p])):
            m = int(vl.run_m[r])
            k = [((m >> s) & 0xFF) - 128 for s in (8, 16, 24)]
            for q in range(int(vl.run_q[r]), int(vl.run_q[r]) + (m & 0xFF)):
                qs.append(q)
                ks.append(k)
        out.append((np.array(qs, dtype=np.int64), np.array(ks, dtype=np.int64).reshape(-1, 3)))
    return out


def brute_partners(x, box, offsets, fiber_id, related_path, rl):
    """Per ball: the non-related partners closer than ``rl`` (minimum image), ascending, with their image shift
    ``k`` (``(x_p - x_q) - k box`` is the minimum-image difference)."""
    n = len(x)
    idx = np.arange(n)
    out = []
    for p in range(n):
        d = x[p] - x
        k = np.round(d / box)
        e = d - k * box
        near = (e * e).sum(axis=1) < rl * rl
        related = (fiber_id == fiber_id[p]) & (np.abs(idx - p) <= related_path)
        q = np.nonzero(near & ~related)[0]
        out.append((q, k[q].astype(np.int64)))
    return out


def check_list(x, box, offsets, fiber_id, related_path, rl, parallel, max_extra=0.1):
    """Build a list and assert the invariants against brute force; returns the list and the covered (p, q)
    pairs and image shifts k."""
    vl = VerletList()
    vl.build(x, box, offsets, fiber_id, related_path, rl, parallel)
    n = len(x)
    got = covered(vl, n)
    want = brute_partners(x, box, offsets, fiber_id, related_path, rl)
    extra = total = 0
    for p in range(n):
        q, k = got[p]
        wq, wk = want[p]
        total += len(q)
        # runs sorted and disjoint: the partners strictly ascending, never p itself or a related ball
        assert np.all(np.diff(q) > 0)
        assert not np.any((fiber_id[q] == fiber_id[p]) & (np.abs(q - p) <= related_path))
        # every partner closer than rl is covered, with its minimum image
        pos = np.searchsorted(q, wq)
        assert np.all(pos < len(q)) and np.array_equal(q[np.minimum(pos, len(q) - 1)], wq)
        assert np.array_equal(k[pos], wk)
        # the others are only slightly farther than rl (the scan's rounding margin), or run padding: gaps of at
        # most RUN_GAP balls inside a run
        e = (x[p] - x[q]) - k * box
        dist = np.sqrt((e * e).sum(axis=1))
        real = dist < rl + 1e-5 * box.max()
        real[pos] = True
        i = 0
        while i < len(q):
            if real[i]:
                i += 1
                continue
            j = i
            while j + 1 < len(q) and not real[j + 1] and q[j + 1] == q[j] + 1:
                j += 1
            assert 0 < i and j + 1 < len(q) and real[i - 1] and real[j + 1]
            assert q[i] == q[i - 1] + 1 and q[j + 1] == q[j] + 1 and j - i + 1 <= RUN_GAP
            assert np.array_equal(k[i - 1], k[j + 1])
            i = j + 1
        assert np.all(dist < rl + 2.0)
        extra += len(q) - len(wq)
    if max_extra is not None:
        assert extra <= max_extra * max(total, 1)
    return vl, np.concatenate([np.stack([np.full(len(g[0]), p), g[0]], axis=1) for p, g in enumerate(got)]
                              + [np.zeros((0, 2), np.int64)]), np.concatenate([g[1] for g in got] + [np.zeros((0, 3),
                                                                                                           np.int64)])


LIST_CASES = [
    # (box, fibers, balls per fiber, related_path, rl): cells per axis = floor(box / rl)
    ((26.0, 26.0, 26.0), 60, 25, 5, 2.6),  # 10 cells
    ((9.0, 40.0, 30.0), 80, 20, 5, 2.6),  # 3, 15, 11 cells: non-cubic
    ((12.0, 12.0, 60.0), 50, 30, 3, 2.6),  # 4, 4, 23
    ((6.0, 6.0, 6.0), 10, 20, 5, 2.6),  # below 3 cells on every axis: one cell, nearest image per pair
    ((5.5, 30.0, 12.0), 40, 25, 12, 2.6),  # one cell on x only
    ((13.0, 5.3, 7.9), 30, 20, 0, 2.6),  # one cell on y, 3 on z; related_path 0
    ((20.0, 17.0, 23.0), 40, 40, 5, 3.1),
]


@pytest.mark.parametrize("box, nf, k, rp, rl", LIST_CASES)
def test_verlet_list_against_brute_force(box, nf, k, rp, rl):
    rng = np.random.default_rng(nf * k + rp)
    x, box, offsets, fiber_id = random_chains(rng, box, nf, k)
    _, pairs_ser, k_ser = check_list(x, box, offsets, fiber_id, rp, rl, False)
    _, pairs_par, k_par = check_list(x, box, offsets, fiber_id, rp, rl, True)
    assert np.array_equal(pairs_ser, pairs_par) and np.array_equal(k_ser, k_par)
    assert len(pairs_ser) > 0


def test_verlet_list_unwrapped_coordinates_far_outside():
    rng = np.random.default_rng(5)
    for box in ((20.0, 17.0, 23.0), (5.5, 30.0, 12.0)):
        x, box, offsets, fiber_id = random_chains(rng, box, 40, 25)
        check_list(x, box, offsets, fiber_id, 5, 2.6, False)
        # whole fibers moved by whole periods, and single balls by whole periods (then runs break at them); the
        # partners stay, with other image shifts (check_list compares with brute force on the moved centres)
        xf = x + np.repeat(rng.integers(-30, 30, size=(40, 3)), 25, axis=0) * box
        xb = x + rng.integers(-50, 50, size=x.shape) * box  # 50 periods: image shifts checked hit by hit
        for y in (xf, xb):
            for par in (False, True):
                check_list(y, box, offsets, fiber_id, 5, 2.6, par)
        # centres 128 or more periods apart cannot be encoded
        far = x.copy()
        far[0] += 200 * box  # ball 0 has partners on its own chain
        with pytest.raises(ValueError):
            VerletList().build(far, box, offsets, fiber_id, 0, 2.6, False)


def test_verlet_list_same_with_one_and_two_threads():
    rng = np.random.default_rng(9)
    x, box, offsets, fiber_id = random_chains(rng, (30.0, 26.0, 34.0), 400, 25, spread=40.0)  # 10000 balls
    outs = []
    for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
        numba.set_num_threads(threads)
        for par in (False, True):
            vl = VerletList()
            vl.build(x, box, offsets, fiber_id, 5, 2.6, par)
            outs.append(covered(vl, len(x)))
    for o in outs[1:]:
        for a, b in zip(outs[0], o):
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # and against brute force (the large system with spill, two passes)
    want = brute_partners(x, box, offsets, fiber_id, 5, 2.6)
    for (q, k), (wq, wk) in zip(outs[-1], want):
        pos = np.searchsorted(q, wq)
        assert np.array_equal(q[pos], wq) and np.array_equal(k[pos], wk)


def test_verlet_list_points_on_cell_and_window_faces():
    # binary fractions: exact distances; a lattice of chains on cell faces and window faces (cells of 2.6 in 10.4)
    box = np.array([10.4, 10.4, 7.8])
    g = np.array([0.0, 2.6, 5.2, 7.8, 10.4, -2.6, 1.3, 3.9])
    pts = np.array(list(itertools.product(g, g, g[:5])), dtype=np.float64)
    n = len(pts)
    offsets = np.arange(0, n + 1, 8, dtype=np.int64)
    fiber_id = np.repeat(np.arange(len(offsets) - 1), 8)
    for rl in (2.6, 2.7, 3.9):
        for par in (False, True):
            check_list(pts, box, offsets, fiber_id, 2, rl, par, max_extra=None)  # many pairs at exactly rl


def test_verlet_list_empty_and_single():
    box = np.array([10.0, 10.0, 10.0])
    vl = VerletList()
    vl.build(np.zeros((0, 3)), box, np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), 5, 2.6, True)
    assert vl.rcnt.shape == (0,) and vl.n_runs == 0
    vl.build(np.ones((1, 3)), box, np.array([0, 1]), np.zeros(1, dtype=np.int64), 5, 2.6, False)
    assert vl.rcnt.tolist() == [0]
    # two fibers of one ball, 1 apart, and a third far away
    x = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0], [6.0, 6.0, 6.0]])
    vl.build(x, box, np.array([0, 1, 2, 3]), np.arange(3), 5, 2.6, True)
    assert [g[0].tolist() for g in covered(vl, 3)] == [[1], [0], []]
