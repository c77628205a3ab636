"""auto's push round: where the forces balance with overlaps left, it lowers the recover weight from the run's rho
to 0, so the repulsion resolves the overlaps without kinking the joints the rounds before it restored.

Starting from a tenth of the run's rho, the push ended within 3 steps on these cases but kept only 0.969-0.975 of
the kappa2-hat it started with (docs/schedules.md, section 3)."""

from __future__ import annotations

import pytest

from benchmarks.realistic import config
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Observer, Runner
from engine.schedule import PUSH_FROM, SCHEDULES, Ramp
from tests.naive import kappa_ratios


def test_the_push_ramps_the_recover_weight_from_the_runs_rho_to_zero():
    push = {r.name: r for r in SCHEDULES["auto"].rounds}["push"]
    ramp = push.params["rho"]
    assert isinstance(ramp, Ramp) and ramp.relative and (ramp.start, ramp.end) == (PUSH_FROM, 0.0) == (1.0, 0.0)
    assert push.stop == "overlap" and push.when == "not_accepted"


@pytest.mark.parametrize("name", ["thin-r0.5", "per-fiber-gamma", "chi25-35"])
def test_the_push_keeps_the_bending_it_started_with(name, one_thread):
    cfg = config(name)
    got = {}

    class BeforePush(Observer):
        def round_started(self, runner, index, rnd):
            if rnd.name == "push":
                got["x"] = runner.packer.system.x.copy()
                got["rho"] = runner.packer.params["rho"]

    walk = random_walk(cfg)
    run = Runner(Packer(random_walk(cfg), cfg), observers=[BeforePush()])
    assert run.run() == "converged"
    push = {e["name"]: e for e in run.log}["push"]
    assert push["outcome"] == "converged" and push["steps"] > 0
    assert got["rho"] == pytest.approx(float(cfg.packing.rho))  # the ramp's first value: the run's own rho
    before = kappa_ratios(got["x"], walk.offsets, walk.x)[1]
    after = kappa_ratios(run.packer.system.x, walk.offsets, walk.x)[1]
    assert after >= 0.99 * before, (before, after)
