"""Demo stage ``panels``: spherical panels and supports of the example mesh (§6.1)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ...panel_cad import export_panels
from ...panels import panel_geometry


def stage(out: Path, mesh: Any) -> list[str]:
    """``fabkit demo`` stage: spherical panels and supports of the example mesh (§6.1)."""
    geo = panel_geometry(mesh, parity=0, thickness=8.0, side="in", gap=0.0)
    res = export_panels(geo, Path(out) / "panels", supports=40.0, support_width=4.0)
    s = res.summary
    return [
        f"{res.n_panels} spherical panels of one radius R = {geo.radius:.3f} mm, t = 8 mm, "
        f"{res.n_supports} support plates 40 x 4 mm (every solid valid, one per file)",
        f"kinks: max {s.max_kink_deg:.2f} deg, mean {s.mean_kink_deg:.2f} deg; flat panels "
        f"on D: max {s.flat_max_kink_deg:.2f} deg, mean {s.flat_mean_kink_deg:.2f} deg",
        f"torsion-free residual {s.torsion_residual:.1e} mm; solids {res.seconds_solids:.1f}"
        f" s, STEP {res.seconds_step:.1f} s, all files {res.seconds:.1f} s",
        f"files: P0001.step ... P{res.n_panels:04d}.step, panels.step, panels.stl (one closed "
        f"body per panel and plate), panels.json, panels.png, panels-strips.png in {res.out_dir}",
        f"support plates flat and slotted (egg-crate nodes): "
        f"{len(res.document['plates']['sheets'])} DXF sheet(s) plates-NNN.dxf, "
        "connectors.csv / connectors.md",
    ]
