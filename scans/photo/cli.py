"""``fabkit photo ...``: boards and markers to print, test images, calibration, inspection.

Contributed by entry point (``photo = "scans.photo.cli:register"`` in the group
``fabkit.commands``); ``fabkit`` never imports ``scans``. Exit codes: 0 done
(``strips``: every piece within tolerance); 1 measured but not good
(``strips``: a piece out of tolerance; ``calibrate``: a calibration that cannot be
trusted, nothing written); 2 bad input (one line ``error: FILE: ...``, nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from solver import FormatError
from solver.command import add_quiet

from .errors import PhotoError, QualityError

BOARD_HELP = "board: 9x6 squares of 30 mm, 22 mm markers, 5X5_100, current pattern (default)"


def _board_args(p: argparse.ArgumentParser, defaults: bool = True) -> None:
    g = p.add_argument_group(
        BOARD_HELP if defaults else "board (default: the one camera.json was calibrated with)"
    )
    g.add_argument("--squares", default=None, help="columns x rows of squares (9x6)")
    g.add_argument("--square", type=float, default=None, help="square side, mm (30)")
    g.add_argument("--marker", type=float, default=None, help="marker side, mm (22)")
    g.add_argument("--dict", default=None, help="ArUco dictionary of the board (5X5_100)")
    g.add_argument(
        "--legacy",
        action="store_true",
        default=None,
        help="the pattern of OpenCV before 4.6 (boards printed by older tools)",
    )


def _board(args: argparse.Namespace, fallback: Any = None) -> Any:
    """The board of the options; options not given keep ``fallback``'s values (the board a
    camera file was calibrated with), else the defaults."""
    from .board import BoardSpec, parse_squares

    base = fallback or BoardSpec()
    return BoardSpec(
        squares=parse_squares(args.squares) if args.squares else base.squares,
        square=args.square if args.square is not None else base.square,
        marker=args.marker if args.marker is not None else base.marker,
        dict=args.dict or base.dict,
        legacy=bool(args.legacy) if args.legacy is not None else base.legacy,
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``photo`` with its subcommands."""
    p = sub.add_parser(
        "photo",
        help="measure strips and nodes from photos (ChArUco boards, ArUco markers, §6.2)",
        description="Photo measurement with OpenCV: print a ChArUco board and node markers, "
        "calibrate a camera, inspect cut strips, measure node positions of a built model.",
    )
    ps = p.add_subparsers(dest="photo_command", metavar="PHOTO_COMMAND")
    ps.required = True
    _add_board(ps)
    _add_markers(ps)
    _add_simulate(ps)
    _add_calibrate(ps)
    _add_strips(ps)
    _add_nodes(ps)


def _add_board(ps: argparse._SubParsersAction) -> None:
    b = ps.add_parser(
        "board",
        help="write a ChArUco board at true scale (PDF, PNG, SVG, DXF)",
        description="Write the ChArUco board at true scale. The DXF has the black "
        "regions as closed polylines on the ENGRAVE layer (R2010, mm), to etch on "
        "the laser that cuts the strips.",
    )
    b.add_argument("-o", "--out", required=True, help="board.pdf | .png | .svg | .dxf")
    b.add_argument("--dpi", type=float, default=600.0, help="PNG resolution (default 600)")
    _board_args(b)
    add_quiet(b)
    b.set_defaults(func=run_board)


def _add_markers(ps: argparse._SubParsersAction) -> None:
    m = ps.add_parser(
        "markers",
        help="one ArUco marker per node, on sheets, with a mapping file",
        description="Write one ArUco marker per node of DESIGN (id = node index) on "
        "printable sheets (markers.pdf, sheet-NNN.svg/.png) and markers.json, which "
        "says where each goes (on top of its hinge).",
    )
    m.add_argument("design", help="design C-mesh (.cmesh.json, .obj, .ply)")
    m.add_argument("-o", "--out", required=True, help="output folder")
    m.add_argument("--size", type=float, default=None, help="marker side, mm (default 0.4 l)")
    m.add_argument("--dict", default=None, help="dictionary (default the smallest 4X4 that fits)")
    m.add_argument("--page", default="A4", help="A4, A3, letter or WxH mm (default A4)")
    m.add_argument("--dpi", type=float, default=600.0, help="PNG resolution (default 600)")
    add_quiet(m)
    m.set_defaults(func=run_markers)


def _add_simulate(ps: argparse._SubParsersAction) -> None:
    s = ps.add_parser(
        "simulate",
        help="synthetic photos with known truth",
        description="Render test photos with a known camera (pinhole + radial "
        "distortion), blur, noise, uneven light and occlusion; truth.json beside.",
    )
    s.add_argument("scene", choices=["calibration", "strips", "nodes"])
    s.add_argument(
        "source",
        nargs="?",
        default=None,
        help="nodes: the design C-mesh; strips: the export strips folder",
    )
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--views", type=int, default=None, help="photos (calibration 15, nodes 16)")
    s.add_argument("--size", default="2400x1600", help="image size WxH (default 2400x1600)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--blur", type=float, default=1.0, help="Gaussian blur sigma, px")
    s.add_argument("--noise", type=float, default=2.0, help="noise sigma, grey levels")
    s.add_argument("--steep", action="store_true", help="calibration: one view at 65-70 deg")
    s.add_argument("--dpi", type=float, default=300.0, help="strips: scan resolution")
    s.add_argument("--count", type=int, default=3, help="strips: pieces in the picture")
    s.add_argument("--kerf", type=float, default=None, help="strips: kerf actually cut, mm")
    _board_args(s)
    add_quiet(s)
    s.set_defaults(func=run_simulate)


def _add_calibrate(ps: argparse._SubParsersAction) -> None:
    c = ps.add_parser(
        "calibrate",
        help="calibrate a camera from ChArUco photos",
        description="Calibrate from photos of the ChArUco board; write camera.json "
        "and a coverage picture. A calibration that cannot be trusted (too few "
        "views, corners only in part of the frame, rms too high) is refused: "
        "exit 1, nothing written.",
    )
    c.add_argument("images", nargs="+", help="photos of the board (one resolution)")
    c.add_argument("-o", "--out", required=True, help="camera.json")
    c.add_argument("--coverage", default=None, help="coverage picture (default <out>-coverage.png)")
    c.add_argument("--min-views", type=int, default=6)
    c.add_argument("--min-coverage", type=float, default=0.5, help="of an 8 x 6 grid (0.5)")
    c.add_argument("--max-rms", type=float, default=1.0, help="px (1.0)")
    _board_args(c)
    add_quiet(c)
    c.set_defaults(func=run_calibrate)


def _add_strips(ps: argparse._SubParsersAction) -> None:
    t = ps.add_parser(
        "strips",
        help="measure cut strips in a photo or scan against the design",
        description="Measure the cut strips in IMAGE (on a dark background beside "
        "the board) against the pieces of STRIPS_DIR (fabkit export strips): "
        "strips_report.json, strips_report.html, hinges.csv. Exit 1 when a piece "
        "is out of tolerance.",
    )
    t.add_argument("image")
    t.add_argument("strips_dir")
    t.add_argument("--out", required=True, help="output folder")
    t.add_argument("--camera", default=None, help="camera.json (photos; not for flatbed scans)")
    t.add_argument("--tolerance", type=float, default=0.25, help="pass/fail limit, mm (0.25)")
    t.add_argument("--json", action="store_true", help="print strips_report.json on stdout")
    _board_args(t, defaults=False)
    add_quiet(t)
    t.set_defaults(func=run_strips)


def _add_nodes(ps: argparse._SubParsersAction) -> None:
    n = ps.add_parser(
        "nodes",
        help="node positions of a built model from photos of its markers",
        description="Find the node markers and the board in the photos, adjust "
        "the camera poses and marker poses (bundle adjustment), and measure the "
        "as-built nodes like `scan analyze --surface top`: report.json (same keys), "
        "report.html, nodes.csv, edges.csv, as_built.cmesh.json.",
    )
    n.add_argument("images", nargs="+", help="photos")
    n.add_argument("design", help="design C-mesh")
    n.add_argument("--camera", required=True, help="camera.json of this camera")
    n.add_argument("--out", required=True, help="output folder")
    n.add_argument("--markers", default=None, help="markers.json of `photo markers`")
    n.add_argument("--marker-size", type=float, default=None, help="mm (default 0.4 l)")
    n.add_argument(
        "--marker-dict",
        default=None,
        help="default: markers.json's, else the smallest 4X4 with a marker per node",
    )
    n.add_argument("--min-views", type=int, default=2, help="photos a node must be seen in (2)")
    n.add_argument("--max-sigma", type=float, default=None, help="mm (default 0.01 l)")
    n.add_argument(
        "--scale-distance",
        type=_scale_distance,
        default=None,
        metavar="ID1,ID2,MM",
        help="the scale from a known distance between the centres of two node markers "
        "(a calliper, or a scale bar with two markers) instead of the board's printed size",
    )
    n.add_argument(
        "--scale-sigma",
        type=float,
        default=0.0,
        metavar="MM",
        help="standard deviation of the known distance (0)",
    )
    n.add_argument("--json", action="store_true", help="print report.json on stdout")
    _board_args(n, defaults=False)
    add_quiet(n)
    n.set_defaults(func=run_nodes)


def _scale_distance(text: str) -> tuple[int, int, float]:
    """``ID1,ID2,MM`` of ``--scale-distance``."""
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        i, j, d = int(parts[0]), int(parts[1]), float(parts[2])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected ID1,ID2,MM (two marker ids and their distance in mm), got {text!r}"
        ) from None
    return i, j, d


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise PhotoError(f"`--size` must look like 2400x1600, got {text!r}") from None
    if w < 64 or h < 64:
        raise PhotoError(f"`--size` must be at least 64 x 64, got {text}")
    return w, h


def run_board(args: argparse.Namespace) -> int:
    from solver.io import atomic_write

    from .printing import board_file

    spec = _board(args)
    _, data = board_file(spec, args.out, dpi=args.dpi)
    with atomic_write(args.out, "wb") as fh:
        fh.write(data)
    print(f"wrote {args.out}: {spec.describe()}, {spec.size[0]:g} x {spec.size[1]:g} mm")
    return 0


def run_markers(args: argparse.Namespace) -> int:
    import solver
    from solver.io import OutputFolder

    from .printing import node_markers, parse_page
    from .report import put

    design = solver.read(args.design)
    design = design if design.units == "mm" else design.to_units("mm")
    files = node_markers(
        design,
        dict_name=args.dict,
        size=args.size,
        page=parse_page(args.page),
        dpi=args.dpi,
        design_name=args.design,
    )
    with OutputFolder(
        args.out,
        inputs=[args.design],
        error=PhotoError,
        owned=r"^(markers\.pdf|markers\.json|sheet-\d{3}\.(svg|png))$",
    ) as stage:
        for name, data in files.items():
            put(stage, name, data)
    sheets = sum(1 for k in files if k.endswith(".svg"))
    print(
        f"wrote {args.out}: {design.n_vertices} markers on {sheets} sheets (markers.pdf, "
        "markers.json)"
    )
    return 0


def run_simulate(args: argparse.Namespace) -> int:
    import solver

    from . import scenes
    from .synth import SynthCamera

    spec = _board(args)
    w, h = _size(args.size)
    cam = SynthCamera().scaled(w, h)
    inputs = [args.source] if args.source else []
    if args.scene == "calibration":
        syn = scenes.synthesize_calibration(
            views=args.views or 15,
            camera=cam,
            board=spec,
            seed=args.seed,
            blur=args.blur,
            noise=args.noise,
            steep=args.steep,
        )
    elif args.scene == "nodes":
        if not args.source:
            raise PhotoError("`photo simulate nodes` needs the design C-mesh")
        syn = scenes.synthesize_nodes(
            solver.read(args.source),
            views=args.views or 16,
            camera=cam,
            board=spec,
            seed=args.seed,
            blur=args.blur,
            noise=args.noise,
        )
    else:
        if not args.source:
            raise PhotoError("`photo simulate strips` needs the export strips folder")
        from .strip_scenes import synthesize_strips

        syn = synthesize_strips(
            args.source,
            count=args.count,
            dpi=args.dpi,
            kerf=args.kerf,
            board=spec,
            seed=args.seed,
            blur=args.blur,
            noise=args.noise,
        )
    files = syn.write(args.out, inputs=inputs)
    print(f"wrote {len(files) - 1} images and truth.json into {args.out}")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from .calibrate import calibrate, write_calibration

    spec = _board(args)
    try:
        cal = calibrate(
            args.images,
            board=spec,
            min_views=args.min_views,
            min_coverage=args.min_coverage,
            max_rms=args.max_rms,
        )
    except QualityError as exc:
        print(f"error: {args.out} not written: {exc}", file=sys.stderr)
        return 1
    files = write_calibration(cal, args.out, args.coverage, inputs=args.images)
    used = sum(v.used for v in cal.views)
    print(
        f"{args.out}: {used} of {len(cal.views)} views, rms {cal.rms_px:.3f} px, "
        f"f = {cal.camera.focal:.1f} px, coverage {cal.coverage:.0%}"
    )
    for v in cal.views:
        if not v.used:
            print(f"rejected {v.image}: {v.reason}", file=sys.stderr)
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def _camera_board(path: str | None) -> Any:
    if not path:
        return None
    from .camera import board_of, load_camera

    return board_of(load_camera(path)[1])


def run_strips(args: argparse.Namespace) -> int:
    from .report import dumps, strips_report_paths
    from .strips import inspect_strips

    spec = _board(args, _camera_board(args.camera))
    res = inspect_strips(
        args.image, args.strips_dir, camera=args.camera, board=spec, tolerance=args.tolerance
    )
    inputs = [args.image, *([args.camera] if args.camera else [])]
    inputs += [str(p) for p in Path(args.strips_dir).glob("*") if p.is_file()]
    files = res.write(args.out, inputs=tuple(inputs))
    r = res.to_dict()
    if args.json:  # what strips_report.json holds (paths relative to its folder)
        sys.stdout.write(dumps(strips_report_paths(r, args.out)))
    else:
        s = r["summary"]
        print(
            f"{args.image}: {s['matched']} pieces matched, {s['passed']} within "
            f"{args.tolerance} mm, {s['failed']} not, {s['unmatched']} unmatched"
        )
        for p in r["parts"]:
            if not p["pass"]:
                print(
                    f"{'piece ' + str(p['part']) if p['part'] else 'blob ' + str(p['blob'])}: "
                    f"{p['reason']}",
                    file=sys.stderr,
                )
        print(f"wrote {', '.join(str(f) for f in files)}")
    return 0 if res.passed else 1


def run_nodes(args: argparse.Namespace) -> int:
    import json

    from .nodes import measure_nodes
    from .report import dumps, nodes_report_paths

    mdict, msize = args.marker_dict, args.marker_size
    if args.markers:
        try:
            mj = json.loads(Path(args.markers).read_text(encoding="utf-8"))
            mdict = mdict or mj["dict"]
            msize = msize or float(mj["size"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise FormatError(
                args.markers, f"not a markers.json of `photo markers` ({exc})"
            ) from None
    spec = _board(args, _camera_board(args.camera))
    res = measure_nodes(
        args.images,
        args.design,
        args.camera,
        board=spec,
        marker_dict=mdict,
        marker_size=msize,
        min_views=args.min_views,
        max_sigma=args.max_sigma,
        scale_distance=args.scale_distance,
        scale_sigma=args.scale_sigma,
    )
    files = res.write(args.out, inputs=[*args.images, args.design, args.camera])
    r = res.to_dict()
    if args.json:  # what report.json holds (paths relative to its folder)
        sys.stdout.write(dumps(nodes_report_paths(r, args.out)))
    else:
        print(
            f"nodes {r['nodes']['found']}/{r['nodes']['total']}; edge std/l "
            f"{r['edge_length']['std_rel']:.4f}; sphericity std/l "
            f"{r['sphericity']['std_rel']:.4f}; node sigma rms {r['nodes']['sigma']['rms']:.4f} "
            f"mm; reprojection rms {r['registration']['reprojection_rms_px']:.3f} px"
        )
        for w in r["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        print(f"wrote {', '.join(str(f) for f in files)}")
    return 0
