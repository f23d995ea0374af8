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

The heights are then refined jointly (:func:`refine_heights`, ``walls`` only):
each wall between two found nodes is the ruled strip of Def. 2.1, and its band
edges along the *whole* edge, not only within ``radius * l`` of the hinge,
constrain both end heights; one maximum-likelihood fit over all walls gives
every node its height (hinge lines and directions are kept from the local fits).
On the simulated scans of ``docs/scans.md`` this takes the node-height error
from 0.0016-0.0019 l to 0.0012-0.0017 l rms.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.geometry import normalize
from solver.progress import progress

from .model import TOP_BAND, Surface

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


def _incident(mesh: CMesh) -> list[IntArray]:
    E = mesh.edges
    n = mesh.n_vertices
    ends = np.concatenate([E[:, 0], E[:, 1]])
    eid = np.concatenate([np.arange(len(E)), np.arange(len(E))])
    order = np.argsort(ends, kind="stable")
    split = np.searchsorted(ends[order], np.arange(n + 1))
    return [eid[order[split[i] : split[i + 1]]] for i in range(n)]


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
        sig = max(1.4826 * float(np.median(np.abs(r[keep]))), floor)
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
) -> tuple[FloatArray, float]:
    """The wall's tangent plane at the guessed hinge, from a bilinear (twisted) fit.

    A strip wall is a twisted quad, so its best-fit plane is turned about the
    central line by the twist; fitting ``z = a + b u + c t + k u t`` in the
    wall's frame (u away from the hinge, t along it, z across) and taking the
    tangent plane at ``u = t = 0`` removes that bias from the hinge direction.
    ``twist = (w - v, n(w))`` (current guesses for the wall's other end) fixes
    the twist rate ``k = <n(w) - n(v), z> / <w - v, u>`` (Def. 2.1) instead of
    fitting it, which avoids extrapolating c to the hinge with a free slope.
    """
    et = d0 - (d0 @ m) * m
    et /= np.linalg.norm(et)
    eu = np.cross(et, m)
    if eu @ u_dir < 0:
        eu = -eu
    R = X - c0
    u, t, z = R @ eu, R @ et, R @ m
    if twist is not None:
        wv, nw = twist
        k = float((nw - d0) @ m) / max(float(wv @ eu), 1e-9)
        A = np.column_stack([np.ones_like(u), u, t])
        (a, b, c), *_ = np.linalg.lstsq(A, z - k * u * t, rcond=None)
    else:
        A = np.column_stack([np.ones_like(u), u, t, u * t])
        (a, b, c, _k), *_ = np.linalg.lstsq(A, z, rcond=None)
    n = m - b * eu - c * et
    n /= np.linalg.norm(n)
    return n, float(n @ (c0 + a * m))


def band_centre(h: FloatArray, delta: float, sigma: float, surface: Surface) -> float:
    """Maximum-likelihood centre c of a strip band seen across the hinge.

    ``walls``: the heights ``h`` are uniform on ``[c - δ, c + δ]`` blurred by
    Gaussian noise ``sigma`` (known from the wall-plane residuals), plus 1 %
    uniform clutter. Holes that cut the band in places do not bias it: points
    are only required to lie inside the band, and the edges seen anywhere
    pin it. ``top``: only the upper edge ``c + δ`` is sharp; the band is taken
    to reach down to the lowest point.
    """
    from scipy.optimize import minimize_scalar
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

    res = minimize_scalar(
        nll,
        bounds=(c0 - 0.5 * delta, c0 + 0.5 * delta),
        method="bounded",
        options={"xatol": 1e-5 * delta},
    )
    return float(res.x)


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
    tree : a ``scipy.spatial.cKDTree`` of ``points`` if the caller has one.
    """
    from scipy.spatial import cKDTree

    V0 = mesh.vertices
    E = mesh.edges
    inc = _incident(mesh)
    n = mesh.n_vertices
    if tree is None:
        tree = cKDTree(points)
    r_out = radius * length
    r_in = 0.03 * length
    min_sin2 = float(np.sin(np.radians(min_angle_deg) / 2) ** 2)
    t_lo = -1.25 * delta if surface == "walls" else (1 - 2 * TOP_BAND - 0.25) * delta
    t_hi = 1.25 * delta
    t_mid = 0.0 if surface == "walls" else (1 - TOP_BAND) * delta
    pos = V0.copy()
    dirs = normalize(np.asarray(normals, dtype=np.float64)).copy()
    fit: NodeFit | None = None
    for pas in range(passes):
        plane_tol = (0.06 if pas == 0 else 0.03) * length
        guess_pos = pos.copy()
        guess_dir = dirs.copy()
        if fit is not None:
            miss = ~fit.found
            guess_pos[miss] = V0[miss]
            guess_dir[miss] = normals[miss]
        reach = float(np.hypot(r_out, max(abs(t_lo), t_hi)))
        near = tree.query_ball_point(guess_pos, reach)
        P_out = np.full((n, 3), np.nan)
        D_out = np.full((n, 3), np.nan)
        conf = np.zeros(n)
        walls = np.zeros(n, dtype=np.int64)
        npts = np.zeros(n, dtype=np.int64)
        resid = np.full(n, np.nan)
        extent = np.full(n, np.nan)
        reason = [""] * n
        for v in progress(range(n), total=n, desc=f"nodes (pass {pas + 1})"):
            idx = np.asarray(near[v], dtype=np.int64)
            c0, d0 = guess_pos[v], guess_dir[v]
            edges = inc[v]
            if len(idx) < 2 * min_points:
                reason[v] = f"only {len(idx)} scan points near the node"
                continue
            X = points[idx]
            R = X - c0
            t = R @ d0
            Q = R - t[:, None] * d0
            rho = np.linalg.norm(Q, axis=1)
            sel = (t >= t_lo) & (t <= t_hi) & (rho <= r_out) & (rho >= r_in)
            X, Q, rho = X[sel], Q[sel], rho[sel]
            other = np.where(E[edges, 0] == v, E[edges, 1], E[edges, 0])
            U = guess_pos[other] - c0
            U = normalize(U - (U @ d0)[:, None] * d0)
            cosang = (Q / rho[:, None]) @ U.T  # (p, walls)
            best = np.argmax(cosang, axis=1)
            # angular window: half the smallest gap between walls, at most 25 degrees
            gaps = np.arccos(np.clip(U @ U.T, -1, 1))[~np.eye(len(U), dtype=bool)]
            half = min(np.radians(25.0), 0.5 * float(gaps.min())) if len(gaps) else np.radians(25)
            M = np.cross(d0, U)  # predicted wall-plane normals
            dist = np.abs(np.einsum("pi,pi->p", Q, M[best]))
            ok = (np.take_along_axis(cosang, best[:, None], 1)[:, 0] >= np.cos(half)) & (
                dist <= plane_tol
            )
            fits = []
            for k in range(len(edges)):
                Xk = X[ok & (best == k)]
                if len(Xk) < min_points:
                    continue
                nk, ck, keep, sig = _plane(Xk, floor=1e-4 * length)
                if keep.sum() < min_points:
                    continue
                if nk @ M[k] < 0:
                    nk = -nk
                tw = (guess_pos[other[k]] - c0, guess_dir[other[k]]) if fixed_twist else None
                nk, ck = _hinge_plane(Xk[keep], nk, c0, d0, U[k], tw)
                fits.append((k, nk, ck, Xk[keep], sig))
            if len(fits) < 2:
                reason[v] = f"{len(fits)} wall(s) with at least {min_points} points"
                continue
            Nk = np.array([f[1] for f in fits])
            w = np.array([len(f[3]) for f in fits], dtype=np.float64)
            w = w / w.sum()
            A = (Nk * w[:, None]).T @ Nk
            lam, vecs = np.linalg.eigh(A)
            if lam[1] < min_sin2:
                reason[v] = "the walls at the node are nearly parallel"
                continue
            d = vecs[:, 0] * np.sign(vecs[:, 0] @ d0 or 1.0)
            mu = 1e-3
            b = (Nk * (w * np.array([f[2] for f in fits]))[:, None]).sum(axis=0)
            # anchor the line point at the middle of the seen band (top: near the top edge)
            c_ref = c0 + t_mid * d0
            x0 = np.linalg.solve(A + mu * np.outer(d, d), b + mu * d * (d @ c_ref))
            # height from the walls' extent
            hs, tops, bots = [], [], []
            for k, _nk, _ck, Xk, _sig in fits:
                Rk = Xk - x0
                tk = Rk @ d
                uk = np.linalg.norm(Rk - tk[:, None] * d, axis=1)
                wv = guess_pos[other[k]] - c0  # the central line sets the band slope
                wt = wv @ d
                wu = np.linalg.norm(wv - wt * d)
                h = np.sort(tk - (wt / wu) * uk)
                hs.append(h)
                j = 1 + int(0.005 * len(h))
                tops.append(h[len(h) - j])
                bots.append(h[j - 1])
            sig_n = float(np.median([f[4] for f in fits]))
            H = np.concatenate(hs)
            centre = band_centre(H, delta, sig_n, surface)
            T_, B_ = np.array(tops), np.array(bots)
            if surface == "walls":
                ext = float((np.max(T_) - np.min(B_)) / (2 * delta))
                full = (T_ - B_) >= 1.7 * delta
                spread = float(np.std(0.5 * (T_ + B_)[full])) if full.sum() > 1 else 0.0
            else:
                ext = 1.0
                spread = float(np.std(T_)) if len(T_) > 1 else 0.0
            P_out[v] = x0 + centre * d
            D_out[v] = d
            walls[v] = len(fits)
            npts[v] = int(sum(len(f[3]) for f in fits))
            sig = float(np.sqrt(np.mean([f[4] ** 2 for f in fits])))
            resid[v] = sig
            extent[v] = ext
            full_frac = len(fits) / len(edges)
            dens = min(1.0, min(len(f[3]) for f in fits) / (4.0 * min_points))
            c_ext = 1.0 if surface == "top" else float(np.clip(1 - abs(ext - 1) / 0.15, 0, 1))
            c_spread = float(np.exp(-((spread / (0.01 * length)) ** 2)))
            conf[v] = full_frac * dens * max(c_ext, 0.2) * c_spread
        found = np.isfinite(P_out).all(axis=1)
        if found.any():
            # walls much rougher than elsewhere (a stray surface, a crossing strip, a
            # wrong assignment) make a fit doubtful: scale the confidence down
            med = float(np.median(resid[found]))
            ratio = np.where(found, med / np.maximum(np.nan_to_num(resid, nan=med), 1e-12), 1.0)
            conf = conf * np.clip(ratio, 0.0, 1.0) ** 2
        fit = NodeFit(P_out, D_out, found, conf, walls, npts, resid, extent, reason)
        pos = np.where(found[:, None], P_out, V0)
        dirs = np.where(found[:, None], D_out, normals)
        log.info("node recovery pass %d: %d of %d nodes found", pas + 1, int(found.sum()), n)
    assert fit is not None
    return fit


def _band_nll(
    x: FloatArray, delta: float, sigma: FloatArray, eps: float, span: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-point negative log-likelihood of band coordinates ``x`` and its x-derivatives.

    The band is uniform on ``[-δ, δ]``, blurred by Gaussian noise ``sigma``,
    plus a fraction ``eps`` of uniform clutter over ``span``.
    """
    from scipy.special import ndtr

    u1 = (delta - x) / sigma
    u2 = (-delta - x) / sigma
    p1 = np.exp(-0.5 * u1**2) / np.sqrt(2 * np.pi)
    p2 = np.exp(-0.5 * u2**2) / np.sqrt(2 * np.pi)
    c = (1 - eps) / (2 * delta)
    g = c * (ndtr(u1) - ndtr(u2)) + eps / span
    g1 = c * (p2 - p1) / sigma
    g2 = c * (u2 * p2 - u1 * p1) / sigma**2
    r1 = g1 / g
    return -np.log(g), -r1, r1**2 - g2 / g


@dataclass(frozen=True)
class WallBands:
    """Scan points assigned to the walls between pairs of nodes, in wall coordinates.

    Attributes (one entry per point)
    --------------------------------
    wall : (k,) int64, index into the edges used.
    s : (k,) float64, position along the edge (0 at its first node).
    tau : (k,) float64, band coordinate across the strip, mm (the band is [-δ, δ]).
    z : (k,) float64, signed distance from the ruled wall, mm.
    alpha, beta : (k,) float64, d tau / d(height of the first, second node).
    sigma : (k,) float64, robust noise of the point's wall, mm.
    """

    wall: IntArray
    s: FloatArray
    tau: FloatArray
    z: FloatArray
    alpha: FloatArray
    beta: FloatArray
    sigma: FloatArray


def _wall_coordinates(
    points: FloatArray,
    pi: IntArray,
    ei: IntArray,
    Va: FloatArray,
    e: FloatArray,
    da: FloatArray,
    db: FloatArray,
) -> tuple[FloatArray, ...]:
    """(s, τ, z, α, β) of points ``pi`` on walls ``ei``: ``R = s e + τ n(s) + z m``."""
    R = points[pi] - Va[ei]
    Le = np.linalg.norm(e[ei], axis=1)
    eh = e[ei] / Le[:, None]
    s = np.einsum("ij,ij->i", R, eh) / Le
    # a fixed point in s (n(s) varies slowly along the wall)
    for _ in range(3):
        ns = (1 - s)[:, None] * da[ei] + s[:, None] * db[ei]
        ax = ns - np.einsum("ij,ij->i", ns, eh)[:, None] * eh
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        den = np.einsum("ij,ij->i", ns, ax)
        tau = np.einsum("ij,ij->i", R, ax) / den
        s = (np.einsum("ij,ij->i", R, eh) - tau * np.einsum("ij,ij->i", ns, eh)) / Le
    z = np.einsum("ij,ij->i", R - s[:, None] * e[ei] - tau[:, None] * ns, np.cross(eh, ax))
    alpha = (1 - s) * np.einsum("ij,ij->i", da[ei], ax) / den
    beta = s * np.einsum("ij,ij->i", db[ei], ax) / den
    return s, tau, z, alpha, beta, Le


def wall_bands(
    points: FloatArray,
    tree: Any,
    Va: FloatArray,
    Vb: FloatArray,
    da: FloatArray,
    db: FloatArray,
    *,
    delta: float,
    gap: float,
    plane_tol: float,
    floor: float,
    chunk: int = 250_000,
) -> WallBands:
    """Assign scan points to the ruled walls ``(1 - s)(a + τ n_a) + s (b + τ n_b)`` (Def. 2.1).

    Parameters
    ----------
    Va, Vb, da, db : (m, 3) float64 end nodes and unit hinge directions of the walls.
    gap : points closer than this (mm) to either end's hinge are left out.
    plane_tol : points farther than this (mm) from the wall are left out.
    floor : lower bound of the noise estimate, mm.
    chunk : candidate (point, wall) pairs handled at once (bounds the memory).
    """
    e = Vb - Va
    L = np.linalg.norm(e, axis=1)
    reach = np.hypot(0.5 * L, 1.5 * delta) + plane_tol
    mid = 0.5 * (Va + Vb)
    counts = np.asarray(tree.query_ball_point(mid, reach, return_length=True), dtype=np.int64)
    parts: list[tuple[NDArray[Any], ...]] = []
    start = 0
    while start < len(e):
        stop = start + max(1, int(np.searchsorted(np.cumsum(counts[start:]), chunk)))
        near = tree.query_ball_point(mid[start:stop], reach[start:stop])
        cnt = np.array([len(x) for x in near], dtype=np.int64)
        ei = np.repeat(np.arange(start, stop), cnt)
        pi = np.concatenate([np.asarray(x, dtype=np.int64) for x in near] + [np.zeros(0, np.int64)])
        s, tau, z, alpha, beta, Le = _wall_coordinates(points, pi, ei, Va, e, da, db)
        g = gap / Le
        ok = (s >= g) & (s <= 1 - g) & (np.abs(z) <= plane_tol) & (np.abs(tau) <= 1.5 * delta)
        parts.append((pi[ok], ei[ok], s[ok], tau[ok], z[ok], alpha[ok], beta[ok]))
        start = stop
    pi, ei, s, tau, z, alpha, beta = (np.concatenate(c) for c in zip(*parts, strict=True))
    # a point near two walls (close to a shared hinge) goes to the nearer one
    idx = np.lexsort((np.abs(z), pi))
    first = np.ones(len(idx), dtype=bool)
    first[1:] = pi[idx][1:] != pi[idx][:-1]
    idx = idx[first]
    idx = idx[np.lexsort((idx, ei[idx]))]  # grouped by wall
    ei, s, tau, z, alpha, beta = ei[idx], s[idx], tau[idx], z[idx], alpha[idx], beta[idx]
    # robust noise per wall from the distances to it (the global median when few points)
    mad = 1.4826 * np.abs(z)
    sig_w = np.full(len(e), float(np.median(mad)) if len(mad) else floor)
    cnt = np.bincount(ei, minlength=len(e))
    split = np.concatenate([[0], np.cumsum(cnt)])
    for k in np.flatnonzero(cnt >= 30):
        sig_w[k] = float(np.median(mad[split[k] : split[k + 1]]))
    sig = np.maximum(sig_w, floor)[ei]
    return WallBands(ei, s, tau, z, alpha, beta, sig)


def solve_heights(
    bands: WallBands,
    a: IntArray,
    b: IntArray,
    free: NDArray[np.bool_],
    *,
    delta: float,
    eps: float = 0.01,
    iters: int = 10,
    xtol: float = 1e-6,
) -> FloatArray:
    """Maximum-likelihood height changes of the ``free`` nodes from the wall bands.

    Newton's method with a backtracking line search on the sum over points of
    the negative log-likelihood of ``tau - alpha Δ_a - beta Δ_b`` under a band
    uniform on ``[-δ, δ]`` blurred by each point's noise, with ``eps`` uniform
    clutter (log-concave apart from the clutter, whose curvature is clipped).
    ``a, b`` (m,) are the end nodes of the walls; fixed nodes keep Δ = 0.
    Returns Δ ``(n,)``, mm.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = len(free)
    m = len(a)
    ia, ib = a[bands.wall], b[bands.wall]
    span = 3.0 * delta
    fa, fb = free[a], free[b]
    x = np.zeros(n)

    def evaluate(xv: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        r = bands.tau - bands.alpha * xv[ia] - bands.beta * xv[ib]
        f, d1, d2 = _band_nll(r, delta, bands.sigma, eps, span)
        return float(f.sum()), d1, d2

    cur, d1, d2 = evaluate(x)
    for _ in range(iters):
        d2 = np.maximum(d2, 0.0)
        al, be, w = bands.alpha, bands.beta, bands.wall
        g = -(np.bincount(ia, d1 * al, n) + np.bincount(ib, d1 * be, n))
        g[~free] = 0.0
        Haa = np.bincount(w, d2 * al**2, m) * fa
        Hbb = np.bincount(w, d2 * be**2, m) * fb
        Hab = np.bincount(w, d2 * al * be, m) * (fa & fb)
        diag = np.asarray(np.bincount(a, Haa, n) + np.bincount(b, Hbb, n), dtype=np.float64)
        # a whisper of damping; nodes without information (fixed ones) get a unit pivot
        diag += 1e-6 * float(diag.max(initial=0.0)) + (diag <= 0)
        rows = np.concatenate([np.arange(n), a, b])
        cols = np.concatenate([np.arange(n), b, a])
        H = sp.csc_matrix((np.concatenate([diag, Hab, Hab]), (rows, cols)), shape=(n, n))
        step = np.asarray(spsolve(H, g), dtype=np.float64)
        step[~free] = 0.0
        lam = 1.0
        for _ls in range(8):
            new, nd1, nd2 = evaluate(x - lam * step)
            if new <= cur:
                break
            lam *= 0.5
        else:
            break
        x = x - lam * step
        improved = cur - new
        cur, d1, d2 = new, nd1, nd2
        if lam * float(np.max(np.abs(step), initial=0.0)) < xtol or improved < 1e-12 * abs(cur):
            break
    return x


def refine_heights(
    mesh: CMesh,
    points: FloatArray,
    positions: FloatArray,
    directions: FloatArray,
    found: NDArray[np.bool_],
    *,
    delta: float,
    length: float,
    tree: Any = None,
    r_in: float = 0.0,
    plane_tol: float = 0.03,
    rounds: int = 2,
    min_walls: int = 2,
    max_missing: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """Joint maximum-likelihood node heights from the whole length of every wall (§2.1).

    Between found nodes v and w the wall is the ruled strip
    ``c(s) + τ n(s)``, ``c(s) = (1 - s) v + s w``, ``n(s) = (1 - s) n(v) + s n(w)``,
    ``|τ| ≤ δ`` (Def. 2.1). Moving v by ``Δ_v n(v)`` and w by ``Δ_w n(w)`` shifts
    the band at s by about ``(1 - s) Δ_v + s Δ_w``. Every point assigned to a wall
    gives its band coordinate τ; the heights ``Δ`` (one unknown per node) are the
    maximum-likelihood fit of all of them at once (:func:`solve_heights`). A node
    thus gets height information from the full length of all its walls; holes
    only remove points, they cannot pull the band. The hinge lines (position
    across the hinge, direction) are kept. By default only nodes whose walls all
    end at found nodes are refined (a wall towards a missing node has no model);
    the others keep their heights and serve as fixed ends.

    Parameters
    ----------
    positions, directions : (n, 3) float64 current nodes and unit hinge directions
        (read for ``found`` nodes only).
    found : (n,) bool
    r_in : points closer than ``r_in * l`` to either hinge are not used (walls meet there).
    plane_tol : points farther than ``plane_tol * l`` from the wall are not assigned to it.
    rounds : points are re-assigned with the refined nodes this many times.
    min_walls : nodes with fewer walls are not refined.
    max_missing : nodes with more walls than this towards missing nodes are not
        refined (1 frees them with their remaining walls: on the hex brick wall it
        changed sphericity by under 1 %, and one node under a hole got worse).

    Returns
    -------
    positions : (n, 3) float64 refined nodes (unchanged where not refined).
    dh : (n,) float64 height change along the hinge, mm (0 where not refined).
    """
    from scipy.spatial import cKDTree

    E = mesh.edges
    n = mesh.n_vertices
    use = found[E[:, 0]] & found[E[:, 1]]
    Eu = E[use]
    n_walls = np.bincount(E.ravel(), minlength=n)
    n_used = np.bincount(Eu.ravel(), minlength=n)
    free = found & (n_used >= n_walls - max_missing) & (n_used >= min_walls)
    out = np.asarray(positions, dtype=np.float64).copy()
    dh = np.zeros(n)
    if not free.any():
        return out, dh
    if tree is None:
        tree = cKDTree(points)
    a, b = Eu[:, 0], Eu[:, 1]
    for _ in range(rounds):
        bands = wall_bands(
            points, tree, out[a], out[b], directions[a], directions[b],
            delta=delta, gap=r_in * length, plane_tol=plane_tol * length, floor=1e-4 * length,
        )  # fmt: skip
        x = solve_heights(bands, a, b, free, delta=delta)
        out[free] += x[free, None] * directions[free]
        dh += x
    return out, dh
