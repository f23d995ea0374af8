"""The panel export: millimetres whatever the mesh unit, one output folder, typed results.

Mesh: the offset of a 6 x 6 K-net (8 panels), exact, R from the closed form.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import solver
from fabkit.cli import main
from fabkit.panels import PanelError, panel_geometry
from solver.constructions import offset_knet_radius

pytest.importorskip("cadquery")

from fabkit.panel_cad import export_panels  # noqa: E402

D_OFF = -50.0
T = 5.0


@pytest.fixture(scope="module")
def knet6() -> solver.CMesh:
    return solver.knet(6, 6, length=20.0)


@pytest.fixture(scope="module")
def off6(knet6: solver.CMesh) -> solver.CMesh:
    return solver.offset(knet6, D_OFF)


def step_numbers(path: Path) -> tuple[np.ndarray, list[float]]:
    """The 3-D CARTESIAN_POINTs ``(n, 3)`` and the SPHERICAL_SURFACE radii of a STEP file."""
    text = path.read_text().replace("\n", "")
    pts = re.findall(r"CARTESIAN_POINT\('[^']*',\(([^)]*)\)\)", text)
    radii = re.findall(r"SPHERICAL_SURFACE\('[^']*',#\d+,([^)]*)\)", text)
    xyz = [[float(x) for x in p.split(",")] for p in pts]
    return np.array([p for p in xyz if len(p) == 3]), [float(r) for r in radii]


def without_counters(data: bytes) -> bytes:
    """OCCT numbers its products per process: ignore that number."""
    return re.sub(rb"STEP translator ([0-9.]+) \d+", rb"STEP translator \1 N", data)


def test_mesh_in_metres_gives_millimetre_step(
    off6: solver.CMesh, knet6: solver.CMesh, tmp_path: Path
) -> None:
    metres = solver.CMesh(off6.vertices / 1000.0, off6.faces, off6.normals, units="m")
    export_panels(panel_geometry(metres, thickness=T), tmp_path / "m", stl=False, png=False)
    # STEP coordinates are 1000 x the metre mesh's numbers: the panel corners (side "in",
    # no gap) are the vertices of D, the spheres have the closed-form radius in mm
    c = knet6.metadata["construction"]
    R = offset_knet_radius(c["scale"], c["step"], D_OFF)
    D = metres.diagonal_mesh(0)
    pts, radii = step_numbers(tmp_path / "m" / "P0001.step")
    for corner in 1000.0 * D.vertices[D.faces[0]]:
        assert np.linalg.norm(pts - corner, axis=1).min() < 1e-6
    assert sorted(radii) == pytest.approx([R - T, R], rel=1e-9)
    doc = json.loads((tmp_path / "m" / "panels.json").read_text())
    assert doc["units"] == "mm" and doc["radius"] == pytest.approx(R, rel=1e-9)
    # the same files as the mesh converted to mm beforehand
    mm = metres.to_units("mm")
    export_panels(panel_geometry(mm, thickness=T), tmp_path / "mm", stl=False, png=False)
    names = sorted(p.name for p in (tmp_path / "m").glob("P*.step"))
    assert len(names) == 8
    for name in [*names, "panels.json"]:
        a = (tmp_path / "m" / name).read_bytes()
        assert without_counters(a) == without_counters((tmp_path / "mm" / name).read_bytes())


def test_unknown_unit_is_refused(off6: solver.CMesh, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "furlongs.cmesh.json"
    solver.write(solver.CMesh(off6.vertices, off6.faces, off6.normals, units="furlongs"), bad)
    out = tmp_path / "out"
    assert main(["export", "panels", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: unknown length unit 'furlongs'")
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_failure_while_writing_leaves_the_folder_as_it_was(
    off6: solver.CMesh, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fabkit.panel_cad

    out = tmp_path / "out"
    export_panels(panel_geometry(off6, thickness=T), out, stl=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert len(before) == 8 + 4  # panels.step, .json, .png, panels-strips.png

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fabkit.panel_cad, "plot_kinks", broken)  # the last file written
    with pytest.raises(OSError, match="No space"):
        export_panels(panel_geometry(off6, thickness=2 * T), out, stl=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no staging folder left
    fresh = tmp_path / "fresh"
    with pytest.raises(OSError, match="No space"):
        export_panels(panel_geometry(off6, thickness=T), fresh)
    assert not fresh.exists()


def test_an_input_among_the_outputs_is_refused(off6: solver.CMesh, tmp_path: Path) -> None:
    src = tmp_path / "P0003.step"  # an input named like a panel file
    src.write_text("not a mesh, but an input")
    with pytest.raises(PanelError, match="P0003.step: refusing to overwrite the input"):
        export_panels(panel_geometry(off6, thickness=T), tmp_path, protect=(src,))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["P0003.step"]


def test_typed_summary_and_result(off6: solver.CMesh, tmp_path: Path) -> None:
    geo = panel_geometry(off6, thickness=T)
    res = export_panels(geo, tmp_path, supports=12.0, support_width=3.0, stl=False, png=False)
    doc = json.loads((tmp_path / "panels.json").read_text())
    assert res.summary.to_dict() == doc["summary"] == res.document["summary"]
    s = res.summary
    iv = off6.interior_vertices
    assert s.count == res.n_panels == int(np.count_nonzero(off6.parity[iv] == 1)) == 8
    assert s.supports is not None and s.supports.count == len(geo.diagonal.edges) == res.n_supports
    assert (s.supports.depth, s.supports.width) == (12.0, 3.0)
    assert geo.radius is not None and s.mould_radius == geo.radius
    assert s.diagonal == "even" and s.side == "in"
    assert (s.inner_radius, s.outer_radius) == pytest.approx((geo.radius - T, geo.radius))
    d = res.to_dict()
    assert d["files"] == [
        *(f"P{i:04d}.step" for i in range(1, 9)),
        "panels.step",
        "panels.json",
        "connectors.csv",
        "connectors.md",
        "plates-001.dxf",
        "plates-001.svg",
    ]
    assert d["summary"] == doc["summary"] and d["n_supports"] == s.supports.count
    json.dumps(d, allow_nan=False)


def test_panels_of_an_earlier_larger_export_are_removed(tmp_path: Path) -> None:
    from fabkit.panel_cad import export_panels
    from fabkit.panels import panel_geometry

    out = tmp_path / "out"
    out.mkdir()
    (out / "P0999.step").write_text("an old panel")
    (out / "notes.txt").write_text("the user's file")
    k = solver.offset(solver.knet(4, 4, length=20.0, step=0.1, angle=80.0), -80.0)
    res = export_panels(panel_geometry(k, thickness=4.0), out, stl=False, png=False)
    names = sorted(p.name for p in out.iterdir())
    assert "P0999.step" not in names and "notes.txt" in names
    assert sorted(n for n in names if n.startswith("P")) == [
        f"P{i:04d}.step" for i in range(1, res.n_panels + 1)
    ]
