"""The command line when things go wrong: signals, closed pipes, full disks, extreme
input, strict JSON, the exit codes, and errors that name the user's files."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import solver
from fabkit import cli
from fabkit.cli import main
from solver import CMesh
from solver.command import check_out_dir, check_out_file
from solver.io import OutputError
from solver.io import output as output_mod

#: imported by every Python started with PYTHONPATH=<its folder>: makes the chosen
#: writer stop half-way, report that it did (a file), and wait to be signalled
HOOK = """
import os, time
_where = os.environ.get("FABKIT_TEST_PAUSE")
if _where:
    def _pause(fh):
        fh.write("half of an output" if "b" not in getattr(fh, "mode", "") else b"half")
        fh.flush()
        open(os.environ["FABKIT_TEST_READY"], "w").close()
        time.sleep(120)

    if _where == "obj":
        import solver.io
        solver.io.write_obj = lambda mesh, fh, *rest: _pause(fh)
    elif _where == "folder":
        from solver.io import output

        def _write_json(self, name, doc, indent=2):
            with output.atomic_write(self.path(name)) as fh:
                _pause(fh)

        output.OutputFolder.write_json = _write_json
"""


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _strict_loads(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _hidden(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob(".*"))


@pytest.fixture
def hook_env(tmp_path: Path) -> dict[str, str]:
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(hook), env.get("PYTHONPATH", "")])
    env["FABKIT_TEST_READY"] = str(tmp_path / "ready")
    return env


def _paused(cmd: list[str], env: dict[str, str], where: str) -> subprocess.Popen[str]:
    env = {**env, "FABKIT_TEST_PAUSE": where}
    p = subprocess.Popen(
        [sys.executable, "-m", "fabkit", *cmd], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ready = Path(env["FABKIT_TEST_READY"])
    t0 = time.monotonic()
    while not ready.exists():
        if p.poll() is not None or time.monotonic() - t0 > 120:
            p.kill()
            raise AssertionError(f"the writer never paused: {p.communicate()}")
        time.sleep(0.02)
    return p


# ------------------------------------------------------------------ signals
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_while_writing_one_file(
    tmp_path: Path, hook_env: dict[str, str], sig: int, code: int
) -> None:
    src = solver.write(solver.knet(4, 4), tmp_path / "in.cmesh.json")
    out = tmp_path / "out.obj"
    out.write_text("the previous output\n")
    p = _paused(["convert", str(src), str(out)], hook_env, "obj")
    assert any(n.startswith(".out.obj.") for n in os.listdir(tmp_path))  # the temp file
    os.kill(p.pid, sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert err.strip().splitlines()[-1] in ("error: terminated", "error: interrupted")
    assert "Traceback" not in err
    assert out.read_text() == "the previous output\n"
    assert [n for n in os.listdir(tmp_path) if n.startswith(".")] == []


def test_sigterm_during_a_second_folder_export_keeps_the_first(
    tmp_path: Path, hook_env: dict[str, str]
) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")
    out = tmp_path / "strips"
    r = subprocess.run(
        [sys.executable, "-m", "fabkit", "-q", "export", "strips", str(src), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    first = _tree(out)
    assert "assembly.json" in first
    p = _paused(["-q", "export", "strips", str(src), "--out", str(out)], hook_env, "folder")
    assert any(n.startswith(".fabkit-") for n in os.listdir(out))  # staging, half written
    os.kill(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert _tree(out) == first  # no file of the second run, none lost
    assert _hidden(out) == []


# ------------------------------------------------------------------ pipes and warnings
def test_closed_stdout_exits_quietly(tmp_path: Path) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")
    p = subprocess.Popen(
        [sys.executable, "-m", "fabkit", "check", str(src), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # the reader is gone before the first byte (as `| head -c 0`)
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141
    assert err == ""


def test_closed_stdout_in_a_shell_pipeline(tmp_path: Path) -> None:
    src = solver.write(solver.demo_mesh(), tmp_path / "d.cmesh.json")
    cmd = f"'{sys.executable}' -m fabkit check '{src}' --json | head -c 10"
    r = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, check=False)
    assert r.stdout == '{\n  "kind"'
    assert r.stderr == ""


def _zero_edge_mesh(path: Path) -> Path:
    m = solver.knet(6, 6)
    V = m.vertices.copy()
    V[1] = V[0]  # a zero-length edge: its angles are undefined
    return solver.write(CMesh(V, m.faces, m.normals), path)


def test_no_warnings_on_stderr(tmp_path: Path) -> None:
    p = _zero_edge_mesh(tmp_path / "z.cmesh.json")
    for flags in ([], ["-q"]):
        r = subprocess.run(
            [sys.executable, "-m", "fabkit", *flags, "check", str(p), "--json"],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert r.returncode == 1
        assert "Warning" not in r.stderr and r.stderr == "", r.stderr


def test_warnings_are_logged_with_verbose(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import warnings

    import solver.metrics

    real_check = solver.metrics.check

    def warning_check(*args: Any, **kwargs: Any) -> Any:
        warnings.warn("a numpy-style warning from inside the library", RuntimeWarning, stacklevel=1)
        return real_check(*args, **kwargs)

    # the CLI reaches check through the package: warn from there
    monkeypatch.setattr(solver, "check", warning_check)
    p = _zero_edge_mesh(tmp_path / "z.cmesh.json")
    code, _, err = run(["-v", "check", str(p)], capsys)
    assert code == 1 and "RuntimeWarning" in err
    code, _, err = run(["check", str(p)], capsys)
    assert code == 1 and "RuntimeWarning" not in err


# ------------------------------------------------------------------ strict JSON
def test_check_json_is_strict_with_undefined_measures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = _zero_edge_mesh(tmp_path / "z.cmesh.json")
    code, out, _ = run(["check", str(p), "--json"], capsys)
    d = _strict_loads(out)
    assert code == 1 and d["is_cmesh"] is False
    assert d["edge_length"]["min"] == 0.0
    # the angle at a zero-length edge is undefined: its deviation is null, never Infinity
    assert d["angle"]["cos_max_dev"] is None and math.isfinite(d["angle"]["mean_deg"])


def test_solve_with_an_overflowing_weight_writes_strict_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = solver.write(solver.pipe(), tmp_path / "p.cmesh.json")
    out = tmp_path / "s.cmesh.json"
    code, stdout, err = run(
        ["solve", str(src), "-o", str(out), "--weight", "fair=1e308->0@5", "--max-iter", "5",
         "--json"], capsys,
    )  # fmt: skip
    d = _strict_loads(stdout)
    assert code in (0, 1), err
    assert d["cost"] is None or np.isfinite(d["cost"])
    assert d["costs"]["fair"] is None  # 1e308 times a positive energy overflows
    _strict_loads(out.read_text())  # the written mesh too (its metadata)
    assert solver.read(out).n_vertices == 288


# ------------------------------------------------------------------ extreme input
def test_huge_coordinates_one_line_error(tmp_path: Path) -> None:
    p = tmp_path / "huge.obj"
    p.write_text("v 1e300 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    for cmd in (["check", str(p)], ["convert", str(p), str(tmp_path / "o.ply")]):
        r = subprocess.run(
            [sys.executable, "-m", "fabkit", *cmd], capture_output=True, text=True, check=False
        )
        assert r.returncode == 2
        assert r.stderr.startswith(f"error: {p}: line 1: vertex has a coordinate")
        assert len(r.stderr.splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["huge.obj"]


def test_deep_json_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "deep.cmesh.json"
    p.write_text("[" * 6000 + "]" * 6000)
    code, _, err = run(["check", str(p)], capsys)
    assert code == 2 and err.startswith(f"error: {p}: nested too deeply")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["knet", "--rows", "100000", "--cols", "100000"], "too large: at most 4,000,000"),
        (["knet", "--length", "1e300"], "would reach beyond 1e+15"),
        (["offset", "--distance", "1e308"], "moves vertices beyond 1e+15"),
    ],
)
def test_generate_refuses_extreme_sizes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    k = solver.write(solver.knet(4, 4), tmp_path / "k.cmesh.json")
    out = tmp_path / "g.cmesh.json"
    extra = ["--input", str(k)] if args[0] == "offset" else []
    t0 = time.perf_counter()
    code, _, err = run(["generate", *args, *extra, "-o", str(out)], capsys)
    assert code == 2 and needle in err and len(err.splitlines()) == 1, err
    assert time.perf_counter() - t0 < 5  # refused before building anything
    assert not out.exists()


def test_constructions_refuse_at_the_api() -> None:
    with pytest.raises(solver.MeshError, match="too large"):
        solver.knet(100_000, 100_000)
    with pytest.raises(solver.MeshError, match="beyond 1e\\+15"):
        solver.offset(solver.knet(4, 4), 1e308)
    with pytest.raises(solver.MeshError, match="positive finite"):
        solver.pipe(4, 4, length=float("inf"))
    with pytest.raises(solver.MeshError, match="2,001 x 2,000|2001 x 2000"):
        solver.knet(2001, 2000)  # one row beyond the limit of 4e6 vertices
    assert solver.knet(20, 12, length=1e12 / 40).n_vertices == 240  # within both limits


# ------------------------------------------------------------------ outputs
def test_full_disk_names_the_users_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    src = solver.write(solver.knet(4, 4), tmp_path / "k.cmesh.json")
    out = tmp_path / "k.ply"

    def enospc(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(output_mod.os, "fsync", enospc)
    code, _, err = run(["convert", str(src), str(out)], capsys)
    assert code == 2
    assert err == f"error: {out}: No space left on device\n"
    assert sorted(os.listdir(tmp_path)) == ["k.cmesh.json"]


def test_solve_output_refused_before_solving(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    src = solver.write(solver.pipe(6, 5), tmp_path / "p.cmesh.json")

    def never(*a: object, **k: object) -> None:
        raise AssertionError("the solver ran before the output was checked")

    monkeypatch.setattr(solver, "solve", never)
    (tmp_path / "dir.obj").mkdir()
    cases = {
        str(tmp_path / "dir.obj"): "is a directory",
        str(tmp_path / "none" / "o.obj"): "does not exist",
        str(tmp_path / "o.stl"): "unknown mesh format",
        str(src): "refusing to overwrite the input file",
    }
    for target, needle in cases.items():
        code, _, err = run(["solve", str(src), "-o", target], capsys)
        assert code == 2 and err.startswith(f"error: {target}: ") and needle in err, err


def test_check_out_helpers(tmp_path: Path) -> None:
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(OutputError, match="exists and is not a directory"):
        check_out_dir(f)
    with pytest.raises(OutputError, match="is not a directory"):
        check_out_dir(f / "sub" / "deeper")
    with pytest.raises(OutputError, match="overwrite the input"):
        check_out_dir(f, inputs=[f])
    assert check_out_dir(tmp_path / "new" / "folder") == tmp_path / "new" / "folder"
    with pytest.raises(OutputError, match="is a directory"):
        check_out_file(tmp_path)
    with pytest.raises(OutputError, match="overwrite the input"):
        check_out_file(f, inputs=[f])
    assert check_out_file(tmp_path / "o.obj") == tmp_path / "o.obj"


# ------------------------------------------------------------------ exit codes
def test_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = solver.write(solver.knet(5, 5), tmp_path / "k.cmesh.json")
    assert run(["check", str(good)], capsys)[0] == 0
    m = solver.knet(5, 5)
    V = m.vertices.copy()
    V[12] += 0.5
    bad = solver.write(CMesh(V, m.faces, m.normals), tmp_path / "b.cmesh.json")
    assert run(["check", str(bad)], capsys)[0] == 1  # measured: not a C-mesh
    broken = tmp_path / "x.obj"
    broken.write_text("v 0 0\n")
    code, _, err = run(["check", str(broken)], capsys)
    assert code == 2 and err.startswith(f"error: {broken}: ")
    assert "Exit codes" in (main.__doc__ or "")


def test_a_broken_command_plugin_leaves_the_others(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    class Broken:
        name, value = "broken", "nowhere.cli:register"

        def load(self) -> None:
            raise ImportError("cannot import name 'x' from 'nowhere'")

    monkeypatch.setattr(cli, "entry_points", lambda group: [Broken()])
    good = solver.write(solver.knet(5, 5), tmp_path / "k.cmesh.json")
    code, _, err = run(["check", str(good)], capsys)
    assert code == 0
    assert "command 'broken'" in err and "unavailable" in err


@pytest.mark.parametrize(
    ("command", "module", "name"),
    [
        (["export", "strips"], "fabkit.strip_export", "export_strips"),
        (["export", "panels"], "fabkit.panels", "panel_geometry"),
    ],
)
def test_an_out_that_is_a_file_is_refused_before_any_work(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    command: list[str],
    module: str,
    name: str,
) -> None:
    import importlib

    from fabkit.cli import main

    def must_not_run(*args: object, **kwargs: object) -> None:
        raise AssertionError("the computation started before the output was checked")

    monkeypatch.setattr(importlib.import_module(module), name, must_not_run)
    mesh = solver.write(solver.demo_mesh(), tmp_path / "demo.cmesh.json")
    taken = tmp_path / "taken.txt"
    taken.write_text("keep me")
    assert main([*command, str(mesh), "--out", str(taken), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {taken}: exists and is not a directory")
    assert taken.read_text() == "keep me"


@pytest.mark.parametrize("case", ["folder", "missing-folder", "input", "surface-folder"])
def test_generate_checks_its_output_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, case: str
) -> None:
    from fabkit.cli import generate

    def never(*_: object) -> CMesh:
        raise AssertionError("the generator ran before the output was checked")

    monkeypatch.setattr(
        generate, "GENERATORS", {k: (h, never) for k, (h, _f) in generate.GENERATORS.items()}
    )
    import solver.inverse

    monkeypatch.setattr(solver.inverse, "builtin_surface", never)
    k = solver.write(solver.knet(4, 4), tmp_path / "k.cmesh.json")
    before = k.read_bytes()
    args = {
        "folder": ["knet", "-o", str(tmp_path)],
        "missing-folder": ["knet", "-o", str(tmp_path / "nope" / "g.cmesh.json")],
        "input": ["offset", "--input", str(k), "-o", str(k)],
        "surface-folder": ["surface", "canopy", "-o", str(tmp_path)],
    }[case]
    code, _, err = run(["generate", *args], capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert k.read_bytes() == before
