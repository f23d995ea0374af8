"""Hinge features and labels of a part: pin holes, slots, score lines, glue marks, engraving.

Part of the parts stage (``docs/strips.md``, "Pipeline"): :func:`fabkit.parts.make_part`
asks this module for the features of the nodes a part holds. Every feature
sits on the hinge line n(v) at the node's station (§2, Fig. 3), in the part's
coordinates (its strip's flat plane, :mod:`fabkit.frames`):

* ``hole``: pin holes at ``hole_offsets`` x δ on the hinge line, shrunk by k/2;
* ``slot``: a notch of half the strip width from the +n or the -n edge
  (:func:`slot_side`: opposite on the two strips at a node), cut into the outer
  contour by :mod:`fabkit.parts`;
* ``score``: a score line across the strip;
* hex meshes: glue marks, two thin engraved bands along each glued edge (§4.2.3);
* labels: the node id just after each hinge line and the strip id ``#id`` with an
  arrow along the strip in the first bay (outline font, :mod:`fabkit.labels`).

:func:`check_options` checks the material and feature options against the
layout before any geometry is made, with one error naming what does not fit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from solver.errors import FabkitError
from solver.mesh import CMesh

from . import labels
from .contour import Contour, closed
from .errors import FabricationError
from .frames import Frame
from .strips import HINGE_STYLES, FlatStrip, Layout, Options

FloatArray = NDArray[np.float64]

#: glue marks (hex) run between GLUE_INNER x width and GLUE_OUTER x width in from each edge
GLUE_INNER = 0.11
GLUE_OUTER = 0.04
#: labels stand LABEL_OFFSET x width beside the centre line
LABEL_OFFSET = 0.08
#: least gap between a label and a glue mark, as a fraction of the width (0.5 mm on a
#: 10 mm strip): the clearance rule of hex labels, checked by :func:`check_options`
LABEL_GLUE_CLEARANCE = 0.05


# ------------------------------------------------------------------ options
def slot_width(opt: Options) -> float:
    """Slot width: ``--slot-width`` or the material thickness plus 0.1 mm clearance."""
    return opt.thickness + 0.1 if opt.slot_width is None else float(opt.slot_width)


def label_height(layout: Layout) -> float:
    """Engraved text height: ``label_height`` or a quarter of the strip width."""
    opt = layout.options
    return 0.25 * layout.width if opt.label_height is None else float(opt.label_height)


def feature_radius(opt: Options) -> float:
    """Half the nominal size of the hinge feature along the strip (hole radius or half the
    slot width; 0 for score lines)."""
    return {"hole": opt.hole_diameter / 2, "slot": slot_width(opt) / 2}.get(opt.hinge, 0.0)


def notch_half_width(opt: Options) -> float:
    """Half the width of a cut slot, ``(w - k) / 2`` (the kerf widens it back to w); 0
    unless the hinge style is ``slot``."""
    return (slot_width(opt) - opt.kerf) / 2 if opt.hinge == "slot" else 0.0


def engrave_clearance(opt: Options) -> float:
    """How far engraving keeps from a hinge line along the strip: the hole radius or half
    the cut slot."""
    return max(opt.hole_diameter / 2 if opt.hinge == "hole" else 0.0, notch_half_width(opt), 0.0)


def slot_side(mesh: CMesh, family: int, node: int, glued: int = 0) -> int:
    """+1 (slot cut from the +n edge) or -1: opposite for the two strips at a node and,
    on quad meshes, alternating along a strip (lattice parity), so the strips slot together."""
    if mesh.kind == "hex":
        rank = [d for d in (0, 1, 2) if d != glued].index(family) if family != glued else 0
        return 1 if rank == 0 else -1
    try:
        par = int(mesh.parity[node])
    except FabkitError:
        par = 0
    return 1 if (family + par) % 2 == 0 else -1


def max_hex_label_height(width: float) -> float:
    """The tallest label that keeps :data:`LABEL_GLUE_CLEARANCE` x width from the glue marks:
    the marks start at ``(1/2 - GLUE_INNER) width`` from the centre line, labels at
    ``LABEL_OFFSET x width`` (0.26 x width; the default height is 0.25 x width)."""
    return (0.5 - GLUE_INNER - LABEL_OFFSET - LABEL_GLUE_CLEARANCE) * width


def check_options(layout: Layout) -> None:
    """Material and feature checks with clear errors (hole to edge, slot vs thickness)."""
    opt = layout.options
    if opt.hinge not in HINGE_STYLES:
        raise FabricationError(
            f"hinge style must be one of {', '.join(HINGE_STYLES)}, got {opt.hinge!r}"
        )
    if opt.hinge == "hole":
        _check_holes(layout)
    if opt.labels:
        h = label_height(layout)
        if not (h > 0 and math.isfinite(h)) or h > 0.34 * layout.width:
            raise FabricationError(
                f"label height {h:g} mm does not fit the strip: it must be positive and at most "
                f"0.34 x width = {0.34 * layout.width:.3g} mm (two rows beside the centre line)"
            )
        if layout.mesh.kind == "hex" and h > max_hex_label_height(layout.width) + 1e-12:
            raise FabricationError(
                f"label height {h:g} mm would come within {LABEL_GLUE_CLEARANCE:g} x width of "
                f"the glue marks; on hex meshes it must be at most "
                f"{max_hex_label_height(layout.width):.3g} mm"
            )
    if opt.hinge == "slot":
        _check_slots(layout)


def _check_holes(layout: Layout) -> None:
    """Pin holes: positive, wider than the kerf, clear of the strip edges, the ends and
    each other by ``min_edge_distance``."""
    opt = layout.options
    delta = layout.width / 2
    d = opt.hole_diameter
    if not (d > 0 and math.isfinite(d)):
        raise FabricationError(f"hole diameter must be positive, got {d}")
    if d <= opt.kerf:
        raise FabricationError(
            f"hole diameter {d:g} mm is not larger than the kerf {opt.kerf:g} mm"
        )
    for f in opt.hole_offsets:
        y = f * delta
        gap = delta - abs(y) - d / 2
        if gap < opt.min_edge_distance:
            raise FabricationError(
                f"a pin hole of diameter {d:g} mm at {y:+.3g} mm from the centre line is "
                f"{gap:.3g} mm from the strip edge, less than the minimum "
                f"{opt.min_edge_distance:g} mm; use a smaller --hole-diameter or a "
                "larger --width"
            )
    end_gap = layout.margin - d / 2
    if end_gap < opt.min_edge_distance:
        raise FabricationError(
            f"the end margin {layout.margin:g} mm leaves {end_gap:.3g} mm between the first "
            f"hole and the strip end, less than the minimum {opt.min_edge_distance:g} mm; "
            "use a larger margin"
        )
    if len(opt.hole_offsets) > 1:
        ys = sorted(f * delta for f in opt.hole_offsets)
        if min(b - a for a, b in zip(ys, ys[1:], strict=False)) - d < opt.min_edge_distance:
            raise FabricationError("pin holes on one hinge line are too close to each other")


def _check_slots(layout: Layout) -> None:
    """Slots: at least as wide as the material, wider than the kerf, narrower than half
    an edge, and clear of the strip ends."""
    opt = layout.options
    w = slot_width(opt)
    if opt.thickness <= 0:
        raise FabricationError(f"material thickness must be positive, got {opt.thickness}")
    if w < opt.thickness:
        raise FabricationError(
            f"slot width {w:g} mm is less than the material thickness {opt.thickness:g} mm: "
            "the crossing strip would not fit"
        )
    if w - opt.kerf <= 0:
        raise FabricationError(f"slot width {w:g} mm is not larger than the kerf {opt.kerf:g} mm")
    if w >= 0.5 * layout.edge_length:
        raise FabricationError(
            f"slot width {w:g} mm is too large for the edge length {layout.edge_length:.4g} mm"
        )
    if layout.margin < w / 2 + opt.min_edge_distance:
        raise FabricationError(
            f"the end margin {layout.margin:g} mm is too small for slots of width {w:g} mm"
        )


# ------------------------------------------------------------ hinge features
def hinge_holes(
    frame: Frame, stations: FloatArray, idx: list[int], opt: Options, delta: float
) -> FloatArray:
    """Pin holes ``(h, 3)`` (x, y, r) at the nodes ``idx``: ``hole_offsets`` x δ on each hinge
    line, radius D/2 - k/2 (the kerf widens the cut hole back to D)."""
    r = opt.hole_diameter / 2 - opt.kerf / 2
    return np.array(
        [
            (*frame.point(float(stations[i]), 0.0, f * delta), r)
            for i in idx
            for f in opt.hole_offsets
        ]
    ).reshape(-1, 3)


def score_lines(
    frame: Frame, stations: FloatArray, idx: list[int], opt: Options, delta: float
) -> FloatArray:
    """Score lines ``(m, 2, 2)`` across the strip at the nodes ``idx``, ``score_inset``
    short of both edges."""
    ins = opt.score_inset
    return np.array(
        [
            [
                frame.point(float(stations[i]), 0.0, -delta + ins),
                frame.point(float(stations[i]), 0.0, delta - ins),
            ]
            for i in idx
        ]
    ).reshape(-1, 2, 2)


def fold_signs(layout: Layout, fs: FlatStrip, idx: list[int]) -> NDArray[np.int64]:
    """Fold direction of the score line at each node of ``idx``: +1 mountain, -1 valley,
    0 no fold (a strip end, or no turn), seen from the sheet's face-up side.

    The flat strip has the station along +x and the hinge n(v) along +y, and
    placements only rotate, so its face-up side is the side ``t x n`` of the built
    strip (t the direction of travel). At an inner node v between the edges
    t1 = v - u and t2 = w - v the strip turns about n(v) by the sign of
    ``det[t1, t2, n(v)]``; turning left (positive) puts the face-up side on the
    outside of the crease, a mountain fold; turning right, a valley fold.
    """
    out = np.zeros(len(idx), dtype=np.int64)
    mesh = layout.mesh
    if mesh.normals is None:
        return out
    V = mesh.vertices
    N = np.asarray(mesh.normals)
    nodes = fs.nodes
    for k, i in enumerate(idx):
        if i == 0 or i >= len(nodes) - 1:
            continue
        u, v, w = int(nodes[i - 1]), int(nodes[i]), int(nodes[i + 1])
        t1, t2 = V[v] - V[u], V[w] - V[v]
        tau = float(np.dot(np.cross(t1, t2), N[v]))
        if abs(tau) > 1e-9 * float(np.linalg.norm(t1) * np.linalg.norm(t2)):
            out[k] = 1 if tau > 0 else -1
    return out


def glue_marks(
    fs: FlatStrip, first: int, last: int, width: float, feat: float
) -> tuple[list[Contour], int]:
    """Glue marks (hex, §4.2.3) of the glued edges between nodes ``first..last``: two thin
    bands along both strip edges of each glued segment, clear of its hinge features.
    Returns the engraved contours and the number of marked segments."""
    st = fs.stations
    delta = width / 2
    out: list[Contour] = []
    count = 0
    for j in range(first, last):
        if j < len(fs.glued) and fs.glued[j]:
            g0 = float(st[j]) + feat + 0.1 * width
            g1 = float(st[j + 1]) - feat - 0.1 * width
            if g1 > g0:
                for sgn in (1, -1):
                    y0, y1 = sorted(
                        (sgn * (delta - GLUE_INNER * width), sgn * (delta - GLUE_OUTER * width))
                    )
                    out.append(fs.frame.band(g0, g1, y0, y1))
                count += 1
    return out, count


# ------------------------------------------------------------------- labels
def fit_label(txt: str, h: float, room: float, s0: float, end: float) -> float | None:
    """The label height that fits ``room`` along the strip (at most h), or None when
    it would have to shrink below h / 4."""
    w = labels.text_width(txt, h)
    room = min(room, end - s0)
    if w <= room:
        return h
    if room <= 0:
        return None
    hh = h * room / w
    return hh if hh >= 0.25 * h else None


def _text(frame: Frame, txt: str, h: float, s0: float, y0: float) -> list[Contour]:
    """The outlines of ``txt`` at height ``h``, baseline from station ``s0`` at offset
    ``y0``, running along the centre line's tangent."""
    t = frame.tangent(s0)
    org = frame.point(s0, 0.0, y0)
    return [
        closed(lp)
        for lp in labels.text_outlines(
            txt, h, (float(org[0]), float(org[1])), math.atan2(t[1], t[0])
        )
    ]


def node_labels(
    layout: Layout, fs: FlatStrip, idx: list[int], end: float, feat: float
) -> list[Contour]:
    """The node id just after each hinge line of the nodes ``idx`` (+y side of the centre
    line), shrunk to fit a bay or left out."""
    h = label_height(layout)
    w = layout.width
    st = fs.stations
    gap = feat + 0.3 * h
    span = float(np.min(np.diff(st))) if len(st) > 1 else layout.margin
    out: list[Contour] = []
    for i in idx:
        txt = str(int(fs.nodes[i]))
        s0 = float(st[i]) + gap
        hh = fit_label(txt, h, span - 2 * gap, s0, end)
        if hh is None:
            continue
        out.extend(_text(fs.frame, txt, hh, s0, LABEL_OFFSET * w))
    return out


def name_label(
    layout: Layout,
    fs: FlatStrip,
    span: tuple[int, int, float, float],
    name: str,
    feat: float,
) -> list[Contour]:
    """``name`` (``#id`` or ``#id.piece``) and an arrow along the strip in the part's first
    bay (-y side of the centre line), or nothing when it does not fit. ``span`` is the
    part's ``(first node, last node, start station, end station)``."""
    first, last, start, end = span
    h = label_height(layout)
    w = layout.width
    st = fs.stations
    frame = fs.frame
    gap = feat + 0.3 * h
    s0 = float(st[first]) + gap if first < len(st) else start + gap
    room = (float(st[first + 1]) if first + 1 <= last else end) - s0 - gap
    hh = fit_label(name + ">", h, room - 1.6 * h, s0, end)
    if hh is None:
        return []
    out = _text(frame, name, hh, s0, -LABEL_OFFSET * w - hh)
    s_arrow = s0 + labels.text_width(name, hh) + 0.4 * hh
    tang = frame.tangent(s_arrow)
    out.append(
        closed(
            labels.arrow_outline(
                1.2 * hh,
                hh,
                tuple(frame.point(s_arrow, 0.0, -LABEL_OFFSET * w - hh / 2)),
                math.atan2(tang[1], tang[0]),
            )
        )
    )
    return out
