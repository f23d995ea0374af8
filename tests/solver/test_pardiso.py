"""The PARDISO Cholesky wrapper against an independent dense solve."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver.pardiso import PardisoCholesky, pardiso_available

pytestmark = pytest.mark.skipif(not pardiso_available(), reason="pypardiso (MKL) not installed")


def _spd(n: int, seed: int) -> sp.csc_matrix:
    """A sparse SPD matrix: a 2D grid Laplacian plus a random sparse J^T J and a dense last row."""
    rng = np.random.default_rng(seed)
    k = int(np.sqrt(n))
    lap1 = sp.diags([-np.ones(k - 1), 2 * np.ones(k), -np.ones(k - 1)], [-1, 0, 1])
    L = sp.kronsum(lap1, lap1).tocsc()
    m = L.shape[0]
    J = sp.random(3 * m, m, density=3.0 / m, random_state=seed, format="csc")
    g = sp.csc_matrix(rng.random((1, m)) * 1e-2)  # a global variable couples every row
    return sp.csc_matrix(L + J.T @ J + g.T @ g + 1e-3 * sp.eye(m))


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_dense_solve(seed: int) -> None:
    A = _spd(400, seed)
    U = sp.triu(A).tocsc()
    U.sort_indices()
    ch = PardisoCholesky(U.indptr, U.indices)
    rng = np.random.default_rng(seed + 10)
    dense = A.toarray()
    for _ in range(2):  # refactor with new values, same pattern
        data = U.data * (1.0 + 0.1 * rng.random(len(U.data)))
        Ud = sp.csc_matrix((data, U.indices, U.indptr), shape=U.shape)
        dense = (Ud + sp.triu(Ud, 1).T).toarray()
        ch.factor(data)
        b = rng.normal(size=A.shape[0])
        x = ch.solve(b)
        np.testing.assert_allclose(x, np.linalg.solve(dense, b), rtol=1e-9, atol=1e-12)
    assert ch.nnz_factor >= U.nnz


def test_indefinite_matrix_raises_arithmetic_error() -> None:
    A = sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))  # eigenvalues 3 and -1
    U = sp.triu(A).tocsc()
    ch = PardisoCholesky(U.indptr, U.indices)
    with pytest.raises(ArithmeticError, match="PARDISO"):
        ch.factor(U.data)
    with pytest.raises(ArithmeticError):
        ch.solve(np.ones(2))


def test_compressed_ordering_keeps_supervariables_together_and_dense_last() -> None:
    from solver.pardiso import _metis_order, compressed_ordering

    # a 30 x 30 grid of "vertices" with 4 unknowns each, plus 2 global unknowns
    k, b = 30, 4
    lap1 = sp.diags([-np.ones(k - 1), 2 * np.ones(k), -np.ones(k - 1)], [-1, 0, 1])
    G = sp.kronsum(lap1, lap1)
    A = sp.kron(G, np.ones((b, b))).tocsc()
    m = A.shape[0]
    rng = np.random.default_rng(3)
    shuffle = rng.permutation(m)  # supervariables need not be contiguous in the input
    A = A[shuffle][:, shuffle]
    g = sp.csc_matrix(np.ones((2, m)))
    A = sp.bmat([[A, g.T], [g, sp.eye(2)]]).tocsc()
    U = sp.triu(A).tocsc()
    U.sort_indices()
    perm = compressed_ordering(U.indptr, U.indices, _metis_order)
    n = A.shape[0]
    assert np.array_equal(np.sort(perm), np.arange(n))
    assert set(perm[-2:].tolist()) == {n - 2, n - 1}  # the dense globals last
    vertex_of = np.empty(m, dtype=np.int64)
    vertex_of[np.argsort(shuffle)] = np.arange(m) // b  # variable -> its grid vertex
    runs = vertex_of[perm[:-2]].reshape(-1, b)
    assert np.all(runs == runs[:, :1])  # each vertex's unknowns are consecutive


def test_large_pattern_solves_with_the_compressed_order() -> None:
    A = _spd(2500, 4)
    U = sp.triu(A).tocsc()
    U.sort_indices()
    ch = PardisoCholesky(U.indptr, U.indices)
    ch.factor(U.data)
    b = np.random.default_rng(5).normal(size=A.shape[0])
    x = ch.solve(b)
    assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b)
