"""Reference surfaces for E_prox (§2.1): triangle meshes and exact closest points on triangles.

Following [Tang et al. 2014], proximity penalises the distance of a vertex from
the tangent plane at its closest point on the reference triangle mesh. The
closest point is searched on the triangles themselves (not only on their
vertices): a KD-tree over triangle centroids proposes candidates, the exact
point-triangle distance decides, and a ball query certifies the answer (any
triangle whose centroid is farther than ``d_best + r_max`` cannot be closer,
``r_max`` being the largest centroid-to-corner distance).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .errors import FormatError, SolverError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: candidates tried per query before the certificate check
CANDIDATES = 8


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """A reference surface: ``vertices (p, 3) float64``, ``triangles (t, 3) int64``."""

    vertices: FloatArray
    triangles: IntArray

    def __init__(self, vertices: ArrayLike, triangles: ArrayLike) -> None:
        V = np.asarray(vertices, dtype=np.float64)
        T = np.asarray(triangles)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
            raise SolverError(f"reference `vertices` must be a (p >= 3, 3) array, got {V.shape}")
        if not np.all(np.isfinite(V)):
            raise SolverError("reference `vertices` contain NaN or inf")
        if T.ndim != 2 or T.shape[1] != 3 or len(T) == 0:
            raise SolverError(
                f"the reference must be a triangle mesh: `triangles` must be a non-empty (t, 3) "
                f"integer array, got {T.shape}"
            )
        if not np.issubdtype(T.dtype, np.integer):
            raise SolverError("reference `triangles` must hold integer vertex indices")
        T = T.astype(np.int64)
        if T.min() < 0 or T.max() >= len(V):
            raise SolverError("reference `triangles` reference vertices out of range")
        P = V[T]
        area = np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
        if np.all(area == 0):
            raise SolverError("the reference triangle mesh has only degenerate triangles")
        object.__setattr__(self, "vertices", np.ascontiguousarray(V))
        object.__setattr__(self, "triangles", np.ascontiguousarray(T))

    def scaled(self, factor: float) -> TriangleMesh:
        return TriangleMesh(self.vertices * factor, self.triangles)

    @cached_property
    def _tree(self) -> tuple[cKDTree, FloatArray, float]:
        P = self.vertices[self.triangles]
        c = P.mean(axis=1)
        rmax = float(np.linalg.norm(P - c[:, None, :], axis=2).max())
        return cKDTree(c), c, rmax

    @cached_property
    def face_normals(self) -> FloatArray:
        P = self.vertices[self.triangles]
        n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    def closest_points(self, Q: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """Closest points on the triangles to each query ``Q (q, 3)``.

        Returns ``(points (q, 3), normals (q, 3), triangle (q,))``; the normal is
        that of the closest triangle (the tangent plane there).
        """
        tree, _, rmax = self._tree
        k = min(CANDIDATES, len(self.triangles))
        _, cand = tree.query(Q, k=k)
        cand = np.asarray(cand, dtype=np.int64).reshape(len(Q), k)
        P = self.vertices[self.triangles[cand]]  # (q, k, 3, 3)
        cp = closest_on_triangles(np.repeat(Q, k, axis=0), P.reshape(-1, 3, 3)).reshape(
            len(Q), k, 3
        )
        d2 = np.sum((cp - Q[:, None, :]) ** 2, axis=2)
        best = np.argmin(d2, axis=1)
        rows = np.arange(len(Q))
        pts = cp[rows, best]
        tri = cand[rows, best]
        dbest = np.sqrt(d2[rows, best])
        if k < len(self.triangles):
            # certify: every triangle that could be closer has its centroid within d + rmax
            kth, _ = tree.query(Q, k=[k])
            unsure = np.flatnonzero(np.asarray(kth).reshape(-1) <= dbest + rmax)
            for q in unsure.tolist():
                ids = np.asarray(tree.query_ball_point(Q[q], dbest[q] + rmax), dtype=np.int64)
                if len(ids) == 0:
                    continue
                c = closest_on_triangles(
                    np.repeat(Q[q : q + 1], len(ids), axis=0), self.vertices[self.triangles[ids]]
                )
                j = int(np.argmin(np.sum((c - Q[q]) ** 2, axis=1)))
                pts[q], tri[q] = c[j], ids[j]
        return pts, self.face_normals[tri], tri


def closest_on_triangles(Q: FloatArray, T: FloatArray) -> FloatArray:
    """Closest point to ``Q[i]`` on triangle ``T[i] (3, 3)``, vectorised (Ericson 2005, 5.1.5)."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, ac, ap = b - a, c - a, Q - a

    def dot(u: FloatArray, v: FloatArray) -> FloatArray:
        return np.einsum("ij,ij->i", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = Q - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = Q - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    out = np.empty_like(Q)
    done = np.zeros(len(Q), dtype=bool)

    def put(mask: NDArray[np.bool_], val: FloatArray) -> None:
        m = mask & ~done
        out[m] = val[m]
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), a)
        put((d3 >= 0) & (d4 <= d3), b)
        put((d6 >= 0) & (d5 <= d6), c)
        v = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + v[:, None] * ab)
        w = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + w[:, None] * ac)
        w2 = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + w2[:, None] * (c - b))
        den = va + vb + vc
        v3 = vb / den
        w3 = vc / den
        inner = a + v3[:, None] * ab + w3[:, None] * ac
    put(np.ones(len(Q), dtype=bool), inner)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():  # degenerate triangle: fall back to its nearest corner
        corners = T[bad]
        dd = np.sum((corners - Q[bad][:, None, :]) ** 2, axis=2)
        out[bad] = corners[np.arange(len(corners)), np.argmin(dd, axis=1)]
    return out


def read_reference(path: str | os.PathLike[str]) -> TriangleMesh:
    """Read a reference triangle mesh from an OBJ file (``v`` and triangular ``f`` lines).

    Raises
    ------
    FormatError
        The file is missing, unreadable, or not a triangle mesh (a face with
        more or fewer than 3 vertices, no faces at all).
    """
    p = Path(path)
    if not p.exists():
        raise FormatError(p, "no such file")
    if p.suffix.lower() != ".obj":
        raise FormatError(p, "a reference surface must be a triangle mesh in OBJ format (.obj)")
    verts: list[list[float]] = []
    tris: list[list[int]] = []
    with p.open(encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                try:
                    xyz = [float(t) for t in parts[1:4]]
                except ValueError:
                    raise FormatError(p, f"line {lineno}: bad vertex {line.strip()!r}") from None
                if len(xyz) != 3 or not all(np.isfinite(xyz)):
                    raise FormatError(p, f"line {lineno}: a vertex needs 3 finite coordinates")
                verts.append(xyz)
            elif parts[0] == "f":
                idx = parts[1:]
                if len(idx) != 3:
                    raise FormatError(
                        p,
                        f"line {lineno}: the reference must be a triangle mesh, but this face has "
                        f"{len(idx)} vertices",
                    )
                try:
                    ids = [int(t.split("/")[0]) for t in idx]
                except ValueError:
                    raise FormatError(p, f"line {lineno}: bad face {line.strip()!r}") from None
                ids = [i - 1 if i > 0 else len(verts) + i for i in ids]
                tris.append(ids)
    if not tris:
        raise FormatError(p, "the reference has no triangles (a triangle mesh is needed)")
    try:
        return TriangleMesh(np.array(verts, dtype=np.float64), np.array(tris, dtype=np.int64))
    except SolverError as exc:
        raise FormatError(p, str(exc)) from None


def triangulate(vertices: ArrayLike, faces: ArrayLike) -> TriangleMesh:
    """A triangle mesh from polygon faces by fans (e.g. a quad design surface as a reference)."""
    F = np.asarray(faces, dtype=np.int64)
    k = F.shape[1]
    tris = np.concatenate([F[:, [0, i, i + 1]] for i in range(1, k - 1)], axis=0)
    return TriangleMesh(vertices, tris)
