"""A scan simulator with known truth: ``fabkit scan simulate``.

From a design C-mesh it builds an *as-built* model whose deviations are known
and controlled (node displacements tangential to the surface drive the edge
length deviation, displacements along the normal drive the sphericity of the
vertex stars, §6.2; the hinge directions are tilted by a small random angle),
samples points on its strip walls ``v ± δ n(v)`` (or their top band), adds
Gaussian noise, outliers and occlusion holes, applies a random rigid motion and
writes the cloud in the requested units. The truth (``truth.json``) holds the
as-built mesh and its metrics computed by :func:`solver.check`, the same
definitions the analysis reports.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh, MeshError
from solver.geometry import normalize
from solver.io import atomic_write

from .model import Surface, mean_edge_length, mesh_normals, sample_walls, strip_width
from .units import UNIT_TO_MM

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SimulatedScan:
    """The result of :func:`simulate`.

    Attributes
    ----------
    points : (k, 3) float64
        The scan in ``units`` (after the rigid motion).
    colors : (k, 3) float64 in [0, 1]
    as_built : CMesh
        The as-built model in the design frame (mm).
    transform : (4, 4) float64
        Maps design coordinates (mm) to scan coordinates converted to mm.
    truth : dict
        What ``truth.json`` holds.
    """

    points: FloatArray
    colors: FloatArray
    as_built: CMesh
    transform: FloatArray
    units: str
    truth: dict[str, Any] = field(default_factory=dict)


def _tangent_field(N: FloatArray, rng: np.random.Generator) -> FloatArray:
    Z = rng.standard_normal(N.shape)
    return Z - np.einsum("ij,ij->i", Z, N)[:, None] * N


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = normalize(rng.standard_normal((1, 4)))[0]
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def as_built_model(
    design: CMesh,
    *,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    normal_std_deg: float = 0.5,
    seed: int = 0,
    iterations: int = 12,
) -> CMesh:
    """A perturbed copy of ``design`` with edge std/l and sphericity std/l near the targets.

    Nodes move by ``a Z_t + b z_n n(v)`` (``Z_t`` random tangential, ``z_n``
    random scalar, fixed by ``seed``); ``a`` and ``b`` are found by a
    fixed-point iteration on :func:`solver.check` so that the as-built metrics
    match ``edge_std`` and ``sphericity_std`` over and above the design's own
    (the design's sphericity std is 0 for a C-mesh). Hinge directions are
    tilted by about ``normal_std_deg`` degrees (rms).
    """
    for name, val in (
        ("edge_std", edge_std),
        ("sphericity_std", sphericity_std),
        ("normal_std_deg", normal_std_deg),
    ):
        if not (math.isfinite(val) and val >= 0):
            raise MeshError(f"`{name}` must be a non-negative number, got {val!r}")
    rng = np.random.default_rng(seed)
    V0 = design.vertices
    N0 = mesh_normals(design)
    lbar = mean_edge_length(design)
    Zt = _tangent_field(N0, rng)
    zn = rng.standard_normal(len(V0))
    tilt = _tangent_field(N0, rng)
    N1 = normalize(N0 + math.radians(normal_std_deg) / math.sqrt(2) * tilt)
    base = solver.check(design.with_normals(N0)).summary
    e0 = base["edge_length"]["std_rel"]
    s0 = base["sphericity"]["std_rel"]
    a = edge_std * lbar
    b = sphericity_std * lbar
    mesh = design.with_normals(N1)
    for _ in range(iterations):
        V = V0 + a * Zt + b * zn[:, None] * N0
        mesh = design.with_vertices(V).with_normals(N1)
        s = solver.check(mesh).summary
        e, sp = s["edge_length"]["std_rel"], s["sphericity"]["std_rel"]
        ok_e = edge_std == 0 or abs(e - math.hypot(edge_std, e0)) < 1e-4 * max(edge_std, 1e-9)
        ok_s = sphericity_std == 0 or abs(sp - math.hypot(sphericity_std, s0)) < 1e-4 * max(
            sphericity_std, 1e-9
        )
        if ok_e and ok_s:
            break
        if edge_std > 0 and e > 0:
            a *= math.hypot(edge_std, e0) / e
        if sphericity_std > 0 and sp > 0:
            b *= math.hypot(sphericity_std, s0) / sp
    meta = dict(design.metadata)
    meta["as_built"] = {
        "seed": seed,
        "edge_std_target": edge_std,
        "sphericity_std_target": sphericity_std,
        "normal_std_deg": normal_std_deg,
        "tangential_scale": a,
        "normal_scale": b,
    }
    return CMesh(mesh.vertices, design.faces, N1, design.units, design.kind, meta)


def _summary(m: solver.Metrics) -> dict[str, Any]:
    s = m.summary
    return {
        "units": s["units"],
        "edge_length": s["edge_length"],
        "sphericity": s["sphericity"],
        "angle": s["angle"],
        "radius": s["radius"],
        "is_cmesh": s["is_cmesh"],
    }


def simulate(
    design: CMesh,
    *,
    seed: int = 0,
    points: int = 200_000,
    noise: float = 0.0025,
    outliers: float = 0.01,
    holes: int = 3,
    hole_radius: float = 0.4,
    units: str = "mm",
    surface: Surface = "walls",
    width: float | None = None,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    normal_std_deg: float = 0.5,
    motion: bool = True,
) -> SimulatedScan:
    """Simulate a scan of an as-built model of ``design`` with known deviations.

    Parameters
    ----------
    design : CMesh in mm.
    seed : seeds every random choice.
    points : number of surface points before holes (outliers come on top).
    noise : Gaussian noise sigma relative to the mean edge length l.
    outliers : fraction of extra points spread uniformly in the bounding box.
    holes : number of occlusion holes (balls of radius ``hole_radius * l``
        around random surface points, emptied).
    units : units of the written cloud: "mm", "m" or "in".
    surface : "walls" (both faces of every strip) or "top" (top band only).
    width : strip width W = 2δ in mm (default :func:`scans.model.strip_width`).
    edge_std, sphericity_std : as-built deviations relative to l.
    normal_std_deg : rms tilt of the as-built hinge directions.
    motion : apply a random rigid motion.
    """
    if design.units != "mm":
        raise MeshError(f"the design must be in mm, got {design.units!r}")
    if units not in UNIT_TO_MM:
        raise MeshError(f"`units` must be one of {', '.join(UNIT_TO_MM)}, got {units!r}")
    if not (isinstance(points, int) and points > 0):
        raise MeshError(f"`points` must be a positive integer, got {points!r}")
    for name, val in (("noise", noise), ("outliers", outliers), ("hole_radius", hole_radius)):
        if not (math.isfinite(val) and val >= 0):
            raise MeshError(f"`{name}` must be a non-negative number, got {val!r}")
    if outliers >= 1:
        raise MeshError(f"`outliers` is a fraction and must be < 1, got {outliers}")
    if not (isinstance(holes, int) and holes >= 0):
        raise MeshError(f"`holes` must be a non-negative integer, got {holes!r}")
    lbar = mean_edge_length(design)
    W = strip_width(design, width)
    delta = W / 2
    built = as_built_model(
        design,
        edge_std=edge_std,
        sphericity_std=sphericity_std,
        normal_std_deg=normal_std_deg,
        seed=seed,
    )
    rng = np.random.default_rng([seed, 1])
    Nb = np.asarray(built.normals)
    P, _, _ = sample_walls(built, points, rng, delta=delta, normals=Nb, surface=surface)
    P = P + noise * lbar * rng.standard_normal(P.shape)
    hole_centers = P[rng.choice(len(P), size=holes, replace=False)] if holes else np.zeros((0, 3))
    if holes:
        from scipy.spatial import cKDTree

        tree = cKDTree(P)
        gone = np.zeros(len(P), dtype=bool)
        for idx in tree.query_ball_point(hole_centers, hole_radius * lbar):
            gone[np.asarray(idx, dtype=np.int64)] = True
        P = P[~gone]
    n_out = int(round(outliers * len(P)))
    lo, hi = P.min(axis=0), P.max(axis=0)
    pad = 0.1 * (hi - lo)
    O = lo - pad + (hi - lo + 2 * pad) * rng.random((n_out, 3))
    colors = np.concatenate(
        [np.tile([0.92, 0.92, 0.88], (len(P), 1)), rng.random((n_out, 3))], axis=0
    )
    P = np.concatenate([P, O])
    order = rng.permutation(len(P))
    P, colors = P[order], colors[order]
    T = np.eye(4)
    if motion:
        T[:3, :3] = _random_rotation(rng)
        T[:3, 3] = rng.uniform(-1.0, 1.0, 3) * float(np.linalg.norm(hi - lo))
    P = P @ T[:3, :3].T + T[:3, 3]
    factor = UNIT_TO_MM[units]
    top = solver.offset(built, delta)
    truth: dict[str, Any] = {
        "format": "fabkit-scan-truth",
        "version": 1,
        "seed": seed,
        "units": "mm",
        "scan_units": units,
        "surface": surface,
        "width": W,
        "points": int(len(P)),
        "parameters": {
            "points": points,
            "noise_rel": noise,
            "noise": noise * lbar,
            "outliers": outliers,
            "holes": holes,
            "hole_radius": hole_radius * lbar,
            "hole_centers": hole_centers.tolist(),
            "edge_std_target": edge_std,
            "sphericity_std_target": sphericity_std,
            "normal_std_deg": normal_std_deg,
        },
        "transform": T.tolist(),
        "transform_doc": "maps design coordinates (mm) to scan coordinates converted to mm",
        "metrics": _summary(solver.check(built)),
        "metrics_top": _summary(solver.check(top)),
        "as_built": solver.io.to_dict(built),
    }
    return SimulatedScan(P / factor, colors, built, T, units, truth)


def write_ply_points(
    path: str | os.PathLike[str],
    P: FloatArray,
    colors: FloatArray | None = None,
    *,
    comment: str = "",
) -> None:
    """Write a binary little-endian PLY point cloud (float32 xyz, uchar rgb), atomically."""
    k = len(P)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.zeros(k, dtype=fields)
    rec["x"], rec["y"], rec["z"] = P[:, 0], P[:, 1], P[:, 2]
    head = ["ply", "format binary_little_endian 1.0"]
    if comment:
        head.append(f"comment {comment}")
    head += [f"element vertex {k}", "property float x", "property float y", "property float z"]
    if colors is not None:
        c = np.clip(np.round(colors * 255), 0, 255).astype(np.uint8)
        rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head.append("end_header")
    with atomic_write(path, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


def write_scan(
    sim: SimulatedScan,
    path: str | os.PathLike[str],
    truth_path: str | os.PathLike[str] | None = None,
) -> tuple[Path, Path]:
    """Write ``sim`` as a binary PLY and its truth as JSON (default ``truth.json`` beside it)."""
    p = Path(path)
    if p.suffix.lower() != ".ply":
        raise MeshError(f"{p}: the simulator writes PLY point clouds (.ply)")
    tp = Path(truth_path) if truth_path is not None else p.parent / "truth.json"
    write_ply_points(p, sim.points, sim.colors, comment=f"fabkit scan simulate units={sim.units}")
    with atomic_write(tp) as fh:
        json.dump(sim.truth, fh, indent=1)
        fh.write("\n")
    log.info("wrote %s (%d points, %s) and %s", p, len(sim.points), sim.units, tp)
    return p, tp
