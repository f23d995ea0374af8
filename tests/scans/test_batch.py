"""The scan stages of ``fabkit batch`` (entry point ``fabkit.batch_stages``): campaigns of
simulated and given scans, measured against the simulation's truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import solver
from scans.simulate import simulate, write_ply_points, write_scan

fabkit_batch = pytest.importorskip("fabkit.batch")

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "batch" / "campaign.yaml"

DESIGN = "{generator: knet, rows: %d, cols: %d, step: 0.1, angle: 80, turning_u: 3, turning_v: -3}"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "campaign.yaml"
    p.write_text(text, encoding="utf-8")
    return p


def test_the_entry_point_adds_simulate_and_analyze() -> None:
    reg = fabkit_batch.registry()
    assert reg["simulate"].provider == "scan" and reg["analyze"].provider == "scan"
    opts = reg["simulate"].options
    assert opts is not None and opts["points"].default == 200_000
    assert set(reg) >= {"offset", "solve", "check", "strips", "panels"}


def test_the_example_campaign_measures_the_simulated_truth(tmp_path: Path) -> None:
    res = fabkit_batch.run(EXAMPLE, tmp_path / "out", scheduler="serial")
    assert [r["design"] for r in res.rows] == ["knet-80", "knet-70"] and res.ok, res.failed
    for r in res.rows:
        # the truth of the simulation is the as-built model's own check (0.009 l, 0.006 l)
        assert r["simulate.edge_std_rel"] == pytest.approx(0.009, rel=1e-3)
        assert r["simulate.sphericity_std_rel"] == pytest.approx(0.006, rel=1e-3)
        assert r["analyze.edge_std_rel"] == pytest.approx(r["simulate.edge_std_rel"], rel=0.25)
        assert r["analyze.sphericity_std_rel"] == pytest.approx(
            r["simulate.sphericity_std_rel"], rel=0.3
        )
        assert r["analyze.nodes_found"] >= 0.8 * r["analyze.nodes_total"]
    assert [r["analyze.nodes_total"] for r in res.rows] == [8 * 7, 8 * 6]
    task = tmp_path / "out" / "tasks" / "000"
    assert {p.name for p in (task / "simulate").iterdir()} == {"scan.ply", "truth.json"}
    report = json.loads((task / "analyze" / "report.json").read_text())
    assert report["edge_length"]["std_rel"] == res.rows[0]["analyze.edge_std_rel"]
    # task i simulates with the batch seed + i
    assert json.loads((task / "simulate" / "truth.json").read_text())["seed"] == 1


def test_a_scan_that_does_not_match_is_a_failed_row(tmp_path: Path) -> None:
    # a scan of another object (a sphere, no strip walls): the task fails with the reason
    import numpy as np

    design = solver.offset(solver.knet(7, 6, step=0.1, angle=80, turning_u=3, turning_v=-3), -80.0)
    solver.write(design, tmp_path / "design.cmesh.json")
    P = np.random.default_rng(5).normal(size=(20_000, 3))
    write_ply_points(tmp_path / "ball.ply", 120 * P / np.linalg.norm(P, axis=1, keepdims=True))
    batch = write(
        tmp_path,
        """\
seed: 3
scans:
  - {name: ball, design: design.cmesh.json, scan: ball.ply}
stages: [analyze]
""",
    )
    plan = fabkit_batch.load(batch)
    assert [t.seed for t in plan.tasks] == [3]
    res = fabkit_batch.run(plan, tmp_path / "out", scheduler="serial")
    (row,) = res.rows
    assert row["status"] == "failed" and row["failed_stage"] == "analyze"
    assert "does not match" in row["error"]
    assert json.loads((tmp_path / "out" / "batch.json").read_text())["failed"] == 1
    no_scan = write(tmp_path, f"scans:\n  - {{design: {DESIGN % (6, 5)}}}\nstages: [analyze]\n")
    (row,) = fabkit_batch.run(no_scan, tmp_path / "out2", scheduler="serial").rows
    assert "`analyze` needs a scan" in row["error"]


def test_a_campaign_of_given_scans_by_glob(tmp_path: Path) -> None:
    design = solver.offset(solver.knet(7, 6, step=0.1, angle=80, turning_u=3, turning_v=-3), -80.0)
    solver.write(design, tmp_path / "design.cmesh.json")
    scans_dir = tmp_path / "scans"
    scans_dir.mkdir()
    sim = simulate(design, seed=5, points=20000, units="mm")
    write_scan(sim, scans_dir / "a.ply", scans_dir / "a-truth.json")
    (scans_dir / "b.ply").write_bytes(b"not a point cloud")
    batch = write(
        tmp_path,
        """\
scans:
  - {design: design.cmesh.json, scan: "scans/*.ply"}
stages: [analyze]
keep: []
""",
    )
    res = fabkit_batch.run(batch, tmp_path / "out", scheduler="serial")
    a, b = res.rows
    assert a["scan"] == str(scans_dir / "a.ply") and a["design"] == "design.cmesh.json"
    assert a["status"] == "ok"
    assert a["analyze.edge_std_rel"] == pytest.approx(
        sim.truth["metrics"]["edge_length"]["std_rel"], rel=0.25
    )
    assert b["status"] == "failed" and "b.ply" in b["error"]
    # keep: [] leaves only the rows (task.json) in the task folders
    assert sorted(p.name for p in (tmp_path / "out" / "tasks" / "000").iterdir()) == [
        ".attempts", "task.json"
    ]  # fmt: skip
    # the scans are inputs: never overwritten, and the same files on a re-run are skipped
    again = fabkit_batch.run(batch, tmp_path / "out", scheduler="serial")
    assert again.skipped == 1 and again.rows[0] == a


@pytest.mark.slow  # two scan analyses on a LocalCluster: about 30 s on a loaded 2-core machine
def test_the_example_campaign_on_two_workers(tmp_path: Path) -> None:
    res = fabkit_batch.run(EXAMPLE, tmp_path / "out", scheduler="local", workers=2)
    assert [r["design"] for r in res.rows] == ["knet-80", "knet-70"] and res.ok, res.failed
    for r in res.rows:
        assert r["analyze.edge_std_rel"] == pytest.approx(r["simulate.edge_std_rel"], rel=0.2)
        assert r["analyze.sphericity_std_rel"] == pytest.approx(
            r["simulate.sphericity_std_rel"], rel=0.3
        )
        assert r["analyze.fitness"] > 0.9
