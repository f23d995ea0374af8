"""From adjusted marker centres to the as-built report of ``photo nodes`` (§6.2).

The report has the keys of ``scan analyze``'s ``report.json`` (``status``,
``warnings``, ``units``, ``scan_units``, ``scan``, ``design``, ``registration``,
``nodes``, ``edge_length``, ``sphericity``, ``angle``, ``radius``, ``edges``,
``comparison``, ``distance``, ``metrics``) with the same definitions, so the
two compare directly, plus ``photos``, ``camera``, ``markers`` and
``uncertainty`` (what the adjustment's covariances mean for the metrics).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh
from solver.geometry import edge_lengths, procrustes, sphericity

from ..asbuilt import found_submesh, measurable_stars, star_sphericity
from ..sections import edge_rows, stats
from .board import BoardSpec
from .bundle import Adjustment
from .errors import PhotoError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class PhotoView:
    """What one photo contributed."""

    image: str
    board_corners: int
    markers: int
    used: bool
    rms_px: float | None
    reason: str | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "image": self.image,
            "board_corners": self.board_corners,
            "markers": self.markers,
            "used": self.used,
            "rms_px": self.rms_px,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class NodesResult:
    """The result of :func:`measure_nodes`; :meth:`to_dict` is ``report.json``.

    ``positions``/``axes``/``cov`` are in the design frame (mm), rows of
    missing nodes are NaN. ``world_positions`` are in the board frame.
    ``fit_weights`` are the weights of the rigid fit that defines the design
    frame (1 / sigma² of the adjustment, 0 for missing nodes).
    """

    report: dict[str, Any]
    design: CMesh
    as_built: CMesh
    found: NDArray[np.bool_]
    positions: FloatArray
    axes: FloatArray
    cov: FloatArray
    views: IntArray
    world_positions: FloatArray
    node_table: list[dict[str, Any]] = field(default_factory=list)
    edge_table: list[dict[str, Any]] = field(default_factory=list)
    sphericity_rel: FloatArray = field(default_factory=lambda: np.zeros(0))
    fit_weights: FloatArray = field(default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict[str, Any]:
        return self.report

    def to_design_frame(self, world: FloatArray) -> FloatArray:
        """Other positions of the same markers (``world`` (n, 3), board frame, mm; e.g. the
        synthetic truth) carried into the design frame by the report's own rule.

        The report's frame is the rigid best fit of the found marker centres onto the
        design's top nodes ``v + δ n(v)`` with weights 1 / sigma² (:func:`build_result`,
        as ``scan analyze`` fits its recovered nodes onto the design). The same fit of
        ``world`` (found nodes, same weights) gives where those positions lie in that
        frame, so ``positions - to_design_frame(truth)`` is the error of the reported
        positions whatever the board frame's own error (a rigid motion of the whole
        model against the board, which the fit removes from both). Rows of missing
        nodes are NaN.
        """
        from .design import design_geometry

        P = np.asarray(world, dtype=np.float64)
        if P.shape != (self.design.n_vertices, 3):
            raise PhotoError(f"`world` must be ({self.design.n_vertices}, 3), got {P.shape}")
        N, _, _ = design_geometry(self.design)
        top = self.design.vertices + float(self.report["markers"]["offset"]) * N
        f = self.found
        T = procrustes(P[f], top[f], self.fit_weights[f])
        return np.where(f[:, None], P @ T[:3, :3].T + T[:3, 3], np.nan)

    def to_html(self, path: str | os.PathLike[str]) -> Path:
        from solver.io import atomic_write

        from .report import nodes_html

        text = nodes_html(self)
        with atomic_write(path) as fh:
            fh.write(text)
        return Path(path)

    def write(
        self, out_dir: str | os.PathLike[str], inputs: Sequence[str | os.PathLike[str]] = ()
    ) -> list[Path]:
        """report.json, report.html, nodes.csv, edges.csv, as_built.cmesh.json, all or nothing."""
        from .report import write_nodes

        return write_nodes(self, Path(out_dir), inputs)


REPORT_FORMAT = "fabkit-photo-nodes-report"

#: Monte Carlo samples for the metric uncertainties.
MC_SAMPLES = 64


def metric_uncertainty(
    design: CMesh,
    pos: FloatArray,
    axes: FloatArray,
    cov: FloatArray,
    found: NDArray[np.bool_],
    rng: np.random.Generator,
    samples: int = MC_SAMPLES,
) -> dict[str, Any]:
    """Spread and bias of edge std/l and sphericity std/l from the node covariances.

    Node positions are redrawn from their Gaussian (mean = measured, covariance
    from the adjustment) ``samples`` times and the two numbers recomputed:
    ``sd`` is their standard deviation; ``bias`` their mean minus the measured
    value, an estimate of how much the measurement noise inflates the numbers
    (noise adds in quadrature to the true spread).
    """
    E = design.edges
    ef = found[E].all(axis=1)
    stars = measurable_stars(design, found)
    if ef.sum() < 2 or len(stars) == 0:
        return {"samples": 0}
    idx = np.flatnonzero(found)
    Lc = np.linalg.cholesky(cov[idx] + 1e-12 * np.eye(3))

    def numbers(P: FloatArray) -> tuple[float, float]:
        L = edge_lengths(P, E[ef])
        lb = float(L.mean())
        d, _ = sphericity(np.where(found[:, None], P, 0.0), design.stars, stars, orient=axes[stars])
        return float(L.std() / lb), float(np.std(d / lb))

    e0, s0 = numbers(np.nan_to_num(pos))
    es, ss = [], []
    for _ in range(samples):
        P = np.nan_to_num(pos).copy()
        P[idx] += np.einsum("kij,kj->ki", Lc, rng.standard_normal((len(idx), 3)))
        e, s = numbers(P)
        es.append(e)
        ss.append(s)
    return {
        "samples": samples,
        "edge_length_std_rel": {"sd": float(np.std(es)), "bias": float(np.mean(es) - e0)},
        "sphericity_std_rel": {"sd": float(np.std(ss)), "bias": float(np.mean(ss) - s0)},
        "doc": "node positions redrawn from their covariances: sd = spread of the number, bias = "
        "how much the measurement noise raises it",
    }


def _sigma2(cov: FloatArray) -> FloatArray:
    """Per node the mean variance over the three axes, tr(cov) / 3 (floored at 1e-12 mm²)."""
    return np.maximum(np.trace(np.nan_to_num(cov), axis1=1, axis2=2) / 3, 1e-12)


def build_result(
    *,
    mesh: CMesh,
    N: FloatArray,
    lbar: float,
    width: float,
    delta: float,
    found: NDArray[np.bool_],
    pos_w: FloatArray,
    ax_w: FloatArray,
    cov_w: FloatArray,
    views: NDArray[np.int64],
    reasons: list[str],
    adj: Adjustment,
    photo_views: list[PhotoView],
    spec: BoardSpec,
    mdict: str,
    size: float,
    kappa: float,
    design_name: str,
    images: list[str],
    sig_max: float,
    min_views: int,
    scale: dict[str, Any] | None = None,
) -> NodesResult:
    """Align, measure and report (see the module docstring).

    ``scale`` is the ``scale`` section of a known-distance scale (``measure_nodes``'s
    ``scale_distance``), None when the board's size sets the scale.
    """
    n = mesh.n_vertices
    if found.sum() < 3:
        raise PhotoError(f"only {int(found.sum())} of {n} nodes could be measured from the photos")
    design_top = mesh.vertices + delta * N
    sig = np.sqrt(_sigma2(cov_w))
    T = procrustes(pos_w[found], design_top[found], 1.0 / _sigma2(cov_w[found]))
    R = T[:3, :3]
    pos = np.where(found[:, None], pos_w @ R.T + T[:3, 3], np.nan)
    axes = np.where(found[:, None], ax_w @ R.T, np.nan)
    cov = np.where(found[:, None, None], R @ np.nan_to_num(cov_w) @ R.T, np.nan)
    cov_adj = cov
    if scale is not None:  # a common scale error s moves every node by s (p - centroid)
        w = 1.0 / _sigma2(cov_w[found])
        r = np.nan_to_num(pos) - (w @ pos[found]) / w.sum()
        cov = cov + float(scale["sigma_rel"]) ** 2 * np.einsum("ni,nj->nij", r, r)
        sig = np.where(found, np.sqrt(_sigma2(cov)), sig)
    as_built = found_submesh(
        mesh.with_vertices(design_top).with_normals(N),
        np.nan_to_num(pos),
        np.where(found[:, None], axes, N),
        found,
        metadata={
            "source": "fabkit photo nodes",
            "design": design_name,
            "surface": "top",
            "strip_width": width,
        },
    )
    metrics = solver.check(as_built)
    _, sph_rel, sph = star_sphericity(mesh, pos, axes, found, metrics.edge_length.mean)
    design_ref = mesh.with_vertices(design_top).with_normals(N)
    dm = solver.check(design_ref)
    # the relative numbers (std/l) do not depend on the scale: its common error stays out
    unc = metric_uncertainty(mesh, pos, axes, cov_adj, found, np.random.default_rng(0))
    report, node_table, edge_table = _report(
        mesh=mesh,
        N=N,
        design_top=design_top,
        found=found,
        pos=pos,
        axes=axes,
        cov=cov,
        sig=sig,
        views=views,
        reasons=reasons,
        metrics=metrics,
        sph=sph,
        dm=dm,
        T=T,
        adj=adj,
        photo_views=photo_views,
        spec=spec,
        mdict=mdict,
        size=size,
        delta=delta,
        lbar=lbar,
        width=width,
        design_name=design_name,
        images=images,
        unc=unc,
        sig_max=sig_max,
        min_views=min_views,
        kappa=kappa,
        scale=scale,
    )
    return NodesResult(
        report,
        mesh,
        as_built,
        found,
        pos,
        axes,
        cov,
        views,
        pos_w,
        node_table,
        edge_table,
        sph_rel,
        np.where(found, 1.0 / _sigma2(cov_w), 0.0),
    )


def _scale_section(scale: dict[str, Any] | None, spec: BoardSpec, mean: float) -> dict[str, Any]:
    """``scale``: where the lengths' scale comes from, and what its uncertainty does to the
    mean edge length (``mean_edge_sigma``, mm; the std/l numbers do not depend on it)."""
    if scale is None:
        return {
            "source": "board",
            "factor": 1.0,
            "board": spec.describe(),
            "doc": "the board's printed size sets the scale (print at 100 % and check its 100 "
            "mm bar); its error is not in the node sigmas",
        }
    return {**scale, "mean_edge_sigma": mean * float(scale["sigma_rel"])}


def _confidence(sig: FloatArray, lbar: float) -> FloatArray:
    """A ranking in (0, 1]: 1 / (1 + (sigma / 0.003 l)²); 0.5 at the resolution §6.2 needs."""
    return 1.0 / (1.0 + (sig / (0.003 * lbar)) ** 2)


def _tables(
    k: dict[str, Any],
    conf: FloatArray,
    disp_len: FloatArray,
    disp_n: FloatArray,
    Lb: FloatArray,
    Ld: FloatArray,
    dev: FloatArray,
    ef: NDArray[np.bool_],
    lb: float,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """nodes.csv and edges.csv rows (the columns of ``scan analyze``'s, plus sigmas)."""
    mesh: CMesh = k["mesh"]
    found, pos, ref, sig = k["found"], k["pos"], k["design_top"], k["sig"]
    n = mesh.n_vertices
    E = mesh.edges
    node_table = []
    for v in range(n):
        ok = bool(found[v])
        row: dict[str, Any] = {
            "node": v,
            "found": int(ok),
            "confidence": float(conf[v]),
            "views": int(k["views"][v]),
        }
        for i, c in enumerate("xyz"):
            row[c] = float(pos[v, i]) if ok else math.nan
        for i, c in enumerate(("nx", "ny", "nz")):
            row[c] = float(k["axes"][v, i]) if ok else math.nan
        for i, c in enumerate(("design_x", "design_y", "design_z")):
            row[c] = float(ref[v, i])
        row["displacement"] = float(disp_len[v]) if ok else math.nan
        row["displacement_normal"] = float(disp_n[v]) if ok else math.nan
        cv = k["cov"][v]
        for i, c in enumerate(("sigma_x", "sigma_y", "sigma_z")):
            row[c] = float(math.sqrt(max(cv[i, i], 0.0))) if ok else math.nan
        row["sigma"] = float(sig[v]) if np.isfinite(sig[v]) else math.nan
        row["reason"] = k["reasons"][v]
        node_table.append(row)
    edge_table = edge_rows(E, Lb, Ld, ef, dev, lb)
    return node_table, edge_table


def _report(**k: Any) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    mesh: CMesh = k["mesh"]
    found = k["found"]
    pos, ref = k["pos"], k["design_top"]
    Nref = k["N"]
    disp = pos - ref
    disp_n = np.einsum("ij,ij->i", disp, Nref)
    disp_len = np.linalg.norm(disp, axis=1)
    E = mesh.edges
    Ld = edge_lengths(ref, E)
    ef = found[E].all(axis=1)
    Lb = np.full(len(E), np.nan)
    Lb[ef] = edge_lengths(np.nan_to_num(pos), E[ef])
    dev = (Lb - Ld) / Ld
    m: solver.Metrics = k["metrics"]
    s = m.summary
    dm = k["dm"].summary
    sig = k["sig"]
    conf = np.where(found, _confidence(sig, k["lbar"]), 0.0)
    adj: Adjustment = k["adj"]
    n = mesh.n_vertices
    warnings: list[str] = []
    n_miss = int((~found).sum())
    if n_miss:
        warnings.append(f"{n_miss} of {n} nodes are missing (not measured)")
    unused = [v.image for v in k["photo_views"] if not v.used]
    if unused:
        warnings.append(f"{len(unused)} photos not used: {', '.join(unused[:5])}")
    a = np.abs(disp_n[found])
    transform_doc = (
        "maps the board frame (mm) onto the design frame: the rigid best fit of the "
        "found marker centres onto the design's top nodes v + delta n(v)"
    )
    sigf = sig[found]
    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "version": 1,
        "status": "ok",
        "warnings": warnings,
        "units": "mm",
        "scan_units": {"name": "mm", "to_mm": 1.0, "mode": "board", "size_ratio": 1.0},
        "scan": {
            "path": k["images"],
            "format": "photos",
            "points_in_file": len(k["images"]),
            "points_loaded": len(k["images"]),
            "points_used": sum(v.used for v in k["photo_views"]),
            "outliers_removed": 0,
            "colors": False,
        },
        "design": {
            "path": k["design_name"],
            "kind": mesh.kind,
            "vertices": n,
            "edges": len(E),
            "edge_length": k["lbar"],
            "width": k["width"],
            "surface": "top",
        },
        "seed": None,
        "registration": {
            "fitness": float(found.mean()),
            "rmse": float(np.sqrt(np.mean(np.sum((pos[found] - ref[found]) ** 2, axis=1)))),
            "scale": 1.0,
            "transform": k["T"].tolist(),
            "transform_doc": transform_doc,
            "coverage": float(found.mean()),
            "ambiguity": 0.0,
            "reprojection_rms_px": float(
                np.sqrt(np.mean(np.concatenate([np.sum(adj.b_res**2, 1), np.sum(adj.m_res**2, 1)])))
            ),
            "sigma_px": adj.sigma,
            "sigma_scale": k["kappa"],
            "sigma_scale_doc": "node covariances are the adjustment's, scaled by this factor from "
            "a split-half check of the views (>= 1)",
            "method": "ChArUco board frame, bundle adjustment (scipy least_squares, sparse "
            "Jacobian), rigid best fit onto the design",
        },
        "nodes": {
            "found": int(found.sum()),
            "total": n,
            "missing": [
                {"node": int(v), "reason": k["reasons"][v]} for v in np.flatnonzero(~found)
            ],
            "min_views": k["min_views"],
            "max_sigma": k["sig_max"],
            "heights": "markers",
            "confidence": {"mean": float(conf[found].mean()), "min": float(conf[found].min())},
            "displacement": stats(disp_len[found]),
            "displacement_normal": stats(disp_n[found]),
            "sigma": {
                "mean": float(sigf.mean()),
                "rms": float(np.sqrt(np.mean(sigf**2))),
                "max": float(sigf.max()),
            },
            "views": {"mean": float(k["views"][found].mean()), "min": int(k["views"][found].min())},
        },
        "edge_length": {
            key: s["edge_length"][key]
            for key in ("mean", "std", "std_rel", "max_dev_rel", "min", "max")
        },
        "scale": _scale_section(k["scale"], k["spec"], float(s["edge_length"]["mean"])),
        "sphericity": dict(k["sph"]),
        "angle": {
            key: s["angle"][key] for key in ("mean_deg", "std_deg", "max_dev_deg", "cos_max_dev")
        },
        "radius": s["radius"],
        "edges": {"measured": int(ef.sum()), "total": int(len(E))},
        "comparison": {
            "edge_dev_rel": stats(dev[ef]),
            "design": {key: dm[key] for key in ("edge_length", "sphericity", "angle", "radius")},
        },
        "distance": {
            "mean": float(np.mean(disp_n[found])),
            "rms": float(np.sqrt(np.mean(disp_n[found] ** 2))),
            "p95": float(np.quantile(a, 0.95)),
            "max": float(a.max()),
            "mean_abs": float(a.mean()),
            "count": int(found.sum()),
            "doc": "found top nodes to the design's top nodes along the design normal, mm",
        },
        "metrics": m.to_dict(),
        "uncertainty": k["unc"],
        "photos": [v.to_dict() for v in k["photo_views"]],
        "board": k["spec"].to_dict(),
        "markers": {"dict": k["mdict"], "size": k["size"], "offset": k["delta"]},
    }
    node_table, edge_table = _tables(
        k, conf, disp_len, disp_n, Lb, Ld, dev, ef, float(s["edge_length"]["mean"])
    )
    return report, node_table, edge_table
