"""``fabkit deploy MESH --out DIR``: collapsed state, deployment path, strip models, animation.

Exit codes: 0 written (and, with ``--material``, every strip within its allowable
stress), 1 written but some strip over its allowable stress, or no frame path could be
followed (nothing written), 2 bad input (nothing written).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import solver
from solver.collapse import DeployError
from solver.command import add_quiet, check_out_dir
from solver.deploy import DeploymentError

from ..errors import FabricationError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "deploy",
        help="collapse and deploy a C-mesh: frames, strip models, video, glTF, strain report",
        description="Compute the collapsed state of a C-mesh (Def. 2.2) and a deployment path of "
        "exact C-meshes to it, the strip model (Def. 2.1) of every frame, hinge angles and strip "
        "stresses, and write collapsed.cmesh.json, frames/F0000.cmesh.json ..., "
        "strips-deployed.ply, strips-collapsed.ply, deploy.mp4, deploy.gif, deploy.glb, "
        "deploy.png and deploy.json into DIR. Exit code 0 on success, 1 if a strip exceeds the "
        "material's allowable stress or the path cannot be followed, 2 on bad input.",
    )
    p.add_argument("mesh", metavar="MESH", help="input C-mesh (.cmesh.json, .obj or .ply)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--frames", type=int, default=60, metavar="N", help="frames (default 60)")
    p.add_argument(
        "--method",
        choices=("auto", "exact", "continuation", "general"),
        default="auto",
        help="exact K-net/offset family, solver continuation (pinned to the Cauchy cross of a "
        "rectangular patch, else general), general (twist target + E_stiff, any boundary, hex), "
        "or auto (default: exact if possible, else continuation)",
    )
    p.add_argument(
        "--width", type=float, metavar="W", help="strip width in mesh units (default 0.5 l)"
    )
    p.add_argument(
        "--material",
        metavar="NAME|T,E,G,SIGMA",
        help="paper, polypropylene, plywood, or thickness mm, E, G, allowable stress in MPa",
    )
    p.add_argument("--fps", type=float, default=20.0, help="animation frame rate (default 20)")
    p.add_argument(
        "--tol", type=float, default=1e-6, help="C-mesh tolerance of the input, relative to l"
    )
    p.add_argument("--json", action="store_true", help="print deploy.json on stdout")
    add_quiet(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..deployment import export_deployment
    from ..materials import parse_material

    try:
        material = parse_material(args.material) if args.material else None
    except FabricationError as exc:
        raise FabricationError(f"{args.mesh}: {exc}") from None
    check_out_dir(args.out, (args.mesh,))  # before any work
    mesh = solver.read(args.mesh)
    try:
        res = export_deployment(
            mesh,
            args.out,
            frames=args.frames,
            method=args.method,
            width=args.width,
            material=material,
            tol=args.tol,
            fps=args.fps,
            inputs=(args.mesh,),
        )
    except DeploymentError as exc:
        print(f"error: {args.mesh}: {exc}", file=sys.stderr)
        return 1
    except (DeployError, solver.MeshError) as exc:
        raise DeployError(f"{args.mesh}: {exc}") from None
    except FabricationError as exc:
        raise FabricationError(f"{args.mesh}: {exc}") from None
    d = res.document
    if args.json:
        json.dump(d, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        worst = max(res.strains, key=lambda s: s.utilisation or 0.0)
        hinge = max((h["range_deg"] for h in d["hinges"]), default=0.0)
        print(
            f"{args.out}: {d['frames']} frames ({d['method']}, {d['collapse']} collapse), "
            f"max deviation {d['max_violation']:.2e} l, hinges turn up to {hinge:.1f} deg"
        )
        if material is not None:
            print(
                f"  {material.name}: worst strip {worst.id} at {worst.max_stress:.3g} MPa "
                f"(utilisation {worst.utilisation:.2f}, t = {worst.worst_t:.2f}): "
                + ("all strips ok" if res.ok else "SOME STRIPS FAIL")
            )
    return 0 if res.ok else 1
