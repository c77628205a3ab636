"""The window's file work: presets, configuration files, states, exports, and unsaved work on close.

:class:`FileActions` is what the File, Presets and Export menus do on a `fiberstudio.gui.window.MainWindow`
(which keeps the same methods as its public slots: ``load_preset``, ``load_config``, ``save_config``,
``open_path``, ``export``, ...). Where the parameters came from and whether they are saved is the window's
:class:`fiberstudio.gui.model.AppModel`'s; the exports themselves run on the worker
(`fiberstudio.gui.exports`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6 import QtWidgets

from engine.config import load_toml, save_toml
from engine.errors import ConfigError
from engine.presets import PRESETS, preset
from fiberstudio.gui.events import cli_message
from fiberstudio.gui.exports import EXPORTS, export_job

if TYPE_CHECKING:
    from fiberstudio.gui.window import MainWindow

__all__ = ["FileActions"]

_CONFIG_FILTER = "Configuration (*.toml)"


class FileActions:
    """Presets, TOML configurations, states and exports of ``win``."""

    def __init__(self, win: MainWindow) -> None:
        self.win = win

    # ------------------------------------------------------------------------------------- configurations
    def load_preset(self, name: str) -> None:
        """The named preset in the panel (press Generate to use it)."""
        w = self.win
        try:
            cfg = preset(name)
        except ConfigError as e:
            w.show_error("Unknown preset", cli_message(e))
            return
        w.panel.set_config(cfg)
        w.model.preset_chosen(name, cfg)
        i = w.panel.preset_combo.findText(name)
        if i >= 0:
            w.panel.preset_combo.setCurrentIndex(i)
        w.show_message(f"preset {name}: {PRESETS[name][0]} — press Generate")
        w.refresh_title()

    def load_config(self, path: str | Path) -> bool:
        """A TOML configuration in the panel; False (after an error dialog) if it cannot be read."""
        w = self.win
        try:
            cfg = load_toml(path)
        except ConfigError as e:
            w.show_error("Cannot open the configuration", cli_message(e))
            return False
        w.panel.set_config(cfg)
        w.model.config_opened(path, cfg)
        w.show_message(f"opened {path} — press Generate to apply the shape parameters")
        w.refresh_title()
        return True

    def save_config(self, path: str | Path) -> bool:
        """Write the panel's configuration; False if a field is bad or the file cannot be written."""
        w = self.win
        cfg = w.panel.config()
        if cfg is None:
            return False
        try:
            save_toml(cfg, path)
        except OSError as e:
            w.show_error("Save failed", f"{path}: cannot write ({e.strerror or e})")
            return False
        w.model.config_saved(path, cfg)
        w.show_message(f"wrote {path}")
        w.refresh_title()
        return True

    def open_path(self, path: str | Path) -> None:
        """A state (``.npz``: opened by the worker) or a configuration (anything else)."""
        p = str(path)
        if p.lower().endswith(".npz"):
            self.win.open_state(p)
        else:
            self.load_config(p)

    def open_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self.win, "Open a configuration or a state", str(self.win.model.folder()),
            "Config or state (*.toml *.npz);;Configuration (*.toml);;State (*.npz);;All files (*)")
        if path:
            self.open_path(path)

    def save_config_dialog(self) -> None:
        w = self.win
        if w.panel.config() is None:
            w.show_error("Cannot save", "Fix the marked fields first.")
            return
        path = self._ask_path("Save the configuration", w.model.config_path, "config.toml", _CONFIG_FILTER)
        if path:
            self.save_config(path)

    # ------------------------------------------------------------------------------------------ fitting
    def fit_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self.win, "Fit to centre lines", str(self.win.model.folder()),
            "Centre lines (*.csv *.vtp);;All files (*)")
        if path:
            self.fit_centrelines(path)

    def fit_centrelines(self, path: str | Path) -> None:
        """Fit the model to the centre lines in ``path`` on the worker thread (`fiberstudio.jobs.fit`, without
        the packing) and load the fitted configuration into the panel (press Generate to use it)."""
        w = self.win
        path = str(path)

        def job(_packer: Any) -> Any:
            from fiberstudio.jobs.fit import fit_centrelines

            return fit_centrelines(path, pack=False)

        def done(res: Any) -> None:
            w.panel.set_config(res.config)
            w.model.config_fitted(path, res.config)
            f = res.fitted
            w.show_message(f"fitted {res.measured['n_fibers']} fibers of {Path(path).name}: kappa1 {f['kappa1']:.4g}, "
                           f"kappa2 {f['kappa2']:.4g} — press Generate", 15000)
            w.refresh_title()

        w.show_message(f"fitting {Path(path).name}…")
        w.call_in_worker(job, done, title="Fit failed")

    # -------------------------------------------------------------------------------------------- exports
    def export_dialog(self, kind: str) -> None:
        _k, text, filt, name = {e[0]: e for e in EXPORTS}[kind]
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self.win, "Export " + text.rstrip("…"),
                                                        str(self.win.model.folder() / name), filt)
        if path:
            if not Path(path).suffix:  # a name typed without one: the kind's, so that readers know the file
                path = str(Path(path).with_suffix(Path(name).suffix))
            self.export(kind, path)

    def export(self, kind: str, path: str | Path, on_done: Callable[[Any], None] | None = None) -> None:
        """Write one export; the work runs on the worker thread with the CLI's functions (the PNG here)."""
        w = self.win
        path = str(path)
        if kind == "png":
            try:
                w.view.save_png(path)
            except (ConfigError, OSError, RuntimeError) as e:
                w.show_error("Export failed", cli_message(e) if isinstance(e, ConfigError) else str(e))
                return
            w.show_message(f"wrote {path}")
            if on_done:
                on_done(path)
            return

        def done(p: str) -> None:
            if kind == "state":
                w.model.state_saved(p)
                w.refresh_title()
            w.show_message(f"wrote {p}")
            if on_done:
                on_done(p)

        w.call_in_worker(export_job(kind, path, w.view.mode, lambda: w.worker.runner), done, title="Export failed")

    # ------------------------------------------------------------------------------------------- closing
    def offer_save(self, what: str, close: Callable[[], None]) -> bool:
        """Ask whether to save the unsaved ``what`` ("packing state" or "configuration") before closing.

        Returns True if the window stays open: Cancel, or Save (``close()`` follows once it is saved).
        """
        w = self.win
        B = QtWidgets.QMessageBox.StandardButton
        snap = w.model.snap
        step = f" (step {snap.step})" if snap is not None and what == "packing state" else ""
        ans = QtWidgets.QMessageBox.question(w, "Unsaved work",
                                             f"The {what}{step} has not been saved. Save it before closing?",
                                             B.Save | B.Discard | B.Cancel, B.Save)
        if ans == B.Cancel:
            return True
        if ans != B.Save:
            return False
        if what == "packing state":
            w.worker.pause()
            path = self._ask_path("Save the packing state", w.model.state_path, "state.npz", "State (*.npz)")
            if path:
                self.export("state", path, on_done=lambda _p: close())
        else:
            path = self._ask_path("Save the configuration", w.model.config_path, "config.toml", _CONFIG_FILTER)
            if path and self.save_config(path):
                close()
        return True

    def _ask_path(self, title: str, current: Path | None, name: str, filt: str) -> str:
        """A file to save to ("" if cancelled), starting at ``current`` or ``name`` in the model's folder."""
        default = str(current or (self.win.model.folder() / name))
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self.win, title, default, filt)
        return path
