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
  timestamps) and a fresh document per file, so the handles repeat.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.io import atomic_write

from .nesting import Placement
from .strips import Contour, FabricationError, Part, polygon

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: layer -> (ACI colour, true colour 0xRRGGBB)
DEFAULT_COLORS: dict[str, tuple[int, int]] = {
    "CUT": (1, 0xFF0000),
    "SCORE": (5, 0x0000FF),
    "ENGRAVE": (7, 0x000000),
}
LAYERS: tuple[str, ...] = ("CUT", "SCORE", "ENGRAVE")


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
    engrave: list[Contour]
    names: list[str]


def place(parts: Sequence[tuple[Part, Placement]]) -> Placed:
    outers: list[Contour] = []
    holes: list[FloatArray] = []
    score: list[FloatArray] = []
    engrave: list[Contour] = []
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
        engrave.extend(e.transformed(pl.rotation, sh) for e in p.engrave)
        names.append(p.name)
    return Placed(
        outers,
        np.concatenate(holes) if holes else np.zeros((0, 3)),
        np.concatenate(score) if score else np.zeros((0, 2, 2)),
        engrave,
        names,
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


def _r(x: float) -> float:
    # round away float noise below a nanometre so reruns and platforms agree
    return round(float(x), 9)


def build_document(placed: Placed, colors: dict[str, tuple[int, int]] | None = None) -> Any:
    """An ezdxf document (R2010, mm) holding ``placed``; see the module doc for the rules."""
    import ezdxf
    from ezdxf import colors as ecol
    from ezdxf import units

    cmap = colors or DEFAULT_COLORS
    with _fixed_metadata():
        doc = ezdxf.new("R2010", setup=False, units=units.MM)
    doc.header["$MEASUREMENT"] = 1  # metric
    doc.header["$LUNITS"] = 2  # decimal
    for name in LAYERS:
        aci, rgb = cmap[name]
        layer = doc.layers.add(name, color=aci)
        layer.rgb = ecol.int2rgb(rgb)
        layer.dxf.lineweight = 0
        layer.dxf.plot = 1
    msp = doc.modelspace()
    for c in placed.engrave:
        msp.add_lwpolyline(
            [(_r(x), _r(y), 0.0, 0.0, _r(b)) for (x, y), b in zip(c.pts, c.bulge, strict=True)],
            format="xyseb",
            close=True,
            dxfattribs={"layer": "ENGRAVE"},
        )
    for (x0, y0), (x1, y1) in placed.score:
        msp.add_line((_r(x0), _r(y0)), (_r(x1), _r(y1)), dxfattribs={"layer": "SCORE"})
    for x, y, r in placed.holes:
        msp.add_circle((_r(x), _r(y)), _r(r), dxfattribs={"layer": "CUT"})
    for c in placed.outers:
        msp.add_lwpolyline(
            [(_r(x), _r(y), 0.0, 0.0, _r(b)) for (x, y), b in zip(c.pts, c.bulge, strict=True)],
            format="xyseb",
            close=True,
            dxfattribs={"layer": "CUT"},
        )
    return doc


def write_dxf(
    path: str | os.PathLike[str],
    placed: Placed,
    colors: dict[str, tuple[int, int]] | None = None,
) -> Path:
    """Write ``placed`` as a DXF file atomically; raises if ``doc.audit()`` finds errors."""
    doc = build_document(placed, colors)
    auditor = doc.audit()
    if auditor.has_errors:
        msg = "; ".join(str(e.message) for e in auditor.errors[:3])
        raise FabricationError(f"{path}: DXF audit failed: {msg}")
    # ezdxf adds the CLASS entries of the entity types in use from a set, in hash
    # order: register them now and sort, so the CLASSES section is the same every run
    doc.classes.add_required_classes(doc.dxfversion)
    doc.classes.classes = OrderedDict(sorted(doc.classes.classes.items()))
    buf = io.StringIO()
    with _fixed_metadata():
        doc.write(buf)
    out = Path(path)
    with atomic_write(out, "w") as fh:
        fh.write(buf.getvalue())
    return out


# ------------------------------------------------------------------ previews
def _hex(rgb: int) -> str:
    return f"#{rgb:06x}"


def _svg_path(c: Contour) -> str:
    P, B = c.pts, c.bulge
    n = len(P)
    parts = [f"M{P[0, 0]:.3f} {P[0, 1]:.3f}"]
    for i in range(n):
        q = P[(i + 1) % n]
        b = float(B[i])
        if b == 0.0:
            parts.append(f"L{q[0]:.3f} {q[1]:.3f}")
        else:
            sweep = 4 * math.atan(b)
            chord = math.dist(P[i], q)
            r = chord / (2 * abs(math.sin(sweep / 2)))
            large = 1 if abs(sweep) > math.pi else 0
            # y is flipped by the outer transform, so the sweep flag keeps the DXF sense
            sf = 1 if sweep > 0 else 0
            parts.append(f"A{r:.3f} {r:.3f} 0 {large} {sf} {q[0]:.3f} {q[1]:.3f}")
    parts.append("Z")
    return "".join(parts)


def write_svg(
    path: str | os.PathLike[str],
    placed: Placed,
    width: float,
    height: float,
    colors: dict[str, tuple[int, int]] | None = None,
    title: str = "",
) -> Path:
    """An SVG preview of a sheet in mm (y up as in the DXF), sheet outline in grey."""
    cmap = colors or DEFAULT_COLORS
    cut, score, eng = (_hex(cmap[k][1]) for k in LAYERS)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}mm" height="{height:g}mm" '
        f'viewBox="0 0 {width:g} {height:g}">',
        f"<title>{title}</title>",
        f'<rect x="0" y="0" width="{width:g}" height="{height:g}" fill="white" stroke="#999999" '
        'stroke-width="0.5"/>',
        f'<g transform="matrix(1 0 0 -1 0 {height:g})" fill="none" stroke-width="0.15">',
    ]
    if placed.engrave:
        d = "".join(_svg_path(c) for c in placed.engrave)
        lines.append(f'<path d="{d}" fill="{eng}" fill-rule="evenodd" stroke="none"/>')
    if len(placed.score):
        d = "".join(f"M{a[0]:.3f} {a[1]:.3f}L{b[0]:.3f} {b[1]:.3f}" for a, b in placed.score)
        lines.append(f'<path d="{d}" stroke="{score}"/>')
    for x, y, r in placed.holes:
        lines.append(f'<circle cx="{x:.3f}" cy="{y:.3f}" r="{r:.3f}" stroke="{cut}"/>')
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
    dpi: int = 150,
) -> Path:
    """A PNG preview of a sheet (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath

    cmap = colors or DEFAULT_COLORS
    cut, score, eng = (_hex(cmap[k][1]) for k in LAYERS)
    scale = 10.0 / max(width, height)
    fig = plt.figure(figsize=(width * scale, height * scale + 0.4))
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.98 * height * scale / (height * scale + 0.4)))
    ax.add_patch(
        matplotlib.patches.Rectangle((0, 0), width, height, fill=False, ec="#999999", lw=0.8)
    )
    if placed.engrave:
        # one compound path: glyph holes run clockwise, so the nonzero rule leaves them open
        loops = [polygon(c, 0.05) for c in placed.engrave]
        verts = np.concatenate([np.vstack([q, q[:1]]) for q in loops])
        codes = np.concatenate(
            [[MPath.MOVETO] + [MPath.LINETO] * (len(q) - 1) + [MPath.CLOSEPOLY] for q in loops]
        )
        ax.add_patch(PathPatch(MPath(verts, codes), facecolor=eng, edgecolor="none"))
    if len(placed.score):
        ax.add_collection(LineCollection(list(placed.score), colors=score, linewidths=0.4))
    if len(placed.holes):
        t = np.linspace(0, 2 * np.pi, 17)
        circ = [
            np.stack([x + r * np.cos(t), y + r * np.sin(t)], axis=1) for x, y, r in placed.holes
        ]
        ax.add_collection(LineCollection(circ, colors=cut, linewidths=0.3))
    if placed.outers:
        ax.add_collection(
            LineCollection(
                [np.vstack([q := polygon(c, 0.1), q[:1]]) for c in placed.outers],
                colors=cut,
                linewidths=0.5,
            )
        )
    ax.set_xlim(-0.01 * width, 1.01 * width)
    ax.set_ylim(-0.01 * height, 1.01 * height)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=9)
    out = Path(path)
    with atomic_write(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return out
