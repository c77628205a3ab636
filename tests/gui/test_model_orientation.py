"""The GUI model's orientation tensors, without Qt: the keys a tensor makes inactive, the target against the
achieved tensor after a packing (an effect of `AppModel.apply`), and the worker's `Finished` carrying both."""

from __future__ import annotations

import numpy as np
import pytest

from fiberstudio.gui import effects as fx
from fiberstudio.gui.events import Finished, Generated
from fiberstudio.gui.model import AppModel, OrientationTensors, inactive_keys, orientation_text
from tests.gui.headless import Cfg, new_system, wait_events
from tests.gui.headless import finished as finished_with

TARGET = ((0.25, 0.1, 0.0), (0.1, 0.25, 0.0), (0.0, 0.0, 0.5))
ACHIEVED = ((0.27, 0.08, 0.01), (0.08, 0.22, -0.02), (0.01, -0.02, 0.51))


def finished(**over) -> Finished:
    """A converged packing with its end step applied."""
    return finished_with("converged", **{"max_overlap_limit": 0.5, "end_step_done": True, **over})


def generated() -> Generated:
    return new_system(Generated, n_fibers=3, n_balls=30, config=Cfg(default=None), gen=2)


def test_a_tensor_makes_beta_and_axis_inactive():
    assert inactive_keys({"orientation.tensor": [list(r) for r in TARGET]}) == {"orientation.beta",
                                                                              "orientation.axis"}
    assert inactive_keys({"orientation.tensor": None, "orientation.beta": 2.0}) == set()
    assert inactive_keys({}) == set()


def test_the_text_shows_both_tensors_and_their_largest_difference():
    text = orientation_text(TARGET, ACHIEVED)
    for v in (0.25, 0.1, 0.5, 0.27, 0.08, -0.02, 0.51):
        assert f"{v:.3f}" in text, v
    assert "max |achieved - target| 0.030" in text
    assert text.index("target") < text.index("achieved")
    with pytest.raises(ValueError):
        orientation_text(TARGET[:2], ACHIEVED)


def test_finished_with_tensors_shows_them_and_a_new_system_hides_them():
    m = AppModel()
    assert m.apply(finished()) == [fx.ShowMessage("converged at step 40; end step applied")]  # no tensors: as before
    assert m.orientation is None
    out = m.apply(finished(orientation_target=TARGET, orientation_final=ACHIEVED))
    shown = [e for e in out if isinstance(e, fx.ShowOrientation)]
    assert len(shown) == 1 and shown[0].text == orientation_text(TARGET, ACHIEVED)
    assert m.orientation == OrientationTensors(TARGET, ACHIEVED)
    assert np.isclose(m.orientation.difference, 0.03)
    out = m.apply(generated())
    assert fx.ShowOrientation(None) in out and m.orientation is None
    assert fx.ShowOrientation(None) not in m.apply(generated())  # hidden already: nothing to do


def test_the_headless_worker_reports_the_requested_and_the_achieved_tensor(worker):
    from engine.estimators import orientation_tensor
    from engine.presets import preset
    from engine.report import requested_tensor
    from fiberstudio.gui.events import Command

    cfg = preset("table1-beta1").with_values({"fibers.count": 6, "window.size": [40, 40, 40],
                                              "orientation.tensor": [list(r) for r in TARGET]})
    worker.submit(Command.GENERATE, cfg)
    worker.submit(Command.RUN)
    ev = wait_events(worker, lambda e: isinstance(e, Finished))[-1]  # fails naming the events if none comes
    s = worker.packer.system
    ch = s.x[s.offsets[1:] - 1] - s.x[s.offsets[:-1]]
    np.testing.assert_allclose(ev.orientation_final, orientation_tensor(ch / np.linalg.norm(ch, axis=1)[:, None]),
                               atol=1e-12)
    np.testing.assert_allclose(ev.orientation_target, requested_tensor(cfg))
