"""The linear algebra of LM: normal equations, their factorisation and iterative refinement.

* :class:`NormalEquations`: the sparsity pattern of the upper triangle of
  J^T J over the free variables, built once from the terms' column arrays;
  every iteration refills its values with one ``bincount`` over precomputed
  positions (and the gradient J^T r with it).
* :class:`LinearSolver`: solves the damped system ``(J^T J + mu I) h = -J^T r``
  by a sparse Cholesky factorisation whose ordering and symbolic analysis are
  done once per solve, only the numeric factorisation being repeated, followed
  by iterative refinement. ``"auto"`` (the default) takes Intel MKL PARDISO
  (:mod:`solver.pardiso`: supernodal, multithreaded, METIS on supervariables)
  from :data:`PARDISO_MIN_UNKNOWNS` free unknowns on when pypardiso (MKL) is
  installed, and ``qdldl`` (AMD ordering, up-looking LDL^T, portable and
  single-threaded) below that or without MKL. ``"splu"`` (SuperLU with MMD on
  A^T + A, symmetric mode; re-analyses every time) is kept for comparison.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..energies import Residual
from ..errors import SolverError
from ..pardiso import PardisoCholesky, pardiso_available
from ..variables import Variables

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Blocks = Sequence[tuple[FloatArray, FloatArray]]

# "auto" takes PARDISO from this many free variables on (below, qdldl's simpler
# up-looking factorisation is as fast: 725 vertices, 4352 unknowns: 0.073 s vs 0.086 s
# per solve; 5000 vertices, 30k unknowns: 1.15 s vs 0.47 s)
PARDISO_MIN_UNKNOWNS = 10_000


# iterative refinement stops below this relative residual of the damped system; an
# LM step needs no more (refining to 1e-14 changed no iterate of the benchmark and
# cost 0.15 s of 0.56 s at 5k vertices, 2 s of 13 s at 50k)
REFINE_RTOL = 1e-10


def load_pardiso_early(linear_solver: str, n_vertices: int) -> None:
    """Load MKL (about 0.5 s, once per process) when "auto" or "pardiso" will want it.

    Called before a solve's clock starts; ``6 n`` estimates the unknowns
    (position and normal of every vertex).
    """
    if linear_solver in ("auto", "pardiso") and 6 * n_vertices >= PARDISO_MIN_UNKNOWNS:
        pardiso_available()


# ------------------------------------------------------------ normal equations
@dataclass(frozen=True)
class _BlockPattern:
    """Where one residual block's products go: the pairs ``(pi, pj)`` of its ``k`` columns.

    ``keep`` lists the columns that are free in some row (None: all); the pairs run
    over those only (a fixed l or kappa is a column of CLen and CAngle fixed in every
    row: its products would all be dropped). ``pidx`` selects the valid products
    (None: all), ``factor`` doubles the off-diagonal products of a variable met twice
    in one row (None: none),
    ``gidx``/``gcols`` select the valid gradient entries and their columns,
    ``count`` is the number of valid products.
    """

    pi: NDArray[np.intp]
    pj: NDArray[np.intp]
    keep: NDArray[np.intp] | None
    pidx: NDArray[np.intp] | None
    factor: FloatArray | None
    gidx: NDArray[np.intp] | None
    gcols: IntArray
    count: int


def _block_pattern(rc: IntArray, n: int) -> tuple[_BlockPattern, IntArray]:
    """The pattern of one block with reduced columns ``rc`` and its keys ``col * n + row``."""
    k = rc.shape[1]
    live = np.flatnonzero((rc >= 0).any(axis=0))
    keep = None if len(live) == k else live
    rk = rc if keep is None else rc[:, keep]
    # the pairs of the kept columns, in the same (i <= j) order as over all columns: the
    # valid products and their positions are those of the full pairing
    pi, pj = np.triu_indices(rk.shape[1])
    a, b = rk[:, pi], rk[:, pj]
    valid = (a >= 0) & (b >= 0)
    allv = bool(valid.all())
    lo = np.minimum(a, b)[valid]
    hi = np.maximum(a, b)[valid]
    factor = None
    dup = (pi != pj)[None, :] & (a == b) & valid
    if dup.any():  # the same variable twice in one row: J_i J_j counts twice on A_cc
        factor = np.where(dup, 2.0, 1.0)[valid]
    gvalid = rc >= 0
    gall = bool(gvalid.all())
    part = _BlockPattern(
        pi=pi,
        pj=pj,
        keep=keep,
        pidx=None if allv else np.flatnonzero(valid.reshape(-1)),
        factor=factor,
        gidx=None if gall else np.flatnonzero(gvalid.reshape(-1)),
        gcols=rc.reshape(-1) if gall else rc.reshape(-1)[gvalid.reshape(-1)],
        count=int(valid.sum()),
    )
    return part, hi * n + lo


class NormalEquations:
    """The fixed pattern of ``upper(J^T J)`` over the free variables, refilled per iteration.

    For a block with ``k`` columns per row, every row contributes the products
    ``J_i J_j`` (``i <= j``) to known positions of the CSC data array; the
    positions (``targets``) are computed once.

    Attributes
    ----------
    n : int
        Number of free variables.
    nnz : int
        Nonzeros of the upper triangle (the diagonal always present).
    indptr, indices : int32 arrays
        The CSC pattern of the upper triangle.
    diag : (n,) int
        Position of every diagonal entry in the data array.
    local : (n,) bool
        The unknowns coupled to few others (positions, normals, auxiliary
        vectors), not the global scalars whose rows touch every residual.
    """

    def __init__(self, residuals: Sequence[Residual], vars_: Variables) -> None:
        n = vars_.n_free
        self.n = n
        self.parts: list[_BlockPattern] = []
        self.rcols: list[IntArray] = []
        keys = [np.arange(n, dtype=np.int64) * (n + 1)]  # the diagonal, always present
        for res in residuals:
            c = res.cols
            rc = np.where(c >= 0, vars_.reduced[np.maximum(c, 0)], -1)
            self.rcols.append(rc)
            part, key = _block_pattern(rc, n)
            self.parts.append(part)
            keys.append(key)
        allkeys = np.concatenate(keys)
        uniq, inv = np.unique(allkeys, return_inverse=True)
        self.nnz = len(uniq)
        col = uniq // n
        row = uniq - col * n
        self.indices = row.astype(np.int32)
        self.indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(np.bincount(col, minlength=n), out=self.indptr[1:])
        self.diag = inv[:n]
        # unknowns coupled to a few others (positions, normals, ...), not the global
        # scalars whose rows touch every residual: their diagonal grows with the mesh
        degree = np.diff(self.indptr) + np.bincount(self.indices, minlength=n) - 1
        dense = degree > max(64.0, 10.0 * math.sqrt(n))
        self.local = ~dense if not dense.all() else np.ones(n, dtype=bool)
        self.targets = inv[n:].astype(np.int64)
        self._buf = np.empty(len(self.targets))

    def _gradient_part(
        self, part: _BlockPattern, r: FloatArray, J: FloatArray, w: float
    ) -> FloatArray:
        """``w J^T r`` of one block over the free variables."""
        gv = (J * r[:, None]).reshape(-1)
        if part.gidx is not None:
            gv = gv[part.gidx]
        g = w * np.bincount(part.gcols, weights=gv, minlength=self.n)
        return np.asarray(g, dtype=np.float64)

    def assemble(self, blocks: Blocks, weights: Sequence[float]) -> tuple[FloatArray, FloatArray]:
        """``(data, g)``: the CSC values of upper(J^T J) and the gradient J^T r (weighted)."""
        g = np.zeros(self.n)
        off = 0
        for part, (r, J), w in zip(self.parts, blocks, weights, strict=True):
            cnt = part.count
            seg = self._buf[off : off + cnt]
            off += cnt
            if w == 0.0 or cnt == 0:
                seg[:] = 0.0
                continue
            Jk = J if part.keep is None else J[:, part.keep]
            prod = Jk[:, part.pi] * Jk[:, part.pj]
            flat = prod.reshape(-1)
            if part.pidx is not None:
                flat = flat[part.pidx]
            if part.factor is not None:
                flat = flat * part.factor
            np.multiply(flat, w, out=seg)
            g += self._gradient_part(part, r, J, w)
        data = np.asarray(
            np.bincount(self.targets, weights=self._buf, minlength=self.nnz), dtype=np.float64
        )
        return data, g

    def gradient(
        self, blocks: Blocks, rs: Sequence[FloatArray], weights: Sequence[float]
    ) -> FloatArray:
        """``sum_t w_t J_t^T r_t`` for the Jacobians in ``blocks`` and other residuals ``rs``."""
        g = np.zeros(self.n)
        for part, (_, J), r, w in zip(self.parts, blocks, rs, weights, strict=True):
            if w == 0.0 or part.count == 0:
                continue
            g += self._gradient_part(part, r, J, w)
        return g

    def jvp(self, blocks: Blocks, h: FloatArray) -> list[FloatArray]:
        """``J_t h`` for every block (``h`` over the free variables)."""
        hp = np.append(h, 0.0)  # index -1 (fixed or padding) reads 0
        return [
            np.einsum("ij,ij->i", J, hp[rc]) for (_, J), rc in zip(blocks, self.rcols, strict=True)
        ]

    def matrix(self, data: FloatArray) -> sp.csc_matrix:
        """The upper triangle as a CSC matrix."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


# --------------------------------------------------------------- linear solves
def _symmetric_product(
    A: sp.csc_matrix, AT: sp.csc_matrix, dvec: FloatArray, v: FloatArray
) -> FloatArray:
    """``M v`` for the symmetric M whose upper triangle is ``A`` (diagonal ``dvec``)."""
    return np.asarray(A @ v + AT @ v - dvec * v)


def _choose(method: str, n: int) -> str:
    """The linear solver for ``n`` free unknowns: "auto" resolved, the name checked."""
    if method == "auto":
        big = n >= PARDISO_MIN_UNKNOWNS
        method = "pardiso" if big and pardiso_available() else "qdldl"
    if method not in ("pardiso", "qdldl", "splu"):
        raise SolverError(
            f"`linear_solver` must be 'auto', 'pardiso', 'qdldl' or 'splu', got {method!r}"
        )
    if method == "pardiso" and not pardiso_available():
        raise SolverError("`linear_solver='pardiso'` needs the package pypardiso (Intel MKL)")
    return method


class LinearSolver:
    """Solves ``(A + mu I) h = b`` for the fixed pattern, reusing analysis and factors.

    ``pardiso`` and ``qdldl``: the fill-reducing ordering and symbolic
    analysis happen at the first factorisation; later factorisations are
    numeric only (PARDISO phase 22, qdldl's ``update``), followed by up to
    two steps of iterative refinement. With ``reuse=True`` the last numeric
    factor also preconditions conjugate gradients on the next systems (J
    changes little between LM iterations); a new factorisation is made only
    when CG needs more than ``max_cg`` iterations to reach ``rtol``.
    """

    def __init__(
        self,
        ne: NormalEquations,
        method: str = "auto",
        reuse: bool = False,
        max_cg: int = 20,
    ) -> None:
        method = _choose(method, ne.n)
        self.ne = ne
        self.method = method
        self.reuse = reuse and method in ("qdldl", "pardiso")
        self.max_cg = max_cg
        self.refine = 2
        self._qd: Any = None
        self._pd: PardisoCholesky | None = None
        self._direct: Callable[[FloatArray], FloatArray] | None = None
        self.factorisations = 0
        self.cg_iterations = 0

    def restart(self) -> None:
        """Forget the last factor and the counters; keep the ordering and symbolic analysis.

        For the next solve on the same pattern (:class:`~solver.lm.cache.SolveCache`).
        """
        self._direct = None
        self.factorisations = 0
        self.cg_iterations = 0

    def _pcg(
        self, A: sp.csc_matrix, dvec: FloatArray, b: FloatArray, rtol: float
    ) -> FloatArray | None:
        """Preconditioned CG with the stale factor; None if it does not converge in time."""
        AT = A.T
        bn = float(np.linalg.norm(b))
        if bn == 0.0:
            return np.zeros_like(b)
        direct = self._direct
        assert direct is not None
        x = direct(b)
        r = b - _symmetric_product(A, AT, dvec, x)
        for k in range(self.max_cg):
            if float(np.linalg.norm(r)) <= rtol * bn:
                return x
            z = direct(r)
            if k == 0:
                p = z
                rz = float(np.dot(r, z))
            else:
                rz_new = float(np.dot(r, z))
                p = z + (rz_new / rz) * p
                rz = rz_new
            Ap = _symmetric_product(A, AT, dvec, p)
            pAp = float(np.dot(p, Ap))
            if not pAp > 0:
                return None
            a = rz / pAp
            x = x + a * p
            r = r - a * Ap
            self.cg_iterations += 1
        return x if float(np.linalg.norm(r)) <= rtol * bn else None

    def _refined(
        self,
        A: sp.csc_matrix,
        d: FloatArray,
        b: FloatArray,
        direct: Callable[[FloatArray], FloatArray],
    ) -> FloatArray:
        """``direct(b)`` with iterative refinement against the upper triangle ``A``.

        With little damping the systems are nearly singular (rigid motions, the
        C-mesh family's soft modes) and the factorisation loses digits.
        """
        h = direct(b)
        AT = A.T
        dvec = d[self.ne.diag]
        bn = float(np.linalg.norm(b))
        for _ in range(self.refine):
            res = b - _symmetric_product(A, AT, dvec, h)
            if not float(np.linalg.norm(res)) > REFINE_RTOL * bn:
                break
            h = h + direct(res)
        return h

    def resolve(self, b: FloatArray) -> FloatArray | None:
        """Solve with the last factorisation (no refinement); None if there is none."""
        return None if self._direct is None else self._direct(b)

    def solve(
        self,
        data: FloatArray,
        mu: float,
        b: FloatArray,
        rtol: float = 1e-2,
    ) -> FloatArray:
        """``h`` with ``(A + mu I) h = b``, A the matrix with upper-triangle values ``data``.

        Raises ``ArithmeticError``, ``ValueError`` or ``RuntimeError`` when the
        factorisation fails (not positive definite); LM then raises the damping.
        """
        d = data.copy()
        d[self.ne.diag] += mu
        A = self.ne.matrix(d)
        if self.reuse and self._direct is not None:
            h = self._pcg(A, d[self.ne.diag], b, rtol)
            if h is not None and np.all(np.isfinite(h)):
                return h
        self.factorisations += 1
        if self.method == "pardiso":
            return self._refined(A, d, b, self._factor_pardiso(d))
        if self.method == "qdldl":
            return self._refined(A, d, b, self._factor_qdldl(A))
        return np.asarray(self._factor_splu(A)(b), dtype=np.float64)

    def _factor_pardiso(self, d: FloatArray) -> Callable[[FloatArray], FloatArray]:
        """PARDISO's numeric factorisation (analysis at the first call); its solve."""
        if self._pd is None:
            self._pd = PardisoCholesky(self.ne.indptr, self.ne.indices)
        self._pd.factor(d)
        self._direct = self._pd.solve
        return self._pd.solve

    def _factor_qdldl(self, A: sp.csc_matrix) -> Callable[[FloatArray], FloatArray]:
        """qdldl's factorisation (AMD and symbolic analysis at the first call); its solve."""
        import qdldl

        if self._qd is None:
            self._qd = qdldl.Solver(A, upper=True)
        else:
            self._qd.update(A, upper=True)
        self._direct = self._qdldl_solve
        return self._qdldl_solve

    def _qdldl_solve(self, v: FloatArray) -> FloatArray:
        """Solve with qdldl's last factorisation."""
        return np.asarray(self._qd.solve(v), dtype=np.float64)

    def _factor_splu(self, A: sp.csc_matrix) -> Callable[[FloatArray], FloatArray]:
        """SuperLU of the full symmetric matrix (analysed every time); its solve."""
        from scipy.sparse.linalg import splu

        full = (A + sp.triu(A, k=1).T).tocsc()
        lu = splu(
            full,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        self._direct = lu.solve
        return lu.solve
