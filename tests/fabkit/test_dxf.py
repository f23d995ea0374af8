"""The written DXF files, parsed back with ezdxf (and LibreCAD where installed)."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

import solver
from fabkit import dxf
from fabkit.assembly import ExportResult, export_strips
from fabkit.strips import Layout, Options

ezdxf = pytest.importorskip("ezdxf")
shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon  # noqa: E402


def _radius(lay: Layout) -> float:
    """The collapse radius R of a circular collapse (never None here)."""
    assert lay.radius is not None
    return lay.radius


def _export(tmp: Path, mesh: solver.CMesh, **kw: object) -> ExportResult:
    opt = kw.pop("options", Options())
    return export_strips(mesh, tmp, opt, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def demo_holes(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ExportResult]:
    out = tmp_path_factory.mktemp("demo_holes")
    return out, _export(out, solver.demo_mesh(), options=Options(hinge="hole", kerf=0.1))


@pytest.fixture(scope="module")
def knet_score(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ExportResult]:
    out = tmp_path_factory.mktemp("knet_score")
    return out, _export(out, solver.knet(12, 8), options=Options(hinge="score"))


def _sheets(out: Path) -> list[Path]:
    files = sorted(out.glob("sheet-*.dxf"))
    assert files
    return files


def _poly(e: object) -> Polygon:
    from ezdxf import path as epath

    pts = np.array([(v.x, v.y) for v in epath.make_path(e).flattening(0.01)])
    return Polygon(pts)


def test_units_version_and_layers(demo_holes: tuple[Path, ExportResult]) -> None:
    out, _ = demo_holes
    for f in _sheets(out):
        doc = ezdxf.readfile(f)
        assert doc.dxfversion == "AC1024"  # R2010
        assert doc.header["$INSUNITS"] == 4  # mm
        for name, (aci, rgb) in dxf.DEFAULT_COLORS.items():
            layer = doc.layers.get(name)
            assert layer.dxf.color == aci
            assert layer.rgb == ezdxf.colors.int2rgb(rgb)
        assert dxf.DEFAULT_COLORS["CUT"] == (1, 0xFF0000)
        assert dxf.DEFAULT_COLORS["SCORE"] == (5, 0x0000FF)
        assert dxf.DEFAULT_COLORS["ENGRAVE"][1] == 0x000000
        auditor = doc.audit()
        assert not auditor.has_errors and not auditor.has_fixes
        types = {e.dxftype() for e in doc.modelspace()}
        assert types <= {"LWPOLYLINE", "CIRCLE", "LINE"}, types


def test_contours_closed_and_inner_features_first(demo_holes: tuple[Path, ExportResult]) -> None:
    out, res = demo_holes
    n_parts = 0
    for f in _sheets(out):
        msp = ezdxf.readfile(f).modelspace()
        ents = list(msp)
        for e in ents:
            if e.dxftype() == "LWPOLYLINE":
                assert e.closed
        cut_outer = [
            i for i, e in enumerate(ents) if e.dxftype() == "LWPOLYLINE" and e.dxf.layer == "CUT"
        ]
        inner = [
            i
            for i, e in enumerate(ents)
            if not (e.dxftype() == "LWPOLYLINE" and e.dxf.layer == "CUT")
        ]
        assert cut_outer and inner and max(inner) < min(cut_outer)
        n_parts += len(cut_outer)
        # no duplicated cut geometry
        circles = {
            (round(e.dxf.center.x, 6), round(e.dxf.center.y, 6)) for e in msp.query("CIRCLE")
        }
        assert len(circles) == len(msp.query("CIRCLE"))
    assert n_parts == len(res.nesting.parts)


def test_holes_inside_their_strip(demo_holes: tuple[Path, ExportResult]) -> None:
    out, res = demo_holes
    opt = res.layout.options
    for f in _sheets(out):
        msp = ezdxf.readfile(f).modelspace()
        parts = [_poly(e) for e in msp.query("LWPOLYLINE[layer=='CUT']")]
        for c in msp.query("CIRCLE"):
            assert c.dxf.radius == pytest.approx(opt.hole_diameter / 2 - opt.kerf / 2, abs=1e-9)
            disk = Point(c.dxf.center.x, c.dxf.center.y).buffer(c.dxf.radius, 64)
            owners = [p for p in parts if p.contains(disk)]
            assert len(owners) == 1
            # at least the minimum material between hole and edge (kerf-grown contour)
            assert owners[0].exterior.distance(disk) >= opt.min_edge_distance - 1e-3


def test_parts_do_not_overlap_and_stay_on_the_sheet(demo_holes: tuple[Path, ExportResult]) -> None:
    out, res = demo_holes
    W, H = res.nesting.width, res.nesting.height
    for f in _sheets(out):
        msp = ezdxf.readfile(f).modelspace()
        parts = [_poly(e) for e in msp.query("LWPOLYLINE[layer=='CUT']")]
        sheet = Polygon([(0, 0), (W, 0), (W, H), (0, H)])
        for i, p in enumerate(parts):
            assert p.is_valid and sheet.contains(p)
            for q in parts[i + 1 :]:
                # flattening(0.01): a concave arc may stick out by up to 0.01 mm
                assert p.distance(q) >= res.nesting.spacing - 0.02


def test_arc_contours_have_the_collapse_radii(demo_holes: tuple[Path, ExportResult]) -> None:
    out, res = demo_holes
    R = _radius(res.layout)
    d = res.layout.width / 2 + res.layout.options.kerf / 2
    f = _sheets(out)[0]
    msp = ezdxf.readfile(f).modelspace()
    radii_mm: list[float] = []
    for e in msp.query("LWPOLYLINE[layer=='CUT']"):
        pts = e.get_points("xyb")
        for i, (x, y, b) in enumerate(pts):
            if b:
                x1, y1, _ = pts[(i + 1) % len(pts)]
                sweep = 4 * math.atan(b)
                radii_mm.append(math.hypot(x1 - x, y1 - y) / (2 * abs(math.sin(sweep / 2))))
    radii = np.array(radii_mm)
    assert len(radii) > 0
    assert np.all(np.isclose(radii, R - d, atol=1e-6) | np.isclose(radii, R + d, atol=1e-6))


def test_score_lines_at_exact_stations_straight(knet_score: tuple[Path, ExportResult]) -> None:
    out, res = knet_score
    lay = res.layout
    l = lay.edge_length
    found = 0
    for f in _sheets(out):
        msp = ezdxf.readfile(f).modelspace()
        lines = np.array(
            [[e.dxf.start.x, e.dxf.start.y, e.dxf.end.x, e.dxf.end.y] for e in msp.query("LINE")]
        )
        mids = (lines[:, :2] + lines[:, 2:]) / 2
        assert np.allclose(
            np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1]), lay.width
        )
        for e in msp.query("LWPOLYLINE[layer=='CUT']"):
            poly = _poly(e)
            inside = mids[[poly.contains(Point(*m)) for m in mids]]
            order = np.argsort(
                inside[:, 0] if np.ptp(inside[:, 0]) > np.ptp(inside[:, 1]) else inside[:, 1]
            )
            gaps = np.linalg.norm(np.diff(inside[order], axis=0), axis=1)
            assert np.allclose(gaps, l, atol=1e-6)
            found += 1
            # strip length = sum of edge lengths + 2 margins (no kerf)
            x0, y0, x1, y1 = poly.bounds
            assert max(x1 - x0, y1 - y0) == pytest.approx(len(gaps) * l + 2 * lay.margin, abs=1e-6)
    assert found == len(res.nesting.parts)


def test_hinge_stations_exact_on_circular_collapse(tmp_path: Path) -> None:
    mesh = solver.demo_mesh()
    res = _export(tmp_path, mesh, options=Options(hinge="score"))
    R = _radius(res.layout)
    l = res.layout.edge_length
    # chord l on the circle of radius R  <=>  stations 2R asin(l/2R) apart
    doc = ezdxf.readfile(_sheets(tmp_path)[0])
    msp = doc.modelspace()
    lines = np.array(
        [[e.dxf.start.x, e.dxf.start.y, e.dxf.end.x, e.dxf.end.y] for e in msp.query("LINE")]
    )
    mids = (lines[:, :2] + lines[:, 2:]) / 2
    for e in list(msp.query("LWPOLYLINE[layer=='CUT']"))[:6]:
        poly = _poly(e)
        inside = mids[[poly.contains(Point(*m)) for m in mids]]
        order = np.argsort(inside[:, 0])
        P = inside[order]
        chords = np.linalg.norm(np.diff(P, axis=0), axis=1)
        assert np.allclose(chords, l, atol=1e-6)
        arcs = 2 * R * np.arcsin(chords / (2 * R))
        assert np.allclose(arcs, 2 * R * math.asin(l / (2 * R)), atol=1e-6)
        # the hinge lines are radial: they all pass through one centre at distance R
        dirs = lines[[poly.contains(Point(*m)) for m in mids]][order]
        u = dirs[:, 2:] - dirs[:, :2]
        a, b = P[0], P[-1]
        ua, ub = u[0], u[-1]
        t = np.linalg.solve(np.stack([ua, -ub], axis=1), b - a)
        c = a + t[0] * ua
        assert np.allclose(np.linalg.norm(P - c, axis=1), R, atol=1e-6)


def test_byte_identical_reruns(tmp_path: Path) -> None:
    mesh = solver.brickwall(solver.demo_mesh())
    a, b = tmp_path / "a", tmp_path / "b"
    _export(a, mesh, options=Options(hinge="slot", kerf=0.15))
    _export(b, mesh, options=Options(hinge="slot", kerf=0.15))
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    for n in names:
        if n.endswith((".dxf", ".json", ".md", ".svg", ".png")):
            assert (a / n).read_bytes() == (b / n).read_bytes(), n
    # and again into the same directory: unchanged
    before = {n: (a / n).read_bytes() for n in names if n.endswith(".dxf")}
    _export(a, mesh, options=Options(hinge="slot", kerf=0.15))
    assert all((a / n).read_bytes() == v for n, v in before.items())


def test_colour_map_is_configurable(tmp_path: Path) -> None:
    cmap = dxf.parse_colors("CUT=3:00ff00,ENGRAVE=2")
    assert cmap["CUT"] == (3, 0x00FF00) and cmap["ENGRAVE"] == (2, 0x000000)
    _export(tmp_path, solver.knet(5, 4), colors=cmap, previews=False)
    doc = ezdxf.readfile(_sheets(tmp_path)[0])
    assert doc.layers.get("CUT").dxf.color == 3
    assert doc.layers.get("CUT").rgb == (0, 255, 0)
    with pytest.raises(dxf.FabricationError, match="unknown layer"):
        dxf.parse_colors("FOO=1:ffffff")


def test_previews_written(demo_holes: tuple[Path, ExportResult]) -> None:
    out, _ = demo_holes
    for f in _sheets(out):
        svg = f.with_suffix(".svg").read_text()
        assert svg.startswith("<?xml") and "<path" in svg and "<circle" in svg
        png = f.with_suffix(".png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(shutil.which("librecad") is None, reason="LibreCAD (dxf2pdf) not installed")
def test_librecad_reads_the_dxf(demo_holes: tuple[Path, ExportResult], tmp_path: Path) -> None:
    out, _ = demo_holes
    src = _sheets(out)[0]
    f = tmp_path / src.name
    shutil.copy(src, f)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", XDG_RUNTIME_DIR=str(tmp_path))
    # dxf2pdf writes NAME.pdf beside the input (it ignores -o for a single file in 2.2)
    subprocess.run(
        ["librecad", "dxf2pdf", "-a", str(f)],
        cwd=tmp_path,
        env=env,
        check=True,
        capture_output=True,
        timeout=120,
    )
    pdf = f.with_suffix(".pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    ops = 0
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", pdf, re.S):
        try:
            body = zlib.decompress(m.group(1)).decode("latin-1")
        except zlib.error:
            body = m.group(1).decode("latin-1")
        ops += sum(1 for ln in body.split("\n") if ln.endswith(" m"))
    n = len(ezdxf.readfile(f).modelspace())
    # every entity became at least one drawn path (circles may be several)
    assert ops >= n


def test_total_cut_length_matches_the_dxf(demo_holes: tuple[Path, ExportResult]) -> None:
    out, res = demo_holes
    total = 0.0
    for f in _sheets(out):
        msp = ezdxf.readfile(f).modelspace()
        for e in msp.query("LWPOLYLINE[layer=='CUT']"):
            pts = e.get_points("xyb")
            for i, (x, y, b) in enumerate(pts):
                x1, y1, _ = pts[(i + 1) % len(pts)]
                c = math.hypot(x1 - x, y1 - y)
                if b:
                    sweep = 4 * math.atan(b)
                    c = c * abs(sweep) / (2 * abs(math.sin(sweep / 2)))
                total += c
        total += sum(2 * math.pi * c.dxf.radius for c in msp.query("CIRCLE"))
    assert total == pytest.approx(res.assembly["total_cut_length"], rel=1e-7)


# ------------------------------------------------- small defects of issue 14
def test_header_extents_are_the_geometry_and_limits_the_sheet(
    demo_holes: tuple[Path, ExportResult],
) -> None:
    from ezdxf import bbox

    out, res = demo_holes
    for f, sh in zip(_sheets(out), res.nesting.sheets, strict=True):
        doc = ezdxf.readfile(f)
        ext = bbox.extents(doc.modelspace(), fast=False)  # ezdxf's own measure of the entities
        lo, hi = doc.header["$EXTMIN"], doc.header["$EXTMAX"]
        assert abs(lo[0]) < 1e19 and abs(hi[0]) < 1e19  # not the +-1e20 placeholder
        assert np.allclose(
            [lo[0], lo[1], hi[0], hi[1]],
            [ext.extmin.x, ext.extmin.y, ext.extmax.x, ext.extmax.y],
            atol=0.02,
        )
        assert tuple(doc.header["$LIMMIN"]) == (0.0, 0.0)
        assert tuple(doc.header["$LIMMAX"]) == (sh.width, sh.height)  # the sheet, not A3
        # the parts lie inside the sheet with the spacing
        assert (
            lo[0] >= res.nesting.spacing - 1e-6 and hi[1] <= sh.height - res.nesting.spacing + 1e-6
        )


def test_svg_sheet_is_the_page_and_no_path(demo_holes: tuple[Path, ExportResult]) -> None:
    """The sheet outline is not a shape a laser program would import and cut: the SVG
    page is the sheet, and every stroked element is a part's geometry."""
    import xml.etree.ElementTree as ET

    out, res = demo_holes
    svg = sorted(out.glob("sheet-*.svg"))[0]
    root = ET.parse(svg).getroot()
    ns = "{http://www.w3.org/2000/svg}"
    sh = res.nesting.sheets[0]
    assert root.get("width") == f"{sh.width:g}mm" and root.get("height") == f"{sh.height:g}mm"
    assert root.get("viewBox") == f"0 0 {sh.width:g} {sh.height:g}"
    assert not root.findall(f".//{ns}rect") and not root.findall(f".//{ns}polygon")
    strokes = {e.get("stroke") for e in root.iter() if e.get("stroke") not in (None, "none")}
    assert strokes <= {"#" + f"{rgb:06x}" for _, rgb in dxf.DEFAULT_COLORS.values()}
    # no path runs along the sheet edge (micrometres in the path data)
    for e in root.iter(f"{ns}path"):
        nums = [int(x) for x in re.findall(r"-?\d+", e.get("d", ""))]
        assert 0 not in nums[:2]


@pytest.fixture(scope="module")
def brick_score(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ExportResult]:
    out = tmp_path_factory.mktemp("brick_score")
    return out, _export(out, solver.brickwall(solver.demo_mesh()), options=Options(hinge="score"))


def test_hex_labels_keep_their_clearance_from_the_glue_marks(
    brick_score: tuple[Path, ExportResult],
) -> None:
    """Measured with shapely on every part: labels (node ids, names) stay at least
    0.05 x width from the glue marks (they were 0.03 x width, 0.2-0.3 mm, before)."""
    from fabkit import contour as G
    from fabkit.features import LABEL_GLUE_CLEARANCE

    _, res = brick_score
    w = res.layout.width
    worst = math.inf
    for p in res.nesting.parts:
        k = 2 * p.glue_marks  # glue bands come first in the engraving
        glue = [Polygon(G.polygon(c, 1e-3)) for c in p.engrave[:k]]
        text = [Polygon(G.polygon(c, 1e-3)) for c in p.engrave[k:]]
        assert glue and text
        for g in glue:
            for t in text:
                worst = min(worst, g.distance(t))
    assert worst >= LABEL_GLUE_CLEARANCE * w - 1e-6
    # default label height w / 4: 0.06 w from the straight band, less the departure of the
    # straight labels from the curved band (label length^2 / 2R, about 0.03 mm)
    assert 0.055 * w <= worst <= 0.06 * w + 1e-6


def test_too_tall_hex_labels_are_refused() -> None:
    with pytest.raises(dxf.FabricationError, match="glue marks"):
        _export(
            Path("/nonexistent"),
            solver.brickwall(solver.demo_mesh()),
            options=Options(label_height=3.0),
        )


def _dihedral_sign(mesh: solver.CMesh, u: int, v: int, w: int) -> int:
    """Mountain (+1) when the next strip quad bends away from the face-up side of the
    previous one: the face-up side of quad (u, v) is t1 x n(v) (station +x, hinge +y)."""
    V, N = mesh.vertices, np.asarray(mesh.normals)
    t1, t2 = V[v] - V[u], V[w] - V[v]
    up = np.cross(t1, N[v])
    side = float(np.dot(t2, up))
    if abs(side) <= 1e-9 * float(np.linalg.norm(t1) * np.linalg.norm(t2)):
        return 0  # the strip runs straight on: no fold
    return 1 if side < 0 else -1


def test_folds_are_mountain_or_valley(brick_score: tuple[Path, ExportResult]) -> None:
    out, res = brick_score
    lay = res.layout
    seen = {0: 0, 1: 0, -1: 0}
    for p in res.nesting.parts:
        fs = lay.strips[p.strip]
        assert len(p.fold) == len(p.score) == len(p.nodes)
        assert not fs.closed
        for k, node in enumerate(p.nodes.tolist()):
            i = int(np.flatnonzero(fs.nodes == node)[0])
            if i == 0 or i == len(fs.nodes) - 1:
                assert p.fold[k] == 0
            else:
                u, w = int(fs.nodes[i - 1]), int(fs.nodes[i + 1])
                assert p.fold[k] == _dihedral_sign(lay.mesh, u, node, w)
            seen[int(p.fold[k])] += 1
    assert seen[1] > 0 and seen[-1] > 0 and seen[0] > 0
    # in the DXF: one LINE per score line, on SCORE, MOUNTAIN or VALLEY
    doc = ezdxf.readfile(_sheets(out)[0])
    msp = doc.modelspace()
    n = {lay_: len(msp.query(f"LINE[layer=='{lay_}']")) for lay_ in ("SCORE", "MOUNTAIN", "VALLEY")}
    assert n == {"SCORE": seen[0], "MOUNTAIN": seen[1], "VALLEY": seen[-1]}
    assert doc.layers.get("MOUNTAIN").dxf.color == 6 and doc.layers.get("VALLEY").dxf.color == 4
    svg = sorted(out.glob("sheet-*.svg"))[0].read_text()
    assert 'class="MOUNTAIN"' in svg and 'class="VALLEY"' in svg and "stroke-dasharray" in svg


def test_strips3d_picture_is_written(brick_score: tuple[Path, ExportResult]) -> None:
    from PIL import Image

    out, res = brick_score
    img = Image.open(out / "strips3d.png")
    assert img.width > 300 and img.height > 300
    px = np.asarray(img.convert("RGB")).reshape(-1, 3)
    # the three family colours and the black hinges are drawn (shaded: allow a margin)
    from fabkit.strip_model import FAMILY_RGB

    for rgb in FAMILY_RGB:
        assert np.any(np.all(np.abs(px.astype(int) - rgb) < 40, axis=1)), rgb
    assert (out / "strips3d.png") in res.files
