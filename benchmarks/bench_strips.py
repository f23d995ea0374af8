"""Benchmark: strip export, run by hand: ``python benchmarks/bench_strips.py``.

First a nesting table (issue 14): sheets, usage and time of the shelf nester and
of the export's ``auto`` nesting, same run, with their time ratio, for the demo,
the brick-wall hex, the diagonal hex and the 10,000-node demo mesh.

Target: a 10,000-node mesh exported in <= 20 s (issue 14: <= 60 s with nesting)
(``fabkit export strips`` with the
default options: score hinges, labels, 600 x 400 mm sheets, DXF + SVG + PNG per
sheet, hinges.json, assembly.json/.md). Meshes: ``solver.demo_mesh(n, n)``, an
offset K-net with circular collapse (l = 20 mm, R = 538 mm), and
``solver.knet(n, n)`` (straight collapse). Each row times the pipeline's stages
(flatten, parts, nesting, hinge table, DXF, previews) separately (best of
``--repeat``) and then the whole export once more.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import solver
from fabkit import dxf, hinges
from fabkit.features import check_options
from fabkit.nesting import EXPORT_TIME, place
from fabkit.parts import make_parts
from fabkit.strip_export import export_strips
from fabkit.strips import Options, flatten


def stages(mesh: solver.CMesh, opt: Options, out: Path) -> dict[str, float]:
    T = time.perf_counter
    t0 = T()
    metrics = solver.check(mesh)
    lay = flatten(mesh, metrics, opt)
    check_options(lay)
    t1 = T()
    parts = make_parts(lay, (600.0, 400.0), 5.0)
    t1b = T()
    ne = place(parts, (600.0, 400.0), 5.0)
    t2 = T()
    table = hinges.hinge_table(lay, ne)
    hinges.write_json(out / "hinges.json", table)
    t3 = T()
    placed = [dxf.place(sh.parts) for sh in ne.sheets]
    for i, (sh, p) in enumerate(zip(ne.sheets, placed, strict=True)):
        dxf.write_dxf(out / f"s{i}.dxf", p, None, (0, 0, sh.width, sh.height))
    t4 = T()
    for i, (sh, p) in enumerate(zip(ne.sheets, placed, strict=True)):
        dxf.write_svg(out / f"s{i}.svg", p, sh.width, sh.height)
        dxf.write_png(out / f"s{i}.png", p, sh.width, sh.height)
    t5 = T()
    size = sum(f.stat().st_size for f in out.glob("s*.dxf")) / 1e6
    return {
        "strips": len(lay.strips),
        "pieces": len(ne.parts),
        "sheets": len(ne.sheets),
        "engraved": sum(p.n_engrave for p in placed),
        "dxf_mb": size,
        "flatten": t1 - t0,
        "parts": t1b - t1,
        "nest": t2 - t1b,
        "hinges": t3 - t2,
        "dxf": t4 - t3,
        "previews": t5 - t4,
    }


def nesting_table(sizes: list[int], nest_time: float) -> None:
    """Sheets, usage and time of today's shelf nester vs the export's nesting (``auto``
    with ``--nest-time``) in the same run, on the examples of issue 14."""
    meshes = [
        ("demo", solver.demo_mesh()),
        ("brick-wall hex", solver.brickwall(solver.demo_mesh())),
        ("diagonal hex", solver.diagonal_hex_cmesh(solver.demo_mesh(), zero_torsion=True).mesh),
    ]
    meshes += [(f"demo {n}x{n}", solver.demo_mesh(n, n)) for n in sizes]
    print(
        f"{'mesh':>16} {'parts':>5} {'bound':>5} | {'shelf':>5} {'usage%':>6} {'time s':>6} | "
        f"{'auto':>5} {'usage%':>6} {'time s':>6} {'engine':>8} | {'time ratio':>10}"
    )
    for name, mesh in meshes:
        lay = flatten(mesh, solver.check(mesh), Options())
        check_options(lay)
        parts = make_parts(lay, (600.0, 400.0), 5.0)
        t0 = time.perf_counter()
        a = place(parts, engine="shelf")
        t1 = time.perf_counter()
        b = place(parts, engine="auto", time_limit=nest_time)
        t2 = time.perf_counter()
        sa, sb = a.summary(), b.summary()
        print(
            f"{name:>16} {len(parts):>5} {sb['area_bound_sheets']:>5} | {sa['sheets']:>5} "
            f"{sa['usage']:>6.1f} {t1 - t0:>6.2f} | {sb['sheets']:>5} {sb['usage']:>6.1f} "
            f"{t2 - t1:>6.2f} {b.engine:>8} | {(t2 - t1) / (t1 - t0):>9.1f}x"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 50, 100])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--hinge", default="score", choices=["hole", "slot", "score"])
    ap.add_argument("--nesting-only", action="store_true", help="only the nesting table")
    ap.add_argument("--nest-time", type=float, default=EXPORT_TIME, help="spyrrow budget, s")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    nesting_table([n for n in args.sizes if n >= 100] or [100], args.nest_time)
    if args.nesting_only:
        return
    opt = Options(hinge=args.hinge)
    print(
        f"{'mesh':>14} {'nodes':>6} {'strips':>6} {'pieces':>6} {'sheets':>6} {'labels':>7} "
        f"{'DXF MB':>7} {'flat s':>7} {'parts s':>7} {'nest s':>7} {'hinge s':>7} {'dxf s':>6} "
        f"{'prev s':>6} {'export s':>8}"
    )
    for n in args.sizes:
        for name, mesh in (
            ("demo", solver.demo_mesh(n, n)),
            ("knet", solver.knet(n, n, length=20.0, step=0.02)),
        ):
            best: dict[str, float] = {}
            for _ in range(args.repeat):
                with tempfile.TemporaryDirectory() as tmp:
                    row = stages(mesh, opt, Path(tmp))
                if not best or sum(v for k, v in row.items() if k in ("flatten", "dxf")) < sum(
                    v for k, v in best.items() if k in ("flatten", "dxf")
                ):
                    best = row
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                export_strips(mesh, tmp, opt)
                total = time.perf_counter() - t0
            print(
                f"{name + f' {n}x{n}':>14} {mesh.n_vertices:>6} {best['strips']:>6} "
                f"{best['pieces']:>6} {best['sheets']:>6} {best['engraved']:>7} "
                f"{best['dxf_mb']:>7.1f} {best['flatten']:>7.2f} {best['parts']:>7.2f} "
                f"{best['nest']:>7.2f} "
                f"{best['hinges']:>7.2f} {best['dxf']:>6.2f} {best['previews']:>6.2f} "
                f"{total:>8.2f}"
            )
    print("target: 10,000 nodes (100x100) exported in <= 20 s (<= 60 s with nesting, issue 14)")


if __name__ == "__main__":
    main()
