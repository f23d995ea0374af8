"""The scan report: :class:`ScanReport`, built from the stage results, and its writers.

:func:`report` is the analysis' last stage: it puts the sections of
:mod:`scans.sections` together into ``report.json`` and the rows of
``nodes.csv``/``edges.csv``. :meth:`ScanReport.write` writes every output
(``report.json``, ``report.html``, ``nodes.csv``, ``edges.csv``,
``as_built.cmesh.json``) at once through :class:`solver.io.OutputFolder`: all of
them or none, never over an input.

The page itself (tables, pictures, the inline table sorter) is
:mod:`scans.report_html`.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh
from solver.io import OutputError, OutputFolder, atomic_write, dumps_strict

from .asbuilt import AsBuiltMetrics
from .nodes import NodeFit
from .register import Registration
from .report_html import render_html
from .sections import edge_table, node_table, report_dict
from .stages import LoadedScan, RecoveredNodes
from .tolerance import DEFAULT_TOLERANCE, ToleranceResult, evaluate

FloatArray = NDArray[np.float64]

#: The files :meth:`ScanReport.write` writes, in the order it lists them.
OUTPUTS = ("report.json", "report.html", "nodes.csv", "edges.csv", "as_built.cmesh.json")
#: The one output :meth:`ScanReport.write` may leave out (no as-built mesh): an earlier
#: run's copy in the folder is removed then.
STALE_MESH = r"^as_built\.cmesh\.json$"


@dataclass(frozen=True)
class ScanReport:
    """The result of :func:`scans.analyze`; :meth:`to_dict` is ``report.json``.

    Attributes
    ----------
    report : dict, the JSON report.
    design : CMesh, the design (mm).
    as_built : CMesh, the as-built central mesh (faces whose nodes were all found with
        certainty), or None when those leave no mesh ``solver.check`` can measure
        (``report.json``'s ``as_built.problem`` says why; as_built.cmesh.json is not
        written).
    nodes : NodeFit, per-node fits in the design frame (after the rigid best fit).
    node_table : list of dict, one row per design node (nodes.csv).
    edge_table : list of dict, one row per design edge (edges.csv).
    distances : (k,) float64 signed cloud-to-design distances, mm (for the histogram).
    scan_points : (k, 3) float64 the registered scan points (design frame, mm).
    scan_colors : (k, 3) float64 their colours, or None.
    sphericity_rel : (s,) float64 the measured stars' diameters / l.
    tolerance : ToleranceResult or None, pass/fail of every edge, star and node
        (:mod:`scans.tolerance`; ``report.json``'s ``tolerance``).
    """

    report: dict[str, Any]
    design: CMesh
    as_built: CMesh | None
    nodes: NodeFit
    node_table: list[dict[str, Any]]
    edge_table: list[dict[str, Any]]
    distances: FloatArray
    scan_points: FloatArray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    scan_colors: FloatArray | None = field(repr=False, default=None)
    sphericity_rel: FloatArray = field(repr=False, default_factory=lambda: np.zeros(0))
    tolerance: ToleranceResult | None = field(repr=False, default=None)

    @property
    def status(self) -> str:
        return str(self.report["status"])

    def metrics_arrays(self) -> dict[str, FloatArray]:
        """Per-edge ``edge_dev_rel`` of the as-built mesh and per-star ``sphericity_rel``.

        The stars are every one whose node and neighbours were found (the
        report's ``sphericity``), a superset of the as-built mesh's closed stars.
        Without an as-built mesh the edges are the measured ones (``edges.csv``'s
        ``found``), relative to their mean.
        """
        if self.as_built is None:
            L = np.array([r["length"] for r in self.edge_table if r["found"]], dtype=np.float64)
            dev = (L - L.mean()) / L.mean() if len(L) else L
            return {"edge_dev_rel": dev, "sphericity_rel": self.sphericity_rel}
        m = solver.check(self.as_built)
        return {"edge_dev_rel": m.edge_dev_rel, "sphericity_rel": self.sphericity_rel}

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready report (what ``report.json`` holds)."""
        return self.report

    def _repr_html_(self) -> str:
        """Jupyter: status, nodes found, edge and sphericity statistics, distances (§6.2)."""
        from solver.display import fmt, html_table, mesh_svg

        r, u = self.report, self.report["units"]
        d = r["distance"]
        rows = [
            ("status", str(r["status"])),
            ("nodes found", f"{r['nodes']['found']} / {r['nodes']['total']}"),
            (
                "edge length",
                f"mean {fmt(r['edge_length']['mean'])} {u}, "
                f"std/l {r['edge_length']['std_rel']:.3e}",
            ),
            (
                "sphericity / l",
                f"mean {r['sphericity']['mean_rel']:.3e}, max {r['sphericity']['max_rel']:.3e}",
            ),
            ("angle std", f"{fmt(r['angle']['std_deg'], 4)} deg"),
            ("distance rms / max", f"{fmt(d['rms'], 4)} / {fmt(d['max'], 4)} {u}"),
        ]
        t = r.get("tolerance")
        if t is not None:
            f = t["failing"]
            rows.append(
                (
                    "tolerance",
                    f"{t['status']} (edge {t['edge_rel']:g} l, sphericity {t['sphericity_rel']:g}"
                    f" l): failing {len(f['edges'])} edges, {len(f['nodes'])} nodes, "
                    f"{len(f['stars'])} stars",
                )
            )
        A = self.as_built
        return html_table("ScanReport", rows, "" if A is None else mesh_svg(A.vertices, A.edges))

    def to_html(self, path: str | os.PathLike[str]) -> Path:
        """Write the self-contained HTML report (embedded PNGs) to ``path``."""
        return write_html(self, Path(path))

    def write(
        self, out_dir: str | os.PathLike[str], inputs: tuple[str | os.PathLike[str], ...] = ()
    ) -> list[Path]:
        """Write report.json, report.html, nodes.csv, edges.csv and as_built.cmesh.json
        (not when there is no as-built mesh, :attr:`as_built` None); returns the paths.

        All of them or none (:class:`solver.io.OutputFolder`); refuses
        (:class:`solver.io.OutputError`) to overwrite any of ``inputs``.
        """
        return write_all(self, Path(out_dir), tuple(Path(p) for p in inputs))


def report(
    loaded: LoadedScan,
    registration: Registration,
    recovered: RecoveredNodes,
    measured: AsBuiltMetrics,
    *,
    seed: int = 0,
    tolerance: tuple[float, float] = DEFAULT_TOLERANCE,
) -> ScanReport:
    """Stage 5: the report of the stages before (``seed`` is the analysis' seed, reported).

    ``tolerance`` is ``(edge_rel, sphericity_rel)`` relative to l: every edge, star and
    node is passed or failed against it (:func:`scans.tolerance.evaluate`).
    """
    tol = evaluate(loaded.model.mesh, measured, tolerance)
    nodes_csv = node_table(recovered.fit, measured)
    edges_csv = edge_table(loaded.model.mesh, measured)
    d = report_dict(loaded, registration, recovered, measured, seed, tolerance=tol.to_dict())
    d["columns"] = csv_units({"nodes.csv": nodes_csv, "edges.csv": edges_csv})
    return ScanReport(
        d,
        loaded.model.mesh,
        measured.as_built,
        recovered.fit,
        nodes_csv,
        edges_csv,
        measured.distances,
        recovered.points,
        loaded.colors,
        measured.sphericity_rel,
        tol,
    )


#: The unit of each CSV column (``report.json``'s ``columns``); the column names stay
#: those of earlier versions. Lengths are mm; ``*_rel`` relative to a length.
COLUMN_UNITS = {
    "node": "id", "edge": "id", "v0": "node id", "v1": "node id",
    "found": "0/1", "uncertain": "0/1", "confidence": "0-1 (a ranking)",
    "walls": "count", "points": "count",
    "x": "mm", "y": "mm", "z": "mm", "design_x": "mm", "design_y": "mm", "design_z": "mm",
    "nx": "unit vector", "ny": "unit vector", "nz": "unit vector",
    "displacement": "mm", "displacement_normal": "mm", "residual": "mm",
    "extent": "relative to the design strip width",
    "length": "mm", "design_length": "mm",
    "dev_rel": "relative to design_length", "dev_mean_rel": "relative to l (as-built mean)",
    "reason": "text",
}  # fmt: skip


def column_unit(name: str) -> str | None:
    """The unit of a CSV column (``sigma_*``: mm), or None when unknown."""
    if name in COLUMN_UNITS:
        return COLUMN_UNITS[name]
    return "mm" if name.startswith("sigma_") else None


def csv_units(tables: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, str | None]]:
    """``{file: {column: unit}}`` of the CSV files (``report.json``'s ``columns``)."""
    return {f: {c: column_unit(c) for c in (rows[0] if rows else {})} for f, rows in tables.items()}


def dumps(report: dict[str, Any]) -> str:
    """``report.json``'s text: strict JSON (NaN as null), indented, with a final newline."""
    return dumps_strict(report) + "\n"


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.9g}" if math.isfinite(v) else ""
    return v


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with atomic_write(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(list(rows[0]))
        for r in rows:
            w.writerow([_cell(v) for v in r.values()])


def write_all(rep: ScanReport, out: Path, inputs: tuple[Path, ...] = ()) -> list[Path]:
    """Write every output into ``out`` (created if needed), all at once or none."""
    # everything that can fail is rendered before the first file is written
    page = render_html(rep)
    text = dumps(rep.report)
    # without an as-built mesh, an earlier run's as_built.cmesh.json is removed (it would
    # not belong to this report), unless it is one of the inputs
    mesh_file = (out / "as_built.cmesh.json").resolve()
    owned = None if any(Path(p).resolve() == mesh_file for p in inputs) else STALE_MESH
    with OutputFolder(out, inputs=inputs, error=OutputError, owned=owned) as folder:
        if rep.as_built is not None:
            solver.write(rep.as_built, folder.path("as_built.cmesh.json"))
        _write_csv(folder.path("nodes.csv"), rep.node_table)
        _write_csv(folder.path("edges.csv"), rep.edge_table)
        folder.write_text("report.html", page)
        folder.write_text("report.json", text)
    skip = () if rep.as_built is not None else ("as_built.cmesh.json",)
    return [out / name for name in OUTPUTS if name not in skip]


def write_html(rep: ScanReport, path: Path) -> Path:
    """Write the self-contained HTML report to ``path`` (atomically)."""
    page = render_html(rep)
    with atomic_write(path) as fh:
        fh.write(page)
    return path
