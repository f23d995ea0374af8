"""Benchmark: spherical panel export, run by hand: ``python benchmarks/bench_panels.py``.

Targets: >= 10 panels/s including STEP export, and a 200-panel export in <= 30 s.
Meshes: offsets of constant-step K-nets (exact C-meshes with circular collapse,
l = 20 mm), with n x n vertices, so (n - 2)^2 / 2 panels. Each row times the
geometry (numpy), the solids (CadQuery booleans, every solid checked; with
supports also the flat, slotted plates), the STEP files (one per panel plus the
assembly) and everything (STL, JSON, PNG, plate DXF sheets and connectors too).

``--baseline DIR`` also runs the same export from another checkout (e.g.
``git archive ba86964 | tar -x -C /tmp/base``) in a subprocess, alternating with
this one, and prints the ratio of the totals: before/after in the same run.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time


def run(n: int, supports: float | None, repeat: int) -> dict[str, float]:
    import solver
    from fabkit.panel_cad import export_panels
    from fabkit.panels import panel_geometry

    mesh = solver.offset(solver.knet(n, n, length=20.0), -50.0)
    best: dict[str, float] = {}
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            geo = panel_geometry(mesh, thickness=8.0)
            t1 = time.perf_counter()
            res = export_panels(geo, tmp, supports=supports, support_width=4.0)
            row = {
                "panels": float(res.n_panels),
                "supports": float(res.n_supports),
                "geometry": t1 - t0,
                "solids": res.seconds_solids,
                "step": res.seconds_step,
                "total": time.perf_counter() - t0,
            }
        if not best or row["total"] < best["total"]:
            best = row
    return best


def baseline(path: str, n: int, supports: float | None, repeat: int) -> dict[str, float]:
    """The same row from the checkout at ``path`` (a subprocess with its PYTHONPATH)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--row", str(n), str(supports or 0)]
    env = dict(os.environ, PYTHONPATH=os.path.abspath(path))
    out = subprocess.run(
        [*cmd, "--repeat", str(repeat)], env=env, check=True, capture_output=True, text=True
    )
    row: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 12, 16, 22])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--baseline", metavar="DIR", help="another checkout to compare with")
    ap.add_argument("--row", nargs=2, type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    import cadquery  # noqa: F401  (import once, outside the timings)

    if args.row:  # one row as JSON (the baseline's subprocess)
        n, sup = int(args.row[0]), (args.row[1] or None)
        print(json.dumps(run(n, sup, args.repeat)))
        return
    print(
        f"{'mesh':>7} {'panels':>6} {'plates':>6} {'geom s':>7} {'solids s':>8} "
        f"{'STEP s':>7} {'total s':>8} {'panels/s':>8} {'solids+STEP /s':>14}"
        + (f" {'base s':>7} {'after/base':>10}" if args.baseline else "")
    )
    for n in args.sizes:
        for sup in (None, 40.0):
            b = baseline(args.baseline, n, sup, args.repeat) if args.baseline else None
            r = run(n, sup, args.repeat)
            rate = r["panels"] / r["total"]
            rate2 = r["panels"] / (r["solids"] + r["step"])
            tail = f" {b['total']:>7.2f} {r['total'] / b['total']:>10.2f}" if b else ""
            print(
                f"{n:>3}x{n:<3} {r['panels']:>6.0f} {r['supports']:>6.0f} {r['geometry']:>7.3f} "
                f"{r['solids']:>8.2f} {r['step']:>7.2f} {r['total']:>8.2f} {rate:>8.1f} "
                f"{rate2:>14.1f}{tail}",
                flush=True,
            )


if __name__ == "__main__":
    main()
