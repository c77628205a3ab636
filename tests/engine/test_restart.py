"""Schedule rounds that start again from the random walk (``restart = true``) and auto's restart round: where the
paper's round is not accepted and has bent the fibers below the structure bands, auto packs again from the walk
with the collective translation. The walk is kept with the state, so a run resumes bit for bit in any round."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.realistic import config as realistic_config
from engine.bands import BAND_BETA, BAND_KAPPA1, BAND_KAPPA2
from engine.config import Config
from engine.errors import ConfigError
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Observer, Runner
from engine.schedule import SCHEDULES, get_schedule
from tests.naive import beta_ratio, kappa_ratios
from tests.systems import DILUTE, one_numba_thread
from tests.systems import state_digest as digest

TWO = {"name": "two", "rounds": [
    {"name": "a", "steps": 60, "stop": "steps"},
    {"name": "b", "steps": 200, "stop": "steps", "restart": True, "translation_gain": 16.0, "rho": {"scale": 3.0}},
    {"name": "c", "steps": 300, "stop": "overlap", "rho": 0.0}]}
BASE = {"seed": 5, "window": {"size": 40.0}, "fibers": {"count": 50, "length": 20.0, "radius": 1.0},
        "packing": {"schedule": TWO}, "estimators": {"every": 20, "voxel_size": 2.0}}


@pytest.fixture(scope="module")
def ref():
    """The full reference run of BASE (one numba thread), shared by the parametrised resume test."""
    with one_numba_thread():
        cfg = Config(BASE)
        run = Runner(Packer(random_walk(cfg), cfg))
        run.run()
    return run


def test_a_restart_round_starts_from_the_walk(one_thread):
    cfg = Config(BASE)
    walk = random_walk(cfg)
    seen = {}

    class AtStart(Observer):
        def round_started(self, runner, index, rnd):
            s = runner.packer.system
            seen[rnd.name] = (runner.packer.step_count, s.x.copy(), s.r.copy())

    run = Runner(Packer(random_walk(cfg), cfg), observers=[AtStart()])
    run.run()
    step, x, r = seen["b"]
    assert step == 60  # the steps of round a still count
    np.testing.assert_array_equal(x, walk.x)
    np.testing.assert_array_equal(r, walk.r)
    assert not np.array_equal(seen["c"][1], walk.x)  # round c goes on from round b's end
    assert [e["name"] for e in run.log] == ["a", "b", "c"] and run.log[1]["steps"] == 200


@pytest.mark.parametrize("at", [30, 60, 150, 261])
def test_resume_in_any_round_around_a_restart_is_bit_for_bit(tmp_path, one_thread, ref, at):
    """A checkpoint before the restart (it must hold the walk), at its start, inside it and after it.

    The checkpoint is written by an observer after step ``at``, and that run stops there: ``advance(at)`` would
    first close a round that ends at ``at`` and begin the next (at 60 the restart), a different checkpoint."""
    cfg = Config(BASE)
    saved = []

    class SaveAt(Observer):
        def step(self, runner, rec):
            if runner.packer.step_count == at:
                runner.save(str(tmp_path / "ck.npz"))
                saved.append(at)

    Runner(Packer(random_walk(cfg), cfg), observers=[SaveAt()]).run(should_stop=lambda: bool(saved))
    assert saved == [at]
    again = Runner.load(str(tmp_path / "ck.npz"), cfg)
    assert again.run() == ref.status
    assert digest(again.packer.system) == digest(ref.packer.system)
    assert again.log == ref.log
    for k, v in ref.packer.history.to_arrays().items():
        assert np.array_equal(again.packer.history.to_arrays()[k], v, equal_nan=True), k


def test_a_restart_without_the_walk_is_skipped_and_says_why(one_thread):
    cfg = Config(BASE)
    run = Runner(Packer(random_walk(cfg), cfg))
    run.advance(10)
    run.packer.x_walk = None  # e.g. a state written by an older version
    run.run()
    b = run.log[1]
    assert b["outcome"] == "skipped" and "walk" in b["reason"]


def test_packing_on_after_a_restart_round_does_not_start_again(one_thread):
    d = {**BASE, "packing": {"schedule": {"name": "one", "rounds": [
        {"name": "a", "steps": 20, "stop": "steps"},
        {"name": "b", "steps": 30, "stop": "steps", "restart": True}]}, "max_steps": 50}}
    cfg = Config(d)
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk)
    assert run.run() == "not_converged"
    x = pk.system.x.copy()
    pk.config = pk.config.with_values({"packing.max_steps": 60})
    run.reopen()
    run.advance(1)
    assert np.abs(pk.system.x - x).max() < 0.2 * float(pk.system.r.min())  # one step on, not back at the walk


def test_restart_in_toml_round_trips_and_a_bad_value_names_the_key():
    sched = get_schedule(TWO)
    assert sched.rounds[1].restart and not sched.rounds[0].restart
    assert get_schedule(sched.to_toml()).rounds == sched.rounds
    bad = {"name": "x", "rounds": [{"name": "a", "steps": 10, "restart": "yes"}]}
    with pytest.raises(ConfigError) as e:
        get_schedule(bad)
    assert e.value.key.endswith("restart") and "true or false" in str(e.value)
    assert "restart" in [r.name for r in SCHEDULES["auto"].rounds]


def _paper_end(cfg):
    """The configuration where auto's paper round ended, and the runner."""
    got = {}

    class AtEnd(Observer):
        def round_ended(self, runner, entry):
            if entry["name"] == "paper":
                got["x"] = runner.packer.system.x.copy()
                got["accepted"] = runner.acceptable()

    walk = random_walk(cfg)
    run = Runner(Packer(random_walk(cfg), cfg), observers=[AtEnd()])
    run.run()
    return run, walk, got


def test_auto_restarts_where_the_paper_round_bent_stiff_fibers(one_thread):
    cfg = realistic_config("stiff-k2-1000")
    run, walk, got = _paper_end(cfg)
    k1, k2 = kappa_ratios(got["x"], walk.offsets, walk.x)
    assert not got["accepted"] and (k1 < BAND_KAPPA1 or k2 < BAND_KAPPA2)  # the independent decision
    rounds = {e["name"]: e for e in run.log}
    assert rounds["restart"]["outcome"] != "skipped"
    assert run.status == "converged"
    f1, f2 = kappa_ratios(run.packer.system.x, walk.offsets, walk.x)
    assert f2 >= BAND_KAPPA2 and f1 >= BAND_KAPPA1 and f2 > 2 * k2


# short aligned fibers (beta 0.08) with per_point radii at 47 %: the paper's round meets its criterion with
# overlaps left and has turned the chords away from the axis (beta-hat 1.7 of the walk's), keeping the bending
ALIGNED_DENSE = {"seed": 623728, "window": {"size": 14.0},
                 "fibers": {"volume_fraction": 0.471, "length": {"dist": "uniform", "low": 4.51, "high": 10.52},
                            "radius": {"dist": "lognormal", "mean": 0.648, "sd": 0.123}, "radius_mode": "per_point"},
                 "orientation": {"beta": 0.08, "axis": "x"}, "bending": {"kappa1": 10.0, "kappa2": 50.2},
                 "estimators": {"every": 0}}


def test_auto_restarts_where_the_paper_round_turned_the_orientations(one_thread):
    """The restart is also for a lost beta-hat (a band of its own, with the bending kept): from the walk, with
    the collective translation, the chords keep their orientation (1.7 -> within 30 % of the walk's)."""
    from fiberstudio.reproduce.check import overlap_check

    cfg = Config(ALIGNED_DENSE)
    run, walk, got = _paper_end(cfg)
    k1, k2 = kappa_ratios(got["x"], walk.offsets, walk.x)
    b = beta_ratio(got["x"], walk.offsets, walk.x, cfg.axis)
    assert not got["accepted"] and k1 >= BAND_KAPPA1 and k2 >= BAND_KAPPA2 and b > 1.0 + BAND_BETA
    rounds = {e["name"]: e for e in run.log}
    assert rounds["restart"]["outcome"] != "skipped" and run.status == "converged"
    s = run.packer.system
    assert abs(beta_ratio(s.x, walk.offsets, walk.x, cfg.axis) - 1.0) <= BAND_BETA
    f1, f2 = kappa_ratios(s.x, walk.offsets, walk.x)
    assert f1 >= BAND_KAPPA1 and f2 >= BAND_KAPPA2
    assert overlap_check(s.x, s.r, s.offsets, s.box, 5, 1.0)["overlap_pairs"] == 0


def test_auto_does_not_restart_where_the_structure_held(one_thread):
    """The dilute case: the paper's criterion is met with overlaps left, with the fibers' shape kept."""
    cfg = Config(DILUTE)
    run, walk, got = _paper_end(cfg)
    k1, k2 = kappa_ratios(got["x"], walk.offsets, walk.x)
    assert not got["accepted"] and k1 >= BAND_KAPPA1 and k2 >= BAND_KAPPA2
    rounds = {e["name"]: e for e in run.log}
    assert rounds["restart"]["outcome"] == "skipped" and "bands" in rounds["restart"]["reason"]
    assert math.isfinite(run.packer.step_count) and run.status == "converged"


@pytest.mark.parametrize("rho", [0.0, 0.2, 0.5, 1.0])
def test_the_restart_rounds_scaled_rho_stays_within_its_range(one_thread, rho):
    """Three times the run's rho, held within [0, 1] (a user's rho of 0.5 or 1 once made the round an error)."""
    cfg = Config({"seed": 2, "window": {"size": 24.0}, "fibers": {"count": 12, "length": 8.0, "radius": 1.2},
                  "packing": {"rho": rho, "schedule": {"name": "s", "rounds": [
                      {"name": "a", "steps": 3, "stop": "steps"},
                      {"name": "b", "steps": 3, "stop": "steps", "restart": True, "rho": {"scale": 3.0}}]}},
                  "estimators": {"every": 0}})
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert run.log[1]["params"]["rho"] == min(1.0, 3.0 * rho)
    assert run.packer.params["rho"] == min(1.0, 3.0 * rho)


def test_the_walk_is_kept_only_while_a_restart_round_is_ahead(tmp_path, one_thread):
    """Memory and state files: the walk's centres go once the last restart round has begun or been skipped."""
    cfg = Config(BASE)
    kept = {}

    class Watch(Observer):
        def round_started(self, runner, index, rnd):
            kept[rnd.name] = runner.packer.x_walk is not None

    run = Runner(Packer(random_walk(cfg), cfg), observers=[Watch()])
    assert run.packer.x_walk is not None
    run.advance(30)
    run.save(str(tmp_path / "before.npz"))
    run.run()
    assert kept == {"a": True, "b": False, "c": False} and run.packer.x_walk is None
    run.save(str(tmp_path / "after.npz"))
    from engine.state import load_state

    assert "x_walk" in load_state(str(tmp_path / "before.npz"))[2]
    assert "x_walk" not in load_state(str(tmp_path / "after.npz"))[2]


def test_auto_restart_leaves_steps_to_the_rounds_after_it(one_thread):
    """The paper round uses its whole 80 % (a stop limit it cannot meet): the restart round gets what is left but
    the tenth it reserves, so push still resolves the overlaps. Before the reserve, a restart that hovered above
    its stop limit ran to the end of the budget and the run ended not converged with overlaps."""
    from fiberstudio.reproduce.check import overlap_check

    cfg = realistic_config("stiff-k2-1000").with_values({"packing.max_steps": 1200, "packing.stop_factor": 1e-7})
    run = Runner(Packer(random_walk(cfg), cfg))
    assert run.run() == "converged"
    rounds = {e["name"]: e for e in run.log}
    assert rounds["paper"]["steps"] == 960 and rounds["paper"]["outcome"] == "budget"
    assert rounds["restart"]["outcome"] == "budget" and rounds["restart"]["steps"] == 1200 - 120 - 960
    assert rounds["push"]["steps"] > 0 and rounds["push"]["outcome"] == "converged"
    s = run.packer.system
    assert overlap_check(s.x, s.r, s.offsets, s.box, 5, 1.0)["overlap_pairs"] == 0


def test_a_round_with_no_steps_before_its_reserve_is_skipped_and_says_why(one_thread):
    d = {**BASE, "packing": {"max_steps": 100, "schedule": {"name": "r", "shared_budget": True, "rounds": [
        {"name": "a", "steps": 80, "stop": "steps"},
        {"name": "b", "steps": 50, "stop": "steps", "reserve": "20%"},
        {"name": "c", "steps": "rest", "stop": "steps", "reserve": 5},
        {"name": "d", "steps": "rest", "stop": "steps"}]}}}
    cfg = Config(d)
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    got = [(e["name"], e["steps"], e["outcome"]) for e in run.log]
    assert got == [("a", 80, "budget"), ("b", 0, "skipped"), ("c", 15, "budget"), ("d", 5, "budget")]
    assert "20 it leaves" in run.log[1]["reason"]


@pytest.mark.parametrize("bad", ["100%", "x%", -1, True, 1.5, "rest"])
def test_reserve_in_toml_round_trips_and_a_bad_value_names_the_key(bad):
    sched = get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "reserve": "10%"},
                                                  {"name": "b", "steps": 10, "reserve": 7}]})
    assert [r.reserve for r in sched.rounds] == ["10%", 7]
    assert get_schedule(sched.to_toml()).rounds == sched.rounds
    assert SCHEDULES["auto"].rounds[1].reserve and get_schedule(SCHEDULES["auto"].to_toml()) == SCHEDULES["auto"]
    with pytest.raises(ConfigError) as e:
        get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "reserve": bad}]})
    assert e.value.key.endswith(".reserve") and "reserve" in str(e.value)


def test_stall_overlap_ends_a_net_round_once_its_largest_overlap_stops_falling(one_thread):
    """A stop limit the round cannot meet: alone, the paper's stall rule needs two checks (1000 and 1500 steps)
    and the budget ends the round at 1400; with ``stall_overlap = 100`` it ends at the first check, where the
    largest overlap's best of its last 100 steps is not below 0.9 of its best of the 100 before (checked here on
    the history)."""
    def run_with(rnd):
        cfg = realistic_config("stubby-chi3").with_values({"packing.max_steps": 1400, "packing.stop_factor": 1e-7,
                                                           "packing.schedule": {"name": "s", "rounds": [rnd]}})
        run = Runner(Packer(random_walk(cfg), cfg))
        run.run()
        return run

    plain = run_with({"name": "a", "steps": "max_steps", "stall": True})
    assert (plain.log[0]["steps"], plain.log[0]["outcome"]) == (1400, "budget")
    run = run_with({"name": "a", "steps": "max_steps", "stall": True, "stall_overlap": 100})
    e = run.log[0]
    assert (e["steps"], e["outcome"]) == (1000, "stalled")
    assert math.isnan(e["force_floor"])  # not the force's floor: the overlap ended it
    ov = np.asarray(run.packer.history.max_overlap, dtype=np.float64)[-1000:]
    assert not ov[-100:].min() < 0.9 * ov[-200:-100].min()
    # the same steps as the plain run up to there: the rule only ends the round
    np.testing.assert_array_equal(ov, np.asarray(plain.packer.history.max_overlap, dtype=np.float64)[-1400:-400])


@pytest.mark.parametrize("rnd", [{"stop": "overlap", "stall": True, "stall_overlap": 50},
                                 {"stall": False, "stall_overlap": 50}, {"stall": True, "stall_overlap": -1},
                                 {"stall": True, "stall_overlap": "250"}])
def test_stall_overlap_in_toml_round_trips_and_a_bad_value_names_the_key(rnd):
    sched = get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, "stall": True, "stall_overlap": 250}]})
    assert sched.rounds[0].stall_overlap == 250 and get_schedule(sched.to_toml()).rounds == sched.rounds
    assert SCHEDULES["auto"].rounds[1].stall_overlap > 0
    with pytest.raises(ConfigError) as e:
        get_schedule({"name": "x", "rounds": [{"name": "a", "steps": 10, **rnd}]})
    assert e.value.key.endswith(".stall_overlap")


def test_round_steps_left_counts_down_within_each_round(one_thread):
    """``Runner.round_steps_left`` (the progress bar's bound): the round's budget minus its steps, and the shared
    budget's rest less the round's ``reserve``."""
    d = {**BASE, "packing": {"max_steps": 100, "schedule": {"name": "r", "shared_budget": True, "rounds": [
        {"name": "a", "steps": 30, "stop": "steps"},
        {"name": "b", "steps": "rest", "stop": "steps", "reserve": 20},
        {"name": "c", "steps": "rest", "stop": "steps"}]}}}
    seen = []

    class Left(Observer):
        def step(self, runner, rec):
            seen.append((runner.round_name, runner.packer.step_count, runner.round_steps_left))

    cfg = Config(d)
    run = Runner(Packer(random_walk(cfg), cfg), observers=[Left()])
    run.run()
    assert all(left == {"a": 30, "b": 80, "c": 100}[name] - step for name, step, left in seen)
    assert [e["steps"] for e in run.log] == [30, 50, 20] and run.round_steps_left is None


def test_the_note_does_not_send_a_restarted_run_to_schedule_bending(one_thread):
    """Where auto already packed again from the walk and still lost the bending (dense systems of long stiff
    fibers), `bending` kept less on every run measured: the note says the restart did not keep it and names no
    schedule; a run that did not restart still gets the bending hint."""
    from engine.report import packed_again, structure, structure_advice

    cfg = Config(BASE)
    run = Runner(Packer(random_walk(cfg), cfg))
    run.run()
    assert packed_again(run)  # TWO's round b restarts
    plain = Runner(Packer(random_walk(cfg), cfg), {"name": "one", "rounds": [TWO["rounds"][0]]})
    plain.run()
    assert not packed_again(plain)
    skipped = Runner(Packer(random_walk(Config(DILUTE)), Config(DILUTE)))
    skipped.run()
    assert any(e["name"] == "restart" and e["outcome"] == "skipped" for e in skipped.log)
    assert not packed_again(skipped)
    walk = {"kappa1": 10.0, "kappa2": 100.0, "beta": 1.0}
    st = structure(walk, dict(walk, kappa2=40.0, volume_fraction=0.3), {"beta": 1.0, "volume_fraction": 0.3})
    again = structure_advice(st, {"beta": 1.0}, "auto", restarted=True)
    assert "kappa2-hat 0.40" in again and "restart" in again and "schedule bending restores" not in again
    assert "schedule bending restores" in structure_advice(st, {"beta": 1.0}, "auto")


def test_keep_is_auto_with_its_restart_wherever_the_paper_round_is_not_accepted():
    auto, keep = SCHEDULES["auto"], SCHEDULES["keep"]
    assert [r.name for r in keep.rounds] == [r.name for r in auto.rounds] and keep.shared_budget
    for a, k in zip(auto.rounds, keep.rounds):
        assert k == (a if a.name != "restart" else a.__class__(**{**a.__dict__, "when": "not_accepted"}))
    assert auto.rounds[1].when == "structure_lost" and keep.rounds[1].restart


def test_keep_packs_again_where_auto_pushes_and_keeps_more_of_the_walk(one_thread):
    """per-fiber-gamma: the paper's round meets its criterion with overlaps left and the bending within its bands,
    so auto pushes (kappa1-hat about 0.36 of the walk's); keep packs again from the walk (about 0.66)."""
    from fiberstudio.reproduce.check import overlap_check

    cfg = realistic_config("per-fiber-gamma")
    walk = random_walk(cfg)
    runs = {}
    for name in ("auto", "keep"):
        run = Runner(Packer(random_walk(cfg), cfg), name)
        assert run.run() == "converged"
        s = run.packer.system
        assert overlap_check(s.x, s.r, s.offsets, s.box, 5, 1.0)["overlap_pairs"] == 0
        runs[name] = (run, kappa_ratios(s.x, walk.offsets, walk.x))
    rounds = {n: {e["name"]: e["outcome"] for e in r.log} for n, (r, _) in runs.items()}
    assert rounds["auto"]["restart"] == "skipped" and rounds["keep"]["restart"] != "skipped"
    (a1, a2), (k1, k2) = runs["auto"][1], runs["keep"][1]
    assert k1 > a1 + 0.15 and k2 > a2 + 0.1, (runs["auto"][1], runs["keep"][1])


def test_keep_is_the_paper_run_where_the_paper_round_accepts_it(one_thread):
    cfg = realistic_config("planar-r1")
    digests = {}
    for name in ("paper", "auto", "keep"):
        run = Runner(Packer(random_walk(cfg), cfg), name)
        assert run.run() == "converged"
        digests[name] = digest(run.packer.system)
    assert digests["keep"] == digests["auto"] == digests["paper"]


def test_the_note_names_keep_where_auto_went_on_without_packing_again():
    from engine.report import structure, structure_advice

    walk = {"kappa1": 10.0, "kappa2": 100.0, "beta": 1.0}
    st = structure(walk, dict(walk, kappa2=50.0, volume_fraction=0.3), {"beta": 1.0, "volume_fraction": 0.3})
    note = structure_advice(st, {"beta": 1.0}, "auto", beyond_first=True)
    assert "schedule keep" in note and "schedule bending" not in note
    assert "schedule keep" not in structure_advice(st, {"beta": 1.0}, "auto")  # the paper's round accepted it
    assert "schedule keep" not in structure_advice(st, {"beta": 1.0}, "keep", beyond_first=True)
