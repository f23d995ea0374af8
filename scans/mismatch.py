"""Design mismatch: does the registered scan show the design's walls, and only those?

A high registration fitness only says that the scan's points lie near *some*
design wall. A scan of a different design of the same family passes that test
(a brick-wall hex against its quad design: every hex wall is a quad wall). Two
fractions compare the design with the scan both ways (issue #17, item 5):

* ``design_unsupported``: of the design walls *in the region the scan covers*,
  the fraction the scan does not show. A wall is *supported* when at least
  :data:`SUPPORTED` of its middle part (``s`` in [0.3, 0.7] along the edge,
  the whole width: away from the hinges, where the other walls of a node meet
  it) has a scan point within the support radius. Its region is covered when
  at least :data:`COVERED` of the other walls of its faces are supported; so a
  partial scan or a large hole does not count the walls it never saw, while a
  wall missing among present ones does (the supported walls are in the region
  by definition). A hole about the size of one wall centred on it looks like a
  missing wall (at most one wall per such hole), so the status needs at least
  :data:`MIN_WALLS` missing walls.

  The support radius of a middle sample grows with its *clearance* (from the
  design alone: the distance to the nearest other design wall), to
  :data:`CLEARANCE_SHARE` of it, at most :data:`SUPPORT_MAX` ``* l``: a built
  model's walls sit off the design by its deviations (on the plates simulator's
  hex, edge std 0.035 l, the walls' middles lie 0.05-0.09 l off, beyond the
  scan's own radius of 0.05 l, and 7-11 % of the walls of correct scans read
  unsupported), while a missing wall's middle is still farther from every scan
  point than its radius as long as its neighbours are built less than the other
  part of the clearance towards it. Where half the clearance is below the scan's
  own radius (walls crossing their neighbours at small angles, below about 20°
  at 0.05 l) the neighbours' points support a missing wall as well as a present
  one: the test is blind both ways there, and such walls (at least
  :data:`SUPPORTED` of their middle samples that close) are left out of
  ``design_unsupported`` and ``walls_covered`` and counted as ``walls_unjudged``.
* ``scan_off_design``: the fraction of the scan's points (after the density
  filter) farther than :data:`OFF_DISTANCE` ``* l`` from every design wall *and*
  on a surface: their :data:`NEIGHBOURS` nearest off-design neighbours lie in a
  plane (the smallest principal variance below :data:`PLANAR` times the middle
  one), as the walls of another design do. Clutter that survives the density
  filter (isolated points, blobs of other objects) is not a wall and does not
  count: at 30 % clutter with clumps a correct scan read 10-20 % off the design
  without this test.

``warn`` and ``limit`` are the thresholds (:data:`WARN`, :data:`LIMIT`, chosen
from the measurements in ``docs/scans.md``): above ``warn`` the report warns,
above ``limit`` its ``status`` is ``"mismatch"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.geometry import edge_lengths

from .model import StripModel, t_range, wall_points

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Parameters ``s`` along a wall of its middle part (away from the hinges).
MIDDLE_S = (0.3, 0.4, 0.5, 0.6, 0.7)
#: Samples across a wall.
ACROSS = 5
#: A wall is supported when this fraction of its middle samples has a scan point near it.
SUPPORTED = 0.5
#: A wall's region is covered when this fraction of the other walls of its faces is supported.
COVERED = 0.75
#: A middle sample's support radius is at most this share of its clearance (the distance
#: to the nearest other design wall): a missing wall reads unsupported while its
#: neighbours are built less than the rest of the clearance towards it.
CLEARANCE_SHARE = 0.5
#: The clearance is measured to the other walls cut into cells about l / this wide
#: (:func:`wall_cells`) ...
CLEARANCE_SAMPLES = 6
#: ... for this many middle samples at a time (bounded memory on large models).
CLEARANCE_CHUNK = 8192
#: Scan points farther than this times l from every design wall are off the design.
OFF_DISTANCE = 0.1
#: The scan's support radius: this many times the scan's median point spacing (at least
#: the registration's inlier distance) ...
SUPPORT_SPACINGS = 2.5
#: ... and every radius at most this times l (the middle of a missing wall is >= 0.3 l
#: sin(angle) from the walls that meet at its ends: at 90 deg, twice this) ...
SUPPORT_MAX = 0.15
#: At most this many scan points are used (a seeded random subset) ...
MAX_POINTS = 200_000
#: ... and about this many of them for ``scan_off_design`` (a fraction: +-0.5 % at 10 %).
OFF_POINTS = 50_000
#: An off-design point counts when its nearest off-design neighbours (this many) ...
NEIGHBOURS = 12
#: ... lie in a plane: smallest principal variance <= this times the middle one (walls
#: with noise 0.0025 l and plates 0.01 l thick: below 0.01; blobs and uniform clutter:
#: about 0.3-1).
PLANAR = 0.05
#: ``status`` is ``"mismatch"`` by ``design_unsupported`` only when at least this many
#: walls are missing: a hole the size of one wall, centred on it, looks like a missing
#: wall, and on a small model (the 4 x 4 K-net: 24 walls) three such holes are 15 %.
MIN_WALLS = 4
#: ``[design_unsupported, scan_off_design]`` above which the report warns.
WARN = (0.05, 0.05)
#: ``[design_unsupported, scan_off_design]`` above which the status is ``"mismatch"``.
LIMIT = (0.10, 0.10)


@dataclass(frozen=True)
class Mismatch:
    """The result of :func:`mismatch`.

    Attributes
    ----------
    design_unsupported : fraction of the design walls in the scanned region (the
        supported ones and those whose face neighbours are) that have no support in
        the scan.
    scan_off_design : fraction of scan points farther than ``off_distance`` from
        every design wall.
    walls_unsupported : (u,) int64 the unsupported walls (design edge indices).
    walls_covered : number of design walls in the scanned region that the test can
        judge (``walls_unjudged`` left out).
    support_radius : mm, the scan's own radius (the smallest); off_distance : mm.
    warn, limit : the thresholds, ``(design_unsupported, scan_off_design)``.
    walls_unjudged : walls in the scanned region left out of ``design_unsupported`` and
        ``walls_covered``: most of their middle lies within ``support_radius`` of
        another design wall at half its clearance, where the test is blind both ways.
    support_radius_max : mm, the largest radius of a middle sample (half its clearance,
        at most :data:`SUPPORT_MAX` ``* l``).
    """

    design_unsupported: float
    scan_off_design: float
    walls_unsupported: IntArray
    walls_covered: int
    support_radius: float
    off_distance: float
    warn: tuple[float, float] = WARN
    limit: tuple[float, float] = LIMIT
    walls_unjudged: int = 0
    support_radius_max: float | None = None

    @property
    def values(self) -> tuple[float, float]:
        return (self.design_unsupported, self.scan_off_design)

    @property
    def warned(self) -> bool:
        """Either fraction above its ``warn`` threshold."""
        return any(v > w for v, w in zip(self.values, self.warn, strict=True))

    @property
    def mismatched(self) -> bool:
        """Either fraction above its ``limit`` (``design_unsupported`` with at least
        :data:`MIN_WALLS` walls): the scan is not of this design."""
        walls = self.design_unsupported > self.limit[0] and len(self.walls_unsupported) >= MIN_WALLS
        return walls or self.scan_off_design > self.limit[1]

    def message(self) -> str:
        """One line saying what differs (for the report's warnings)."""
        blind = (
            f"; {self.walls_unjudged} walls too close to another wall to judge"
            if self.walls_unjudged
            else ""
        )
        return (
            f"the scan and the design differ: {self.design_unsupported:.1%} of the design's "
            f"walls in the scanned region are not in the scan ({len(self.walls_unsupported)} "
            f"of {self.walls_covered}{blind}), {self.scan_off_design:.1%} of the scan's points "
            f"are off the design (thresholds: warn {self.warn[0]:.0%}/{self.warn[1]:.0%}, "
            f"mismatch {self.limit[0]:.0%}/{self.limit[1]:.0%})"
        )

    def to_dict(self) -> dict[str, Any]:
        """``registration.mismatch`` of ``report.json``."""
        return {
            "design_unsupported": self.design_unsupported,
            "scan_off_design": self.scan_off_design,
            "warn": list(self.warn),
            "limit": list(self.limit),
            "walls_unsupported": [int(e) for e in self.walls_unsupported],
            "walls_covered": self.walls_covered,
            "support_radius": self.support_radius,
            "off_distance": self.off_distance,
            "walls_unjudged": self.walls_unjudged,
            "support_radius_max": self.support_radius_max,
        }


def middle_samples(model: StripModel) -> tuple[FloatArray, IntArray]:
    """Points on the middle part of every wall (:data:`MIDDLE_S` x :data:`ACROSS`) and the
    wall (edge index) of each."""
    E = model.mesh.edges
    lo, hi = t_range(model.surface)
    s0, t0 = np.meshgrid(np.asarray(MIDDLE_S), np.linspace(lo, hi, ACROSS), indexing="ij")
    per = s0.size
    edge = np.repeat(np.arange(len(E), dtype=np.int64), per)
    s = np.tile(s0.reshape(-1), len(E))
    t = np.tile(t0.reshape(-1), len(E))
    P, _ = wall_points(model.mesh.vertices, model.normals, E, model.delta, s, t, edge)
    return P, edge


def wall_cells(model: StripModel, h: float) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Every wall cut into cells at most ``h`` by ``h`` (in ``s`` and ``t``): their centres,
    their edge vectors along ``s`` and ``t`` (the cell is ``centre + u es + v et``, ``|u|,
    |v| <= 1/2``, to first order) and the wall of each, all ``(c, 3)`` / ``(c,)``."""
    V, N, E, delta = model.mesh.vertices, model.normals, model.mesh.edges, model.delta
    lo, hi = t_range(model.surface)
    ns = np.maximum(1, np.ceil(edge_lengths(V, E) / h)).astype(np.int64)
    nt = max(1, math.ceil((hi - lo) * delta / h))
    per = ns * nt
    edge = np.repeat(np.arange(len(E), dtype=np.int64), per)
    local = np.arange(len(edge)) - np.repeat(np.cumsum(per) - per, per)
    s = (local // nt + 0.5) / ns[edge]
    t = lo + (hi - lo) * (local % nt + 0.5) / nt
    P, _ = wall_points(V, N, E, delta, s, t, edge)
    a, b = E[edge, 0], E[edge, 1]
    es = (V[b] - V[a] + (t * delta)[:, None] * (N[b] - N[a])) / ns[edge][:, None]
    et = delta * ((1 - s)[:, None] * N[a] + s[:, None] * N[b]) * ((hi - lo) / nt)
    return P, es, et, edge


def _cell_distances(D: FloatArray, es: FloatArray, et: FloatArray) -> FloatArray:
    """|D - u es - v et| with (u, v) the in-plane coordinates of D clamped to the cell."""
    g11 = np.einsum("ij,ij->i", es, es)
    g12 = np.einsum("ij,ij->i", es, et)
    g22 = np.einsum("ij,ij->i", et, et)
    a = np.einsum("ij,ij->i", D, es)
    b = np.einsum("ij,ij->i", D, et)
    det = g11 * g22 - g12**2
    u = np.clip((g22 * a - g12 * b) / det, -0.5, 0.5)
    v = np.clip((g11 * b - g12 * a) / det, -0.5, 0.5)
    return np.asarray(np.linalg.norm(D - u[:, None] * es - v[:, None] * et, axis=1))


def clearance(model: StripModel, M: FloatArray, edge: IntArray) -> FloatArray:
    """(m,) float64 mm: for each middle sample ``M`` (of wall ``edge``), the distance to
    the nearest other design wall, from the design alone; ``inf`` beyond
    ``SUPPORT_MAX * l / CLEARANCE_SHARE``.

    The other walls are cut into cells about l / :data:`CLEARANCE_SAMPLES` wide
    (:func:`wall_cells`) and the distance to each cell within reach is measured in
    the cell's plane (exact for planar walls), so a coarse cut suffices (the 40 x 30
    model's 58 000 samples in about a second on the shared machine).
    """
    from scipy.spatial import cKDTree

    L = model.length
    h = L / CLEARANCE_SAMPLES
    C, es, et, ce = wall_cells(model, h)
    reach = SUPPORT_MAX * L / CLEARANCE_SHARE
    ctree = cKDTree(C)
    c = np.full(len(M), np.inf)
    for lo in range(0, len(M), CLEARANCE_CHUNK):
        Mc = M[lo : lo + CLEARANCE_CHUNK]
        # a cell at most h by h lies within h / sqrt(2) of its centre
        pairs = cKDTree(Mc).sparse_distance_matrix(ctree, reach + h / math.sqrt(2.0),
                                                   output_type="ndarray")  # fmt: skip
        i, j = pairs["i"], pairs["j"]
        other = edge[lo + i] != ce[j]
        i, j = i[other], j[other]
        d = _cell_distances(Mc[i] - C[j], es[j], et[j])
        near = d <= reach
        np.minimum.at(c, lo + i[near], d[near])
    return c


def neighbour_support(model: StripModel, supported: NDArray[np.bool_]) -> FloatArray:
    """For each wall, the fraction of the other walls of its faces that are supported."""
    mesh = model.mesh
    FE = mesh.half_edge_edge  # (m, k) the edges of each face
    k = FE.shape[1]
    face_sup = supported[FE].sum(axis=1)
    EF = mesh.edge_faces  # (e, 2), -1 on the boundary side
    has = EF >= 0
    sup_e = supported.astype(np.int64)
    num = np.where(has, face_sup[np.maximum(EF, 0)] - sup_e[:, None], 0).sum(axis=1)
    den = np.where(has, k - 1, 0).sum(axis=1)
    return np.asarray(num / np.maximum(den, 1), dtype=np.float64)


def _spacing(Q: FloatArray, tree: Any) -> float:
    """The median nearest-neighbour distance of the scan points."""
    S = Q[:: max(1, len(Q) // 20_000)]
    d, _ = tree.query(S, k=2)
    return float(np.median(d[:, 1]))


def on_surface(P: FloatArray) -> NDArray[np.bool_]:
    """(m,) bool which of the points ``P`` lie on a surface among themselves: the
    :data:`NEIGHBOURS` nearest (with the point) have their smallest principal variance
    at most :data:`PLANAR` times the middle one."""
    from scipy.spatial import cKDTree

    P = np.asarray(P, dtype=np.float64)
    k = NEIGHBOURS
    if len(P) <= k:
        return np.zeros(len(P), dtype=bool)
    _, idx = cKDTree(P).query(P, k=k)
    X = P[idx] - P[idx].mean(axis=1, keepdims=True)
    C = np.einsum("mki,mkj->mij", X, X) / k
    ev = np.linalg.eigvalsh(C)  # ascending
    return np.asarray(ev[:, 0] <= PLANAR * ev[:, 1], dtype=bool)


def mismatch(
    model: StripModel,
    points: FloatArray,
    *,
    tau: float,
    design_points: FloatArray | None = None,
    seed: int = 0,
) -> Mismatch:
    """Compare the design's walls with the registered scan both ways.

    Parameters
    ----------
    model : the design's strip model (mm).
    points : (k, 3) float64 scan points in the design frame, mm, outliers removed.
    tau : the registration's inlier distance, mm (the smallest support radius).
    design_points : (p, 3) float64 dense samples of the whole design walls, about
        l/25 apart (:attr:`scans.stages.LoadedScan.wall_points`); default: the
        middle samples only (then points near the hinges count as off the design).
    seed : seeds the subset of at most :data:`MAX_POINTS` points.
    """
    from scipy.spatial import cKDTree

    L = model.length
    Q = np.asarray(points, dtype=np.float64)
    if len(Q) > MAX_POINTS:
        rng = np.random.default_rng([seed, 41])
        Q = Q[np.sort(rng.choice(len(Q), MAX_POINTS, replace=False))]
    n_walls = len(model.mesh.edges)
    if len(Q) < 2:
        return Mismatch(
            1.0, 1.0, np.arange(n_walls), n_walls, tau, OFF_DISTANCE * L, support_radius_max=tau
        )
    qtree = cKDTree(Q)
    radius = float(np.clip(SUPPORT_SPACINGS * _spacing(Q, qtree), tau, SUPPORT_MAX * L))
    M, edge = middle_samples(model)
    # each middle sample's radius: half its clearance, at least the scan's own radius
    half = CLEARANCE_SHARE * clearance(model, M, edge)
    r = np.clip(half, radius, SUPPORT_MAX * L)
    d, _ = qtree.query(M, distance_upper_bound=float(r.max()) * (1 + 1e-9))
    hit = np.bincount(edge, weights=d <= r, minlength=n_walls)
    per = np.bincount(edge, minlength=n_walls)
    supported = hit >= SUPPORTED * per
    covered = supported | (neighbour_support(model, supported) >= COVERED)
    # blind both ways: another wall's points would support this one, present or not
    blind = np.bincount(edge, weights=half < radius, minlength=n_walls) >= SUPPORTED * per
    judged = covered & ~blind
    unsupported = np.flatnonzero(judged & ~supported).astype(np.int64)
    n_cov = int(judged.sum())
    D = design_points if design_points is not None else M
    off = OFF_DISTANCE * L
    S = Q[:: max(1, len(Q) // OFF_POINTS)]
    dd, _ = cKDTree(D).query(S, distance_upper_bound=off)
    return Mismatch(
        design_unsupported=len(unsupported) / n_cov if n_cov else 0.0,
        scan_off_design=float(np.sum(on_surface(S[~np.isfinite(dd)]))) / max(1, len(S)),
        walls_unsupported=unsupported,
        walls_covered=n_cov,
        support_radius=radius,
        off_distance=off,
        walls_unjudged=int((covered & blind).sum()),
        support_radius_max=float(r.max()),
    )
