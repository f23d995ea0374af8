"""The photo renderer behind :func:`scans.photo.synthesize`: images with a known camera.

It is written apart from the measuring code on purpose: nothing here is used
to measure, and nothing of the measuring code (nor OpenCV's projection) is
used here, so a test that measures these images checks the measurement
against an independent construction.

* Camera: pinhole ``K`` with radial distortion ``x_d = x_u (1 + k1 r² + k2 r⁴)``
  (OpenCV's model with p1 = p2 = k3 = 0). Rendering is by inverse warping:
  every sub-pixel sample gets its undistorted ray (the radial map inverted by
  Newton's method), the ray is intersected with the scene's planes, and the
  plane's texture is sampled there; ``ss`` x ``ss`` samples per pixel are
  averaged (area anti-aliasing). Pixel centres sit at integer coordinates.
* Scene: the table plane z = 0 of the world (the board frame: x right, y
  down, z into the table, so "up" is −z) with textured layers lying on it
  (the board, cut strips), and small textured squares in space (node
  markers), composited far to near.
* Degradations (:func:`degrade`): uneven light, Gaussian blur, Gaussian noise,
  8-bit quantisation.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .board import BoardSpec

FloatArray = NDArray[np.float64]
U8 = NDArray[np.uint8]

#: Grey levels of printed black and white under the nominal light.
INK, PAPER = 28.0, 228.0


@dataclass(frozen=True)
class SynthCamera:
    """A pinhole camera with radial distortion (the truth of a synthetic image set)."""

    size: tuple[int, int] = (2400, 1600)
    fx: float = 2600.0
    fy: float = 2600.0
    cx: float = 1203.5
    cy: float = 797.0
    k1: float = -0.12
    k2: float = 0.05

    @property
    def matrix(self) -> FloatArray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> FloatArray:
        """OpenCV order (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    def scaled(self, width: int, height: int) -> SynthCamera:
        """The same lens on a sensor of another resolution (same field of view)."""
        s = width / self.size[0]
        return SynthCamera(
            (width, height),
            self.fx * s,
            self.fy * s,
            self.cx * s,
            self.cy * height / self.size[1],
            self.k1,
            self.k2,
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "image_size": list(self.size),
            "camera_matrix": self.matrix.tolist(),
            "dist_coeffs": self.dist.tolist(),
        }

    # ---------------------------------------------------------------- model
    def _radial(self, r2: FloatArray) -> FloatArray:
        return 1.0 + self.k1 * r2 + self.k2 * r2 * r2

    def project(self, Xc: FloatArray) -> FloatArray:
        """(n, 3) camera-frame points -> (n, 2) pixel positions (forward model)."""
        x = Xc[:, 0] / Xc[:, 2]
        y = Xc[:, 1] / Xc[:, 2]
        f = self._radial(x * x + y * y)
        return np.column_stack([self.fx * x * f + self.cx, self.fy * y * f + self.cy])

    def rays(self, u: NDArray[Any], v: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
        """Undistorted normalised ray coordinates of the pixel positions (u, v).

        ``r_u / r_d`` as a function of ``r_d²`` is tabulated once per lens
        (Newton's method on ``r_d = r_u (1 + k1 r_u² + k2 r_u⁴)`` on 20 001
        equally spaced values of ``r_d²``); linear interpolation in it is exact
        to about 1e-10. Computed in float32 when the inputs are float32 (1e-4 px).
        """
        # Python floats keep the inputs' precision (float32 stays float32)
        xd = (np.asarray(u) - self.cx) * (1.0 / self.fx)
        yd = (np.asarray(v) - self.cy) * (1.0 / self.fy)
        step, ratio = _undistort_table(self.k1, self.k2, self._rd2_max())
        q = (xd * xd + yd * yd) * (1.0 / step)
        i = np.minimum(q.astype(np.int32), len(ratio) - 2)
        f = q - i
        tab = ratio.astype(xd.dtype)
        s = tab[i] * (1.0 - f) + tab[i + 1] * f
        return xd * s, yd * s

    def _rd2_max(self) -> float:
        w, h = self.size
        xs = np.array([-2.0, w + 2.0]) - self.cx
        ys = np.array([-2.0, h + 2.0]) - self.cy
        return float(np.max(xs**2) / self.fx**2 + np.max(ys**2) / self.fy**2) * 1.05


@functools.lru_cache(maxsize=16)
def _undistort_table(k1: float, k2: float, rd2_max: float) -> tuple[float, FloatArray]:
    """(step, r_u / r_d at r_d² = 0, step, 2 step, ...) on 20 001 points up to ``rd2_max``."""
    q = np.linspace(0.0, rd2_max, 20001)
    rd = np.sqrt(q)
    ru = rd.copy()
    for _ in range(8):
        r2 = ru * ru
        g = ru * (1.0 + k1 * r2 + k2 * r2 * r2) - rd
        dg = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        if (dg <= 0).any():
            raise ValueError("the radial distortion folds over inside the image")
        ru -= g / dg
    ratio = np.divide(ru, rd, out=np.ones_like(rd), where=rd > 0)
    return float(q[1]), ratio


def look_at(
    eye: FloatArray, target: FloatArray, up: FloatArray, roll_deg: float = 0.0
) -> FloatArray:
    """4 x 4 world-to-camera transform of a camera at ``eye`` looking at ``target``.

    Camera frame as OpenCV: x right, y down, z forward. ``up`` is the world
    direction that appears upwards in the image (before ``roll_deg``).
    """
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    a = math.radians(roll_deg)
    x, y = math.cos(a) * x + math.sin(a) * y, -math.sin(a) * x + math.cos(a) * y
    R = np.vstack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


# ------------------------------------------------------------------ textures
@dataclass(frozen=True)
class Texture:
    """A grey texture with coverage on a plane: texel (i, j) centred at
    ``origin + ((j + 0.5) h, (i + 0.5) h)`` in the layer's own 2D frame.

    ``to_layer`` (3 x 3) maps table-plane coordinates (x, y, 1) to the layer frame.
    """

    grey: NDArray[np.float32]
    alpha: NDArray[np.float32]
    h: float
    to_layer: FloatArray = field(default_factory=lambda: np.eye(3))
    origin: tuple[float, float] = (0.0, 0.0)


def _sample(tex: Texture, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bilinear grey and alpha of ``tex`` at layer coordinates (x, y) (0 outside)."""
    import cv2

    mx = ((x - tex.origin[0]) / tex.h - 0.5).astype(np.float32)
    my = ((y - tex.origin[1]) / tex.h - 0.5).astype(np.float32)
    shape = mx.shape
    mx2, my2 = mx.reshape(1, -1), my.reshape(1, -1)
    # remap takes at most 32767 columns: fold long sample vectors
    n = mx2.shape[1]
    cols = 16384
    rows = -(-n // cols)
    pad = rows * cols - n
    mx3 = np.pad(mx2, ((0, 0), (0, pad)), constant_values=-10).reshape(rows, cols)
    my3 = np.pad(my2, ((0, 0), (0, pad)), constant_values=-10).reshape(rows, cols)
    g = cv2.remap(
        tex.grey, mx3, my3, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    a = cv2.remap(
        tex.alpha, mx3, my3, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    return (
        g.reshape(-1)[:n].reshape(shape).astype(np.float64),
        a.reshape(-1)[:n].reshape(shape).astype(np.float64),
    )


def grid_texture(
    black: NDArray[np.bool_], h: float, *, ink: float = INK, paper: float = PAPER, margin: int = 0
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Grey and alpha of a boolean pattern given per texel (True = ink), with ``margin``
    texels of paper around it."""
    g = np.where(black, ink, paper).astype(np.float32)
    a = np.ones_like(g)
    if margin:
        g = np.pad(g, margin, constant_values=paper)
        a = np.pad(a, margin, constant_values=1.0)
    return g, a


def noise_texture(
    shape: tuple[int, int], rng: np.random.Generator, mean: float, amp: float, smooth: float
) -> NDArray[np.float32]:
    """A smooth random grey field (a table top)."""
    import cv2

    z0 = rng.standard_normal(shape).astype(np.float32)
    z: NDArray[Any] = np.asarray(cv2.GaussianBlur(z0, (0, 0), smooth), dtype=np.float32)
    z /= float(z.std()) or 1.0
    return np.asarray(mean + amp * z, dtype=np.float32)


# ------------------------------------------------------------------ rendering
def _texel_homography(tex: Texture, plane_from_ray: FloatArray) -> FloatArray:
    """3 x 3 map from normalised ray coordinates to ``tex``'s remap coordinates."""
    T = np.array(
        [
            [1.0 / tex.h, 0.0, -tex.origin[0] / tex.h - 0.5],
            [0.0, 1.0 / tex.h, -tex.origin[1] / tex.h - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )
    return T @ tex.to_layer @ plane_from_ray


def _remap(img: NDArray[np.float32], maps: NDArray[Any]) -> NDArray[np.float32]:
    import cv2

    out: Any = cv2.remap(
        img, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    return out


def _plane_rows(w: int, ss: int) -> int:
    """Image rows per chunk of :func:`render_plane` (about 1.5 million samples)."""
    return max(1, 1_500_000 // (w * ss * ss))


@functools.lru_cache(maxsize=1)
def _ray_grid(cam: SynthCamera, ss: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The undistorted rays (x_u, y_u), float32, of the ss x ss samples of every pixel,
    shape (h ss, w ss): they depend on the lens only, so the views of one camera share them
    (the last camera's are kept)."""
    w, h = cam.size
    off = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + off[None, :]).reshape(-1).astype(np.float32)
    XU = np.empty((h * ss, w * ss), dtype=np.float32)
    YU = np.empty((h * ss, w * ss), dtype=np.float32)
    rows = _plane_rows(w, ss)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        v = (np.arange(r0, r1)[:, None] + off[None, :]).reshape(-1).astype(np.float32)
        U, V = np.meshgrid(u, v)
        XU[r0 * ss : r1 * ss], YU[r0 * ss : r1 * ss] = cam.rays(U, V)
    XU.flags.writeable = False
    YU.flags.writeable = False
    return XU, YU


def render_plane(
    cam: SynthCamera,
    pose: FloatArray,
    layers: list[Texture],
    *,
    ss: int = 3,
    sky: float = 60.0,
) -> FloatArray:
    """The table plane z = 0 with its layers (first = bottom) seen from ``pose``.

    A ray (x_u, y_u, 1) meets the plane at ``[r1 r2 t]^-1 (x_u, y_u, 1)``
    (homogeneous, in front of the camera when the last coordinate is
    positive), so each layer's texture is sampled through one homography.
    Returns the (h, w) float64 radiance image (averaged over ss x ss samples).
    """
    import cv2

    w, h = cam.size
    R, t = pose[:3, :3], pose[:3, 3]
    plane_from_ray = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
    Hs = [_texel_homography(tex, plane_from_ray) for tex in layers]
    out = np.empty((h, w))
    rows = _plane_rows(w, ss)
    zr = plane_from_ray[2].astype(np.float32)
    XU, YU = _ray_grid(cam, ss)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        xu, yu = XU[r0 * ss : r1 * ss], YU[r0 * ss : r1 * ss]
        P = np.empty((*xu.shape, 2), dtype=np.float32)
        P[..., 0] = xu
        P[..., 1] = yu
        hit = ((zr[0] * xu + zr[1] * yu + zr[2]) > 1e-12).astype(np.float32)
        img = np.full(xu.shape, sky, dtype=np.float32)
        for tex, Hl in zip(layers, Hs, strict=True):
            maps = cv2.perspectiveTransform(P, Hl)
            g = _remap(tex.grey, maps)
            a = _remap(tex.alpha, maps) * hit
            img += a * (g - img)
        out[r0:r1] = img.reshape(r1 - r0, ss, w, ss).mean(axis=(1, 3), dtype=np.float64)
    return out


def _bbox(
    cam: SynthCamera, R: FloatArray, t: FloatArray, X: FloatArray
) -> tuple[int, int, int, int] | None:
    """Pixel box (u0, v0, u1, v1) around the projection of the points X (world), or None
    when a point is behind the camera or the box is off the image."""
    w, h = cam.size
    Xc = X @ R.T + t
    if (Xc[:, 2] <= 1e-6).any():
        return None
    px = cam.project(Xc)
    u0, v0 = np.floor(px.min(axis=0)).astype(int) - 2
    u1, v1 = np.ceil(px.max(axis=0)).astype(int) + 3
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    if u1 <= u0 or v1 <= v0:
        return None
    return int(u0), int(v0), int(u1), int(v1)


def render_walls(
    cam: SynthCamera,
    pose: FloatArray,
    image: FloatArray,
    quads: FloatArray,
    *,
    ss: int = 3,
    grey: tuple[float, float] = (165.0, 120.0),
) -> tuple[FloatArray, NDArray[np.float32], NDArray[np.int32]]:
    """Composite opaque quads (the strip walls of a model) onto ``image``, nearest first.

    ``quads`` (k, 4, 3) world corners in order around each quad; each is drawn as the two
    triangles (0, 1, 2) and (0, 2, 3), flat grey ``grey[0]`` on the side its corner order
    turns counter-clockwise to the camera, ``grey[1]`` on the other, dimmed by the
    obliquity. Returns the image, the depth (camera z, mm; +inf where no wall) of
    every one of the ss x ss samples of every pixel, shape (h ss, w ss), and which quad
    each sample shows (-1: none), for :func:`render_squares` to hide what lies behind
    a wall.
    """
    w, h = cam.size
    R, t = pose[:3, :3], pose[:3, 3]
    C = -R.T @ t
    depth = np.full((h * ss, w * ss), np.inf, dtype=np.float32)
    shade = np.zeros((h * ss, w * ss), dtype=np.float32)
    owner = np.full((h * ss, w * ss), -1, dtype=np.int32)
    for iq, q in enumerate(np.asarray(quads, dtype=np.float64)):
        box = _bbox(cam, R, t, q)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        XU, YU = _ray_grid(cam, ss)  # the lens's rays, shared with render_plane (float32)
        xu = XU[v0 * ss : v1 * ss, u0 * ss : u1 * ss].astype(np.float64)
        yu = YU[v0 * ss : v1 * ss, u0 * ss : u1 * ss].astype(np.float64)
        d = np.stack([xu, yu, np.ones_like(xu)], axis=-1) @ R
        zb = depth[v0 * ss : v1 * ss, u0 * ss : u1 * ss]
        sb = shade[v0 * ss : v1 * ss, u0 * ss : u1 * ss]
        ob = owner[v0 * ss : v1 * ss, u0 * ss : u1 * ss]
        for a, b, c in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            e1, e2 = b - a, c - a
            n = np.cross(e1, e2)
            nn = float(np.linalg.norm(n))
            if nn < 1e-12:
                continue
            n /= nn
            denom = d @ n
            lam = np.divide(
                (a - C) @ n, denom, out=np.full_like(denom, -1.0), where=np.abs(denom) > 1e-12
            )
            P = C + lam[..., None] * d - a
            # barycentric coordinates in the triangle's plane
            g11, g12, g22 = e1 @ e1, e1 @ e2, e2 @ e2
            p1, p2 = P @ e1, P @ e2
            det = g11 * g22 - g12 * g12
            s1 = (g22 * p1 - g12 * p2) / det
            s2 = (g11 * p2 - g12 * p1) / det
            hit = (lam > 0) & (s1 >= 0) & (s2 >= 0) & (s1 + s2 <= 1) & (lam < zb)
            if not hit.any():
                continue
            view = C - a
            cosv = abs(float(n @ view)) / float(np.linalg.norm(view))
            g = grey[0] if float(n @ view) > 0 else grey[1]
            zb[hit] = lam[hit]
            ob[hit] = iq
            sb[hit] = g * (0.55 + 0.45 * cosv)
    cover = np.isfinite(depth)
    Al = cover.reshape(h, ss, w, ss).mean(axis=(1, 3), dtype=np.float64)
    G = np.where(cover, shade, 0.0).reshape(h, ss, w, ss).mean(axis=(1, 3), dtype=np.float64)
    return image * (1.0 - Al) + G, depth, owner


def render_squares(
    cam: SynthCamera,
    pose: FloatArray,
    image: FloatArray,
    centres: FloatArray,
    right: FloatArray,
    up: FloatArray,
    half: float,
    textures: list[Texture],
    *,
    ss: int = 3,
    back: float = 200.0,
    walls: tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.int64]] | None = None,
    hidden: dict[int, float] | None = None,
) -> FloatArray:
    """Composite small textured squares in space onto ``image`` (painter's order, far first).

    Square k is ``centres[k] + a right[k] + b up[k]``, |a|, |b| <= ``half``;
    its texture's layer frame is (a, −b) in mm (texture rows run down the
    printed square). Squares seen from behind show a plain ``back``. With
    ``walls`` = (depth, owner, wall_nodes): the sample depths and quad indices of
    :func:`render_walls` (same ``ss``) and the two nodes of every quad, the samples
    of a square behind a wall are not drawn, except behind the walls of its own node
    (square k is stuck on top of node k's hinge, so its own walls are under it), and
    ``hidden`` (if given) receives, per square partly behind a wall, the fraction of its
    samples hidden.
    """
    w, h = cam.size
    R, t = pose[:3, :3], pose[:3, 3]
    C = -R.T @ t
    n = np.cross(right, up)
    depth = (centres @ R.T + t)[:, 2]
    out = image.copy()
    for k in np.argsort(-depth):
        if depth[k] <= 1e-6:
            continue
        corners = centres[k] + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) @ np.vstack(
            [right[k], up[k]]
        )
        Xc = corners @ R.T + t
        if (Xc[:, 2] <= 1e-6).any():
            continue
        px = cam.project(Xc)
        u0, v0 = np.floor(px.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(px.max(axis=0)).astype(int) + 3
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u1 <= u0 or v1 <= v0:
            continue
        off = (np.arange(ss) + 0.5) / ss - 0.5
        U, V = np.meshgrid(
            (np.arange(u0, u1)[:, None] + off).reshape(-1),
            (np.arange(v0, v1)[:, None] + off).reshape(-1),
        )
        xu, yu = cam.rays(U, V)
        d = np.stack([xu, yu, np.ones_like(xu)], axis=-1) @ R  # world directions (rows R^T d)
        denom = d @ n[k]
        lam = np.divide(
            (centres[k] - C) @ n[k],
            denom,
            out=np.full_like(denom, -1.0),
            where=np.abs(denom) > 1e-12,
        )
        P = C + lam[..., None] * d - centres[k]
        a = P @ right[k]
        b = P @ up[k]
        inside = (lam > 0) & (np.abs(a) <= half) & (np.abs(b) <= half)
        if not inside.any():
            continue
        if walls is not None:
            zw, ow, wn = walls
            o = ow[v0 * ss : v1 * ss, u0 * ss : u1 * ss]
            own = (o >= 0) & ((wn[np.maximum(o, 0), 0] == k) | (wn[np.maximum(o, 0), 1] == k))
            behind = inside & (lam > zw[v0 * ss : v1 * ss, u0 * ss : u1 * ss]) & ~own
            if behind.any():
                if hidden is not None:
                    hidden[int(k)] = float(behind.sum() / inside.sum())
                inside &= ~behind
        if float(n[k] @ (C - centres[k])) > 0:
            g, al = _sample(textures[k], a, -b)
        else:
            g, al = np.full(a.shape, back), np.ones(a.shape)
        al = al * inside
        hh, ww = v1 - v0, u1 - u0
        G = (g * al).reshape(hh, ss, ww, ss).mean(axis=(1, 3))
        Al = al.reshape(hh, ss, ww, ss).mean(axis=(1, 3))
        patch = out[v0:v1, u0:u1]
        out[v0:v1, u0:u1] = patch * (1.0 - Al) + G
    return out


def degrade(
    image: FloatArray,
    rng: np.random.Generator,
    *,
    blur: float = 1.0,
    noise: float = 2.0,
    light: float = 0.25,
) -> U8:
    """Uneven light (a random linear ramp and vignetting of relative strength ``light``),
    Gaussian blur of ``blur`` px, Gaussian noise of ``noise`` grey levels, 8 bits."""
    import cv2

    h, w = image.shape
    yy, xx = np.mgrid[0:h, 0:w]
    xn = (xx - w / 2) / (w / 2)
    yn = (yy - h / 2) / (h / 2)
    ang = rng.uniform(0, 2 * math.pi)
    field = 1.0 + light * (
        0.6 * (math.cos(ang) * xn + math.sin(ang) * yn) / 2 - 0.4 * (xn * xn + yn * yn) / 2
    )
    img = image * field
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def occlude(
    image: FloatArray, rng: np.random.Generator, centres: FloatArray, radius: float
) -> FloatArray:
    """Draw opaque blobs (a finger, a pencil, a cable) over the given pixel positions."""
    import cv2

    out = np.ascontiguousarray(image, dtype=np.float64).copy()
    for c in centres:
        ax = (radius * rng.uniform(0.6, 1.4), radius * rng.uniform(0.3, 0.8))
        cv2.ellipse(
            out,
            (round(float(c[0])), round(float(c[1]))),
            (round(ax[0]), round(ax[1])),
            float(rng.uniform(0, 180)),
            0,
            360,
            float(rng.uniform(70, 140)),
            -1,
            cv2.LINE_AA,
        )
    return out


def _span(a: float, b: float, h: float, n: int) -> slice:
    """Texels whose centres (i + 0.5) h lie in [a, b)."""
    i0 = max(0, math.ceil(a / h - 0.5))
    i1 = min(n, math.ceil(b / h - 0.5))
    return slice(i0, max(i0, i1))


@functools.lru_cache(maxsize=4)
def board_texture(spec: BoardSpec, h: float = 0.05, margin: float = 10.0) -> Texture:
    """The printed board (black = ``INK``, paper = ``PAPER``) as a texture in the board frame,
    with ``margin`` mm of paper around it; each texel is ink when its centre is.

    Built from the board's definition (squares without markers are black;
    marker cells from the dictionary's bits), not from OpenCV's drawing.
    """
    from .board import marker_bits

    w, hh = spec.size
    nx, ny = math.ceil(w / h), math.ceil(hh / h)
    black = np.zeros((ny, nx), dtype=bool)
    s = spec.square
    for r, c in zip(*np.nonzero(spec.black_squares()), strict=True):
        black[_span(r * s, (r + 1) * s, h, ny), _span(c * s, (c + 1) * s, h, nx)] = True
    ids, pts = spec.marker_corners()
    for k, mid in enumerate(ids.tolist()):
        cells = marker_bits(spec.dict, mid)
        b = cells.shape[0]
        x0, y0 = pts[k, 0, 0], pts[k, 0, 1]
        step = spec.marker / b
        for i in range(b):
            for j in range(b):
                if cells[i, j]:
                    black[
                        _span(y0 + i * step, y0 + (i + 1) * step, h, ny),
                        _span(x0 + j * step, x0 + (j + 1) * step, h, nx),
                    ] = True
    m = round(margin / h)
    g, a = grid_texture(black, h, margin=m)
    return Texture(g, a, h, origin=(-m * h, -m * h))


def marker_texture(
    dict_name: str, marker_id: int, size: float, texels_per_cell: int = 12, quiet: int = 2
) -> Texture:
    """A node marker of side ``size`` with ``quiet`` cells of white label around it, in a
    frame centred on the marker (x right, y down the printed marker)."""
    from .board import marker_bits

    cells = marker_bits(dict_name, marker_id)
    b = cells.shape[0]
    black = np.kron(cells, np.ones((texels_per_cell, texels_per_cell), dtype=bool))
    h = size / b / texels_per_cell
    m = quiet * texels_per_cell
    g, a = grid_texture(black, h, margin=m)
    half = size / 2 + quiet * size / b
    return Texture(g, a, h, origin=(-half, -half))


def fill_centres(
    polygons: list[FloatArray], shape: tuple[int, int], origin: FloatArray, h: float
) -> NDArray[np.bool_]:
    """Texels whose centre ``origin + ((j + 0.5) h, (i + 0.5) h)`` lies inside the polygons
    (even-odd rule), by scanlines: exact point sampling, unlike OpenCV's fillPoly, which
    also fills texels the outline merely touches."""
    ny, nx = shape
    ys = origin[1] + (np.arange(ny) + 0.5) * h
    A = np.vstack([p for p in polygons])
    B = np.vstack([np.roll(p, -1, axis=0) for p in polygons])
    mask = np.zeros((ny, nx), dtype=bool)
    lo_y = np.minimum(A[:, 1], B[:, 1])
    hi_y = np.maximum(A[:, 1], B[:, 1])
    order = np.argsort(lo_y)
    A, B, lo_y, hi_y = A[order], B[order], lo_y[order], hi_y[order]
    for i, y in enumerate(ys):
        sel = np.flatnonzero(
            (lo_y[: np.searchsorted(lo_y, y, side="right")] <= y)
            & (hi_y[: np.searchsorted(lo_y, y, side="right")] > y)
        )
        if len(sel) < 2:
            continue
        a, b = A[sel], B[sel]
        x = np.sort(a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1]))
        j = (x - origin[0]) / h - 0.5  # texel index coordinate of each crossing
        start = np.clip(np.ceil(j[0::2]), 0, nx).astype(int)
        stop = np.clip(np.floor(j[1::2]) + 1, 0, nx).astype(int)
        row = np.zeros(nx + 1, dtype=np.int64)
        np.add.at(row, start, 1)
        np.add.at(row, stop, -1)
        mask[i] = np.cumsum(row[:nx]) > 0
    return mask
