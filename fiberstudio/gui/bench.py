"""Frame rate of the live view while packing: ``python -m fiberstudio.gui.bench [--balls N] [--seconds T]``.

Needs a display (``xvfb-run -a python -m fiberstudio.gui.bench`` for software OpenGL). Opens the window
with Table I fibers (l = 50, r = 5, 21 balls each) in a window scaled to keep Table I's density, with a
stop factor small enough that the packing runs throughout, runs the packing for T seconds and prints the
view's frames per second, the GUI-thread cost and spacing of the frames (medians), the packing's steps per
second, the longest stall of a 10 ms GUI-thread heartbeat (and the 99th percentile of its gaps; also the
longest stalls while the window starts and warms the kernels up, and while it generates the system), the tube
detail drawn, how long a pause took to stop the packing, and whether the live view lowered its detail
(coarser tubes, then centre lines; it does when, after the run's first second, frames cost the GUI thread more than
40 ms).
``--full-detail`` keeps the full tubes (no lowering) to measure them alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fiberstudio.gui.bench")
    ap.add_argument("--balls", type=int, default=21000, help="about this many balls (default 21000)")
    ap.add_argument("--seconds", type=float, default=6.0, help="measuring time while running (default 6)")
    ap.add_argument("--full-detail", action="store_true", help="never lower the live detail")
    args = ap.parse_args(argv)

    from PySide6 import QtCore

    from fiberstudio.gui.app import make_app, open_window

    app = make_app()
    n_fibers = max(1, round(args.balls / 21))
    side = 100.0 * (n_fibers / 100.0) ** (1.0 / 3.0)
    all_gaps: list[float] = []
    last = [time.perf_counter()]

    def beat() -> None:
        now = time.perf_counter()
        all_gaps.append(now - last[0])
        last[0] = now

    hb = QtCore.QTimer()
    hb.timeout.connect(beat)
    win = open_window(preset_name="table1-beta1", generate=False)
    last[0] = time.perf_counter()
    hb.start(10)
    win.panel.rows["fibers.count"].set_value(n_fibers)
    win.panel.rows["window.size"].set_value(round(side, 3))
    # the paper's stop limit grows as n^(4/3), the total force as n: 1000 fibers meet it within ~200 steps, so
    # a much smaller factor keeps the packing running for the whole measurement
    win.panel.rows["packing.stop_factor"].set_value(1e-6)

    def wait(cond, timeout: float) -> bool:  # polls every 2 ms: the resolution of the pause latency
        t = time.perf_counter()
        while not cond() and time.perf_counter() - t < timeout:
            app.processEvents()
            time.sleep(0.002)
        return bool(cond())

    def run_loop_until(cond, timeout: float, then: float = 0.0) -> None:
        """A real Qt event loop (as the app runs) until ``cond()`` holds, and ``then`` seconds more."""
        loop = QtCore.QEventLoop()
        t_end = [time.perf_counter() + timeout]

        def check() -> None:
            now = time.perf_counter()
            if cond() and t_end[0] > now + then:
                t_end[0] = now + then
            if now >= t_end[0]:
                loop.quit()

        poll = QtCore.QTimer()
        poll.timeout.connect(check)
        poll.start(5)
        loop.exec()
        poll.stop()

    # the start: the window shows and the kernels warm up; the GUI thread's longest stall until 0.3 s after
    run_loop_until(lambda: win.worker.ready, 120, then=0.3)
    start_gaps = list(all_gaps)
    all_gaps.clear()
    win.generate()
    run_loop_until(lambda: win._snap is not None and win._snap.n_fibers == n_fibers and win.view.scene is not None,
                   120, then=0.3)
    generate_gaps = list(all_gaps)
    if args.full_detail:
        win.view.note_frame = lambda seq: None
    win.run()
    # running, then 1 s to settle (the live preview switches in here if frames are slow)
    run_loop_until(lambda: win._running and win._snap.running, 30, then=1.0)
    costs: list[float] = []
    starts: list[float] = []
    draw = win.view.update_snapshot

    def timed(snap) -> None:  # the GUI-thread cost of each live frame (scene update + render)
        starts.append(time.perf_counter())
        draw(snap)
        costs.append(time.perf_counter() - starts[-1])

    win.view.update_snapshot = timed
    f0, s0, t0 = win.view.frame_count, win._snap.step, time.perf_counter()
    all_gaps.clear()
    run_loop_until(lambda: not win._running, args.seconds)  # the measured part (it ends early if the run does)
    dt = time.perf_counter() - t0
    frames = win.view.frame_count - f0
    out = {"balls": win._snap.n_balls, "status": win._snap.status, "step": win._snap.step, "seconds": dt,
           "frames": frames, "fps": frames / dt,
           "steps_per_second": (win._snap.step - s0) / dt, "max_gui_gap_s": max(all_gaps, default=0.0),
           "gui_gap_ms_p99": 1e3 * float(np.percentile(all_gaps, 99)) if all_gaps else None,
           "frame_cost_ms_median": 1e3 * float(np.median(costs)) if costs else None,
           "frame_interval_ms_median": 1e3 * float(np.median(np.diff(starts))) if len(starts) > 1 else None,
           "tube_sides_stride": [win.view.scene.n_sides, win.view.scene.ring_stride],
           "coarse_tubes": bool(win.view.coarsened), "line_preview": bool(win.view.preview),
           "start_max_gui_gap_s": max(start_gaps, default=0.0),
           "generate_max_gui_gap_s": max(generate_gaps, default=0.0),
           "platform": app.platformName()}
    t_pause = time.perf_counter()
    win.pause()
    wait(lambda: not win.worker.running, 10)
    out["pause_latency_ms"] = 1e3 * (time.perf_counter() - t_pause)
    win.discard_on_close = True
    win.close()
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
