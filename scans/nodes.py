"""Recovery of the as-built nodes and hinge directions from wall points (§2.1, §6.2).

At a node v the walls of its incident edges meet along the hinge
``v ± δ n(v)``. For each node, the scan points near the (registered) design
hinge are split among the incident walls by their direction around the hinge;
a robust plane is fitted to each wall, and

* the hinge **direction** is the common direction of the wall planes (the
  eigenvector of ``Σ m_k m_kᵀ`` with the smallest eigenvalue, m_k the plane
  normals);
* the hinge **line** passes through the least-squares intersection of the planes;
* the node's **height** along the hinge is the middle of the walls' extent:
  the wall band spans ``[-δ, δ]`` about the central line, so the midpoint of
  its lower and upper edges (order statistics, corrected for the sample
  spacing) is the node. ICP alone is weak in this direction (REFERENCE.md), so
  the height comes from the extent, not from the registration. With
  ``surface="top"`` only the upper edge is seen, and the node is that edge
  minus δ (the top node ``v + δ n`` is that edge itself).

Three passes: each re-assigns points and wall slopes using the nodes of the
one before (slopes taken from the design pull the first pass towards it). A
node with fewer than two usable walls, or with nearly parallel walls, is
reported missing; it is never invented.

The heights are then refined jointly from the whole walls (``walls`` only):
:func:`scans.heights.refine_heights`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.geometry import normalize
from solver.progress import progress

from .model import TOP_BAND, Surface
from .workers import ForkPool, spare_threads

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class NodeFit:
    """Recovered nodes (design frame, mm); NaN rows for missing nodes.

    Attributes
    ----------
    positions : (n, 3) float64, central node v (NaN when missing).
    directions : (n, 3) float64, unit hinge direction n(v) (NaN when missing).
    found : (n,) bool
    confidence : (n,) float64 in [0, 1] (0 when missing).
    walls : (n,) int64, walls used at each node.
    points : (n,) int64, scan points used.
    residual : (n,) float64, robust rms distance of the points to their wall planes, mm.
    extent : (n,) float64, measured strip width at the node over the design width.
    reason : list of str, why a node is missing ("" when found).
    covariance : (n, 3, 3) float64, the node position's covariance from the fits, mm²
        (NaN when missing; None when the measurement gives none):
        :func:`scans.uncertainty.node_sigmas` splits it along the walls, across, along
        the hinge. ``confidence`` is derived from it (:func:`scans.uncertainty.confidence`).
    uncertain : (n,) bool, found nodes whose uncertainty exceeds the threshold: reported,
        but left out of the statistics (None: no node is uncertain).
    height_cov : (n, n) sparse symmetric matrix, mm²: covariances between the heights
        (along their hinges) of nodes of a common star, from the joint height fit, which
        couples a wall's two ends (:func:`scans.heights.refine_heights`); None when the
        node errors are taken as independent. Its diagonal is not used (``covariance``
        holds the variances).
    """

    positions: FloatArray
    directions: FloatArray
    found: NDArray[np.bool_]
    confidence: FloatArray
    walls: IntArray
    points: IntArray
    residual: FloatArray
    extent: FloatArray
    reason: list[str]
    covariance: FloatArray | None = None
    uncertain: NDArray[np.bool_] | None = None
    height_cov: Any = None

    @property
    def certain(self) -> NDArray[np.bool_]:
        """(n,) bool found nodes that are not ``uncertain`` (the ones the statistics use)."""
        if self.uncertain is None:
            return self.found
        return np.asarray(self.found & ~self.uncertain, dtype=bool)


def _incident(mesh: CMesh) -> list[IntArray]:
    E = mesh.edges
    n = mesh.n_vertices
    ends = np.concatenate([E[:, 0], E[:, 1]])
    eid = np.concatenate([np.arange(len(E)), np.arange(len(E))])
    order = np.argsort(ends, kind="stable")
    split = np.searchsorted(ends[order], np.arange(n + 1))
    return [eid[order[split[i] : split[i + 1]]] for i in range(n)]


def _median(x: FloatArray) -> float:
    """``np.median`` of a 1-D array without its overhead (the hot path calls it per wall)."""
    n = len(x)
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """The cross product of two 3-vectors."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _plane(
    X: FloatArray, iters: int = 3, floor: float = 0.0
) -> tuple[FloatArray, float, FloatArray, float]:
    """Robust least-squares plane: (normal, offset, inlier mask, robust sigma)."""
    keep = np.ones(len(X), dtype=bool)
    nrm = np.zeros(3)
    off = 0.0
    sig = 0.0
    for _ in range(iters):
        c = X[keep].mean(axis=0)
        Q = X[keep] - c
        _, vecs = np.linalg.eigh(Q.T @ Q)
        nrm = vecs[:, 0]
        off = float(nrm @ c)
        r = X @ nrm - off
        sig = max(1.4826 * _median(np.abs(r[keep])), floor)
        new = np.abs(r) <= 3.0 * sig
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    return nrm, off, keep, sig


def _hinge_plane(
    X: FloatArray,
    m: FloatArray,
    c0: FloatArray,
    d0: FloatArray,
    u_dir: FloatArray,
    twist: tuple[FloatArray, FloatArray] | None = None,
    floor: float = 0.0,
    half: float = 0.0,
) -> tuple[FloatArray, float, float, float]:
    """The wall's tangent plane at the guessed hinge, from a bilinear (twisted) fit.

    A strip wall is a twisted quad, so its best-fit plane is turned about the
    central line by the twist; fitting ``z = a + b u + c t + k u t`` in the
    wall's frame (u away from the hinge, t along it, z across) and taking the
    tangent plane at ``u = t = 0`` removes that bias from the hinge direction.
    ``twist = (w - v, n(w))`` (current guesses for the wall's other end) fixes
    the twist rate ``k = <n(w) - n(v), z> / <w - v, u>`` (Def. 2.1) instead of
    fitting it, which avoids extrapolating c to the hinge with a free slope.

    Returns the unit normal, the offset, the variance of the offset at the
    guessed hinge point (mm²) and the noise σ (mm): ``σ² [(AᵀA)⁻¹]₀₀`` of the
    linear fit, σ the robust rms of its residuals (at least ``floor``). The
    points the wall actually has set it: few points, or points only far from
    the hinge or only on one side of it, make the extrapolation to the hinge
    uncertain. A plate of thickness ``2 half`` (``half > 0``) shows one or both
    of its faces, ``± half`` off its mid-surface: :func:`two_faces` moves the
    plane to the mid-surface where both faces are seen, takes σ within a face,
    and adds ``half²`` to the variance where only one is (which one is unknown).
    """
    et = d0 - (d0 @ m) * m
    et /= np.linalg.norm(et)
    eu = _cross(et, m)
    if eu @ u_dir < 0:
        eu = -eu
    R = X - c0
    u, t, z = R @ eu, R @ et, R @ m
    if twist is not None:
        wv, nw = twist
        k = float((nw - d0) @ m) / max(float(wv @ eu), 1e-9)
        A = np.column_stack([np.ones_like(u), u, t])
        rhs = z - k * u * t
    else:
        A = np.column_stack([np.ones_like(u), u, t, u * t])
        rhs = z
    # normal equations: (AᵀA)⁻¹ gives the fit and its covariance at once (3 or 4 unknowns)
    try:
        Ainv = np.asarray(np.linalg.inv(A.T @ A), dtype=np.float64)
        p = np.asarray(Ainv @ (A.T @ rhs), dtype=np.float64)
        v00 = float(Ainv[0, 0])
    except np.linalg.LinAlgError:
        Ainv = np.full((A.shape[1], A.shape[1]), np.nan)
        p = np.asarray(np.linalg.lstsq(A, rhs, rcond=None)[0], dtype=np.float64)
        v00 = np.inf
    extra = 0.0
    if half > 0 and np.isfinite(v00):
        faces = two_faces(A, Ainv, rhs, p, half, floor)
        p, sig, extra = faces.params, faces.sigma, faces.bias_var
    else:
        sig = max(1.4826 * _median(np.abs(rhs - A @ p)), floor)
    a, b, c = p[0], p[1], p[2]
    n = m - b * eu - c * et
    n /= np.linalg.norm(n)
    var = sig**2 * v00 + extra
    if not np.isfinite(var) or var < 0:
        var = np.inf
    return n, float(n @ (c0 + a * m)), var, sig


class Faces(NamedTuple):
    """:func:`two_faces`: a plate's mid-surface fitted to the points of its faces."""

    params: FloatArray  # the linear fit's parameters of the mid-surface
    sigma: float  # noise within a face, mm
    bias_var: float  # offset variance the unknown face(s) add, mm² (half² if one face seen)
    share: float  # share of the points on the face at +half (0 or 1: one face seen)


#: A face counts as seen when it holds at least this share of a wall's points (and 5 points).
MIN_FACE_SHARE = 0.1
#: :func:`two_faces`: faces whose noise σ is at most this times half the thickness are
#: resolved (5 σ apart); a single face split in two needs σ near half the thickness
RESOLVED = 0.4


def _face_em(
    A: FloatArray,
    Ainv: FloatArray,
    z: FloatArray,
    x: FloatArray,
    p: float,
    s2: float,
    half: float,
    s2_min: float,
    iters: int,
) -> tuple[FloatArray, float, float]:
    """EM of the two-face mixture from ``x, p, s2``: the fit, s2 and p.

    With residual ``r`` and ``u = 2γ - 1`` (+1 on the face at ``+half``, -1 on the
    other), the E-step is ``u = tanh(r half / s2 + ½ log(p / (1 - p)))`` (the two
    Gaussians' log-ratio is linear in r); the M-step ``p = (1 + mean u) / 2``,
    ``s2 = mean r² + half² - 2 half mean(r u)`` (the mean of ``γ (r - half)² +
    (1 - γ)(r + half)²``) and ``x = x_ls - half Ainv Aᵀ u`` with the plain fit
    ``x_ls = Ainv Aᵀ z``: a handful of vector operations per step, the per-wall fits'
    largest cost.
    """
    x_ls = Ainv @ (A.T @ z)
    r = z - A @ x
    for _ in range(iters):
        bias = 0.5 * math.log(max(p, 1e-12) / max(1 - p, 1e-12))
        u = np.tanh(r * (half / s2) + bias)
        p_new = 0.5 * (1.0 + float(u.mean()))
        s2 = max(float(r @ r - 2 * half * (r @ u)) / len(r) + half**2, s2_min)
        x_new = x_ls - half * (Ainv @ (A.T @ u))
        moved = float(np.max(np.abs(x_new - x))) if len(x) else 0.0
        x, p = x_new, p_new
        r = z - A @ x
        if moved < 1e-4 * half:
            break
    return np.asarray(x, dtype=np.float64), s2, p


def face_offset_variance(A: FloatArray, r: FloatArray, half: float, s2: float, p: float) -> float:
    """Variance of the mid-surface offset ``x[0]`` of a two-face fit: the inverse observed
    information of the mixture likelihood in ``(x, p)`` (Louis: the complete-data
    information minus what the unknown faces of the points take away).

    Each point's face probability γ from its residual ``r``; the information on x is
    ``Σ a aᵀ (1 - 4 half² γ (1 - γ) / s2) / s2``: a point whose face is certain counts
    as in a plain fit, one between the faces counts less, and the share p, fitted
    too, couples to the offset. Well-separated faces (``half ≫ σ``) give
    ``s2 [(AᵀA)⁻¹]₀₀``; faces that the noise does not separate give a larger
    variance, and ``inf`` where the likelihood is not at a maximum in ``(x, p)``
    (one face taken for two).

    Parameters
    ----------
    A : (n, k) float64 the fit's design matrix (first column the constant: the offset).
    r : (n,) float64 the points' residuals from the fitted mid-surface, mm.
    half : half the plate thickness, mm.
    s2 : the noise variance within a face, mm².
    p : the share of the points on the face at ``+half``.

    Returns
    -------
    float, the variance of the offset, mm² (``inf``: not a maximum).
    """
    lp = -0.5 * (r - half) ** 2 / s2 + math.log(max(p, 1e-300))
    lm = -0.5 * (r + half) ** 2 / s2 + math.log(max(1 - p, 1e-300))
    g = 1.0 / (1.0 + np.exp(np.clip(lm - lp, -50, 50)))
    gg = g * (1 - g)
    w = (1.0 - 4.0 * half**2 * gg / s2) / s2
    q = p * (1 - p)
    k = A.shape[1]
    info = np.empty((k + 1, k + 1))
    info[:k, :k] = (A * w[:, None]).T @ A
    info[:k, k] = info[k, :k] = A.T @ ((2.0 * half / s2) * gg / max(q, 1e-300))
    info[k, k] = float(np.sum((g / max(p, 1e-300) - (1 - g) / max(1 - p, 1e-300)) ** 2))
    try:
        Lc = np.linalg.cholesky(info)
    except np.linalg.LinAlgError:
        return math.inf
    e0 = np.linalg.solve(Lc, np.eye(k + 1)[:, 0])
    return float(e0 @ e0)


def two_faces(
    A: FloatArray,
    Ainv: FloatArray,
    z: FloatArray,
    params: FloatArray,
    half: float,
    floor: float = 0.0,
    iters: int = 15,
) -> Faces:
    """The mid-surface ``z = A x`` of a plate of thickness ``2 half`` from its face points.

    A scanner sees one or both faces, ``± half`` off the mid-surface; where the
    two are seen unevenly along the wall (one face hidden near a hinge, say) a
    least-squares fit ``params`` of all points is tilted and shifted towards the
    face with more points. EM on a two-face mixture: each point's face
    probability from its residual (two Gaussians of a common σ at ``± half``),
    then the mid-surface by least squares of the points moved onto it
    (``z - half (2γ - 1)``; ``Ainv = (AᵀA)⁻¹``). The EM starts from the plain
    fit with even shares; unless that finds two sharp faces (σ at most
    :data:`RESOLVED` half: the points are bimodal), also from the plain fit moved
    half a thickness either way (one face seen), and of the fits the one with the
    sharpest faces (the smallest σ) is kept: the faces' noise is the scanner's,
    and the wrong local optima need a broader σ to cover the points (a single
    face split between two faces, which the plain start alone can converge to;
    two faces merged into one tilted face). The likelihood itself does not tell
    them apart where the faces are seen unevenly along the wall: a tilted plane
    absorbs the face change.

    Where both faces hold at least :data:`MIN_FACE_SHARE` of the points, that is
    the fit, and ``bias_var`` is what the points' unknown faces add to the offset's
    variance (:func:`face_offset_variance` minus ``σ² [(AᵀA)⁻¹]₀₀``). Where one
    face is seen, or the faces are not resolved, the mid-surface lies ``half`` to
    one side of the plain fit, which one is unknown: the fit stays on the face
    (``params``) with ``bias_var = half²``.
    """
    n = len(z)
    x0 = np.asarray(params, dtype=np.float64)
    r0 = z - A @ x0
    s2_min = max(floor**2, (0.05 * half) ** 2)
    v0 = float(np.var(r0))
    shift = np.zeros(len(x0))
    shift[0] = half  # A's first column is the constant: the offset
    best = _face_em(A, Ainv, z, x0, 0.5, max(v0 - half**2, s2_min), half, s2_min, iters)
    if best[1] > (RESOLVED * half) ** 2:
        # not two sharp faces: try one face on either side of the plain fit
        for sign, p in ((-1.0, 0.9), (1.0, 0.1)):
            s2 = max(v0 - 4 * p * (1 - p) * half**2, s2_min)
            fit = _face_em(A, Ainv, z, x0 + sign * shift, p, s2, half, s2_min, iters)
            if fit[1] < best[1] * (1 - 1e-9):
                best = fit
    x, s2, p = best
    k = min(p, 1 - p)
    if k >= MIN_FACE_SHARE and k * n >= 5:
        var = face_offset_variance(A, z - A @ x, half, s2, p)
        if math.isfinite(var):
            return Faces(x, math.sqrt(s2), max(0.0, var - s2 * float(Ainv[0, 0])), p)
    # one face seen: the plain fit lies on it; its noise is the spread about that fit
    s0 = max(1.4826 * _median(np.abs(r0)), floor)
    return Faces(x0, s0, half**2, 1.0 if p > 0.5 else 0.0)


def _band_objective(
    h: FloatArray, delta: float, sigma: float, surface: Surface
) -> tuple[Callable[[float], float], float]:
    """The negative log-likelihood of a band centre c (:func:`band_centre`) and a start."""
    from scipy.special import log_ndtr, ndtr

    s = max(sigma, 1e-6 * delta)
    m = len(h)
    j = 1 + int(0.005 * m)
    hs = np.sort(h)
    lo_h, hi_h = float(hs[j - 1]), float(hs[m - j])
    eps = 0.01
    span = max(hi_h - lo_h, delta) + 6 * s
    if surface == "walls":
        c0 = 0.5 * (lo_h + hi_h)

        def nll(c: float) -> float:
            p = (ndtr((c + delta - h) / s) - ndtr((c - delta - h) / s)) / (2 * delta)
            return float(-np.sum(np.log((1 - eps) * p + eps / span)))

    else:
        c0 = hi_h - delta
        lower = float(hs[0])

        def nll(c: float) -> float:
            top = c + delta
            width = max(top - lower, 1e-9 * delta)
            lp = log_ndtr((top - h) / s) - np.log(width)
            p = np.exp(lp)
            return float(-np.sum(np.log((1 - eps) * p + eps / span)))

    return nll, c0


def _band_newton(h: FloatArray, delta: float, sigma: float, iters: int = 30) -> tuple[float, float]:
    """:func:`band_centre_variance` for ``walls`` by a safeguarded Newton iteration.

    The analytic derivatives of :func:`scans.heights._band_nll` (the same band
    model) give the step and, at the optimum, the information; the search stays
    within half a band of the start, as the bounded search did. With noise below
    the sample spacing ``2δ / len(h)`` the variance is at most that spacing squared.
    """
    from .heights import _band_nll

    m = len(h)
    s = np.full(m, max(sigma, 1e-6 * delta))
    j = 1 + int(0.005 * m)
    hs = np.partition(h, (j - 1, m - j))
    lo_h, hi_h = float(hs[j - 1]), float(hs[m - j])
    span = max(hi_h - lo_h, delta) + 6 * float(s[0])
    c0 = 0.5 * (lo_h + hi_h)
    lo, hi = c0 - 0.5 * delta, c0 + 0.5 * delta
    c = c0
    f, d1, d2 = _band_nll(h - c, delta, s, 0.01, span)
    cur = float(f.sum())
    tol = 1e-5 * delta
    for _ in range(iters):
        g = -float(d1.sum())  # d/dc of the sum: x = h - c
        H = float(d2.sum())
        step = -g / H if H > 0 else -np.sign(g) * 0.1 * delta
        lam = 1.0
        while True:
            cn = min(max(c + lam * step, lo), hi)
            fn, n1, n2 = _band_nll(h - cn, delta, s, 0.01, span)
            new = float(fn.sum())
            if new <= cur or abs(cn - c) < tol:
                break
            lam *= 0.5
        moved = abs(cn - c)
        c, cur, d1, d2 = cn, new, n1, n2
        if moved < tol:
            break
    info = float(d2.sum())
    var = 1.0 / info if info > 0 else delta**2
    spacing = 2 * delta / max(m, 1)
    if float(s[0]) < spacing:
        # noise below the sample spacing (a noise-free mesh scan): the likelihood is
        # flat between the extreme points; the spacing sets the precision instead
        var = min(var, spacing**2)
    return c, float(min(var, delta**2))


def band_centre(h: FloatArray, delta: float, sigma: float, surface: Surface) -> float:
    """Maximum-likelihood centre c of a strip band seen across the hinge.

    ``walls``: the heights ``h`` are uniform on ``[c - δ, c + δ]`` blurred by
    Gaussian noise ``sigma`` (known from the wall-plane residuals), plus 1 %
    uniform clutter. Holes that cut the band in places do not bias it: points
    are only required to lie inside the band, and the edges seen anywhere
    pin it. ``top``: only the upper edge ``c + δ`` is sharp; the band is taken
    to reach down to the lowest point.
    """
    return band_centre_variance(h, delta, sigma, surface)[0]


def band_centre_variance(
    h: FloatArray, delta: float, sigma: float, surface: Surface
) -> tuple[float, float]:
    """:func:`band_centre` and its variance (mm²), the inverse of the observed information.

    The information is the second derivative of the negative log-likelihood at
    the optimum (central differences over ``σ / 2``): the band's edges pin the
    centre, so it grows with the points near the edges and falls with the noise.
    """
    from scipy.optimize import minimize_scalar

    if surface == "walls":
        return _band_newton(h, delta, sigma)
    nll, c0 = _band_objective(h, delta, sigma, surface)
    res = minimize_scalar(
        nll,
        bounds=(c0 - 0.5 * delta, c0 + 0.5 * delta),
        method="bounded",
        options={"xatol": 1e-5 * delta},
    )
    c = float(res.x)
    step = 0.5 * max(sigma, 1e-3 * delta)
    info = (nll(c + step) - 2 * float(res.fun) + nll(c - step)) / step**2
    var = 1.0 / info if info > 0 else delta**2
    return c, float(min(var, delta**2))


@dataclass(frozen=True)
class _Window:
    """The constants of the local fits: which points belong to a node, and how many count."""

    delta: float
    length: float
    surface: Surface
    r_out: float
    r_in: float
    t_lo: float
    t_hi: float
    t_mid: float
    min_points: int
    min_sin2: float
    fixed_twist: bool
    half_thickness: float = 0.0

    @classmethod
    def make(
        cls,
        delta: float,
        length: float,
        surface: Surface,
        radius: float,
        min_points: int,
        min_angle_deg: float,
        fixed_twist: bool,
        thickness: float = 0.0,
    ) -> _Window:
        walls = surface == "walls"
        return cls(
            delta=delta,
            length=length,
            surface=surface,
            r_out=radius * length,
            r_in=0.03 * length,
            t_lo=-1.25 * delta if walls else (1 - 2 * TOP_BAND - 0.25) * delta,
            t_hi=1.25 * delta,
            t_mid=0.0 if walls else (1 - TOP_BAND) * delta,
            min_points=min_points,
            min_sin2=float(np.sin(np.radians(min_angle_deg) / 2) ** 2),
            fixed_twist=fixed_twist,
            half_thickness=0.5 * thickness,
        )

    @property
    def reach(self) -> float:
        """Search radius around a guessed node that covers the window."""
        return float(np.hypot(self.r_out, max(abs(self.t_lo), self.t_hi)))


#: Where a wall comes within this distance (relative to l, plus the plate thickness) of
#: another wall on its side of the hinge, its points are ambiguous and left out
#: (:func:`_assign_walls`: up to 0.058 l from the hinge at a 10° crossing, t = 0).
AMBIGUOUS_REL = 0.01


class _Wall(NamedTuple):
    """One wall's fit at a node: its tangent plane at the hinge and its points."""

    k: int  # index among the node's incident edges
    normal: FloatArray
    offset: float
    points: FloatArray
    sigma: float
    var: float  # variance of the offset at the hinge, mm²


class _Node(NamedTuple):
    """A node that was found."""

    position: FloatArray
    direction: FloatArray
    walls: int
    points: int
    residual: float
    extent: float
    confidence: float  # the fit's quality (walls, points, width, agreement)
    covariance: FloatArray


def _assign_walls(
    X: FloatArray, c0: FloatArray, d0: FloatArray, U: FloatArray, plane_tol: float, win: _Window
) -> tuple[FloatArray, IntArray, NDArray[np.bool_], FloatArray]:
    """Points of the window around the hinge ``c0 + t d0``, each assigned to a wall.

    ``U`` holds the unit directions of the walls around the hinge. Returns the
    window's points, the wall of each, whether it is close enough to that wall's
    predicted plane (and farther from the hinge than where the wall comes within
    :data:`AMBIGUOUS_REL` l plus the thickness of another wall on its side of the
    hinge: near the hinge of walls crossing at a small angle a point could be
    either's), and the predicted plane normals.
    """
    R = X - c0
    t = R @ d0
    Q = R - t[:, None] * d0
    rho = np.linalg.norm(Q, axis=1)
    sel = (t >= win.t_lo) & (t <= win.t_hi) & (rho <= win.r_out) & (rho >= win.r_in)
    X, Q, rho = X[sel], Q[sel], rho[sel]
    cosang = (Q / rho[:, None]) @ U.T  # (p, walls)
    best = np.argmax(cosang, axis=1)
    # angular window: half the smallest gap between walls, at most 25 degrees
    gaps = np.arccos(np.clip(U @ U.T, -1, 1))[~np.eye(len(U), dtype=bool)]
    half = min(np.radians(25.0), 0.5 * float(gaps.min())) if len(gaps) else np.radians(25)
    M = np.column_stack(
        [d0[1] * U[:, 2] - d0[2] * U[:, 1], d0[2] * U[:, 0] - d0[0] * U[:, 2],
         d0[0] * U[:, 1] - d0[1] * U[:, 0]]
    )  # predicted wall-plane normals, d0 x U (np.cross is slow on small arrays)  # fmt: skip
    dist = np.abs(np.einsum("pi,pi->p", Q, M[best]))
    ok = (np.take_along_axis(cosang, best[:, None], 1)[:, 0] >= np.cos(half)) & (dist <= plane_tol)
    if len(U) > 1:
        # near the hinge of walls that cross at a small angle a wall lies rho sin(angle)
        # from its neighbour, within what noise and thickness blur: a point there can
        # belong to either, and such points, the nearest to the hinge, would pin the
        # wall's offset. The cut is by radius, not by the point's own distance from the
        # neighbour (that would drop the noise towards it and push the walls apart)
        G = U @ U.T
        sin_gap = np.sqrt(np.clip(1.0 - G**2, 0.0, 1.0))
        sin_gap[(G <= 0) | np.eye(len(U), dtype=bool)] = 1.0  # walls on the other side: far
        r_min = (AMBIGUOUS_REL * win.length + 2 * win.half_thickness) / sin_gap.min(axis=1)
        ok &= rho > r_min[best]
    return X, best, ok, M


def _wall_fits(
    X: FloatArray,
    best: IntArray,
    ok: NDArray[np.bool_],
    M: FloatArray,
    U: FloatArray,
    c0: FloatArray,
    d0: FloatArray,
    ends: tuple[FloatArray, FloatArray],
    win: _Window,
) -> list[_Wall]:
    """A robust plane per wall with enough points, turned to its tangent plane at the hinge.

    ``ends`` are the guessed other ends of the walls and their hinge directions.
    """
    fits = []
    for k in range(len(U)):
        Xk = X[ok & (best == k)]
        if len(Xk) < win.min_points:
            continue
        nk, ck, keep, sig = _plane(Xk, floor=1e-4 * win.length)
        if keep.sum() < win.min_points:
            continue
        if nk @ M[k] < 0:
            nk = -nk
        tw = (ends[0][k] - c0, ends[1][k]) if win.fixed_twist else None
        nk, ck, var, _ = _hinge_plane(
            Xk[keep], nk, c0, d0, U[k], tw, floor=1e-4 * win.length, half=win.half_thickness
        )
        # the band heights keep the spread about one plane (faces included): the noise
        # within a face under-predicts the height errors of plates (by 1.6x on the plates
        # simulator, where partly hidden band edges bias heights by about 0.0015 l)
        fits.append(_Wall(k, nk, ck, Xk[keep], sig, var))
    return fits


def _hinge_line(
    fits: list[_Wall], c0: FloatArray, d0: FloatArray, win: _Window
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """The hinge direction and a point on it from the wall planes; None if nearly parallel.

    The direction is the eigenvector of ``Σ w_k m_k m_kᵀ`` with the smallest
    eigenvalue (w_k the walls' shares of the points); the point the least-squares
    intersection of the planes weighted by the inverse variances of their offsets
    (a wall seen on one face, off by ± t/2 with variance (t/2)², counts as
    little as it is known), anchored at the middle of the seen band (top: near
    the top edge). The third value is the point's covariance across the hinge
    (3, 3), mm²: the offsets' variances propagated through the intersection,
    ``M⁻¹ (Σ w_k² var_k m_k m_kᵀ) M⁻¹`` with ``M = Σ w_k m_k m_kᵀ`` (these w_k
    ∝ 1 / var_k) projected off the hinge, times :func:`misfit_factor`. Walls that
    cross at a small angle leave ``M`` nearly singular along them, so the point is
    uncertain there.
    """
    Nk = np.array([f.normal for f in fits])
    w = np.array([len(f.points) for f in fits], dtype=np.float64)
    w = w / w.sum()
    A = (Nk * w[:, None]).T @ Nk
    lam, vecs = np.linalg.eigh(A)
    if lam[1] < win.min_sin2:
        return None
    d = vecs[:, 0] * np.sign(vecs[:, 0] @ d0 or 1.0)
    mu = 1e-3
    offsets = np.array([f.offset for f in fits])
    var = np.minimum([f.var for f in fits], win.length**2)
    # the point by inverse-variance weights: a wall seen on one face only (offset off
    # by ± t/2) must not pull the node off the walls that fix it to 0.0003 l
    w = 1.0 / np.maximum(var, (1e-6 * win.length) ** 2)
    w = w / w.sum()
    A = (Nk * w[:, None]).T @ Nk
    b = (Nk * (w * offsets)[:, None]).sum(axis=0)
    c_ref = c0 + win.t_mid * d0
    Mreg = A + mu * np.outer(d, d)
    x0 = np.linalg.solve(Mreg, b + mu * d * (d @ c_ref))
    S = (Nk * (w**2 * var)[:, None]).T @ Nk
    Minv = np.linalg.inv(Mreg)
    Pd = np.eye(3) - np.outer(d, d)
    C = Pd @ Minv @ S @ Minv @ Pd * misfit_factor(Nk @ x0 - offsets, var)
    return d, x0, 0.5 * (C + C.T)


def misfit_factor(r: FloatArray, var: FloatArray) -> float:
    """The a-posteriori variance factor of a node's hinge line from its walls' residuals.

    ``r`` (k,) are the distances of the hinge point from the k wall planes, ``var``
    their variances (mm²). Two walls fix the line in the plane across the hinge;
    each further wall is a check: with ``k - 2`` degrees of freedom the walls
    agree as their noise predicts when ``χ² = Σ r_k² / var_k`` is about ``k - 2``.
    A wall that is off by more (points of a neighbouring wall, a bent or one-sided
    plate, a gap, a wall seen only in part) raises χ²; the covariance is scaled by
    ``max(1, χ² / (k - 2))`` (1 for two walls: nothing to check).
    """
    dof = len(r) - 2
    if dof < 1:
        return 1.0
    chi2 = float(np.sum(r**2 / np.maximum(var, 1e-300)))
    return max(1.0, chi2 / dof)


def _node_height(
    fits: list[_Wall], x0: FloatArray, d: FloatArray, slopes: FloatArray, win: _Window
) -> tuple[float, float, float, float]:
    """The node's height on its hinge line from the walls' extent (:func:`band_centre`).

    ``slopes`` holds, per incident wall, the vector from the guessed node to the
    guessed other end (the central line sets the band's slope). Returns the
    height, the measured width over the design width, the spread of the
    band centres of the walls and the height's variance (mm²).
    """
    hs, tops, bots = [], [], []
    for f in fits:
        Rk = f.points - x0
        tk = Rk @ d
        uk = np.linalg.norm(Rk - tk[:, None] * d, axis=1)
        wv = slopes[f.k]
        wt = wv @ d
        wu = np.linalg.norm(wv - wt * d)
        h = np.sort(tk - (wt / wu) * uk)
        hs.append(h)
        j = 1 + int(0.005 * len(h))
        tops.append(h[len(h) - j])
        bots.append(h[j - 1])
    sig_n = float(np.median([f.sigma for f in fits]))
    centre, var = band_centre_variance(np.concatenate(hs), win.delta, sig_n, win.surface)
    T_, B_ = np.array(tops), np.array(bots)
    if win.surface == "walls":
        ext = float((np.max(T_) - np.min(B_)) / (2 * win.delta))
        full = (T_ - B_) >= 1.7 * win.delta
        spread = float(np.std(0.5 * (T_ + B_)[full])) if full.sum() > 1 else 0.0
    else:
        ext = 1.0
        spread = float(np.std(T_)) if len(T_) > 1 else 0.0
    return centre, ext, spread, var


def _fit_node(
    X: FloatArray,
    c0: FloatArray,
    d0: FloatArray,
    ends: tuple[FloatArray, FloatArray],
    plane_tol: float,
    win: _Window,
) -> _Node | str:
    """One node from the scan points ``X`` near its guess ``c0``, ``d0``; or why it is missing.

    ``ends`` are the guessed other ends of its walls and their hinge directions.
    """
    if len(X) < 2 * win.min_points:
        return f"only {len(X)} scan points near the node"
    U = ends[0] - c0
    U = normalize(U - (U @ d0)[:, None] * d0)
    X, best, ok, M = _assign_walls(X, c0, d0, U, plane_tol, win)
    fits = _wall_fits(X, best, ok, M, U, c0, d0, ends, win)
    if len(fits) < 2:
        return f"{len(fits)} wall(s) with at least {win.min_points} points"
    line = _hinge_line(fits, c0, d0, win)
    if line is None:
        return "the walls at the node are nearly parallel"
    d, x0, C_across = line
    centre, ext, spread, var_h = _node_height(fits, x0, d, ends[0] - c0, win)
    sig = float(np.sqrt(np.mean([f.sigma**2 for f in fits])))
    full_frac = len(fits) / len(U)
    dens = min(1.0, min(len(f.points) for f in fits) / (4.0 * win.min_points))
    c_ext = 1.0 if win.surface == "top" else float(np.clip(1 - abs(ext - 1) / 0.15, 0, 1))
    c_spread = float(np.exp(-((spread / (0.01 * win.length)) ** 2)))
    return _Node(
        x0 + centre * d,
        d,
        len(fits),
        int(sum(len(f.points) for f in fits)),
        sig,
        ext,
        full_frac * dens * max(c_ext, 0.2) * c_spread,
        C_across + var_h * np.outer(d, d),
    )


class _Fits(NamedTuple):
    """The node fits of a range of nodes (:func:`_fit_range`), one row per node."""

    positions: FloatArray
    directions: FloatArray
    confidence: FloatArray
    walls: IntArray
    points: IntArray
    residual: FloatArray
    extent: FloatArray
    covariance: FloatArray
    reason: list[str]


def _fit_range(
    state: tuple[IntArray, list[IntArray], FloatArray, Any, FloatArray],
    lo: int,
    hi: int,
    guess_pos: FloatArray,
    guess_dir: FloatArray,
    known: NDArray[np.bool_],
    plane_tol: float,
    win: _Window,
    workers: int,
) -> _Fits:
    """Nodes ``lo .. hi - 1`` fitted from the guesses (in a worker of :class:`ForkPool`).

    ``state`` is (edges, incident edges per node, points, their k-d tree, the design's
    nodes). ``known`` marks the guesses that are found nodes; a wall's other end that is
    not known is guessed by :func:`_far_ends`.
    """
    E, inc, points, tree, V0 = state
    m = hi - lo
    near = tree.query_ball_point(guess_pos[lo:hi], win.reach, workers=workers)  # sorted lists
    out = _Fits(
        np.full((m, 3), np.nan), np.full((m, 3), np.nan), np.zeros(m),
        np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64), np.full(m, np.nan),
        np.full(m, np.nan), np.full((m, 3, 3), np.nan), [""] * m,
    )  # fmt: skip
    for i, v in enumerate(range(lo, hi)):
        edges = inc[v]
        other = np.where(E[edges, 0] == v, E[edges, 1], E[edges, 0])
        X = points[np.asarray(near[i], dtype=np.int64)]
        ends = (_far_ends(v, other, guess_pos, known, V0), guess_dir[other])
        node = _fit_node(X, guess_pos[v], guess_dir[v], ends, plane_tol, win)
        if isinstance(node, str):
            out.reason[i] = node
            continue
        out.positions[i], out.directions[i] = node.position, node.direction
        out.walls[i], out.points[i] = node.walls, node.points
        out.residual[i], out.extent[i] = node.residual, node.extent
        out.confidence[i], out.covariance[i] = node.confidence, node.covariance
    return out


def _far_ends(
    v: int, other: IntArray, guess_pos: FloatArray, known: NDArray[np.bool_], V0: FloatArray
) -> FloatArray:
    """The guessed other ends of node ``v``'s walls, which set each band's slope.

    A found neighbour is where it was found. A neighbour not found is the design's
    edge from ``v`` laid off at ``v``'s guess, not the design node itself. The design
    is where the registration put it, and walls, which all stand along the hinges,
    pin a registration along them only by their band edges: on a sparse scan the
    design can sit several hundredths of l off along the hinges (plates hex, seed 6:
    the found nodes 0.048 l above it on average, the as-built's own displacement
    0.008 l rms). A wall aimed at the design node from the found ``v`` is tilted by
    that offset over l, and over the window 0.03-0.3 l this moved the band centre,
    and so the height, by several of its sigmas: there, the nodes with two missing
    neighbours were 3.5 sigmas high on average, now 0.04; those without a missing
    neighbour were and are unbiased. In the first pass every guess is the design's,
    and both rules agree.
    """
    ends = guess_pos[other].copy()
    far = ~known[other]
    if far.any():
        ends[far] = guess_pos[v] + (V0[other[far]] - V0[v])
    return ends


def _fit_pass(
    pool: ForkPool,
    guess_pos: FloatArray,
    guess_dir: FloatArray,
    known: NDArray[np.bool_],
    plane_tol: float,
    win: _Window,
    label: str,
) -> NodeFit:
    """Every node fitted once from the guesses ``guess_pos``, ``guess_dir``.

    ``known`` marks the guesses that are nodes found by the pass before.
    The nodes are independent: ``pool`` fits ranges of them in worker processes
    (:mod:`scans.workers`); the result does not depend on the number of processes.
    """
    # the ball queries: on one thread in each worker process, else on the spare threads
    workers = 1 if pool.processes > 1 else spare_threads()
    args = (guess_pos, guess_dir, known, plane_tol, win, workers)
    spans = pool.imap_ranges(_fit_range, args)
    parts = list(progress(spans, total=len(pool.ranges()), desc=label))
    P_out, D_out, conf, walls, npts, resid, extent, cov = (
        np.concatenate([getattr(p, k) for p in parts]) for k in _Fits._fields[:-1]
    )
    reason = [r for p in parts for r in p.reason]
    found = np.isfinite(P_out).all(axis=1)
    if found.any():
        # walls much rougher than elsewhere (a stray surface, a crossing strip, a
        # wrong assignment) make a fit doubtful: scale the confidence down
        med = float(np.median(resid[found]))
        ratio = np.where(found, med / np.maximum(np.nan_to_num(resid, nan=med), 1e-12), 1.0)
        conf = conf * np.clip(ratio, 0.0, 1.0) ** 2
    return NodeFit(P_out, D_out, found, conf, walls, npts, resid, extent, reason, cov)


def recover_nodes(
    mesh: CMesh,
    normals: FloatArray,
    points: FloatArray,
    *,
    delta: float,
    length: float,
    surface: Surface = "walls",
    radius: float = 0.3,
    min_points: int = 15,
    passes: int = 3,
    min_angle_deg: float = 8.0,
    fixed_twist: bool = True,
    tree: Any = None,
    thickness: float = 0.0,
    processes: int | None = None,
) -> NodeFit:
    """Fit every node's hinge line and height from the scan ``points`` (design frame).

    Parameters
    ----------
    mesh, normals : the design and its unit hinge directions (the first guess).
    points : (k, 3) float64 registered scan points, mm.
    delta : half the strip width, mm.
    length : mean edge length l, mm.
    radius : points up to ``radius * l`` from the hinge are used.
    min_points : a wall needs this many points to count.
    passes : each pass starts from the nodes of the one before (missing ones from the design).
    min_angle_deg : walls closer in angle than this do not fix a hinge line.
    fixed_twist : take each wall's twist from the guessed ends (:func:`_hinge_plane`).
    thickness : plate thickness of the walls, mm (0: walls seen as one surface; else
        each wall's mid-surface from its one or two faces, :func:`two_faces`).
    tree : a ``scipy.spatial.cKDTree`` of ``points`` if the caller has one.
    processes : worker processes of the fits (default :data:`scans.workers.PROCESSES`;
        used from :data:`scans.workers.MIN_ITEMS` nodes on); the result does not depend on it.
    """
    from scipy.spatial import cKDTree

    V0 = mesh.vertices
    if tree is None:
        tree = cKDTree(points)
    win = _Window.make(
        delta, length, surface, radius, min_points, min_angle_deg, fixed_twist, thickness
    )
    pos = V0.copy()
    dirs = normalize(np.asarray(normals, dtype=np.float64)).copy()
    fit: NodeFit | None = None
    state = (mesh.edges, _incident(mesh), points, tree, V0)
    with ForkPool(state, mesh.n_vertices, processes) as pool:
        for pas in range(passes):
            plane_tol = (0.06 if pas == 0 else 0.03) * length
            guess_pos, guess_dir = pos.copy(), dirs.copy()
            known = np.zeros(len(V0), dtype=bool)
            if fit is not None:
                known = fit.found.copy()
                guess_pos[~known], guess_dir[~known] = V0[~known], normals[~known]
            label = f"nodes (pass {pas + 1})"
            fit = _fit_pass(pool, guess_pos, guess_dir, known, plane_tol, win, label)
            found = fit.found
            pos = np.where(found[:, None], fit.positions, V0)
            dirs = np.where(found[:, None], fit.directions, normals)
            log.info(
                "node recovery pass %d: %d of %d nodes found", pas + 1, int(found.sum()), len(V0)
            )
    assert fit is not None
    return fit
