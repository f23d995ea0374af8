"""``fabkit export strips MESH --out DIR ...``: strip DXFs, hinges.json and assembly data."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from contextlib import contextmanager

import solver
from solver.command import add_quiet, check_out_dir
from solver.errors import UnitError

from ..errors import FabricationError
from ..nesting import ENGINES, EXPORT_TIME
from ..strips import HINGE_STYLES, Options

log = logging.getLogger(__name__)


def add_layout_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``export strips`` and ``export hinges`` (they decide the stations)."""
    p.add_argument(
        "--width", type=float, metavar="W", help="strip width 2*delta in mm (default 0.5 l)"
    )
    p.add_argument(
        "--margin",
        type=float,
        metavar="M",
        help="end margin beyond the end nodes, mm (default 0.5 l)",
    )
    p.add_argument(
        "--kerf", type=float, metavar="K", default=0.0, help="laser kerf k, mm (default 0)"
    )
    p.add_argument(
        "--sheet", metavar="WxH", default="600x400", help="sheet size WxH in mm (default 600x400)"
    )
    p.add_argument(
        "--spacing", type=float, metavar="S", default=5.0, help="gap between parts, mm (default 5)"
    )
    p.add_argument(
        "--hinge",
        choices=HINGE_STYLES,
        default="score",
        help="hinge feature: pin holes, interlocking slots or score lines (default score, "
        "for paper models)",
    )
    p.add_argument(
        "--hole-diameter", type=float, metavar="D", default=2.0, help="pin hole diameter, mm"
    )
    p.add_argument(
        "--thickness", type=float, metavar="T", default=0.3, help="material thickness, mm"
    )
    p.add_argument("--slot-width", type=float, help="slot width, mm (default thickness + 0.1 mm)")
    p.add_argument(
        "--min-edge-distance",
        type=float,
        default=1.0,
        help="smallest material between a hole and the strip edge, mm (default 1)",
    )
    p.add_argument(
        "--overlap", type=float, metavar="L", help="overlap of a split joint, mm (default 0.5 l)"
    )
    p.add_argument(
        "--no-split",
        action="store_true",
        help="refuse strips longer than a sheet instead of splitting them at a hinge",
    )
    p.add_argument(
        "--glued", type=int, metavar="d", default=0, help="hex meshes: glued edge direction 0-2"
    )
    p.add_argument("--per-strip", action="store_true", help="one DXF per strip instead of sheets")
    p.add_argument("--force", action="store_true", help="cut a mesh that is not a C-mesh")
    p.add_argument(
        "--tol", type=float, metavar="TOL", default=1e-6, help="C-mesh tolerance relative to l"
    )


@contextmanager
def naming_the_mesh(path: str) -> Iterator[None]:
    """Prefix the mesh file to the one-line message of a fabrication or unit error."""
    try:
        yield
    except (FabricationError, UnitError) as exc:
        raise type(exc)(f"{path}: {exc}") from None


def options_from(args: argparse.Namespace) -> Options:
    """The :class:`~fabkit.strips.Options` of the layout and part options in ``args``."""
    return Options(
        width=args.width,
        margin=args.margin,
        kerf=args.kerf,
        hinge=args.hinge,
        hole_diameter=args.hole_diameter,
        thickness=args.thickness,
        slot_width=args.slot_width,
        min_edge_distance=args.min_edge_distance,
        label_height=getattr(args, "label_height", None),
        labels=not getattr(args, "no_labels", False),
        overlap=args.overlap,
        glued=args.glued,
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "strips",
        help="laser-cut strip DXFs (one per sheet), hinges.json and the assembly sheet",
        description="Unroll every strip into its collapsed flat shape (Def. 2.2), add hinge "
        "features and labels, nest the strips onto sheets and write sheet-NNN.dxf (R2010, mm; "
        "layers CUT, SCORE, ENGRAVE) with SVG/PNG previews, hinges.json, assembly.json and "
        "assembly.md into DIR.",
    )
    p.add_argument("mesh", help="input C-mesh (.cmesh.json, .obj or .ply)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    add_layout_options(p)
    p.add_argument("--label-height", type=float, help="engraved label height, mm (default width/4)")
    p.add_argument("--no-labels", action="store_true", help="no engraved labels")
    p.add_argument("--no-preview", action="store_true", help="no SVG/PNG previews")
    p.add_argument(
        "--nest",
        choices=ENGINES,
        default="auto",
        help="nesting engine: auto (default: shelf, then rectangle bin packing, then spyrrow "
        "polygon packing until one reaches the area bound), shelf, rect or spyrrow",
    )
    p.add_argument(
        "--nest-time",
        type=float,
        metavar="SECONDS",
        default=EXPORT_TIME,
        help=f"time budget of the spyrrow nester, s (default {EXPORT_TIME:g})",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the spyrrow nester (default 0; same bytes)"
    )
    p.add_argument(
        "--colors",
        help="layer colours LAYER=ACI:RRGGBB,... (default CUT=1:ff0000,SCORE=5:0000ff,"
        "ENGRAVE=7:000000)",
    )
    add_quiet(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``fabkit export strips``: the strip pipeline, then every file into ``--out``."""
    from ..dxf import parse_colors
    from ..nesting import check_time_limit, parse_sheet
    from ..strip_export import export_strips

    check_out_dir(args.out, (args.mesh,))  # before any work
    check_time_limit(args.nest_time)
    sheet = parse_sheet(args.sheet)
    colors = parse_colors(args.colors)
    opt = options_from(args)
    mesh = solver.read(args.mesh)
    with naming_the_mesh(args.mesh):
        res = export_strips(
            mesh,
            args.out,
            opt,
            sheet=sheet,
            spacing=args.spacing,
            per_strip=args.per_strip,
            split=not args.no_split,
            force=args.force,
            tol=args.tol,
            nest_engine=args.nest,
            nest_time=args.nest_time,
            seed=args.seed,
            colors=colors,
            previews=not args.no_preview,
            source=args.mesh,
        )
    a = res.assembly
    print(
        f"{args.out}: {a['strips']} strips, {a['pieces']} pieces on {a['sheet_count']} "
        f"{'files' if args.per_strip else 'sheets'} (usage {a['sheet_usage_percent']}%), "
        f"{a['hinges']} hinges ({args.hinge}), cut length {a['total_cut_length'] / 1000:.3f} m"
    )
    return 0
