"""The design-mismatch check at the simulators' true pose: the cases of docs/scans.md, and
its cost against the rule before (every radius the scan's own). Run by hand:

    .venv/bin/python benchmarks/bench_scans_mismatch.py [--seeds 0-2] [--points 80000]
        [--timing]

Every scan is carried back into the design frame by the simulator's own motion (known
truth), so the table judges :func:`scans.mismatch.mismatch` alone, not the registration
(``bench_scans_accuracy.py --targets mismatch`` runs the whole analysis). Simple
simulator: the 12 x 10 quad model (l = 20 mm, 3 holes unless said); plates simulator:
the demo quad (l = 20 mm) and its brick-wall hex at l = 14 mm, 10 % cut away, six
viewpoints, and the 10-degree crossing designs of
:func:`scans.simulate_plates.crossing_design`. Each row prints the range over the
seeds of ``design_unsupported`` (with the count of walls), ``scan_off_design`` and
``walls_unjudged``, and how many were flagged (``status`` would be ``"mismatch"``).

``--timing``: :func:`scans.mismatch.mismatch` on the 40 x 30 model (1 200 nodes, 1 000 000
noisy wall points) with the clearance radius and with the scan's own radius only (the
rule before), alternating three times, best of each, wall and CPU seconds and the ratio.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import scans.mismatch as MM
import solver
from scans.model import grid_walls, strip_model
from scans.simulate import simulate
from scans.simulate_plates import crossing_design, simulate_plates


def _frame(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    T = np.linalg.inv(transform)
    return np.asarray(points @ T[:3, :3].T + T[:3, 3])


def check(design: solver.CMesh, P: np.ndarray) -> MM.Mismatch:
    """The check of the design-frame points ``P`` against ``design`` (as the analysis
    calls it: walls every l/25, inlier distance 0.05 l)."""
    model = strip_model(design)
    D, _, _ = grid_walls(design, model.length / 25, delta=model.delta, normals=model.normals)
    return MM.mismatch(model, P, tau=0.05 * model.length, design_points=D)


def simple(scanned: solver.CMesh, design: solver.CMesh, seed: int, points: int,
           **kw: Any) -> MM.Mismatch:  # fmt: skip
    sim = simulate(scanned, seed=seed, points=points, outliers=0.0, **kw)
    return check(design, _frame(sim.points, sim.transform))


def plates(scanned: solver.CMesh, design: solver.CMesh, seed: int, points: int,
           **kw: Any) -> MM.Mismatch:  # fmt: skip
    p = simulate_plates(scanned, seed=seed, points=points, outliers=0.0, cut=0.1,
                        motion=False, **kw)  # fmt: skip
    return check(design, _frame(p.points, p.truth.transform))


def _span(v: list[float]) -> str:
    lo, hi = min(v), max(v)
    return f"{lo:.3f}" if hi - lo < 5e-4 else f"{lo:.3f}-{hi:.3f}"


def row(name: str, mms: list[MM.Mismatch]) -> str:
    """One markdown row of the table."""
    nu = [len(m.walls_unsupported) for m in mms]
    un = [m.walls_unjudged for m in mms]
    return (
        f"| {name} | {_span([m.design_unsupported for m in mms])} ({min(nu)}-{max(nu)} walls) "
        f"| {_span([m.scan_off_design for m in mms])} | {min(un)}-{max(un)} "
        f"| {sum(m.mismatched for m in mms)}/{len(mms)} |"
    )


def cases() -> list[tuple[str, Callable[..., MM.Mismatch], solver.CMesh, solver.CMesh,
                          dict[str, Any]]]:  # fmt: skip
    """(name, simulator, built design, analysed design, simulator options) of each row."""
    q = solver.demo_mesh(rows=12, cols=10)
    h = solver.brickwall(q)
    k = solver.demo_mesh(rows=4, cols=4)
    dq = solver.demo_mesh()
    dh = solver.brickwall(dq.with_vertices(dq.vertices * 0.7))
    hexs = {"edge_std": 0.035, "sphericity_std": 0.005}
    return [
        ("simple: quad scan of its design", simple, q, q, {}),
        ("simple: the same with 10 holes of 0.4 l", simple, q, q,
         {"holes": 10, "hole_radius": 0.4}),
        ("simple: brick-wall hex of its design (edge std 0.035 l)", simple, h, h, hexs),
        ("simple: 4 x 4 K-net of its design (24 walls)", simple, k, k, {}),
        ("simple: brick-wall scan vs its quad design", simple, h, q,
         {"edge_std": 0.0, "sphericity_std": 0.0}),
        ("simple: quad scan vs its brick-wall design", simple, q, h, {}),
        ("simple: 12 x 12 scan vs a 14 x 10 design sharing a patch", simple,
         solver.demo_mesh(rows=12, cols=12), solver.demo_mesh(rows=14, cols=10), {}),
        ("plates: demo quad of its design", plates, dq, dq, {}),
        ("plates: hex (l = 14 mm, edge std 0.035 l) of its design", plates, dh, dh, hexs),
        ("plates: quad10 (10 deg crossings) of its design", plates,
         crossing_design("quad", 10.0), crossing_design("quad", 10.0), {}),
        ("plates: hex10 (10 deg crossings) of its design", plates,
         crossing_design("hex", 10.0), crossing_design("hex", 10.0), hexs),
        ("plates: brick-wall scan vs its quad design", plates, solver.brickwall(dq), dq, {}),
        ("plates: quad scan vs its brick-wall design", plates, dq, solver.brickwall(dq), {}),
        ("plates: 12 x 12 scan vs a 14 x 10 design", plates, solver.demo_mesh(12, 12),
         solver.demo_mesh(14, 10), {}),
    ]  # fmt: skip


def timing() -> None:
    """The check's cost on 1 200 nodes, with and without the clearance radius."""
    m = solver.demo_mesh(rows=40, cols=30)
    model = strip_model(m)
    D, _, _ = grid_walls(m, model.length / 25, delta=model.delta, normals=model.normals)
    rng = np.random.default_rng(0)
    P = D[rng.choice(len(D), 1_000_000)]
    P = P + rng.normal(scale=0.0025 * model.length, size=P.shape)
    orig, cap = MM.clearance, MM.SUPPORT_MAX

    def scan_radius_only(model: Any, M: np.ndarray, edge: np.ndarray) -> np.ndarray:
        return np.full(len(M), np.inf)

    best: dict[str, tuple[float, float]] = {}
    try:
        for _ in range(3):
            for name in ("clearance radius", "scan radius only"):
                if name == "clearance radius":
                    MM.clearance, MM.SUPPORT_MAX = orig, cap
                else:  # every radius clipped to the scan's own (0.05 l here)
                    MM.clearance, MM.SUPPORT_MAX = scan_radius_only, 0.05
                t, c = time.perf_counter(), time.process_time()
                MM.mismatch(model, P, tau=0.05 * model.length, design_points=D)
                run = (time.perf_counter() - t, time.process_time() - c)
                best[name] = min(best.get(name, run), run)
    finally:
        MM.clearance, MM.SUPPORT_MAX = orig, cap
    for name, (w, c) in best.items():
        print(f"{name}: {w:.2f} s wall, {c:.2f} s CPU (best of 3)")
    ratio = best["clearance radius"][0] / best["scan radius only"][0]
    print(f"ratio (wall): {ratio:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", default="0-2", help="e.g. 0-2 or 3,5")
    ap.add_argument("--points", type=int, default=80_000)
    ap.add_argument("--timing", action="store_true", help="also time the check on 1 200 nodes")
    a = ap.parse_args()
    if "-" in a.seeds:
        lo, hi = (int(x) for x in a.seeds.split("-"))
        seeds = list(range(lo, hi + 1))
    else:
        seeds = [int(x) for x in a.seeds.split(",")]
    print(f"seeds {seeds}, {a.points:,} points, true pose")
    print("| case | design_unsupported | scan_off_design | walls_unjudged | flagged |")
    print("| --- | --- | --- | --- | --- |")
    for name, sim, built, design, kw in cases():
        print(row(name, [sim(built, design, s, a.points, **kw) for s in seeds]), flush=True)
    if a.timing:
        timing()


if __name__ == "__main__":
    main()
