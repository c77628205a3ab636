"""Smoke tests of the benchmark suite's entry points (the figures themselves are measured by `make bench`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from benchmarks.bench_engine import protocol_figure
from engine.config import Config
from engine.packer import Packer
from engine.randomwalk import random_walk

ROOT = Path(__file__).resolve().parent.parent


def test_step_command_prints_the_documented_json(tmp_path):
    cfg = Config({"seed": 2, "window": {"size": 30.0}, "fibers": {"count": 20, "length": 10.0, "radius": 1.0},
                  "estimators": {"every": 0}})
    pk = Packer(random_walk(cfg), cfg)
    pk.save(str(tmp_path / "s.npz"))
    out = subprocess.run([sys.executable, "-m", "benchmarks", "step", "--state", str(tmp_path / "s.npz"),
                          "--steps", "3", "--json"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["n_balls"] == pk.system.n_balls
    assert res["ns_per_ball_step"] > 0


def test_protocol_figure_reports_an_accepted_packing():
    """The protocol figure of the README (``orient`` on table1-beta1) is a real, accepted packing."""
    c = protocol_figure("table1-beta1", "orient")
    assert c["status"] == "converged"
    assert 0 < c["steps"] < 10_000 and c["s"] > 0
    assert 0.40 < c["volume_fraction"] < 0.48
