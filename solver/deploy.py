"""A deployment path of exact C-meshes from the collapsed state M' to M (Def. 2.2, §3).

:func:`deployment_path` returns frames at t = 0 (collapsed) ... 1 (the input), every
one a C-mesh with the input's l and gamma, checked with :func:`solver.check`'s figures
(edge length and edge-normal angle deviation, Lemma 2.4) and for folding (no hinge
reaches 0 or 180 degrees before t = 0).

Methods:

* ``"exact"``: the closed-form families of :mod:`solver.deploy_exact` (K-nets and
  offsets of K-nets, Thm 3.1): first the flat grid (K-net) or the net of normals on the
  sphere of radius R (offset) folds open from M', then the strips twist up to M.
* ``"continuation"``: :mod:`solver.deploy_continuation`, the sparse Levenberg-Marquardt
  solver frame by frame, each warm-started from the last, for C-meshes that are not
  exact to 1e-9 (solver output, measured meshes).
  Where the mesh has a Cauchy cross (a full rectangular patch of an offset K-net to
  solver precision) the continuation pins its centre row and column to the exact family
  and reproduces it; otherwise (an irregular boundary, as from ``fabkit design``; hex
  meshes) it takes the general route of :mod:`solver.deploy_general`.
* ``"general"``: always the general route (E_twist with a uniform twist target and
  E_stiff regularisation, no pins, then the rigid fold of Remark 3.9).
* ``"auto"``: exact when the input is an exact family member, else continuation.

The frames are paced by the motion of the centre row and column (equal steps of their
arc length), and placed by the one rigid motion that puts the last frame onto the input.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .collapse import (
    Deployable,
    DeployError,
    DeploymentError,
    collapsed_state,
    fold_parallel,
    require_deployable,
)
from .deploy_exact import (
    EXACT_TOL,
    Family,
    NotExact,
    cauchy_data,
    fold_target,
    kabsch,
    path_parameters,
    phase_params,
)
from .geometry import edge_cosines, edge_lengths, twist
from .kinematics import StripNeighbours, hinge_angles, strip_neighbours, unwrap_frames
from .mesh import CMesh
from .metrics import Metrics, check
from .progress import progress

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Method = Literal["auto", "exact", "continuation", "general"]

#: every frame must be a C-mesh with the input's l and gamma to this (relative to l)
FRAME_TOL = 1e-9
#: samples per phase for pacing the frames by the centre cross's arc length
__all__ = ["DeploymentError", "DeploymentPath", "collapsed_state", "deployment_path"]


@dataclass(frozen=True)
class FrameCheck:
    """How far one frame is from a C-mesh with the input's l and gamma (all relative to l)."""

    edge_std_rel: float
    edge_max_dev_rel: float
    cos_max_dev: float
    length_dev_rel: float
    cos_gamma_dev: float

    @property
    def violation(self) -> float:
        return max(self.edge_max_dev_rel, self.cos_max_dev, self.length_dev_rel, self.cos_gamma_dev)


@dataclass(frozen=True)
class DeploymentPath:
    """A deployment of a C-mesh: frames from the collapsed state (t = 0) to the mesh (t = 1).

    Attributes
    ----------
    frames : list of CMesh
        Frame k at ``t[k]``; ``frames[0]`` is the collapsed state, ``frames[-1]`` the input
        (up to 1e-9 l; exactly the input's placement).
    t : (F,) float64
        Deployment progress, equal steps of the motion.
    metrics : list of Metrics
        :func:`solver.check` of every frame.
    checks : list of FrameCheck
        The C-mesh deviation of every frame against the input's l and gamma.
    hinge_angles : (F, n) float64
        Hinge opening angle at every node (radians, continuous along the path, positive
        in M), NaN at nodes where two strips do not meet.
    twist : (F, e) float64
        Eq. (2) per edge and frame (mesh units).
    method : "exact" or "continuation"
    collapse : "straight" or "circle"
    edge_length : float
    radius : float or None
    units : str
    solve_time_s : (F,) float64
        Solver time per frame (continuation; zeros for exact).
    route : "family", "cauchy" or "general"
        How the frames were made: the exact family, the continuation pinned to the
        Cauchy cross, or the general continuation (:mod:`solver.deploy_general`).
    fold_gap : float or None
        General route: distance of the last solved frame from the closed-form M'
        (max over vertices after a rigid fit, relative to l); None otherwise.
    """

    frames: list[CMesh]
    t: FloatArray
    metrics: list[Metrics]
    checks: list[FrameCheck]
    hinge_angles: FloatArray
    twist: FloatArray
    method: str
    collapse: str
    edge_length: float
    radius: float | None
    units: str
    solve_time_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    route: str = "family"
    fold_gap: float | None = None

    @property
    def max_violation(self) -> float:
        """Largest C-mesh deviation over all frames, relative to l."""
        return max(c.violation for c in self.checks)

    @property
    def collapsed(self) -> CMesh:
        return self.frames[0]

    def _repr_html_(self) -> str:
        """Jupyter: method, collapse, l, R, violation, twist and hinge ranges (Def. 2.2),
        beside the deployed mesh and its collapsed state."""
        from .display import fmt, html_table, mesh_svg

        u = self.units
        H = np.degrees(self.hinge_angles)
        H = H[:, np.isfinite(H).all(axis=0)]
        rng = np.ptp(H, axis=0) if H.size else np.zeros(1)
        rows = [
            ("method / collapse", f"{self.method} / {self.collapse}"),
            ("frames", f"{len(self.frames)} (t = {fmt(self.t[0])} .. {fmt(self.t[-1])})"),
            (
                "l / R",
                f"{fmt(self.edge_length)} {u} / "
                + ("infinite" if self.radius is None else f"{fmt(self.radius)} {u}"),
            ),
            ("max violation", f"{self.max_violation:.3e} x l"),
            ("twist deployed", f"{fmt(float(self.twist[-1].mean()))} {u}"),
            ("hinge range", f"{fmt(float(rng.min()), 4)} .. {fmt(float(rng.max()), 4)} deg"),
        ]
        first, last = self.frames[0], self.frames[-1]
        picture = mesh_svg(last.vertices, last.edges, width=240, height=200) + mesh_svg(
            first.vertices, first.edges, width=240, height=200, colour="#c0392b"
        )
        return html_table("DeploymentPath", rows, picture)

    def hinge_table(self) -> list[dict[str, Any]]:
        """Per node with a hinge: angle in M' and in M and the range along the path (degrees)."""
        H = np.degrees(self.hinge_angles)
        ok = np.flatnonzero(np.isfinite(H).all(axis=0))
        lo, hi = H[:, ok].min(axis=0), H[:, ok].max(axis=0)
        return [
            {
                "node": int(v),
                "angle_collapsed_deg": float(H[0, v]),
                "angle_deployed_deg": float(H[-1, v]),
                "range_deg": float(b - a),
            }
            for v, a, b in zip(ok.tolist(), lo.tolist(), hi.tolist(), strict=True)
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the solver part of ``deploy.json``)."""
        tw = self.twist
        return {
            "units": self.units,
            "method": self.method,
            "route": self.route,
            "collapse": self.collapse,
            "edge_length": self.edge_length,
            "radius": self.radius,
            "frames": len(self.frames),
            "t": [float(x) for x in self.t],
            "max_violation": self.max_violation,
            "twist": {
                "deployed": float(tw[-1].mean()),
                "per_frame": [float(x) for x in tw.mean(axis=1)],
            },
            "hinges": self.hinge_table(),
            "fold_gap": self.fold_gap,
            "frame_checks": [
                {"t": float(t), "violation": c.violation, "edge_std_rel": c.edge_std_rel}
                for t, c in zip(self.t, self.checks, strict=True)
            ],
        }


# ---------------------------------------------------------------- checking
def frame_check(frame: CMesh, dep: Deployable) -> FrameCheck:
    """Deviation of ``frame`` from a C-mesh with ``dep``'s lengths and cos gamma (Lemma 2.4)."""
    assert frame.normals is not None
    V, N, E = frame.vertices, frame.normals, frame.edges
    L = edge_lengths(V, E)
    ell = dep.edge_length
    c0, c1 = edge_cosines(V, N, E)
    c = np.concatenate([c0, c1])
    dev = L - dep.lengths
    # deviation from the frame's own mean length of each length class
    cls = np.unique(dep.lengths, return_inverse=True)[1]
    own = np.bincount(cls, weights=L) / np.bincount(cls)
    if dep.mesh.kind == "hex" and dep.radius is not None:
        target = np.concatenate([dep.lengths, dep.lengths]) / (2 * dep.radius)
        target *= math.copysign(1.0, dep.cos_gamma)
        cos_dev = float(np.max(np.abs(c - target)))
        cg_dev = 0.0
    else:
        cos_dev = float(np.max(np.abs(c - c.mean())))
        cg_dev = abs(float(c.mean()) - dep.cos_gamma)
    return FrameCheck(
        edge_std_rel=float(np.std(L) / ell),
        edge_max_dev_rel=float(np.max(np.abs(L - own[cls])) / ell),
        cos_max_dev=cos_dev,
        length_dev_rel=float(np.max(np.abs(dev)) / ell),
        cos_gamma_dev=cg_dev,
    )


def _require_frame(frame: CMesh, dep: Deployable, t: float, tol: float, method: str) -> FrameCheck:
    fc = frame_check(frame, dep)
    if not fc.violation <= tol:
        raise DeploymentError(
            f"{method} deployment: the frame at t = {t:.4f} is not a C-mesh with the input's "
            f"l and gamma (deviation {fc.violation:.3g} x l > {tol:g})"
        )
    return fc


def _hinges(frames: list[CMesh], nb: StripNeighbours, t: FloatArray, method: str) -> FloatArray:
    """Unwrapped hinge angles (F, n), positive in M at most nodes; refuse a frame that folds.

    A hinge must not reach 0 or 180 degrees before t = 0: every node keeps the sign of
    sin(angle) it has in M (a node may open the other way than most, as at a fold of
    the surface, but never through the flat position).
    """
    H = np.stack([hinge_angles(f.vertices, np.asarray(f.normals), nb) for f in frames])
    ok = np.flatnonzero(np.isfinite(H).all(axis=0))
    sgn = float(np.sign(np.median(H[-1, ok]))) if len(ok) else 1.0
    H = sgn * H
    side = np.sign(np.sin(H[-1, ok]))
    if np.any(side == 0):
        v = int(ok[np.flatnonzero(side == 0)[0]])
        raise DeploymentError(f"the input's strips at node {v} lie flat on each other")
    S = np.sin(H[1:, ok]) * side
    bad = np.argwhere(S <= 1e-9)
    if len(bad):
        k, j = bad[0]
        v = int(ok[j])
        why = (
            f" (it opens the other way in M, {math.degrees(H[-1, v]):.3g} deg, than most nodes)"
            if side[j] < 0
            else ""
        )
        raise DeploymentError(
            f"{method} deployment: at t = {t[k + 1]:.4f} the strips at node {v} fold flat "
            f"or through each other (hinge angle {math.degrees(H[k + 1, v]):.3g} deg){why}"
        )
    # continuous along the path, unwrapped from the deployed end
    return unwrap_frames(H[::-1])[::-1]


def _exact(dep: Deployable, frames: int) -> tuple[list[CMesh], FloatArray, Family]:
    fam = cauchy_data(dep)
    m = dep.mesh
    psi_end = fold_target(fam, m, fold_parallel(m))
    p = path_parameters(fam, psi_end, frames)
    XN = [fam.frame(*phase_params(fam, psi_end, float(pk))) for pk in p]
    Rm, c = kabsch(XN[-1][0], m.vertices)
    err = float(np.max(np.abs(XN[-1][0] @ Rm.T + c - m.vertices))) / dep.edge_length
    if err > EXACT_TOL:
        raise NotExact(
            f"the mesh is not an exact K-net or K-net offset: rebuilt from its Cauchy data it "
            f"differs by {err:.3g} x l (> {EXACT_TOL:g}); use the continuation method"
        )
    out = [
        CMesh(X @ Rm.T + c, m.faces, N @ Rm.T, m.units, m.kind, {"deploy": {"t": float(tk)}})
        for (X, N), tk in zip(XN, np.linspace(0.0, 1.0, frames), strict=True)
    ]
    return out, p, fam


# ------------------------------------------------------------------ public
def deployment_path(
    mesh: CMesh,
    frames: int = 60,
    method: Method = "auto",
    *,
    tol: float = 1e-6,
) -> DeploymentPath:
    """A deployment path of exact C-meshes from the collapsed state to ``mesh`` (Def. 2.2).

    Parameters
    ----------
    mesh : CMesh
        A C-mesh within ``tol``: quad (any simply connected lattice patch) or hex.
    frames : int
        Number of frames F >= 2, at t = 0, 1/(F-1), ..., 1.
    method : "auto", "exact", "continuation" or "general"
        See the module docstring; "continuation" takes the general route where the
        mesh has no Cauchy cross.
    tol : float
        Tolerance of the input's C-mesh check (relative to l, as ``fabkit check --tol``).

    Returns
    -------
    DeploymentPath

    Raises
    ------
    DeployError
        The input cannot deploy (not a C-mesh, not simply connected, ...), or
        ``method="exact"`` for a mesh that is not an exact family member.
    DeploymentError
        A frame could not be made a C-mesh; the message names t.
    """
    if method not in ("auto", "exact", "continuation", "general"):
        raise DeployError(
            f"`method` must be 'auto', 'exact', 'continuation' or 'general', got {method!r}"
        )
    if not (isinstance(frames, (int, np.integer)) and frames >= 2):
        raise DeployError(f"`frames` must be an integer >= 2, got {frames!r}")
    frames = int(frames)
    dep = require_deployable(mesh, tol)
    if method == "exact" and dep.mesh.kind == "hex":
        raise NotExact("the exact families are quad meshes (K-nets and their offsets)")
    times = np.zeros(frames)
    used, route, gap = method, "family", None
    if method in ("auto", "exact") and dep.mesh.kind == "quad":
        try:
            out, _, _ = _exact(dep, frames)
            used = "exact"
        except NotExact as exc:
            if method == "exact":
                raise
            log.info("not an exact family member (%s): continuation", exc)
    if used != "exact":
        out, times, route, gap = _continuation(dep, frames, general=used == "general")
        used = "continuation"
    return _finish(out, dep, used, times, tol, route, gap)


def _continuation(
    dep: Deployable, frames: int, *, general: bool
) -> tuple[list[CMesh], FloatArray, str, float | None]:
    """Frames by the pinned continuation where a Cauchy cross exists, else the general route."""
    from .deploy_continuation import NoCauchyData, continuation
    from .deploy_general import general_continuation

    if not general and dep.mesh.kind == "quad":
        try:
            out, times = continuation(dep, frames)
            return out, times, "cauchy", None
        except NoCauchyData as exc:
            log.info("%s: the general continuation", exc)
    g = general_continuation(dep, frames)
    return g.frames, g.times, "general", g.fold_gap


def _finish(
    out: list[CMesh],
    dep: Deployable,
    method: str,
    times: FloatArray,
    tol: float,
    route: str = "family",
    fold_gap: float | None = None,
) -> DeploymentPath:
    """Check every frame and measure hinges and twist: the :class:`DeploymentPath`."""
    frames = len(out)
    t = np.linspace(0.0, 1.0, frames)
    checks = [
        _require_frame(f, dep, float(tk), FRAME_TOL, method)
        for f, tk in progress(zip(out, t, strict=True), total=frames, desc="checking frames")
    ]
    metrics = [check(f, tol=max(tol, FRAME_TOL)) for f in out]
    H = _hinges(out, strip_neighbours(dep.mesh), t, method)
    E = dep.mesh.edges
    T = np.stack([twist(f.vertices, np.asarray(f.normals), E) for f in out])
    return DeploymentPath(
        frames=out,
        t=t,
        metrics=metrics,
        checks=checks,
        hinge_angles=H,
        twist=T,
        method=method,
        collapse=dep.collapse,
        edge_length=dep.edge_length,
        radius=dep.radius,
        units=dep.mesh.units,
        solve_time_s=times,
        route=route,
        fold_gap=fold_gap,
    )
