"""Error types raised by the engine for bad input."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value (or file) is invalid.

    Parameters
    ----------
    key : str
        Dotted name of the offending key (``"packing.rho"``), or a file path.
    value : object
        The value that was given (None: none to show, e.g. for a file path key).
    reason : str
        Why it is refused, including the allowed range where there is one.
    """

    def __init__(self, key: str, value: object, reason: str) -> None:
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"{key}: {reason}" + ("" if value is None else f" (got {value!r})"))


class StateError(ValueError):
    """A state file is missing, corrupt, truncated or of the wrong layout."""

    def __init__(self, path: str, reason: str) -> None:
        self.key = str(path)
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")
