"""Deployment paths: exact families, continuation (warm vs cold), 5k vertices, ``fabkit deploy``.

Run by hand (not by pytest)::

    .venv/bin/python benchmarks/bench_deploy.py            # everything (a few minutes)
    .venv/bin/python benchmarks/bench_deploy.py --quick    # without the 5,000-vertex mesh
    .venv/bin/python benchmarks/bench_deploy.py --general 60 [--threads 2]   # the general
        # route at 5,000 vertices only (wall and CPU, ratio to the exact family, warm/cold)

Targets (docs/deploy.md): exact paths every frame a C-mesh to 1e-12 and uniform twist to
1e-12; continuation to 1e-9, last frame = input within 1e-9 l; 60 frames of the demo in
<= 2 s (exact) and <= 10 s (continuation) including the checks; a 5,000-vertex
solver-made mesh by continuation in <= 60 s; ``fabkit deploy`` of the demo with video,
GIF and glTF in <= 30 s.
"""

from __future__ import annotations

import argparse
import logging
import math
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np


def _cross_init(dep: Any, fam: Any, psi_end: float, p: float, start: Any) -> tuple[Any, ...]:
    """The continuation's corrector problem at path parameter p, started from ``start``."""
    from solver import CMesh
    from solver.deploy_exact import kabsch
    from solver.deploy_exact import phase_params as _phase_params

    ids1, X1, _ = fam.cross(*_phase_params(fam, psi_end, 2.0))
    Rm, c = kabsch(X1, dep.mesh.vertices[ids1])
    a, ts, psi = _phase_params(fam, psi_end, p)
    ids, Xc, Nc = fam.cross(a, ts, psi)
    X, N = start.vertices.copy(), np.asarray(start.normals).copy()
    X[ids], N[ids] = Xc @ Rm.T + c, Nc @ Rm.T
    m = dep.mesh
    return CMesh(X, m.faces, N, m.units, m.kind), ids, N[ids], a


def exact_demo(frames: int = 60) -> None:
    import solver

    m = solver.demo_mesh()
    solver.deployment_path(m, 4)  # imports, caches
    t0 = time.perf_counter()
    P = solver.deployment_path(m, frames, "exact")
    dt = time.perf_counter() - t0
    tw = P.twist
    uni = float(np.max(np.ptp(tw, axis=1)) / P.edge_length)
    print(f"exact, demo ({m.n_vertices} vertices), {frames} frames incl. checks: {dt:.2f} s "
          f"(target <= 2 s)")  # fmt: skip
    print(f"  max C-mesh deviation {P.max_violation:.2e} l (target 1e-12), twist spread "
          f"per frame {uni:.2e} l (target 1e-12)")  # fmt: skip


def continuation_demo(frames: int = 60, sample: int = 6) -> None:
    import solver
    import solver.deploy_continuation as dc
    from solver.collapse import fold_parallel, require_deployable
    from solver.deploy import fold_target, path_parameters
    from solver.deploy_exact import cauchy_data

    m = solver.demo_mesh()
    exact = solver.deployment_path(m, frames, "exact")
    t0 = time.perf_counter()
    P = solver.deployment_path(m, frames, "continuation")
    dt = time.perf_counter() - t0
    dev = (
        max(
            float(np.abs(a.vertices - b.vertices).max())
            for a, b in zip(exact.frames, P.frames, strict=True)
        )
        / P.edge_length
    )
    last = float(np.abs(P.frames[-1].vertices - m.vertices).max()) / P.edge_length
    print(f"continuation, demo, {frames} frames incl. checks: {dt:.2f} s (target <= 10 s), "
          f"solver {P.solve_time_s.sum():.2f} s")  # fmt: skip
    print(f"  max C-mesh deviation {P.max_violation:.2e} l (target 1e-9); last frame - input "
          f"{last:.1e} l (target 1e-9)")  # fmt: skip
    print(f"  exact path reproduced to {dev:.1e} l (target 1e-6)")
    # per-frame warm (recorded) against a cold solve of the same frame from the deployed mesh
    dep = require_deployable(m)
    fam = cauchy_data(dep)
    psi_end = fold_target(fam, m, fold_parallel(m))
    p = path_parameters(fam, psi_end, frames)
    print("  frame      t   warm [s]   cold [s]  cold iterations  cold = warm frame")
    old = dc.MAX_ITER
    dc.MAX_ITER = 200
    try:
        for k in range(frames - 2, 0, -max(1, frames // sample)):
            init, ids, nrm, a = _cross_init(dep, fam, psi_end, float(p[k]), m)
            t1 = time.perf_counter()
            try:
                f, _, nit = dc._solve_frame(init, m, ids, nrm, a, dep, float(P.t[k]))
                cold = time.perf_counter() - t1
                same = float(np.abs(f.vertices - P.frames[k].vertices).max()) / P.edge_length
                verdict = "yes" if same < 1e-6 else f"no ({same:.2g} l away)"
                print(f"  {k:5d} {P.t[k]:6.3f} {P.solve_time_s[k]:10.3f} {cold:10.3f} {nit:16d}  "
                      f"{verdict}")  # fmt: skip
            except solver.FabkitError:
                cold = time.perf_counter() - t1
                print(f"  {k:5d} {P.t[k]:6.3f} {P.solve_time_s[k]:10.3f} {cold:10.3f} "
                      "    did not converge")  # fmt: skip
    finally:
        dc.MAX_ITER = old


def solver_made(rows: int = 50, cols: int = 100) -> Any:
    """An offset K-net perturbed by 0.1 % l and solved back by LM (as benchmarks/bench_solver)."""
    import solver
    from solver.constructions import knet, mean_edge_length, offset

    step = min(0.1, 1.5 / max(rows, cols))
    turn = 3.0 * step / 0.1
    base = knet(rows, cols, length=1.0, step=step, angle=80.0, turning_u=turn, turning_v=-turn)
    off = offset(base, -0.4 / math.sin(step))
    exact = off.with_vertices(off.vertices * 20.0 / mean_edge_length(off))
    rng = np.random.default_rng(0)
    V = exact.vertices + rng.normal(size=exact.vertices.shape) * 1e-3 * 20.0
    res = solver.solve(exact.with_vertices(V), fix_length=20.0)
    return res.mesh


def continuation_5k(frames: int = 60) -> None:
    import solver

    m = solver_made()
    t0, c0 = time.perf_counter(), time.process_time()
    P = solver.deployment_path(m, frames, "continuation")
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    print(f"continuation, solver-made {m.n_vertices} vertices, {frames} frames: {dt:.1f} s "
          f"wall, {dc:.1f} s CPU (target <= 60 s), solver {P.solve_time_s.sum():.1f} s, max "
          f"deviation {P.max_violation:.1e} l")  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    E = solver.deployment_path(m, frames, "exact")
    print(f"  the same mesh by the exact family: {time.perf_counter() - t0:.1f} s wall, "
          f"{time.process_time() - c0:.1f} s CPU, max deviation "
          f"{E.max_violation:.1e} l")  # fmt: skip


class _LastMessage(logging.Handler):
    """Keeps the last record of one logger (the continuation's summary line)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.text = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.text = record.getMessage()


def general_5k(frames: int = 60) -> None:
    """The general route (no Cauchy pins) on the 5,000-vertex solver-made mesh.

    Ratios in the same run: against the exact family of the same mesh, and, per frame,
    the warm-started corrector against a cold solve of the same frame from the input.
    CPU time (``time.process_time``, all threads) is printed beside the wall clock: on a
    shared machine the wall clock measures the load.
    """
    import os

    from threadpoolctl import threadpool_limits

    import solver
    import solver.deploy_continuation as dcont
    import solver.deploy_general as dg
    from solver.collapse import require_deployable

    m = solver_made()
    lg = logging.getLogger("solver.deploy_general")
    summary = _LastMessage()
    lg.addHandler(summary)
    lg.setLevel(logging.INFO)
    lg.propagate = False
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    P = solver.deployment_path(m, frames, "general")
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    lg.removeHandler(summary)
    lg.propagate = True
    t0, c0 = time.perf_counter(), time.process_time()
    solver.deployment_path(m, frames, "exact")
    de, ce = time.perf_counter() - t0, time.process_time() - c0
    print(f"general continuation, solver-made {m.n_vertices} vertices, {frames} frames "
          f"(MKL threads: {dcont.THREADS or 'MKL default'}): {dt:.1f} s wall, {dc:.1f} s CPU "
          f"(target <= 60 s), max deviation {P.max_violation:.1e} l (target 1e-9), "
          f"fold gap {P.fold_gap:.2g} l")  # fmt: skip
    print(f"  {summary.text}")
    print(f"  exact family of the same mesh: {de:.1f} s wall, {ce:.1f} s CPU; ratio general / "
          f"exact {dt / de:.1f} wall, {dc / ce:.1f} CPU")  # fmt: skip
    # one untwisting frame (u = 0.5) cold from the input vs its warm time in the path
    dep = require_deployable(m)
    E = m.edges
    N = np.asarray(m.normals)
    d = N[E[:, 0]] - N[E[:, 1]]
    lev = np.full(len(E), float(np.einsum("ij,ij->i", d, d).mean()))
    floor = (dep.lengths / dep.radius) ** 2 if dep.radius else np.zeros(len(E))
    fol = dg._Follower(dep, m)
    k = int(np.argmin(np.abs(P.t - 0.75)))
    warm = P.solve_time_s[k]
    with threadpool_limits(limits=dcont.THREADS, user_api="blas"):
        t1 = time.perf_counter()
        cold = fol.corrector(m, dg._twist_terms(lev, floor)(0.5, m))
        tc = time.perf_counter() - t1
    state = f"converged in {fol.iterations} iterations" if cold is not None else "did not converge"
    print(f"  frame t = {P.t[k]:.3f}: warm {warm:.2f} s, cold {tc:.2f} s ({state} within "
          f"{dg.MAX_ITER}; ratio {tc / max(warm, 1e-9):.1f}); per-frame warm times "
          f"{np.median(P.solve_time_s[1:-1]):.2f} s median, {np.max(P.solve_time_s[1:-1]):.2f} s "
          f"max")  # fmt: skip
    print(f"  load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores)")


def cli_demo() -> None:
    import solver

    with tempfile.TemporaryDirectory() as tmp:
        mesh = solver.write(solver.demo_mesh(), f"{tmp}/demo.cmesh.json")
        cmd = [sys.executable, "-m", "fabkit", "-q", "deploy", str(mesh), "--out", f"{tmp}/out",
               "--material", "paper"]  # fmt: skip
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        dt = time.perf_counter() - t0
        print(f"fabkit deploy demo (60 frames, MP4 + GIF + glTF + PNG + PLY + frames): "
              f"{dt:.1f} s, exit {r.returncode} (target <= 30 s)")  # fmt: skip
        if r.returncode not in (0, 1):
            print(r.stderr)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 5,000-vertex mesh")
    ap.add_argument(
        "--general", type=int, metavar="FRAMES", help="only the general route at 5k vertices"
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="MKL threads of the general route (default: solver.deploy_general.THREADS; "
        "0: MKL's own setting)",
    )
    args = ap.parse_args()
    if args.threads is not None:
        import solver.deploy_continuation as dcont

        dcont.THREADS = args.threads or None
    logging.basicConfig(level=logging.WARNING)
    print("(timings on a shared 2-core machine; other jobs may run at the same time)")
    if args.general:
        general_5k(args.general)
        return
    exact_demo()
    continuation_demo()
    if not args.quick:
        continuation_5k()
        general_5k()
    cli_demo()


if __name__ == "__main__":
    main()
