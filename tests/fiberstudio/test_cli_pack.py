"""The ``fiberstudio pack`` command end to end (subprocesses of the console script)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from engine.config import Config, load_toml, loads_toml
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.runner import Runner

FIBERSTUDIO = str(Path(sys.executable).with_name("fiberstudio"))
TIMEOUT = 300

GOOD = """\
[window]
size = 20.0
[fibers]
volume_fraction = 0.3
length = 8.0
radius = 1.5
[estimators]
every = 5
voxel_size = 1.0
"""

ESTIMATOR_KEYS = ("volume_fraction", "length", "radius", "kappa1", "kappa2", "beta")
FINAL_EXTRA = ("volume_fraction_analytic", "aspect_ratio", "max_overlap", "orientation_tensor")


def start(args, cwd):
    return subprocess.Popen([FIBERSTUDIO, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def finish(proc):
    out, err = proc.communicate(timeout=TIMEOUT)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run the good and the not-converged pack at the same time, then a re-pack of the written config."""
    d = tmp_path_factory.mktemp("cli")
    (d / "good.toml").write_text(GOOD, encoding="utf-8")
    pa = start(["pack", "good.toml", "-o", "A", "--quiet", "--no-snapshot"], d)
    pb = start(["pack", "good.toml", "-o", "B", "--quiet", "--no-snapshot", "--set", "packing.max_steps=3",
                "--seed", "7", "--set", "bending.kappa2=50"], d)
    res = {"A": finish(pa), "B": finish(pb)}
    pc = start(["pack", str(d / "A" / "config.toml"), "-o", "C", "--quiet", "--no-snapshot", "--threads", "1"], d)
    res["C"] = finish(pc)
    return d, res


def report(d, name):
    return json.loads((d / name / "report.json").read_text(encoding="utf-8"))


def state(d, name):
    with np.load(d / name / "state.npz") as z:
        return {k: z[k] for k in ("x", "r", "offsets", "box")}


def brute_max_overlap(x, r, offsets, box, related_path=5):
    fid = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    dd = x[:, None, :] - x[None, :, :]
    dd -= box * np.round(dd / box)
    dist = np.sqrt((dd * dd).sum(axis=-1))
    idx = np.arange(len(x))
    related = (fid[:, None] == fid[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    ov = r[:, None] + r[None, :] - dist
    ov[related] = -np.inf
    return ov.max()


def test_converged_run_exit_0_and_outputs(runs):
    d, res = runs
    code, out, err = res["A"]
    assert code == 0, err
    for f in ("config.toml", "state.npz", "report.json", "history.csv"):
        assert (d / "A" / f).is_file(), f
    assert "converged" in out


def test_config_toml_is_resolved_with_seed(runs):
    d, _ = runs
    text = (d / "A" / "config.toml").read_text(encoding="utf-8")
    assert "seed" in loads_toml(text).to_dict()
    assert any(line.startswith("seed") for line in text.splitlines())
    written = load_toml(d / "A" / "config.toml")
    assert written == loads_toml(GOOD)  # every default filled in, nothing changed
    for table in ("[window]", "[fibers]", "[orientation]", "[bending]", "[packing]"):
        assert table in text


def test_repacking_the_written_config_gives_the_same_state(runs):
    d, res = runs
    assert res["C"][0] == 0, res["C"][2]
    a, c = state(d, "A"), state(d, "C")
    for k in a:
        assert a[k].tobytes() == c[k].tobytes(), k
    assert report(d, "A")["steps"] == report(d, "C")["steps"]


def test_report_has_every_spec_key(runs):
    d, _ = runs
    rep = report(d, "A")
    for k in ("status", "steps", "seconds", "n_fibers", "n_balls", "requested", "initial", "final"):
        assert k in rep, k
    for part in ("requested", "initial", "final"):
        for k in ESTIMATOR_KEYS:
            assert k in rep[part], (part, k)
    for k in FINAL_EXTRA:
        assert k in rep["final"], k
    assert rep["status"] == "converged"
    st = state(d, "A")
    assert rep["n_balls"] == len(st["r"]) and rep["n_fibers"] == len(st["offsets"]) - 1
    assert rep["steps"] > 0 and rep["seconds"] >= 0
    # requested: what the config asked for
    assert rep["requested"]["volume_fraction"] == pytest.approx(0.3)
    assert rep["requested"]["length"] == 8.0 and rep["requested"]["radius"] == 1.5
    assert (rep["requested"]["kappa1"], rep["requested"]["kappa2"], rep["requested"]["beta"]) == (10.0, 100.0, 1.0)
    # final: recomputed independently from the state file
    x, r, off, box = st["x"], st["r"], st["offsets"], st["box"]
    assert brute_max_overlap(x, r, off, box) <= 0.0
    assert rep["final"]["max_overlap"] == 0.0
    lens = np.array([np.linalg.norm(np.diff(x[a:b], axis=0), axis=1).sum() for a, b in zip(off[:-1], off[1:])])
    rbar = np.array([r[a:b].mean() for a, b in zip(off[:-1], off[1:])])
    assert rep["final"]["length"] == pytest.approx(lens.mean(), rel=1e-9)
    assert rep["final"]["radius"] == pytest.approx(r.mean(), rel=1e-12)
    # the shrink end step leaves the radii varying along a chain: a tube of varying radius (trapezoids of pi r^2
    # and two end caps); the spherocylinder of the mean radius where they stayed equal
    tube = []
    for a, b in zip(off[:-1], off[1:]):
        ra, d = r[a:b], np.linalg.norm(np.diff(x[a:b], axis=0), axis=1)
        side = np.sum(0.5 * (ra[:-1] ** 2 + ra[1:] ** 2) * d)
        tube.append(math.pi * side + 2 / 3 * math.pi * (ra[0] ** 3 + ra[-1] ** 3))
    vol = np.sum(tube) / np.prod(box)
    assert rep["final"]["volume_fraction_analytic"] == pytest.approx(vol, rel=1e-9)
    assert rep["final"]["aspect_ratio"] == pytest.approx(np.mean((2 * rbar + lens) / (2 * rbar)), rel=1e-9)
    assert 0 < rep["final"]["volume_fraction"] <= vol * 1.05
    A = np.array(rep["final"]["orientation_tensor"])
    assert A.shape == (3, 3) and np.allclose(A, A.T) and np.trace(A) == pytest.approx(1.0)
    # initial: the random walk, which is far from hardcore
    assert rep["initial"]["volume_fraction"] > 0
    assert rep["initial"]["length"] == pytest.approx(8.0, abs=1.5 / 4)


def test_history_csv(runs):
    d, _ = runs
    with open(d / "A" / "history.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header[:5] == ["step", "repulsion", "recover", "total", "max_overlap"]
    for k in ESTIMATOR_KEYS:
        assert k in header
    body = [dict(zip(header, row)) for row in rows[1:]]
    steps = [int(b["step"]) for b in body]
    rep = report(d, "A")
    assert steps == list(range(0, rep["steps"] + 1))  # step 0 (random walk) and one row per step
    for b in body[1:]:
        assert float(b["repulsion"]) >= 0 and float(b["recover"]) >= 0 and float(b["total"]) >= 0
    n_fibers = rep["n_fibers"]
    assert float(body[-1]["total"]) < 0.002 * 20.0 * n_fibers  # the paper's stop criterion
    assert all(float(b["total"]) >= 0.002 * 20.0 * n_fibers for b in body[1:-1])
    recorded = [int(b["step"]) for b in body if b["volume_fraction"] != ""]
    assert 0 in recorded and 5 in recorded


def test_not_converged_exit_3_outputs_written_and_overrides(runs):
    d, res = runs
    code, out, err = res["B"]
    assert code == 3, err
    rep = report(d, "B")
    assert rep["status"] == "not_converged" and rep["steps"] == 3
    cfg = load_toml(d / "B" / "config.toml")
    assert cfg.seed == 7 and cfg.packing.max_steps == 3 and cfg.bending.kappa2 == 50.0
    assert (d / "B" / "history.csv").is_file() and (d / "B" / "state.npz").is_file()
    # the state is the in-process random walk of that config plus 3 steps (and a different seed than A's)
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        pk = Packer(random_walk(cfg), cfg)
        Runner(pk).run()
    finally:
        numba.set_num_threads(old)
    st = state(d, "B")
    assert st["x"].tobytes() == pk.system.x.tobytes()
    assert st["r"].tobytes() == pk.system.r.tobytes()
    assert not np.array_equal(st["x"][:3], state(d, "A")["x"][:3])


def test_overlap_too_large_says_how_to_pack_further(tmp_path, capsys):
    """A dilute system meets the paper's stop limit (it counts fibers, not overlapping balls) with overlaps left.
    Under the paper's scheme alone: exit 3, and a hint naming the default schedule that packs further; which it
    does, to an accepted state, by a push after the paper's round."""
    from fiberstudio.cli import main

    (tmp_path / "dilute.toml").write_text(
        "seed = 3\n[window]\nsize = [40.0, 200.0, 60.0]\n[fibers]\ncount = 40\nlength = 20.0\nradius = 2.0\n",
        encoding="utf-8")
    code = main(["pack", str(tmp_path / "dilute.toml"), "-o", str(tmp_path / "a"), "--quiet", "--no-snapshot",
                 "--schedule", "paper"])
    out = capsys.readouterr().out
    assert code == 3 and report(tmp_path, "a")["status"] == "overlap_too_large"
    hint = [line for line in out.splitlines() if line.startswith("hint:")]
    assert len(hint) == 1 and "packing.stop_factor" in hint[0] and "auto" in hint[0]
    code = main(["pack", str(tmp_path / "dilute.toml"), "-o", str(tmp_path / "b"), "--quiet", "--no-snapshot"])
    out = capsys.readouterr().out
    rep = report(tmp_path, "b")
    assert code == 0 and rep["status"] == "converged" and "hint:" not in out
    ran = [r["name"] for r in rep["schedule"]["rounds"] if r["outcome"] != "skipped"]
    assert ran[0] == "paper" and len(ran) >= 2 and rep["schedule"]["rounds"][0]["outcome"] == "converged"
    assert rep["steps"] > report(tmp_path, "a")["steps"]


# ----------------------------------------------------------------------------------------------------------------
# bad input: exit 2, one line on stderr naming the key, no traceback

BAD = {
    "bad_type": ('[packing]\nrho = "abc"\n', "packing.rho"),
    "out_of_range": ("[packing]\nrho = 2.0\n", "packing.rho"),
    "unknown_table": ("[fibres]\ncount = 3\n", "fibres"),
    "unknown_key": ("[packing]\nrhoo = 0.1\n", "packing.rhoo"),
    "count_and_fraction": ("[fibers]\ncount = 3\nvolume_fraction = 0.1\n", ("fibers.volume_fraction", "fibers.count")),
    "bad_dist_name": ('[fibers]\nlength = {dist = "cauchy", mean = 3.0}\n', "fibers.length.dist"),
    "missing_dist_param": ('[fibers]\nlength = {dist = "normal", mean = 3.0}\n', "fibers.length.sd"),
    "window_too_small": ("[window]\nsize = 15.0\n[fibers]\nradius = 5.0\n", "window.size"),
    "negative_seed": ("seed = -1\n", "seed"),
    "bad_axis": ('[orientation]\naxis = "w"\n', "orientation.axis"),
    "stop_on_typo": ('[packing]\nstop_on = "strenghts"\n', "packing.stop_on"),
    "radius_mode": ('[fibers]\nradius_mode = "per_ball"\n', "fibers.radius_mode"),
    "invalid_toml": ("[packing\nrho = 0.1\n", "{path}"),
    "huge_integer": ("seed = " + "9" * 5000 + "\n", "{path}"),
    "missing_file": (None, "{path}"),
}
BAD_ARGS = {
    "set_out_of_range": (["--set", "packing.rho=5"], "packing.rho"),
    "set_unknown": (["--set", "packing.nope=1"], "packing.nope"),
    "set_dist_subkey_of_number": (["--set", "fibers.length.mean=3"], "fibers.length.mean"),
    "seed_negative": (["--seed", "-4"], "seed"),
}


ALL_BAD = {**BAD, **BAD_ARGS}
# every case runs in-process through the console script's entry point (fiberstudio.cli.main); these also run
# as real subprocesses of .venv/bin/fiberstudio (each one costs ~1 s of CPU for the numba/scipy imports)
SUBPROCESS_CASES = ("bad_type", "window_too_small", "invalid_toml", "missing_file", "count_and_fraction",
                    "set_dist_subkey_of_number")


def bad_argv(name, d):
    if name in BAD:
        text = BAD[name][0]
        path = d / f"{name}.toml"
        if text is not None:
            path.write_text(text, encoding="utf-8")
        return ["pack", str(path), "-o", str(d / f"out_{name}"), "--quiet", "--no-snapshot"], path
    (d / "good.toml").write_text(GOOD, encoding="utf-8")
    return (["pack", str(d / "good.toml"), "-o", str(d / f"out_{name}"), "--quiet", "--no-snapshot",
             *BAD_ARGS[name][0]], d / "good.toml")


def check_one_line(name, code, out, err, path):
    key = ALL_BAD[name][1]
    keys = key if isinstance(key, tuple) else (key,)
    keys = tuple(k.replace("{path}", str(path)) for k in keys)
    assert code == 2, (code, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert any(lines[0].startswith(f"error: {k}:") for k in keys), lines[0]
    assert len(lines[0]) > len("error: ") + len(keys[0]) + 5  # and a reason


@pytest.mark.parametrize("name", list(ALL_BAD))
def test_bad_input_exits_2_with_one_line(name, tmp_path, capsys):
    from fiberstudio.cli import main

    argv, path = bad_argv(name, tmp_path)
    code = main(argv)  # an exception escaping here would be a traceback for the user
    cap = capsys.readouterr()
    check_one_line(name, code, cap.out, cap.err, path)
    assert not (tmp_path / f"out_{name}" / "state.npz").exists()


@pytest.fixture(scope="module")
def bad_subprocess_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    procs = {}
    for name in SUBPROCESS_CASES:
        argv, path = bad_argv(name, d)
        procs[name] = (start(argv, d), path)
    return {name: (finish(p), path) for name, (p, path) in procs.items()}


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_bad_input_subprocess(bad_subprocess_runs, name):
    (code, out, err), path = bad_subprocess_runs[name]
    check_one_line(name, code, out, err, path)


def test_config_used_by_bad_runs_is_really_good():
    # the BAD_ARGS cases fail because of their arguments only
    Config(loads_toml(GOOD).to_dict())


def test_quiet_pack_with_snapshot_prints_nothing_without_a_display(tmp_path):
    """``--quiet`` means quiet: no VTK probe warnings on stderr when there is no X display, and the PNG is written."""
    (tmp_path / "good.toml").write_text(GOOD, encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "VTK_DEFAULT_OPENGL_WINDOW")}
    proc = subprocess.run([FIBERSTUDIO, "pack", "good.toml", "-o", "S", "--quiet"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert (tmp_path / "S" / "snapshot.png").stat().st_size > 1000


@pytest.mark.parametrize("module", ["fiberstudio", "fiberstudio.cli"])
def test_python_m_entry_points_report_usage_errors_in_one_line(tmp_path, module):
    """``python -m fiberstudio`` is the command; ``python -m fiberstudio.cli`` used to print a traceback for a
    usage error (its __main__ copy did not know the imported module's UsageError)."""
    proc = subprocess.run([sys.executable, "-m", module, "pack", "--preset", "table1-beta1", "-o", str(tmp_path / "o"),
                           "--threads", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: threads: must be >= 1 (got 0)"


def test_pack_schedule_by_name_or_file(tmp_path, capsys):
    """``pack --schedule NAME|FILE`` sets packing.schedule: the resolved config.toml names it (a file's rounds are
    written into it), report.json lists the rounds that ran; bad names and files are one line, exit 2."""
    from engine.config import load_toml
    from fiberstudio.cli import main

    (tmp_path / "c.toml").write_text(
        "seed = 2\n[window]\nsize = 24.0\n[fibers]\ncount = 12\nlength = 8.0\nradius = 1.2\n", encoding="utf-8")
    (tmp_path / "s.toml").write_text('name = "mine"\n[[rounds]]\nname = "short"\nsteps = 5\nstop = "steps"\n'
                                     '[[rounds]]\nname = "rest"\nsteps = "rest"\n', encoding="utf-8")
    assert main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "a"), "--quiet", "--no-snapshot",
                 "--schedule", str(tmp_path / "s.toml")]) == 0
    out = capsys.readouterr().out
    assert "schedule mine: short 5 steps (budget), rest" in out
    sch = load_toml(tmp_path / "a" / "config.toml").get("packing.schedule")
    assert sch["name"] == "mine" and [r["name"] for r in sch["rounds"]] == ["short", "rest"]
    assert [r["name"] for r in report(tmp_path, "a")["schedule"]["rounds"]] == ["short", "rest"]
    assert main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "b"), "--quiet", "--no-snapshot",
                 "--schedule", "paper"]) == 0
    assert load_toml(tmp_path / "b" / "config.toml").get("packing.schedule") == "paper"
    capsys.readouterr()
    (tmp_path / "bad.toml").write_text('[[rounds]]\nsteps = 5\nstop = "whenever"\n', encoding="utf-8")
    for arg, words in (("nope", ("schedule", "nope", "auto")), (str(tmp_path / "bad.toml"), ("rounds[0].stop",)),
                       (str(tmp_path / "missing.toml"), ("not found",))):
        assert main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "x"), "--quiet",
                     "--schedule", arg]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and all(w in err[0] for w in words), err
    assert not (tmp_path / "x").exists() or not (tmp_path / "x" / "state.npz").exists()


def test_a_request_no_hardcore_packing_holds_is_warned_before_the_run(tmp_path, capsys):
    """Above the densest packing of parallel cylinders (pi / (2 sqrt 3) = 90.7 %, of the balls' union) no packing
    can become hardcore: pack says so on stderr, naming the key and value, before it packs; 0.9 (88 % of union)
    is not warned. With a fiber count, the count is named."""
    from engine.config import Config
    from engine.report import density_warning
    from fiberstudio.cli import main

    (tmp_path / "c.toml").write_text(GOOD + "[packing]\nmax_steps = 3\n", encoding="utf-8")
    code = main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "a"), "--quiet", "--no-snapshot",
                 "--set", "fibers.volume_fraction=0.95"])
    cap = capsys.readouterr()
    assert code != 0 and report(tmp_path, "a")["status"] != "converged"
    warned = [line for line in cap.err.splitlines() if line.startswith("warning:")]
    assert len(warned) == 1 and "fibers.volume_fraction = 0.95" in warned[0] and "90.7 %" in warned[0]
    assert "hint: no hardcore packing holds this request" in cap.out
    code = main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "b"), "--quiet", "--no-snapshot"])
    cap = capsys.readouterr()
    assert code != 0 and report(tmp_path, "b")["status"] == "not_converged" and "warning:" not in cap.err
    assert "hint: the step budget ran out after 3 steps" in cap.out and "packing.max_steps" in cap.out
    ok = Config({"window": {"size": 20.0}, "fibers": {"volume_fraction": 0.9, "length": 8.0, "radius": 1.5}})
    assert density_warning(ok) == ""
    many = Config({"window": {"size": 20.0}, "fibers": {"count": 400, "length": 8.0, "radius": 1.5}})
    assert "fibers.count = 400" in density_warning(many)


def test_a_related_path_that_forces_the_fibers_to_stretch_is_warned_before_the_run(tmp_path, capsys):
    """``packing.related_path = 2`` lets balls 3 steps (1.5 r) apart repel: pack says on stderr, before packing,
    that the fibers must stretch by 27 % to be accepted, naming the key, the value and the floor; the default is
    not warned (the test above)."""
    from fiberstudio.cli import main

    (tmp_path / "c.toml").write_text(GOOD + "[packing]\nmax_steps = 3\nrelated_path = 2\n", encoding="utf-8")
    main(["pack", str(tmp_path / "c.toml"), "-o", str(tmp_path / "a"), "--quiet", "--no-snapshot"])
    cap = capsys.readouterr()
    warned = [line for line in cap.err.splitlines() if line.startswith("warning:")]
    assert len(warned) == 1 and warned[0].startswith("warning: packing.related_path = 2 lets balls 3 steps")
    assert "stretch by at least 27 %" in warned[0] and "use at least 3" in warned[0]
    assert report(tmp_path, "a")["steps"] == 3  # warned, and packed all the same
