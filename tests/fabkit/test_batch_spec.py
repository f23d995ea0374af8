"""Batch files: the grid of tasks, and every malformed file refused with its line and key."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fabkit.batch import BatchFileError, load
from fabkit.cli import main

SWEEP = """\
name: tiny
seed: 7
mesh:
  generator: knet
  rows: 8
  cols: 6
  step: 0.1
vary:
  grid:
    mesh.step: [0.08, 0.1, 0.12]
    offset.distance: [-40, -80]
stages:
  - offset: {distance: -80}
  - check: {tol: 1e-6}
"""


def write(tmp_path: Path, text: str, name: str = "batch.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def refused(tmp_path: Path, text: str) -> BatchFileError:
    with pytest.raises(BatchFileError) as e:
        load(write(tmp_path, text))
    return e.value


def test_a_grid_is_every_combination_with_seeds_and_parameters(tmp_path: Path) -> None:
    plan = load(write(tmp_path, SWEEP))
    assert plan.name == "tiny" and plan.kind == "sweep"
    assert plan.params == ("mesh.step", "offset.distance")
    assert len(plan.tasks) == 3 * 2
    combos = {(t.params["mesh.step"], t.params["offset.distance"]) for t in plan.tasks}
    assert combos == {(s, d) for s in (0.08, 0.1, 0.12) for d in (-40.0, -80.0)}
    assert [t.seed for t in plan.tasks] == [7 + i for i in range(6)]
    assert [t.id for t in plan.tasks] == [f"{i:03d}" for i in range(6)]
    # the varied values reach the generator and the stage (the last key varies fastest);
    # ints become floats for float options
    t = plan.tasks[0]
    assert t.mesh == {"generator": "knet", "options": {"rows": 8, "cols": 6, "step": 0.08}}
    offset = next(s for s in t.stages if s.label == "offset")
    assert offset.options == {"distance": -40.0} and isinstance(offset.options["distance"], float)
    # `1e-6` (no dot) is a number, not the string YAML 1.1 would make of it
    check = next(s for s in t.stages if s.label == "check")
    assert check.options["tol"] == 1e-6
    assert len({x.hash for x in plan.tasks}) == 6


def test_a_list_and_a_json_file(tmp_path: Path) -> None:
    doc = {
        "mesh": {"generator": "knet", "rows": 6, "cols": 5},
        "vary": {"list": [{"mesh.angle": 70}, {"mesh.angle": 90, "mesh.turning_u": 2}]},
        "stages": ["check"],
    }
    plan = load(write(tmp_path, json.dumps(doc, indent=2), "b.json"))
    assert [t.mesh["options"].get("angle") for t in plan.tasks] == [70.0, 90.0]
    assert plan.tasks[1].mesh["options"]["turning_u"] == 2.0
    assert plan.name == "b"
    # JSON errors name the line too (JSON is read as YAML)
    doc["stages"] = ["check", "nosuchstage"]
    text = json.dumps(doc, indent=2)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "nosuchstage" in s)
    e = refused(tmp_path, text)
    assert e.line == line and "unknown stage 'nosuchstage'" in str(e)


@pytest.mark.parametrize(
    ("text", "line", "key", "words"),
    [
        (SWEEP.replace("seed: 7", "sede: 7"), 2, "sede", "unknown key"),
        (SWEEP.replace("  step: 0.1", "  radius: 5.0"), 7, "mesh.radius", "has no parameter"),
        (SWEEP.replace("mesh.step:", "mesh.spine:"), 10, "vary.grid.mesh.spine", "no parameter"),
        (SWEEP.replace("rows: 8", "rows: eight"), 5, "mesh.rows", "expected an integer"),
        (SWEEP.replace("tol: 1e-6", "tol: 1e-6, tool: 2"), 14, "stages[1].check.tool", "no option"),
        (SWEEP.replace("  - check", "  - chek"), 14, "stages[1]", "unknown stage 'chek'"),
        (SWEEP.replace("offset.distance", "ofset.distance"), 11, "vary.grid.ofset.distance",
         "no stage 'ofset'"),
        (SWEEP.replace("generator: knet", "generator: kent"), 4, "mesh.generator",
         "unknown generator"),
        (SWEEP.replace("  cols: 6", "  cols: 6\n  rows: 9"), 7, "mesh.rows", "duplicate key"),
        (SWEEP.replace("[-40, -80]", "-40"), 11, "vary.grid.offset.distance", "non-empty list"),
        (SWEEP.replace("  - offset: {distance: -80}\n", "  - offset\n"), 13, "stages[0]",
         "needs the option 'distance'"),
        (SWEEP + "keep: [mesh, stripz]\n", 15, "keep[1]", "no output 'stripz'"),
    ],
)  # fmt: skip
def test_malformed_files_name_the_line_and_the_key(
    tmp_path: Path, text: str, line: int, key: str, words: str
) -> None:
    e = refused(tmp_path, text)
    assert (e.line, e.key) == (line, key), str(e)
    assert words in str(e)
    assert str(e).startswith(f"{tmp_path / 'batch.yaml'}:{line}: `{key}`:")


def test_yaml_syntax_and_structure_errors(tmp_path: Path) -> None:
    e = refused(tmp_path, "mesh:\n  generator: knet\n  rows: [8, 6\nstages: [check]\n")
    assert "not valid YAML" in str(e) and e.line is not None and e.line >= 3
    assert "a batch needs `mesh` (a sweep)" in str(refused(tmp_path, "stages: [check]\n"))
    e = refused(tmp_path, SWEEP + "scans: [{design: {generator: demo}}]\n")
    assert e.key == "scans" and "either `mesh`" in str(e)
    assert "empty" in str(refused(tmp_path, "# nothing\n"))
    e = refused(tmp_path, "mesh: {file: nothere.obj}\nstages: [check]\n")
    assert e.key == "mesh.file" and "not found" in str(e)
    e = refused(
        tmp_path, "scans:\n  - design: {generator: demo}\n    scan: '*.ply'\nstages: [check]\n"
    )
    assert e.key == "scans[0].scan" and "matches no file" in str(e)
    with pytest.raises(BatchFileError, match="no such batch file"):
        load(tmp_path / "missing.yaml")


def test_a_generator_option_it_does_not_use_fails_the_task(tmp_path: Path) -> None:
    # `demo` is named by no argument group of `fabkit generate`; the run notices instead
    from fabkit.batch.registry import build_design

    with pytest.raises(BatchFileError.__mro__[1], match="no parameter 'rows'"):
        build_design("demo", {"rows": 8})
    mesh = build_design("knet", {"rows": 8, "cols": 6, "step": 0.1, "length": 20.0})
    assert mesh.n_vertices == 48
    # a K-net's edge length is exactly `length` (Moutard recurrence)
    import solver

    assert math.isclose(solver.check(mesh).edge_length.mean, 20.0, rel_tol=1e-12)


def test_cli_refuses_a_malformed_file_with_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = write(tmp_path, SWEEP.replace("  step: 0.1", "  radius: 5.0"))
    out = tmp_path / "out"
    code = main(["batch", "run", str(bad), "--out", str(out), "--scheduler", "serial"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == [
        f"error: {bad}:7: `mesh.radius`: generator 'knet' has no parameter 'radius'; its "
        "parameters: angle, cols, length, rows, step, turning_u, turning_v"
    ]
    assert not out.exists()


def test_columns_carry_their_units(tmp_path: Path) -> None:
    """summary.png's axes: parameters from the generator's or stage's options, figures by name."""
    from fabkit.batch.table import axis_label, column_unit

    plan = load(
        write(tmp_path, SWEEP.replace("mesh.step", "mesh.length").replace("  step: 0.1\n", ""))
    )
    assert column_unit(plan, "mesh.length") == "mm"  # `fabkit generate --length` (mm)
    assert column_unit(plan, "offset.distance") == "mm"
    assert axis_label(plan, "offset.distance") == "offset.distance (mm)"
    assert column_unit(plan, "strips.sheet_usage_percent") == "%"
    assert column_unit(plan, "check.radius_mm") == "mm"
    assert axis_label(plan, "check.radius_mm") == "check.radius (mm)"
    assert column_unit(plan, "time_s") == "s"
    assert column_unit(plan, "check.is_cmesh") is None and axis_label(plan, "task") == "task"
    step = load(write(tmp_path, SWEEP, "b.yaml"))
    assert axis_label(step, "mesh.step") == "mesh.step (rad)"
