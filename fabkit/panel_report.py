"""What the panel export reports: ``panels.json`` and the kink picture ``panels.png`` (§6.1).

:class:`PanelSummary` holds the figures of ``panels.json``'s ``summary`` typed
(counts, mould radius, kinks, residuals, supports); ``to_dict()`` is the JSON at
the edge. :func:`panels_document` is the whole document, :func:`plot_kinks` the
picture of Fig. 18b, c (matplotlib, imported when called).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from solver.io import atomic_write

from .panel_math import FloatArray
from .panel_model import PanelGeometry, panel_names
from .panel_stages import Side
from .preview import frame_3d

if TYPE_CHECKING:  # pragma: no cover
    from .plates import PlateSet

Kinks = tuple[float | None, ...]

__all__ = [
    "PanelSummary",
    "SupportSummary",
    "panel_names",
    "panel_summary",
    "panels_document",
    "plot_kinks",
]


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _row_max(K: FloatArray) -> FloatArray:
    """The largest finite value of each row; NaN for a row without one."""
    fin = np.isfinite(K)
    out = np.where(fin, K, -np.inf).max(axis=1)
    return np.where(fin.any(axis=1), out, np.nan)


@dataclass(frozen=True)
class SupportSummary:
    """The support plates of an export: how many, how deep and how thick (mm)."""

    count: int
    depth: float
    width: float

    def to_dict(self) -> dict[str, Any]:
        """``summary.supports`` of ``panels.json``."""
        return {"count": self.count, "depth": self.depth, "width": self.width}


@dataclass(frozen=True)
class PanelSummary:
    """The figures of ``panels.json``'s ``summary`` (lengths in mm, angles in degrees).

    Means and maxima of kinks are over the interior edges of D; the per-panel
    tuples hold None where a panel edge is on the boundary of D. ``supports`` is
    None when the export has no support plates.
    """

    count: int
    total_area: float
    mould_radius: float | None
    max_kink_deg: float
    mean_kink_deg: float
    flat_max_kink_deg: float
    flat_mean_kink_deg: float
    flat_kinks_deg: tuple[Kinks, ...]
    panel_max_kink_deg: Kinks
    flat_panel_max_kink_deg: Kinks
    diagonal: Literal["even", "odd"]
    side: Side
    gap: float
    inner_radius: float | None
    outer_radius: float | None
    torsion_residual: float
    sphere_residual: float
    plane_residual: float
    interior_edges: int
    supports: SupportSummary | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``summary`` object of ``panels.json`` (keys in the documented order)."""
        return {
            "count": self.count,
            "total_area": self.total_area,
            "mould_radius": self.mould_radius,
            "max_kink_deg": self.max_kink_deg,
            "mean_kink_deg": self.mean_kink_deg,
            "flat_max_kink_deg": self.flat_max_kink_deg,
            "flat_mean_kink_deg": self.flat_mean_kink_deg,
            "flat_kinks_deg": [list(row) for row in self.flat_kinks_deg],
            "panel_max_kink_deg": list(self.panel_max_kink_deg),
            "flat_panel_max_kink_deg": list(self.flat_panel_max_kink_deg),
            "diagonal": self.diagonal,
            "side": self.side,
            "gap": self.gap,
            "inner_radius": self.inner_radius,
            "outer_radius": self.outer_radius,
            "torsion_residual": self.torsion_residual,
            "sphere_residual": self.sphere_residual,
            "plane_residual": self.plane_residual,
            "interior_edges": self.interior_edges,
            "supports": None if self.supports is None else self.supports.to_dict(),
        }


def panel_summary(geo: PanelGeometry, supports: SupportSummary | None = None) -> PanelSummary:
    """The summary figures of ``geo`` (and of the support plates exported with it)."""
    ek = geo.edge_kink_deg[np.isfinite(geo.edge_kink_deg)]
    fk = geo.edge_flat_kink_deg[np.isfinite(geo.edge_flat_kink_deg)]
    lo, hi = geo.radii
    R = geo.radius
    return PanelSummary(
        count=geo.n_panels,
        total_area=float(geo.area.sum()),
        mould_radius=R,
        max_kink_deg=float(ek.max(initial=0.0)),
        mean_kink_deg=float(ek.mean()) if len(ek) else 0.0,
        flat_max_kink_deg=float(fk.max(initial=0.0)),
        flat_mean_kink_deg=float(fk.mean()) if len(fk) else 0.0,
        flat_kinks_deg=tuple(tuple(_num(k) for k in row) for row in geo.flat_kinks_deg),
        panel_max_kink_deg=tuple(_num(x) for x in _row_max(geo.kinks_deg)),
        flat_panel_max_kink_deg=tuple(_num(x) for x in _row_max(geo.flat_kinks_deg)),
        diagonal="even" if geo.parity == 0 else "odd",
        side=geo.side,
        gap=geo.gap,
        inner_radius=None if R is None else lo,
        outer_radius=None if R is None else hi,
        torsion_residual=geo.torsion_residual,
        sphere_residual=geo.sphere_residual,
        plane_residual=geo.plane_residual,
        interior_edges=int(len(ek)),
        supports=supports,
    )


def panels_document(
    geo: PanelGeometry, files: list[str] | None = None, summary: PanelSummary | None = None
) -> dict[str, Any]:
    """The ``panels.json`` document (docs/panels.md); ``summary`` adds comparisons.

    Without ``summary`` (the geometry alone, nothing exported) the summary is
    :func:`panel_summary` of ``geo`` without a ``supports`` entry.
    """
    names = panel_names(geo.n_panels)
    files = files or [f"{n}.step" for n in names]
    cv = geo.center_vertex
    R = geo.radius
    panels = []
    for f in range(geo.n_panels):
        panels.append(
            {
                "id": names[f],
                "center_vertex": int(cv[f]),
                "sphere_center": None if R is None else geo.centers[f].tolist(),
                "radius": R,
                "corners": geo.corners[f].tolist(),
                "area": float(geo.area[f]),
                "kinks_deg": [_num(k) for k in geo.kinks_deg[f]],
                "file": files[f],
            }
        )
    if summary is None:
        s = panel_summary(geo).to_dict()
        del s["supports"]
    else:
        s = summary.to_dict()
    return {
        "units": geo.mesh.units,
        "radius": R,
        "thickness": geo.thickness,
        "panels": panels,
        "summary": s,
    }


def plot_kinks(
    geo: PanelGeometry, path: str | Path, *, dpi: int = 120, plates: PlateSet | None = None
) -> Path:
    """PNG: panels coloured by their largest kink, spherical (left) vs flat (right), Fig. 18b,c.

    With ``plates`` a third view shows the panels from behind with their support
    plates (grey, in their planes sigma_e).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    sph = _row_max(geo.kinks_deg)
    flat = _row_max(geo.flat_kinks_deg)
    both = np.concatenate([sph, flat])
    both = both[np.isfinite(both)]
    hi = float(both.max()) if len(both) else 1.0
    lo = float(both.min()) if len(both) else 0.0
    norm = matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1.0)
    cmap = matplotlib.colormaps["viridis"]
    D = geo.diagonal
    Vd = D.vertices
    k_views = 2 if plates is None else 3
    fig = plt.figure(figsize=(6 * k_views, 5.5))
    titles = (
        f"spherical panels, R = {geo.radius:.1f} {geo.mesh.units}"
        if geo.radius is not None
        else "planar panels (K-net, R = inf)",
        "flat panels on the faces of D (Fig. 18c)",
    )
    polys = (geo.corners, Vd[D.faces])
    for k, (vals, title, P) in enumerate(zip((sph, flat), titles, polys, strict=True)):
        ax = fig.add_subplot(1, k_views, k + 1, projection="3d")
        col = cmap(norm(np.nan_to_num(vals)))
        col[~np.isfinite(vals)] = (0.8, 0.8, 0.8, 1.0)
        ax.add_collection3d(
            Poly3DCollection(P, facecolors=col, edgecolors="k", linewidths=0.3, alpha=0.95)
        )
        frame_3d(ax, Vd)
        fin = vals[np.isfinite(vals)]
        ax.set_title(f"{title}\nmax kink {fin.max(initial=0):.2f} deg", fontsize=9)
    if plates is not None:
        _plot_supports(fig.add_subplot(1, 3, 3, projection="3d"), geo, plates)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="largest kink angle of the panel (deg)")
    out = Path(path)
    with atomic_write(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out


def _plot_supports(ax: Any, geo: PanelGeometry, plates: PlateSet) -> None:
    """Panels (light) and their support plates (grey) seen from behind the panels."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .contour import polygon

    ax.add_collection3d(
        Poly3DCollection(geo.corners, facecolors=(0.85, 0.88, 0.95, 0.5), edgecolors="k",
                         linewidths=0.2)
    )  # fmt: skip
    polys = [p.frame.to_3d(polygon(p.outer, tol=0.2)) for p in plates.plates]
    ax.add_collection3d(
        Poly3DCollection(polys, facecolors=(0.45, 0.45, 0.48, 1.0), edgecolors=(0.2, 0.2, 0.2),
                         linewidths=0.2)
    )  # fmt: skip
    frame_3d(ax, geo.diagonal.vertices)
    # look from behind the panels (from the side of the sphere centres)
    a = -geo.axis.mean(axis=0)
    ax.view_init(elev=float(np.degrees(np.arcsin(np.clip(a[2], -1, 1)))),
                 azim=float(np.degrees(np.arctan2(a[1], a[0]))))  # fmt: skip
    ax.set_title(
        f"support plates from behind: {len(plates)} plates, {plates.depth:g} x "
        f"{plates.thickness:g} mm, slots {plates.thickness + plates.clearance:g} mm",
        fontsize=9,
    )
