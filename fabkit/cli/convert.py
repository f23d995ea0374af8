"""``fabkit convert IN OUT``: convert between .cmesh.json, .obj and .ply (by extension).

OUT is checked before IN is read (a folder, a missing folder, an unknown
extension or IN itself is refused at once) and written atomically.
"""

from __future__ import annotations

import argparse
import logging

import solver
from solver.command import add_quiet, check_out_file
from solver.io import mesh_format

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert",
        help="convert a mesh between .cmesh.json, .obj and .ply",
        description="Convert a mesh; formats are chosen by extension. Normals are kept; an "
        "input without normals gets estimated ones unless --no-estimate is given.",
    )
    p.add_argument("input", help="input mesh")
    p.add_argument("output", help="output mesh (.cmesh.json, .obj or .ply)")
    p.add_argument("--binary", action="store_true", help="binary little-endian PLY")
    p.add_argument(
        "--triangulate",
        action="store_true",
        help="OBJ: write each face as triangles (Open3D reads a quad OBJ as an empty mesh); "
        "fabkit reads the faces back whole",
    )
    p.add_argument("--no-estimate", action="store_true", help="do not estimate missing normals")
    add_quiet(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out_file(args.output, (args.input,))
    if mesh_format(args.output) != "obj" and args.triangulate:
        raise solver.FormatError(args.output, "--triangulate is for OBJ output only")
    mesh = solver.read(args.input)
    if mesh.normals is None and not args.no_estimate:
        from solver.geometry import estimate_normals

        mesh = mesh.with_normals(estimate_normals(mesh.vertices, mesh.faces, mesh.stars))
        log.info("estimated vertex normals")
    out = solver.write(
        mesh, args.output, binary=args.binary, triangulate=args.triangulate, inputs=(args.input,)
    )
    log.info("wrote %s (%d vertices, %d faces)", out, mesh.n_vertices, mesh.n_faces)
    return 0
