"""The overlap stall rule that only fires above the acceptance limit (``stall_overlap_above``), and auto's paper round.

auto's paper round ends (``stalled``) once its largest overlap has stopped falling over 1000 steps while it is
above the acceptance limit: a configuration whose overlap is below the limit may still be accepted by the
paper's own stop, so the rule never ends a round the acceptance test would pass (docs/schedules.md, section 3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.errors import ConfigError
from engine.packer import Packer
from engine.presets import preset
from engine.randomwalk import random_walk
from engine.runner import Runner
from engine.schedule import PAPER_OVERLAP_STALL, SCHEDULES, get_schedule


def _run(above: float, max_overlap: float) -> Runner:
    """The paper's Fig. 4a lesson (30 balls whose overlap settles at 0.0625), a stop limit it cannot meet, 1400
    steps, and one round with the overlap rule over 100 steps."""
    rnd = {"name": "a", "steps": "max_steps", "stall": True, "stall_overlap": 100, "stall_overlap_above": above}
    cfg = preset("lesson-fig4a").with_values({"packing.max_overlap": max_overlap, "packing.max_steps": 1400,
                                              "packing.stop_factor": 1e-9,
                                              "packing.schedule": {"name": "s", "rounds": [rnd]}})
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    return run


@pytest.fixture(scope="module")
def budget_run() -> Runner:
    return _run(100.0, 0.05)


def test_the_rule_ends_the_round_while_the_overlap_is_above_the_limit(one_thread, budget_run):
    run = _run(1.0, 0.05)  # the limit is 0.05 x r_min = 0.05, the overlap stays at 0.0625
    e = run.log[0]
    assert (e["steps"], e["outcome"]) == (1000, "stalled")
    assert math.isnan(e["force_floor"])  # the overlap ended it, not the force's floor
    ov = np.asarray(run.packer.history.max_overlap, dtype=np.float64)
    assert ov[-100:].min() >= run.acceptance_limit()
    # the rule only ends the round: the same steps as the run that goes on to its budget
    np.testing.assert_array_equal(ov, np.asarray(budget_run.packer.history.max_overlap)[:ov.shape[0]])


def test_the_rule_leaves_a_round_alone_below_the_threshold(one_thread, budget_run):
    # 100 acceptance limits are far above the overlap: the round runs to its budget
    assert (budget_run.log[0]["steps"], budget_run.log[0]["outcome"]) == (1400, "budget")
    # an acceptance limit of 0.9 r_min is above the overlap: the configuration would pass the acceptance test,
    # so the rule with f = 1 must not end the round ...
    run = _run(1.0, 0.9)
    assert (run.log[0]["steps"], run.log[0]["outcome"]) == (1400, "budget")
    assert np.asarray(run.packer.history.max_overlap)[-1] < run.acceptance_limit()
    # ... where the unconditional rule (f = 0) does
    plain = _run(0.0, 0.9)
    assert (plain.log[0]["steps"], plain.log[0]["outcome"]) == (1000, "stalled")


def test_auto_and_keep_have_it_in_their_paper_round_and_paper_does_not():
    for name in ("auto", "keep"):
        r0 = SCHEDULES[name].rounds[0]
        assert (r0.name, r0.stall_overlap, r0.stall_overlap_above) == ("paper", PAPER_OVERLAP_STALL, 1.0)
    assert PAPER_OVERLAP_STALL == 1000
    (only,) = SCHEDULES["paper"].rounds
    assert (only.stall, only.stall_overlap, only.stall_overlap_above) == (False, 0, 0.0)


@pytest.mark.parametrize("bad", [-1.0, "1", math.nan, math.inf, 101.0, True])
def test_stall_overlap_above_in_toml_round_trips_and_a_bad_value_names_the_key(bad):
    sched = get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "stall": True, "stall_overlap": 250,
                                                   "stall_overlap_above": 1.5}]})
    assert sched.rounds[0].stall_overlap_above == 1.5 and get_schedule(sched.to_toml()).rounds == sched.rounds
    assert get_schedule(SCHEDULES["auto"].to_toml()) == SCHEDULES["auto"]
    with pytest.raises(ConfigError) as e:
        get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "stall": True, "stall_overlap": 250,
                                               "stall_overlap_above": bad}]})
    assert e.value.key.endswith(".stall_overlap_above")
    with pytest.raises(ConfigError) as e:  # without the overlap rule it has nothing to act on
        get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "stall": True, "stall_overlap_above": 1}]})
    assert e.value.key.endswith(".stall_overlap_above")
