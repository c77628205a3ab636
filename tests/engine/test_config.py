"""Configuration (engine/config.py), presets (engine/presets.py) and the random-walk-only mode."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.config import (
    FIELDS,
    SCHEMA,
    Config,
    apply_overrides,
    check_key,
    dumps_toml,
    load_toml,
    loads_toml,
    save_toml,
)
from engine.errors import ConfigError
from engine.presets import PRESETS, preset, preset_names

FIBERSTUDIO = str(Path(sys.executable).with_name("fiberstudio"))
SIX = ["fig1", "table1-beta0.1", "table1-beta1", "table1-beta10", "fig7-max", "chi25-iso"]
LESSONS = ["lesson-crossing", "lesson-hairpin", "lesson-fig4a", "lesson-planar"]  # engine/lessons.py


def test_defaults_are_the_papers():
    c = Config()
    # SPEC 5 names with SPEC 3 / SPEC 6 (Table I) values
    assert c.window.size == [100.0, 100.0, 100.0]
    assert c.fibers.count == 100 and c.fibers.volume_fraction is None
    assert c.fibers.length == 50.0 and c.fibers.radius == 5.0 and c.fibers.radius_mode == "fixed"
    assert c.orientation.beta == 1.0 and c.orientation.axis == "z" and c.axis == (0.0, 0.0, 1.0)
    assert c.bending.kappa1 == 10.0 and c.bending.kappa2 == 100.0
    p = c.packing
    assert p.rho == 0.2
    assert p.spring_friction == [0.05, 0.10]
    assert p.angle_friction_deg == [0.1, 0.2]
    assert p.related_path == 5
    assert p.stop_factor == 0.002 and p.stop_on == "net"
    assert p.max_steps == 10000
    assert p.max_overlap == 0.1
    assert p.end_step == "shrink"
    assert p.softshell == 1.0
    assert p.orientation_force == 0.0  # beyond the paper: off by default
    assert 0 < p.max_step <= 1.0  # a fraction of r_min (SPEC 3.5 leaves the value to us)
    # the default system is Table I's: 100 spherocylinders of l = 50, r = 5 in 100^3 (~44.5 %)
    v = math.pi * 25 * 50 + 4 / 3 * math.pi * 125
    assert 100 * v / 1e6 == pytest.approx(0.4448, abs=1e-3)


def test_schema_defaults_validate_and_have_help():
    for f in SCHEMA:
        assert f.help and f.key in FIELDS
        if f.default is not None:
            check_key(f.key, f.default)


CONFIGS = {
    "defaults": {},
    "dists": {"seed": 42, "window": {"size": [80.0, 90.0, 110.5]},
              "fibers": {"volume_fraction": 0.2, "length": {"dist": "lognormal", "mean": 30.0, "sd": 5.0},
                         "radius": {"dist": "gamma", "mean": 2.0, "sd": 0.3}, "radius_mode": "per_point",
                         "radius_correlation": 3.5},
              "orientation": {"beta": 0.25, "axis": [1.0, 2.0, 0.5]},
              "packing": {"stop_on": "strengths", "end_step": "repulsion", "spring_friction": [0.01, 0.3],
                          "softshell": 0.9, "orientation_force": 0.5}},
    "weibull": {"fibers": {"count": 3, "length": {"dist": "weibull", "shape": 2.0, "scale": 20.0},
                           "radius": {"dist": "uniform", "low": 1.0, "high": 3.0}, "radius_mode": "per_fiber"},
                "orientation": {"axis": "x"}, "estimators": {"every": 0, "voxel_size": 0.5}},
    "normal_fixed": {"fibers": {"length": {"dist": "normal", "mean": 10.0, "sd": 2.0},
                                "radius": {"dist": "fixed", "value": 2.0}}},
}


@pytest.mark.parametrize("name", list(CONFIGS) + [f"preset:{p}" for p in SIX])
def test_toml_round_trip(name, tmp_path):
    cfg = preset(name.split(":", 1)[1]) if name.startswith("preset:") else Config(CONFIGS[name])
    text = dumps_toml(cfg)
    back = loads_toml(text)
    assert back == cfg
    assert back.to_dict() == cfg.to_dict()
    p = tmp_path / "c.toml"
    save_toml(cfg, p)
    assert load_toml(p) == cfg
    assert dumps_toml(load_toml(p)) == text  # stable
    assert "seed" in text


def test_round_trip_keeps_the_choice_of_count_or_fraction():
    c = Config({"fibers": {"volume_fraction": 0.3}})
    assert c.fibers.count is None
    back = loads_toml(dumps_toml(c))
    assert back.fibers.count is None and back.fibers.volume_fraction == 0.3


def test_presets():
    assert preset_names() == SIX + LESSONS
    assert list(PRESETS) == SIX + LESSONS
    for name in SIX:
        c = preset(name)
        assert isinstance(c, Config)
    for name, beta in (("table1-beta0.1", 0.1), ("table1-beta1", 1.0), ("table1-beta10", 10.0)):
        c = preset(name)
        assert c.orientation.beta == beta
        assert (c.fibers.count, c.fibers.length, c.fibers.radius) == (100, 50.0, 5.0)
        assert (c.bending.kappa1, c.bending.kappa2) == (10.0, 100.0)
        assert c.window.size == [100.0] * 3
    assert preset("fig1").packing.max_steps == 0
    f7 = preset("fig7-max")
    assert f7.orientation.beta == 0.1
    assert (2 * 5.0 + f7.fibers.length) / (2 * f7.fibers.radius) == pytest.approx(9.0)  # aspect ratio 9
    c25 = preset("chi25-iso")
    r, ln = c25.fibers.radius, c25.fibers.length
    assert (2 * r + ln) / (2 * r) == pytest.approx(25.0, rel=1e-3)
    assert math.pi * r * r * ln + 4 / 3 * math.pi * r**3 == pytest.approx(5000.0, rel=1e-3)  # 0.005 s^3
    with pytest.raises(ConfigError) as e:
        preset("table2")
    assert e.value.key == "preset"


def test_cli_presets_lists_all_six():
    res = subprocess.run([FIBERSTUDIO, "presets"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    names = [line.split()[0] for line in res.stdout.splitlines() if line.strip()]
    assert names == SIX + LESSONS


# ----------------------------------------------------------------------------------------------------------------
# bad values name their key


@pytest.mark.parametrize("doc, key", [
    ({"packing": {"rho": 1.5}}, "packing.rho"),
    ({"packing": {"rho": "a"}}, "packing.rho"),
    ({"packing": {"rho": True}}, "packing.rho"),
    ({"packing": {"related_path": 2.5}}, "packing.related_path"),
    ({"packing": {"stop_on": "strength"}}, "packing.stop_on"),
    ({"packing": {"spring_friction": [0.2, 0.1]}}, "packing.spring_friction"),
    ({"packing": {"nope": 1}}, "packing.nope"),
    ({"nope": {"a": 1}}, "nope"),
    ({"window": 3}, "window"),
    ({"window": {"size": [1.0, 2.0]}}, "window.size"),
    ({"window": {"size": 10.0}}, "window.size"),  # too small for r = 5
    ({"fibers": {"count": 5, "volume_fraction": 0.1}}, "fibers.volume_fraction"),
    ({"fibers": {"count": -1}}, "fibers.count"),
    ({"fibers": {"length": {"dist": "cauchy"}}}, "fibers.length.dist"),
    ({"fibers": {"length": {"mean": 3.0}}}, "fibers.length.dist"),
    ({"fibers": {"length": {"dist": "normal", "mean": 3.0}}}, "fibers.length.sd"),
    ({"fibers": {"length": {"dist": "normal", "mean": 3.0, "sd": 1.0, "shape": 2.0}}}, "fibers.length.shape"),
    ({"fibers": {"radius": {"dist": "uniform", "low": 3.0, "high": 2.0}, "radius_mode": "per_fiber"}},
     "fibers.radius.high"),
    ({"fibers": {"radius": {"dist": "normal", "mean": 3.0, "sd": 1.0}}}, "fibers.radius_mode"),
    ({"seed": -1}, "seed"),
    ({"seed": 2**63}, "seed"),
    ({"orientation": {"axis": "w"}}, "orientation.axis"),
    ({"orientation": {"axis": [0, 0, 0]}}, "orientation.axis"),
    ({"orientation": {"beta": 0.0}}, "orientation.beta"),
    ({"orientation": {"beta": float("nan")}}, "orientation.beta"),
    ({"bending": {"kappa1": float("inf")}}, "bending.kappa1"),
    # integers too large for a float (TOML allows them) are bad values, not crashes
    ({"packing": {"rho": 10**400}}, "packing.rho"),
    ({"seed": 10**400}, "seed"),
    ({"window": {"size": [10**400, 1.0, 1.0]}}, "window.size"),
    ({"orientation": {"axis": [10**400, 0, 0]}}, "orientation.axis"),
    ({"fibers": {"length": {"dist": "normal", "mean": 10**400, "sd": 1}}}, "fibers.length.mean"),
    ({"fibers": {"length": {"dist": ["normal"]}}}, "fibers.length.dist"),
    # shrink takes half the accepted overlap (up to max_overlap r_min) off a radius: it must stay positive
    ({"packing": {"max_overlap": 2.5}}, "packing.max_overlap"),
    ({"packing": {"max_overlap": 2.1, "softshell": 1.04}}, "packing.max_overlap"),
])
def test_bad_values_name_the_key(doc, key):
    with pytest.raises(ConfigError) as e:
        Config(doc)
    assert e.value.key == key
    assert e.value.reason
    assert key in str(e.value)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError) as e:
        loads_toml("[packing\nrho = 1", name="x.toml")
    assert e.value.key == "x.toml" and "TOML" in e.value.reason
    with pytest.raises(ConfigError) as e:
        loads_toml("seed = " + "9" * 5000, name="big.toml")  # beyond Python's int-string limit
    assert e.value.key == "big.toml"
    with pytest.raises(ConfigError) as e:
        load_toml(tmp_path / "missing.toml")
    assert e.value.key == str(tmp_path / "missing.toml") and "not found" in e.value.reason
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError):
        load_toml(tmp_path / "bin.toml")


def test_large_accepted_overlaps_need_an_end_step_other_than_shrink():
    assert Config({"packing": {"max_overlap": 2.0}}).packing.max_overlap == 2.0  # r' > r_min - r_min = 0
    assert Config({"packing": {"max_overlap": 2.1, "softshell": 1.05}}).packing.max_overlap == 2.1
    assert Config({"packing": {"max_overlap": 10.0, "end_step": "repulsion"}}).packing.max_overlap == 10.0
    with pytest.raises(ConfigError, match="end_step = 'shrink'"):
        Config({"packing": {"max_overlap": 10.0}})


def test_overrides():
    c = apply_overrides(Config(), ["packing.rho=0.3", "packing.end_step=repulsion", "fibers.volume_fraction=0.2",
                                   "seed=9", "fibers.length={dist='normal', mean=20.0, sd=2.0}",
                                   "window.size=[100, 110, 120]"])
    assert c.packing.rho == 0.3 and c.packing.end_step == "repulsion"
    assert c.fibers.volume_fraction == 0.2 and c.fibers.count is None
    assert c.seed == 9 and c.window.size == [100.0, 110.0, 120.0]
    assert c.fibers.length == {"dist": "normal", "mean": 20.0, "sd": 2.0}
    c2 = apply_overrides(c, ["fibers.length.mean=25", "fibers.count=7"])
    assert c2.fibers.length["mean"] == 25.0 and c2.fibers.count == 7 and c2.fibers.volume_fraction is None
    for bad, key in (["packing.rho=7"], "packing.rho"), (["packing.rhoo=0.1"], "packing.rhoo"), \
                    (["norho"], "norho"), (["fibers.length.mean=3"], "fibers.length.mean"), \
                    (["fibers.radius.dist=normal"], "fibers.radius.dist"):
        with pytest.raises(ConfigError) as e:
            apply_overrides(Config(), bad)
        assert e.value.key == key


def test_attribute_writes_are_validated():
    c = Config()
    c.packing.rho = 0.5
    assert c.packing.rho == 0.5
    with pytest.raises(ConfigError) as e:
        c.packing.rho = -1.0
    assert e.value.key == "packing.rho"
    with pytest.raises(ConfigError):
        c.seed = -3


# ----------------------------------------------------------------------------------------------------------------
# max_steps = 0: random walk only


def test_max_steps_zero_is_random_walk_only(tmp_path):
    from engine.randomwalk import random_walk

    cfg_path = tmp_path / "rw.toml"
    cfg_path.write_text(
        'seed = 11\n[window]\nsize = 30.0\n[fibers]\ncount = 6\nlength = 12.0\nradius = 1.5\n'
        '[packing]\nmax_steps = 0\n[estimators]\nvoxel_size = 1.0\n', encoding="utf-8")
    out = tmp_path / "out"
    res = subprocess.run([FIBERSTUDIO, "pack", str(cfg_path), "-o", str(out), "--quiet", "--no-snapshot"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    import json

    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "random_walk" and rep["steps"] == 0
    ref = random_walk(load_toml(out / "config.toml"))
    with np.load(out / "state.npz") as z:
        assert z["x"].tobytes() == ref.x.tobytes()
        assert z["r"].tobytes() == ref.r.tobytes()
        assert z["offsets"].tolist() == ref.offsets.tolist()


def test_a_voxel_wider_than_half_the_window_is_refused():
    """A 1e6 voxel side measured a volume fraction of 0 (and the note blamed the springs). A coarse image in a
    large window stays allowed (two fibers in a window of 1e4 with voxels of 100)."""
    Config({"window": {"size": [20.0, 30.0, 40.0]}, "estimators": {"voxel_size": 10.0}})
    Config({"window": {"size": 1e4}, "fibers": {"count": 2}, "estimators": {"voxel_size": 100.0}})
    for h in (10.01, 1e6):
        with pytest.raises(ConfigError) as e:
            Config({"window": {"size": [20.0, 30.0, 40.0]}, "estimators": {"voxel_size": h}})
        assert e.value.key == "estimators.voxel_size" and "half the smallest window side (20)" in e.value.reason


def test_overrides_that_exclude_each_other_or_have_no_key_are_refused():
    from engine.config import apply_overrides

    with pytest.raises(ConfigError) as e:
        apply_overrides(Config(), ["fibers.count=10", "fibers.volume_fraction=0.2"])
    assert e.value.key == "fibers.volume_fraction" and "not both" in e.value.reason
    with pytest.raises(ConfigError) as e:
        apply_overrides(Config(), ["orientation.tensor=[[0.5,0,0],[0,0.5,0],[0,0,0]]", "orientation.beta=2"])
    assert e.value.key == "orientation.beta"
    with pytest.raises(ConfigError) as e:
        apply_overrides(Config(), ["=5"])
    assert "key is empty" in e.value.reason
    # one of them alone still switches the configuration over (as the GUI and sweeps do)
    assert apply_overrides(Config(), ["fibers.volume_fraction=0.2"]).fibers.count is None
