"""The strip arrangement of a C-mesh in 3D (Def. 2.1): one quad per edge, as built.

For every edge e = (v, w) the strip quad has the corners ``v - delta n(v)``,
``v + delta n(v)``, ``w + delta n(w)``, ``w - delta n(w)`` (delta = half the strip
width; by default the width of ``fabkit export strips``, half the mean edge length).
The model keeps, per quad, its edge, its strip (:attr:`solver.CMesh.strips`; hex meshes:
the zigzag strips of §4.2.3, a glued edge counted with its first strip) and its family,
and writes itself triangulated (two triangles per quad) as PLY or OBJ so that any
viewer shows it. :func:`plot_strips` draws models side by side, coloured by family,
with the hinges (the segments ``v +- delta n(v)``) in black.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.geometry import edge_lengths, normalize
from solver.io import atomic_write

from .errors import FabricationError
from .preview import frame_3d

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: default strip width as a fraction of the mean edge length (as ``fabkit export strips``)
DEFAULT_WIDTH_FRACTION = 0.5
#: display colours of the edge families (RGB 0-255): blue, orange, green
FAMILY_RGB = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44]], dtype=np.uint8)


@dataclass(frozen=True, eq=False)
class StripModel:
    """The strip arrangement of one mesh (Def. 2.1).

    Attributes
    ----------
    vertices : (4e, 3) float64
        Quad q has corners ``4q .. 4q+3``: v - delta n(v), v + delta n(v), w + delta n(w),
        w - delta n(w) for edge q = (v, w) of the mesh.
    triangles : (2e, 3) int64
        ``(4q, 4q+1, 4q+2)`` and ``(4q, 4q+2, 4q+3)``.
    strip, family : (e,) int64
        Strip id and family of every quad (edge).
    hinges : (n, 2, 3) float64
        Hinge segment ``v - delta n(v), v + delta n(v)`` of every node.
    width : float
        Strip width 2 delta (mesh units).
    units : str
    """

    vertices: FloatArray
    triangles: IntArray
    strip: IntArray
    family: IntArray
    hinges: FloatArray
    width: float
    units: str

    @property
    def n_quads(self) -> int:
        return int(len(self.strip))

    @property
    def quads(self) -> FloatArray:
        """The quads' corners ``(e, 4, 3)``."""
        return self.vertices.reshape(-1, 4, 3)

    def vertex_colours(self) -> NDArray[np.uint8]:
        """RGB of every vertex by its quad's family, ``(4e, 3)`` uint8."""
        return np.repeat(FAMILY_RGB[self.family % 3], 4, axis=0)

    def write_ply(self, path: str | os.PathLike[str]) -> Path:
        """Triangulated ASCII PLY: vertex colours, faces with ``strip`` and ``family``."""
        with atomic_write(path) as fh:
            self._ply(fh)
        return Path(path)

    def _ply(self, fh: IO[str]) -> None:
        nv, nt = len(self.vertices), len(self.triangles)
        fh.write(
            "ply\nformat ascii 1.0\n"
            f"comment fabkit strip model (Def. 2.1), units {self.units}, width {self.width:.9g}\n"
            f"element vertex {nv}\nproperty double x\nproperty double y\nproperty double z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            f"element face {nt}\nproperty list uchar int vertex_indices\n"
            "property int strip\nproperty int family\nend_header\n"
        )
        col = self.vertex_colours()
        rows = [
            f"{x!r} {y!r} {z!r} {r} {g} {b}\n"
            for (x, y, z), (r, g, b) in zip(self.vertices.tolist(), col.tolist(), strict=True)
        ]
        fh.write("".join(rows))
        tri_strip = np.repeat(self.strip, 2)
        tri_fam = np.repeat(self.family, 2)
        fh.write(
            "".join(
                f"3 {a} {b} {c} {s} {f}\n"
                for (a, b, c), s, f in zip(
                    self.triangles.tolist(), tri_strip.tolist(), tri_fam.tolist(), strict=True
                )
            )
        )

    def write_obj(self, path: str | os.PathLike[str]) -> Path:
        """Triangulated OBJ, one group ``strip_<id>_family_<f>`` per strip, vertex colours."""
        with atomic_write(path) as fh:
            fh.write(f"# fabkit strip model (Def. 2.1), units {self.units}\n")
            col = self.vertex_colours() / 255.0
            fh.write(
                "".join(
                    f"v {x!r} {y!r} {z!r} {r:.4f} {g:.4f} {b:.4f}\n"
                    for (x, y, z), (r, g, b) in zip(
                        self.vertices.tolist(), col.tolist(), strict=True
                    )
                )
            )
            order = np.lexsort((np.arange(self.n_quads), self.strip))
            current = -1
            for q in order.tolist():
                s = int(self.strip[q])
                if s != current:
                    fh.write(f"g strip_{s}_family_{int(self.family[q])}\n")
                    current = s
                for a, b, c in (self.triangles[2 * q] + 1, self.triangles[2 * q + 1] + 1):
                    fh.write(f"f {a} {b} {c}\n")
        return Path(path)


def edge_strips(mesh: CMesh) -> tuple[IntArray, IntArray]:
    """Strip id and family of every edge (hex: zigzag strips, glued direction 0)."""
    ne = len(mesh.edges)
    strip = np.full(ne, -1, dtype=np.int64)
    family = np.asarray(mesh.edge_family, dtype=np.int64).copy()
    strips = mesh.strips if mesh.kind == "quad" else mesh.zigzag_strips(0)
    for s in reversed(strips):  # the first strip wins where two share a glued edge
        strip[s.edges] = s.id
        if mesh.kind == "quad":
            family[s.edges] = s.family
    if np.any(strip < 0):
        raise FabricationError("some edges belong to no strip")
    return strip, family


def strip_model(mesh: CMesh, width: float | None = None) -> StripModel:
    """The strip arrangement of ``mesh`` (Def. 2.1) as a triangulated mesh.

    Parameters
    ----------
    mesh : CMesh with normals n(v) (the hinge directions).
    width : float, optional
        Strip width 2 delta in mesh units; default half the mean edge length.

    Raises
    ------
    FabricationError
        No normals, or a width that is not positive.
    """
    if mesh.normals is None:
        raise FabricationError("the strip model needs vertex normals n(v) (the hinges)")
    V = mesh.vertices
    E = mesh.edges
    lbar = float(edge_lengths(V, E).mean())
    w = DEFAULT_WIDTH_FRACTION * lbar if width is None else float(width)
    if not (np.isfinite(w) and w > 0):
        raise FabricationError(f"strip width must be positive, got {width}")
    d = 0.5 * w
    N = normalize(np.asarray(mesh.normals))
    v, u = E[:, 0], E[:, 1]
    Q = np.stack([V[v] - d * N[v], V[v] + d * N[v], V[u] + d * N[u], V[u] - d * N[u]], axis=1)
    base = 4 * np.arange(len(E), dtype=np.int64)[:, None]
    tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    strip, family = edge_strips(mesh)
    hinges = np.stack([V - d * N, V + d * N], axis=1)
    return StripModel(Q.reshape(-1, 3), tri, strip, family, hinges, w, mesh.units)


def draw_model(ax: Any, model: StripModel, *, hinges: bool = True) -> Any:
    """Add ``model`` to a matplotlib 3D axis; returns the quad collection (for animation)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    face = FAMILY_RGB[model.family % 3] / 255.0
    poly = Poly3DCollection(
        model.quads, facecolors=face, edgecolors=(0.2, 0.2, 0.2), linewidths=0.15, alpha=0.95
    )
    ax.add_collection3d(poly)
    if hinges:
        ax.add_collection3d(Line3DCollection(model.hinges, colors="k", linewidths=1.0))
    return poly


def plot_strips(
    models: Sequence[tuple[StripModel, str]],
    path: str | os.PathLike[str],
    *,
    dpi: int = 110,
) -> Path:
    """Draw strip models side by side (matplotlib Agg) to a PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(models)
    fig = plt.figure(figsize=(5.5 * k, 5.0))
    for i, (model, title) in enumerate(models):
        ax = fig.add_subplot(1, k, i + 1, projection="3d")
        draw_model(ax, model)
        frame_3d(ax, model.vertices)
        ax.set_title(title)
    return save_strip_figure(fig, models[0][0], path, dpi)


def save_strip_figure(fig: Any, model: StripModel, path: str | os.PathLike[str], dpi: int) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically) with the strip pictures' legend line
    (families, hinges, the strip width of ``model``), close it and return the path."""
    import matplotlib.pyplot as plt

    fig.text(
        0.5,
        0.02,
        "family 0 blue, family 1 orange, hinges black; "
        f"strip width {model.width:.3g} {model.units}",
        ha="center",
    )
    out = Path(path)
    with atomic_write(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out
