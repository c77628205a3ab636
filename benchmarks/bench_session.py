"""Long sessions and killed workers (issue 22): resident memory, objects left behind, sweeps that lose nothing.

Three measurements, each also runnable alone (``python -m benchmarks.bench_session gui|worker|kill --json``):

* **GUI session**: Generate + Run + Reset cycles in the desktop app on the ``table1-beta1`` preset (about
  2,100 balls); each Run packs ``steps`` steps and is paused. After ``warmup`` cycles the resident memory
  (``VmRSS``) and the live objects are counted (Qt: widgets of ``QApplication.allWidgets()`` and Python
  wrappers of PySide6 types; VTK: Python objects that are ``vtkObjectBase`` instances, as pyvista's and
  pyvistaqt's leak-checking conftests do), and again at the end, each time after a Reset, so at the same
  point of a cycle. Full run: 200 cycles under ``xvfb-run`` (``make bench`` has no display).
* **Worker session**: ``packings`` realizations through :func:`fiberstudio.jobs.sweep.run_one` in one process, as a
  sweep's worker runs them, each with its ``snapshot.png`` (VTK off-screen); RSS and objects after ``warmup``
  and at the end. Full run: 500.
* **Killed workers**: a sweep of small realizations on 2 LocalCluster workers (``fiberstudio sweep`` in a
  child process) while worker processes are killed with SIGKILL at random (seeded) moments; then every folder
  is checked (:func:`check_sweep`): complete, readable, no temporary file or lock left, and ``results.csv``
  equal to each folder's ``report.json``. Full run: 200 realizations, 4 kills.

``run(quick)`` (``make bench``) runs all three; quick sizes are those of ``make test``
(``tests/fiberstudio/test_long_session.py``, ``tests/fiberstudio/test_sweep_kill.py``).
"""

from __future__ import annotations

import argparse
import csv
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

# ----------------------------------------------------------------------------------------------- measuring


def rss_bytes() -> int:
    """Resident memory of this process (``VmRSS``), in bytes."""
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def count_objects() -> dict[str, int]:
    """Live objects after a full collection: Qt widgets and PySide6 wrappers, VTK objects, packers, all.

    Objects the desktop app froze (``gc.freeze``) are counted too: they are moved back to the collector for
    the count, and frozen again.
    """
    gc.collect()
    frozen = gc.get_freeze_count()
    if frozen:
        gc.unfreeze()
    try:
        objs = gc.get_objects()
        vtk_base = None
        if "vtkmodules.vtkCommonCore" in sys.modules:
            vtk_base = sys.modules["vtkmodules.vtkCommonCore"].vtkObjectBase
        out = {"gc_objects": len(objs), "vtk_objects": 0, "qt_wrappers": 0, "packers": 0}
        for o in objs:
            t = type(o)
            mod = t.__dict__.get("__module__", "") if isinstance(t.__dict__.get("__module__"), str) else ""
            if vtk_base is not None and isinstance(o, vtk_base):
                out["vtk_objects"] += 1
            elif mod.startswith(("PySide6", "shiboken6")):
                out["qt_wrappers"] += 1
            elif t.__name__ == "Packer" and mod == "engine.packer":
                out["packers"] += 1
        del objs
        qtw = sys.modules.get("PySide6.QtWidgets")
        if qtw is not None and qtw.QApplication.instance() is not None:
            out["qt_widgets"] = len(qtw.QApplication.allWidgets())
    finally:
        if frozen:
            gc.freeze()
    return out


def _growth(first: dict[str, int], last: dict[str, int]) -> dict[str, int]:
    return {k: last.get(k, 0) - v for k, v in first.items()}


def _summary(rss: list[int], warmup: int, counts0: dict[str, int], counts1: dict[str, int], seconds: float,
             n: int) -> dict[str, Any]:
    base, end = rss[warmup - 1], rss[-1]
    return {"n": n, "warmup": warmup, "rss_start_mb": rss[0] / 2**20, "rss_after_warmup_mb": base / 2**20,
            "rss_end_mb": end / 2**20, "rss_max_after_warmup_mb": max(rss[warmup - 1:]) / 2**20,
            "rss_growth_pct": 100.0 * (end - base) / base, "objects_after_warmup": counts0,
            "objects_end": counts1, "objects_growth": _growth(counts0, counts1), "seconds": seconds,
            "seconds_per_item": seconds / max(1, n), "rss_mb": [r / 2**20 for r in rss]}


# ------------------------------------------------------------------------------------------------- the GUI
class GuiDriver:
    """Drives a :class:`fiberstudio.gui.window.MainWindow` through its buttons (as ``tests/gui/test_gui.py``).

    Parameters
    ----------
    win : MainWindow
    wait_until : callable
        ``wait_until(predicate, timeout_ms)``, processing Qt events until the predicate is true (pytest-qt's
        ``qtbot.waitUntil``, or :func:`qt_wait_until`); raises on a timeout.
    click : callable
        ``click(button)``: a left mouse click on a widget.
    """

    def __init__(self, win: Any, wait_until: Callable[[Callable[[], bool], int], Any],
                 click: Callable[[Any], None], timeout_ms: int = 60_000) -> None:
        self.w, self.wait_until, self._click, self.timeout = win, wait_until, click, timeout_ms

    def button(self, name: str) -> Any:
        from PySide6 import QtWidgets

        b = self.w.findChild(QtWidgets.QAbstractButton, name)
        if b is None:
            raise LookupError(name)
        return b

    def label(self, name: str) -> str:
        from PySide6 import QtWidgets

        lab = self.w.findChild(QtWidgets.QLabel, name)
        return "" if lab is None else lab.text()

    def click(self, name: str) -> None:
        b = self.button(name)
        self.wait_until(b.isEnabled, self.timeout)
        self._click(b)

    def idle(self) -> None:
        w = self.w
        self.wait_until(lambda: not w._running and w.worker.events.empty() and not w.worker.running, self.timeout)
        self.wait_until(lambda: w._snap is not None and w._snap.seq == w.worker.latest().seq, self.timeout)

    def generate(self) -> None:
        v, gen = self.w.view, self.w.view.gen
        self.click("generateButton")
        self.wait_until(lambda: v.gen != gen and v.scene is not None and self.label("status_step") == "step 0",
                        self.timeout)
        self.idle()

    def run_and_pause(self, steps: int) -> int:
        """Run until at least ``steps`` steps are packed (or the run ends), pause; returns the step count."""
        w = self.w
        self.click("button_run")
        self.wait_until(lambda: w.worker.packer.step_count >= steps or (not w.worker.running and not w._running
                                                                          and w.worker.packer.step_count > 0),
                        self.timeout)
        if w.worker.running:
            self.click("button_pause")
        self.idle()
        for d in list(w.dialogs):  # a run that ended by itself may say so in a dialog
            d.close()
        return int(w.worker.packer.step_count)

    def reset(self) -> None:
        self.click("button_reset")
        self.wait_until(lambda: self.label("status_step") == "step 0", self.timeout)
        self.idle()

    def cycle(self, steps: int) -> int:
        """One Generate + Run + Reset cycle; returns the steps the run packed."""
        self.generate()
        n = self.run_and_pause(steps)
        self.reset()
        return n


def qt_wait_until(predicate: Callable[[], bool], timeout_ms: int) -> None:
    """Process Qt events until ``predicate()`` is true; ``TimeoutError`` after ``timeout_ms``."""
    from PySide6 import QtTest

    deadline = time.monotonic() + timeout_ms / 1000.0
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout_ms} ms")
        QtTest.QTest.qWait(5)


def qt_click(widget: Any) -> None:
    from PySide6 import QtCore, QtTest

    QtTest.QTest.mouseClick(widget, QtCore.Qt.MouseButton.LeftButton)


def gui_session(cycles: int, warmup: int, steps: int = 40, driver: GuiDriver | None = None,
                preset: str = "table1-beta1") -> dict[str, Any]:
    """``cycles`` Generate + Run + Reset cycles; RSS and objects after ``warmup`` cycles and at the end.

    Without ``driver`` a window is opened here (the QApplication of this process, a display needed) and
    closed at the end.
    """
    if not 1 <= warmup < cycles:
        raise ValueError("need 1 <= warmup < cycles")
    own = driver is None
    if own:
        os.environ.setdefault("QT_API", "pyside6")
        import fiberstudio.gui  # noqa: F401  (qtpy and pyqtgraph bound to PySide6)
        from fiberstudio.gui.app import make_app, open_window

        make_app()
        win = open_window(preset_name=preset, generate=False, size=(1280, 800))
        win.discard_on_close = True
        driver = GuiDriver(win, qt_wait_until, qt_click)
        driver.wait_until(lambda: win.worker.ready, driver.timeout)
    assert driver is not None
    n_balls = 0
    rss: list[int] = []
    steps_run: list[int] = []
    counts0: dict[str, int] = {}
    t0 = time.perf_counter()
    t_warm = t0
    try:
        for i in range(cycles):
            steps_run.append(driver.cycle(steps))
            n_balls = int(driver.w.worker.packer.system.n_balls)
            rss.append(rss_bytes())
            if i == warmup - 1:
                counts0 = count_objects()
                rss[-1] = rss_bytes()
                t_warm = time.perf_counter()
        counts1 = count_objects()
        rss[-1] = rss_bytes()
    finally:
        if own:
            driver.w.shutdown()
            driver.w.close()
    res = _summary(rss, warmup, counts0, counts1, time.perf_counter() - t_warm, cycles - warmup)
    res.update(cycles=cycles, n_balls=n_balls, steps_per_run_min=min(steps_run), steps_per_run_max=max(steps_run),
               seconds_total=time.perf_counter() - t0)
    return res


# ---------------------------------------------------------------------------------------- the sweep worker
#: a small realization: about 400 balls, converged in 50-250 steps, 30-80 ms packing with one thread
SMALL_BASE = """
[base]
window.size = 24.0
fibers = { count = 60, length = 8.0, radius = 1.5 }
packing.max_steps = 400
estimators = { every = 25, voxel_size = 1.0 }
"""


def small_sweep_text(points: int, seeds: int, checkpoint_every: int = 20) -> str:
    """A sweep file of ``points`` values of ``orientation.beta`` x ``seeds`` seeds of :data:`SMALL_BASE`."""
    betas = ", ".join(f"{0.5 + 0.5 * i:g}" for i in range(points))
    return (f"seeds = {seeds}\n" + SMALL_BASE + f'\n[grid]\n"orientation.beta" = [{betas}]\n'
            + f"\n[pack]\ncheckpoint_every = {checkpoint_every}\n")


def worker_session(packings: int, warmup: int, out: str | Path | None = None, snapshot: bool = True
                   ) -> dict[str, Any]:
    """``packings`` realizations through :func:`fiberstudio.jobs.sweep.run_one` in this process (folders removed as
    they are checked); RSS and objects after ``warmup`` and at the end."""
    from fiberstudio.jobs.sweep import loads_sweep, run_one

    if not 1 <= warmup < packings:
        raise ValueError("need 1 <= warmup < packings")
    sw = loads_sweep(small_sweep_text(1, packings, checkpoint_every=0))
    tmp = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="fs-worker-session-"))
    tmp.mkdir(parents=True, exist_ok=True)
    rss: list[int] = []
    statuses: Counter[str] = Counter()
    counts0: dict[str, int] = {}
    t0 = time.perf_counter()
    t_warm = t0
    try:
        for i, rz in enumerate(sw.realizations):
            rd = tmp / rz.run_id
            row = run_one(rz.config.to_dict(), str(rd), snapshot=snapshot, threads=1)
            statuses[str(row.get("status"))] += 1
            if snapshot and row.get("status") != "error" and not (rd / "snapshot.png").exists():
                statuses["no_snapshot"] += 1
            shutil.rmtree(rd, ignore_errors=True)
            rss.append(rss_bytes())
            if i == warmup - 1:
                counts0 = count_objects()
                rss[-1] = rss_bytes()
                t_warm = time.perf_counter()
        counts1 = count_objects()
        rss[-1] = rss_bytes()
    finally:
        if out is None:
            shutil.rmtree(tmp, ignore_errors=True)
    res = _summary(rss, warmup, counts0, counts1, time.perf_counter() - t_warm, packings - warmup)
    res.update(packings=packings, statuses=dict(statuses), snapshot=snapshot)
    return res


# -------------------------------------------------------------------------------------------- killed workers
def _workers_of(pid: int) -> list[int]:
    """The Dask worker processes (multiprocessing spawn children) of the sweep process ``pid``."""
    import psutil

    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []
    out = []
    for k in kids:
        try:
            if any("spawn_main" in a for a in k.cmdline()):
                out.append(k.pid)
        except psutil.Error:
            continue
    return out


def _done_count(results: Path) -> int:
    try:
        with open(results, newline="", encoding="utf-8") as fh:
            return sum(1 for r in csv.DictReader(fh) if r.get("status") not in ("pending", None, ""))
    except (OSError, csv.Error):
        return 0


def killed_sweep(out: str | Path, *, points: int, seeds: int, kills: int, workers: int = 2, seed: int = 0,
                 timeout: float = 900.0) -> dict[str, Any]:
    """Run ``fiberstudio sweep`` on :func:`small_sweep_text` in a child process and kill one of its worker
    processes (SIGKILL) ``kills`` times at random moments (seeded by ``seed``).

    The moments: a progress mark drawn uniformly in 10-85 % of the realizations for each kill (sorted), then a
    random delay of 0-0.3 s once the mark is passed. Returns the kills (time, realizations done, pid), the exit
    code and the tail of the sweep's stderr.
    """
    import numpy as np

    outp = Path(out)
    outp.parent.mkdir(parents=True, exist_ok=True)
    sweep_file = outp.parent / f"{outp.name}.sweep.toml"
    sweep_file.write_text(small_sweep_text(points, seeds), encoding="utf-8")
    n = points * seeds
    rng = np.random.default_rng(seed)
    marks = sorted(int(m) for m in rng.uniform(0.10 * n, 0.85 * n, size=kills))
    delays = rng.uniform(0.0, 0.3, size=kills)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(NUMBA_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    err_path = outp.parent / f"{outp.name}.stderr.txt"
    t0 = time.perf_counter()
    with open(err_path, "w", encoding="utf-8") as err:
        proc = subprocess.Popen([sys.executable, "-m", "fiberstudio", "sweep", str(sweep_file), "-o", str(outp),
                                 "--workers", str(workers), "--threads", "1", "--dashboard", "none", "--quiet"],
                                env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        done_kills: list[dict[str, Any]] = []
        killed: set[int] = set()
        try:
            for mark, delay in zip(marks, delays):
                while proc.poll() is None and _done_count(outp / "results.csv") < mark:
                    if time.perf_counter() - t0 > timeout:
                        raise TimeoutError("the sweep did not progress")
                    time.sleep(0.005)
                time.sleep(float(delay))
                pids = [p for p in _workers_of(proc.pid) if p not in killed]
                while proc.poll() is None and not pids:  # the last kill's worker is still restarting
                    time.sleep(0.01)
                    pids = [p for p in _workers_of(proc.pid) if p not in killed]
                if proc.poll() is not None:
                    break
                victim = int(rng.choice(pids))
                with_done = _done_count(outp / "results.csv")
                try:
                    os.kill(victim, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                killed.add(victim)
                done_kills.append({"seconds": time.perf_counter() - t0, "done": with_done, "pid": victim})
            rc = proc.wait(timeout=max(1.0, timeout - (time.perf_counter() - t0)))
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    tail = err_path.read_text(encoding="utf-8", errors="replace").splitlines()[-20:]
    return {"realizations": n, "kills": done_kills, "kills_asked": kills, "returncode": rc,
            "seconds": time.perf_counter() - t0, "stderr_tail": tail, "sweep_file": str(sweep_file)}


def _same(text: str, value: Any) -> bool:
    """Whether a results.csv cell shows ``value`` as the sweep writes it (``fiberstudio.jobs.sweep.cell``)."""
    from fiberstudio.jobs.sweep import cell

    v = cell(value)
    return text == ("" if v == "" else str(v))


def check_sweep(out: str | Path) -> tuple[list[str], dict[str, Any]]:
    """Every problem found in a finished sweep folder (an empty list: none), and a summary.

    Checked: one ``results.csv`` row per realization of ``OUT/sweep.toml``, no other folder; each folder's
    ``config.toml`` is the realization's config, ``state.npz`` loads and is at the report's step,
    ``report.json`` has a final status, its seed and no error, ``history.csv`` ends at that step; no
    ``*.tmp`` file, ``error.txt`` or lock file anywhere; every row equals its folder's ``report.json``.
    """
    from engine.config import load_toml
    from engine.errors import ConfigError, StateError
    from engine.state import load_state
    from fiberstudio.jobs.lock import LOCK_NAME
    from fiberstudio.jobs.sweep import FINISHED, load_sweep, row_from_report

    outp = Path(out)
    problems: list[str] = []
    sw = load_sweep(outp / "sweep.toml")
    with open(outp / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    by_dir = Counter(r["run_dir"] for r in rows)
    for d, c in by_dir.items():
        if c != 1:
            problems.append(f"{d}: {c} rows in results.csv")
    want = {f"runs/{rz.run_id}": rz for rz in sw.realizations}
    for d in sorted(set(want) - set(by_dir)):
        problems.append(f"{d}: no row in results.csv")
    for d in sorted(set(by_dir) - set(want)):
        problems.append(f"{d}: a row of no realization")
    folders = {f"runs/{p.name}" for p in (outp / "runs").iterdir() if p.is_dir()}
    for d in sorted(folders - set(want)):
        problems.append(f"{d}: a folder of no realization")
    leftovers = [p for p in outp.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name
                 or p.name in (LOCK_NAME, "error.txt")]
    problems += [f"{p.relative_to(outp)}: left behind" for p in leftovers]
    actions: Counter[str] = Counter()
    statuses: Counter[str] = Counter()
    for row in rows:
        d = row["run_dir"]
        rz = want.get(d)
        if rz is None:
            continue
        rd = outp / d
        actions[row.get("action", "")] += 1
        statuses[row.get("status", "")] += 1
        if row.get("error"):
            problems.append(f"{d}: results.csv error {row['error']!r}")
        try:
            rep = json.loads((rd / "report.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            problems.append(f"{d}: report.json unreadable ({e})")
            continue
        if rep.get("status") not in FINISHED or "error" in rep or rep.get("seed") != rz.seed:
            problems.append(f"{d}: report.json status {rep.get('status')!r}, seed {rep.get('seed')!r}, "
                            f"error {rep.get('error')!r}")
        try:
            if load_toml(rd / "config.toml") != rz.config:
                problems.append(f"{d}: config.toml is not the realization's config")
        except ConfigError as e:
            problems.append(f"{d}: config.toml unreadable ({e})")
        try:
            _system, meta, _arrays = load_state(rd / "state.npz")
            if meta.get("step") != rep.get("steps"):
                problems.append(f"{d}: state.npz at step {meta.get('step')}, report.json {rep.get('steps')}")
        except StateError as e:
            problems.append(f"{d}: state.npz unreadable ({e})")
        try:
            with open(rd / "history.csv", newline="", encoding="utf-8") as fh:
                hist = list(csv.reader(fh))
            if hist[0][0] != "step" or int(hist[-1][0]) != rep.get("steps"):
                problems.append(f"{d}: history.csv ends at step {hist[-1][0]}, report.json {rep.get('steps')}")
        except (OSError, ValueError, IndexError) as e:
            problems.append(f"{d}: history.csv unreadable ({e})")
        for k, v in row_from_report(rep).items():
            if k == "error":
                continue
            if not _same(row.get(k, ""), v):
                problems.append(f"{d}: results.csv {k} = {row.get(k)!r}, report.json {v!r}")
    return problems, {"rows": len(rows), "actions": dict(actions), "statuses": dict(statuses),
                      "folders": len(folders)}


# -------------------------------------------------------------------------------------------------- figures
def run_child(args: list[str], timeout: float, gui: bool = False) -> dict[str, Any]:
    """Run ``python -m benchmarks.bench_session ARGS --json`` in a fresh process (under xvfb-run for the GUI
    when there is no display) and return its JSON."""
    cmd = [sys.executable, "-m", "benchmarks.bench_session", *args, "--json"]
    env = dict(os.environ)
    # one numba thread, as a sweep worker of a 2-core LocalCluster packs: memory is measured here, not speed (and
    # two threads on a shared, busy 2-core machine make each parallel kernel wait for a descheduled thread)
    env["NUMBA_NUM_THREADS"] = "1"
    if gui and not env.get("DISPLAY"):
        xvfb = shutil.which("xvfb-run")
        if xvfb is None:
            raise RuntimeError("the GUI session needs a display or xvfb-run (Debian packages: xvfb xauth)")
        cmd = [xvfb, "-a", "-s", "-screen 0 1280x1024x24 -noreset", *cmd]
    if gui:
        env["QT_QPA_PLATFORM"] = "xcb"
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({res.returncode}): {res.stderr.strip()[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


#: (cycles, warm-up cycles) of the GUI session and (packings, warm-up packings) of the worker's: quick (the
#: sizes of ``make test``, tests/fiberstudio/test_long_session.py) and full
QUICK_GUI, FULL_GUI = (15, 5), (200, 20)
QUICK_WORKER, FULL_WORKER = (40, 10), (500, 50)


def run(quick: bool = False) -> dict[str, float]:
    """The three measurements; quick: the sizes of ``make test``."""
    out: dict[str, float] = {}
    cycles, warm_c = QUICK_GUI if quick else FULL_GUI
    packings, warm_p = QUICK_WORKER if quick else FULL_WORKER
    points, seeds, kills = (3, 8, 2) if quick else (4, 50, 4)

    w = run_child(["worker", "--packings", str(packings), "--warmup", str(warm_p)], timeout=3600)
    out.update({"worker_packings": w["packings"], "worker_rss_after_warmup_mb": w["rss_after_warmup_mb"],
                "worker_rss_end_mb": w["rss_end_mb"], "worker_rss_growth_pct": w["rss_growth_pct"],
                "worker_s_per_packing": w["seconds_per_item"]})
    for k, v in w["objects_growth"].items():
        out[f"worker_{k}_growth"] = v

    with tempfile.TemporaryDirectory(prefix="fs-bench-kill-") as tmp:
        k = killed_sweep(Path(tmp) / "OUT", points=points, seeds=seeds, kills=kills, seed=22)
        problems, summary = check_sweep(Path(tmp) / "OUT")
    out.update({"kill_realizations": k["realizations"], "kill_kills": len(k["kills"]),
                "kill_exit_code": k["returncode"], "kill_seconds": k["seconds"], "kill_rows": summary["rows"],
                "kill_problems": len(problems)})
    for a, c in summary["actions"].items():
        out[f"kill_action_{a}"] = c
    for p in problems[:5]:
        print(f"bench_session: killed sweep: {p}", file=sys.stderr)

    try:
        g = run_child(["gui", "--cycles", str(cycles), "--warmup", str(warm_c)], timeout=7200, gui=True)
    except (RuntimeError, subprocess.TimeoutExpired) as e:
        print(f"bench_session: GUI session not measured: {e}", file=sys.stderr)
        out["gui_cycles"] = 0
        return out
    out.update({"gui_cycles": g["cycles"], "gui_balls": g["n_balls"],
                "gui_rss_after_warmup_mb": g["rss_after_warmup_mb"],
                "gui_rss_end_mb": g["rss_end_mb"], "gui_rss_growth_pct": g["rss_growth_pct"],
                "gui_s_per_cycle": g["seconds_per_item"]})
    for k2, v in g["objects_growth"].items():
        out[f"gui_{k2}_growth"] = v
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_session", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    g = sub.add_parser("gui", help="Generate + Run + Reset cycles in the desktop app (needs a display)")
    g.add_argument("--cycles", type=int, default=200)
    g.add_argument("--warmup", type=int, default=20)
    g.add_argument("--steps", type=int, default=40, help="steps each Run packs before Pause")
    w = sub.add_parser("worker", help="packings through run_one in this process")
    w.add_argument("--packings", type=int, default=500)
    w.add_argument("--warmup", type=int, default=50)
    w.add_argument("--no-snapshot", action="store_true")
    k = sub.add_parser("kill", help="a sweep whose workers are killed at random moments")
    k.add_argument("--points", type=int, default=4)
    k.add_argument("--seeds", type=int, default=50)
    k.add_argument("--kills", type=int, default=4)
    k.add_argument("--seed", type=int, default=22)
    k.add_argument("--out", help="sweep folder (default: a temporary one, removed)")
    for p in (g, w, k):
        p.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.what == "gui":
        res = gui_session(a.cycles, a.warmup, a.steps)
    elif a.what == "worker":
        res = worker_session(a.packings, a.warmup, snapshot=not a.no_snapshot)
    else:
        tmp = None if a.out else tempfile.mkdtemp(prefix="fs-kill-")
        out = Path(a.out) if a.out else Path(tmp) / "OUT"
        try:
            res = killed_sweep(out, points=a.points, seeds=a.seeds, kills=a.kills, seed=a.seed)
            problems, summary = check_sweep(out)
            res.update(problems=problems, summary=summary)
        finally:
            if tmp:
                shutil.rmtree(tmp, ignore_errors=True)
    if a.json:
        print(json.dumps(res, default=float))
    else:
        for key, v in res.items():
            if key != "rss_mb":
                print(f"{key}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
