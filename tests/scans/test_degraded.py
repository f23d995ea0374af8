"""A measurement whose certain nodes close no measurable face: the edge and star
statistics are still reported (they need only certain edges and stars), the sections
that need the as-built mesh are null, and nothing to measure at all is still refused.

The truth is independent of the code measured: the edge statistics by hand from the
node positions, the star diameters from ``solver.check`` of a mesh of all the nodes.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import solver
from scans.asbuilt import measure
from scans.report import report
from solver import MeshError


def _isolated_stars(mesh: solver.CMesh, found: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior vertices (all found, with found neighbours) whose stars are at least
    three edges apart, and the mask of those centres and their neighbours: every face
    through a centre has its diagonal corner outside the mask, so no face is closed."""
    n = mesh.n_vertices
    E = mesh.edges
    adj = [set() for _ in range(n)]
    for a, b in E:
        adj[int(a)].add(int(b))
        adj[int(b)].add(int(a))
    mask = np.zeros(n, dtype=bool)
    centres = []
    for v in mesh.interior_vertices.tolist():
        ring = adj[v]
        if not (found[v] and all(found[u] for u in ring)):
            continue
        near = {v} | ring | {w for u in ring for w in adj[u]}
        if any(mask[w] for w in near):
            continue
        centres.append(v)
        mask[[v, *ring]] = True
    return np.asarray(centres, dtype=np.int64), mask


@pytest.fixture(scope="module")
def star_only(small_quad_stages):
    s = small_quad_stages
    fit = s.nodes.fit
    mesh = s.loaded.model.mesh
    centres, mask = _isolated_stars(mesh, fit.certain)
    assert len(centres) >= 5
    # the premise: no face has all its nodes certain
    assert not mask[mesh.faces].all(axis=1).any()
    fit2 = dataclasses.replace(fit, found=fit.found & mask)
    measured = measure(s.loaded.model, fit2, points=s.nodes.points,
                       metadata=s.loaded.as_built_metadata())  # fmt: skip
    nodes = dataclasses.replace(s.nodes, fit=fit2)
    rep = report(s.loaded, s.registration, nodes, measured, seed=0)
    return s, fit2, centres, measured, rep


def test_the_statistics_of_stars_without_a_closed_face_are_measured(star_only):
    s, fit, centres, measured, _ = star_only
    mesh = s.loaded.model.mesh
    assert measured.as_built is None and measured.metrics is None
    assert measured.as_built_problem is not None
    assert f"the {int(fit.certain.sum())} of {mesh.n_vertices} nodes" in (measured.as_built_problem)
    # the edges: exactly the spokes of the stars, their statistics by hand
    E = mesh.edges
    spokes = np.isin(E, centres).any(axis=1)
    assert np.array_equal(measured.measured, spokes)
    P = fit.positions
    L = np.linalg.norm(P[E[spokes, 1]] - P[E[spokes, 0]], axis=1)
    el = measured.edge_length
    assert el["mean"] == pytest.approx(float(L.mean()), rel=1e-12)
    assert el["std_rel_raw"] == pytest.approx(float(L.std() / L.mean()), rel=1e-9)
    assert measured.length == pytest.approx(float(L.mean()), rel=1e-12)
    # the stars: solver.check's diameters of a mesh of all the nodes
    f = fit.found[:, None]
    N = np.where(f, fit.directions, s.loaded.model.normals)
    full = solver.CMesh(np.where(f, P, mesh.vertices), mesh.faces, N)
    chk = solver.check(full)
    iv = mesh.interior_vertices
    diam = chk.sphericity_rel[np.searchsorted(iv, centres)] * chk.edge_length.mean
    np.testing.assert_allclose(measured.sphericity_rel * L.mean(), diam, rtol=1e-9, atol=1e-12)
    assert measured.sphericity["stars"] == len(centres)


def test_the_report_without_an_as_built_mesh(star_only, tmp_path):
    _, fit, centres, measured, rep = star_only
    r = json.loads(json.dumps(rep.to_dict()))
    assert r["status"] == "ok"
    assert measured.as_built_problem in r["warnings"]
    assert r["metrics"] is None and r["radius"] is None
    assert set(r["angle"]) == {"mean_deg", "std_deg", "max_dev_deg", "cos_max_dev"}
    assert all(v is None for v in r["angle"].values())
    assert r["edges"]["measured"] == 4 * len(centres)
    assert r["sphericity"]["stars"] == len(centres)
    tol = r["tolerance"]
    assert tol["length"] == pytest.approx(r["edge_length"]["mean"])
    assert tol["checked"]["edges"] == 4 * len(centres)
    # an earlier run's mesh in the folder does not stay beside this report
    (tmp_path / "as_built.cmesh.json").write_text("{}")
    files = rep.write(tmp_path)
    assert sorted(p.name for p in files) == ["edges.csv", "nodes.csv", "report.html",
                                             "report.json"]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files)
    html = (tmp_path / "report.html").read_text()
    assert "no as-built mesh to check" in html
    assert "ScanReport" in rep._repr_html_()
    assert len(rep.metrics_arrays()["edge_dev_rel"]) == 4 * len(centres)


def test_an_input_named_like_the_mesh_output_is_kept(star_only, tmp_path):
    *_, rep = star_only
    design = tmp_path / "as_built.cmesh.json"
    design.write_text("{}")
    rep.write(tmp_path, inputs=(design,))
    assert design.read_text() == "{}"


def test_nothing_to_measure_is_still_refused(small_quad_stages):
    """Certain nodes no two of which share an edge: no edge, no star: one clear error."""
    s = small_quad_stages
    mesh = s.loaded.model.mesh
    keep = np.zeros(mesh.n_vertices, dtype=bool)
    for v in range(mesh.n_vertices):
        if not keep[mesh.edges[(mesh.edges == v).any(axis=1)]].any():
            keep[v] = True
    assert not keep[mesh.edges].all(axis=1).any()
    fit = dataclasses.replace(s.nodes.fit, found=s.nodes.fit.found & keep)
    with pytest.raises(MeshError, match=r"nodes found with certainty leave no mesh to measure"
                       r".*no edge of the design has both its nodes") as e:  # fmt: skip
        measure(s.loaded.model, fit)
    assert "\n" not in str(e.value)
