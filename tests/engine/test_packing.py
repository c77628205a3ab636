"""The force-biased packer (engine/packer.py) against independent numpy references.

The references here are written from SPEC 3 only: an O(N^2) minimum-image scan
for overlaps and repulsion, and the spring / open angle spring formulas.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from engine.config import Config
from engine.errors import ConfigError
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Runner
from engine.system import FiberSystem

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest's: one numba thread for every test here


def dense_cfg(**packing) -> Config:
    # about 400 balls at 30 % (analytic); converges in well under 100 steps with the paper's criterion
    return Config({"seed": 5, "window": {"size": 20.0},
                   "fibers": {"volume_fraction": 0.3, "length": 8.0, "radius": 1.5},
                   "packing": packing, "estimators": {"every": 0, "voxel_size": 1.0}})


# ----------------------------------------------------------------------------------------------------------------
# references


def min_image_diff(s: FiberSystem):
    d = s.x[:, None, :] - s.x[None, :, :]
    return d - s.box * np.round(d / s.box)


def brute_overlaps(s: FiberSystem, related_path: int, softshell: float = 1.0) -> np.ndarray:
    """(N, N) overlaps of every non-related pair (0 elsewhere), by brute force."""
    d = min_image_diff(s)
    dist = np.sqrt((d * d).sum(axis=-1))
    idx = np.arange(s.n_balls)
    related = (s.fiber_id[:, None] == s.fiber_id[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    ov = softshell * (s.r[:, None] + s.r[None, :]) - dist
    ov[related] = -np.inf
    return ov


def friction(x, xs, xe):
    x = np.asarray(x, dtype=np.float64)
    mid = 0.5 - 0.5 * np.cos(np.pi * (x - xs) / (xe - xs))
    return np.where(x < xs, 0.0, np.where(x > xe, 1.0, mid))


def z0_ref(h1, h2, a0):
    S, P, c = h1 + h2, h1 * h2, 1.0 / math.tan(a0)
    q = math.sqrt(c * c * S * S + 4 * P)
    return 2 * P / (q - c * S) if c <= 0 else 0.5 * (c * S + q)


def reference_step(s: FiberSystem, cfg: Config) -> np.ndarray:
    """Displacement of one Jacobi step: F = F_rp + rho (F_rs + F_ra), limited to F_max (SPEC 3.1-3.5)."""
    p = cfg.packing
    n = s.n_balls
    d = min_image_diff(s)
    dist = np.sqrt((d * d).sum(axis=-1))
    ov = np.maximum(brute_overlaps(s, p.related_path, p.softshell), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(ov > 0, 0.5 * ov / dist, 0.0)
    f_rp = (w[:, :, None] * d).sum(axis=1)
    ds, de = p.spring_friction
    as_, ae = (math.radians(v) for v in p.angle_friction_deg)
    f_rec = np.zeros((n, 3))
    x = s.x
    for f in range(s.n_fibers):
        a, b = int(s.offsets[f]), int(s.offsets[f + 1])
        for i in range(a, b):
            for q, D in ((i - 1, s.d_orig[i - 1] if i > a else 0), (i + 1, s.d_orig[i] if i < b - 1 else 0)):
                if not a <= q < b:
                    continue
                v = x[i] - x[q]
                cur = np.linalg.norm(v)
                dD = D - cur
                f_rec[i] += friction(abs(dD) / D, ds, de) * dD * v / cur
            if a < i < b - 1:
                x1, x2, xp = x[i - 1], x[i + 1], x[i]
                u1, u2 = x1 - xp, x2 - xp
                alpha = math.atan2(np.linalg.norm(np.cross(u1, u2)), u1 @ u2)
                fa = float(friction(s.a_orig[i] - alpha, as_, ae))
                if fa > 0:
                    t = (xp - x1) @ (x2 - x1) / ((x2 - x1) @ (x2 - x1))
                    assert 0 < t < 1  # obtuse joints: the foot lies inside the segment
                    m = x1 + t * (x2 - x1)
                    h1, h2, z = np.linalg.norm(m - x1), np.linalg.norm(m - x2), np.linalg.norm(m - xp)
                    f_rec[i] += fa * (z - z0_ref(h1, h2, s.a_orig[i])) * (m - xp) / z
    F = f_rp + p.rho * f_rec
    fmax = p.max_step * s.r.min()
    norm = np.linalg.norm(F, axis=1, keepdims=True)
    return F * np.minimum(1.0, fmax / np.maximum(norm, 1e-300))


# ----------------------------------------------------------------------------------------------------------------
# one step against the reference


@pytest.fixture(params=["serial", "parallel"])
def kernels(request, monkeypatch):
    """Run the packer's serial or parallel kernels whatever the system size (if it has both)."""
    from engine import tuning

    monkeypatch.setattr(tuning, "PARALLEL_MIN_BALLS", 0 if request.param == "parallel" else 10**12)
    return request.param


def test_one_step_matches_reference_forces(kernels):
    cfg = Config({"seed": 9, "window": {"size": 16.0},
                  "fibers": {"volume_fraction": 0.25, "length": 8.0, "radius": 1.2},
                  "bending": {"kappa1": 10.0, "kappa2": 100.0},
                  "packing": {"max_step": 5.0, "rho": 0.7}, "estimators": {"every": 0, "voxel_size": 1.0}})
    s = random_walk(cfg)
    rng = np.random.default_rng(2)
    # perturb so that the springs and angle springs are active (a few % length change, degrees of angle)
    s.x += rng.normal(scale=0.03, size=s.x.shape)
    s = FiberSystem(s.x, s.r, s.mu, s.offsets, s.box, s.mu0, s.d_orig, s.a_orig)
    ref = reference_step(s, cfg)
    x0 = s.x.copy()
    pk = Packer(s, cfg)
    pk.step(1)
    got = pk.system.x - x0
    np.testing.assert_allclose(got, ref, atol=1e-10)
    # the recover forces did take part
    rep_only = reference_step(s, Config({**cfg.to_dict(), "packing": {"max_step": 5.0, "rho": 0.0}}))
    assert np.abs(ref - rep_only).max() > 1e-3


def test_step_limited_to_max_step():
    cfg = dense_cfg(max_step=0.05)
    s = random_walk(cfg)
    ref = reference_step(s, cfg)
    x0 = s.x.copy()
    pk = Packer(s, cfg)
    pk.step(1)
    disp = pk.system.x - x0
    np.testing.assert_allclose(disp, ref, atol=1e-10)
    assert np.linalg.norm(disp, axis=1).max() <= 0.05 * s.r.min() * (1 + 1e-12)
    assert np.linalg.norm(disp, axis=1).max() == pytest.approx(0.05 * s.r.min(), rel=1e-9)


# ----------------------------------------------------------------------------------------------------------------
# end steps


def test_shrink_end_step_leaves_no_overlap():
    cfg = dense_cfg()
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk, "paper", auto_finish=False)
    run.run()
    assert run.last_converged
    s = pk.system
    rp = cfg.packing.related_path
    ov_before = brute_overlaps(s, rp)
    assert ov_before.max() > 0  # there is something to shrink
    assert ov_before.max() < cfg.packing.max_overlap * s.r.min()  # and the run is acceptable
    r_before = s.r.copy()
    assert run.finish() == "converged"
    ov_after = brute_overlaps(pk.system, rp)
    assert ov_after.max() <= 0.0
    # r' = r - max_q Overlap(p, q) / 2 on overlapping balls (SPEC 3.6), unchanged elsewhere
    m = np.maximum(ov_before.max(axis=1), 0.0)
    hit = m > 0
    np.testing.assert_allclose(pk.system.r[hit], r_before[hit] - m[hit] / 2, rtol=1e-11)
    assert np.array_equal(pk.system.r[~hit], r_before[~hit])
    assert pk.overlap_now() == (0.0, 0)


def test_shrink_that_would_leave_a_radius_at_or_below_zero_changes_nothing():
    """``end_step("shrink")`` called on a state whose overlap is beyond twice a radius (the GUI's End step
    offers it before acceptance): a clear error naming the end step, and the radii as they were."""
    cfg = dense_cfg()
    pk = Packer(random_walk(cfg), cfg)
    s = pk.system
    s.x[int(s.offsets[1])] = s.x[0]  # the first ball of fiber 1 on top of ball 0: overlap 2 r
    r0 = s.r.copy()
    with pytest.raises(ConfigError, match="packing.end_step"):
        pk.end_step("shrink")
    assert np.array_equal(s.r, r0) and not pk.end_step_done


def test_shrink_with_softshell_keeps_the_gap():
    cfg = dense_cfg(softshell=1.05)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(20)
    pk.end_step("shrink")
    assert brute_overlaps(pk.system, 5, softshell=1.05).max() <= 0.0


def test_repulsion_end_step_leaves_no_overlap():
    cfg = dense_cfg(end_step="repulsion")
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk, "paper", auto_finish=False)
    run.run()
    assert run.last_converged
    r0 = pk.system.r.copy()
    assert brute_overlaps(pk.system, 5).max() > 0
    assert run.finish() == "converged"
    assert np.array_equal(pk.system.r, r0)  # radii are kept
    assert brute_overlaps(pk.system, 5).max() <= 1e-12 * r0.min()
    assert np.isfinite(pk.end_recover_strength) and pk.end_recover_strength >= 0


# ----------------------------------------------------------------------------------------------------------------
# determinism and exact resume


def test_same_seed_bit_identical_across_thread_counts(monkeypatch):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread on this machine")
    from engine import tuning

    # small systems may run serial kernels; force the parallel ones so the thread count matters
    monkeypatch.setattr(tuning, "PARALLEL_MIN_BALLS", 0)
    cfg = dense_cfg(stop_factor=1e-9)
    out = []
    for nt in (1, 2, 1):
        numba.set_num_threads(nt)
        pk = Packer(random_walk(cfg), cfg)
        pk.step(25)
        out.append((pk.system.x.tobytes(), np.asarray(pk.history.total).tobytes()))
    assert out[0] == out[1] == out[2]


def test_exact_resume(tmp_path):
    """500 steps in one go == 200 steps, save, load, 300 steps: positions, radii and the whole history, the
    estimator records (every 50 steps, by the runner's observer) included."""
    cfg = Config({**dense_cfg(stop_factor=1e-9).to_dict(), "estimators": {"every": 50, "voxel_size": 1.0},
                  "packing": {**dense_cfg().to_dict()["packing"], "stop_factor": 1e-9,
                              "schedule": {"name": "steps", "rounds": [{"name": "all", "steps": 500,
                                                                        "stop": "steps"}]}}})
    a = Runner(Packer(random_walk(cfg), cfg), auto_finish=False)
    a.run()
    assert a.packer.step_count == 500 and not a.packer.failed
    b = Runner(Packer(random_walk(cfg), cfg), auto_finish=False)
    b.advance(200)
    b.save(str(tmp_path / "ck.npz"))
    del b
    c = Runner.load(str(tmp_path / "ck.npz"), auto_finish=False)
    assert c.packer.step_count == 200
    c.run()
    assert c.packer.step_count == 500
    a, c = a.packer, c.packer
    assert a.system.x.tobytes() == c.system.x.tobytes()
    assert a.system.r.tobytes() == c.system.r.tobytes()
    ha, hc = a.history.to_arrays(), c.history.to_arrays()
    assert sorted(ha) == sorted(hc)
    for k in ha:
        assert ha[k].tobytes() == hc[k].tobytes(), k
    assert len(a.history.records) == 11  # step 0 and every 50 steps


# ----------------------------------------------------------------------------------------------------------------
# parameters, statuses, stop criterion


def test_set_params_between_steps():
    cfg = dense_cfg(stop_factor=1e-9)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(3)
    pk.set_params(rho=0.0, max_step=0.02)
    assert pk.params["rho"] == 0.0 and pk.params["max_step"] == 0.02
    x0 = pk.system.x.copy()
    pk.step(1)
    assert pk.history.recover[-1] == 0.0
    assert np.linalg.norm(pk.system.x - x0, axis=1).max() <= 0.02 * pk.system.r.min() * (1 + 1e-12)
    pk.set_params(rho=0.5, max_step=1.0)
    pk.step(1)
    assert pk.history.recover[-1] > 0.0


@pytest.mark.parametrize("key, value", [("rho", 2.0), ("rho", "x"), ("max_step", 0.0), ("stop_on", "netto"),
                                        ("end_step", "grow"), ("related_path", -1), ("spring_friction", [0.2, 0.1]),
                                        ("bogus", 1)])
def test_set_params_bad_value_names_the_key(key, value):
    cfg = dense_cfg()
    pk = Packer(random_walk(cfg), cfg)
    before = pk.params
    with pytest.raises(ConfigError) as e:
        pk.set_params(**{key: value})
    assert e.value.key == f"packing.{key}"
    assert pk.params == before


def test_not_converged_when_max_steps_too_small():
    cfg = dense_cfg(max_steps=3)
    for name in ("paper", "auto"):
        pk = Packer(random_walk(cfg), cfg)
        r0 = pk.system.r.copy()
        assert Runner(pk, name).run() == "not_converged"
        assert pk.step_count == 3
        assert np.array_equal(pk.system.r, r0)  # no end step on a failed run


def test_convergence_criteria():
    for stop_on in ("net", "strengths"):
        cfg = dense_cfg(stop_on=stop_on, end_step="none")
        pk = Packer(random_walk(cfg), cfg)
        assert Runner(pk, "paper").run() == "converged"
        s = pk.system
        limit = 0.002 * 20.0 * s.n_fibers  # stop_factor * s_W * n
        assert pk.stop_limit() == pytest.approx(limit)
        h = pk.history
        value = np.asarray(h.total) if stop_on == "net" else np.asarray(h.repulsion) + np.asarray(h.recover)
        assert value[-1] < limit
        assert np.all(value[:-1] >= limit)


def test_overlap_too_large():
    cfg = dense_cfg(max_overlap=1e-9)  # no converged packing is that close to hardcore before its end step
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk, "paper", auto_finish=False)
    run.run()
    assert run.last_converged
    assert pk.overlap_now()[0] >= 1e-9 * float(pk.system.r.min())
    assert run.finish() == "overlap_too_large"


# ----------------------------------------------------------------------------------------------------------------
# coincident centres


def single_balls(x, r, box):
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    return FiberSystem(x=x, r=np.full(n, r), mu=np.tile([0, 0, 1.0], (n, 1)), offsets=np.arange(n + 1),
                       box=np.asarray(box, dtype=np.float64), mu0=np.tile([0, 0, 1.0], (n, 1)), d_orig=np.zeros(n),
                       a_orig=np.full(n, math.pi))


@pytest.mark.parametrize("x", [
    [[3.0, 3.0, 3.0], [3.0, 3.0, 3.0]],
    [[0.0, 5.0, 5.0], [10.0, 5.0, 5.0]],  # coincident through the periodic boundary
    [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]],
])
def test_coincident_centres_finite_forces(x):
    cfg = Config({"seed": 3, "window": {"size": 10.0}, "fibers": {"count": 1, "length": 1.0, "radius": 1.0},
                  "packing": {"max_step": 100.0}, "estimators": {"every": 0, "voxel_size": 0.5}})
    s = single_balls(x, 1.0, (10.0, 10.0, 10.0))
    x0 = s.x.copy()
    pk = Packer(s, cfg)
    pk.step(1)
    disp = pk.system.x - x0
    assert np.isfinite(pk.system.x).all()
    assert not pk.failed
    assert np.all(np.linalg.norm(disp, axis=1) > 0)  # everyone is pushed
    np.testing.assert_allclose(disp.sum(axis=0), 0.0, atol=1e-12)  # action = reaction
    if len(x) == 2:
        # overlap 2r, so |F_rp| = Overlap / 2 = r, in opposite directions
        np.testing.assert_allclose(np.linalg.norm(disp, axis=1), 1.0, rtol=1e-12)
    # deterministic
    pk2 = Packer(single_balls(x, 1.0, (10.0, 10.0, 10.0)), cfg)
    pk2.step(1)
    assert pk2.system.x.tobytes() == pk.system.x.tobytes()
    # and a few more steps separate them without NaN
    pk.step(30)
    assert np.isfinite(pk.system.x).all()
    assert pk.overlap_now()[0] < 2.0
