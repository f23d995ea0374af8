"""Support plates as flat cut parts: each plate in its plane sigma_e, slotted at the nodes (§6.1).

The support plate of edge e = (i, j) of the diagonal mesh D lies in the plane
``sigma_e`` of the torsion-free support structure (Prop. 6.1). Every plane at a
vertex i of D contains the node axis N_i, so the plates meeting at i share one
line: they are joined there **egg-crate style**, with half-depth slots from
opposite sides.

* **Levels.** A plate hangs behind the panels: its top edge is the circle of
  ``sigma_e`` on the sphere of radius ``r_top`` about the sphere centre of its
  panel (the inner face, lowered so that the plate's faces at ``±W/2`` stay
  behind both panels, as :mod:`fabkit.panel_solids` describes), its bottom edge
  ``depth`` lower (or higher, where its end lines cross sooner). In the planar
  limit the edges are lines at fixed heights along the panel axis.
* **Node mid-point.** On N_i, halfway between the lowest plate top and the highest
  plate bottom of the plates at i (a point of the line, so the same for every
  plate there).
* **Egg-crate halves.** Plates of family 0 of D's edges keep the lower half at the
  node and have a slot from the top down to the mid-point; plates of family 1
  keep the upper half and have a slot from the bottom up to it. The slot centre
  line is N_i. A half that is kept reaches the node axis but for
  ``W/2 cot(alpha/2)`` (alpha: the angle to another kept plate at the node, so two
  kept plates of one family meet at their corners); a slotted half stops
  ``((W + c)/2 + W/2 |cos alpha|) / sin alpha`` from N_i (alpha: the angle to a
  kept plate of the other family, c the clearance), which is ``(W + c)/2`` for
  plates at right angles: the slot between the two plates of one family at a
  node is ``W + c`` wide, the plate thickness plus the clearance.
* **Fixings.** Two holes per plate (at a quarter and three quarters of its length,
  ``1.5 d`` below its top edge) for the brackets that hold the panels.
* **Label.** The plate id ``S0001`` ... engraved (ENGRAVE layer) at its middle.

Coordinates of a plate (:class:`PlateFrame`): origin at the node mid-point of its
first end, x towards the other end's mid-point, y up (towards the panels), both
in ``sigma_e``; ``frame.to_3d`` maps a point of the cut part back to the
assembly, which is how the tests check that the slots of each node coincide.
:func:`plate_parts` turns the plates into :class:`fabkit.parts.Part` s for
:func:`fabkit.nesting.place` and :func:`fabkit.dxf.write_dxf` (the strips'
layers, units and colours); :func:`connector_rows` is the per-node connector table.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .contour import Contour, area, polygon
from .errors import PanelError
from .labels import ROWS, SPACING, text_outlines, text_width, trace
from .panel_math import FloatArray, IntArray, line_plane, line_sphere
from .panel_model import PanelGeometry
from .parts import Part

log = logging.getLogger(__name__)

__all__ = [
    "FlatPlate",
    "PlateFrame",
    "PlateSet",
    "Slot",
    "connector_rows",
    "flat_plates",
    "plate_names",
    "plate_parts",
]

#: the end of a plate's slot at a node: cut from the top edge or from the bottom edge
SlotFrom = Literal["top", "bottom"]


def plate_names(n: int) -> list[str]:
    """``S0001`` ... (at least four digits): the names of the support plates in every file."""
    width = max(4, len(str(n)))
    return [f"S{i + 1:0{width}d}" for i in range(n)]


@dataclass(frozen=True)
class PlateFrame:
    """The plane frame of a plate: ``X = origin + x ex + y ey`` (mm).

    Attributes
    ----------
    origin, ex, ey : (3,) float64
        Origin (node mid-point of the first end), unit x (along the plate) and
        unit y (up, towards the panels), both in ``sigma_e``.
    """

    origin: FloatArray
    ex: FloatArray
    ey: FloatArray

    @property
    def normal(self) -> FloatArray:
        """Unit normal ``ex x ey`` (a contour counter-clockwise in 2-D turns about it)."""
        return np.asarray(np.cross(self.ex, self.ey))

    def to_3d(self, pts: FloatArray) -> FloatArray:
        """Plate points ``(k, 2)`` -> assembly points ``(k, 3)``."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return np.asarray(self.origin + p[:, :1] * self.ex + p[:, 1:] * self.ey)

    def to_2d(self, X: FloatArray) -> FloatArray:
        """Assembly points ``(k, 3)`` (in or near the plane) -> plate points ``(k, 2)``."""
        d = np.asarray(X, dtype=np.float64).reshape(-1, 3) - self.origin
        return np.stack([d @ self.ex, d @ self.ey], axis=1)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON: ``{"origin", "x", "y"}`` (assembly coordinates, mm)."""
        return {"origin": self.origin.tolist(), "x": self.ex.tolist(), "y": self.ey.tolist()}


@dataclass(frozen=True)
class Slot:
    """The slot of a plate at one of its nodes, in plate coordinates (mm).

    ``mouth`` is where the slot centre line (the node axis) meets the plate's
    top or bottom edge, ``base`` the node mid-point where the slot ends; the
    slot runs along N_i from ``mouth`` to ``base``. ``setback`` is how far the
    slotted half of the plate stops from N_i; ``width`` the nominal slot width
    W + clearance.
    """

    node: int
    end: int
    cut_from: SlotFrom
    mouth: FloatArray
    base: FloatArray
    width: float
    setback: float

    @property
    def depth(self) -> float:
        """Length of the slot along the node axis (mm)."""
        return float(np.linalg.norm(self.mouth - self.base))


@dataclass(frozen=True)
class FlatPlate:
    """One support plate, flat in its plane (mm, plate coordinates).

    Attributes
    ----------
    index : int
        The edge e of D (0-based); the plate's name is ``name``.
    name : str
    nodes : (2,) int64
        The vertices (i, j) of D at its ends.
    panels : (2,) int64
        The panels on either side (-1: none).
    family : int
        Edge family of e in D (0: slots from the top, 1: slots from the bottom).
    frame : PlateFrame
    outer : Contour
        The CUT contour, counter-clockwise.
    holes : (h, 3) float64
        Fixing holes (x, y, r).
    label : list of Contour
        ENGRAVE outlines of the name.
    slots : tuple of two Slot
        At its first and second end.
    length : float
        Distance between the node mid-points of its ends.
    thickness : float
    notes : tuple of str
        "short" (the set-backs were scaled to fit), "shallow" (bottom raised),
        "no holes" / "no label" (no room).
    """

    index: int
    name: str
    nodes: IntArray
    panels: IntArray
    family: int
    frame: PlateFrame
    outer: Contour
    holes: FloatArray
    label: list[Contour]
    slots: tuple[Slot, Slot]
    length: float
    thickness: float
    notes: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """The plate's entry in ``panels.json``'s ``plates``."""
        return {
            "id": self.name,
            "edge": [int(x) for x in self.nodes],
            "panels": [int(x) for x in self.panels],
            "family": self.family,
            "length": self.length,
            "frame": self.frame.to_dict(),
            "slots": [
                {
                    "node": s.node,
                    "from": s.cut_from,
                    "mouth": s.mouth.tolist(),
                    "base": s.base.tolist(),
                    "width": s.width,
                }
                for s in self.slots
            ],
            "holes": len(self.holes),
        }


@dataclass(frozen=True)
class PlateSet:
    """All support plates of a panel export and the options they were made with (mm)."""

    plates: list[FlatPlate]
    depth: float
    thickness: float
    clearance: float
    hole_diameter: float

    def __len__(self) -> int:
        return len(self.plates)


# ------------------------------------------------------------------ geometry
@dataclass(frozen=True)
class _Level:
    """How a plate measures its height: spheres about ``c`` or planes along ``a``."""

    spherical: bool
    c: FloatArray  # sphere centre (spherical) or the panel's centre vertex (planar)
    a: FloatArray  # panel axis (planar)

    def value(self, X: FloatArray) -> float:
        if self.spherical:
            return float(np.linalg.norm(X - self.c))
        return float((X - self.c) @ self.a)

    def hit(self, P: FloatArray, w: FloatArray, lvl: float) -> FloatArray:
        """The point of the line ``P + t w`` (w unit) at level ``lvl`` nearest P."""
        if self.spherical:
            return line_sphere(P[None], w[None], self.c[None], lvl)[0]
        return line_plane(P[None], w[None], (self.c + lvl * self.a)[None], self.a[None])[0]


def _level(geo: PanelGeometry, f: int) -> _Level:
    if geo.radius is None:
        return _Level(False, geo.mesh.vertices[geo.center_vertex[f]], geo.axis[f])
    return _Level(True, geo.centers[f], geo.axis[f])


def _projected_axes(geo: PanelGeometry, e: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The node axes at both ends of e projected onto sigma_e: points, unit directions (2, 3)."""
    u, d = geo.plane_normal[e], float(geo.plane_offset[e])
    ij = geo.diagonal.edges[e]
    P = geo.node_point[ij]
    W = geo.node_dir[ij]
    P = P - (P @ u - d)[:, None] * u
    W = W - (W @ u)[:, None] * u
    W = W / np.linalg.norm(W, axis=1, keepdims=True)
    return P, W, ij


def _end_directions(geo: PanelGeometry) -> FloatArray:
    """Unit direction ``(e, 2, 3)`` of each plate leaving each of its ends, orthogonal to N_i."""
    D = geo.diagonal
    ED, Vd = D.edges, D.vertices
    out = np.zeros((len(ED), 2, 3))
    for col in (0, 1):
        v = Vd[ED[:, 1 - col]] - Vd[ED[:, col]]
        N = geo.node_dir[ED[:, col]]
        v = v - np.einsum("ij,ij->i", v, N)[:, None] * N
        out[:, col] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


def node_plates(geo: PanelGeometry) -> list[list[tuple[int, int]]]:
    """For every vertex of D, the plates ending there as (edge, end 0 or 1)."""
    ED = geo.diagonal.edges
    at: list[list[tuple[int, int]]] = [[] for _ in range(geo.diagonal.n_vertices)]
    for e, (i, j) in enumerate(ED.tolist()):
        at[i].append((e, 0))
        at[j].append((e, 1))
    return at


def setbacks(geo: PanelGeometry, width: float, clearance: float) -> FloatArray:
    """Set-back ``(e, 2, 2)`` of plate e at end k for its lower (0) and upper (1) half.

    A kept half (lower for family 0, upper for family 1) clears the other kept
    plates at the node by ``W/2 cot(alpha/2)``; a slotted half clears the kept
    plates of the other family by ``((W + c)/2 + W/2 |cos alpha|) / sin alpha``.
    """
    fam = np.asarray(geo.diagonal.edge_family, dtype=np.int64)
    dirs = _end_directions(geo)
    out = np.zeros((len(fam), 2, 2))
    w, c = width, clearance
    for members in node_plates(geo):
        for e, k in members:
            keep = 0 if fam[e] == 0 else 1  # the half kept at the node
            for e2, k2 in members:
                if e2 == e:
                    continue
                cos = float(np.clip(dirs[e, k] @ dirs[e2, k2], -1.0, 1.0))
                alpha = max(math.acos(cos), 1e-3)
                if fam[e2] == fam[e]:  # same halves kept: meet at the corners
                    t = (w / 2) / math.tan(alpha / 2) if alpha < math.pi - 1e-9 else 0.0
                    out[e, k, :] = np.maximum(out[e, k, :], t)
                else:  # e2 keeps the half that e is slotted in
                    t = ((w + c) / 2 + (w / 2) * abs(cos)) / max(math.sin(alpha), 1e-3)
                    out[e, k, 1 - keep] = max(out[e, k, 1 - keep], t)
    return out


def _levels(
    geo: PanelGeometry, depth: float, width: float
) -> tuple[FloatArray, FloatArray, list[str]]:
    """Top and bottom level ``(e,)`` of every plate (sphere radius or height along the axis).

    Before the node axes are known to cross: the bottom stays ``depth`` below the
    top unless the plate's node axes cross sooner (then three quarters of the way).
    """
    n_e = len(geo.plane_offset)
    inner, outer = geo.radii
    r_top = min(inner, outer)
    delta = width / 2
    top = np.zeros(n_e)
    bot = np.zeros(n_e)
    shallow: list[str] = []
    for e in range(n_e):
        f = int(geo.edge_faces[e, 0])
        lv = _level(geo, f)
        u, d = geo.plane_normal[e], float(geo.plane_offset[e])
        h = abs(d - float(u @ lv.c))
        if lv.spherical:
            # the plate's faces at +-W/2 must stay inside the inner sphere of both panels
            top[e] = math.sqrt(r_top**2 - 2 * h * delta - delta**2)
        else:
            top[e] = r_top - delta * abs(float(u @ lv.a))
        bot[e] = r_top - depth
        if lv.spherical and bot[e] < h + 0.25 * (top[e] - h):
            # the circle of sigma_e at that depth would not exist: stop above its centre
            bot[e] = h + 0.25 * (top[e] - h)
            shallow.append(plate_names(n_e)[e])
        P, W, _ = _projected_axes(geo, e)
        st, *_ = np.linalg.lstsq(np.stack([W[0], -W[1]], axis=1), P[1] - P[0], rcond=None)
        if st[0] < 0:  # the end lines cross behind the panels
            lvl = lv.value(P[0] + st[0] * W[0])
            if lvl > bot[e] - 0.25 * (top[e] - lvl):
                bot[e] = lvl + 0.25 * (top[e] - lvl)
                shallow.append(plate_names(n_e)[e])
    shallow = sorted(set(shallow))
    return top, bot, shallow


def node_midpoints(geo: PanelGeometry, top: FloatArray, bot: FloatArray) -> FloatArray:
    """The mid-point ``(k, 3)`` on each node axis N_i between the plate tops and bottoms there."""
    out = np.zeros((geo.diagonal.n_vertices, 3))
    for n, members in enumerate(node_plates(geo)):
        p, w = geo.node_point[n], geo.node_dir[n]
        hi, lo = math.inf, -math.inf
        for e, _ in members:
            lv = _level(geo, int(geo.edge_faces[e, 0]))
            hi = min(hi, float((lv.hit(p, w, float(top[e])) - p) @ w))
            lo = max(lo, float((lv.hit(p, w, float(bot[e])) - p) @ w))
        if not members:
            out[n] = p
            continue
        if hi <= lo:
            raise PanelError(f"the support plates at node {n} do not overlap in depth")
        out[n] = p + 0.5 * (hi + lo) * w
    return out


def _bulge(a: FloatArray, b: FloatArray, m: FloatArray) -> float:
    """Bulge of the arc from a to b about m (the shorter way)."""
    ra, rb = a - m, b - m
    sweep = math.atan2(ra[0] * rb[1] - ra[1] * rb[0], float(ra @ rb))
    return math.tan(sweep / 4)


@dataclass(frozen=True)
class _PlateIn:
    """What one plate needs from the whole structure (mm)."""

    e: int
    top: float
    bot: float
    mid: FloatArray  # (2, 3) node mid-points of both ends
    back: FloatArray  # (2, 2) set-backs: end, half
    width: float
    clearance: float
    hole: float


def _frame(P: FloatArray, W: FloatArray, mid: FloatArray, u: FloatArray, d: float) -> PlateFrame:
    m = mid - (mid @ u - d)[:, None] * u
    ex = m[1] - m[0]
    ex = ex / np.linalg.norm(ex)
    ey = np.cross(u, ex)
    if ey @ W[0] < 0:
        ey = -ey
    return PlateFrame(m[0], ex, ey)


def _scaled_backs(back: FloatArray, length: float, notes: list[str]) -> FloatArray:
    """The set-backs, scaled down on an edge too short for them (note "short")."""
    need = float(back.max(axis=1).sum())
    if need > 0.8 * length:
        notes.append("short")
        return np.asarray(back * (0.8 * length / need))
    return back


def _outline(
    geo: PanelGeometry,
    p: _PlateIn,
    lv: _Level,
    frame: PlateFrame,
    W: FloatArray,
    back: FloatArray,
) -> tuple[Contour, list[FloatArray]]:
    """The CUT contour (counter-clockwise) and the 3-D corner points of the plate."""
    u = geo.plane_normal[p.e]
    mids = p.mid - (p.mid @ u - float(geo.plane_offset[p.e]))[:, None] * u
    pts3: list[list[FloatArray]] = []
    for k in (0, 1):
        s = np.cross(u, W[k])
        s = s / np.linalg.norm(s)
        if s @ (mids[1 - k] - mids[k]) < 0:
            s = -s
        s_lo, s_hi = mids[k] + back[k, 0] * s, mids[k] + back[k, 1] * s
        b = lv.hit(s_lo, -W[k], p.bot)
        t = lv.hit(s_hi, W[k], p.top)
        pts3.append([b, s_lo, s_hi, t])  # bottom to top
    (b0, l0, h0, t0), (b1, l1, h1, t1) = pts3
    ring = [b0, b1, l1, h1, t1, t0, h0, l0]
    arcs = {0, 4}  # bottom arc b0 -> b1 and top arc t1 -> t0
    P2 = frame.to_2d(np.array(ring))
    bul = np.zeros(len(ring))
    if lv.spherical:
        m2 = frame.to_2d((lv.c - (lv.c @ u - float(geo.plane_offset[p.e])) * u)[None])[0]
        for i in arcs:
            bul[i] = _bulge(P2[i], P2[(i + 1) % len(ring)], m2)
    keep = np.linalg.norm(np.roll(P2, -1, axis=0) - P2, axis=1) > 1e-9
    c = Contour(P2[keep], bul[keep])
    if area(c) <= 0:
        raise PanelError(f"support plate {p.e + 1}: its outline is not counter-clockwise")
    return c, ring


def _span(p: _PlateIn, lv: _Level, frame: PlateFrame, x: float) -> tuple[float, float]:
    """The plate's bottom and top y at plate coordinate x."""
    q = frame.origin + x * frame.ex
    lo = frame.to_2d(lv.hit(q, -frame.ey, p.bot)[None])[0, 1]
    hi = frame.to_2d(lv.hit(q, frame.ey, p.top)[None])[0, 1]
    return float(lo), float(hi)


def _holes(
    p: _PlateIn, lv: _Level, frame: PlateFrame, length: float, outer: Contour
) -> FloatArray | None:
    """Fixing holes ``(h, 3)`` ``1.5 d`` below the top edge: two (a quarter of the length
    from the ends, moved inwards until they clear the outline by d / 2), or one in the
    middle of a short plate; None if there is no room."""
    ring = polygon(outer, tol=0.01)
    dh = p.hole
    rows: list[tuple[float, float, float]] = []
    for x, step in ((0.25 * length, 0.5 * dh), (0.75 * length, -0.5 * dh)):
        for _ in range(8):
            y = _span(p, lv, frame, x)[1] - 1.5 * dh
            if _distance(ring, np.array([x, y])) >= dh:
                rows.append((x, y, dh / 2))
                break
            x += step
    if len(rows) == 2 and rows[1][0] - rows[0][0] >= 2 * dh:
        return np.array(rows)
    x = 0.5 * length
    y = _span(p, lv, frame, x)[1] - 1.5 * dh
    if _distance(ring, np.array([x, y])) >= dh:
        return np.array([(x, y, dh / 2)])
    return None


def _holes_and_label(
    name: str,
    p: _PlateIn,
    lv: _Level,
    frame: PlateFrame,
    geom: tuple[float, Contour],
    notes: list[str],
) -> tuple[FloatArray, list[Contour]]:
    """Fixing holes near the top edge (two, or one on a short plate) and the engraved name."""
    length, outer = geom
    holes = np.zeros((0, 3))
    if p.hole > 0:
        found = _holes(p, lv, frame, length, outer)
        if found is None:
            notes.append("no holes")
        else:
            holes = found
    lo, hi = _span(p, lv, frame, 0.5 * length)
    h = min(5.0, 0.25 * (hi - lo))
    room = 0.4 * length
    if len(holes) and lo + 0.15 * (hi - lo) + h > float(holes[:, 1].min()) - p.hole:
        # the label would reach the holes: keep it between them (or give up)
        room = min(room, float(np.ptp(holes[:, 0])) - 2 * p.hole)
    if label_width(name, h) > room:
        h *= room / label_width(name, h)
    if h < 1.0:
        notes.append("no label")
        return holes, []
    x0 = 0.5 * length - 0.5 * label_width(name, h)
    loops = label_outlines(name, h, (x0, lo + 0.15 * (hi - lo)))
    return holes, [Contour(lp, np.zeros(len(lp))) for lp in loops]


def _distance(ring: FloatArray, x: FloatArray) -> float:
    """Distance from the point x to the closed polygon ``ring`` ``(k, 2)``."""
    a, b = ring, np.roll(ring, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", x - a, ab) / np.maximum((ab * ab).sum(1), 1e-300), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - x, axis=1)))


#: an "S" for the plate ids (the built-in font has digits only; its "5" is square)
_S_GLYPH = ("####.", "#....", "##...", ".###.", "...##", "....#", ".####")


def label_width(name: str, height: float) -> float:
    """Width of the engraved id ``S0001`` at glyph height ``height``."""
    px = height / ROWS
    return px * (len(_S_GLYPH[0]) + SPACING) + text_width(name[1:], height)


def label_outlines(name: str, height: float, origin: tuple[float, float]) -> list[FloatArray]:
    """Closed outlines of the id ``S0001``: the S glyph, then the digits (built-in font)."""
    px = height / ROWS
    bm = np.array([[c == "#" for c in r] for r in _S_GLYPH], dtype=bool)
    o = np.asarray(origin, dtype=np.float64)
    s_loops = [lp * px + o for lp in trace(bm)]
    dx = px * (len(_S_GLYPH[0]) + SPACING)
    return s_loops + text_outlines(name[1:], height, (float(o[0] + dx), float(o[1])))


def _flat_plate(geo: PanelGeometry, p: _PlateIn, name: str, shallow: bool) -> FlatPlate:
    e = p.e
    f = int(geo.edge_faces[e, 0])
    lv = _level(geo, f)
    u, d = geo.plane_normal[e], float(geo.plane_offset[e])
    _, W, ij = _projected_axes(geo, e)
    frame = _frame(geo.node_point[ij], W, p.mid, u, d)
    length = float(np.linalg.norm(frame.to_2d(p.mid[1:])[0]))
    notes: list[str] = ["shallow"] if shallow else []
    back = _scaled_backs(p.back, length, notes)
    outer, _ = _outline(geo, p, lv, frame, W, back)
    holes, label = _holes_and_label(name, p, lv, frame, (length, outer), notes)
    fam = int(geo.diagonal.edge_family[e])
    b2 = frame.to_2d(p.mid - (p.mid @ u - d)[:, None] * u)
    slots = []
    for k in (0, 1):
        cut: SlotFrom = "top" if fam == 0 else "bottom"
        # the mouth: where N_i (through the base, along W) meets the cut edge's level
        lvl = p.top if cut == "top" else p.bot
        dirn = W[k] if cut == "top" else -W[k]
        mouth3 = lv.hit(frame.to_3d(b2[k])[0], dirn, lvl)
        slots.append(
            Slot(
                node=int(ij[k]),
                end=k,
                cut_from=cut,
                mouth=frame.to_2d(mouth3[None])[0],
                base=b2[k],
                width=p.width + p.clearance,
                setback=float(back[k, 1 if cut == "top" else 0]),
            )
        )
    return FlatPlate(
        index=e,
        name=name,
        nodes=np.asarray(ij, dtype=np.int64),
        panels=np.asarray(geo.edge_faces[e], dtype=np.int64),
        family=fam,
        frame=frame,
        outer=outer,
        holes=holes,
        label=label,
        slots=(slots[0], slots[1]),
        length=length,
        thickness=p.width,
        notes=tuple(notes),
    )


def flat_plates(
    geo: PanelGeometry,
    depth: float,
    width: float,
    *,
    clearance: float = 0.2,
    hole_diameter: float = 3.0,
    edges: list[int] | None = None,
) -> PlateSet:
    """The support plates of ``geo`` as flat, slotted cut parts (mm), one per edge of D.

    Parameters
    ----------
    geo : PanelGeometry
    depth : float
        Plate depth behind the panels (> 0).
    width : float
        Plate thickness W (> 0).
    clearance : float
        Added to W for the slot width (>= 0).
    hole_diameter : float
        Fixing holes (0: none).
    edges : list of int, optional
        Only these plates (all by default).

    Raises
    ------
    PanelError
        Bad options, or plates that do not overlap in depth at a node.
    """
    for nm, v, lo in (("depth", depth, 0.0), ("width", width, 0.0)):
        if not (math.isfinite(v) and v > lo):
            raise PanelError(f"support plate `{nm}` must be a positive length, got {v!r}")
    for nm, v in (("clearance", clearance), ("hole_diameter", hole_diameter)):
        if not (math.isfinite(v) and v >= 0):
            raise PanelError(f"support plate `{nm}` must be a length >= 0, got {v!r}")
    top, bot, shallow = _levels(geo, depth, width)
    mids = node_midpoints(geo, top, bot)
    back = setbacks(geo, width, clearance)
    ED = geo.diagonal.edges
    names = plate_names(len(ED))
    plates = []
    for e in range(len(ED)) if edges is None else edges:
        p = _PlateIn(
            e, float(top[e]), float(bot[e]), mids[ED[e]], back[e], width, clearance, hole_diameter
        )
        plates.append(_flat_plate(geo, p, names[e], names[e] in shallow))
    _log_notes(plates, width)
    return PlateSet(plates, float(depth), float(width), float(clearance), float(hole_diameter))


def _log_notes(plates: list[FlatPlate], width: float) -> None:
    for note, msg in (
        ("short", "their edges are too short for the set-backs width %.3g needs at the nodes: "
                  "the set-backs are scaled down and the plates touch"),
        ("shallow", "their node axes cross behind the panels: they stop three quarters of the "
                    "way there"),
        ("no holes", "no room for the fixing holes"),
        ("no label", "no room for the engraved id"),
    ):  # fmt: skip
        hit = [p.name for p in plates if note in p.notes]
        if hit:
            log.warning(
                "%d of %d support plates (%s): " + msg,
                len(hit), len(plates), ", ".join(hit[:4]) + (" ..." if len(hit) > 4 else ""),
                *((width,) if "%.3g" in msg else ()),
            )  # fmt: skip


# ----------------------------------------------------------------- parts, table
def plate_parts(plates: PlateSet) -> list[Part]:
    """The plates as :class:`~fabkit.parts.Part` s (kind "straight", no kerf) for the nester."""
    out = []
    for p in plates.plates:
        out.append(
            Part(
                name=p.name,
                strip=p.index + 1,
                piece=1,
                n_pieces=1,
                start=0.0,
                end=p.length,
                nodes=p.nodes,
                stations=np.array([0.0, p.length]),
                outer=p.outer,
                holes=p.holes,
                score=np.zeros((0, 2, 2)),
                engrave=list(p.label),
                kind="straight",
                radius=None,
                sigma=0,
                hinges=0,
                glue_marks=0,
                slots=2,
                chord=np.array([[0.0, 0.0], [p.length, 0.0]]),
                center=None,
                sweep=0.0,
                half_width=0.5 * plates.depth,
                kerf=0.0,
            )
        )
    return out


def connector_rows(geo: PanelGeometry, plates: PlateSet) -> list[dict[str, Any]]:
    """The per-node connector table: one row per plate end, the plates of a node together.

    Columns: ``node`` (vertex of D), ``mesh_vertex`` (of M), ``plate``, ``family``,
    ``slot_from`` (top/bottom), ``slot_x_mm``, ``slot_y_mm`` (slot base in plate
    coordinates), ``slot_depth_mm``, ``slot_width_mm``, ``setback_mm``,
    ``next_plate`` and ``angle_to_next_deg`` (the next plate counter-clockwise
    about the node axis, and the angle between the two).
    """
    by_index = {p.index: p for p in plates.plates}
    dirs = _end_directions(geo)
    vmap = np.asarray(geo.diagonal.metadata["vertex_map"], dtype=np.int64)
    rows: list[dict[str, Any]] = []
    for n, members in enumerate(node_plates(geo)):
        ms = [(e, k) for e, k in members if e in by_index]
        if not ms:
            continue
        N = geo.node_dir[n]
        ref = dirs[ms[0][0], ms[0][1]]
        other = np.cross(N, ref)
        ang = [math.atan2(float(dirs[e, k] @ other), float(dirs[e, k] @ ref)) % (2 * math.pi)
               for e, k in ms]  # fmt: skip
        order = np.argsort(ang)
        for a, idx in enumerate(order.tolist()):
            e, k = ms[idx]
            nxt = ms[int(order[(a + 1) % len(order)])]
            p = by_index[e]
            s = p.slots[k]
            turn = (ang[int(order[(a + 1) % len(order)])] - ang[idx]) % (2 * math.pi)
            rows.append(
                {
                    "node": n,
                    "mesh_vertex": int(vmap[n]),
                    "plate": p.name,
                    "family": p.family,
                    "slot_from": s.cut_from,
                    "slot_x_mm": round(float(s.base[0]), 6),
                    "slot_y_mm": round(float(s.base[1]), 6),
                    "slot_depth_mm": round(s.depth, 6),
                    "slot_width_mm": round(s.width, 6),
                    "setback_mm": round(s.setback, 6),
                    "next_plate": by_index[nxt[0]].name if len(ms) > 1 else "",
                    "angle_to_next_deg": round(math.degrees(turn), 4) if len(ms) > 1 else None,
                }
            )
    return rows


def connectors_markdown(rows: list[dict[str, Any]], title: str = "connectors") -> str:
    """The connector table as Markdown, one section per node."""
    out = [
        f"# Support-plate connectors ({title})",
        "",
        "Egg-crate nodes: family-0 plates have a slot from the top, family-1 plates one from "
        "the bottom, each down (up) to the node mid-point; slot positions are the slot base "
        "in plate coordinates (origin: the node mid-point of the plate's first end, x along "
        "the plate, y up). Lengths in mm, angles in degrees.",
        "",
        "| node | mesh vertex | plate | family | slot from | slot x (mm) | slot y (mm) | "
        "slot depth (mm) | slot width (mm) | set-back (mm) | next plate | angle to next (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ang = "" if r["angle_to_next_deg"] is None else f"{r['angle_to_next_deg']:.2f}"
        out.append(
            f"| {r['node']} | {r['mesh_vertex']} | {r['plate']} | {r['family']} | "
            f"{r['slot_from']} | {r['slot_x_mm']:.3f} | {r['slot_y_mm']:.3f} | "
            f"{r['slot_depth_mm']:.3f} | {r['slot_width_mm']:.3f} | {r['setback_mm']:.3f} | "
            f"{r['next_plate']} | {ang} |"
        )
    return "\n".join(out) + "\n"


def connectors_csv(rows: list[dict[str, Any]]) -> str:
    """The connector table as CSV (header row, one row per plate end)."""
    import csv
    import io

    buf = io.StringIO()
    cols = [
        "node", "mesh_vertex", "plate", "family", "slot_from", "slot_x_mm", "slot_y_mm",
        "slot_depth_mm", "slot_width_mm", "setback_mm", "next_plate", "angle_to_next_deg",
    ]  # fmt: skip
    wr = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    wr.writeheader()
    for r in rows:
        wr.writerow({k: ("" if r[k] is None else r[k]) for k in cols})
    return buf.getvalue()
