"""The as-built central mesh: recovered nodes and hinge directions on the design's topology."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh, MeshError


def found_submesh(
    design: CMesh,
    positions: NDArray[np.float64],
    directions: NDArray[np.float64],
    found: NDArray[np.bool_],
    metadata: dict[str, Any] | None = None,
) -> CMesh:
    """The faces of ``design`` whose nodes were all found, with the recovered geometry.

    Missing nodes are dropped with every face that uses them (never
    invented); ``metadata["vertex_map"]`` gives the design index of each vertex.
    """
    keep_f = found[design.faces].all(axis=1)
    if not keep_f.any():
        raise MeshError("no face of the design has all its nodes found")
    F = design.faces[keep_f]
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
