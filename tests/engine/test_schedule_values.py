"""A configuration's own schedule is checked where its run will meet its values, before any step.

A round's ``{scale = f}`` or ramp may give a packing key a value outside its range, or one that fails a cross
check with the rest of the configuration (the window against ``softshell``, ``max_overlap`` against
``softshell``), only in the run: the run is refused at its start (``Runner``, and ``pack`` before its random
walk), naming the round's key. It is not a check of every configuration: in the middle of a run the packer's
configuration holds the values its rounds set, and the scales apply to the run's own values.
"""

from __future__ import annotations

import pytest

from engine.config import Config
from engine.errors import ConfigError
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Runner
from engine.schedule import check_round_values
from fiberstudio.cli import main


def _cfg(rounds: list[dict], overrides: dict | None = None) -> Config:
    sched: dict = {"name": "mine", "rounds": rounds}
    if overrides:
        sched["overrides"] = overrides
    return Config({"seed": 3, "window": {"size": [20.0, 20.0, 20.0]},
                   "fibers": {"count": 4, "length": 8.0, "radius": 1.0},
                   "packing": {"max_steps": 40, "schedule": sched}})


def _checked(rounds: list[dict], overrides: dict | None = None) -> Config:
    cfg = _cfg(rounds, overrides)
    check_round_values(cfg.to_dict())
    return cfg


def _refused(rounds: list[dict], overrides: dict | None = None) -> ConfigError:
    cfg = _cfg(rounds, overrides)
    with pytest.raises(ConfigError) as e:
        check_round_values(cfg.to_dict())
    pk = Packer(random_walk(cfg), cfg)
    with pytest.raises(ConfigError) as at_start:  # the runner refuses it before its first step
        Runner(pk)
    assert (at_start.value.key, at_start.value.reason) == (e.value.key, e.value.reason) and pk.step_count == 0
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
    _checked([{"name": "a", "steps": 10, "rho": {"ramp": [1.0, 5.0], "relative": True}}])


def test_a_cross_check_with_the_window_names_the_round():
    e = _refused([{"name": "a", "steps": 10, "softshell": {"scale": 100}}])
    assert e.key == "packing.schedule.rounds[0]" and "window.size" in e.reason and "softshell = 10" in e.reason


def test_the_rounds_before_and_the_overrides_stay_in_effect():
    # max_overlap 0.5 is allowed with softshell 1 (at most 2 x softshell) ...
    _checked([{"name": "b", "steps": 10, "max_overlap": {"scale": 5}}])
    # ... but not after a round that set softshell 0.2, nor with an override of it
    e = _refused([{"name": "a", "steps": 10, "softshell": 0.2}, {"name": "b", "steps": 10,
                                                                  "max_overlap": {"scale": 5}}])
    assert e.key == "packing.schedule.rounds[1].max_overlap" and "2 x softshell" in e.reason
    e = _refused([{"name": "b", "steps": 10, "max_overlap": {"scale": 5}}], overrides={"softshell": 0.2})
    assert e.key == "packing.schedule.rounds[0].max_overlap"


def test_a_scale_above_a_closed_bound_is_still_held_at_it_and_the_run_goes_through(one_thread):
    # three times a rho of 0.5 is 1 (the documented hold at a closed bound), not an error
    cfg = _checked([{"name": "a", "steps": 20, "stop": "steps", "rho": {"scale": 50}}])
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert run.log[0]["steps"] == 20 and run.packer.params["rho"] == 1.0


def test_a_valid_schedule_is_not_refused_in_the_middle_of_its_run(one_thread):
    """Checked on the packer's configuration after its first round (softshell 0.5), the second round's
    ``max_overlap = {scale = 6}`` of the run's 0.1 seemed to meet a softshell of 0.25 and the run stopped; the
    check belongs to the run's start, where the scales apply to the run's own values."""
    cfg = _checked([{"name": "a", "steps": 10, "stop": "steps", "softshell": {"scale": 0.5}},
                    {"name": "b", "steps": 10, "stop": "steps", "max_overlap": {"scale": 6}}])
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert [(e["name"], e["steps"]) for e in run.log] == [("a", 10), ("b", 10)]
    assert run.packer.params["softshell"] == 0.5 and run.packer.params["max_overlap"] == pytest.approx(0.6)


def test_pack_refuses_it_before_the_random_walk_and_writes_nothing(tmp_path, capsys):
    (tmp_path / "c.toml").write_text('seed = 3\n[window]\nsize = 20.0\n[fibers]\ncount = 4\nlength = 8.0\n'
                                     'radius = 1.0\n', encoding="utf-8")
    (tmp_path / "s.toml").write_text('name = "s"\n[[rounds]]\nname = "a"\nsteps = 5\n[[rounds]]\nname = "b"\n'
                                     'steps = 5\nsoftshell = {scale = 0}\n', encoding="utf-8")
    out = tmp_path / "out"
    assert main(["pack", str(tmp_path / "c.toml"), "-o", str(out), "--schedule", str(tmp_path / "s.toml"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: packing.schedule.rounds[1].softshell: ")
    assert not out.exists()
