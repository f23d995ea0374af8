"""Node positions from photos: :func:`measure_nodes` (``fabkit photo nodes``), §6.2.

Every node carries an ArUco marker (id = node index) on top of its hinge,
centred on the hinge line at ``v + δ n(v)`` with its plane orthogonal to the
hinge (``fabkit photo markers``). The photos also show the ChArUco board,
which sets the frame and the scale. Pipeline:

1. per photo: the board's corners (camera pose by IPPE + LM), the node markers
   (sub-pixel corners); a marker id outside the design is an error;
2. initial marker poses: centre triangulated from the diagonal intersections
   of its views, orientation from the largest view (IPPE square); photos
   without the board get their pose from the markers (PnP + RANSAC);
3. bundle adjustment of all poses (:mod:`scans.photo.bundle`), then once more
   without the marker views whose corners are off by more than 4 sigma;
4. per marker the 3 x 3 covariance of its centre; a node seen in fewer than
   ``min_views`` photos, or whose centre is less certain than ``max_sigma``,
   is **missing** (reported with the reason, never invented);
5. the found centres (the as-built top boundary ``v + δ n(v)``) and marker
   normals (the hinge directions) are carried onto the design by a rigid best
   fit and measured exactly as ``scan analyze --surface top`` measures its
   nodes (:mod:`scans.asbuilt`, :func:`solver.check`).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh, FormatError
from solver.progress import progress

from .board import BoardSpec, dict_name, dict_size, marker_bits, node_dict
from .bundle import (
    Adjustment,
    Observations,
    _centre_px,
    _triangulate,
    adjust,
    marker_model,
    sigma_scale,
)
from .camera import Camera, load_camera, read_image, rodrigues, rotation_vector
from .design import design_geometry
from .detect import MIN_CORNERS, detect_board, detect_markers
from .edges import refine_quads
from .errors import PhotoError
from .nodes_report import NodesResult, PhotoView

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
U8 = NDArray[np.uint8]


# ------------------------------------------------------------------ detection
@dataclass(frozen=True)
class _Seen:
    board: Any  # BoardView | None
    mk_corners: FloatArray
    mk_ids: IntArray


def _in_board(
    spec: BoardSpec, bv: Any, cam: Camera, pose: FloatArray | None, px: FloatArray
) -> NDArray[np.bool_]:
    """Marker centres (k, 2) that fall on the printed board (false detections in its pattern)."""
    import cv2

    if bv is None or pose is None or len(px) == 0:
        return np.zeros(len(px), dtype=bool)
    W, H = spec.size
    m = 0.3 * spec.square
    quad = np.array([[-m, -m, 0], [W + m, -m, 0], [W + m, H + m, 0], [-m, H + m, 0]], float)
    p, _ = cv2.projectPoints(quad, pose[:3], pose[3:], cam.matrix, cam.dist)
    poly = p.reshape(-1, 1, 2).astype(np.float32)
    return np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), False) >= 0 for x, y in px])


def _board_pose(cam: Camera, spec: BoardSpec, bv: Any) -> FloatArray | None:
    import cv2

    if bv is None or bv.n < MIN_CORNERS:
        return None
    obj = spec.corners()[bv.ids]
    ok, rv, tv = cv2.solvePnP(obj, bv.corners, cam.matrix, cam.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rv, tv = cv2.solvePnPRefineLM(obj, bv.corners, cam.matrix, cam.dist, rv, tv)
    return np.concatenate([np.ravel(rv), np.ravel(tv)])


def _init_markers(
    cam: Camera, seen: list[_Seen], poses: list[FloatArray | None], size: float, ids: IntArray
) -> dict[int, FloatArray]:
    """Initial pose (rvec, centre) of every marker seen in two or more posed photos."""
    import cv2

    M = marker_model(size)
    out: dict[int, FloatArray] = {}
    for mid in ids.tolist():
        rays: list[tuple[FloatArray, FloatArray]] = []
        best: tuple[float, FloatArray] | None = None
        for s, pose in zip(seen, poses, strict=True):
            if pose is None:
                continue
            hit = np.flatnonzero(s.mk_ids == mid)
            if len(hit) != 1:
                continue
            c = s.mk_corners[hit[0]]
            R = rodrigues(pose[:3])[0]
            C = -R.T @ pose[3:]
            x = cam.undistort_points(_centre_px(c)[None])[0]
            d = R.T @ np.array([x[0], x[1], 1.0])
            rays.append((C, d / np.linalg.norm(d)))
            d1, d2 = c[2] - c[0], c[3] - c[1]
            area = 0.5 * abs(float(d1[0] * d2[1] - d1[1] * d2[0]))
            if best is None or area > best[0]:
                ok, rv, tv = cv2.solvePnP(
                    M, c, cam.matrix, cam.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                if ok:
                    Rw = R.T @ rodrigues(np.ravel(rv))[0]
                    best = (area, rotation_vector(Rw))
        if len(rays) >= 2 and best is not None:
            out[mid] = np.concatenate([best[1], _triangulate(rays)])
    return out


def _pose_from_markers(
    cam: Camera, s: _Seen, mk: dict[int, FloatArray], size: float
) -> FloatArray | None:
    import cv2

    M = marker_model(size)
    obj, img = [], []
    for c, mid in zip(s.mk_corners, s.mk_ids.tolist(), strict=True):
        if mid in mk:
            R = rodrigues(mk[mid][:3])[0]
            obj.append(M @ R.T + mk[mid][3:])
            img.append(c)
    if len(obj) < 4:
        return None
    o = np.vstack(obj)
    i = np.vstack(img)
    ok, rv, tv, inl = cv2.solvePnPRansac(
        o,
        i,
        cam.matrix,
        cam.dist,
        reprojectionError=3.0,
        iterationsCount=200,
        flags=cv2.SOLVEPNP_SQPNP,
    )
    if not ok or inl is None or len(inl) < 12:
        return None
    return np.concatenate([np.ravel(rv), np.ravel(tv)])


def _observations(
    spec: BoardSpec, seen: list[_Seen], views: list[int], index: dict[int, int]
) -> tuple[Observations, IntArray]:
    """Flat observation arrays for the photos ``views`` and the markers in ``index``; also the
    design node of every marker-corner row's marker."""
    X = spec.corners()
    bv_, bx, bp, mv, mm, mc, mp = [], [], [], [], [], [], []
    for j, k in enumerate(views):
        s = seen[k]
        if s.board is not None and s.board.n >= MIN_CORNERS:
            bv_.append(np.full(s.board.n, j))
            bx.append(X[s.board.ids])
            bp.append(s.board.corners)
        for c, mid in zip(s.mk_corners, s.mk_ids.tolist(), strict=True):
            if mid in index:
                mv.append(np.full(4, j))
                mm.append(np.full(4, index[mid]))
                mc.append(np.arange(4))
                mp.append(c)
    cat = np.concatenate
    obs = Observations(
        cat(bv_).astype(np.int64) if bv_ else np.zeros(0, np.int64),
        cat(bx) if bx else np.zeros((0, 3)),
        cat(bp) if bp else np.zeros((0, 2)),
        cat(mv).astype(np.int64) if mv else np.zeros(0, np.int64),
        cat(mm).astype(np.int64) if mm else np.zeros(0, np.int64),
        cat(mc).astype(np.int64) if mc else np.zeros(0, np.int64),
        np.vstack(mp) if mp else np.zeros((0, 2)),
    )
    nodes = np.array(sorted(index, key=index.__getitem__), dtype=np.int64)
    return obs, nodes


def _load_inputs(
    images: Sequence[Any], names: Sequence[str] | None, cam: Camera, camera_name: str
) -> tuple[list[U8], list[str]]:
    arrs: list[U8] = []
    labels: list[str] = []
    for k, im in enumerate(images):
        if isinstance(im, (str, os.PathLike)):
            a = read_image(im)
            n = os.fspath(im)
        else:
            a = np.asarray(im)
            n = names[k] if names else f"<image {k}>"
            if a.ndim != 2 or a.dtype != np.uint8:
                raise PhotoError(f"{n}: images must be 8-bit grey (h, w) arrays")
        cam.check_image(a, n, camera_name)
        arrs.append(a)
        labels.append(n)
    return arrs, labels


def _detect_all(
    arrs: list[U8], labels: list[str], spec: BoardSpec, mdict: str, n_nodes: int, cam: Camera
) -> tuple[list[_Seen], list[FloatArray | None]]:
    seen: list[_Seen] = []
    poses: list[FloatArray | None] = []
    foreign: dict[int, list[str]] = {}
    cells = marker_bits(mdict, 0).shape[0]
    for a, n in progress(list(zip(arrs, labels, strict=True)), desc="photos"):
        bv = detect_board(a, spec, n, required=False)
        pose = _board_pose(cam, spec, bv)
        mc, mi = detect_markers(a, mdict)
        if len(mi):
            mc = refine_quads(a, mc, cells, cam.undistort_pixels, cam.distort_pixels)
        on_board = _in_board(spec, bv, cam, pose, mc.mean(axis=1) if len(mc) else np.zeros((0, 2)))
        mc, mi = mc[~on_board], mi[~on_board]
        for i in mi[mi >= n_nodes].tolist():
            foreign.setdefault(int(i), []).append(n)
        keep = mi < n_nodes
        mc, mi = mc[keep], mi[keep]
        # a marker id seen twice in one photo is ambiguous: drop both
        u, cnt = np.unique(mi, return_counts=True)
        dup = np.isin(mi, u[cnt > 1])
        seen.append(_Seen(bv, mc[~dup], mi[~dup]))
        poses.append(pose)
    # a marker that is not a node: in two or more photos it is really there (the wrong design,
    # or a stray marker); in one photo it is a misreading of something else, and dropped
    real = {i: ns for i, ns in foreign.items() if len(ns) >= 2}
    if real:
        i, ns = min(real.items())
        raise FormatError(
            ns[0],
            f"shows {mdict} marker {i} (also in {len(ns) - 1} other photos), "
            f"but the design has nodes 0..{n_nodes - 1} only: is it the right design?",
        )
    for i, ns in foreign.items():
        log.warning("%s: marker %d is not a node of the design (seen once: ignored)", ns[0], i)
    return seen, poses


# ------------------------------------------------------------------ the pipeline
def measure_nodes(
    images: Sequence[Any],
    design: Any,
    camera: Any,
    *,
    board: BoardSpec | None = None,
    marker_dict: str | None = None,
    marker_size: float | None = None,
    offset: float | None = None,
    names: Sequence[str] | None = None,
    min_views: int = 2,
    max_sigma: float | None = None,
    scale_distance: tuple[int, int, float] | None = None,
    scale_sigma: float = 0.0,
) -> NodesResult:
    """Measure the nodes of a built model from photos of its node markers (§6.2).

    Parameters
    ----------
    images : paths or 8-bit grey arrays (the calibrated resolution).
    design : path of a C-mesh or a :class:`solver.CMesh` (mm).
    camera : path of ``camera.json`` or a :class:`scans.photo.camera.Camera`.
    board : the ChArUco board in the photos (default: the camera file's, else the default).
    marker_dict, marker_size : the node markers (``fabkit photo markers``: by default the
        smallest 4 x 4 dictionary with a marker per node, side 0.4 l rounded to 0.5 mm).
    offset : height of the marker centre above the node along the hinge (default δ, half the
        strip width: the top boundary, as ``scan analyze --surface top``).
    min_views : photos a marker must be seen in.
    max_sigma : nodes whose position sigma (largest axis) exceeds this are missing
        (default 0.01 l).
    scale_distance : ``(i, j, D)``: the centres of the markers of nodes ``i`` and ``j`` are
        ``D`` mm apart (measured with a calliper, or two markers on a scale bar); the scale
        then comes from this distance instead of the board's printed size (a board printed
        at the wrong scale, or of unknown size, still gives the camera poses and the frame).
    scale_sigma : the standard deviation of ``D`` (mm), propagated with the photos' own
        uncertainty of the distance into ``scale.sigma_rel`` and the node sigmas.

    Raises
    ------
    FormatError : unreadable photos, wrong resolution for the camera, wrong board,
        markers that are not nodes of the design, no board in any photo.
    PhotoError : too few nodes found to measure anything.
    """
    mesh = _design(design)
    cam, camera_name, cam_board = _camera(camera)
    spec = board or cam_board or BoardSpec()
    mdict = dict_name(marker_dict) if marker_dict else node_dict(mesh.n_vertices)
    if mdict == spec.dict:
        raise PhotoError(f"the node markers must not use the board's dictionary {spec.dict}")
    if mesh.n_vertices > dict_size(mdict):
        raise PhotoError(
            f"{mdict} has {dict_size(mdict)} markers; the design has "
            f"{mesh.n_vertices} nodes (use a larger dictionary)"
        )
    N, lbar, width = design_geometry(mesh)
    size = float(marker_size or max(1.0, round(0.8 * lbar) / 2))
    delta = width / 2 if offset is None else float(offset)
    sig_max = 0.01 * lbar if max_sigma is None else float(max_sigma)
    if len(images) == 0:
        raise PhotoError("no photos given")
    if scale_distance is not None:
        _check_known(scale_distance, scale_sigma, mesh.n_vertices)
    arrs, labels = _load_inputs(images, names, cam, camera_name)
    seen, poses = _detect_all(arrs, labels, spec, mdict, mesh.n_vertices, cam)
    if all(p is None for p in poses):
        raise FormatError(
            labels[0],
            f"no {spec.describe()} board in any of the {len(arrs)} "
            "photos: the board sets the scale",
        )
    all_ids = np.unique(np.concatenate([s.mk_ids for s in seen])) if seen else np.zeros(0, int)
    if len(all_ids) == 0:
        raise FormatError(labels[0], f"no {mdict} node marker in any of the {len(arrs)} photos")
    mk0 = _init_markers(cam, seen, poses, size, all_ids)
    for k, s in enumerate(seen):  # photos without the board: pose from the markers
        if poses[k] is None:
            poses[k] = _pose_from_markers(cam, s, mk0, size)
    mk0 = _init_markers(cam, seen, poses, size, all_ids)
    adj, obs, nodes, used = _adjust_twice(cam, spec, seen, poses, mk0, size)
    scale = None
    if scale_distance is not None:
        adj, obs, scale = _known_distance(
            cam, obs, adj, nodes, size, scale_distance, scale_sigma, mesh.n_vertices
        )
    return _finish(
        cam,
        mesh,
        N,
        lbar,
        width,
        delta,
        adj,
        obs,
        nodes,
        used,
        seen,
        poses,
        labels,
        min_views,
        sig_max,
        spec,
        mdict,
        size,
        design,
        scale,
    )


def _pair_distance(adj: Adjustment, a: int, b: int) -> tuple[float, float]:
    """Distance of the adjusted markers ``a`` and ``b`` (rows) and its sigma from their
    position covariances (their correlation through the shared cameras is left out, which
    overstates the sigma)."""
    d = adj.markers[a, 3:] - adj.markers[b, 3:]
    L = float(np.linalg.norm(d))
    u = d / L
    var = float(u @ (adj.cov_pos[a] + adj.cov_pos[b]) @ u)
    return L, math.sqrt(max(var, 0.0))


def _check_known(
    known: tuple[int, int, float], known_sigma: float, n_nodes: int
) -> tuple[int, int, float]:
    """The ``scale_distance`` checked before any work (two different nodes, D > 0)."""
    try:
        i, j, D = int(known[0]), int(known[1]), float(known[2])
    except (TypeError, ValueError, IndexError):
        raise PhotoError(f"--scale-distance: expected (id1, id2, mm), got {known!r}") from None
    if not D > 0 or not math.isfinite(D):
        raise PhotoError(f"--scale-distance: the distance must be > 0 mm, got {D:g}")
    if not known_sigma >= 0:
        raise PhotoError(f"--scale-distance: the sigma must be >= 0 mm, got {known_sigma:g}")
    if i == j:
        raise PhotoError(f"--scale-distance: two different markers are needed, got {i} twice")
    for v in (i, j):
        if not 0 <= v < n_nodes:
            raise PhotoError(
                f"--scale-distance: marker {v} is not a node of the design (0..{n_nodes - 1})"
            )
    return i, j, D


def _known_distance(
    cam: Camera,
    obs: Observations,
    adj: Adjustment,
    nodes: IntArray,
    size: float,
    known: tuple[int, int, float],
    known_sigma: float,
    n_nodes: int,
) -> tuple[Adjustment, Observations, dict[str, Any]]:
    """The scale from a known distance between two markers instead of the board's size.

    The board's corners are rescaled by the factor that makes the adjusted distance of the
    two markers ``D`` (the board's true size), and the adjustment is rerun from the rescaled
    solution (the markers keep their printed size); any factor left then is applied too.
    Returns the new adjustment and observations and the report's ``scale`` section.
    """
    i, j, D = _check_known(known, known_sigma, n_nodes)
    rows = {int(v): k for k, v in enumerate(nodes.tolist())}
    for v in (i, j):
        if v not in rows:
            raise PhotoError(
                f"--scale-distance: marker {v} was not measured (seen in fewer than 2 photos)"
            )
    a, b = rows[i], rows[j]
    d_board, _ = _pair_distance(adj, a, b)
    s = D / d_board
    obs2 = Observations(
        obs.b_view, obs.b_xyz * s, obs.b_px, obs.m_view, obs.m_marker, obs.m_corner, obs.m_px
    )
    cams = adj.cams.copy()
    cams[:, 3:] *= s
    mk = adj.markers.copy()
    mk[:, 3:] *= s
    adj2 = adjust(cam, obs2, cams, mk, size)
    d2, sd = _pair_distance(adj2, a, b)
    s2 = D / d2
    if abs(s2 - 1) > 1e-12:  # what the markers' own size pulled back: take it out as well
        obs2 = Observations(
            obs2.b_view,
            obs2.b_xyz * s2,
            obs2.b_px,
            obs2.m_view,
            obs2.m_marker,
            obs2.m_corner,
            obs2.m_px,
        )
        mk2 = adj2.markers.copy()
        mk2[:, 3:] *= s2
        cams2 = adj2.cams.copy()
        cams2[:, 3:] *= s2
        adj2 = Adjustment(
            cams2,
            mk2,
            adj2.b_res,
            adj2.m_res,
            adj2.sigma,
            adj2.cov_pos * s2**2,
            adj2.cov_rot,
            adj2.nfev,
            adj2.cost,
            adj2.status,
        )
        sd *= s2
    sigma_rel = math.hypot(sd / D, known_sigma / D)
    factor = s * s2
    log.info("scale from markers %d-%d = %g mm: board x %.6f (+- %.2e)", i, j, D, factor, sigma_rel)
    return (
        adj2,
        obs2,
        {
            "source": "distance",
            "markers": [i, j],
            "distance": D,
            "distance_sigma": known_sigma,
            "distance_by_board": d_board,
            "factor": factor,
            "sigma_rel": sigma_rel,
            "doc": "the scale comes from the known distance of two marker centres: the board's "
            "lengths times factor; sigma_rel combines the photos' uncertainty of that distance "
            "and distance_sigma, and is in the node sigmas (about the model's centroid) and in "
            "mean_edge_sigma",
        },
    )


def _design(design: Any) -> CMesh:
    if isinstance(design, CMesh):
        mesh = design
    elif isinstance(design, (str, os.PathLike)):
        mesh = solver.read(design)
    else:
        raise PhotoError(f"`design` must be a path or a CMesh, got {type(design)}")
    return mesh if mesh.units == "mm" else mesh.to_units("mm")


def _camera(camera: Any) -> tuple[Camera, str, BoardSpec | None]:
    from .camera import board_of

    if isinstance(camera, Camera):
        return camera, "camera", None
    if isinstance(camera, (str, os.PathLike)):
        cam, doc = load_camera(camera)
        return cam, os.fspath(camera), board_of(doc)
    raise PhotoError(f"`camera` must be a camera.json path or a Camera, got {type(camera)}")


def _adjust_twice(
    cam: Camera,
    spec: BoardSpec,
    seen: list[_Seen],
    poses: list[FloatArray | None],
    mk0: dict[int, FloatArray],
    size: float,
) -> tuple[Adjustment, Observations, IntArray, list[int]]:
    used = [k for k, p in enumerate(poses) if p is not None]
    index = {mid: i for i, mid in enumerate(sorted(mk0))}
    obs, nodes = _observations(spec, seen, used, index)
    cams0 = np.array([poses[k] for k in used], dtype=np.float64)
    markers0 = np.array([mk0[m] for m in nodes], dtype=np.float64).reshape(-1, 6)
    adj = adjust(cam, obs, cams0, markers0, size)
    # drop marker views whose corners are off by more than 4 sigma (occluded, misread) and redo
    per = np.linalg.norm(adj.m_res, axis=1).reshape(-1, 4).max(axis=1)
    bad = per > max(4.0 * adj.sigma * math.sqrt(2), 0.5)
    if bad.any():
        keep = np.repeat(~bad, 4)
        # markers left with fewer than two views leave the adjustment (reported missing)
        pairs = np.unique(np.column_stack([obs.m_view[keep], obs.m_marker[keep]]), axis=0)
        nv = np.bincount(pairs[:, 1], minlength=len(nodes))
        stay = nv >= 2
        keep &= stay[obs.m_marker]
        remap = np.cumsum(stay) - 1
        sub = obs.subset_markers(keep)
        obs = Observations(
            sub.b_view, sub.b_xyz, sub.b_px, sub.m_view, remap[sub.m_marker], sub.m_corner, sub.m_px
        )
        nodes = nodes[stay]
        adj = adjust(cam, obs, adj.cams, adj.markers[stay], size)
        log.info("bundle: %d marker views off by > 4 sigma dropped", int(bad.sum()))
    return adj, obs, nodes, used


def _found(
    views: IntArray, seen: list[_Seen], sig: FloatArray, min_views: int, sig_max: float
) -> tuple[NDArray[np.bool_], list[str]]:
    """Which nodes count as measured, and why the others do not."""
    n = len(views)
    seen_count = np.zeros(n, dtype=np.int64)
    for s in seen:
        seen_count[s.mk_ids] += 1
    reason = ["" for _ in range(n)]
    found = np.zeros(n, dtype=bool)
    for v in range(n):
        if views[v] < min_views:
            k, u = int(seen_count[v]), int(views[v])
            reason[v] = (
                "marker not seen in any photo"
                if k == 0
                else f"seen in {k} photo{'s' if k != 1 else ''} (need {min_views})"
                if k < min_views
                else f"seen in {k} photos, {u} kept by the adjustment (need {min_views}; the "
                "others were off by more than 4 sigma, a marker hidden in part or misread, or "
                "had no pose)"
            )
        elif not sig[v] <= sig_max:
            reason[v] = f"position sigma {sig[v]:.3f} mm over {sig_max:.3f} mm"
        else:
            found[v] = True
    return found, reason


def _photo_views(
    adj: Adjustment,
    obs: Observations,
    used: list[int],
    seen: list[_Seen],
    poses: list[FloatArray | None],
    labels: list[str],
) -> list[PhotoView]:
    """Per photo: what was found in it, its residual rms, or why it was not used."""
    rms_view: dict[int, float] = {}
    r2 = np.concatenate([np.sum(adj.b_res**2, axis=1), np.sum(adj.m_res**2, axis=1)])
    vv = np.concatenate([obs.b_view, obs.m_view])
    for j, k in enumerate(used):
        sel = vv == j
        if sel.any():
            rms_view[k] = float(np.sqrt(r2[sel].mean()))
    out = []
    for k, lab in enumerate(labels):
        s = seen[k]
        why = None
        if k not in rms_view:
            why = (
                "no board and too few known markers for a pose"
                if poses[k] is None
                else "nothing seen"
            )
        bc = 0 if s.board is None else int(s.board.n)
        out.append(PhotoView(lab, bc, int(len(s.mk_ids)), k in rms_view, rms_view.get(k), why))
    return out


def _finish(
    cam: Camera,
    mesh: CMesh,
    N: FloatArray,
    lbar: float,
    width: float,
    delta: float,
    adj: Adjustment,
    obs: Observations,
    nodes: IntArray,
    used: list[int],
    seen: list[_Seen],
    poses: list[FloatArray | None],
    labels: list[str],
    min_views: int,
    sig_max: float,
    spec: BoardSpec,
    mdict: str,
    size: float,
    design_arg: Any,
    scale: dict[str, Any] | None = None,
) -> NodesResult:
    from .nodes_report import build_result

    n = mesh.n_vertices
    views = np.zeros(n, dtype=np.int64)
    vm = np.unique(np.column_stack([obs.m_view, obs.m_marker]), axis=0)
    np.add.at(views, nodes[vm[:, 1]], 1)
    pos_w = np.full((n, 3), np.nan)
    ax_w = np.full((n, 3), np.nan)
    cov_w = np.full((n, 3, 3), np.nan)
    pos_w[nodes] = adj.markers[:, 3:]
    ax_w[nodes] = rodrigues(adj.markers[:, :3])[:, :, 2]
    kappa = sigma_scale(cam, obs, adj)
    cov_w[nodes] = adj.cov_pos * kappa**2
    sig = np.sqrt(np.maximum(np.linalg.eigvalsh(np.nan_to_num(cov_w))[:, -1], 0.0))
    found, reason = _found(views, seen, sig, min_views, sig_max)
    pviews = _photo_views(adj, obs, used, seen, poses, labels)
    return build_result(
        mesh=mesh,
        N=N,
        lbar=lbar,
        width=width,
        delta=delta,
        found=found,
        pos_w=pos_w,
        ax_w=ax_w,
        cov_w=cov_w,
        views=views,
        reasons=reason,
        adj=adj,
        photo_views=pviews,
        spec=spec,
        mdict=mdict,
        size=size,
        kappa=kappa,
        design_name=design_arg
        if isinstance(design_arg, str)
        else (os.fspath(design_arg) if isinstance(design_arg, os.PathLike) else "<CMesh>"),
        images=labels,
        sig_max=sig_max,
        min_views=min_views,
        scale=scale,
    )
