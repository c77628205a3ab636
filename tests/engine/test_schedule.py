"""Schedules as data (engine/schedule.py): the named ones, TOML round trips, one-line errors naming the key,
budgets, ramps and the stall rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.config import Config, dumps_toml, loads_toml
from engine.errors import ConfigError
from engine.schedule import (
    SCHEDULES,
    Ramp,
    Scale,
    budget_share,
    check_schedule,
    get_schedule,
    load_schedule_file,
    overlap_stalled,
    parse_schedule,
    stalled,
)

OWN = {"name": "mine", "shared_budget": True, "overrides": {"related_path": 3},
       "rounds": [{"name": "main", "steps": "60%", "stall": True},
                  {"name": "push", "steps": 200, "stop": "overlap", "target": 0.04, "when": "not_accepted",
                   "rho": {"ramp": [0.2, 0.0], "steps": 50}, "max_step": {"scale": 0.5}},
                  {"name": "floor", "steps": "rest", "max_step": "floor", "when": "not_converged"}]}


def test_every_protocol_of_the_issue_is_a_named_schedule():
    assert {"paper", "gentle", "rp3", "bending", "orient", "anneal", "dense", "fast", "auto"} <= set(SCHEDULES)
    assert Config().get("packing.schedule") == "auto"
    auto = SCHEDULES["auto"]
    assert auto.rounds[0].name == "paper" and auto.rounds[0].stop == "net" and auto.rounds[0].params == {}
    assert SCHEDULES["paper"].rounds == (SCHEDULES["paper"].rounds[0],) and not SCHEDULES["paper"].rounds[0].stall


@pytest.mark.parametrize("name", list(SCHEDULES))
def test_named_schedules_round_trip_through_toml(name):
    sch = SCHEDULES[name]
    assert parse_schedule(sch.to_toml()) == sch
    cfg = Config().with_values({"packing.schedule": sch.to_toml()})
    back = loads_toml(dumps_toml(cfg))
    assert back == cfg and get_schedule(back.get("packing.schedule")) == sch


def test_a_schedule_of_ones_own_in_toml():
    text = """
[packing.schedule]
name = "mine"
shared_budget = true
overrides = {related_path = 3}
[[packing.schedule.rounds]]
name = "main"
steps = "60%"
stall = true
[[packing.schedule.rounds]]
name = "push"
steps = 200
stop = "overlap"
target = 0.04
when = "not_accepted"
rho = {ramp = [0.2, 0.0], steps = 50}
max_step = {scale = 0.5}
[[packing.schedule.rounds]]
name = "floor"
steps = "rest"
max_step = "floor"
when = "not_converged"
"""
    cfg = loads_toml(text)
    sch = get_schedule(cfg.get("packing.schedule"))
    assert sch == parse_schedule(OWN)
    assert sch.rounds[1].params == {"rho": Ramp(0.2, 0.0, steps=50), "max_step": Scale(0.5)}
    assert sch.overrides == {"related_path": 3} and sch.shared_budget
    assert loads_toml(dumps_toml(cfg)) == cfg


@pytest.mark.parametrize("value, key", [
    ("auot", "packing.schedule"),
    (5, "packing.schedule"),
    ({"name": "x"}, "packing.schedule.rounds"),
    ({"rounds": []}, "packing.schedule.rounds"),
    ({"rounds": [{"steps": 0}]}, "packing.schedule.rounds[0].steps"),
    ({"rounds": [{"steps": "often"}]}, "packing.schedule.rounds[0].steps"),
    ({"rounds": [{"steps": "150%"}]}, "packing.schedule.rounds[0].steps"),
    ({"rounds": [{"steps": 5}, {"steps": 5, "stop": "never"}]}, "packing.schedule.rounds[1].stop"),
    ({"rounds": [{"steps": 5, "when": "sometimes"}]}, "packing.schedule.rounds[0].when"),
    ({"rounds": [{"steps": 5, "rhoo": 0.1}]}, "packing.schedule.rounds[0].rhoo"),
    ({"rounds": [{"steps": 5, "rho": 2.0}]}, "packing.schedule.rounds[0].rho"),
    ({"rounds": [{"steps": 5, "max_steps": 2}]}, "packing.schedule.rounds[0].max_steps"),
    ({"rounds": [{"steps": 5, "rho": "floor"}]}, "packing.schedule.rounds[0].rho"),
    ({"rounds": [{"steps": 5, "stop_on": {"scale": 2}}]}, "packing.schedule.rounds[0].stop_on.scale"),
    ({"rounds": [{"steps": 5, "related_path": {"ramp": [5, 3]}}]}, "packing.schedule.rounds[0].related_path.ramp"),
    ({"rounds": [{"steps": 5, "rho": {"ramp": [0.2, 3.0]}}]}, "packing.schedule.rounds[0].rho.ramp"),
    ({"rounds": [{"steps": 5, "target": 0.1}]}, "packing.schedule.rounds[0].target"),
    ({"rounds": [{"steps": 5}], "overrides": {"rho": {"scale": 0.1}}}, "packing.schedule.overrides.rho"),
    ({"rounds": [{"steps": 5}], "colour": "red"}, "packing.schedule.colour"),
])
def test_bad_schedules_are_refused_naming_the_key(value, key):
    with pytest.raises(ConfigError) as e:
        Config({"packing": {"schedule": value}})
    assert e.value.key == key, (e.value.key, e.value.reason)
    assert "\n" not in e.value.reason
    with pytest.raises(ConfigError):
        check_schedule(value)


def test_schedule_files(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text('name = "two"\n[[rounds]]\nsteps = 10\n[[rounds]]\nsteps = "rest"\nstop = "overlap"\n')
    assert [r.steps for r in get_schedule(load_schedule_file(str(good))).rounds] == [10, "rest"]
    nested = tmp_path / "n.toml"
    nested.write_text('[schedule]\nname = "n"\n[[schedule.rounds]]\nsteps = 3\n')
    assert get_schedule(load_schedule_file(str(nested))).name == "n"
    bad = tmp_path / "b.toml"
    bad.write_text('[[rounds]]\nsteps = 10\nrho = -1\n')
    with pytest.raises(ConfigError) as e:
        load_schedule_file(str(bad))
    assert e.value.key == f"{bad}.rounds[0].rho"
    with pytest.raises(ConfigError) as e:
        load_schedule_file(str(tmp_path / "missing.toml"))
    assert "not found" in e.value.reason
    (tmp_path / "junk.toml").write_bytes(b"\xff\xfe[[")
    with pytest.raises(ConfigError):
        load_schedule_file(str(tmp_path / "junk.toml"))


def test_budget_shares_and_ramps():
    assert budget_share("50%") == 0.5 and budget_share("100%") == 1.0
    for bad in ("0%", "101%", "x%", "50", "nan%"):
        assert budget_share(bad) is None
    r = Ramp(0.2, 0.0, steps=100)
    assert [r.value(t, 1000) for t in (0, 50, 100, 500)] == [0.2, pytest.approx(0.1), 0.0, 0.0]
    assert Ramp(1.0, 0.0).value(250, 1000) == pytest.approx(0.75)  # over the round's budget
    rel = Ramp(1.0, 0.5, steps=10, relative=True)
    assert rel.value(10, 99, base=0.2) == pytest.approx(0.1)
    assert Ramp(1.0, 0.0).period(1000) == 10 and Ramp(1.0, 0.0, every=3).period(1000) == 3


def _decay(floor: float, k: int = 4000, scale: float = 1.0) -> np.ndarray:
    """A force that falls like floor + 30 / (1 + t / 40): ever slower, toward ``floor``."""
    t = np.arange(k, dtype=np.float64)
    return scale * (floor + 30.0 / (1.0 + t / 40.0))


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e4])
def test_the_stall_rule_extrapolates_the_floor_free_of_scale(scale):
    limit = 1.0 * scale
    hit, floor = stalled(_decay(3.0, scale=scale), limit)
    assert hit and 1.5 < floor < 3.5  # a floor 3 limits up: it will never converge
    hit, floor = stalled(_decay(0.5, scale=scale), limit)
    assert not hit and floor < 1.5  # a floor below the limit: it will converge, keep going
    line = scale * np.linspace(100.0, 20.0, 4000)  # falling steadily: never stalled
    assert stalled(line, limit) == (False, pytest.approx(math.nan, nan_ok=True))
    flat = np.full(4000, 5.0 * scale)  # not falling at all: stalled at its level
    assert stalled(flat, limit) == (True, pytest.approx(5.0))
    noisy = _decay(3.0, scale=scale) * (1 + 0.05 * np.sin(np.arange(4000)))  # the running minimum is used
    assert stalled(noisy, limit)[0]


def test_the_overlap_stall_rule():
    assert not overlap_stalled(np.linspace(0.5, 0.1, 400))  # still falling by more than 10 % a window
    assert overlap_stalled(np.r_[np.linspace(0.5, 0.3, 200), np.full(200, 0.29)])
    assert not overlap_stalled(np.full(150, 0.3))  # too few steps to tell
    assert overlap_stalled(np.full(200, 0.3) * 1e-6) == overlap_stalled(np.full(200, 0.3))


def test_a_schedule_file_with_other_keys_is_refused_not_cut(tmp_path):
    """A whole configuration given as ``--schedule FILE`` lost its seed and packing keys without a word."""
    whole = tmp_path / "whole.toml"
    whole.write_text('seed = 3\n[packing]\nrho = 0.5\n[packing.schedule]\nname = "w"\n'
                     '[[packing.schedule.rounds]]\nsteps = 10\n', encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        load_schedule_file(str(whole))
    assert e.value.key == str(whole) and "seed" in e.value.reason and "packing.rho" in e.value.reason
    nested = tmp_path / "n.toml"
    nested.write_text('title = "x"\n[schedule]\nname = "n"\n[[schedule.rounds]]\nsteps = 3\n', encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        load_schedule_file(str(nested))
    assert "title" in e.value.reason
    only = tmp_path / "only.toml"  # the schedule table alone, nested in [packing]: read as before
    only.write_text('[packing.schedule]\nname = "o"\n[[packing.schedule.rounds]]\nsteps = 3\n', encoding="utf-8")
    assert get_schedule(load_schedule_file(str(only))).name == "o"
