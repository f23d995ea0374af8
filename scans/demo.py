"""The ``scan`` stage of ``fabkit demo`` (entry point ``fabkit.demo_stages``).

Simulates a scan of the demo model (known deviations of the paper's size,
§6.2: edge std 0.009 l, sphericity std 0.006 l; in metres, with noise,
outliers, holes and a random motion), analyses it and compares with the truth.
"""

from __future__ import annotations

import logging
from pathlib import Path

import solver
from solver import CMesh
from solver.io import write_json

log = logging.getLogger(__name__)


def stage(out_dir: Path, mesh: CMesh) -> list[str]:
    """Write ``out_dir/scan/{scan.ply, truth.json, design.cmesh.json, report.*}``; the summary."""
    from .analysis import analyze
    from .simulate import simulate, write_scan

    d = Path(out_dir) / "scan"
    sim = simulate(mesh, seed=1, points=200_000, units="m")
    scan_path, truth_path = write_scan(sim, d / "scan.ply", d / "truth.json")
    # the design beside the scan, so that the report names it and the analysis can be
    # run again from the folder (fabkit scan analyze scan.ply design.cmesh.json)
    design = solver.write(mesh, d / "design.cmesh.json")
    rep = analyze(scan_path, design, seed=0)
    rep.write(d, inputs=(scan_path, truth_path, design))
    r, t = rep.to_dict(), sim.truth["metrics"]
    comparison = {
        "edge_std_rel": {"measured": r["edge_length"]["std_rel"],
                         "truth": t["edge_length"]["std_rel"]},
        "sphericity_std_rel": {"measured": r["sphericity"]["std_rel"],
                               "truth": t["sphericity"]["std_rel"]},
    }  # fmt: skip
    write_json(d / "truth_vs_measured.json", comparison)
    return [
        f"simulated scan: {len(sim.points)} points in m (noise 0.0025 l, 1 % outliers, "
        f"3 holes, random motion) -> {scan_path}",
        f"registration: fitness {r['registration']['fitness']:.3f}, rmse "
        f"{r['registration']['rmse']:.3f} mm, units detected {r['scan_units']['name']}; "
        f"nodes found {r['nodes']['found']}/{r['nodes']['total']}",
        f"edge std/l {r['edge_length']['std_rel']:.4f} (truth {t['edge_length']['std_rel']:.4f}),"
        f" sphericity std/l {r['sphericity']['std_rel']:.4f} "
        f"(truth {t['sphericity']['std_rel']:.4f})",
        f"report: {d / 'report.html'}",
    ]
