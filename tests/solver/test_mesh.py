"""CMesh combinatorics: strips, diagonal meshes, hex directions, irregular vertices, validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import solver
from solver import CMesh, MeshError
from solver.constructions import grid_faces


def _grid(r: int, c: int) -> CMesh:
    i, j = np.meshgrid(np.arange(r, dtype=float), np.arange(c, dtype=float), indexing="ij")
    V = np.column_stack([i.ravel(), j.ravel(), 0.01 * (i * j).ravel()])
    return CMesh(V, grid_faces(r, c))


def test_grid_topology() -> None:
    m = _grid(5, 4)
    assert m.kind == "quad"
    assert len(m.edges) == 5 * 3 + 4 * 4
    assert m.boundary_vertices.sum() == 2 * (5 + 4) - 4
    assert len(m.interior_vertices) == 3 * 2
    assert set(m.valence[m.interior_vertices].tolist()) == {4}
    assert len(m.irregular_vertices) == 0
    # neighbours in cyclic order: consecutive star vertices share a face
    v = int(m.interior_vertices[0])
    star = [int(x) for x in m.stars[v] if x >= 0]
    faces = [set(f) for f in m.faces.tolist()]
    for a, b in zip(star, star[1:] + star[:1], strict=True):
        assert any({a, b, v} <= f for f in faces)


def test_strips_of_both_families() -> None:
    m = _grid(5, 4)
    fam0 = m.family_strips(0)
    fam1 = m.family_strips(1)
    assert sorted([len(fam0), len(fam1)]) == [4, 5]
    for strips in (fam0, fam1):
        lengths = {len(s.vertices) for s in strips}
        assert len(lengths) == 1  # all strips of a family span the patch
        for s in strips:
            # consecutive vertices are joined by the listed edges
            E = m.edges[s.edges]
            for k, e in enumerate(E):
                assert {int(s.vertices[k]), int(s.vertices[k + 1])} == set(e.tolist())
    assert len(m.strips) == 9
    assert [s.id for s in m.strips] == list(range(9))
    # every edge is in exactly one strip
    used = np.concatenate([s.edges for s in m.strips])
    assert sorted(used.tolist()) == list(range(len(m.edges)))


def test_diagonal_meshes() -> None:
    m = _grid(5, 5)
    even = m.diagonal_mesh(0)
    odd = m.diagonal_mesh(1)
    lat = m.lattice
    assert lat is not None
    vm = np.array(even.metadata["vertex_map"])
    assert np.all((lat[vm].sum(axis=1) - lat[0].sum()) % 2 == 0)
    # faces of the even diagonal mesh are the stars of the odd interior vertices
    odd_interior = [v for v in m.interior_vertices if m.parity[v] == 1]
    assert even.n_faces == len(odd_interior)
    assert odd.n_faces == len(m.interior_vertices) - len(odd_interior)
    assert sorted(even.metadata["center_vertex"]) == sorted(int(v) for v in odd_interior)


def test_hex_directions_and_zigzags() -> None:
    h = solver.brickwall(solver.knet(8, 9))
    assert set(h.valence[h.interior_vertices].tolist()) == {3}
    fam = h.edge_family
    # every interior vertex has one edge of each direction
    for v in h.interior_vertices[:20]:
        incident = np.flatnonzero((h.edges == v).any(axis=1))
        assert sorted(fam[incident].tolist()) == [0, 1, 2]
    for glued in (0, 1, 2):
        z = h.zigzag_strips(glued)
        used = np.concatenate([s.edges for s in z])
        counts = np.bincount(used, minlength=len(h.edges))
        # glued edges in two strips, the others in exactly one
        assert np.all(counts[fam == glued] == 2)
        assert np.all(counts[fam != glued] == 1)


def test_irregular_vertex_is_reported_and_refused_where_needed() -> None:
    # five quads around a centre: an interior vertex of valence 5
    ang = np.linspace(0, 2 * np.pi, 11)[:-1]
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(10)])
    ring[1::2] *= 1.5
    V = np.vstack([[0.0, 0.0, 0.0], ring])
    F = [[0, 1 + 2 * k, 2 + 2 * k, 1 + (2 * k + 2) % 10] for k in range(5)]
    m = CMesh(V, F)
    assert m.irregular_vertices.tolist() == [0]
    with pytest.raises(MeshError, match="irregular"):
        m.require_regular("a diagonal mesh")


def test_validation_errors() -> None:
    V = np.zeros((4, 3))
    with pytest.raises(MeshError, match="outside"):
        CMesh(V, [[0, 1, 2, 4]])
    with pytest.raises(MeshError, match="quads"):
        CMesh(np.random.default_rng(0).normal(size=(3, 3)), [[0, 1, 2]])
    with pytest.raises(MeshError, match="non-finite"):
        CMesh(np.array([[np.nan, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), [[0, 1, 2, 3]])
    with pytest.raises(MeshError, match="repeats"):
        CMesh(np.eye(4, 3), [[0, 1, 1, 3]])


def test_arrays_are_read_only(demo: CMesh) -> None:
    with pytest.raises(ValueError):
        demo.vertices[0, 0] = 1.0
    moved = demo.with_vertices(demo.vertices + 1.0)
    assert np.array_equal(moved.edges, demo.edges)
    assert np.allclose(moved.vertices - 1.0, demo.vertices, rtol=0, atol=1e-12)
    assert not np.shares_memory(moved.vertices, demo.vertices)


def test_inconsistent_orientation_is_fixed_or_refused() -> None:
    m = _grid(3, 3)
    F = m.faces.copy()
    F[0] = F[0][::-1]
    with pytest.raises(MeshError, match="orient"):
        CMesh(m.vertices, F)


def test_combinatorics_from_faces_alone(tmp_path: Path) -> None:
    """Shuffled vertices, faces and face start corners (as from any OBJ) give the same strips."""
    base = solver.knet(7, 6)
    rng = np.random.default_rng(5)
    perm = rng.permutation(base.n_vertices)
    inv = np.argsort(perm)
    F = inv[base.faces][rng.permutation(base.n_faces)]
    F = np.array([np.roll(f, int(rng.integers(4))) for f in F])
    p = tmp_path / "shuffled.obj"
    solver.write(CMesh(base.vertices[perm], F, base.normals[perm]), p)  # type: ignore[index]
    m = solver.read(p)
    assert m.lattice is not None
    assert sorted(len(s.vertices) for s in m.strips) == sorted(len(s.vertices) for s in base.strips)
    # each strip maps to a strip of the original mesh (as a vertex set)
    orig = {frozenset(s.vertices.tolist()) for s in base.strips}
    assert {frozenset(perm[s.vertices].tolist()) for s in m.strips} == orig
    assert m.diagonal_mesh(0).n_faces + m.diagonal_mesh(1).n_faces == len(m.interior_vertices)
    assert solver.check(m).is_cmesh
