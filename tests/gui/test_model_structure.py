"""What a converged packing kept of its random walk's structure, in the desktop app as ``fiberstudio pack`` prints
it: the worker's `Finished` carries the line and the note on a missed band, the model shows it below the
parameter panel's fields (``structureKept``) and hides it for a new system; the window test runs under Xvfb."""

from __future__ import annotations

import numpy as np

from fiberstudio.gui import effects as fx
from fiberstudio.gui.events import Finished, Generated
from fiberstudio.gui.model import AppModel
from tests.gui.headless import Cfg, new_system, wait_events
from tests.gui.headless import finished as finished_with
from tests.gui.marks import gui_test
from tests.gui.window_helpers import WAIT, child, generate
from tests.naive import kappa_ratios

TEXT = "kept of the walk's structure: kappa1-hat 0.50, kappa2-hat 0.90, beta-hat 1.01; volume fraction -0.20 points"
#: three large fibers in a small window: the whole fibers counted overshoot the request by about 4 points
FEW = {"seed": 3, "window.size": [30, 30, 30], "fibers.volume_fraction": 0.1, "fibers.length": 40.0,
       "fibers.radius": 3.0, "estimators.every": 0}


def finished(**over) -> Finished:
    return finished_with("converged", **{"max_overlap_limit": 0.5, "end_step_done": True, **over})


def test_finished_with_a_structure_shows_it_and_a_new_system_or_a_run_without_one_hides_it():
    m = AppModel()
    assert not [e for e in m.apply(finished()) if isinstance(e, fx.ShowStructure)]  # nothing shown: nothing to do
    assert fx.ShowStructure(TEXT) in m.apply(finished(structure=TEXT)) and m.structure == TEXT
    assert fx.ShowStructure(None) in m.apply(new_system(Generated, config=Cfg(default=None), gen=2))
    assert m.structure == ""
    m.apply(finished(structure=TEXT))
    assert fx.ShowStructure(None) in m.apply(finished_with("not_converged"))  # packed on, not converged


def test_the_headless_worker_reports_the_structure_kept_and_why_a_band_is_missed(worker):
    from engine.presets import preset
    from engine.randomwalk import random_walk
    from engine.voxel import voxelize
    from fiberstudio.gui.events import Command

    cfg = preset("table1-beta1").with_values({"fibers.count": None, **FEW})
    worker.submit(Command.GENERATE, cfg)
    worker.submit(Command.RUN)
    ev = wait_events(worker, lambda e: isinstance(e, Finished))[-1]
    assert ev.status == "converged"
    s = worker.packer.system
    walk = random_walk(cfg)
    k1, k2 = kappa_ratios(s.x, s.offsets, walk.x)  # SPEC 4's formulas written out, on the walk of the same seed
    line, note = ev.structure.split("\n")
    assert f"kappa1-hat {k1:.2f}, kappa2-hat {k2:.2f}" in line
    vf = float(voxelize(s.x, s.r, s.box, voxel_size=float(s.r.min()) / 5.0).mean())  # the image, not the count
    assert f"volume fraction {100.0 * (vf - 0.1):+.2f} points" in line
    counted = sum(np.pi * 9.0 * np.linalg.norm(np.diff(walk.x[a:b], axis=0), axis=1).sum() + 4.0 / 3.0 * np.pi * 27.0
                  for a, b in zip(walk.offsets[:-1], walk.offsets[1:])) / 30.0 ** 3
    assert counted > 0.115 and f"the whole fibers counted hold {100.0 * counted:.2f} %" in note


#: dense long stiff fibers (47 %, aspect ratio 11, kappa2 449): auto packs again from the walk and still loses the
#: bending (kappa2-hat about 0.3 of the walk's)
DENSE_STIFF = {"seed": 979027, "window": {"size": [62.24, 26.82, 66.43]},
               "fibers": {"volume_fraction": 0.468, "length": 77.07,
                          "radius": {"dist": "gamma", "mean": 3.79, "sd": 0.72}, "radius_mode": "per_fiber"},
               "orientation": {"beta": 0.865, "axis": "x"}, "bending": {"kappa1": 3.0, "kappa2": 449.1},
               "estimators": {"every": 0}}


def test_the_worker_does_not_send_a_run_packed_again_from_the_walk_to_schedule_bending(worker):
    from engine.config import Config
    from engine.randomwalk import random_walk
    from fiberstudio.gui.events import Command

    cfg = Config(DENSE_STIFF)
    worker.submit(Command.GENERATE, cfg)
    worker.submit(Command.RUN)
    ev = wait_events(worker, lambda e: isinstance(e, Finished))[-1]
    assert ev.status == "converged"
    assert any(e["name"] == "restart" and e["outcome"] != "skipped" for e in worker.runner.log)
    s = worker.packer.system
    k2 = kappa_ratios(s.x, s.offsets, random_walk(cfg).x)[1]
    assert k2 < 0.6
    line, note = ev.structure.split("\n")
    assert f"kappa2-hat {k2:.2f}" in line
    assert "restart round" in note and "did not keep it" in note and "schedule bending restores" not in note


@gui_test
def test_the_panel_shows_the_structure_kept_until_a_new_system(win, qtbot):
    from engine.presets import preset

    win.panel.set_config(preset("table1-beta1").with_values({"fibers.count": None, **FEW}))
    shown = child(win, "structureKept")
    generate(qtbot, win)
    assert not shown.isVisible()
    win.act["run"].trigger()
    qtbot.waitUntil(lambda: win.model.end_done and not win.model.running, timeout=WAIT)
    qtbot.waitUntil(lambda: shown.isVisible(), timeout=WAIT)
    assert shown.text() == win.model.structure and shown.text().startswith("kept of the walk's structure: ")
    assert "whole fibers counted" in shown.text()
    gen = win.view.gen
    win.act["reset"].trigger()
    qtbot.waitUntil(lambda: win.view.gen != gen, timeout=WAIT)
    qtbot.waitUntil(lambda: not shown.isVisible(), timeout=WAIT)


@gui_test
def test_the_panel_warns_of_a_request_no_hardcore_packing_holds(win, qtbot):
    """The parameter panel's summary shows `fiberstudio pack`'s warning (`engine.report.packing_warning`) for a
    volume fraction above the densest packing of cylinders, naming the key, drops it for one that fits, and
    shows the one for a related_path too small for the fibers as walked."""
    from engine.presets import preset

    summary = child(win, "configSummary")
    cfg = preset("table1-beta1").with_values({"fibers.count": None, **FEW})
    win.panel.set_config(cfg.with_values({"fibers.volume_fraction": 0.95}))
    qtbot.waitUntil(lambda: "more than any hardcore packing holds" in summary.text(), timeout=WAIT)
    assert "fibers.volume_fraction = 0.95" in summary.text() and "90.7 %" in summary.text()
    win.panel.set_config(cfg.with_values({"fibers.volume_fraction": 0.5}))
    qtbot.waitUntil(lambda: "requested volume fraction 50.00%" in summary.text(), timeout=WAIT)
    assert "hardcore" not in summary.text()
    # and of a related_path with which only stretched fibers are accepted (engine.report.packing_warning)
    win.panel.set_config(cfg.with_values({"fibers.volume_fraction": 0.5, "packing.related_path": 1}))
    qtbot.waitUntil(lambda: "packing.related_path = 1" in summary.text(), timeout=WAIT)
    assert "stretch by at least 90 %" in summary.text() and "hardcore" not in summary.text()
