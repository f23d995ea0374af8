"""Parts: the cut geometry of every piece, made from a strip layout before nesting.

The third stage of the strip pipeline (``docs/strips.md``, "Pipeline"): a
:class:`~fabkit.strips.Layout` becomes a list of finished :class:`Part` s, which
the nester (:mod:`fabkit.nesting`) only places on sheets. Here are decided

* the kerf: the outer contour is the band grown by k/2 (holes and slots shrink
  by k/2, :mod:`fabkit.features`);
* the hinge features and labels of each node (:mod:`fabkit.features`); slots are
  notches in the outer contour;
* the split: a strip longer than a sheet is split at a hinge with an overlap
  joint. The two pieces both carry the hinge at the split node and overlap by
  ``overlap`` around it (pin or glue them there), or, with ``split=False``, the
  strip is refused with an error that names it.

All geometry of a part is in part coordinates (its strip's flat plane); a
:class:`~fabkit.nesting.Placement` maps it to a sheet.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from solver.mesh import IntArray

from .contour import Contour
from .errors import FabricationError
from .features import (
    engrave_clearance,
    feature_radius,
    fold_signs,
    glue_marks,
    hinge_holes,
    name_label,
    node_labels,
    notch_half_width,
    score_lines,
    slot_side,
)
from .frames import ArcFrame, Frame, Kind
from .strips import FlatStrip, Layout

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
#: a piece of a strip: (first node, last node, start station, end station)
Span = tuple[int, int, float, float]
#: an outer-contour vertex: point, arc angle (arc bands) and edge side (±1, 0 in a notch)
_Vertex = tuple[FloatArray, float | None, int]


@dataclass(frozen=True)
class Part:
    """One piece to cut: a whole strip or, for a strip split to fit a sheet, a piece of it.

    All geometry is in part coordinates (the strip's flat plane). ``outer`` is
    the CUT contour, ``holes`` (x, y, r) CUT circles, ``score`` SCORE lines
    ``(m, 2, 2)``, ``engrave`` closed ENGRAVE contours. ``half_width`` (δ) and
    ``kerf`` are the band's, so the nester can space arc bands without the layout.
    """

    name: str
    strip: int
    piece: int
    n_pieces: int
    start: float
    end: float
    nodes: IntArray
    stations: FloatArray
    outer: Contour
    holes: FloatArray
    score: FloatArray
    engrave: list[Contour]
    kind: Kind
    radius: float | None
    sigma: int
    hinges: int
    glue_marks: int
    slots: int
    chord: FloatArray
    center: FloatArray | None
    sweep: float
    half_width: float
    kerf: float
    #: per score line: +1 mountain, -1 valley, 0 no fold (:func:`fabkit.features.fold_signs`)
    fold: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


# ------------------------------------------------------------ outer contour
def _edge_run(
    frame: Frame,
    stations: FloatArray,
    order: list[int],
    side: int,
    notch: dict[int, int],
    hw: float,
    kerf: float,
    yb: float,
) -> list[_Vertex]:
    """The vertices of edge ``side`` (±1) at the nodes ``order``: the edge vertex, or the
    four corners of a slot of half width ``hw`` cut from this edge to ``y = side k/2``."""
    out: list[_Vertex] = []
    for i in order:
        s_i = float(stations[i])
        if notch.get(i) == side:
            a0, a1 = (-hw, hw) if side < 0 else (hw, -hw)
            ynb = side * kerf / 2
            p, t = frame.edge(s_i, a0, side, yb)
            out.append((p, t, side))
            out.append((frame.point(s_i, a0, ynb), None, 0))
            out.append((frame.point(s_i, a1, ynb), None, 0))
            p, t = frame.edge(s_i, a1, side, yb)
            out.append((p, t, side))
        else:
            p, t = frame.node(i, s_i, side, yb)
            out.append((p, t, side))
    return out


def outer_contour(
    frame: Frame,
    stations: FloatArray,
    span: Span,
    yb: float,
    kerf: float,
    notch: dict[int, int],
    hw: float,
) -> Contour:
    """The CUT contour of the band piece ``span``, its edges at ``|y| = yb`` (δ + k/2), its
    end caps k/2 beyond the ends, with the slot ``notch`` es (node -> edge side).

    Bottom edge forwards, end cap, top edge backwards, start cap (counter-clockwise);
    consecutive points on one edge are joined by the frame's arc (bulge), and
    zero-length segments are dropped (some laser programs stumble on them).
    """
    first, last, start, end = span
    idx = range(first, last + 1)
    st = stations
    k = kerf
    verts: list[_Vertex] = []
    p, t = frame.edge(start, -k / 2, -1, yb)
    verts.append((p, t, -1))
    verts += _edge_run(frame, st, [i for i in idx if start < st[i] < end], -1, notch, hw, k, yb)
    p, t = frame.edge(end, k / 2, -1, yb)
    verts.append((p, t, -1))
    p, t = frame.edge(end, k / 2, 1, yb)
    verts.append((p, t, 1))
    order = [i for i in reversed(idx) if start < st[i] < end]
    verts += _edge_run(frame, st, order, 1, notch, hw, k, yb)
    p, t = frame.edge(start, -k / 2, 1, yb)
    verts.append((p, t, 1))
    pts = np.array([v[0] for v in verts])
    bul = np.zeros(len(verts))
    for j in range(len(verts)):
        a, b = verts[j], verts[(j + 1) % len(verts)]
        if a[2] != 0 and a[2] == b[2]:  # consecutive points on one edge (not in a notch)
            bul[j] = frame.bulge(a[1], b[1])
    keep = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1) > 1e-9
    return Contour(pts[keep], bul[keep])


# -------------------------------------------------------------------- parts
def make_part(
    layout: Layout,
    fs: FlatStrip,
    first: int,
    last: int,
    start: float,
    end: float,
    piece: int,
    n_pieces: int,
) -> Part:
    """Build the cut geometry of ``fs`` between stations ``start`` and ``end`` that holds
    the nodes ``first..last`` (inclusive): piece ``piece`` of ``n_pieces``."""
    opt = layout.options
    delta = layout.width / 2
    frame = fs.frame
    idx = list(range(first, last + 1))
    st = fs.stations
    notch: dict[int, int] = {}
    if opt.hinge == "slot":
        for i in idx:
            notch[i] = slot_side(layout.mesh, fs.family, int(fs.nodes[i]), opt.glued)
    hw = notch_half_width(opt)
    span = (first, last, start, end)
    outer = outer_contour(frame, st, span, delta + opt.kerf / 2, opt.kerf, notch, hw)
    holes = np.zeros((0, 3))
    score = np.zeros((0, 2, 2))
    fold = np.zeros(0, dtype=np.int64)
    if opt.hinge == "hole":
        holes = hinge_holes(frame, st, idx, opt, delta)
    elif opt.hinge == "score":
        score = score_lines(frame, st, idx, opt, delta)
        fold = fold_signs(layout, fs, idx)
    feat = engrave_clearance(opt)
    engrave, glue = glue_marks(fs, first, last, layout.width, feat)
    if opt.labels:
        engrave += node_labels(layout, fs, idx, end, feat)
        label = f"#{fs.id}" + (f".{piece}" if n_pieces > 1 else "")
        engrave += name_label(layout, fs, span, label, feat)
    return Part(
        name=str(fs.id) if n_pieces == 1 else f"{fs.id}.{piece}",
        strip=fs.id,
        piece=piece,
        n_pieces=n_pieces,
        start=start,
        end=end,
        nodes=fs.nodes[first : last + 1],
        stations=st[first : last + 1],
        outer=outer,
        holes=holes,
        score=score,
        engrave=engrave,
        kind=fs.kind,
        radius=fs.radius,
        sigma=layout.sigma,
        hinges=len(idx),
        glue_marks=glue,
        slots=len(notch),
        chord=np.array([frame.point(start, 0.0, 0.0), frame.point(end, 0.0, 0.0)]),
        center=frame.C.copy() if isinstance(frame, ArcFrame) else None,
        sweep=(end - start) / fs.radius if fs.radius else 0.0,
        half_width=delta,
        kerf=opt.kerf,
        fold=fold,
    )


# ---------------------------------------------------------- split decision
def piece_size(layout: Layout, fs: FlatStrip, a: float, b: float) -> tuple[float, float]:
    """Bounding box (chord-horizontal) of the band between stations a and b, kerf included:
    exact for straight and arc bands, 1 % generous for polyline bands."""
    k = layout.options.kerf
    d = layout.width / 2 + k / 2
    if fs.kind == "straight":
        return b - a + k, 2 * d
    if fs.kind == "arc":
        R = float(fs.radius)  # type: ignore[arg-type]
        phi = (b - a) / R + 2 * math.asin(min(1.0, k / 2 / (R - d)))
        ro, ri = R + d, R - d
        if phi <= math.pi:
            return 2 * ro * math.sin(phi / 2), ro - ri * math.cos(phi / 2)
        return 2 * ro, ro - ri * math.cos(phi / 2)
    # polyline: sample the edges at the nodes and ends
    ss = [a, *[float(s) for s in fs.stations if a < s < b], b]
    pts = np.array([fs.frame.point(s, 0.0, y) for s in ss for y in (-d, d)])
    c = pts[-1] - pts[0]
    rot = -math.atan2(c[1], c[0])
    q = pts @ np.array([[math.cos(rot), math.sin(rot)], [-math.sin(rot), math.cos(rot)]])
    ext = q.max(axis=0) - q.min(axis=0)
    return float(ext[0]) * 1.01 + k, float(ext[1]) * 1.01 + k


def _fits(size: tuple[float, float], W: float, H: float) -> bool:
    # a micrometre of slack: the contour's bounding box may round past the estimate
    w, h = size[0] + 1e-3, size[1] + 1e-3
    return (w <= W and h <= H) or (w <= H and h <= W)


def check_spacing(spacing: float) -> None:
    """The gap between parts and to the sheet border must be a number >= 0."""
    if not (spacing >= 0 and math.isfinite(spacing)):
        raise FabricationError(f"spacing must be >= 0, got {spacing}")


def _overlap(layout: Layout, fs: FlatStrip) -> float:
    """The overlap of a split joint (default l / 2), checked against the edge length and
    the hinge features the joint's two piece ends must keep clear of."""
    opt = layout.options
    ov = 0.5 * layout.edge_length if opt.overlap is None else float(opt.overlap)
    if not (0 < ov < layout.edge_length):
        raise FabricationError(
            f"overlap {ov:g} mm must be between 0 and the edge length {layout.edge_length:.4g} mm"
        )
    if ov / 2 < feature_radius(opt) + opt.min_edge_distance:
        raise FabricationError(
            f"strip {fs.id} must be split, but the overlap {ov:g} mm leaves less than "
            f"{opt.min_edge_distance:g} mm between the joint's {opt.hinge} and the piece "
            "ends; use a larger --overlap"
        )
    return ov


def split_plan(
    layout: Layout,
    fs: FlatStrip,
    room: tuple[float, float],
    sheet: tuple[float, float] | None,
    *,
    split: bool = True,
) -> list[Span]:
    """The pieces of ``fs`` that fit ``room`` (the sheet less its border): the whole strip,
    or, greedily, the longest runs of nodes whose piece fits, each ending ``overlap / 2``
    beyond its last node, the next piece starting ``overlap / 2`` before that node."""
    W, H = room
    st = fs.stations
    n = len(st)
    end = fs.length
    if _fits(piece_size(layout, fs, 0.0, end), W, H):
        return [(0, n - 1, 0.0, end)]
    size_text = "" if sheet is None else f"{sheet[0]:g} x {sheet[1]:g} mm"
    if not split:
        size = piece_size(layout, fs, 0.0, end)
        raise FabricationError(
            f"strip {fs.id} ({fs.length:.1f} mm long, {size[0]:.1f} x {size[1]:.1f} mm) "
            f"does not fit on a {size_text} sheet with the spacing; use a larger --sheet or "
            "allow splitting"
        )
    ov = _overlap(layout, fs)
    cuts: list[Span] = []
    first, a = 0, 0.0
    while not _fits(piece_size(layout, fs, a, end), W, H):
        j = first
        while j + 1 < n - 1 and _fits(piece_size(layout, fs, a, float(st[j + 1]) + ov / 2), W, H):
            j += 1
        if j == first:
            raise FabricationError(
                f"strip {fs.id}: not even one edge ({layout.edge_length:.4g} mm) fits on a "
                f"{size_text} sheet"
            )
        cuts.append((first, j, a, float(st[j]) + ov / 2))
        first, a = j, float(st[j]) - ov / 2
    cuts.append((first, n - 1, a, end))
    return cuts


def make_parts(
    layout: Layout,
    sheet: tuple[float, float] | None,
    spacing: float,
    *,
    split: bool = True,
) -> list[Part]:
    """All parts of ``layout``: one per strip, or several for a strip that does not fit
    ``sheet`` (mm) with ``spacing`` to its border (``sheet=None``: never split)."""
    W = H = math.inf
    if sheet is not None:
        check_spacing(spacing)
        W, H = sheet[0] - 2 * spacing, sheet[1] - 2 * spacing
        if W <= 0 or H <= 0:
            raise FabricationError(f"spacing {spacing:g} mm leaves no room on the sheet")
    parts: list[Part] = []
    for fs in layout.strips:
        cuts = split_plan(layout, fs, (W, H), sheet, split=split)
        for p, (f, last, a0, b0) in enumerate(cuts, 1):
            parts.append(make_part(layout, fs, f, last, a0, b0, p, len(cuts)))
        if len(cuts) > 1:
            log.debug("strip %d split into %d pieces", fs.id, len(cuts))
    return parts
