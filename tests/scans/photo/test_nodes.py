"""Node positions from synthetic photos: accuracy against the truth, the report, bad inputs,
and agreement with ``scan analyze --surface top`` on the same as-built model."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

import scans
import solver
from scans.asbuilt import found_submesh
from scans.photo import BoardSpec, Camera, PhotoError, SynthCamera, measure_nodes
from scans.photo.design import design_geometry
from scans.photo.scenes import synthesize_nodes

from .conftest import SMALL_BOARD, camera_file

fabkit_cli = pytest.importorskip("fabkit.cli")


def cam_of(cam: SynthCamera) -> Camera:
    return Camera(cam.size, cam.matrix, cam.dist)


def _truth_on(result: Any, truth: dict) -> tuple[float, float]:
    """Edge std/l and sphericity std/l of the true top nodes on the faces the result measured."""
    from scans.asbuilt import star_sphericity

    top = np.array(truth["marker_centres"])
    T = np.array(truth["world_from_design"])
    top = (top - T[:3, 3]) @ T[:3, :3]  # back to the design frame
    axes = np.array(truth["marker_axes"]) @ T[:3, :3]
    m = solver.check(found_submesh(result.design, top, axes, result.found))
    _, _, sph = star_sphericity(result.design, top, axes, result.found, m.edge_length.mean)
    return m.edge_length.std_rel, sph["std_rel"]


@pytest.fixture(scope="module")
def measured(nodes_set: Any, small_design: Any) -> Any:
    d, syn, cam = nodes_set
    res = measure_nodes(
        [d / n for n in syn.names],
        small_design[0],
        Camera(cam.size, cam.matrix, cam.dist),
        board=SMALL_BOARD,
    )
    return res, syn


def test_nodes_against_the_truth(measured: Any) -> None:
    res, syn = measured
    r = res.to_dict()
    assert r["nodes"]["found"] >= 0.9 * r["nodes"]["total"]
    T = np.array(r["registration"]["transform"])
    # the truth carried into the report's design frame by the report's own rule (the rigid
    # fit onto the design), as the reported positions are
    tw_all = np.array(syn.truth["marker_centres"])
    truth = res.to_design_frame(tw_all)
    err = np.linalg.norm(res.positions[res.found] - truth[res.found], axis=1)
    rms = math.sqrt(float(np.mean(err**2)))
    assert rms < 0.06  # mm, 1200 x 800 photos of 8 mm markers at l = 20 mm, the report's frame
    # the same rule, written out: the weighted rigid fit of the true centres onto v + delta n
    from scans.photo.nodes_report import procrustes

    top = res.design.vertices + r["markers"]["offset"] * design_geometry(res.design)[0]
    f = res.found
    w = 1.0 / (np.trace(res.cov[f], axis1=1, axis2=2) / 3)
    Tt = procrustes(tw_all[f], top[f], w)
    assert np.allclose(truth[f], tw_all[f] @ Tt[:3, :3].T + Tt[:3, 3], atol=1e-9)
    # the measurement error proper (after the best rigid fit onto the truth) is what the
    # stated per-axis sigmas describe (sqrt(3) sigma in 3-D)

    tw = np.array(syn.truth["marker_centres"])[res.found]
    Tf = procrustes(tw, res.positions[res.found], np.ones(len(tw)))
    e = np.linalg.norm(tw @ Tf[:3, :3].T + Tf[:3, 3] - res.positions[res.found], axis=1)
    fit_rms = math.sqrt(float(np.mean(e**2)))
    sig = np.array([row["sigma"] for row in res.node_table])[res.found]
    stated = math.sqrt(3) * math.sqrt(float(np.mean(sig**2)))
    assert 0.4 * stated < fit_rms < 2.5 * stated, (fit_rms, stated)
    e_true, s_true = _truth_on(res, syn.truth)
    assert r["edge_length"]["std_rel"] == pytest.approx(e_true, rel=0.15)
    assert r["sphericity"]["std_rel"] == pytest.approx(s_true, rel=0.15)
    # marker normals are the hinge directions: within a degree
    axes = np.array(syn.truth["marker_axes"]) @ T[:3, :3].T
    ang = np.degrees(np.arccos(np.clip(np.sum(res.axes[res.found] * axes[res.found], 1), -1, 1)))
    assert np.median(ang) < 1.0


def test_occluded_and_unseen_markers_are_missing(measured: Any) -> None:
    res, syn = measured
    assert sum(len(v["occluded"]) for v in syn.truth["views"]) > 0  # blobs hid markers
    r = res.to_dict()
    for m in r["nodes"]["missing"]:
        assert "seen in" in m["reason"] or "not seen" in m["reason"] or "sigma" in m["reason"]
        assert np.isnan(res.positions[m["node"]]).all()  # never invented
    assert r["nodes"]["found"] + len(r["nodes"]["missing"]) == r["nodes"]["total"]


def test_report_has_the_scan_report_keys(measured: Any, tmp_path: Any) -> None:
    res, _ = measured
    keys = {
        "status",
        "warnings",
        "units",
        "scan_units",
        "scan",
        "design",
        "registration",
        "nodes",
        "edge_length",
        "sphericity",
        "angle",
        "radius",
        "edges",
        "comparison",
        "distance",
        "metrics",
    }
    r = res.to_dict()
    assert keys <= set(r)
    assert {"found", "total", "missing", "displacement", "confidence"} <= set(r["nodes"])
    assert {"mean", "std", "std_rel", "max_dev_rel", "min", "max"} == set(r["edge_length"])
    files = res.write(tmp_path / "out")
    assert [f.name for f in files] == [
        "report.json",
        "report.html",
        "nodes.csv",
        "edges.csv",
        "as_built.cmesh.json",
    ]
    from scans.photo.report import nodes_report_paths

    written = json.loads(files[0].read_text())
    assert written == json.loads(json.dumps(nodes_report_paths(r, tmp_path / "out"), default=float))
    # paths relative to the report's folder: no absolute path of the photos or the design
    root = str(tmp_path.parent.parent)
    assert written["paths"] == "relative to this report's folder"
    for p in [*written["scan"]["path"], written["design"]["path"]]:
        assert not p.startswith("/") and (tmp_path / "out" / p).resolve().exists(), p
    assert root not in files[0].read_text() and root not in files[1].read_text()
    assert "x (mm)" in files[1].read_text() and "rms (px)" in files[1].read_text()
    assert solver.read(files[4]).n_vertices == res.as_built.n_vertices
    assert "<img src='data:image/png;base64," in files[1].read_text()


def test_cli_nodes_and_bad_inputs(
    nodes_set: Any, small_design: Any, tmp_path: Any, capsys: Any
) -> None:
    d, syn, cam = nodes_set
    imgs = [str(d / n) for n in syn.names[:6]]
    cj = camera_file(tmp_path / "camera.json", cam)
    out = tmp_path / "out"
    rc = fabkit_cli.main(
        [
            "-q",
            "photo",
            "nodes",
            *imgs,
            str(small_design[0]),
            "--camera",
            str(cj),
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["nodes"]["total"] == 30
    # a camera calibrated at another resolution
    other = camera_file(tmp_path / "other.json", cam.scaled(800, 533))
    rc = fabkit_cli.main(
        [
            "-q",
            "photo",
            "nodes",
            *imgs,
            str(small_design[0]),
            "--camera",
            str(other),
            "--out",
            str(tmp_path / "o1"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "other.json" in err and "1200 x 800" in err and len(err.splitlines()) == 1
    # markers that are not nodes of the design (a smaller design)
    small = tmp_path / "d16.cmesh.json"
    solver.write(solver.demo_mesh(rows=4, cols=4), small)
    rc = fabkit_cli.main(
        [
            "-q",
            "photo",
            "nodes",
            *imgs,
            str(small),
            "--camera",
            str(cj),
            "--out",
            str(tmp_path / "o2"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "nodes 0..15 only" in err and len(err.splitlines()) == 1
    # a known distance to a marker that is not a node: refused before any work
    rc = fabkit_cli.main(
        [
            "-q",
            "photo",
            "nodes",
            *imgs,
            str(small_design[0]),
            "--camera",
            str(cj),
            "--out",
            str(tmp_path / "o3"),
            "--scale-distance",
            "0,99,150",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "marker 99 is not a node" in err and len(err.splitlines()) == 1
    for o in ("o1", "o2", "o3"):
        assert not (tmp_path / o).exists()


def test_scale_from_a_known_distance(nodes_set: Any, small_design: Any, measured: Any) -> None:
    """A board believed 1 % smaller than it is (printed at the wrong scale) with the scale from
    the known distance of two markers: lengths right within the stated scale uncertainty."""
    d, syn, cam = nodes_set
    b = SMALL_BOARD
    wrong = BoardSpec(b.squares, 0.99 * b.square, 0.99 * b.marker, b.dict)
    C = np.array(syn.truth["marker_centres"])
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    seen = measured[0].found  # two markers far apart among those the photos show
    i, j = (int(k) for k in np.unravel_index(np.argmax(dist * np.outer(seen, seen)), dist.shape))
    res = measure_nodes(
        [d / n for n in syn.names],
        small_design[0],
        Camera(cam.size, cam.matrix, cam.dist),
        board=wrong,
        scale_distance=(i, j, float(dist[i, j])),
        scale_sigma=0.01,
    )
    sc = res.to_dict()["scale"]
    assert sc["source"] == "distance" and sc["markers"] == [i, j]
    assert 1.004 < sc["factor"] < 1.0102  # the board's lengths were 1/0.99 too short
    assert 0.01 / dist[i, j] < sc["sigma_rel"] < 1e-3  # the calliper's share and the photos'
    # every edge of the found nodes against the truth (board frame): the common scale is right
    f = res.found
    E = small_design[1].edges
    E = E[f[E].all(axis=1)]
    L = np.linalg.norm(res.world_positions[E[:, 0]] - res.world_positions[E[:, 1]], axis=1)
    Lt = np.linalg.norm(C[E[:, 0]] - C[E[:, 1]], axis=1)
    assert abs(L.mean() / Lt.mean() - 1) < 3 * sc["sigma_rel"] + 2e-4
    # the scale's share is in the node sigmas (largest far from the centroid)
    sig = np.array([row["sigma"] for row in res.node_table])[f]
    assert np.all(np.isfinite(sig)) and sc["mean_edge_sigma"] > 0
    with pytest.raises(PhotoError, match="two different markers"):
        measure_nodes([d / syn.names[0]], small_design[0], cam_of(cam), scale_distance=(3, 3, 9))


def test_photo_and_scan_agree_on_one_as_built_model() -> None:
    """``photo nodes`` and ``scan analyze --surface top`` measure one as-built model and agree
    within their stated uncertainties (photo: the adjustment's sigmas and the Monte Carlo sd of
    the metrics; scan: docs/scans.md, node RMS <= 0.0021 l, metrics within 15 %)."""
    design = solver.demo_mesh(rows=7, cols=6)
    sim = scans.simulate(design, seed=11, points=80_000, surface="top", holes=1)
    rep = scans.analyze(sim.points, design, surface="top", units="mm", seed=0)
    scan = rep.to_dict()
    cam = SynthCamera().scaled(1200, 800)
    syn = synthesize_nodes(
        design, as_built=sim.as_built, views=10, camera=cam, board=SMALL_BOARD, seed=3
    )
    res = measure_nodes(
        list(syn.images), design, Camera(cam.size, cam.matrix, cam.dist), board=SMALL_BOARD
    )
    photo = res.to_dict()
    u = photo["uncertainty"]
    for key, name in (("edge_length", "edge_length_std_rel"), ("sphericity", "sphericity_std_rel")):
        p, s = photo[key]["std_rel"], scan[key]["std_rel"]
        allowed = 3 * math.hypot(u[name]["sd"], 0.15 * s / 2) + abs(u[name]["bias"])
        assert abs(p - s) <= allowed, (key, p, s, allowed)
    # node by node, after one rigid fit of the photo's nodes onto the scan's
    from scans.photo.nodes_report import procrustes

    _, lbar, _ = design_geometry(design)
    sp = np.array([[row["x"], row["y"], row["z"]] for row in rep.node_table])
    both = np.array([bool(row["found"]) for row in rep.node_table]) & res.found
    assert both.sum() >= 0.85 * design.n_vertices
    T = procrustes(res.positions[both], sp[both], np.ones(int(both.sum())))
    d = np.linalg.norm(res.positions[both] @ T[:3, :3].T + T[:3, 3] - sp[both], axis=1)
    rms = math.sqrt(float(np.mean(d**2)))
    sig = photo["nodes"]["sigma"]["rms"]
    assert rms <= 2 * math.sqrt(3 * sig**2 + (0.0021 * lbar) ** 2), (rms, sig)


def test_markers_hidden_by_the_strip_walls() -> None:
    """A curved model (strips of a sphere of radius 147 mm) photographed from low views: its
    strip walls hide markers wholly or in part. The hidden ones are missing with a reason or
    measured as well as the others (a partly hidden marker's views are dropped, not believed)."""
    knet = solver.knet(7, 5, length=20.0, step=0.4, angle=80.0, turning_u=3.0, turning_v=-2.0)
    design = solver.offset(knet, -20.0)
    cam = SynthCamera().scaled(1200, 800)
    syn = synthesize_nodes(
        design,
        views=8,
        camera=cam,
        board=SMALL_BOARD,
        seed=7,
        elevation=(12.0, 28.0),
        occlusion=0.0,
    )
    hid = [v["hidden_by_walls"] for v in syn.truth["views"]]
    assert sum(0.05 < f < 0.95 for h in hid for f in h.values()) >= 20  # partly hidden views
    assert sum(f == 1.0 for h in hid for f in h.values()) >= 5  # wholly hidden views
    res = measure_nodes(list(syn.images), design, cam_of(cam), board=SMALL_BOARD)
    r = res.to_dict()
    f = res.found
    assert 0.75 * design.n_vertices <= f.sum() < design.n_vertices
    for m in r["nodes"]["missing"]:
        assert m["reason"] and np.isnan(res.positions[m["node"]]).all()
    err = np.linalg.norm(res.positions - res.to_design_frame(syn.truth["marker_centres"]), axis=1)
    sig = np.array([row["sigma"] for row in res.node_table])
    assert math.sqrt(float(np.mean(err[f] ** 2))) <= 0.06  # mm
    assert np.max(err[f] / (math.sqrt(3) * sig[f])) < 3.5  # no node far off its stated sigma
