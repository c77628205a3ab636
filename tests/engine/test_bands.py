"""The structure bands (engine.bands): the orientation band, planar requests and unmeasured values, as the
runner's restart decision and the finished run's report both read them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.bands import BAND_BETA, BAND_BETA_PLANAR, beta_within, girdle, orientation_lost
from engine.report import structure
from engine.tensor import beta_tensor


@pytest.mark.parametrize("beta, planar", [(0.05, False), (1.0, False), (1.0001, True), (20.0, True)])
def test_a_beta_above_one_is_planar(beta, planar):
    assert girdle(beta) is planar


def test_a_tensor_is_planar_when_its_distinct_eigenvalue_is_below_a_third():
    assert girdle(None, beta_tensor(5.0, (0.0, 0.0, 1.0)).tolist())
    assert not girdle(None, beta_tensor(0.2, (0.0, 0.0, 1.0)).tolist())
    assert not girdle(None, np.diag([0.2, 0.2, 0.6]).tolist()) and girdle(None, np.diag([0.45, 0.45, 0.1]).tolist())
    assert not girdle(None, None)


@pytest.mark.parametrize("r, planar, inside", [
    (1.0, False, True), (1.0 + BAND_BETA - 1e-9, False, True), (1.0 + BAND_BETA + 1e-9, False, False),
    (1.0 - BAND_BETA - 1e-9, False, False), (5.0, True, True), (BAND_BETA_PLANAR, True, True),
    (BAND_BETA_PLANAR - 1e-9, True, False), (math.nan, False, False), (math.nan, True, False)])
def test_beta_within_its_band(r, planar, inside):
    assert beta_within(r, planar) is inside


@pytest.mark.parametrize("walk, now, planar, lost", [
    (0.1, 0.1, False, False), (0.1, 0.17, False, True), (0.1, 0.05, False, True), (5.0, 1.0, True, True),
    (5.0, 30.0, True, False), (math.nan, 0.3, False, False), (0.1, math.nan, False, False), (0.0, 0.3, False, False)])
def test_orientation_lost_judges_only_measured_values(walk, now, planar, lost):
    assert orientation_lost({"beta": walk}, {"beta": now}, planar) is lost


@pytest.mark.parametrize("beta, ratio_", [(0.1, 1.2), (0.1, 1.5), (0.1, 0.6), (8.0, 0.6), (8.0, 0.4), (8.0, 3.0)])
def test_the_report_and_the_runner_read_one_band(beta, ratio_):
    """The finished run's band (report.structure) and the running decision (orientation_lost) agree."""
    walk = {"kappa1": 10.0, "kappa2": 100.0, "beta": beta}
    final = dict(walk, beta=beta * ratio_, volume_fraction=0.3)
    st = structure(walk, final, {"beta": beta, "volume_fraction": 0.3})
    assert st["within"]["beta"] is (not orientation_lost(walk, final, girdle(beta)))
