"""SolveCache: a sequence of solves shares the pattern and the symbolic analysis, same results."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver.energies import CAngle, CLen, CNorm, Fair
from solver.lm import SolveCache
from solver.pardiso import PardisoCholesky, pardiso_available


def _perturbed(seed: int) -> solver.CMesh:
    m = solver.demo_mesh(8, 7)
    rng = np.random.default_rng(seed)
    V = m.vertices + rng.normal(size=m.vertices.shape) * 0.01 * 20.0
    N = np.asarray(m.normals) + rng.normal(size=m.vertices.shape) * 0.02
    return m.with_vertices(V).with_normals(N)


METHODS = ["qdldl", pytest.param("pardiso", marks=pytest.mark.skipif(
    not pardiso_available(), reason="needs pypardiso (MKL)"))]  # fmt: skip


@pytest.mark.parametrize("method", METHODS)
def test_cached_solves_equal_uncached_ones(method: str) -> None:
    cache = SolveCache()
    for seed in range(3):
        m = _perturbed(seed)
        a = solver.solve(m, linear_solver=method, fix_length=20.0)
        b = solver.solve(m, linear_solver=method, fix_length=20.0, cache=cache)
        assert a.status == b.status == 1
        np.testing.assert_array_equal(a.x, b.x)
        assert a.nit == b.nit
        assert a.factorisations == b.factorisations  # counted per solve, not per cache
    assert (cache.hits, cache.misses) == (2, 1)


def test_another_pattern_is_not_reused() -> None:
    cache = SolveCache()
    m = _perturbed(0)
    terms = [CLen(), CNorm(), CAngle()]
    solver.solve(m, terms, cache=cache)
    # a term more, and fixed vertices: other columns, other free variables
    c = solver.solve(m, [*terms, Fair(1e-4)], cache=cache)
    d = solver.solve(m, terms, fixed_vertices=[0, 1, 2], cache=cache)
    e = solver.solve(m, terms, fixed_vertices=[0, 1, 2], cache=cache)
    assert (cache.hits, cache.misses) == (1, 3)
    np.testing.assert_array_equal(c.x, solver.solve(m, [*terms, Fair(1e-4)]).x)
    np.testing.assert_array_equal(d.x, e.x)
    np.testing.assert_array_equal(d.mesh.vertices[:3], m.vertices[:3])


@pytest.mark.skipif(not pardiso_available(), reason="needs pypardiso (MKL)")
def test_pardiso_analyses_once_per_pattern(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    orig = PardisoCholesky.analyse

    def counted(self: PardisoCholesky) -> None:
        calls.append(self.n)
        orig(self)

    monkeypatch.setattr(PardisoCholesky, "analyse", counted)
    cache = SolveCache()
    for seed in range(3):
        solver.solve(_perturbed(seed), linear_solver="pardiso", cache=cache)
    assert len(calls) == 1
    for seed in range(2):
        solver.solve(_perturbed(seed), linear_solver="pardiso")
    assert len(calls) == 3


@pytest.mark.parametrize("fixed", [False, True])
def test_normal_equations_equal_the_dense_product(fixed: bool) -> None:
    # with l and R fixed, CLen's and CAngle's columns of l and kappa are fixed in every
    # row: the pattern leaves them out of its products; the values must not change
    from solver.lm import NormalEquations, build_problem

    m = _perturbed(3)
    kw = {"fix_length": 20.0, "fix_radius": 100.0} if fixed else {}
    prob = build_problem(m, [CLen(), CNorm(), CAngle(), Fair(0.1)], fixed_vertices=[0, 5], **kw)
    x = prob.vars.x0 + np.random.default_rng(1).normal(size=prob.vars.size) * 1e-3
    blocks = prob.evaluate(x)
    w = [1.0, 0.5, 2.0, 0.1]
    ne = NormalEquations(prob.residuals, prob.vars)
    data, g = ne.assemble(blocks, w)
    free = prob.vars.free
    A = np.zeros((len(free), len(free)))
    gd = np.zeros(len(free))
    for res, wi in zip(prob.residuals, w, strict=True):
        r, J = res.sparse(x, prob.vars.size)
        Jf = J.toarray()[:, free]  # type: ignore[attr-defined]
        A += wi * Jf.T @ Jf
        gd += wi * Jf.T @ r
    U = ne.matrix(data).toarray()
    np.testing.assert_allclose(np.triu(U), np.triu(A), rtol=1e-12, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(g, gd, rtol=1e-12, atol=1e-12 * np.abs(gd).max())
    if fixed:
        assert any(p.keep is not None for p in ne.parts)  # the fixed columns were left out
