"""Sparse Levenberg-Marquardt for C-mesh problems (§2.1 "Optimization"; Nocedal & Wright, Ch. 10).

:func:`solve` minimises ``0.5 * sum_t w_t |r_t(x)|^2`` over the free variables.

* The sparsity pattern of the upper triangle of J^T J is built once from the
  terms' column arrays; each iteration refills its values with one
  ``bincount`` and adds the damping to the diagonal.
* The damped system ``(J^T J + mu I) h = -J^T r`` is solved by a sparse
  Cholesky factorisation whose ordering and symbolic analysis are done once
  per solve; later iterations repeat only the numeric factorisation, followed
  by iterative refinement. ``linear_solver="auto"`` (the default) takes Intel
  MKL PARDISO (supernodal, multithreaded) from 10,000 free unknowns on when
  pypardiso (MKL) is installed, and qdldl (AMD, up-looking LDL^T) below that or
  without MKL; ``"splu"`` (SuperLU, re-analysed every time) is kept for
  comparison.
* Damping follows Nielsen (1999): ``mu`` shrinks by ``max(0.1, 1 - (2 rho - 1)^3)``
  on success and doubles (then quadruples...) on failure, ``rho`` being the
  gain ratio of actual to predicted decrease; geodesic acceleration and chord
  steps reuse the factorisation.
* Weights may follow a :class:`~solver.energies.Schedule` (Table 2's "→ 0").
  Reference closest points (``prox``) are recomputed at every iteration.

Termination statuses (:data:`STATUS_MESSAGES`) follow ``scipy.optimize.least_squares``:
positive means a convergence test passed, 0 the iteration limit, negative an
interruption or failure.

Modules, as scipy's ``optimize/_lsq``:

=================  ==========================================================
``least_squares``  :func:`solve` and :data:`STATUS_MESSAGES`
``options``        :class:`LMOptions`, the loop's knobs in one frozen object
``problem``        :func:`build_problem`, :class:`Problem` (variables, bound terms)
``linalg``         :class:`NormalEquations`, :class:`LinearSolver` (PARDISO,
                   qdldl, SuperLU; iterative refinement)
``cache``          :class:`SolveCache`: the pattern and symbolic analysis
                   shared by a sequence of solves (continuation)
``steps``          damping update, step acceptance, termination tests,
                   geodesic acceleration and chord steps
``loop``           the iteration itself (:func:`~solver.lm.loop.run`)
``result``         :class:`SolveResult`
=================  ==========================================================
"""

from __future__ import annotations

from .cache import SolveCache
from .least_squares import STATUS_MESSAGES, solve, status_message
from .linalg import PARDISO_MIN_UNKNOWNS, REFINE_RTOL, LinearSolver, NormalEquations
from .options import LMOptions
from .problem import Problem, build_problem
from .result import Callback, SolveResult
from .steps import MU_SHRINK

__all__ = [
    "MU_SHRINK",
    "PARDISO_MIN_UNKNOWNS",
    "REFINE_RTOL",
    "STATUS_MESSAGES",
    "Callback",
    "LMOptions",
    "LinearSolver",
    "NormalEquations",
    "Problem",
    "SolveCache",
    "SolveResult",
    "build_problem",
    "solve",
    "status_message",
]
