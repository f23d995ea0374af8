"""Acceptance of the scan analysis against the simulator's truth (issue #6)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import solver
from scans import analyze
from scans.errors import RegistrationError
from scans.model import mesh_normals, strip_width
from scans.nodes import recover_nodes
from scans.simulate import simulate, write_ply_points


def hex_design() -> solver.CMesh:
    q = solver.demo_mesh()
    return solver.brickwall(q.with_vertices(q.vertices * (14.0 / 20.0)))


def node_rms(found: np.ndarray, pos: np.ndarray, truth: np.ndarray) -> float:
    e = np.linalg.norm(pos[found] - truth[found], axis=1)
    return float(np.sqrt(np.mean(e**2)))


def _within(measured: float, truth: float) -> bool:
    return abs(measured - truth) <= max(0.15 * truth, 0.001)


def _positions(rep) -> np.ndarray:
    return np.array([[r["x"], r["y"], r["z"]] for r in rep.node_table])


@pytest.fixture(scope="module")
def quad_report(quad_scan):
    path, sim = quad_scan
    return analyze(path, solver.demo_mesh(), seed=0)


@pytest.mark.slow  # the same on a smaller scan: test_quad_paper_magnitudes_on_a_smaller_scan
def test_quad_paper_magnitudes_in_metres(quad_report, quad_scan):
    """Edge std 0.009 l and sphericity std 0.006 l (§6.2, quad, l = 20 mm) are resolved."""
    _, sim = quad_scan
    r, t = quad_report.to_dict(), sim.truth["metrics"]
    assert r["scan_units"]["name"] == "m" and r["scan_units"]["mode"] == "auto"
    assert r["status"] == "ok"
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    found = np.array([row["found"] for row in quad_report.node_table], dtype=bool)
    assert found.sum() >= 0.9 * len(found)
    assert node_rms(found, _positions(quad_report), sim.as_built.vertices) <= 0.01 * 20.0
    # the recovered hinge directions are the as-built ones to about a degree
    D = np.array([[row["nx"], row["ny"], row["nz"]] for row in quad_report.node_table])[found]
    cos = np.einsum("ij,ij->i", D, sim.as_built.normals[found])
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() < 1.5


@pytest.mark.slow  # the same on a smaller scan: test_report_keys_on_a_smaller_scan
def test_report_keys_are_the_contract(quad_report, tmp_path):
    r = quad_report.to_dict()
    for key, sub in {
        "registration": ("fitness", "rmse", "scale", "transform"),
        "nodes": ("found", "total"),
        "edge_length": ("mean", "std", "std_rel", "max_dev_rel"),
        "sphericity": ("mean_rel", "std_rel", "max_rel"),
        "angle": ("std_deg",),
        "distance": ("mean", "rms", "p95", "max"),
    }.items():
        for k in sub:
            assert k in r[key], (key, k)
    assert "units" in r
    files = quad_report.write(tmp_path / "out")
    on_disk = json.loads((tmp_path / "out" / "report.json").read_text())
    assert on_disk["edge_length"] == r["edge_length"]
    assert {f.name for f in files} == {
        "report.json", "report.html", "nodes.csv", "edges.csv", "as_built.cmesh.json",
    }  # fmt: skip
    html = (tmp_path / "out" / "report.html").read_text()
    assert "data:image/png;base64," in html and "<img src='http" not in html
    built = solver.read(tmp_path / "out" / "as_built.cmesh.json")
    # the `metrics` key is exactly fabkit check on the written as-built mesh
    assert solver.check(built).summary["edge_length"]["std_rel"] == pytest.approx(
        r["metrics"]["edge_length"]["std_rel"], rel=1e-12
    )
    assert len((tmp_path / "out" / "nodes.csv").read_text().splitlines()) == 241


def test_hex_brickwall_fig22(hex_scan):
    """Hex brick wall, l = 14 mm: edge std 0.035 l and sphericity std 0.005 l (§6.2)."""
    path, sim = hex_scan
    rep = analyze(path, hex_design(), seed=0)
    r, t = rep.to_dict(), sim.truth["metrics"]
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert node_rms(found, _positions(rep), sim.as_built.vertices) <= 0.01 * 14.0


def test_deterministic_for_a_seed(tmp_path):
    m = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(m, seed=8, points=60_000, units="m")
    f = tmp_path / "s.ply"
    write_ply_points(f, sim.points)
    a = analyze(f, m, seed=4).to_dict()
    # the same points again, as an Open3D point cloud (the notebook route)
    import open3d as o3d

    from scans.load import load_points

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load_points(f).points))
    b = analyze(pc, m, seed=4).to_dict()
    assert b["scan"]["format"] == "open3d"
    for key in ("scan", "design"):
        a.pop(key), b.pop(key)
    assert a == b


def test_a_node_without_points_is_missing_not_invented():
    m = solver.demo_mesh()
    sim = simulate(m, seed=21, points=120_000, holes=0, outliers=0.0, motion=False)
    v = 125  # an interior node
    P = sim.points
    keep = np.linalg.norm(P - sim.as_built.vertices[v], axis=1) > 0.5 * 20.0
    fit = recover_nodes(m, mesh_normals(m), P[keep], delta=strip_width(m) / 2, length=20.0)
    assert not fit.found[v] and fit.reason[v]
    assert np.isnan(fit.positions[v]).all()
    assert fit.found.sum() >= 230


def test_a_different_object_fails_clearly(tmp_path):
    rng = np.random.default_rng(5)
    # a sphere of about the design's size: no strip walls at all
    P = rng.normal(size=(20_000, 3))
    P = 120 * P / np.linalg.norm(P, axis=1, keepdims=True)
    f = tmp_path / "ball.ply"
    write_ply_points(f, P)
    with pytest.raises(RegistrationError, match="does not match") as e:
        analyze(f, solver.demo_mesh(rows=12, cols=10), seed=0)
    assert "\n" not in str(e.value)
    assert e.value.registration["fitness"] < 0.5


def test_top_boundary_as_in_the_paper():
    """--surface top: only the offset top band is scanned; the as-built mesh is that offset."""
    m = solver.demo_mesh(rows=14, cols=10)
    sim = simulate(m, seed=7, surface="top", points=120_000)
    rep = analyze(sim.points, m, surface="top", seed=0)
    r, t = rep.to_dict(), sim.truth["metrics_top"]
    assert r["design"]["surface"] == "top"
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    delta = strip_width(m) / 2
    top_truth = sim.as_built.vertices + delta * sim.as_built.normals
    M = np.array(r["registration"]["transform"]) @ sim.transform
    here = top_truth @ M[:3, :3].T + M[:3, 3]
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert node_rms(found, _positions(rep), here) <= 0.01 * 20.0


@pytest.mark.slow
def test_benchmark_size_scan(tmp_path):
    """1M points on a 300-node model (the benchmark case), asserted against the truth."""
    m = solver.demo_mesh(rows=25, cols=12)
    sim = simulate(m, seed=1, points=1_000_000, units="m")
    f = tmp_path / "big.ply"
    write_ply_points(f, sim.points)
    rep = analyze(f, m, seed=0)
    r, t = rep.to_dict(), sim.truth["metrics"]
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    M = np.array(r["registration"]["transform"]) @ sim.transform
    here = sim.as_built.vertices @ M[:3, :3].T + M[:3, 3]
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert node_rms(found, _positions(rep), here) <= 0.01 * 20.0


def test_a_symmetric_design_is_reported_ambiguous():
    """A K-net from two great circles at 90 degrees is symmetric under a half turn."""
    k = solver.knet(11, 11, length=1.0, step=0.1, angle=90.0)
    m = solver.offset(k, -4.0)
    m = m.with_vertices(m.vertices * 20.0 / solver.check(m).summary["edge_length"]["mean"])
    sim = simulate(m, seed=2, points=80_000)
    r = analyze(sim.points, m, seed=0).to_dict()
    assert r["status"] == "ambiguous"
    assert r["registration"]["ambiguity"] >= 0.9 * r["registration"]["fitness"]
    assert any("symmetric" in w for w in r["warnings"])
    # the metrics do not depend on which of the equivalent poses was kept
    assert _within(r["edge_length"]["std_rel"], sim.truth["metrics"]["edge_length"]["std_rel"])


def test_as_built_mesh_drops_bow_ties():
    """Missing nodes on a diagonal leave a vertex with two fans; the mesh stays measurable."""
    from scans.asbuilt import found_submesh

    m = solver.knet(5, 5, length=20.0)
    found = np.ones(25, dtype=bool)
    found[[1 * 5 + 3, 3 * 5 + 1]] = False  # around vertex (2, 2)
    sub = found_submesh(m, m.vertices, np.asarray(m.normals), found)
    assert solver.check(sub).summary["edge_length"]["std_rel"] < 1e-9
    assert 1 * 5 + 3 not in sub.metadata["vertex_map"]


@pytest.mark.slow  # the same on a smaller scan: test_residual_scale_on_a_smaller_scan
def test_residual_scale_is_estimated():
    """A scan 1 % too large: --estimate-scale recovers 1/1.01 and the true edge length."""
    m = solver.demo_mesh(rows=14, cols=10)
    sim = simulate(m, seed=3, points=100_000)
    r = analyze(sim.points * 1.01, m, seed=0, estimate_scale=True).to_dict()
    assert r["registration"]["scale"] == pytest.approx(1 / 1.01, rel=5e-4)
    truth = sim.truth["metrics"]["edge_length"]
    assert r["edge_length"]["mean"] == pytest.approx(truth["mean"], rel=1e-3)
    assert _within(r["edge_length"]["std_rel"], truth["std_rel"])


def _stl_scan(tmp_path):
    import struct

    from scans.model import wall_triangles

    m = solver.demo_mesh(rows=14, cols=10)
    sim = simulate(m, seed=5, points=1000, holes=0)  # only the as-built model and motion
    b = sim.as_built
    Vt, Tt, _ = wall_triangles(b, delta=strip_width(m) / 2, normals=b.normals, ks=8, kt=4)
    T = sim.transform
    Vt = Vt @ T[:3, :3].T + T[:3, 3]
    tri = Vt[Tt].astype("<f4")
    rec = b"".join(struct.pack("<3f", 0, 0, 0) + t.tobytes() + b"\0\0" for t in tri)
    f = tmp_path / "scan.stl"
    f.write_bytes(b"mesh scan".ljust(80, b" ") + struct.pack("<I", len(tri)) + rec)
    return m, sim, f


@pytest.mark.slow  # the same with fewer samples: test_a_mesh_scan_in_stl_sampled_sparser
def test_a_mesh_scan_in_stl(tmp_path):
    """A triangulated (STL) scan of the as-built walls is sampled on load and analysed."""
    import struct

    from scans.model import wall_triangles

    m = solver.demo_mesh(rows=14, cols=10)
    sim = simulate(m, seed=5, points=1000, holes=0)  # only the as-built model and motion
    b = sim.as_built
    Vt, Tt, _ = wall_triangles(b, delta=strip_width(m) / 2, normals=b.normals, ks=8, kt=4)
    T = sim.transform
    Vt = Vt @ T[:3, :3].T + T[:3, 3]
    tri = Vt[Tt].astype("<f4")
    rec = b"".join(struct.pack("<3f", 0, 0, 0) + t.tobytes() + b"\0\0" for t in tri)
    f = tmp_path / "scan.stl"
    f.write_bytes(b"mesh scan".ljust(80, b" ") + struct.pack("<I", len(tri)) + rec)
    rep = analyze(f, m, seed=0)
    r = rep.to_dict()
    assert r["scan"]["format"] == "stl"
    t = sim.truth["metrics"]
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    M = np.array(r["registration"]["transform"]) @ T
    here = b.vertices @ M[:3, :3].T + M[:3, 3]
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert node_rms(found, _positions(rep), here) <= 0.005 * 20.0


# ---------------------------------------------------------- the same on smaller scans
# (the 200 000-point tests above are `slow`; these assert the same in the default run)


def test_quad_paper_magnitudes_on_a_smaller_scan(small_quad_stages, small_quad_scan):
    """12 x 10 nodes, 100 000 points in metres (the density of the 200 000-point demo scan)."""
    _, sim = small_quad_scan
    rep = small_quad_stages.report
    r, t = rep.to_dict(), sim.truth["metrics"]
    assert r["scan_units"]["name"] == "m" and r["scan_units"]["mode"] == "auto"
    assert r["status"] == "ok"
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert found.sum() >= 0.9 * len(found)
    assert node_rms(found, _positions(rep), sim.as_built.vertices) <= 0.01 * 20.0
    D = np.array([[row["nx"], row["ny"], row["nz"]] for row in rep.node_table])[found]
    cos = np.einsum("ij,ij->i", D, sim.as_built.normals[found])
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() < 1.5


def test_report_keys_on_a_smaller_scan(small_quad_stages, tmp_path):
    rep = small_quad_stages.report
    r = rep.to_dict()
    for key, sub in {
        "registration": ("fitness", "rmse", "scale", "transform"),
        "nodes": ("found", "total"),
        "edge_length": ("mean", "std", "std_rel", "max_dev_rel"),
        "sphericity": ("mean_rel", "std_rel", "max_rel"),
        "angle": ("std_deg",),
        "distance": ("mean", "rms", "p95", "max"),
    }.items():
        for k in sub:
            assert k in r[key], (key, k)
    assert "units" in r
    files = rep.write(tmp_path / "out")
    on_disk = json.loads((tmp_path / "out" / "report.json").read_text())
    assert on_disk["edge_length"] == r["edge_length"]
    assert {f.name for f in files} == {
        "report.json", "report.html", "nodes.csv", "edges.csv", "as_built.cmesh.json",
    }  # fmt: skip
    html = (tmp_path / "out" / "report.html").read_text()
    assert "data:image/png;base64," in html and "<img src='http" not in html
    built = solver.read(tmp_path / "out" / "as_built.cmesh.json")
    # the `metrics` key is exactly fabkit check on the written as-built mesh
    assert solver.check(built).summary["edge_length"]["std_rel"] == pytest.approx(
        r["metrics"]["edge_length"]["std_rel"], rel=1e-12
    )
    assert len((tmp_path / "out" / "nodes.csv").read_text().splitlines()) == 12 * 10 + 1


def test_residual_scale_on_a_smaller_scan():
    """12 x 10 nodes and 60 000 points (one RANSAC seed), 1 % too large: the scale and the
    true edge length."""
    m = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(m, seed=3, points=60_000)
    r = analyze(sim.points * 1.01, m, seed=0, seeds=1, estimate_scale=True).to_dict()
    assert r["registration"]["scale"] == pytest.approx(1 / 1.01, rel=5e-4)
    truth = sim.truth["metrics"]["edge_length"]
    assert r["edge_length"]["mean"] == pytest.approx(truth["mean"], rel=1e-3)
    assert _within(r["edge_length"]["std_rel"], truth["std_rel"])


def test_a_mesh_scan_in_stl_sampled_sparser(tmp_path):
    """The STL route with 60 000 samples (``max_points``, one RANSAC seed) instead of 200 000."""
    m, sim, f = _stl_scan(tmp_path)
    rep = analyze(f, m, seed=0, seeds=1, max_points=60_000)
    r = rep.to_dict()
    assert r["scan"]["format"] == "stl" and r["scan"]["points_loaded"] == 60_000
    t = sim.truth["metrics"]
    assert _within(r["edge_length"]["std_rel"], t["edge_length"]["std_rel"])
    assert _within(r["sphericity"]["std_rel"], t["sphericity"]["std_rel"])
    M = np.array(r["registration"]["transform"]) @ sim.transform
    here = sim.as_built.vertices @ M[:3, :3].T + M[:3, 3]
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    assert node_rms(found, _positions(rep), here) <= 0.005 * 20.0


@pytest.mark.slow  # the demo's own scan (200 000 points on the demo model)
def test_demo_stage_matches_the_truth(tmp_path):
    from scans.demo import stage

    lines = stage(tmp_path, solver.demo_mesh())
    d = tmp_path / "scan"
    assert sorted(p.name for p in d.iterdir()) == sorted(
        ["scan.ply", "truth.json", "report.json", "report.html", "nodes.csv", "edges.csv",
         "as_built.cmesh.json", "truth_vs_measured.json"]
    )  # fmt: skip
    cmp = json.loads((d / "truth_vs_measured.json").read_text())
    for v in cmp.values():
        assert _within(v["measured"], v["truth"])
    assert any("units detected m" in ln for ln in lines)


# ----------------------------------------------------------------- tolerance (#14)
def _perturbed_as_built(design: solver.CMesh) -> tuple[solver.CMesh, list[int], list[int]]:
    """``design`` with three nodes moved 0.1 l along one of their edges (edge lengths) and
    two moved 0.08 l along their normal (sphericity): an as-built model with known deviations."""
    V = design.vertices.copy()
    N = mesh_normals(design)
    E = design.edges
    lbar = float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())
    iv = design.interior_vertices
    along = [int(iv[k]) for k in (5, 40, 70)]
    for v in along:
        w = int(design.stars[v][0])
        V[v] += 0.1 * lbar * (V[w] - V[v]) / np.linalg.norm(V[w] - V[v])
    normal = [int(iv[k]) for k in (20, 55)]
    for v in normal:
        V[v] += 0.08 * lbar * N[v]
    return design.with_vertices(V), along, normal


def test_tolerance_names_exactly_the_items_perturbed_beyond_it(tmp_path):
    """A simulated scan of an as-built model with known perturbations: the failing edges,
    stars and nodes are exactly those whose true deviation exceeds the tolerance."""
    design = solver.demo_mesh(rows=12, cols=10)
    built, along, normal = _perturbed_as_built(design)
    sim = simulate(built, seed=4, points=100_000, holes=0, edge_std=0.0, sphericity_std=0.0)
    path = tmp_path / "scan.ply"
    write_ply_points(path, sim.points)
    tol = (0.05, 0.02)
    rep = analyze(path, design, seed=0, tolerance=tol)
    t = rep.tolerance
    assert t is not None and (t.edge_rel, t.sphericity_rel) == tol
    # the truth, from the as-built geometry over the measured edges and stars
    V, E = built.vertices, design.edges
    lengths = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    lbar = lengths[t.edges].mean()
    edge_dev = np.abs(lengths[t.edges] - lbar) / lbar
    truth_sph = solver.check(built.with_normals(mesh_normals(built)))
    iv = design.interior_vertices
    sph = np.asarray(truth_sph.sphericity_rel)[np.searchsorted(iv, t.stars)]
    star_dev = np.abs(sph - sph.mean())
    assert np.all((edge_dev > 1.2 * tol[0]) | (edge_dev < 0.8 * tol[0]))  # clear margins
    assert np.all((star_dev > 1.2 * tol[1]) | (star_dev < 0.8 * tol[1]))
    want_edges = np.sort(t.edges[edge_dev > tol[0]])
    want_stars = np.sort(t.stars[star_dev > tol[1]])
    assert len(want_edges) >= 3 and np.isin(E[want_edges], along).any(axis=1).all()
    # the moved nodes' stars fail, and the stars of their neighbours (which hold them)
    near = np.union1d(normal, design.stars[normal].ravel())
    assert np.isin(normal, want_stars).all() and np.isin(want_stars, near).all()
    np.testing.assert_array_equal(t.failing_edges, want_edges)
    np.testing.assert_array_equal(t.failing_stars, want_stars)
    np.testing.assert_array_equal(t.failing_nodes, np.union1d(E[want_edges], want_stars))
    # report.json: the contract's layout
    rep.write(tmp_path / "out")
    d = json.loads((tmp_path / "out" / "report.json").read_text())["tolerance"]
    assert d["status"] == "fail" and (d["edge_rel"], d["sphericity_rel"]) == tol
    assert d["failing"] == {
        "edges": want_edges.tolist(),
        "nodes": np.union1d(E[want_edges], want_stars).tolist(),
        "stars": want_stars.tolist(),
    }
    # report.html: the verdict, the worst-20 tables with units, sortable headers
    html = (tmp_path / "out" / "report.html").read_text()
    assert "Tolerance: <span class='verdict-fail'>FAIL</span>" in html
    for table in ("worst-edges", "worst-nodes", "worst-stars"):
        assert f"id='{table}'" in html
    assert html.count("<table class='sortable'>") == 4  # 3 worst-20 tables and all nodes
    assert "<th>l_e - l (mm)</th>" in html and "<th>(l_e - l) / l (relative to l)</th>" in html
    # no external resources: "http:" (a ':' cannot occur inside the embedded base64 images,
    # which may hold "http" by chance)
    body = html.split("<body>")[1]
    assert "<script>" in html and "aria-sort" in html
    assert "http:" not in body and "https:" not in body
    worst = want_edges[np.argmax(edge_dev[np.searchsorted(t.edges, want_edges)])]
    first = html.split("id='worst-edges'")[1].split("<tbody><tr>")[1]
    assert first.startswith(f"<td data-v='{worst}'>{worst}</td>")
