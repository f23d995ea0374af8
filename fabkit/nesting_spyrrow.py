"""The ``spyrrow`` nesting engine: polygon packing by sparrow, wrapped sheet by sheet.

spyrrow (the Python binding of sparrow, MIT) solves *strip* packing: items in a
strip of fixed height, as narrow as it can. A sheet is a strip of the sheet's
height inside the border; :func:`pack` packs all remaining parts into one strip,
cuts the strip into columns one sheet wide (``spacing`` apart), gives every part
that lies wholly inside a column to that column's sheet, and packs the parts
that straddle a cut again, until none is left.

Parts go to spyrrow as polygons: their outer contour sampled with a chord error
of at most ``TOL`` (:func:`fabkit.contour.polygon`). A sampled convex arc lies
inside the true arc and a sampled concave arc outside, both by at most ``TOL``,
so the true contour lies within ``TOL`` of the polygon: the separation asked of
spyrrow is ``spacing + 2 TOL`` and the strip is ``2 TOL`` lower than the room,
which keeps the real parts ``spacing`` apart and inside the border.

Reproducible bytes: spyrrow runs with one worker thread, the given seed and an
evaluation budget (``max_evaluations``), so its result depends only on the input
and the seed (checked: two runs give identical DXF bytes). The time limit is a
cap only: if it stops a run before the evaluation budget, a warning says the
result may differ from run to run.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

from .contour import bbox, polygon
from .errors import FabricationError

if TYPE_CHECKING:
    from .parts import Part

log = logging.getLogger(__name__)

#: chord error of the polygons given to spyrrow, mm
TOL = 0.2
#: evaluation budget of one spyrrow run (deterministic work, independent of the machine)
EVALUATIONS = 5000
#: rotations spyrrow may give a part (degrees, after turning it chord-horizontal)
ORIENTATIONS = (0.0, 90.0, 180.0, 270.0)


#: a part as spyrrow sees it: (part, rotation to chord-horizontal, box corner, polygon)
_Shape = tuple["Part", float, tuple[float, float], list[tuple[float, float]]]


def _shapes(parts: Sequence[Part], rotations: Sequence[float]) -> dict[str, _Shape]:
    """Each part turned by its rotation, its box corner at the origin, sampled."""
    out: dict[str, _Shape] = {}
    for p, rot in zip(parts, rotations, strict=True):
        c = p.outer.transformed(rot, (0.0, 0.0))
        x0, y0, _, _ = bbox(c)
        poly = polygon(c, TOL)
        pts = [(float(x) - x0, float(y) - y0) for x, y in poly.tolist()]
        out[p.name] = (p, rot, (x0, y0), pts)
    return out


def _solve(
    shapes: dict[str, _Shape], names: list[str], height: float, spacing: float,
    budget: int, seed: int, evaluations: int,
) -> list[tuple[str, float, tuple[float, float]]]:  # fmt: skip
    """One spyrrow run: (name, rotation in degrees, translation) of every part."""
    import spyrrow

    items = [
        spyrrow.Item(n, shapes[n][3], demand=1, allowed_orientations=list(ORIENTATIONS))
        for n in names
    ]
    inst = spyrrow.StripPackingInstance("fabkit", height - 2 * TOL, items)
    cfg = spyrrow.StripPackingConfig(
        min_items_separation=spacing + 2 * TOL,
        total_computation_time=budget,
        seed=seed,
        num_workers=1,
        max_evaluations=evaluations,
    )
    t0 = time.perf_counter()
    try:
        sol = inst.solve(cfg)
    except (ValueError, RuntimeError) as exc:
        raise FabricationError(f"spyrrow could not nest the parts: {exc}") from None
    if time.perf_counter() - t0 >= budget - 0.05:
        log.warning(
            "spyrrow reached its time limit (%d s) before its evaluation budget: "
            "the nesting may differ from run to run",
            budget,
        )
    return [
        (pi.id, float(pi.rotation), (float(pi.translation[0]), float(pi.translation[1])))
        for pi in sol.placed_items
    ]


def _columns(
    shapes: dict[str, _Shape],
    placed: list[tuple[str, float, tuple[float, float]]],
    W: float,
    spacing: float,
) -> tuple[dict[int, list[tuple[Part, float, float, float]]], list[str]]:
    """Cut the strip into columns ``W`` wide, ``spacing`` apart: the parts wholly inside
    each column as (part, x, y, rotation) in sheet coordinates, and the names of the
    parts that straddle a cut."""
    col = W + spacing
    by_col: dict[int, list[tuple[Part, float, float, float]]] = {}
    left = []
    for name, deg, (tx0, ty0) in placed:
        p, rot0, (ox, oy), pts = shapes[name]
        r = math.radians(deg)
        cr, sr = math.cos(r), math.sin(r)
        xs = [cr * x - sr * y + tx0 for x, y in pts]
        j = max(0, math.floor((min(xs) - TOL) / col))
        if max(xs) + TOL > j * col + W + 1e-9 or min(xs) - TOL < j * col - 1e-9:
            left.append(name)
            continue
        # part point q -> R(rot0) q - o (item), -> R(r) . + t (strip), -> column and border
        tx = tx0 - (cr * ox - sr * oy) - j * col + spacing + TOL
        ty = ty0 - (sr * ox + cr * oy) + spacing + TOL
        by_col.setdefault(j, []).append((p, tx, ty, rot0 + r))
    return by_col, left


def pack(
    parts: Sequence[Part],
    sheet: tuple[float, float],
    spacing: float,
    *,
    rotations: Sequence[float] | None = None,
    time_limit: float = 20.0,
    seed: int = 0,
    evaluations: int = EVALUATIONS,
) -> list[list[tuple[Part, float, float, float]]]:
    """Place ``parts`` on sheets of ``sheet`` (mm) with spyrrow, ``spacing`` apart and
    from the border; returns per sheet the parts with their placement ``(x, y,
    rotation)``: rotate by ``rotation`` (radians) about the part origin, then shift.

    ``rotations`` (radians, default 0) turn each part before spyrrow sees it (the
    nester turns arc bands chord-horizontal, :func:`fabkit.nesting.place`); spyrrow
    may add quarter turns. ``time_limit`` (seconds) is shared by the runs (each gets
    what is left, at least one second); ``seed`` and ``evaluations`` make the result
    reproducible.

    Raises
    ------
    FabricationError
        spyrrow is not installed, or it cannot place the parts.
    """
    try:
        import spyrrow  # noqa: F401
    except ImportError:  # pragma: no cover - spyrrow is a dependency
        raise FabricationError("the spyrrow nesting engine needs `pip install spyrrow`") from None
    W, H = sheet[0] - 2 * spacing, sheet[1] - 2 * spacing
    shapes = _shapes(parts, [0.0] * len(parts) if rotations is None else rotations)
    t_end = time.perf_counter() + time_limit
    remaining = [p.name for p in parts]
    sheets: list[list[tuple[Part, float, float, float]]] = []
    while remaining:
        budget = max(1, math.ceil(t_end - time.perf_counter()))
        placed = _solve(shapes, remaining, H, spacing, budget, seed, evaluations)
        by_col, remaining = _columns(shapes, placed, W, spacing)
        if not by_col:
            raise FabricationError("spyrrow placed no part wholly on a sheet")
        sheets += [by_col[j] for j in sorted(by_col)]
    return sheets
