"""``fabkit demo``: the main job, every working stage on the built-in example.

A stage is a callable ``stage(out_dir: Path, mesh: CMesh) -> list[str]``: it
writes its files under ``out_dir`` (its own subfolder for anything but the
first stage), logs what it does and returns lines for the closing summary.
``mesh`` is the built-in example (:func:`solver.demo_mesh`). Stages are
listed in :data:`STAGES` ("module:function"), followed by those that other
packages declare in the entry point group ``fabkit.demo_stages`` (``scans``),
so ``fabkit`` never imports them.
"""

from __future__ import annotations

import importlib
import json
import logging
import time
from collections.abc import Callable
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

import solver
from solver import CMesh
from solver.io import atomic_write

log = logging.getLogger(__name__)

Stage = Callable[[Path, CMesh], list[str]]

#: fabkit's own stages, in order: (name, "module:function").
STAGES: tuple[tuple[str, str], ...] = (
    ("mesh", "fabkit.demo:mesh_stage"),
    ("solve", "fabkit.solve_demo:stage"),
    ("strips", "fabkit.assembly:demo_stage"),
    ("panels", "fabkit.panel_cad:demo_stage"),
)


def _load(ref: str) -> Stage:
    mod, _, fn = ref.partition(":")
    return getattr(importlib.import_module(mod), fn)


def stages() -> list[tuple[str, Stage]]:
    """All stages in run order."""
    found = [(name, _load(ref)) for name, ref in STAGES]
    for ep in sorted(entry_points(group="fabkit.demo_stages"), key=lambda e: e.name):
        found.append((ep.name, ep.load()))
    return found


def run_demo(out: str | Path = "fabkit-demo", only: list[str] | None = None) -> list[str]:
    """Run the demo stages into ``out``; returns the summary lines."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    mesh = solver.demo_mesh()
    summary: list[str] = []
    all_stages = stages()
    known = [n for n, _ in all_stages]
    for name in only or []:
        if name not in known:
            raise solver.FabkitError(f"unknown demo stage {name!r}; stages: {', '.join(known)}")
    for name, stage in all_stages:
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        log.info("== stage %s", name)
        lines = stage(out_dir, mesh)
        dt = time.perf_counter() - t0
        summary.append(f"[{name}] ({dt:.1f} s)")
        summary.extend(f"  {line}" for line in lines)
    return summary


def mesh_stage(out: Path, mesh: CMesh) -> list[str]:
    """Stage 1 (foundation): the example in every format, its check and a picture."""
    files = {
        "demo.cmesh.json": {},
        "demo.obj": {},
        "demo.ply": {},
        "demo-binary.ply": {"binary": True},
    }
    for name, kw in files.items():
        solver.write(mesh, out / name, **kw)  # type: ignore[arg-type]
        log.info("wrote %s", out / name)
    # read back what was written: the demo proves the round trip
    back = solver.read(out / "demo.cmesh.json")
    if not np.array_equal(back.vertices, mesh.vertices):
        raise solver.FabkitError("demo.cmesh.json did not round-trip exactly")
    metrics = solver.check(mesh)
    with atomic_write(out / "check.json") as fh:
        json.dump(metrics.to_dict(), fh, indent=2)
        fh.write("\n")
    from .preview import plot_mesh

    # colour: the sphere height l^2/2R of each face's vertices (constant in a C-mesh) would
    # be one colour, so show the strip-relevant quantity that varies: the normal's tilt.
    N = np.asarray(mesh.normals)
    tilt = np.degrees(np.arccos(np.clip(N[:, 2], -1, 1)))
    face_tilt = tilt[mesh.faces].mean(axis=1)
    plot_mesh(
        mesh,
        face_tilt,
        out / "demo.png",
        title=f"demo C-mesh: l = {metrics.summary['edge_length']['mean']:.3f} mm, "
        f"R = {metrics.radius:.1f} mm",
        label="hinge tilt from vertical (deg)",
    )
    s = metrics.summary
    return [
        f"example: {s['kind']} mesh, {s['vertices']} vertices, l = {s['edge_length']['mean']:.6f} "
        f"mm, R = {s['radius']:.3f} mm, collapse {s['collapse']}",
        f"C-mesh: {'yes' if s['is_cmesh'] else 'NO'} (edge std/l {s['edge_length']['std_rel']:.1e},"
        f" sphericity max dev/l {s['sphericity']['max_dev_rel']:.1e})",
        f"files: {', '.join(files)}, check.json, demo.png in {out}",
    ]
