"""Demo stage ``strips``: the example's strips as laser-cut sheets, hinge table and assembly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from solver import CMesh

from ...strip_export import export_strips


def stage(out: Path, mesh: CMesh) -> list[str]:
    """Demo stage: the example's strips as laser-cut sheets, hinge table and assembly sheet."""
    res = export_strips(mesh, out / "strips")
    a = res.assembly
    st = res.layout.strips[0]
    d = np.diff(st.stations)
    R = res.layout.radius
    exact = 2 * R * math.asin(res.layout.edge_length / (2 * R)) if R else res.layout.edge_length
    return [
        f"{a['strips']} {a['band']} strips ({a['pieces']} pieces), {a['hinges']} hinges "
        f"({a['options']['hinge']}), width {a['options']['width']:.2f} mm",
        f"station spacing {d.mean():.6f} mm (2R asin(l/2R) = {exact:.6f} mm)",
        f"{a['sheet_count']} sheet(s) of 600 x 400 mm, usage {a['sheet_usage_percent']:.1f}%, "
        f"nested by {a['nesting']['engine']} (area bound {a['nesting']['area_bound_sheets']}), "
        f"cut length {a['total_cut_length'] / 1000:.2f} m",
        f"files: sheet-*.dxf/svg/png, strips3d.png (the strips in 3D along the normals, hinges "
        f"black, by family), hinges.json, assembly.json, assembly.md in {out / 'strips'}",
    ]
