"""The sections of ``report.json`` and the rows of ``nodes.csv``/``edges.csv``, from typed results.

Each section is a small function of the stage results it reports (the JSON
contract is documented in ``docs/scans.md``); :func:`scans.report.report`
puts them together in the order of the file. The as-built sections
(:func:`metrics_sections`, :func:`node_table`, :func:`edge_table`) depend only
on the design, the recovered nodes and :class:`scans.asbuilt.AsBuiltMetrics`,
so any measurement of the nodes can report them the same way.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh

from .asbuilt import AsBuiltMetrics
from .model import StripModel
from .nodes import NodeFit
from .register import Registration
from .stages import LoadedScan, RecoveredNodes

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Report format name and version (``report.json``).
REPORT_FORMAT = "fabkit-scan-report"
REPORT_VERSION = 1

#: ``registration.transform_doc`` of the report.
TRANSFORM_DOC = (
    "maps scan coordinates converted to mm onto the design frame (mm): ICP, then the "
    "rigid best fit of the recovered nodes onto the design nodes"
)
#: ``distance.doc`` of the report.
DISTANCE_DOC = (
    "scan points to the design's strip model, mm, signed by the closest "
    "wall's normal (edge x hinge)"
)


def stats(x: FloatArray) -> dict[str, float]:
    """``mean``, ``rms`` and ``max`` (of the absolute values) of ``x``; NaN when empty."""
    if len(x) == 0:
        return {"mean": math.nan, "rms": math.nan, "max": math.nan}
    return {
        "mean": float(np.mean(x)),
        "rms": float(np.sqrt(np.mean(x**2))),
        "max": float(np.max(np.abs(x))),
    }


def status_and_warnings(reg: Registration, found: NDArray[np.bool_]) -> tuple[str, list[str]]:
    """The report's ``status`` and ``warnings``.

    ``"mismatch"`` when the scan and the design differ beyond a limit of
    ``registration.mismatch`` (:mod:`scans.mismatch`: design walls missing in the
    scanned region, or scan points off the design); else ``"ambiguous"`` when a
    clearly different pose fits >= 90 % as well; else ``"ok"``. Warnings:
    mismatch above its ``warn`` thresholds, ambiguity, low coverage, missing nodes.
    """
    warnings: list[str] = []
    status = "ok"
    mm = reg.mismatch
    if reg.ambiguity >= 0.9 * reg.fitness:
        status = "ambiguous"
        warnings.append(
            f"a clearly different pose fits almost as well (fitness {reg.ambiguity:.3f} vs "
            f"{reg.fitness:.3f}): the design may be symmetric; node labels may be swapped"
        )
    if mm is not None and mm.warned:
        warnings.insert(0, mm.message())
        if mm.mismatched:
            status = "mismatch"
    if reg.coverage < 0.5:
        warnings.append(f"the scan covers only {reg.coverage:.0%} of the design model")
    n_miss = int((~found).sum())
    if n_miss:
        warnings.append(f"{n_miss} of {len(found)} nodes are missing (not measured)")
    return status, warnings


def scan_section(loaded: LoadedScan) -> dict[str, Any]:
    """``scan``: path, format, point counts and the outlier filter's sizes (mm)."""
    n = len(loaded.points)
    of = loaded.outlier_filter
    return {
        "path": loaded.name,
        "format": loaded.format,
        "points_in_file": int(loaded.total),
        "points_loaded": int(n),
        "points_used": int(len(loaded.kept)),
        "outliers_removed": int(n - len(loaded.kept)),
        "outlier_filter": of.to_dict() if of is not None else None,
        "colors": loaded.colors is not None,
    }


def design_section(model: StripModel) -> dict[str, Any]:
    """``design``: path, kind, size, l, strip width and the surface measured."""
    mesh = model.mesh
    return {
        "path": model.name,
        "kind": mesh.kind,
        "vertices": mesh.n_vertices,
        "edges": int(len(mesh.edges)),
        "edge_length": model.length,
        "width": model.width,
        "surface": model.surface,
    }


def registration_section(reg: Registration, transform: FloatArray) -> dict[str, Any]:
    """``registration``: the registration's figures with the final ``transform``."""
    regd = reg.to_dict()
    regd["transform"] = transform.tolist()
    regd["transform_doc"] = TRANSFORM_DOC
    return regd


def nodes_section(recovered: RecoveredNodes, measured: AsBuiltMetrics) -> dict[str, Any]:
    """``nodes``: found, missing with reasons, uncertain, confidence and displacements."""
    fit = recovered.fit
    found = fit.found
    certain = fit.certain
    return {
        "found": int(found.sum()),
        "total": int(len(found)),
        "missing": [{"node": int(v), "reason": fit.reason[v]} for v in np.flatnonzero(~found)],
        "uncertain": int((found & ~certain).sum()),
        "max_sigma_rel": recovered.max_sigma_rel,
        "thickness": recovered.thickness,
        "min_confidence": recovered.min_confidence,
        "heights": recovered.heights,
        "confidence": {
            "mean": float(fit.confidence[found].mean()),
            "min": float(fit.confidence[found].min()),
        },
        "displacement": stats(measured.displacement[certain]),
        "displacement_normal": stats(measured.displacement_normal[certain]),
    }


def _design_metrics(m: solver.Metrics) -> dict[str, Any]:
    return {
        "edge_length": asdict(m.edge_length),
        "sphericity": asdict(m.sphericity),
        "angle": asdict(m.angle),
        "radius": m.radius,
    }


#: The keys of the report's ``angle`` (``solver.check``'s angle summary).
ANGLE_KEYS = ("mean_deg", "std_deg", "max_dev_deg", "cos_max_dev")


def metrics_sections(measured: AsBuiltMetrics) -> dict[str, Any]:
    """``edge_length``, ``sphericity``, ``angle``, ``radius``, ``edges`` and ``comparison``.

    ``edge_length`` and ``sphericity`` are over the edges and stars of certain nodes
    (``edges.measured`` counts exactly those edges), ``std_rel`` noise-corrected
    (:func:`scans.asbuilt.spread_sections`); ``angle`` and ``metrics`` are
    ``solver.check`` of the as-built mesh (its closed faces). Without an as-built mesh
    (``measured.as_built`` None: the certain nodes close no measurable face) the keys
    of ``angle`` and ``radius`` are None (null)."""
    m = measured.metrics
    ef = measured.measured
    angle = dict.fromkeys(ANGLE_KEYS) if m is None else {k: getattr(m.angle, k) for k in ANGLE_KEYS}
    edge_length = dict(measured.edge_length)
    if not edge_length and m is not None:
        el = m.edge_length
        edge_length = {
            "mean": el.mean,
            "std": el.std,
            "std_rel": el.std_rel,
            "max_dev_rel": el.max_dev_rel,
            "min": el.min,
            "max": el.max,
        }
    return {
        "edge_length": edge_length,
        "sphericity": dict(measured.sphericity),
        "angle": angle,
        "radius": None if m is None else m.radius,
        "edges": {"measured": int(ef.sum()), "total": int(len(ef))},
        "comparison": {
            "edge_dev_rel": stats(measured.edge_dev_rel[ef]),
            "design": _design_metrics(measured.design_metrics),
        },
    }


def distance_section(dist: FloatArray) -> dict[str, Any]:
    """``distance``: the signed scan-to-design distances, summarised."""
    a = np.abs(dist)
    return {
        "mean": float(np.mean(dist)),
        "rms": float(np.sqrt(np.mean(dist**2))),
        "p95": float(np.quantile(a, 0.95)),
        "max": float(a.max()),
        "mean_abs": float(a.mean()),
        "count": int(len(dist)),
        "doc": DISTANCE_DOC,
    }


def report_dict(
    loaded: LoadedScan,
    reg: Registration,
    recovered: RecoveredNodes,
    measured: AsBuiltMetrics,
    seed: int,
    tolerance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole of ``report.json`` (before NaN becomes null), in the file's key order.

    ``tolerance`` is the ``tolerance`` section
    (:meth:`scans.tolerance.ToleranceResult.to_dict`), placed after ``distance``.
    """
    status, warnings = status_and_warnings(reg, recovered.fit.found)
    if measured.as_built_problem is not None:
        warnings.append(measured.as_built_problem)
    return {
        "format": REPORT_FORMAT,
        "version": REPORT_VERSION,
        "status": status,
        "warnings": warnings,
        "units": "mm",
        "scan_units": loaded.units.to_dict(),
        "scan": scan_section(loaded),
        "design": design_section(loaded.model),
        "seed": seed,
        "registration": registration_section(reg, recovered.transform),
        "nodes": nodes_section(recovered, measured),
        **metrics_sections(measured),
        "distance": distance_section(measured.distances),
        **({} if tolerance is None else {"tolerance": tolerance}),
        "metrics": None if measured.metrics is None else measured.metrics.to_dict(),
    }


def node_table(fit: NodeFit, measured: AsBuiltMetrics) -> list[dict[str, Any]]:
    """One row per design node (``nodes.csv``); NaN where a node is missing.

    ``sigma_along``, ``sigma_across``, ``sigma_hinge`` (mm, 1 sigma,
    :func:`scans.uncertainty.node_sigmas`) and ``uncertain`` (0/1) come from the
    node's covariance; uncertain nodes are listed but not in the statistics.
    """
    from .uncertainty import node_sigmas

    ref = measured.design_ref.vertices
    pos = measured.positions
    if fit.covariance is not None:
        sig = node_sigmas(fit.covariance, fit.directions)
    else:
        sig = np.full((len(fit.found), 3), np.nan)
    unc = fit.found & ~fit.certain
    rows: list[dict[str, Any]] = []
    for v in range(len(fit.found)):
        ok = bool(fit.found[v])
        row: dict[str, Any] = {
            "node": v,
            "found": int(ok),
            "confidence": float(fit.confidence[v]),
            "walls": int(fit.walls[v]),
            "points": int(fit.points[v]),
        }
        for i, c in enumerate("xyz"):
            row[c] = float(pos[v, i]) if ok else math.nan
        for i, c in enumerate(("nx", "ny", "nz")):
            row[c] = float(fit.directions[v, i]) if ok else math.nan
        for i, c in enumerate(("design_x", "design_y", "design_z")):
            row[c] = float(ref[v, i])
        row["displacement"] = float(measured.displacement[v]) if ok else math.nan
        row["displacement_normal"] = float(measured.displacement_normal[v]) if ok else math.nan
        row["residual"] = float(fit.residual[v])
        row["extent"] = float(fit.extent[v])
        for i, c in enumerate(("sigma_along", "sigma_across", "sigma_hinge")):
            row[c] = float(sig[v, i]) if ok else math.nan
        row["uncertain"] = int(unc[v])
        row["reason"] = fit.reason[v]
        rows.append(row)
    return rows


def edge_rows(
    E: IntArray,
    lengths: FloatArray,
    design_lengths: FloatArray,
    measured: NDArray[np.bool_],
    dev_rel: FloatArray,
    lbar: float,
) -> list[dict[str, Any]]:
    """One row per edge (``edges.csv``): as-built and design lengths and the deviations
    relative to the design length (``dev_rel``) and to the as-built mean (``dev_mean_rel``)."""
    return [
        {
            "edge": e,
            "v0": int(E[e, 0]),
            "v1": int(E[e, 1]),
            "found": int(bool(measured[e])),
            "length": float(lengths[e]),
            "design_length": float(design_lengths[e]),
            "dev_rel": float(dev_rel[e]),
            "dev_mean_rel": float((lengths[e] - lbar) / lbar),
        }
        for e in range(len(E))
    ]


def edge_table(design: CMesh, measured: AsBuiltMetrics) -> list[dict[str, Any]]:
    """One row per edge of ``design`` (``edges.csv``): as-built and design lengths, deviations."""
    return edge_rows(
        design.edges,
        measured.lengths,
        measured.design_lengths,
        measured.measured,
        measured.edge_dev_rel,
        measured.length,
    )
