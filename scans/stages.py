"""The scan-specific stages of :func:`scans.analyze`: load, register, recover (§6.2).

Each stage is a function of the results before it and returns a small frozen
dataclass, so a test or a notebook can run one stage alone::

    loaded = stages.load("scan.ply", design)            # LoadedScan
    reg = stages.register(loaded, seed=0)               # scans.register.Registration
    nodes = stages.recover(loaded, reg)                 # RecoveredNodes
    measured = scans.asbuilt.measure(loaded.model, nodes.fit, points=nodes.points,
                                     metadata=loaded.as_built_metadata())   # AsBuiltMetrics
    rep = scans.report.report(loaded, reg, nodes, measured, seed=0)         # ScanReport

*measure* (:func:`scans.asbuilt.measure`) needs no scan, only the design and the
recovered nodes (a photo measurement gives those too), and neither do the
as-built sections of the report (:mod:`scans.sections`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.geometry import procrustes

from .errors import RegistrationError, ScanError
from .heights import refine_heights
from .load import MAX_POINTS, PointData, load_points
from .mismatch import mismatch
from .model import (
    StripModel,
    Surface,
    grid_walls,
    lattice_vectors,
    read_design,
    strip_model,
)
from .nodes import NodeFit, recover_nodes
from .outliers import DensityFilter, density_filter
from .register import Registration
from .register import register as register_points
from .uncertainty import (
    MAX_SIGMA_REL,
    check_max_sigma,
    check_thickness,
    confidence,
    is_uncertain,
    max_sigma,
)
from .units import UnitsChoice, choose_units, robust_size

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Fewer points than this after the outlier removal is not a scan of the model.
MIN_POINTS = 100


@dataclass(frozen=True)
class LoadedScan:
    """Stage 1, :func:`load`: the scan in mm beside the design's strip model.

    Attributes
    ----------
    model : the design as a strip model (mm, l, W, hinge directions, surface).
    name : the scan's path (or ``"<array>"``, ``"<open3d.geometry.PointCloud>"``).
    format : the scan's format (``"ply"``, ``"xyz"``, ..., ``"array"``, ``"open3d"``).
    total : points in the file (before any subsampling on load).
    units : the scan's unit and how it was chosen.
    points : (k, 3) float64 every loaded point, mm (the node fits trim their own outliers).
    kept : (j, 3) float64 the points left by the density filter, mm (registration,
        mismatch and distances; :mod:`scans.outliers`).
    colors : (j, 3) float64 in [0, 1] of the kept points, or None.
    wall_points, wall_normals : (p, 3) float64 the design's walls sampled every l/25
        and their unit normals (the registration's target).
    outlier_filter : the density filter's sizes (mm) that gave ``kept``, or None.
    """

    model: StripModel
    name: str
    format: str
    total: int
    units: UnitsChoice
    points: FloatArray = field(repr=False)
    kept: FloatArray = field(repr=False)
    colors: FloatArray | None = field(repr=False)
    wall_points: FloatArray = field(repr=False)
    wall_normals: FloatArray = field(repr=False)
    outlier_filter: DensityFilter | None = None

    def as_built_metadata(self) -> dict[str, Any]:
        """``metadata`` of the as-built mesh (``as_built.cmesh.json``)."""
        return {
            "source": "fabkit scan analyze",
            "scan": self.name,
            "design": self.model.name,
            "surface": self.model.surface,
            "strip_width": self.model.width,
        }


@dataclass(frozen=True)
class RecoveredNodes:
    """Stage 3, :func:`recover`: the as-built nodes in the design frame.

    Attributes
    ----------
    fit : per-node fits after the rigid best fit onto the design (NaN rows and
        confidence 0 for missing nodes; ``reason`` says why), with each found node's
        covariance, its confidence derived from it and the ``uncertain`` nodes.
    registration : (4, 4) float64 the registration's transform (scan mm to the ICP frame).
    best_fit : (4, 4) float64 the rigid best fit of the certain nodes onto the design nodes.
    points : (j, 3) float64 the kept scan points in the design frame, mm.
    heights : ``"joint"`` (:func:`scans.heights.refine_heights`) or ``"local"``.
    min_confidence : nodes whose fit quality was lower were reported missing.
    max_sigma_rel : found nodes whose largest standard deviation exceeds this times l
        are ``uncertain``: reported, but left out of the statistics.
    thickness : the strips' plate thickness the wall fits assumed, mm (0: one surface).
    """

    fit: NodeFit
    registration: FloatArray
    best_fit: FloatArray
    points: FloatArray = field(repr=False)
    heights: str
    min_confidence: float
    max_sigma_rel: float = MAX_SIGMA_REL
    thickness: float = 0.0

    @property
    def transform(self) -> FloatArray:
        """(4, 4) float64 scan coordinates (mm) to the design frame: ICP, then the best fit."""
        return np.asarray(self.best_fit @ self.registration, dtype=np.float64)


def read_scan(scan: Any, *, max_points: int = MAX_POINTS, seed: int = 0) -> tuple[PointData, str]:
    """The points of ``scan`` (a file path, an Open3D point cloud or an (n, 3) array) and its name.

    Files go through :func:`scans.load.load_points`; arrays and clouds are
    checked for shape, emptiness and finiteness (:class:`ScanError`).
    """
    if isinstance(scan, (str, os.PathLike)):
        return load_points(scan, max_points=max_points, seed=seed), os.fspath(scan)
    if isinstance(scan, np.ndarray):
        P = np.asarray(scan, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ScanError(f"`scan` must be an (n, 3) array, got shape {P.shape}")
        if len(P) == 0:
            raise ScanError("`scan` holds no points")
        if not np.isfinite(P).all():
            raise ScanError("`scan` has a non-finite coordinate (NaN or inf)")
        return PointData(P, None, None, "array", len(P)), "<array>"
    if hasattr(scan, "points"):  # an Open3D point cloud
        P = np.asarray(scan.points, dtype=np.float64)
        if len(P) == 0:
            raise ScanError("the point cloud holds no points")
        if not np.isfinite(P).all():
            raise ScanError("the point cloud has a non-finite coordinate (NaN or inf)")
        C = np.asarray(scan.colors, dtype=np.float64) if scan.has_colors() else None
        N = np.asarray(scan.normals, dtype=np.float64) if scan.has_normals() else None
        return PointData(P, C, N, "open3d", len(P)), "<open3d.geometry.PointCloud>"
    raise ScanError(f"`scan` must be a path, an Open3D point cloud or an array, got {type(scan)}")


def check_surface(surface: str) -> None:
    """ScanError unless ``surface`` is ``"walls"`` or ``"top"``."""
    if surface not in ("walls", "top"):
        raise ScanError(f"`surface` must be 'walls' or 'top', got {surface!r}")


def check_fitness(min_fitness: float) -> None:
    """ScanError unless ``min_fitness`` is in (0, 1]."""
    if not (0 < min_fitness <= 1):
        raise ScanError(f"`min_fitness` must be in (0, 1], got {min_fitness}")


def set_threads(threads: int | None) -> None:
    """Open3D's thread count (None leaves it)."""
    if threads is not None:
        import open3d

        o3d: Any = open3d  # the bundled stubs are incomplete
        o3d.utility.set_max_threads(int(threads))


def _outlier_free(P: FloatArray, name: str, seed: int = 0) -> DensityFilter:
    """The density filter of ``P`` (:func:`scans.outliers.density_filter`: voxel blocks
    sized from the scan's own point spacing); ScanError when too few points are left."""
    filt = density_filter(P, seed=seed)
    if len(filt.kept) < MIN_POINTS:
        raise ScanError(f"{name}: only {len(filt.kept)} points are left after outlier removal")
    return filt


def load(
    scan: Any,
    design: CMesh | str | os.PathLike[str],
    *,
    units: str = "auto",
    surface: Surface = "walls",
    width: float | None = None,
    max_points: int = MAX_POINTS,
    seed: int = 0,
) -> LoadedScan:
    """Stage 1: read the design (mm) and the scan, choose the scan's unit, remove outliers.

    Parameters are those of :func:`scans.analyze`. The unit is given or detected
    from the scan's size against the design's strip model (:mod:`scans.units`).

    Raises
    ------
    FormatError : the scan or design file is unreadable.
    ScanError : no usable points, undecidable units.
    """
    check_surface(surface)
    mesh, design_name = read_design(design)
    data, scan_name = read_scan(scan, max_points=max_points, seed=seed)
    model = strip_model(mesh, design_name, width=width, surface=surface)
    D, Dn, _ = grid_walls(
        mesh, model.length / 25, delta=model.delta, normals=model.normals, surface=surface
    )
    uc = choose_units(data.points, robust_size(D), units)
    P = data.points * uc.to_mm
    # the density filter is for registration, mismatch and distances; the node fits take
    # every point and trim their own outliers
    filt = _outlier_free(P, scan_name, seed)
    ind = filt.kept
    colors = data.colors[ind] if data.colors is not None else None
    return LoadedScan(model, scan_name, data.format, data.total, uc, P, P[ind], colors, D, Dn, filt)


def register(
    loaded: LoadedScan,
    *,
    seed: int = 0,
    seeds: int = 3,
    min_fitness: float = 0.5,
    estimate_scale: bool = False,
    threads: int | None = 1,
) -> Registration:
    """Stage 2: the kept scan points registered to the design's walls.

    See :func:`scans.register.register` (FPFH + RANSAC, lattice search, robust ICP).
    ``threads`` sets Open3D's threads (1 makes RANSAC reproducible; None leaves
    Open3D's default).

    Raises
    ------
    RegistrationError : the fitness is below ``min_fitness`` (no deviations are made up).

    A registered scan also gets its two-way comparison with the design
    (:func:`scans.mismatch.mismatch` on the kept points): ``reg.mismatch``.
    """
    check_fitness(min_fitness)
    set_threads(threads)
    model = loaded.model
    reg = register_points(
        loaded.kept,
        loaded.wall_points,
        loaded.wall_normals,
        length=model.length,
        seed=seed,
        seeds=seeds,
        estimate_scale=estimate_scale,
        give_up=min(0.2, 0.5 * min_fitness),
        lattice_vectors=lattice_vectors(model.mesh),
    )
    if reg.fitness < min_fitness:
        raise RegistrationError(
            f"{loaded.name} does not match {model.name}: registration fitness "
            f"{reg.fitness:.3f} < {min_fitness} (rmse {reg.rmse:.3g} mm); no deviations reported",
            {
                "fitness": reg.fitness,
                "rmse": reg.rmse if math.isfinite(reg.rmse) else None,
                "coverage": reg.coverage,
            },
        )
    T = reg.transform
    registered = loaded.kept @ T[:3, :3].T + T[:3, 3]
    mm = mismatch(model, registered, tau=reg.tau, design_points=loaded.wall_points, seed=seed)
    return replace(reg, mismatch=mm)


def _apply(T: FloatArray, P: FloatArray) -> FloatArray:
    return np.asarray(P @ T[:3, :3].T + T[:3, 3], dtype=np.float64)


def _with_height_variance(cov: FloatArray, d: FloatArray, var: FloatArray) -> FloatArray:
    """``cov`` with its variance along each hinge ``d`` replaced by ``var`` where finite.

    The joint fit uses the local fit's points and more, so it is never taken as
    less certain than the local one (its information can vanish on noise-free scans).
    """
    out = cov.copy()
    ok = np.isfinite(var) & np.isfinite(cov).all(axis=(1, 2))
    dd = d[ok]
    ch = np.einsum("ki,kij,kj->k", dd, cov[ok], dd)
    new = np.minimum(var[ok], ch)
    out[ok] += (new - ch)[:, None, None] * np.einsum("ki,kj->kij", dd, dd)
    return out


def _fit_nodes(
    model: StripModel,
    P_all: FloatArray,
    radius: float,
    min_confidence: float,
    joint: bool,
    max_sigma_rel: float = MAX_SIGMA_REL,
    thickness: float = 0.0,
) -> tuple[NodeFit, NDArray[np.bool_], list[str]]:
    """Local node fits, good ones kept, heights refined jointly when ``joint``.

    Nodes whose fit quality (walls seen, points, strip width, agreement) is below
    ``min_confidence`` are missing. The others get their covariance from the fits
    (the heights' from the joint fit where refined), the confidence derived from
    it, and ``uncertain`` when their largest standard deviation exceeds
    ``max_sigma_rel * l``; only certain nodes serve the joint heights. Returns the
    fit, the nodes found and the reasons of the missing ones.
    """
    from scipy.spatial import cKDTree

    mesh, delta, l = model.mesh, model.delta, model.length
    # shared by the local node fits and the joint heights; a sliding-midpoint tree builds
    # in half the time of a balanced one (2 M points: 0.5 s against 1.1 s) and answers
    # the ball queries as fast (the same sorted lists)
    tree = cKDTree(P_all, balanced_tree=False, compact_nodes=False)
    fit = recover_nodes(
        mesh,
        model.normals,
        P_all,
        delta=delta,
        length=l,
        surface=model.surface,
        radius=radius,
        tree=tree,
        thickness=thickness,
    )
    low = fit.found & (fit.confidence < min_confidence)
    found = fit.found & ~low
    reasons = list(fit.reason)
    for v in np.flatnonzero(low):
        reasons[v] = f"low fit quality {fit.confidence[v]:.2f} < {min_confidence}"
    assert fit.covariance is not None
    cov = np.where(found[:, None, None], fit.covariance, np.nan)
    uncertain = found & is_uncertain(max_sigma(cov), l, max_sigma_rel)
    hcov = None
    if joint:
        # heights from the whole walls between certain nodes, jointly
        pairs = star_pairs(mesh)
        refined, _, var, pc = refine_heights(
            mesh, P_all, fit.positions, fit.directions, found & ~uncertain,
            delta=delta, length=l, tree=tree, pairs=pairs,
        )  # fmt: skip
        fit = replace(fit, positions=np.where(found[:, None], refined, fit.positions))
        cov = _with_height_variance(cov, fit.directions, var)
        hcov = _height_correlations(cov, fit.directions, var, pairs, pc)
    sig = max_sigma(cov)
    uncertain = found & is_uncertain(sig, l, max_sigma_rel)
    conf = np.where(found, confidence(sig, l, max_sigma_rel), 0.0)
    fit = replace(fit, confidence=conf, covariance=cov, uncertain=uncertain, height_cov=hcov)
    return fit, found, reasons


def star_pairs(mesh: CMesh) -> IntArray:
    """(p, 2) int64 every pair ``i < j`` of nodes of a common star (a node and its
    neighbours): the pairs whose errors a star's diameter and an edge's length combine."""
    nb = mesh.stars
    members = np.concatenate([np.arange(mesh.n_vertices)[:, None], nb], axis=1)
    s = members.shape[1]
    i, j = np.triu_indices(s, 1)
    P = np.stack([members[:, i].ravel(), members[:, j].ravel()], axis=1)
    P = P[(P >= 0).all(axis=1)]
    return np.unique(np.sort(P, axis=1), axis=0).astype(np.int64)


def _height_correlations(
    cov: FloatArray, d: FloatArray, var: FloatArray, pairs: IntArray, pc: FloatArray
) -> Any:
    """The joint fit's height covariances of ``pairs`` as a sparse symmetric (n, n) matrix,
    scaled to the heights' final variances (``cov`` along ``d``; the joint fit's
    correlation coefficient kept, :func:`_with_height_variance`)."""
    import scipy.sparse as sp

    n = len(cov)
    ok = np.isfinite(pc)
    i, j = pairs[ok, 0], pairs[ok, 1]
    ch = np.einsum("ki,kij,kj->k", d, np.nan_to_num(cov), d)
    rho = pc[ok] / np.sqrt(var[i] * var[j])
    c = np.clip(rho, -1.0, 1.0) * np.sqrt(ch[i] * ch[j])
    return sp.csr_matrix(
        (np.concatenate([c, c]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
    )


def recover(
    loaded: LoadedScan,
    registration: Registration,
    *,
    radius: float = 0.3,
    min_confidence: float = 0.3,
    joint_heights: bool = True,
    max_sigma_rel: float = MAX_SIGMA_REL,
    thickness: float = 0.0,
) -> RecoveredNodes:
    """Stage 3: the as-built nodes and hinge directions, in the design frame.

    Local hinge fits at every node (:func:`scans.nodes.recover_nodes`) on all
    loaded points, registered; nodes of low fit quality are reported missing;
    every found node gets a covariance from its fits and a confidence from it,
    and is ``uncertain`` when its largest standard deviation exceeds
    ``max_sigma_rel * l`` (:mod:`scans.uncertainty`); with ``thickness`` (mm) each
    wall's mid-surface comes from its one or two faces (:func:`scans.nodes.two_faces`);
    with ``joint_heights``
    (walls only) the heights of the certain nodes are refined jointly
    (:func:`scans.heights.refine_heights`). The certain nodes are then rigidly
    best-fitted onto the design nodes (this fixes ICP's weak normal direction).

    Raises
    ------
    ScanError : fewer than 3 nodes were recovered with certainty, or a bad option.
    """
    check_max_sigma(max_sigma_rel)
    check_thickness(thickness)
    model = loaded.model
    T = registration.transform
    joint = model.surface == "walls" and joint_heights
    fit, found, reasons = _fit_nodes(
        model, _apply(T, loaded.points), radius, min_confidence, joint, max_sigma_rel, thickness
    )
    certain = found & fit.certain
    if certain.sum() < 3:
        raise ScanError(
            f"{loaded.name}: only {int(certain.sum())} of {model.mesh.n_vertices} nodes could be "
            "recovered with certainty"
        )
    Tp = procrustes(
        fit.positions[certain],
        model.mesh.vertices[certain],
        np.maximum(fit.confidence[certain], 1e-3),
    )
    Rp = Tp[:3, :3]
    pos = np.where(found[:, None], fit.positions @ Rp.T + Tp[:3, 3], np.nan)
    dirs = np.where(found[:, None], fit.directions @ Rp.T, np.nan)
    assert fit.covariance is not None and fit.uncertain is not None
    cov = np.where(found[:, None, None], Rp @ fit.covariance @ Rp.T, np.nan)
    fit = NodeFit(
        pos,
        dirs,
        found,
        np.where(found, fit.confidence, 0.0),
        fit.walls,
        fit.points,
        fit.residual,
        fit.extent,
        reasons,
        cov,
        found & fit.uncertain,
        fit.height_cov,
    )
    points = _apply(Tp, _apply(T, loaded.kept))
    heights = "joint" if joint else "local"
    return RecoveredNodes(
        fit, T, Tp, points, heights, min_confidence, max_sigma_rel, float(thickness)
    )
