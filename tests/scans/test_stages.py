"""Each stage of the analysis alone: load, register, recover, measure, report (§6.2).

The stages after ``register`` are run from the *true* pose or the *true* nodes of
the simulator, so each is checked against the truth without the ones before it.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

import solver
from scans import stages
from scans.asbuilt import measure
from scans.errors import ScanError
from scans.load import load_points
from scans.model import grid_walls, strip_model, wall_triangles
from scans.nodes import NodeFit
from scans.register import Registration, rotation_angle_deg
from scans.report import OUTPUTS, dumps, report
from scans.simulate import as_built_model, simulate
from solver.geometry import edge_lengths
from solver.io import OutputError

L = 20.0  # edge length of the demo models, mm


def _small() -> solver.CMesh:
    return solver.demo_mesh(rows=12, cols=10)


def _true_pose(sim) -> Registration:
    """The registration a perfect search would return: the inverse of the simulated motion."""
    return Registration(np.linalg.inv(sim.transform), 1.0, 1.0, 0.0, 1.0, 0.0, 0.05 * L, L / 4)


def _all_found(mesh: solver.CMesh) -> NodeFit:
    n = mesh.n_vertices
    return NodeFit(
        mesh.vertices, np.asarray(mesh.normals), np.ones(n, dtype=bool), np.ones(n),
        np.full(n, 4), np.full(n, 100), np.zeros(n), np.ones(n), [""] * n,
    )  # fmt: skip


# ----------------------------------------------------------------------- load
def test_load_gives_the_scan_in_mm_beside_the_strip_model(small_quad_stages, small_quad_scan):
    path, sim = small_quad_scan
    loaded = small_quad_stages.loaded
    raw = load_points(path).points
    assert loaded.units.name == "m" and loaded.units.mode == "auto"
    assert loaded.units.size_ratio == pytest.approx(1.0, abs=0.1)
    np.testing.assert_array_equal(loaded.points, raw * 1000.0)
    # the kept points are loaded points; the outliers (1 %, uniform in the box) are dropped
    d, _ = cKDTree(loaded.points).query(loaded.kept)
    assert d.max() == 0.0 and 0.97 * len(raw) < len(loaded.kept) < len(raw)
    T = np.linalg.inv(sim.transform)
    walls, _, _ = grid_walls(sim.as_built, L / 50, delta=loaded.model.delta)
    dist, _ = cKDTree(walls).query(loaded.points @ T[:3, :3].T + T[:3, 3])
    far = dist > 0.2 * L
    kept = np.zeros(len(raw), dtype=bool)
    kept[cKDTree(loaded.points).query(loaded.kept)[1]] = True
    assert far.sum() > 0.5 * 0.01 * len(raw) and (far & kept).sum() < 0.1 * far.sum()
    design = _small()
    assert loaded.model.length == pytest.approx(edge_lengths(design.vertices, design.edges).mean())
    assert loaded.model.width == pytest.approx(0.5 * loaded.model.length)  # the default 0.5 l
    assert loaded.format == "ply" and loaded.colors is not None


def test_load_accepts_every_unit_of_solver_units_and_detects_mm_m_in():
    m = solver.demo_mesh(rows=6, cols=5)
    sim = simulate(m, seed=2, points=6000, units="ft", holes=0)
    loaded = stages.load(sim.points, m, units="feet")
    assert loaded.units.name == "ft" and loaded.units.to_mm == 304.8
    np.testing.assert_array_equal(loaded.points, sim.points * 304.8)
    assert loaded.units.size_ratio == pytest.approx(1.0, abs=0.1)
    # feet lie a factor 3.3 from metres: not told apart by size, so auto asks for --units
    with pytest.raises(ScanError, match="pass --units"):
        stages.load(sim.points, m)
    with pytest.raises(ScanError, match="furlong"):
        stages.load(sim.points, m, units="furlong")
    # a design in metres is measured in mm
    in_m = solver.CMesh(m.vertices / 1000.0, m.faces, m.normals, units="m")
    model = stages.load(sim.points, in_m, units="ft").model
    assert model.mesh.units == "mm" and model.length == pytest.approx(L, rel=1e-9)


def test_stage_options_are_checked():
    with pytest.raises(ScanError, match="surface"):
        stages.check_surface("inside")
    with pytest.raises(ScanError, match="min_fitness"):
        stages.check_fitness(0.0)


# ------------------------------------------------------------------- register
def test_register_undoes_the_simulated_motion(small_quad_stages, small_quad_scan):
    _, sim = small_quad_scan
    reg = small_quad_stages.registration
    M = reg.transform @ sim.transform  # design -> scan (mm) -> registered: about the identity
    assert rotation_angle_deg(M[:3, :3]) < 0.2
    c = _small().vertices.mean(axis=0)
    assert np.linalg.norm(M[:3, :3] @ c + M[:3, 3] - c) < 0.05 * L
    assert reg.fitness > 0.95 and reg.scale == 1.0 and reg.ambiguity < 0.9 * reg.fitness


# -------------------------------------------------------------------- recover
def test_recover_from_the_true_pose_finds_the_as_built_nodes(small_quad_stages, small_quad_scan):
    _, sim = small_quad_scan
    loaded = small_quad_stages.loaded
    nodes = stages.recover(loaded, _true_pose(sim))
    fit = nodes.fit
    assert fit.found.sum() >= 0.9 * len(fit.found) and nodes.heights == "joint"
    err = np.linalg.norm(fit.positions[fit.found] - sim.as_built.vertices[fit.found], axis=1)
    assert float(np.sqrt(np.mean(err**2))) <= 0.01 * L
    # the rigid best fit onto the design is small from the true pose
    assert rotation_angle_deg(nodes.best_fit[:3, :3]) < 0.1
    np.testing.assert_allclose(nodes.transform, nodes.best_fit @ nodes.registration)
    miss = ~fit.found
    assert np.isnan(fit.positions[miss]).all() and all(fit.reason[v] for v in np.flatnonzero(miss))
    assert (fit.confidence[miss] == 0).all()
    # the kept scan points in the design frame lie on the as-built walls
    walls, _, _ = grid_walls(sim.as_built, L / 50, delta=loaded.model.delta)
    d, _ = cKDTree(walls).query(nodes.points)
    assert np.median(d) < 0.02 * L


# -------------------------------------------------------------------- measure
def test_measure_of_the_true_nodes_is_fabkit_check_of_the_as_built_model():
    design = _small()
    built = as_built_model(design, seed=3)
    m = measure(strip_model(design), _all_found(built))
    truth = solver.check(built)
    assert m.metrics.edge_length.std_rel == pytest.approx(truth.edge_length.std_rel, rel=1e-12)
    assert m.sphericity["std_rel"] == pytest.approx(truth.sphericity.std_rel, rel=1e-12)
    assert m.sphericity["stars"] == len(design.interior_vertices)
    d = np.linalg.norm(built.vertices - design.vertices, axis=1)
    np.testing.assert_allclose(m.displacement, d, rtol=1e-12)
    E = design.edges
    ratio = edge_lengths(built.vertices, E) / edge_lengths(design.vertices, E)
    np.testing.assert_allclose(m.edge_dev_rel, ratio - 1, rtol=1e-9, atol=1e-15)
    assert m.measured.all() and m.distances.shape == (0,)


def test_measure_distances_of_points_on_the_design_walls_are_zero():
    design = _small()
    model = strip_model(design)
    # the corners of the walls' triangulation lie on the walls and on the triangles
    P, _, _ = wall_triangles(design, delta=model.delta, normals=model.normals)
    m = measure(model, _all_found(design.with_normals(model.normals)), points=P)
    assert m.distances.shape == (len(P),) and np.abs(m.distances).max() < 1e-5 * L
    assert m.displacement.max() == 0.0 and m.metrics.edge_length.std_rel < 1e-9


def test_measure_drops_a_missing_node_and_its_faces():
    design = _small()
    built = as_built_model(design, seed=4)
    fit = _all_found(built)
    v = int(design.interior_vertices[7])
    found = fit.found.copy()
    found[v] = False
    pos, dirs = fit.positions.copy(), fit.directions.copy()
    pos[v] = dirs[v] = np.nan
    m = measure(strip_model(design), replace(fit, positions=pos, directions=dirs, found=found))
    assert v not in m.as_built.metadata["vertex_map"]
    deg = int((design.edges == v).any(axis=1).sum())
    assert int(m.measured.sum()) == len(design.edges) - deg
    assert math.isnan(m.displacement[v]) and np.isfinite(np.delete(m.displacement, v)).all()


def test_measure_on_the_top_boundary_compares_offsets():
    design = _small()
    model = strip_model(design, surface="top")
    fit = _all_found(design.with_normals(model.normals))
    m = measure(model, fit)
    np.testing.assert_allclose(m.positions, design.vertices + model.delta * model.normals)
    np.testing.assert_allclose(m.design_ref.vertices, m.positions, atol=1e-9)
    assert np.abs(m.displacement).max() < 1e-9


# --------------------------------------------------------------------- report
def test_report_puts_the_stage_results_together(small_quad_stages):
    s = small_quad_stages
    r = s.report.to_dict()
    assert list(r) == [
        "format", "version", "status", "warnings", "units", "scan_units", "scan", "design",
        "seed", "registration", "nodes", "edge_length", "sphericity", "angle", "radius",
        "edges", "comparison", "distance", "tolerance", "metrics", "columns",
    ]  # fmt: skip
    fit = s.nodes.fit
    assert (
        r["nodes"]["found"]
        == int(fit.found.sum())
        == r["nodes"]["total"] - len(r["nodes"]["missing"])
    )
    assert r["registration"]["transform"] == s.nodes.transform.tolist()
    assert r["edge_length"] == s.measured.edge_length  # noise-corrected over measured edges
    assert r["scan"]["points_used"] == len(s.loaded.kept) == r["distance"]["count"]
    design = _small()
    assert len(s.report.node_table) == design.n_vertices
    assert len(s.report.edge_table) == len(design.edges) == r["edges"]["total"]
    doc = json.loads(dumps(r))  # strict JSON: NaN cells become null
    assert doc["scan_units"] == s.loaded.units.to_dict()
    # the report stage is a function of the stage results only
    again = report(s.loaded, s.registration, s.nodes, s.measured, seed=0)
    assert dumps(again.to_dict()) == dumps(r)


def test_analyze_chains_the_stages(small_quad_stages, monkeypatch):
    """``analyze`` runs the five stages one after the other, each on the results before it."""
    import scans.analysis as analysis

    st = small_quad_stages
    calls: list[tuple[str, tuple, dict]] = []

    def stage(name, result):
        def run(*args, **kwargs):
            calls.append((name, args, kwargs))
            return result

        monkeypatch.setattr(analysis, name, run)

    for name, result in zip(("load", "register", "recover", "measure", "report"), st, strict=True):
        stage(name, result)
    out = analysis.analyze("scan.ply", "design.ply", units="cm", seed=5, min_confidence=0.4)
    assert out is st.report
    assert [c[0] for c in calls] == ["load", "register", "recover", "measure", "report"]
    (_, a_load, k_load), (_, a_reg, k_reg), (_, a_rec, k_rec), (_, a_me, k_me), (_, a_rep, _) = (
        calls
    )
    assert a_load == ("scan.ply", "design.ply") and k_load["units"] == "cm" and k_load["seed"] == 5
    assert a_reg == (st.loaded,) and k_reg["seed"] == 5
    assert a_rec == (st.loaded, st.registration) and k_rec["min_confidence"] == 0.4
    assert a_me == (st.loaded.model, st.nodes.fit) and k_me["points"] is st.nodes.points
    assert a_rep == (st.loaded, st.registration, st.nodes, st.measured)


# ---------------------------------------------------------------------- write
def test_write_is_all_or_nothing(small_quad_stages, tmp_path, monkeypatch):
    import scans.report as report_module

    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("an earlier run\n")
    real = report_module._write_csv

    def full_disk(path, rows):
        if path.name == "edges.csv":
            raise OSError(28, "No space left on device")
        real(path, rows)

    monkeypatch.setattr(report_module, "_write_csv", full_disk)
    with pytest.raises(OSError):
        small_quad_stages.report.write(out)
    assert [p.name for p in out.iterdir()] == ["report.json"]
    assert (out / "report.json").read_text() == "an earlier run\n"
    monkeypatch.setattr(report_module, "_write_csv", real)
    files = small_quad_stages.report.write(out)
    assert [f.name for f in files] == list(OUTPUTS)
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUTS)


def test_write_never_overwrites_an_input(small_quad_stages, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    scan = out / "nodes.csv"  # an input that has an output's name
    scan.write_text("x y z\n")
    with pytest.raises(OutputError, match="refusing to overwrite the input"):
        small_quad_stages.report.write(out, inputs=(scan,))
    assert [p.name for p in out.iterdir()] == ["nodes.csv"] and scan.read_text() == "x y z\n"
