"""The parameter panel: one field per configuration key of `engine.config.SCHEMA`, grouped as in SPEC 5.

Every field is checked as it is edited, with `engine.config.check_key` for the key alone and then with the
whole configuration (`engine.config.Config`, which adds the cross checks such as "count or volume
fraction" and the window size against the interaction distance). A bad value is marked at its field with
the line the CLI prints for it (``error: <key>: <reason> (got <value>)``), and :attr:`ParamPanel.valid`
stays False until every field is good. Keys that shape the fibers (``shapes_fibers``) are marked as pending
while they differ from the configuration the shown system was generated with. Keys that do not apply given
another (`fiberstudio.gui.model.inactive_keys`: ``orientation.beta`` and ``orientation.axis`` while
``orientation.tensor`` is given) are greyed out and left out of the configuration. ``orientation.tensor`` is one
text field: the TOML matrix ``[[a11, a12, a13], [a12, a22, a23], [a13, a23, a33]]`` or its nine entries row by
row; the configuration's own check gives its errors. Under the orientation group, ``orientationTensors`` shows the
target against the achieved tensor after a packing.

Object names (for tests and style sheets): the editor of key ``k`` is ``field_<k>`` (``field_packing.rho``),
its error line ``error_<k>``; the seed button is ``newSeedButton``, the distribution menu buttons
``dist_<k>``.
"""

from __future__ import annotations

import html
import math
import random
from typing import Any

from PySide6 import QtCore, QtWidgets

from engine.config import DIST_PARAMS, GROUPS, SCHEMA, Config, Field, check_key, mean_of, parse_value
from engine.errors import ConfigError
from fiberstudio.gui.events import cli_message
from fiberstudio.gui.model import inactive_keys

__all__ = ["ParamPanel", "format_value", "parse_text"]

GROUP_TITLES = {
    "general": "Run", "window": "Window", "fibers": "Fibers", "orientation": "Orientation",
    "bending": "Bending", "packing": "Packing", "estimators": "Estimators",
}
UNITS = {"length": "", "deg": "deg", "x r_min": "× r_min", "x mean radius": "× mean r"}

ERROR_STYLE = "border: 1px solid #c62828; background: #fdecea;"


def format_value(v: Any) -> str:
    """Text of a value in a field: numbers short, lists comma-separated, tables as TOML inline tables."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isfinite(v) and v.is_integer() and abs(v) < 1e15:
            return str(int(v))
        return repr(v)
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(c) for c in v)
    if isinstance(v, dict):
        parts = []
        for k, c in v.items():
            parts.append(f'{k} = "{c}"' if isinstance(c, str) else f"{k} = {format_value(c)}")
        return "{" + ", ".join(parts) + "}"
    return str(v)


def toml_inline(v: Any) -> str:
    """A value as TOML inline syntax, nested tables and lists included (a schedule table in one line)."""
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return format_value(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_inline(c) for c in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_inline(c)}" for k, c in v.items()) + "}"
    return str(v)


def _number(text: str) -> Any:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return parse_value(text)


def parse_text(f: Field, text: str) -> Any:
    """The value a field's text stands for (TOML syntax; a bare word is a string, as with ``--set``)."""
    t = text.strip()
    k = f.kind
    if k in ("optint", "optfloat") and t == "":
        return None
    if t == "":
        return None
    if k in ("float", "int", "seed", "optint", "optfloat"):
        return _number(t)
    if k in ("vec3", "pair", "axis"):
        if "," in t and not t.startswith("["):
            t = "[" + t + "]"
        if k == "vec3" and "," not in t and not t.startswith("["):
            return _number(t)
        return parse_value(t)
    if k == "dist":
        if t.startswith("{"):
            return parse_value(t)
        return _number(t)
    if k == "schedule" and t.startswith("{"):
        return parse_value(t)
    if k == "tensor":
        if not t.startswith("["):
            t = "[" + t + "]"
        v = parse_value(t)
        if isinstance(v, list) and len(v) == 9 and not any(isinstance(c, list) for c in v):
            return [v[0:3], v[3:6], v[6:9]]  # nine entries, row by row
        return v
    return t


def _tooltip(f: Field) -> str:
    lines = [f"<b>{f.key}</b>", f.help]
    rng = "" if f.kind in ("dist", "axis", "str", "vec3") else f.range_text()
    if f.kind == "str":
        rng = f.range_text()
    if rng:
        lines.append(f"Allowed: {rng}")
    if f.unit:
        lines.append(f"Unit: {f.unit}")
    lines.append(f"Default: {format_value(f.default) or '(none)'}")
    if f.kind == "dist":
        lines.append("A number, or a TOML inline table, e.g. {dist = \"normal\", mean = 50, sd = 5}; dists: "
                     + ", ".join(d for d in DIST_PARAMS) + ".")
    if f.kind == "schedule":
        from engine.schedule import SCHEDULES

        lines.append("Named schedules:<br>" + "<br>".join(f"&nbsp;<b>{n}</b>: {sc.title}" for n, sc in
                                                         SCHEDULES.items()))
        lines.append("Or a TOML inline table of rounds, {name = ..., rounds = [{name = ..., steps = ..., "
                     "stop = ..., ...}]} (docs/schedules.md).")
    if f.shapes_fibers:
        lines.append("<i>Shapes the fibers: takes effect at the next Generate.</i>")
    elif f.group == "packing":
        lines.append("<i>Takes effect at the next packing step.</i>")
    return "<br>".join(lines)


class _Row:
    """One key: label, editor, unit and error line."""

    def __init__(self, panel: ParamPanel, f: Field) -> None:
        self.f = f
        self.panel = panel
        tip = _tooltip(f)
        self.label = QtWidgets.QLabel(f.name)
        self.label.setToolTip(tip)
        self.label.setObjectName(f"label_{f.key}")
        self.combo: QtWidgets.QComboBox | None = None
        self.edit: QtWidgets.QLineEdit | None = None
        self.extra: QtWidgets.QWidget | None = None
        if f.kind == "str":
            self.combo = QtWidgets.QComboBox()
            self.combo.addItems(list(f.choices))
            self.combo.currentTextChanged.connect(lambda _t: panel._edited(self))
            self.widget: QtWidgets.QWidget = self.combo
        elif f.kind in ("axis", "schedule"):
            self.combo = QtWidgets.QComboBox()
            self.combo.setEditable(True)
            self.combo.addItems(["x", "y", "z"] if f.kind == "axis" else list(f.choices))
            self.edit = self.combo.lineEdit()
            self.edit.textChanged.connect(lambda _t: panel._edited(self))
            self.widget = self.combo
        else:
            self.edit = QtWidgets.QLineEdit()
            self.edit.textChanged.connect(lambda _t: panel._edited(self))
            self.widget = self.edit
            if f.kind in ("optint", "optfloat"):
                self.edit.setPlaceholderText("(not set)")
            if f.kind == "dist":
                self.edit.setPlaceholderText("number or {dist = ...}")
            if f.kind == "tensor":
                self.edit.setPlaceholderText("(beta and axis) or [[a11, a12, a13], [a12, a22, a23], [a13, a23, a33]]")
        self.widget.setObjectName(f"field_{f.key}")
        self.widget.setToolTip(tip)
        self.unit = QtWidgets.QLabel(UNITS.get(f.unit, f.unit))
        self.unit.setObjectName(f"unit_{f.key}")
        self.unit.setStyleSheet("color: #666;")
        self.unit.setToolTip(tip)
        if f.kind == "dist":
            btn = QtWidgets.QToolButton()
            btn.setObjectName(f"dist_{f.key}")
            btn.setText("dist")
            btn.setToolTip("Enter a distribution table (filled in around the current mean)")
            btn.setPopupMode(QtWidgets.QToolButton.ToolButtonPopupMode.InstantPopup)
            menu = QtWidgets.QMenu(btn)
            menu.addAction("number (fixed)", lambda: self.fill_dist(None))
            for d in DIST_PARAMS:
                menu.addAction(d, lambda d=d: self.fill_dist(d))
            btn.setMenu(menu)
            self.extra = btn
        elif f.kind == "seed":
            btn = QtWidgets.QToolButton()
            btn.setObjectName("newSeedButton")
            btn.setText("new")
            btn.setToolTip("Draw a new random seed")
            btn.clicked.connect(self.new_seed)
            self.extra = btn
        self.error = QtWidgets.QLabel()
        self.error.setObjectName(f"error_{f.key}")
        self.error.setWordWrap(True)
        self.error.setStyleSheet("color: #c62828; font-size: 11px;")
        self.error.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.error.hide()
        self.message: str | None = None
        self.pending = False

    # value <-> text
    def text(self) -> str:
        if self.combo is not None and self.edit is None:
            return self.combo.currentText()
        return self.edit.text() if self.edit is not None else ""

    def set_value(self, v: Any) -> None:
        if self.combo is not None and self.edit is None:
            self.combo.setCurrentText(str(v))
        elif self.edit is not None:
            tables = self.f.kind == "schedule" and isinstance(v, dict) or self.f.kind == "tensor" and v is not None
            self.edit.setText(toml_inline(v) if tables else format_value(v))
            self.edit.setCursorPosition(0)  # a long table shows its start

    def value(self) -> Any:
        return parse_text(self.f, self.text())

    def fill_dist(self, dist: str | None) -> None:
        try:
            m = float(mean_of(check_key(self.f.key, self.value())))
        except (ConfigError, TypeError, ValueError):
            m = float(mean_of(self.f.default))
        m = float(f"{m:.6g}")
        tables = {
            None: m,
            "fixed": {"dist": "fixed", "value": m},
            "normal": {"dist": "normal", "mean": m, "sd": float(f"{0.1 * m:.4g}")},
            "lognormal": {"dist": "lognormal", "mean": m, "sd": float(f"{0.1 * m:.4g}")},
            "gamma": {"dist": "gamma", "mean": m, "sd": float(f"{0.1 * m:.4g}")},
            "uniform": {"dist": "uniform", "low": float(f"{0.8 * m:.4g}"), "high": float(f"{1.2 * m:.4g}")},
            "weibull": {"dist": "weibull", "shape": 10.0, "scale": m},
        }
        self.set_value(tables[dist])
        if self.edit is not None:
            self.edit.setFocus()

    def new_seed(self) -> None:
        self.set_value(random.SystemRandom().randrange(1, 2**31))

    # marks
    def set_error(self, message: str | None) -> None:
        self.message = message
        if message:
            self.error.setText("error: " + message)
            self.error.show()
            self.widget.setStyleSheet(ERROR_STYLE)
            self.widget.setProperty("invalid", True)
        else:
            self.error.hide()
            self.error.setText("")
            self.widget.setStyleSheet("")
            self.widget.setProperty("invalid", False)

    def set_pending(self, pending: bool) -> None:
        if pending == self.pending:
            return
        self.pending = pending
        self.label.setText(("● " if pending else "") + self.f.name)
        self.label.setStyleSheet("color: #b26a00; font-weight: bold;" if pending else "")
        self.label.setToolTip(_tooltip(self.f) + ("<br><b>Changed: press Generate to apply.</b>" if pending else ""))


class ParamPanel(QtWidgets.QWidget):
    """Every configuration key, validated as it is typed.

    Signals
    -------
    changed()
        After any edit, once the fields have been re-validated.
    validityChanged(bool)
    """

    changed = QtCore.Signal()
    validityChanged = QtCore.Signal(bool)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("paramPanel")
        self.rows: dict[str, _Row] = {}
        self._loading = False
        self._valid = True
        self._config: Config | None = None
        self._reference: Config | None = None
        self._external: dict[str, str] = {}

        outer = QtWidgets.QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        outer.setSpacing(4)

        top = QtWidgets.QHBoxLayout()
        top.setContentsMargins(6, 4, 6, 0)
        top.addWidget(QtWidgets.QLabel("Preset"))
        self.preset_combo = QtWidgets.QComboBox()
        self.preset_combo.setObjectName("presetCombo")
        self.preset_combo.setSizeAdjustPolicy(QtWidgets.QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.preset_combo.setMinimumContentsLength(12)
        top.addWidget(self.preset_combo, 1)
        outer.addLayout(top)

        scroll = QtWidgets.QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        body = QtWidgets.QWidget()
        vbox = QtWidgets.QVBoxLayout(body)
        vbox.setContentsMargins(6, 0, 6, 6)
        vbox.setSpacing(6)
        for group in ("general", *GROUPS):
            fields = [f for f in SCHEMA if f.group == group]
            if not fields:
                continue
            box = QtWidgets.QGroupBox(GROUP_TITLES.get(group, group.title()))
            box.setObjectName(f"group_{group}")
            grid = QtWidgets.QGridLayout(box)
            grid.setContentsMargins(6, 4, 6, 4)
            grid.setHorizontalSpacing(6)
            grid.setVerticalSpacing(2)
            grid.setColumnStretch(1, 1)
            r = 0
            for f in fields:
                row = _Row(self, f)
                self.rows[f.key] = row
                grid.addWidget(row.label, r, 0)
                if row.extra is not None:
                    h = QtWidgets.QHBoxLayout()
                    h.setSpacing(2)
                    h.addWidget(row.widget, 1)
                    h.addWidget(row.extra)
                    grid.addLayout(h, r, 1)
                else:
                    grid.addWidget(row.widget, r, 1)
                grid.addWidget(row.unit, r, 2)
                grid.addWidget(row.error, r + 1, 0, 1, 3)
                r += 2
            if group == "orientation":
                self.orientation_label = QtWidgets.QLabel()
                self.orientation_label.setObjectName("orientationTensors")
                self.orientation_label.setToolTip("The orientation tensor asked for (orientation.tensor, or the beta "
                                                  "distribution's) against the packed fibers' (their chords), as in "
                                                  "report.json")
                self.orientation_label.setStyleSheet("color: #333; font-size: 11px;")
                self.orientation_label.hide()
                grid.addWidget(self.orientation_label, r, 0, 1, 3)
            vbox.addWidget(box)
        vbox.addStretch(1)
        width = max(r.label.fontMetrics().horizontalAdvance("● " + r.f.name) for r in self.rows.values()) + 4
        for r in self.rows.values():
            r.label.setMinimumWidth(width)
        scroll.setWidget(body)
        outer.addWidget(scroll, 1)

        # below the parameters, always in view: what the last converged packing kept of its random walk
        self.structure_label = QtWidgets.QLabel()
        self.structure_label.setObjectName("structureKept")
        self.structure_label.setToolTip("What the converged packing kept of its random walk's structure (kappa1-hat, "
                                        "kappa2-hat and beta-hat over the walk's, the measured volume fraction "
                                        "against the request), as fiberstudio pack prints it and report.json's "
                                        "structure holds")
        self.structure_label.setStyleSheet("color: #1b5e20; padding: 2px 6px; font-size: 11px;")
        self.structure_label.setWordWrap(True)
        self.structure_label.setTextFormat(QtCore.Qt.TextFormat.PlainText)
        self.structure_label.hide()
        outer.addWidget(self.structure_label)

        self.pending_label = QtWidgets.QLabel()
        self.pending_label.setObjectName("pendingLabel")
        self.pending_label.setWordWrap(True)
        self.pending_label.setStyleSheet("color: #b26a00; padding: 2px 6px;")
        self.pending_label.hide()
        outer.addWidget(self.pending_label)

        self.summary = QtWidgets.QLabel()
        self.summary.setObjectName("configSummary")
        self.summary.setWordWrap(True)
        self.summary.setStyleSheet("color: #444; padding: 0px 6px;")
        outer.addWidget(self.summary)

        self.generate_button = QtWidgets.QPushButton("Generate")
        self.generate_button.setObjectName("generateButton")
        f = self.generate_button.font()
        f.setBold(True)
        self.generate_button.setFont(f)
        self.generate_button.setMinimumHeight(30)
        gl = QtWidgets.QHBoxLayout()
        gl.setContentsMargins(6, 0, 6, 6)
        gl.addWidget(self.generate_button)
        outer.addLayout(gl)

        self.set_config(Config())

    # -------------------------------------------------------------- values
    @property
    def valid(self) -> bool:
        return self._valid

    def config(self) -> Config | None:
        """The configuration in the fields, or None while any field is bad."""
        return self._config if self._valid else None

    def errors(self) -> dict[str, str]:
        return {k: r.message for k, r in self.rows.items() if r.message}

    def set_config(self, cfg: Config) -> None:
        self._loading = True
        try:
            for key, row in self.rows.items():
                row.set_value(cfg.get(key))
        finally:
            self._loading = False
        self._external.clear()
        self.revalidate()

    def set_reference(self, cfg: Config | None) -> None:
        """The configuration the shown system was generated with (for the pending marks)."""
        self._reference = cfg.copy() if cfg is not None else None
        self._update_pending()

    def pending_keys(self) -> list[str]:
        return [k for k, r in self.rows.items() if r.pending]

    def set_orientation_text(self, text: str | None) -> None:
        """Show the target against the achieved orientation tensor (HTML), or hide it (None)."""
        _show_text(self.orientation_label, text)

    def set_structure_text(self, text: str | None) -> None:
        """Show what the packing kept of its random walk's structure (plain lines), or hide it (None)."""
        _show_text(self.structure_label, text)

    def set_external_error(self, key: str, message: str | None) -> None:
        """Mark a field with an error found elsewhere (e.g. by the packer)."""
        row = self._row_for(key)
        if row is None:
            return
        if message:
            self._external[row.f.key] = message
        else:
            self._external.pop(row.f.key, None)
        self.revalidate()

    # ---------------------------------------------------------- validation
    def _row_for(self, key: str) -> _Row | None:
        while key:
            if key in self.rows:
                return self.rows[key]
            if "." not in key:
                return None
            key = key.rsplit(".", 1)[0]
        return None

    def _edited(self, row: _Row) -> None:
        if self._loading:
            return
        self._external.pop(row.f.key, None)
        f = row.f
        # count and volume fraction exclude each other: typing one clears the other
        if f.key in ("fibers.count", "fibers.volume_fraction") and row.text().strip():
            other = self.rows["fibers.volume_fraction" if f.key == "fibers.count" else "fibers.count"]
            if other.text().strip():
                self._loading = True
                try:
                    other.set_value(None)
                finally:
                    self._loading = False
        self.revalidate()

    def revalidate(self) -> None:
        values: dict[str, Any] = {}
        messages: dict[str, str] = {}
        inactive = self._inactive()
        for key, row in self.rows.items():
            if key in inactive:
                values[key] = None
                continue
            try:
                values[key] = check_key(key, row.value())
            except ConfigError as e:
                messages[key] = cli_message(e)
        cfg = None
        if not messages:
            data: dict[str, Any] = {}
            for key, v in values.items():
                if v is None:
                    continue
                if "." in key:
                    g, n = key.split(".", 1)
                    data.setdefault(g, {})[n] = v
                else:
                    data[key] = v
            fib = data.setdefault("fibers", {})
            if "volume_fraction" not in fib:  # an empty count must not fall back to the default count
                fib["count"] = values.get("fibers.count")
            try:
                cfg = Config(data)
            except ConfigError as e:
                row = self._row_for(e.key)
                messages[row.f.key if row else "seed"] = cli_message(e)
        for key, msg in self._external.items():
            messages.setdefault(key, msg)
        for key, row in self.rows.items():
            row.set_error(messages.get(key))
        valid = not messages
        self._config = cfg if valid else None
        self.generate_button.setEnabled(valid and self.generate_button.property("allowed") is not False)
        self._update_pending()
        self._update_summary()
        if valid != self._valid:
            self._valid = valid
            self.validityChanged.emit(valid)
        self._valid = valid
        self.changed.emit()

    def set_generate_allowed(self, allowed: bool) -> None:
        self.generate_button.setProperty("allowed", bool(allowed))
        self.generate_button.setEnabled(self._valid and allowed)

    def _inactive(self) -> set[str]:
        """The keys that do not apply given the fields (a field with any text counts as given): greyed out here and
        left out of the configuration; a field that applies again and is empty gets its default back."""
        off = inactive_keys({k: (r.text().strip() or None) for k, r in self.rows.items()})
        for key, row in self.rows.items():
            active = key not in off
            if row.widget.isEnabled() != active:
                row.widget.setEnabled(active)
                row.label.setEnabled(active)
                if active and not row.text().strip() and row.f.default is not None:
                    loading, self._loading = self._loading, True
                    try:
                        row.set_value(row.f.default)
                    finally:
                        self._loading = loading
        return off

    def _update_pending(self) -> None:
        ref = self._reference
        cur = self._config
        pend = []
        for key, row in self.rows.items():
            p = False
            if ref is not None and row.f.shapes_fibers:
                if cur is None:
                    p = row.message is None and _differs(ref, key, row)
                else:
                    p = cur.get(key) != ref.get(key)
            row.set_pending(p)
            if p:
                pend.append(key)
        if pend:
            self.pending_label.setText(f"{len(pend)} change{'s' if len(pend) > 1 else ''} shaping the fibers "
                                       "(● " + ", ".join(pend) + ") take effect at the next Generate.")
            self.pending_label.show()
        else:
            self.pending_label.hide()
        self.generate_button.setText("Generate ●" if pend else "Generate")

    def _update_summary(self) -> None:
        cfg = self._config
        if cfg is None:
            n = len(self.errors())
            self.summary.setText(f"<span style='color:#c62828'>{n} field{'s' if n != 1 else ''} to fix "
                                 "before Generate.</span>")
            return
        from engine.report import requested

        try:
            q = requested(cfg)
            fib = cfg.fibers
            count = f"{fib.count} fibers" if fib.count is not None else f"fibers up to {q['volume_fraction']:.1%}"
            text = (f"{count}, requested volume fraction {q['volume_fraction']:.2%}, "
                    f"aspect ratio {(2 * q['radius'] + q['length']) / (2 * q['radius']):.3g}")
            from engine.report import packing_warning

            if warning := packing_warning(cfg, q):  # what `fiberstudio pack` warns of before packing
                text += f"<br><span style='color:#c62828'>{html.escape(warning)}</span>"
            self.summary.setText(text)
        except Exception:  # a summary is a courtesy
            self.summary.setText("")


def _differs(ref: Config, key: str, row: _Row) -> bool:
    try:
        return check_key(key, row.value()) != ref.get(key)
    except ConfigError:
        return False



def _show_text(label: QtWidgets.QLabel, text: str | None) -> None:
    """Show ``text`` in one of the panel's result labels, or hide it (None or empty)."""
    if text:
        label.setText(text)
        label.show()
    else:
        label.hide()
        label.setText("")
