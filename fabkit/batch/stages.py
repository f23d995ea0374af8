"""fabkit's batch stages: the pipeline of one design (offset, solve, check, strips, panels).

Each stage is ``stage(ctx, **options) -> figures`` (:mod:`fabkit.batch.context`):
its keyword options are what a batch file may set (``- solve: {max_iter: 50}``),
its figures become the columns ``<stage>.<figure>`` of the results table. The
stages call the public API only (:func:`solver.offset`, :func:`solver.make_cmesh`,
:func:`solver.check`, :func:`fabkit.export_strips`, :func:`fabkit.panel_geometry`
and :func:`fabkit.export_panels`), so they follow those functions as they change.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Literal

import numpy as np

import solver
from solver.io import write_json

from .context import Figures, TaskContext
from .errors import BatchError


def _finite(x: Any) -> float | None:
    """A float for the table, None when it is missing or not finite."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _with_normals(mesh: solver.CMesh) -> solver.CMesh:
    if mesh.normals is not None:
        return mesh
    from solver.geometry import estimate_normals

    return mesh.with_normals(estimate_normals(mesh.vertices, mesh.faces, mesh.stars))


def offset(ctx: TaskContext, *, distance: float) -> Figures:
    """Offset the design by ``distance`` (mm) along its normals (Thm 3.1).

    From a K-net this gives a C-mesh with circular collapse (Fig. 8).
    """
    ctx.mesh = solver.offset(_with_normals(ctx.require_mesh()), float(distance))
    return {}


def perturb(ctx: TaskContext, *, sigma: float = 0.001, seed: int | None = None) -> Figures:
    """Move every vertex by Gaussian noise of ``sigma`` times the mean edge length (seeded).

    A start that is not yet a C-mesh, so that ``solve`` has work to do (§2.1);
    the seed defaults to the task's seed.
    """
    mesh = ctx.require_mesh()
    if not (math.isfinite(sigma) and sigma >= 0):
        raise BatchError(f"perturb: `sigma` must be a non-negative number, got {sigma!r}")
    lbar = float(solver.check(mesh).edge_length.mean)
    rng = np.random.default_rng(ctx.seed if seed is None else int(seed))
    noise = sigma * lbar * rng.standard_normal(mesh.vertices.shape)
    ctx.mesh = mesh.with_vertices(mesh.vertices + noise)
    return {"amplitude_mm": sigma * lbar}


def solve(
    ctx: TaskContext,
    *,
    max_iter: int = 100,
    fairness: float = 0.0,
    fix_length: float | None = None,
    fix_radius: float | None = None,
    tol: float = 1e-10,
) -> Figures:
    """Optimise the design into a C-mesh (sparse Levenberg-Marquardt, §2.1, Lemma 2.4).

    The solver's time is left out of the mesh's ``metadata["solve"]`` record (it
    is the task's ``time_s``), so that the same batch writes the same bytes.
    """
    res = solver.make_cmesh(
        ctx.require_mesh(),
        fairness=fairness,
        max_iter=int(max_iter),
        fix_length=fix_length,
        fix_radius=fix_radius,
        ctol=tol,
    )
    ctx.mesh = _without_times(res.mesh)
    return {
        "success": bool(res.success),
        "iterations": int(res.nit),
        "max_violation": _finite(res.max_violation),
        "cost": _finite(res.cost),
        "message": res.message,
    }


def check(ctx: TaskContext, *, tol: float = 1e-6) -> Figures:
    """The C-mesh check of ``fabkit check`` (Def. 2.3); writes ``<stage>.json``."""
    m = solver.check(ctx.require_mesh(), tol=tol)
    write_json(ctx.output(".json"), m.to_dict())
    return {
        "is_cmesh": bool(m.is_cmesh),
        "collapse": m.collapse,
        "vertices": int(m.n_vertices),
        "edge_length_mm": _finite(m.edge_length.mean),
        "edge_std_rel": _finite(m.edge_length.std_rel),
        "edge_max_dev_rel": _finite(m.edge_length.max_dev_rel),
        "cos_max_dev": _finite(m.angle.cos_max_dev),
        "sphericity_max_dev_rel": _finite(m.sphericity.max_dev_rel),
        "radius_mm": _finite(m.radius),
    }


#: options of :func:`fabkit.export_strips` besides :class:`fabkit.Options`, with their types
_STRIP_EXPORT: dict[str, Any] = {
    "sheet": list[float],
    "spacing": float,
    "per_strip": bool,
    "split": bool,
    "force": bool,
    "tol": float,
    "previews": bool,
}


def strip_options() -> dict[str, Any]:
    """The options of the ``strips`` stage and their types (:class:`fabkit.Options` fields)."""
    import fabkit

    hints = typing.get_type_hints(fabkit.Options)
    found = {f.name: hints.get(f.name, Any) for f in dataclasses.fields(fabkit.Options)}
    found.update(_STRIP_EXPORT)
    return found


def strips(ctx: TaskContext, **options: Any) -> Figures:
    """Strips as laser-cut sheets, hinge table and assembly sheet (§2.2, Def. 2.3).

    Options are the fields of :class:`fabkit.Options` (``width``, ``hinge``,
    ``kerf`` ...) and the export's ``sheet`` ([w, h] mm), ``spacing``,
    ``per_strip``, ``split``, ``force``, ``tol`` and ``previews``. Writes the
    folder ``<stage>/`` (DXF/SVG/PNG sheets, hinges.json, assembly.json/.md).
    """
    import fabkit

    export = {k: options.pop(k) for k in _STRIP_EXPORT if k in options}
    if "sheet" in export:
        export["sheet"] = tuple(float(x) for x in export["sheet"])
    if "hole_offsets" in options:
        options["hole_offsets"] = tuple(options["hole_offsets"])
    res = fabkit.export_strips(
        ctx.require_mesh(), ctx.output(), fabkit.Options(**options), **export
    )
    a = res.assembly
    return {
        "strips": int(a["strips"]),
        "pieces": int(a["pieces"]),
        "hinges": int(a["hinges"]),
        "sheet_count": int(a["sheet_count"]),
        "sheet_usage_percent": _finite(a["sheet_usage_percent"]),
        "cut_length_mm": _finite(a["total_cut_length"]),
    }


def panels(
    ctx: TaskContext,
    *,
    parity: int = 0,
    thickness: float = 8.0,
    side: Literal["in", "out"] = "in",
    gap: float = 0.0,
    supports: float | None = None,
    support_width: float | None = None,
    stl: bool = True,
    png: bool = True,
) -> Figures:
    """Spherical panels and support plates as STEP solids (§6.1); writes ``<stage>/``.

    Needs a quad C-mesh with circular collapse. The per-panel STEP files are
    byte-identical between runs; the assembly ``panels.step`` is not (OCCT writes
    its colour styles in varying order).
    """
    import fabkit

    geo = fabkit.panel_geometry(
        ctx.require_mesh(), parity=parity, thickness=thickness, side=side, gap=gap
    )
    res = fabkit.export_panels(
        geo, ctx.output(), supports=supports, support_width=support_width, stl=stl, png=png
    )
    s = res.document["summary"]
    return {
        "panels": int(res.n_panels),
        "support_plates": int(res.n_supports),
        "radius_mm": _finite(geo.radius),
        "max_kink_deg": _finite(s.get("max_kink_deg")),
        "mean_kink_deg": _finite(s.get("mean_kink_deg")),
    }


def _without_times(mesh: solver.CMesh) -> solver.CMesh:
    """``mesh`` with the solver's time left out of its metadata (the row has the time)."""
    rec = mesh.metadata.get("solve")
    if not isinstance(rec, dict) or "time_s" not in rec:
        return mesh
    return mesh.with_metadata(solve={k: v for k, v in rec.items() if k != "time_s"})


def design(
    ctx: TaskContext,
    *,
    surface: str,
    length: float | None = None,
    strips: int | None = None,
    hex: Literal["split", "diagonal"] | None = None,
    units: str | None = None,
    max_iter: int = 200,
    tol: float = 1e-8,
) -> Figures:
    """Inverse design (§5, Fig. 17): a C-mesh following ``surface`` becomes the design.

    ``surface`` is a built-in surface name or a surface file (OBJ/PLY/STL);
    ``length`` the edge length (or ``strips``, about this many strips). The
    stage makes the task's design, so a sweep may start with it instead of ``mesh``.
    """
    res = solver.design(
        surface, length, hex, strips=strips, units=units, max_iter=int(max_iter), tol=tol
    )
    ctx.mesh = _without_times(res.mesh)
    w, dev = res.weingarten, res.deviation
    return {
        "is_cmesh": bool(res.is_cmesh),
        "vertices": int(res.mesh.n_vertices),
        "edge_length": _finite(res.length),
        "rms_line": _finite(w.rms_line),
        "deviation_max": _finite(dev.max),
        "deviation_relative": _finite(dev.relative),
        "warnings": len(res.warnings),
    }


design.batch_source = True  # type: ignore[attr-defined]

# The heavy libraries a stage imports when it runs, imported by the batch engine on every
# worker at start-up (fabkit.batch.engine.warm) so that no task pays them
strips.batch_imports = (  # type: ignore[attr-defined]
    "fabkit.strip_export", "fabkit.nesting", "matplotlib.pyplot", "mpl_toolkits.mplot3d",
    "ezdxf", "shapely",
)  # fmt: skip
panels.batch_imports = (  # type: ignore[attr-defined]
    "fabkit.panel_cad", "fabkit.panel_solids", "OCP.BRepPrimAPI", "OCP.STEPCAFControl",
    "matplotlib.pyplot", "ezdxf", "shapely",
)  # fmt: skip


def deploy(
    ctx: TaskContext,
    *,
    frames: int = 20,
    method: Literal["auto", "exact", "continuation"] = "auto",
    tol: float = 1e-6,
) -> Figures:
    """The deployment path of the design (Def. 2.2): exact C-meshes from the collapsed state.

    Writes ``<stage>/collapsed.cmesh.json`` and ``<stage>/deploy.json`` (per-frame
    deviation and hinge angles); the figures are the path's worst frame and the
    range of the hinge angles.
    """
    path = solver.deployment_path(ctx.require_mesh(), int(frames), method, tol=tol)
    folder = ctx.output()
    folder.mkdir()
    solver.write(_without_times(path.frames[0]), folder / "collapsed.cmesh.json")
    angles = np.degrees(np.asarray(path.hinge_angles, dtype=np.float64))
    finite = angles[np.isfinite(angles)]
    worst = max((c.violation for c in path.checks), default=0.0)
    write_json(
        folder / "deploy.json",
        {
            "method": path.method,
            "collapse": path.collapse,
            "t": np.asarray(path.t).tolist(),
            "violation": [c.violation for c in path.checks],
            "hinge_angle_deg": {
                "min": float(finite.min()) if finite.size else None,
                "max": float(finite.max()) if finite.size else None,
            },
        },
    )
    return {
        "method_used": path.method,
        "collapse": path.collapse,
        "max_violation": _finite(worst),
        "hinge_min_deg": _finite(finite.min()) if finite.size else None,
        "hinge_max_deg": _finite(finite.max()) if finite.size else None,
        "twist_max": _finite(np.nanmax(np.abs(path.twist))) if np.size(path.twist) else None,
    }


# the options `strips` takes through **options, for the check when a batch file loads
strips.batch_options = strip_options  # type: ignore[attr-defined]

# the units of the stages' length and angle options: the axes of summary.png
offset.batch_units = {"distance": "mm"}  # type: ignore[attr-defined]
perturb.batch_units = {"sigma": "relative to l"}  # type: ignore[attr-defined]
strips.batch_units = {  # type: ignore[attr-defined]
    name: "mm"
    for name in (
        "width", "margin", "kerf", "hole_diameter", "thickness", "slot_width",
        "min_edge_distance", "label_height", "overlap", "score_inset", "spacing", "sheet",
    )
}  # fmt: skip
panels.batch_units = {  # type: ignore[attr-defined]
    "thickness": "mm", "gap": "mm", "supports": "mm", "support_width": "mm"
}  # fmt: skip
design.batch_units = {"length": "mm"}  # type: ignore[attr-defined]
