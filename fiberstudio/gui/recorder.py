"""Record and Stop: the live 3D view written to a movie (View menu, `fiberstudio.gui.actions`).

:class:`Recorder` hangs on the view's ``rendered`` hooks (`fiberstudio.gui.view.FiberView.render`): after
every render of the view, on the GUI thread, it grabs the frame from the ``QtInteractor`` and appends it to a
`fiberstudio.movie.MovieWriter` (MP4 or GIF by the suffix, written to a temporary file and renamed when
stopped). The encoding runs on a thread of its own (:class:`BackgroundWriter`), so that a frame costs the GUI
thread only its read-back from the render window. Whether the window records, and how many frames, is the
Qt-free model's (:meth:`fiberstudio.gui.model.AppModel.recording_started` and the rest), which also
decides the Record and Stop actions' states. An unwritable target, or a frame that cannot be written, ends in
an error dialog and leaves nothing at the target; closing the window while recording completes the movie.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PySide6 import QtWidgets

from engine.errors import ConfigError
from fiberstudio.gui.events import cli_message
from fiberstudio.movie import MovieWriter

if TYPE_CHECKING:
    from fiberstudio.gui.window import MainWindow

__all__ = ["RECORD_FPS", "BackgroundWriter", "Recorder"]

#: frames per second of a recording (the live view draws up to about 28 a second while a run goes on)
RECORD_FPS = 20.0
_FILTER = "Movie (*.mp4 *.gif)"
#: frames waiting for the encoder at most; a GUI frame waits for room beyond that
QUEUE_FRAMES = 8


class BackgroundWriter:
    """A `MovieWriter` fed from a queue by a thread of its own (frames in order, at most `QUEUE_FRAMES` waiting).

    An error of the writer (the temporary file is then removed) is raised by the next :meth:`put` or by
    :meth:`close`.
    """

    def __init__(self, writer: MovieWriter) -> None:
        self.writer = writer
        self.error: ConfigError | None = None
        self._q: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, name="fiberstudio-recorder", daemon=True)
        self._thread.start()

    @property
    def path(self) -> Path:
        return self.writer.path

    def _run(self) -> None:
        while True:
            img = self._q.get()
            if img is None:
                return
            if self.error is None:
                try:
                    self.writer.append(img)
                except ConfigError as e:
                    self.error = e

    def put(self, img: np.ndarray) -> None:
        """Queue a frame (a private copy is kept)."""
        if self.error is not None:
            raise self.error
        self._q.put(np.array(img, copy=True))

    def close(self) -> Path:
        """Write the frames still queued and complete the movie; its path."""
        self._q.put(None)
        self._thread.join()
        if self.error is not None:
            raise self.error
        return self.writer.close()

    def abort(self) -> None:
        """Stop the thread and leave nothing at the target."""
        self._q.put(None)
        self._thread.join()
        self.writer.abort()


class Recorder:
    """The recording of ``win``'s 3D view."""

    def __init__(self, win: MainWindow) -> None:
        self.win = win
        self.writer: BackgroundWriter | None = None
        self._last: np.ndarray | None = None  # the last frame recorded
        win.view.rendered.append(self._grab)

    @property
    def recording(self) -> bool:
        return self.writer is not None

    def dialog(self) -> None:
        """Ask for the movie's file, then record."""
        w = self.win
        start = str(w.model.folder() / "fiberstudio.mp4")
        path, _f = QtWidgets.QFileDialog.getSaveFileName(w, "Record the 3D view", start, _FILTER)
        if path:
            self.start(path)

    def start(self, path: str | Path, fps: float = RECORD_FPS) -> bool:
        """Record the view to ``path`` from now on (the first frame is the view as it is); False after an error
        dialog if the file cannot be written."""
        w = self.win
        if self.writer is not None:
            self.stop()
        try:
            writer = MovieWriter(path, fps=fps, key="record")
        except ConfigError as e:
            w.show_error("Cannot record", cli_message(e))
            return False
        self.writer = BackgroundWriter(writer)
        self._last = None
        w.model.recording_started(writer.path)
        w.show_message(f"recording the view to {writer.path} (View > Stop recording)")
        w.view.render()  # the first frame, through the hook
        w.refresh_actions()
        return self.writer is not None

    def _grab(self) -> None:
        """After a render of the view: append its frame (on the GUI thread)."""
        wr = self.writer
        if wr is None:
            return
        img = self.win.view.image()
        if self._last is not None and img.shape == self._last.shape and np.array_equal(img, self._last):
            return  # a render of an unchanged view is not a new frame (GIF would merge it anyway)
        self._last = img
        try:
            wr.put(img)
        except ConfigError as e:  # the writer removed its temporary file
            wr.abort()
            self.writer = None
            self.win.model.recording_stopped()
            self.win.show_error("Recording stopped", cli_message(e))
            self.win.refresh_actions()
            return
        self.win.model.frame_recorded()

    def stop(self) -> Path | None:
        """Complete the movie; its path, or None (after an error dialog) if it could not be written."""
        wr, self.writer = self.writer, None
        if wr is None:
            return None
        w = self.win
        n = w.model.recording_stopped()
        try:
            path = wr.close()
        except ConfigError as e:
            w.show_error("Recording not written", cli_message(e))
            path = None
        else:
            w.show_message(f"wrote {path} ({n} frames)")
        w.refresh_actions()
        return path
