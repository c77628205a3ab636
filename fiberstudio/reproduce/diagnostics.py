"""Diagnostics of the bending gap (docs/reproduction.md): folded joints, hairpins, where Var2 comes from."""

from __future__ import annotations

import math

import numpy as np


def joint_angles(system) -> tuple[np.ndarray, np.ndarray]:
    """Current angle at every ball (pi where there is no joint) and the mask of real joints."""
    x = system.x
    n = x.shape[0]
    ang = np.full(n, math.pi)
    ok = np.zeros(n, dtype=bool)
    if n >= 3:
        fid = system.fiber_id
        ok[1:-1] = (fid[:-2] == fid[1:-1]) & (fid[2:] == fid[1:-1])
        a = x[:-2] - x[1:-1]
        b = x[2:] - x[1:-1]
        c = np.cross(a, b)
        ang[1:-1] = np.arctan2(np.linalg.norm(c, axis=1), (a * b).sum(axis=1))
        ang[~ok] = math.pi
    return ang, ok


def fold_stats(system) -> dict:
    """How the joints compare with their original angles.

    ``folded``: fraction of joints more folded than originally by more than
    0.2 deg (the angle friction's full-strength point); ``hairpins``: joints
    with an angle below 90 deg (the random walk makes none: its smallest
    angle is about 150 deg); ``var2_top1``: share of ``Var2`` (the kappa2
    estimator's variance) carried by the 1 % most bent joints.
    """
    ang, ok = joint_angles(system)
    if not ok.any():
        return {"folded": math.nan, "hairpins": 0, "var2_top1": math.nan, "median_fold_deg": math.nan}
    a = ang[ok]
    a0 = system.a_orig[ok]
    fold = np.degrees(a0 - a)
    c = 2.0 * (1.0 + np.cos(a))  # |mu_i - mu_{i+1}|^2 for unit segments: 2 (1 - cos(turning angle))
    cs = np.sort(c)[::-1]
    k = max(1, len(cs) // 100)
    return {"folded": float(np.mean(fold > 0.2)), "hairpins": int(np.sum(a < math.pi / 2)),
            "var2_top1": float(cs[:k].sum() / max(cs.sum(), 1e-300)),
            "median_fold_deg": float(np.median(fold[fold > 0.2])) if np.any(fold > 0.2) else 0.0}


def oscillation_probe(cfg, warm_steps: int = 1000, n: int = 40) -> dict:
    """Are the late displacements a drift or a period-2 oscillation (the Jacobi update overshooting)?

    Runs the paper's model ``warm_steps`` steps (ignoring the stop criterion),
    then ``n`` single steps, and returns the length-weighted mean cosine
    between consecutive displacements (lag 1; -1 = pure back-and-forth) and
    two apart (lag 2), plus the ratio net / path length of the ``n`` steps
    (1 = straight drift, ~0 = oscillation in place).
    """
    from engine.packer import Packer
    from engine.randomwalk import random_walk

    s = random_walk(cfg)
    pk = Packer(s, cfg.with_values({"estimators.every": 0, "packing.stop_factor": 1e-300}))
    pk.step(warm_steps)
    xs = [s.x.copy()]
    for _ in range(n):
        pk.step(1)
        xs.append(s.x.copy())
    d = np.diff(np.array(xs), axis=0)
    w = np.linalg.norm(d, axis=2)

    def lag(k: int) -> float:
        c = (d[k:] * d[:-k]).sum(axis=2) / np.maximum(w[k:] * w[:-k], 1e-300)
        return float((c * w[k:]).sum() / max(w[k:].sum(), 1e-300))

    net = np.linalg.norm(xs[-1] - xs[0], axis=1)
    last = pk.last
    return {"warm_steps": warm_steps, "n": n, "mean_displacement": float(w.mean()), "lag1_cosine": lag(1),
            "lag2_cosine": lag(2), "net_over_path": float(net.sum() / max(w.sum(), 1e-300)),
            "total": last.total, "repulsion": last.repulsion, "recover": last.recover,
            "limit": float(cfg.packing.stop_factor) * float(np.prod(s.box)) ** (1.0 / 3.0) * s.n_fibers}
