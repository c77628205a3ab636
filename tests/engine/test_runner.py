"""The runner (engine/runner.py): one packer through one schedule, acceptance and end step included; the only
code that sets a run's status. The paper's scheme against an independent loop, Table I's bits under auto,
the rounds of auto where the paper's scheme leaves overlaps, ramps, budgets, and exact resume in any round."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from engine.config import Config, save_toml
from engine.packer import Packer
from engine.presets import preset
from engine.randomwalk import random_walk
from engine.runner import Observer, Runner
from engine.state import load_state
from engine.status import Status
from fiberstudio.jobs.pack import CHECKPOINT, run_pack
from fiberstudio.reproduce.check import overlap_check
from tests.naive import max_overlap
from tests.systems import DILUTE  # a dilute system in a long window: the paper's criterion met with overlaps left
from tests.systems import state_digest as digest

SMALL = {"seed": 2, "window": {"size": 24.0}, "fibers": {"count": 12, "length": 8.0, "radius": 1.2},
         "estimators": {"every": 0}}


def paper_by_hand(cfg: Config) -> tuple[str, str]:
    """SPEC 3.6 written out: step until the stop criterion or max_steps, accept below max_overlap r_min (brute
    force), shrink. Returns (status, digest)."""
    pk = Packer(random_walk(cfg), cfg)
    while pk.step_count < cfg.packing.max_steps:
        pk.step(1)
        if pk.converged:
            break
    s = pk.system
    if not pk.converged:
        return "not_converged", digest(s)
    if max_overlap(s.x, s.r, s.offsets, s.box, cfg.packing.related_path)[0] >= 0.1 * s.r.min():
        return "overlap_too_large", digest(s)
    pk.end_step("shrink")
    return "converged", digest(s)


@pytest.mark.parametrize("cfg", [SMALL, DILUTE, {**SMALL, "packing": {"max_steps": 4}}])
def test_the_paper_schedule_is_the_papers_scheme_written_out(cfg):
    cfg = Config(cfg)
    status, want = paper_by_hand(cfg)
    pk = Packer(random_walk(cfg), cfg)
    got = Runner(pk, "paper").run()
    assert (got, digest(pk.system)) == (status, want)
    assert isinstance(got, Status)


def test_table1_bits_are_the_same_under_auto_and_paper():
    cfg = preset("table1-beta1").with_values({"estimators.every": 0})
    out = {}
    for name in ("paper", "auto"):
        pk = Packer(random_walk(cfg), cfg)
        run = Runner(pk, name)
        out[name] = (str(run.run()), pk.step_count, digest(pk.system))
        ran = [e["name"] for e in run.log if e["outcome"] != "skipped"]
        assert ran == ["paper"]
    assert out["paper"] == out["auto"] and out["auto"][:2] == ("converged", 1244)


def test_auto_goes_on_where_the_paper_leaves_overlaps():
    cfg = Config(DILUTE)
    pk = Packer(random_walk(cfg), cfg)
    assert Runner(pk, "paper").run() == "overlap_too_large"
    paper_steps = pk.step_count
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk)
    assert run.run() == "converged"
    log = {e["name"]: e for e in run.log}
    assert log["paper"]["outcome"] == "converged" and log["paper"]["steps"] == paper_steps
    assert log["paper"]["max_overlap"] >= 0.1  # in units of r_min: why it went on
    later = [e for e in run.log[1:] if e["outcome"] != "skipped"]
    assert later and later[-1]["outcome"] == "converged" and later[-1]["max_overlap"] < 0.05
    assert later[0]["start"] == paper_steps and sum(e["steps"] for e in run.log) == pk.step_count
    s = pk.system
    assert overlap_check(s.x, s.r, s.offsets, s.box, 5)["overlap_pairs"] == 0
    assert not hasattr(pk, "status")  # the runner, not the packer, says how a run ended


class Trace(Observer):
    def __init__(self):
        self.rho, self.rounds, self.ended, self.statuses = [], [], [], []

    def round_started(self, runner, index, rnd):
        self.rounds.append((index, rnd.name, runner.packer.step_count))

    def step(self, runner, rec):
        self.rho.append((runner.round_name, runner.packer.params["rho"]))

    def round_ended(self, runner, entry):
        self.ended.append((entry["name"], entry["outcome"], entry["steps"]))

    def finished(self, runner, status):
        self.statuses.append(str(status))


def test_ramps_budgets_and_when():
    sched = {"name": "t", "shared_budget": True, "rounds": [
        {"name": "a", "steps": 20, "stop": "steps", "rho": {"ramp": [0.4, 0.0], "steps": 10, "every": 1}},
        {"name": "skipped", "steps": 5, "when": "overlaps_left"},  # a ended by its budget, not by its stop
        {"name": "b", "steps": "50%", "stop": "steps", "rho": {"scale": 0.5}},
        {"name": "c", "steps": "rest", "stop": "steps"},
        {"name": "d", "steps": 10, "stop": "steps"}]}
    cfg = Config({**SMALL, "packing": {"max_steps": 100, "schedule": sched}})
    pk = Packer(random_walk(cfg), cfg)
    tr = Trace()
    run = Runner(pk, observers=[tr])
    assert run.run() == "not_converged"  # the last round that ran ended on its budget
    a = [v for n, v in tr.rho if n == "a"]
    np.testing.assert_allclose(a[:11], 0.4 - 0.04 * np.arange(11), atol=1e-12)  # set before each step
    assert a[11:] == [0.0] * 9  # then held at its end
    assert {v for n, v in tr.rho if n == "b"} == {0.1}  # half the run's own rho
    assert tr.ended[0] == ("a", "budget", 20)
    # b: 50 % of max_steps; c: what is left; d: nothing left of the shared budget
    assert [(n, k) for n, _o, k in tr.ended[1:]] == [("b", 50), ("c", 30)]
    assert [(e["name"], e["outcome"]) for e in run.log if e["outcome"] == "skipped"] == [("skipped", "skipped"),
                                                                                         ("d", "skipped")]
    assert pk.step_count == 100 and tr.statuses == ["not_converged"]


def test_reopen_packs_on_after_max_steps_is_raised():
    cfg = Config({**SMALL, "packing": {"max_steps": 3}})
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk)
    assert run.run() == "not_converged" and pk.step_count == 3
    with pytest.raises(RuntimeError, match="packing.max_steps = 3"):
        run.reopen()
    pk.set_params(max_steps=10000)
    run.reopen()
    assert run.run() == "converged" and pk.end_step_done


def test_end_step_anyway_on_an_unconverged_run():
    cfg = Config({**SMALL, "packing": {"max_steps": 3, "schedule": "paper"}})
    pk = Packer(random_walk(cfg), cfg)
    run = Runner(pk, auto_finish=False)
    run.run()
    assert run.finish(end_step_anyway=True) == "not_converged" and pk.end_step_done
    s = pk.system
    assert max_overlap(s.x, s.r, s.offsets, s.box)[0] == 0.0


THREE = {"name": "three", "rounds": [
    {"name": "a", "steps": 150, "stop": "steps"},
    {"name": "b", "steps": 400, "stop": "steps", "rho": {"ramp": [0.2, 0.05]}, "max_step": 0.05},
    {"name": "c", "steps": 400, "stop": "overlap", "rho": 0.0}]}
KILL = {"seed": 5, "window": {"size": 40.0}, "fibers": {"count": 50, "length": 20.0, "radius": 1.0},
        "packing": {"schedule": THREE}, "estimators": {"every": 20, "voxel_size": 2.0}}


def test_save_and_load_in_a_later_round_resumes_bit_for_bit(tmp_path, one_thread):
    cfg = Config(KILL)
    ref = Runner(Packer(random_walk(cfg), cfg))
    ref.run()

    class SaveAt(Observer):
        def step(self, runner, rec):
            if runner.packer.step_count == 333:
                runner.save(str(tmp_path / "ck.npz"))

    first = Runner(Packer(random_walk(cfg), cfg), observers=[SaveAt()])
    first.run()
    again = Runner.load(str(tmp_path / "ck.npz"), cfg)
    assert again.round_name == "b" and again.packer.step_count == 333
    assert again.run() == ref.status
    assert digest(again.packer.system) == digest(ref.packer.system)
    assert again.packer.history.to_arrays().keys() == ref.packer.history.to_arrays().keys()
    for k, v in ref.packer.history.to_arrays().items():
        assert np.array_equal(again.packer.history.to_arrays()[k], v, equal_nan=True), k
    assert again.log == ref.log


def test_resume_refuses_another_schedule(tmp_path, one_thread):
    cfg = Config(KILL)
    run = Runner(Packer(random_walk(cfg), cfg))
    run.advance(5)
    run.save(str(tmp_path / "ck.npz"))
    from engine.errors import ConfigError

    with pytest.raises(ConfigError, match="schedule"):
        Runner.load(str(tmp_path / "ck.npz"), cfg.with_values({"packing.schedule": "paper"}))


_SCRIPT = Path(sys.executable).with_name("fiberstudio")
FIBERSTUDIO = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "fiberstudio.cli"]


def test_kill9_in_a_later_round_then_resume_equals_uninterrupted(tmp_path, one_thread):
    """``fiberstudio pack --checkpoint-every 7`` killed with SIGKILL while it is in the second round of a
    schedule, then ``pack --resume``: the same state, history and rounds as a run never interrupted."""
    cfg = Config(KILL)
    ref = run_pack(cfg, tmp_path / "ref", snapshot=False)
    out = tmp_path / "run"
    out.mkdir()
    save_toml(cfg, out / "in.toml")
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    args = ["--checkpoint-every", "7", "--threads", "1", "--quiet", "--no-snapshot"]
    proc = subprocess.Popen(FIBERSTUDIO + ["pack", str(out / "in.toml"), "-o", str(out)] + args, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = out / CHECKPOINT
    t0 = time.monotonic()
    killed_at = None
    while time.monotonic() - t0 < 120 and proc.poll() is None:
        try:
            _, meta, _ = load_state(ck)
        except Exception:  # not there yet, or being replaced
            time.sleep(0.002)
            continue
        st = meta.get("runner") or {}
        if st.get("index") == 1 and st.get("round_start") is not None:
            os.kill(proc.pid, signal.SIGKILL)
            killed_at = meta["step"]
            break
        time.sleep(0.002)
    proc.wait(timeout=30)
    assert killed_at is not None and proc.returncode == -signal.SIGKILL, "did not catch it in round b"
    assert 150 < killed_at < 550
    res = subprocess.run(FIBERSTUDIO + ["pack", "--resume", str(out)] + args, env=env, capture_output=True,
                         timeout=300)
    assert res.returncode == (0 if ref.status == "converged" else 3), res.stderr.decode()
    a, _, _ = load_state(out / "state.npz")
    b, _, _ = load_state(tmp_path / "ref" / "state.npz")
    assert digest(a) == digest(b)
    assert (out / "history.csv").read_text() == (tmp_path / "ref" / "history.csv").read_text()
    rep = json.loads((out / "report.json").read_text())
    assert rep["schedule"]["rounds"] == ref.report["schedule"]["rounds"]
    assert [r["name"] for r in rep["schedule"]["rounds"]] == ["a", "b", "c"]
