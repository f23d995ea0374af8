"""``fabkit export strips`` / ``fabkit export hinges`` and the demo stage, end to end."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

import solver
from fabkit.cli import main
from fabkit.cli.stages.strips import stage as demo_stage


@pytest.fixture(scope="module")
def meshes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("meshes")
    demo = solver.demo_mesh()
    k = solver.knet(10, 6)
    V = k.vertices.copy()
    V[17] += 0.4
    out = {
        "demo": d / "demo.cmesh.json",
        "knet": d / "knet.obj",
        "hex": d / "hex.cmesh.json",
        "bad": d / "bad.ply",
    }
    solver.write(demo, out["demo"])
    solver.write(k, out["knet"])
    solver.write(solver.brickwall(demo), out["hex"])
    solver.write(k.with_vertices(V), out["bad"])
    return out


def test_export_strips_writes_everything(meshes: dict[str, Path], tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    rc = main(
        [
            "export",
            "strips",
            str(meshes["demo"]),
            "--out",
            str(out),
            "--hinge",
            "hole",
            "--kerf",
            "0.1",
            "--sheet",
            "600x400",
            "--spacing",
            "4",
            "--width",
            "9",
            "--hole-diameter",
            "1.5",
            "-q",
        ]
    )
    assert rc == 0
    assert "strips" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {"hinges.json", "assembly.json", "assembly.md", "strips3d.png"} <= names
    n = len([x for x in names if x.endswith(".dxf")])
    assert n >= 1 and all(
        f"sheet-{i:03d}.{e}" in names for i in range(1, n + 1) for e in ("svg", "png")
    )
    a = json.loads((out / "assembly.json").read_text())
    assert a["strips"] == 32 and a["sheet_count"] == n == 1  # two sheets before issue 14
    assert a["nesting"]["engine"] == "rect" and a["nesting"]["sheets"] == 1
    assert a["options"]["width"] == 9.0 and a["options"]["spacing"] == 4.0
    assert a["hinges_by_type"] == {"hole": 240}
    assert a["pieces"] == 32  # nothing split on 600 x 400
    assert a["features"]["pin_holes"] == 2 * sum(s["nodes"] for s in a["schedule"])
    assert 0 < a["sheet_usage_percent"] < 100 and a["total_cut_length"] > 0
    h = json.loads((out / "hinges.json").read_text())
    assert h["units"] == "mm" and len(h["hinges"]) == 240 and len(h["strips"]) == 32
    md = (out / "assembly.md").read_text()
    assert "total cut length" in md and "sheet usage" in md


def test_per_strip_files(meshes: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "ps"
    assert main(["export", "strips", str(meshes["knet"]), "-o", str(out), "--per-strip", "-q"]) == 0
    dxfs = sorted(out.glob("strip-*.dxf"))
    assert len(dxfs) == len(solver.read(meshes["knet"]).strips)
    assert not list(out.glob("sheet-*"))


def test_non_cmesh_refused_then_forced(meshes: dict[str, Path], tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "bad"
    rc = main(["export", "strips", str(meshes["bad"]), "--out", str(out), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert str(meshes["bad"]) in err[0] and "not a C-mesh" in err[0]
    assert not out.exists() or not any(out.iterdir())  # nothing half-written
    assert main(["export", "strips", str(meshes["bad"]), "--out", str(out), "--force", "-q"]) == 0
    a = json.loads((out / "assembly.json").read_text())
    h = json.loads((out / "hinges.json").read_text())
    assert a["band"] == "polyline" and not a["mesh"]["is_cmesh"]
    assert a["deviations"]["edge_length"]["max_dev_rel"] > 1e-3
    assert h["deviations"]["is_cmesh"] is False
    assert "not a C-mesh" in (out / "assembly.md").read_text()


def test_too_long_strip_refused_with_its_name(
    meshes: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "long"
    rc = main(
        [
            "export",
            "strips",
            str(meshes["demo"]),
            "-o",
            str(out),
            "--sheet",
            "300x200",
            "--no-split",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "strip " in err and "does not fit" in err
    assert not out.exists() or not any(out.iterdir())
    assert (
        main(["export", "strips", str(meshes["demo"]), "-o", str(out), "--sheet", "300x200", "-q"])
        == 0
    )
    a = json.loads((out / "assembly.json").read_text())
    assert a["pieces"] > a["strips"] and a["joints"]


def test_bad_options_are_one_line_errors(meshes: dict[str, Path], tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    cases = [
        (["--hinge", "hole", "--hole-diameter", "6"], "from the strip edge"),
        (["--hinge", "slot", "--thickness", "1", "--slot-width", "0.5"], "material thickness"),
        (["--sheet", "big"], "sheet size"),
        (["--colors", "CUT=x"], "colour"),
    ]
    for extra, msg in cases:
        rc = main(
            ["export", "strips", str(meshes["demo"]), "-o", str(tmp_path / "o"), "-q", *extra]
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and msg in err[0], (extra, err)
    assert not (tmp_path / "o").exists()


def test_export_hinges_json_and_csv(meshes: dict[str, Path], tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    j, c = tmp_path / "h.json", tmp_path / "h.csv"
    assert main(["export", "hinges", str(meshes["hex"]), "-o", str(j), "-q"]) == 0
    assert main(["export", "hinges", str(meshes["hex"]), "-o", str(c), "-q"]) == 0
    t = json.loads(j.read_text())
    assert set(t) >= {"units", "hinges", "strips"}
    rows = list(csv.DictReader(c.open()))
    assert len(rows) == sum(len(h["strips"]) for h in t["hinges"])
    assert {int(r["node"]) for r in rows} == {h["node"] for h in t["hinges"]}
    capsys.readouterr()
    assert main(["export", "hinges", str(meshes["hex"]), "-o", str(tmp_path / "h.txt")]) == 2
    assert "json or .csv" in capsys.readouterr().err
    src = meshes["demo"].read_bytes()
    assert main(["export", "hinges", str(meshes["demo"]), "-o", str(meshes["demo"])]) == 2
    assert meshes["demo"].read_bytes() == src


@pytest.mark.parametrize("extra", [[], ["--hinge", "slot", "--sheet", "300x200"], ["--per-strip"]])
def test_export_hinges_is_the_table_export_strips_writes(
    meshes: dict[str, Path], tmp_path: Path, extra: list[str]
) -> None:
    """Both commands run one pipeline: the same options give the same hinge table."""
    out, j = tmp_path / "strips", tmp_path / "h.json"
    assert main(["export", "strips", str(meshes["demo"]), "-o", str(out), "-q", *extra]) == 0
    assert main(["export", "hinges", str(meshes["demo"]), "-o", str(j), "-q", *extra]) == 0
    assert j.read_bytes() == (out / "hinges.json").read_bytes()


def test_demo_stage(tmp_path: Path) -> None:
    lines = demo_stage(tmp_path, solver.demo_mesh())
    assert any("station spacing" in ln for ln in lines)
    assert (tmp_path / "strips" / "assembly.md").exists()
    assert [p.name for p in (tmp_path / "strips").glob("sheet-*.dxf")] == ["sheet-001.dxf"]
    assert (tmp_path / "strips" / "strips3d.png").exists()
    assert any("strips3d.png" in ln for ln in lines)
    assert any("1 sheet(s)" in ln and "nested by rect" in ln for ln in lines)


def test_mesh_in_metres_is_cut_in_millimetres(tmp_path: Path) -> None:
    k = solver.knet(6, 5, length=20.0)
    m = solver.CMesh(k.vertices / 1000.0, k.faces, k.normals, units="m")
    f = tmp_path / "k_m.cmesh.json"
    solver.write(m, f)
    assert main(["export", "strips", str(f), "-o", str(tmp_path / "o"), "-q"]) == 0
    a = json.loads((tmp_path / "o" / "assembly.json").read_text())
    assert a["units"] == "mm" and a["mesh"]["edge_length"] == pytest.approx(20.0)
    h = json.loads((tmp_path / "o" / "hinges.json").read_text())
    assert h["strips"][0]["stations"][1] - h["strips"][0]["stations"][0] == pytest.approx(20.0)
    bad = solver.CMesh(k.vertices, k.faces, k.normals, units="furlong")
    solver.write(bad, tmp_path / "b.cmesh.json")
    assert (
        main(["export", "strips", str(tmp_path / "b.cmesh.json"), "-o", str(tmp_path / "p")]) == 2
    )


def test_failure_while_writing_leaves_the_directory_as_it_was(
    meshes: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fabkit import dxf

    out = tmp_path / "keep"
    assert main(["export", "strips", str(meshes["knet"]), "-o", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    calls = {"n": 0}
    real = dxf.write_png

    def failing(*a, **k):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 1:  # the demo fits one sheet now: fail its only PNG
            raise OSError(28, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(dxf, "write_png", failing)
    rc = main(["export", "strips", str(meshes["demo"]), "-o", str(out), "-q"])
    assert rc == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    fresh = tmp_path / "fresh"
    calls["n"] = 0
    assert main(["export", "strips", str(meshes["demo"]), "-o", str(fresh), "-q"]) == 2
    assert not fresh.exists()


# ------------------------------------------------------- issue 14: nesting, defects
@pytest.fixture(scope="module")
def diag_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("diag")
    mesh = d / "diag.cmesh.json"
    assert main(["generate", "diagonal-hex", "-o", str(mesh), "-q"]) == 0
    assert main(["export", "strips", str(mesh), "-o", str(d / "out"), "-q"]) == 0
    return d


def test_diagonal_hex_on_one_sheet_by_spyrrow(diag_export: Path) -> None:
    """The diagonal hex (two sheets at 12.4 % before) fits one sheet: its bounding boxes
    do not (the rectangle packers need two), spyrrow's polygons do."""
    from shapely.geometry import Polygon

    ezdxf = pytest.importorskip("ezdxf")
    from ezdxf import path as epath

    out = diag_export / "out"
    a = json.loads((out / "assembly.json").read_text())
    assert a["sheet_count"] == 1
    assert a["nesting"]["engine"] == "spyrrow"
    assert a["nesting"]["tried"] == ["shelf", "rect", "spyrrow"]
    assert a["nesting"]["usage"] == pytest.approx(2 * 12.41, abs=0.01)
    assert a["nesting"]["seed"] == 0 and a["nesting"]["time_limit_s"] == 20.0
    # the parts as written: at least the spacing apart and inside the sheet minus border
    msp = ezdxf.readfile(out / "sheet-001.dxf").modelspace()
    polys = [
        Polygon([(v.x, v.y) for v in epath.make_path(e).flattening(0.005)])
        for e in msp.query("LWPOLYLINE[layer=='CUT']")
    ]
    assert len(polys) == 23
    for i, p in enumerate(polys):
        x0, y0, x1, y1 = p.bounds
        assert x0 >= 5 - 1e-6 and y0 >= 5 - 1e-6 and x1 <= 595 + 1e-6 and y1 <= 395 + 1e-6
        for q in polys[i + 1 :]:
            assert p.distance(q) >= 5 - 0.01


def test_diagonal_hex_assembly_states_the_collapse_radius(diag_export: Path) -> None:
    md = (diag_export / "out" / "assembly.md").read_text()
    a = json.loads((diag_export / "out" / "assembly.json").read_text())
    R = a["wider_sense"]["radius"]
    assert R == pytest.approx(671.71, abs=0.01)
    assert f"| collapse radius R | {R:.3f} mm (the strips are arcs" in md
    assert "infinite" not in md


@pytest.mark.slow
def test_spyrrow_export_is_byte_identical_on_rerun(diag_export: Path) -> None:
    mesh = diag_export / "diag.cmesh.json"
    again = diag_export / "again"
    assert main(["export", "strips", str(mesh), "-o", str(again), "-q"]) == 0
    for f in sorted((diag_export / "out").iterdir()):
        assert (again / f.name).read_bytes() == f.read_bytes(), f.name


def test_a_bad_nesting_time_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")

    def never(*_: object) -> None:
        raise AssertionError("the mesh was read before the options were checked")

    monkeypatch.setattr(solver, "read", never)
    out = tmp_path / "out"
    code = main(["export", "strips", str(src), "--out", str(out), "--nest-time", "-1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: nesting time") and len(err.splitlines()) == 1
    assert not out.exists()
