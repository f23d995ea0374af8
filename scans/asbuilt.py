"""The as-built central mesh: recovered nodes and hinge directions on the design's topology."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh, MeshError
from solver.geometry import sphericity

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def _fans(F: IntArray, v: int, faces: IntArray) -> list[list[int]]:
    """Groups of ``faces`` (indices into F) around vertex v that share an edge at v."""
    parent = {int(f): int(f) for f in faces}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    spokes: dict[int, int] = {}
    for f in faces:
        row = F[f].tolist()
        k = row.index(v)
        for w in (row[k - 1], row[(k + 1) % len(row)]):
            if w in spokes:
                parent[find(int(f))] = find(spokes[w])
            else:
                spokes[w] = int(f)
    groups: dict[int, list[int]] = {}
    for f in faces:
        groups.setdefault(find(int(f)), []).append(int(f))
    return list(groups.values())


def manifold_faces(F: IntArray) -> NDArray[np.bool_]:
    """Mask of faces to keep so that every vertex's faces form one fan.

    Dropping the faces of missing nodes can leave a vertex with two fans (a
    bow tie), which is not a mesh ``solver.check`` can measure; the smaller
    fans are dropped (their faces are not measured).
    """
    keep = np.ones(len(F), dtype=bool)
    changed = True
    while changed:
        changed = False
        idx = np.flatnonzero(keep)
        order = np.argsort(F[idx].reshape(-1), kind="stable")
        flat = F[idx].reshape(-1)[order]
        face_of = np.repeat(idx, F.shape[1])[order]
        cuts = np.flatnonzero(np.diff(flat)) + 1
        for vs, fs in zip(np.split(flat, cuts), np.split(face_of, cuts), strict=True):
            if len(fs) < 2:
                continue
            fans = _fans(F, int(vs[0]), fs)
            if len(fans) > 1:
                fans.sort(key=len, reverse=True)
                for g in fans[1:]:
                    keep[g] = False
                changed = True
    return keep


def found_submesh(
    design: CMesh,
    positions: NDArray[np.float64],
    directions: NDArray[np.float64],
    found: NDArray[np.bool_],
    metadata: dict[str, Any] | None = None,
) -> CMesh:
    """The faces of ``design`` whose nodes were all found, with the recovered geometry.

    Missing nodes are dropped with every face that uses them (never
    invented); so are faces that would leave a vertex with two separate fans.
    ``metadata["vertex_map"]`` gives the design index of each vertex.
    """
    keep_f = found[design.faces].all(axis=1)
    if not keep_f.any():
        raise MeshError("no face of the design has all its nodes found")
    F = design.faces[keep_f]
    F = F[manifold_faces(F)]
    used = np.unique(F)
    remap = np.full(design.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    meta = dict(metadata or {})
    meta["vertex_map"] = used.tolist()
    return CMesh(
        positions[used],
        remap[F],
        directions[used],
        units=design.units,
        kind=design.kind,
        metadata=meta,
    )


def measurable_stars(design: CMesh, found: NDArray[np.bool_]) -> IntArray:
    """Interior vertices of ``design`` whose node and star neighbours were all found.

    The sphericity of a star (§6.2) needs only v and its neighbours, so it is
    measurable even when a face around v is dropped for a missing node farther
    along that face (on the hex brick wall, a boundary node whose two walls are
    collinear removes its hexagon and, with it, the closed stars of its interior
    vertices, although their own nodes are all seen).
    """
    iv = design.interior_vertices
    nb = design.stars[iv]
    ok = found[iv] & np.where(nb >= 0, found[np.maximum(nb, 0)], True).all(axis=1)
    return np.asarray(iv[ok], dtype=np.int64)


def star_sphericity(
    design: CMesh,
    positions: FloatArray,
    directions: FloatArray,
    found: NDArray[np.bool_],
    lbar: float,
) -> tuple[IntArray, FloatArray, dict[str, float]]:
    """Sphericity of every measurable star, with the definition of ``solver.check``.

    Parameters
    ----------
    design : the design (its star topology).
    positions, directions : (n, 3) float64 recovered nodes and hinge directions
        (rows of missing nodes are not read).
    found : (n,) bool
    lbar : mean edge length the diameters are divided by (the as-built mesh's).

    Returns
    -------
    verts : (k,) int64 design vertices measured.
    sph : (k,) float64 star diameters / ``lbar``.
    summary : ``mean_rel``, ``std_rel``, ``max_rel``, ``max_dev_rel`` as in
        ``solver.check(...).summary["sphericity"]``, plus ``stars`` (= k).
    """
    verts = measurable_stars(design, found)
    if len(verts) == 0:
        raise MeshError("no star of the design has its node and all its neighbours found")
    V = np.where(found[:, None], positions, 0.0)
    diam, _ = sphericity(V, design.stars, verts, orient=directions[verts])
    sph = diam / lbar
    mean = float(np.mean(sph))
    summary = {
        "mean_rel": mean,
        "std_rel": float(np.std(sph)),
        "max_rel": float(np.max(sph)),
        "max_dev_rel": float(np.max(np.abs(sph - mean))),
        "stars": int(len(verts)),
    }
    return verts, sph, summary
