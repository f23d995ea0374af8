"""Registration of a scan to the design's strip model (Open3D, REFERENCE.md).

Global: FPFH features on voxel-downsampled clouds, RANSAC feature matching
from several seeds and the design's symmetric flips, each candidate refined
by a short ICP; the best by fitness wins. Local: robust point-to-plane ICP
(Tukey loss) against densely sampled design walls with exact wall normals,
optionally followed by a scale estimate. The *ambiguity* is the fitness of the
best candidate whose pose is clearly different from the winner (a symmetric
flip that fits as well is a warning sign).

Scale (issue #17 item 6): every level of the search works on a scan cloud of
bounded size (voxel clouds capped by seeded random subsets, :class:`_Levels`),
so the search costs about the same for 10^5 and 2 x 10^6 points; the feature
correspondences are found once for all RANSAC seeds (:func:`_feature_matches`);
ICP is this module's own robust point-to-plane Gauss-Newton (:func:`_icp`) on
k-d trees built once per design level (Open3D's ``registration_icp`` rebuilds
the target's tree on every call); the lattice search takes a quick look at every
shifted pose and refines only the best few; the full-resolution ICP runs once,
on at most ``icp_points`` points. The scan's cost is linear (voxel clouds, one
sort for the l/40 thinning); the design's levels grow with the model.

All lengths are mm; the scan has been converted to mm before. ``transform``
maps scan coordinates (mm) into the design frame: ``x_design = s R x + t``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .mismatch import SUPPORT_MAX, SUPPORT_SPACINGS, Mismatch
from .workers import open3d_threads, spare_threads

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

log = logging.getLogger(__name__)

#: k-d tree queries run on this many threads (scipy's ``workers``; the result does not
#: depend on it, unlike Open3D's multi-threaded RANSAC); None: :func:`spare_threads` (two
#: here, one in a daemonic batch worker; 40 x 30 / 2 M points: register 7.6 s against
#: 8.2 s on one, idle machine)
WORKERS: int | None = None
#: An ICP level ends when a step moves the points by less than this times its Tukey
#: width (the level's resolution: l at the shape level, 0.0033 l at the final one).
ICP_STEP = 0.01
#: FPFH + RANSAC use the features of at most this many scan points (at the global voxel).
RANSAC_POINTS = 5_000
#: The wall-level ICP of every candidate uses at most this many scan points.
LOCAL_POINTS = 5_000
#: The lattice search's quick look at a shifted pose uses at most this many of them ...
QUICK_POINTS = 2_000
#: ... and refines the best this many with all of them.
LATTICE_FINALISTS = 2
#: The medium level (voxel l/10) has at most this many scan points ...
MEDIUM_POINTS = 20_000
#: ... and at most this many of them judge the candidates.
JUDGE_POINTS = 5_000
#: Entries of a block of feature distances in :func:`_feature_matches` (4 bytes each).
_MATCH_BLOCK = 4_000_000


@dataclass(frozen=True)
class Registration:
    """The result of :func:`register`.

    Attributes
    ----------
    transform : (4, 4) float64, scan (mm) to design; the scale is in the 3x3 block.
    scale : float, 1.0 unless estimated.
    fitness : fraction of scan points within ``tau`` of the design model.
    rmse : RMS distance of those inliers, mm.
    coverage : fraction of design samples within ``tau`` of a scan point.
    ambiguity : fitness of the best clearly different pose (0 when none).
    tau : inlier distance, mm.
    voxel : voxel size of the global registration, mm.
    candidates : the poses tried (fitness, rotation angle to the winner, source).
    coverage_radius : mm, a design sample within this of a scan point is covered
        (``tau``, or more on a sparse scan: 2.5 times the median spacing of the
        fine ICP points, at most 0.15 l).
    mismatch : the two-way comparison of design and scan (:mod:`scans.mismatch`),
        set by :func:`scans.stages.register`; None before.
    """

    transform: FloatArray
    scale: float
    fitness: float
    rmse: float
    coverage: float
    ambiguity: float
    tau: float
    voxel: float
    candidates: list[dict[str, Any]] = field(default_factory=list)
    coverage_radius: float = math.nan
    mismatch: Mismatch | None = None

    def to_dict(self) -> dict[str, Any]:
        """``registration`` of ``report.json`` (before the report's final transform)."""
        return {
            "fitness": self.fitness,
            "rmse": self.rmse,
            "scale": self.scale,
            "transform": self.transform.tolist(),
            "transform_doc": "maps scan coordinates (mm) to the design frame (mm)",
            "coverage": self.coverage,
            "ambiguity": self.ambiguity,
            "tau": self.tau,
            "voxel": self.voxel,
            "candidates": self.candidates,
            "coverage_radius": self.coverage_radius,
            "mismatch": self.mismatch.to_dict() if self.mismatch is not None else None,
        }


def _cloud(P: FloatArray, N: FloatArray | None = None) -> Any:
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(P)))
    if N is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(N))
    return pc


def _fpfh(pc: Any, voxel: float, indices: IntArray | None = None) -> Any:
    """Normals (radius 2 voxel) and FPFH features (radius 5 voxel) of ``pc``, of the points
    ``indices`` only when given (their neighbourhoods are still the whole cloud)."""
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    reg = o3d.pipelines.registration
    # each point's normal and feature from its own neighbourhood: any thread count
    with open3d_threads(spare_threads()):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        if indices is None:
            return reg.compute_fpfh_feature(pc, param)
        return reg.compute_fpfh_feature(pc, param, [int(i) for i in indices])


def _nearest_rows(X: NDArray[np.float32], Y: NDArray[np.float32]) -> IntArray:
    """For each row of ``X`` the index of its nearest row of ``Y`` (Euclidean), by blocks
    of ``|y|^2 - 2 x.y`` (the ``|x|^2`` term does not change the order)."""
    y2 = np.einsum("ij,ij->i", Y, Y)
    out = np.empty(len(X), dtype=np.int64)
    step = max(1, _MATCH_BLOCK // max(len(Y), 1))
    for a in range(0, len(X), step):
        D = X[a : a + step] @ Y.T
        D *= -2.0
        D += y2
        out[a : a + step] = np.argmin(D, axis=1)
    return out


def _feature_matches(Fs: FloatArray, Ft: FloatArray, *, mutual: bool = True) -> IntArray:
    """Nearest-neighbour matches of the feature rows ``Fs`` among ``Ft``, by brute force.

    The correspondences of Open3D's ``registration_ransac_based_on_feature_matching``
    (each source feature's nearest target feature; with ``mutual``, only the pairs
    that are each other's nearest, unless fewer than 9 are), found by blocks of
    squared distances (float32 BLAS on one thread: several threads were slower on
    the shared 2 cores) instead of a k-d tree, which in 33 dimensions visits most of
    the tree: 17 s per direction for 25 000 features of a 40 x 30 model, against
    under a second for both here. Ties and float32 rounding may pick another of two
    nearly equidistant features.

    Parameters
    ----------
    Fs : (ns, f) float64 source features; Ft : (nt, f) float64 target features.
    mutual : keep only mutual nearest neighbours.

    Returns
    -------
    (c, 2) int32 pairs (source row, target row), by increasing source row.
    """
    from threadpoolctl import threadpool_limits

    A = np.ascontiguousarray(Fs, dtype=np.float32)
    B = np.ascontiguousarray(Ft, dtype=np.float32)
    with threadpool_limits(limits=1, user_api="blas"):
        to_t = _nearest_rows(A, B)
        to_s = _nearest_rows(B, A) if mutual else None
    src = np.arange(len(A), dtype=np.int64)
    keep = to_s[to_t] == src if to_s is not None else np.ones(len(A), dtype=bool)
    if keep.sum() < 9:  # Open3D's rule: too few mutual pairs, use them all
        keep[:] = True
    return np.column_stack([src[keep], to_t[keep]]).astype(np.int32)


def rotation_vector(om: FloatArray) -> FloatArray:
    """The rotation about ``om / |om|`` by ``|om|`` radians (Rodrigues' formula), 3 x 3."""
    th = float(np.linalg.norm(om))
    if th == 0:
        return np.eye(3)
    a = om / th
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def rotation_angle_deg(R: FloatArray) -> float:
    """The angle (degrees) of the rotation ``R`` (its 3 x 3 block)."""
    c = (np.trace(R[:3, :3]) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def evaluate(
    tree: Any, P: FloatArray, T: FloatArray, tau: float
) -> tuple[float, float, FloatArray]:
    """Fitness and inlier RMSE of scan points ``P`` mapped by ``T`` against ``tree``."""
    Q = P @ T[:3, :3].T + T[:3, 3]
    d, _ = tree.query(Q, distance_upper_bound=tau, workers=WORKERS or spare_threads())
    inl = np.isfinite(d)
    fit = float(inl.mean()) if len(d) else 0.0
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else math.inf
    return fit, rmse, d


@dataclass(frozen=True)
class _Target:
    """A level of the design model that ICP aligns to: points, their normals and the
    k-d tree of the points, built once and reused by every ICP call on this level."""

    points: FloatArray
    normals: FloatArray
    tree: Any

    @classmethod
    def of(cls, P: FloatArray, N: FloatArray, tree: Any = None) -> _Target:
        """The target of points ``P`` (p, 3) with normals ``N`` (p, 3); ``tree`` if built."""
        from scipy.spatial import cKDTree

        P = np.ascontiguousarray(P, dtype=np.float64)
        return cls(P, np.ascontiguousarray(N, dtype=np.float64), tree or cKDTree(P))

    @classmethod
    def of_cloud(cls, pc: Any) -> _Target:
        """The target of an Open3D point cloud with normals."""
        return cls.of(np.asarray(pc.points), np.asarray(pc.normals))


def _rigid_step(x: FloatArray, c: FloatArray) -> FloatArray:
    """The rigid motion of the small rotation ``x[:3]`` (axis times angle) about ``c``
    followed by the translation ``x[3:]``, as a 4 x 4 matrix."""
    om, dt = x[:3], x[3:]
    R = rotation_vector(om)
    S = np.eye(4)
    S[:3, :3] = R
    S[:3, 3] = c + dt - R @ c
    return S


def _plane_step(
    q: FloatArray, p: FloatArray, n: FloatArray, k: float
) -> tuple[FloatArray, float] | None:
    """One Gauss-Newton step of robust point-to-plane alignment of ``q`` onto the planes
    (``p``, ``n``), Tukey weights of width ``k``: the motion (4, 4) and how far it moves
    the points (RMS radius times the angle plus the translation); None when the weights
    vanish."""
    r = np.einsum("ij,ij->i", q - p, n)
    w = np.where(np.abs(r) < k, (1 - (r / k) ** 2) ** 2, 0.0)
    sw = float(w.sum())
    if sw <= 0:
        return None
    c = (w @ q) / sw
    qc = q - c
    s = max(float(np.sqrt(np.mean(np.einsum("ij,ij->i", qc, qc)))), 1e-12)
    A = np.column_stack([np.cross(qc, n) / s, n])
    Aw = A * w[:, None]
    # least squares, not a plain solve: on a flat sheet two translations and a turn are free
    x, *_ = np.linalg.lstsq(Aw.T @ A, -(Aw.T @ r), rcond=1e-10)
    moved = float(np.linalg.norm(x[:3]) + np.linalg.norm(x[3:]))
    x[:3] /= s
    return _rigid_step(x, c), moved


def _icp(P: FloatArray, tgt: _Target, T: FloatArray, dists: list[float], sigma: float,
         iters: int) -> FloatArray:  # fmt: skip
    """Robust point-to-plane ICP of the scan points ``P`` onto ``tgt`` from ``T``.

    For each correspondence distance ``d`` of ``dists`` in turn: at most ``iters``
    Gauss-Newton steps on the nearest target point within ``d`` of each scan point,
    Tukey loss of width ``k = max(sigma, d / 3)``; a level ends when a step moves
    the points by less than :data:`ICP_STEP` ``* k``, or when the fitness and the inlier
    RMSE change by less than 1e-6 (Open3D's ``ICPConvergenceCriteria``). The target's
    k-d tree is reused (Open3D builds one per call: 3 s for the dense walls of a
    40 x 30 model).
    """
    T = np.asarray(T, dtype=np.float64).copy()
    workers = WORKERS or spare_threads()
    for d in dists:
        k = max(sigma, d / 3)
        last = (math.inf, math.inf)
        for _ in range(iters):
            Q = P @ T[:3, :3].T + T[:3, 3]
            dist, j = tgt.tree.query(Q, distance_upper_bound=d, workers=workers)
            ok = np.isfinite(dist)
            if ok.sum() < 6:
                break
            state = (float(ok.mean()), float(np.sqrt(np.mean(dist[ok] ** 2))))
            if abs(state[0] - last[0]) < 1e-6 and abs(state[1] - last[1]) < 1e-6:
                break
            last = state
            jj = j[ok]
            step = _plane_step(Q[ok], tgt.points[jj], tgt.normals[jj], k)
            if step is None:
                break
            T = step[0] @ T
            if step[1] < ICP_STEP * k:
                break
    return T


def _estimate_scale(
    P: FloatArray, T: FloatArray, tree: Any, Dn: FloatArray, Dp: FloatArray, tau: float
) -> FloatArray:
    """Refine a similarity (scale, small rotation, translation) by point-to-plane Gauss-Newton."""
    for _ in range(8):
        Q = P @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(Q, distance_upper_bound=tau)
        ok = np.isfinite(d)
        if ok.sum() < 100:
            break
        q, n, p = Q[ok], Dn[j[ok]], Dp[j[ok]]
        c = q.mean(axis=0)
        # r = <(1+k)(q-c) + c + w x (q-c) + dt - p, n>
        qc = q - c
        A = np.column_stack([np.einsum("ij,ij->i", qc, n), np.cross(qc, n), n])
        b = -np.einsum("ij,ij->i", q - p, n)
        r = np.abs(b)
        s = max(1.4826 * float(np.median(r)), 1e-9)
        w = np.where(r < 4.685 * s, (1 - (r / (4.685 * s)) ** 2) ** 2, 0.0)
        x, *_ = np.linalg.lstsq(A * w[:, None], b * w, rcond=None)
        k, om, dt = x[0], x[1:4], x[4:]
        Rm = rotation_vector(om)
        S = np.eye(4)
        S[:3, :3] = (1 + k) * Rm
        S[:3, 3] = c + dt - S[:3, :3] @ c
        T = S @ T
        if abs(k) < 1e-7 and float(np.linalg.norm(om)) < 1e-7 and np.linalg.norm(dt) < 1e-6:
            break
    return T


def _pca_candidates(S: FloatArray, D: FloatArray) -> list[tuple[FloatArray, str]]:
    """The 4 proper rotations taking the scan's principal axes onto the design's."""
    cs, cd = S.mean(axis=0), D.mean(axis=0)
    _, _, As = np.linalg.svd(S - cs, full_matrices=False)
    _, _, Ad = np.linalg.svd(D - cd, full_matrices=False)
    out = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        R = Ad.T @ np.diag([sx, sy, 1.0]) @ As
        if np.linalg.det(R) < 0:
            R = Ad.T @ np.diag([sx, sy, -1.0]) @ As
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = cd - R @ cs
        out.append((T, f"principal axes {sx:+d}{sy:+d}"))
    return out


Candidate = tuple[FloatArray, float, str]  # (pose, fitness, where it came from)


def _subset(n: int, m: int, rng: np.random.Generator) -> IntArray:
    """Increasing indices of a random subset of ``m`` of ``range(n)`` (all when n <= m)."""
    if n <= m:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, m, replace=False)).astype(np.int64)


def _thin(P: FloatArray, h: float) -> IntArray:
    """Increasing indices of one point (the first) of each occupied voxel of size ``h``:
    the cloud at a nearly even density, in one sort of the voxel keys (Open3D's
    ``voxel_down_sample`` at l/40 took 3 s on 2 million points)."""
    ijk = np.floor((P - P.min(axis=0)) / h).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first).astype(np.int64)


class _Levels:
    """The scan and the design model at the levels of detail the search works on.

    Every scan level is a voxel cloud or a random subset of bounded size, so the
    search costs about the same on 100 000 and on 2 million points; the design
    levels grow with the model (the walls at voxel l/4: 25 000 points for 40 x 30
    nodes). Each design level is a :class:`_Target` whose k-d tree is built once.

    * global: ``src`` (the scan at the global voxel) with FPFH features of at most
      :data:`RANSAC_POINTS` of its points (``src_r``, ``fs``) against the design's
      ``tgt_pc`` / ``ft``; the wall-level ICP of every candidate uses at most
      :data:`LOCAL_POINTS` of them (``Ps``) against ``tgt``;
    * shape: ``Pl``/``tgt_l`` at voxel l (the walls blur into one sheet);
    * medium: ``Pm`` (at most :data:`MEDIUM_POINTS` of the scan at l/10) against
      ``tgt_m`` (the design at l/10 with its averaged wall normals): judging and
      refining the finalists;
    * fine: ``Pf`` (at most ``icp_points`` random scan points, one per voxel of l/40)
      against the whole design with exact normals (``tgt_fine``, whose tree ``tree``
      also measures the fitness): the final pose;
    * ``Pq``: at most :data:`JUDGE_POINTS` of ``Pm`` judge the candidates.

    ``rng`` draws the subsets in this order: medium, fine, judging, RANSAC, local,
    quick points (``Pt``, of ``Ps``: the lattice search's first look); so a seed
    fixes them.
    """

    def __init__(
        self,
        scan: FloatArray,
        design_points: FloatArray,
        design_normals: FloatArray,
        *,
        length: float,
        voxel: float,
        icp_points: int,
        rng: np.random.Generator,
    ) -> None:
        import open3d

        o3d: Any = open3d  # the bundled stubs are incomplete

        self.length = L = length
        self.voxel = v = voxel
        self.tau = 0.05 * length
        src_full = _cloud(scan)
        self.tgt_fine = _Target.of(design_points, design_normals)
        self.tree = self.tgt_fine.tree
        # medium points judge and refine the finalists; the fine ones give the final pose
        Pm = np.asarray(src_full.voxel_down_sample(L / 10).points)
        self.Pm = Pm[_subset(len(Pm), MEDIUM_POINTS, rng)]
        self.tgt_m = _Target.of_cloud(
            _cloud(design_points, design_normals).voxel_down_sample(L / 10)
        )
        # even density (as a voxel cloud at l/40), so the coverage's radius from the spacing
        # holds: a random subset of 2 million points read a full scan as 0.970 covered
        fine = scan[_thin(scan, L / 40)]
        self.Pf = np.ascontiguousarray(fine[_subset(len(fine), icp_points, rng)])
        self.Pq = self.Pm[_subset(len(self.Pm), JUDGE_POINTS, rng)]
        # the global level: features of a bounded subset, neighbourhoods from the whole cloud
        self.src = src_full.voxel_down_sample(v)
        Ps = np.asarray(self.src.points)
        ir = _subset(len(Ps), RANSAC_POINTS, rng)
        self.tgt_pc = _cloud(design_points).voxel_down_sample(v)
        self.fs = _fpfh(self.src, v, ir if len(ir) < len(Ps) else None)
        self.ft = _fpfh(self.tgt_pc, v)
        self.src_r = _cloud(Ps[ir])
        self.tgt = _Target.of_cloud(self.tgt_pc)
        self.Ps = Ps[_subset(len(Ps), LOCAL_POINTS, rng)]
        self.Pt = self.Ps[_subset(len(self.Ps), QUICK_POINTS, rng)]
        # the shape level: at voxel l the walls blur into one sheet, so ICP aligns the overall
        # surface first, before the repetitive walls can lock it onto a shifted lattice
        src_l = src_full.voxel_down_sample(L)
        tgt_l = _cloud(design_points).voxel_down_sample(L)
        src_l.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * L, max_nn=30))
        tgt_l.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * L, max_nn=30))
        self.Pl = np.asarray(src_l.points)
        self.tgt_l = _Target.of_cloud(tgt_l)

    def fitness(self, T: FloatArray) -> float:
        """The fitness of pose ``T`` on the judging points."""
        return evaluate(self.tree, self.Pq, T, self.tau)[0]

    def refine_local(self, T: FloatArray) -> tuple[FloatArray, float]:
        """A short ICP at the global voxel, judged on a few thousand points."""
        v = self.voxel
        T = _icp(self.Ps, self.tgt, T, [2 * v, v], v / 2, 15)
        return T, self.fitness(T)

    def refine_quick(self, T: FloatArray) -> tuple[FloatArray, float]:
        """:meth:`refine_local` on :data:`QUICK_POINTS` points with fewer steps: a first
        look at a restart of the lattice search."""
        v = self.voxel
        T = _icp(self.Pt, self.tgt, T, [2 * v, v], v / 2, 8)
        return T, self.fitness(T)

    def refine(self, T: FloatArray) -> tuple[FloatArray, float]:
        """The shape level, then :meth:`refine_local`; :meth:`refine_local` alone when the
        shape level lowered the fitness.

        On a small or nearly flat model the shape level has a few dozen points on
        one sheet and point-to-plane ICP can slide off (the 4 x 4 K-net: every
        candidate ended at fitness 0).
        """
        L = self.length
        f0 = self.fitness(T)
        Ts = _icp(self.Pl, self.tgt_l, T, [6 * L, 3 * L, 1.5 * L], L, 30)
        if self.fitness(Ts) >= f0:
            return self.refine_local(Ts)
        return max(self.refine_local(Ts), self.refine_local(T), key=lambda r: r[1])

    def refine_medium(self, T: FloatArray) -> tuple[FloatArray, float]:
        """ICP at l/10, judged on the medium points."""
        v = self.voxel
        T = _icp(self.Pm, self.tgt_m, T, [v / 2, v / 4], self.tau / 2, 15)
        return T, evaluate(self.tree, self.Pm, T, self.tau)[0]


def _global_candidates(
    lv: _Levels, seed: int, seeds: int, ransac_iterations: int
) -> list[tuple[FloatArray, str]]:
    """FPFH + RANSAC poses from ``seeds`` seeds, and the 4 principal-axes alignments.

    The feature correspondences are found once (:func:`_feature_matches`: Open3D's
    feature matching searched them again for every seed, in a 33-dimensional k-d
    tree: 52 s of a 40 x 30 model's 237 s).
    """
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    reg = o3d.pipelines.registration
    v = lv.voxel
    corres = o3d.utility.Vector2iVector(
        _feature_matches(np.asarray(lv.fs.data).T, np.asarray(lv.ft.data).T)
    )
    cands: list[tuple[FloatArray, str]] = []
    for k in range(seeds):
        o3d.utility.random.seed(int(seed + k))
        res = reg.registration_ransac_based_on_correspondence(
            lv.src_r,
            lv.tgt_pc,
            corres,
            1.5 * v,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
            ],
            reg.RANSACConvergenceCriteria(ransac_iterations, 0.999),
        )
        cands.append((np.asarray(res.transformation).copy(), f"ransac seed {seed + k}"))
    # principal-axes alignments: the overall shape is distinctive where the repetitive
    # strip pattern makes FPFH correspondences ambiguous
    cands.extend(_pca_candidates(np.asarray(lv.src.points), np.asarray(lv.tgt_pc.points)))
    return cands


def lattice_steps(
    axes: FloatArray, length: float, lattice_vectors: list[FloatArray] | None
) -> list[FloatArray]:
    """The shifts a lattice search tries: half and whole edges along the first two principal
    ``axes``, and the edge-family vectors, their sums and differences, both signs."""
    steps = [k * length * ax for ax in (axes[0], axes[1]) for k in (-1.0, -0.5, 0.5, 1.0)]
    if lattice_vectors is not None:
        L = [np.asarray(x, dtype=np.float64) for x in lattice_vectors]
        combos = L + [a + b for i, a in enumerate(L) for b in L[i + 1 :]]
        combos += [a - b for i, a in enumerate(L) for b in L[i + 1 :]]
        steps += [sgn * x for x in combos for sgn in (1.0, -1.0)]
    return steps


def _lattice(
    lv: _Levels, steps: list[FloatArray], T: FloatArray, f: float, rounds: int
) -> tuple[FloatArray, float]:
    """Restart ICP from ``T`` shifted by each step while the best restart raises the fitness.

    The strip pattern repeats every edge, so ICP can lock onto a pose shifted by
    whole cells. Every shifted pose gets a quick ICP on a few points
    (:meth:`_Levels.refine_quick`); only the best :data:`LATTICE_FINALISTS` get the
    full wall-level ICP.
    """
    for _round in range(rounds):
        if f > 0.97:
            break
        trials = []
        for sh in steps:
            S = np.eye(4)
            S[:3, 3] = sh
            trials.append(lv.refine_quick(S @ T))
        best = sorted(range(len(trials)), key=lambda i: -trials[i][1])[:LATTICE_FINALISTS]
        Tn, fn = max((lv.refine_local(trials[i][0]) for i in best), key=lambda r: r[1])
        if fn <= f + 0.01:
            break
        T, f = Tn, fn
    return T, f


def _flips(best: FloatArray, c: FloatArray, axes: FloatArray) -> list[tuple[FloatArray, str]]:
    """``best`` composed with the half turns about the design's principal axes through ``c``."""
    out = []
    for i in range(3):
        a = axes[i]
        F = np.eye(4)
        F[:3, :3] = 2 * np.outer(a, a) - np.eye(3)  # 180 degrees about axis a
        F[:3, 3] = c - F[:3, :3] @ c
        out.append((F @ best, f"flip about design axis {i}"))
    return out


def _search(
    lv: _Levels,
    refined: list[Candidate],
    design_points: FloatArray,
    lattice_vectors: list[FloatArray] | None,
    rounds: int,
    flips: bool,
) -> list[Candidate]:
    """Lattice search around the best candidate, then the winner and the clearly different
    poses that fit fairly well (a symmetric flip: the same lattice search) at the medium level.

    Returns the candidates best first.
    """
    c = design_points.mean(axis=0)
    X = design_points - c
    # the principal axes (rows, by decreasing variance) from the 3 x 3 scatter matrix: an
    # SVD of the dense walls themselves took 0.15 s on a 40 x 30 model
    axes = np.linalg.eigh(X.T @ X)[1][:, ::-1].T
    steps = lattice_steps(axes, lv.length, lattice_vectors)
    t0 = time.perf_counter()
    T_best, f_best = _lattice(lv, steps, refined[0][0], refined[0][1], rounds)
    if f_best > refined[0][1]:
        refined.insert(0, (T_best, f_best, f"{refined[0][2]}, lattice shift"))
    log.debug("lattice search %.1f s", time.perf_counter() - t0)
    refined[0] = (*lv.refine_medium(refined[0][0]), refined[0][2])
    if flips:
        refined += [(*lv.refine_local(F), name) for F, name in _flips(refined[0][0], c, axes)]
    for i in range(1, len(refined)):
        Ti, fi, ni = refined[i]
        if fi > 0.3 * refined[0][1]:
            if rotation_angle_deg(Ti[:3, :3] @ refined[0][0][:3, :3].T) > 10.0:
                Ti, fi = _lattice(lv, steps, Ti, fi, rounds)
            refined[i] = (*lv.refine_medium(Ti), ni)
    refined.sort(key=lambda r: -r[1])
    return refined


def _candidate_table(
    refined: list[Candidate], centre: FloatArray, length: float
) -> tuple[list[dict[str, Any]], float]:
    """Each candidate's fitness and pose relative to the winner; the ambiguity.

    The ambiguity is the best fitness of a clearly different pose (turned by more
    than 10 degrees, or moving the scan's centre by more than l).
    """
    info = []
    amb = 0.0
    best_T = refined[0][0]
    for Tc, f, name in refined:
        ang = rotation_angle_deg(Tc[:3, :3] @ best_T[:3, :3].T)
        moved = float(np.linalg.norm((Tc - best_T)[:3, 3] + (Tc - best_T)[:3, :3] @ centre))
        different = ang > 10.0 or moved > length
        if different:
            amb = max(amb, f)
        info.append(
            {"source": name, "fitness": f, "angle_to_best_deg": ang, "different": different}
        )
    return info, amb


def _coverage(
    Q: FloatArray, design_points: FloatArray, tau: float, length: float
) -> tuple[float, float]:
    """The fraction of the design samples with a scan point of ``Q`` (design frame) nearby,
    and the radius used.

    The radius adapts to the scan's spacing: on a large model the fine ICP's
    points lie a few mm apart, so a fixed ``tau`` = 0.05 l counted a fully
    scanned 40 x 30 model as 49 % covered.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(Q)
    S = Q[:: max(1, len(Q) // 20_000)]
    spacing = float(np.median(tree.query(S, k=2)[0][:, 1])) if len(Q) > 1 else 0.0
    r = float(np.clip(SUPPORT_SPACINGS * spacing, tau, SUPPORT_MAX * length))
    dd, _ = tree.query(design_points[:: max(1, len(design_points) // 50_000)], k=1)
    return float(np.mean(dd < r)), r


def _final(
    lv: _Levels,
    refined: list[Candidate],
    scan: FloatArray,
    design_points: FloatArray,
    design_normals: FloatArray,
    estimate_scale: bool,
) -> Registration:
    """The winner refined by the fine ICP (and a scale), with its fitness, coverage and
    ambiguity."""

    tau = lv.tau
    t0 = time.perf_counter()
    T = _icp(lv.Pf, lv.tgt_fine, refined[0][0], [tau, tau / 2], tau / 4, 30)
    log.debug("fine ICP %.2f s", time.perf_counter() - t0)
    scale = 1.0
    if estimate_scale:
        T = _estimate_scale(lv.Pf, T, lv.tree, design_normals, design_points, tau)
        scale = float(np.cbrt(np.linalg.det(T[:3, :3])))
    fit, rmse, _ = evaluate(lv.tree, lv.Pf, T, tau)
    Q = lv.Pf @ T[:3, :3].T + T[:3, 3]
    coverage, r_cov = _coverage(Q, design_points, tau, lv.length)
    cand_info, amb = _candidate_table(refined, scan.mean(0), lv.length)
    log.info(
        "registration: fitness %.3f, rmse %.4f mm, coverage %.3f, ambiguity %.3f",
        fit,
        rmse,
        coverage,
        amb,
    )
    return Registration(T, scale, fit, rmse, coverage, amb, tau, lv.voxel, cand_info, r_cov)


def register(
    scan: FloatArray,
    design_points: FloatArray,
    design_normals: FloatArray,
    *,
    length: float,
    seed: int = 0,
    seeds: int = 3,
    voxel: float | None = None,
    estimate_scale: bool = False,
    icp_points: int = 100_000,
    flips: bool = True,
    ransac_iterations: int = 30_000,
    give_up: float = 0.2,
    lattice_rounds: int = 4,
    lattice_vectors: list[FloatArray] | None = None,
) -> Registration:
    """Register ``scan`` (mm) to the design model sampled as ``design_points``.

    Parameters
    ----------
    scan : (k, 3) float64, outliers already removed.
    design_points, design_normals : (p, 3) float64 dense samples of the design
        model and their exact wall normals.
    length : mean edge length l of the design (sets voxel and inlier sizes).
    seed, seeds : RANSAC is run ``seeds`` times, seeded ``seed, seed+1, ...``.
    voxel : global registration voxel size (default l / 4).
    estimate_scale : also estimate a residual scale after ICP.
    icp_points : the fine ICP uses at most this many scan points.
    flips : also try the winner composed with 180-degree turns about the
        design's principal axes (symmetric flips).
    give_up : when no candidate reaches this fitness, stop early (no fine ICP).
    lattice_rounds : rounds of shifted restarts around the winner (and around
        well-fitting flips), while they raise the fitness.
    lattice_vectors : the design's mean edge vector of each edge family; the
        restarts shift by these, their sums and differences. Without them, by
        half and whole edges along the design's principal axes.
    """
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    v = float(voxel) if voxel is not None else length / 4
    rng = np.random.default_rng([seed, 7])
    lv = _Levels(
        scan, design_points, design_normals, length=length, voxel=v, icp_points=icp_points, rng=rng
    )
    cands = _global_candidates(lv, seed, seeds, ransac_iterations)
    t0 = time.perf_counter()
    refined = [(*lv.refine(T), name) for T, name in cands]
    refined.sort(key=lambda r: -r[1])
    log.debug("refined %d candidates in %.1f s", len(cands), time.perf_counter() - t0)
    if refined[0][1] < give_up:
        # nothing fits even roughly: a different object; skip the costly fine stages
        T = refined[0][0]
        fit, rmse, _ = evaluate(lv.tree, lv.Pm, T, lv.tau)
        info = [{"source": n, "fitness": f, "angle_to_best_deg": 0.0, "different": False}
                for _, f, n in refined]  # fmt: skip
        return Registration(T, 1.0, fit, rmse, 0.0, 0.0, lv.tau, v, info)
    refined = _search(lv, refined, design_points, lattice_vectors, lattice_rounds, flips)
    return _final(lv, refined, scan, design_points, design_normals, estimate_scale)
