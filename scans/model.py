"""The strip model of a C-mesh as a surface to scan and to register against (Def. 2.1).

Each edge e = (v, w) carries one strip wall, the bilinear (twisted) quad with
corners ``v ± δ n(v)`` and ``w ± δ n(w)``, where ``2δ`` is the strip width.
A wall point has parameters ``s ∈ [0, 1]`` along the edge and ``t ∈ [-1, 1]``
across the strip::

    p(s, t) = (1 - s) (v + t δ n(v)) + s (w + t δ n(w))

``surface="top"`` keeps only the top band ``t ∈ [1 - 2 TOP_BAND, 1]`` of every
wall: the offset boundary ``v + δ n(v)`` that the paper scanned (§6.2, Fig. 22).

:class:`StripModel` is the design as every stage of the analysis sees it (mm, l,
W = 2δ, hinge directions); :func:`signed_distances` measures a cloud against it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh, FormatError, MeshError
from solver.errors import UnitError
from solver.geometry import edge_lengths, estimate_normals, normalize

from .errors import ScanError
from .workers import open3d_threads, spare_threads

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Surface = Literal["walls", "top"]

#: Fraction of the strip width seen in a ``--surface top`` scan (the top band).
TOP_BAND = 0.2
#: Default strip width relative to the mean edge length, when neither the
#: option nor the design's ``metadata["strip_width"]`` gives one.
DEFAULT_WIDTH_REL = 0.5


def mesh_normals(mesh: CMesh) -> FloatArray:
    """Unit hinge directions n(v) ``(n, 3)``: the mesh's own, or estimated (Lemma 2.4)."""
    if mesh.normals is not None:
        return normalize(np.asarray(mesh.normals, dtype=np.float64))
    return estimate_normals(mesh.vertices, mesh.faces, mesh.stars)


def mean_edge_length(mesh: CMesh) -> float:
    return float(edge_lengths(mesh.vertices, mesh.edges).mean())


def strip_width(mesh: CMesh, width: float | None = None) -> float:
    """The strip width W = 2δ in the mesh's units.

    ``width`` wins; then ``mesh.metadata["strip_width"]``; then
    ``DEFAULT_WIDTH_REL`` times the mean edge length.
    """
    if width is None:
        meta = mesh.metadata.get("strip_width")
        width = float(meta) if isinstance(meta, (int, float)) else None
    if width is None:
        width = DEFAULT_WIDTH_REL * mean_edge_length(mesh)
    if not (np.isfinite(width) and width > 0):
        raise MeshError(f"`width` (strip width) must be a positive number, got {width!r}")
    return float(width)


def t_range(surface: Surface) -> tuple[float, float]:
    """The range of the across-strip parameter t covered by ``surface``."""
    if surface == "walls":
        return -1.0, 1.0
    if surface == "top":
        return 1.0 - 2.0 * TOP_BAND, 1.0
    raise MeshError(f"`surface` must be 'walls' or 'top', got {surface!r}")


def wall_points(
    V: FloatArray,
    N: FloatArray,
    E: IntArray,
    delta: float,
    s: FloatArray,
    t: FloatArray,
    edge: IntArray,
) -> tuple[FloatArray, FloatArray]:
    """Points and unit wall normals at parameters ``(s, t)`` on walls ``edge``.

    Parameters
    ----------
    V, N : (n, 3) float64
        Node positions and unit hinge directions.
    E : (e, 2) int64
    delta : half the strip width.
    s, t, edge : (k,) parameters and the wall (edge index) of each point.

    Returns
    -------
    P : (k, 3) float64
    W : (k, 3) float64
        Unit normal of the wall, ``∂p/∂s × ∂p/∂t`` (oriented by edge direction x hinge).
    """
    a, b = E[edge, 0], E[edge, 1]
    Na, Nb = N[a], N[b]
    s_ = s[:, None]
    t_ = t[:, None]
    P = (1 - s_) * (V[a] + t_ * delta * Na) + s_ * (V[b] + t_ * delta * Nb)
    dps = V[b] - V[a] + t_ * delta * (Nb - Na)
    dpt = (1 - s_) * Na + s_ * Nb
    return P, normalize(np.cross(dps, dpt))


def sample_walls(
    mesh: CMesh,
    n_points: int,
    rng: np.random.Generator,
    *,
    delta: float,
    normals: FloatArray | None = None,
    surface: Surface = "walls",
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Random points on the strip walls, about uniform in area.

    Returns
    -------
    P : (k, 3) float64 points, W : (k, 3) float64 wall normals,
    edge : (k,) int64 wall (edge index) of each point.
    """
    if n_points <= 0:
        raise MeshError(f"`n_points` must be positive, got {n_points}")
    V = mesh.vertices
    N = mesh_normals(mesh) if normals is None else normals
    E = mesh.edges
    L = edge_lengths(V, E)
    edge = rng.choice(len(E), size=n_points, p=L / L.sum()).astype(np.int64)
    edge.sort()
    lo, hi = t_range(surface)
    s = rng.random(n_points)
    t = lo + (hi - lo) * rng.random(n_points)
    P, W = wall_points(V, N, E, delta, s, t, edge)
    return P, W, edge


def grid_walls(
    mesh: CMesh,
    spacing: float,
    *,
    delta: float,
    normals: FloatArray | None = None,
    surface: Surface = "walls",
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Points on a regular (s, t) grid of every wall, about ``spacing`` apart."""
    V = mesh.vertices
    N = mesh_normals(mesh) if normals is None else normals
    E = mesh.edges
    L = edge_lengths(V, E)
    lo, hi = t_range(surface)
    ns = np.maximum(2, np.ceil(L / spacing).astype(np.int64) + 1)
    nt = max(2, int(np.ceil((hi - lo) * delta / spacing)) + 1)
    edge = np.repeat(np.arange(len(E), dtype=np.int64), ns * nt)
    # (s, t) per point: s runs over ns[e] values, t over nt values, for each wall
    start = np.concatenate([[0], np.cumsum(ns * nt)[:-1]])
    local = np.arange(len(edge)) - np.repeat(start, ns * nt)
    si = local // nt
    ti = local % nt
    s = si / (ns[edge] - 1)
    t = lo + (hi - lo) * ti / (nt - 1)
    P, W = wall_points(V, N, E, delta, s.astype(np.float64), t.astype(np.float64), edge)
    return P, W, edge


def wall_triangles(
    mesh: CMesh,
    *,
    delta: float,
    normals: FloatArray | None = None,
    surface: Surface = "walls",
    ks: int = 4,
    kt: int = 2,
) -> tuple[FloatArray, IntArray, IntArray]:
    """A triangulation of the walls (``ks x kt`` bilinear cells per wall).

    Returns vertices ``(p, 3)``, triangles ``(q, 3)`` and the wall of each triangle ``(q,)``.
    """
    V = mesh.vertices
    N = mesh_normals(mesh) if normals is None else normals
    E = mesh.edges
    lo, hi = t_range(surface)
    ss, tt = np.meshgrid(np.linspace(0, 1, ks + 1), np.linspace(lo, hi, kt + 1), indexing="ij")
    m = len(E)
    per = (ks + 1) * (kt + 1)
    edge = np.repeat(np.arange(m, dtype=np.int64), per)
    s = np.tile(ss.reshape(-1), m)
    t = np.tile(tt.reshape(-1), m)
    P, _ = wall_points(V, N, E, delta, s, t, edge)
    i, j = np.meshgrid(np.arange(ks), np.arange(kt), indexing="ij")
    c00 = (i * (kt + 1) + j).reshape(-1)
    c10 = c00 + (kt + 1)
    c01 = c00 + 1
    c11 = c10 + 1
    cell = np.concatenate([np.stack([c00, c10, c11], 1), np.stack([c00, c11, c01], 1)])
    base = (np.arange(m) * per)[:, None, None]
    tris = (cell[None] + base).reshape(-1, 3).astype(np.int64)
    tri_edge = np.repeat(np.arange(m, dtype=np.int64), len(cell))
    return P, tris, tri_edge


@dataclass(frozen=True)
class StripModel:
    """The design as the strip model a built model is measured against (Def. 2.1).

    Attributes
    ----------
    mesh : CMesh, the design in mm.
    name : where it came from (a path, or ``"<CMesh>"``), for messages and reports.
    normals : (n, 3) float64 unit hinge directions n(v) (:func:`mesh_normals`).
    length : mean edge length l, mm.
    width : strip width W = 2δ, mm (:func:`strip_width`).
    surface : what a scan sees, ``"walls"`` or ``"top"`` (:func:`t_range`).
    """

    mesh: CMesh
    name: str
    normals: FloatArray
    length: float
    width: float
    surface: Surface

    @property
    def delta(self) -> float:
        """Half the strip width δ, mm."""
        return self.width / 2


def read_design(design: CMesh | str | os.PathLike[str]) -> tuple[CMesh, str]:
    """The design in mm (:meth:`solver.CMesh.to_units`) and its name for messages.

    Raises
    ------
    FormatError : the file is unreadable, or its units are unknown.
    ScanError : ``design`` is neither a path nor a CMesh.
    """
    if isinstance(design, CMesh):
        mesh, name = design, "<CMesh>"
    elif isinstance(design, (str, os.PathLike)):
        mesh, name = solver.read(design), os.fspath(design)
    else:
        raise ScanError(f"`design` must be a path or a CMesh, got {type(design)}")
    try:
        return mesh.to_units("mm"), name
    except UnitError:
        raise FormatError(name, f"unknown design units {mesh.units!r}") from None


def strip_model(
    mesh: CMesh, name: str = "<CMesh>", *, width: float | None = None, surface: Surface = "walls"
) -> StripModel:
    """The strip model of the design ``mesh`` (mm): l, W = 2δ and the hinge directions."""
    t_range(surface)  # validates `surface`
    length = mean_edge_length(mesh)
    W = strip_width(mesh, width)
    return StripModel(mesh, name, mesh_normals(mesh), length, W, surface)


def lattice_vectors(mesh: CMesh) -> list[FloatArray] | None:
    """Mean edge vector of each edge family (sign-aligned): the shifts of the strip pattern."""
    try:
        fam = mesh.edge_family
    except MeshError:
        return None
    E = mesh.edges
    X = mesh.vertices[E[:, 1]] - mesh.vertices[E[:, 0]]
    out = []
    for f in np.unique(fam):
        Xf = X[fam == f]
        Xf = Xf * np.where(Xf @ Xf[0] < 0, -1.0, 1.0)[:, None]
        out.append(Xf.mean(axis=0))
    return out


def signed_distances(
    design: CMesh, normals: FloatArray, delta: float, surface: Surface, P: FloatArray
) -> FloatArray:
    """Distance of each point to the design's strip model, signed by the closest wall's normal.

    Wall normals point along ``edge x hinge`` (see :func:`wall_points`).
    Uses Open3D's RaycastingScene (float32 queries; REFERENCE.md).
    """
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    Vt, Tt, _ = wall_triangles(design, delta=delta, normals=normals, surface=surface)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(Vt.astype(np.float32)), o3d.core.Tensor(Tt.astype(np.uint32))
    )
    out = np.empty(len(P))
    with open3d_threads(spare_threads()):  # each query alone: any thread count
        for a in range(0, len(P), 500_000):
            q = P[a : a + 500_000]
            res = scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))
            cp = res["points"].numpy().astype(np.float64)
            tid = res["primitive_ids"].numpy().astype(np.int64)
            tri = Vt[Tt[tid]]
            tn = normalize(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
            diff = q - cp
            dist = np.linalg.norm(diff, axis=1)
            sign = np.sign(np.einsum("ij,ij->i", diff, tn))
            out[a : a + len(q)] = np.where(sign == 0, 1.0, sign) * dist
    return out
