"""Support plates as cut files, named and local-frame STEP panels, one closed STL body each.

Mesh: the offset of a 6 x 6 K-net (8 panels, 23 plates), exact: its support
structure is torsion-free to round-off, so the node axes are common lines of the
plates' planes and the slots of a node can be compared in 3D.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import subprocess
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import solver
from fabkit.contour import area as contour_area
from fabkit.contour import polygon
from fabkit.panels import panel_geometry
from fabkit.plates import flat_plates, node_plates, plate_names

pytest.importorskip("cadquery")

from fabkit.panel_cad import PlateOptions, export_panels  # noqa: E402
from fabkit.panel_solids import plate_solid  # noqa: E402

T, DEPTH, W, C = 5.0, 12.0, 3.0, 0.2


@pytest.fixture(scope="module")
def geo():  # type: ignore[no-untyped-def]
    return panel_geometry(solver.offset(solver.knet(6, 6, length=20.0), -50.0), thickness=T)


@pytest.fixture(scope="module")
def plates(geo):  # type: ignore[no-untyped-def]
    return flat_plates(geo, DEPTH, W, clearance=C, hole_diameter=2.0)


@pytest.fixture(scope="module")
def exported(geo, tmp_path_factory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("plates") / "out"
    res = export_panels(
        geo,
        out,
        supports=DEPTH,
        support_width=W,
        frame="both",
        plate_options=PlateOptions(clearance=C, hole_diameter=2.0, sheet=(300.0, 200.0)),
    )
    return res, out


def slot_pairs(geo, plates):  # type: ignore[no-untyped-def]
    """(node, slot from the top, slot from the bottom) for every pair of crossing plates."""
    by = {p.index: p for p in plates.plates}
    for n, members in enumerate(node_plates(geo)):
        tops = [(by[e], k) for e, k in members if by[e].slots[k].cut_from == "top"]
        bots = [(by[e], k) for e, k in members if by[e].slots[k].cut_from == "bottom"]
        for a in tops:
            for b in bots:
                yield n, a, b


@pytest.fixture(scope="module", params=["knet-offset", "knet-planar", "demo"])
def any_plates(request, geo, plates):  # type: ignore[no-untyped-def]
    """The plates of the 6 x 6 offset, of a planar K-net (R = inf) and of the demo mesh."""
    if request.param == "knet-offset":
        return geo, plates
    mesh = solver.knet(8, 8, length=20.0) if request.param == "knet-planar" else solver.demo_mesh()
    g = panel_geometry(mesh, thickness=T)
    return g, flat_plates(g, DEPTH, W, clearance=C, hole_diameter=2.0)


def test_slot_pairs_of_each_node_coincide_in_3d(any_plates) -> None:  # type: ignore[no-untyped-def]
    geo, plates = any_plates
    scale = float(np.abs(geo.diagonal.vertices).max())
    tol = 1e-9 * scale
    pairs = list(slot_pairs(geo, plates))
    assert len(pairs) >= geo.diagonal.n_vertices  # every node has a crossing
    for _, (pa, ka), (pb, kb) in pairs:
        sa, sb = pa.slots[ka], pb.slots[kb]
        A = pa.frame.to_3d(np.array([sa.base, sa.mouth]))  # mapped back from the cut part
        B = pb.frame.to_3d(np.array([sb.base, sb.mouth]))
        assert np.linalg.norm(A[0] - B[0]) <= tol  # the slot bottoms meet
        da, db = A[1] - A[0], B[1] - B[0]
        # one line: the top slot runs up, the bottom slot down, both along it
        assert np.linalg.norm(np.cross(da / np.linalg.norm(da), db / np.linalg.norm(db))) <= 1e-9
        assert da @ db < 0
        # the line lies in both plates' planes sigma_e (the node axis N_i, Prop. 6.1)
        for e in (pa.index, pb.index):
            u, d = geo.plane_normal[e], geo.plane_offset[e]
            assert np.abs(np.r_[A, B] @ u - d).max() <= tol
        # together they span the plates' depth: each about half of it
        assert sa.depth == pytest.approx(sb.depth, rel=0.05)
        assert sa.depth + sb.depth == pytest.approx(DEPTH, rel=0.05)


def test_slots_are_open_and_the_width_of_the_plate_plus_clearance(plates) -> None:  # type: ignore[no-untyped-def]
    shapely = pytest.importorskip("shapely")
    for p in plates.plates:
        poly = shapely.Polygon(polygon(p.outer, tol=1e-3))
        assert poly.is_valid
        for s in p.slots:
            assert s.width == pytest.approx(W + C)
            # the slot half of the plate is cut back at least (W + C) / 2 from the node axis
            # (exactly that for plates at right angles) over the slot's depth
            u = (s.mouth - s.base) / s.depth
            seg = shapely.LineString([s.base + 0.5 * (W + C) * u, s.mouth + u])
            assert poly.distance(seg) >= 0.5 * (W + C) - 1e-9
            assert s.setback >= 0.5 * (W + C) - 1e-12
        # the holes and the engraved id lie inside the plate, apart
        feats = [shapely.Point(x, y).buffer(r, 64) for x, y, r in p.holes]
        if p.label:  # the glyph loops (outlines and their holes) as one region
            feats.append(shapely.MultiPolygon([shapely.Polygon(c.pts) for c in p.label]).envelope)
        for f in feats:
            assert poly.contains(f)
        for i in range(len(feats)):
            for j in range(i + 1, len(feats)):
                assert not feats[i].intersects(feats[j])
    assert all(len(p.label) for p in plates.plates)  # every plate has its id
    assert sum(len(p.holes) for p in plates.plates) >= len(plates)


def test_plates_slot_together_without_overlap(geo, plates) -> None:  # type: ignore[no-untyped-def]
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape

    solids = {p.index: plate_solid(p) for p in plates.plates}
    for s in solids.values():
        assert s.isValid()
    for _, (pa, _ka), (pb, _kb) in slot_pairs(geo, plates):
        a, b = solids[pa.index], solids[pb.index]
        # no overlap (the slot bottoms touch at the node mid-point, as in an egg-crate)
        assert a.intersect(b).Volume() < 1e-9
        # as close as the clearance: the slot is W + C wide, the crossing plate W thick
        dist = BRepExtrema_DistShapeShape(a.wrapped, b.wrapped)
        assert dist.IsDone() and dist.Value() <= C / 2 + 1e-6
    # plates of one family meeting at a node touch at their corners without overlap
    for members in node_plates(geo):
        for i in range(len(members)):
            for j in range(i + 1, len(members)):
                ea, eb = members[i][0], members[j][0]
                if geo.diagonal.edge_family[ea] == geo.diagonal.edge_family[eb]:
                    assert solids[ea].intersect(solids[eb]).Volume() < 1e-9


def test_frame_maps_the_cut_part_onto_its_plane(geo, plates) -> None:  # type: ignore[no-untyped-def]
    for p in plates.plates:
        u, d = geo.plane_normal[p.index], geo.plane_offset[p.index]
        X = p.frame.to_3d(p.outer.pts)
        assert np.abs(X @ u - d).max() < 1e-9
        np.testing.assert_allclose(p.frame.to_2d(X), p.outer.pts, atol=1e-9)
        assert abs(p.frame.normal @ u) == pytest.approx(1.0)


def read_cut_polygons(path: Path, tol: float = 0.005) -> tuple[list[np.ndarray], int, int]:
    """CUT polylines of a DXF as polygons, the number of CUT circles and of ENGRAVE loops."""
    import ezdxf
    from ezdxf import path as epath

    doc = ezdxf.readfile(path)
    msp = doc.modelspace()
    polys = []
    lw: Any
    for lw in msp.query("LWPOLYLINE[layer=='CUT']"):
        assert lw.closed
        polys.append(np.array([(v.x, v.y) for v in epath.make_path(lw).flattening(tol)]))
    engrave = msp.query("LWPOLYLINE[layer=='ENGRAVE']")
    return polys, len(msp.query("CIRCLE[layer=='CUT']")), len(engrave)


def test_plate_sheets_are_clean_dxf_with_the_strips_conventions(exported, plates) -> None:  # type: ignore[no-untyped-def]
    import ezdxf
    import shapely

    res, out = exported
    sheets = res.document["plates"]["sheets"]
    assert sheets and all((out / s).is_file() for s in sheets)
    assert all((out / s).with_suffix(".svg").is_file() for s in sheets)
    n_cut = n_holes = n_eng = 0
    for s in sheets:
        doc = ezdxf.readfile(out / s)
        auditor = doc.audit()
        assert not auditor.has_errors and not auditor.has_fixes
        assert doc.dxfversion == "AC1024" and doc.header["$INSUNITS"] == 4
        for name, aci in (("CUT", 1), ("SCORE", 5), ("ENGRAVE", 7)):
            assert doc.layers.get(name).color == aci
        polys, holes, eng = read_cut_polygons(out / s)
        n_cut, n_holes, n_eng = n_cut + len(polys), n_holes + holes, n_eng + eng
        shapes = [shapely.Polygon(p) for p in polys]
        sheet = shapely.box(0, 0, 300, 200)
        for i, a in enumerate(shapes):
            assert a.is_valid and sheet.contains(a)
            for b in shapes[i + 1 :]:
                assert a.distance(b) >= 5.0 - 1e-6  # the spacing
    assert n_cut == len(plates)
    assert n_holes == sum(len(p.holes) for p in plates.plates)
    assert n_eng == sum(len(p.label) for p in plates.plates)
    # the cut outline has the plate's exact area (arcs included; nesting moves it rigidly)
    fine = [read_cut_polygons(out / s, 1e-4)[0] for s in sheets]
    areas = sorted(shapely.Polygon(p).area for ps in fine for p in ps)
    mine = sorted(contour_area(p.outer) for p in plates.plates)
    np.testing.assert_allclose(areas, mine, rtol=1e-5)


@pytest.mark.skipif(shutil.which("librecad") is None, reason="LibreCAD (dxf2pdf) not installed")
def test_librecad_reads_the_plate_dxf(exported, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import ezdxf

    res, out = exported
    f = tmp_path / res.document["plates"]["sheets"][0]
    shutil.copy(out / f.name, f)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", XDG_RUNTIME_DIR=str(tmp_path))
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
    assert ops >= len(ezdxf.readfile(f).modelspace())


def test_connector_table(exported, geo, plates) -> None:  # type: ignore[no-untyped-def]
    _, out = exported
    rows = list(csv.DictReader((out / "connectors.csv").open()))
    assert len(rows) == 2 * len(plates)  # one row per plate end
    by_node: dict[int, list[dict[str, str]]] = {}
    for r in rows:
        by_node.setdefault(int(r["node"]), []).append(r)
    ED = geo.diagonal.edges
    names = plate_names(len(ED))
    for n, rs in by_node.items():
        assert sorted(r["plate"] for r in rs) == sorted(
            names[e] for e in np.flatnonzero((ED == n).any(axis=1))
        )
        # going once round the node axis: the angles between the plates add up to 360 deg
        assert sum(float(r["angle_to_next_deg"]) for r in rs) == pytest.approx(360.0, abs=1e-3)
        assert {r["slot_from"] for r in rs} == {"top", "bottom"}
        for r in rs:
            assert float(r["slot_width_mm"]) == pytest.approx(W + C)
    # an interior node of this K-net offset: four plates at right angles to within a degree
    four = [rs for rs in by_node.values() if len(rs) == 4]
    assert four
    for rs in four:
        for r in rs:
            assert abs(float(r["angle_to_next_deg"]) - 90.0) < 1.5
    md = (out / "connectors.md").read_text()
    assert md.count("\n| ") == len(rows) + 1 and "slot width (mm)" in md


def step_product_names(path: Path) -> list[str]:
    """Product names of a STEP file read back through OCCT's XCAF reader."""
    from OCP.STEPCAFControl import STEPCAFControl_Reader
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDF import TDF_LabelSequence
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    r = STEPCAFControl_Reader()
    r.SetNameMode(True)
    assert int(r.ReadFile(str(path))) == 1
    assert r.Transfer(doc)
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    labels = TDF_LabelSequence()
    tool.GetFreeShapes(labels)
    out = []
    for i in range(1, labels.Length() + 1):
        attr = TDataStd_Name()
        assert labels.Value(i).FindAttribute(TDataStd_Name.GetID_s(), attr)
        out.append(attr.Get().ToExtString())
    return out


def test_panel_step_files_are_named_after_the_panel(exported) -> None:  # type: ignore[no-untyped-def]
    res, out = exported
    for f in (1, 8):
        for suffix in (".step", ".local.step"):
            path = out / f"P{f:04d}{suffix}"
            assert step_product_names(path) == [f"P{f:04d}"]
            text = path.read_text()
            assert f"PRODUCT('P{f:04d}','P{f:04d}'" in text
            assert "STEP translator" not in text


def step_solid(path: Path) -> Any:
    import cadquery as cq

    return cq.importers.importStep(str(path)).val()


def test_panel_files_are_byte_identical_within_one_process(exported, geo, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Named through XCAF, the files no longer carry OCCT's per-process product counter."""
    _, out = exported
    again = tmp_path / "again"
    export_panels(geo, again, stl=False, png=False, frame="both")
    for name in ("P0001.step", "P0008.step", "P0003.local.step"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def shape_points(path: Path) -> tuple[np.ndarray, float]:
    shape = step_solid(path)
    assert shape.isValid()
    return np.array([v.toTuple() for v in shape.Vertices()]), float(shape.Volume())


def test_local_frame_panel_maps_onto_the_assembly_panel(exported, geo) -> None:  # type: ignore[no-untyped-def]
    res, out = exported
    doc = json.loads((out / "panels.json").read_text())
    scale = float(np.abs(geo.corners).max())
    for p in doc["panels"]:
        T = np.array(p["local_frame"])
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)  # rigid
        assert np.linalg.det(R) == pytest.approx(1.0)
        A, va = shape_points(out / p["file"])
        L, vl = shape_points(out / p["local_file"])
        assert p["file"] == f"{p['id']}.step" and p["local_file"] == f"{p['id']}.local.step"
        mapped = L @ R.T + T[:3, 3]
        # the same vertices (each has its twin within 1e-9 relative) and the same volume
        d = np.linalg.norm(mapped[:, None] - A[None], axis=2)
        assert d.min(axis=1).max() <= 1e-9 * scale and d.min(axis=0).max() <= 1e-9 * scale
        assert vl == pytest.approx(va, rel=1e-9)
        # centred: the outer corners average to the origin, the axis is z
        corners = (np.array(p["corners"]) - T[:3, 3]) @ R
        np.testing.assert_allclose(corners.mean(axis=0), 0.0, atol=1e-9 * scale)
        assert np.abs(corners[:, 2]).max() < 0.1 * np.abs(corners[:, :2]).max()


def read_ascii_stl(path: Path) -> dict[str, np.ndarray]:
    """Bodies of an ASCII STL: name -> triangles (t, 3, 3) of vertex strings as floats."""
    bodies: dict[str, list[list[str]]] = {}
    name = None
    tri: list[str] = []
    for line in path.read_text().splitlines():
        w = line.split()
        if w[0] == "solid":
            name = w[1]
            bodies[name] = []
        elif w[0] == "vertex":
            tri.append(" ".join(w[1:]))
            if len(tri) == 3:
                bodies[str(name)].append(tri)
                tri = []
    return {k: np.array(v) for k, v in bodies.items()}


def test_stl_has_one_closed_body_per_panel_and_plate(exported, geo, plates) -> None:  # type: ignore[no-untyped-def]
    res, out = exported
    bodies = read_ascii_stl(out / "panels.stl")
    assert list(bodies) == [f"P{i:04d}" for i in range(1, 9)] + [p.name for p in plates.plates]
    everything: Counter[tuple[str, str]] = Counter()
    for name, tris in bodies.items():
        directed: Counter[tuple[str, str]] = Counter()
        for a, b, c in tris:
            for e in ((a, b), (b, c), (c, a)):
                directed[e] += 1
        undirected = Counter((min(e), max(e)) for e in directed.elements())
        assert set(undirected.values()) == {2}, name  # closed: each edge in two triangles
        assert set(directed.values()) == {1}, name  # consistently oriented
        everything.update(undirected)
        # volume by the divergence theorem vs the exported solid's
        X = np.array([[list(map(float, v.split())) for v in t] for t in tris])
        vol = np.einsum("ti,ti->t", X[:, 0], np.cross(X[:, 1], X[:, 2])).sum() / 6
        ref = (
            step_solid(out / f"{name}.step").Volume()
            if name.startswith("P")
            else plate_solid(next(p for p in plates.plates if p.name == name)).Volume()
        )
        assert vol == pytest.approx(ref, rel=2e-3)
    # merged into one mesh the touching panels would share edges four times (the old file)
    assert max(everything.values()) > 2


def test_plate_options_are_checked(geo) -> None:  # type: ignore[no-untyped-def]
    from fabkit.panels import PanelError

    for kw in ({"clearance": -1.0}, {"hole_diameter": math.nan}):
        with pytest.raises(PanelError, match="must be a length >= 0"):
            flat_plates(geo, DEPTH, W, **kw)  # type: ignore[arg-type]
    with pytest.raises(PanelError, match="`frame` must be"):
        export_panels(geo, "/nonexistent/never", frame="world")  # type: ignore[arg-type]


def test_cli_frame_local_and_plate_options(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from fabkit.cli import main

    k = solver.offset(solver.knet(5, 5, length=20.0, step=0.1, angle=80.0), -60.0)
    mesh = solver.write(k, tmp_path / "m.cmesh.json")
    out = tmp_path / "out"
    bad = ["export", "panels", str(mesh), "--out", str(out), "--supports", "8"]
    assert main([*bad, "--sheet", "600by400"]) == 2
    assert capsys.readouterr().err.startswith("error: sheet size must look like 600x400")
    assert not out.exists()
    args = [*bad, "--frame", "local", "--sheet", "300x200", "--clearance", "0.3"]
    assert main([*args, "--fixing-holes", "0", "--thickness", "4"]) == 0
    names = {p.name for p in out.iterdir()}
    assert "P0001.local.step" in names and "P0001.step" not in names
    assert {"plates-001.dxf", "connectors.csv", "panels-strips.png", "panels.stl"} <= names
    doc = json.loads((out / "panels.json").read_text())
    assert doc["panels"][0]["file"] == doc["panels"][0]["local_file"] == "P0001.local.step"
    assert doc["plates"]["slot_width"] == pytest.approx(4.3)
    assert all(p["holes"] == 0 for p in doc["plates"]["plates"])
