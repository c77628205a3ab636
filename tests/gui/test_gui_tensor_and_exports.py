"""Issue 21 in the desktop app (pytest-qt, xcb under Xvfb, the fixtures of tests/gui/conftest.py): the
orientation tensor field of the parameter panel, the target against the achieved tensor after a packing, and the
export menu's contacts CSV, contact-phase voxel image and Abaqus mesh."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.gui.marks import GUI_MARKS
from tests.gui.window_helpers import WAIT, child, generate, type_into

pytestmark = GUI_MARKS  # the window fixture `win` and the xcb switch: tests/gui/conftest.py

PLANAR = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]
TILTED = [[0.25, 0.1, 0.0], [0.1, 0.25, 0.0], [0.0, 0.0, 0.5]]
SMALL = {"fibers.count": 8, "window.size": [50, 50, 50]}


def generate_and_pack(qtbot, w) -> None:
    """Generate, then Run until the packing and its end step are done."""
    generate(qtbot, w)
    w.act["run"].trigger()
    qtbot.waitUntil(lambda: w.model.end_done and not w.model.running, timeout=WAIT)


def test_the_tensor_field_greys_beta_and_axis_and_the_config_checks_it(win, qtbot):
    from engine.config import check_key
    from engine.errors import ConfigError
    from fiberstudio.gui.worker import cli_message

    beta, axis = child(win, "field_orientation.beta"), child(win, "field_orientation.axis")
    assert beta.isEnabled() and axis.isEnabled()
    type_into(qtbot, win, "orientation.tensor", "[[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0]]")
    assert win.panel.valid, win.panel.errors()
    assert not beta.isEnabled() and not axis.isEnabled()
    cfg = win.panel.config()
    assert cfg.orientation.tensor == PLANAR and cfg.orientation.beta is None and cfg.orientation.axis is None
    # nine numbers in a row are the same tensor, row by row
    type_into(qtbot, win, "orientation.tensor", "0.25, 0.1, 0, 0.1, 0.25, 0, 0, 0, 0.5")
    assert win.panel.valid and win.panel.config().orientation.tensor == TILTED

    # a bad tensor: the config's own error at the field, Generate off
    bad = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    type_into(qtbot, win, "orientation.tensor", str(bad))
    with pytest.raises(ConfigError) as e:
        check_key("orientation.tensor", bad)
    err = child(win, "error_orientation.tensor")
    assert err.isVisible() and err.text() == "error: " + cli_message(e.value)
    assert not win.panel.valid and not child(win, "generateButton").isEnabled()
    type_into(qtbot, win, "orientation.tensor", "[[0.5, 0.2], [0.2, 0.5]]")
    assert not win.panel.valid and "orientation.tensor" in win.panel.errors()

    # cleared: beta and axis are back, with values the config accepts
    type_into(qtbot, win, "orientation.tensor", "")
    assert win.panel.valid and beta.isEnabled() and axis.isEnabled()
    cfg = win.panel.config()
    assert cfg.orientation.tensor is None and cfg.orientation.beta == 1.0 and cfg.orientation.axis == "z"


def test_a_loaded_tensor_config_fills_the_field_and_packs_to_it(win, qtbot):
    from engine.estimators import orientation_tensor
    from engine.presets import preset

    cfg = preset("table1-beta1").with_values({**SMALL, "orientation.tensor": TILTED})
    win.panel.set_config(cfg)
    assert win.panel.valid and win.panel.config() == cfg
    assert not child(win, "field_orientation.beta").isEnabled()
    shown = child(win, "orientationTensors")
    assert not shown.isVisible()
    generate_and_pack(qtbot, win)
    assert win.worker.packer.config.orientation.tensor == TILTED
    qtbot.waitUntil(lambda: shown.isVisible(), timeout=WAIT)
    # the achieved tensor is the report's: the fibers' chords, computed here again from the packed system
    s = win.worker.packer.system
    ch = s.x[s.offsets[1:] - 1] - s.x[s.offsets[:-1]]
    achieved = orientation_tensor(ch / np.linalg.norm(ch, axis=1)[:, None])
    orient = win.model.orientation
    assert orient is not None
    np.testing.assert_allclose(orient.target, TILTED)
    np.testing.assert_allclose(orient.achieved, achieved, atol=1e-12)
    text = shown.text()
    assert "target" in text and "achieved" in text
    assert f"{achieved[0, 1]:.3f}" in text and f"{TILTED[2][2]:.3f}" in text
    assert f"{np.abs(achieved - np.array(TILTED)).max():.3f}" in text
    # a new system hides it again until its packing ends
    gen = win.view.gen
    win.act["reset"].trigger()
    qtbot.waitUntil(lambda: win.view.gen != gen, timeout=WAIT)
    qtbot.waitUntil(lambda: not shown.isVisible(), timeout=WAIT)


def test_the_export_menu_writes_contacts_a_contact_phase_and_an_abaqus_mesh(win, qtbot, tmp_path, monkeypatch):
    import meshio
    import tifffile
    from PySide6 import QtWidgets

    from engine.contacts import find_contacts
    from engine.presets import preset
    from engine.report import contact_distance

    win.panel.set_config(preset("table1-beta1").with_values(SMALL))
    generate_and_pack(qtbot, win)
    pk = win.worker.packer
    target = {"path": ""}
    monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName", staticmethod(lambda *a, **k: (target["path"], "")))
    menu = win.findChild(QtWidgets.QMenu, "exportMenu")
    actions = {a.objectName(): a for a in menu.actions()}
    for kind, name in (("contacts", "contacts.csv"), ("tiff_contacts", "c.tif"), ("abaqus", "mesh.inp")):
        target["path"] = str(tmp_path / name)
        actions[f"export_{kind}"].trigger()
        qtbot.waitUntil(lambda p=tmp_path / name: p.exists(), timeout=WAIT)
    qtbot.waitUntil(lambda: not win.model.calls, timeout=WAIT)
    assert not win.dialogs, win.last_error

    found = find_contacts(pk.system, contact_distance(pk.config, pk.system))
    rows = list(csv.DictReader((tmp_path / "contacts.csv").open()))
    assert len(rows) == len(found) > 0
    assert [(int(r["fiber_a"]), int(r["fiber_b"])) for r in rows] == [(c.fiber_a, c.fiber_b) for c in found]
    img = tifffile.imread(tmp_path / "c.tif")  # binary image with the contact phase 2
    assert set(np.unique(img).tolist()) == {0, 1, 2}
    m = meshio.read(tmp_path / "mesh.inp")
    sets = {k: sum(np.asarray(a).size for a in v if a is not None) for k, v in m.cell_sets.items()}
    assert sets["MATRIX"] + sets["FIBERS"] == m.cells_dict["hexahedron"].shape[0]
    assert sum(v for k, v in sets.items() if k.startswith("FIBER_")) == sets["FIBERS"]
