"""Fitting the model to measured centre lines (issue 21, section 4; docs/fit.md).

Given fiber centre lines (polylines, optionally with a radius per point) this module estimates the model's
parameters with the estimators of SPEC 4 and returns a :class:`~engine.config.Config` that reproduces them:

* the window: given, or the file's, or the bounding box of the points;
* lengths (polyline lengths) and radii: a fixed value when their coefficient of variation is below
  :data:`FIXED_CV`, else the maximum-likelihood fit of each of the config's distribution forms (normal,
  lognormal, gamma, Weibull, uniform), the one of the highest likelihood kept; radii that vary along a fiber
  give ``per_point`` (with the correlation length of their normal scores), radii that vary between fibers only
  ``per_fiber``;
* the orientation: the chords' tensor ``A2`` and ``beta_hat`` about its most distinct eigenvector; the config
  gets ``beta`` and ``axis`` unless the full angular central Gaussian (Tyler's fit) is significantly more likely
  (likelihood ratio above :data:`TENSOR_LR`, chi^2 with 2 degrees of freedom at p = 0.001), then
  ``orientation.tensor = A2``;
* kappa1 and kappa2, calibrated: the hats of SPEC 4 are biased (kappa1_hat is 2-3 times kappa1 at the paper's
  values), so random walks of the fitted lengths, radii and orientation are simulated at candidate
  ``(kappa1, kappa2)`` (the same seed for every candidate: common random numbers make the map smooth) and the
  map from ``(log kappa1, log kappa2)`` to the logs of the hats is inverted by Newton's method with a
  forward-difference Jacobian (:func:`calibrate_kappa`);
* the volume fraction: the summed tube volumes (``engine.estimators.fiber_volumes``) over the window volume.

The centre lines are measured on the model's discretisation: each polyline is resampled at equal arc length
with ``round(2 l / r)`` segments (``r`` its mean radius), the random walk's step ``r / 2`` (SPEC 2.3), so the
kappa hats of a sample and of the simulated walks are comparable whatever the sampling of the input. Chains
exported by Fiber Studio already have that spacing, and are reproduced exactly by the resampling.

Everything here is NumPy/numba; reading and writing files is ``fiberstudio.centrelines``'.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from engine.config import Config
from engine.errors import ConfigError
from engine.estimators import (
    beta_mle,
    chords,
    fiber_lengths,
    fiber_mean_radii,
    fiber_volumes,
    kappa_hats,
    orientation_tensor,
)
from engine.system import FiberSystem

__all__ = ["CALIBRATION_FIBERS", "FIXED_CV", "KAPPA_MAX", "KAPPA_MIN", "TENSOR_LR", "Centrelines", "FitEstimates",
           "calibrate_kappa", "fit", "fit_axis_beta", "fit_distribution", "fit_radius", "kappa_map", "measure",
           "resample", "tyler_acg"]

FIXED_CV = 0.01  # a coefficient of variation below this is a fixed value (the walk rounds lengths to r/2)
TENSOR_LR = 13.82  # chi^2(2) at p = 0.001: the full ACG must beat beta about an axis by this much
CALIBRATION_FIBERS = 3000  # fibers of each simulated walk of the kappa calibration
KAPPA_MIN, KAPPA_MAX = 1e-3, 1e6  # the calibration's range (the config allows [0, 1e6])
_NEWTON_ITER = 12
_NEWTON_TOL = 2e-3  # |log hat - log target| (0.2 %)
_FD_STEP = 0.05  # forward difference in log kappa

Progress = Callable[[str, float], None]


# ----------------------------------------------------------------------------------------------------------------
# input


@dataclass
class Centrelines:
    """Fiber centre lines as flat arrays.

    Attributes
    ----------
    x : ndarray (N, 3) float64
        Points of all lines, fiber after fiber (continuous, i.e. unwrapped, lines).
    offsets : ndarray (F+1,) int64
        Fiber ``f`` owns points ``offsets[f]:offsets[f+1]``.
    r : ndarray (N,) float64 or None
        Radius per point, if known.
    window : ndarray (3,) or None
        The sample's window, if the source gives one.
    ids : list
        The fibers' ids in the source (for messages).
    name : str
        The source, for messages (a file path).
    """

    x: np.ndarray
    offsets: np.ndarray
    r: np.ndarray | None = None
    window: np.ndarray | None = None
    ids: list = field(default_factory=list)
    name: str = "centrelines"

    @property
    def n_fibers(self) -> int:
        return int(self.offsets.shape[0] - 1)

    @classmethod
    def from_arrays(cls, lines: Sequence, radii: Sequence | None = None, *, name: str = "centrelines",
                    ids: Sequence | None = None, window: Sequence[float] | None = None) -> Centrelines:
        """Validated centre lines from a list of ``(n_i, 3)`` arrays and optional ``(n_i,)`` radii.

        Raises
        ------
        ConfigError
            Keyed by ``name``: no fibers, a fiber with fewer than two points, a non-finite coordinate or radius,
            a radius <= 0, a fiber of length 0, radii for some fibers only.
        """
        ids = list(range(len(lines))) if ids is None else list(ids)
        if len(lines) == 0:
            raise ConfigError(name, None, "no fibers (an empty file?)")
        if radii is not None and len(radii) != len(lines):
            raise ConfigError(name, None, f"{len(radii)} radius arrays for {len(lines)} fibers")
        xs, rs = [], []
        for k, line in enumerate(lines):
            a = np.asarray(line, dtype=np.float64)
            fid = ids[k]
            if a.ndim != 2 or a.shape[1] != 3:
                raise ConfigError(name, None, f"fiber {fid}: points must be an (n, 3) array (got shape {a.shape})")
            if a.shape[0] < 2:
                raise ConfigError(name, None, f"fiber {fid} has {a.shape[0]} point(s); a centre line needs at "
                                              "least 2")
            if not np.isfinite(a).all():
                raise ConfigError(name, None, f"fiber {fid} has a non-finite coordinate (NaN or inf)")
            if not np.any(np.linalg.norm(np.diff(a, axis=0), axis=1) > 0):
                raise ConfigError(name, None, f"fiber {fid} has length 0 (all its points coincide)")
            xs.append(a)
            if radii is not None:
                rr = np.asarray(radii[k], dtype=np.float64).reshape(-1)
                if rr.shape[0] != a.shape[0]:
                    raise ConfigError(name, None, f"fiber {fid}: {rr.shape[0]} radii for {a.shape[0]} points")
                if not np.isfinite(rr).all():
                    raise ConfigError(name, None, f"fiber {fid} has a non-finite radius (NaN or inf)")
                if np.any(rr <= 0):
                    raise ConfigError(name, None, f"fiber {fid} has a radius <= 0 ({float(rr.min()):g})")
                rs.append(rr)
        counts = np.array([len(a) for a in xs], dtype=np.int64)
        offsets = np.zeros(len(xs) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        win = None
        if window is not None:
            win = np.asarray(window, dtype=np.float64).reshape(-1)
            if win.shape != (3,) or not np.isfinite(win).all() or np.any(win <= 0):
                raise ConfigError("window", list(np.asarray(window).reshape(-1)), "must be 3 finite sides > 0")
        return cls(np.concatenate(xs), offsets, np.concatenate(rs) if rs else None, win, ids, name)


def _system(x: np.ndarray, r: np.ndarray, offsets: np.ndarray, box: np.ndarray) -> FiberSystem:
    """A FiberSystem of centre lines (no walk directions or original geometry: only the estimators read it)."""
    n, nf = x.shape[0], offsets.shape[0] - 1
    return FiberSystem(x, r, np.zeros((n, 3)), offsets, box, np.zeros((nf, 3)), np.zeros(n), np.full(n, math.pi))


# ----------------------------------------------------------------------------------------------------------------
# resampling at the model's step


@njit(nogil=True, cache=True)
def _resample_kernel(x, offsets, nseg, out_offsets, out):
    """Points at equal arc length ``j l / n``, ``j = 0..n``, along each polyline (linear interpolation)."""
    for f in range(offsets.shape[0] - 1):
        a = offsets[f]
        b = offsets[f + 1]
        total = 0.0
        for i in range(a, b - 1):
            d0 = x[i + 1, 0] - x[i, 0]
            d1 = x[i + 1, 1] - x[i, 1]
            d2 = x[i + 1, 2] - x[i, 2]
            total += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        n = nseg[f]
        o = out_offsets[f]
        out[o, 0] = x[a, 0]
        out[o, 1] = x[a, 1]
        out[o, 2] = x[a, 2]
        seg = a
        s0 = 0.0  # arc length at point seg
        d0 = x[seg + 1, 0] - x[seg, 0]
        d1 = x[seg + 1, 1] - x[seg, 1]
        d2 = x[seg + 1, 2] - x[seg, 2]
        ln = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        for j in range(1, n):
            s = total * j / n
            while s > s0 + ln and seg < b - 2:
                s0 += ln
                seg += 1
                d0 = x[seg + 1, 0] - x[seg, 0]
                d1 = x[seg + 1, 1] - x[seg, 1]
                d2 = x[seg + 1, 2] - x[seg, 2]
                ln = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            t = (s - s0) / ln if ln > 0.0 else 0.0
            t = min(max(t, 0.0), 1.0)
            out[o + j, 0] = x[seg, 0] + t * d0
            out[o + j, 1] = x[seg, 1] + t * d1
            out[o + j, 2] = x[seg, 2] + t * d2
        out[o + n, 0] = x[b - 1, 0]
        out[o + n, 1] = x[b - 1, 1]
        out[o + n, 2] = x[b - 1, 2]


def resample(x: np.ndarray, offsets: np.ndarray, lengths: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray,
                                                                                                  np.ndarray]:
    """Each polyline at equal arc length with ``max(1, round(2 l / r))`` segments (the walk's step ``r / 2``).

    Returns
    -------
    (x, offsets) of the resampled lines; a polyline whose edges are all ``r / 2`` comes back unchanged.
    """
    nseg = np.maximum(1, np.rint(2.0 * lengths / radii)).astype(np.int64)
    out_off = np.zeros(len(nseg) + 1, dtype=np.int64)
    np.cumsum(nseg + 1, out=out_off[1:])
    out = np.empty((int(out_off[-1]), 3))
    _resample_kernel(np.ascontiguousarray(x), np.ascontiguousarray(offsets), nseg, out_off, out)
    return out, out_off


def _resampled_hats(x: np.ndarray, offsets: np.ndarray, lengths: np.ndarray, rbar: np.ndarray) -> tuple[float,
                                                                                                         float]:
    """``kappa_hats`` of the lines resampled at the walk's step (:func:`resample`): the sample's and the
    calibration walks' hats are measured alike."""
    xs, offs = resample(x, offsets, lengths, rbar)
    rs = np.repeat(rbar, np.diff(offs))
    return kappa_hats(_system(xs, rs, offs, np.ones(3)))


# ----------------------------------------------------------------------------------------------------------------
# distributions


def _sig(v: float, digits: int = 6) -> float:
    """``v`` rounded to ``digits`` significant digits (for a readable config)."""
    if v == 0 or not math.isfinite(v):
        return float(v)
    return float(f"{v:.{digits}g}")


def fit_distribution(values: np.ndarray, rounding_var: float = 0.0) -> tuple[float | dict, dict]:
    """A length or radius spec of the config fitted to positive values.

    A fixed value (the mean) when the coefficient of variation, after ``rounding_var`` is taken off the variance
    (the walk rounds a length to a multiple of ``r / 2``: a variance of ``(r/2)^2 / 12``), is below
    :data:`FIXED_CV`; else the
    maximum-likelihood fit of each form of ``engine.config.DIST_PARAMS`` (normal, lognormal, gamma, Weibull,
    uniform), the one with the highest log-likelihood (all have two parameters).

    Returns
    -------
    spec : float or dict
        As in the config (``{"dist": "lognormal", "mean": ..., "sd": ...}``).
    loglik : dict
        The log-likelihood of each form tried (empty for a fixed value).
    """
    from scipy import stats

    v = np.asarray(values, dtype=np.float64)
    m = float(v.mean())
    sd = float(v.std())
    if len(v) < 3 or sd * sd - rounding_var <= (FIXED_CV * m) ** 2:
        return _sig(m), {}
    cands: dict[str, tuple[dict, float]] = {}
    # normal (truncation to > 0 ignored: every value is > 0)
    cands["normal"] = ({"dist": "normal", "mean": m, "sd": sd}, float(stats.norm.logpdf(v, m, sd).sum()))
    lv = np.log(v)
    mu, s = float(lv.mean()), float(lv.std())
    if s > 0:
        ln_mean = math.exp(mu + 0.5 * s * s)
        ln_sd = ln_mean * math.sqrt(math.expm1(s * s))
        cands["lognormal"] = ({"dist": "lognormal", "mean": ln_mean, "sd": ln_sd},
                              float(stats.lognorm.logpdf(v, s, scale=math.exp(mu)).sum()))
    with np.errstate(all="ignore"):
        try:
            k, _, theta = stats.gamma.fit(v, floc=0.0)
            if math.isfinite(k) and k > 0 and theta > 0:
                cands["gamma"] = ({"dist": "gamma", "mean": k * theta, "sd": math.sqrt(k) * theta},
                                  float(stats.gamma.logpdf(v, k, scale=theta).sum()))
        except (ValueError, RuntimeError, FloatingPointError):
            pass
        try:
            c, _, lam = stats.weibull_min.fit(v, floc=0.0)
            if math.isfinite(c) and c > 0 and lam > 0:
                cands["weibull"] = ({"dist": "weibull", "shape": c, "scale": lam},
                                    float(stats.weibull_min.logpdf(v, c, scale=lam).sum()))
        except (ValueError, RuntimeError, FloatingPointError):
            pass
    lo, hi = float(v.min()), float(v.max())
    n = len(v)
    # the uniform's MLE [min, max] widened by the expected gap (its likelihood is otherwise unbounded above)
    lo, hi = max(0.0, lo - (hi - lo) / (n - 1)), hi + (hi - lo) / (n - 1)
    cands["uniform"] = ({"dist": "uniform", "low": lo, "high": hi}, -n * math.log(hi - lo))
    ll = {k: c[1] for k, c in cands.items() if math.isfinite(c[1])}
    best = max(ll, key=lambda k: (ll[k], k))
    spec = {k: (val if k == "dist" else _sig(val)) for k, val in cands[best][0].items()}
    return spec, ll


def spec_mean_sd(spec: float | dict) -> tuple[float, float]:
    """Mean and standard deviation of a length/radius spec (before truncation to > 0)."""
    if not isinstance(spec, dict):
        return float(spec), 0.0
    d = spec["dist"]
    if d == "fixed":
        return float(spec["value"]), 0.0
    if d == "uniform":
        return 0.5 * (spec["low"] + spec["high"]), (spec["high"] - spec["low"]) / math.sqrt(12.0)
    if d == "weibull":
        k, lam = spec["shape"], spec["scale"]
        g1, g2 = math.gamma(1.0 + 1.0 / k), math.gamma(1.0 + 2.0 / k)
        return lam * g1, lam * math.sqrt(max(0.0, g2 - g1 * g1))
    return float(spec["mean"]), float(spec["sd"])


@dataclass
class RadiusFit:
    """The radius part of a fit: the config's ``radius``, ``radius_mode`` and ``radius_correlation``."""

    spec: float | dict
    mode: str
    correlation: float | None
    loglik: dict
    source: str  # "points" (the input's radii) or how the radius was set without them


def fit_radius(lines: Centrelines, radius: float | None = None) -> RadiusFit:
    """Fit the radius spec and mode to the radii of the lines.

    ``fixed`` when their coefficient of variation is below :data:`FIXED_CV`; else ``per_point`` when they vary
    along the fibers (the within-fiber standard deviation above ``FIXED_CV`` times the mean: a packing's shrink
    end step changes a few radii by far less), else ``per_fiber``. Without radii: ``radius`` if given, else twice the
    median point spacing (the walk's step is ``r / 2``).
    """
    if lines.r is None:
        if radius is not None:
            return RadiusFit(_sig(float(radius)), "fixed", None, {}, "given")
        seg = np.linalg.norm(np.diff(lines.x, axis=0), axis=1)
        keep = np.ones(len(seg), dtype=bool)
        keep[lines.offsets[1:-1] - 1] = False
        return RadiusFit(_sig(2.0 * float(np.median(seg[keep]))), "fixed", None, {}, "2 x median point spacing")
    r = lines.r
    off = lines.offsets
    counts = np.diff(off)
    fid = np.repeat(np.arange(len(counts)), counts)
    rbar = np.bincount(fid, weights=r) / counts
    total = float(r.var())
    within = float(np.mean((r - rbar[fid]) ** 2))
    m = float(r.mean())
    if math.sqrt(total) <= FIXED_CV * m:
        return RadiusFit(_sig(m), "fixed", None, {}, "points")
    if math.sqrt(within) > FIXED_CV * m:  # a per-fiber radius is constant along the fiber
        spec, ll = fit_distribution(r)
        return RadiusFit(spec, "per_point" if isinstance(spec, dict) else "fixed", _radius_correlation(lines, fid),
                         ll, "points")
    spec, ll = fit_distribution(rbar)
    return RadiusFit(spec, "per_fiber" if isinstance(spec, dict) else "fixed", None, ll, "points")


def _radius_correlation(lines: Centrelines, fid: np.ndarray) -> float:
    """Correlation length (in mean radii) of the radii along the fibers: the lag-1 correlation ``a`` of their
    normal scores over a mean point spacing ``s`` is ``exp(-s / (c rbar))`` (the AR(1) of the walk)."""
    from scipy import special

    r = lines.r
    assert r is not None
    ranks = np.argsort(np.argsort(r, kind="stable"), kind="stable")
    z = special.ndtri((ranks + 0.5) / len(r))
    same = fid[1:] == fid[:-1]
    z0, z1 = z[:-1][same], z[1:][same]
    a = float(np.mean(z0 * z1) / np.sqrt(np.mean(z0 * z0) * np.mean(z1 * z1)))
    seg = float(np.mean(np.linalg.norm(np.diff(lines.x, axis=0), axis=1)[same]))
    ratio = seg / float(r.mean())
    if not 0.0 < a < 1.0:
        return 1e6 if a >= 1.0 else _sig(ratio)
    return _sig(min(1e6, max(1e-3, -ratio / math.log(a))))


# ----------------------------------------------------------------------------------------------------------------
# orientation


def tyler_acg(u: np.ndarray, tol: float = 1e-10, max_iter: int = 500) -> np.ndarray | None:
    """Maximum-likelihood matrix (trace 1) of the angular central Gaussian of axial unit vectors (Tyler 1987).

    ``S <- 3/n sum_j u_j u_j^T / (u_j^T S^-1 u_j)``, normalised to trace 1. None when the directions do not
    span 3D (the MLE is singular).
    """
    n = u.shape[0]
    if n < 4 or np.linalg.matrix_rank(u.T @ u, tol=1e-10 * n) < 3:
        return None
    s = np.eye(3) / 3.0
    for _ in range(max_iter):
        try:
            q = np.einsum("ni,ij,nj->n", u, np.linalg.inv(s), u)
        except np.linalg.LinAlgError:
            return None
        new = 3.0 / n * (u / q[:, None]).T @ u
        new /= np.trace(new)
        if np.max(np.abs(new - s)) < tol:
            return new
        s = new
    return s


def _acg_loglik(u: np.ndarray, s: np.ndarray) -> float:
    """``sum_j -1/2 log det S - 3/2 log(u_j^T S^-1 u_j)`` (the ACG log-likelihood without its constant)."""
    q = np.einsum("ni,ij,nj->n", u, np.linalg.inv(s), u)
    return float(-0.5 * len(u) * math.log(np.linalg.det(s)) - 1.5 * np.sum(np.log(q)))


def _beta_loglik(u: np.ndarray, axis: np.ndarray, beta: float) -> float:
    """The beta log-likelihood of SPEC 4 (the ACG of ``diag(1, 1, 1/beta^2)`` about ``axis``, same constant)."""
    c = u @ axis
    with np.errstate(divide="ignore"):
        return float(len(u) * math.log(beta) - 1.5 * np.sum(np.log1p((beta * beta - 1.0) * c * c)))


def fit_axis_beta(chords: np.ndarray) -> dict:
    """Orientation of the chords: ``A2``, the axis (its eigenvector with the eigenvalue farthest from 1/3),
    ``beta_hat`` about it, and whether the full tensor is significantly better (``use_tensor``)."""
    u = chords[np.linalg.norm(chords, axis=1) > 0]
    a2 = orientation_tensor(u)
    w, v = np.linalg.eigh(a2)
    axis = v[:, int(np.argmax(np.abs(w - 1.0 / 3.0)))]
    axis = axis if axis[int(np.argmax(np.abs(axis)))] > 0 else -axis
    beta = beta_mle(u, tuple(axis))
    s = tyler_acg(u)
    lr = math.nan
    if s is not None:
        lr = 2.0 * (_acg_loglik(u, s) - _beta_loglik(u, axis, beta))
    # a degenerate (planar or uniaxial) sample has no full-rank ACG: beta at its bound describes it
    use_tensor = bool(math.isfinite(lr) and lr > TENSOR_LR)
    return {"tensor": a2, "axis": axis, "beta": beta, "lr": lr, "use_tensor": use_tensor}


# ----------------------------------------------------------------------------------------------------------------
# measurements


def measure(lines: Centrelines, window: np.ndarray, axis: np.ndarray | None = None,
            radius: float | None = None) -> dict:
    """The estimators of SPEC 4 on centre lines, as in docs/fit.md.

    Returns a dict with ``n_fibers``, ``volume_fraction`` (tube volume over the window), ``length``,
    ``length_sd``, ``radius``, ``radius_sd`` (mean and sd of the fibers' mean radii), ``kappa1``, ``kappa2``
    (the hats on the lines resampled at the walk's step), ``beta`` (about ``axis``, or the fitted axis),
    ``axis``, ``orientation_tensor``, ``tensor_lr``, ``use_tensor``, and the per-fiber ``_lengths`` and
    ``_radii`` (for the fits; the callers drop them).
    """
    off = lines.offsets
    if lines.r is None:
        rad = fit_radius(lines, radius)
        r = np.full(lines.x.shape[0], float(rad.spec))  # without radii the fit is a fixed radius
    else:
        r = lines.r
    sysm = _system(lines.x, r, off, np.asarray(window, dtype=np.float64))
    lengths = fiber_lengths(sysm)
    rbar = fiber_mean_radii(sysm)
    k1, k2 = _resampled_hats(lines.x, off, lengths, rbar)
    ch = chords(sysm)
    ori = fit_axis_beta(ch)
    if axis is not None:
        ori["axis"] = np.asarray(axis, dtype=np.float64)
        ori["beta"] = beta_mle(ch, tuple(ori["axis"]))
    return {
        "n_fibers": int(lines.n_fibers),
        "volume_fraction": float(fiber_volumes(sysm).sum() / np.prod(sysm.box)),
        "length": float(lengths.mean()),
        "length_sd": float(lengths.std()),
        "radius": float(rbar.mean()),
        "radius_sd": float(rbar.std()),
        "kappa1": float(k1),
        "kappa2": float(k2),
        "beta": float(ori["beta"]),
        "axis": [float(c) for c in ori["axis"]],
        "orientation_tensor": np.asarray(ori["tensor"]).tolist(),
        "tensor_lr": float(ori["lr"]),
        "use_tensor": bool(ori["use_tensor"]),
        "_lengths": lengths,
        "_radii": rbar,
    }


def system_lines(system: FiberSystem, name: str = "system") -> Centrelines:
    """The centre lines of a packed or walked system (unwrapped, with its radii and window)."""
    return Centrelines(system.x.copy(), system.offsets.copy(), system.r.copy(), system.box.copy(),
                       list(range(system.n_fibers)), name)


# ----------------------------------------------------------------------------------------------------------------
# kappa calibration


def kappa_map(base: Config, kappa1: float, kappa2: float) -> tuple[float, float]:
    """The hats ``(kappa1_hat, kappa2_hat)`` of the random walk of ``base`` at ``(kappa1, kappa2)``, measured as a
    sample is (resampled at the walk's step: the same for fixed and per-fiber radii, close for per-point ones)."""
    from engine.randomwalk import random_walk

    cfg = base.with_values({"bending.kappa1": float(kappa1), "bending.kappa2": float(kappa2)})
    walk = random_walk(cfg)
    return _resampled_hats(walk.x, walk.offsets, fiber_lengths(walk), fiber_mean_radii(walk))


def calibrate_kappa(base: Config, target: tuple[float, float], progress: Progress | None = None) -> dict:
    """``(kappa1, kappa2)`` whose random walk (config ``base``) has the hats ``target``.

    Newton's method on ``g(t) = log hats(exp t)`` with a forward-difference Jacobian, ``t`` kept in
    ``[log KAPPA_MIN, log KAPPA_MAX]``, a step of at most 2 in each log, started at the target itself; it stops
    when both logs are within ``_NEWTON_TOL`` or after ``_NEWTON_ITER`` iterations, and keeps the best point
    seen. Every walk uses ``base``'s seed (common random numbers), so the result is a deterministic function of
    the target and the seed.

    A target that no pair reaches (the hats of a packed sample: bent as a whole by the packing, yet smooth;
    kappa1_hat below what any walk of that smoothness has) is matched in kappa2_hat alone, at kappa1 at the end
    of the range that comes closest (``KAPPA_MIN`` there), and ``at_bound`` is True.

    Returns
    -------
    dict with ``kappa1``, ``kappa2``, ``hats`` (of the walk at them), ``residual`` (max abs log error),
    ``walks`` (the number simulated), ``at_bound`` (the target is outside what the range reaches) and
    ``matched`` (``"both"``, or ``"kappa2 only"``).
    """
    lo, hi = math.log(KAPPA_MIN), math.log(KAPPA_MAX)
    tgt = np.log(np.clip(np.asarray(target, dtype=np.float64), KAPPA_MIN, KAPPA_MAX))
    walks = 0

    def g(t: np.ndarray) -> np.ndarray:
        nonlocal walks
        walks += 1
        h = kappa_map(base, math.exp(t[0]), math.exp(t[1]))
        return np.log(np.clip(np.asarray(h, dtype=np.float64), KAPPA_MIN, 1e12))

    t = np.clip(tgt.copy(), lo, hi)
    gt = g(t)
    best = (float(np.max(np.abs(gt - tgt))), t.copy(), gt.copy())
    for it in range(_NEWTON_ITER):
        if progress is not None:
            progress("calibrating kappa", it / _NEWTON_ITER)
        res = gt - tgt
        if np.max(np.abs(res)) < _NEWTON_TOL:
            break
        jac = np.empty((2, 2))
        for j in range(2):
            tj = t.copy()
            h = _FD_STEP if tj[j] + _FD_STEP <= hi else -_FD_STEP
            tj[j] += h
            jac[:, j] = (g(tj) - gt) / h
        try:
            step = np.linalg.solve(jac, -res)
        except np.linalg.LinAlgError:
            step = -res
        if not np.isfinite(step).all():
            step = -res
        step = np.clip(step, -2.0, 2.0)
        new = np.clip(t + step, lo, hi)
        if np.allclose(new, t):  # pinned at a bound
            break
        t = new
        gt = g(t)
        err = float(np.max(np.abs(gt - tgt)))
        if err < best[0]:
            best = (err, t.copy(), gt.copy())
    at_bound = False
    if best[0] >= _NEWTON_TOL:
        # no (kappa1, kappa2) gives both hats (a packed sample: bent as a whole yet smooth, kappa1_hat below what
        # any walk as smooth reaches): kappa2_hat is matched at kappa1 at the end of the range that comes closest
        for end in (lo, hi):
            t2, g2 = _match_kappa2(g, end, best[1][1], tgt[1], lo, hi)
            below = g2[0] >= tgt[0] if end == lo else g2[0] <= tgt[0]
            if below:
                best = (float(np.max(np.abs(g2 - tgt))), np.array([end, t2]), g2)
                at_bound = True
                break
    if progress is not None:
        progress("calibrating kappa", 1.0)
    err, t, gt = best
    k = np.exp(t)
    return {"kappa1": float(k[0]), "kappa2": float(k[1]), "hats": [float(c) for c in np.exp(gt)],
            "residual": err, "walks": walks, "at_bound": at_bound,
            "matched": "kappa2 only" if at_bound else "both"}


def _match_kappa2(g: Callable[[np.ndarray], np.ndarray], t1: float, t2: float, target: float, lo: float,
                  hi: float) -> tuple[float, np.ndarray]:
    """``log kappa2`` whose walk (at ``log kappa1 = t1``) has ``log kappa2_hat = target``: the secant method
    from ``t2`` (at most ``_NEWTON_ITER`` walks); returns it and the logs of both hats there."""
    a = float(np.clip(t2, lo, hi))
    ga = g(np.array([t1, a]))
    b = float(np.clip(a + (target - ga[1]), lo, hi))
    if b == a:
        return a, ga
    gb = g(np.array([t1, b]))
    for _ in range(_NEWTON_ITER):
        if abs(gb[1] - target) < _NEWTON_TOL or gb[1] == ga[1]:
            break
        c = float(np.clip(b + (target - gb[1]) * (b - a) / (gb[1] - ga[1]), lo, hi))
        if c == b:
            break
        a, ga = b, gb
        b, gb = c, g(np.array([t1, c]))
    return b, gb


# ----------------------------------------------------------------------------------------------------------------
# the fit


@dataclass
class FitEstimates:
    """The result of :func:`fit`.

    Attributes
    ----------
    config : Config
        The fitted configuration (its random walk reproduces ``measured``).
    measured : dict
        The estimators of the input (:func:`measure`).
    fitted : dict
        The fitted model parameters: ``n_fibers`` (expected), ``volume_fraction``, ``length``, ``length_sd``,
        ``radius``, ``radius_sd``, ``kappa1``, ``kappa2``, ``beta``, ``axis``, ``orientation_tensor``, the specs
        ``length_spec``, ``radius_spec``, ``radius_mode`` and the calibration's details.
    walk : dict
        The estimators of the calibration's random walk at the fitted parameters.
    """

    config: Config
    measured: dict
    fitted: dict
    walk: dict


def _window(lines: Centrelines, window: Sequence[float] | None) -> tuple[np.ndarray, str]:
    if window is not None:
        w = np.asarray(window, dtype=np.float64).reshape(-1)
        if w.shape == (1,):
            w = np.repeat(w, 3)
        if w.shape != (3,) or not np.isfinite(w).all() or np.any(w <= 0):
            raise ConfigError("window", list(w), "must be 3 finite sides > 0 (X Y Z)")
        return w, "given"
    if lines.window is not None:
        return lines.window.astype(np.float64), "file"
    span = lines.x.max(axis=0) - lines.x.min(axis=0)
    if np.any(span <= 0):
        raise ConfigError("window", [float(c) for c in span],
                          "the points' bounding box is flat; give the window (--window X Y Z)")
    return span, "bounding box"


def _config(data: dict) -> Config:
    try:
        return Config(data)
    except ConfigError as e:
        small = e.key in ("window.size", "fibers.volume_fraction")
        hint = "; is the window too small? give the sample's window (--window X Y Z)" if small else ""
        raise ConfigError(e.key, e.value, f"the fitted config is not valid: {e.reason}{hint}") from None


def fit(lines: Centrelines, window: Sequence[float] | None = None, *, seed: int = 0, radius: float | None = None,
        progress: Progress | None = None) -> FitEstimates:
    """Estimate the model's parameters of centre lines (docs/fit.md).

    Parameters
    ----------
    lines : Centrelines
    window : 3 floats, optional
        The sample's window; default the lines' own (a file's), else the points' bounding box.
    seed : int
        Seed of the calibration walks and of the fitted config.
    radius : float, optional
        The fibers' radius where the lines have none.
    progress : callable (stage, fraction), optional
    """
    if progress is not None:
        progress("measuring", 0.0)
    win, win_source = _window(lines, window)
    meas = measure(lines, win, radius=radius)
    lengths = meas.pop("_lengths")
    rbar = meas.pop("_radii")
    length_spec, length_ll = fit_distribution(lengths, float(np.mean(rbar * rbar)) / 48.0)
    rad = fit_radius(lines, radius)
    fib: dict = {"volume_fraction": _sig(meas["volume_fraction"]), "length": length_spec, "radius": rad.spec,
                 "radius_mode": rad.mode}
    if rad.mode == "per_point" and rad.correlation is not None:
        fib["radius_correlation"] = rad.correlation
    if meas["use_tensor"]:
        t = np.asarray(meas["orientation_tensor"])
        t = 0.5 * (t + t.T)
        t /= np.trace(t)
        orient: dict = {"tensor": [[_sig(c, 9) for c in row] for row in t.tolist()]}
        tr = sum(orient["tensor"][i][i] for i in range(3))
        orient["tensor"][2][2] = orient["tensor"][2][2] + (1.0 - tr)  # the trace exactly 1 after rounding
    else:
        beta = min(1e6, max(1e-6, meas["beta"]))
        orient = {"beta": _sig(beta), "axis": [_sig(c, 9) for c in meas["axis"]]}
    data = {"seed": int(seed), "window": {"size": [_sig(c) for c in win]}, "fibers": fib, "orientation": orient,
            "bending": {"kappa1": 10.0, "kappa2": 100.0}}
    cfg = _config(data)
    # the calibration walk: the fitted fibers, a fixed count, in a window that holds them (the hats ignore it)
    base = _config({**data, "fibers": {k: v for k, v in fib.items() if k != "volume_fraction"}
                    | {"count": CALIBRATION_FIBERS}})
    cal = calibrate_kappa(base, (meas["kappa1"], meas["kappa2"]), progress)
    k1, k2 = _sig(cal["kappa1"]), _sig(cal["kappa2"])
    cfg = cfg.with_values({"bending.kappa1": k1, "bending.kappa2": k2})
    from engine.randomwalk import random_walk

    walk_sys = random_walk(base.with_values({"bending.kappa1": k1, "bending.kappa2": k2}))
    walk = measure(system_lines(walk_sys, "walk"), win, axis=np.asarray(meas["axis"]))
    walk.pop("_lengths")
    walk.pop("_radii")
    walk["n_fibers"] = None  # a fixed count, not a prediction
    walk["volume_fraction"] = None
    lm, lsd = spec_mean_sd(length_spec)
    rm, rsd = spec_mean_sd(rad.spec)
    fitted = {
        "n_fibers": int(round(meas["volume_fraction"] * float(np.prod(win)) /
                              max(1e-300, float(np.mean(fiber_volumes(walk_sys)))))),
        "volume_fraction": fib["volume_fraction"],
        "length": lm, "length_sd": lsd, "radius": rm, "radius_sd": rsd,
        "kappa1": k1, "kappa2": k2,
        "beta": orient.get("beta", meas["beta"]),
        "axis": orient.get("axis", meas["axis"]),
        "orientation_tensor": orient.get("tensor", meas["orientation_tensor"]),
        "use_tensor": bool(meas["use_tensor"]),
        "length_spec": length_spec, "radius_spec": rad.spec, "radius_mode": rad.mode,
        "radius_correlation": fib.get("radius_correlation"), "radius_source": rad.source,
        "length_loglik": length_ll, "radius_loglik": rad.loglik,
        "window": [float(c) for c in win], "window_source": win_source,
        "calibration": cal,
    }
    if progress is not None:
        progress("fitted", 1.0)
    return FitEstimates(cfg, meas, fitted, walk)
