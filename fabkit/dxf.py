"""DXF files for laser cutters, and their SVG/PNG previews.

Conventions that every laser program reads the same way:

* DXF R2010 with ``$INSUNITS`` = 4 (mm); no SPLINE, TEXT, HATCH or blocks.
* Layers CUT, SCORE and ENGRAVE, each with an ACI colour and a true colour
  (:data:`DEFAULT_COLORS`, configurable); entities take colour and lineweight
  from their layer.
* Every contour is one closed LWPOLYLINE, arcs as bulges; pin holes are
  CIRCLEs; score lines are LINEs.
* Entity order: engraving, scoring, inner cuts (holes), then the outer
  contours, so no part drops out of the sheet before its holes are cut.
* Byte-identical output for the same input: ezdxf's fixed metadata (GUIDs and
  timestamps), sorted CLASS entries and a fresh document per file, so the
  handles repeat.

ezdxf builds the document (header, tables, layers, objects) and audits it; the
entity records themselves are formatted by :func:`entities_text` (see there).

The previews are drawn from the same placed geometry that goes into the DXF
(arcs exact in SVG) rather than with ``ezdxf.addons.drawing``, which takes
about 60 µs per entity and would dominate the export time of a large mesh.
"""

from __future__ import annotations

import io
import logging
import math
import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.io import atomic_write

from .contour import Contour, bbox, rigid
from .errors import FabricationError
from .nesting import Placement
from .parts import Part

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: layer -> (ACI colour, true colour 0xRRGGBB)
DEFAULT_COLORS: dict[str, tuple[int, int]] = {
    "CUT": (1, 0xFF0000),
    "SCORE": (5, 0x0000FF),
    "ENGRAVE": (7, 0x000000),
    "MOUNTAIN": (6, 0xFF00FF),
    "VALLEY": (4, 0x00C0C0),
}
#: CUT, SCORE and ENGRAVE; score lines that are folds go on MOUNTAIN or VALLEY (seen
#: from the sheet's face-up side, :func:`fabkit.features.fold_signs`); map all three
#: score layers to the laser's scoring operation
LAYERS: tuple[str, ...] = ("CUT", "SCORE", "ENGRAVE", "MOUNTAIN", "VALLEY")
#: the layer of a score line by its fold sign (0 none, +1 mountain, -1 valley)
FOLD_LAYER: dict[int, str] = {0: "SCORE", 1: "MOUNTAIN", -1: "VALLEY"}


def parse_colors(spec: str | None) -> dict[str, tuple[int, int]]:
    """``"CUT=1:ff0000,SCORE=5:0000ff"`` -> colour map (unnamed layers keep the default)."""
    colors = dict(DEFAULT_COLORS)
    if not spec:
        return colors
    for item in spec.split(","):
        name, _, val = item.partition("=")
        name = name.strip().upper()
        aci_s, _, rgb_s = val.partition(":")
        if name not in colors:
            raise FabricationError(
                f"unknown layer {name!r} in the colour map; use {', '.join(LAYERS)}"
            )
        try:
            aci = int(aci_s)
            rgb = int(rgb_s.lstrip("#"), 16) if rgb_s else colors[name][1]
        except ValueError:
            raise FabricationError(
                f"bad colour {item!r}; write LAYER=ACI:RRGGBB, e.g. CUT=1:ff0000"
            ) from None
        if not (1 <= aci <= 255) or not (0 <= rgb <= 0xFFFFFF):
            raise FabricationError(f"colour {item!r} out of range (ACI 1-255, RGB 000000-ffffff)")
        colors[name] = (aci, rgb)
    return colors


@dataclass(frozen=True)
class Placed:
    """The geometry of placed parts, grouped by layer, in sheet coordinates."""

    outers: list[Contour]
    holes: FloatArray  # (h, 3) x, y, r
    score: FloatArray  # (m, 2, 2)
    engrave_pts: FloatArray  # (E, 2) all engraved loops, packed
    engrave_bulge: FloatArray  # (E,)
    engrave_start: NDArray[np.int64]  # (k + 1,) loop i is [start[i], start[i+1])
    names: list[str]
    #: (m,) fold of each score line: +1 mountain, -1 valley, 0 none (default: all 0)
    score_fold: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def folds(self) -> NDArray[np.int64]:
        """The fold sign of every score line ``(m,)`` (0 where none is given)."""
        f = np.zeros(len(self.score), dtype=np.int64)
        f[: len(self.score_fold)] = self.score_fold[: len(f)]
        return f

    @property
    def n_engrave(self) -> int:
        return len(self.engrave_start) - 1

    def engrave(self, i: int) -> Contour:
        a, b = self.engrave_start[i], self.engrave_start[i + 1]
        return Contour(self.engrave_pts[a:b], self.engrave_bulge[a:b])


def place(parts: Sequence[tuple[Part, Placement]]) -> Placed:
    """The geometry of placed ``parts`` in sheet coordinates, grouped by layer (the rigid
    motion of each :class:`~fabkit.nesting.Placement` applied once per part)."""
    outers: list[Contour] = []
    holes: list[FloatArray] = []
    score: list[FloatArray] = []
    fold: list[NDArray[np.int64]] = []
    eng_p: list[FloatArray] = []
    eng_b: list[FloatArray] = []
    sizes: list[int] = []
    names: list[str] = []
    for p, pl in parts:
        sh = (pl.x, pl.y)
        outers.append(p.outer.transformed(pl.rotation, sh))
        c, s = math.cos(pl.rotation), math.sin(pl.rotation)
        if len(p.holes):
            h = p.holes.copy()
            h[:, 0] = c * p.holes[:, 0] - s * p.holes[:, 1] + pl.x
            h[:, 1] = s * p.holes[:, 0] + c * p.holes[:, 1] + pl.y
            holes.append(h)
        if len(p.score):
            q = p.score.reshape(-1, 2)
            r = np.empty_like(q)
            r[:, 0] = c * q[:, 0] - s * q[:, 1] + pl.x
            r[:, 1] = s * q[:, 0] + c * q[:, 1] + pl.y
            score.append(r.reshape(-1, 2, 2))
            f = np.zeros(len(p.score), dtype=np.int64)
            f[: len(p.fold)] = p.fold[: len(f)]
            fold.append(f)
        if p.engrave:
            # one transform for all of a part's engraving
            eng_p.append(rigid(np.concatenate([e.pts for e in p.engrave]), pl.rotation, sh))
            eng_b.append(np.concatenate([e.bulge for e in p.engrave]))
            sizes.extend(len(e.pts) for e in p.engrave)
        names.append(p.name)
    return Placed(
        outers,
        np.concatenate(holes) if holes else np.zeros((0, 3)),
        np.concatenate(score) if score else np.zeros((0, 2, 2)),
        np.concatenate(eng_p) if eng_p else np.zeros((0, 2)),
        np.concatenate(eng_b) if eng_b else np.zeros(0),
        np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64),
        names,
        np.concatenate(fold) if fold else np.zeros(0, dtype=np.int64),
    )


@contextmanager
def _fixed_metadata() -> Iterator[None]:
    import ezdxf

    old = ezdxf.options.write_fixed_meta_data_for_testing
    ezdxf.options.write_fixed_meta_data_for_testing = True
    try:
        yield
    finally:
        ezdxf.options.write_fixed_meta_data_for_testing = old


def _nums(a: FloatArray) -> list[str]:
    """DXF reals for an array: ``repr`` of the value rounded to 1e-9 (exact, short, no
    exponent except below 1e-4, which is then written in fixed point)."""
    out = list(map(repr, np.round(a, 9).tolist()))
    for i, t in enumerate(out):
        if "e" in t:
            out[i] = _num(float(t))
    return out


def _num(x: float) -> str:
    """A DXF real: fixed point, at most 9 decimals, no exponent (every reader parses it)."""
    t = f"{x:.9f}".rstrip("0")
    if t.endswith("."):
        t += "0"
    return "0.0" if t == "-0.0" else t


def entities_text(placed: Placed, first_handle: int, owner: str) -> tuple[str, int]:
    """The ENTITIES section body for ``placed`` and the number of handles used.

    The records are exactly those ezdxf writes for LWPOLYLINE, LINE and CIRCLE in
    R2010 (handle, owner, AcDbEntity layer, then the geometry); formatting them
    here is about 20 times faster than ezdxf's entity objects, which matters
    for meshes with ~10^5 label outlines. Order: engraving, scoring, holes, outer
    contours (inner features before outer contours).
    """
    out: list[str] = []
    h = first_handle

    def head(kind: str, layer: str, sub: str) -> None:
        nonlocal h
        out.append(
            f"  0\n{kind}\n  5\n{h:X}\n330\n{owner}\n100\nAcDbEntity\n  8\n{layer}\n100\n{sub}\n"
        )
        h += 1

    def poly(c: Contour, layer: str) -> None:
        head("LWPOLYLINE", layer, "AcDbPolyline")
        out.append(f" 90\n{len(c.pts)}\n 70\n1\n")
        xs = _nums(c.pts[:, 0])
        ys = _nums(c.pts[:, 1])
        if not c.bulge.any():
            out.append("".join(f" 10\n{x}\n 20\n{y}\n" for x, y in zip(xs, ys, strict=True)))
            return
        bs = _nums(c.bulge)
        out.append(
            "".join(
                f" 10\n{x}\n 20\n{y}\n" + (f" 42\n{b}\n" if b not in ("0.0", "-0.0") else "")
                for x, y, b in zip(xs, ys, bs, strict=True)
            )
        )

    # engraving: format all numbers at once, then cut the strings per loop
    ex = _nums(placed.engrave_pts[:, 0])
    ey = _nums(placed.engrave_pts[:, 1])
    eb = _nums(placed.engrave_bulge) if placed.engrave_bulge.any() else None
    st = placed.engrave_start.tolist()
    for i in range(len(st) - 1):
        a, b = st[i], st[i + 1]
        head("LWPOLYLINE", "ENGRAVE", "AcDbPolyline")
        out.append(f" 90\n{b - a}\n 70\n1\n")
        if eb is None:
            out.append(
                "".join(f" 10\n{x}\n 20\n{y}\n" for x, y in zip(ex[a:b], ey[a:b], strict=True))
            )
        else:
            out.append(
                "".join(
                    f" 10\n{x}\n 20\n{y}\n" + (f" 42\n{w}\n" if w not in ("0.0", "-0.0") else "")
                    for x, y, w in zip(ex[a:b], ey[a:b], eb[a:b], strict=True)
                )
            )
    sv = _nums(placed.score.reshape(-1))
    folds = placed.folds().tolist()
    for k in range(0, len(sv), 4):
        x0, y0, x1, y1 = sv[k : k + 4]
        head("LINE", FOLD_LAYER[folds[k // 4]], "AcDbLine")
        out.append(f" 10\n{x0}\n 20\n{y0}\n 30\n0.0\n 11\n{x1}\n 21\n{y1}\n 31\n0.0\n")
    hv = _nums(placed.holes.reshape(-1))
    for k in range(0, len(hv), 3):
        x, y, r = hv[k : k + 3]
        head("CIRCLE", "CUT", "AcDbCircle")
        out.append(f" 10\n{x}\n 20\n{y}\n 30\n0.0\n 40\n{r}\n")
    for c in placed.outers:
        poly(c, "CUT")
    return "".join(out), h - first_handle


def geometry_extents(placed: Placed) -> tuple[float, float, float, float] | None:
    """The bounding box (xmin, ymin, xmax, ymax) of everything in ``placed`` (arcs of the
    outer contours exact, holes as discs), or None when it is empty."""
    boxes = [bbox(c) for c in placed.outers]
    if len(placed.holes):
        h = placed.holes
        boxes.append(
            (
                float(np.min(h[:, 0] - h[:, 2])),
                float(np.min(h[:, 1] - h[:, 2])),
                float(np.max(h[:, 0] + h[:, 2])),
                float(np.max(h[:, 1] + h[:, 2])),
            )
        )
    for pts in (placed.score.reshape(-1, 2), placed.engrave_pts):
        if len(pts):
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            boxes.append((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    if not boxes:
        return None
    b = np.array(boxes)
    return (float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max()))


def build_document(
    colors: dict[str, tuple[int, int]] | None = None,
    extents: tuple[float, float, float, float] | None = None,
    *,
    limits: tuple[float, float, float, float] | None = None,
) -> Any:
    """An empty ezdxf document (R2010, mm) with the layers CUT, SCORE and ENGRAVE.

    ``extents`` (xmin, ymin, xmax, ymax) go to ``$EXTMIN/$EXTMAX`` (the drawing's real
    extents), ``limits`` to ``$LIMMIN/$LIMMAX`` (the sheet); each defaults to the other.
    """
    import ezdxf
    from ezdxf import colors as ecol
    from ezdxf import units

    cmap = colors or DEFAULT_COLORS
    with _fixed_metadata():
        doc = ezdxf.new("R2010", setup=False, units=units.MM)
    doc.header["$MEASUREMENT"] = 1  # metric
    doc.header["$LUNITS"] = 2  # decimal
    extents = extents or limits
    limits = limits or extents
    if extents is not None and limits is not None:
        # ezdxf copies the header's extents and limits from the modelspace layout on write
        msp = doc.modelspace()
        msp.dxf.extmin = (extents[0], extents[1], 0.0)
        msp.dxf.extmax = (extents[2], extents[3], 0.0)
        msp.dxf.limmin = (limits[0], limits[1])
        msp.dxf.limmax = (limits[2], limits[3])
        doc.header["$EXTMIN"] = (extents[0], extents[1], 0.0)
        doc.header["$EXTMAX"] = (extents[2], extents[3], 0.0)
        doc.header["$LIMMIN"] = (limits[0], limits[1])
        doc.header["$LIMMAX"] = (limits[2], limits[3])
    for name in LAYERS:
        aci, rgb = cmap[name]
        layer = doc.layers.add(name, color=aci)
        layer.rgb = ecol.int2rgb(rgb)
        layer.dxf.lineweight = 0
        layer.dxf.plot = 1
    return doc


def write_dxf(
    path: str | os.PathLike[str],
    placed: Placed,
    colors: dict[str, tuple[int, int]] | None = None,
    extents: tuple[float, float, float, float] | None = None,
) -> Path:
    """Write ``placed`` as a DXF file atomically; raises if ``doc.audit()`` finds errors.

    ``extents`` is the sheet (xmin, ymin, xmax, ymax), written as ``$LIMMIN/$LIMMAX``;
    ``$EXTMIN/$EXTMAX`` are the real extents of the geometry (:func:`geometry_extents`),
    or the sheet for an empty drawing.
    """
    doc = build_document(colors, geometry_extents(placed) or extents, limits=extents)
    auditor = doc.audit()
    if auditor.has_errors:
        msg = "; ".join(str(e.message) for e in auditor.errors[:3])
        raise FabricationError(f"{path}: DXF audit failed: {msg}")
    first = int(str(doc.entitydb.handles), 16)
    owner = doc.modelspace().layout_key
    body, used = entities_text(placed, first, owner)
    doc.entitydb.handles.reset(f"{first + used:X}")  # $HANDSEED after our entities
    # ezdxf adds the CLASS entries of the entity types in use from a set, in hash
    # order: register them now and sort, so the CLASSES section is the same every run
    doc.classes.add_required_classes(doc.dxfversion)
    doc.classes.classes = OrderedDict(sorted(doc.classes.classes.items()))
    buf = io.StringIO()
    with _fixed_metadata():
        doc.write(buf)
    text = buf.getvalue()
    marker = "  0\nSECTION\n  2\nENTITIES\n"
    i = text.index(marker) + len(marker)
    out = Path(path)
    with atomic_write(out, "w") as fh:
        fh.write(text[:i])
        fh.write(body)
        fh.write(text[i:])
    return out


# ------------------------------------------------------------------ previews
def _hex(rgb: int) -> str:
    return f"#{rgb:06x}"


def _svg_path(c: Contour) -> str:
    """SVG path data in micrometres (integers keep the preview small and fast to write)."""
    P = np.round(c.pts * 1000).astype(np.int64).tolist()
    B = c.bulge
    if not B.any():
        return "M" + "L".join(f"{x} {y}" for x, y in P) + "Z"
    n = len(P)
    parts = [f"M{P[0][0]} {P[0][1]}"]
    for i in range(n):
        q = P[(i + 1) % n]
        b = float(B[i])
        if b == 0.0:
            parts.append(f"L{q[0]} {q[1]}")
        else:
            sweep = 4 * math.atan(b)
            chord = math.dist(c.pts[i], c.pts[(i + 1) % n])
            r = 1000 * chord / (2 * abs(math.sin(sweep / 2)))
            large = 1 if abs(sweep) > math.pi else 0
            # y is flipped by the outer transform, so the sweep flag keeps the DXF sense
            sf = 1 if sweep > 0 else 0
            parts.append(f"A{r:.0f} {r:.0f} 0 {large} {sf} {q[0]} {q[1]}")
    parts.append("Z")
    return "".join(parts)


def _svg_packed(placed: Placed) -> str:
    """Path data of all engraved loops (micrometres); loops with arcs take the slow path."""
    P = np.round(placed.engrave_pts * 1000).astype(np.int64)
    pstr = [f"{x} {y}" for x, y in P.tolist()]
    st = placed.engrave_start
    arcs: list[bool] = (
        (np.add.reduceat(np.abs(placed.engrave_bulge), st[:-1]) > 0).tolist() if len(P) else []
    )
    out = []
    stl = st.tolist()
    for i in range(len(stl) - 1):
        a, b = stl[i], stl[i + 1]
        if arcs[i]:
            out.append(_svg_path(placed.engrave(i)))
        else:
            out.append("M" + "L".join(pstr[a:b]) + "Z")
    return "".join(out)


def write_svg(
    path: str | os.PathLike[str],
    placed: Placed,
    width: float,
    height: float,
    colors: dict[str, tuple[int, int]] | None = None,
    title: str = "",
) -> Path:
    """An SVG preview of a sheet in mm (y up as in the DXF).

    The sheet is the SVG page itself (``width``/``height``/``viewBox``, a light grey
    page background by CSS), not a shape: laser programs that import the SVG take
    the page as the document bounds and create no path for it, so nothing cuts the
    sheet outline. Every drawn path is a part's geometry.
    """
    cmap = {**DEFAULT_COLORS, **(colors or {})}
    cut, score, eng, mountain, valley = (_hex(cmap[k][1]) for k in LAYERS)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}mm" height="{height:g}mm" '
        f'viewBox="0 0 {width:g} {height:g}" style="background-color:#f2f2f2">',
        f"<title>{title}</title>",
        f"<desc>sheet {width:g} x {height:g} mm = this page (no outline shape, nothing to cut)"
        "</desc>",
        f'<g transform="matrix(0.001 0 0 -0.001 0 {height:g})" fill="none" stroke-width="150">',
    ]
    if placed.n_engrave:
        d = _svg_packed(placed)
        lines.append(f'<path d="{d}" fill="{eng}" fill-rule="evenodd" stroke="none"/>')
    if len(placed.score):
        sc = np.round(placed.score * 1000).astype(np.int64).reshape(-1, 4)
        folds = placed.folds()
        # origami convention: valley dashed, mountain dash-dot, no fold solid
        for sign, col, dash in (
            (0, score, ""),
            (1, mountain, "1200 500 250 500"),
            (-1, valley, "800 500"),
        ):
            rows = sc[folds == sign].tolist()
            if rows:
                d = "".join(f"M{x0} {y0}L{x1} {y1}" for x0, y0, x1, y1 in rows)
                extra = f' stroke-dasharray="{dash}"' if dash else ""
                lines.append(f'<path class="{FOLD_LAYER[sign]}" d="{d}" stroke="{col}"{extra}/>')
    for x, y, r in np.round(placed.holes * 1000).astype(np.int64).tolist():
        lines.append(f'<circle cx="{x}" cy="{y}" r="{r}" stroke="{cut}"/>')
    if placed.outers:
        d = "".join(_svg_path(c) for c in placed.outers)
        lines.append(f'<path d="{d}" stroke="{cut}"/>')
    lines.append("</g>")
    lines.append("</svg>")
    out = Path(path)
    with atomic_write(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return out


def write_png(
    path: str | os.PathLike[str],
    placed: Placed,
    width: float,
    height: float,
    colors: dict[str, tuple[int, int]] | None = None,
    title: str = "",
    dpi: int = 100,
) -> Path:
    """A PNG preview of a sheet (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PathCollection
    from matplotlib.path import Path as MPath

    cmap = {**DEFAULT_COLORS, **(colors or {})}
    cut, score, eng, mountain, valley = (_hex(cmap[k][1]) for k in LAYERS)
    scale = 10.0 / max(width, height)
    fig = plt.figure(figsize=(width * scale, height * scale + 0.4))
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.98 * height * scale / (height * scale + 0.4)))
    ax.add_patch(
        matplotlib.patches.Rectangle((0, 0), width, height, fill=False, ec="#999999", lw=0.8)
    )
    if placed.n_engrave:
        # one compound path: glyph holes run clockwise, so the nonzero rule leaves them open
        # (arcs of glue marks drawn as chords: under 0.1 mm at preview scale)
        st = placed.engrave_start
        n = placed.n_engrave
        verts = np.insert(placed.engrave_pts, st[1:], placed.engrave_pts[st[:-1]], axis=0)
        codes = np.full(len(verts), MPath.LINETO, dtype=np.uint8)
        ends = st[1:] + np.arange(1, n + 1)
        codes[np.r_[0, ends[:-1]]] = MPath.MOVETO
        codes[ends - 1] = MPath.CLOSEPOLY
        ax.add_collection(
            PathCollection([MPath(verts, codes)], facecolors=eng, edgecolors="none"),
            autolim=False,
        )
    if len(placed.score):
        folds = placed.folds()
        for sign, col, style in (
            (0, score, "solid"),
            (1, mountain, "dashdot"),
            (-1, valley, "dashed"),
        ):
            sel = placed.score[folds == sign]
            if len(sel):
                ax.add_collection(
                    LineCollection(list(sel), colors=col, linewidths=0.4, linestyles=style),
                    autolim=False,
                )
        if np.any(folds):
            title = (title + "; " if title else "") + (
                "folds seen face up: mountain dash-dot, valley dashed"
            )
    if len(placed.holes):
        t = np.linspace(0, 2 * np.pi, 17)
        circ = [
            np.stack([x + r * np.cos(t), y + r * np.sin(t)], axis=1) for x, y, r in placed.holes
        ]
        ax.add_collection(LineCollection(circ, colors=cut, linewidths=0.3), autolim=False)
    if placed.outers:
        # arcs as chords between vertices: the vertices sit at every hinge, so the
        # chord error is l^2 / 8R (under 0.1 mm for the demo), far below a pixel
        rings = [np.vstack([c.pts, c.pts[:1]]) for c in placed.outers]
        ax.add_collection(LineCollection(rings, colors=cut, linewidths=0.5), autolim=False)
    ax.set_xlim(-0.01 * width, 1.01 * width)
    ax.set_ylim(-0.01 * height, 1.01 * height)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=9)
    out = Path(path)
    with atomic_write(out, "wb") as fh:
        fig.savefig(
            fh,
            format="png",
            dpi=dpi,
            metadata={"Software": None},
            pil_kwargs={"compress_level": 1},
        )
    plt.close(fig)
    return out
