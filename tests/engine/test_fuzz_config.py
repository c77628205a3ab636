"""Fuzzing the configuration (hypothesis): any input gives a Config or a ConfigError naming a real key.

Bounded: ~100 examples per in-process property, a few CLI subprocesses, no
example database on disk (``database=None``).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numba
import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, Phase, given, reject, settings
from hypothesis import strategies as st

from engine.config import DIST_PARAMS, FIELDS, GROUPS, SCHEMA, Config, apply_overrides, dumps_toml, loads_toml
from engine.errors import ConfigError

FIBERSTUDIO = str(Path(sys.executable).with_name("fiberstudio"))
FAST = settings(max_examples=100, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

ALL_DIST_PARAMS = sorted({p for ps in DIST_PARAMS.values() for p in ps} | {"dist"})
DIST_FIELDS = [f.key for f in SCHEMA if f.kind == "dist"]
KNOWN = set(FIELDS) | set(GROUPS) | {"config"} | {f"{k}.{p}" for k in DIST_FIELDS for p in ALL_DIST_PARAMS}
# the keys of a schedule table of one's own (packing.schedule.name, .rounds, .rounds[i].steps, ...)
SCHEDULE_KEYS = {"name", "title", "shared_budget", "overrides", "rounds"}
ROUND_KEYS = {"name", "steps", "stop", "target", "stall", "min_steps", "when"} | {
    k.split(".", 1)[1] for k in FIELDS if k.startswith("packing.")}

# ----------------------------------------------------------------------------------------------------------------
# strategies

small_text = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_.-XYZ ", max_size=8)
junk_scalar = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([10**400, -(10**400), 2**63, 2**63 - 1, -1, 0]),
    st.floats(allow_nan=True, allow_infinity=True),
    small_text,
)
junk = st.recursive(junk_scalar, lambda c: st.one_of(st.lists(c, max_size=4),
                                                     st.dictionaries(small_text, c, max_size=3)), max_leaves=6)


def near_range(f):
    lo = -10.0 if f.lo is None else float(f.lo)
    hi = 1e3 if f.hi is None else float(min(f.hi, 1e6))
    return st.one_of(st.floats(min_value=lo, max_value=hi, allow_nan=False),
                     st.sampled_from([lo, hi, lo - 1e-9, hi * (1 + 1e-12) + 1e-12, 0.0, 1.0]))


def dist_table():
    return st.builds(
        lambda name, params, extra: {"dist": name, **params, **extra},
        st.sampled_from(list(DIST_PARAMS) + ["cauchy", ""]),
        st.dictionaries(st.sampled_from(ALL_DIST_PARAMS[1:]),
                        st.one_of(st.floats(min_value=-1.0, max_value=20.0), junk_scalar), max_size=3),
        st.one_of(st.just({}), st.dictionaries(small_text, junk_scalar, max_size=1)),
    )


def schedule_table():
    """A schedule table of one's own: mostly sensible rounds, with bad keys and values mixed in."""
    rnd = st.fixed_dictionaries(
        {"steps": st.one_of(st.integers(-2, 40), st.sampled_from(["max_steps", "rest", "all"]), junk_scalar)},
        optional={"name": st.one_of(small_text, junk_scalar),
                  "stop": st.sampled_from(["net", "overlap", "steps", "never"]),
                  "target": st.one_of(st.floats(-1, 12), junk_scalar),
                  "rho": st.one_of(st.floats(-0.5, 1.5), st.just({"scale": 0.1}), st.just({"ramp": [0.2, 0.0]}),
                                   junk_scalar),
                  "max_step": st.one_of(st.sampled_from(["floor", "ceiling"]), st.floats(-1, 2)),
                  "when": st.sampled_from(["always", "not_converged", "not_accepted", "sometimes"]),
                  "stall": st.one_of(st.booleans(), junk_scalar),
                  "bogus": junk_scalar})
    return st.fixed_dictionaries({"rounds": st.one_of(st.lists(rnd, min_size=0, max_size=3), junk)},
                                  optional={"name": st.one_of(small_text, junk_scalar),
                                            "shared_budget": st.one_of(st.booleans(), junk_scalar),
                                            "overrides": st.one_of(st.just({"related_path": 3}), junk)})


def value_for(f):
    k = f.kind
    if k in ("float", "optfloat"):
        good = near_range(f)
    elif k in ("int", "optint", "seed"):
        good = st.integers(min_value=-5, max_value=int(min(f.hi or 100, 10**6)) + 5)
    elif k == "str":
        good = st.sampled_from(list(f.choices) + ["", "Net", "strenghts"])
    elif k == "vec3":
        good = st.one_of(near_range(f), st.lists(near_range(f), min_size=2, max_size=4))
    elif k == "pair":
        good = st.lists(near_range(f), min_size=1, max_size=3)
    elif k == "dist":
        good = st.one_of(near_range(f), dist_table())
    elif k == "axis":
        good = st.one_of(st.sampled_from(["x", "y", "z", "w", "Z"]),
                         st.lists(st.floats(min_value=-2, max_value=2), min_size=2, max_size=4))
    elif k == "schedule":
        good = st.one_of(st.sampled_from(list(f.choices) + ["", "Auto", "papers"]), schedule_table())
    elif k == "tensor":
        row = st.lists(st.one_of(st.floats(min_value=-0.5, max_value=1.5), junk_scalar), min_size=2, max_size=4)
        good = st.one_of(st.just([[1 / 3, 0, 0], [0, 1 / 3, 0], [0, 0, 1 / 3]]), st.lists(row, min_size=2, max_size=4))
    else:  # pragma: no cover
        raise AssertionError(k)
    return st.one_of(good, good, junk)


@st.composite
def documents(draw, allow_none: bool = True):
    doc: dict = {}
    for f in SCHEMA:
        if draw(st.integers(0, 3)) == 0:  # about a quarter of the keys set
            v = draw(value_for(f))
            if v is None and not allow_none:
                continue
            parts = f.key.split(".")
            if len(parts) == 1:
                doc[parts[0]] = v
            else:
                doc.setdefault(parts[0], {})[parts[1]] = v
    if draw(st.integers(0, 9)) == 0:  # an unknown key or table
        where = draw(st.sampled_from(list(GROUPS) + ["top"]))
        name = draw(st.text(alphabet="abcxyz_", min_size=1, max_size=6))
        if where == "top":
            doc[name] = draw(junk)
        elif isinstance(doc.get(where, {}), dict):
            doc.setdefault(where, {})[name] = draw(junk)
    if draw(st.integers(0, 19)) == 0:  # a table that is not a table
        doc[draw(st.sampled_from(list(GROUPS)))] = draw(junk_scalar)
    return doc


def paths(d, prefix=""):
    out = set()
    if isinstance(d, dict):
        for k, v in d.items():
            key = f"{prefix}{k}"
            out.add(key)
            out |= paths(v, key + ".")
    elif isinstance(d, list) and prefix:
        for i, v in enumerate(d):
            key = f"{prefix[:-1]}[{i}]"
            out.add(key)
            out |= paths(v, key + ".")
    return out


def schedule_key(key: str) -> bool:
    """A key inside packing.schedule that the schedule's layout names (a missing required one included)."""
    import re

    m = re.fullmatch(r"packing\.schedule\.(?:overrides\.(\w+)|(\w+)|rounds\[\d+\](?:\.(\w+(?:\.\w+)?))?)", key)
    if not m:
        return False
    over, top, rnd = m.groups()
    if over is not None:  # an override's key: named as the document has it
        return True
    if top is not None:
        return top in SCHEDULE_KEYS
    return rnd is None or rnd.split(".")[0] in ROUND_KEYS


def check_error(e: ConfigError, doc, name=None):
    assert isinstance(e.key, str) and e.key
    ok = e.key in KNOWN or e.key in paths(doc) or e.key == name or schedule_key(e.key)
    assert ok, f"ConfigError names {e.key!r}, which is neither a schema key nor a key of the document"
    assert isinstance(e.reason, str) and e.reason
    assert "\n" not in e.reason or e.key == name
    str(e)  # formatting never fails


def config_or_error(doc, name=None):
    """Config(doc), or loads_toml(doc) when a file name is given; a ConfigError must name a real key."""
    if name is not None:
        try:
            parsed = tomllib.loads(doc)
        except (tomllib.TOMLDecodeError, ValueError):
            parsed = None
    try:
        cfg = Config(doc) if name is None else loads_toml(doc, name=name)
    except ConfigError as e:
        if name is not None and parsed is None:
            assert e.key == name  # not TOML: the error names the file
        check_error(e, doc if name is None else (parsed or {}), name)
        return None
    assert name is None or parsed is not None
    return cfg


# ----------------------------------------------------------------------------------------------------------------
# in-process properties


@FAST
@given(documents())
def test_random_documents(doc):
    cfg = config_or_error(doc)
    if cfg is not None:
        # a valid config survives TOML and revalidation unchanged
        assert loads_toml(dumps_toml(cfg)) == cfg
        assert Config(cfg.to_dict()) == cfg


@FAST
@given(st.sampled_from(SCHEMA), junk)
def test_every_key_with_random_values(f, value):
    parts = f.key.split(".")
    doc = {parts[0]: value} if len(parts) == 1 else {parts[0]: {parts[1]: value}}
    if f.key == "fibers.count" and value is None:
        doc["fibers"]["volume_fraction"] = 0.1
    cfg = config_or_error(doc)
    if cfg is not None:
        assert loads_toml(dumps_toml(cfg)) == cfg


@FAST
@given(documents(allow_none=False), st.integers(0, 2), st.integers(0, 400), st.text(max_size=5))
def test_random_toml_text(doc, mutation, pos, insert):
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        text = json.dumps(doc, default=str)
    if mutation == 1:
        text = text[:pos] + insert + text[pos:]
    elif mutation == 2:
        text = text[:pos] + text[pos + len(insert) + 1:]
    config_or_error(text, name="fuzz.toml")


@FAST
@given(st.lists(st.tuples(st.sampled_from(sorted(KNOWN) + ["nope", "packing.nope", "", "fibers.length.x"]),
                          st.text(max_size=12)), min_size=1, max_size=3))
def test_random_overrides(items):
    base = Config({"fibers": {"length": {"dist": "normal", "mean": 20.0, "sd": 2.0}}})
    try:
        cfg = apply_overrides(base, [f"{k}={v}" for k, v in items])
    except ConfigError as e:
        assert e.key in KNOWN or e.key in {k for k, _ in items} or "=" in e.key, e.key
    else:
        assert loads_toml(dumps_toml(cfg)) == cfg


# ----------------------------------------------------------------------------------------------------------------
# tiny valid configs run a few packing steps


@st.composite
def tiny_valid(draw):
    w = [draw(st.floats(8.0, 20.0)) for _ in range(3)]
    soft = draw(st.floats(0.5, 1.3))
    rmax = min(w) / (4.0 * soft) * 0.9
    r = draw(st.floats(0.3, min(1.5, rmax)))
    mode = draw(st.sampled_from(["fixed", "per_fiber", "per_point"]))
    if mode == "fixed":
        radius = r
    else:
        radius = draw(st.sampled_from([{"dist": "uniform", "low": 0.5 * r, "high": r},
                                       {"dist": "gamma", "mean": 0.6 * r, "sd": 0.05 * r},
                                       {"dist": "normal", "mean": 0.7 * r, "sd": 0.05 * r}]))
    length = draw(st.one_of(st.floats(0.01, 12.0),
                            st.just({"dist": "lognormal", "mean": 5.0, "sd": 2.0}),
                            st.just({"dist": "weibull", "shape": 1.5, "scale": 4.0})))
    fibers = {"length": length, "radius": radius, "radius_mode": mode,
              "radius_correlation": draw(st.floats(0.01, 100.0))}
    if draw(st.booleans()):
        fibers["count"] = draw(st.integers(0, 5))
    else:
        fibers["volume_fraction"] = draw(st.floats(0.0, 0.05))
    return {
        "seed": draw(st.integers(0, 2**63 - 1)),
        "window": {"size": w},
        "fibers": fibers,
        "orientation": {"beta": draw(st.floats(1e-3, 1e3)),
                        "axis": draw(st.one_of(st.sampled_from(["x", "y", "z"]),
                                               st.just([0.3, -1.0, 2.0])))},
        "bending": {"kappa1": draw(st.floats(0.0, 1e6)), "kappa2": draw(st.floats(0.0, 1e6))},
        "packing": {"rho": draw(st.floats(0.0, 1.0)), "softshell": soft,
                    "related_path": draw(st.integers(0, 8)), "max_step": draw(st.floats(0.01, 2.0)),
                    "stop_on": draw(st.sampled_from(["net", "strengths"])),
                    "end_step": draw(st.sampled_from(["shrink", "repulsion", "none"])),
                    "orientation_force": draw(st.sampled_from([0.0, 0.5])), "max_steps": 4},
        "estimators": {"every": draw(st.integers(0, 2)), "voxel_size": max(w) / 12},
    }


@settings(max_examples=40, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(tiny_valid())
def test_tiny_valid_configs_pack(doc):
    from engine.packer import Packer
    from engine.randomwalk import random_walk
    from engine.report import build_report
    from engine.runner import Runner

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        cfg = Config(doc)
        s = random_walk(cfg)
        assert np.isfinite(s.x).all() and np.all(s.r > 0)
        pk = Packer(s, cfg)
        run = Runner(pk)
        status = run.run()
        assert status in ("converged", "not_converged", "overlap_too_large"), status
        assert np.isfinite(pk.system.x).all() and np.isfinite(pk.system.r).all()
        rep = build_report(run)
        json.dumps(rep, allow_nan=False)
        assert all(math.isfinite(v) for v in pk.history.total)
    finally:
        numba.set_num_threads(old)


# ----------------------------------------------------------------------------------------------------------------
# a few CLI runs on generated bad configs


@st.composite
def bad_toml_documents(draw):
    """TOML text that parses but is refused by the config, with the key the refusal names."""
    doc = draw(documents(allow_none=False))
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        reject()
    try:
        loads_toml(text, name="x")
    except ConfigError as e:
        if e.key != "x":
            return text, e.key
    reject()


@settings(max_examples=1, deadline=None, database=None, derandomize=True, phases=[Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.function_scoped_fixture])
@given(st.lists(bad_toml_documents(), min_size=5, max_size=5))
def test_cli_on_generated_bad_configs(tmp_path, cases):
    procs = []
    for i, (text, key) in enumerate(cases):
        p = tmp_path / f"bad{i}.toml"
        p.write_text(text, encoding="utf-8")
        procs.append((key, subprocess.Popen([FIBERSTUDIO, "pack", str(p), "-o", str(tmp_path / f"out{i}"), "--quiet",
                                             "--no-snapshot"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                            text=True)))
    for key, proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 2, err
        assert "Traceback" not in err
        lines = err.splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith(f"error: {key}:"), (key, lines[0])


@pytest.mark.parametrize("doc", [
    {"packing": {"rho": 10**400}},
    {"fibers": {"length": {"dist": ["normal"]}}},
    {"orientation": {"axis": [10**400, 1, 1]}},
])
def test_known_crashers_are_config_errors(doc):
    # found by the fuzzer before the fix: OverflowError / TypeError instead of ConfigError
    with pytest.raises(ConfigError):
        Config(doc)
