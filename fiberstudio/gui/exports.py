"""The window's exports: their menu entries and the jobs that write them on the worker thread (no Qt here).

Every export but the PNG of the view (`fiberstudio.gui.view.FiberView.save_png`, on the GUI thread) is a
function of the packer run by ``Command.CALL`` on the packing thread, with the CLI's writers
(`fiberstudio.jobs.export`, `engine.report`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from engine.errors import ConfigError
from fiberstudio.outputs import check_target

__all__ = ["EXPORTS", "export_job"]

EXPORTS = (
    # kind, menu text, file filter, default name
    ("state", "State (.npz)…", "State (*.npz)", "state.npz"),
    ("vtp", "Centre lines (VTP)…", "VTK PolyData (*.vtp)", "fibers.vtp"),
    ("stl", "Tube surfaces (STL)…", "STL mesh (*.stl)", "fibers.stl"),
    ("ply", "Tube surfaces (PLY, coloured)…", "PLY mesh (*.ply)", "fibers.ply"),
    ("tiff", "Voxel image (TIFF)…", "TIFF stack (*.tif *.tiff)", "fibers.tif"),
    ("vti", "Voxel image (VTI)…", "VTK ImageData (*.vti)", "fibers.vti"),
    # the voxel image with the contact zones as a phase of their own (value 2; fiberstudio.labels)
    ("tiff_contacts", "Voxel image with contact phase (TIFF)…", "TIFF stack (*.tif *.tiff)", "fibers-contacts.tif"),
    ("abaqus", "Abaqus mesh (.inp)…", "Abaqus input (*.inp)", "mesh.inp"),
    ("contacts", "Contacts (CSV)…", "CSV (*.csv)", "contacts.csv"),
    ("png", "View as PNG…", "PNG image (*.png)", "view.png"),
    ("report", "Report (report.json)…", "JSON (*.json)", "report.json"),
    ("history", "History (history.csv)…", "CSV (*.csv)", "history.csv"),
)


def export_job(kind: str, path: str, mode: str, runner: Callable[[], Any]) -> Callable[[Any], str]:
    """The function ``job(packer) -> path`` that writes one export (run it on the worker thread).

    Parameters
    ----------
    kind : str
        One of `EXPORTS`' kinds but ``png``.
    path : str
        The file to write.
    mode : str
        The view's display mode (``wrapped`` / ``unwrapped``) for the centre lines and tubes.
    runner : callable
        Gives the worker's `engine.runner.Runner` when the job runs (the state and the report need it).
    """

    def job(pk: Any) -> str:
        if pk is None:
            raise RuntimeError("nothing generated yet")
        from fiberstudio.jobs import export as ex

        if kind == "state":
            check_target(path)  # the folder exists, the path is no folder: the check of every other job
            try:
                runner().save(path)  # the state and the schedule's position (a resumable state), written atomically
            except OSError as e:
                raise ConfigError(path, None, f"cannot write ({e.strerror or e})") from None
        elif kind == "vtp":
            ex.export_vtp(pk.system, path, mode=mode)
        elif kind in ("stl", "ply"):
            ex.export_tubes(pk.system, path, kind, wrapped=mode == "wrapped")
        elif kind in ("tiff", "vti", "tiff_contacts"):
            ex.export_voxels(pk.system, path, kind.split("_")[0], voxel_size=pk.config.estimators.voxel_size or None,
                             contacts=kind == "tiff_contacts", config=pk.config)
        elif kind == "abaqus":  # the CLI's export --abaqus --fiber-sets on the estimator's grid
            from fiberstudio.fe import export_abaqus

            export_abaqus(pk.system, path, voxel_size=pk.config.estimators.voxel_size or None, fiber_sets=True,
                          config=pk.config)
        elif kind == "contacts":
            from fiberstudio.jobs.pack import write_contacts

            write_contacts(pk, path)
        elif kind == "report":
            from engine.files import write_json
            from engine.report import build_report

            write_json(path, build_report(runner()))
        elif kind == "history":
            from engine.report import write_history_csv

            write_history_csv(pk, path)
        else:
            raise ValueError(kind)
        return path

    return job
