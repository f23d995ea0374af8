"""The as-built mesh and the stars measured on it (missing nodes are never invented)."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from scans.asbuilt import found_submesh, measurable_stars, star_sphericity
from scans.simulate import as_built_model


def _hex() -> solver.CMesh:
    q = solver.demo_mesh()
    return solver.brickwall(q.with_vertices(q.vertices * (14.0 / 20.0)))


def test_stars_of_found_nodes_are_measured_although_a_face_is_dropped():
    """A missing boundary node drops its hexagon, not the stars of its face's other nodes."""
    built = as_built_model(_hex(), edge_std=0.035, sphericity_std=0.005, seed=3)
    n = built.n_vertices
    iv = built.interior_vertices
    bnd = np.setdiff1d(np.arange(n), iv)
    deg = np.bincount(built.edges.ravel(), minlength=n)
    v = int(bnd[deg[bnd] == 2][len(bnd) // 4])  # a boundary node of one hexagon
    found = np.ones(n, dtype=bool)
    found[v] = False
    nb = built.stars[iv]
    expected = iv[~(nb == v).any(axis=1)]  # every interior star that does not use v
    verts = measurable_stars(built, found)
    assert np.array_equal(verts, expected)
    closed = found_submesh(built, built.vertices, built.normals, found).interior_vertices
    assert len(verts) > len(closed)  # the dropped face took stars that are measurable
    full = solver.check(built)
    lbar = float(full.summary["edge_length"]["mean"])
    got, sph, summary = star_sphericity(built, built.vertices, built.normals, found, lbar)
    # exactly solver.check's per-star values on the stars measured
    ref = full.sphericity_rel[np.searchsorted(iv, got)]
    np.testing.assert_allclose(sph, ref, rtol=1e-12, atol=1e-15)
    assert summary["std_rel"] == pytest.approx(float(np.std(ref)), rel=1e-12)
    assert summary["stars"] == len(iv) - int((nb == v).any(axis=1).sum())


def test_a_star_with_a_missing_neighbour_is_not_measured():
    built = as_built_model(_hex(), seed=4)
    iv = built.interior_vertices
    found = np.ones(built.n_vertices, dtype=bool)
    found[iv[0]] = False
    nbrs = built.stars[iv[0]]
    verts = measurable_stars(built, found)
    assert iv[0] not in verts
    assert not np.isin(nbrs[nbrs >= 0], verts).any()  # each of their stars uses it
    for u in verts:
        assert found[u] and found[built.stars[u][built.stars[u] >= 0]].all()


def test_too_few_certain_nodes_is_one_clear_error(small_quad_stages, monkeypatch):
    """Nodes found only along the boundary leave no as-built mesh to check: the edges and
    the few stars of certain nodes are measured without it (a warning with the counts);
    certain nodes no two of which share an edge leave nothing: one clear error with the
    counts (not the solver's internal message alone), and analyze names the scan."""
    import dataclasses

    import scans.analysis
    from scans.asbuilt import measure
    from scans.errors import ScanError
    from solver import MeshError

    s = small_quad_stages
    mesh = s.loaded.model.mesh
    # the boundary and the ring next to it: faces, but no node with all its faces
    E = mesh.edges
    b = mesh.boundary_vertices
    ring = b.copy()
    ring[E[b[E[:, 0]], 1]] = True
    ring[E[b[E[:, 1]], 0]] = True
    fit = dataclasses.replace(s.nodes.fit, found=s.nodes.fit.found & ring)
    m = measure(s.loaded.model, fit)
    assert m.as_built is None and m.measured.any()
    assert m.as_built_problem is not None
    assert "of 120 nodes found with certainty leave no as-built mesh" in m.as_built_problem
    alone = np.zeros(len(ring), dtype=bool)
    for v in range(len(ring)):  # no two of them share an edge
        alone[v] = not alone[E[(E == v).any(axis=1)]].any()
    fit = dataclasses.replace(s.nodes.fit, found=s.nodes.fit.found & alone)
    with pytest.raises(MeshError, match=r"of 120 nodes found with certainty leave no mesh") as e:
        measure(s.loaded.model, fit)
    msg = str(e.value)

    def too_few(*args, **kwargs):
        raise MeshError(msg)

    monkeypatch.setattr(scans.analysis, "measure", too_few)
    path = s.loaded.name
    with pytest.raises(ScanError) as e2:
        scans.analysis.analyze(path, solver.demo_mesh(rows=12, cols=10), seeds=1, seed=0)
    assert str(e2.value) == f"{path}: {msg}" and "\n" not in str(e2.value)
