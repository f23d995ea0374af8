"""Writing the photo results: JSON, CSV, the as-built mesh and self-contained HTML pages.

Pictures are drawn with matplotlib (Agg) and embedded as base64 PNGs, so each
HTML file stands alone. Everything is rendered before the first file is
written, and a folder of outputs goes through :class:`solver.io.OutputFolder`
(all files or none, never over an input).
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from solver.io import OutputFolder, cmesh_json

from ..report import dumps
from .errors import PhotoError

if TYPE_CHECKING:
    from .nodes import NodesResult
    from .strips import StripsResult

NODES_FILES = r"^(report\.json|report\.html|nodes\.csv|edges\.csv|as_built\.cmesh\.json)$"
STRIPS_FILES = r"^(strips_report\.json|strips_report\.html|hinges\.csv)$"


def csv_text(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if rows:
        w.writerow(list(rows[0]))
    for r in rows:
        w.writerow(
            [
                ""
                if isinstance(v, float) and not math.isfinite(v)
                else f"{v:.9g}"
                if isinstance(v, float)
                else v
                for v in r.values()
            ]
        )
    return buf.getvalue()


def relative_path(name: str, base: str | os.PathLike[str]) -> str:
    """``name`` (a path as given) relative to the folder ``base``, with ``/`` separators.

    Names that are not paths (``<image 3>``, ``<CMesh>``, ``camera``) stay as they are, and so
    does a path on another drive (Windows), where no relative path exists.
    """
    if not name or name.startswith("<") or name == "camera":
        return name
    try:
        rel = os.path.relpath(os.path.abspath(name), os.path.abspath(base))
    except ValueError:
        return name
    return Path(rel).as_posix()


def nodes_report_paths(report: dict[str, Any], base: str | os.PathLike[str]) -> dict[str, Any]:
    """A copy of the ``photo nodes`` report whose input paths are relative to ``base`` (the
    report's folder): ``scan.path``, ``design.path``, ``photos[].image``, ``scale.camera``."""
    r = dict(report)
    r["scan"] = {**r["scan"], "path": [relative_path(p, base) for p in r["scan"]["path"]]}
    r["design"] = {**r["design"], "path": relative_path(r["design"]["path"], base)}
    r["photos"] = [{**v, "image": relative_path(v["image"], base)} for v in r["photos"]]
    r["paths"] = "relative to this report's folder"
    return r


def strips_report_paths(report: dict[str, Any], base: str | os.PathLike[str]) -> dict[str, Any]:
    """A copy of ``strips_report.json`` whose ``image``, ``strips_dir`` and ``camera`` paths
    are relative to ``base`` (the report's folder)."""
    r = dict(report)
    for key in ("image", "strips_dir", "camera"):
        if isinstance(r.get(key), str):
            r[key] = relative_path(r[key], base)
    r["paths"] = "relative to this report's folder"
    return r


def put(stage: OutputFolder, name: str, data: str | bytes) -> None:
    """Write one output into the staging folder (the folder is committed as a whole)."""
    target = stage.path(name)
    if isinstance(data, str):
        target.write_text(data, encoding="utf-8", newline="\n")
    else:
        target.write_bytes(data)


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(w: float, h: float) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h))


def _page(title: str, body: list[str]) -> str:
    style = (
        "body{font-family:sans-serif;margin:1.5em;max-width:1100px}table{border-collapse:"
        "collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}"
        ".fail{color:#b00;font-weight:bold}.ok{color:#070}img{max-width:100%}"
    )
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title><style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


#: Columns of the HTML tables: (key, header with its unit).
PHOTO_COLUMNS = [
    ("image", "image"),
    ("board_corners", "board corners"),
    ("markers", "markers"),
    ("used", "used"),
    ("rms_px", "rms (px)"),
    ("reason", "reason"),
]
NODE_COLUMNS = [
    ("node", "node"),
    ("found", "found"),
    ("views", "views"),
    ("x", "x (mm)"),
    ("y", "y (mm)"),
    ("z", "z (mm)"),
    ("displacement", "displacement (mm)"),
    ("displacement_normal", "along n (mm)"),
    ("sigma", "sigma (mm)"),
    ("reason", "reason"),
]
HINGE_COLUMNS = [
    ("node", "node"),
    ("design", "design (mm)"),
    ("measured", "measured (mm)"),
    ("deviation", "deviation (mm)"),
    ("pass", "pass"),
    ("feature", "feature"),
]


def _html_table(
    rows: Sequence[dict[str, Any]], cols: Sequence[str | tuple[str, str]], limit: int = 400
) -> str:
    """An HTML table of ``rows``; a column is a key, or (key, header) to name its unit."""
    keys = [c if isinstance(c, str) else c[0] for c in cols]
    heads = [c if isinstance(c, str) else c[1] for c in cols]
    out = ["<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in heads) + "</tr>"]
    for r in rows[:limit]:
        cells = []
        for c in keys:
            v = r.get(c)
            if isinstance(v, float):
                v = "" if not math.isfinite(v) else f"{v:.4g}"
            cells.append(f"<td>{html.escape(str(v if v is not None else ''))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    if len(rows) > limit:
        out.append(f"<p>... {len(rows) - limit} more rows in the CSV file</p>")
    return "\n".join(out)


# ------------------------------------------------------------------ nodes
def nodes_html(res: NodesResult, report: dict[str, Any] | None = None) -> str:
    """The self-contained report page of ``photo nodes`` (``report``: the report to show, by
    default ``res.report``; :func:`write_nodes` passes the one with relative paths)."""
    r = report if report is not None else res.report
    V = res.design.vertices
    f = res.found
    # a picture plane: the design's two main directions
    c = V.mean(axis=0)
    _, _, Vt = np.linalg.svd(V - c, full_matrices=False)
    P = (V - c) @ Vt[:2].T
    fig = _figure(11, 4.2)
    disp_n = np.array([row["displacement_normal"] for row in res.node_table], dtype=float)
    sig = np.array([row["sigma"] for row in res.node_table], dtype=float)
    for k, (vals, title, cmap) in enumerate(
        (
            (disp_n, "height off the design along n, mm", "coolwarm"),
            (sig, "position sigma from the adjustment, mm", "viridis"),
        )
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        E = res.design.edges
        ax.plot(P[E].transpose(2, 1, 0)[0], P[E].transpose(2, 1, 0)[1], color="0.85", lw=0.5)
        sc = ax.scatter(P[f, 0], P[f, 1], c=vals[f], s=18, cmap=cmap)
        ax.scatter(P[~f, 0], P[~f, 1], marker="x", color="k", s=20, label="missing")
        fig.colorbar(sc, ax=ax, shrink=0.8)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    maps = _png(fig)
    fig2 = _figure(11, 3.0)
    ax = fig2.add_subplot(1, 2, 1)
    dev = np.array([e["dev_mean_rel"] for e in res.edge_table if e["found"]])
    ax.hist(dev, bins=30, color="#4a7")
    ax.set_title("edge length / mean - 1", fontsize=9)
    ax = fig2.add_subplot(1, 2, 2)
    ax.hist(res.sphericity_rel, bins=30, color="#47a")
    ax.set_title("star sphericity / l", fontsize=9)
    hists = _png(fig2)
    n = r["nodes"]
    u = r.get("uncertainty", {})
    ue = u.get("edge_length_std_rel", {})
    us = u.get("sphericity_std_rel", {})
    body = [
        "<h1>Node positions from photos</h1>",
        f"<p>{n['found']} of {n['total']} nodes found from {sum(p['used'] for p in r['photos'])} "
        f"of {len(r['photos'])} photos; reprojection rms "
        f"{r['registration']['reprojection_rms_px']:.3f} px; node sigma rms "
        f"{n['sigma']['rms']:.4f} mm (max {n['sigma']['max']:.4f}).</p>",
        "<table><tr><th>number</th><th>measured</th><th>sd (from the covariances)</th>"
        "<th>noise bias</th></tr>"
        f"<tr><td>edge std / l</td><td>{r['edge_length']['std_rel']:.5f}</td>"
        f"<td>{ue.get('sd', math.nan):.5f}</td><td>{ue.get('bias', math.nan):+.5f}</td></tr>"
        f"<tr><td>sphericity std / l</td><td>{r['sphericity']['std_rel']:.5f}</td>"
        f"<td>{us.get('sd', math.nan):.5f}</td><td>{us.get('bias', math.nan):+.5f}</td></tr>"
        "</table>",
        "<ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in r["warnings"]) + "</ul>",
        f"<img src='data:image/png;base64,{maps}'>",
        f"<img src='data:image/png;base64,{hists}'>",
        "<h2>Photos</h2>",
        _html_table(r["photos"], PHOTO_COLUMNS),
        "<h2>Nodes (design frame)</h2>",
        _html_table(res.node_table, NODE_COLUMNS),
    ]
    return _page("fabkit photo nodes", body)


def write_nodes(res: NodesResult, out: Path, inputs: Sequence[Any] = ()) -> list[Path]:
    """report.json, report.html, nodes.csv, edges.csv and as_built.cmesh.json into ``out``."""
    report = nodes_report_paths(res.report, out)
    page = nodes_html(res, report)
    text = dumps(report)
    with OutputFolder(out, inputs=inputs, owned=NODES_FILES, error=PhotoError) as stage:
        put(stage, "report.json", text)
        put(stage, "report.html", page)
        put(stage, "nodes.csv", csv_text(res.node_table))
        put(stage, "edges.csv", csv_text(res.edge_table))
        put(stage, "as_built.cmesh.json", cmesh_json.dumps(res.as_built))
    return [
        out / n
        for n in ("report.json", "report.html", "nodes.csv", "edges.csv", "as_built.cmesh.json")
    ]


# ------------------------------------------------------------------ strips
def strips_figure(res: StripsResult) -> str:
    """The photo on the metric table grid with every matched piece's design outline drawn
    where the piece was measured (green: within tolerance, red: not), base64 PNG."""
    pl = res.plane
    img = np.nan_to_num(pl.image, nan=0.0)
    step = max(1, int(np.ceil(max(img.shape) / 1600)))
    img = img[::step, ::step]
    h, w = pl.image.shape
    x0, x1 = pl.x0, pl.x0 + w * pl.r
    y1, y0 = pl.y0, pl.y0 - h * pl.r
    fig = _figure(11, 11 * (y1 - y0) / max(x1 - x0, 1e-9) + 0.4)
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.97))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, extent=(x0, x1, y0, y1), interpolation="bilinear")
    for ov in res.overlays:
        col = "#0b0" if ov["pass"] else "#e00"
        o = ov["outline"]
        ax.plot(np.r_[o[:, 0], o[:1, 0]], np.r_[o[:, 1], o[:1, 1]], color=col, lw=0.7)
        c = o.mean(axis=0)
        ax.text(c[0], c[1], ov["part"], color=col, fontsize=8, ha="center", va="center")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_axis_off()
    ax.set_title("design outlines (cut contours) over the measured pieces; mm", fontsize=9)
    return _png(fig)


def strips_html(res: StripsResult, report: dict[str, Any] | None = None) -> str:
    """The self-contained report page of ``photo strips`` (``report``: the report to show, by
    default ``res.report``; :func:`write_strips` passes the one with relative paths)."""
    r = report if report is not None else res.report
    rows = []
    for p in r["parts"]:
        rows.append(
            {
                "part": p["part"] or "-",
                "blob": p["blob"],
                "match": (p["match"] or {}).get("by", ""),
                "length (mm)": p["length"].get("measured"),
                "dL (mm)": p["length"].get("deviation"),
                "width (mm)": p["width"].get("measured"),
                "dW (mm)": p["width"].get("deviation"),
                "radius (mm)": p["radius"].get("measured"),
                "dR (mm)": p["radius"].get("deviation"),
                "kerf from width (mm)": (p.get("kerf") or {}).get("from_width"),
                "worst hinge (mm)": max(
                    (
                        abs(h["deviation"])
                        for h in p.get("hinges", [])
                        if h["deviation"] is not None
                    ),
                    default=math.nan,
                ),
                "pass": "yes" if p["pass"] else "NO",
                "reason": p.get("reason") or "",
            }
        )
    cols = list(rows[0]) if rows else []
    s = r["summary"]
    b = r["board"]
    body = [
        "<h1>Cut strips measured against their design</h1>",
        f"<p>{html.escape(r['image'])}: {s['matched']} pieces matched, {s['passed']} within "
        f"{r['tolerance']} mm, {s['failed']} not, {s['unmatched']} unmatched. Plane: "
        f"{html.escape(b['plane_model'])}, {b['mm_per_px']:.4f} mm per pixel "
        f"({b['dpi_equivalent']:.0f} dpi equivalent), board rms {b['homography_rms_mm']:.4f} mm."
        "</p>",
        f"<p class='{'ok' if r['status'] == 'pass' else 'fail'}'>status: {r['status']}</p>",
        f"<img src='data:image/png;base64,{strips_figure(res)}'>",
        "<h2>Pieces</h2>",
        _html_table(rows, cols),
    ]
    for p in r["parts"]:
        if p.get("hinges"):
            body.append(
                f"<h3>piece {html.escape(str(p['part']))}: hinge stations (from the "
                f"middle of the piece; pattern offset {p['stations_offset']:+.3f} mm)</h3>"
            )
            body.append(_html_table(p["hinges"], HINGE_COLUMNS))
    return _page("fabkit photo strips", body)


def hinge_rows(r: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for p in r["parts"]:
        for h in p.get("hinges", []):
            rows.append({"part": p["part"], "strip": p["strip"], **h})
    return rows


def write_strips(res: StripsResult, out: Path, inputs: Sequence[Any] = ()) -> list[Path]:
    """strips_report.json, strips_report.html and hinges.csv into ``out``."""
    report = strips_report_paths(res.report, out)
    page = strips_html(res, report)
    text = dumps(report)
    rows = hinge_rows(report)
    names = ["strips_report.json", "strips_report.html", "hinges.csv"]
    with OutputFolder(out, inputs=inputs, owned=STRIPS_FILES, error=PhotoError) as stage:
        put(stage, names[0], text)
        put(stage, names[1], page)
        put(stage, names[2], csv_text(rows) if rows else "part,strip,node\n")
    return [out / n for n in names]
