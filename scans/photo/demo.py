"""The ``photo`` stage of ``fabkit demo`` (entry point ``fabkit.demo_stages``): synthetic photos.

Kept to a few seconds, so small images and a small model: the board to
print (PDF and DXF), a calibration from 6 synthetic views (800 x 533), the
nodes of a 6 x 5 version of the demo model from 8 photos (1200 x 800) with a
small board, and, when the ``strips`` stage ran before, two of its cut
strips scanned at 100 dpi beside the board. Each part compares with its truth.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

import solver
from solver import CMesh
from solver.io import atomic_write

log = logging.getLogger(__name__)


def stage(out_dir: Path, mesh: CMesh) -> list[str]:
    """Write ``out_dir/photo/...``; return summary lines."""
    from .board import BoardSpec
    from .calibrate import calibrate, write_calibration
    from .nodes import measure_nodes
    from .printing import board_file
    from .scenes import synthesize_calibration, synthesize_nodes
    from .synth import SynthCamera

    d = Path(out_dir) / "photo"
    d.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []
    spec = BoardSpec()
    for ext in ("pdf", "dxf"):
        _, data = board_file(spec, d / f"board.{ext}")
        with atomic_write(d / f"board.{ext}", "wb") as fh:
            fh.write(data)
    lines.append(f"board to print: {d / 'board.pdf'}, {d / 'board.dxf'} ({spec.describe()})")
    # calibration
    cam = SynthCamera().scaled(800, 533)
    syn = synthesize_calibration(views=6, camera=cam, seed=3, ss=2)
    syn.write(d / "calibration")
    cal = calibrate([d / "calibration" / n for n in syn.names], board=spec)
    write_calibration(cal, d / "camera.json")
    f_err = cal.camera.focal / cam.fx - 1
    lines.append(
        f"calibration: {sum(v.used for v in cal.views)} of 6 views, rms "
        f"{cal.rms_px:.3f} px, focal {cal.camera.focal:.1f} px (truth {cam.fx:.1f}, "
        f"{100 * f_err:+.3f} %) -> {d / 'camera.json'}"
    )
    # nodes of a small model, calibrated camera from above
    small = solver.demo_mesh(rows=6, cols=5)
    design = d / "nodes-design.cmesh.json"
    solver.write(small, design)
    nb = BoardSpec((5, 4), 24.0, 18.0, "5X5_50")
    ncam = SynthCamera().scaled(1200, 800)
    syn = synthesize_nodes(small, views=8, camera=ncam, board=nb, seed=5)
    syn.write(d / "nodes-photos")
    from .camera import Camera

    res = measure_nodes(
        [d / "nodes-photos" / n for n in syn.names],
        design,
        Camera(ncam.size, ncam.matrix, ncam.dist),
        board=nb,
    )
    res.write(d / "nodes", inputs=[design])
    r, t = res.to_dict(), syn.truth["metrics_top"]
    # the reported positions against the truth carried into the report's design frame by the
    # report's own rule (the rigid fit onto the design)
    f = res.found
    truth = res.to_design_frame(np.array(syn.truth["marker_centres"]))
    err = np.linalg.norm(res.positions[f] - truth[f], axis=1)
    lines.append(
        f"nodes: {r['nodes']['found']}/{r['nodes']['total']} from 8 photos, node RMS "
        f"{math.sqrt(float(np.mean(err**2))):.3f} mm vs truth in the report's frame (stated "
        f"{math.sqrt(3) * r['nodes']['sigma']['rms']:.3f} mm: sqrt(3) x sigma rms); "
        f"edge std/l {r['edge_length']['std_rel']:.4f}"
        f" (truth {t['edge_length']['std_rel']:.4f}), sphericity std/l "
        f"{r['sphericity']['std_rel']:.4f} (truth {t['sphericity']['std_rel']:.4f}) -> "
        f"{d / 'nodes' / 'report.html'}"
    )
    lines.extend(_strips(Path(out_dir), d, nb))
    return lines


def _strips(out_dir: Path, d: Path, board: object) -> list[str]:
    """Two pieces of the demo's own strips (when the strips stage wrote them), scanned."""
    from .strip_scenes import synthesize_strips
    from .strips import inspect_strips

    sd = out_dir / "strips"
    if not (sd / "hinges.json").exists():
        return ["strips: skipped (run the strips stage first)"]
    syn = synthesize_strips(sd, parts=["0", "1"], dpi=100.0, board=board, seed=2)  # type: ignore[arg-type]
    syn.write(d / "strips-scan")
    res = inspect_strips(d / "strips-scan" / "strips.png", sd, board=board)  # type: ignore[arg-type]
    res.write(d / "strips", inputs=(d / "strips-scan" / "strips.png",))
    truth = {p["part"]: p for p in syn.truth["parts"]}
    errs = []
    for p in res.to_dict()["parts"]:
        t = truth.get(p["part"] or "")
        if t:
            errs.append(
                (
                    p["part"],
                    p["length"]["measured"] - t["length"],
                    p["radius"]["measured"] / t["radius"] - 1,
                )
            )
    with atomic_write(d / "strips" / "truth_vs_measured.json") as fh:
        json.dump(
            [{"part": n, "length_error": a, "radius_error_rel": b} for n, a, b in errs],
            fh,
            indent=1,
        )
    s = ", ".join(f"#{n}: length {a:+.3f} mm, radius {100 * b:+.3f} %" for n, a, b in errs)
    return [f"strips: 2 pieces scanned at 100 dpi, {s} vs truth -> {d / 'strips'}"]
