"""auto's rounds after the paper's keep the chains at their walk lengths.

The paper's springs act only beyond 5 % of an edge's length (``packing.spring_friction`` [0.05, 0.10]), so where
the repulsion presses a dense system the chains shorten inside that dead band, and the union measured on the
voxels falls below the request. auto's continue and push rounds scale the break points by
``LATER_SPRING_FRICTION`` (docs/schedules.md, section 5). The case is a small version of a random configuration
(``benchmarks.random_configs --seed 1313``, the seventh) whose chains came out 2.1 % short, 1.04 points below its
request; with the scaled springs 0.6 % and 0.58 points.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from engine.config import Config
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Runner
from engine.schedule import LATER_SPRING_FRICTION, SCHEDULES, Scale
from tests.naive import max_overlap

PRESSED = {"seed": 363676, "window": {"size": [27.01, 47.15, 64.13]},
           "fibers": {"volume_fraction": 0.376, "length": 11.538, "radius_mode": "per_fiber",
                      "radius": {"dist": "normal", "mean": 2.7795, "sd": 0.5675}},
           "orientation": {"beta": 1.724, "axis": "y"}, "bending": {"kappa1": 0.0, "kappa2": 258.5},
           "estimators": {"every": 0}}


def edge_ratios(x: np.ndarray, offsets: np.ndarray, d_orig: np.ndarray) -> np.ndarray:
    """Each chain edge's length over its walk length, written out fiber by fiber."""
    out = [np.linalg.norm(np.diff(x[a:b], axis=0), axis=1) / d_orig[a:b - 1] for a, b in zip(offsets[:-1], offsets[1:])]
    return np.concatenate(out)


def test_continue_and_push_scale_the_springs_friction():
    rounds = {r.name: r for r in SCHEDULES["auto"].rounds}
    for name in ("continue", "push"):
        assert rounds[name].params["spring_friction"] == Scale(LATER_SPRING_FRICTION)
    assert "spring_friction" not in rounds["paper"].params  # the paper's round is the paper's
    assert 0.0 < LATER_SPRING_FRICTION < 1.0


def test_a_scaled_pair_is_the_runs_own_pair_times_the_factor():
    cfg = Config({**PRESSED, "packing": {"spring_friction": [0.08, 0.3]}})
    run = Runner(Packer(random_walk(cfg), cfg))
    push = {r.name: r for r in SCHEDULES["auto"].rounds}["push"]
    got = run._resolve(push)["spring_friction"]
    assert got == pytest.approx([0.08 * LATER_SPRING_FRICTION, 0.3 * LATER_SPRING_FRICTION], rel=1e-12)


def test_a_round_takes_a_scale_of_a_pair_key_from_toml():
    cfg = Config({**PRESSED, "packing": {"schedule": {"name": "mine", "rounds": [
        {"name": "main", "steps": 5, "stop": "steps", "spring_friction": {"scale": 0.5}}]}}})
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert run.packer.params["spring_friction"] == pytest.approx([0.025, 0.05])


@pytest.mark.parametrize("scaled", [True, False], ids=["scaled", "paper-springs"])
def test_auto_keeps_the_chains_at_their_walk_lengths(scaled, one_thread, monkeypatch):
    if not scaled:  # the same schedule with the paper's springs throughout: the chains come out pressed
        auto = SCHEDULES["auto"]
        rounds = tuple(replace(r, params={k: v for k, v in r.params.items() if k != "spring_friction"})
                       for r in auto.rounds)
        monkeypatch.setitem(SCHEDULES, "auto", replace(auto, rounds=rounds))
    cfg = Config(PRESSED)
    walk = random_walk(cfg)
    run = Runner(Packer(random_walk(cfg), cfg))
    assert run.run() == "converged"
    s = run.packer.system
    assert max_overlap(s.x, s.r, s.offsets, s.box)[1] == 0
    ran = [e["name"] for e in run.log if e["outcome"] != "skipped"]
    assert "continue" in ran
    mean = float(edge_ratios(s.x, s.offsets, walk.d_orig).mean())
    if scaled:
        assert mean >= 0.99, mean
    else:
        assert mean < 0.985, mean  # what the scaled springs mend


def test_a_run_saved_in_continue_resumes_with_its_scaled_springs(tmp_path, one_thread):
    from engine.runner import Observer
    from tests.systems import state_digest

    cfg = Config(PRESSED)
    ref = Runner(Packer(random_walk(cfg), cfg))
    ref.run()
    start = {e["name"]: e for e in ref.log}["continue"]["start"]
    at = start + 20

    class SaveAt(Observer):
        def step(self, runner, rec):
            if runner.packer.step_count == at:
                runner.save(str(tmp_path / "ck.npz"))

    Runner(Packer(random_walk(cfg), cfg), observers=[SaveAt()]).run()
    again = Runner.load(str(tmp_path / "ck.npz"), cfg)
    assert again.round_name == "continue"
    assert again.packer.params["spring_friction"] == pytest.approx([0.05 * LATER_SPRING_FRICTION,
                                                                    0.10 * LATER_SPRING_FRICTION])
    assert again.run() == ref.status
    assert state_digest(again.packer.system) == state_digest(ref.packer.system)
    assert again.log == ref.log
