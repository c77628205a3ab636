"""Adversarial CLI input: one line ``error: <key>: ...``, exit 2, no traceback, no huge allocation, fast.

Each test stands for one finding: huge sweep seeds, huge ``reproduce --seeds`` and unwritable reproduce
outputs, voxel images larger than the memory, unbounded ``--sides``, ``render -o x.jpg`` and the VTK log
lines of a full disk.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from engine.state import save_state
from fiberstudio import cli
from tests.systems import straight_chains

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def state(tmp_path) -> Path:
    p = tmp_path / "S.npz"
    save_state(p, straight_chains(), meta={"step": 0})
    return p


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(*args: str, timeout: float = 120, preexec_fn=None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "fiberstudio.cli", *args]
    return subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=timeout,
                          preexec_fn=preexec_fn)


def _lines(stderr: str) -> list[str]:
    """The stderr lines, less VTK's note about a missing X display (not ours, and harmless)."""
    return [ln for ln in stderr.splitlines()
            if ln.strip() and "bad X server connection" not in ln and "vtkXOpenGLRenderWindow" not in ln]


def assert_one_error(code: int, stderr: str, *words: str) -> str:
    assert code == 2, stderr
    assert "Traceback" not in stderr, stderr
    lines = _lines(stderr)
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: "), lines[0]
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _main(argv: list[str], capsys) -> tuple[int, str]:
    code = cli.main(argv)
    return code, capsys.readouterr().err


# ------------------------------------------------------------------ 1. sweep seeds


def test_sweep_seeds_beyond_int_limit_and_too_many(tmp_path, capsys):
    p = tmp_path / "huge.toml"
    p.write_text("seeds = " + "9" * 5000 + "\n", encoding="utf-8")
    code, err = _main(["sweep", str(p), "--dry-run"], capsys)
    line = assert_one_error(code, err, "seeds", "5000 digits")
    assert len(line) < 400  # the integer itself is not printed
    p.write_text("seeds = 1000000000000\n", encoding="utf-8")
    res = run_cli("sweep", str(p), "--dry-run", timeout=60)
    assert_one_error(res.returncode, res.stderr, "seeds", "1000000000000", "at most 100000")
    # a product of lists is checked before any point is built
    grid = ", ".join(str(0.1 + i) for i in range(60))
    p.write_text(f"seeds = 5000\n[grid]\n\"orientation.beta\" = [{grid}]\n", encoding="utf-8")
    code, err = _main(["sweep", str(p), "--dry-run"], capsys)
    assert_one_error(code, err, "seeds", "300000 realizations", "at most 100000")
    values = ", ".join(str(1 + 0.01 * i) for i in range(40))
    counts = ", ".join(str(i) for i in range(1, 41))
    p.write_text(f'[grid]\n"orientation.beta" = [{values}]\n"fibers.length" = [{values}]\n'
                 f'"fibers.radius" = [{values}]\n"fibers.count" = [{counts}]\n', encoding="utf-8")
    code, err = _main(["sweep", str(p), "--dry-run"], capsys)
    assert_one_error(code, err, "grid", "2560000 points")


# ------------------------------------------------------------------ 2. reproduce


def test_reproduce_seeds_bound_and_unwritable_output(tmp_path, capsys, monkeypatch):
    res = run_cli("reproduce", "table1", "-o", str(tmp_path / "rp"), "--seeds", "99999999999", timeout=60)
    assert_one_error(res.returncode, res.stderr, "seeds", "99999999999", "1000")
    assert not (tmp_path / "rp").exists()
    blocker = tmp_path / "afile"
    blocker.write_text("a regular file, not a folder\n")
    target = blocker / "x"
    res = run_cli("reproduce", "run", "--preset", "fig1", "-o", str(target), timeout=120)
    assert_one_error(res.returncode, res.stderr, str(target), "cannot write")
    # a full disk or a read-only folder while the outputs are written (we run as root: simulate it)
    from fiberstudio.reproduce import packing

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "out" / "report.json"))

    monkeypatch.setattr(packing, "run_schedule", full)
    code, err = _main(["reproduce", "run", "--preset", "fig1", "-o", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(tmp_path / "out" / "report.json"), os.strerror(errno.ENOSPC))

    def denied(*_a, **_k):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / "out" / "fig1"))

    from fiberstudio.reproduce import fig1

    monkeypatch.setattr(fig1, "run", denied)
    code, err = _main(["reproduce", "fig1", "--quick", "-o", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(tmp_path / "out" / "fig1"), os.strerror(errno.EACCES))


# ------------------------------------------------------------------ 3. voxel images larger than the memory


def test_export_image_larger_than_memory_is_refused_before_allocating(tmp_path, state):
    res = run_cli("export", str(state), "--tiff", str(tmp_path / "a.tif"), "--shape", "100000", "100000", "100000",
                  timeout=60)
    assert_one_error(res.returncode, res.stderr, "shape", "--shape", "TiB")
    res = run_cli("export", str(state), "--tiff", str(tmp_path / "a.tif"), "--voxel-size", "0.0001", timeout=60)
    assert_one_error(res.returncode, res.stderr, "voxel_size", "--voxel-size", "120000x120000x120000")
    assert not (tmp_path / "a.tif").exists()


def test_image_memory_check_spares_the_count(tmp_path, state, monkeypatch, capsys):
    import engine.voxel as vox
    from engine.errors import ConfigError

    system = straight_chains()
    monkeypatch.setattr(vox, "available_memory", lambda: 100_000)  # 100 kB: a 64^3 uint8 image needs 262 kB
    with pytest.raises(ConfigError) as e:
        vox.voxelize(system.x, system.r, system.box, shape=(64, 64, 64))
    assert e.value.key == "shape"
    with pytest.raises(ConfigError) as e:
        vox.voxelize(system.x, system.r, system.box, voxel_size=12 / 64, labels=system.fiber_id)
    assert e.value.key == "voxel_size"
    covered, total = vox.covered_voxels(system.x, system.r, system.box, shape=(64, 64, 64))  # no image: no limit
    assert total == 64**3 and 0 < covered < total
    assert 0 < vox.volume_fraction(system.x, system.r, system.box, shape=(64, 64, 64)) < 1
    code, err = _main(["export", str(state), "--raw", str(tmp_path / "a.raw"), "--shape", "64", "64", "64"], capsys)
    assert_one_error(code, err, "shape", "--shape", "would need")
    code, err = _main(["export", str(state), "--vti", str(tmp_path / "a.vti"), "--voxel-size", str(12 / 64),
                       "--labels"], capsys)
    assert_one_error(code, err, "voxel_size", "--voxel-size", "2 bytes per voxel")
    assert not list(tmp_path.glob("a.*"))
    # an image that fits is written as before
    code, _err = _main(["export", str(state), "--raw", str(tmp_path / "a.raw"), "--shape", "16", "16", "16"], capsys)
    assert code == 0 and (tmp_path / "a.raw").stat().st_size == 16**3


# ------------------------------------------------------------------ 4. --sides


def test_export_sides_is_bounded(tmp_path, state):
    res = run_cli("export", str(state), "--stl", str(tmp_path / "x.stl"), "--sides", "100000", timeout=60)
    assert_one_error(res.returncode, res.stderr, "sides", "100000", "256")
    res = run_cli("export", str(state), "--stl", str(tmp_path / "x.stl"), "--sides", "1" + "0" * 5000, timeout=60)
    assert_one_error(res.returncode, res.stderr, "sides")
    assert not (tmp_path / "x.stl").exists()
    from engine.errors import ConfigError
    from fiberstudio.jobs.export import tube_mesh

    with pytest.raises(ConfigError) as e:
        tube_mesh(straight_chains(), n_sides=257)
    assert e.value.key == "n_sides"
    assert tube_mesh(straight_chains(), n_sides=256).GetNumberOfPolys() > 0


# ------------------------------------------------------------------ 5. render to JPEG


def test_render_jpeg_is_a_jpeg_and_other_suffixes_are_refused(tmp_path, state):
    out = tmp_path / "x.jpg"
    res = run_cli("render", str(state), "-o", str(out), "--size", "160", "120")
    assert res.returncode == 0, res.stderr
    assert out.read_bytes()[:3] == b"\xff\xd8\xff"
    import pyvista as pv

    img = pv.read(str(out))
    assert tuple(img.dimensions[:2]) == (160, 120)
    res = run_cli("render", str(state), "-o", str(tmp_path / "x.bmp"), timeout=60)
    assert_one_error(res.returncode, res.stderr, "output", ".bmp")
    assert not (tmp_path / "x.bmp").exists()


# ------------------------------------------------------------------ 6. a full disk: one line, no VTK log


def _full_disk(limit: int = 2000):
    """A child process whose files cannot grow beyond ``limit`` bytes: writes fail as on a full disk."""
    import resource
    import signal

    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return pre


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE simulation of a full disk")
@pytest.mark.parametrize("args", [["export", "--stl", "{tmp}/o.stl"], ["export", "--vtp", "{tmp}/o.vtp"],
                                  ["render", "-o", "{tmp}/o.png", "--size", "160", "120"]])
def test_full_disk_gives_one_line(tmp_path, state, args):
    argv = [args[0], str(state), *(a.replace("{tmp}", str(tmp_path)) for a in args[1:])]
    warm = [args[0], str(state), *(a.replace("{tmp}", str(tmp_path / "warm")) for a in args[1:])]  # JIT caches
    (tmp_path / "warm").mkdir()
    assert run_cli(*warm).returncode == 0
    res = run_cli(*argv, preexec_fn=_full_disk())
    target = argv[3]
    line = assert_one_error(res.returncode, res.stderr, target, "cannot write")
    assert "ERR|" not in res.stderr and "ERROR:root" not in res.stderr and "libpng" not in res.stderr, line
    assert not Path(target).exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left


def test_unwritable_target_is_refused_before_the_writer(tmp_path, state, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    for argv in (["export", str(state), "--stl", str(blocker / "x.stl")],
                 ["render", str(state), "-o", str(blocker / "x.png")]):
        code, err = _main(argv, capsys)
        assert_one_error(code, err, str(blocker / "x."))
    # the temporary file of the atomic write cannot be created (here: a folder in its way)
    out = tmp_path / "o.stl"
    (tmp_path / f".o.stl.{os.getpid()}.tmp.stl").mkdir()
    code, err = _main(["export", str(state), "--stl", str(out)], capsys)
    assert_one_error(code, err, str(out), "cannot write")
