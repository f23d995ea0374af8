"""Joint node heights from the whole length of every wall (Def. 2.1, §6.2).

The local fits of :mod:`scans.nodes` give each node its height from the band
edges within ``radius * l`` of its hinge. Here each wall between two found
nodes is the ruled strip of Def. 2.1, and its band edges along the *whole*
edge constrain both end heights; one maximum-likelihood fit over all walls
(:func:`refine_heights`) gives every node its height, keeping the hinge lines
and directions of the local fits. On the simulated scans of ``docs/scans.md``
this takes the node-height error from 0.0016-0.0019 l to 0.0012-0.0017 l rms.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: threads of :func:`wall_bands` (the assignment of 10^6 points to their walls, most of
#: the height fit's time): two use both cores of a laptop; the result does not depend on it
THREADS = min(2, os.cpu_count() or 1)
#: points per block of the band likelihood (:func:`solve_heights`)
_NLL_BLOCK = 1 << 18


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
    R: FloatArray, e: FloatArray, da: FloatArray, db: FloatArray
) -> tuple[FloatArray, ...]:
    """(s, τ, z, α, β) of points ``R`` (relative to the wall's first node) on one wall.

    ``R = s e + τ n(s) + z m`` with ``n(s) = (1 - s) da + s db`` (Def. 2.1); α, β are
    the derivatives of τ by the heights of the first and second node.
    """
    Le = float(np.sqrt(e @ e))
    eh = e / Le
    Re = R @ eh
    s = Re / Le
    dd = db - da
    # a fixed point in s (n(s) varies slowly along the wall)
    for _ in range(3):
        ns = da + s[:, None] * dd
        ax = ns - (ns @ eh)[:, None] * eh
        ax /= np.sqrt(np.einsum("ij,ij->i", ax, ax))[:, None]
        den = np.einsum("ij,ij->i", ns, ax)
        tau = np.einsum("ij,ij->i", R, ax) / den
        s = (Re - tau * (ns @ eh)) / Le
    m = np.cross(eh, ax)
    z = np.einsum("ij,ij->i", R - s[:, None] * e - tau[:, None] * ns, m)
    alpha = (1 - s) * (ax @ da) / den
    beta = s * (ax @ db) / den
    return s, tau, z, alpha, beta


def _near_wall(
    R: FloatArray, e: FloatArray, plane_m: FloatArray, slack_z: float, slack_s: float, g: float
) -> NDArray[np.bool_]:
    """Which points ``R`` (relative to the wall's first node) lie near its middle plane and span.

    A superset of the points :func:`wall_bands` keeps: ``slack_z`` bounds the distance
    of the ruled wall from its middle plane (plus the plane tolerance), ``slack_s``
    the shift of the position along the edge by the band coordinate.
    """
    s0 = (R @ e) / float(e @ e)
    return (np.abs(R @ plane_m) <= slack_z) & (s0 >= g - slack_s) & (s0 <= 1 - g + slack_s)


def _nearest_wall(pi: IntArray, dist: FloatArray) -> IntArray:
    """Of the pairs (point ``pi``, wall) in wall order, the one of each point nearest its wall.

    A point near two walls (close to a shared hinge) goes to the nearer one; of equal
    distances the first pair. Returns the indices of the kept pairs, still in wall order.
    """
    if len(pi) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(pi, kind="stable")  # a point's pairs together, in wall order
    ps, ds = pi[order], dist[order]
    new = np.ones(len(ps), dtype=bool)
    new[1:] = ps[1:] != ps[:-1]
    group = np.cumsum(new) - 1
    best = np.minimum.reduceat(ds, np.flatnonzero(new))
    hit = np.flatnonzero(ds == best[group])
    first = np.ones(len(hit), dtype=bool)
    first[1:] = group[hit][1:] != group[hit][:-1]
    return np.sort(order[hit[first]])


def _in_blocks(fn: Any, n: int, block: int, threads: int) -> list[Any]:
    """``fn((start, stop))`` for blocks of ``block`` walls of ``n``, on ``threads`` threads,
    in block order (numpy releases the GIL; the same results for any thread count)."""
    bounds = [(i, min(i + block, n)) for i in range(0, n, block)]
    with ThreadPoolExecutor(max_workers=max(1, min(threads, len(bounds)))) as pool:
        return list(pool.map(fn, bounds))


def wall_reach(L: FloatArray, delta: float, plane_tol: float) -> FloatArray:
    """Radius about a wall's middle that holds every point :func:`wall_bands` can assign to it."""
    return np.asarray(np.hypot(0.5 * L, 1.5 * delta) + plane_tol, dtype=np.float64)


def wall_candidates(
    tree: Any,
    Va: FloatArray,
    Vb: FloatArray,
    *,
    delta: float,
    plane_tol: float,
    margin: float,
    block: int = 64,
    threads: int = THREADS,
) -> list[IntArray]:
    """Per wall, the points within :func:`wall_reach` + ``margin`` of its middle (sorted).

    They hold every point :func:`wall_bands` can assign to the wall as long as its
    end nodes move by at most ``margin / 2`` (the middle then moves, and the reach
    grows, by at most that): :func:`refine_heights` queries them once for all rounds.
    """
    L = np.linalg.norm(Vb - Va, axis=1)
    reach = wall_reach(L, delta, plane_tol) + margin
    mid = 0.5 * (Va + Vb)

    def query(span: tuple[int, int]) -> list[IntArray]:
        near = tree.query_ball_point(mid[span[0] : span[1]], reach[span[0] : span[1]])
        return [np.asarray(x, dtype=np.int64) for x in near]

    return [c for part in _in_blocks(query, len(L), block, threads) for c in part]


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
    block: int = 64,
    threads: int = THREADS,
    candidates: list[IntArray] | None = None,
) -> WallBands:
    """Assign scan points to the ruled walls ``(1 - s)(a + τ n_a) + s (b + τ n_b)`` (Def. 2.1).

    Parameters
    ----------
    Va, Vb, da, db : (m, 3) float64 end nodes and unit hinge directions of the walls.
    gap : points closer than this (mm) to either end's hinge are left out.
    plane_tol : points farther than this (mm) from the wall are left out.
    floor : lower bound of the noise estimate, mm.
    block : walls handled at once (bounds the memory: their candidate points).
    threads : blocks of walls handled at once (:data:`THREADS`).
    candidates : per wall, the indices of a superset of its points within
        :func:`wall_reach` of its middle (:func:`wall_candidates`, e.g. of the walls
        before their nodes moved, with a margin); queried from ``tree`` if None.
    """
    e = Vb - Va
    L = np.linalg.norm(e, axis=1)
    reach = wall_reach(L, delta, plane_tol)
    mid = 0.5 * (Va + Vb)
    # a cheap first test against each wall's middle plane (its ruling twists by at most
    # 1.5 delta |n_a - n_b| / 2 away from it), so that the exact wall coordinates are
    # computed only for the candidate pairs that can pass
    eh = e / L[:, None]
    nm = da + db
    plane_m = np.cross(eh, nm - np.einsum("ij,ij->i", nm, eh)[:, None] * eh)
    plane_m /= np.maximum(np.linalg.norm(plane_m, axis=1, keepdims=True), 1e-12)
    twist = np.linalg.norm(da - db, axis=1)
    slack_z = plane_tol + 1.5 * delta * (0.5 * twist + 0.05)
    lean = np.maximum(np.abs(np.einsum("ij,ij->i", da, eh)), np.abs(np.einsum("ij,ij->i", db, eh)))
    slack_s = (1.5 * delta * (lean + 0.05) + plane_tol) / L

    def walls(span: tuple[int, int]) -> tuple[NDArray[Any], ...]:
        """The points of walls ``span`` that pass, with their wall coordinates."""
        start, stop = span
        if candidates is None:
            near = tree.query_ball_point(mid[start:stop], reach[start:stop])
        else:
            near = candidates[start:stop]
        parts = []
        for w in range(start, stop):
            idx = np.asarray(near[w - start], dtype=np.int64)
            R = points[idx] - Va[w]
            g = gap / L[w]
            near_w = _near_wall(R, e[w], plane_m[w], slack_z[w], slack_s[w], g)
            idx, R = idx[near_w], R[near_w]
            s, tau, z, alpha, beta = _wall_coordinates(R, e[w], da[w], db[w])
            ok = (s >= g) & (s <= 1 - g) & (np.abs(z) <= plane_tol) & (np.abs(tau) <= 1.5 * delta)
            ei = np.full(int(ok.sum()), w, dtype=np.int64)
            parts.append((idx[ok], ei, s[ok], tau[ok], z[ok], alpha[ok], beta[ok]))
        if not parts:
            return tuple(np.zeros(0, dtype=t) for t in (np.int64, np.int64) + (np.float64,) * 5)
        return tuple(np.concatenate(c) for c in zip(*parts, strict=True))

    parts = _in_blocks(walls, len(e), block, threads)
    pi, ei, s, tau, z, alpha, beta = (np.concatenate(c) for c in zip(*parts, strict=True))
    idx = _nearest_wall(pi, np.abs(z))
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


def _newton_system(
    bands: WallBands,
    a: IntArray,
    b: IntArray,
    free: NDArray[np.bool_],
    d1: FloatArray,
    d2: FloatArray,
) -> tuple[FloatArray, Any]:
    """Gradient and (clipped, positive semi-definite) Hessian of the heights' NLL.

    ``d1, d2`` are the per-point first and second derivatives of the band NLL in
    the band coordinate; fixed nodes get a zero gradient and a unit pivot.
    """
    import scipy.sparse as sp

    n = len(free)
    m = len(a)
    ia, ib = a[bands.wall], b[bands.wall]
    fa, fb = free[a], free[b]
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
    return np.asarray(g, dtype=np.float64), H


def inverse_entries(
    H: Any, rows: IntArray, cols: IntArray, block: int = 512, dense: int = 2000
) -> FloatArray:
    """The entries ``(rows[k], cols[k])`` of ``H⁻¹`` for a sparse symmetric positive
    definite ``H`` (n, n).

    A dense inverse up to ``dense`` unknowns; above, one sparse LU factorisation and
    solves for blocks of unit vectors of the columns asked for (memory ``n * block``).
    """
    from scipy.sparse.linalg import splu

    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    n = H.shape[0]
    if n <= dense:
        # faster than SuperLU's many-right-hand-side solves at this size
        return np.asarray(np.linalg.inv(H.toarray())[rows, cols], dtype=np.float64)
    lu = splu(H.tocsc())
    out = np.empty(len(rows))
    need = np.unique(cols)
    for start in range(0, len(need), block):
        cs = need[start : start + block]
        rhs = np.zeros((n, len(cs)))
        rhs[cs, np.arange(len(cs))] = 1.0
        sol = lu.solve(rhs)
        k = np.flatnonzero(np.isin(cols, cs))
        out[k] = sol[rows[k], np.searchsorted(cs, cols[k])]
    return out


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
    variance: bool = True,
    threads: int = THREADS,
    pairs: IntArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Maximum-likelihood height changes of the ``free`` nodes from the wall bands.

    Newton's method with a backtracking line search on the sum over points of
    the negative log-likelihood of ``tau - alpha Δ_a - beta Δ_b`` under a band
    uniform on ``[-δ, δ]`` blurred by each point's noise, with ``eps`` uniform
    clutter (log-concave apart from the clutter, whose curvature is clipped).
    ``a, b`` (m,) are the end nodes of the walls; fixed nodes keep Δ = 0.

    Returns
    -------
    x : (n,) float64 Δ, mm.
    var : (n,) float64 each height's variance, mm²: the diagonal of the inverse
        Hessian (observed information) at the optimum (NaN for fixed nodes; all NaN
        without ``variance``).
    pair_cov : (p,) float64 the covariances of the heights of the node ``pairs``
        ((p, 2) int64), mm²: those entries of the inverse Hessian (the joint fit
        couples a wall's two ends; NaN where a node is fixed; empty without ``pairs``,
        NaN without ``variance``).
    """
    ia, ib = a[bands.wall], b[bands.wall]
    span = 3.0 * delta
    x = np.zeros(len(free))

    # the per-point terms in fixed blocks, in threads (numpy's ufuncs release the GIL);
    # the blocks do not depend on the thread count, so neither do the results
    blocks = [slice(i, i + _NLL_BLOCK) for i in range(0, len(bands.tau), _NLL_BLOCK)]
    pool = ThreadPoolExecutor(max_workers=max(1, min(threads, len(blocks))))

    def evaluate(xv: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        r = bands.tau - bands.alpha * xv[ia] - bands.beta * xv[ib]
        if len(blocks) <= 1:
            f, d1, d2 = _band_nll(r, delta, bands.sigma, eps, span)
            return float(f.sum()), d1, d2
        parts = list(pool.map(lambda b: _band_nll(r[b], delta, bands.sigma[b], eps, span), blocks))
        f, d1, d2 = (np.concatenate(c) for c in zip(*parts, strict=True))
        return float(f.sum()), d1, d2

    with pool:
        return _newton(evaluate, bands, a, b, free, x, iters, xtol, variance, pairs)


def _newton(
    evaluate: Any,
    bands: WallBands,
    a: IntArray,
    b: IntArray,
    free: NDArray[np.bool_],
    x: FloatArray,
    iters: int,
    xtol: float,
    variance: bool,
    pairs: IntArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Newton's method with backtracking on ``evaluate`` (see :func:`solve_heights`)."""
    from scipy.sparse.linalg import spsolve

    n = len(free)
    cur, d1, d2 = evaluate(x)
    for _ in range(iters):
        g, H = _newton_system(bands, a, b, free, d1, d2)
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
    pq = np.zeros((0, 2), dtype=np.int64) if pairs is None else np.asarray(pairs, np.int64)
    if not variance:
        return x, np.full(n, np.nan), np.full(len(pq), np.nan)
    _, H = _newton_system(bands, a, b, free, d1, d2)
    i = np.arange(n)
    both = free[pq[:, 0]] & free[pq[:, 1]]
    ent = inverse_entries(H, np.concatenate([i, pq[:, 0]]), np.concatenate([i, pq[:, 1]]))
    var = np.where(free, ent[:n], np.nan)
    return x, var, np.where(both, ent[n:], np.nan)


def _refined_walls(
    E: IntArray, free: NDArray[np.bool_], min_walls: int
) -> tuple[NDArray[np.bool_], IntArray]:
    """The nodes to refine and the walls that refine them: only walls between two of them.

    A wall from a refined node to a node kept at its local height would hold that
    height as exact: its error would move the refined node the other way, unseen by
    the joint fit's variance (plates hex10 seed 6: a kept node 0.0165 l high moved its
    refined neighbour 0.005 l down; that height was one of the local heights next to
    missing nodes that were 5-10 of their sigmas off until the walls towards missing
    nodes were aimed right, :func:`scans.nodes._far_ends`). So a node stays refined
    only while at least ``min_walls`` of its walls end at refined nodes (repeated
    until no node drops).
    """
    n = len(free)
    free = free.copy()
    while True:
        both = free[E[:, 0]] & free[E[:, 1]]
        short = free & (np.bincount(E[both].ravel(), minlength=n) < min_walls)
        if not short.any():
            return free, E[both]
        free &= ~short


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
    threads: int = THREADS,
    pairs: IntArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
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
    the others keep their heights. Only walls between two refined nodes enter the fit
    (a kept node's height error would pass to its refined neighbours,
    :func:`_refined_walls`).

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
    threads : threads of the point assignment and the likelihood (:data:`THREADS`; the
        result does not depend on it).

    Returns
    -------
    positions : (n, 3) float64 refined nodes (unchanged where not refined).
    dh : (n,) float64 height change along the hinge, mm (0 where not refined).
    var : (n,) float64 variance of each refined height, mm² (:func:`solve_heights`;
        NaN where not refined).
    pair_cov : (p,) float64 covariance of the heights of each of the node ``pairs``
        ((p, 2) int64), mm² (:func:`solve_heights`; NaN unless both are refined).
    """
    from scipy.spatial import cKDTree

    E = mesh.edges
    n = mesh.n_vertices
    use = found[E[:, 0]] & found[E[:, 1]]
    n_walls = np.bincount(E.ravel(), minlength=n)
    n_used = np.bincount(E[use].ravel(), minlength=n)
    free = found & (n_used >= n_walls - max_missing) & (n_used >= min_walls)
    free, Eu = _refined_walls(E, free, min_walls)
    out = np.asarray(positions, dtype=np.float64).copy()
    dh = np.zeros(n)
    var = np.full(n, np.nan)
    pq = np.zeros((0, 2), dtype=np.int64) if pairs is None else np.asarray(pairs, np.int64)
    pair_cov = np.full(len(pq), np.nan)
    if not free.any():
        return out, dh, var, pair_cov
    if tree is None:
        tree = cKDTree(points)
    a, b = Eu[:, 0], Eu[:, 1]
    tol = plane_tol * length
    # the walls' points are queried once, with a margin for the nodes' moves; again
    # only if a node moved farther than the margin allows
    margin = 0.02 * length
    cand: list[IntArray] | None = wall_candidates(
        tree, out[a], out[b], delta=delta, plane_tol=tol, margin=margin, threads=threads
    )
    moved = 0.0
    for r in range(rounds):
        if moved > 0.5 * margin:
            cand = None
        bands = wall_bands(
            points, tree, out[a], out[b], directions[a], directions[b],
            delta=delta, gap=r_in * length, plane_tol=tol, floor=1e-4 * length,
            threads=threads, candidates=cand,
        )  # fmt: skip
        last = r == rounds - 1
        x, var, pair_cov = solve_heights(
            bands, a, b, free, delta=delta, variance=last, threads=threads, pairs=pq
        )
        out[free] += x[free, None] * directions[free]
        dh += x
        moved = max(moved, float(np.max(np.abs(dh), initial=0.0)))
    return out, dh, var, pair_cov
