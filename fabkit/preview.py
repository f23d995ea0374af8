"""Headless pictures of meshes (matplotlib, Agg backend), written atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.io import atomic_write


def frame_3d(ax: Any, V: NDArray[np.float64]) -> None:
    """Equal-aspect cube around the points ``V``, no axes, the common view of our pictures."""
    lo3, hi3 = V.min(axis=0), V.max(axis=0)
    c, r = (lo3 + hi3) / 2, float((hi3 - lo3).max()) / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    ax.view_init(elev=35, azim=-60)


def plot_mesh(
    mesh: CMesh,
    face_values: NDArray[np.float64],
    path: str | os.PathLike[str],
    *,
    title: str = "",
    label: str = "",
    cmap: str = "viridis",
    dpi: int = 120,
) -> Path:
    """Render ``mesh`` in 3D with faces coloured by ``face_values`` ``(m,)`` to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    V = mesh.vertices
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    vals = np.asarray(face_values, dtype=np.float64)
    lo, hi = float(np.min(vals)), float(np.max(vals))
    norm = matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1.0)
    colours = matplotlib.colormaps[cmap](norm(vals))
    poly = Poly3DCollection(
        V[mesh.faces], facecolors=colours, edgecolors="k", linewidths=0.3, alpha=0.95
    )
    ax.add_collection3d(poly)
    frame_3d(ax, V)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, label=label)
    if title:
        ax.set_title(title)
    out = Path(path)
    with atomic_write(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out
