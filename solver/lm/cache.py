"""What a sequence of solves with one sparsity pattern can share (continuation, §2.1).

A continuation (:mod:`solver.deploy_general`) solves hundreds of problems with the
same terms on the same mesh: only the values change (targets, the initial point),
never the columns the residuals touch. The pattern of upper(J^T J)
(:class:`~solver.lm.linalg.NormalEquations`: sorting every product to its position)
and the fill-reducing ordering with the symbolic factorisation (PARDISO phase 11,
qdldl's AMD) depend on those columns alone, and at 5,000 vertices they cost about
as much as two LM iterations. :class:`SolveCache` keeps them from one solve to the
next and checks, exactly, that the pattern is the same before it reuses them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..energies import Residual
from ..variables import Variables
from .linalg import LinearSolver, NormalEquations

log = logging.getLogger(__name__)

IntArray = NDArray[np.int64]


def reduced_columns(residuals: Sequence[Residual], vars_: Variables) -> list[IntArray]:
    """Each block's columns over the free variables (-1: fixed or padding)."""
    return [np.where(r.cols >= 0, vars_.reduced[np.maximum(r.cols, 0)], -1) for r in residuals]


class SolveCache:
    """The normal equations' pattern and the linear solver, kept across solves.

    Pass one instance to successive :func:`solver.solve` calls (``cache=``). A solve
    whose free variables and residual columns equal those of the cached pattern
    (compared exactly, array by array) reuses its :class:`NormalEquations` and the
    :class:`LinearSolver` with its ordering and symbolic analysis; any other
    pattern replaces the cached one. Results are the same as without the cache:
    only work that depends on the pattern alone is shared.

    Attributes
    ----------
    hits, misses : int
        Solves that reused the pattern, and solves that built a new one.
    """

    def __init__(self) -> None:
        self._key: tuple[int, str, bool, list[IntArray]] | None = None
        self._ne: NormalEquations | None = None
        self._lin: LinearSolver | None = None
        self.hits = 0
        self.misses = 0

    def _matches(self, n: int, method: str, reuse: bool, rcols: list[IntArray]) -> bool:
        if self._key is None:
            return False
        kn, km, kr, kc = self._key
        if (kn, km, kr, len(kc)) != (n, method, reuse, len(rcols)):
            return False
        pairs = zip(kc, rcols, strict=True)
        return all(a.shape == b.shape and np.array_equal(a, b) for a, b in pairs)

    def linear_algebra(
        self, residuals: Sequence[Residual], vars_: Variables, method: str, reuse: bool
    ) -> tuple[NormalEquations, LinearSolver]:
        """The pattern and the linear solver for ``residuals`` (cached ones if they match).

        Parameters
        ----------
        residuals : sequence of Residual
            The bound terms of the solve.
        vars_ : Variables
            Their frozen variable registry.
        method : str
            ``linear_solver`` of :class:`~solver.lm.options.LMOptions`.
        reuse : bool
            ``reuse_factor`` of the options.

        Returns
        -------
        ne : NormalEquations
        lin : LinearSolver
            Restarted (no factor of an earlier solve, counters at 0).
        """
        rcols = reduced_columns(residuals, vars_)
        if self._matches(vars_.n_free, method, reuse, rcols):
            assert self._ne is not None and self._lin is not None
            self.hits += 1
            self._lin.restart()
            return self._ne, self._lin
        self.misses += 1
        ne = NormalEquations(residuals, vars_)
        lin = LinearSolver(ne, method, reuse=reuse)
        self._key = (vars_.n_free, method, reuse, rcols)
        self._ne, self._lin = ne, lin
        log.debug("solve cache: new pattern (%d free unknowns, nnz %d)", ne.n, ne.nnz)
        return ne, lin
