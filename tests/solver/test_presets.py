"""The paper's constructions (Fig. 9, 13, 14, 15, 26, §4.2) checked by independent measurements."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import solver
from solver.presets import (
    brickwall_fit,
    diagonal_hex,
    diagonal_hex_cmesh,
    make_cmesh,
    pipe_cmesh,
    split_hex_cmesh,
    trefoil_hex,
    vertex_split,
    wider_sense_report,
)
from solver.proximity import triangulate


def _min_vertex_gap(mesh: solver.CMesh) -> float:
    d, _ = cKDTree(mesh.vertices).query(mesh.vertices, k=2)
    return float(d[:, 1].min())


def _coplanarity(mesh: solver.CMesh, edges: np.ndarray) -> float:
    """max |det(n(v), n(w), (w - v) / |w - v|)| over ``edges``: 0 for zero torsion."""
    E = mesh.edges[edges]
    N = mesh.normals
    d = mesh.vertices[E[:, 1]] - mesh.vertices[E[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return float(np.abs(np.einsum("ij,ij->i", np.cross(N[E[:, 0]], N[E[:, 1]]), d)).max())


def test_pipe_initialisation_becomes_a_cmesh_with_little_change() -> None:
    init = solver.pipe(spine_length=3 * np.pi * 120.0)
    res = pipe_cmesh()
    assert res.status == 1
    met = solver.check(res.mesh, tol=1e-8)
    assert met.is_cmesh
    # the shape changes slightly: mean distance to the initial pipe surface is a fraction of l
    ref = triangulate(init.vertices, init.faces)
    foot, _, _ = ref.closest_points(res.mesh.vertices)
    dist = np.linalg.norm(foot - res.mesh.vertices, axis=1)
    assert dist.mean() < 0.1 * 20.0 and dist.max() < 0.5 * 20.0
    assert _min_vertex_gap(res.mesh) > 0.25 * res.length[0]


def test_brickwall_fits_a_different_reference() -> None:
    q = solver.demo_mesh(16, 12)
    c = q.vertices.mean(0)
    ref = triangulate(c + (q.vertices - c) * np.array([1.0, 1.0, 1.6]), q.faces)
    hexm = solver.brickwall(q)

    def dist(m: solver.CMesh) -> float:
        foot, _, _ = ref.closest_points(m.vertices)
        return float(np.linalg.norm(foot - m.vertices, axis=1).mean())

    res = brickwall_fit(q, ref, proximity=solver.Schedule(1.0, 0.0, 30))
    assert res.status == 1 and res.weights["prox"] == 0.0
    assert res.mesh.kind == "hex"
    assert solver.check(res.mesh, tol=1e-8).is_cmesh
    assert dist(res.mesh) < 0.02 * dist(hexm)


def test_diagonal_hex_is_a_wider_sense_cmesh_lemma_4_1() -> None:
    q = solver.demo_mesh(20, 14)
    hexm, cls = diagonal_hex(q)
    assert hexm.kind == "hex" and set(np.unique(cls)) == {0, 1}
    assert np.all(hexm.valence[hexm.interior_vertices] == 3)
    res = diagonal_hex_cmesh(q)
    assert res.status == 1
    rep = wider_sense_report(res.mesh, cls)
    l1, l2 = (c["mean"] for c in rep["classes"])
    assert abs(l1 - l2) > 0.1 * l1  # two genuinely different lengths
    assert max(c["max_dev_rel"] for c in rep["classes"]) < 1e-9
    assert rep["angle_max_dev"] < 1e-9  # cos gamma(l) = l / 2R for every edge, one R
    assert rep["radius"] == pytest.approx(res.radius, rel=1e-8)


def test_zero_torsion_diagonals() -> None:
    q = solver.demo_mesh(20, 14)
    hexm, cls = diagonal_hex(q)
    diag = np.flatnonzero(cls == 1)
    # opposite normals of a face of a quad C-mesh are symmetric (Fig. 7), so the diagonals
    # start torsion-free; the wider-sense optimisation without the constraint loses that
    assert _coplanarity(hexm, diag) < 1e-12
    before = _coplanarity(diagonal_hex_cmesh(q).mesh, diag)
    res = diagonal_hex_cmesh(q, zero_torsion=True)
    assert res.status == 1
    assert _coplanarity(res.mesh, diag) <= 1e-9 < before
    assert wider_sense_report(res.mesh, cls)["angle_max_dev"] < 1e-9


def test_vertex_split_with_length_ratio() -> None:
    q = solver.demo_mesh(12, 10)
    hs, cls = vertex_split(q, ratio=0.25)
    assert np.all(hs.valence[hs.interior_vertices] == 3)
    res = split_hex_cmesh(q, alpha=4.0)
    assert res.status == 1
    l1, l2 = res.length
    assert l1 == pytest.approx(4.0 * l2, rel=1e-10)
    rep = wider_sense_report(res.mesh, cls)
    assert rep["classes"][0]["mean"] == pytest.approx(4 * rep["classes"][1]["mean"], rel=1e-9)
    assert rep["angle_max_dev"] < 1e-9
    assert _min_vertex_gap(res.mesh) > 0.5 * l2


def test_trefoil_hex() -> None:
    res = trefoil_hex()
    assert res.status == 1 and res.mesh.kind == "hex"
    m = res.mesh
    assert m.n_vertices == 800 and len(m.interior_vertices) == 800  # a closed tube
    assert np.all(m.valence == 3)
    assert solver.check(m, tol=1e-8).is_cmesh
    assert _min_vertex_gap(m) > 0.2 * res.length[0]
    # no face flipped: every hexagon's area vector agrees with its vertices' normals
    from solver.geometry import face_area_vectors

    fa = face_area_vectors(m.vertices, m.faces)
    assert np.all(np.einsum("ij,ij->i", fa, m.normals[m.faces].sum(axis=1)) > 0)


def test_make_cmesh_rejects_bad_reference(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "quads.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    with pytest.raises(solver.FormatError, match="triangle mesh"):
        make_cmesh(solver.demo_mesh(6, 5), p)
    with pytest.raises(solver.SolverError, match="reference"):
        make_cmesh(solver.demo_mesh(6, 5), 42)  # type: ignore[arg-type]
