"""Fuzzing the file readers through the command line (hypothesis): bad files give exit 2 and one line.

Readers: the state ``.npz`` (``pack --resume OUT`` on a damaged ``OUT/checkpoint.npz``, ``render STATE``,
``export STATE``), the config TOML (``pack BAD.toml -o OUT``), the sweep TOML (``sweep BAD.toml -o OUT``)
and the fit inputs (``fit BAD.csv|BAD.vtp``). Damage: truncations, flipped bits, random bytes; for ``.npz`` files also
arrays of a wrong dtype or shape, NaN and inf, missing arrays and broken metadata; for TOML, NaN, inf and
wrong types in real keys; for centre-line CSVs, NaN, inf and text in the number columns.

Every damaged file must be a *bad* file. Byte damage that leaves every array of the ``.npz`` equal (a flipped
bit in a zip time stamp) and TOML damage that leaves a valid configuration (a truncation at a line end) are
discarded: the first by comparing with numpy's own reading, the second with ``tomllib`` and the config
validation. For each remaining case: exit code 2, exactly one line on stderr that starts with ``error: ``
and names the file (for a TOML file that parses, the config or sweep key at fault instead, which is the
project's one-line convention ``error: <key>: <reason>``), no traceback, and every file already in the output
folder byte for byte as before (no file added or removed).

Bounded: 30-40 examples per property, in-process, no example database on disk.
"""

from __future__ import annotations

import io
import json
import shutil
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from engine.config import FIELDS, Config, dumps_toml, loads_toml
from engine.errors import ConfigError
from fiberstudio.cli import main
from fiberstudio.jobs.pack import run_pack
from fiberstudio.jobs.sweep import loads_sweep

FUZZ = settings(max_examples=40, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])
FEW = settings(FUZZ, max_examples=30)

CFG = {"seed": 2, "window": {"size": 20.0}, "fibers": {"count": 10, "length": 8.0, "radius": 1.5},
       "packing": {"max_steps": 40}, "estimators": {"every": 5, "voxel_size": 1.0}}
SWEEP = """seeds = 2
[base]
window.size = 20.0
fibers = { count = 6, length = 8.0, radius = 1.5 }
packing.max_steps = 50
estimators = { every = 0, voxel_size = 1.0 }

[grid]
"orientation.beta" = [0.5, 2.0]

[pack]
checkpoint_every = 10
"""
# the sweep keys a parsed-but-invalid sweep file may be refused at
SWEEP_KEYS = {"preset", "base", "grid", "zip", "seeds", "pack", "sweep"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A pack folder with a checkpoint before the end: config.toml, checkpoint.npz, state.npz, report, history."""
    d = tmp_path_factory.mktemp("run") / "out"
    res = run_pack(Config(CFG), d, checkpoint_every=5, snapshot=False)
    assert (d / "checkpoint.npz").exists() and res.report["steps"] > 5
    return d


@pytest.fixture(scope="module")
def arrays(run_dir) -> dict[str, np.ndarray]:
    with np.load(run_dir / "checkpoint.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture
def fresh(tmp_path_factory, run_dir):
    """A new copy of the pack folder for each example."""
    def make() -> Path:
        d = tmp_path_factory.mktemp("case") / "out"
        shutil.copytree(run_dir, d)
        return d
    return make


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _unknown_key(capsys) -> str | None:
    """The key of an ``error: <key>: unknown key ...`` line on stderr (left there for ``_one_error_line``)."""
    cap = capsys.readouterr()
    sys.stderr.write(cap.err)
    sys.stdout.write(cap.out)
    first = next((ln for ln in cap.err.splitlines() if ln.strip()), "")
    parts = first.split(": ", 2)
    if len(parts) == 3 and parts[0] == "error" and parts[2].startswith("unknown"):
        return parts[1]
    return None


def _one_error_line(capsys, code: int, names: tuple[str, ...]) -> str:
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and "Traceback" not in cap.out, cap.err
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code == 2, (code, cap.err, cap.out)
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("error: "), lines[0]
    assert any(n in lines[0] for n in names), (lines[0], names)
    return lines[0]


# ------------------------------------------------------------------------------------------------ strategies
@st.composite
def byte_damage(draw, data: bytes) -> bytes:
    """Truncated, bit-flipped, overwritten, or random bytes."""
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "random", "empty"]))
    if kind == "truncate":
        return data[:draw(st.integers(0, len(data) - 1))]
    if kind == "flip":
        b = bytearray(data)
        for pos, bit in draw(st.lists(st.tuples(st.integers(0, len(b) - 1), st.integers(0, 7)), min_size=1,
                                      max_size=8)):
            b[pos] ^= 1 << bit
        return bytes(b)
    if kind == "overwrite":
        start = draw(st.integers(0, len(data) - 1))
        junk = draw(st.binary(min_size=1, max_size=64))
        return data[:start] + junk + data[start + len(junk):]
    if kind == "random":
        return draw(st.binary(min_size=1, max_size=4096))
    return b""


REQUIRED = ("x", "r", "offsets", "box")
HIST = ("hist_step", "hist_total", "hist_overlap_pairs", "rec_step", "rec_kappa1")
BAD_DTYPES = ("int64", "bool", "complex128", "U4", "S4")
NONFINITE = (float("nan"), float("inf"), float("-inf"))
# metadata values of the wrong type or range (each key is read back on resume)
BAD_META = {
    "step": [-1, 1.5, "3", True, None, [1]],
    "seed": [-1, 2**64, "x", 1.5, False],
    "status": ["bogus", 3, None],
    "converged": ["yes", 1, None],
    "end_step_done": ["no", 0.0],
    "seconds": [-1.0, "fast", float("nan"), float("inf")],
    # (a config_toml that parses but holds a bad value is reported by its key, the checkpoint not named: pack's
    # resume check reads it; see the module docstring)
    "config_toml": [5, ["a"], "[packing\nrho = "],
    "runner": [5, "x", [1, 2], True],
}
BAD_RUNNER = {"index": [-1, "0", 1.5, None], "round_start": ["0", -3, 2.5], "base": [1, "x", [1]],
              "log": [3, "x"], "status": ["bogus", 7], "round_params": [3, "x"], "applied": [[1], "x"],
              "last_converged": ["x", 2], "reopened": ["x", 3], "schedule": [3, "x", [1]]}


@st.composite
def array_damage(draw, arrays: dict[str, np.ndarray]) -> tuple[str, dict[str, np.ndarray]]:
    """A copy of ``arrays`` with one change that makes it a bad state file, and what was changed."""
    a = {k: v.copy() for k, v in arrays.items()}
    n = a["x"].shape[0]
    kind = draw(st.sampled_from(["drop", "dtype", "shape", "nonfinite", "values", "meta", "runner"]))
    if kind == "drop":
        # (a missing estimator column, rec_kappa1 say, is an older file's layout, and arrays named hist_* without
        # hist_step are further arrays of the file, not a history: neither is damage)
        key = draw(st.sampled_from([*REQUIRED, "hist_total", "hist_overlap_pairs"]))
        del a[key]
    elif kind == "dtype":
        key = draw(st.sampled_from([*REQUIRED, *HIST]))
        dt = draw(st.sampled_from(BAD_DTYPES if key != "offsets" else ("float64", "bool", "complex128", "U4")))
        if key in ("box", "hist_step", "hist_overlap_pairs", "rec_step") and dt == "int64":
            dt = "U4"  # integers are good numbers there (a window of integer sides; step counts)
        a[key] = a[key].astype(dt)
    elif kind == "shape":
        key, how = draw(st.sampled_from([("x", "cols"), ("x", "3d"), ("x", "flat"), ("x", "short"), ("r", "short"),
                                         ("r", "2d"), ("offsets", "short"), ("offsets", "2d"), ("box", "short"),
                                         ("box", "2d"), ("hist_step", "short"), ("hist_total", "2d"),
                                         ("rec_kappa1", "short")]))
        v = a[key]
        a[key] = {"cols": lambda: v[:, :2], "3d": lambda: v[:, :, None], "flat": lambda: v.ravel(),
                  "short": lambda: v[:-1], "2d": lambda: v[:, None]}[how]()
    elif kind == "nonfinite":
        key = draw(st.sampled_from(["x", "r", "box", "hist_step", "rec_step"]))
        v = a[key].astype(np.float64)
        flat = v.reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = draw(st.sampled_from(NONFINITE))
        a[key] = v
    elif kind == "values":
        key, what = draw(st.sampled_from([("r", "zero"), ("r", "negative"), ("box", "zero"), ("box", "negative"),
                                          ("offsets", "decreasing"), ("offsets", "end"), ("offsets", "start")]))
        v = a[key]
        if what == "zero":
            v[draw(st.integers(0, v.size - 1))] = 0.0
        elif what == "negative":
            v[draw(st.integers(0, v.size - 1))] = -1.0
        elif what == "decreasing":
            v[1], v[2] = v[2], v[1]
        elif what == "end":
            v[-1] = n + draw(st.integers(1, 5))
        else:
            v[0] = draw(st.integers(1, 3))
    elif kind == "meta":
        meta = json.loads(str(a["meta_json"]))
        how = draw(st.sampled_from(["text", "not_object", "value", "dtype"]))
        if how == "text":
            a["meta_json"] = np.array(draw(st.text(max_size=40)).replace("{", "(") + "{")
        elif how == "not_object":
            a["meta_json"] = np.array(draw(st.sampled_from(["[1, 2]", "3", "null", '"x"', "true"])))
        elif how == "dtype":
            a["meta_json"] = np.array(draw(st.sampled_from([[1, 2], 3.5])))
        else:
            key = draw(st.sampled_from(sorted(BAD_META)))
            meta[key] = draw(st.sampled_from(BAD_META[key]))
            a["meta_json"] = np.array(json.dumps(meta))
        key = f"meta_json ({how})"
    else:
        meta = json.loads(str(a["meta_json"]))
        key = draw(st.sampled_from(sorted(BAD_RUNNER)))
        meta["runner"][key] = draw(st.sampled_from(BAD_RUNNER[key]))
        a["meta_json"] = np.array(json.dumps(meta))
        key = f"runner.{key}"
    return f"{kind}: {key}", a


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _same_arrays(data: bytes, ref: dict[str, np.ndarray]) -> bool:
    """Whether numpy reads exactly the reference arrays from ``data`` (byte damage that changed nothing)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            got = {k: z[k] for k in z.files}
    except Exception:
        return False
    return got.keys() == ref.keys() and all(got[k].dtype == ref[k].dtype and np.array_equal(got[k], ref[k])
                                            for k in ref)


def _damaged_npz(draw, arrays: dict[str, np.ndarray], original: bytes) -> tuple[str, bytes]:
    if draw(st.booleans()):
        data = draw(byte_damage(original))
        assume(not _same_arrays(data, arrays))
        return "bytes", data
    what, bad = draw(array_damage(arrays))
    return what, _npz_bytes(bad)


# ------------------------------------------------------------------------------------------------ the state
@FUZZ
@given(data=st.data())
def test_resume_from_a_damaged_checkpoint(data, fresh, arrays, capsys):
    d = fresh()
    ck = d / "checkpoint.npz"
    what, bad = _damaged_npz(data.draw, arrays, ck.read_bytes())
    ck.write_bytes(bad)
    before = _files(d)
    code = main(["pack", "--resume", str(d), "--quiet", "--no-snapshot"])
    _one_error_line(capsys, code, (str(ck),))
    assert _files(d) == before, what


@FEW
@given(data=st.data())
def test_render_and_export_of_a_damaged_state(data, fresh, arrays, capsys):
    d = fresh()
    state = d / "state.npz"
    what, bad = _damaged_npz(data.draw, arrays, (d / "checkpoint.npz").read_bytes())
    state.write_bytes(bad)
    img = d / "pictures"
    img.mkdir()
    (img / "view.png").write_bytes(b"an old picture")
    (img / "f.vtp").write_bytes(b"an old mesh")
    before = _files(d)
    code = main(["render", str(state), "-o", str(img / "view.png"), "--size", "64", "48"])
    _one_error_line(capsys, code, (str(state),))
    code = main(["export", str(state), "--vtp", str(img / "f.vtp"), "--tiff", str(img / "f.tif")])
    _one_error_line(capsys, code, (str(state),))
    assert _files(d) == before, what


# ----------------------------------------------------------------------------------------------- config TOML
FLOAT_KEYS = sorted(k for k, f in FIELDS.items() if f.kind in ("float", "optfloat", "vec3", "pair"))
INT_KEYS = sorted(k for k, f in FIELDS.items() if f.kind in ("int", "optint", "seed"))
NAN_TEXT = ("nan", "inf", "-inf", "+nan", "-nan", "+inf")


def _accepts(reader, arg) -> bool:
    """Whether ``reader(arg)`` reads it without a ConfigError (the config, sweep and centre-line readers)."""
    try:
        reader(arg)
    except ConfigError:
        return False
    return True


def _damaged_toml(draw, good: bytes, reader) -> tuple[str, bytes, bool]:
    """Byte damage of the valid TOML file ``good`` that ``reader`` refuses: (what, file bytes, parses as TOML)."""
    data = draw(byte_damage(good))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return "bytes (not UTF-8)", data, False
    assume(not _accepts(reader, text))
    try:
        tomllib.loads(text)
        parses = True
    except (tomllib.TOMLDecodeError, ValueError):
        parses = False
    return "bytes", data, parses


def _set_line(key: str, value: str) -> str:
    group, name = key.split(".", 1) if "." in key else ("", key)
    return f"[{group}]\n{name} = {value}\n" if group else f"{name} = {value}\n"


@st.composite
def bad_config_text(draw) -> tuple[str, bytes, bool]:
    """(what, file bytes, parses as TOML): damaged bytes of a valid config, or NaN/inf/a wrong type in a key."""
    good = dumps_toml(Config(CFG)).encode()
    kind = draw(st.sampled_from(["bytes", "nonfinite", "wrong_type"]))
    if kind == "bytes":
        return _damaged_toml(draw, good, loads_toml)
    if kind == "nonfinite":
        key = draw(st.sampled_from(FLOAT_KEYS))
        v = draw(st.sampled_from(NAN_TEXT))
        f = FIELDS[key]
        value = {"vec3": f"[1.0, {v}, 2.0]", "pair": f"[{v}, 1.0]"}.get(f.kind, v)
        text = _set_line(key, value)
    else:
        key = draw(st.sampled_from(FLOAT_KEYS + INT_KEYS))
        value = draw(st.sampled_from(['"x"', "true", "[[1]]", "{a = 1}", '"nan"', "1979-05-27"]))
        text = _set_line(key, value)
    # a valid base with the bad key appended in its own table (a TOML table may not be opened twice: the base
    # is given as dotted keys)
    base = ("seed = 2\nwindow.size = 20.0\nfibers.count = 10\nfibers.length = 8.0\nfibers.radius = 1.5\n"
            if not key.startswith(("window.", "fibers.", "seed")) else "")
    return f"{kind}: {key} = {value}", (base + text).encode(), True


@FUZZ
@given(case=bad_config_text())
def test_pack_with_a_damaged_config(case, fresh, capsys):
    what, data, parses = case
    d = fresh()
    bad = d.parent / "bad.toml"
    bad.write_bytes(data)
    before = _files(d)
    code = main(["pack", str(bad), "-o", str(d), "--quiet", "--no-snapshot"])
    key = _unknown_key(capsys) if parses else None
    if key is not None:  # a damaged key name: the line names it and says which keys its table takes
        line = _one_error_line(capsys, code, (key,))
        assert "unknown key" in line and ("takes" in line or "use dotted names" in line or "one of" in line), line
    else:
        line = _one_error_line(capsys, code, (str(bad), *FIELDS) if parses else (str(bad),))
        if parses and str(bad) not in line:  # error: <key>: <reason>, the key a real one
            assert (line.split(": ", 2)[1].split("[")[0] in FIELDS
                    or line.split(": ", 2)[1].rsplit(".", 1)[0] in FIELDS), line
    assert _files(d) == before, what


# ------------------------------------------------------------------------------------------------ sweep TOML
@st.composite
def bad_sweep_text(draw) -> tuple[str, bytes, bool]:
    kind = draw(st.sampled_from(["bytes", "nonfinite", "wrong_type"]))
    good = SWEEP.encode()
    if kind == "bytes":
        return _damaged_toml(draw, good, loads_sweep)
    if kind == "nonfinite":
        v = draw(st.sampled_from(NAN_TEXT))
        where = draw(st.sampled_from(["grid", "base", "zip"]))
        if where == "grid":
            text = SWEEP.replace('"orientation.beta" = [0.5, 2.0]', f'"orientation.beta" = [0.5, {v}]')
        elif where == "base":
            text = SWEEP.replace("window.size = 20.0", f"window.size = {v}")
        else:
            text = SWEEP.replace('[grid]\n"orientation.beta" = [0.5, 2.0]',
                                 f'[zip]\n"orientation.beta" = [0.5, 1.0]\n"bending.kappa1" = [{v}, 10.0]')
        return f"nonfinite in {where}: {v}", text.encode(), True
    key, value = draw(st.sampled_from([("seeds", '"two"'), ("seeds", "0"), ("seeds", "[1, 1]"), ("seeds", "nan"),
                                       ("pack.checkpoint_every", "-1"), ("pack.checkpoint_every", "1.5"),
                                       ("pack.exports", '["vtp", 3]'), ("pack.snapshot", '"yes"'),
                                       ("grid", "3"), ("preset", "5")]))
    if key.startswith("pack."):
        text = SWEEP + f"{key.split('.', 1)[1]} = {value}\n"
        if key == "pack.checkpoint_every":
            text = SWEEP.replace("checkpoint_every = 10", f"checkpoint_every = {value}")
    elif key == "seeds":
        text = SWEEP.replace("seeds = 2", f"seeds = {value}")
    else:
        text = f"{key} = {value}\n" + SWEEP.replace('[grid]\n"orientation.beta" = [0.5, 2.0]\n', "")
    return f"{key} = {value}", text.encode(), True


@pytest.fixture
def sweep_out(tmp_path_factory):
    """A folder with an earlier sweep's files (the contents do not matter: they must stay as they are)."""
    def make() -> Path:
        d = tmp_path_factory.mktemp("sweep") / "OUT"
        (d / "runs" / "p1-seed1").mkdir(parents=True)
        (d / "sweep.toml").write_text(SWEEP, encoding="utf-8")
        (d / "results.csv").write_text("point,seed,status\n0,1,converged\n", encoding="utf-8")
        (d / "runs" / "p1-seed1" / "report.json").write_text('{"status": "converged"}', encoding="utf-8")
        return d
    return make


@FUZZ
@given(case=bad_sweep_text())
def test_sweep_with_a_damaged_sweep_file(case, sweep_out, capsys):
    what, data, parses = case
    d = sweep_out()
    bad = d.parent / "bad-sweep.toml"
    bad.write_bytes(data)
    before = _files(d)
    code = main(["sweep", str(bad), "-o", str(d), "--workers", "1", "--dashboard", "none", "--quiet"])
    keys = (str(bad), *FIELDS, *SWEEP_KEYS) if parses else (str(bad),)
    _one_error_line(capsys, code, keys)
    assert _files(d) == before, what


def test_the_strategies_make_bad_files_only(arrays, run_dir):
    """The undamaged inputs are good (so a refusal above is about the damage), and the zip reader the byte
    damage is judged by sees the original arrays in the original file."""
    assert _same_arrays((run_dir / "checkpoint.npz").read_bytes(), arrays)
    assert zipfile.is_zipfile(run_dir / "checkpoint.npz")
    assert _accepts(loads_toml, dumps_toml(Config(CFG))) and _accepts(loads_sweep, SWEEP)


# ------------------------------------------------------------------------------------------------ fit inputs
FIT_CSV = "fiber_id,x,y,z,radius\n" + "".join(f"{f},{i * 0.5},{f * 2.0},{0.1 * i},1.0\n"
                                              for f in range(4) for i in range(6))


@st.composite
def bad_fit_csv(draw) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["bytes", "nonfinite", "wrong_type"]))
    if kind == "bytes":
        return kind, draw(byte_damage(FIT_CSV.encode()))
    lines = FIT_CSV.splitlines()
    row = draw(st.integers(1, len(lines) - 1))
    col = draw(st.integers(0, 4))
    cells = lines[row].split(",")
    cells[col] = draw(st.sampled_from(NAN_TEXT if kind == "nonfinite" else ("abc", "1.2.3", "", "[1]", "0x10", "1e")))
    lines[row] = ",".join(cells)
    return kind, ("\n".join(lines) + "\n").encode()


@pytest.fixture(scope="module")
def fit_vtp(tmp_path_factory) -> bytes:
    """A small VTP of unwrapped centre lines with a radius array, as `export --vtp` writes it."""
    from fiberstudio.jobs.export import export_vtp

    s = Config({"seed": 3, "window": {"size": [20.0] * 3}, "fibers": {"count": 5, "length": 8.0, "radius": 1.0},
                "packing": {"max_steps": 0}})
    from engine.randomwalk import random_walk

    p = tmp_path_factory.mktemp("vtp") / "lines.vtp"
    export_vtp(random_walk(s), p)
    return p.read_bytes()


def _fit_on(data: bytes, suffix: str, fresh, capsys) -> None:
    d = fresh()
    bad = d.parent / f"bad{suffix}"
    bad.write_bytes(data)
    from fiberstudio.centrelines import read_centrelines

    assume(not _accepts(read_centrelines, bad))
    before = _files(d)
    code = main(["fit", str(bad), "-o", str(d / "fit.toml"), "--no-pack", "--quiet"])
    _one_error_line(capsys, code, (str(bad),))
    assert _files(d) == before


@FEW
@given(case=bad_fit_csv())
def test_fit_on_a_damaged_centre_line_csv(case, fresh, capsys):
    """Truncated, bit-flipped and random bytes, NaN and inf, text in a number column: exit 2, one line naming
    the file, the output folder untouched (damage that leaves valid centre lines is discarded)."""
    _fit_on(case[1], ".csv", fresh, capsys)


@FEW
@given(data=st.data())
def test_fit_on_a_damaged_centre_line_vtp(data, fit_vtp, fresh, capsys):
    _fit_on(data.draw(byte_damage(fit_vtp)), ".vtp", fresh, capsys)
