"""The structure bands of SPEC 3.8 (docs/schedules.md): what a packing may lose against its random walk.

:func:`engine.report.structure` tests all of them on a finished run; the runner's ``structure_lost`` (auto's
``restart`` round) tests the bending and orientation ones while it runs (:func:`bending_lost`,
:func:`orientation_lost`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

BAND_KAPPA2 = 0.6  # kappa2-hat at least this fraction of the walk's
BAND_KAPPA1 = 0.25  # kappa1-hat at least this fraction of the walk's
BAND_BETA = 0.3  # beta-hat within this relative distance of the walk's (requested beta <= 1)
BAND_BETA_PLANAR = 0.5  # beta-hat at least this fraction of the walk's (requested beta > 1)
BAND_VOLUME_FRACTION = 0.01  # the measured volume fraction within this of the request

#: the bending bands: estimator -> the fraction of the walk's value it must keep
BENDING_BANDS = {"kappa1": BAND_KAPPA1, "kappa2": BAND_KAPPA2}


def ratio(walk: dict, now: dict, key: str) -> float:
    """``now[key] / walk[key]``; NaN where either is missing or not finite, or the walk's is 0."""
    a, b = walk.get(key), now.get(key)
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or a == 0:
        return math.nan
    return float(b) / float(a)


def bending_lost(walk: dict, now: dict) -> bool:
    """Whether kappa1-hat or kappa2-hat is measurably below its band (a NaN ratio is not judged)."""
    return any(ratio(walk, now, k) < band for k, band in BENDING_BANDS.items())


def girdle(beta: float | None, tensor: Sequence[Sequence[float]] | None = None) -> bool:
    """Whether a requested orientation is girdle-like (planar): ``beta > 1``, or, without a beta, a tensor whose
    distinct eigenvalue (the one farthest from 1/3, ``Config.axis``'s) is below 1/3."""
    if beta is not None:
        return float(beta) > 1.0
    if tensor is None:
        return False
    import numpy as np

    w = np.linalg.eigvalsh(np.asarray(tensor, dtype=np.float64))
    return bool(w[int(np.argmax(np.abs(w - 1.0 / 3.0)))] < 1.0 / 3.0)


def beta_within(beta_ratio: float, planar: bool) -> bool:
    """Whether beta-hat / the walk's is within its band: at least ``BAND_BETA_PLANAR`` for a planar request
    (a girdle may only grow flatter), within ``BAND_BETA`` of 1 otherwise. NaN is outside."""
    return beta_ratio >= BAND_BETA_PLANAR if planar else abs(beta_ratio - 1.0) <= BAND_BETA


def orientation_lost(walk: dict, now: dict, planar: bool) -> bool:
    """Whether beta-hat is measurably outside its band against the walk's (a NaN ratio is not judged)."""
    r = ratio(walk, now, "beta")
    return not math.isnan(r) and not beta_within(r, planar)
