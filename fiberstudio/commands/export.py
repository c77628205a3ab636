"""``fiberstudio export STATE.npz``: centre lines, tube surfaces, periodic voxel images and the Abaqus voxel mesh of
a state."""

from __future__ import annotations

import argparse
import math
import sys

from engine.errors import ConfigError

HELP = "export centre lines (VTP, CSV), tube surfaces (STL, PLY) and voxel images (TIFF, VTI, RAW)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` subcommand."""
    p = subparsers.add_parser("export", help=HELP, description=HELP + ".")
    p.add_argument("state", metavar="STATE.npz", help="state file (.npz)")
    g = p.add_argument_group("outputs (any of)")
    g.add_argument("--vtp", metavar="F", help="centre lines with all point arrays (VTK XML PolyData)")
    g.add_argument("--csv", metavar="F",
                   help="centre lines as CSV fiber_id,x,y,z,radius, always unwrapped (what `fiberstudio fit` reads)")
    g.add_argument("--stl", metavar="F", help="closed tube surfaces, binary STL")
    g.add_argument("--ply", metavar="F", help="closed tube surfaces with fiber colours, binary PLY")
    g.add_argument("--tiff", metavar="F", help="3D voxel image, ImageJ hyperstack TIFF with the voxel size")
    g.add_argument("--vti", metavar="F", help="3D voxel image, VTK XML ImageData with its spacing")
    g.add_argument("--raw", metavar="F", help="raw voxels (C order, little endian) plus F.json header")
    g.add_argument("--abaqus", metavar="F.inp",
                   help="voxel mesh for FE solvers (Abaqus, CalculiX): one C3D8 brick per voxel, element sets "
                        "MATRIX and FIBERS, node sets of the six faces, the periodic node pairs")
    o = p.add_argument_group("options")
    o.add_argument("--wrapped", action="store_true",
                   help="cut the chains at the window faces and shift them inside (VTP, STL, PLY)")
    o.add_argument("--sides", metavar="N", help="STL, PLY: sides of the tubes, 3 to 256 (default 12)")
    o.add_argument("--voxel-size", metavar="h",
                   help="voxel edge (count per axis = round(box / h)); default: smallest radius / 5, "
                   "at most 256^3 voxels (the estimator's grid)")
    o.add_argument("--shape", nargs=3, metavar=("NX", "NY", "NZ"), help="voxel counts per axis")
    o.add_argument("--labels", action="store_true",
                   help="voxel value = fiber id + 1 (uint16/uint32, 0 matrix) instead of binary")
    o.add_argument("--unit", help="length unit written into TIFF/RAW metadata (default um)")
    o.add_argument("--fiber-sets", action="store_true", help="Abaqus: also one element set FIBER_<id> per fiber")
    o.add_argument("--contacts", action="store_true",
                   help="voxel images and Abaqus: mark the fiber-fiber contact zones as their own phase "
                        "(label n_fibers + 1, 2 in a binary image; element set CONTACT)")
    o.add_argument("--contact-distance", metavar="D",
                   help="surfaces at most D apart are in contact (default: the state's analysis.contact_distance, "
                        "or 5 %% of the mean radius); at most half the smallest window side")
    o.add_argument("--contact-radius", metavar="R",
                   help="radius of the marked zone around each contact point (default: half the mean radius); at "
                        "most half the smallest window side")
    p.set_defaults(func=run)


def _voxel_size(value: str | None) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except ValueError:
        raise ConfigError("voxel_size", value, "must be a number > 0") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError("voxel_size", value, "must be a finite number > 0")
    return v


def _shape(values: list[str] | None) -> tuple[int, int, int] | None:
    if values is None:
        return None
    try:
        n = tuple(int(v) for v in values)
    except ValueError:
        raise ConfigError("shape", " ".join(values), "must be 3 positive integers NX NY NZ") from None
    if any(v <= 0 for v in n):
        raise ConfigError("shape", " ".join(values), "must be 3 positive integers NX NY NZ")
    return n[0], n[1], n[2]


def _itemsize(system, labels: bool) -> int:
    """Bytes per voxel of the image `fiberstudio.jobs.export.voxel_image` makes (uint8, or uint16/uint32 labels)."""
    if not labels:
        return 1
    top = int(system.fiber_id.max()) + 1 if system.n_balls else 1
    return 2 if top < 65536 else 4


def _grid_option(args: argparse.Namespace) -> dict:
    """The option that set the voxel grid, for an image too large for the memory."""
    if args.shape is not None:
        return {"key": "shape", "value": " ".join(args.shape), "hint": "give a smaller --shape"}
    if args.voxel_size is not None:
        return {"key": "voxel_size", "value": args.voxel_size, "hint": "give a larger --voxel-size"}
    return {"key": "voxel_size", "value": None, "hint": "give a larger --voxel-size or a smaller --shape"}


#: the options that shape some outputs only -> (those outputs, as the options that name them)
APPLIES_TO = {
    "wrapped": ("vtp", "stl", "ply"),
    "sides": ("stl", "ply"),
    "labels": ("tiff", "vti", "raw"),
    "unit": ("tiff", "raw"),
    "voxel_size": ("tiff", "vti", "raw", "abaqus"),
    "shape": ("tiff", "vti", "raw", "abaqus"),
}
DEFAULT_SIDES = 12
DEFAULT_UNIT = "um"


def _check_applies(args: argparse.Namespace) -> None:
    """Refuse an option that changes none of the outputs given (``--labels`` with ``--stl`` alone, say)."""
    for name, outputs in APPLIES_TO.items():
        value = getattr(args, name)
        if value is None or value is False:
            continue
        if not any(getattr(args, o) for o in outputs):
            if value is True:  # a flag: nothing to show
                value = None
            elif isinstance(value, list):  # --shape NX NY NZ
                value = " ".join(value)
            names = ", ".join(f"--{o}" for o in outputs)
            raise ConfigError(name, value, f"--{name.replace('_', '-')} applies to {names} only; none of them "
                              "is given")


def _check_files(args: argparse.Namespace) -> None:
    """Refuse an output that is the input state file or another output (before anything is read or written)."""
    from fiberstudio.commands.common import check_distinct_files

    outputs = [(k, getattr(args, k)) for k in ("vtp", "csv", "stl", "ply", "tiff", "vti", "raw", "abaqus")]
    if args.raw:
        outputs.append(("raw", str(args.raw) + ".json"))  # the header written next to the voxels
    check_distinct_files(outputs, [("the input state file", args.state)])


def _contact_options(args: argparse.Namespace, voxels: bool) -> tuple[float | None, float | None]:
    """``--contact-distance`` and ``--contact-radius`` as lengths; the contact and set options need an output
    they apply to."""
    from fiberstudio.labels import check_length

    if args.fiber_sets and not args.abaqus:
        raise ConfigError("fiber-sets", None, "applies to --abaqus only")
    if (args.contacts or args.contact_distance is not None or args.contact_radius is not None) and not voxels:
        raise ConfigError("contacts", None, "marks contacts in voxel images: give --tiff, --vti, --raw or --abaqus")
    if not args.contacts and (args.contact_distance is not None or args.contact_radius is not None):
        raise ConfigError("contacts", None, "--contact-distance and --contact-radius need --contacts")
    return (check_length("contact_distance", args.contact_distance),
            check_length("contact_radius", args.contact_radius, zero=False))


def _check_contact_bounds(args: argparse.Namespace, system, contact_distance: float | None,
                          contact_radius: float | None) -> None:
    """``--contact-distance`` and ``--contact-radius`` at most half the smallest window side: the periodic window
    holds nothing farther, and a larger zone would only cost memory (a zone of radius 1e9 asks for terabytes)."""
    half = 0.5 * float(min(system.box))
    for key, value, text in (("contact_distance", contact_distance, args.contact_distance),
                             ("contact_radius", contact_radius, args.contact_radius)):
        if value is not None and value > half:
            raise ConfigError(key, text, f"must be at most half the smallest window side ({half:g})")


def run(args: argparse.Namespace) -> int:
    """Validate every option first, then write each requested file; returns 0.

    Refused before anything is read or written: an output that is the input state file or another output, and
    an option that changes none of the outputs given (:data:`APPLIES_TO`).
    """
    from engine.estimators import default_voxel_size
    from engine.state import state_config
    from engine.voxel import check_image_memory, grid_shape
    from fiberstudio.commands.common import load_state_file
    from fiberstudio.jobs import export as ex
    from fiberstudio.outputs import check_target
    from fiberstudio.scene import state_values

    voxel_outputs = {fmt: getattr(args, fmt) for fmt in ex.VOXEL_FORMATS if getattr(args, fmt)}
    tube_outputs = {fmt: getattr(args, fmt) for fmt in ex.TUBE_FORMATS if getattr(args, fmt)}
    if not (voxel_outputs or tube_outputs or args.vtp or args.csv or args.abaqus):
        raise ConfigError("output", None,
                          "give at least one of --vtp, --csv, --stl, --ply, --tiff, --vti, --raw, --abaqus")
    _check_files(args)
    contact_distance, contact_radius = _contact_options(args, bool(voxel_outputs or args.abaqus))
    _check_applies(args)
    try:
        sides = DEFAULT_SIDES if args.sides is None else int(args.sides)
    except ValueError:
        sides = -1
    if not ex.MIN_SIDES <= sides <= ex.MAX_SIDES:
        raise ConfigError("sides", args.sides, f"must be an integer in [{ex.MIN_SIDES}, {ex.MAX_SIDES}]")
    unit = DEFAULT_UNIT if args.unit is None else args.unit
    voxel_size = _voxel_size(args.voxel_size)
    shape = _shape(args.shape)
    system, meta, arrays = load_state_file(args.state)
    _check_contact_bounds(args, system, contact_distance, contact_radius)
    config = state_config(meta, default=None)  # the state's default contact distance; None without one
    if voxel_outputs or args.abaqus:
        if voxel_size is not None and shape is not None:
            raise ConfigError("voxel_size", args.voxel_size, "give --voxel-size or --shape, not both")
        if voxel_size is None and shape is None:
            voxel_size = default_voxel_size(system)
        n, _h = grid_shape(system.box, voxel_size=voxel_size, shape=shape)  # ConfigError before any work
        check_image_memory(n, _itemsize(system, args.labels), **_grid_option(args))  # and before allocating it
        if args.abaqus:
            from fiberstudio.fe import MESH_BYTES_PER_VOXEL

            check_image_memory(n, MESH_BYTES_PER_VOXEL, **_grid_option(args))
    for target in [args.vtp, args.csv, *tube_outputs.values(), *voxel_outputs.values(), args.abaqus]:
        if target:
            check_target(target)
    mode = "wrapped" if args.wrapped else "unwrapped"
    if args.vtp:
        ex.export_vtp(system, args.vtp, mode=mode, **state_values(system, arrays))
        print(f"wrote {args.vtp} (centre lines, {mode})")
    if args.csv:
        from fiberstudio.centrelines import write_csv

        write_csv(system, args.csv)
        print(f"wrote {args.csv} (centre lines, unwrapped)")
    for fmt, path in tube_outputs.items():
        ex.export_tubes(system, path, fmt, wrapped=args.wrapped, n_sides=sides)
        print(f"wrote {path} (tubes, {mode})")
    for fmt, path in voxel_outputs.items():
        info = ex.export_voxels(system, path, fmt, voxel_size=voxel_size, shape=shape, labels=args.labels,
                                unit=unit, contacts=args.contacts, contact_distance=contact_distance,
                                contact_radius=contact_radius, config=config)
        nx, ny, nz = info["shape_xyz"]
        marked = (f", {info['contacts']} contacts as {info['contact_label']} ({info['contact_voxels']} voxels)"
                  if info["contact_label"] is not None else "")
        print(f"wrote {path} ({nx}x{ny}x{nz} {info['dtype']}, spacing "
              + " ".join(f"{h:.6g}" for h in info["spacing_xyz"])
              + f", volume fraction {info['volume_fraction']:.4f}{marked})")
    if args.abaqus:
        _abaqus(args, system, voxel_size, shape, contact_distance, contact_radius, config)
    return 0


def _abaqus(args: argparse.Namespace, system, voxel_size, shape, contact_distance, contact_radius, config) -> None:
    """Write ``--abaqus`` with a progress bar over its lines, and say what it holds."""
    from fiberstudio.fe import export_abaqus
    from fiberstudio.progress import ProgressBar

    bar = ProgressBar(0, desc="abaqus", unit="line")

    def progress(done: int, total: int) -> None:
        if total > bar.total:
            bar.grow(total - bar.total)
        bar.set(done)

    try:
        info = export_abaqus(system, args.abaqus, voxel_size=voxel_size, shape=shape, fiber_sets=args.fiber_sets,
                             contacts=args.contacts, contact_distance=contact_distance,
                             contact_radius=contact_radius, config=config, progress=progress)
    finally:
        bar.close()
    nx, ny, nz = info["shape_xyz"]
    sets = info["sets"]
    parts = [f"{k} {v}" for k, v in sets.items() if not k.startswith("FIBER_")]
    n_fiber_sets = sum(k.startswith("FIBER_") for k in sets)
    if n_fiber_sets:
        parts.append(f"{n_fiber_sets} FIBER_<id> sets")
    print(f"wrote {args.abaqus} (C3D8 voxel mesh {nx}x{ny}x{nz}, {info['elements']} elements, {info['nodes']} "
          f"nodes; element sets " + ", ".join(parts) + "; face node sets and periodic pairs)")


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m fiberstudio.commands.export``), with the CLI's error rules."""
    from fiberstudio.commands.common import run_command

    return run_command(register, "export", argv)


if __name__ == "__main__":
    sys.exit(main())
