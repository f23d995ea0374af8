"""``fabkit export panels MESH --out DIR``: spherical panels of one radius, supports (§6.1).

Writes ``P0001.step`` ... (one solid per panel, product named P0001; with
``--frame local|both`` also ``P0001.local.step`` in the panel's own frame),
``panels.step`` (an assembly of panels and support plates, named and coloured),
``panels.stl`` (one closed body per panel and plate), ``panels.json``,
``panels.png`` (panels coloured by their largest kink, spherical vs flat, and the
supports) and ``panels-strips.png`` (the strips along the normals with the hinges). With
``--supports``: the flat, slotted plates nested on sheets (``plates-NNN.dxf`` +
``.svg``) and the connector table (``connectors.csv``, ``connectors.md``). A mesh
that is not a C-mesh within ``--tol`` is refused. The mesh is converted to
millimetres first; a mesh in an unknown unit is refused.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import solver
from solver.command import add_quiet, check_out_dir
from solver.errors import UnitError

log = logging.getLogger(__name__)


def register(what: argparse._SubParsersAction) -> None:
    p = what.add_parser(
        "panels",
        help="spherical panels of one radius with a torsion-free support structure (STEP)",
        description="CAD solids of the spherical panels of the diagonal mesh of a quad C-mesh "
        "with circular collapse (Prop. 6.1): one radius R for every panel, side faces in the "
        "planes of the torsion-free support structure. K-nets give planar panels. The mesh is "
        "converted to mm first: all lengths in mm.",
    )
    p.add_argument("mesh", help="input C-mesh (.cmesh.json, .obj or .ply)")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument(
        "--thickness", type=float, default=10.0, help="panel thickness t (default 10 mm)"
    )
    p.add_argument(
        "--side",
        choices=("in", "out"),
        default="in",
        help="shell between R - t and R (in, towards the sphere centres) or R and R + t (out)",
    )
    p.add_argument(
        "--diagonal",
        choices=("even", "odd"),
        default="even",
        help="vertices of the diagonal mesh D (even: the parity of vertex 0)",
    )
    p.add_argument(
        "--supports",
        type=float,
        default=None,
        metavar="DEPTH",
        help="add support plates in the planes sigma_e, DEPTH deep behind the panels",
    )
    p.add_argument(
        "--support-width",
        type=float,
        default=None,
        metavar="W",
        help="thickness of the support plates (default: the panel thickness)",
    )
    p.add_argument(
        "--gap", type=float, default=0.0, help="joint width between neighbouring panels (mm)"
    )
    p.add_argument(
        "--frame",
        choices=("assembly", "local", "both"),
        default="assembly",
        help="per-panel STEP files in assembly coordinates (P0001.step), in the panel's local "
        "frame for CAM (P0001.local.step, the transform in panels.json), or both",
    )
    p.add_argument(
        "--clearance",
        type=float,
        default=0.2,
        metavar="C",
        help="slot width of the support plates = plate thickness + C (default 0.2 mm)",
    )
    p.add_argument(
        "--fixing-holes",
        type=float,
        default=3.0,
        metavar="D",
        help="diameter of the two fixing holes per support plate (default 3 mm; 0: none)",
    )
    p.add_argument(
        "--sheet",
        metavar="WxH",
        default="600x400",
        help="sheet size for the support-plate DXFs, mm (default 600x400)",
    )
    p.add_argument(
        "--spacing", type=float, default=5.0, help="gap between nested plates, mm (default 5)"
    )
    p.add_argument(
        "--tol", type=float, default=1e-6, help="C-mesh tolerance relative to the edge length"
    )
    add_quiet(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..nesting import parse_sheet
    from ..panel_cad import PlateOptions, export_panels
    from ..panels import panel_geometry

    check_out_dir(args.out, (args.mesh,))  # before any work
    plate_opt = PlateOptions(
        clearance=args.clearance,
        hole_diameter=args.fixing_holes,
        sheet=parse_sheet(args.sheet),
        spacing=args.spacing,
    )
    try:
        mesh = solver.read(args.mesh).to_units("mm")
    except UnitError as exc:
        raise UnitError(f"{args.mesh}: {exc}") from None
    geo = panel_geometry(
        mesh,
        parity=0 if args.diagonal == "even" else 1,
        thickness=args.thickness,
        side=args.side,
        gap=args.gap,
        tol=args.tol,
    )
    res = export_panels(
        geo,
        Path(args.out),
        supports=args.supports,
        support_width=args.support_width,
        frame=args.frame,
        plate_options=plate_opt,
        protect=(args.mesh,),
    )
    s = res.summary
    u = mesh.units
    R = "infinite (planar panels)" if geo.radius is None else f"{geo.radius:.6g} {u}"
    print(f"{res.n_panels} panels ({args.diagonal} diagonal mesh), mould radius {R}")
    print(
        f"  kink max {s.max_kink_deg:.3f} deg, mean {s.mean_kink_deg:.3f} deg "
        f"(flat panels: max {s.flat_max_kink_deg:.3f}, mean {s.flat_mean_kink_deg:.3f})"
    )
    print(
        f"  torsion-free residual {s.torsion_residual:.2e} {u}, total area "
        f"{s.total_area:.6g} {u}^2, {res.n_supports} support plates"
    )
    print(f"  wrote {len(res.files)} files to {res.out_dir} in {res.seconds:.1f} s")
    return 0
