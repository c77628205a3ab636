"""The paper-round traces of ``benchmarks/paper_rounds.py`` and the outside sampler of ``random_configs``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import paper_rounds as P
from benchmarks.random_configs import draw_outside
from engine.config import Config
from engine.errors import ConfigError


def test_the_sets_hold_the_runs_the_docs_quote():
    counts = {w: sum(1 for _ in P.configs(w)) for w in P.QUOTED_SETS}
    assert counts["presets"] == 16 and counts["realistic"] == 18 and counts["out2"] == 12
    assert sum(counts.values()) == 294
    a = [d for _, d in P.configs("rc303")]
    assert a == [d for _, d in P.configs("rc303")]  # the same seed, the same draws
    with pytest.raises(ValueError, match="unknown set 'rcx'"):
        list(P.configs("rcx"))


def test_a_trace_is_the_paper_round_of_the_run():
    """A dilute system the paper's round accepts: the trace has one overlap and force per step of that round, and
    the runner's own log; with ``paper`` left out of the schedule's first round (a restart of the steps), not."""
    d = {"seed": 4, "window": {"size": 40.0}, "fibers": {"count": 12, "length": 10.0, "radius": 1.5},
         "estimators": {"every": 0}}
    r = P.trace(Config(d))
    assert r["accepted"] and r["status"] == "converged" and r["log"][0][0] == "paper"
    assert len(r["mo"]) == len(r["tot"]) == r["log"][0][1] > 0
    assert r["acc_limit"] == pytest.approx(0.15) and r["limit"] > 0
    assert r["mo"][0] > r["acc_limit"]  # the walk's overlaps, before the first step
    two = P.trace(Config({**d, "packing": {"stop_factor": 1e-7, "max_steps": 60}}))
    assert not two["accepted"] and len(two["log"]) >= 2


def test_summary_counts_the_accepted_runs_and_their_steps():
    def run(n: int, ok: bool) -> dict:
        return {"mo": np.zeros(n), "accepted": ok, "log": [("paper", n, "converged" if ok else "stalled")]}

    s = P.summary({"a": run(100, True), "b": run(300, True), "c": run(1500, True), "d": run(50, False)})
    assert s["runs"] == 4 and s["accepted"] == 3 and s["median_steps"] == 300 and s["max_steps"] == 1500
    assert s["after_200"] == 2 and s["after_1000"] == 1
    assert P.summary({"d": run(5, False)}) == {"runs": 1.0, "accepted": 0.0}


def test_the_outside_draws_reach_beyond_the_issue_ranges():
    rng = np.random.default_rng(11)
    ok, tensors, counts = [], 0, 0
    for _ in range(150):
        d = draw_outside(rng)
        tensors += "tensor" in d["orientation"]
        counts += "count" in d["fibers"]
        try:
            ok.append(Config(d))
        except ConfigError:
            pass
    assert len(ok) > 120 and 20 < tensors < 60 and 25 < counts < 70
    for c in ok:
        if c.orientation.tensor is not None:
            assert math.isclose(sum(c.orientation.tensor[i][i] for i in range(3)), 1.0, abs_tol=1e-9)
    radii = [c.fibers.radius if not isinstance(c.fibers.radius, dict) else c.fibers.radius["mean"] for c in ok]
    assert min(radii) < 0.45 and max(radii) > 5.0
    assert {c.bending.kappa1 for c in ok} == {0.0, 1.0, 10.0, 100.0}
