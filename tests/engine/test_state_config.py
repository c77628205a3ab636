"""`engine.state.state_config`: the config saved in a state, strict (Packer.load, the glyphs) or lenient (export)."""

from __future__ import annotations

import pytest

from engine.config import Config, dumps_toml
from engine.errors import ConfigError
from engine.state import state_config

CFG = Config({"seed": 11, "window": {"size": [30.0, 31.0, 32.0]}, "fibers": {"count": 7, "length": 9.0}})


def test_the_saved_config_is_parsed_back_exactly():
    meta = {"config_toml": dumps_toml(CFG)}
    for kw in ({}, {"default": None}):
        got = state_config(meta, "s.npz", **kw)
        assert isinstance(got, Config)
        assert got.seed == 11 and list(got.window.size) == [30.0, 31.0, 32.0] and got.fibers.count == 7


def test_without_a_saved_config_strict_gives_the_defaults_lenient_the_default():
    got = state_config({"step": 3})
    assert isinstance(got, Config) and dumps_toml(got) == dumps_toml(Config())
    sentinel = object()
    assert state_config({"step": 3}, default=sentinel) is sentinel
    assert state_config(None, default=sentinel) is sentinel  # not even a dict: a foreign file's metadata


@pytest.mark.parametrize("text,key", [("seed = [unclosed", "runs/a/state.npz"),
                                      ("[fibers]\ncount = -4\n", "fibers.count")])
def test_a_bad_saved_config_raises_unless_a_default_is_given(text, key):
    with pytest.raises(ConfigError) as e:
        state_config({"config_toml": text}, "runs/a/state.npz")
    assert e.value.key == key  # bad TOML: keyed by the name; a bad value: by its key
    assert state_config({"config_toml": text}, "runs/a/state.npz", default=None) is None
