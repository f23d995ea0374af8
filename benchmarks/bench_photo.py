"""Photo measurement against the issue's targets, on synthesized photos with known truth.

    .venv/bin/python benchmarks/bench_photo.py [--part calibration|strips|nodes|all]
                                               [--seeds 10] [--views 20] [--quick]

* calibration: 15 views of the default board at 2400 x 1600, blur 1 px, noise 2 grey
  levels; targets: reprojection rms <= 0.3 px, focal length within 0.1 %, ChArUco
  corner error rms <= 0.25 px (against the renderer's exact corners).
* strips: pieces of an `export strips` folder (arc bands R = 147 mm with pin holes,
  kerf 0.2 mm; the demo's R = 538 mm score-line bands) scanned at 300 dpi; targets:
  length and radius within 0.1 %, hinge stations within 0.1 mm.
* nodes: the demo model (240 nodes, l = 20 mm, the paper's as-built magnitudes) from
  ``--views`` photos at 2400 x 1600 on ``--seeds`` seeds; targets: node 3-D rms <= 0.06 mm
  (the reported positions against the truth carried into the report's design frame by the
  report's own rule, ``NodesResult.to_design_frame``; also printed: against the board),
  edge std/l and sphericity std/l within 15 % of the truth (goal 5 %), <= 30 s for 20
  photos (measurement only; rendering is not timed).

Rendering takes longer than measuring (about 3 to 6 s per 2400 x 1600 photo here);
``--quick`` halves the image sizes and seeds to get a first look.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import solver
from scans.asbuilt import found_submesh, star_sphericity
from scans.photo import BoardSpec, Camera, SynthCamera, calibrate, inspect_strips, measure_nodes
from scans.photo.detect import detect_board
from scans.photo.nodes_report import procrustes
from scans.photo.scenes import synthesize_calibration, synthesize_nodes
from scans.photo.strip_scenes import synthesize_strips


def bench_calibration(size: tuple[int, int], views: int = 15) -> bool:
    cam = SynthCamera().scaled(*size)
    t = time.perf_counter()
    syn = synthesize_calibration(views=views, camera=cam, seed=1, steep=True)
    t_render = time.perf_counter() - t
    t = time.perf_counter()
    cal = calibrate(list(syn.images), names=list(syn.names))
    t_cal = time.perf_counter() - t
    errs = []
    for img, tv in zip(syn.images, syn.truth["views"], strict=True):
        bv = detect_board(img, BoardSpec(), required=False)
        if bv is not None:
            errs += [
                c - np.array(tv["corners"][str(i)])
                for i, c in zip(bv.ids, bv.corners, strict=True)
                if str(i) in tv["corners"]
            ]
    corner = float(np.sqrt(np.mean(np.sum(np.array(errs) ** 2, axis=1))))
    f_err = cal.camera.focal / cam.fx - 1
    ok = cal.rms_px <= 0.3 and abs(f_err) <= 1e-3 and corner <= 0.25
    print(
        f"calibration {size[0]}x{size[1]}, {views} views: rms {cal.rms_px:.3f} px (<= 0.3), "
        f"focal {100 * f_err:+.4f} % (within 0.1 %), corner rms {corner:.3f} px (<= 0.25) "
        f"over {len(errs)} corners; used {sum(v.used for v in cal.views)}/{views}; render "
        f"{t_render:.1f} s, calibrate {t_cal:.1f} s -> {'met' if ok else 'NOT met'}"
    )
    return ok


def _export(tmp: Path) -> list[tuple[str, Path]]:
    import fabkit

    k = solver.knet(7, 5, length=20.0, step=0.4, angle=80.0, turning_u=3.0, turning_v=-2.0)
    a = tmp / "arcs"
    fabkit.export_strips(solver.offset(k, -20.0), a, fabkit.Options(hinge="hole", kerf=0.2))
    b = tmp / "demo"
    fabkit.export_strips(solver.demo_mesh(), b, fabkit.Options())
    return [("arc bands R 147 mm, holes, kerf 0.2", a), ("demo bands R 538 mm, scores", b)]


def bench_strips(dpi: float, seeds: int) -> bool:
    ok_all = True
    with tempfile.TemporaryDirectory() as td:
        board = BoardSpec((5, 4), 24.0, 18.0, "5X5_50")
        for name, d in _export(Path(td)):
            for seed in range(seeds):
                syn = synthesize_strips(d, count=2, dpi=dpi, board=board, seed=seed)
                t = time.perf_counter()
                res = inspect_strips(syn.images[0], d, board=board)
                dt = time.perf_counter() - t
                truth = {p["part"]: p for p in syn.truth["parts"]}
                worst_l = worst_r = worst_s = 0.0
                for p in res.to_dict()["parts"]:
                    tr = truth.get(p["part"] or "")
                    if tr is None:
                        continue
                    worst_l = max(worst_l, abs(p["length"]["measured"] / tr["length"] - 1))
                    if tr["radius"]:
                        worst_r = max(worst_r, abs(p["radius"]["measured"] / tr["radius"] - 1))
                    m = np.array(
                        [
                            h["measured"] if h["measured"] is not None else np.nan
                            for h in p["hinges"]
                        ]
                    )
                    worst_s = max(worst_s, float(np.nanmax(np.abs(m - np.array(tr["stations"])))))
                ok = worst_l <= 1e-3 and worst_r <= 1e-3 and worst_s <= 0.1
                ok_all &= ok
                print(
                    f"strips {name}, seed {seed}, {dpi:.0f} dpi {syn.images[0].shape[1]}x"
                    f"{syn.images[0].shape[0]}: length {100 * worst_l:.3f} %, radius "
                    f"{100 * worst_r:.3f} %, stations {worst_s:.3f} mm (worst); {dt:.1f} s "
                    f"-> {'met' if ok else 'NOT met'}"
                )
    return ok_all


def bench_nodes(size: tuple[int, int], views: int, seeds: int) -> bool:
    design = solver.demo_mesh()
    cam = SynthCamera().scaled(*size)
    ok_all = True
    rows = []
    for seed in range(seeds):
        t = time.perf_counter()
        syn = synthesize_nodes(design, views=views, camera=cam, seed=100 + seed)
        t_render = time.perf_counter() - t
        t = time.perf_counter()
        res = measure_nodes(
            list(syn.images), design, Camera(cam.size, cam.matrix, cam.dist), names=list(syn.names)
        )
        t_meas = time.perf_counter() - t
        r = res.to_dict()
        f = res.found
        tw = np.array(syn.truth["marker_centres"])
        # node error in the report's design frame: the reported positions against the truth
        # carried into that frame by the report's own rule (rigid fit onto the design)
        err = np.linalg.norm(res.positions[f] - res.to_design_frame(tw)[f], axis=1)
        rms = math.sqrt(float(np.mean(err**2)))
        # against the board (the frame the photos were taken in): adds the board frame's own
        # error, a rigid motion of the whole model against the board
        e_b = np.linalg.norm(res.world_positions[f] - tw[f], axis=1)
        board_rms = math.sqrt(float(np.mean(e_b**2)))
        Tb = procrustes(tw[f], res.world_positions[f], np.ones(int(f.sum())))
        tilt = math.degrees(math.acos(min(1.0, (np.trace(Tb[:3, :3]) - 1) / 2))) * 3600
        # the measurement error proper: after the best rigid fit onto the truth
        e2 = np.linalg.norm(tw[f] @ Tb[:3, :3].T + Tb[:3, 3] - res.world_positions[f], axis=1)
        fit_rms = math.sqrt(float(np.mean(e2**2)))
        # the truth on the faces and stars the photos measured (and on all of them)
        Tw = np.array(syn.truth["world_from_design"])
        top = (tw - Tw[:3, 3]) @ Tw[:3, :3]
        ax = np.array(syn.truth["marker_axes"]) @ Tw[:3, :3]
        m = solver.check(found_submesh(design, top, ax, res.found))
        _, _, sph = star_sphericity(design, top, ax, res.found, m.edge_length.mean)
        e_dev = r["edge_length"]["std_rel"] / m.edge_length.std_rel - 1
        s_dev = r["sphericity"]["std_rel"] / sph["std_rel"] - 1
        ok = rms <= 0.06 and abs(e_dev) <= 0.15 and abs(s_dev) <= 0.15
        ok_all &= ok
        rows.append((e_dev, s_dev, rms, t_meas))
        print(
            f"nodes seed {100 + seed}: {r['nodes']['found']}/{r['nodes']['total']} found, node "
            f"rms {rms:.4f} mm (<= 0.06; best rigid fit {fit_rms:.4f}; against the board "
            f'{board_rms:.4f}, model turned {tilt:.0f}" against it; stated sqrt(3) sigma '
            f"{math.sqrt(3) * r['nodes']['sigma']['rms']:.4f}), edge std/l "
            f"{r['edge_length']['std_rel']:.5f} (truth {m.edge_length.std_rel:.5f}, "
            f"{100 * e_dev:+.1f} %), sphericity std/l {r['sphericity']['std_rel']:.5f} "
            f"(truth {sph['std_rel']:.5f}, {100 * s_dev:+.1f} %); {views} photos "
            f"{size[0]}x{size[1]}: measure {t_meas:.1f} s (<= 30 s), render {t_render:.0f} s "
            f"-> {'met' if ok else 'NOT met'}"
        )
        sys.stdout.flush()
    a = np.array(rows)
    print(
        f"nodes over {seeds} seeds: edge dev {100 * np.abs(a[:, 0]).max():.1f} % worst, "
        f"sphericity dev {100 * np.abs(a[:, 1]).max():.1f} % worst, node rms "
        f"{a[:, 2].max():.4f} mm worst, measure {a[:, 3].max():.1f} s worst"
    )
    return ok_all and bool(a[:, 3].max() <= 30.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--part", choices=["calibration", "strips", "nodes", "all"], default="all")
    ap.add_argument("--seeds", type=int, default=10, help="nodes: seeds (default 10)")
    ap.add_argument("--views", type=int, default=20, help="nodes: photos per seed (default 20)")
    ap.add_argument("--quick", action="store_true", help="half-size images, fewer seeds")
    a = ap.parse_args()
    size = (1200, 800) if a.quick else (2400, 1600)
    ok = True
    if a.part in ("calibration", "all"):
        ok &= bench_calibration(size)
    if a.part in ("strips", "all"):
        ok &= bench_strips(150.0 if a.quick else 300.0, 1 if a.quick else 2)
    if a.part in ("nodes", "all"):
        ok &= bench_nodes(size, a.views, max(1, a.seeds // (3 if a.quick else 1)))
    print("all targets met" if ok else "some targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
