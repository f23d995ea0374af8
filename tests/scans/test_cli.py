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
