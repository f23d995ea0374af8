"""Sparse Levenberg-Marquardt for C-mesh problems (§2.1 "Optimization"; Nocedal & Wright, Ch. 10).

:func:`solve` minimises ``0.5 * sum_t w_t |r_t(x)|^2`` over the free variables.

* The sparsity pattern of the upper triangle of J^T J is built once from the
  terms' column arrays (:class:`NormalEquations`); each iteration refills its
  values with one ``bincount`` and adds the damping to the diagonal.
* The damped system ``(J^T J + mu I) h = -J^T r`` is solved by an LDL^T
  factorisation (``qdldl``): the AMD ordering and symbolic analysis are done
  once, later iterations call ``update`` (numeric factorisation only).
  ``linear_solver="splu"`` (SuperLU with MMD on A^T + A, symmetric mode) is kept
  for comparison; it re-analyses every time.
* Damping follows Nielsen (1999): ``mu`` shrinks by ``max(1/3, 1 - (2 rho - 1)^3)``
  on success and doubles (then quadruples...) on failure, ``rho`` being the
  gain ratio of actual to predicted decrease.
* Weights may follow a :class:`~solver.energies.Schedule` (Table 2's "→ 0").
  Reference closest points (``prox``) are recomputed at every iteration.

Termination statuses (:data:`STATUS_MESSAGES`) follow ``scipy.optimize.least_squares``:
positive means a convergence test passed, 0 the iteration limit, negative an
interruption or failure.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import threadpool_info, threadpool_limits

from .energies import CAngle, CLen, CNorm, Context, Pos, Residual, Schedule, Term, weight_at
from .errors import MeshError, SolverError
from .geometry import estimate_normals, normalize
from .mesh import CMesh
from .pardiso import PardisoCholesky, pardiso_available
from .progress import progress
from .variables import Variables

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

STATUS_MESSAGES: dict[int, str] = {
    -4: "the mesh collapsed (the edge length went to 0): fix the length (fix_length) or add "
    "proximity or position terms to anchor the scale",
    -3: "the linear systems could not be solved (the damping grew without bound)",
    -2: "numerical failure: residuals became NaN or infinite",
    -1: "stopped by the callback",
    0: "the maximum number of iterations was reached",
    1: "converged: every constraint is satisfied within ctol",
    2: "converged: the relative cost reduction is below ftol",
    3: "converged: the step is below xtol",
    4: "converged: the gradient is below gtol",
    5: "stationary, but the constraints are violated beyond ctol: they cannot all be met "
    "(e.g. a fixed length contradicts fixed vertices, or a soft term with a non-zero final "
    "weight pulls against them)",
}


#: the smallest factor by which a very successful step shrinks the damping (Nielsen uses 1/3)
MU_SHRINK = 0.1


# -------------------------------------------------------------------- problem
@dataclass
class Problem:
    """A bound problem: variables, residual blocks and the scale of the internal units."""

    mesh: CMesh
    vars: Variables
    residuals: list[Residual]
    scale: float
    edge_class: IntArray
    normals_estimated: bool
    kappa_sign: float

    def evaluate(self, x: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
        return [res.evaluate(x) for res in self.residuals]


def _edge_classes(mesh: CMesh, edge_classes: ArrayLike | None) -> IntArray:
    ne = len(mesh.edges)
    if edge_classes is None:
        return np.zeros(ne, dtype=np.int64)
    c = np.asarray(edge_classes)
    if c.shape != (ne,) or not np.issubdtype(c.dtype, np.integer) or (len(c) and c.min() < 0):
        raise SolverError(f"`edge_classes` must be ({ne},) non-negative integers, got {c.shape}")
    used = np.unique(c)
    if not np.array_equal(used, np.arange(len(used))):
        raise SolverError(f"`edge_classes` must use every class 0..k-1, got {used.tolist()}")
    return c.astype(np.int64)


def build_problem(
    mesh: CMesh,
    terms: Sequence[Term],
    *,
    fix_length: float | Sequence[float] | None = None,
    fix_radius: float | None = None,
    edge_classes: ArrayLike | None = None,
    fixed_vertices: ArrayLike | None = None,
) -> Problem:
    """Set up variables ``X, N, [m], l, kappa`` and bind ``terms`` (see :func:`solve`)."""
    if not isinstance(mesh, CMesh):
        raise SolverError(f"`mesh` must be a CMesh, got {type(mesh).__name__}")
    terms = list(terms)
    for t in terms:
        if not isinstance(t, Term):
            raise SolverError(f"terms must be solver.energies.Term instances, got {t!r}")
    names = [t.name for t in terms]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SolverError(f"term names must be unique; repeated: {', '.join(sorted(dup))}")
    V = mesh.vertices
    E = mesh.edges
    estimated = mesh.normals is None
    if estimated:
        try:
            N = estimate_normals(V, mesh.faces, mesh.stars)
        except MeshError as exc:
            raise SolverError(
                f"the input has no normals and they cannot be estimated: {exc}"
            ) from None
    else:
        N = normalize(np.asarray(mesh.normals))
    L2 = np.sum((V[E[:, 1]] - V[E[:, 0]]) ** 2, axis=1)
    scale = float(np.sqrt(L2.mean()))
    if not (math.isfinite(scale) and scale > 0):
        raise SolverError("the mesh has zero (or non-finite) edge lengths")
    cls = _edge_classes(mesh, edge_classes)
    ncls = int(cls.max()) + 1 if len(cls) else 1
    X0 = V / scale
    ctx = Context(mesh, Variables(), scale, cls, X0, N)
    ctx.vars.add("X", X0)
    ctx.vars.add("N", N)
    if fixed_vertices is not None:
        Pos(weight=0.0, vertices=fixed_vertices, hard=True, name="_fixed").declare(ctx)
    for t in terms:
        t.declare(ctx)
    # globals last: their dense rows and columns of J^T J come at the end
    l0 = np.sqrt(np.bincount(cls, weights=L2, minlength=ncls) / np.bincount(cls, minlength=ncls))
    l0 = l0 / scale
    fixed_l = False
    if fix_length is not None:
        fl = np.atleast_1d(np.asarray(fix_length, dtype=np.float64))
        if fl.shape not in ((1,), (ncls,)) or not np.all(np.isfinite(fl)) or np.any(fl <= 0):
            raise SolverError(
                f"`fix_length` must be a positive length (or one per edge class, {ncls}), "
                f"got {fix_length!r}"
            )
        l0 = np.broadcast_to(fl / scale, (ncls,)).copy()
        fixed_l = True
    ctx.vars.add("l", l0, fixed=fixed_l)
    # kappa = 1/2R from the mean of <w - v, n(v)> against kappa l^2 (least squares)
    Xd = X0[E[:, 1]] - X0[E[:, 0]]
    a = np.concatenate(
        [np.einsum("ij,ij->i", Xd, N[E[:, 0]]), -np.einsum("ij,ij->i", Xd, N[E[:, 1]])]
    )
    lc2 = np.concatenate([l0[cls], l0[cls]]) ** 2
    kappa0 = float(np.dot(a, lc2) / np.dot(lc2, lc2))
    sign = -1.0 if kappa0 < 0 else 1.0
    fixed_k = False
    if fix_radius is not None:
        if not (isinstance(fix_radius, (int, float)) and fix_radius > 0):
            raise SolverError(f"`fix_radius` must be a positive radius or inf, got {fix_radius!r}")
        # the sign follows the input: normals pointing away from the sphere centres give kappa < 0
        kappa0 = 0.0 if math.isinf(fix_radius) else sign * scale / (2.0 * float(fix_radius))
        fixed_k = True
    ctx.vars.add("kappa", [kappa0], fixed=fixed_k)
    ctx.vars.freeze()
    residuals = [t.bind(ctx) for t in terms]
    for res in residuals:
        if res.cols.ndim != 2 or res.cols.dtype != np.int64:
            raise SolverError(f"term {res.name!r} returned a malformed column array")
    return Problem(mesh, ctx.vars, residuals, scale, cls, estimated, sign)


# ------------------------------------------------------------ normal equations
class NormalEquations:
    """The fixed pattern of ``upper(J^T J)`` over the free variables, refilled per iteration.

    For a block with ``k`` columns per row, every row contributes the products
    ``J_i J_j`` (``i <= j``) to known positions of the CSC data array; the
    positions (``targets``) are computed once.
    """

    def __init__(self, residuals: Sequence[Residual], vars_: Variables) -> None:
        n = vars_.n_free
        self.n = n
        self.parts: list[dict[str, Any]] = []
        self.rcols: list[IntArray] = []
        keys = [np.arange(n, dtype=np.int64) * (n + 1)]  # the diagonal, always present
        for res in residuals:
            c = res.cols
            rc = np.where(c >= 0, vars_.reduced[np.maximum(c, 0)], -1)
            self.rcols.append(rc)
            k = rc.shape[1]
            pi, pj = np.triu_indices(k)
            a, b = rc[:, pi], rc[:, pj]
            valid = (a >= 0) & (b >= 0)
            allv = bool(valid.all())
            lo = np.minimum(a, b)[valid]
            hi = np.maximum(a, b)[valid]
            keys.append(hi * n + lo)
            factor = None
            dup = (pi != pj)[None, :] & (a == b) & valid
            if dup.any():  # the same variable twice in one row: J_i J_j counts twice on A_cc
                factor = np.where(dup, 2.0, 1.0)[valid]
            gvalid = rc >= 0
            gall = bool(gvalid.all())
            self.parts.append(
                {
                    "pi": pi,
                    "pj": pj,
                    "pidx": None if allv else np.flatnonzero(valid.reshape(-1)),
                    "factor": factor,
                    "gidx": None if gall else np.flatnonzero(gvalid.reshape(-1)),
                    "gcols": rc.reshape(-1) if gall else rc.reshape(-1)[gvalid.reshape(-1)],
                    "count": int(valid.sum()),
                }
            )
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

    def assemble(
        self, blocks: Sequence[tuple[FloatArray, FloatArray]], weights: Sequence[float]
    ) -> tuple[FloatArray, FloatArray]:
        """``(data, g)``: the CSC values of upper(J^T J) and the gradient J^T r (weighted)."""
        g = np.zeros(self.n)
        off = 0
        for part, (r, J), w in zip(self.parts, blocks, weights, strict=True):
            cnt = part["count"]
            seg = self._buf[off : off + cnt]
            off += cnt
            if w == 0.0 or cnt == 0:
                seg[:] = 0.0
                continue
            prod = J[:, part["pi"]] * J[:, part["pj"]]
            flat = prod.reshape(-1)
            if part["pidx"] is not None:
                flat = flat[part["pidx"]]
            if part["factor"] is not None:
                flat = flat * part["factor"]
            np.multiply(flat, w, out=seg)
            gv = (J * r[:, None]).reshape(-1)
            if part["gidx"] is not None:
                gv = gv[part["gidx"]]
            g += w * np.bincount(part["gcols"], weights=gv, minlength=self.n)
        data = np.asarray(
            np.bincount(self.targets, weights=self._buf, minlength=self.nnz), dtype=np.float64
        )
        return data, g

    def gradient(
        self,
        blocks: Sequence[tuple[FloatArray, FloatArray]],
        rs: Sequence[FloatArray],
        weights: Sequence[float],
    ) -> FloatArray:
        """``sum_t w_t J_t^T r_t`` for the Jacobians in ``blocks`` and other residuals ``rs``."""
        g = np.zeros(self.n)
        for part, (_, J), r, w in zip(self.parts, blocks, rs, weights, strict=True):
            if w == 0.0 or part["count"] == 0:
                continue
            gv = (J * r[:, None]).reshape(-1)
            if part["gidx"] is not None:
                gv = gv[part["gidx"]]
            g += w * np.bincount(part["gcols"], weights=gv, minlength=self.n)
        return g

    def jvp(
        self, blocks: Sequence[tuple[FloatArray, FloatArray]], h: FloatArray
    ) -> list[FloatArray]:
        """``J_t h`` for every block (``h`` over the free variables)."""
        hp = np.append(h, 0.0)  # index -1 (fixed or padding) reads 0
        return [
            np.einsum("ij,ij->i", J, hp[rc]) for (_, J), rc in zip(blocks, self.rcols, strict=True)
        ]

    def matrix(self, data: FloatArray) -> sp.csc_matrix:
        """The upper triangle as a CSC matrix."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


# "auto" takes PARDISO from this many free variables on (below, qdldl's simpler
# up-looking factorisation is as fast: 725 vertices, 4352 unknowns: 0.073 s vs 0.086 s
# per solve; 5000 vertices, 30k unknowns: 1.15 s vs 0.47 s)
PARDISO_MIN_UNKNOWNS = 10_000


# iterative refinement stops below this relative residual of the damped system; an
# LM step needs no more (refining to 1e-14 changed no iterate of the benchmark and
# cost 0.15 s of 0.56 s at 5k vertices, 2 s of 13 s at 50k)
REFINE_RTOL = 1e-10


class LinearSolver:
    """Solves ``(A + mu I) h = b`` for the fixed pattern, reusing analysis and factors.

    ``qdldl``: the AMD ordering and symbolic analysis happen at the first
    factorisation; later factorisations call ``update`` (numeric only). With
    ``reuse=True`` the last numeric factor also preconditions conjugate
    gradients on the next systems (J changes little between LM iterations);
    a new factorisation is made only when CG needs more than ``max_cg``
    iterations to reach ``rtol``.
    """

    def __init__(
        self,
        ne: NormalEquations,
        method: str = "auto",
        reuse: bool = False,
        max_cg: int = 20,
    ) -> None:
        if method == "auto":
            big = ne.n >= PARDISO_MIN_UNKNOWNS
            method = "pardiso" if big and pardiso_available() else "qdldl"
        if method not in ("pardiso", "qdldl", "splu"):
            raise SolverError(
                f"`linear_solver` must be 'auto', 'pardiso', 'qdldl' or 'splu', got {method!r}"
            )
        if method == "pardiso" and not pardiso_available():
            raise SolverError("`linear_solver='pardiso'` needs the package pypardiso (Intel MKL)")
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

    def _pcg(
        self, A: sp.csc_matrix, dvec: FloatArray, b: FloatArray, rtol: float
    ) -> FloatArray | None:
        """Preconditioned CG with the stale factor; None if it does not converge in time."""
        AT = A.T

        def mv(v: FloatArray) -> FloatArray:
            return np.asarray(A @ v + AT @ v - dvec * v)

        bn = float(np.linalg.norm(b))
        if bn == 0.0:
            return np.zeros_like(b)
        direct = self._direct
        assert direct is not None
        x = direct(b)
        r = b - mv(x)
        for _ in range(self.max_cg):
            if float(np.linalg.norm(r)) <= rtol * bn:
                return x
            z = direct(r)
            if _ == 0:
                p = z
                rz = float(np.dot(r, z))
            else:
                rz_new = float(np.dot(r, z))
                p = z + (rz_new / rz) * p
                rz = rz_new
            Ap = mv(p)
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
            res = b - (A @ h + AT @ h - dvec * h)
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
        d = data.copy()
        d[self.ne.diag] += mu
        A = self.ne.matrix(d)
        if self.reuse and self._direct is not None:
            h = self._pcg(A, d[self.ne.diag], b, rtol)
            if h is not None and np.all(np.isfinite(h)):
                return h
        if self.method == "pardiso":
            if self._pd is None:
                self._pd = PardisoCholesky(self.ne.indptr, self.ne.indices)
            self.factorisations += 1
            pd = self._pd
            pd.factor(d)
            self._direct = pd.solve
            return self._refined(A, d, b, pd.solve)
        if self.method == "qdldl":
            import qdldl

            self.factorisations += 1
            if self._qd is None:
                self._qd = qdldl.Solver(A, upper=True)
            else:
                self._qd.update(A, upper=True)
            qd = self._qd

            def direct(v: FloatArray) -> FloatArray:
                return np.asarray(qd.solve(v), dtype=np.float64)

            self._direct = direct
            return self._refined(A, d, b, direct)
        from scipy.sparse.linalg import splu

        self.factorisations += 1
        full = (A + sp.triu(A, k=1).T).tocsc()
        lu = splu(
            full,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        self._direct = lu.solve
        return np.asarray(lu.solve(b), dtype=np.float64)


# --------------------------------------------------------------------- result
@dataclass(frozen=True)
class SolveResult:
    """The outcome of :func:`solve` (compare ``scipy.optimize.OptimizeResult``).

    Attributes
    ----------
    x : (size,) float64
        All variables in internal units (lengths divided by ``scale``); use
        :meth:`get` for a named block in mesh units.
    cost : float
        ``0.5 * sum_t w_t |r_t|^2`` with the final weights.
    nit, nfev : int
        Iterations (accepted or final steps) and residual evaluations.
    status, message, success
        See :data:`STATUS_MESSAGES`.
    costs : dict
        Per-term cost with the final weights.
    violations : dict
        Per-term max |r| (dimensionless: c_len / s^2, c_angle / s, ...), all terms.
    max_violation : float
        Max of ``violations`` over the constraint terms.
    weights : dict
        The weights in effect at the end.
    time_s : float
        Wall time of the optimisation (set-up included, no file I/O).
    history : tuple of dict
        Per iteration: ``it, cost, max_violation, mu, step, accepted``.
    """

    x: FloatArray
    cost: float
    nit: int
    nfev: int
    status: int
    message: str
    success: bool
    costs: dict[str, float]
    violations: dict[str, float]
    max_violation: float
    weights: dict[str, float]
    time_s: float
    history: tuple[dict[str, float], ...]
    problem: Problem = field(repr=False)
    factorisations: int = 0
    cg_iterations: int = 0

    def get(self, name: str) -> FloatArray:
        """Block ``name`` in mesh units (``X``, ``l`` in the mesh's unit, ``kappa`` in 1/unit)."""
        v = self.problem.vars.get(self.x, name).copy()
        s = self.problem.scale
        if name in ("X", "l"):
            return v * s
        if name == "kappa":
            return v / s
        return v

    @property
    def length(self) -> tuple[float, ...]:
        """Edge length l of each edge class, in mesh units."""
        return tuple(float(v) for v in self.get("l"))

    @property
    def radius(self) -> float | None:
        """Sphere radius R = 1 / (2 |kappa|) in mesh units; None for straight collapse."""
        k = abs(float(self.get("kappa")[0]))
        return None if k < 1e-300 or 1.0 / (2 * k) > 1e300 else 1.0 / (2 * k)

    @cached_property
    def mesh(self) -> CMesh:
        """The result as a mesh with unit normals and a ``metadata["solve"]`` record."""
        base = self.problem.mesh
        X = self.get("X")
        N = normalize(self.get("N"))
        meta = dict(base.metadata)
        meta["solve"] = self.record()
        return CMesh(X, base.faces, N, base.units, base.kind, meta, base.extra)

    def record(self) -> dict[str, Any]:
        """The JSON-ready ``metadata["solve"]`` record."""
        return {
            "status": self.status,
            "message": self.message,
            "success": self.success,
            "iterations": self.nit,
            "evaluations": self.nfev,
            "factorisations": self.factorisations,
            "cg_iterations": self.cg_iterations,
            "time_s": self.time_s,
            "cost": self.cost,
            "max_violation": self.max_violation,
            "terms": [
                {"name": r.name, "constraint": r.constraint, "weight": str(r.weight)}
                for r in self.problem.residuals
            ],
            "weights": self.weights,
            "final_residuals": self.violations,
            "costs": self.costs,
            "length": list(self.length),
            "radius": self.radius,
            "units": self.problem.mesh.units,
            "normals_estimated": self.problem.normals_estimated,
            "edge_classes": self.problem.edge_class.tolist()
            if int(self.problem.edge_class.max(initial=0)) > 0
            else None,
        }

    def summary(self) -> str:
        R = "infinite" if self.radius is None else f"{self.radius:.6g}"
        u = self.problem.mesh.units
        ls = ", ".join(f"{v:.6g}" for v in self.length)
        return (
            f"status {self.status}: {self.message}\n"
            f"  {self.nit} iterations, {self.nfev} evaluations, {self.factorisations} "
            f"factorisations, {self.cg_iterations} CG iterations, {self.time_s:.3f} s\n"
            f"  cost {self.cost:.3e}, max constraint violation {self.max_violation:.3e}\n"
            f"  l = {ls} {u}, R = {R} {u}\n"
            + "\n".join(
                f"  {k:<8} cost {self.costs[k]:.3e}  max|r| {self.violations[k]:.3e}  "
                f"weight {self.weights[k]:g}"
                for k in self.costs
            )
        )


Callback = Callable[[SolveResult], None]


# ----------------------------------------------------------------------- solve
def solve(
    mesh: CMesh,
    terms: Sequence[Term] | None = None,
    *,
    fix_length: float | Sequence[float] | None = None,
    fix_radius: float | None = None,
    edge_classes: ArrayLike | None = None,
    fixed_vertices: ArrayLike | None = None,
    max_iter: int = 100,
    ctol: float = 1e-10,
    ftol: float = 1e-15,
    xtol: float = 1e-15,
    gtol: float = 1e-16,
    mu0: float = 1e-6,
    callback: Callback | None = None,
    linear_solver: str = "auto",
    reuse_factor: bool = False,
    accel: bool = True,
    chord: int = 3,
    mu_res: float = 0.0,
) -> SolveResult:
    """Optimise ``mesh`` for ``terms`` by sparse Levenberg-Marquardt (§2.1).

    Parameters
    ----------
    mesh : CMesh
        The initialisation; normals are estimated when absent.
    terms : sequence of Term
        Default: the C-mesh constraints ``[CLen(), CNorm(), CAngle()]``.
    fix_length : float or sequence, optional
        Fix l (mesh units; one per edge class allowed). Free by default.
    fix_radius : float, optional
        Fix R (mesh units; ``math.inf`` for straight collapse). Free by default.
    edge_classes : (e,) int, optional
        Length class of each edge of ``mesh.edges`` (hex meshes in the wider sense).
    fixed_vertices : indices or (n,) bool, optional
        Vertices kept in place (hard E_pos).
    max_iter : int
    ctol : float
        Constraint tolerance (dimensionless: c_len / s^2, c_angle / s, c_norm).
    ftol, xtol, gtol : float
        Relative cost reduction, relative step and gradient tolerances.
    mu0 : float
        Initial damping relative to the largest diagonal entry of J^T J among
        the local unknowns (positions, normals, auxiliary vectors), not the
        global scalars: their diagonal grows with the number of residuals, and
        a damping scaled by it grew with the mesh (docs/solver.md).
    callback : callable, optional
        Called with an intermediate :class:`SolveResult` after every iteration;
        raising ``StopIteration`` stops with status -1.
    linear_solver : "auto", "pardiso", "qdldl" or "splu"
        "auto" (default): Intel MKL PARDISO (supernodal, multithreaded) from
        ``PARDISO_MIN_UNKNOWNS`` free variables on when pypardiso is installed,
        else qdldl (portable, single-threaded).
    reuse_factor : bool
        Precondition CG with the previous factorisation and refactor only when
        CG stalls (qdldl and PARDISO). Off by default: the inexact steps cost
        more LM iterations than the factorisations they save (measured at 5k,
        20k and 50k vertices).
    accel : bool
        Geodesic acceleration (Transtrum & Sethna 2012): a second-order step
        correction from one extra residual evaluation and a solve with the
        same factorisation, kept when ``|a| <= 0.75 |h|``.
    chord : int
        After an accepted step, up to this many chord steps: the new gradient
        solved with the same factorisation (no new J^T J), kept while each
        reduces the cost at least 4-fold (Shamanskii's method). 0 turns them off.
    mu_res : float
        Floor of the damping relative to the residual norm, ``mu >= mu_res |r|``
        (Fan & Yuan 2005). With the earlier damping rule 1e-3 took 20k vertices
        in 6 instead of 7 iterations, but it slows problems whose minimum has a
        nonzero residual; off by default.

    Returns
    -------
    SolveResult
    """
    if linear_solver in ("auto", "pardiso") and 6 * mesh.n_vertices >= PARDISO_MIN_UNKNOWNS:
        pardiso_available()  # load MKL (about 0.5 s, once per process) before the clock starts
    t0 = time.perf_counter()
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise SolverError(f"`max_iter` must be an integer >= 0, got {max_iter!r}")
    checks = (("ctol", ctol), ("ftol", ftol), ("xtol", xtol), ("gtol", gtol), ("mu0", mu0))
    for name, v in (*checks, ("mu_res", mu_res)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise SolverError(f"`{name}` must be a finite number >= 0, got {v!r}")
    terms = [CLen(), CNorm(), CAngle()] if terms is None else list(terms)
    if not terms:
        raise SolverError("`terms` is empty: nothing to optimise")
    prob = build_problem(
        mesh,
        terms,
        fix_length=fix_length,
        fix_radius=fix_radius,
        edge_classes=edge_classes,
        fixed_vertices=fixed_vertices,
    )
    # numpy's OpenBLAS threads spin-wait between the tiny vector operations of LM and
    # compete with PARDISO's OpenMP threads for the cores: one OpenBLAS thread is
    # 1.6-2.5x faster end to end (5k vertices, 2 cores; docs/solver.md)
    with threadpool_limits(limits=_openblas_single()):
        return _lm(
            prob,
            max_iter,
            ctol,
            ftol,
            xtol,
            gtol,
            mu0,
            callback,
            linear_solver,
            reuse_factor,
            accel,
            chord,
            mu_res,
            t0,
        )


def _openblas_single() -> dict[str, int]:
    """threadpoolctl limits: one thread for each loaded OpenBLAS (numpy, scipy); MKL untouched."""
    return {str(p["prefix"]): 1 for p in threadpool_info() if p.get("internal_api") == "openblas"}


def _accelerated(
    h: FloatArray,
    x: FloatArray,
    free: IntArray,
    blocks: list[tuple[FloatArray, FloatArray]],
    weights: list[float],
    ne: NormalEquations,
    lin: LinearSolver,
    evaluate: Callable[[FloatArray], list[tuple[FloatArray, FloatArray]]],
    finite: Callable[[list[tuple[FloatArray, FloatArray]]], bool],
    eps: float = 0.1,
    alpha: float = 0.75,
) -> FloatArray:
    """``h + a / 2`` with the geodesic acceleration ``a`` (Transtrum & Sethna 2012), or ``h``.

    ``r_vv``, the second directional derivative of the residuals along h, is a
    finite difference; ``a`` solves the same damped system with ``J^T r_vv``.
    The soft modes of a C-mesh family make the LM path curve strongly; this
    follows the curve instead of shrinking the step.
    """
    xe = x.copy()
    xe[free] += eps * h
    be = evaluate(xe)
    if not finite(be):
        return h
    jh = ne.jvp(blocks, h)
    rvv = [
        (2.0 / eps) * ((re - r) / eps - j)
        for (re, _), (r, _), j in zip(be, blocks, jh, strict=True)
    ]
    a = lin.resolve(-ne.gradient(blocks, rvv, weights))
    if a is None or not np.all(np.isfinite(a)):
        return h
    if float(np.linalg.norm(a)) > alpha * float(np.linalg.norm(h)):
        return h
    return h + 0.5 * a


def _chord_steps(
    x: FloatArray,
    free: IntArray,
    blocks: list[tuple[FloatArray, FloatArray]],
    weights: list[float],
    ne: NormalEquations,
    lin: LinearSolver,
    evaluate: Callable[[FloatArray], list[tuple[FloatArray, FloatArray]]],
    max_steps: int,
) -> tuple[FloatArray, list[tuple[FloatArray, FloatArray]], int]:
    """Chord steps with the last factorisation while they pay (cost / 4 or better each)."""

    def cost_of(bl: list[tuple[FloatArray, FloatArray]]) -> float:
        return float(
            sum(0.5 * w * float(np.dot(r, r)) for (r, _), w in zip(bl, weights, strict=True))
        )

    c0 = cost_of(blocks)
    done = 0
    for _ in range(max_steps):
        if not c0 > 0:
            break
        g = ne.gradient(blocks, [r for r, _ in blocks], weights)
        h = lin.resolve(-g)
        if h is None or not np.all(np.isfinite(h)):
            break
        xk = x.copy()
        xk[free] += h
        bk = evaluate(xk)
        if not all(np.all(np.isfinite(r)) and np.all(np.isfinite(J)) for r, J in bk):
            break
        ck = cost_of(bk)
        if not ck < c0:
            break
        ratio = ck / c0
        x, blocks, c0 = xk, bk, ck
        done += 1
        if ratio > 0.25:
            break
    return x, blocks, done


def _lm(
    prob: Problem,
    max_iter: int,
    ctol: float,
    ftol: float,
    xtol: float,
    gtol: float,
    mu0: float,
    callback: Callback | None,
    linear_solver: str,
    reuse_factor: bool,
    accel: bool,
    chord: int,
    mu_res: float,
    t0: float,
) -> SolveResult:
    vars_ = prob.vars
    res = prob.residuals
    free = vars_.free
    ne = NormalEquations(res, vars_)
    reuse = bool(reuse_factor)
    lin = LinearSolver(ne, linear_solver, reuse=reuse)
    log.debug(
        "LM: %d variables (%d free), %d residuals, nnz(J^T J upper) = %d",
        vars_.size,
        vars_.n_free,
        sum(r.size for r in res),
        ne.nnz,
    )
    x = vars_.x0.copy()
    # weights never rise again once every schedule has ended
    horizon = max((r.weight.iterations for r in res if isinstance(r.weight, Schedule)), default=0)
    soft_final = any(weight_at(r.weight, horizon) > 0 for r in res if not r.constraint)
    history: list[dict[str, float]] = []
    nfev = 0
    mu = -1.0
    nu = 2.0
    status = 0
    it = 0
    blocks: list[tuple[FloatArray, FloatArray]] = []
    weights: list[float] = []

    def costs_of(bl: list[tuple[FloatArray, FloatArray]], w: list[float]) -> list[float]:
        return [0.5 * wi * float(np.dot(r, r)) for (r, _), wi in zip(bl, w, strict=True)]

    def max_viol(bl: list[tuple[FloatArray, FloatArray]]) -> float:
        vals = [
            float(np.max(np.abs(r), initial=0.0))
            for (r, _), rr in zip(bl, res, strict=True)
            if rr.constraint
        ]
        return max(vals, default=0.0)

    def finite(bl: list[tuple[FloatArray, FloatArray]]) -> bool:
        return all(np.all(np.isfinite(r)) and np.all(np.isfinite(J)) for r, J in bl)

    def make_result(st: int, msg: str, nit: int | None = None) -> SolveResult:
        c = costs_of(blocks, weights) if blocks else [0.0] * len(res)
        viol = {
            rr.name: float(np.max(np.abs(r), initial=0.0))
            for (r, _), rr in zip(blocks, res, strict=True)
        }
        mv = max_viol(blocks) if blocks else math.inf
        success = st in (1, 2, 3, 4)
        return SolveResult(
            x=x.copy(),
            cost=float(sum(c)),
            nit=it if nit is None else nit,
            nfev=nfev,
            status=st,
            message=msg,
            success=success,
            costs={rr.name: ci for rr, ci in zip(res, c, strict=True)},
            violations=viol,
            max_violation=mv,
            weights={rr.name: wi for rr, wi in zip(res, weights, strict=True)},
            time_s=time.perf_counter() - t0,
            history=tuple(history),
            problem=prob,
            factorisations=lin.factorisations,
            cg_iterations=lin.cg_iterations,
        )

    def evaluate(xx: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
        nonlocal nfev
        nfev += 1
        return prob.evaluate(xx)

    chord_steps = 0
    fresh = False  # blocks hold the evaluation at x with the current weights and planes
    for it in progress(range(max_iter + 1), total=max_iter + 1, desc="solve"):
        new_w = [weight_at(r.weight, it) for r in res]
        updated = False
        for r in res:
            if r.update is not None:
                r.update(x)
                updated = True
        if not fresh or updated or new_w != weights:
            weights = new_w
            blocks = evaluate(x)
        if not finite(blocks):
            status = -2
            break
        cost = float(sum(costs_of(blocks, weights)))
        mv = max_viol(blocks)
        settled = it >= horizon
        if settled and not soft_final and mv <= ctol:
            status = 1
            break
        if it == max_iter:
            status = 0
            break
        data, g = ne.assemble(blocks, weights)
        if settled and float(np.max(np.abs(g), initial=0.0)) <= gtol:
            status = 4
            break
        if mu < 0:
            mu = mu0 * max(float(data[ne.diag][ne.local].max(initial=0.0)), 1.0)
        accepted = False
        step = 0.0
        for _ in range(60):
            try:
                # optional Fan-Yuan floor mu >= c |r| (zero-residual problems with
                # non-isolated solutions, such as the C-mesh family)
                mu_eff = max(mu, mu_res * math.sqrt(2.0 * cost))
                h = lin.solve(data, mu_eff, -g)
            except (ValueError, RuntimeError, ArithmeticError) as exc:
                log.debug("factorisation failed (%s); raising the damping", exc)
                mu *= nu
                nu *= 2
                continue
            if not np.all(np.isfinite(h)):
                mu *= nu
                nu *= 2
                continue
            ht = h
            if accel:
                ht = _accelerated(h, x, free, blocks, weights, ne, lin, evaluate, finite)
            xn = x.copy()
            xn[free] += ht
            bn = evaluate(xn)
            cn = float(sum(costs_of(bn, weights))) if finite(bn) else math.inf
            pred = 0.5 * float(np.dot(h, mu_eff * h - g))
            rho = (cost - cn) / pred if pred > 0 else -1.0
            if math.isfinite(cn) and (cn < cost or (cn == cost and cost == 0)) and rho > 0:
                accepted = True
                step = float(np.linalg.norm(ht))
                xnorm = float(np.linalg.norm(x[free]))
                x = xn
                blocks = bn
                fresh = True
                mu *= max(MU_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if chord:
                    x, blocks, nch = _chord_steps(
                        x, free, blocks, weights, ne, lin, evaluate, chord
                    )
                    chord_steps += nch
                break
            mu *= nu
            nu *= 2
            if mu > 1e30:
                break
        history.append(
            {
                "it": it,
                "cost": cost,
                "max_violation": mv,
                "mu": mu,
                "step": step,
                "accepted": float(accepted),
            }
        )
        log.info(
            "  iter %3d  cost %.3e  max violation %.3e  step %.2e  mu %.1e%s",
            it,
            cost,
            mv,
            step,
            mu,
            "" if accepted else "  (no decrease)",
        )
        if not accepted:
            # no step decreases the cost: stationary once the weights are final
            status = 3 if settled else -3
            break
        if callback is not None:
            try:
                callback(make_result(0, "in progress", it + 1))
            except StopIteration:
                it += 1
                status = -1
                break
        cn = float(sum(costs_of(blocks, weights)))
        if settled and cost - cn <= ftol * cost:
            it += 1
            status = 2
            break
        if settled and step <= xtol * (xnorm + xtol):
            it += 1
            status = 3
            break
    final_mv = max_viol(blocks) if blocks else math.inf
    if status in (2, 3, 4) and final_mv > ctol:
        status = 5
    l_end = vars_.get(x, "l")
    if np.any(l_end < 1e-3 * vars_.get(vars_.x0, "l")):
        status = -4  # every constraint vanishes trivially when the whole mesh shrinks to a point
    message = STATUS_MESSAGES[status]
    if status == 5:
        message += f"; max violation {final_mv:.3e} > ctol {ctol:g}"
    result = make_result(status, message)
    log.info(
        "solve: %s (%d iterations, %d chord steps, %.3f s, max violation %.2e)",
        message,
        result.nit,
        chord_steps,
        result.time_s,
        result.max_violation,
    )
    return result
