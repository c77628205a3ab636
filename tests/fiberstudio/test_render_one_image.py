"""``render STATE -o FILE.png`` takes one path (`fiberstudio.commands.media.run_render`), with or without the
``--forces``/``--overlaps`` glyphs, and reads the state file once."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pyvista")

import engine.state  # noqa: E402
from engine.state import save_state  # noqa: E402
from engine.system import FiberSystem  # noqa: E402
from fiberstudio.cli import main  # noqa: E402


def two_overlapping_fibers() -> FiberSystem:
    """Two straight parallel chains (radius 0.8) 1.2 apart in a 12^3 window: side by side, their balls overlap, so
    the repulsion pushes them apart, across the chains."""
    t = np.linspace(2.0, 10.0, 9)
    a = np.stack([t, np.full(9, 5.4), np.full(9, 6.0)], axis=1)
    b = np.stack([t, np.full(9, 6.6), np.full(9, 6.0)], axis=1)
    mu = np.tile([1.0, 0, 0], (18, 1))
    return FiberSystem(np.vstack([a, b]), np.full(18, 0.8), mu, np.array([0, 9, 18]), np.full(3, 12.0),
                       np.tile([1.0, 0, 0], (2, 1)), np.full(18, 1.0), np.full(18, np.pi))


@pytest.fixture
def counted_loads(monkeypatch):
    calls: list[str] = []
    real = engine.state.load_state

    def load_state(path):
        calls.append(str(path))
        return real(path)

    monkeypatch.setattr(engine.state, "load_state", load_state)
    return calls


def test_forces_and_overlaps_read_the_state_once(tmp_path, counted_loads, capsys):
    import imageio.v3 as iio

    state = tmp_path / "s.npz"
    save_state(state, two_overlapping_fibers())
    plain, marked = tmp_path / "plain.png", tmp_path / "marked.png"
    assert main(["render", str(state), "-o", str(plain), "--size", "200", "150", "--view", "z"]) == 0
    assert counted_loads == [str(state)]
    counted_loads.clear()
    assert main(["render", str(state), "-o", str(marked), "--size", "200", "150", "--view", "z", "--forces",
                 "repulsion", "--overlaps"]) == 0
    assert counted_loads == [str(state)]
    assert "wrote" in capsys.readouterr().out
    a, b = iio.imread(plain).astype(int), iio.imread(marked).astype(int)
    assert a.shape == b.shape == (150, 200, 3)
    # the repulsion arrows (2.4 long, across the chains) stick out of the tubes: pixels of the marked picture change
    assert (np.abs(a - b).max(axis=-1) > 60).sum() > 50


def test_a_bad_saved_config_is_one_line_keyed_by_the_state(tmp_path, capsys):
    state = tmp_path / "s.npz"
    save_state(state, two_overlapping_fibers(), meta={"config_toml": "seed = [unclosed"})
    assert main(["render", str(state), "-o", str(tmp_path / "x.png"), "--overlaps"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {state}: invalid TOML")
    assert not (tmp_path / "x.png").exists()


def test_glyphs_beside_a_gallery_or_several_states_are_refused(tmp_path, capsys):
    state = tmp_path / "s.npz"
    save_state(state, two_overlapping_fibers())
    for extra in (["-o", str(tmp_path / "imgs")], ["--gallery", str(tmp_path / "g.png")]):
        assert main(["render", str(state), str(state), *extra, "--overlaps"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: forces: ")
    assert not (tmp_path / "imgs").exists() and not (tmp_path / "g.png").exists()
