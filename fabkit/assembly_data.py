"""The assembly data of a strip export: ``assembly.json`` and its readable ``assembly.md``.

Counts, cut length, sheet usage, hinges by type, split joints and the strip
schedule (bill of materials) of a :class:`~fabkit.strips.Layout` and its
:class:`~fabkit.nesting.Nesting` (the last stage of the strip pipeline,
:mod:`fabkit.strip_export`). :func:`summary` is the JSON contract;
:func:`markdown` renders it for the workshop.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .contour import area, perimeter
from .nesting import Nesting
from .parts import Part
from .strips import Layout


def _lengths(parts: list[Part]) -> tuple[float, float, float]:
    """Outer cut length, hole cut length and score length of ``parts`` (mm, arcs exact)."""
    cut = sum(perimeter(p.outer) for p in parts)
    hole_len = sum(float(np.sum(2 * math.pi * p.holes[:, 2])) for p in parts)
    score_len = sum(
        float(np.sum(np.linalg.norm(p.score[:, 1] - p.score[:, 0], axis=1))) for p in parts
    )
    return cut, hole_len, score_len


def _sheets(nesting: Nesting, part_area: dict[str, float]) -> list[dict[str, Any]]:
    """Per sheet: size, parts and usage (part area over sheet area, %)."""
    sheets = []
    for sh in nesting.sheets:
        a = sum(part_area[p.name] for p, _ in sh.parts)
        sheets.append(
            {
                "sheet": sh.index,
                "size": [sh.width, sh.height],
                "parts": [p.name for p, _ in sh.parts],
                "usage_percent": round(100 * a / (sh.width * sh.height), 3),
            }
        )
    return sheets


def _joints(parts: list[Part]) -> list[dict[str, Any]]:
    """The overlap joints of split strips: the two pieces, the shared node, the overlap."""
    return [
        {
            "strip": p.strip,
            "pieces": [p.name, f"{p.strip}.{p.piece + 1}"],
            "node": int(p.nodes[-1]),
            "overlap": round(p.end - float(p.stations[-1]), 9) * 2,
        }
        for p in parts
        if p.n_pieces > 1 and p.piece < p.n_pieces
    ]


def _schedule(layout: Layout, parts: list[Part]) -> list[dict[str, Any]]:
    """The strip schedule: family, first and last node, length and pieces of each strip."""
    return [
        {
            "strip": fs.id,
            "family": fs.family,
            "first_node": int(fs.nodes[0]),
            "last_node": int(fs.nodes[-1]),
            "nodes": len(fs.nodes),
            "length": round(fs.length, 6),
            "pieces": [p.name for p in parts if p.strip == fs.id],
        }
        for fs in layout.strips
    ]


def _options(layout: Layout, nesting: Nesting, per_strip: bool) -> dict[str, Any]:
    opt = layout.options
    return {
        "width": layout.width,
        "margin": layout.margin,
        "kerf": opt.kerf,
        "hinge": opt.hinge,
        "hole_diameter": opt.hole_diameter if opt.hinge == "hole" else None,
        "thickness": opt.thickness,
        "glued_direction": opt.glued if layout.mesh.kind == "hex" else None,
        "sheet": None if per_strip else [nesting.width, nesting.height],
        "spacing": nesting.spacing,
        "per_strip": per_strip,
    }


def summary(layout: Layout, nesting: Nesting, per_strip: bool) -> dict[str, Any]:
    """The assembly/BOM data (JSON-ready)."""
    parts = nesting.parts
    cut, hole_len, score_len = _lengths(parts)
    part_area = {p.name: area(p.outer) - float(np.sum(math.pi * p.holes[:, 2] ** 2)) for p in parts}
    total_sheet = sum(sh.width * sh.height for sh in nesting.sheets)
    n_nodes = len({int(v) for fs in layout.strips for v in fs.nodes})
    by_type: dict[str, int] = {layout.options.hinge: n_nodes}
    if layout.mesh.kind == "hex":
        by_type["glue"] = int(sum(int(np.sum(fs.glued)) for fs in layout.strips)) // 2
    out: dict[str, Any] = {
        "units": layout.mesh.units,
        "mesh": {
            "kind": layout.mesh.kind,
            "vertices": layout.mesh.n_vertices,
            "faces": layout.mesh.n_faces,
            "is_cmesh": layout.metrics.is_cmesh,
            "collapse": layout.metrics.collapse,
            "radius": layout.radius,
            "edge_length": layout.edge_length,
        },
        "band": layout.kind,
        "wider_sense": layout.wider_sense,
        "options": _options(layout, nesting, per_strip),
        "strips": len(layout.strips),
        "pieces": len(parts),
        "hinges": n_nodes,
        "hinges_by_type": by_type,
        "features": {
            "pin_holes": int(sum(len(p.holes) for p in parts)),
            "slots": int(sum(p.slots for p in parts)),
            "score_lines": int(sum(len(p.score) for p in parts)),
            "glue_marks": int(sum(p.glue_marks for p in parts)),
        },
        "total_cut_length": round(cut + hole_len, 6),
        "outer_cut_length": round(cut, 6),
        "hole_cut_length": round(hole_len, 6),
        "score_length": round(score_len, 6),
        "sheet_count": len(nesting.sheets),
        "sheet_usage_percent": round(100 * sum(part_area.values()) / total_sheet, 3)
        if total_sheet
        else None,
        "sheets": _sheets(nesting, part_area),
        "nesting": None if per_strip else nesting.summary(),
        "joints": _joints(parts),
        "schedule": _schedule(layout, parts),
    }
    if layout.forced:
        out["deviations"] = layout.metrics.to_dict()
    return out


# ----------------------------------------------------------------- markdown
def _md_warning(a: dict[str, Any]) -> list[str]:
    """The --force warning with the deviations (empty for a C-mesh)."""
    if "deviations" not in a:
        return []
    d = a["deviations"]
    return [
        "> **Warning: not a C-mesh within tolerance** (exported with --force). "
        f"Edge length max dev/l {d['edge_length']['max_dev_rel']:.2e}, "
        f"angle max |dcos| {d['angle']['cos_max_dev']:.2e}, "
        f"sphericity max dev/l {d['sphericity']['max_dev_rel']:.2e}. "
        "The strips are cut as polyline bands; the structure may not collapse.",
        "",
    ]


def _md_summary(a: dict[str, Any]) -> list[str]:
    """The summary table: mesh, band, options, counts, lengths, sheets."""
    u = a["units"]
    o = a["options"]
    m = a["mesh"]
    types = ", ".join(f"{k}: {v}" for k, v in a["hinges_by_type"].items())
    ws = a.get("wider_sense") or {}
    if m["radius"] is not None:
        R = f"{m['radius']:.3f} {u}"
    elif ws.get("radius") is not None:
        R = f"{ws['radius']:.3f} {u} (the strips are arcs of this radius, Lemma 4.1)"
    else:
        R = "infinite (straight collapse)"
    return [
        "## Summary",
        "",
        "| item | value |",
        "|---|---|",
        f"| mesh | {m['kind']}, {m['vertices']} vertices, {m['faces']} faces |",
        f"| edge length l | {m['edge_length']:.4f} {u} |",
        f"| collapse radius R | {R} |",
        f"| band | {a['band']}"
        + (
            f" (hex C-mesh in the wider sense, Lemma 4.1: edge lengths "
            f"{', '.join(f'{x:.4g}' for x in a['wider_sense']['lengths'])} {u})"
            if a.get("wider_sense")
            else ""
        )
        + " |",
        f"| strip width / end margin | {o['width']:.3f} / {o['margin']:.3f} {u} |",
        f"| kerf | {o['kerf']:g} {u} |",
        f"| strips / pieces | {a['strips']} / {a['pieces']} |",
        f"| hinges | {a['hinges']} ({types}) |",
        f"| pin holes / slots / score lines / glue marks | {a['features']['pin_holes']} / "
        f"{a['features']['slots']} / {a['features']['score_lines']} / "
        f"{a['features']['glue_marks']} |",
        f"| total cut length | {a['total_cut_length'] / 1000:.3f} m |",
        f"| score length | {a['score_length'] / 1000:.3f} m |",
        f"| sheets | {a['sheet_count']}"
        + (f" of {o['sheet'][0]:g} x {o['sheet'][1]:g} {u}" if o["sheet"] else " (one per strip)")
        + " |",
        f"| sheet usage | {a['sheet_usage_percent']}% |",
        "",
    ]


def _md_steps(a: dict[str, Any]) -> list[str]:
    """How to assemble: cutting order, labels, joining at the hinges (by hinge style)."""
    u = a["units"]
    o = a["options"]
    lines = [
        "## How to assemble",
        "",
        "1. Cut every sheet: engraving and score lines first, then inner cuts, then the "
        "outer contours (the DXF entity order already does this).",
        "2. Each strip is engraved `#id` near its start, with an arrow pointing along the "
        "strip; each hinge is engraved with its node id, just after the hinge line.",
        "3. At every node, join the strips that carry its id, hinge line on hinge line "
        "(`hinges.json` lists the strips, stations and opening angle of each node).",
    ]
    if o["hinge"] == "hole":
        lines.append(
            f"   Pin or lace them through the {o['hole_diameter']:g} {u} holes on the hinge line."
        )
    elif o["hinge"] == "slot":
        lines.append(
            "   Slide the two strips together: one is slotted from the top, the other from the "
            "bottom."
        )
    else:
        lines.append(
            "   The score line marks the hinge; fold (hex zigzag strips, §4.2.3) or glue a "
            "paper hinge there."
        )
    if a["mesh"]["kind"] == "hex":
        lines.append(
            "4. Glue the strips face to face along the glued edges (marked by two thin bands "
            "along the edges), §4.2.3."
        )
    return lines


def _md_tables(a: dict[str, Any]) -> list[str]:
    """The split joints (if any), the sheets and the strip schedule."""
    u = a["units"]
    lines: list[str] = []
    if a["joints"]:
        lines += [
            "",
            "## Split strips (overlap joints)",
            "",
            "Pieces overlap around the named node; align their hinge features and glue or pin.",
            "",
            "| strip | pieces | node | overlap |",
            "|---|---|---|---|",
        ]
        for j in a["joints"]:
            lines.append(
                f"| {j['strip']} | {' + '.join(j['pieces'])} | {j['node']} | "
                f"{j['overlap']:.2f} {u} |"
            )
    lines += ["", "## Sheets", "", "| sheet | parts | usage |", "|---|---|---|"]
    for s in a["sheets"]:
        names = ", ".join(s["parts"][:12]) + (" ..." if len(s["parts"]) > 12 else "")
        lines.append(f"| {s['sheet']} | {names} | {s['usage_percent']:.1f}% |")
    lines += [
        "",
        "## Strips",
        "",
        "| strip | family | nodes | first - last node | length | pieces |",
        "|---|---|---|---|---|---|",
    ]
    for s in a["schedule"]:
        lines.append(
            f"| {s['strip']} | {s['family']} | {s['nodes']} | {s['first_node']} - "
            f"{s['last_node']} | {s['length']:.2f} {u} | {', '.join(s['pieces'])} |"
        )
    return lines


def markdown(a: dict[str, Any], title: str = "strips") -> str:
    """A readable assembly sheet of the :func:`summary` ``a``."""
    lines = [f"# Assembly: {title}", ""]
    lines += _md_warning(a) + _md_summary(a) + _md_steps(a) + _md_tables(a)
    return "\n".join(lines) + "\n"
