"""Every term's analytic Jacobian against central finite differences, and closed-form values."""

from __future__ import annotations

import math

import numpy as np
import pytest

import solver
from solver.energies import (
    CAngle,
    CLen,
    CNorm,
    Fair,
    LengthRatio,
    Pos,
    Prox,
    Schedule,
    Stiff,
    Twist,
    ZeroTorsion,
    hex_fair_quads,
    parse_weight,
    polyline_triples,
)
from solver.errors import SolverError
from solver.lm import build_problem
from solver.proximity import TriangleMesh, closest_on_triangles, triangulate


def _perturbed(mesh: solver.CMesh, seed: int = 0, eps: float = 0.05) -> solver.CMesh:
    rng = np.random.default_rng(seed)
    l = float(
        np.linalg.norm(
            mesh.vertices[mesh.edges[:, 1]] - mesh.vertices[mesh.edges[:, 0]], axis=1
        ).mean()
    )
    V = mesh.vertices + rng.normal(size=mesh.vertices.shape) * eps * l
    N = mesh.normals + rng.normal(size=mesh.normals.shape) * eps
    return mesh.with_vertices(V).with_normals(N)


def _fd_check(prob, seed: int = 1) -> None:
    rng = np.random.default_rng(seed)
    x = prob.vars.x0 + rng.normal(size=prob.vars.size) * 1e-2
    n = prob.vars.size
    for res in prob.residuals:
        if res.update is not None:
            res.update(x)
        r, J = res.sparse(x, n)
        Jd = J.toarray()
        h = 1e-6
        cols = np.unique(res.cols[res.cols >= 0])
        for c in cols:
            xp, xm = x.copy(), x.copy()
            xp[c] += h
            xm[c] -= h
            fd = (res.evaluate(xp)[0] - res.evaluate(xm)[0]) / (2 * h)
            np.testing.assert_allclose(
                Jd[:, c], fd, rtol=1e-6, atol=1e-7, err_msg=f"{res.name} col {c}"
            )
        # and no entries outside the declared columns
        outside = np.setdiff1d(np.arange(n), cols)
        assert not np.any(Jd[:, outside])


@pytest.fixture(scope="module")
def quad() -> solver.CMesh:
    return _perturbed(solver.demo_mesh(6, 5))


@pytest.fixture(scope="module")
def hexm() -> solver.CMesh:
    return _perturbed(solver.brickwall(solver.demo_mesh(8, 7)))


def test_jacobians_quad(quad: solver.CMesh) -> None:
    ref = triangulate(quad.vertices + 3.0 * np.asarray(quad.normals), quad.faces)
    target = solver.demo_mesh(6, 5)
    terms = [
        CLen(),
        CNorm(),
        CAngle(),
        Fair(0.1),
        Pos(0.1, vertices=[0, 3]),
        Prox(0.1, reference=ref),
        Twist(0.1),
        Twist(0.1, target=target, name="twist2"),
        Stiff(0.1, target=target),
        ZeroTorsion(edges=[0, 4, 7]),
    ]
    _fd_check(build_problem(quad, terms))


def test_jacobians_hex_two_classes(hexm: solver.CMesh) -> None:
    cls = (hexm.edge_family == 0).astype(np.int64)
    terms = [CLen(), CNorm(), CAngle(), Fair(0.5), LengthRatio(1.0, alpha=1.5), ZeroTorsion()]
    _fd_check(build_problem(hexm, terms, edge_classes=cls))


def test_closed_forms_on_exact_cmesh() -> None:
    m = solver.demo_mesh(8, 6)
    prob = build_problem(m, [CLen(), CNorm(), CAngle()])
    x = prob.vars.x0
    for res in prob.residuals:
        r, _ = res.evaluate(x)
        assert np.max(np.abs(r)) < 1e-9, res.name
    # kappa is 1 / 2R in internal units (lengths / scale)
    R = m.metadata["construction"]["radius"]
    kap = abs(prob.vars.get(x, "kappa")[0]) / prob.scale
    assert kap == pytest.approx(1 / (2 * R), rel=1e-9)


def test_fair_is_zero_on_a_straight_grid_and_symmetric_hexes() -> None:
    # straight, evenly spaced polylines: u - 2v + w = 0
    i, j = np.meshgrid(np.arange(5), np.arange(4), indexing="ij")
    V = np.stack([i.ravel() * 2.0, j.ravel() * 3.0, 0 * i.ravel()], 1).astype(float)
    from solver.constructions import grid_faces

    g = solver.CMesh(V, grid_faces(5, 4), np.tile([0, 0, 1.0], (20, 1)))
    assert len(polyline_triples(g)) == 5 * 2 + 4 * 3
    prob = build_problem(g, [Fair()])
    r, _ = prob.residuals[0].evaluate(prob.vars.x0)
    assert np.max(np.abs(r)) < 1e-12
    # a brick wall of a planar grid is point-symmetric about every edge midpoint
    hw = solver.brickwall(g)
    q = hex_fair_quads(hw)
    assert len(q) > 0
    P = hw.vertices
    np.testing.assert_allclose(P[q[:, 0]] + P[q[:, 1]], P[q[:, 2]] + P[q[:, 3]], atol=1e-12)


def test_schedule_and_parse() -> None:
    s = Schedule(0.01, 0.0, iterations=4)
    assert [s.at(k) for k in range(6)] == [0.01, 0.005, 0.0025, 0.00125, 0.0, 0.0]
    lin = Schedule(1.0, 0.0, iterations=4, kind="linear")
    assert [lin.at(k) for k in range(5)] == [1.0, 0.75, 0.5, 0.25, 0.0]
    assert parse_weight("0.5") == 0.5
    assert parse_weight("0.01->0@20") == Schedule(0.01, 0.0, 20)
    with pytest.raises(SolverError):
        parse_weight("fast")
    with pytest.raises(SolverError):
        parse_weight("-1")


def test_closest_point_on_triangles_exact() -> None:
    T = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=float)
    Q = np.array([[0.2, 0.2, 5.0], [2.0, 0.0, 1.0], [-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]])
    cp = closest_on_triangles(Q, np.repeat(T, 4, axis=0))
    np.testing.assert_allclose(cp, [[0.2, 0.2, 0], [1, 0, 0], [0, 0, 0], [0.5, 0.5, 0]], atol=1e-15)
    # a sphere of triangles: closest points lie within the chord sag of the sphere
    rng = np.random.default_rng(3)
    u, v = np.meshgrid(np.linspace(0.1, math.pi - 0.1, 30), np.linspace(0, 2 * math.pi, 40))
    S = np.stack([np.sin(u) * np.cos(v), np.sin(u) * np.sin(v), np.cos(u)], -1).reshape(-1, 3)
    from scipy.spatial import ConvexHull

    hull = ConvexHull(S)
    ref = TriangleMesh(S, hull.simplices)
    Q = rng.normal(size=(200, 3))
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True) * rng.uniform(0.5, 2, (200, 1))
    pts, nrm, tri = ref.closest_points(Q)
    # brute force over all triangles
    allT = ref.vertices[ref.triangles]
    for q in range(0, 200, 17):
        c = closest_on_triangles(np.repeat(Q[q : q + 1], len(allT), 0), allT)
        d = np.linalg.norm(c - Q[q], axis=1).min()
        assert np.linalg.norm(pts[q] - Q[q]) == pytest.approx(d, abs=1e-12)


def test_bad_reference_and_terms() -> None:
    with pytest.raises(SolverError, match="triangle"):
        TriangleMesh(np.zeros((4, 3)), np.array([[0, 1, 2, 3]]))
    m = solver.demo_mesh(5, 5)
    with pytest.raises(SolverError, match="reference"):
        build_problem(m, [Prox(1.0)])
    with pytest.raises(SolverError, match="unique"):
        build_problem(m, [CLen(), CLen()])
    with pytest.raises(SolverError, match="weight"):
        CLen(weight=-1.0)
