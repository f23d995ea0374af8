"""Presets for the common case and the paper's constructions (Fig. 9, 13, 14, 15, 26, §4.2).

* :func:`make_cmesh`: optimise any quad or hex mesh into a C-mesh, optionally
  following a reference surface with weights that decay to 0 (Table 2, "→ 0").
* :func:`pipe_cmesh` (Fig. 9): a pipe-surface initialisation becomes a C-mesh.
* :func:`brickwall_fit` (Fig. 13): a brick-wall hex mesh fitted to another shape.
* :func:`diagonal_hex` / :func:`diagonal_hex_cmesh` (§4.2.2, Fig. 14): diagonals turn a
  quad mesh into a hex mesh; optimised to a C-mesh in the wider sense (two edge
  lengths, Lemma 4.1), optionally with zero-torsion diagonals (§4.2.3).
* :func:`vertex_split` / :func:`split_hex_cmesh` (§4.2.4, Fig. 15): every vertex split
  along the principal direction; short edges with the length ratio l1 = alpha l2.
* :func:`trefoil_hex` (Fig. 26): a hex C-mesh on a trefoil-knot pipe.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .constructions import brickwall, mean_edge_length, pipe
from .energies import (
    CAngle,
    CLen,
    CNorm,
    Fair,
    LengthRatio,
    Prox,
    Schedule,
    Term,
    Weight,
    ZeroTorsion,
)
from .errors import MeshError, SolverError
from .geometry import faces_along, normalize
from .lm import SolveResult, solve
from .mesh import CMesh
from .proximity import TriangleMesh, read_reference, triangulate

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

Reference = TriangleMesh | CMesh | str | os.PathLike[str]


def as_reference(reference: Reference) -> TriangleMesh:
    """A :class:`TriangleMesh` from a triangle mesh, a quad/hex mesh (fanned) or a path."""
    if isinstance(reference, TriangleMesh):
        return reference
    if isinstance(reference, CMesh):
        return triangulate(reference.vertices, reference.faces)
    if isinstance(reference, (str, os.PathLike)):
        return read_reference(reference)
    raise SolverError(
        f"`reference` must be a TriangleMesh, a CMesh or a path to an .obj triangle mesh, "
        f"got {type(reference).__name__}"
    )


def make_cmesh(
    mesh: CMesh,
    reference: Reference | None = None,
    *,
    fairness: Weight = 0.0,
    proximity: Weight | None = None,
    weights: Sequence[float] = (1.0, 1.0, 1.0),
    extra_terms: Sequence[Term] = (),
    **options: Any,
) -> SolveResult:
    """Optimise ``mesh`` into a C-mesh (Lemma 2.4), optionally near ``reference`` (§2.1).

    Parameters
    ----------
    mesh : CMesh
        Quad or hex initialisation; normals are estimated when absent.
    reference : TriangleMesh, CMesh or path, optional
        Surface to stay close to (E_prox, closest points on triangles).
    fairness : float or Schedule
        Weight of E_fair (default 0, as in Table 2 for Fig. 9).
    proximity : float or Schedule, optional
        Weight of E_prox; default ``Schedule(0.01, 0, 20)`` when a reference is
        given (Table 2: ".01 → 0").
    weights : (alpha_1, alpha_2, alpha_3)
        Weights of c_len, c_norm, c_angle.
    extra_terms : further terms (e.g. :class:`~solver.energies.ZeroTorsion`).
    **options
        Passed to :func:`solver.solve` (``fix_length``, ``fix_radius``, ``max_iter``,
        ``edge_classes``, ``fixed_vertices``, ``callback`` ...).
    """
    a1, a2, a3 = weights
    terms: list[Term] = [CLen(a1), CNorm(a2), CAngle(a3)]
    if isinstance(fairness, Schedule) or fairness > 0:
        terms.append(Fair(fairness))
    if reference is not None:
        ref = as_reference(reference)
        terms.append(Prox(Schedule(0.01, 0.0, 20) if proximity is None else proximity, ref))
    elif proximity is not None:
        raise SolverError("`proximity` needs a `reference` surface")
    terms.extend(extra_terms)
    return solve(mesh, terms, **options)


# ------------------------------------------------------------------ Fig. 9
def pipe_cmesh(
    rows: int = 24,
    cols: int = 12,
    *,
    length: float = 20.0,
    radius: float = 120.0,
    angle: float = 15.0,
    spine: str = "arc",
    spine_length: float | None = None,
    **options: Any,
) -> SolveResult:
    """Fig. 9: a quad mesh on a pipe surface (§3.4.2) optimised to a C-mesh.

    The initialisation's edges make the small angle ``angle`` with the principal
    circles; optimisation towards the C-mesh property changes the shape slightly.
    For the arc spine, ``spine_length`` defaults to ``3 pi radius`` so that the
    arc's radius (``spine_length / pi``) exceeds the pipe radius and the pipe
    does not fold through itself.
    """
    if spine_length is None and spine == "arc":
        spine_length = 3 * math.pi * radius
    init = pipe(
        rows,
        cols,
        length=length,
        radius=radius,
        angle=angle,
        spine=spine,
        spine_length=spine_length,
    )
    return make_cmesh(init, **options)


# ------------------------------------------------------------------ Fig. 13
def brickwall_fit(
    quad: CMesh,
    reference: Reference,
    *,
    family: int = 1,
    phase: int = 0,
    proximity: Weight | None = None,
    fairness: Weight | None = None,
    **options: Any,
) -> SolveResult:
    """Fig. 13: a brick-wall hex mesh from ``quad`` (§4.2.1) fitted to ``reference``.

    Proximity and fairness decay to 0 (Table 2, Fig. 13: ".01 → 0"), so the
    result is an exact hex C-mesh that has been pulled towards the reference.
    """
    hexm = brickwall(quad, family=family, phase=phase)
    return make_cmesh(
        hexm,
        reference,
        proximity=Schedule(0.01, 0.0, 20) if proximity is None else proximity,
        fairness=Schedule(0.01, 0.0, 20) if fairness is None else fairness,
        **options,
    )


# ---------------------------------------------------------------- §4.2.2
def _lattice_lookup(quad: CMesh) -> tuple[dict[tuple[int, int], int], float]:
    if quad.kind != "quad":
        raise MeshError("this construction needs a quad mesh")
    quad.require_regular("this construction")
    lat = quad.lattice
    if lat is None:
        raise MeshError("this construction needs a quad patch with lattice combinatorics")
    look = {(int(i), int(j)): v for v, (i, j) in enumerate(lat.tolist())}
    # orientation of the faces in the lattice plane
    f = lat[quad.faces[0]].astype(float)
    area = 0.5 * np.sum(f[:, 0] * np.roll(f[:, 1], -1) - np.roll(f[:, 0], -1) * f[:, 1])
    return look, 1.0 if area > 0 else -1.0


def diagonal_hex(quad: CMesh, phase: int = 0) -> tuple[CMesh, IntArray]:
    """§4.2.2: a hex mesh from the diagonals of a quad mesh.

    Add the diagonal (i, j)-(i+1, j+1) to every face and delete, in each 2 x 2
    block around a vertex with ``(i + j + phase) % 3 == 0``, that vertex and all
    its edges: its six remaining neighbours form a hexagon whose sides are four
    quad edges and two diagonals. Every other vertex keeps valence 3.

    Returns
    -------
    mesh : CMesh
        The hex mesh (normals kept; vertices not used by a hexagon dropped).
    edge_class : (e,) int64
        0 for quad edges, 1 for diagonals (in ``mesh.edges`` order).
    """
    look, orient = _lattice_lookup(quad)
    ring = [(-1, -1), (0, -1), (1, 0), (1, 1), (0, 1), (-1, 0)]  # CCW in the lattice
    if orient < 0:
        ring = ring[::-1]
    hexes = []
    for (i, j), _ in look.items():
        if (i + j + phase) % 3 != 0:
            continue
        cyc = [look.get((i + di, j + dj)) for di, dj in ring]
        if all(c is not None for c in cyc):
            hexes.append(cyc)
    if not hexes:
        raise MeshError("diagonal_hex: the quad mesh is too small for one hexagon")
    H = np.array(hexes, dtype=np.int64)
    keep = np.unique(H)
    remap = np.full(quad.n_vertices, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    N = None if quad.normals is None else quad.normals[keep]
    meta = dict(quad.metadata)
    meta["diagonal_hex"] = {"phase": phase, "vertex_map": keep.tolist()}
    hexm = CMesh(quad.vertices[keep], remap[H], N, quad.units, "hex", meta)
    lat = quad.lattice
    assert lat is not None
    L = lat[keep]
    d = L[hexm.edges[:, 1]] - L[hexm.edges[:, 0]]
    cls = ((d[:, 0] != 0) & (d[:, 1] != 0)).astype(np.int64)
    return hexm, cls


def diagonal_hex_cmesh(
    quad: CMesh,
    *,
    zero_torsion: bool = False,
    phase: int = 0,
    **options: Any,
) -> SolveResult:
    """§4.2.2 / Fig. 14: optimise :func:`diagonal_hex` to a hex C-mesh in the wider sense.

    Two free lengths l_1 (quad edges) and l_2 (diagonals), one radius R: every
    edge vw satisfies cos gamma(l) = l / 2R with l = |v - w| (Lemma 4.1). With
    ``zero_torsion`` the diagonals (which approximately follow principal
    directions, Prop. 3.5) get zero torsion (§4.2.3).
    """
    hexm, cls = diagonal_hex(quad, phase=phase)
    extra: list[Term] = [ZeroTorsion(edges=np.flatnonzero(cls == 1))] if zero_torsion else []
    return make_cmesh(hexm, edge_classes=cls, extra_terms=extra, **options)


# ---------------------------------------------------------------- §4.2.4
def vertex_split(quad: CMesh, ratio: float = 0.25) -> tuple[CMesh, IntArray]:
    """§4.2.4: split every vertex along the bisector of its +i and +j edges.

    Vertex v becomes ``a(v) = v - t`` (keeping the -i, -j edges) and
    ``b(v) = v + t`` (keeping +i, +j) with ``|2t| = ratio * l``, so each quad
    (i,j)..(i,j+1) becomes the hexagon b(i,j), a(i+1,j), b(i+1,j), a(i+1,j+1),
    b(i,j+1), a(i,j+1). In a C-mesh the principal directions bisect the edges
    (Prop. 3.5), so the new short edges follow a principal direction.

    Returns ``(mesh, edge_class)`` with class 0 for the old edges and 1 for the new.
    """
    if not (math.isfinite(ratio) and 0 < ratio < 1):
        raise MeshError(f"`ratio` must be in (0, 1), got {ratio}")
    look, orient = _lattice_lookup(quad)
    n = quad.n_vertices
    V = quad.vertices
    lat = quad.lattice
    assert lat is not None
    # direction of the split: the bisector of the unit +i and +j edge directions
    d = np.zeros((n, 3))
    for (i, j), v in look.items():
        acc = np.zeros(3)
        for di, dj in ((1, 0), (0, 1)):
            w = look.get((i + di, j + dj))
            if w is not None:
                acc += normalize((V[w] - V[v])[None])[0]
        for di, dj in ((-1, 0), (0, -1)):
            w = look.get((i + di, j + dj))
            if w is not None:
                acc -= normalize((V[w] - V[v])[None])[0]
        d[v] = acc
    d = normalize(d)
    L = mean_edge_length(quad)
    t = 0.5 * ratio * L * d
    A = np.arange(n)  # a(v) = v
    B = np.arange(n) + n  # b(v) = v + n
    hexes = []
    for (i, j), v in look.items():
        c = [look.get(p) for p in ((i + 1, j), (i + 1, j + 1), (i, j + 1))]
        if any(x is None for x in c):
            continue
        v10, v11, v01 = (int(x) for x in c if x is not None)
        cyc = [B[v], A[v10], B[v10], A[v11], B[v01], A[v01]]
        hexes.append(cyc if orient > 0 else cyc[::-1])
    if not hexes:
        raise MeshError("vertex_split: the quad mesh has no face")
    H = np.array(hexes, dtype=np.int64)
    P = np.concatenate([V - t, V + t])
    Nn = None if quad.normals is None else np.concatenate([quad.normals, quad.normals])
    keep = np.unique(H)
    remap = np.full(2 * n, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    meta = dict(quad.metadata)
    meta["vertex_split"] = {"ratio": ratio}
    hexm = CMesh(P[keep], remap[H], None if Nn is None else Nn[keep], quad.units, "hex", meta)
    orig = keep % n
    e = hexm.edges
    cls = (orig[e[:, 0]] == orig[e[:, 1]]).astype(np.int64)
    return hexm, cls


def split_hex_cmesh(
    quad: CMesh,
    *,
    alpha: float = 4.0,
    ratio: float | None = None,
    reference: Reference | None = None,
    zero_torsion: bool = False,
    **options: Any,
) -> SolveResult:
    """Fig. 15 / §4.2.4: vertex split, then a hex C-mesh in the wider sense with l_1 = alpha l_2.

    ``ratio`` (the initial short-edge length over l) defaults to ``1 / alpha``.
    The reference (default: the quad mesh itself) is followed with proximity
    and fairness weights decaying to 0 (Table 2, Fig. 15).
    """
    if not (math.isfinite(alpha) and alpha > 1):
        raise SolverError(f"`alpha` must be > 1 (old edges longer than new ones), got {alpha}")
    hexm, cls = vertex_split(quad, ratio=1.0 / alpha if ratio is None else ratio)
    extra: list[Term] = [LengthRatio(alpha=alpha, classes=(0, 1))]
    if zero_torsion:
        extra.append(ZeroTorsion(edges=np.flatnonzero(cls == 1)))
    ref = quad if reference is None else reference
    options.setdefault("fairness", Schedule(0.01, 0.0, 20))
    return make_cmesh(hexm, ref, edge_classes=cls, extra_terms=extra, **options)


# ------------------------------------------------------------------ Fig. 26
def _trefoil(t: FloatArray) -> FloatArray:
    a = 2 * np.pi * t
    return np.stack(
        [np.sin(a) + 2 * np.sin(2 * a), np.cos(a) - 2 * np.cos(2 * a), -np.sin(3 * a)], axis=-1
    )


def _closed_frame(
    samples: int = 4000,
) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray]:
    """A periodic normal frame along the trefoil: rotation-minimising (double reflection,
    Wang et al. 2008) with its holonomy angle spread evenly so that it closes.

    Returns ``(arc length (k,), total length, points, U, W)``.
    """
    t = np.arange(samples) / samples
    P = _trefoil(t)
    T = normalize(np.roll(P, -1, axis=0) - np.roll(P, 1, axis=0))
    U = np.empty_like(T)
    U[0] = normalize(np.cross(T[0], [0.0, 0.0, 1.0])[None])[0]
    u_end = U[0]
    for i in range(samples):
        j = (i + 1) % samples
        v1 = P[j] - P[i]
        c1 = float(v1 @ v1)
        rL = U[i] - (2 / c1) * float(v1 @ U[i]) * v1
        tL = T[i] - (2 / c1) * float(v1 @ T[i]) * v1
        v2 = T[j] - tL
        c2 = float(v2 @ v2)
        u = rL - (2 / c2) * float(v2 @ rL) * v2 if c2 > 0 else rL
        if j == 0:
            u_end = u
        else:
            U[j] = u
    W = np.cross(T, U)
    phi = math.atan2(float(u_end @ W[0]), float(u_end @ U[0]))
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.r_[0.0, np.cumsum(seg)[:-1]]
    total = float(seg.sum())
    ang = -phi * s / total
    U2 = np.cos(ang)[:, None] * U + np.sin(ang)[:, None] * W
    return s, total, P, U2, np.cross(T, U2)


def trefoil_tube(
    along: int = 100, around: int = 16, *, radius: float = 0.35, length: float = 20.0
) -> CMesh:
    """A hex mesh on the closed pipe around a trefoil knot (torus topology), unscaled init.

    Diamond lattice on the tube: vertex (a, b), a + b even, sits at arc length
    ``a L / along`` and angle ``2 pi b / around`` around the spine (pipe radius
    ``radius`` in units of the knot's scale); of the quads (a,b), (a+1,b+1),
    (a,b+2), (a-1,b+1) every other edge of one family is deleted (the brick
    wall of §4.2.1, done on the closed tube), leaving ``along * around / 2``
    vertices of valence 3. Scaled so that the mean edge length is ``length``.
    """
    if along < 4 or around < 4 or along % 2 or around % 2:
        raise MeshError("`along` and `around` must be even numbers >= 4")
    if not (0 < radius < 0.6):
        raise MeshError(f"`radius` must be in (0, 0.6) knot units (no self-overlap), got {radius}")
    s, total, P, U, W = _closed_frame()
    a, b = np.meshgrid(np.arange(along), np.arange(around), indexing="ij")
    keep = (a + b) % 2 == 0
    A, B = a[keep], b[keep]
    idx = np.full((along, around), -1, dtype=np.int64)
    idx[A, B] = np.arange(len(A))
    sv = A * total / along
    th = B * 2 * np.pi / around
    ss = np.r_[s, total]

    def interp(X: FloatArray) -> FloatArray:
        XX = np.vstack([X, X[:1]])
        return np.stack([np.interp(sv, ss, XX[:, k]) for k in range(3)], axis=1)

    Uc, Wc = normalize(interp(U)), normalize(interp(W))
    nrm = np.cos(th)[:, None] * Uc + np.sin(th)[:, None] * Wc
    V = interp(P) + radius * nrm
    aa, bb = np.meshgrid(np.arange(along), np.arange(1, around, 2), indexing="ij")
    ok = (aa + bb) % 2 == 0
    aa, bb = aa[ok], bb[ok]
    ring = [(-1, 1), (-2, 0), (-1, -1), (0, 0), (1, 1), (0, 2)]
    H = np.stack([idx[(aa + da) % along, (bb + db) % around] for da, db in ring], axis=1)
    H = faces_along(V, H, nrm)
    lbar = mean_edge_length(CMesh(V, H))
    return CMesh(
        V * length / lbar,
        H,
        nrm,
        metadata={
            "construction": {
                "name": "trefoil-tube",
                "along": along,
                "around": around,
                "radius_knot_units": radius,
                "length": length,
            }
        },
    )


def trefoil_hex(
    along: int = 100,
    around: int = 16,
    *,
    radius: float = 0.35,
    length: float = 20.0,
    **options: Any,
) -> SolveResult:
    """Fig. 26: a hex C-mesh on the closed pipe around a trefoil knot.

    :func:`trefoil_tube` (800 vertices by default; the paper's has 804) is
    optimised for the C-mesh constraints only, with weights 1 (Table 2).
    """
    return make_cmesh(trefoil_tube(along, around, radius=radius, length=length), **options)


def wider_sense_report(mesh: CMesh, edge_class: ArrayLike) -> dict[str, Any]:
    """Lemma 4.1 measured independently of the solver's variables.

    For each class: mean length and max relative deviation; for every directed
    edge the radius ``R_vw = |w - v|^2 / (2 <w - v, n(v)>)`` (Eq. 1 with
    l = |v - w|), whose max relative spread must vanish for a C-mesh in the
    wider sense.
    """
    if mesh.normals is None:
        raise MeshError("the mesh needs normals")
    cls = np.asarray(edge_class, dtype=np.int64)
    E = mesh.edges
    V = mesh.vertices
    N = normalize(mesh.normals)
    d = V[E[:, 1]] - V[E[:, 0]]
    L = np.linalg.norm(d, axis=1)
    out: dict[str, Any] = {"classes": []}
    for c in np.unique(cls).tolist():
        Lc = L[cls == c]
        out["classes"].append(
            {
                "class": c,
                "mean": float(Lc.mean()),
                "max_dev_rel": float(np.abs(Lc / Lc.mean() - 1).max()),
            }
        )
    a = np.concatenate(
        [np.einsum("ij,ij->i", d, N[E[:, 0]]), -np.einsum("ij,ij->i", d, N[E[:, 1]])]
    )
    L2 = np.concatenate([L, L]) ** 2
    kappa = a / L2  # = 1 / 2R for every directed edge
    kbar = float(np.mean(kappa))
    out["radius"] = None if abs(kbar) < 1e-300 else 1.0 / (2 * abs(kbar))
    Lm = float(L.mean())
    # |cos gamma - l / 2R| over all directed edges, the dimensionless angle residual
    cosg = a / np.concatenate([L, L])
    out["angle_max_dev"] = float(np.max(np.abs(cosg - kbar * np.concatenate([L, L]))))
    out["kappa_spread_rel"] = float((kappa.max() - kappa.min()) * Lm)
    return out
