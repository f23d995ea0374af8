"""Deployment of any C-mesh by continuation on the deployment energies of §2.1.

The route of the paper's §2.1, for C-meshes that are not members of an exact family
(solver output, a scan's as-built mesh, a ``fabkit design`` result with an irregular
boundary, hex meshes): no Cauchy data and no pinned vertices.

Two phases, each a sequence of Levenberg-Marquardt solves at fixed l and R
(``fix_length``, ``fix_radius``: the C-mesh constraints c_len, c_norm, c_angle of
§2.1), every solve warm-started from the secant through the last two frames:

1. **Untwisting** (t from 1 down to ``t_flat``). By Prop. 3.2 the twist of Eq. (2) is
   uniform over a C-mesh and ``twist^2 = l^2 (|n(v) - n(w)|^2 - l^2 / R^2)`` (the
   other terms of Eq. (2) are fixed by l and gamma). E_twist with the uniform target
   ``|n(v) - n(w)|^2 = l^2/R^2 + u^2 (|n_1(v) - n_1(w)|^2 - l^2/R^2)`` drives the twist to
   ``u`` times its deployed value, u = (t - t_flat) / (1 - t_flat); it is held as a
   constraint (:class:`solver.deploy_continuation.TwistTarget`). The family of C-meshes
   with one twist level is large (the Cauchy data are free functions, §3.1): the frame
   is the one the damped Gauss-Newton correction (:data:`MU0`) reaches from the
   predictor, a nearby C-mesh of that level. E_stiff to the previous frame can be
   switched on (:data:`STIFF_WEIGHT`; it picks the frame whose vertex stars changed
   least) but is off: it costs twice the LM iterations (docs/deploy.md §3.1). At u = 0
   the squared target is degenerate, so the twist-free frame is solved with the
   vector form of Eq. (2),
   ``(n(v) - n(w)) x (v - w) = 0`` (:class:`TwistFree`): the flat rhombic grid of a
   K-net (Fig. 4, left) or the net of normals on the sphere of radius R of an offset.
2. **Folding** (t from ``t_flat`` to 0), at zero twist: the strips are rigid and
   untwisted, the mesh a mechanism of rhombi (Remark 3.9). A soft E_stiff whose
   targets interpolate the squared link distances of the twist-free frame and of the
   closed-form collapsed state M' (:func:`solver.collapse.collapse_deployable`)
   drives the fold; again its weight decays to 0, so each frame is a C-mesh with zero
   twist. The last frame (t = 0) is M' itself, placed by the rigid motion that best fits
   the last folded frame; how far that frame is from M' is logged and kept
   (:attr:`GeneralPath.fold_gap`).

Hex meshes (Fig. 14, wider sense) use the same energies with their two length
classes; a path is found or the error names t and why (docs/deploy.md §3.1).

Every corrector solve of a phase shares one :class:`solver.lm.SolveCache` (the
pattern of J^T J and the symbolic factorisation), and MKL runs
:data:`solver.deploy_continuation.THREADS` threads meanwhile.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from . import deploy_continuation
from .collapse import Deployable, DeploymentError, collapse_deployable, fold_parallel
from .deploy_continuation import TwistTarget
from .deploy_exact import kabsch
from .energies import CAngle, CLen, CNorm, Context, Residual, Schedule, Term, link_pairs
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
MAX_ITER = 15
#: share of the path's t given to folding (t in [0, T_FLAT]); the rest untwists
T_FLAT = 0.5
#: largest accepted turn of any hinge in one step (radians); more means another branch
MAX_HINGE_STEP = math.radians(30.0)
#: how often a step may be halved before the continuation gives up
MAX_HALVINGS = 6
#: E_stiff weight to the previous frame while untwisting, and its decay; 0 leaves it out.
#: Off: at 5,000 vertices any weight (1e-3 .. 0.1, for one iteration) took 6-9 LM
#: iterations per frame instead of 3-4 (the constraints then crawl along the family's
#: soft modes at 1e-6 for several iterations); the frame is then the damped
#: Gauss-Newton projection of the secant predictor, i.e. the nearby C-mesh of that
#: twist level
STIFF_WEIGHT = 0.0
STIFF_ITERATIONS = 1
#: weight of the fold targets (a soft E_stiff) and its decay; from the second iteration
#: on only the constraints act (3 instead of 4 iterations a frame, same fold)
FOLD_WEIGHT = 1.0
FOLD_ITERATIONS = 1
#: initial LM damping of the path's corrector solves (relative, see solver.solve's mu0):
#: the secant predictor is close, so little damping is needed; 1e-6 (solve's default)
#: took 5-6 iterations per untwisting frame at 5,000 vertices, 1e-8 3-4
MU0 = 1e-8

#: rows (c, i, j) with (c, i, j) a cyclic permutation of (0, 1, 2): (a x b)_c = a_i b_j - a_j b_i
_CYCLIC = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])


# ------------------------------------------------------------------ terms
@dataclass(frozen=True, eq=False)
class TwistFree(Term):
    """Zero twist, Eq. (2) as a vector: ``(n(v) - n(w)) x (v - w) = 0`` per edge (3 rows).

    Row c of ``a x b`` is ``a_i b_j - a_j b_i`` with (c, i, j) cyclic: it depends on
    the two other components of each vector only, so every row has 8 columns (not
    12), which halves the products of J^T J.
    """

    constraint = True

    def default_name(self) -> str:
        return "twist_free"

    def bind(self, ctx: Context) -> Residual:
        E = ctx.mesh.edges
        m = len(E)
        iN, iX = ctx.vars.index("N"), ctx.vars.index("X")
        vars_ = ctx.vars
        I, J_ = _CYCLIC[:, 1], _CYCLIC[:, 2]  # (3,): the other two components of row c
        v, w = E[:, 0], E[:, 1]
        cols = np.stack(
            [
                iN[v][:, I],
                iN[v][:, J_],
                iN[w][:, I],
                iN[w][:, J_],
                iX[v][:, I],
                iX[v][:, J_],
                iX[w][:, I],
                iX[w][:, J_],
            ],
            axis=2,
        ).reshape(3 * m, 8)
        cols = np.ascontiguousarray(cols)

        def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            N, X = vars_.get(x, "N"), vars_.get(x, "X")
            a = N[v] - N[w]
            b = X[v] - X[w]
            ai, aj, bi, bj = a[:, I], a[:, J_], b[:, I], b[:, J_]
            r = (ai * bj - aj * bi).reshape(-1)
            # d/da_i = b_j, d/da_j = -b_i, d/db_i = -a_j, d/db_j = a_i; w's columns negated
            Jv = np.stack([bj, -bi, -bj, bi, -aj, ai, aj, -ai], axis=2).reshape(3 * m, 8)
            return r, Jv

        return self._residual(cols, evaluate)


@dataclass(frozen=True, eq=False)
class LinkTarget(Term):
    """E_stiff (§2.1) with explicit targets: ``|v_i - v_i+1|^2 - values`` over vertex links.

    ``values`` are squared distances in mesh units, one per row of
    :func:`solver.energies.link_pairs`.
    """

    values: Any = None

    def default_name(self) -> str:
        return "link_target"

    def bind(self, ctx: Context) -> Residual:
        P = link_pairs(ctx.mesh)
        t = np.asarray(self.values, dtype=np.float64).reshape(-1)
        if t.shape != (len(P),) or not np.all(np.isfinite(t)):
            raise SolverError(f"{self.name}: `values` must be {len(P)} finite numbers")
        t = t / ctx.scale**2
        iX = ctx.vars.index("X")
        vars_ = ctx.vars
        cols = np.ascontiguousarray(np.concatenate([iX[P[:, 0]], iX[P[:, 1]]], axis=1))

        def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            X = vars_.get(x, "X")
            d = X[P[:, 0]] - X[P[:, 1]]
            return np.einsum("ij,ij->i", d, d) - t, np.concatenate([2 * d, -2 * d], axis=1)

        return self._residual(cols, evaluate)


def link_distances2(mesh: CMesh) -> FloatArray:
    """Squared distances of the link pairs (:func:`solver.energies.link_pairs`) of ``mesh``."""
    P = link_pairs(mesh)
    d = mesh.vertices[P[:, 0]] - mesh.vertices[P[:, 1]]
    return np.einsum("ij,ij->i", d, d)


# ------------------------------------------------------------------ the path
@dataclass(frozen=True)
class GeneralPath:
    """Frames and figures of :func:`general_continuation`.

    Attributes
    ----------
    frames : list of CMesh
        t = 0 (M') .. 1 (the input solved at fixed l and R).
    times : (F,) float64
        Solver time spent to reach each frame (s).
    solves, iterations : int
        Corrector solves tried and LM iterations of the accepted ones.
    fold_gap : float
        Distance (max over vertices, relative to l) between the last folded frame and
        M' after the best rigid fit (how far the last step of the fold is).
    twist_free_index : int
        Index of the twist-free frame between the two phases.
    """

    frames: list[CMesh]
    times: FloatArray
    solves: int
    iterations: int
    fold_gap: float
    twist_free_index: int
    stats: dict[str, float] = field(default_factory=dict)


class _Follower:
    """Predictor-corrector for one phase, with step halving and a branch check."""

    def __init__(self, dep: Deployable, start: CMesh) -> None:
        self.dep = dep
        self.R = math.inf if dep.radius is None else dep.radius
        self.nb = strip_neighbours(start)
        self.states: list[tuple[float, CMesh]] = [(1.0, start)]
        self.hinges = self._hinges(start)
        self.solves = 0
        self.iterations = 0
        self.time_s = 0.0
        self.why = ""
        self.folding = False  # the phase, for the reasons given
        # one pattern per phase: its normal equations and symbolic analysis are kept
        self.cache = SolveCache()
        classes = np.unique(dep.lengths, return_inverse=True)
        self.fix_length: float | list[float] = (
            dep.edge_length if len(classes[0]) == 1 else [float(x) for x in classes[0]]
        )
        self.edge_classes = None if len(classes[0]) == 1 else classes[1]

    def _hinges(self, m: CMesh) -> FloatArray:
        return hinge_angles(m.vertices, np.asarray(m.normals), self.nb)

    def predict(self, s: float) -> CMesh:
        """Secant through the last two states (at most twice the last step ahead)."""
        s1, m1 = self.states[-1]
        X, N = m1.vertices.copy(), np.asarray(m1.normals).copy()
        if len(self.states) >= 2:
            s0, m0 = self.states[-2]
            f = min(2.0, (s - s1) / (s1 - s0))
            X = X + f * (X - m0.vertices)
            N = normalize(N + f * (N - np.asarray(m0.normals)))
        m = self.dep.mesh
        return CMesh(X, m.faces, N, m.units, m.kind)

    def corrector(self, init: CMesh, terms: list[Term], mu0: float = MU0) -> CMesh | None:
        """``init`` solved at fixed l and R with ``terms``; None (and ``why``) if it fails."""
        from .deploy_continuation import _quiet_solver

        self.solves += 1
        with _quiet_solver():
            res = solve(
                init,
                [CLen(), CNorm(), CAngle(), *terms],
                fix_length=self.fix_length,
                fix_radius=self.R,
                edge_classes=self.edge_classes,
                ctol=CTOL,
                max_iter=MAX_ITER,
                mu0=mu0,
                cache=self.cache,
            )
        self.time_s += res.time_s
        if not res.success or res.status == 5:
            log.debug("corrector failed: %s (violation %.3g)", res.message, res.max_violation)
            self.why = f"{res.message} (max violation {res.max_violation:.3g})"
            return None
        self.iterations += res.nit
        return res.mesh

    def same_branch(self, frame: CMesh) -> FloatArray | None:
        """The frame's hinge angles if no hinge flips or jumps by MAX_HINGE_STEP, else None."""
        th = self._hinges(frame)
        ok = np.flatnonzero(np.isfinite(th) & np.isfinite(self.hinges))
        d = np.angle(np.exp(1j * (th[ok] - self.hinges[ok])))
        side = np.sign(np.sin(th[ok])) * np.sign(np.sin(self.hinges[ok]))
        if np.any(side < 0):
            v = int(ok[np.flatnonzero(side < 0)[0]])
            self.why = (
                f"the strips at node {v} would fold flat onto each other (hinge angle "
                f"{math.degrees(float(self.hinges[v])):.3g} deg -> "
                f"{math.degrees(float(th[v])):.3g} deg)"
            )
            if self.folding:
                self.why += (
                    "; the fold (corner angles interpolated linearly to M') closes this "
                    "hinge before the collapsed state, where every hinge reaches 180 deg "
                    "(seen on hex meshes: docs/deploy.md §3.1)"
                )
            return None
        if float(np.max(np.abs(d), initial=0.0)) > MAX_HINGE_STEP:
            v = int(ok[int(np.argmax(np.abs(d)))])
            self.why = f"the hinge at node {v} jumps (another branch)"
            return None
        return th

    def advance(self, target: float, h: float, h_max: float, terms_at: Any, t: float) -> float:
        """Follow the phase parameter from the last state down to ``target``; the next step."""
        h_min = h_max / 2**MAX_HALVINGS
        while self.states[-1][0] > target + 1e-15:
            s_cur = self.states[-1][0]
            s_new = s_cur - h
            if s_new <= target + 1e-9 * h_max:
                # land on the target exactly: s_cur - h may stop 1e-17 short of it, and
                # the twist-free frame (u = 0) must be solved with TwistFree, not with the
                # squared target at u = 1e-17 (degenerate: the twist then stays ~1e-6 l)
                s_new = target
            frame = self.corrector(self.predict(s_new), terms_at(s_new, self.states[-1][1]))
            th = None if frame is None else self.same_branch(frame)
            if frame is not None and th is not None:
                self.states = [self.states[-1], (s_new, frame)]
                self.hinges = th
                h = min(2 * h, h_max)
                continue
            h /= 2
            if h < h_min:
                raise DeploymentError(
                    f"continuation: the frame at t = {t:.4f} could not be solved: no converged "
                    f"step down to {h_min:.3g} in the phase parameter (from {s_cur:.4f}); "
                    f"last: {self.why}"
                )
        return h


def _twist_terms(level_1: FloatArray, floor: FloatArray) -> Any:
    """Terms of the untwisting phase at twist fraction u (E_stiff to the previous frame)."""
    from .energies import Stiff

    def terms_at(u: float, prev: CMesh) -> list[Term]:
        extra: list[Term] = []
        if STIFF_WEIGHT > 0:
            extra.append(Stiff(Schedule(STIFF_WEIGHT, 0.0, STIFF_ITERATIONS), target=prev))
        if u <= 0.0:
            return [TwistFree(), *extra]
        return [TwistTarget(values=floor + u * u * (level_1 - floor)), *extra]

    return terms_at


def _fold_terms(d_flat: FloatArray, d_coll: FloatArray, chord: float) -> Any:
    """Terms of the folding phase at fold parameter s (1: twist-free, 0: collapsed).

    Each link pair (v_i, v_i+1) of a corner spans the angle beta of that corner's
    rhombus, ``|v_i - v_i+1| = chord sin(beta / 2)`` with ``chord = 2 l``. The angles,
    not the distances, are interpolated: on a flat rhombic grid every face angle is
    the difference of two zone angles (Remark 3.9), so interpolating the face angles
    linearly is the rigid mechanism itself, consistent over the mesh, and no hinge
    passes through the flat position before t = 0.
    """
    b_flat = 2.0 * np.arcsin(np.clip(np.sqrt(d_flat) / chord, 0.0, 1.0))
    b_coll = 2.0 * np.arcsin(np.clip(np.sqrt(d_coll) / chord, 0.0, 1.0))

    def terms_at(s: float, prev: CMesh) -> list[Term]:
        target = (chord * np.sin(0.5 * (s * b_flat + (1.0 - s) * b_coll))) ** 2
        drive = LinkTarget(Schedule(FOLD_WEIGHT, 0.0, FOLD_ITERATIONS), values=target)
        return [TwistFree(), drive]

    return terms_at


def _frame(m: CMesh, f: CMesh, t: float) -> CMesh:
    return CMesh(f.vertices, m.faces, f.normals, m.units, m.kind, {"deploy": {"t": float(t)}})


def _untwist(path: _Follower, t: FloatArray, k_flat: int, times: FloatArray) -> dict[int, CMesh]:
    """Frames k = F-2 .. k_flat of the untwisting phase (phase parameter u)."""
    m = path.dep.mesh
    N = np.asarray(m.normals)
    E = m.edges
    d = N[E[:, 0]] - N[E[:, 1]]
    level_1 = np.einsum("ij,ij->i", d, d)
    if m.kind == "quad":  # uniform by Prop. 3.2: the mean removes the solver's rounding
        level_1 = np.full(len(E), float(level_1.mean()))
    # twist 0: |n(v) - n(w)| = l_e / R (each edge's own length, hex in the wider sense)
    floor = (
        np.zeros(len(E)) if path.dep.radius is None else (path.dep.lengths / path.dep.radius) ** 2
    )
    terms_at = _twist_terms(level_1, floor)
    F = len(t)
    u = (t - t[k_flat]) / (1.0 - t[k_flat])
    h_max = float(1.0 / max(F - 1 - k_flat, 1))
    h = h_max / 4
    out: dict[int, CMesh] = {}
    for k in progress(range(F - 2, k_flat - 1, -1), total=F - 1 - k_flat, desc="untwisting"):
        t0 = path.time_s
        h = path.advance(max(float(u[k]), 0.0), h, h_max, terms_at, float(t[k]))
        times[k] = path.time_s - t0
        out[k] = path.states[-1][1]
    return out


def _fold(
    path: _Follower, flat: CMesh, coll: CMesh, t: FloatArray, k_flat: int, times: FloatArray
) -> dict[int, CMesh]:
    """Frames k = k_flat-1 .. 1 of the folding phase (phase parameter s = t / t_flat)."""
    chord = 2.0 * float(np.max(path.dep.lengths))
    terms_at = _fold_terms(link_distances2(flat), link_distances2(coll), chord)
    path.states = [(1.0, flat)]
    path.folding = True
    s = t / t[k_flat]
    h_max = float(1.0 / max(k_flat, 1))
    h = h_max / 4
    out: dict[int, CMesh] = {}
    for k in progress(range(k_flat - 1, 0, -1), total=max(k_flat - 1, 0), desc="folding"):
        t0 = path.time_s
        h = path.advance(float(s[k]), h, h_max, terms_at, float(t[k]))
        times[k] = path.time_s - t0
        out[k] = path.states[-1][1]
    return out


def general_continuation(dep: Deployable, frames: int) -> GeneralPath:
    """Frames t = 0 .. 1 of the deployment of any C-mesh (see the module docstring).

    Parameters
    ----------
    dep : Deployable
        An accepted C-mesh (:func:`solver.collapse.require_deployable`): quad with any
        boundary, or hex.
    frames : int
        F >= 2 frames at t = k / (F - 1).

    Returns
    -------
    GeneralPath

    Raises
    ------
    DeploymentError
        A frame could not be solved; the message names t.

    Notes
    -----
    MKL runs :data:`solver.deploy_continuation.THREADS` threads meanwhile (restored
    afterwards).
    """
    threads = deploy_continuation.THREADS
    if threads is None:
        return _general_continuation(dep, frames)
    with threadpool_limits(limits=threads, user_api="blas"):
        return _general_continuation(dep, frames)


def _general_continuation(dep: Deployable, frames: int) -> GeneralPath:
    """:func:`general_continuation` with the thread limits set."""
    m = dep.mesh
    tick = time.perf_counter()
    first = _Follower(dep, m)
    base = first.corrector(m, [], mu0=1e-6)  # solve's default: the input moves least
    base_time = first.time_s
    if base is None:
        raise DeploymentError(
            "continuation: the frame at t = 1.0000 could not be solved: the input is not a "
            "C-mesh to solver precision at fixed l and R"
        )
    m1 = CMesh(base.vertices, m.faces, base.normals, m.units, m.kind, dict(m.metadata), m.extra)
    dep1 = replace(dep, mesh=m1)
    path = _Follower(dep1, m1)
    t = np.linspace(0.0, 1.0, frames)
    times = np.zeros(frames)
    times[-1] = base_time
    k_flat = int(round(T_FLAT * (frames - 1))) if frames > 2 else 0
    out: dict[int, CMesh] = {frames - 1: m1}
    if frames > 2:
        out.update(_untwist(path, t, k_flat, times))
        flat = out[k_flat]
        par = fold_parallel(flat)
        coll = collapse_deployable(dep1, parallel=par)
        out.update(_fold(path, flat, coll, t, k_flat, times))
        last = out[1] if k_flat > 1 else flat
    else:
        coll = collapse_deployable(dep1, parallel=fold_parallel(m1))
        last = m1
    Rm, c = kabsch(coll.vertices, last.vertices)
    placed = coll.vertices @ Rm.T + c
    gap = float(np.max(np.linalg.norm(placed - last.vertices, axis=1))) / dep.edge_length
    out[0] = CMesh(placed, m.faces, np.asarray(coll.normals) @ Rm.T, m.units, m.kind)
    frames_out = [_frame(m, out[k], float(t[k])) for k in range(frames)]
    log.info(
        "general continuation: %d frames, %d solves, %d LM iterations, %.2f s solving "
        "(%.2f s in all), fold gap %.3g l",
        frames,
        path.solves,
        path.iterations,
        path.time_s,
        time.perf_counter() - tick,
        gap,
    )
    return GeneralPath(
        frames=frames_out,
        times=times,
        solves=path.solves,
        iterations=path.iterations,
        fold_gap=gap,
        twist_free_index=k_flat,
    )
