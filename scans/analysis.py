"""``scans.analyze``: register a scan to its design, recover the as-built nodes, measure (§6.2).

The analysis runs five stages, one way, each a function returning a small
frozen dataclass (so each can be run and tested alone):

1. **load** (:func:`scans.stages.load` → :class:`~scans.stages.LoadedScan`): the design
   in mm as a strip model, the scan read with bounded memory, its unit given or
   detected, statistical outlier removal;
2. **register** (:func:`scans.stages.register` → :class:`~scans.register.Registration`):
   FPFH + RANSAC from several seeds, lattice search, robust point-to-plane ICP; a
   fitness below ``min_fitness`` raises :class:`scans.errors.RegistrationError`, so no
   deviation numbers are made up;
3. **recover** (:func:`scans.stages.recover` → :class:`~scans.stages.RecoveredNodes`):
   per-node hinge fits, joint heights, the rigid best fit of the found nodes onto
   the design;
4. **measure** (:func:`scans.asbuilt.measure` → :class:`~scans.asbuilt.AsBuiltMetrics`):
   metrics of the as-built mesh with :func:`solver.check` (exactly the definitions
   of ``fabkit check``), the comparison with the design and the cloud-to-design
   distances;
5. **report** (:func:`scans.report.report` → :class:`~scans.report.ScanReport`).
"""

from __future__ import annotations

from typing import Any

from threadpoolctl import threadpool_limits

from solver import MeshError

from .asbuilt import AsBuiltMetrics, measure
from .errors import ScanError
from .load import MAX_POINTS
from .model import Surface, lattice_vectors, signed_distances
from .register import Registration
from .report import ScanReport, report
from .sections import REPORT_FORMAT, REPORT_VERSION
from .stages import (
    LoadedScan,
    RecoveredNodes,
    check_fitness,
    check_surface,
    load,
    procrustes,
    recover,
    register,
    set_threads,
)
from .tolerance import DEFAULT_TOLERANCE, check_tolerance
from .uncertainty import MAX_SIGMA_REL, check_max_sigma, check_thickness

__all__ = [
    "REPORT_FORMAT",
    "REPORT_VERSION",
    "AsBuiltMetrics",
    "LoadedScan",
    "RecoveredNodes",
    "Registration",
    "ScanReport",
    "analyze",
    "lattice_vectors",
    "load",
    "measure",
    "procrustes",
    "recover",
    "register",
    "report",
    "signed_distances",
]


def analyze(
    scan: Any,
    design: Any,
    *,
    units: str = "auto",
    surface: Surface = "walls",
    width: float | None = None,
    seed: int = 0,
    max_points: int = MAX_POINTS,
    min_fitness: float = 0.5,
    min_confidence: float = 0.3,
    estimate_scale: bool = False,
    seeds: int = 3,
    radius: float = 0.3,
    threads: int | None = 1,
    joint_heights: bool = True,
    tolerance: tuple[float, float] = DEFAULT_TOLERANCE,
    max_sigma_rel: float = MAX_SIGMA_REL,
    thickness: float = 0.0,
) -> ScanReport:
    """Analyse a scan of a built model against its design (§6.2).

    Parameters
    ----------
    scan : path (PLY, PCD, XYZ/CSV, STL, OBJ), Open3D point cloud or (n, 3) array.
    design : path of a C-mesh file or a :class:`solver.CMesh` (converted to mm).
    units : "auto" (mm, m or in, detected from the size) or any unit of
        :mod:`solver.units` ("mm", "cm", "m", "in", "ft", ...): the scan's units.
    surface : "walls" (strip walls v ± δ n) or "top" (the offset top boundary).
    width : strip width W = 2δ, mm (default :func:`scans.model.strip_width`).
    seed : seeds subsampling and RANSAC (the result is deterministic for a seed).
    max_points : at most about this many scan points are kept in memory.
    min_fitness : registration fitness below this is a failure.
    min_confidence : nodes whose fit quality (walls seen, points per wall, strip
        width, agreement of the walls) is lower are reported missing.
    estimate_scale : estimate a residual scale after ICP.
    seeds : number of RANSAC runs.
    radius : scan points within ``radius * l`` of a hinge are used for it.
    threads : Open3D threads (1 makes RANSAC reproducible; None leaves Open3D's default).
        The per-point parts whose result does not depend on it (normals, FPFH
        features, closest points, k-d tree queries) use
        :func:`scans.workers.spare_threads` (both cores; one in a daemonic worker).
    joint_heights : refine the node heights jointly from the whole walls
        (:func:`scans.heights.refine_heights`; ``surface="walls"`` only).
    tolerance : ``(edge_rel, sphericity_rel)`` relative to l: pass/fail of every edge,
        star and node (:mod:`scans.tolerance`; default five of the paper's quad
        standard deviations, §6.2: ``(0.045, 0.03)``); ``ScanReport.tolerance``.
    max_sigma_rel : found nodes whose largest standard deviation (from the fits'
        covariance, :mod:`scans.uncertainty`) exceeds this times l are reported
        ``uncertain`` and left out of the statistics (default
        :data:`scans.uncertainty.MAX_SIGMA_REL`).
    thickness : plate thickness of the strips, mm (0: walls seen as one surface). A
        scanner sees one or both faces of a plate, half the thickness off its
        mid-surface; with the thickness each wall's mid-surface is fitted from its
        faces (:func:`scans.nodes.two_faces`), where only one face is seen the
        unknown side is in the node's covariance.

    Raises
    ------
    FormatError : the scan or design file is unreadable.
    ScanError : no usable points, undecidable units.
    RegistrationError : the scan does not match the design.
    """
    # the options are checked before anything is read
    check_surface(surface)
    check_fitness(min_fitness)
    tol = check_tolerance(tolerance)
    check_max_sigma(max_sigma_rel)
    check_thickness(thickness)
    set_threads(threads)
    # BLAS on one thread: the analysis runs its own parallel parts (node fits in processes,
    # the heights in threads), and its matrix products are small or thin ((n, 3) @ (3, 3)),
    # where OpenBLAS's threads only contend (on a busy 2-core machine one such product of
    # 2 M points took 0.1-0.5 s on two threads, 0.05 s on one)
    with threadpool_limits(limits=1, user_api="blas"):
        loaded = load(
            scan, design, units=units, surface=surface, width=width, max_points=max_points,
            seed=seed,
        )  # fmt: skip
        reg = register(
            loaded,
            seed=seed,
            seeds=seeds,
            min_fitness=min_fitness,
            estimate_scale=estimate_scale,
            threads=threads,
        )
        nodes = recover(
            loaded,
            reg,
            radius=radius,
            min_confidence=min_confidence,
            joint_heights=joint_heights,
            max_sigma_rel=max_sigma_rel,
            thickness=thickness,
        )
        try:
            measured = measure(
                loaded.model,
                nodes.fit,
                points=nodes.points,
                metadata=loaded.as_built_metadata(),
                seed=seed,
            )
        except MeshError as exc:  # too few nodes to measure: name the scan
            raise ScanError(f"{loaded.name}: {exc}") from None
        return report(loaded, reg, nodes, measured, seed=seed, tolerance=tol)
