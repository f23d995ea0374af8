"""The fabkit command line: check, convert, generate, demo, and one-line errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import solver
from fabkit import __version__
from fabkit.cli import main


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert __version__ in capsys.readouterr().out
    for cmd in (["check"], ["convert"], ["generate"], ["demo"], ["export"]):
        with pytest.raises(SystemExit) as e:
            main([*cmd, "-h"])
        assert e.value.code == 0
        assert "usage: fabkit" in capsys.readouterr().out


def test_a_bad_option_is_one_error_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, what in (
        (["scan", "analyze", "s.ply", "d.cmesh.json", "--out", "o", "--thickness", "abc"],
         "fabkit scan analyze: error: argument --thickness: invalid float value: 'abc'"),
        (["check"], "fabkit check: error: the following arguments are required: mesh"),
        (["nope"], "fabkit: error: argument COMMAND: invalid choice: 'nope'"),
    ):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(argv)
        out, err = capsys.readouterr()
        assert e.value.code == 2 and out == ""
        assert err.count("\n") == 1 and err.startswith(what), err
        assert "-h: the options" in err


def test_python_dash_m() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "fabkit", "--version"], capture_output=True, text=True, check=True
    )
    assert r.stdout.startswith("fabkit ")


def test_generate_and_check_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "k.cmesh.json"
    code, _, _ = run(
        ["generate", "knet", "--rows", "9", "--cols", "8", "--turning-u", "2", "-o", str(out)],
        capsys,
    )
    assert code == 0
    code, stdout, _ = run(["check", str(out), "--json"], capsys)
    assert code == 0
    d = json.loads(stdout)  # only JSON on stdout
    assert d["is_cmesh"] and d["collapse"] == "straight" and d["radius"] is None
    assert d["edge_length"]["std_rel"] <= 1e-12


def test_offset_generator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    k = tmp_path / "k.obj"
    assert run(["generate", "knet", "-o", str(k)], capsys)[0] == 0
    o = tmp_path / "o.ply"
    assert (
        run(["generate", "offset", "--input", str(k), "--distance", "-40", "-o", str(o)], capsys)[0]
        == 0
    )
    code, stdout, _ = run(["check", str(o), "--json"], capsys)
    d = json.loads(stdout)
    assert code == 0 and d["collapse"] == "circle"


def test_check_table_names_perturbed_vertex(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = solver.demo_mesh()
    V = m.vertices.copy()
    V[77] += 0.05
    p = solver.write(m.with_vertices(V), tmp_path / "bad.obj")
    code, stdout, _ = run(["check", str(p)], capsys)
    assert code == 1
    assert "is_cmesh      NO" in stdout
    lines = stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if "worst vertices" in line)
    assert "vertex     77" in lines[i + 1]


def test_convert_all_formats(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")
    prev = src
    for name in ("d.obj", "d.ply", "d2.cmesh.json"):
        dst = tmp_path / name
        assert run(["convert", str(prev), str(dst)], capsys)[0] == 0
        prev = dst
    a, b = solver.read(src), solver.read(prev)
    assert np.max(np.abs(a.vertices - b.vertices)) <= 1e-12


def test_convert_triangulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")
    dst = tmp_path / "t.obj"
    assert run(["convert", str(src), str(dst), "--triangulate"], capsys)[0] == 0
    f_lines = [s for s in dst.read_text().splitlines() if s.startswith("f ")]
    a = solver.read(src)
    assert len(f_lines) == 2 * a.n_faces and all(len(s.split()) == 4 for s in f_lines)
    b = solver.read(dst)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert np.max(np.abs(a.vertices - b.vertices)) <= 1e-12


def test_convert_refuses_to_overwrite_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.obj")
    before = src.read_bytes()
    code, _, err = run(["convert", str(src), str(src)], capsys)
    assert code == 2 and err.startswith("error: ") and "overwrite" in err
    assert src.read_bytes() == before


BAD = {
    "empty.cmesh.json": "",
    "notjson.cmesh.json": "{{{",
    "wrongformat.cmesh.json": '{"format": "ply", "version": 1}',
    "missing.obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3 9\n",
    "mixed.obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nf 1 2 3 4\nf 2 5 3\n",
    "nan.obj": "v 0 0 nan\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
    "nonmanifold.obj": (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nv 1 0 1\nv 1 1 1\n"
        "f 1 2 3 4\nf 2 5 6 3\nf 2 7 8 3\n"
    ),
    "nointerior.obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_one_line_error(tmp_path: Path, name: str) -> None:
    p = tmp_path / name
    p.write_text(BAD[name])
    r = subprocess.run(
        [sys.executable, "-m", "fabkit", "check", str(p)], capture_output=True, text=True
    )
    assert r.returncode == 2
    assert r.stderr.startswith("error: ")
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert str(p) in r.stderr


def test_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run(["check", str(tmp_path / "nope.cmesh.json")], capsys)
    assert code == 2 and "no such file" in err


def test_demo_writes_everything(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    code, stdout, _ = run(["demo", "--out", str(out), "--only", "mesh"], capsys)
    assert code == 0
    for f in ("demo.cmesh.json", "demo.obj", "demo.ply", "demo-binary.ply", "check.json"):
        assert (out / f).stat().st_size > 0
    assert (out / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    d = json.loads((out / "check.json").read_text())
    assert d["is_cmesh"] and d["collapse"] == "circle"
    assert "[mesh]" in stdout
    # the files read back to the same mesh
    m = solver.read(out / "demo.ply")
    assert np.max(np.abs(m.vertices - solver.demo_mesh().vertices)) <= 1e-12


def test_triangulate_is_refused_for_other_formats(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = solver.write(solver.knet(4, 4), tmp_path / "d.cmesh.json")
    code, _, err = run(["convert", str(src), str(tmp_path / "t.ply"), "--triangulate"], capsys)
    assert code == 2 and "OBJ output only" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t.ply").exists()
