"""Synthetic photo sets with known truth: :func:`synthesize` (``fabkit photo simulate``).

Three scenes, each rendered by :mod:`scans.photo.synth` (inverse warping
with its own camera model, independent of the measuring code) and degraded
by blur, noise, uneven light and occluding blobs:

* ``calibration``: a ChArUco board on a table seen from ``views`` poses
  (tilts up to 50°, optionally one steep view at 65–70°, the board moved
  around the frame so the corners reach its edges). Truth: the camera, each
  pose and the exact pixel position of every ChArUco corner.
* ``strips``: cut strips (the parts of an ``export strips`` folder, as cut
  with a known kerf and scale error) lying beside the board, seen from above
  like a flatbed scan at ``dpi``. Truth: per part its true length, width,
  arc radius, hinge stations and kerf.
* ``nodes``: an as-built model of a design (:func:`scans.simulate.as_built_model`
  deviations, or one given) with an ArUco marker on top of every hinge (centre
  ``v + δ n(v)``, plane orthogonal to the hinge) and its strip walls (which hide
  the markers behind them), standing beside the board, photographed from
  ``views`` directions around it. Truth: marker centres and
  axes in the board frame, the as-built meshes and their ``solver.check`` metrics.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh
from solver.geometry import normalize
from solver.io import OutputFolder

from .board import BoardSpec, marker_bits
from .design import design_geometry
from .errors import PhotoError
from .synth import (
    SynthCamera,
    Texture,
    board_texture,
    degrade,
    look_at,
    marker_texture,
    noise_texture,
    occlude,
    render_plane,
    render_squares,
    render_walls,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
U8 = NDArray[np.uint8]

SCENES = ("calibration", "strips", "nodes")


@dataclass(frozen=True)
class Synthesized:
    """Rendered images (8-bit grey) with their names and the truth (``truth.json``)."""

    images: tuple[U8, ...]
    names: tuple[str, ...]
    truth: dict[str, Any] = field(default_factory=dict)

    def write(
        self, out_dir: str | os.PathLike[str], inputs: Sequence[str | os.PathLike[str]] = ()
    ) -> list[Path]:
        """Write the images (PNG) and ``truth.json`` into ``out_dir``, all or nothing."""
        import cv2

        from .report import put

        with OutputFolder(out_dir, inputs=inputs, error=PhotoError) as stage:
            for img, name in zip(self.images, self.names, strict=True):
                ok, buf = cv2.imencode(".png", img)
                if not ok:
                    raise PhotoError(f"{name}: PNG encoding failed")
                put(stage, name, buf.tobytes())
            put(stage, "truth.json", json.dumps(self.truth, indent=1, allow_nan=False) + "\n")
        out = Path(out_dir)
        return [out / n for n in (*self.names, "truth.json")]


def table_texture(rng: np.random.Generator, extent: float = 3000.0) -> Texture:
    """A dark mottled table top around the origin, 5 mm texels."""
    n = int(extent / 5.0)
    g = noise_texture((n, n), rng, 70.0, 10.0, 4.0)
    return Texture(g, np.ones_like(g), 5.0, origin=(-extent / 2, -extent / 2))


def _project(cam: SynthCamera, pose: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    Xc = X @ pose[:3, :3].T + pose[:3, 3]
    return cam.project(Xc), Xc[:, 2]


def _inside(
    cam: SynthCamera, px: FloatArray, z: FloatArray, margin: float = 8.0
) -> NDArray[np.bool_]:
    w, h = cam.size
    return (
        (z > 0)
        & (px[:, 0] > margin)
        & (px[:, 0] < w - 1 - margin)
        & (px[:, 1] > margin)
        & (px[:, 1] < h - 1 - margin)
    )


def calibration_poses(
    cam: SynthCamera,
    spec: BoardSpec,
    n: int,
    rng: np.random.Generator,
    *,
    max_tilt: float = 50.0,
    steep: bool = False,
) -> list[FloatArray]:
    """``n`` camera poses (4 x 4 world-to-camera) that each see most of the board.

    The board fills 35–75 % of the image width and is moved about the frame
    (so that its corners reach the frame's edges, where distortion shows);
    with ``steep`` the last view looks at the board 65–70° off its normal.
    """
    W, H = spec.size
    c = np.array([W / 2, H / 2, 0.0])
    X = spec.corners()
    poses: list[FloatArray] = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > 200 * n:
            raise PhotoError("cannot place calibration views (camera or board too small?)")
        last_steep = steep and len(poses) == n - 1
        tilt = rng.uniform(65.0, 70.0) if last_steep else rng.uniform(5.0, max_tilt)
        az = rng.uniform(0.0, 2 * math.pi)
        frac = rng.uniform(0.35, 0.75) if not last_steep else rng.uniform(0.5, 0.7)
        d = cam.fx * W / (frac * cam.size[0])
        # look beside the board so that it lands off-centre
        shift = rng.uniform(-0.5, 0.5, 2) * (1 - frac) * np.array([W, H]) * 1.6
        target = c - np.array([shift[0], shift[1], 0.0])
        t = math.radians(tilt)
        eye = target + d * np.array(
            [math.sin(t) * math.cos(az), math.sin(t) * math.sin(az), -math.cos(t)]
        )
        pose = look_at(eye, target, np.array([0.0, -1.0, 0.0]), rng.uniform(-30.0, 30.0))
        px, z = _project(cam, pose, X)
        if _inside(cam, px, z).mean() >= (0.6 if not last_steep else 0.8):
            poses.append(pose)
    return poses


def synthesize_calibration(
    *,
    views: int = 15,
    camera: SynthCamera | None = None,
    board: BoardSpec | None = None,
    seed: int = 0,
    blur: float = 1.0,
    noise: float = 2.0,
    light: float = 0.25,
    occlusions: int = 1,
    steep: bool = False,
    ss: int = 3,
) -> Synthesized:
    """Views of a ChArUco board for ``fabkit photo calibrate``, with the exact corners.

    ``occlusions`` blobs are drawn on every other view over random board
    corners (a finger on the board).
    """
    cam = camera or SynthCamera()
    spec = board or BoardSpec()
    rng = np.random.default_rng(seed)
    tex = board_texture(spec)
    table = table_texture(rng)
    poses = calibration_poses(cam, spec, views, rng, steep=steep)
    X = spec.corners()
    images: list[U8] = []
    truth_views: list[dict[str, Any]] = []
    for k, pose in enumerate(poses):
        img = render_plane(cam, pose, [table, tex], ss=ss)
        px, z = _project(cam, pose, X)
        vis = _inside(cam, px, z, margin=0.0)
        occ: list[list[float]] = []
        if occlusions and k % 2 == 1:
            pick = rng.choice(
                np.flatnonzero(vis), size=min(occlusions, int(vis.sum())), replace=False
            )
            side = float(np.median(np.linalg.norm(np.diff(px[vis], axis=0), axis=1)))
            img = occlude(img, rng, px[pick], 0.6 * side)
            occ = px[pick].tolist()
        images.append(degrade(img, rng, blur=blur, noise=noise, light=light))
        truth_views.append(
            {
                "image": f"view-{k + 1:03d}.png",
                "pose": pose.tolist(),
                "corners": {str(i): px[i].tolist() for i in np.flatnonzero(vis)},
                "occluded_near": occ,
                "tilt_deg": float(math.degrees(math.acos(min(1.0, abs(pose[2, 2]))))),
            }
        )
    truth = {
        "format": "fabkit-photo-truth",
        "scene": "calibration",
        "seed": seed,
        "camera": cam.to_dict(),
        "board": spec.to_dict(),
        "degradation": {"blur_px": blur, "noise_grey": noise, "light": light, "supersampling": ss},
        "views": truth_views,
        "units": "mm",
    }
    return Synthesized(tuple(images), tuple(v["image"] for v in truth_views), truth)


# ------------------------------------------------------------------ nodes
def perturbed(
    design: CMesh,
    *,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    normal_std_deg: float = 0.5,
    seed: int = 0,
) -> CMesh:
    """An as-built copy of ``design`` whose edge std/l and sphericity std/l are near the targets.

    Nodes move by ``a Z_t + b z_n n(v)`` (random tangential field, random
    heights along the hinge); ``a`` and ``b`` are scaled by a fixed-point
    iteration on :func:`solver.check` (§6.2's two numbers). Hinge directions
    are tilted by about ``normal_std_deg`` (rms).
    """
    rng = np.random.default_rng(seed)
    N0, lbar, _ = design_geometry(design)
    V0 = design.vertices
    Z = rng.standard_normal(V0.shape)
    Zt = Z - np.einsum("ij,ij->i", Z, N0)[:, None] * N0
    zn = rng.standard_normal(len(V0))
    T = rng.standard_normal(V0.shape)
    T -= np.einsum("ij,ij->i", T, N0)[:, None] * N0
    N1 = normalize(N0 + math.radians(normal_std_deg) / math.sqrt(2) * T)
    base = solver.check(design.with_normals(N0)).summary
    e0, s0 = base["edge_length"]["std_rel"], base["sphericity"]["std_rel"]
    want_e, want_s = math.hypot(edge_std, e0), math.hypot(sphericity_std, s0)
    a, b = edge_std * lbar, sphericity_std * lbar
    mesh = design.with_normals(N1)
    for _ in range(15):
        mesh = design.with_vertices(V0 + a * Zt + b * zn[:, None] * N0).with_normals(N1)
        m = solver.check(mesh).summary
        e, sp = m["edge_length"]["std_rel"], m["sphericity"]["std_rel"]
        if abs(e - want_e) < 1e-4 * want_e and abs(sp - want_s) < 1e-4 * max(want_s, 1e-9):
            break
        a *= want_e / e if e > 0 and edge_std > 0 else 1.0
        b *= want_s / sp if sp > 0 and sphericity_std > 0 else 1.0
    return mesh


def _top(mesh: CMesh, N: FloatArray, delta: float) -> CMesh:
    return mesh.with_vertices(mesh.vertices + delta * N).with_normals(N)


def _place(
    top: FloatArray, low: FloatArray, N: FloatArray, spec: BoardSpec, rng: np.random.Generator
) -> FloatArray:
    """4 x 4 world-from-design: mean hinge direction up (-z), random turn about it, the model
    beside the board with its lowest strip edge on the table."""
    up = normalize(N.mean(axis=0, keepdims=True))[0]
    z = -up  # world +z (into the table) is the design's -up
    a = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(z, a)
    yaw = rng.uniform(0, 2 * math.pi)
    x = math.cos(yaw) * a + math.sin(yaw) * b
    y = np.cross(z, x)
    R = np.vstack([x, y, z])  # rows: world axes in design coordinates
    c = top.mean(axis=0)
    P = (top - c) @ R.T
    L = (low - c) @ R.T
    W, H = spec.size
    half_x = float(np.max(np.abs(P[:, 0])))
    t = np.array([W + 25.0 + half_x, H / 2, -float(L[:, 2].max())])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t - R @ c
    return T


def node_poses(
    cam: SynthCamera,
    points: FloatArray,
    n: int,
    rng: np.random.Generator,
    elevation: tuple[float, float] = (35.0, 70.0),
) -> list[FloatArray]:
    """``n`` views around ``points`` (the scene) at ``elevation`` (degrees, default 35–70°),
    each from the distance at which the scene fills about 90 % of the frame."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    radius = float(np.max(np.linalg.norm(points - centre, axis=1)))
    w, h = cam.size
    poses = []
    az0 = rng.uniform(0, 2 * math.pi)
    for k in range(n):
        az = az0 + 2 * math.pi * (k + rng.uniform(-0.3, 0.3)) / n
        el = math.radians(rng.uniform(*elevation))
        direction = np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)]
        )
        target = centre + rng.uniform(-0.05, 0.05, 3) * radius * np.array([1.0, 1.0, 0.3])
        roll = rng.uniform(-10, 10)
        d = 3.0 * radius
        for _ in range(4):  # distance so that the projected scene spans 90 % of the frame
            pose = look_at(target + d * direction, target, np.array([0.0, 0.0, -1.0]), roll)
            Xc = points @ pose[:3, :3].T + pose[:3, 3]
            x = Xc[:, :2] / Xc[:, 2:]
            need = max(
                float(np.max(np.abs(x[:, 0]))) * cam.fx / (0.45 * w),
                float(np.max(np.abs(x[:, 1]))) * cam.fy / (0.45 * h),
            )
            d = float(np.clip(d * need, 0.6 * radius, 20 * radius))
        poses.append(look_at(target + d * direction, target, np.array([0.0, 0.0, -1.0]), roll))
    return poses


def _marker_frames(
    design: CMesh, centres: FloatArray, axes: FloatArray, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """In-plane directions of each marker: along its first edge, turned by a random angle;
    ``right x up = axes`` (the printed face looks along the hinge)."""
    E = design.edges
    first = np.full(design.n_vertices, -1)
    first[E[::-1, 0]] = E[::-1, 1]
    first[first < 0] = E[0, 1]
    ed = centres[first] - centres
    ed -= np.einsum("ij,ij->i", ed, axes)[:, None] * axes
    right = normalize(ed)
    ang = rng.uniform(0, 2 * math.pi, len(right))
    ortho = np.cross(axes, right)
    right = np.cos(ang)[:, None] * right + np.sin(ang)[:, None] * ortho
    return right, np.cross(axes, right)


def _node_view(
    cam: SynthCamera,
    pose: FloatArray,
    layers: list[Texture],
    squares: tuple[FloatArray, FloatArray, FloatArray, float, list[Texture]],
    size: float,
    occlusion: float,
    rng: np.random.Generator,
    ss: int,
    walls: tuple[FloatArray, NDArray[np.int64]] | None = None,
) -> tuple[FloatArray, NDArray[np.int64], dict[int, float]]:
    """One photo of the scene (radiance), the markers a blob was drawn over and, per marker
    partly behind a strip wall, the fraction of it hidden (``walls``: the wall quads and
    the two nodes of each)."""
    centres, right, up, half, textures = squares
    img = render_plane(cam, pose, layers, ss=ss)
    hidden: dict[int, float] = {}
    zbuf = None
    if walls is not None:
        img, depth, owner = render_walls(cam, pose, img, walls[0], ss=ss)
        zbuf = (depth, owner, walls[1])
    img = render_squares(
        cam, pose, img, centres, right, up, half, textures, ss=ss, walls=zbuf, hidden=hidden
    )
    px, z = _project(cam, pose, centres)
    vis = np.flatnonzero(_inside(cam, px, z))
    n_occ = int(round(occlusion * len(vis)))
    occ = rng.choice(vis, size=n_occ, replace=False) if n_occ else np.zeros(0, np.int64)
    if len(occ):
        side_px = cam.fx * size / np.maximum(z[occ], 1e-6)
        jitter = rng.normal(0, 0.25, (len(occ), 2)) * side_px[:, None]
        img = occlude(img, rng, px[occ] + jitter, 0.45 * float(np.median(side_px)))
    return img, np.asarray(occ, dtype=np.int64), hidden


def synthesize_nodes(
    design: CMesh,
    *,
    as_built: CMesh | None = None,
    views: int = 16,
    camera: SynthCamera | None = None,
    board: BoardSpec | None = None,
    marker_dict: str | None = None,
    marker_size: float | None = None,
    seed: int = 0,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    blur: float = 1.0,
    noise: float = 2.0,
    light: float = 0.25,
    occlusion: float = 0.04,
    ss: int = 2,
    walls: bool = True,
    elevation: tuple[float, float] = (35.0, 70.0),
) -> Synthesized:
    """Photos of marker-tagged nodes of an as-built model of ``design``, beside the board.

    Every node gets a marker (id = node index) on top of its hinge: centre
    ``v + δ n(v)`` of the as-built model, plane orthogonal to its hinge
    direction n(v), side ``marker_size`` (default 0.4 l rounded to 0.5 mm).
    ``occlusion`` is the fraction of the markers in each view covered by a blob.
    With ``walls`` the strip walls are drawn too (one opaque quad per edge,
    ``v ± δ n(v)`` at both ends, Def. 2.1) and hide what lies behind them, markers
    included (``views[].hidden_by_walls`` in the truth: marker id -> hidden fraction).
    ``elevation`` is the range of the views' elevations in degrees (low views see more
    markers behind walls).
    """
    from .board import dict_size, node_dict

    cam = camera or SynthCamera()
    spec = board or BoardSpec()
    rng = np.random.default_rng(seed)
    if design.units != "mm":
        design = design.to_units("mm")
    N0, lbar, width = design_geometry(design)
    marker_dict = marker_dict or node_dict(design.n_vertices)
    if design.n_vertices > dict_size(marker_dict):
        raise PhotoError(
            f"{marker_dict} has {dict_size(marker_dict)} markers, the design "
            f"{design.n_vertices} nodes"
        )
    size = marker_size or max(1.0, round(0.8 * lbar) / 2)
    built = (
        as_built
        if as_built is not None
        else perturbed(design, edge_std=edge_std, sphericity_std=sphericity_std, seed=seed)
    )
    Nb = normalize(np.asarray(built.normals if built.normals is not None else N0, float))
    delta = width / 2
    top = built.vertices + delta * Nb
    T = _place(top, built.vertices - delta * Nb, Nb, spec, rng)
    centres = top @ T[:3, :3].T + T[:3, 3]
    axes = Nb @ T[:3, :3].T
    low = (built.vertices - delta * Nb) @ T[:3, :3].T + T[:3, 3]
    E = design.edges
    quads = np.stack([low[E[:, 0]], centres[E[:, 0]], centres[E[:, 1]], low[E[:, 1]]], axis=1)
    wall_set = (quads, np.asarray(E, dtype=np.int64)) if walls else None
    right, up = _marker_frames(design, centres, axes, rng)
    b = marker_bits(marker_dict, 0).shape[0]
    textures = [marker_texture(marker_dict, i, size) for i in range(design.n_vertices)]
    half = size / 2 + 2 * size / b  # the label: a quiet zone of two cells
    W, H = spec.size
    corners = np.array([[0.0, 0.0, 0.0], [W, 0.0, 0.0], [W, H, 0.0], [0.0, H, 0.0]])
    poses = node_poses(cam, np.vstack([centres, corners]), views, rng, elevation)
    layers = [table_texture(rng), board_texture(spec)]
    images: list[U8] = []
    vtruth: list[dict[str, Any]] = []
    for k, pose in enumerate(poses):
        img, occ, hid = _node_view(
            cam,
            pose,
            layers,
            (centres, right, up, half, textures),
            size,
            occlusion,
            rng,
            ss,
            wall_set,
        )
        images.append(degrade(img, rng, blur=blur, noise=noise, light=light))
        vtruth.append(
            {
                "image": f"view-{k + 1:03d}.png",
                "pose": pose.tolist(),
                "occluded": sorted(int(i) for i in occ),
                "hidden_by_walls": {str(i): round(f, 4) for i, f in sorted(hid.items())},
            }
        )
    top_mesh = _top(built, Nb, delta)
    truth = {
        "format": "fabkit-photo-truth",
        "scene": "nodes",
        "seed": seed,
        "camera": cam.to_dict(),
        "board": spec.to_dict(),
        "markers": {
            "dict": marker_dict,
            "size": size,
            "offset": delta,
            "placement": "centre v + delta n(v) of the as-built model, plane orthogonal "
            "to n(v), printed face along n(v)",
        },
        "world_from_design": T.tolist(),
        "marker_centres": centres.tolist(),
        "marker_axes": axes.tolist(),
        "marker_right": right.tolist(),
        "as_built": {"vertices": built.vertices.tolist(), "normals": Nb.tolist()},
        "metrics_top": _summary(solver.check(top_mesh)),
        "metrics": _summary(solver.check(built.with_normals(Nb))),
        "edge_length": lbar,
        "width": width,
        "degradation": {
            "blur_px": blur,
            "noise_grey": noise,
            "light": light,
            "occlusion": occlusion,
            "walls": walls,
            "supersampling": ss,
        },
        "views": vtruth,
        "units": "mm",
    }
    return Synthesized(tuple(images), tuple(v["image"] for v in vtruth), truth)


def _summary(m: solver.Metrics) -> dict[str, Any]:
    s = m.summary
    return {k: s[k] for k in ("edge_length", "sphericity", "angle", "radius")}
