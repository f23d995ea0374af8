"""Node uncertainty and noise-corrected statistics of a measured model (§6.2).

The node fits (:mod:`scans.nodes`, :mod:`scans.heights`) give every found node a
3 x 3 covariance of its position, propagated from the residuals of the wall
fits that determine it. This module

* splits a covariance into standard deviations along the walls, across them and
  along the hinge (:func:`node_sigmas`) and derives the confidence from it
  (:func:`confidence`);
* propagates the node covariances to each edge length (:func:`edge_noise_variance`)
  and to each star's sphericity, linearised (:func:`star_noise_variance`);
* corrects a spread for that measurement noise, with a bootstrap interval over
  nodes (:func:`corrected_std`, :func:`noise_corrected`).

The correction is the method of moments: a measured value is the true one plus
an independent error of variance ``v_i``, so the expected sample variance is
``s_true² + mean(v_i)`` and ``sqrt(max(0, s_raw² - mean(v_i)))`` estimates
``s_true`` (unbiased for the variance before the clipping at 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.geometry import sphericity

from .errors import ScanError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Default threshold on a node's largest standard deviation, relative to l: the issue's
#: own criterion (flag the nodes that can be off by more than 0.01 l). Good scans give
#: found nodes 0.001-0.002 l (noise 0.0025 l, about 200 points per wall), partly
#: visible ones up to 0.006 l; their noise is what the corrected statistics subtract.
#: 0.003 l was tried first: small and sparse scans lost a large share of their stars
#: (an 8 x 7 K-net at 25 000 points: 22 -> 10 stars, sphericity -35 %; a 60 000-sample
#: STL of the demo model kept no interior vertex).
MAX_SIGMA_REL = 0.01

#: Bootstrap replicates of :func:`noise_corrected`.
BOOTSTRAP = 1000


def node_sigmas(cov: FloatArray, directions: FloatArray) -> FloatArray:
    """Standard deviations of each node along the walls, across them, along the hinge.

    Parameters
    ----------
    cov : (n, 3, 3) float64 node covariances, mm² (NaN rows for missing nodes).
    directions : (n, 3) float64 unit hinge directions.

    Returns
    -------
    (n, 3) float64 ``sigma_along, sigma_across, sigma_hinge``, mm: the larger and the
    smaller principal standard deviation in the plane across the hinge (where
    walls cross at a small angle the larger one lies along them, near their
    bisector), and the standard deviation along the hinge. NaN where missing.
    """
    n = len(cov)
    out = np.full((n, 3), np.nan)
    ok = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(directions).all(axis=1)
    if not ok.any():
        return out
    C = cov[ok]
    d = directions[ok]
    out[ok, 2] = np.sqrt(np.maximum(np.einsum("ki,kij,kj->k", d, C, d), 0.0))
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    lam = np.linalg.eigvalsh(P @ C @ P)  # ascending; the smallest is ~0 (along d)
    out[ok, 0] = np.sqrt(np.maximum(lam[:, 2], 0.0))
    out[ok, 1] = np.sqrt(np.maximum(lam[:, 1], 0.0))
    return out


def max_sigma(cov: FloatArray) -> FloatArray:
    """(n,) float64 the largest principal standard deviation of each covariance, mm."""
    out = np.full(len(cov), np.nan)
    ok = np.isfinite(cov).all(axis=(1, 2))
    if ok.any():
        out[ok] = np.sqrt(np.maximum(np.linalg.eigvalsh(cov[ok])[:, 2], 0.0))
    return out


def confidence(
    sigma: FloatArray, length: float, max_sigma_rel: float = MAX_SIGMA_REL
) -> FloatArray:
    """Confidence in [0, 1] from a node's largest standard deviation ``sigma`` (mm).

    ``1 / (1 + (sigma / (max_sigma_rel * l))²)``: 1 for an exact node, 0.5 at the
    threshold (nodes below are ``uncertain``), monotone in sigma / l; 0 for NaN.
    """
    s = np.asarray(sigma, dtype=np.float64) / (max_sigma_rel * length)
    return np.where(np.isfinite(s), 1.0 / (1.0 + s**2), 0.0)


def _pair_cov(hcov: Any, a: IntArray, b: IntArray) -> FloatArray:
    """Entries ``hcov[a, b]`` of a sparse height covariance (0 where absent)."""
    return np.asarray(hcov[a, b], dtype=np.float64).ravel()


def edge_noise_variance(
    positions: FloatArray,
    cov: FloatArray,
    E: IntArray,
    dirs: FloatArray | None = None,
    hcov: Any = None,
) -> FloatArray:
    """(m,) float64 variance of each edge length from its end nodes' covariances, mm².

    ``eᵀ (C_v + C_w) e`` with e the unit edge direction (the length changes by the
    end displacements projected on e); with the heights' covariances ``hcov`` (sparse
    (n, n), along the hinge directions ``dirs``: the joint height fit couples a wall's
    two ends) minus ``2 c_vw (e·d_v)(e·d_w)``.
    """
    e = positions[E[:, 1]] - positions[E[:, 0]]
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    Cs = cov[E[:, 0]] + cov[E[:, 1]]
    var = np.einsum("ki,kij,kj->k", e, Cs, e)
    if hcov is not None and dirs is not None:
        ev = np.einsum("ki,ki->k", e, dirs[E[:, 0]])
        ew = np.einsum("ki,ki->k", e, dirs[E[:, 1]])
        var = var - 2.0 * _pair_cov(hcov, E[:, 0], E[:, 1]) * ev * ew
    return np.asarray(var, dtype=np.float64)


def star_noise_variance(
    positions: FloatArray,
    cov: FloatArray,
    stars: IntArray,
    verts: IntArray,
    orient: FloatArray,
    *,
    step: float = 1e-4,
    dirs: FloatArray | None = None,
    hcov: Any = None,
) -> FloatArray:
    """(k,) float64 variance of the star diameters of ``verts``, mm² (``sphericity``).

    Linearised: ``Σ_p g_pᵀ C_p g_p`` over the star's nodes p (the centre and its
    neighbours), ``g_p`` the gradient of the diameter by p's position, from central
    differences of ``step`` times the star's size; with the heights' covariances
    ``hcov`` (sparse (n, n), along the hinge directions ``dirs``) plus
    ``Σ_{p≠q} (g_p·d_p)(g_q·d_q) c_pq`` (the joint height fit correlates the nodes).
    Each star gets its own copy of its nodes, so all stars are differentiated
    at once (``2 * 3 * (valence + 1)`` evaluations).
    """
    nb = stars[verts]  # (k, s), -1 padded
    k, s = nb.shape
    members = np.concatenate([verts[:, None], nb], axis=1)  # (k, s + 1)
    valid = members >= 0
    idx = np.maximum(members, 0)
    X = positions[idx]  # (k, s + 1, 3) the star copies
    C = np.where(valid[:, :, None, None], cov[idx], 0.0)
    local = np.where(valid, np.arange(s + 1)[None, :] + (s + 1) * np.arange(k)[:, None], -1)
    lstar = np.full(((s + 1) * k, s), -1, dtype=np.int64)
    lstar[(s + 1) * np.arange(k)] = local[:, 1:]
    centres = (s + 1) * np.arange(k)
    size = np.nanmax(np.linalg.norm(X - X[:, :1], axis=2), axis=1)
    h = step * np.maximum(size, 1e-12)
    var = np.zeros(k)
    Gd = np.zeros((k, s + 1))  # the gradients along each node's hinge
    for p in range(s + 1):
        for c in range(3):
            grads = np.zeros(k)
            for sign in (1.0, -1.0):
                Y = X.copy()
                Y[:, p, c] += sign * h
                diam, _ = sphericity(Y.reshape(-1, 3), lstar, centres, orient=orient)
                grads += sign * diam
            g_pc = grads / (2 * h)
            if c == 0:
                G = np.zeros((k, 3))
            G[:, c] = g_pc
        var += np.where(valid[:, p], np.einsum("ki,kij,kj->k", G, C[:, p], G), 0.0)
        if dirs is not None:
            Gd[:, p] = np.where(valid[:, p], np.einsum("ki,ki->k", G, dirs[idx[:, p]]), 0.0)
    if hcov is not None and dirs is not None:
        for p in range(s + 1):
            for q in range(p + 1, s + 1):
                both = valid[:, p] & valid[:, q]
                cpq = np.where(both, _pair_cov(hcov, idx[:, p], idx[:, q]), 0.0)
                var += 2.0 * Gd[:, p] * Gd[:, q] * cpq
    return var


@dataclass(frozen=True)
class CorrectedStd:
    """A spread corrected for measurement noise (:func:`noise_corrected`), all relative to l.

    Attributes
    ----------
    std_rel : the noise-corrected estimate ``sqrt(max(0, raw² - noise²))``.
    std_rel_raw : the raw std of the measured values.
    noise_rel : the propagated measurement noise, ``sqrt(mean(v_i))``.
    std_rel_ci95 : (lo, hi) bootstrap 95 % percentile interval of ``std_rel`` over nodes.
    """

    std_rel: float
    std_rel_raw: float
    noise_rel: float
    std_rel_ci95: tuple[float, float]

    def to_dict(self) -> dict[str, float | list[float]]:
        """The report keys ``std_rel``, ``std_rel_raw``, ``std_rel_ci95``, ``noise_rel``."""
        return {
            "std_rel": self.std_rel,
            "std_rel_raw": self.std_rel_raw,
            "std_rel_ci95": list(self.std_rel_ci95),
            "noise_rel": self.noise_rel,
        }


def corrected_std(
    values: FloatArray, noise_var: FloatArray, weights: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Raw std, noise std and corrected std of ``values`` (per row of ``weights``).

    Parameters
    ----------
    values : (m,) float64 measured values.
    noise_var : (m,) float64 each value's measurement-noise variance.
    weights : (B, m) float64 non-negative weights (bootstrap replicates); None: one
        row of ones.

    Returns
    -------
    raw, noise, corrected : (B,) float64 ``sqrt(s²)``, ``sqrt(mean v)`` and
    ``sqrt(max(0, s² - mean v))``, with the weighted mean and (population)
    variance of ``fabkit check``.
    """
    W = np.ones((1, len(values))) if weights is None else np.asarray(weights, dtype=np.float64)
    tot = W.sum(axis=1)
    tot = np.where(tot > 0, tot, np.nan)
    mean = (W @ values) / tot
    var = (W @ values**2) / tot - mean**2
    var = np.maximum(var, 0.0)
    nv = (W @ noise_var) / tot
    return np.sqrt(var), np.sqrt(nv), np.sqrt(np.maximum(var - nv, 0.0))


def noise_corrected(
    values: FloatArray,
    noise_var: FloatArray,
    groups: IntArray,
    n_nodes: int,
    scale: float,
    *,
    seed: int = 0,
    replicates: int = BOOTSTRAP,
) -> CorrectedStd:
    """The noise-corrected std of per-edge or per-star ``values`` and its bootstrap interval.

    Parameters
    ----------
    values : (m,) float64 measured values (edge lengths, star diameters), mm.
    noise_var : (m,) float64 their propagated measurement-noise variances, mm².
    groups : (m, j) int64 the nodes each value depends on (an edge's two ends, a
        star's centre): the bootstrap resamples nodes, and a value is weighted by
        the sum of its nodes' multiplicities (a node drawn twice counts twice).
    n_nodes : number of nodes the groups index.
    scale : everything is divided by this (the mean edge length l).
    seed : seeds the bootstrap (deterministic for a seed).
    """
    raw, noise, corr = corrected_std(values, noise_var)
    if len(values) < 2:
        c = float(corr[0]) / scale
        return CorrectedStd(c, float(raw[0]) / scale, float(noise[0]) / scale, (c, c))
    rng = np.random.default_rng(seed)
    nodes = np.unique(groups)
    B = replicates
    counts = np.zeros((B, n_nodes))
    draws = rng.integers(0, len(nodes), size=(B, len(nodes)))
    rows = np.repeat(np.arange(B), len(nodes))
    np.add.at(counts, (rows, nodes[draws.ravel()]), 1.0)
    W = counts[:, groups].sum(axis=2)
    _, _, boot = corrected_std(values, noise_var, W)
    lo, hi = np.nanquantile(boot, [0.025, 0.975])
    return CorrectedStd(
        float(corr[0]) / scale,
        float(raw[0]) / scale,
        float(noise[0]) / scale,
        (float(lo) / scale, float(hi) / scale),
    )


def is_uncertain(sigma: FloatArray, length: float, max_sigma_rel: float) -> NDArray[np.bool_]:
    """(n,) bool nodes whose largest standard deviation exceeds ``max_sigma_rel * l``."""
    s = np.asarray(sigma, dtype=np.float64)
    return np.asarray(np.isfinite(s) & (s > max_sigma_rel * length), dtype=bool)


def check_max_sigma(max_sigma_rel: float) -> None:
    """ScanError unless ``max_sigma_rel`` is a positive number."""
    if not (isinstance(max_sigma_rel, (int, float)) and math.isfinite(max_sigma_rel)):
        raise ScanError(f"`max_sigma_rel` must be a positive number, got {max_sigma_rel!r}")
    if max_sigma_rel <= 0:
        raise ScanError(f"`max_sigma_rel` must be a positive number, got {max_sigma_rel!r}")


def check_thickness(thickness: float) -> None:
    """ScanError unless ``thickness`` (mm) is a non-negative number."""
    ok = isinstance(thickness, (int, float)) and math.isfinite(thickness) and thickness >= 0
    if not ok:
        raise ScanError(f"`thickness` must be a non-negative number of mm, got {thickness!r}")
