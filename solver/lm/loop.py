"""The Levenberg-Marquardt iteration (§2.1 "Optimization"; Nocedal & Wright, Ch. 10).

Every iteration: refresh the weights (a :class:`~solver.energies.Schedule`
follows Table 2's "→ 0") and the reference closest points (``update`` of the
``prox`` term), test for termination, assemble J^T J and J^T r, then try
damped steps ``(J^T J + mu I) h = -J^T r`` (with geodesic acceleration) until
one decreases the cost, followed by chord steps with the same factorisation.
The pieces are the named functions of :mod:`solver.lm.steps`; this module
only strings them together, over two small records: the fixed
:class:`_Workspace` of a solve and the moving :class:`_Iterate`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..energies import Schedule, weight_at
from ..progress import progress
from .cache import SolveCache
from .linalg import LinearSolver, NormalEquations
from .options import LMOptions
from .problem import Blocks, Problem
from .result import Callback, SolveResult
from .steps import (
    MAX_TRIES,
    MU_MAX,
    accelerated,
    accept_step,
    all_finite,
    check_start,
    check_termination,
    chord_steps,
    costs,
    effective_damping,
    final_status,
    gain_ratio,
    gradient_small,
    grow_damping,
    initial_damping,
    max_violation,
    shrink_damping,
    total_cost,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CountingEvaluator:
    """``problem.evaluate`` that counts its calls (``nfev``)."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.nfev = 0

    def __call__(self, x: FloatArray) -> Blocks:
        """Every residual block at ``x``."""
        self.nfev += 1
        return self.problem.evaluate(x)


@dataclass(frozen=True)
class _Workspace:
    """What stays fixed during a solve: the problem, the options and the linear algebra."""

    problem: Problem
    options: LMOptions
    ne: NormalEquations
    lin: LinearSolver
    evaluate: CountingEvaluator
    free: IntArray
    horizon: int  # weights never rise again once every schedule has ended
    soft_final: bool  # a soft term keeps a non-zero weight after the horizon
    t0: float


@dataclass
class _Iterate:
    """What moves: the point, its evaluation, the damping and the record so far.

    ``fresh`` says that ``blocks`` hold the evaluation at ``x`` with the
    current weights and planes (set by the first accepted step).
    """

    x: FloatArray
    blocks: Blocks = field(default_factory=list)
    weights: list[float] = field(default_factory=list)
    fresh: bool = False
    mu: float = -1.0
    nu: float = 2.0
    it: int = 0
    chord_steps: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


@dataclass(frozen=True)
class _Step:
    """An accepted step: its norm (after acceleration) and that of the free variables before."""

    norm: float
    x_norm: float


def _workspace(
    problem: Problem, options: LMOptions, t0: float, cache: SolveCache | None = None
) -> _Workspace:
    """The normal equations' pattern, the linear solver and the schedules' horizon.

    With a ``cache`` the pattern and the linear solver's analysis of an earlier solve
    are reused when the pattern is the same.
    """
    vars_ = problem.vars
    res = problem.residuals
    reuse = bool(options.reuse_factor)
    if cache is not None:
        ne, lin = cache.linear_algebra(res, vars_, options.linear_solver, reuse)
    else:
        ne = NormalEquations(res, vars_)
        lin = LinearSolver(ne, options.linear_solver, reuse=reuse)
    log.debug(
        "LM: %d variables (%d free), %d residuals, nnz(J^T J upper) = %d",
        vars_.size,
        vars_.n_free,
        sum(r.size for r in res),
        ne.nnz,
    )
    horizon = max((r.weight.iterations for r in res if isinstance(r.weight, Schedule)), default=0)
    soft_final = any(weight_at(r.weight, horizon) > 0 for r in res if not r.constraint)
    return _Workspace(
        problem, options, ne, lin, CountingEvaluator(problem), vars_.free, horizon, soft_final, t0
    )


def _result(ws: _Workspace, st: _Iterate, status: int, message: str, nit: int) -> SolveResult:
    """The :class:`SolveResult` of the iterate ``st`` (intermediate or final)."""
    res = ws.problem.residuals
    c = costs(st.blocks, st.weights) if st.blocks else [0.0] * len(res)
    viol = {
        rr.name: float(np.max(np.abs(r), initial=0.0))
        for (r, _), rr in zip(st.blocks, res, strict=True)
    }
    mv = max_violation(st.blocks, res) if st.blocks else math.inf
    return SolveResult(
        x=st.x.copy(),
        cost=float(sum(c)),
        nit=nit,
        nfev=ws.evaluate.nfev,
        status=status,
        message=message,
        success=status in (1, 2, 3, 4),
        costs={rr.name: ci for rr, ci in zip(res, c, strict=True)},
        violations=viol,
        max_violation=mv,
        weights={rr.name: wi for rr, wi in zip(res, st.weights, strict=True)},
        time_s=time.perf_counter() - ws.t0,
        history=tuple(st.history),
        problem=ws.problem,
        factorisations=ws.lin.factorisations,
        cg_iterations=ws.lin.cg_iterations,
    )


def _refresh(ws: _Workspace, st: _Iterate) -> None:
    """This iteration's weights and reference planes; re-evaluate if either changed."""
    res = ws.problem.residuals
    new_w = [weight_at(r.weight, st.it) for r in res]
    updated = False
    for r in res:
        if r.update is not None:
            r.update(st.x)
            updated = True
    if not st.fresh or updated or new_w != st.weights:
        st.weights = new_w
        st.blocks = ws.evaluate(st.x)


def _damped_step(ws: _Workspace, data: FloatArray, mu: float, g: FloatArray) -> FloatArray | None:
    """The solution of ``(J^T J + mu I) h = -g``; None if it fails or is not finite."""
    try:
        h = ws.lin.solve(data, mu, -g)
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        log.debug("factorisation failed (%s); raising the damping", exc)
        return None
    return h if np.all(np.isfinite(h)) else None


def _accept(
    ws: _Workspace, st: _Iterate, ht: FloatArray, xn: FloatArray, bn: Blocks, rho: float
) -> _Step:
    """Move ``st`` to the new point ``xn`` (evaluation ``bn``), then take the chord steps."""
    step = _Step(float(np.linalg.norm(ht)), float(np.linalg.norm(st.x[ws.free])))
    st.x, st.blocks, st.fresh = xn, bn, True
    st.mu, st.nu = shrink_damping(st.mu, rho), 2.0
    if ws.options.chord:
        st.x, st.blocks, n = chord_steps(
            st.x, ws.free, st.blocks, st.weights, ws.ne, ws.lin, ws.evaluate, ws.options.chord
        )
        st.chord_steps += n
    return step


def _find_step(
    ws: _Workspace, st: _Iterate, data: FloatArray, g: FloatArray, cost: float
) -> _Step | None:
    """Raise the damping until a step decreases the cost; None if none does."""
    for _ in range(MAX_TRIES):
        mu_eff = effective_damping(st.mu, ws.options.mu_res, cost)
        h = _damped_step(ws, data, mu_eff, g)
        if h is None:
            st.mu, st.nu = grow_damping(st.mu, st.nu)
            continue
        ht = h
        if ws.options.accel:
            ht = accelerated(h, st.x, ws.free, st.blocks, st.weights, ws.ne, ws.lin, ws.evaluate)
        xn = st.x.copy()
        xn[ws.free] += ht
        bn = ws.evaluate(xn)
        cn = total_cost(bn, st.weights) if all_finite(bn) else math.inf
        rho = gain_ratio(cost, cn, h, g, mu_eff)
        if accept_step(cost, cn, rho):
            return _accept(ws, st, ht, xn, bn, rho)
        st.mu, st.nu = grow_damping(st.mu, st.nu)
        if st.mu > MU_MAX:
            break
    return None


def _record(st: _Iterate, cost: float, mv: float, step: _Step | None) -> None:
    """Append the iteration to the history and log it."""
    norm = 0.0 if step is None else step.norm
    st.history.append(
        {
            "it": st.it,
            "cost": cost,
            "max_violation": mv,
            "mu": st.mu,
            "step": norm,
            "accepted": float(step is not None),
        }
    )
    log.info(
        "  iter %3d  cost %.3e  max violation %.3e  step %.2e  mu %.1e%s",
        st.it,
        cost,
        mv,
        norm,
        st.mu,
        "" if step is not None else "  (no decrease)",
    )


def _stopped_by(callback: Callback, ws: _Workspace, st: _Iterate) -> bool:
    """Call ``callback`` with the intermediate result; True if it raised ``StopIteration``."""
    try:
        callback(_result(ws, st, 0, "in progress", st.it + 1))
    except StopIteration:
        return True
    return False


def _iteration(ws: _Workspace, st: _Iterate, callback: Callback | None) -> int | None:
    """One LM iteration; the termination status, or None to go on."""
    opts = ws.options
    _refresh(ws, st)
    if not all_finite(st.blocks):
        return -2
    cost = total_cost(st.blocks, st.weights)
    mv = max_violation(st.blocks, ws.problem.residuals)
    settled = st.it >= ws.horizon
    status = check_start(mv, opts.ctol, st.it, opts.max_iter, settled, ws.soft_final)
    if status is not None:
        return status
    data, g = ws.ne.assemble(st.blocks, st.weights)
    if settled and gradient_small(g, opts.gtol):
        return 4
    if st.mu < 0:
        st.mu = initial_damping(data, ws.ne, opts.mu0)
    step = _find_step(ws, st, data, g, cost)
    _record(st, cost, mv, step)
    if step is None:
        # no step decreases the cost: stationary once the weights are final
        return 3 if settled else -3
    if callback is not None and _stopped_by(callback, ws, st):
        st.it += 1
        return -1
    if not settled:
        return None
    dF = cost - total_cost(st.blocks, st.weights)
    status = check_termination(dF, cost, step.norm, step.x_norm, opts.ftol, opts.xtol)
    if status is not None:
        st.it += 1
    return status


def run(
    problem: Problem,
    options: LMOptions,
    callback: Callback | None = None,
    t0: float | None = None,
    cache: SolveCache | None = None,
) -> tuple[SolveResult, int]:
    """Minimise ``problem`` by LM from its initial values (§2.1).

    Parameters
    ----------
    problem : Problem
        From :func:`~solver.lm.build_problem`.
    options : LMOptions
    callback : callable, optional
        Called with an intermediate :class:`SolveResult` after every
        iteration; raising ``StopIteration`` stops with status -1.
    t0 : float, optional
        ``time.perf_counter()`` at the start of the solve (default: now).
    cache : SolveCache, optional
        Shares the pattern and the symbolic analysis with earlier solves.

    Returns
    -------
    result : SolveResult
        With its final ``status``; the ``message`` is left empty for the
        caller to fill from its status table (:func:`solver.solve` does).
    chord_steps : int
        Chord steps taken.
    """
    ws = _workspace(problem, options, time.perf_counter() if t0 is None else t0, cache)
    vars_ = problem.vars
    st = _Iterate(vars_.x0.copy())
    status = 0
    for it in progress(range(options.max_iter + 1), total=options.max_iter + 1, desc="solve"):
        st.it = it
        stop = _iteration(ws, st, callback)
        if stop is not None:
            status = stop
            break
    mv = max_violation(st.blocks, problem.residuals) if st.blocks else math.inf
    status = final_status(status, mv, options.ctol, vars_.get(st.x, "l"), vars_.get(vars_.x0, "l"))
    return _result(ws, st, status, "", st.it), st.chord_steps
