"""A second, independent scan simulator: strips as thin bent plates seen by a scanner.

:func:`simulate_plates` is written for testing :func:`scans.analyze` against a
physics it was *not* developed on (issue #17): it shares no as-built model and
no noise code with :mod:`scans.simulate` (it uses only the design's geometry and
:func:`solver.check` for the truth).

The as-built model
------------------
* **Nodes** move off the design by an offset *across* the hinge (in the tangent
  plane, which drives the edge-length deviation) and *along* the hinge (which
  drives the sphericity of the stars, §6.2). Each offset is half a smooth field
  (a few random sinusoids of the position, as a build drifts) and half
  independent per node; the two amplitudes are scaled until ``solver.check`` of
  the as-built mesh reads ``edge_std`` and ``sphericity_std`` (on top of the
  design's own values, in quadrature). The hinge directions are turned by a
  random rotation of rms ``hinge_tilt_deg``.
* **Walls** are thin plates of thickness ``thickness * l``: the wall of edge
  (v, w) has the mid-surface ``c(s) + τ n(s) + b(s, τ) m(s)`` with
  ``c(s) = (1 - s) v + s w``, ``n(s)`` the normalised blend of the two hinge
  directions, ``|τ| ≤ δ`` (W = 2δ the strip width), ``m(s)`` the unit normal of
  the wall (``(w - v) × n(s)``) and a bending deflection
  ``b(s, τ) = sin(π s) (β + γ τ / δ)`` that vanishes at both nodes (β, γ random
  per wall, rms ``bending * l``). Both faces ``± thickness/2 · m`` are sampled.
* **Gaps at the hinges**: a wall stops ``gap * l`` short of each hinge line.

The scanner
-----------
* Points are sampled uniformly over the plate faces and kept only where a
  **viewpoint** sees them: a ray from each scanner position to the point
  (Open3D ``RaycastingScene`` against the triangulated as-built plates) must not
  hit anything before it (tolerance thickness/20, so a plate hides its own back
  face). The default scanner positions: four above the model at 45° elevation and
  two below at 60°, 1.5 model diagonals from its centre (azimuths turned by the
  seed); explicit positions (design frame, mm) may be given.
* **Range-dependent noise**: each point is displaced along the ray of one
  viewpoint that sees it by ``σ (r / r_med)²`` (r its range, r_med the median
  range), plus a lateral part of ``0.3 σ``; ``σ = noise * l``.
* **Partial scans**: ``cut`` is the fraction of the surface cut away by a
  random plane (a region the scanner never covered).
* **Outliers**: ``outliers`` is the fraction of the returned points that are
  clutter: two thirds uniform in the bounding box padded by 15 %, one third in
  small Gaussian clumps (radius 0.3 l).
* **Pose and units**: a random rigid motion (translation up to the model's
  size), then the coordinates in ``units`` (any unit of :mod:`solver.units`).

The truth
---------
:class:`PlatesTruth` holds the true as-built nodes and hinge directions in the
design frame (mm, design vertex ids), ``edge_std_rel`` and
``sphericity_std_rel`` from :func:`solver.check` of the as-built mesh (the
definitions ``scans.analyze`` reports: edge std over the mean edge length, star
sphericity in the normal direction over l), the motion, each node's effective
crossing angle and, per returned point, whether it is an outlier and the noise-free
point it came from. :meth:`PlatesTruth.on_found` gives the same two figures
restricted to the nodes an analysis found (with :mod:`scans.asbuilt`'s own
subsets).

Designs for testing
-------------------
:func:`crossing_design` makes quad and hex (brick wall) C-meshes with a
near-flattened region where walls cross at 5-20° (an offset K-net whose Cauchy
curves turn towards a cusp); :func:`mismatch_cases` the pairs (built design,
analysed design) that must be refused as a mismatch.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import solver
from solver import CMesh, MeshError
from solver.constructions import knet, offset
from solver.geometry import edge_lengths, normalize
from solver.units import canonical, to_mm

from .model import mean_edge_length, mesh_normals, strip_width

__all__ = [
    "PlatesScan",
    "PlatesTruth",
    "crossing_angles",
    "crossing_design",
    "mismatch_cases",
    "plates_as_built",
    "simulate_plates",
]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Segments along each wall of the triangulated plates used for the visibility rays.
RAY_SEGMENTS = 12
#: Share of the outliers that are uniform clutter (the rest are clumps).
UNIFORM_SHARE = 2.0 / 3.0


# ------------------------------------------------------------------ truth and result
@dataclass(frozen=True)
class PlatesTruth:
    """What is true about a :func:`simulate_plates` scan.

    Attributes
    ----------
    nodes : (n, 3) float64 true as-built nodes, design frame, mm.
    directions : (n, 3) float64 true unit hinge directions.
    node_ids : (n,) int64 the design vertex of each row.
    as_built : CMesh the as-built central mesh (mm), ``metrics`` its ``solver.check``.
    edge_std_rel, sphericity_std_rel : float ``metrics.edge_length.std_rel`` and
        ``metrics.sphericity.std_rel`` (relative to the as-built mean edge length).
    l : float mean edge length of the design, mm.
    transform : (4, 4) float64 maps design coordinates (mm) to scan coordinates
        converted to mm.
    units : str the scan's units; ``to_mm`` their factor.
    crossing_deg : (n,) float64 effective crossing angle of the walls at each
        design node (:func:`crossing_angles`).
    outlier : (k,) bool which returned points are clutter.
    clean : (k, 3) float64 the noise-free surface point of each returned point
        (design frame, mm; NaN for outliers).
    wall : (k,) int64 the design edge whose wall each point lies on (-1: outlier).
    parameters : dict the options of the simulation.
    """

    nodes: FloatArray
    directions: FloatArray
    node_ids: IntArray
    as_built: CMesh
    metrics: solver.Metrics = field(repr=False)
    edge_std_rel: float
    sphericity_std_rel: float
    l: float
    transform: FloatArray
    units: str
    to_mm: float
    crossing_deg: FloatArray
    outlier: BoolArray = field(repr=False)
    clean: FloatArray = field(repr=False)
    wall: IntArray = field(repr=False)
    parameters: dict[str, Any] = field(default_factory=dict)

    def in_frame(self, transform: ArrayLike) -> FloatArray:
        """(n, 3) float64 the true nodes in the frame of a report.

        ``transform`` is a report's ``registration.transform`` (scan mm to the
        report's frame); the nodes go design → scan (``self.transform``) → report.
        """
        M = np.asarray(transform, dtype=np.float64) @ self.transform
        return np.asarray(self.nodes @ M[:3, :3].T + M[:3, 3])

    def on_found(self, found: ArrayLike) -> dict[str, float]:
        """Edge std/l and sphericity std/l of the true nodes over a found subset.

        The subsets are those of :func:`scans.asbuilt.measure`: the edges of the
        faces whose nodes were all found (:func:`scans.asbuilt.found_submesh`) and
        every star whose node and neighbours were found
        (:func:`scans.asbuilt.star_sphericity`).
        """
        from .asbuilt import found_submesh, star_sphericity

        f = np.asarray(found, dtype=bool)
        sub = found_submesh(self.as_built, self.nodes, self.directions, f)
        m = solver.check(sub)
        _, _, s = star_sphericity(self.as_built, self.nodes, self.directions, f, m.edge_length.mean)
        return {"edge_std_rel": m.edge_length.std_rel, "sphericity_std_rel": s["std_rel"]}


@dataclass(frozen=True)
class PlatesScan:
    """The result of :func:`simulate_plates`: ``points`` (k, 3) float64 in
    ``truth.units``, and the :class:`PlatesTruth`."""

    points: FloatArray
    truth: PlatesTruth


# ------------------------------------------------------------------ geometry helpers
def crossing_angles(mesh: CMesh) -> FloatArray:
    """(n,) float64 effective crossing angle (degrees, 0-90) of the walls at each node.

    The walls at node v have unit normals ``m_e = (w - v) × n(v)`` in the plane
    normal to the hinge; the node's position in that plane is as well determined
    as the 2 x 2 matrix ``A = Σ m_e m_eᵀ`` is conditioned. The angle is
    ``2 atan sqrt(λ_min / λ_max)``: exactly the crossing angle of two straight
    strips (four walls or two), 0 for walls that are all parallel.
    """
    V = mesh.vertices
    N = mesh_normals(mesh)
    E = mesh.edges
    acc = np.zeros((len(V), 3, 3))
    for a, b in ((0, 1), (1, 0)):
        m = normalize(np.cross(V[E[:, b]] - V[E[:, a]], N[E[:, a]]))
        np.add.at(acc, E[:, a], m[:, :, None] * m[:, None, :])
    w = np.linalg.eigvalsh(acc)  # ascending; w[:, 0] ~ 0 (the hinge direction)
    ratio = np.where(w[:, 2] > 0, w[:, 1] / np.maximum(w[:, 2], 1e-300), 0.0)
    return np.asarray(np.degrees(2.0 * np.arctan(np.sqrt(np.clip(ratio, 0.0, 1.0)))))


def _smooth_field(X: FloatArray, rng: np.random.Generator, scale: float, dim: int) -> FloatArray:
    """(n, dim) sum of four random sinusoids of the positions, wavelength ~ 3-8 ``scale``."""
    out = np.zeros((len(X), dim))
    for _ in range(4):
        k = normalize(rng.standard_normal((1, 3)))[0] * (2 * math.pi / (scale * rng.uniform(3, 8)))
        out += np.sin(X @ k + rng.uniform(0, 2 * math.pi))[:, None] * rng.standard_normal(dim)
    return out


def _unit_rms(x: FloatArray) -> FloatArray:
    r = math.sqrt(float(np.mean(np.sum(x * x, axis=1))))
    return x / r if r > 0 else x


def _rotate(N: FloatArray, axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues rotation of the rows of N about unit ``axis`` rows by ``angle``."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    kd = np.einsum("ij,ij->i", axis, N)[:, None]
    return np.asarray(N * c + np.cross(axis, N) * s + axis * kd * (1 - c))


def plates_as_built(
    design: CMesh,
    *,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    hinge_tilt_deg: float = 0.5,
    seed: int = 0,
) -> CMesh:
    """The as-built central mesh: nodes offset across and along the hinge (module docstring).

    ``edge_std`` and ``sphericity_std`` (relative to l) are reached, on top of the
    design's own values in quadrature, by scaling the two offset amplitudes
    (secant steps on ``solver.check``, to 0.1 %). Zero for both gives the design
    itself with tilted hinges (``hinge_tilt_deg=0``: the design). Where walls cross at
    small angles the offsets across the hinge alone can bend the stars more than
    ``sphericity_std``: the as-built mesh then exceeds it (a warning is logged; the
    truth is what :func:`solver.check` measures).
    """
    for name, val in (("edge_std", edge_std), ("sphericity_std", sphericity_std),
                      ("hinge_tilt_deg", hinge_tilt_deg)):  # fmt: skip
        if not (math.isfinite(val) and val >= 0):
            raise MeshError(f"`{name}` must be a non-negative number, got {val!r}")
    rng = np.random.default_rng([seed, 17, 2])
    V0 = design.vertices
    N0 = mesh_normals(design)
    lbar = mean_edge_length(design)
    tang = _smooth_field(V0, rng, lbar, 3) + rng.standard_normal((len(V0), 3))
    tang = _unit_rms(tang - np.einsum("ij,ij->i", tang, N0)[:, None] * N0)
    along = (_smooth_field(V0, rng, lbar, 1) + rng.standard_normal((len(V0), 1)))[:, 0]
    along = along / max(float(np.sqrt(np.mean(along**2))), 1e-300)
    axis = rng.standard_normal((len(V0), 3))
    axis = normalize(axis - np.einsum("ij,ij->i", axis, N0)[:, None] * N0)
    N1 = _rotate(N0, axis, np.radians(hinge_tilt_deg) * rng.standard_normal(len(V0)))
    base = solver.check(design.with_normals(N0))
    want_e = math.hypot(edge_std, base.edge_length.std_rel)
    want_s = math.hypot(sphericity_std, base.sphericity.std_rel)
    a, b = edge_std * lbar, sphericity_std * lbar

    def built(a: float, b: float) -> CMesh:
        return design.with_vertices(V0 + a * tang + b * along[:, None] * N0).with_normals(N1)

    for _ in range(20):
        m = solver.check(built(a, b))
        e, s = m.edge_length.std_rel, m.sphericity.std_rel
        done_e = edge_std == 0 or abs(e / want_e - 1) < 1e-3
        done_s = sphericity_std == 0 or abs(s / want_s - 1) < 1e-3
        if done_e and done_s:
            break
        # each std is about proportional to its own amplitude: rescale both
        if edge_std > 0 and e > 0:
            a *= want_e / e
        if sphericity_std > 0 and s > 0:
            b *= want_s / s
    mesh = built(a, b)
    m = solver.check(mesh)
    if sphericity_std > 0 and m.sphericity.std_rel > 1.05 * want_s:
        # near a cusp the offsets across the hinge alone bend the stars more than asked
        log.warning("plates as-built: sphericity std/l %.4f exceeds the target %.4f (the "
                    "offsets across the hinge alone give it); the truth holds the real value",
                    m.sphericity.std_rel, want_s)  # fmt: skip
    meta = dict(design.metadata)
    meta["as_built"] = {"simulator": "plates", "seed": seed, "across_scale": a, "along_scale": b,
                        "edge_std_target": edge_std, "sphericity_std_target": sphericity_std,
                        "hinge_tilt_deg": hinge_tilt_deg}  # fmt: skip
    return CMesh(mesh.vertices, design.faces, N1, design.units, design.kind, meta)


# ------------------------------------------------------------------ the plates
@dataclass(frozen=True)
class _Plates:
    """The as-built walls: one bent plate per edge (see the module docstring)."""

    P: FloatArray  # (n, 3) as-built nodes
    N: FloatArray  # (n, 3) hinge directions
    E: IntArray  # (e, 2)
    delta: float
    thickness: float
    beta: FloatArray  # (e,) bending amplitude at the centre line, mm
    gamma: FloatArray  # (e,) bending varying across the strip, mm
    s_lo: FloatArray  # (e,) the wall's extent along the edge (gaps at the hinges)
    s_hi: FloatArray

    def points(self, e: IntArray, s: FloatArray, tau: FloatArray, face: FloatArray) -> FloatArray:
        """Points on walls ``e`` at (s, τ) on face ±1 (0: the mid-surface), mm."""
        v, w = self.P[self.E[e, 0]], self.P[self.E[e, 1]]
        n = normalize((1 - s)[:, None] * self.N[self.E[e, 0]] + s[:, None] * self.N[self.E[e, 1]])
        m = normalize(np.cross(w - v, n))
        bend = np.sin(np.pi * s) * (self.beta[e] + self.gamma[e] * tau / self.delta)
        off = bend + face * (self.thickness / 2)
        return np.asarray(
            (1 - s)[:, None] * v + s[:, None] * w + tau[:, None] * n + off[:, None] * m
        )

    def triangles(self, segments: int = RAY_SEGMENTS) -> tuple[FloatArray, IntArray]:
        """Every plate as a closed box of triangles: both faces, the two long rims and
        the two end caps (linear across the strip, ``segments`` along it)."""
        ne = len(self.E)
        k = segments + 1
        t = np.linspace(0.0, 1.0, k)
        s = (self.s_lo[:, None] + (self.s_hi - self.s_lo)[:, None] * t[None, :]).reshape(-1)
        e = np.repeat(np.arange(ne), k)
        verts = []
        for face in (-1.0, 1.0):
            for tau in (-self.delta, self.delta):
                verts.append(self.points(e, s, np.full(ne * k, tau), np.full(ne * k, face)))

        def row(face: int, r: int) -> IntArray:
            # (e, k) vertex indices of the row (face, tau = -δ or +δ)
            start = (2 * face + r) * ne * k
            return np.asarray(start + np.arange(ne)[:, None] * k + np.arange(k)[None, :])

        quads = []
        for a, b in (((0, 0), (0, 1)), ((1, 0), (1, 1)), ((0, 0), (1, 0)), ((0, 1), (1, 1))):
            A, B = row(*a), row(*b)  # two faces, then the two long rims
            quads.append(np.stack([A[:, :-1], A[:, 1:], B[:, 1:], B[:, :-1]], axis=-1))
        for j in (0, k - 1):  # the end caps
            cap = [row(0, 0)[:, j], row(0, 1)[:, j], row(1, 1)[:, j], row(1, 0)[:, j]]
            quads.append(np.stack(cap, axis=-1)[:, None, :])
        q = np.concatenate([x.reshape(-1, 4) for x in quads])
        tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
        return np.concatenate(verts), tris.astype(np.int64)

    def sample(self, count: int, rng: np.random.Generator) -> tuple[FloatArray, IntArray]:
        """``count`` points uniform over both faces of all plates (area ∝ wall length)."""
        L = np.linalg.norm(self.P[self.E[:, 1]] - self.P[self.E[:, 0]], axis=1)
        area = L * (self.s_hi - self.s_lo)
        e = rng.choice(len(self.E), size=count, p=area / area.sum()).astype(np.int64)
        s = self.s_lo[e] + (self.s_hi[e] - self.s_lo[e]) * rng.random(count)
        tau = self.delta * rng.uniform(-1.0, 1.0, count)
        face = np.where(rng.random(count) < 0.5, -1.0, 1.0)
        return self.points(e, s, tau, face), e


def _plates(
    built: CMesh, rng: np.random.Generator, *, delta: float, lbar: float, thickness: float,
    bending: float, gap: float,
) -> _Plates:  # fmt: skip
    E = built.edges
    L = edge_lengths(built.vertices, E)
    g = np.clip(gap * lbar / L, 0.0, 0.45)
    return _Plates(
        P=built.vertices,
        N=mesh_normals(built),
        E=E,
        delta=delta,
        thickness=thickness * lbar,
        beta=bending * lbar * rng.standard_normal(len(E)),
        gamma=0.5 * bending * lbar * rng.standard_normal(len(E)),
        s_lo=g,
        s_hi=1.0 - g,
    )


# ------------------------------------------------------------------ the scanner
def default_viewpoints(
    P: FloatArray, N: FloatArray, count: int, rng: np.random.Generator
) -> FloatArray:
    """(count, 3) scanner positions around the model: 2/3 above at 45°, the rest below at 60°.

    "Above" is the side the mean hinge direction points to; the positions lie
    1.5 model diagonals from the centre, azimuths evenly spread and turned at random.
    """
    c = P.mean(axis=0)
    up = normalize(N.mean(axis=0)[None, :])[0]
    ref = np.eye(3)[int(np.argmin(np.abs(up)))]
    x = normalize(np.cross(up, ref)[None, :])[0]
    y = np.cross(up, x)
    D = 1.5 * float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    n_up = max(1, int(round(2 * count / 3))) if count > 1 else 1
    out = []
    turn = rng.uniform(0, 2 * math.pi)
    for i in range(count):
        above = i < n_up
        k, n_side = (i, n_up) if above else (i - n_up, count - n_up)
        az = turn + 2 * math.pi * k / n_side + (0.0 if above else math.pi / n_side)
        el = math.radians(45.0 if above else -60.0)
        d = math.cos(el) * (math.cos(az) * x + math.sin(az) * y) + math.sin(el) * up
        out.append(c + D * d)
    return np.array(out)


def visible_from(
    tri_V: FloatArray, tri_F: IntArray, Q: FloatArray, eyes: FloatArray, eps: float
) -> BoolArray:
    """(k, m) bool: is point ``Q[i]`` the first thing a ray from ``eyes[j]`` meets?

    Open3D ``RaycastingScene`` against the triangles; a hit closer than
    ``|Q - eye| - eps`` hides the point. Coordinates are centred first
    (Open3D casts in float32).
    """
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete
    c = tri_V.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((tri_V - c).astype(np.float32)),
        o3d.core.Tensor(tri_F.astype(np.uint32)),
    )
    out = np.zeros((len(Q), len(eyes)), dtype=bool)
    for j, eye in enumerate(eyes):
        d = Q - eye
        r = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(eye - c, d.shape), d / r[:, None]], axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        out[:, j] = hit >= r - eps
    return out


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.random(random_state=rng).as_matrix())


def _clutter(
    n: int, lo: FloatArray, hi: FloatArray, lbar: float, rng: np.random.Generator
) -> FloatArray:
    """``n`` outliers: 2/3 uniform in the box padded by 15 %, 1/3 in Gaussian clumps."""
    pad = 0.15 * (hi - lo)
    n_uni = int(round(UNIFORM_SHARE * n))
    U = lo - pad + (hi - lo + 2 * pad) * rng.random((n_uni, 3))
    n_cl = n - n_uni
    k = max(1, min(20, n_cl // 200 + 1))
    centres = lo + (hi - lo) * rng.random((k, 3))
    C = centres[rng.integers(0, k, n_cl)] + 0.3 * lbar * rng.standard_normal((n_cl, 3))
    return np.concatenate([U, C])


def _check(points: int, noise: float, outliers: float, cut: float, thickness: float,
           bending: float, gap: float) -> None:  # fmt: skip
    if not (isinstance(points, int) and points > 0):
        raise MeshError(f"`points` must be a positive integer, got {points!r}")
    for name, val in (("noise", noise), ("thickness", thickness), ("bending", bending),
                      ("gap", gap)):  # fmt: skip
        if not (math.isfinite(val) and val >= 0):
            raise MeshError(f"`{name}` must be a non-negative number, got {val!r}")
    if not (0 <= outliers < 1):
        raise MeshError(f"`outliers` is a fraction in [0, 1), got {outliers!r}")
    if not (0 <= cut < 0.9):
        raise MeshError(f"`cut` is a fraction in [0, 0.9), got {cut!r}")


def _see(
    plates: _Plates,
    points: int,
    eyes: FloatArray,
    rng: np.random.Generator,
    cut_keep: Callable[[FloatArray], BoolArray],
) -> tuple[FloatArray, IntArray, FloatArray]:
    """About ``points`` visible surface points, their walls and the eye each was seen from."""
    tri_V, tri_F = plates.triangles()
    eps = max(plates.thickness / 20, 1e-6 * float(np.ptp(tri_V)))
    got_Q, got_e, got_eye = [], [], []
    have, ask = 0, points
    for _ in range(6):
        Q, e = plates.sample(ask, rng)
        vis = visible_from(tri_V, tri_F, Q, eyes, eps) & cut_keep(Q)[:, None]
        ok = vis.any(axis=1)
        # each point is seen by one of its viewpoints, chosen at random
        pick = np.argmax(vis * rng.random(vis.shape), axis=1)
        got_Q.append(Q[ok])
        got_e.append(e[ok])
        got_eye.append(eyes[pick[ok]])
        have += int(ok.sum())
        if have >= points:
            break
        frac = max(float(ok.mean()), 0.02)
        ask = int(math.ceil((points - have) / frac * 1.05)) + 16
    Q, e, eye = np.concatenate(got_Q), np.concatenate(got_e), np.concatenate(got_eye)
    return Q[:points], e[:points], eye[:points]


def simulate_plates(
    design: CMesh,
    *,
    seed: int = 0,
    points: int = 250_000,
    noise: float = 0.0025,
    outliers: float = 0.01,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    hinge_tilt_deg: float = 0.5,
    thickness: float = 0.01,
    bending: float = 0.002,
    gap: float = 0.02,
    viewpoints: int | ArrayLike = 6,
    cut: float = 0.0,
    units: str = "mm",
    width: float | None = None,
    motion: bool = True,
) -> PlatesScan:
    """Simulate a scan of thin bent plates built from ``design`` (module docstring).

    Parameters
    ----------
    design : CMesh, converted to mm.
    seed : seeds every random choice (same seed, same scan).
    points : surface points returned (after occlusion and the cut); outliers come on top.
    noise : range noise σ relative to l at the median range.
    outliers : fraction of the returned points that are clutter (0 ≤ f < 1).
    edge_std, sphericity_std : as-built deviations relative to l (0: the design).
    hinge_tilt_deg : rms rotation of the as-built hinge directions.
    thickness : plate thickness relative to l (both faces sampled).
    bending : rms deflection of the walls between their nodes, relative to l.
    gap : each wall stops this far (relative to l) short of its hinges.
    viewpoints : number of default scanner positions, or (k, 3) positions in the
        design frame (mm).
    cut : fraction of the surface cut away by a random plane (a partial scan).
    units : units of the returned points (mm, m, in, ...).
    width : strip width W = 2δ in mm (default :func:`scans.model.strip_width`).
    motion : apply a random rigid motion.
    """
    design = design.to_units("mm")
    units = canonical(units)
    _check(points, noise, outliers, cut, thickness, bending, gap)
    lbar = mean_edge_length(design)
    delta = strip_width(design, width) / 2
    built = plates_as_built(
        design, edge_std=edge_std, sphericity_std=sphericity_std,
        hinge_tilt_deg=hinge_tilt_deg, seed=seed,
    )  # fmt: skip
    rng = np.random.default_rng([seed, 17, 3])
    plates = _plates(built, rng, delta=delta, lbar=lbar, thickness=thickness, bending=bending,
                     gap=gap)  # fmt: skip
    if isinstance(viewpoints, (int, np.integer)):
        if viewpoints < 1:
            raise MeshError(f"`viewpoints` must be at least 1, got {viewpoints}")
        eyes = default_viewpoints(built.vertices, plates.N, int(viewpoints), rng)
    else:
        eyes = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    c = built.vertices.mean(axis=0)
    cut_dir = normalize(rng.standard_normal((1, 3)))[0]
    proj = (built.vertices - c) @ cut_dir
    # the plane leaves about the fraction `cut` of the nodes (and their walls) beyond it
    thr = float(np.quantile(proj, 1.0 - cut)) if cut > 0 else math.inf

    def keep(Q: FloatArray) -> BoolArray:
        return np.asarray((Q - c) @ cut_dir <= thr)

    Q, wall, eye = _see(plates, points, eyes, rng, keep)
    # range noise along the ray, growing with the range squared, plus a lateral part
    ray = Q - eye
    r = np.linalg.norm(ray, axis=1)
    sigma = noise * lbar * (r / float(np.median(r))) ** 2
    X = Q + (sigma * rng.standard_normal(len(Q)))[:, None] * (ray / r[:, None])
    X += 0.3 * sigma[:, None] * rng.standard_normal(X.shape)
    n_out = int(round(outliers / (1 - outliers) * len(X)))
    O = _clutter(n_out, X.min(axis=0), X.max(axis=0), lbar, rng)
    order = rng.permutation(len(X) + n_out)
    P = np.concatenate([X, O])[order]
    outlier = (np.arange(len(X) + n_out) >= len(X))[order]
    clean = np.concatenate([Q, np.full((n_out, 3), np.nan)])[order]
    wall_of = np.concatenate([wall, np.full(n_out, -1, dtype=np.int64)])[order]
    T = np.eye(4)
    if motion:
        T[:3, :3] = _random_rotation(rng)
        T[:3, 3] = rng.uniform(-1.0, 1.0, 3) * float(np.ptp(built.vertices, axis=0).max())
    P = P @ T[:3, :3].T + T[:3, 3]
    m = solver.check(built)
    params = {"seed": seed, "points": points, "noise": noise, "outliers": outliers,
              "edge_std": edge_std, "sphericity_std": sphericity_std,
              "hinge_tilt_deg": hinge_tilt_deg, "thickness": thickness, "bending": bending,
              "gap": gap, "viewpoints": eyes.tolist(), "cut": cut, "width": 2 * delta}  # fmt: skip
    truth = PlatesTruth(
        nodes=built.vertices.copy(),
        directions=mesh_normals(built),
        node_ids=np.arange(built.n_vertices, dtype=np.int64),
        as_built=built,
        metrics=m,
        edge_std_rel=m.edge_length.std_rel,
        sphericity_std_rel=m.sphericity.std_rel,
        l=lbar,
        transform=T,
        units=units,
        to_mm=to_mm(units),
        crossing_deg=crossing_angles(design),
        outlier=outlier,
        clean=clean,
        wall=wall_of,
        parameters=params,
    )
    log.info("plates scan: %d surface points, %d outliers, %d viewpoints", len(X), n_out, len(eyes))
    return PlatesScan(P / to_mm(units), truth)


# ------------------------------------------------------------------ test designs
def _offset_knet(rows: int, cols: int, turning: float, length: float) -> CMesh:
    """The demo's offset K-net (step 0.12 rad, Cauchy curves at 80°) with a given turning."""
    step = 0.12
    base = knet(rows, cols, length=1.0, step=step, angle=80.0, turning_u=turning,
                turning_v=-turning)  # fmt: skip
    off = offset(base, -0.4 / math.sin(step))
    return off.with_vertices(off.vertices * (length / mean_edge_length(off)))


def crossing_design(
    kind: str = "quad",
    min_deg: float = 10.0,
    *,
    rows: int = 20,
    cols: int = 12,
    length: float = 20.0,
) -> CMesh:
    """A C-mesh with a near-flattened region where the walls cross at about ``min_deg``.

    An offset K-net (a C-mesh with circular collapse, Thm 3.1) whose Cauchy
    curves turn towards a cusp of the K-surface: the turning is bisected until
    the smallest effective crossing angle (:func:`crossing_angles`) of the
    interior nodes is ``min_deg`` (± 0.2°). ``kind="hex"`` is the brick wall
    (:func:`solver.brickwall`) of that mesh scaled to l = 0.7 ``length`` (as the
    paper's hex model, Fig. 22), bisected on its own angles.

    Parameters
    ----------
    kind : "quad" or "hex".
    min_deg : smallest crossing angle wanted, degrees (5-30).
    rows, cols : the quad grid.
    length : edge length l of the quad mesh, mm.
    """
    if kind not in ("quad", "hex"):
        raise MeshError(f"`kind` must be 'quad' or 'hex', got {kind!r}")
    if not (5.0 <= min_deg <= 30.0):
        raise MeshError(f"`min_deg` must be in [5, 30] degrees, got {min_deg!r}")

    def make(turn: float) -> CMesh:
        q = _offset_knet(rows, cols, turn, length)
        return q if kind == "quad" else solver.brickwall(q.with_vertices(q.vertices * 0.7))

    def angle(m: CMesh) -> float:
        return float(crossing_angles(m)[m.interior_vertices].min())

    lo, hi = 0.0, 9.0  # turning (deg per step): the smallest angle falls as it grows
    if angle(make(hi)) > min_deg:
        raise MeshError(f"no turning up to {hi} deg gives crossings of {min_deg} deg")
    mesh = make(lo)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        mesh = make(mid)
        a = angle(mesh)
        if abs(a - min_deg) <= 0.2:
            break
        lo, hi = (mid, hi) if a > min_deg else (lo, mid)
    meta = dict(mesh.metadata)
    meta["crossing_design"] = {"kind": kind, "min_deg": angle(mesh), "rows": rows, "cols": cols}
    return CMesh(mesh.vertices, mesh.faces, mesh.normals, mesh.units, mesh.kind, meta)


def mismatch_cases(length: float = 20.0) -> dict[str, tuple[CMesh, CMesh]]:
    """Scans that must be refused: name -> (the design that was built, the design analysed).

    * ``hex_vs_quad``: a brick-wall hex (:func:`solver.brickwall` of the demo mesh,
      same l) analysed against the quad demo mesh: a third of its walls are absent.
    * ``quad_vs_hex``: the reverse: the scan has walls the design lacks.
    * ``12x12_vs_14x10``: a 12 x 12 demo mesh analysed against a 14 x 10 one; both
      are cut from the same offset K-net around its centre, so they share a
      12 x 10 patch (up to a translation).
    """
    q = solver.demo_mesh(length=length)
    h = solver.brickwall(q)
    return {
        "hex_vs_quad": (h, q),
        "quad_vs_hex": (q, h),
        "12x12_vs_14x10": (
            solver.demo_mesh(12, 12, length=length),
            solver.demo_mesh(14, 10, length=length),
        ),
    }
