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
