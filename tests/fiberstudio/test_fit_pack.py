"""The packing step of ``fit`` (`fiberstudio.jobs.fit._pack`): in memory, the same packed system, status, step count
and progress as a full ``run_pack`` into a folder, and no file or folder written."""

from __future__ import annotations

import tempfile
from types import SimpleNamespace

import numpy as np
import pytest

from engine.config import Config
from engine.fitting import measure, system_lines
from fiberstudio.jobs.fit import _pack
from fiberstudio.jobs.pack import run_pack

CFG = Config({"seed": 9, "window": {"size": [40.0] * 3}, "fibers": {"count": 30, "length": 14.0, "radius": 1.5},
              "bending": {"kappa1": 10.0, "kappa2": 100.0}, "packing": {"max_steps": 60}})
AXIS = [0.0, 0.0, 1.0]


def test_fit_packs_in_memory_as_run_pack_does(tmp_path, monkeypatch, one_thread):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where a temporary folder would go
    seen: list[tuple[str, float]] = []
    got = _pack(SimpleNamespace(config=CFG, measured={"axis": AXIS}), lambda st, fr: seen.append((st, fr)))
    assert list(scratch.iterdir()) == []
    # the reference: the whole packing written to a folder, measured the same way
    res = run_pack(CFG, tmp_path / "ref", quiet=True, snapshot=False)
    want = measure(system_lines(res.packer.system, "packed"), res.packer.system.box, axis=np.asarray(AXIS))
    assert got["status"] == res.status and got["steps"] == res.report["steps"] > 0
    for k, v in want.items():
        if not k.startswith("_"):
            np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(v), err_msg=k)
    assert not any(k.startswith("_") for k in got)
    # one progress call per step, a rising fraction of the step budget, within [0, 1]
    fr = [f for st, f in seen if st == "packing"]
    assert len(fr) == got["steps"] and fr == sorted(fr) and 0 < fr[0] and fr[-1] <= 1.0
    assert fr[-1] == pytest.approx(min(1.0, got["steps"] / 60))
