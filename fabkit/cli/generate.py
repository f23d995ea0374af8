"""``fabkit generate NAME [options] -o OUT``: exact C-meshes and initialisations.

Names: ``knet``, ``offset``, ``pipe``, ``developable``, ``brickwall``, ``demo``.
Other modules may add names to :data:`GENERATORS` (the solver issue does).

``fabkit generate surface NAME -o S.obj`` writes a built-in design surface for
``fabkit design`` (a triangle mesh, OBJ/PLY/STL; :data:`solver.inverse.BUILTIN`).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable

import solver
from solver import CMesh
from solver.command import add_quiet, check_out_file
from solver.io import mesh_format

from .solve import generated as _solved  # solver constructions (issue 3)

log = logging.getLogger(__name__)

Generator = Callable[[argparse.Namespace], CMesh]


def _knet(a: argparse.Namespace) -> CMesh:
    return solver.knet(
        a.rows, a.cols, length=a.length, step=a.step, angle=a.angle,
        turning_u=a.turning_u, turning_v=a.turning_v,
    )  # fmt: skip


def _offset(a: argparse.Namespace) -> CMesh:
    if a.input is None:
        raise solver.MeshError("`generate offset` needs an input mesh: --input MESH")
    if a.distance is None:
        raise solver.MeshError("`generate offset` needs --distance D")
    mesh = solver.read(a.input)
    if mesh.normals is None:
        from solver.geometry import estimate_normals

        mesh = mesh.with_normals(estimate_normals(mesh.vertices, mesh.faces, mesh.stars))
    return solver.offset(mesh, a.distance)


def _pipe(a: argparse.Namespace) -> CMesh:
    return solver.pipe(
        a.rows, a.cols, length=a.length, radius=a.radius, angle=a.pipe_angle, spine=a.spine
    )


def _developable(a: argparse.Namespace) -> CMesh:
    return solver.developable(a.rows, a.cols, length=a.length, angle=a.pipe_angle)


def _brickwall(a: argparse.Namespace) -> CMesh:
    base = solver.read(a.input) if a.input is not None else solver.demo_mesh()
    return solver.brickwall(base, family=a.family, phase=a.phase)


def _demo(a: argparse.Namespace) -> CMesh:
    return solver.demo_mesh()


#: name -> (help, builder). Extended by later issues.
GENERATORS: dict[str, tuple[str, Generator]] = {
    "knet": ("K-net (straight collapse) from the Moutard recurrence", _knet),
    "offset": ("constant-distance offset of --input along its normals (Thm 3.1)", _offset),
    "pipe": ("quad initialisation on a pipe surface (§3.4.2, Fig. 9)", _pipe),
    "developable": ("quad initialisation on a developable along the rulings", _developable),
    "brickwall": ("hex mesh from a quad C-mesh (§4.2.1, Fig. 13); default: the demo", _brickwall),
    "demo": ("the built-in example (offset K-net, circular collapse, l = 20 mm)", _demo),
    "pipe-cmesh": (
        "Fig. 9: C-mesh solved from a pipe initialisation",
        lambda a: _solved("pipe-cmesh", a),
    ),
    "diagonal-hex": (
        "§4.2.2/Fig. 14: wider-sense hex C-mesh, zero-torsion diagonals; --input or demo",
        lambda a: _solved("diagonal-hex", a),
    ),
    "split-hex": (
        "§4.2.4/Fig. 15: hex C-mesh by vertex split, l1 = 4 l2; --input or demo",
        lambda a: _solved("split-hex", a),
    ),
    "trefoil-hex": (
        "Fig. 26: hex C-mesh on the closed pipe around a trefoil knot",
        lambda a: _solved("trefoil-hex", a),
    ),
}


def _surface_help() -> str:
    from solver.inverse import BUILTIN

    return "\n".join(f"    {k:<12} {v.help}" for k, v in BUILTIN.items())


def register(sub: argparse._SubParsersAction) -> None:
    names = "\n".join(f"  {k:<12} {v[0]}" for k, v in GENERATORS.items())
    names += "\n  surface NAME a design surface for `fabkit design` (OBJ/PLY/STL), NAME one of:\n"
    names += _surface_help()
    p = sub.add_parser(
        "generate",
        help="generate an exact C-mesh or an initialisation",
        description=f"Generate a mesh and write it (format by extension).\n\nnames:\n{names}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "name", choices=sorted([*GENERATORS, "surface"]), metavar="NAME", help="what to generate"
    )
    p.add_argument(
        "surface", nargs="?", metavar="SURFACE", help="with NAME = surface: the built-in surface"
    )
    p.add_argument("-o", "--output", required=True, help="output mesh file")
    g = p.add_argument_group("grid (knet, pipe, developable)")
    g.add_argument("--rows", type=int, default=20, help="vertices along the first direction")
    g.add_argument("--cols", type=int, default=12, help="vertices along the second direction")
    g.add_argument("--length", type=float, default=20.0, help="edge length l (mm)")
    k = p.add_argument_group("knet")
    k.add_argument("--step", type=float, default=0.1, help="spherical step of the normals (rad)")
    k.add_argument("--angle", type=float, default=90.0, help="angle of the Cauchy curves (deg)")
    k.add_argument("--turning-u", type=float, default=0.0, help="turning per step (deg)")
    k.add_argument("--turning-v", type=float, default=0.0, help="turning per step (deg)")
    q = p.add_argument_group("pipe, developable")
    q.add_argument("--radius", type=float, default=120.0, help="pipe radius (mm)")
    q.add_argument(
        "--spine", default="arc", choices=["arc", "helix", "trefoil", "line"], help="pipe spine"
    )
    q.add_argument(
        "--pipe-angle", type=float, default=15.0,
        help="angle of the edges to the principal circles (deg)",
    )  # fmt: skip
    o = p.add_argument_group("offset, brickwall")
    o.add_argument("--input", help="input mesh")
    o.add_argument("--distance", type=float, help="offset distance d (mm, along the normals)")
    o.add_argument("--family", type=int, default=1, help="brickwall: edge family thinned")
    o.add_argument("--phase", type=int, default=0, help="brickwall: which edges are kept")
    s = p.add_argument_group("surface")
    s.add_argument(
        "--resolution", type=int, default=61, help="surface: grid vertices per side (61)"
    )
    add_quiet(p)
    p.set_defaults(func=run)


def _write_surface(args: argparse.Namespace) -> int:
    from solver.inverse import BUILTIN, DesignError, builtin_surface, write_surface

    if args.surface is None:
        raise DesignError(f"`generate surface` needs a NAME: one of {', '.join(BUILTIN)}")
    if not 3 <= args.resolution <= 2000:
        raise DesignError(f"--resolution must be in 3..2000, got {args.resolution}")
    surface = builtin_surface(args.surface, args.resolution)
    out = write_surface(surface, args.output)
    log.info("wrote %s: %r", out, surface)
    return 0


def run(args: argparse.Namespace) -> int:
    inputs = (args.input,) if getattr(args, "input", None) else ()
    # the output is checked before any work (a folder, a missing folder, an input)
    check_out_file(args.output, inputs)
    if args.name == "surface":
        return _write_surface(args)
    if args.surface is not None:
        raise solver.MeshError(f"`generate {args.name}` takes no second name ({args.surface!r})")
    mesh_format(args.output)
    mesh = GENERATORS[args.name][1](args)
    out = solver.write(mesh, args.output, inputs=inputs)
    log.info("wrote %s: %r", out, mesh)
    return 0
