"""``report.html`` of a scan analysis: one self-contained page (§6.2).

The page says first whether the model is within tolerance (:mod:`scans.tolerance`)
and lists the 20 worst edges, nodes and stars with their ids and values (mm
and relative to l), then the summary, the pictures and every node, worst first.
Every column header names its unit. Tables sort by a click on a header (a
small inline script; no external resources, so the page opens offline).

Pictures are drawn with matplotlib (Agg, constrained layout, saved with a tight
bounding box so no colour-bar label is cut) and embedded as base64 PNGs (no
Open3D renderer: it needs EGL, REFERENCE.md).
"""

from __future__ import annotations

import base64
import html
import io
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .report import ScanReport
    from .tolerance import ToleranceResult

FloatArray = NDArray[np.float64]

#: The inline table sorter: a click on a header sorts by that column (numbers by the
#: cell's ``data-v``, text otherwise; empty cells last); a second click reverses.
SORT_JS = """
document.querySelectorAll('table.sortable').forEach(function (t) {
  var heads = t.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, i) {
    th.title = 'click to sort';
    th.addEventListener('click', function () {
      var asc = th.getAttribute('aria-sort') !== 'ascending';
      Array.prototype.forEach.call(heads, function (h) { h.removeAttribute('aria-sort'); });
      th.setAttribute('aria-sort', asc ? 'ascending' : 'descending');
      var body = t.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      function key(r) {
        var c = r.cells[i], v = c.getAttribute('data-v');
        if (v === null) { v = c.textContent; }
        if (v === '') { return null; }
        var x = Number(v);
        return isNaN(x) ? v : x;
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null || y === null) { return (x === null) - (y === null); }
        var d = (typeof x === 'number' && typeof y === 'number') ? x - y
          : String(x).localeCompare(String(y));
        return asc ? d : -d;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""

STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:1300px}"
    "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
    "padding:2px 6px;text-align:right;font-size:12px}th{background:#f4f4f4}"
    "table.sortable th{cursor:pointer}table.sortable th:after{content:' \\2195';color:#999}"
    "table.sortable th[aria-sort=ascending]:after{content:' \\2191';color:#000}"
    "table.sortable th[aria-sort=descending]:after{content:' \\2193';color:#000}"
    "td.fail{color:#b00;font-weight:bold}td.pass{color:#070}"
    ".verdict-fail{color:#fff;background:#b00;padding:0 0.4em}"
    ".verdict-pass{color:#fff;background:#070;padding:0 0.4em}"
    ".warn{color:#a60}img{max-width:100%}"
)

#: The node table: (row key, header with its unit).
NODE_COLUMNS = [
    ("node", "node (id)"),
    ("verdict", "tolerance (pass/fail)"),
    ("ratio", "worst / tolerance (ratio)"),
    ("found", "found (0/1)"),
    ("confidence", "confidence (0-1)"),
    ("walls", "walls (count)"),
    ("points", "points (count)"),
    ("displacement", "displacement (mm)"),
    ("displacement_normal", "displacement along the normal (mm)"),
    ("residual", "residual (mm)"),
    ("extent", "extent (relative to the design width)"),
    ("reason", "reason (text)"),
]


# ------------------------------------------------------------------ tables
def _fmt(v: Any, digits: int = 4) -> tuple[str, str | None]:
    """(text, sort key) of a cell; NaN and None are empty."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "", ""
    if isinstance(v, bool):
        return ("pass", "0") if v else ("fail", "1")
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{digits}g}", repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v)), str(int(v))
    return str(v), None


def sortable_table(headers: list[str], rows: list[list[Any]], cls: str = "sortable") -> str:
    """An HTML table whose headers sort it (:data:`SORT_JS`); booleans read pass/fail."""
    out = [f"<table class='{cls}'><thead><tr>"]
    out += [f"<th>{html.escape(h)}</th>" for h in headers]
    out.append("</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>")
        for v in row:
            text, key = _fmt(v)
            attrs = "" if key is None else f" data-v='{html.escape(key)}'"
            if isinstance(v, bool):
                attrs += f" class='{text}'"
            out.append(f"<td{attrs}>{html.escape(text)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _kv_table(d: dict[str, Any]) -> str:
    rows = []
    for k, v in d.items():
        if isinstance(v, float):
            v = f"{v:.6g}"
        rows.append(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>")
    return "<table>" + "".join(rows) + "</table>"


def _ids_text(ids: list[int], limit: int = 200) -> str:
    if not ids:
        return "none"
    more = f" … ({len(ids) - limit} more in report.json)" if len(ids) > limit else ""
    return ", ".join(str(i) for i in ids[:limit]) + more


def tolerance_section(tol: ToleranceResult) -> str:
    """The verdict, the limits, the counts and the worst 20 edges, nodes and stars."""
    d = tol.to_dict()
    l, st = tol.length, d["status"]
    parts = [
        f"<h2 id='tolerance'>Tolerance: <span class='verdict-{st}'>{st.upper()}</span></h2>",
        f"<p>An edge fails when |l<sub>e</sub> &minus; l| / l &gt; {tol.edge_rel:g} "
        f"({tol.edge_rel * l:.4g} mm), a star when |d<sub>v</sub> &minus; mean d| / l &gt; "
        f"{tol.sphericity_rel:g} ({tol.sphericity_rel * l:.4g} mm; d<sub>v</sub> its diameter "
        f"along the normal, §6.2), a node when its star or one of its edges fails; "
        f"l = {l:.6g} mm is the as-built mean edge length. Tolerances: "
        f"{html.escape(tol.source)}. Missing nodes, edges with a missing end and stars that "
        "cannot be measured are neither passed nor failed (unchecked).</p>",
    ]
    counts = [
        [
            item,
            d["checked"][key],
            len(d["failing"][key]),
            d["unchecked"][key],
            lim,
            lim * l,
        ]
        for item, key, lim in (
            ("edges", "edges", tol.edge_rel),
            ("stars", "stars", tol.sphericity_rel),
            ("nodes", "nodes", math.nan),
        )
    ]
    heads = ["items", "checked (count)", "failing (count)", "unchecked (count)",
             "tolerance (relative to l)", "tolerance (mm)"]  # fmt: skip
    parts.append(sortable_table(heads, counts, cls="counts"))
    for key, what in (("edges", "edges"), ("nodes", "nodes"), ("stars", "stars (by node)")):
        parts.append(f"<p>failing {what}: {_ids_text(d['failing'][key])}</p>")
    parts.append(_worst_tables(tol))
    return "".join(parts)


def _worst_tables(tol: ToleranceResult) -> str:
    el, sl = tol.edge_rel, tol.sphericity_rel
    edges = [
        [r["edge"], r["v0"], r["v1"], r["length"], r["dev"], r["dev_rel"],
         abs(r["dev_rel"]) / el, r["pass"]]
        for r in tol.worst_edges()
    ]  # fmt: skip
    nodes = [
        [r["node"], r["ratio"], r["edge_dev_rel"], r["star_dev_rel"], r["pass"]]
        for r in tol.worst_nodes()
    ]
    stars = [
        [r["node"], r["sphericity"], r["sphericity_rel"], r["dev"], r["dev_rel"],
         abs(r["dev_rel"]) / sl, r["pass"]]
        for r in tol.worst_stars()
    ]  # fmt: skip
    n = f"{len(edges)}" if len(edges) < 20 else "20"
    return "".join(
        [
            f"<h3 id='worst-edges'>The {n} worst edges</h3>",
            sortable_table(
                [
                    "edge (id)",
                    "v0 (node id)",
                    "v1 (node id)",
                    "length l_e (mm)",
                    "l_e - l (mm)",
                    "(l_e - l) / l (relative to l)",
                    "|dev| / tolerance (ratio)",
                    "verdict (pass/fail)",
                ],
                edges,
            ),  # fmt: skip
            f"<h3 id='worst-nodes'>The {min(len(nodes), 20)} worst nodes</h3>",
            sortable_table(
                [
                    "node (id)",
                    "worst / tolerance (ratio)",
                    "worst edge |l_e - l| / l (relative to l)",
                    "star |d_v - mean d| / l (relative to l)",
                    "verdict (pass/fail)",
                ],
                nodes,
            ),  # fmt: skip
            f"<h3 id='worst-stars'>The {min(len(stars), 20)} worst stars</h3>",
            sortable_table(
                [
                    "star (node id)",
                    "sphericity d_v (mm)",
                    "d_v / l (relative to l)",
                    "d_v - mean d (mm)",
                    "(d_v - mean d) / l (relative to l)",
                    "|dev| / tolerance (ratio)",
                    "verdict (pass/fail)",
                ],
                stars,
            ),  # fmt: skip
        ]
    )


def node_rows(rep: ScanReport) -> list[list[Any]]:
    """The node table, worst first: checked nodes by their ratio to the tolerance, then
    the found nodes that were not checked, then the missing ones (by id)."""
    tol = rep.tolerance
    per = tol.node_rows() if tol is not None else {}
    rows = []
    for r in rep.node_table:
        t = per.get(int(r["node"]))
        row = dict(r)
        row["verdict"] = None if t is None else t["pass"]
        row["ratio"] = math.nan if t is None else t["ratio"]
        rows.append(row)

    def order(row: dict[str, Any]) -> tuple[int, float, int]:
        rank = 0 if row["verdict"] is not None else (1 if row["found"] else 2)
        return rank, -row["ratio"] if rank == 0 else 0.0, int(row["node"])

    rows.sort(key=order)
    return [[row.get(k) for k, _ in NODE_COLUMNS] for row in rows]


# ------------------------------------------------------------------ pictures
def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight", pad_inches=0.15)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _frame(V: FloatArray) -> tuple[FloatArray, FloatArray]:
    c = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - c, full_matrices=False)
    return c, vt[:2]


def figures(rep: ScanReport) -> list[tuple[str, str]]:
    """(caption, base64 PNG) pairs: histograms, deviation maps, tolerance map, the scan."""
    import matplotlib

    matplotlib.use("Agg")

    out = [("Histograms of the as-built deviations", _histograms(rep))]
    c, axes = _frame(rep.design.vertices)
    out.append(
        ("Deviation maps on the design (projected on its best-fit plane)", _maps(rep, c, axes))
    )
    if rep.tolerance is not None:
        out.append(("Out of tolerance, on the design", _tolerance_map(rep, c, axes)))
    if len(rep.scan_points):
        out.append(("Registration", _registration_picture(rep, c, axes)))
    return out


def _histograms(rep: ScanReport) -> str:
    import matplotlib.pyplot as plt

    r = rep.report
    m = rep.metrics_arrays()
    tol = rep.tolerance
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4), layout="constrained")
    ax[0].hist(m["edge_dev_rel"], bins=40, color="#4477aa")
    ax[0].set_title(f"edge length, std/l {r['edge_length']['std_rel']:.2e}")
    ax[0].set_xlabel("(l_e - l) / l (relative to l)")
    ax[1].hist(m["sphericity_rel"], bins=40, color="#228833")
    ax[1].set_title(f"sphericity, std/l {r['sphericity']['std_rel']:.2e}")
    ax[1].set_xlabel("star diameter d_v / l (relative to l)")
    if tol is not None:
        mean = float(np.mean(m["sphericity_rel"])) if len(m["sphericity_rel"]) else 0.0
        for a, centre, lim in ((ax[0], 0.0, tol.edge_rel), (ax[1], mean, tol.sphericity_rel)):
            for x in (centre - lim, centre + lim):
                a.axvline(x, color="#b00", ls="--", lw=1)
        ax[0].legend(["tolerance"], loc="upper right", fontsize=8)
    d = rep.distances
    lim = float(np.quantile(np.abs(d), 0.99)) if len(d) else 1.0
    ax[2].hist(np.clip(d, -lim, lim), bins=60, color="#aa3377")
    ax[2].set_title(f"scan-to-design distance, rms {r['distance']['rms']:.3g} mm")
    ax[2].set_xlabel("signed distance (mm)")
    for a in ax:
        a.set_ylabel("count")
    return _png(fig)


def _plane_axes(axs: Any) -> None:
    for a in axs:
        a.set_aspect("equal")
        a.autoscale_view()
        a.set_xticks([])
        a.set_yticks([])


def _maps(rep: ScanReport, c: FloatArray, ax2: FloatArray) -> str:
    """Edge-length deviations and node displacements on the design's best-fit plane."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    XY: Any = (rep.design.vertices - c) @ ax2.T  # matplotlib's stubs want sequences
    E = rep.design.edges
    dev = np.array([row["dev_rel"] for row in rep.edge_table])
    ok = np.isfinite(dev)
    fig, axs = plt.subplots(1, 2, figsize=(13, 5.0), layout="constrained")
    vmax = float(np.nanmax(np.abs(dev))) if ok.any() else 1.0
    lc = LineCollection(XY[E[ok]], array=dev[ok], cmap="coolwarm", linewidths=2.2)
    lc.set_clim(-vmax, vmax)
    axs[0].add_collection(lc)
    axs[0].plot(*XY[E[~ok]].transpose(2, 0, 1).reshape(2, -1), color="#bbbbbb", lw=0.5)
    fig.colorbar(lc, ax=axs[0], shrink=0.8, label="(l_built - l_design) / l_design (relative)")
    axs[0].set_title("edge length vs design (grey: not measured)")
    nt = rep.node_table
    found = np.array([row["found"] for row in nt], dtype=bool)
    disp = np.array([row["displacement"] for row in nt])
    axs[1].add_collection(LineCollection(XY[E], colors="#cccccc", linewidths=0.6))
    sc = axs[1].scatter(XY[found, 0], XY[found, 1], c=disp[found], cmap="viridis", s=18)
    axs[1].scatter(XY[~found, 0], XY[~found, 1], marker="x", color="red", s=30, label="missing")
    fig.colorbar(sc, ax=axs[1], shrink=0.8, label="node displacement (mm)")
    axs[1].set_title("node displacement vs design (x: missing)")
    if (~found).any():
        axs[1].legend(loc="lower right")
    _plane_axes(axs)
    return _png(fig)


def _tolerance_map(rep: ScanReport, c: FloatArray, ax2: FloatArray) -> str:
    """Failing edges (red), nodes failing by their star (red rings), missing nodes (x)."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    tol = rep.tolerance
    assert tol is not None
    XY: Any = (rep.design.vertices - c) @ ax2.T
    E = rep.design.edges
    fe, fs, fn = tol.failing_edges, tol.failing_stars, tol.failing_nodes
    found = np.array([row["found"] for row in rep.node_table], dtype=bool)
    fig, a = plt.subplots(figsize=(7.5, 5.5), layout="constrained")
    a.add_collection(LineCollection(XY[E], colors="#bbbbbb", linewidths=0.7))
    if len(fe):
        a.add_collection(LineCollection(XY[E[fe]], colors="#cc0000", linewidths=2.5))
    a.plot([], [], color="#cc0000", lw=2.5, label=f"failing edges ({len(fe)})")
    a.scatter(XY[fn, 0], XY[fn, 1], s=28, color="#cc0000", label=f"failing nodes ({len(fn)})")
    a.scatter(XY[fs, 0], XY[fs, 1], s=110, facecolors="none", edgecolors="#7a0099",
              linewidths=1.5, label=f"failing stars ({len(fs)})")  # fmt: skip
    a.scatter(XY[~found, 0], XY[~found, 1], marker="x", color="#333333", s=30,
              label=f"missing nodes ({int((~found).sum())}, unchecked)")  # fmt: skip
    a.set_title(
        f"tolerance {tol.status}: edge {tol.edge_rel:g} l, sphericity {tol.sphericity_rel:g} l"
    )
    a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    _plane_axes([a])
    return _png(fig)


def _registration_picture(rep: ScanReport, c: FloatArray, ax2: FloatArray) -> str:
    """The registered scan (its colours, at most 40 000 points) over the design."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    XY: Any = (rep.design.vertices - c) @ ax2.T  # matplotlib's stubs want sequences
    E = rep.design.edges
    P = rep.scan_points
    sel = np.random.default_rng(0).choice(len(P), min(len(P), 40_000), replace=False)
    Q = (P[sel] - c) @ ax2.T
    fig, a = plt.subplots(figsize=(6.5, 5.5), layout="constrained")
    col = rep.scan_colors[sel] if rep.scan_colors is not None else "#555555"
    a.scatter(Q[:, 0], Q[:, 1], s=0.3, c=col)
    a.add_collection(LineCollection(XY[E], colors="#dd3333", linewidths=0.5))
    a.set_title("registered scan (scan colours) and the design (red)")
    _plane_axes([a])
    return _png(fig)


# ------------------------------------------------------------------ the page
def _summary(r: dict[str, Any]) -> dict[str, Any]:
    reg = r["registration"]
    return {
        "nodes found (count)": f"{r['nodes']['found']} / {r['nodes']['total']}",
        "edge length mean l (mm)": r["edge_length"]["mean"],
        "edge length std / l (relative to l)": r["edge_length"]["std_rel"],
        "edge length max dev / l (relative to l)": r["edge_length"]["max_dev_rel"],
        "sphericity mean / l (relative to l)": r["sphericity"]["mean_rel"],
        "sphericity std / l (relative to l)": r["sphericity"]["std_rel"],
        "sphericity max / l (relative to l)": r["sphericity"]["max_rel"],
        "angle std (deg)": r["angle"]["std_deg"],
        "node displacement rms (mm)": r["nodes"]["displacement"]["rms"],
        "distance mean / rms / p95 / max (mm)": (
            f"{r['distance']['mean']:.4g} / {r['distance']['rms']:.4g} / "
            f"{r['distance']['p95']:.4g} / {r['distance']['max']:.4g}"
        ),
        "registration fitness (0-1) / rmse (mm) / scale (ratio)": (
            f"{reg['fitness']:.4f} / {reg['rmse']:.4g} / {reg['scale']:.6g}"
        ),
        "coverage (0-1) / ambiguity (fitness, 0-1)": (
            f"{reg['coverage']:.3f} / {reg['ambiguity']:.3f}"
        ),
    }


def render_html(rep: ScanReport) -> str:
    """The report page as one string (embedded PNGs, inline table sorter)."""
    r = rep.report
    figs = figures(rep)
    tol = r.get("tolerance")
    verdict = (
        f"; tolerance <a href='#tolerance'><b>{tol['status']}</b></a>" if tol is not None else ""
    )
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>fabkit scan report</title>",
        f"<style>{STYLE}</style></head><body>",
        "<h1>Scan analysis</h1>",
        f"<p>scan <code>{html.escape(r['scan']['path'])}</code> against design "
        f"<code>{html.escape(r['design']['path'])}</code>; status <b>{r['status']}</b>"
        f"{verdict}; all lengths in {r['units']} (scan units {r['scan_units']['name']}, "
        f"{r['scan_units']['mode']}); l is the as-built mean edge length. Click a column "
        "header to sort a table.</p>",
    ]
    for w in r["warnings"]:
        parts.append(f"<p class='warn'>warning: {html.escape(w)}</p>")
    if rep.tolerance is not None:
        parts.append(tolerance_section(rep.tolerance))
    parts.append("<h2>Summary</h2>")
    parts.append(_kv_table(_summary(r)))
    for cap, png in figs:
        parts.append(f"<h2>{html.escape(cap)}</h2><img src='data:image/png;base64,{png}'>")
    parts.append(
        "<h2 id='nodes'>Nodes</h2><p>Worst first: checked nodes by their worst deviation "
        "over its tolerance, then found nodes with nothing checked, then missing nodes.</p>"
    )
    parts.append(sortable_table([h for _, h in NODE_COLUMNS], node_rows(rep)))
    parts.append(f"<script>{SORT_JS}</script></body></html>\n")
    return "".join(parts)
