"""``fabkit scan simulate`` / ``fabkit scan analyze`` through the entry point."""

from __future__ import annotations

import json

import pytest

import solver
from scans.simulate import write_ply_points

fabkit_cli = pytest.importorskip("fabkit.cli")


def test_simulate_then_analyze_json(tmp_path, capsys):
    design = tmp_path / "d.cmesh.json"
    solver.write(solver.demo_mesh(rows=12, cols=10), design)
    scan = tmp_path / "s.ply"
    rc = fabkit_cli.main(["scan", "simulate", str(design), "-o", str(scan), "--seed", "3",
                          "--units", "m", "--points", "80000", "--holes", "1"])  # fmt: skip
    assert rc == 0 and scan.exists() and (tmp_path / "truth.json").exists()
    truth = json.loads((tmp_path / "truth.json").read_text())
    capsys.readouterr()
    out = tmp_path / "out"
    rc = fabkit_cli.main(["-q", "scan", "analyze", str(scan), str(design), "--out", str(out),
                          "--json", "--seed", "1"])  # fmt: skip
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep == json.loads((out / "report.json").read_text())
    assert rep["scan_units"]["name"] == "m"
    t = truth["metrics"]
    assert abs(rep["edge_length"]["std_rel"] - t["edge_length"]["std_rel"]) <= 0.15 * 0.009
    assert abs(rep["sphericity"]["std_rel"] - t["sphericity"]["std_rel"]) <= 0.15 * 0.006
    # a model built as well as the paper's quad model is within the default tolerance (exit 0)
    tol = rep["tolerance"]
    assert (tol["edge_rel"], tol["sphericity_rel"]) == (0.045, 0.03) and tol["status"] == "pass"


def test_bad_input_one_line_error_no_report(tmp_path, capsys):
    design = tmp_path / "d.cmesh.json"
    solver.write(solver.demo_mesh(rows=12, cols=10), design)
    for name, content in (("e.ply", b""), ("n.xyz", b"1 2 3\nnan 1 2\n"), ("u.bin", b"\x00\x01")):
        f = tmp_path / name
        f.write_bytes(content)
        out = tmp_path / f"out-{name}"
        rc = fabkit_cli.main(["scan", "analyze", str(f), str(design), "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1
        assert name in err
        assert not out.exists()


def test_mismatch_exit_status_and_nothing_written(tmp_path, capsys):
    design = tmp_path / "d.cmesh.json"
    solver.write(solver.demo_mesh(rows=12, cols=10), design)
    import numpy as np

    P = np.random.default_rng(1).uniform(-100, 100, size=(40_000, 3))
    P[:, 2] = 0.0  # a flat plate
    f = tmp_path / "plate.ply"
    write_ply_points(f, P)
    out = tmp_path / "out"
    rc = fabkit_cli.main(["-q", "scan", "analyze", str(f), str(design), "--out", str(out),
                          "--json"])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 1 and json.loads(cap.out)["status"] == "failed"
    assert len(cap.err.strip().splitlines()) == 1 and not out.exists()


def test_simulate_never_overwrites_an_input(tmp_path, capsys):
    design = tmp_path / "d.ply"
    solver.write(solver.demo_mesh(rows=6, cols=5), design)
    before = design.read_bytes()
    scan = tmp_path / "s.ply"
    for extra in (["-o", str(design)], ["-o", str(scan), "--truth", str(design)],
                  ["-o", str(scan), "--truth", str(scan)]):  # fmt: skip
        rc = fabkit_cli.main(["scan", "simulate", str(design), *extra, "--points", "2000"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1
        assert design.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["d.ply"]


def test_units_are_those_of_solver_units(tmp_path, capsys):
    import numpy as np

    from scans.load import load_points
    from scans.simulate import simulate

    design = tmp_path / "d.cmesh.json"
    solver.write(solver.demo_mesh(rows=6, cols=5), design)
    scan, truth = tmp_path / "s.ply", tmp_path / "sub" / "t.json"  # two folders
    rc = fabkit_cli.main(["-q", "scan", "simulate", str(design), "-o", str(scan), "--units", "cm",
                          "--points", "3000", "--truth", str(truth)])  # fmt: skip
    assert rc == 0 and json.loads(truth.read_text())["scan_units"] == "cm"
    # the scan in cm is the scan in mm divided by 10 (float32 in the file)
    mm = simulate(solver.read(design), seed=0, points=3000, units="mm")
    np.testing.assert_allclose(load_points(scan).points * 10, mm.points, rtol=1e-6, atol=1e-4)
    parser = fabkit_cli.build_parser()
    args = parser.parse_args(["scan", "analyze", "s.ply", "d.ply", "--out", "o", "--units", "ft"])
    assert args.units == "ft"


# ----------------------------------------------------------------- exit codes (#14)
def _cli_with_report(monkeypatch, rep):
    """``scan analyze`` whose analysis returns ``rep`` (a real report of the small scan)."""
    import scans.analysis

    seen = {}

    def fake(*args, **kwargs):
        seen.update(kwargs)
        return rep

    monkeypatch.setattr(scans.analysis, "analyze", fake)
    return seen


def _analyze_cli(tmp_path, *extra):
    scan, design = tmp_path / "s.ply", tmp_path / "d.cmesh.json"
    scan.write_bytes(b"ply\n")
    design.write_text("{}")
    out = tmp_path / "out"
    rc = fabkit_cli.main(["-q", "scan", "analyze", str(scan), str(design), "--out", str(out),
                          *extra])  # fmt: skip
    return rc, out


@pytest.mark.parametrize(("tolerance", "code"), [((1.0, 1.0), 0), ((1e-4, 1e-4), 1)])
def test_exit_1_after_writing_when_out_of_tolerance(
    small_quad_stages, tmp_path, capsys, monkeypatch, tolerance, code
):
    from scans.report import report

    s = small_quad_stages
    rep = report(s.loaded, s.registration, s.nodes, s.measured, tolerance=tolerance)
    seen = _cli_with_report(monkeypatch, rep)
    rc, out = _analyze_cli(tmp_path, "--tolerance", f"{tolerance[0]},{tolerance[1]}", "--json")
    cap = capsys.readouterr()
    assert seen["tolerance"] == tolerance
    assert rc == code
    doc = json.loads(cap.out)
    assert doc == json.loads((out / "report.json").read_text())  # written before the exit
    assert doc["tolerance"]["status"] == ("pass" if code == 0 else "fail")
    assert f">{doc['tolerance']['status']} (edge {tolerance[0]:g} l" in rep._repr_html_()
    # every CSV column has its unit in report.json (a new column needs one in COLUMN_UNITS)
    for name in ("nodes.csv", "edges.csv"):
        header = (out / name).read_text().splitlines()[0].split(",")
        assert list(doc["columns"][name]) == header and None not in doc["columns"][name].values()
    if code:
        assert cap.err.strip().startswith("out of tolerance: ")
        assert len(cap.err.strip().splitlines()) == 1
    else:
        assert cap.err == ""


# ("ok", 0) is test_exit_1_after_writing_when_out_of_tolerance's passing case
@pytest.mark.parametrize(("status", "code"), [("ambiguous", 0), ("mismatch", 1),
                                              ("anything-else", 1)])  # fmt: skip
def test_any_status_but_ok_or_ambiguous_exits_1_after_writing(
    small_quad_stages, tmp_path, capsys, monkeypatch, status, code
):
    import dataclasses

    from scans.report import report

    s = small_quad_stages
    rep = report(s.loaded, s.registration, s.nodes, s.measured, tolerance=(1.0, 1.0))
    rep = dataclasses.replace(rep, report={**rep.report, "status": status})
    _cli_with_report(monkeypatch, rep)
    rc, out = _analyze_cli(tmp_path)
    err = capsys.readouterr().err
    assert rc == code
    assert json.loads((out / "report.json").read_text())["status"] == status
    assert (f"status {status}" in err) == bool(code)


@pytest.mark.parametrize("bad", ["0.1", "a,b", "0,0.1", "-1,1", "nan,0.1", "0.1,0.2,0.3"])
def test_bad_tolerance_is_refused_before_any_work(tmp_path, capsys, monkeypatch, bad):
    import scans.analysis

    def boom(*args, **kwargs):
        raise AssertionError("the analysis must not start")

    monkeypatch.setattr(scans.analysis, "analyze", boom)
    rc, out = _analyze_cli(tmp_path, f"--tolerance={bad}")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "--tolerance" in err
    assert len(err.splitlines()) == 1 and not out.exists()


def test_default_tolerance_is_in_the_help():
    parser = fabkit_cli.build_parser()
    args = parser.parse_args(["scan", "analyze", "s.ply", "d.ply", "--out", "o"])
    assert args.tolerance is None
    sub = next(a for a in parser._actions if a.dest == "command").choices["scan"]
    ana = next(a for a in sub._actions if a.dest == "scan_command").choices["analyze"]
    text = ana.format_help()
    assert "0.045,0.03" in " ".join(text.split()) and "exit 1" in text


# ------------------------------------------------ simulate checks its outputs first (#14)
@pytest.mark.parametrize("case", ["scan-is-a-folder", "truth-is-a-folder", "truth-under-a-file"])
def test_simulate_refuses_bad_outputs_before_any_work(tmp_path, capsys, monkeypatch, case):
    import importlib

    def boom(*args, **kwargs):
        raise AssertionError("the simulation must not start")

    # the module (``scans.simulate`` the attribute is the function of the same name)
    monkeypatch.setattr(importlib.import_module("scans.simulate"), "simulate", boom)
    design = tmp_path / "d.cmesh.json"
    solver.write(solver.demo_mesh(rows=6, cols=5), design)
    scan = tmp_path / "s.ply"
    extra: list[str] = []
    if case == "scan-is-a-folder":
        scan.mkdir()
    elif case == "truth-is-a-folder":
        (tmp_path / "t.json").mkdir()
        extra = ["--truth", str(tmp_path / "t.json")]
    else:  # a missing folder is created on writing, but not below a file
        (tmp_path / "f").write_text("a file")
        extra = ["--truth", str(tmp_path / "f" / "sub" / "t.json")]
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = fabkit_cli.main(["scan", "simulate", str(design), "-o", str(scan), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_simulate_checks_outputs_before_reading_the_design(tmp_path, capsys):
    """The output check comes first: a folder given as -o is named, not the bad design."""
    design = tmp_path / "d.cmesh.json"
    design.write_text("not json")
    scan = tmp_path / "s.ply"
    scan.mkdir()
    rc = fabkit_cli.main(["scan", "simulate", str(design), "-o", str(scan)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "is a directory" in err and str(scan) in err


def test_max_node_sigma_reaches_the_analysis_and_bad_values_are_refused(
    small_quad_stages, tmp_path, capsys, monkeypatch
):
    from scans.report import report

    s = small_quad_stages
    rep = report(s.loaded, s.registration, s.nodes, s.measured, tolerance=(1.0, 1.0))
    seen = _cli_with_report(monkeypatch, rep)
    rc, _ = _analyze_cli(tmp_path, "--max-node-sigma", "0.02")
    assert rc == 0 and seen["max_sigma_rel"] == 0.02
    (tmp_path / "x").mkdir()
    rc, _ = _analyze_cli(tmp_path / "x", "--max-node-sigma", "0")
    assert rc == 2 and "--max-node-sigma" in capsys.readouterr().err


def test_thickness_reaches_the_analysis_and_bad_values_are_refused(
    small_quad_stages, tmp_path, capsys, monkeypatch
):
    from scans.report import report

    s = small_quad_stages
    rep = report(s.loaded, s.registration, s.nodes, s.measured, tolerance=(1.0, 1.0))
    seen = _cli_with_report(monkeypatch, rep)
    rc, _ = _analyze_cli(tmp_path, "--thickness", "0.3")
    assert rc == 0 and seen["thickness"] == 0.3
    assert json.loads((tmp_path / "out" / "report.json").read_text())["nodes"]["thickness"] == 0.0
    capsys.readouterr()
    for bad in ("-1", "nan"):
        (tmp_path / bad).mkdir()
        rc, out = _analyze_cli(tmp_path / bad, "--thickness", bad)
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "--thickness" in err and len(err.splitlines()) == 1
        assert not out.exists()
