# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 · Measuring with a camera: calibration, cut strips, node positions
#
# §6.2 of the paper measured its built models with a laser scanner (edge std 0.009 l,
# sphericity std 0.006 l at l = 20 mm, so about 0.06 mm must be resolved). `scans.photo`
# does the same with a camera and two printed things: a ChArUco board (the ruler) and one
# ArUco marker per node. Every photo here is synthesized with a known truth (a renderer of
# its own, sharing no projection code with the measurement), so each step is compared with
# what it should find. Small images keep the notebook fast; `benchmarks/bench_photo.py`
# runs the full-size figures.

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import fabkit
import scans.photo as ph
import solver

out = Path(tempfile.mkdtemp(prefix="fabkit-nb06-"))
small_board = ph.BoardSpec((5, 4), 24.0, 18.0, "5X5_50")  # so small photos show the model large

# %% [markdown]
# ## 1 · Calibrate the camera from photos of the board
# Six views of the default board (9 x 6 squares of 30 mm) at 800 x 533 pixels, blur 1 px,
# noise 2 grey levels. The truth: focal length, distortion and every corner's pixel.

# %%
true_cam = ph.SynthCamera().scaled(800, 533)
views = ph.synthesize_calibration(views=6, camera=true_cam, seed=3, ss=2)
cal = ph.calibrate(list(views.images), names=list(views.names))
f_err = cal.camera.focal / true_cam.fx - 1
print(
    f"{sum(v.used for v in cal.views)} of {len(cal.views)} views used; reprojection rms "
    f"{cal.rms_px:.3f} px; focal {cal.camera.focal:.1f} px (truth {true_cam.fx:.1f}, "
    f"{100 * f_err:+.3f} %); k1 {cal.camera.dist[0]:+.4f} (truth {true_cam.k1:+.4f})"
)
fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
ax[0].imshow(views.images[0], cmap="gray")
ax[0].set_title("a calibration view (synthesized)")
ax[0].set_axis_off()
c = np.vstack([np.array(list(v["corners"].values())) for v in views.truth["views"]])
ax[1].plot(c[:, 0], c[:, 1], ".", ms=2)
ax[1].set_xlim(0, 800)
ax[1].set_ylim(533, 0)
ax[1].set_aspect("equal")
ax[1].set_title("where the corners were (coverage), px")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 2 · Inspect cut strips beside the board
# The strips of an offset K-net (its strips collapse onto circles of the sphere radius R,
# so every strip is an arc of radius R), exported with pin holes and a kerf of 0.2 mm, then
# "cut" 0.05 mm wider than planned and scanned at 150 dpi beside the small board.

# %%
knet = solver.knet(7, 5, length=20.0, step=0.4, angle=80.0, turning_u=3.0, turning_v=-2.0)
mesh = solver.offset(knet, -20.0)
R = solver.check(mesh).radius
strips_dir = out / "strips"
fabkit.export_strips(mesh, strips_dir, fabkit.Options(hinge="hole", kerf=0.2))
scan = ph.synthesize_strips(strips_dir, count=2, dpi=150, board=small_board, seed=1)
insp = ph.inspect_strips(scan.images[0], strips_dir, board=small_board)
truth_parts = {p["part"]: p for p in scan.truth["parts"]}
rows = []
for p in insp.to_dict()["parts"]:
    t = truth_parts[p["part"]]
    station_err = np.nanmax(
        np.abs(
            np.array([np.nan if h["measured"] is None else h["measured"] for h in p["hinges"]])
            - np.array(t["stations"])
        )
    )
    rows.append(
        (
            p["part"],
            p["length"]["measured"],
            t["length"],
            p["radius"]["measured"],
            t["radius"],
            station_err,
            p["kerf"]["from_width"],
            t["kerf"],
        )
    )
    print(
        f"piece {p['part']} ({p['match']['by']}): length {p['length']['measured']:.3f} mm "
        f"(truth {t['length']:.3f}), radius {p['radius']['measured']:.2f} mm (truth "
        f"{t['radius']:.2f}, sphere radius R {R:.2f}), worst station {station_err:.3f} mm, kerf "
        f"{p['kerf']['from_width']:.3f} mm (truth {t['kerf']:.3f})"
    )
files = insp.write(out / "strips-report")
plt.figure(figsize=(8, 3))
plt.imshow(scan.images[0], cmap="gray")
plt.title("the scan: two cut pieces beside the board (150 dpi)")
plt.axis("off")
plt.show()

# %% [markdown]
# ## 3 · Node positions of a built model from photos of its markers
# An as-built copy of a 6 x 5 demo model with the paper's deviations (edge std 0.009 l,
# sphericity std 0.006 l), a marker on top of every hinge, photographed 8 times from around
# it (1000 x 667 px) beside the small board, the strip walls drawn (they can hide markers).
# The bundle adjustment gives every node with its uncertainty; the positions are reported in
# the design's frame (the rigid best fit onto the design, as `scan analyze` does), and the
# truth is carried into that frame by the same rule to compare.

# %%
design = solver.demo_mesh(rows=6, cols=5)
node_cam = ph.SynthCamera().scaled(1000, 667)
photos = ph.synthesize_nodes(design, views=8, camera=node_cam, board=small_board, seed=5)
res = ph.measure_nodes(
    list(photos.images),
    design,
    ph.Camera(node_cam.size, node_cam.matrix, node_cam.dist),
    board=small_board,
    names=list(photos.names),
)
r = res.to_dict()
truth_world = np.array(photos.truth["marker_centres"])
truth_here = res.to_design_frame(truth_world)
f = res.found
err = np.linalg.norm(res.positions[f] - truth_here[f], axis=1)
sigma = np.array([row["sigma"] for row in res.node_table])[f]
node_rms = float(np.sqrt(np.mean(err**2)))
t_top = photos.truth["metrics_top"]
print(
    f"{r['nodes']['found']}/{r['nodes']['total']} nodes found; node error rms {node_rms:.4f} mm"
    f" (stated sqrt(3) sigma rms {np.sqrt(3 * np.mean(sigma**2)):.4f} mm); edge std/l "
    f"{r['edge_length']['std_rel']:.4f} (truth {t_top['edge_length']['std_rel']:.4f}), "
    f"sphericity std/l {r['sphericity']['std_rel']:.4f} "
    f"(truth {t_top['sphericity']['std_rel']:.4f})"
)
fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
ax[0].imshow(photos.images[0], cmap="gray")
ax[0].set_title("a photo of the model (synthesized)")
ax[0].set_axis_off()
ax[1].hist(err / (np.sqrt(3) * sigma), bins=15, color="#2b5d8a")
ax[1].set_xlabel("node error / (sqrt(3) x stated sigma)")
ax[1].set_ylabel("nodes")
fig.tight_layout()
plt.show()
res.write(out / "nodes-report")

# %% [markdown]
# `nodes-report/report.json` has the keys of `scan analyze`'s report (`edge_length`,
# `sphericity`, `angle`, `nodes` {found, total}, ...), so photo and scan results compare
# directly; `report.html` shows the figures and tables with their units.

# %% [markdown]
# ## Checks (this notebook is executed by the test suite)

# %%
assert cal.rms_px < 0.3 and abs(f_err) < 5e-3  # 6 small views: focal within 0.5 %
for part, L, L_true, rad, rad_true, st_err, kerf, kerf_true in rows:
    assert abs(L / L_true - 1) < 1e-3, (part, L, L_true)  # length within 0.1 %
    assert abs(rad / rad_true - 1) < 2e-3 and abs(rad_true / R - 1) < 2e-3  # arcs of radius R
    assert st_err < 0.1 and abs(kerf - kerf_true) < 0.03  # stations 0.1 mm, kerf 0.03 mm
assert r["nodes"]["found"] >= 0.8 * r["nodes"]["total"]
assert np.isnan(res.positions[~f]).all()  # missing nodes are never invented
assert node_rms <= 0.06  # mm, in the report's design frame
top = photos.truth["metrics_top"]
assert abs(r["edge_length"]["std_rel"] / top["edge_length"]["std_rel"] - 1) < 0.25
assert abs(r["edge_length"]["mean"] / top["edge_length"]["mean"] - 1) < 1e-3
assert sorted(p.name for p in files) == ["hinges.csv", "strips_report.html", "strips_report.json"]
