"""The as-built central mesh: recovered nodes and hinge directions on the design's topology."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh, MeshError

IntArray = NDArray[np.int64]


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
