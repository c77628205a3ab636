"""A configuration's own schedule is checked where its run will meet its values, before any step.

A round's ``{scale = f}`` or ramp may give a packing key a value outside its range, or one that fails a cross
check with the rest of the configuration (the window against ``softshell``, ``max_overlap`` against
``softshell``), only in the run: the configuration itself is refused, naming the round's key.
"""

from __future__ import annotations

import pytest

from engine.config import Config
from engine.errors import ConfigError
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Runner


def _cfg(rounds: list[dict], overrides: dict | None = None) -> Config:
    sched: dict = {"name": "mine", "rounds": rounds}
    if overrides:
        sched["overrides"] = overrides
    return Config({"seed": 3, "window": {"size": [20.0, 20.0, 20.0]},
                   "fibers": {"count": 4, "length": 8.0, "radius": 1.0},
                   "packing": {"max_steps": 40, "schedule": sched}})


def _refused(rounds: list[dict], overrides: dict | None = None) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        _cfg(rounds, overrides)
    return e.value


def test_a_scale_out_of_range_in_a_later_round_names_that_round():
    e = _refused([{"name": "a", "steps": 10}, {"name": "b", "steps": 10, "softshell": {"scale": 0}}])
    assert e.key == "packing.schedule.rounds[1].softshell"
    assert "'b'" in e.reason and "softshell = 0" in e.reason and "(0, 10]" in e.reason
    assert e.value == {"scale": 0.0}


def test_a_ramp_is_checked_at_its_end():
    e = _refused([{"name": "a", "steps": 10, "rho": {"ramp": [1.0, 100.0], "relative": True}}])
    assert e.key == "packing.schedule.rounds[0].rho" and "end of its ramp" in e.reason
    assert "rho = 20" in e.reason  # 100 x the run's 0.2
    # the same ramp within [0, 1] passes
    _cfg([{"name": "a", "steps": 10, "rho": {"ramp": [1.0, 5.0], "relative": True}}])


def test_a_cross_check_with_the_window_names_the_round():
    e = _refused([{"name": "a", "steps": 10, "softshell": {"scale": 100}}])
    assert e.key == "packing.schedule.rounds[0]" and "window.size" in e.reason and "softshell = 10" in e.reason


def test_the_rounds_before_and_the_overrides_stay_in_effect():
    # max_overlap 0.5 is allowed with softshell 1 (at most 2 x softshell) ...
    _cfg([{"name": "b", "steps": 10, "max_overlap": {"scale": 5}}])
    # ... but not after a round that set softshell 0.2, nor with an override of it
    e = _refused([{"name": "a", "steps": 10, "softshell": 0.2}, {"name": "b", "steps": 10,
                                                                  "max_overlap": {"scale": 5}}])
    assert e.key == "packing.schedule.rounds[1].max_overlap" and "2 x softshell" in e.reason
    e = _refused([{"name": "b", "steps": 10, "max_overlap": {"scale": 5}}], overrides={"softshell": 0.2})
    assert e.key == "packing.schedule.rounds[0].max_overlap"


def test_a_scale_above_a_closed_bound_is_still_held_at_it_and_the_run_goes_through(one_thread):
    # three times a rho of 0.5 is 1 (the documented hold at a closed bound), not an error
    cfg = _cfg([{"name": "a", "steps": 20, "stop": "steps", "rho": {"scale": 50}}])
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert run.log[0]["steps"] == 20 and run.packer.params["rho"] == 1.0
