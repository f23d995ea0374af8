"""Deployment by continuation: the Levenberg-Marquardt solver frame by frame (§2.1).

For C-meshes that are C-meshes only to solver precision (solver output, measured
meshes), the path is followed as X-Shells opens its linkages: small steps of the
driving parameters, each frame warm-started from the last and solved to equilibrium.

Per frame, at fixed l and R (``fix_length``, ``fix_radius``):

* the C-mesh constraints c_len, c_norm, c_angle (§2.1);
* E_twist with a uniform target ``|n(v) - n(w)|^2 = 4 sin^2(a(t)/2)`` per edge
  (:class:`TwistTarget`; twist level 2 l sin(a/2) for K-nets, Prop. 3.2), from the
  deployed value down to that of the twist-free state (0 for K-nets, l/R for offsets);
* the centre row and column (the Cauchy data of §3.1) held where the exact family of
  :mod:`solver.deploy_exact` puts them: positions fixed, normals by
  :class:`NormalPin`. A twist level alone leaves the Cauchy curves free (the family has
  them as free functions), so without these the frames would depend on the solver's
  path; with them, an exact input is reproduced to solver precision;
* E_stiff to the previous frame as a regulariser (weight 0.01, to 0 after two
  iterations, so the converged frame satisfies the constraints exactly).

After the twist reaches the twist-free state, the same driving data fold the flat grid
(K-nets) or the net on the sphere (offsets) onto the collapsed state.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from .collapse import Deployable, DeployError, DeploymentError, fold_parallel
from .deploy_exact import NotExact, cauchy_data, fold_target, kabsch, path_parameters, phase_params
from .energies import CAngle, CLen, CNorm, Context, Residual, Schedule, Stiff, Term
from .errors import SolverError
from .geometry import normalize
from .kinematics import hinge_angles, strip_neighbours
from .lm import SolveCache, solve
from .mesh import CMesh
from .progress import progress

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: constraint tolerance of every frame's solve (dimensionless, c_len / l^2, c_angle / l)
CTOL = 1e-12
#: iteration limit of one corrector solve (a step that needs more is halved instead)
MAX_ITER = 12
#: MKL (PARDISO) threads while a path is followed (here and in solver.deploy_general):
#: its factorisations of 30k unknowns are too small for two threads to pay on a shared
#: 2-core machine (general route, 5,000 vertices, 60 frames: 102 s CPU with one thread
#: against 176 s with two, wall time alike); None leaves MKL's own setting
THREADS: int | None = 1


@dataclass(frozen=True, eq=False)
class TwistTarget(Term):
    """E_twist (§2.1) with explicit targets: ``|n(v) - n(w)|^2 - values[e]`` per edge.

    ``values`` is one number a edge, or one number for all (the uniform twist level of a
    quad C-mesh, Prop. 3.2; hex meshes need not have one).
    """

    values: Any = None
    constraint = True

    def default_name(self) -> str:
        return "twist_level"

    def bind(self, ctx: Context) -> Residual:
        E = ctx.mesh.edges
        t = np.asarray(self.values, dtype=np.float64).reshape(-1)
        if t.shape == (1,):  # one level for every edge (a quad C-mesh's uniform twist)
            t = np.full(len(E), t[0])
        if t.shape != (len(E),) or not np.all(np.isfinite(t)):
            raise SolverError(f"{self.name}: `values` must be {len(E)} finite numbers or one")
        iN = ctx.vars.index("N")
        vars_ = ctx.vars
        cols = np.ascontiguousarray(np.concatenate([iN[E[:, 0]], iN[E[:, 1]]], axis=1))

        def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            N = vars_.get(x, "N")
            d = N[E[:, 0]] - N[E[:, 1]]
            return np.einsum("ij,ij->i", d, d) - t, np.concatenate([2 * d, -2 * d], axis=1)

        return self._residual(cols, evaluate)


@dataclass(frozen=True, eq=False)
class NormalPin(Term):
    """Normals of ``vertices`` held at ``targets (k, 3)``: residuals ``n(v) - target``."""

    vertices: Any = None
    targets: Any = None
    constraint = True

    def default_name(self) -> str:
        return "normal_pin"

    def bind(self, ctx: Context) -> Residual:
        sel = np.asarray(self.vertices, dtype=np.int64).reshape(-1)
        T = np.asarray(self.targets, dtype=np.float64).reshape(len(sel), 3)
        iN = ctx.vars.index("N")
        vars_ = ctx.vars
        cols = np.ascontiguousarray(iN[sel].reshape(-1, 1))
        J = np.ones((len(cols), 1))
        flat = T.reshape(-1)

        def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            return vars_.get(x, "N")[sel].reshape(-1) - flat, J

        return self._residual(cols, evaluate)


@contextlib.contextmanager
def _quiet_solver() -> Iterator[None]:
    """The solver's per-iteration log lines off while the path is followed (hundreds of solves)."""
    lg = logging.getLogger("solver.lm")
    old = lg.level
    lg.setLevel(max(old, logging.WARNING))
    try:
        yield
    finally:
        lg.setLevel(old)


class NoCauchyData(DeployError):
    """The mesh has no Cauchy cross (not a full rectangular patch, ...): use the general route."""


def _fail(t: float, why: str) -> SolverError:

    return DeploymentError(f"continuation: the frame at t = {t:.4f} could not be solved: {why}")


def _solve_frame(
    init: CMesh,
    prev: CMesh,
    ids: IntArray,
    normals: FloatArray,
    a: float,
    dep: Deployable,
    t: float,
    *,
    stiff: bool = False,
    cache: SolveCache | None = None,
) -> tuple[CMesh, float, int]:
    """One corrector solve; returns the frame, its solve time and iterations.

    ``stiff`` adds E_stiff to ``prev`` (weight 0.01, to 0 after two iterations);
    ``cache`` shares the pattern's analysis with the earlier solves of the path.
    """
    ne = len(init.edges)
    terms: list[Term] = [
        CLen(),
        CNorm(),
        CAngle(),
        TwistTarget(1.0, values=np.full(ne, 4.0 * math.sin(a / 2) ** 2)),
        NormalPin(1.0, vertices=ids, targets=normals),
    ]
    if stiff:
        terms.append(Stiff(Schedule(0.01, 0.0, 2), target=prev))
    R = math.inf if dep.radius is None else dep.radius
    res = solve(
        init,
        terms,
        fix_length=dep.edge_length,
        fix_radius=R,
        fixed_vertices=ids,
        ctol=CTOL,
        max_iter=MAX_ITER,
        cache=cache,
    )
    if not res.success:
        raise _fail(t, f"{res.message} (max violation {res.max_violation:.3g})")
    return res.mesh, res.time_s, res.nit


@dataclass
class _State:
    """An accepted continuation state at path parameter ``p``."""

    p: float
    mesh: CMesh


def _predict(states: list[_State], p: float) -> tuple[FloatArray, FloatArray]:
    """Secant predictor in the path parameter from the last two states (else the last).

    No secant across the corner between the phases at p = 1 (see :meth:`_Path.has_secant`),
    and at most twice the last step ahead.
    """
    last = states[-1]
    X = last.mesh.vertices.copy()
    N = np.asarray(last.mesh.normals).copy()
    if len(states) >= 2 and (states[-2].p > 1.0) == (p >= 1.0):
        older = states[-2]
        f = min(2.0, (p - last.p) / (last.p - older.p))
        X = X + f * (X - older.mesh.vertices)
        N = normalize(N + f * (N - np.asarray(older.mesh.normals)))
    return X, N


class _Path:
    """Predictor-corrector along the driving data, with step halving (see :func:`continuation`)."""

    def __init__(self, dep: Deployable, start: CMesh, fam: Any, psi_end: float) -> None:

        self.dep, self.fam, self.psi_end = dep, fam, psi_end
        self.params = phase_params
        ids, Xc, _ = fam.cross(*phase_params(fam, psi_end, 2.0))
        self.Rm, self.c = kabsch(Xc, start.vertices[ids])
        self.states = [_State(2.0, start)]
        self.nb = strip_neighbours(start)
        self.hinges = hinge_angles(start.vertices, np.asarray(start.normals), self.nb)
        self.next_hinges = self.hinges
        self.time_s = 0.0
        self.solves = 0
        self.iterations = 0
        self.cache = SolveCache()  # the pattern changes only on retries with E_stiff

    def cross(self, p: float) -> tuple[float, IntArray, FloatArray, FloatArray]:
        a, ts, psi = self.params(self.fam, self.psi_end, p)
        ids, X, N = self.fam.cross(a, ts, psi)
        return a, ids, X @ self.Rm.T + self.c, N @ self.Rm.T

    def _solve(self, p: float, t: float, stiff: bool) -> CMesh | None:
        a, ids, Xc, Nc = self.cross(p)
        X, N = _predict(self.states, p)
        X[ids], N[ids] = Xc, Nc
        m = self.dep.mesh
        init = CMesh(X, m.faces, N, m.units, m.kind)
        self.solves += 1
        try:
            frame, dt, nit = _solve_frame(
                init, self.states[-1].mesh, ids, Nc, a, self.dep, t, stiff=stiff, cache=self.cache
            )
        except SolverError as exc:
            log.debug("continuation step to p = %.4f failed: %s", p, exc)
            return None
        self.time_s += dt
        self.iterations += nit
        return frame

    def _same_branch(self, frame: CMesh) -> bool:
        """No hinge flips or turns by more than MAX_HINGE_STEP in one step.

        A solve that lands on another branch of the constraints (a block of faces folded
        over) shows as hinges that change side or jump.
        """
        th = hinge_angles(frame.vertices, np.asarray(frame.normals), self.nb)
        ok = np.isfinite(th) & np.isfinite(self.hinges)
        d = np.angle(np.exp(1j * (th[ok] - self.hinges[ok])))
        side = np.sign(np.sin(th[ok])) * np.sign(np.sin(self.hinges[ok]))
        if np.any(side < 0) or float(np.max(np.abs(d), initial=0.0)) > MAX_HINGE_STEP:
            return False
        self.next_hinges = th
        return True

    def has_secant(self, p: float) -> bool:
        """Whether the predictor for ``p`` is a secant (not across the corner at p = 1)."""
        return len(self.states) >= 2 and (self.states[-2].p > 1.0) == (p >= 1.0)

    def step(self, p: float, t: float, stiff: bool) -> bool:
        """Try one corrector step to ``p``; True (and the state recorded) if accepted."""
        frame = self._solve(p, t, stiff)
        if frame is None or not self._same_branch(frame):
            return False
        self.states = [self.states[-1], _State(p, frame)]
        self.hinges = self.next_hinges
        return True

    def advance(self, target: float, h: float, h_max: float, t: float) -> float:
        """Reach path parameter ``target``; returns the step size to go on with.

        Steps are at most ``h_max`` (the frame spacing) and at most ``h_max / 8`` without
        a secant (the first step, and the first after the corner p = 1); halved on failure
        down to ``h_max / 2**MAX_HALVINGS`` (with E_stiff to the last state from the second
        halving on), and doubled again after a success.
        """
        h_min = h_max / 2**MAX_HALVINGS
        halvings = 0
        while self.states[-1].p > target:
            p_cur = self.states[-1].p
            if not self.has_secant(p_cur - h):
                h = min(h, h_max / 8)
            p_new = max(target, p_cur - h)
            if p_cur > 1.0 > p_new:
                p_new = 1.0  # land on the corner between the phases
            if self.step(p_new, t, stiff=halvings >= 2):
                h = min(2 * h, h_max)
                halvings = 0
                continue
            h /= 2
            halvings += 1
            if h < h_min:
                raise _fail(t, f"no converged step down to {h_min:.3g} in the path parameter")
        return h


#: largest accepted turn of any hinge in one step (radians)
MAX_HINGE_STEP = math.radians(30.0)
#: how often a step may be halved before the continuation gives up
MAX_HALVINGS = 6


def continuation(dep: Deployable, frames: int) -> tuple[list[CMesh], FloatArray]:
    """Frames t = 0 .. 1 of the deployment of ``dep`` by continuation (t = 1: the input).

    See :func:`_continuation`; MKL runs :data:`THREADS` threads meanwhile (restored
    afterwards).

    Returns
    -------
    frames : list of CMesh, from the collapsed state to the input.
    times : (frames,) float64, solver time spent to reach each frame (s).
    """
    if THREADS is None:
        return _continuation(dep, frames)
    with threadpool_limits(limits=THREADS, user_api="blas"):
        return _continuation(dep, frames)


def _continuation(dep: Deployable, frames: int) -> tuple[list[CMesh], FloatArray]:
    """Frames t = 0 .. 1 of the deployment of ``dep`` by continuation (t = 1: the input).

    The input is first solved at fixed l and R (the nearest C-mesh at solver precision,
    so the path starts from an exact member). From t = 1 down to 0 each step moves the
    driving data (the centre row and column) to the next path parameter, predicts the
    rest of the mesh by the secant through the last two states and corrects it by
    :func:`solver.solve`. A failed step, or one that leaves the branch (a hinge changes
    side or turns by more than :data:`MAX_HINGE_STEP`: a block of faces folded over), is
    tried again with E_stiff to the last state and then halved; the collapsed frame is
    the closed form of
    :func:`solver.collapse.collapse_deployable`, placed onto the driving data.

    Returns
    -------
    frames : list of CMesh, from the collapsed state to the input.
    times : (frames,) float64, solver time spent to reach each frame (s).
    """
    from .collapse import collapse_deployable

    m = dep.mesh
    R = math.inf if dep.radius is None else dep.radius
    with _quiet_solver():
        base = solve(m, [CLen(), CNorm(), CAngle()], fix_length=dep.edge_length, fix_radius=R)
    if not base.success:
        raise _fail(1.0, f"the input is not a C-mesh to solver precision: {base.message}")
    m1 = CMesh(base.mesh.vertices, m.faces, base.mesh.normals, m.units, m.kind)
    dep1 = replace(dep, mesh=m1)
    try:
        fam = cauchy_data(dep1)
    except NotExact as exc:
        raise NoCauchyData(f"the pinned continuation needs Cauchy data: {exc}") from None
    par = fold_parallel(m1)
    psi_end = fold_target(fam, m1, par)
    p = path_parameters(fam, psi_end, frames)
    t = np.linspace(0.0, 1.0, frames)
    path = _Path(dep1, m1, fam, psi_end)
    out: list[CMesh] = [m1]
    times = np.zeros(frames)
    times[-1] = base.time_s
    h_max = float(np.max(np.diff(p)))
    h = float(p[-1] - p[-2])
    for k in progress(range(frames - 2, 0, -1), total=frames - 2, desc="continuation"):
        t0 = path.time_s
        with _quiet_solver():
            h = path.advance(float(p[k]), h, h_max, float(t[k]))
        times[k] = path.time_s - t0
        f = path.states[-1].mesh
        out.append(
            CMesh(f.vertices, m.faces, f.normals, m.units, m.kind, {"deploy": {"t": float(t[k])}})
        )
    # the collapsed state in closed form, placed onto the driving data at t = 0
    flat = collapse_deployable(dep1, parallel=par)
    _, ids, Xc, _ = path.cross(0.0)
    Rm, c = kabsch(flat.vertices[ids], Xc)
    out.append(
        CMesh(
            flat.vertices @ Rm.T + c,
            m.faces,
            np.asarray(flat.normals) @ Rm.T,
            m.units,
            m.kind,
            {"deploy": {"t": 0.0}},
        )
    )
    log.info(
        "continuation: %d frames, %d solves, %d LM iterations, %.2f s",
        frames,
        path.solves,
        path.iterations,
        path.time_s,
    )
    out.reverse()
    return out, times
