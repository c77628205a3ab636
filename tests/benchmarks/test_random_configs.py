"""The sampler of ``benchmarks/random_configs.py``: valid configurations, spread over the ranges it names."""

from __future__ import annotations

import numpy as np

from benchmarks.random_configs import draw
from engine.config import Config


def test_the_draws_are_valid_configs_spanning_the_ranges():
    rng = np.random.default_rng(5)
    cfgs = [Config(draw(rng)) for _ in range(200)]
    radii = [c.fibers.radius if not isinstance(c.fibers.radius, dict) else c.fibers.radius["mean"] for c in cfgs]
    assert 0.5 <= min(radii) < 0.7 and 4.0 < max(radii) <= 5.0
    assert {c.fibers.radius_mode for c in cfgs} == {"fixed", "per_fiber", "per_point"}
    betas = [c.orientation.beta for c in cfgs]
    assert min(betas) < 0.1 and max(betas) > 10.0
    k2 = [c.bending.kappa2 for c in cfgs]
    assert min(k2) < 20.0 and max(k2) > 500.0
    vfs = [c.fibers.volume_fraction for c in cfgs]
    assert 0.1 <= min(vfs) < 0.15 and 0.45 < max(vfs) <= 0.5
    assert any(len(set(c.window.size)) > 1 for c in cfgs) and any(len(set(c.window.size)) == 1 for c in cfgs)
    assert all(min(c.window.size) >= 20.0 for c in cfgs)


def test_the_same_seed_draws_the_same_configurations():
    a = [draw(np.random.default_rng(101)) for _ in range(1)]
    b = [draw(np.random.default_rng(101)) for _ in range(1)]
    assert a == b
