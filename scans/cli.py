"""``fabkit scan simulate`` and ``fabkit scan analyze``, contributed by entry point.

``fabkit`` never imports ``scans``: pyproject.toml declares
``scan = "scans.cli:register"`` in the group ``fabkit.commands``, and
``fabkit.cli`` calls :func:`register` with its subparsers. Expected failures
raise :class:`solver.FabkitError` (one line ``error: ...``, exit 2); a scan that
does not match its design ends with exit code 1 and no files written. ``analyze``
also exits 1 *after* writing the report when the model is out of tolerance
(``tolerance.status`` ``"fail"``) or the report's ``status`` is anything but
``"ok"`` or ``"ambiguous"`` (e.g. ``"mismatch"``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import solver
from solver.command import add_quiet, check_out_dir, check_out_file
from solver.io import OutputError, refuse_inputs
from solver.units import MM_PER_UNIT

from .errors import RegistrationError, ScanError
from .tolerance import DEFAULT_TOLERANCE, parse_tolerance
from .uncertainty import MAX_SIGMA_REL, check_max_sigma

#: ``--units``: every unit of :mod:`solver.units`; ``analyze`` also detects mm, m or in.
UNITS = list(MM_PER_UNIT)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``scan`` with its sub-subcommands ``simulate`` and ``analyze``."""
    p = sub.add_parser(
        "scan",
        help="simulate and analyse 3D scans of built models (§6.2)",
        description="Measure a built strip model from a 3D scan: register it to the design, "
        "recover the as-built nodes, report edge-length and sphericity deviations.",
    )
    ss = p.add_subparsers(dest="scan_command", metavar="SCAN_COMMAND")
    ss.required = True

    s = ss.add_parser(
        "simulate",
        help="write a simulated scan of an as-built model with known deviations",
        description="Sample an as-built model of DESIGN with known deviations (edge std/l, "
        "sphericity std/l), add noise, outliers, holes and a random rigid motion; write the "
        "scan as PLY and the truth (truth.json, same metrics as fabkit check) beside it.",
    )
    s.add_argument("design", help="design C-mesh (.cmesh.json, .obj, .ply), mm")
    s.add_argument("-o", "--out", required=True, help="output scan (.ply)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument(
        "--noise", type=float, default=0.0025, help="noise sigma relative to l (default 0.0025)"
    )
    s.add_argument(
        "--outliers", type=float, default=0.01, help="fraction of outliers (default 0.01)"
    )
    s.add_argument("--holes", type=int, default=3, help="number of occlusion holes (default 3)")
    s.add_argument("--units", choices=UNITS, default="mm", help="scan units (default mm)")
    s.add_argument("--points", type=int, default=200_000, help="surface points (default 200000)")
    s.add_argument("--edge-std", type=float, default=0.009, help="as-built edge std/l")
    s.add_argument("--sphericity-std", type=float, default=0.006, help="as-built sphericity std/l")
    s.add_argument("--width", type=float, default=None, help="strip width W = 2 delta, mm")
    s.add_argument("--surface", choices=["walls", "top"], default="walls", help="what is seen")
    s.add_argument("--truth", default=None, help="truth file (default truth.json beside -o)")
    add_quiet(s)
    s.set_defaults(func=run_simulate)

    a = ss.add_parser(
        "analyze",
        help="register a scan to its design and report the as-built deviations",
        description="Register SCAN (PLY, PCD, XYZ/CSV, STL, OBJ) to DESIGN, recover the "
        "as-built nodes and write report.json, report.html, nodes.csv, edges.csv and "
        "as_built.cmesh.json into --out, with pass/fail of every edge, star and node against "
        "--tolerance. Exit 0 on success; 1 if the scan does not match the design (nothing "
        "written), or, after writing the report, if the model is out of tolerance "
        "(tolerance.status fail) or the report's status is not ok/ambiguous (e.g. mismatch); "
        "2 on bad input.",
    )
    a.add_argument("scan", help="scan file")
    a.add_argument("design", help="design C-mesh (.cmesh.json, .obj, .ply), mm")
    a.add_argument("--out", required=True, help="output folder")
    a.add_argument(
        "--units",
        choices=["auto", *UNITS],
        default="auto",
        help="scan units (default auto: mm, m or in, told apart by the scan's size)",
    )
    a.add_argument("--surface", choices=["walls", "top"], default="walls")
    a.add_argument("--width", type=float, default=None, help="strip width W = 2 delta, mm")
    a.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    a.add_argument("--json", action="store_true", help="print report.json on stdout")
    a.add_argument("--min-fitness", type=float, default=0.5, help="registration failure threshold")
    a.add_argument("--estimate-scale", action="store_true", help="estimate a residual scale")
    a.add_argument(
        "--tolerance",
        metavar="EDGE_REL,SPHERICITY_REL",
        default=None,
        help="pass/fail limits relative to l: an edge fails when |l_e - l|/l > EDGE_REL, a star "
        "when |d_v - mean d|/l > SPHERICITY_REL, a node when its star or an edge fails; exit 1 "
        f"if any fails (default {DEFAULT_TOLERANCE[0]:g},{DEFAULT_TOLERANCE[1]:g}: 5 standard "
        "deviations of the paper's quad model, §6.2)",
    )
    a.add_argument(
        "--max-node-sigma",
        type=float,
        default=MAX_SIGMA_REL,
        metavar="REL",
        help="found nodes whose largest standard deviation (from the wall fits' covariance) "
        "exceeds REL times l are reported uncertain and left out of the statistics "
        f"(default {MAX_SIGMA_REL:g})",
    )
    a.add_argument(
        "--thickness",
        type=float,
        default=0.0,
        metavar="MM",
        help="plate thickness of the strips in mm: each wall's mid-surface is fitted from the "
        "one or two faces the scan shows (default 0: walls seen as one surface)",
    )
    a.add_argument(
        "--max-points",
        type=int,
        default=2_000_000,
        help="keep at most about this many scan points in memory (default 2000000)",
    )
    add_quiet(a)
    a.set_defaults(func=run_analyze)


def run_simulate(args: argparse.Namespace) -> int:
    from .simulate import scan_targets, simulate, write_scan

    out, truth = scan_targets(args.out, args.truth)
    # before any work (even reading the design): no folder, no input, a writable place
    for target in (out, truth):
        _check_out(target, (args.design,))
    design = solver.read(args.design)
    refuse_inputs([out, truth], [args.design], OutputError)  # the same file by another name
    sim = simulate(
        design,
        seed=args.seed,
        points=args.points,
        noise=args.noise,
        outliers=args.outliers,
        holes=args.holes,
        units=args.units,
        surface=args.surface,
        width=args.width,
        edge_std=args.edge_std,
        sphericity_std=args.sphericity_std,
    )
    p, t = write_scan(sim, out, truth, inputs=(args.design,))
    m = sim.truth["metrics"]
    print(
        f"{p}: {len(sim.points)} points in {args.units}; truth {t}: edge std/l "
        f"{m['edge_length']['std_rel']:.4f}, sphericity std/l {m['sphericity']['std_rel']:.4f}"
    )
    return 0


def run_analyze(args: argparse.Namespace) -> int:
    from .analysis import analyze
    from .report import dumps

    tolerance = DEFAULT_TOLERANCE if args.tolerance is None else parse_tolerance(args.tolerance)
    try:
        check_max_sigma(args.max_node_sigma)
    except ScanError:
        raise ScanError(
            f"--max-node-sigma must be a positive number, got {args.max_node_sigma!r}"
        ) from None
    if not (math.isfinite(args.thickness) and args.thickness >= 0):
        raise ScanError(f"--thickness must be a non-negative number of mm, got {args.thickness!r}")
    check_out_dir(args.out, (args.scan, args.design))  # before the analysis runs
    try:
        rep = analyze(
            args.scan,
            args.design,
            units=args.units,
            surface=args.surface,
            width=args.width,
            seed=args.seed,
            min_fitness=args.min_fitness,
            estimate_scale=args.estimate_scale,
            max_points=args.max_points,
            tolerance=tolerance,
            max_sigma_rel=args.max_node_sigma,
            thickness=args.thickness,
        )
    except RegistrationError as exc:
        if args.json:
            json.dump(
                {"status": "failed", "message": str(exc), "registration": exc.registration},
                sys.stdout,
                indent=2,
            )
            sys.stdout.write("\n")
        print(f"error: {exc}", file=sys.stderr)
        return 1
    files = rep.write(args.out, inputs=(args.scan, args.design))
    r = rep.to_dict()
    if args.json:
        sys.stdout.write(dumps(r))
    else:
        print(
            f"{args.scan}: {r['status']}; nodes {r['nodes']['found']}/{r['nodes']['total']}; "
            f"edge std/l {r['edge_length']['std_rel']:.4f}; sphericity std/l "
            f"{r['sphericity']['std_rel']:.4f}; fitness {r['registration']['fitness']:.3f}"
        )
        for w in r["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        print(f"wrote {', '.join(str(f) for f in files)}")
    return _exit_status(args.scan, r)


#: Report statuses that end ``scan analyze`` with exit 0 (any other: 1, after writing).
GOOD_STATUS = ("ok", "ambiguous")


def _exit_status(scan: str, r: dict[str, object]) -> int:
    """1 (with one line on stderr) when the report's status is not ok/ambiguous or the
    model is out of tolerance; else 0. The report is already written."""
    code = 0
    status = r["status"]
    if status not in GOOD_STATUS:
        print(f"error: {scan}: status {status} (report written)", file=sys.stderr)
        code = 1
    tol = r.get("tolerance")
    if isinstance(tol, dict) and tol["status"] == "fail":
        f = tol["failing"]
        print(
            f"out of tolerance: {scan}: {len(f['edges'])} edges, {len(f['nodes'])} nodes, "
            f"{len(f['stars'])} stars fail (edge_rel {tol['edge_rel']:g}, sphericity_rel "
            f"{tol['sphericity_rel']:g}); see report.html",
            file=sys.stderr,
        )
        code = 1
    return code


def _check_out(path: Path, inputs: tuple[str, ...]) -> None:
    """:func:`solver.command.check_out_file` where the folder exists; a folder that does not
    exist yet is created on writing, so then its nearest existing ancestor must be writable."""
    if path.parent.exists() or not str(path.parent):
        check_out_file(path, inputs)
    else:
        check_out_dir(path.parent, inputs)
        refuse_inputs([path], inputs, OutputError)
