"""Length and radius distributions, truncated to values > 0.

Every distribution is sampled by inverse transform, ``ppf(spec, u)`` with
``u ~ U(0,1)``, restricted to the part of the distribution above 0. The same
quantile function drives the smooth per-point radius variation (a Gaussian
copula of an AR(1) process), so every mode reproduces the requested marginal.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

Spec = float | dict


def _params(spec: Spec) -> tuple[str, dict]:
    if not isinstance(spec, dict):
        return "fixed", {"value": float(spec)}
    return spec["dist"], spec


def _cdf_untruncated(name: str, p: dict, x: float) -> float:
    if name == "normal":
        return 0.5 * math.erfc(-(x - p["mean"]) / (p["sd"] * math.sqrt(2.0))) if p["sd"] > 0 else float(x >= p["mean"])
    return 0.0  # lognormal, gamma, weibull have no mass <= 0; uniform handled by low clipping


def ppf(spec: Spec, u: np.ndarray) -> np.ndarray:
    """Quantile function of the distribution truncated to (0, inf).

    Parameters
    ----------
    spec : float or dict
        A number (fixed value) or ``{"dist": name, ...}`` as in the config.
    u : ndarray
        Probabilities in [0, 1).

    Returns
    -------
    ndarray
        Values > 0, same shape as ``u``.
    """
    u = np.asarray(u, dtype=np.float64)
    name, p = _params(spec)
    if name == "fixed":
        return np.full(u.shape, float(p["value"]))
    if name == "normal":
        m, s = p["mean"], p["sd"]
        if s == 0:
            return np.full(u.shape, m)
        f0 = _cdf_untruncated(name, p, 0.0)
        q = f0 + u * (1.0 - f0)
        x = m + s * special.ndtri(np.clip(q, 1e-300, 1 - 1e-16))
    elif name == "lognormal":
        m, s = p["mean"], p["sd"]
        s2 = math.log1p((s / m) ** 2)
        mu = math.log(m) - 0.5 * s2
        x = np.exp(mu + math.sqrt(s2) * special.ndtri(np.clip(u, 1e-300, 1 - 1e-16)))
    elif name == "gamma":
        m, s = p["mean"], p["sd"]
        k = (m / s) ** 2
        theta = s * s / m
        x = theta * special.gammaincinv(k, np.clip(u, 0.0, 1 - 1e-16))
    elif name == "uniform":
        lo = max(p["low"], 0.0)
        x = lo + u * (p["high"] - lo)
    elif name == "weibull":
        k, lam = p["shape"], p["scale"]
        x = lam * (-np.log1p(-np.clip(u, 0.0, 1 - 1e-16))) ** (1.0 / k)
    else:  # pragma: no cover - validated earlier
        raise ValueError(name)
    # truncation to > 0: the smallest representable positive value stands in for 0
    return np.maximum(x, np.finfo(np.float64).tiny * 1e10)


def sample(spec: Spec, rng: np.random.Generator, n: int) -> np.ndarray:
    """Draw ``n`` values > 0 from the spec."""
    return ppf(spec, rng.random(n))


def mean(spec: Spec) -> float:
    """Mean of the truncated distribution, by quadrature on the quantile function."""
    return moment(spec, 1)


def moment(spec: Spec, k: int) -> float:
    """``E[X^k]`` of the truncated distribution, by the same quadrature as `mean` (exact for a fixed value)."""
    name, p = _params(spec)
    if name == "fixed":
        return float(p["value"]) ** k if k != 1 else float(p["value"])
    u = (np.arange(20000) + 0.5) / 20000.0
    x = ppf(spec, u)
    with np.errstate(over="ignore"):
        return float((x if k == 1 else x**k).mean())
