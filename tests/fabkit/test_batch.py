"""Batch runs, serial and on a 2-worker LocalCluster: rows against closed forms, a failing
task, a killed worker (re-run once, then failed), a resumed batch, an unreachable scheduler."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from fabkit.batch import BatchError, load, run, status
from fabkit.cli import main

LENGTH = 20.0

# three offset K-nets (one with an impossible step: that task fails), offset and checked,
# the first also cut into strips
SWEEP = f"""\
name: small
mesh:
  generator: knet
  rows: 7
  cols: 6
  length: {LENGTH}
vary:
  grid:
    mesh.step: [0.1, 2.0, 0.12]
stages:
  - offset: {{distance: -60.0}}
  - check
  - strips: {{width: 8.0}}
plot: {{x: mesh.step, color: check.radius_mm}}
"""


def write(tmp_path: Path, text: str, name: str = "batch.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def files_of(out: Path) -> dict[str, bytes]:
    """Every task output (not task.json, which records times and the worker)."""
    found = {}
    for p in sorted((out / "tasks").rglob("*")):
        if p.is_file() and p.name not in ("task.json", ".attempts"):
            found[p.relative_to(out).as_posix()] = p.read_bytes()
    return found


def design_columns(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in ("time_s", "worker", "attempts")}


def offset_knet(step: float, distance: float) -> tuple[float, float]:
    """Closed forms of an offset constant-step K-net with Lelieuvre scale s = l / sin(a):
    edge length sqrt(s^2 sin^2 a + 4 d^2 sin^2(a/2)), radius (s^2 cos^2(a/2) + d^2) / |d|."""
    s = LENGTH / math.sin(step)
    edge = math.sqrt(s**2 * math.sin(step) ** 2 + 4 * distance**2 * math.sin(step / 2) ** 2)
    return edge, (s**2 * math.cos(step / 2) ** 2 + distance**2) / abs(distance)


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    d = tmp_path_factory.mktemp("serial")
    res = run(write(d, SWEEP), d / "out", scheduler="serial")
    return d, res


def test_serial_rows_match_closed_forms_and_a_failure_is_a_row(serial_run: tuple) -> None:
    _, res = serial_run
    assert [r["task"] for r in res.rows] == ["000", "001", "002"]
    assert [r["status"] for r in res.rows] == ["ok", "failed", "ok"]
    bad = res.rows[1]
    assert bad["failed_stage"] == "mesh" and "`step` must be in (0, pi/2)" in bad["error"]
    assert bad["mesh.step"] == 2.0 and bad.get("check.radius_mm") is None
    for row in (res.rows[0], res.rows[2]):
        edge, radius = offset_knet(row["mesh.step"], -60.0)
        assert row["check.is_cmesh"] is True and row["check.collapse"] == "circle"
        assert row["check.edge_length_mm"] == pytest.approx(edge, rel=1e-12)
        assert row["check.radius_mm"] == pytest.approx(radius, rel=1e-9)
        assert row["strips.strips"] == 7 + 6  # one strip per mesh polyline of each family
        assert row["strips.sheet_count"] >= 1 and row["attempts"] == 1
    assert res.engine == "serial" and res.skipped == 0 and not res.ok


def test_results_table_csv_picture_and_batch_json(serial_run: tuple) -> None:
    import pyarrow.parquet as pq

    d, res = serial_run
    out = d / "out"
    table = pq.read_table(out / "results.parquet")
    assert table.to_pylist() == [dict.fromkeys(table.column_names) | r for r in res.rows]
    cols = table.column_names
    assert cols[:3] == ["task", "label", "mesh.step"]
    assert cols[3:9] == ["status", "error", "failed_stage", "attempts", "time_s", "worker"]
    assert cols.index("check.radius_mm") < cols.index("strips.sheet_count")
    assert str(table.schema.field("check.is_cmesh").type) == "bool"
    assert str(table.schema.field("strips.sheet_count").type) == "int64"
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 4 and csv[0].startswith('"task","label","mesh.step","status"')
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "batch.json").read_text())
    assert (meta["status"], meta["tasks"], meta["ok"], meta["failed"]) == ("finished", 3, 2, 1)
    assert meta["engine"] == "serial" and meta["workers"] == 1
    assert meta["failures"][0]["task"] == "001"
    # each task in its own folder; the failed one holds only its task.json
    assert sorted(p.name for p in (out / "tasks" / "000").iterdir()) == [
        ".attempts", "check.json", "mesh.cmesh.json", "strips", "task.json"
    ]  # fmt: skip
    assert sorted(p.name for p in (out / "tasks" / "001").iterdir()) == [".attempts", "task.json"]
    st = status(out)
    assert (st.tasks, st.ok, len(st.failed), st.missing, st.state) == (3, 2, 1, [], "finished")


def test_a_resumed_batch_skips_complete_tasks_and_leaves_their_bytes(tmp_path: Path) -> None:
    batch = write(tmp_path, SWEEP.replace("  - strips: {width: 8.0}\n", ""))
    out = tmp_path / "out"
    first = run(batch, out, scheduler="serial")
    before = files_of(out)
    stamps = {p: (out / p).stat().st_mtime_ns for p in before}
    time.sleep(0.01)
    (out / "tasks" / "002" / "check.json").unlink()  # an incomplete task: redone
    second = run(batch, out, scheduler="serial")
    assert second.skipped == 1  # task 000; 001 failed before and 002 lost a file
    assert [r["status"] for r in second.rows] == ["ok", "failed", "ok"]
    assert second.rows[0] == first.rows[0]  # the very row, time included
    assert files_of(out) == before
    for p in ("tasks/000/check.json", "tasks/000/mesh.cmesh.json"):
        assert (out / p).stat().st_mtime_ns == stamps[p]
    assert (out / "tasks/002/check.json").stat().st_mtime_ns != stamps["tasks/002/check.json"]
    # a changed stage option changes what the tasks compute: nothing is skipped
    third = run(write(tmp_path, SWEEP.replace("-60.0", "-61.0").replace("  - strips: {width: "
                                                                        "8.0}\n", "")), out,
                scheduler="serial")  # fmt: skip
    assert third.skipped == 0
    assert third.rows[0]["check.radius_mm"] == pytest.approx(offset_knet(0.1, -61.0)[1])


def test_local_cluster_gives_the_serial_rows_and_bytes(serial_run: tuple, tmp_path: Path) -> None:
    d, serial = serial_run
    res = run(load(d / "batch.yaml"), tmp_path / "out", scheduler="local", workers=2)
    assert res.engine == "local" and res.workers == 2 and res.cluster_start_s > 0
    assert [design_columns(r) for r in res.rows] == [design_columns(r) for r in serial.rows]
    assert files_of(tmp_path / "out") == files_of(d / "out")
    assert json.loads((tmp_path / "out" / "batch.json").read_text())["allowed_failures"] == 1


def stage_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, source: str) -> None:
    """A stage module ``name`` importable here and in the workers (they get our sys.path)."""
    mods = tmp_path / "mods"
    mods.mkdir(exist_ok=True)
    (mods / f"{name}.py").write_text(source, encoding="utf-8")
    monkeypatch.syspath_prepend(str(mods))


KILLER = '''
import os
from pathlib import Path


def stage(ctx, *, mode: str = "none", marker: str = ""):
    """Kill the worker process: always, or on the first attempt only."""
    if mode == "always" or (mode == "once" and not Path(marker).exists()):
        Path(marker).touch()
        os._exit(3)
    return {"survived": True}
'''


def test_a_killed_worker_is_retried_once_then_the_task_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    stage_module(tmp_path, monkeypatch, "batch_killer", KILLER)
    marker = tmp_path / "died-once"
    batch = write(tmp_path, f"""\
mesh: {{generator: knet, rows: 5, cols: 4}}
vary:
  list:
    - {{die.mode: none}}
    - {{die.mode: once}}
    - {{die.mode: always, die.marker: "{tmp_path / 'always'}"}}
stages:
  - check
  - batch_killer:stage: {{marker: "{marker}"}}
    as: die
""")  # fmt: skip
    res = run(batch, tmp_path / "out", scheduler="local", workers=2)
    none, once, always = res.rows
    # Dask computes a finished task again when its result dies with a worker: run_task then
    # reads its task.json back instead of running it a second time, so attempts stay exact
    assert (none["status"], none["attempts"], none["die.survived"]) == ("ok", 1, True)
    assert (once["status"], once["attempts"], once["die.survived"]) == ("ok", 2, True)
    assert always["status"] == "failed" and always["attempts"] == 2
    assert "worker died" in always["error"] and "KilledWorker" in always["error"]
    doc = json.loads((tmp_path / "out" / "tasks" / "002" / "task.json").read_text())
    assert doc["row"]["status"] == "failed"
    assert not [p for p in (tmp_path / "out" / "tasks" / "002").iterdir() if p.is_dir()]


COUNTER = '''
from pathlib import Path


def stage(ctx, *, log: str = ""):
    """Append a line to ``log`` each time it runs."""
    with open(log, "a", encoding="utf-8") as f:
        f.write("ran\\n")
    return {"runs": len(Path(log).read_text(encoding="utf-8").splitlines())}
'''


def test_a_task_complete_in_this_run_is_read_back_not_run_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fabkit.batch.task import run_task

    stage_module(tmp_path, monkeypatch, "batch_counter", COUNTER)
    ran = tmp_path / "ran.txt"
    plan = load(write(tmp_path, f"""\
mesh: {{generator: knet, rows: 5, cols: 4}}
stages:
  - batch_counter:stage: {{log: "{ran}"}}
    as: count
"""))  # fmt: skip
    (spec,) = plan.tasks
    out = str(tmp_path / "out")
    first = run_task(spec, out, "run-a")
    again = run_task(spec, out, "run-a")  # what Dask does when the result was lost
    assert (first["status"], first["attempts"], first["count.runs"]) == ("ok", 1, 1)
    assert again == first and ran.read_text().splitlines() == ["ran"]
    other = run_task(spec, out, "run-b")  # another run (asked to redo the task) runs it
    assert (other["attempts"], other["count.runs"]) == (1, 2)


def test_an_unreachable_scheduler_is_a_clear_error_and_nothing_starts(tmp_path: Path) -> None:
    batch = write(tmp_path, SWEEP)
    t = time.perf_counter()
    with pytest.raises(
        BatchError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:9"
    ):
        run(batch, tmp_path / "out", scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)
    assert time.perf_counter() - t < 20
    assert not (tmp_path / "out").exists()
    with pytest.raises(BatchError, match="local, serial or a scheduler address"):
        run(batch, tmp_path / "out", scheduler="cluster")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BatchError, match="not a directory"):
        run(batch, tmp_path / "file", scheduler="serial")


def test_cli_run_and_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    batch = write(tmp_path, SWEEP.replace("  - strips: {width: 8.0}\n", ""))
    out = tmp_path / "out"
    code = main(["batch", "run", str(batch), "--out", str(out), "--scheduler", "serial", "-q"])
    stdout = capsys.readouterr().out
    assert code == 1  # one task failed
    assert "3 tasks: 2 ok, 1 failed, 0 skipped" in stdout and "failed 001 (mesh)" in stdout
    assert main(["batch", "status", str(out), "--json"]) == 1
    st = json.loads(capsys.readouterr().out)
    assert (st["tasks"], st["ok"], st["failed"][0]["task"]) == (3, 2, "001")
    assert main(["batch", "status", str(tmp_path)]) == 2
    assert "no batch here" in capsys.readouterr().err


def test_python_api_with_an_existing_client(tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    batch = write(tmp_path, SWEEP.replace("[0.1, 2.0, 0.12]", "[0.1]"))
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        with Client(cluster, set_as_default=False) as client:
            res = run(batch, tmp_path / "out", client=client)
            assert res.engine == "client" and res.ok
            assert client.status == "running"  # a given client is left open
    assert res.rows[0]["check.radius_mm"] == pytest.approx(offset_knet(0.1, -60.0)[1])


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX paths in the example")
def test_the_example_sweep_runs_on_two_workers(tmp_path: Path) -> None:
    example = Path(__file__).resolve().parents[2] / "examples" / "batch" / "sweep.yaml"
    res = run(example, tmp_path / "out", scheduler="local", workers=2)
    assert len(res.rows) >= 8 and res.ok, res.failed
    assert {(r["mesh.step"], r["offset.distance"]) for r in res.rows} == {
        (s, d) for s in (0.06, 0.08, 0.1, 0.12) for d in (-40.0, -80.0)
    }
    for r in res.rows:
        assert r["solve.success"] and r["check.is_cmesh"] and r["check.collapse"] == "circle"
        assert r["check.edge_max_dev_rel"] < 1e-6 and r["strips.sheet_count"] >= 1
        assert (tmp_path / "out" / "tasks" / r["task"] / "strips" / "assembly.json").is_file()
    assert os.path.getsize(tmp_path / "out" / "summary.png") > 1000


def test_design_and_deploy_stages(tmp_path: Path) -> None:
    # a sweep may start from a design surface instead of `mesh` (§5); the deployment of an
    # offset K-net is an exact family (Def. 2.2): every frame a C-mesh to rounding
    spec = {
        "name": "dd",
        "stages": [{"design": {"surface": "hypar", "strips": 8}}, "check"],
    }
    res = run(spec, tmp_path / "design", scheduler="serial")
    (row,) = res.rows
    assert row["status"] == "ok", row["error"]
    assert row["design.is_cmesh"] and row["check.is_cmesh"]
    assert row["check.edge_length_mm"] == pytest.approx(row["design.edge_length"], rel=1e-6)
    spec = {
        "mesh": {"generator": "knet", "rows": 8, "cols": 6, "angle": 80.0},
        "stages": [{"offset": {"distance": -60.0}}, {"deploy": {"frames": 5}}],
    }
    (row,) = run(spec, tmp_path / "deploy", scheduler="serial").rows
    assert (row["status"], row["deploy.method_used"]) == ("ok", "exact")
    assert row["deploy.max_violation"] < 1e-9
    assert (tmp_path / "deploy" / "tasks" / "000" / "deploy" / "collapsed.cmesh.json").is_file()
    with pytest.raises(BatchError, match="a first stage that makes the design"):
        load({"stages": ["check"]})


def test_the_demo_stage(tmp_path: Path) -> None:
    import solver
    from fabkit.cli.stages.batch import stage

    lines = stage(tmp_path, solver.demo_mesh())
    assert lines[0].startswith("4 designs (4 ok) on a LocalCluster of 2 workers")
    worst = float(lines[1].split("max rel. error ")[1].split(";")[0])
    assert worst < 1e-12  # the offset K-net's radius in closed form (Thm 3.1)
    assert (tmp_path / "batch" / "results.parquet").is_file()


def _worker_state() -> tuple[Any, Any, bool]:
    import dask

    return (
        dask.config.get("distributed.worker.profile.enabled"),
        dask.config.get("distributed.admin.tick.interval"),
        "ezdxf" in sys.modules and "fabkit.strip_export" in sys.modules,
    )


def test_the_local_cluster_workers_are_warm_and_without_the_dashboard_background(
    tmp_path: Path,
) -> None:
    from fabkit.batch.engine import _local_client, stage_modules, warm

    plan = load(write(tmp_path, SWEEP))
    modules = stage_modules(plan)
    # the stage functions' module first, then what the strips stage imports when it runs
    assert modules[0] == "fabkit.batch.stages"
    assert {"fabkit.strip_export", "matplotlib.pyplot", "ezdxf", "shapely"} <= set(modules)
    assert warm(("no_such_module_for_fabkit",)) >= 0.0  # a missing module is left to the task
    with _local_client(2, modules) as (client, start):
        assert start > 0
        states = list(client.run(_worker_state).values())
    # no statistical profiler, a slow event-loop tick, the strips' libraries imported
    assert states == [(False, "1s", True)] * 2
