"""Nesting: placing finished parts onto sheets (the fourth stage of the strip pipeline).

The nester only places: the parts come cut, featured, labelled and split from
:func:`fabkit.parts.make_parts`, and a placement never changes their geometry.
(:func:`nest` and :func:`single` run both stages for a layout in one call.)

* Straight bands and polyline bands are packed as rectangles on shelves (first
  fit, decreasing height).
* Arc bands of one radius are stacked: turned so that their chord is horizontal
  and translated along the symmetry axis by a pitch that provably keeps
  neighbouring annuli at least ``spacing`` apart (:func:`stack_pitch`, about
  ``(2 δ' + spacing) / cos(φ/2)`` for a sweep φ); each stack is then packed like
  a rectangle.

A placement maps part coordinates to sheet coordinates: rotate by
``rotation`` (radians, about the part origin), then translate by ``(x, y)``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .contour import area, bbox, rotate
from .errors import FabricationError
from .parts import Part, check_spacing, make_parts
from .strips import Layout

log = logging.getLogger(__name__)

#: nesting engines: ``shelf`` (shelves of rectangles, first fit by decreasing height),
#: ``rect`` (maximal-rectangles bin packing with quarter turns), ``spyrrow`` (polygon
#: strip packing by sparrow, wrapped sheet by sheet) and ``auto`` (the first of these
#: that reaches the area bound, else the fewest sheets)
ENGINES: tuple[str, ...] = ("auto", "shelf", "rect", "spyrrow")
#: default time budget (seconds) of ``auto`` for spyrrow: 0, none (the fast engines only)
DEFAULT_TIME = 0.0
#: the time budget of the ``spyrrow`` engine when none is given, seconds
SPYRROW_TIME = 20.0
#: the time budget of ``fabkit export strips|hinges`` (``--nest-time``), seconds
EXPORT_TIME = 20.0
#: ``auto`` runs spyrrow only when one sheet less needs at most this density (part area
#: over the room of the sheets). spyrrow is slow here (5-20 s a run) and on strongly
#: curved bands seldom beats the rectangles above about 30 % (the pipe C-mesh of
#: notebook 02: 45 % needed, 20 s spent, no sheet saved); the diagonal hex needs 26 %
AUTO_DENSITY = 0.3
#: ``auto`` runs spyrrow only up to this many parts (beyond, its evaluation budget
#: would not reach a good packing within the time budget of an export)
AUTO_POLYGON_PARTS = 120


@dataclass(frozen=True)
class Placement:
    """Where a part goes: ``sheet`` (1-based), then rotate by ``rotation`` and shift."""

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
    """One sheet (mm) and the parts placed on it."""

    index: int
    width: float
    height: float
    parts: list[tuple[Part, Placement]] = field(default_factory=list)


@dataclass(frozen=True)
class Nesting:
    """All parts, their placements by part name, and the sheets they fill."""

    sheets: list[Sheet]
    placements: dict[str, Placement]
    parts: list[Part]
    width: float
    height: float
    spacing: float
    engine: str = "shelf"
    tried: tuple[str, ...] = ()
    time_s: float = 0.0
    bound: int = 0

    time_limit: float = 0.0
    seed: int = 0

    def summary(self) -> dict[str, Any]:
        """The ``nesting`` key of ``assembly.json``: the engine whose result was kept, the
        engines tried, the sheet count, the area bound, the usage (%), spyrrow's time
        budget and seed. The time taken (:attr:`time_s`) is logged, not written, so that
        reruns stay byte-identical."""
        total = sum(sh.width * sh.height for sh in self.sheets)
        used = sum(part_area(p) for p in self.parts)
        return {
            "engine": self.engine,
            "tried": list(self.tried),
            "sheets": len(self.sheets),
            "area_bound_sheets": self.bound,
            "usage": round(100 * used / total, 3) if total else None,
            "time_limit_s": self.time_limit,
            "seed": self.seed,
        }


def part_area(p: Part) -> float:
    """The material area of a part: its outer contour less its pin holes (mm^2)."""
    return area(p.outer) - float(np.sum(math.pi * p.holes[:, 2] ** 2))


def sheet_bound(parts: Sequence[Part], sheet: tuple[float, float], spacing: float) -> int:
    """A lower bound on the number of sheets: the parts' area over the sheet's area inside
    the border, rounded up (at least 1 for a non-empty list)."""
    if not parts:
        return 0
    W, H = sheet[0] - 2 * spacing, sheet[1] - 2 * spacing
    return max(1, math.ceil(sum(area(p.outer) for p in parts) / (W * H) - 1e-9))


#: a part turned chord-horizontal: (part, rotation, xmin, ymin, xmax, ymax)
_Box = tuple[Part, float, float, float, float, float]
#: a rectangle to pack: (width, height, [(part, rotation, dx, dy)]) relative to the item
_Item = tuple[float, float, list[tuple[Part, float, float, float]]]


def check_time_limit(time_limit: float) -> None:
    """FabricationError unless ``time_limit`` (the nesting budget, s) is finite and >= 0."""
    if not (time_limit >= 0 and math.isfinite(time_limit)):
        raise FabricationError(f"nesting time must be a number of seconds >= 0, got {time_limit}")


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


def _orient(part: Part) -> float:
    """Rotation that turns a part chord-horizontal, running left to right, so its labels
    read upright (arcs of one strip arrangement then all bulge the same way)."""
    if part.kind == "straight":
        return 0.0
    a, b = part.chord
    return -math.atan2(b[1] - a[1], b[0] - a[0])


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


def _stack(stack: list[_Box], spacing: float) -> _Item:
    """Stack arc parts of one radius along their common symmetry axis (:func:`stack_pitch`
    for each neighbouring pair, with the larger of their sweeps)."""
    members = []
    lo, hi, xl, xr = math.inf, -math.inf, math.inf, -math.inf
    y = 0.0
    for m, (p, rot, x0, y0, x1, y1) in enumerate(stack):
        if m:
            half = max(p.sweep, stack[m - 1][0].sweep) / 2
            d = p.half_width + p.kerf / 2
            y += stack_pitch(float(p.radius), d, spacing, half, p.kerf)  # type: ignore[arg-type]
        c = rotate(p.center, rot)  # type: ignore[arg-type]
        dx, dy = -float(c[0]), y - float(c[1])
        members.append((p, rot, dx, dy))
        lo, hi = min(lo, y0 + dy), max(hi, y1 + dy)
        xl, xr = min(xl, x0 + dx), max(xr, x1 + dx)
    return xr - xl, hi - lo, [(p, r, dx - xl, dy - lo) for p, r, dx, dy in members]


def _items(parts: Sequence[Part], W: float, H: float, spacing: float) -> list[_Item]:
    """The rectangles to pack, largest first: one per non-arc part (turned a quarter when
    it fits only so) and one per stack of arc parts no taller than ``H``."""
    items: list[_Item] = []
    boxes: list[_Box] = []
    for p in parts:
        rot = _orient(p)
        x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        boxes.append((p, rot, x0, y0, x1, y1))
    arcs = [b for b in boxes if b[0].kind == "arc"]
    for p, rot, x0, y0, x1, y1 in (b for b in boxes if b[0].kind != "arc"):
        if x1 - x0 > W + 1e-9 or y1 - y0 > H + 1e-9:  # needs a quarter turn
            rot += math.pi / 2
            x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        items.append((x1 - x0, y1 - y0, [(p, rot, -x0, -y0)]))
    arcs.sort(key=lambda b: (-b[0].sweep, b[0].strip, b[0].piece))
    stack: list[_Box] = []
    for bx in arcs:
        if stack and _stack([*stack, bx], spacing)[1] > H:
            items.append(_stack(stack, spacing))
            stack = []
        stack.append(bx)
    if stack:
        items.append(_stack(stack, spacing))
    items.sort(key=lambda it: (-it[1], -it[0], it[2][0][0].strip, it[2][0][0].piece))
    return items


def _shelf_for(
    shelves: list[list[float]],
    heights: list[float],
    w: float,
    h: float,
    W: float,
    H: float,
    spacing: float,
) -> list[float] | None:
    """First fit: a shelf with room for ``w x h``, else a new shelf on the first sheet with
    room for it (None: a new sheet is needed)."""
    for sh in shelves:
        if h <= sh[2] + 1e-9 and sh[3] + w <= W + 1e-9:
            return sh
    for si, used in enumerate(heights):
        if used + h <= H + 1e-9:
            spot = [si, used, h, 0.0]
            heights[si] = used + h + spacing
            shelves.append(spot)
            return spot
    return None


def _turned(item: _Item) -> _Item:
    """The item turned a quarter counter-clockwise: (x, y) -> (h - y, x)."""
    w, h, members = item
    return h, w, [(p, rot + math.pi / 2, h - dy, dx) for p, rot, dx, dy in members]


class _Bin:
    """Free space of one sheet for maximal-rectangles packing (Jylanki 2010, MAXRECTS).

    Coordinates are those of the room inside the border grown by the spacing, so a
    rectangle ``w x h`` is stored as ``(w + s) x (h + s)`` and neighbours keep ``s``.
    """

    def __init__(self, W: float, H: float) -> None:
        self.free: list[tuple[float, float, float, float]] = [(0.0, 0.0, W, H)]

    def best(self, w: float, h: float) -> tuple[float, float, float, float] | None:
        """Best short side fit: (short leftover, long leftover, y, x) or None."""
        out = None
        for x, y, fw, fh in self.free:
            if w <= fw + 1e-9 and h <= fh + 1e-9:
                key = (min(fw - w, fh - h), max(fw - w, fh - h), y, x)
                if out is None or key < out:
                    out = key
        return out

    def take(self, x: float, y: float, w: float, h: float) -> None:
        """Remove the rectangle from the free space and keep only maximal free rectangles."""
        new: list[tuple[float, float, float, float]] = []
        for f in self.free:
            fx, fy, fw, fh = f
            if (
                x >= fx + fw - 1e-9
                or x + w <= fx + 1e-9
                or y >= fy + fh - 1e-9
                or y + h <= fy + 1e-9
            ):
                new.append(f)
                continue
            if x > fx + 1e-9:
                new.append((fx, fy, x - fx, fh))
            if x + w < fx + fw - 1e-9:
                new.append((x + w, fy, fx + fw - x - w, fh))
            if y > fy + 1e-9:
                new.append((fx, fy, fw, y - fy))
            if y + h < fy + fh - 1e-9:
                new.append((fx, y + h, fw, fy + fh - y - h))
        new = list(dict.fromkeys(new))
        self.free = [
            a
            for i, a in enumerate(new)
            if not any(
                j != i
                and b[0] <= a[0] + 1e-9
                and b[1] <= a[1] + 1e-9
                and a[0] + a[2] <= b[0] + b[2] + 1e-9
                and a[1] + a[3] <= b[1] + b[3] + 1e-9
                and (b != a or j < i)
                for j, b in enumerate(new)
            )
        ]


def _maxrects(
    items: list[_Item], SW: float, SH: float, spacing: float
) -> list[list[tuple[Part, Placement]]]:
    """The ``rect`` engine: maximal-rectangles bin packing of the items (stacks and
    rectangles), each as is or turned a quarter, best short side fit, first sheet that
    takes it; items by decreasing area."""
    s = spacing
    W, H = SW - 2 * s, SH - 2 * s
    bins: list[_Bin] = []
    sheets: list[list[tuple[Part, Placement]]] = []
    order = sorted(
        items,
        key=lambda it: (-it[0] * it[1], -max(it[0], it[1]), it[2][0][0].strip, it[2][0][0].piece),
    )
    for item in order:
        choices = [item, _turned(item)]
        spot = None
        for bi, b in enumerate([*bins, None]):
            if b is None:
                b = _Bin(W + s, H + s)
                bins.append(b)
                sheets.append([])
            fits = []
            for k, c in enumerate(choices):
                f = b.best(c[0] + s, c[1] + s)
                if f is not None:
                    fits.append((f, k))
            if fits:
                f, k = min(fits)
                spot = (bi, f[3], f[2], choices[k])
                break
        assert spot is not None  # every item fits an empty sheet (_check_items)
        bi, x, y, (w, h, members) = spot
        bins[bi].take(x, y, w + s, h + s)
        for p, rot, dx, dy in members:
            sheets[bi].append((p, Placement(bi + 1, s + x + dx, s + y + dy, rot)))
    return sheets


def _shelf(
    items: list[_Item], SW: float, SH: float, spacing: float
) -> list[list[tuple[Part, Placement]]]:
    """Today's shelf packer: first fit by decreasing height (the ``shelf`` engine)."""
    W, H = SW - 2 * spacing, SH - 2 * spacing
    sheets: list[list[tuple[Part, Placement]]] = []
    shelves: list[list[float]] = []  # per shelf: sheet index, y, height, x used
    heights: list[float] = []  # used height per sheet
    for w, h, members in items:
        spot = _shelf_for(shelves, heights, w, h, W, H, spacing)
        if spot is None:
            sheets.append([])
            heights.append(h + spacing)
            spot = [len(sheets) - 1, 0.0, h, 0.0]
            shelves.append(spot)
        si = int(spot[0])
        ox, oy = spacing + spot[3], spacing + spot[1]
        spot[3] += w + spacing
        for p, rot, dx, dy in members:
            sheets[si].append((p, Placement(si + 1, ox + dx, oy + dy, rot)))
    return sheets


def _check_items(items: list[_Item], SW: float, SH: float, spacing: float) -> None:
    W, H = SW - 2 * spacing, SH - 2 * spacing
    for w, h, members in items:
        if w > W + 1e-9 or h > H + 1e-9:
            raise FabricationError(
                f"strip {members[0][0].name} ({w:.1f} x {h:.1f} mm) does not fit on the "
                f"{SW:g} x {SH:g} mm sheet"
            )


def _run(
    name: str,
    items: list[_Item],
    parts: Sequence[Part],
    sheet: tuple[float, float],
    spacing: float,
    time_limit: float,
    seed: int,
) -> list[list[tuple[Part, Placement]]]:
    """One engine's placements, per sheet."""
    if name == "shelf":
        return _shelf(items, sheet[0], sheet[1], spacing)
    if name == "rect":
        return _maxrects(items, sheet[0], sheet[1], spacing)
    from .nesting_spyrrow import pack

    rots = [_orient(p) for p in parts]
    raw = pack(parts, sheet, spacing, rotations=rots, time_limit=time_limit, seed=seed)
    return [[(p, Placement(k, x, y, r)) for p, x, y, r in ps] for k, ps in enumerate(raw, 1)]


def _auto_polygons(
    parts: Sequence[Part], time_limit: float, sheets: int, room: tuple[float, float]
) -> bool:
    """Whether ``auto`` goes on to spyrrow: only with a time budget, few enough parts,
    and when saving one of ``sheets`` needs a density of at most :data:`AUTO_DENSITY`."""
    if time_limit <= 0:
        log.info("auto nesting: no time budget for spyrrow (--nest-time)")
        return False
    if len(parts) > AUTO_POLYGON_PARTS:
        log.info("auto nesting: %d parts, more than spyrrow runs on in auto", len(parts))
        return False
    need = sum(area(p.outer) for p in parts) / (max(1, sheets - 1) * room[0] * room[1])
    if need > AUTO_DENSITY:
        log.info("auto nesting: one sheet less needs a density of %.0f %%", 100 * need)
        return False
    return True


def place(
    parts: Sequence[Part],
    sheet: tuple[float, float] = (600.0, 400.0),
    spacing: float = 5.0,
    *,
    engine: str = "auto",
    time_limit: float = DEFAULT_TIME,
    seed: int = 0,
) -> Nesting:
    """Place finished ``parts`` on sheets of ``sheet`` (mm), ``spacing`` apart and from the
    sheet border.

    Parameters
    ----------
    parts : the finished parts (:func:`fabkit.parts.make_parts`).
    sheet : (width, height) in mm.
    spacing : gap between parts and to the sheet border, mm.
    engine : ``"auto"`` (default), ``"shelf"``, ``"rect"`` or ``"spyrrow"`` (see
        :data:`ENGINES`). ``auto`` runs the shelf packer, then the rectangle bin
        packer, and stops at the first that reaches the area bound
        (:func:`sheet_bound`); otherwise, given a ``time_limit`` and at most
        :data:`AUTO_POLYGON_PARTS` parts, it runs spyrrow sheet by sheet; it keeps
        whichever result has the fewest sheets (never more than ``shelf``).
    time_limit : seconds for spyrrow (whole run; each sheet gets what is left, at
        least one second). 0 (default): ``auto`` stops after the fast engines and
        ``spyrrow`` takes :data:`SPYRROW_TIME`.
    seed : spyrrow's random seed (with one worker thread and an evaluation budget the
        result depends only on the seed, see :func:`fabkit.nesting_spyrrow.pack`).

    Returns
    -------
    Nesting
        With ``engine`` (the one whose result was kept), ``tried`` and ``time_s``.
    """
    check_spacing(spacing)
    if engine not in ENGINES:
        raise FabricationError(
            f"nesting engine must be one of {', '.join(ENGINES)}, got {engine!r}"
        )
    check_time_limit(time_limit)
    SW, SH = sheet
    W, H = SW - 2 * spacing, SH - 2 * spacing
    t0 = time.perf_counter()
    items = _items(parts, W, H, spacing)
    _check_items(items, SW, SH, spacing)
    bound = sheet_bound(parts, sheet, spacing)
    tried: list[str] = []
    best: list[list[tuple[Part, Placement]]] | None = None
    used = engine
    for name in ("shelf", "rect", "spyrrow"):
        if engine not in ("auto", name):
            continue
        if name == "spyrrow" and engine == "auto":
            if not _auto_polygons(parts, time_limit, len(best or []), (W, H)):
                break
        left = max(1.0, (time_limit or SPYRROW_TIME) - (time.perf_counter() - t0))
        result = _run(name, items, parts, sheet, spacing, left, seed)
        tried.append(name)
        log.debug("nesting engine %s: %d sheets (bound %d)", name, len(result), bound)
        if best is None or len(result) < len(best):
            best, used = result, name
        if len(best) <= bound:
            break
    assert best is not None
    sheets = [
        Sheet(i + 1, SW, SH, sorted(ps, key=lambda t: (t[0].strip, t[0].piece)))
        for i, ps in enumerate(best)
    ]
    placements = {p.name: pl for sh_ in sheets for p, pl in sh_.parts}
    dt = time.perf_counter() - t0
    log.info(
        "%d parts on %d sheets of %g x %g mm (%s nester, area bound %d, %.2f s)",
        len(parts), len(sheets), SW, SH, used, bound, dt,
    )  # fmt: skip
    return Nesting(
        sheets, placements, list(parts), SW, SH, spacing, used, tuple(tried), dt, bound,
        time_limit, seed,
    )  # fmt: skip


def place_each(parts: Sequence[Part], spacing: float = 5.0) -> Nesting:
    """Each part on its own 'sheet', its bounding box plus ``spacing`` (``--per-strip``)."""
    sheets = []
    placements = {}
    for i, p in enumerate(parts):
        rot = _orient(p)
        x0, y0, x1, y1 = bbox(p.outer.transformed(rot, (0.0, 0.0)))
        pl = Placement(i + 1, spacing - x0, spacing - y0, rot)
        sh = Sheet(i + 1, x1 - x0 + 2 * spacing, y1 - y0 + 2 * spacing, [(p, pl)])
        sheets.append(sh)
        placements[p.name] = pl
    return Nesting(sheets, placements, list(parts), 0.0, 0.0, spacing)


def nest(
    layout: Layout,
    sheet: tuple[float, float] = (600.0, 400.0),
    spacing: float = 5.0,
    *,
    split: bool = True,
    engine: str = "auto",
    time_limit: float = DEFAULT_TIME,
    seed: int = 0,
) -> Nesting:
    """The parts of ``layout`` (:func:`fabkit.parts.make_parts`: split to fit ``sheet``),
    placed on sheets (:func:`place`, with its ``engine``, ``time_limit`` and ``seed``)."""
    parts = make_parts(layout, sheet, spacing, split=split)
    return place(parts, sheet, spacing, engine=engine, time_limit=time_limit, seed=seed)


def single(layout: Layout) -> Nesting:
    """No sheet: one part per strip, each on its own 'sheet' (``--per-strip``)."""
    return place_each(make_parts(layout, None, 0.0))
