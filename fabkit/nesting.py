"""Cutting strips into sheet-sized pieces and nesting them onto sheets.

* A strip longer than a sheet is split at a hinge with an overlap joint: the
  two pieces both carry the hinge at the split node and overlap by
  ``overlap`` around it (pin or glue them there), or, with ``split=False``,
  it is refused with an error that names the strip.
* Straight bands are packed as rectangles on shelves (first fit, decreasing
  height). Arc bands of one radius are stacked: turned so that their chord is
  horizontal and translated along the symmetry axis by a pitch that provably
  keeps neighbouring annuli at least ``spacing`` apart (:func:`stack_pitch`, about
  ``(2 δ' + spacing) / cos(φ/2)`` for a sweep φ); each stack is then packed
  like a rectangle.

A placement maps part coordinates to sheet coordinates: rotate by
``rotation`` (radians, about the part origin), then translate by ``(x, y)``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .strips import FabricationError, FlatStrip, Layout, Part, bbox, make_part, slot_width

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Placement:
    sheet: int
    x: float
    y: float
    rotation: float

    def to_dict(self) -> dict[str, float | int]:
        return {
            "sheet": self.sheet,
            "x": self.x,
            "y": self.y,
            "rotation_deg": math.degrees(self.rotation),
        }


@dataclass
class Sheet:
    index: int
    width: float
    height: float
    parts: list[tuple[Part, Placement]] = field(default_factory=list)


@dataclass(frozen=True)
class Nesting:
    sheets: list[Sheet]
    placements: dict[str, Placement]
    parts: list[Part]
    width: float
    height: float
    spacing: float


def parse_sheet(text: str) -> tuple[float, float]:
    """``"600x400"`` -> (600.0, 400.0) (mm)."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        w, h = float(parts[0]), float(parts[1])
    except ValueError:
        raise FabricationError(f"sheet size must look like 600x400 (mm), got {text!r}") from None
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        raise FabricationError(f"sheet size must be positive, got {text!r}")
    return (w, h) if w >= h else (h, w)


def _piece_size(layout: Layout, fs: FlatStrip, a: float, b: float) -> tuple[float, float]:
    """Bounding box (chord-horizontal) of the band between stations a and b."""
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


def cut_pieces(
    layout: Layout,
    sheet: tuple[float, float] | None,
    spacing: float,
    *,
    split: bool = True,
) -> list[Part]:
    """All parts: one per strip, or several for a strip that does not fit ``sheet``."""
    opt = layout.options
    ov = 0.5 * layout.edge_length if opt.overlap is None else float(opt.overlap)
    parts: list[Part] = []
    W = H = math.inf
    if sheet is not None:
        W, H = sheet[0] - 2 * spacing, sheet[1] - 2 * spacing
        if W <= 0 or H <= 0:
            raise FabricationError(f"spacing {spacing:g} mm leaves no room on the sheet")
    for fs in layout.strips:
        st = fs.stations
        n = len(st)
        start, end = 0.0, fs.length
        if _fits(_piece_size(layout, fs, start, end), W, H):
            parts.append(make_part(layout, fs, 0, n - 1, start, end, 1, 1))
            continue
        if not split:
            size = _piece_size(layout, fs, start, end)
            raise FabricationError(
                f"strip {fs.id} ({fs.length:.1f} mm long, {size[0]:.1f} x {size[1]:.1f} mm) "
                f"does not fit on a {sheet[0]:g} x {sheet[1]:g} mm sheet "  # type: ignore[index]
                "with the spacing; use a larger --sheet or allow splitting"
            )
        if not (0 < ov < layout.edge_length):
            raise FabricationError(
                f"overlap {ov:g} mm must be between 0 and the edge length "
                f"{layout.edge_length:.4g} mm"
            )
        feat = {"hole": opt.hole_diameter / 2, "slot": slot_width(opt) / 2}.get(opt.hinge, 0.0)
        if ov / 2 < feat + opt.min_edge_distance:
            raise FabricationError(
                f"strip {fs.id} must be split, but the overlap {ov:g} mm leaves less than "
                f"{opt.min_edge_distance:g} mm between the joint's {opt.hinge} and the piece "
                "ends; use a larger --overlap"
            )
        cuts: list[tuple[int, int, float, float]] = []
        first, a = 0, start
        while True:
            if _fits(_piece_size(layout, fs, a, end), W, H):
                cuts.append((first, n - 1, a, end))
                break
            j = first
            while j + 1 < n - 1 and _fits(
                _piece_size(layout, fs, a, float(st[j + 1]) + ov / 2), W, H
            ):
                j += 1
            if j == first:
                raise FabricationError(
                    f"strip {fs.id}: not even one edge ({layout.edge_length:.4g} mm) fits on a "
                    f"{sheet[0]:g} x {sheet[1]:g} mm sheet"  # type: ignore[index]
                )
            cuts.append((first, j, a, float(st[j]) + ov / 2))
            first, a = j, float(st[j]) - ov / 2
        for p, (f, last, a0, b0) in enumerate(cuts, 1):
            parts.append(make_part(layout, fs, f, last, a0, b0, p, len(cuts)))
        log.debug("strip %d split into %d pieces", fs.id, len(cuts))
    return parts


def _orient(part: Part) -> float:
    """Rotation that turns a part chord-horizontal, running left to right, so its labels
    read upright (arcs of one strip arrangement then all bulge the same way)."""
    if part.kind == "straight":
        return 0.0
    a, b = part.chord
    return -math.atan2(b[1] - a[1], b[0] - a[0])


def _rotate(p: np.ndarray, rot: float) -> np.ndarray:
    c, s = math.cos(rot), math.sin(rot)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


_Box = tuple[Part, float, float, float, float, float]


def stack_pitch(R: float, d: float, spacing: float, half_sweep: float, kerf: float) -> float:
    """A shift along the symmetry axis that keeps two congruent arc bands ``spacing`` apart.

    Bands between radii ``R - d`` and ``R + d`` (d = δ + k/2), half sweep ψ of the
    centre line; band B is band A shifted by p towards its bulge (centre C' = C + p e).
    B lies outside the disc of radius ``R - d`` about C', so it is enough that A lies
    in the disc of radius ``R - d - spacing`` about C'. The farthest points of A from
    C' are its outer corners (radius ρ, angle φ from the axis), so p must satisfy
    ``ρ^2 - 2 ρ p cos φ + p^2 <= (R - d - spacing)^2``: p is the smaller root. The
    bound is safe and within about 0.1 mm of the tightest shift for the demo (the
    corners of A pass beside, not under, B's end caps). Returns inf if no shift works
    (a band curved round too far).
    """
    ri, ro = R - d, R + d
    lim = ri - spacing
    p = 0.0
    for rho in (ro, ri):
        phi = half_sweep + math.asin(min(1.0, kerf / 2 / rho))
        if phi >= math.pi / 2:
            return math.inf
        b = rho * math.cos(phi)
        disc = b * b - rho * rho + lim * lim
        if disc < 0:
            return math.inf
        p = max(p, b - math.sqrt(disc))
    return p * (1 + 1e-9) + 1e-9


def _stack(
    stack: list[_Box], layout: Layout, spacing: float
) -> tuple[float, float, list[tuple[Part, float, float, float]]]:
    """Stack arc parts of one radius along their common symmetry axis (:func:`stack_pitch`
    for each neighbouring pair, with the larger of their sweeps)."""
    d = layout.width / 2 + layout.options.kerf / 2
    members = []
    lo, hi, xl, xr = math.inf, -math.inf, math.inf, -math.inf
    y = 0.0
    for m, (p, rot, x0, y0, x1, y1) in enumerate(stack):
        if m:
            half = max(p.sweep, stack[m - 1][0].sweep) / 2
            y += stack_pitch(float(p.radius), d, spacing, half, layout.options.kerf)  # type: ignore[arg-type]
        c = _rotate(p.center, rot)  # type: ignore[arg-type]
        dx, dy = -float(c[0]), y - float(c[1])
        members.append((p, rot, dx, dy))
        lo, hi = min(lo, y0 + dy), max(hi, y1 + dy)
        xl, xr = min(xl, x0 + dx), max(xr, x1 + dx)
    return xr - xl, hi - lo, [(p, r, dx - xl, dy - lo) for p, r, dx, dy in members]


def nest(
    layout: Layout,
    sheet: tuple[float, float] = (600.0, 400.0),
    spacing: float = 5.0,
    *,
    split: bool = True,
) -> Nesting:
    """Split strips to fit ``sheet`` (mm) and place all pieces on as few sheets as the
    shelf heuristic finds, ``spacing`` apart and from the sheet border."""
    if not (spacing >= 0 and math.isfinite(spacing)):
        raise FabricationError(f"spacing must be >= 0, got {spacing}")
    parts = cut_pieces(layout, sheet, spacing, split=split)
    SW, SH = sheet
    W, H = SW - 2 * spacing, SH - 2 * spacing
    # items: (width, height, [(part, rotation, dx, dy)]) with members relative to the item
    items: list[tuple[float, float, list[tuple[Part, float, float, float]]]] = []
    boxes = []
    for p in parts:
        rot = _orient(p)
        x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        boxes.append((p, rot, x0, y0, x1, y1))
    arcs = [b for b in boxes if b[0].kind == "arc"]
    rest = [b for b in boxes if b[0].kind != "arc"]
    for b in rest:
        p, rot, x0, y0, x1, y1 = b
        if x1 - x0 > W + 1e-9 or y1 - y0 > H + 1e-9:  # needs a quarter turn
            rot += math.pi / 2
            x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        items.append((x1 - x0, y1 - y0, [(p, rot, -x0, -y0)]))
    if arcs:
        arcs.sort(key=lambda b: (-b[0].sweep, b[0].strip, b[0].piece))
        stack: list[_Box] = []
        for bx in arcs:
            if stack and _stack([*stack, bx], layout, spacing)[1] > H:
                items.append(_stack(stack, layout, spacing))
                stack = []
            stack.append(bx)
        if stack:
            items.append(_stack(stack, layout, spacing))
    items.sort(key=lambda it: (-it[1], -it[0], it[2][0][0].strip, it[2][0][0].piece))
    sheets: list[Sheet] = []
    shelves: list[list[float]] = []  # per shelf: sheet index, y, height, x used
    heights: list[float] = []  # used height per sheet
    placements: dict[str, Placement] = {}
    for w, h, members in items:
        if w > W + 1e-9 or h > H + 1e-9:
            raise FabricationError(
                f"strip {members[0][0].name} ({w:.1f} x {h:.1f} mm) does not fit on the "
                f"{SW:g} x {SH:g} mm sheet"
            )
        spot = None
        for sh in shelves:
            if h <= sh[2] + 1e-9 and sh[3] + w <= W + 1e-9:
                spot = sh
                break
        if spot is None:
            for si, used in enumerate(heights):
                if used + h <= H + 1e-9:
                    spot = [si, used, h, 0.0]
                    heights[si] = used + h + spacing
                    shelves.append(spot)
                    break
        if spot is None:
            sheets.append(Sheet(len(sheets) + 1, SW, SH))
            heights.append(h + spacing)
            spot = [len(sheets) - 1, 0.0, h, 0.0]
            shelves.append(spot)
        si = int(spot[0])
        ox, oy = spacing + spot[3], spacing + spot[1]
        spot[3] += w + spacing
        for p, rot, dx, dy in members:
            pl = Placement(si + 1, ox + dx, oy + dy, rot)
            sheets[si].parts.append((p, pl))
            placements[p.name] = pl
    for sh_ in sheets:
        sh_.parts.sort(key=lambda t: (t[0].strip, t[0].piece))
    log.info("%d parts on %d sheets of %g x %g mm", len(parts), len(sheets), SW, SH)
    return Nesting(sheets, placements, parts, SW, SH, spacing)


def single(layout: Layout) -> Nesting:
    """No sheet: one part per strip, each on its own 'sheet' (``--per-strip``)."""
    parts = cut_pieces(layout, None, 0.0)
    return _one_each(parts, 5.0)


def _one_each(parts: list[Part], spacing: float) -> Nesting:
    sheets = []
    placements = {}
    for i, p in enumerate(parts):
        rot = _orient(p)
        x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        pl = Placement(i + 1, spacing - x0, spacing - y0, rot)
        sh = Sheet(i + 1, x1 - x0 + 2 * spacing, y1 - y0 + 2 * spacing, [(p, pl)])
        sheets.append(sh)
        placements[p.name] = pl
    return Nesting(sheets, placements, parts, 0.0, 0.0, spacing)
