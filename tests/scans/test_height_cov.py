"""Correlated node heights in the propagated noise (scans.uncertainty, scans.stages.star_pairs).

The joint height fit couples a wall's two ends: their heights are anticorrelated. The
noise of an edge length and of a star's diameter then has cross terms, checked here
against Monte Carlo draws of heights with a known covariance (independent of the code
path: the lengths and diameters of the perturbed meshes are measured directly).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

import solver
from scans.stages import star_pairs
from scans.uncertainty import edge_noise_variance, star_noise_variance
from solver.geometry import edge_lengths, sphericity


def _setup():
    mesh = solver.demo_mesh()
    V, E, n = mesh.vertices, mesh.edges, mesh.n_vertices
    d = mesh.normals / np.linalg.norm(mesh.normals, axis=1, keepdims=True)
    A = sp.csr_matrix((np.ones(2 * len(E)), (E.ravel(), E[:, ::-1].ravel())), shape=(n, n))
    # K = s² (I + 0.2 A)⁻¹: neighbours anticorrelated (about -0.2), two apart positively,
    # as in the joint fit (its Hessian couples the two ends of each wall)
    s = 0.02
    K = s**2 * np.linalg.inv(np.eye(n) + 0.2 * A.toarray())
    return mesh, V, E, d, K


def _hcov(mesh, K):
    P = star_pairs(mesh)
    n = mesh.n_vertices
    vals = K[P[:, 0], P[:, 1]]
    return sp.csr_matrix(
        (np.concatenate([vals, vals]), (np.concatenate([P[:, 0], P[:, 1]]),
                                        np.concatenate([P[:, 1], P[:, 0]]))), shape=(n, n)
    )  # fmt: skip


def test_star_pairs_are_the_pairs_within_each_star():
    mesh = solver.demo_mesh()
    P = star_pairs(mesh)
    assert (P[:, 0] < P[:, 1]).all() and len(np.unique(P, axis=0)) == len(P)
    v = int(mesh.interior_vertices[0])
    members = [v] + [int(x) for x in mesh.stars[v] if x >= 0]
    want = {(min(a, b), max(a, b)) for a in members for b in members if a != b}
    assert want <= set(map(tuple, P.tolist()))
    edges = {tuple(sorted(e)) for e in mesh.edges.tolist()}
    assert edges <= set(map(tuple, P.tolist()))


def test_correlated_heights_match_monte_carlo_draws():
    mesh, V, E, d, K = _setup()
    rng = np.random.default_rng(3)
    draws = 6000
    H = rng.standard_normal((draws, len(V))) @ np.linalg.cholesky(K).T
    verts = mesh.interior_vertices
    L = np.empty((draws, len(E)))
    D = np.empty((draws, len(verts)))
    for k in range(draws):
        X = V + H[k][:, None] * d
        L[k] = edge_lengths(X, E)
        D[k] = sphericity(X, mesh.stars, verts, orient=d[verts])[0]
    cov = np.diag(K)[:, None, None] * np.einsum("ki,kj->kij", d, d)
    hcov = _hcov(mesh, K)
    ev = edge_noise_variance(V, cov, E, d, hcov)
    sv = star_noise_variance(V, cov, mesh.stars, verts, d[verts], dirs=d, hcov=hcov)
    ev0 = edge_noise_variance(V, cov, E)
    sv0 = star_noise_variance(V, cov, mesh.stars, verts, d[verts])
    # pooled over the edges and stars (the sampling error of one variance is 1.8 %)
    assert abs(ev.sum() / L.var(axis=0).sum() - 1) < 0.05
    assert abs(sv.sum() / D.var(axis=0).sum() - 1) < 0.08  # linearised max - min: 0.96
    # the independent-node propagation misses the cross terms (and this test would see
    # it): 1.34 and 0.65 of the drawn variances here
    assert abs(ev0.sum() / L.var(axis=0).sum() - 1) > 0.15
    assert abs(sv0.sum() / D.var(axis=0).sum() - 1) > 0.15
