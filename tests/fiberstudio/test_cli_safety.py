"""The CLI never loses data and answers bad input with one line: outputs that are inputs or each other, a sweep
into another sweep's folder, options that change nothing, unbounded counts, bad Dask addresses, a bad
``NUMBA_NUM_THREADS``, files that are not state files, a Ctrl-C during a sweep.

Every refusal is ``error: <key>: ...`` on one line, exit code 2, and leaves every file that was there
byte-identical (and adds none).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from engine.state import save_state
from fiberstudio import cli
from tests.systems import straight_chains

ROOT = Path(__file__).resolve().parents[2]

#: a sweep of two points x one seed that packs in well under a second (fibers.count fixed: the packing is short)
SWEEP_BASE = """
[base]
window.size = 20.0
fibers = { count = 4, length = 6.0, radius = 1.0 }
packing.max_steps = 100
estimators = { every = 0, voxel_size = 1.0 }
"""
SWEEP_A = "seeds = [1]\n" + SWEEP_BASE + '[grid]\n"orientation.beta" = [0.5, 2.0]\n'


# ------------------------------------------------------------------------------------------------ helpers
@pytest.fixture
def state(tmp_path) -> Path:
    p = tmp_path / "state.npz"
    save_state(p, straight_chains(3, 8), meta={"step": 0})
    return p


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error(code: int, err: str, key: str, *words: str) -> str:
    """The refusal: exit code 2 and one line ``error: <key>: ...`` holding ``words``; no traceback."""
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"error: {key}: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def main(argv: list, capsys) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def refused(argv: list, capsys, folder: Path, key: str, *words: str) -> str:
    """Run ``argv``, check the one-line refusal and that ``folder`` is left as it was."""
    before = snapshot(folder)
    code, _out, err = main(argv, capsys)
    line = one_error(code, err, key, *words)
    assert snapshot(folder) == before, "a refused command changed or added files"
    return line


def run_cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "NUMBA_NUM_THREADS")}
    full.update(env or {})
    return subprocess.run([sys.executable, "-m", "fiberstudio", *args], cwd=ROOT, env=full, capture_output=True,
                          text=True, timeout=timeout)


# ------------------------------------------------------------------------- 1. outputs that are inputs
@pytest.mark.parametrize("args,key,what", [
    (["--tiff", "{state}"], "tiff", "is the input state file"),
    (["--vtp", "{d}/./state.npz"], "vtp", "is the input state file"),
    (["--ply", "{d}/link.npz"], "ply", "is the input state file"),  # a symbolic link to the state
    (["--vtp", "{d}/same.vtp", "--stl", "{d}/same.vtp"], "stl", "is also written by --vtp"),
    (["--raw", "{d}/a.raw", "--csv", "{d}/a.raw.json"], "raw", "is also written by --csv"),
    (["--csv", "{d}/c.csv", "--tiff", "{d}/sub/../c.csv"], "tiff", "is also written by --csv"),
])
def test_export_refuses_an_output_that_is_an_input_or_another_output(tmp_path, state, capsys, args, key, what):
    (tmp_path / "link.npz").symlink_to(state)
    (tmp_path / "sub").mkdir()
    (tmp_path / "same.vtp").write_bytes(b"an earlier export")
    argv = ["export", state, *(a.format(d=tmp_path, state=state) for a in args)]
    refused(argv, capsys, tmp_path, key, what)


def test_fit_refuses_to_write_over_its_input(tmp_path, capsys):
    from fiberstudio.centrelines import write_csv

    src = tmp_path / "lines.csv"
    write_csv(straight_chains(3, 8), src)
    for out in (src, tmp_path / "sub" / ".." / "lines.csv"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        refused(["fit", src, "-o", out, "--no-pack", "--quiet"], capsys, tmp_path, "out", "is the input centre lines")


@pytest.mark.parametrize("args,key,what", [
    (["{d}/s.png", "-o", "{d}/s.png"], "output", "is an input state file"),
    (["{d}/s.gif", "--turntable", "{d}/s.gif"], "turntable", "is an input state file"),
    (["{d}/a.npz", "{d}/s.png", "-o", "{d}/imgs", "--gallery", "{d}/imgs/a.png"], "gallery",
     "is also written by --output"),  # the folder's image of a.npz
])
def test_render_refuses_an_output_that_is_an_input_or_another_output(tmp_path, state, capsys, args, key, what):
    for name in ("s.png", "s.gif", "a.npz"):  # state files, also under image and movie names (numpy reads them)
        (tmp_path / name).write_bytes(state.read_bytes())
    (tmp_path / "imgs").mkdir()
    argv = ["render", *(a.format(d=tmp_path, state=state) for a in args)]
    refused(argv, capsys, tmp_path, key, what)


# ---------------------------------------------------------------------- 2. a sweep into another's folder
def _sweep_folder(tmp_path: Path, text: str = SWEEP_A) -> Path:
    from fiberstudio.jobs.sweep import loads_sweep, run_sweep

    out = tmp_path / "out"
    res = run_sweep(loads_sweep(text), out, workers=0, quiet=True)
    assert res.exit_code == 0 and len(res.rows) == 2
    return out


def test_a_different_sweep_into_a_sweep_folder_is_refused(tmp_path, capsys):
    out = _sweep_folder(tmp_path)
    other = tmp_path / "other.toml"
    other.write_text("seeds = [1]\n" + SWEEP_BASE + '[grid]\n"bending.kappa1" = [5.0]\n', encoding="utf-8")
    args = ["sweep", other, "-o", out, "--workers", "1", "--dashboard", "none", "--quiet"]
    line = refused(args, capsys, tmp_path, "out", str(out), "another sweep", "--overwrite", "another -o")
    assert "2 of the 2 realizations" in line
    # the dry run says so too, and writes nothing
    before = snapshot(tmp_path)
    code, stdout, _ = main(["sweep", other, "-o", out, "--dry-run"], capsys)
    assert code == 0 and "note: " in stdout and "another sweep" in stdout
    assert snapshot(tmp_path) == before


def test_a_sweep_whose_configs_changed_is_refused(tmp_path, capsys):
    out = _sweep_folder(tmp_path)
    changed = tmp_path / "changed.toml"  # the same grid (the same run folders) over another base
    changed.write_text(SWEEP_A.replace("packing.max_steps = 100", "packing.max_steps = 90"), encoding="utf-8")
    refused(["sweep", changed, "-o", out, "--workers", "1", "--dashboard", "none", "--quiet"], capsys, tmp_path,
            "out", "2 finished realizations of another configuration", "--overwrite")


def test_a_folder_with_a_foreign_results_csv_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("sample,porosity\na,0.3\n", encoding="utf-8")
    sw = tmp_path / "a.toml"
    sw.write_text(SWEEP_A, encoding="utf-8")
    refused(["sweep", sw, "-o", out, "--workers", "1", "--dashboard", "none", "--quiet"], capsys, tmp_path, "out",
            "is not a sweep's results table")


def test_the_same_sweep_reruns_and_an_extended_one_runs_only_its_new_points(tmp_path, capsys):
    from fiberstudio.jobs.sweep import loads_sweep, run_sweep

    out = _sweep_folder(tmp_path)
    sw = tmp_path / "a.toml"
    sw.write_text(SWEEP_A, encoding="utf-8")
    code, stdout, err = main(["sweep", sw, "-o", out, "--workers", "1", "--dashboard", "none"], capsys)
    assert code == 0, err
    assert "2 finished already, 0 to run" in stdout  # (no cluster is started for nothing to run)
    ext = run_sweep(loads_sweep(SWEEP_A.replace("[0.5, 2.0]", "[0.5, 2.0, 1.0]")), out, workers=0, quiet=True)
    assert (ext.skipped, ext.ran, len(ext.rows)) == (2, 1, 3)


def test_overwrite_replaces_the_results_and_keeps_the_run_folders(tmp_path, capsys):
    from fiberstudio.jobs.sweep import loads_sweep, run_sweep

    out = _sweep_folder(tmp_path)
    runs_before = {p.name: snapshot(p) for p in (out / "runs").iterdir()}
    other = loads_sweep("seeds = [1]\n" + SWEEP_BASE + '[grid]\n"bending.kappa1" = [5.0]\n')
    from engine.errors import ConfigError

    with pytest.raises(ConfigError, match="another sweep"):
        run_sweep(other, out, workers=0, quiet=True)
    res = run_sweep(other, out, workers=0, quiet=True, overwrite=True)
    assert len(res.rows) == 1 and res.ran == 1
    for name, files in runs_before.items():  # the earlier sweep's folders are untouched
        assert snapshot(out / "runs" / name) == files


# -------------------------------------------------------------------------- 3. Dask options, Ctrl-C
@pytest.mark.parametrize("args,key,words", [
    (["--dashboard", "foo"], "dashboard", ["[HOST]:PORT", "'foo'"]),
    (["--dashboard", "abc.invalid:80"], "dashboard", ["unknown host 'abc.invalid'"]),
    (["--dashboard", ":99999"], "dashboard", ["port 99999", "0 to 65535"]),
    (["--dashboard", "x:y"], "dashboard", ["[HOST]:PORT"]),
    (["--scheduler", "{d}/nosuch.json"], "scheduler", ["does not exist"]),
    (["--threads", "100000"], "threads", ["at most"]),
])
def test_bad_dask_options_are_one_line_before_anything_is_written(tmp_path, capsys, args, key, words):
    sw = tmp_path / "a.toml"
    sw.write_text(SWEEP_A, encoding="utf-8")
    out = tmp_path / "out"
    argv = ["sweep", sw, "-o", out, "--workers", "1", *(a.format(d=tmp_path) for a in args)]
    refused(argv, capsys, tmp_path, key, *words)
    assert not out.exists()


def test_check_dashboard_accepts_the_documented_forms():
    from fiberstudio.jobs.sweep import check_dashboard

    assert check_dashboard(":8787") == ":8787"
    assert check_dashboard("8787") == ":8787"
    assert check_dashboard(":0") == ":0"
    assert check_dashboard("localhost:8787") == "localhost:8787"
    assert check_dashboard("127.0.0.1:0") == "127.0.0.1:0"
    for off in ("none", "off", "", None):
        assert check_dashboard(off) is None


@pytest.mark.parametrize("dashboard", [None, ":0"])
def test_a_local_cluster_that_cannot_start_is_one_error(monkeypatch, dashboard):
    import dask.distributed

    from engine.errors import ConfigError
    from fiberstudio.jobs import sweep as jobs

    def cannot_start(*args, **kwargs):
        raise RuntimeError("Cluster failed to start: [Errno 98] Address already in use") from OSError(
            98, "Address already in use")

    monkeypatch.setattr(dask.distributed, "LocalCluster", cannot_start)
    key = "dashboard" if dashboard is not None and jobs._have_bokeh() else "dask"
    with pytest.raises(ConfigError) as info, jobs.dask_client(workers=1, dashboard=dashboard, echo=lambda s: None):
        pass
    assert info.value.key == key and "\n" not in str(info.value) and "Address already in use" in str(info.value)


LONG_SWEEP = """seeds = 2
[base]
window.size = [20, 20, 20]
fibers.volume_fraction = 0.08
fibers.length = 10
fibers.radius = 1
packing.max_steps = 1000000
[base.packing.schedule]
name = "long"
[[base.packing.schedule.rounds]]
name = "all"
steps = "max_steps"
stop = "steps"
[pack]
checkpoint_every = 200
"""


@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs POSIX process groups (os.killpg) to send Ctrl-C's SIGINT")
def test_ctrl_c_during_a_sweep_is_one_line_and_resumable(tmp_path):
    sw = tmp_path / "long.toml"
    sw.write_text(LONG_SWEEP, encoding="utf-8")
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    cmd = [sys.executable, "-m", "fiberstudio", "sweep", str(sw), "-o", str(out), "--workers", "1", "--threads", "1",
           "--dashboard", "none", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("runs/*/checkpoint.npz")):  # a worker is packing
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr + stdout and "distributed" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted") and "run the same command again" in lines[0], stderr
    assert (out / "results.csv").exists()
    code, dry, _ = (lambda r: (r.returncode, r.stdout, r.stderr))(run_cli("sweep", str(sw), "-o", str(out),
                                                                           "--dry-run"))
    assert code == 0 and "resume from checkpoint" in dry and "note:" not in dry


# ------------------------------------------------------------------------------- 4. NUMBA_NUM_THREADS
@pytest.mark.parametrize("value", ["0", "-2", "abc", "", "100000"])
def test_a_bad_numba_num_threads_is_one_line_before_numba_starts(tmp_path, value):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[window]\nsize = 20.0\n[fibers]\ncount = 2\nlength = 5.0\nradius = 1.0\n", encoding="utf-8")
    res = run_cli("pack", str(cfg), "-o", str(tmp_path / "out"), env={"NUMBA_NUM_THREADS": value})
    one_error(res.returncode, res.stderr, "NUMBA_NUM_THREADS", f"(got {value!r})", "[1, ")
    assert not (tmp_path / "out").exists()


def test_check_numba_env_takes_a_positive_count():
    from fiberstudio.commands.common import UsageError, check_numba_env, max_numba_threads

    for ok in ({}, {"NUMBA_NUM_THREADS": "1"}, {"NUMBA_NUM_THREADS": " 4 "},
               {"NUMBA_NUM_THREADS": str(max_numba_threads())}):
        check_numba_env(ok)
    for bad in ("0", "1.5", str(max_numba_threads() + 1)):
        with pytest.raises(UsageError, match="NUMBA_NUM_THREADS"):
            check_numba_env({"NUMBA_NUM_THREADS": bad})


# ------------------------------------------------------------------------------------ 5. upper bounds
@pytest.mark.parametrize("args,key,words", [
    (["--turntable", "{d}/t.gif", "--turntable-frames", "100000000"], "turntable-frames", ["[1, 3600]"]),
    (["--turntable", "{d}/t.gif", "--turntable-frames", "0"], "turntable-frames", ["[1, 3600]"]),
])
def test_the_turntable_frame_count_is_bounded(tmp_path, state, capsys, args, key, words):
    t0 = time.perf_counter()
    refused(["render", state, *(a.format(d=tmp_path) for a in args)], capsys, tmp_path, key, *words)
    assert time.perf_counter() - t0 < 30


@pytest.mark.parametrize("option", ["--contact-radius", "--contact-distance"])
def test_export_contact_lengths_are_at_most_half_the_window(tmp_path, state, capsys, option):
    key = option[2:].replace("-", "_")
    refused(["export", state, "--tiff", tmp_path / "c.tif", "--contacts", option, "1e9"], capsys, tmp_path, key,
            "at most half the smallest window side (6)", "'1e9'")


# --------------------------------------------------------------------------- 6. options that do nothing
@pytest.mark.parametrize("args,key", [
    (["--stl", "{d}/b.stl", "--labels"], "labels"),
    (["--csv", "{d}/b.csv", "--wrapped"], "wrapped"),
    (["--vtp", "{d}/b.vtp", "--sides", "8"], "sides"),
    (["--vti", "{d}/b.vti", "--unit", "mm"], "unit"),
    (["--csv", "{d}/b.csv", "--voxel-size", "1"], "voxel_size"),
    (["--stl", "{d}/b.stl", "--shape", "4", "4", "4"], "shape"),
])
def test_export_refuses_an_option_that_changes_none_of_its_outputs(tmp_path, state, capsys, args, key):
    refused(["export", state, *(a.format(d=tmp_path) for a in args)], capsys, tmp_path, key, "applies to",
            "none of them is given")


def test_export_takes_an_option_that_changes_one_of_its_outputs(tmp_path, state, capsys):
    code, out, err = main(["export", state, "--csv", tmp_path / "b.csv", "--vtp", tmp_path / "b.vtp", "--wrapped"],
                          capsys)
    assert code == 0, err
    assert "centre lines, wrapped" in out and (tmp_path / "b.csv").exists()


@pytest.mark.parametrize("args,key", [
    (["-o", "{d}/x.png", "--turntable-frames", "5"], "turntable-frames"),
    (["-o", "{d}/x.png", "--fps", "5"], "fps"),
    (["-o", "{d}/x.png", "--tile", "50", "50"], "tile"),
    (["-o", "{d}/x.png", "--columns", "2"], "columns"),
])
def test_render_refuses_the_options_of_an_output_not_asked_for(tmp_path, state, capsys, args, key):
    refused(["render", state, *(a.format(d=tmp_path) for a in args)], capsys, tmp_path, key, "needs --")


def test_fit_refuses_a_radius_for_lines_that_have_radii(tmp_path, capsys):
    from fiberstudio.centrelines import write_csv

    src = tmp_path / "lines.csv"
    write_csv(straight_chains(3, 8), src)  # fiber_id,x,y,z,radius
    refused(["fit", src, "-o", tmp_path / "f.toml", "--radius", "1e9", "--no-pack", "--quiet"], capsys, tmp_path,
            "radius", "has radii of its own")


# ------------------------------------------------------------------------------- 7. plain error lines
@pytest.mark.parametrize("content,why", [
    (b"seed = 1\n[window]\nsize = 20.0\n", "not a zip archive"),
    (b"", "an empty file"),
    (b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }", "a single .npy array"),
])
@pytest.mark.parametrize("command", [["render", "{f}", "-o", "{d}/x.png"], ["export", "{f}", "--vtp", "{d}/x.vtp"],
                                     ["render", "{f}", "{state}", "-o", "{d}/imgs"]])
def test_a_file_that_is_not_an_npz_is_one_plain_line(tmp_path, state, capsys, content, why, command):
    f = tmp_path / "base.toml"
    f.write_bytes(content)
    argv = [a.format(f=f, d=tmp_path, state=state) for a in command]
    line = refused(argv, capsys, tmp_path, str(f), "not a readable .npz state file", why)
    assert "pickle" not in line


def test_a_truncated_csv_names_its_line(tmp_path, capsys):
    src = tmp_path / "t.csv"
    src.write_text("fiber_id,x,y,z,radius\n# a comment\n0,0,0,0,1\n0,1,0,0,1\n\n1,5,5,5,1\n1,5.5,5\n",
                   encoding="utf-8")
    line = refused(["fit", src, "-o", tmp_path / "f.toml", "--no-pack", "--quiet"], capsys, tmp_path, str(src),
                   "line 7:", "3 values", "5 columns")
    assert "usecols" not in line
