"""Benchmark: the registration part of a scan analysis (load, outlier filter, register,
mismatch), stage by stage, against a plain Open3D peer in the same run. Run by hand:

    .venv/bin/python benchmarks/bench_scans_register.py [--rows 25 --cols 12]
        [--points 1000000] [--outliers 0.01] [--seed 0] [--json out.json] [--before REV]

The scan is a simulated as-built demo model (l = 20 mm, rows x cols nodes, the
simulator's defaults: noise 0.0025 l, 3 holes, a random rigid motion, mm) with
the given clutter fraction. Printed, in seconds of wall clock and (in brackets)
of this process's CPU time (all its threads; the machine is shared, so the CPU
time is the steadier figure), with the load average at the start and the end:

* **fabkit**: ``stages.load`` (unit detection, wall samples, the density filter
  of :mod:`scans.outliers`, timed alone as well), ``stages.register`` (FPFH +
  RANSAC from 3 seeds, lattice search, robust ICP, then the two-way mismatch,
  timed alone as well);
* **peer filter**: Open3D's statistical outlier removal (20 neighbours, 2 sigma:
  the filter used before) on the same points;
* **peer registration**: plain Open3D on the peer's kept points: FPFH + RANSAC
  (one seed) on voxel l/4 clouds, then point-to-plane ICP (L2 loss) at 0.05 l;
* **before** (``--before REV``): ``register`` of that git revision (its
  ``scans/register.py``, loaded from git as a module of ``scans``) on the same
  density-filtered points when the revision has ``scans/outliers.py`` (e.g.
  ``0c1f7a5``, before the registration was made fast), else on the statistical
  filter's kept points (``ba86964``, the pipeline before issue #17); the ratio
  compares ``register`` alone (this code's ``stages.register`` minus the
  mismatch check timed alone).

Pose error: the mean distance of the as-built nodes carried by the simulator's
motion and back by the method's pose, relative to l (0 is a perfect pose).
Ratios are fabkit / peer in the same run (the machine is shared: absolute
times vary with its load).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import solver  # noqa: E402


def _pose_error(T: np.ndarray, sim: Any, length: float) -> float:
    M = T @ sim.transform
    V = sim.as_built.vertices
    return float(np.linalg.norm(V @ M[:3, :3].T + M[:3, 3] - V, axis=1).mean() / length)


def _peer(P: np.ndarray, loaded: Any, sim: Any) -> dict[str, float]:
    """Open3D's statistical filter, then plain FPFH + RANSAC + point-to-plane ICP."""
    import open3d as o3d

    from scans.register import _cloud, _fpfh

    reg = o3d.pipelines.registration
    L = loaded.model.length
    t0, c0 = time.perf_counter(), time.process_time()
    pc = _cloud(P)
    _, ind = pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
    t1, c1 = time.perf_counter(), time.process_time()
    v = L / 4
    src = pc.select_by_index(ind).voxel_down_sample(v)
    tgt = _cloud(loaded.wall_points, loaded.wall_normals).voxel_down_sample(v)
    fs, ft = _fpfh(src, v), _fpfh(tgt, v)
    o3d.utility.random.seed(0)
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, fs, ft, True, 1.5 * v,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
        reg.RANSACConvergenceCriteria(30_000, 0.999),
    )  # fmt: skip
    icp = reg.registration_icp(
        src, tgt, 0.05 * L, res.transformation, reg.TransformationEstimationPointToPlane()
    )
    t2, c2 = time.perf_counter(), time.process_time()
    return {
        "filter_s": t1 - t0,
        "register_s": t2 - t1,
        "filter_cpu_s": c1 - c0,
        "register_cpu_s": c2 - c1,
        "kept": float(len(ind)),
        "fitness": float(icp.fitness),
        "pose_error_rel": _pose_error(np.asarray(icp.transformation), sim, L),
    }


def _has(rev: str, path: str) -> bool:
    import subprocess

    cwd = Path(__file__).parent
    return subprocess.run(["git", "cat-file", "-e", f"{rev}:{path}"], cwd=cwd).returncode == 0


def _before(rev: str, P: np.ndarray, loaded: Any, sim: Any, seed: int) -> dict[str, Any]:
    """``register`` of git revision ``rev`` on the same points, after that revision's filter:
    the density filter's kept points when ``rev`` has ``scans/outliers.py`` (its time is
    then this code's), else Open3D's statistical filter (the pipeline before issue #17)."""
    import importlib.util
    import subprocess
    import tempfile

    from scans.model import lattice_vectors
    from scans.register import _cloud

    src = subprocess.run(
        ["git", "show", f"{rev}:scans/register.py"],
        check=True,
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent,
    ).stdout
    name = "scans._register_before"  # a module of the package: its relative imports resolve
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "register_before.py"
        f.write_text(src)
        spec = importlib.util.spec_from_file_location(name, f)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        mod.__package__ = "scans"
        sys.modules[name] = mod  # dataclasses look their module up
        spec.loader.exec_module(mod)
    model = loaded.model
    t0, c0 = time.perf_counter(), time.process_time()
    if _has(rev, "scans/outliers.py"):
        kept = loaded.kept
        filt = "density"
    else:
        _, ind = _cloud(P).remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
        kept = P[np.asarray(ind, dtype=np.int64)]
        filt = "statistical"
    t1, c1 = time.perf_counter(), time.process_time()
    reg = mod.register(kept, loaded.wall_points, loaded.wall_normals, length=model.length,
                       seed=seed, seeds=3, give_up=0.2,
                       lattice_vectors=lattice_vectors(model.mesh))  # fmt: skip
    t2, c2 = time.perf_counter(), time.process_time()
    return {
        "filter": filt,
        "filter_s": t1 - t0,
        "register_s": t2 - t1,
        "filter_cpu_s": c1 - c0,
        "register_cpu_s": c2 - c1,
        "fitness": float(reg.fitness),
        "coverage": float(reg.coverage),
        "pose_error_rel": _pose_error(reg.transform, sim, model.length),
    }


def run(
    rows: int, cols: int, points: int, outliers: float, seed: int, before: str | None = None
) -> dict[str, Any]:
    import open3d as o3d

    from scans import stages
    from scans.mismatch import mismatch
    from scans.outliers import density_filter
    from scans.simulate import simulate

    o3d.utility.set_max_threads(1)
    mesh = solver.demo_mesh(rows=rows, cols=cols)
    sim = simulate(mesh, seed=seed, points=points, outliers=outliers)
    P = sim.points
    clock = [(time.perf_counter(), time.process_time())]
    loaded = stages.load(P, mesh, units="mm", seed=seed)
    clock.append((time.perf_counter(), time.process_time()))
    density_filter(P, seed=seed)
    clock.append((time.perf_counter(), time.process_time()))
    reg = stages.register(loaded, seed=seed)
    clock.append((time.perf_counter(), time.process_time()))
    T = reg.transform
    mismatch(loaded.model, loaded.kept @ T[:3, :3].T + T[:3, 3], tau=reg.tau,
             design_points=loaded.wall_points, seed=seed)  # fmt: skip
    clock.append((time.perf_counter(), time.process_time()))
    wall = [b[0] - a[0] for a, b in zip(clock, clock[1:], strict=False)]
    cpu = [b[1] - a[1] for a, b in zip(clock, clock[1:], strict=False)]
    mm = reg.mismatch
    assert mm is not None
    ours = {
        "load_s": wall[0],
        "filter_s": wall[1],
        "register_s": wall[2],
        "mismatch_s": wall[3],
        "load_cpu_s": cpu[0],
        "filter_cpu_s": cpu[1],
        "register_cpu_s": cpu[2],
        "mismatch_cpu_s": cpu[3],
        "kept": float(len(loaded.kept)),
        "fitness": reg.fitness,
        "coverage": reg.coverage,
        "design_unsupported": mm.design_unsupported,
        "scan_off_design": mm.scan_off_design,
        "pose_error_rel": _pose_error(T, sim, loaded.model.length),
    }
    peer = _peer(P, loaded, sim)
    out: dict[str, Any] = {}
    if before:
        b = _before(before, P, loaded, sim, seed)
        out = {
            "before": b,
            "ratio_before": (ours["register_s"] - ours["mismatch_s"]) / b["register_s"],
            "ratio_before_cpu": (ours["register_cpu_s"] - ours["mismatch_cpu_s"])
            / b["register_cpu_s"],
        }
    return {
        **out,
        "model": f"{rows}x{cols}",
        "nodes": mesh.n_vertices,
        "points": len(P),
        "outliers": outliers,
        "fabkit": ours,
        "peer": peer,
        "ratio_filter": ours["filter_s"] / peer["filter_s"],
        "ratio_register": (ours["load_s"] + ours["register_s"])
        / (peer["filter_s"] + peer["register_s"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=25)
    ap.add_argument("--cols", type=int, default=12)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--outliers", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--before", default=None, help="git revision to compare with (0c1f7a5, ba86964)"
    )
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    r = run(a.rows, a.cols, a.points, a.outliers, a.seed, a.before)
    r["load_average"] = [load0, os.getloadavg()[0]]
    f, p = r["fabkit"], r["peer"]
    print(
        f"{r['model']} ({r['nodes']} nodes), {r['points']} points, clutter {a.outliers:.0%}; "
        f"load average {load0:.1f} at the start, {r['load_average'][1]:.1f} at the end "
        "(2 cores); wall s (CPU s)"
    )
    print(
        f"  fabkit: load {f['load_s']:.1f} ({f['load_cpu_s']:.1f}) s, of which the density "
        f"filter {f['filter_s']:.2f} ({f['filter_cpu_s']:.2f}) s; register "
        f"{f['register_s']:.1f} ({f['register_cpu_s']:.1f}) s, of which the mismatch "
        f"{f['mismatch_s']:.2f} ({f['mismatch_cpu_s']:.2f}) s; load + register "
        f"{f['load_s'] + f['register_s']:.1f} ({f['load_cpu_s'] + f['register_cpu_s']:.1f}) s"
    )
    print(
        f"          fitness {f['fitness']:.3f}, coverage {f['coverage']:.3f}, pose error "
        f"{f['pose_error_rel']:.4f} l, mismatch {f['design_unsupported']:.3f}/"
        f"{f['scan_off_design']:.3f}"
    )
    print(
        f"  peer:   statistical filter {p['filter_s']:.2f} ({p['filter_cpu_s']:.2f}) s, "
        f"FPFH+RANSAC+ICP {p['register_s']:.1f} ({p['register_cpu_s']:.1f}) s; fitness "
        f"{p['fitness']:.3f}, pose error {p['pose_error_rel']:.4f} l"
    )
    print(
        f"  ratio fabkit/peer: filter {r['ratio_filter']:.2f}, "
        f"filter+registration {r['ratio_register']:.2f}"
    )
    if "before" in r:
        b = r["before"]
        print(
            f"  before ({a.before}): {b['filter']} filter {b['filter_s']:.2f} "
            f"({b['filter_cpu_s']:.2f}) s, register {b['register_s']:.1f} "
            f"({b['register_cpu_s']:.1f}) s; fitness {b['fitness']:.3f}, coverage "
            f"{b['coverage']:.3f}, pose error {b['pose_error_rel']:.4f} l"
        )
        print(
            f"  ratio fabkit/before, register without the mismatch: wall {r['ratio_before']:.3f}, "
            f"CPU {r['ratio_before_cpu']:.3f}"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=1) + "\n")


if __name__ == "__main__":
    main()
