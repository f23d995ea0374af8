"""Benchmark: node recovery and joint heights on a large model, run by hand.

    .venv/bin/python benchmarks/bench_scans_large.py [--rows 40 --cols 30]
        [--points 2000000] [--baseline REV] [--json out.json]

Target (issue #17, item 6): node recovery and the height fit of 1,200 nodes
from 2M points in <= 30 s and <= 3 GB; 300 nodes / 1M points in <= 20 s. The
scan is a simulated as-built model (demo quad C-mesh, l = 20 mm, paper
magnitudes, noise 0.0025 l, 1 % outliers, 3 holes), analysed at the true pose:
registration is a stage of its own (``benchmarks/bench_scans.py`` times the
whole analysis). Printed per run: the local node fits (three passes), the joint
heights, their sum (wall clock; and the process CPU time, less sensitive to the
load of a shared machine), the peak RSS, the node RMS against the truth and the
accuracy of the edge and sphericity std. The CPU time includes the worker
processes of the node fits (``scans.workers``: the nodes of a pass are fitted in
forked processes, one per core); the RSS column is the parent's, the worker
column the largest worker's own peak (pages shared with the parent counted again).

Side by side in the same run, on the same points: the code of git revision
``--baseline`` (default ``ba86964``, before this benchmark; its ``scans``
package is exported to a temporary folder and imported under another name),
and the plain nearest-neighbour baseline (each design node replaced by the
mean of the scan points within 0.05 l: fast, but blind to the walls).
Each method runs in its own subprocess so that its peak RSS is its own; with
``--repeat N`` the methods run N times interleaved and the fastest run of each
is printed (the machine is shared: load varies during a run).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import resource
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

import solver

ROOT = Path(__file__).resolve().parents[1]


def _export_baseline(rev: str, dest: Path) -> Path:
    """The ``scans`` package of git revision ``rev`` as package ``scans_base`` under ``dest``."""
    tar = dest / "base.tar"
    with tar.open("wb") as fh:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "scans"], stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest / "x", filter="data")
    (dest / "x" / "scans").rename(dest / "scans_base")
    return dest


def _cpu() -> float:
    """CPU time of this process and of its finished children (the node fits' workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _child(mode: str, work: str) -> dict[str, float]:
    d = Path(work)
    meta = json.loads((d / "meta.json").read_text())
    P = np.load(d / "points.npy")
    truth = np.load(d / "truth.npy")
    mesh = solver.read(d / "design.cmesh.json")
    L = float(meta["l"])
    from scipy.spatial import cKDTree

    from scans.model import mesh_normals, strip_width

    N = mesh_normals(mesh)
    delta = strip_width(mesh) / 2
    out: dict[str, float] = {}
    c0 = _cpu()
    t0 = time.perf_counter()
    if mode == "nearest":
        tree = cKDTree(P)
        near = tree.query_ball_point(mesh.vertices, 0.05 * L)
        V = mesh.vertices
        pos = np.array([P[i].mean(axis=0) if len(i) else v for i, v in zip(near, V, strict=True)])
        found = np.ones(len(pos), dtype=bool)
        t1 = t2 = time.perf_counter()
        c1 = c2 = _cpu()
    else:
        if mode == "base":
            sys.path.insert(0, meta["base_dir"])
            pkg = "scans_base"
        else:
            pkg = "scans"
        nodes = importlib.import_module(f"{pkg}.nodes")
        heights = importlib.import_module(f"{pkg}.heights")
        tree = cKDTree(P)
        fit = nodes.recover_nodes(mesh, N, P, delta=delta, length=L, tree=tree)
        t1 = time.perf_counter()
        c1 = _cpu()
        found = fit.found
        res = heights.refine_heights(
            mesh, P, fit.positions, fit.directions, found, delta=delta, length=L, tree=tree
        )
        pos = np.where(found[:, None], res[0], np.nan)
        t2 = time.perf_counter()
        c2 = _cpu()
    err = np.linalg.norm(pos[found] - truth[found], axis=1)
    from solver.geometry import edge_lengths

    E = mesh.edges
    ef = found[E].all(axis=1)
    Lb = edge_lengths(np.nan_to_num(pos), E[ef])
    out.update(
        nodes_s=t1 - t0,
        heights_s=t2 - t1,
        total_s=t2 - t0,
        nodes_cpu_s=c1 - c0,
        heights_cpu_s=c2 - c1,
        total_cpu_s=c2 - c0,
        found=float(found.sum()),
        node_rms_rel=float(np.sqrt(np.mean(err**2)) / L),
        edge_std_rel_raw=float(np.std(Lb) / np.mean(Lb)),
        peak_rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2,
        # the node fits' forked workers (scans.workers) share the parent's pages; their
        # own peak (shared pages counted again) bounds what they add
        worker_rss_gb=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024**2,
    )
    return out


def _run(mode: str, work: Path) -> dict[str, float]:
    cmd = [sys.executable, __file__, "--child", mode, str(work)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode:
        sys.stderr.write(res.stderr)
        raise SystemExit(1)
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=40)
    ap.add_argument("--cols", type=int, default=30)
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--baseline", default="ba86964", help="git revision of the old code")
    ap.add_argument("--no-baseline", action="store_true", help="skip the old code")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved runs; fastest kept")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "WORK"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(_child(*a.child)))
        return 0
    from scans.simulate import simulate

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        mesh = solver.demo_mesh(rows=a.rows, cols=a.cols)
        solver.write(mesh, work / "design.cmesh.json")
        t0 = time.perf_counter()
        sim = simulate(mesh, seed=1, points=a.points, units="mm", motion=False)
        t_sim = time.perf_counter() - t0
        np.save(work / "points.npy", sim.points)
        np.save(work / "truth.npy", sim.as_built.vertices)
        base_dir = str(_export_baseline(a.baseline, work)) if not a.no_baseline else ""
        l = float(sim.truth["metrics"]["edge_length"]["mean"])
        (work / "meta.json").write_text(json.dumps({"l": l, "base_dir": base_dir}))
        t = sim.truth["metrics"]
        print(
            f"model: {mesh.n_vertices} nodes, l = {l:.1f} mm; scan: {len(sim.points)} points "
            f"(simulated in {t_sim:.1f} s); truth edge std/l {t['edge_length']['std_rel']:.4f}"
        )
        modes = ["fabkit", "nearest"] + ([] if a.no_baseline else ["base"])
        # interleaved repeats, the fastest of each kept: the machine is shared
        runs: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
        for _ in range(a.repeat):
            for m in modes:
                runs[m].append(_run(m, work))
        rows = {m: min(r, key=lambda x: x["total_s"]) for m, r in runs.items()}
    print(f"{'':8} {'nodes s':>8} {'heights s':>10} {'total s':>8} {'CPU s':>14} {'RSS GB':>7} "
          f"{'worker':>7} {'found':>6} {'node RMS/l':>11} {'edge std/l raw':>15}")  # fmt: skip
    for m, r in rows.items():
        print(
            f"{m:8} {r['nodes_s']:8.1f} {r['heights_s']:10.1f} {r['total_s']:8.1f} "
            f"{r['nodes_cpu_s']:6.1f}+{r['heights_cpu_s']:6.1f} "
            f"{r['peak_rss_gb']:7.2f} {r.get('worker_rss_gb', 0.0):7.2f} {int(r['found']):6d} "
            f"{r['node_rms_rel']:11.4f} "
            f"{r['edge_std_rel_raw']:15.4f}"
        )
    if "base" in rows:
        ratio = rows["base"]["total_s"] / rows["fabkit"]["total_s"]
        cpu = rows["base"]["total_cpu_s"] / rows["fabkit"]["total_cpu_s"]
        print(f"speed-up over {a.baseline} in this run: {ratio:.2f}x wall, {cpu:.2f}x CPU time")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
