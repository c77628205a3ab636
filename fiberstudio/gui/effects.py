"""What the model asks the window to do (no Qt here): the effects of :meth:`fiberstudio.gui.model.AppModel.apply`.

Each effect is a frozen dataclass; the window (`fiberstudio.gui.window.MainWindow`) keeps one handler per
effect type and carries them out in order on its widgets. The model decides *what* happens (which dialog,
which text), the window only *how* (a ``QMessageBox``, the status bar).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["MESSAGE_MS", "Callback", "Effect", "KernelsReady", "MarkField", "RunActive", "ShowDialog", "ShowMessage",
           "ShowOrientation", "ShowStructure", "SystemShown", "ViewMessage"]

MESSAGE_MS = 6000  # how long a status bar message stays


@dataclass(frozen=True)
class Effect:
    """Something the window does to its widgets (base class)."""


@dataclass(frozen=True)
class ShowMessage(Effect):
    """A status bar message for ``ms`` milliseconds."""

    text: str
    ms: int = MESSAGE_MS


@dataclass(frozen=True)
class ShowDialog(Effect):
    """A non-blocking error dialog."""

    title: str
    text: str


@dataclass(frozen=True)
class MarkField(Effect):
    """An error at a parameter field (a live value the packer refused)."""

    key: str
    message: str


@dataclass(frozen=True)
class ViewMessage(Effect):
    """The 3D view's corner text."""

    text: str


@dataclass(frozen=True)
class KernelsReady(Effect):
    """The warm-up ended: collection back on, the start frozen; the thread switch interval back unless a run
    goes on."""

    restore_switch_interval: bool


@dataclass(frozen=True)
class SystemShown(Effect):
    """A new system: the panel's reference (and, for an opened state, its values), cleared curves, live values
    re-sent."""

    config: Any
    fill_panel: bool = False


@dataclass(frozen=True)
class RunActive(Effect):
    """A run started (True) or stopped (False): the fast poll, the run settings and the live view, or not."""

    on: bool


@dataclass(frozen=True)
class ShowStructure(Effect):
    """The parameter panel's line of what the packing kept of its random walk's structure (``text``, plain lines),
    or hidden when None (a new system, or a run that did not converge)."""

    text: str | None


@dataclass(frozen=True)
class ShowOrientation(Effect):
    """The parameter panel's target against achieved orientation tensor: ``text`` (HTML) shown, or hidden when
    None (a new system, not packed yet)."""

    text: str | None


@dataclass(frozen=True)
class Callback(Effect):
    """Call ``fn(result)`` (the ``on_done`` of a worker call)."""

    fn: Callable[[Any], None]
    result: Any
