"""CAD solids of spherical panels and their support plates (§6.1).

The geometry comes from :func:`fabkit.panels.panel_geometry` (a
:class:`~fabkit.panel_model.PanelGeometry`); this module turns it into OCCT solids
with CadQuery (imported lazily, so ``import fabkit`` stays light). The files are
written by :func:`fabkit.panel_cad.export_panels`.

Construction of panel f (booleans against infinite half-spaces fail intermittently in
OCCT, so every tool is a finite solid):

* a finite tool solid, the hexahedron bounded by the four side planes of the
  panel (``sigma_e`` moved by gap / 2) and by two planes orthogonal to the panel
  axis, one below the inner sphere and one above the outer sphere; its side
  edges are the node axes N_i. No infinite half-space is used, and the tool is
  far smaller than the sphere, so it cannot reach the sphere's far side;
* the ball of the outer radius intersected with it, then the ball of the inner
  radius cut away: one boolean chain per panel. Both spheres have their poles
  orthogonal to the panel axis and their seam on the far side (x axis = -axis);
* in the planar limit (K-nets) the hexahedron between the two panel planes *is*
  the panel.

Every solid is checked: valid, exactly one solid; otherwise :class:`PanelError`
names the panel.

Support plate of edge e: the flat, slotted plate of :func:`fabkit.plates.flat_plates`
(its outline, fixing holes and slots in the plane sigma_e) extruded ``±w/2`` about
``sigma_e`` (:func:`plate_solid`), so the 3D plates are exactly the cut parts.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import PanelError
from .panel_math import FloatArray, line_sphere
from .panel_model import PanelGeometry, panel_names
from .plates import FlatPlate, flat_plates

if TYPE_CHECKING:  # pragma: no cover
    import cadquery as cq

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ OCC helpers
def _pnt(x: FloatArray) -> Any:
    from OCP.gp import gp_Pnt

    return gp_Pnt(float(x[0]), float(x[1]), float(x[2]))


def _dir(x: FloatArray) -> Any:
    from OCP.gp import gp_Dir

    return gp_Dir(float(x[0]), float(x[1]), float(x[2]))


def _ball(center: FloatArray, radius: float, axis: FloatArray) -> cq.Solid:
    """A full ball whose poles are orthogonal to ``axis`` and whose seam is at ``-axis``."""
    import cadquery as cq
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeSphere
    from OCP.gp import gp_Ax2

    a = np.asarray(axis, dtype=np.float64)
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    pole = np.cross(a, helper)
    pole /= np.linalg.norm(pole)
    ax2 = gp_Ax2(_pnt(center), _dir(pole), _dir(-a))
    return cq.Solid(BRepPrimAPI_MakeSphere(ax2, float(radius)).Solid())


def _convex_solid(faces_pts: list[FloatArray], name: str) -> cq.Solid:
    """A solid from planar polygons ``(k, 3)`` given as the boundary of a convex body."""
    import cadquery as cq
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Sewing
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.ShapeFix import ShapeFix_Solid
    from OCP.TopAbs import TopAbs_SHELL
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    sew = BRepBuilderAPI_Sewing(1e-7)
    for pts in faces_pts:
        wire = cq.Wire.makePolygon([cq.Vector(*map(float, p)) for p in pts], close=True)
        sew.Add(cq.Face.makeFromWires(wire).wrapped)
    sew.Perform()
    exp = TopExp_Explorer(sew.SewedShape(), TopAbs_SHELL)
    if not exp.More():
        raise PanelError(f"panel {name}: could not sew its tool solid")
    shell = TopoDS.Shell_s(exp.Current())
    fix = ShapeFix_Solid()
    solid = fix.SolidFromShell(shell)  # oriented outward
    if not BRepCheck_Analyzer(solid).IsValid():
        raise PanelError(f"panel {name}: its tool solid is not valid")
    return cq.Solid(solid)


def _one_solid(shape: cq.Shape, what: str) -> cq.Solid:
    """The single solid in ``shape``, checked for validity."""
    import cadquery as cq

    solids = shape.Solids()
    if len(solids) != 1:
        raise PanelError(f"{what}: the boolean operations gave {len(solids)} solids, not 1")
    s = solids[0]
    if not s.isValid():
        raise PanelError(f"{what}: the solid is not valid")
    return cq.Solid(s.wrapped)


# ----------------------------------------------------------------------- solids
def _polyhedron(
    normals: FloatArray, offsets: FloatArray, inside: FloatArray, name: str, size: float
) -> tuple[cq.Solid, int]:
    """The bounded convex tool ``{x : <n_i, x> <= d_i}`` as a solid; also its face count.

    With a handful of planes the vertices are found exactly: every triple of planes
    is solved and the points inside all half-spaces are kept. Whatever the
    combinatorics (adjacent side planes may cross above or below the panel, a
    plane may be redundant), the result is the exact convex region, and its faces
    lie on the planes to round-off. A box of half-size ``size`` around ``inside``
    keeps the region bounded; if the box bounds it, the panel's planes do not
    close around it (a degenerate face of D) and PanelError is raised.
    """
    from itertools import combinations

    n_given = len(normals)
    A = np.asarray(normals, dtype=np.float64)
    A = A / np.linalg.norm(A, axis=1, keepdims=True)
    o = np.asarray(inside, dtype=np.float64)
    bo = np.asarray(offsets, dtype=np.float64) / np.linalg.norm(normals, axis=1) - A @ o
    A = np.vstack([A, np.eye(3), -np.eye(3)])
    bo = np.r_[bo, np.full(6, float(size))]
    scale = float(np.max(np.abs(bo))) or 1.0
    tol = 1e-9 * scale
    triples = np.array(list(combinations(range(len(A)), 3)))
    M = A[triples]  # (T, 3, 3)
    det = np.linalg.det(M)
    ok = np.abs(det) > 1e-12
    X = np.linalg.solve(M[ok], bo[triples[ok]][..., None])[..., 0]
    X = X[np.all(X @ A.T <= bo + tol, axis=1)]
    # merge the copies of a vertex where more than three planes meet
    keep: list[FloatArray] = []
    for x in X:
        if all(np.linalg.norm(x - y) > 1e-7 * scale for y in keep):
            keep.append(x)
    if len(keep) < 4:
        raise PanelError(f"panel {name}: its side planes leave no room for the panel")
    V = np.array(keep)
    polys = []
    for i in range(len(A)):
        on = np.flatnonzero(np.abs(V @ A[i] - bo[i]) < 1e-7 * scale)
        if len(on) < 3:
            continue
        if i >= n_given:
            raise PanelError(
                f"panel {name} is degenerate: its side planes do not close around it (a sliver "
                "face of D whose planes cross within the panel); use a smaller --thickness or "
                "the other --diagonal"
            )
        P = V[on]
        cen = P.mean(axis=0)
        e1 = P[0] - cen
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(A[i], e1)
        ang = np.arctan2((P - cen) @ e2, (P - cen) @ e1)
        polys.append(P[np.argsort(ang)] + o)
    return _convex_solid(polys, name), len(polys)


def _inner_boundary(geo: PanelGeometry, f: int, rho: float, n: int = 9) -> FloatArray:
    """Points ``(4 n, 3)`` on the boundary arcs of panel f on the sphere of radius rho."""
    P, W = geo.line_point[f], geo.line_dir[f]
    c = geo.centers[f]
    u, d = geo.panel_planes(f)
    X = line_sphere(P, W, np.broadcast_to(c, P.shape), rho)
    pts = []
    for k in range(4):
        m = c + (d[k] - u[k] @ c) * u[k]  # centre of the circle of arc k
        r0, r1 = X[k] - m, X[(k + 1) % 4] - m
        # rotate r0 towards r1 about the plane normal
        axis = np.cross(r0, r1)
        ang = math.atan2(float(np.linalg.norm(axis)), float(r0 @ r1))
        if np.linalg.norm(axis) < 1e-15:
            pts.append(X[k][None])
            continue
        axis /= np.linalg.norm(axis)
        sv = np.linspace(0.0, ang, n)[:, None]
        # Rodrigues rotation of r0 about `axis` (r0 is orthogonal to it)
        pts.append(m + r0 * np.cos(sv) + np.cross(axis, r0) * np.sin(sv))
    return np.concatenate(pts)


def panel_solid(geo: PanelGeometry, f: int, notes: list[str] | None = None) -> cq.Solid:
    """The solid of panel f: a spherical shell piece bounded by the panel's side planes.

    If a side plane does not bound the panel (a sliver face of D), a note is
    appended to ``notes``.
    """
    a = geo.axis[f]
    u, d = geo.panel_planes(f)
    inner, outer = geo.radii
    t = geo.thickness
    name = panel_names(geo.n_panels)[f]
    if geo.radius is None:
        x0 = geo.mesh.vertices[geo.center_vertex[f]]
        lo, hi, origin = inner, outer, x0
    else:
        origin = geo.centers[f]
        # bottom: just below the lowest point of the inner face (on its boundary arcs);
        # top: above the outer sphere, whose highest point along a is at radius `outer`
        lo = float(np.min((_inner_boundary(geo, f, inner) - origin) @ a)) - 0.1 * t
        hi = outer + 0.1 * t
    normals = np.vstack([u, -a, a])
    offsets = np.r_[d, -(a @ origin) - lo, a @ origin + hi]
    inside = origin + a * (0.5 * (inner + outer) if geo.radius is not None else 0.5 * (lo + hi))
    diam = float(np.max(np.linalg.norm(geo.corners[f] - geo.corners[f].mean(axis=0), axis=1)))
    tool, n_faces = _polyhedron(normals, offsets, inside, name, 4 * (diam + t))
    if n_faces < 6:
        if notes is not None:
            notes.append(name)
        log.debug(
            "panel %s: %d of its side planes do not bound it (a degenerate face of D)",
            name, 6 - n_faces,
        )  # fmt: skip
    if geo.radius is None:
        return _one_solid(tool, f"panel {name}")
    c = geo.centers[f]
    piece = tool.intersect(_ball(c, outer, a)).cut(_ball(c, inner, a))
    return _one_solid(piece, f"panel {name}")


def plate_solid(plate: FlatPlate) -> cq.Solid:
    """The solid of a flat support plate: its cut outline and holes mapped into its plane
    (:meth:`~fabkit.plates.PlateFrame.to_3d`), extruded ``±W/2`` about ``sigma_e``."""
    import cadquery as cq

    from .contour import arc_center

    fr = plate.frame
    V = lambda x: cq.Vector(*map(float, fr.to_3d(np.asarray(x))[0]))  # noqa: E731
    P, B = plate.outer.pts, plate.outer.bulge
    edges = []
    for k in range(len(P)):
        a, b = P[k], P[(k + 1) % len(P)]
        if B[k] == 0.0:
            edges.append(cq.Edge.makeLine(V(a), V(b)))
            continue
        c, r, sw = arc_center(a, b, float(B[k]))
        t = math.atan2(a[1] - c[1], a[0] - c[0]) + sw / 2
        mid = (c[0] + r * math.cos(t), c[1] + r * math.sin(t))
        edges.append(cq.Edge.makeThreePointArc(V(a), V(mid), V(b)))
    n = fr.normal
    nv = cq.Vector(*map(float, n))
    inner = [cq.Wire.makeCircle(float(r), V((x, y)), nv) for x, y, r in plate.holes]
    face = cq.Face.makeFromWires(cq.Wire.assembleEdges(edges), inner)
    face = face.translate(cq.Vector(*map(float, -n * plate.thickness / 2)))
    solid = cq.Solid.extrudeLinear(face, cq.Vector(*map(float, n * plate.thickness)))
    return _one_solid(solid, f"support {plate.name}")


def support_solid(
    geo: PanelGeometry,
    e: int,
    depth: float,
    width: float,
    *,
    clearance: float = 0.2,
    hole_diameter: float = 3.0,
    notes: list[str] | None = None,
) -> cq.Solid:
    """The support plate of edge e of D: thickness ``width`` centred on ``sigma_e``, slotted
    at its nodes (:func:`fabkit.plates.flat_plates`); its notes ("shallow", "short", ...)
    are appended to ``notes``."""
    plate = flat_plates(
        geo, depth, width, clearance=clearance, hole_diameter=hole_diameter, edges=[e]
    ).plates[0]
    if notes is not None:
        notes.extend(plate.notes)
    return plate_solid(plate)
