"""The solver's public face: :func:`solve` and its status table (as scipy's ``least_squares``).

:func:`solve` checks its arguments, binds the problem
(:func:`~solver.lm.problem.build_problem`), runs the loop
(:func:`~solver.lm.loop.run`) with its keywords grouped in
:class:`~solver.lm.options.LMOptions`, and finishes the result's message from
:data:`STATUS_MESSAGES`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence

from numpy.typing import ArrayLike
from threadpoolctl import threadpool_info, threadpool_limits

from ..energies import CAngle, CLen, CNorm, Term
from ..errors import SolverError
from ..mesh import CMesh
from .cache import SolveCache
from .linalg import load_pardiso_early
from .loop import run
from .options import LMOptions
from .problem import build_problem
from .result import Callback, SolveResult

log = logging.getLogger(__name__)

#: termination statuses, following ``scipy.optimize.least_squares``: positive means a
#: convergence test passed, 0 the iteration limit, negative an interruption or failure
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
    cache: SolveCache | None = None,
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
    callback : callable, optional
        Called with an intermediate :class:`SolveResult` after every iteration;
        raising ``StopIteration`` stops with status -1.
    max_iter, ctol, ftol, xtol, gtol, mu0, mu_res, accel, chord, linear_solver, reuse_factor
        The loop's knobs (:class:`~solver.lm.options.LMOptions` documents each):
        limit and tolerances, damping, step variants, and the linear solver
        ("auto": PARDISO from 10,000 free unknowns when MKL is installed, else qdldl).
    cache : SolveCache, optional
        Kept across a sequence of solves with one sparsity pattern (a continuation):
        the normal equations' pattern and the symbolic factorisation are reused when
        the free variables and every term's columns are the same (checked exactly).
        The result is the same as without it.

    Returns
    -------
    SolveResult
        ``status`` and ``message`` from :data:`STATUS_MESSAGES`.

    Notes
    -----
    Long only by its signature and this documentation; the iteration is
    :func:`solver.lm.loop.run`.
    """
    if not isinstance(mesh, CMesh):
        raise SolverError(f"`mesh` must be a solver.CMesh, got {type(mesh).__name__}")
    # load MKL (about 0.5 s, once per process) before the clock starts
    load_pardiso_early(linear_solver, mesh.n_vertices)
    t0 = time.perf_counter()
    options = LMOptions(
        max_iter=max_iter,
        ctol=ctol,
        ftol=ftol,
        xtol=xtol,
        gtol=gtol,
        mu0=mu0,
        mu_res=mu_res,
        accel=accel,
        chord=chord,
        linear_solver=linear_solver,
        reuse_factor=reuse_factor,
    )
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
    with threadpool_limits(limits=_openblas_single()):
        result, chords = run(prob, options, callback, t0, cache)
    return _finish(result, chords, ctol)


def _finish(result: SolveResult, chord_steps: int, ctol: float) -> SolveResult:
    """``result`` with its message from :data:`STATUS_MESSAGES`, logged."""
    result = dataclasses.replace(result, message=status_message(result, ctol))
    log.info(
        "solve: %s (%d iterations, %d chord steps, %.3f s, max violation %.2e)",
        result.message,
        result.nit,
        chord_steps,
        result.time_s,
        result.max_violation,
    )
    return result


def status_message(result: SolveResult, ctol: float) -> str:
    """The message of ``result.status``; status 5 adds the violation beyond ``ctol``."""
    message = STATUS_MESSAGES[result.status]
    if result.status == 5:
        message += f"; max violation {result.max_violation:.3e} > ctol {ctol:g}"
    return message


def _openblas_single() -> dict[str, int]:
    """threadpoolctl limits: one thread for each loaded OpenBLAS (numpy, scipy); MKL untouched.

    numpy's OpenBLAS threads spin-wait between the tiny vector operations of LM
    and compete with PARDISO's OpenMP threads for the cores: one OpenBLAS thread
    is 1.6-2.5x faster end to end (5k vertices, 2 cores; docs/solver.md).
    """
    return {str(p["prefix"]): 1 for p in threadpool_info() if p.get("internal_api") == "openblas"}
