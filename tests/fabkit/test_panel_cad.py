"""CAD solids of spherical panels: STEP files re-imported through OCP and measured.

Mesh: the offset of an 8 x 8 K-net (18 panels), exact, R from the closed form.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import solver
from fabkit.cli import main
from fabkit.panels import PanelError, panel_geometry
from solver.constructions import offset_knet_radius

pytest.importorskip("cadquery")

from fabkit.panel_cad import export_panels, panel_solid  # noqa: E402

T = 5.0
D_OFF = -50.0


def read_step(path: Path):  # type: ignore[no-untyped-def]
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader

    r = STEPControl_Reader()
    assert r.ReadFile(str(path)) == IFSelect_RetDone, path
    r.TransferRoots()
    return r.OneShape()


def solids_of(shape):  # type: ignore[no-untyped-def]
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    out = []
    exp = TopExp_Explorer(shape, TopAbs_SOLID)
    while exp.More():
        out.append(exp.Current())
        exp.Next()
    return out


def faces_of(shape):  # type: ignore[no-untyped-def]
    """[(kind, adaptor, face)] for every face."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Plane, GeomAbs_Sphere
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    out = []
    exp = TopExp_Explorer(shape, TopAbs_FACE)
    while exp.More():
        f = TopoDS.Face_s(exp.Current())
        s = BRepAdaptor_Surface(f)
        kind = {GeomAbs_Plane: "plane", GeomAbs_Sphere: "sphere"}.get(s.GetType(), "other")
        out.append((kind, s, f))
        exp.Next()
    return out


def is_valid(shape) -> bool:  # type: ignore[no-untyped-def]
    from OCP.BRepCheck import BRepCheck_Analyzer

    return bool(BRepCheck_Analyzer(shape).IsValid())


def face_area(face) -> float:  # type: ignore[no-untyped-def]
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props)
    return float(props.Mass())


def face_points(face, n: int = 6) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Points sampled along every edge of ``face``."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    pts = []
    exp = TopExp_Explorer(face, TopAbs_EDGE)
    while exp.More():
        c = BRepAdaptor_Curve(TopoDS.Edge_s(exp.Current()))
        for t in np.linspace(c.FirstParameter(), c.LastParameter(), n):
            p = c.Value(float(t))
            pts.append([p.X(), p.Y(), p.Z()])
        exp.Next()
    return np.array(pts)


def plane_of(adaptor) -> tuple[np.ndarray, float]:  # type: ignore[no-untyped-def]
    pl = adaptor.Plane()
    n = pl.Axis().Direction()
    o = pl.Location()
    u = np.array([n.X(), n.Y(), n.Z()])
    return u, float(u @ np.array([o.X(), o.Y(), o.Z()]))


@pytest.fixture(scope="module")
def knet8() -> solver.CMesh:
    return solver.knet(8, 8, length=20.0)


@pytest.fixture(scope="module")
def off8(knet8: solver.CMesh) -> solver.CMesh:
    return solver.offset(knet8, D_OFF)


@pytest.fixture(scope="module")
def exported(off8: solver.CMesh, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("panels_in")
    geo = panel_geometry(off8, thickness=T, side="in")
    res = export_panels(geo, out, supports=15.0)
    return geo, res, out


def radius_closed(knet8: solver.CMesh) -> float:
    c = knet8.metadata["construction"]
    return offset_knet_radius(c["scale"], c["step"], D_OFF)


def check_step_files(out: Path, geo, radii: set[float]) -> list:  # type: ignore[no-untyped-def]
    shapes = []
    for f in range(geo.n_panels):
        shape = read_step(out / f"P{f + 1:04d}.step")
        assert is_valid(shape)
        sols = solids_of(shape)
        assert len(sols) == 1
        faces = faces_of(sols[0])
        kinds = sorted(k for k, _, _ in faces)
        assert kinds == ["plane"] * 4 + ["sphere"] * 2
        got = sorted(s.Sphere().Radius() for k, s, _ in faces if k == "sphere")
        for r, want in zip(got, sorted(radii), strict=True):
            assert r == pytest.approx(want, rel=1e-6)
        for k, s, _ in faces:
            if k == "sphere":
                loc = s.Sphere().Location()
                c = np.array([loc.X(), loc.Y(), loc.Z()])
                assert np.linalg.norm(c - geo.centers[f]) < 1e-6
        shapes.append(sols[0])
    return shapes


def test_step_files_side_in(exported, knet8: solver.CMesh) -> None:  # type: ignore[no-untyped-def]
    geo, res, out = exported
    R = radius_closed(knet8)
    assert res.n_panels == 18
    check_step_files(out, geo, {R, R - T})


def test_step_files_side_out(off8: solver.CMesh, knet8: solver.CMesh, tmp_path: Path) -> None:
    geo = panel_geometry(off8, thickness=T, side="out")
    export_panels(geo, tmp_path, stl=False, png=False)
    R = radius_closed(knet8)
    check_step_files(tmp_path, geo, {R, R + T})


def _side_faces(shape, geo, f: int) -> dict[int, tuple]:  # type: ignore[no-untyped-def]
    """The planar faces of panel f keyed by its panel edge k (matched to sigma_e)."""
    u, d = geo.panel_planes(f)
    out = {}
    for kind, s, face in faces_of(shape):
        if kind != "plane":
            continue
        n, off = plane_of(s)
        k = int(np.argmax(np.abs(u @ n)))
        assert abs(abs(u[k] @ n) - 1) < 1e-9
        out[k] = (np.sign(u[k] @ n) * n, np.sign(u[k] @ n) * off, face)
    assert sorted(out) == [0, 1, 2, 3]
    return out


def test_neighbours_share_the_boundary_plane(exported) -> None:  # type: ignore[no-untyped-def]
    geo, _, out = exported
    shapes = [solids_of(read_step(out / f"P{f + 1:04d}.step"))[0] for f in range(geo.n_panels)]
    sides = [_side_faces(s, geo, f) for f, s in enumerate(shapes)]
    inner = np.flatnonzero((geo.edge_faces >= 0).all(axis=1))
    assert len(inner) > 0
    for e in inner:
        f0, f1 = geo.edge_faces[e]
        k0 = int(np.flatnonzero(geo.face_edges[f0] == e)[0])
        k1 = int(np.flatnonzero(geo.face_edges[f1] == e)[0])
        n0, d0, face0 = sides[f0][k0]
        n1, d1, face1 = sides[f1][k1]
        # the same plane, facing the other way (outward of each panel)
        assert np.abs(n0 + n1).max() < 1e-9 and abs(d0 + d1) < 1e-6
        # it is sigma_e
        u, d = geo.plane_normal[e], geo.plane_offset[e]
        assert abs(abs(n0 @ u) - 1) < 1e-12 and abs(abs(d0) - abs(d)) < 1e-6
        # matching edges: the boundary of one side face lies on the other's, within 1e-6 mm
        p0, p1 = face_points(face0), face_points(face1)
        dist = np.linalg.norm(p0[:, None, :] - p1[None, :, :], axis=2)
        dist_edges = _distance_to_edges(p0, face1)
        assert dist.min(axis=1).max() < 10.0  # sanity: the same region
        assert dist_edges.max() < 1e-6


def _distance_to_edges(points: np.ndarray, face) -> np.ndarray:  # type: ignore[no-untyped-def]
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.gp import gp_Pnt

    out = []
    for p in points:
        v = BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, p))).Vertex()
        ext = BRepExtrema_DistShapeShape(v, face)
        out.append(ext.Value())
    return np.array(out)


def test_gap_leaves_a_joint(off8: solver.CMesh) -> None:
    g = 1.5
    geo = panel_geometry(off8, thickness=T, gap=g)
    e = int(np.flatnonzero((geo.edge_faces >= 0).all(axis=1))[0])
    f0, f1 = geo.edge_faces[e]
    s0, s1 = panel_solid(geo, int(f0)), panel_solid(geo, int(f1))
    k0 = int(np.flatnonzero(geo.face_edges[f0] == e)[0])
    k1 = int(np.flatnonzero(geo.face_edges[f1] == e)[0])
    n0, d0, _ = _side_faces(s0.wrapped, geo, int(f0))[k0]
    n1, d1, _ = _side_faces(s1.wrapped, geo, int(f1))[k1]
    # parallel planes g apart, each g/2 from sigma_e
    assert abs(n0 @ n1 + 1) < 1e-12
    assert (-d1) - d0 == pytest.approx(g, abs=1e-9)
    u, d = geo.plane_normal[e], geo.plane_offset[e]
    assert abs(abs(d0 - (n0 @ u) * d)) == pytest.approx(g / 2, abs=1e-9)
    assert s0.distance(s1) == pytest.approx(g, rel=1e-6)


def test_areas_and_kinks_from_cad(exported, knet8: solver.CMesh) -> None:  # type: ignore[no-untyped-def]
    geo, _, out = exported
    R = radius_closed(knet8)
    shapes = [solids_of(read_step(out / f"P{f + 1:04d}.step"))[0] for f in range(geo.n_panels)]
    for f, sh in enumerate(shapes):
        sph = [(s, face) for k, s, face in faces_of(sh) if k == "sphere"]
        outer = [face for s, face in sph if abs(s.Sphere().Radius() - R) < 1e-6 * R]
        assert len(outer) == 1
        assert face_area(outer[0]) == pytest.approx(geo.area[f], rel=1e-6)
    # kink: outward normals of the two CAD spheres at a common corner, vs 2 asin(|c-c'|/2R)
    for e in np.flatnonzero((geo.edge_faces >= 0).all(axis=1)):
        f0, f1 = geo.edge_faces[e]
        k0 = int(np.flatnonzero(geo.face_edges[f0] == e)[0])
        x = geo.corners[f0, k0]
        cs = []
        for f in (f0, f1):
            for k, s, _ in faces_of(shapes[f]):
                if k == "sphere" and abs(s.Sphere().Radius() - R) < 1e-6 * R:
                    loc = s.Sphere().Location()
                    cs.append(np.array([loc.X(), loc.Y(), loc.Z()]))
        n0, n1 = (x - cs[0]) / R, (x - cs[1]) / R
        ang = math.degrees(math.atan2(np.linalg.norm(np.cross(n0, n1)), n0 @ n1))
        closed = math.degrees(2 * math.asin(np.linalg.norm(cs[0] - cs[1]) / (2 * R)))
        assert ang == pytest.approx(closed, abs=1e-7)
        assert geo.edge_kink_deg[e] == pytest.approx(closed, abs=1e-7)


def test_assembly_json_stl_png(exported) -> None:  # type: ignore[no-untyped-def]
    import cadquery as cq

    geo, res, out = exported
    assy = cq.Assembly.importStep(str(out / "panels.step"))
    names = [c.name for c in assy.children]
    n_edges = len(geo.plane_offset)
    assert names[: geo.n_panels] == [f"P{i + 1:04d}" for i in range(geo.n_panels)]
    assert names[geo.n_panels :] == [f"S{i + 1:04d}" for i in range(n_edges)]
    assert all(c.color is not None for c in assy.children)
    for c in assy.children:
        assert c.obj.isValid()
    doc = json.loads((out / "panels.json").read_text())
    # "plates": the flat support plates, present with supports (tests/fabkit/test_plates.py)
    assert list(doc) == ["units", "radius", "thickness", "panels", "summary", "plates"]
    assert doc["summary"]["count"] == geo.n_panels
    assert doc["summary"]["supports"]["count"] == n_edges
    assert all((out / p["file"]).is_file() for p in doc["panels"])
    assert (out / "panels.stl").stat().st_size > 1000
    assert (out / "panels.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # no temporary files left behind
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_support_plates_lie_in_sigma(exported) -> None:  # type: ignore[no-untyped-def]
    import cadquery as cq

    geo, _, out = exported
    assy = cq.Assembly.importStep(str(out / "panels.step"))
    plates = [c.obj for c in assy.children if c.name.startswith("S")]
    width = T
    for e, plate in enumerate(plates):
        u, d = geo.plane_normal[e], geo.plane_offset[e]
        pts = np.array([v.toTuple() for v in plate.Vertices()])
        off = pts @ u - d
        np.testing.assert_allclose(np.abs(off), width / 2, atol=1e-6)
        # behind the panels: inside the inner sphere of both panels, touching it
        for f in geo.edge_faces[e]:
            if f >= 0:
                r = np.linalg.norm(pts - geo.centers[f], axis=1)
                assert r.max() <= geo.radii[0] + 1e-9
                assert r.max() == pytest.approx(geo.radii[0], abs=1e-6)
    # no plate overlaps a panel
    panels = [c.obj for c in assy.children if c.name.startswith("P")]
    e = int(np.flatnonzero((geo.edge_faces >= 0).all(axis=1))[0])
    for f in geo.edge_faces[e]:
        assert plates[e].intersect(panels[f]).Volume() < 1e-9


def test_planar_panels_for_knet(knet8: solver.CMesh, tmp_path: Path) -> None:
    geo = panel_geometry(knet8, thickness=4.0)
    export_panels(geo, tmp_path, supports=10.0, stl=False, png=False)
    for f in range(geo.n_panels):
        shape = read_step(tmp_path / f"P{f + 1:04d}.step")
        sols = solids_of(shape)
        assert is_valid(shape) and len(sols) == 1
        faces = faces_of(sols[0])
        assert [k for k, _, _ in faces] == ["plane"] * 6
        # the outer face is the face of D (the tangent plane at v^f), with the panel's area
        x0 = knet8.vertices[geo.center_vertex[f]]
        outer = []
        for _, s, face in faces:
            n, off = plane_of(s)
            if abs(abs(n @ geo.axis[f]) - 1) < 1e-12 and abs(off - n @ x0) < 1e-9:
                outer.append(face)
        assert len(outer) == 1
        assert face_area(outer[0]) == pytest.approx(geo.area[f], rel=1e-9)


def test_cli_exports_and_refuses(off8: solver.CMesh, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "off8.cmesh.json"
    solver.write(off8, src)
    out = tmp_path / "out"
    rc = main(["export", "panels", str(src), "--out", str(out), "--thickness", "4",
               "--side", "out", "--diagonal", "odd", "--gap", "0.5", "-q"])  # fmt: skip
    assert rc == 0
    doc = json.loads((out / "panels.json").read_text())
    iv = off8.interior_vertices
    assert doc["summary"]["count"] == int(np.count_nonzero(off8.parity[iv] == 0))
    assert doc["summary"]["side"] == "out" and doc["summary"]["diagonal"] == "odd"
    assert doc["thickness"] == 4.0
    assert "18 panels" in capsys.readouterr().out

    bad = tmp_path / "pipe.cmesh.json"
    solver.write(solver.pipe(), bad)
    out2 = tmp_path / "out2"
    rc = main(["export", "panels", str(bad), "--out", str(out2)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: not a C-mesh") and "edge lengths differ" in err
    assert len(err.strip().splitlines()) == 1
    assert not out2.exists()


def test_never_overwrites_the_input(off8: solver.CMesh, tmp_path: Path) -> None:
    src = tmp_path / "panels.json"  # a mesh file named like an output
    solver.write(off8, src)
    before = src.read_bytes()
    geo = panel_geometry(solver.read(src), thickness=T)
    with pytest.raises(PanelError, match="overwrite the input"):
        export_panels(geo, tmp_path, protect=(src,))
    assert src.read_bytes() == before
    assert not list(tmp_path.glob("*.step"))


@pytest.mark.slow
def test_demo_stage(tmp_path: Path) -> None:
    from fabkit.cli.stages.panels import stage as demo_stage

    lines = demo_stage(tmp_path, solver.demo_mesh())
    assert any("90 spherical panels" in s for s in lines)
    assert len(list((tmp_path / "panels").glob("P*.step"))) == 90


def test_sliver_panel_is_refused_clearly() -> None:
    # near the focal surface: D has sliver faces whose side planes cross within 6 mm
    mesh = solver.offset(solver.knet(12, 12, step=0.2), 60.0)
    geo = panel_geometry(mesh, thickness=6.0)
    with pytest.raises(PanelError, match="panel P0002 is degenerate"):
        panel_solid(geo, 1)


def test_out_must_be_a_directory(off8: solver.CMesh, tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(PanelError, match="not a directory"):
        export_panels(panel_geometry(off8, thickness=T), f)
    assert f.read_text() == "x"


def test_deep_supports_stop_where_node_axes_cross(
    off8: solver.CMesh, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from fabkit.panel_cad import support_solid

    geo = panel_geometry(off8, thickness=T)
    notes: list[str] = []
    e = int(np.flatnonzero((geo.edge_faces >= 0).all(axis=1))[0])
    plate = support_solid(geo, e, 5000.0, 2.0, notes=notes)
    assert "shallow" in notes and plate.isValid()
    # the plate is still behind the panels and inside the sphere it hangs from
    r = np.linalg.norm(
        np.array([v.toTuple() for v in plate.Vertices()]) - geo.centers[geo.edge_faces[e, 0]],
        axis=1,
    )
    assert r.max() <= geo.radii[0] + 1e-9 and r.min() > 0


def test_step_files_are_byte_identical_on_rerun(tmp_path: Path) -> None:
    """OCCT writes the wall-clock time into the STEP header; it is fixed, so reruns match."""
    import subprocess
    import sys
    import time as _time

    k = solver.knet(5, 5, length=20.0, step=0.1, angle=80.0)
    mesh = solver.write(
        solver.offset(k, -0.4 * k.metadata["construction"]["scale"]), tmp_path / "m.cmesh.json"
    )
    for i, d in enumerate(("a", "b")):
        if i:
            _time.sleep(1.1)  # the header time has a resolution of one second
        cmd = [sys.executable, "-m", "fabkit", "-q", "export", "panels", str(mesh)]
        subprocess.run([*cmd, "--out", str(tmp_path / d), "--thickness", "4"], check=True)
    # per-panel files only: OCCT orders the colour styles of the assembly (panels.step)
    # differently from process to process (a known limit, docs/panels.md)
    names = sorted(p.name for p in (tmp_path / "a").glob("P*.step"))
    assert "P0001.step" in names
    for name in names:
        a = (tmp_path / "a" / name).read_bytes()
        assert a == (tmp_path / "b" / name).read_bytes(), name
        assert b"1970-01-01T00:00:00" in a
