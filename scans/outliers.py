"""Outlier removal adapted to the scan's density, before the global registration.

Clutter in a scan (points in the air, on the table, on other objects) is spread
in 3D, while the model's points lie on 2D walls. :func:`density_filter` measures
the scan's own point spacing (the median distance to the k-th neighbour on a
random subset), puts the points into voxels of size ``h`` such that a disc of
radius ``h`` on a wall holds about :data:`DISC_POINTS` points, and keeps the
points whose 3 x 3 x 3 voxel block holds at least :data:`KEEP_FRACTION` of the
median block count (the walls are the majority of the points as long as the
clutter is below one half). A block of side 3h contains the disc of radius h
around any of its centre voxel's points, so a wall point is never judged on a
clipped corner of a voxel; clutter within about 2h of a wall is kept (it is
near the model, the robust ICP handles it).

The work is a sort of the voxel keys and 27 binary searches: about linear in
the number of points, unlike a k-nearest-neighbour statistic of every point
(Open3D's statistical removal took longer than the whole registration on 2.6
million points with 30 % clutter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Neighbour rank of the spacing estimate.
SPACING_RANK = 8
#: Points on the subset the spacing is estimated from.
SPACING_SAMPLE = 20_000
#: Wall points expected in a disc of radius h (sets the voxel size h).
DISC_POINTS = 30.0
#: A point is kept when its voxel block holds at least this fraction of the median count.
KEEP_FRACTION = 0.1
#: ... and at least this many points.
MIN_BLOCK = 8


@dataclass(frozen=True)
class DensityFilter:
    """The result of :func:`density_filter`.

    Attributes
    ----------
    kept : (j,) int64 indices of the kept points, increasing.
    voxel : the voxel size h, in the points' units.
    spacing : median distance to the :data:`SPACING_RANK`-th neighbour in the full cloud
        (estimated), in the points' units.
    threshold : the smallest block count kept.
    """

    kept: IntArray
    voxel: float
    spacing: float
    threshold: int

    def to_dict(self) -> dict[str, float | int | str]:
        return {
            "method": "voxel block density",
            "voxel": self.voxel,
            "spacing": self.spacing,
            "threshold": self.threshold,
        }


def _spacing(P: FloatArray, rng: np.random.Generator) -> float:
    """The median k-th neighbour distance of the full cloud, estimated on a subset.

    On a subset of fraction f of a surface cloud, distances are 1/sqrt(f) times
    those of the full cloud (2D density); the walls are the majority of the points.
    """
    from scipy.spatial import cKDTree

    n = len(P)
    m = min(n, 10 * SPACING_SAMPLE)
    S = P if m == n else P[rng.choice(n, m, replace=False)]
    Q = S[:SPACING_SAMPLE]
    k = min(SPACING_RANK, m - 1)
    d, _ = cKDTree(S).query(Q, k=k + 1)
    return float(np.median(d[:, k]) * np.sqrt(m / n))


def _block_counts(P: FloatArray, h: float) -> IntArray:
    """Points in the 3 x 3 x 3 block of voxels (size ``h``) around each point's voxel."""
    ijk = np.floor((P - P.min(axis=0)) / h).astype(np.int64) + 1
    dims = ijk.max(axis=0) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    block = np.zeros(len(uk), dtype=np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                q = uk + (dx * dims[1] + dy) * dims[2] + dz
                j = np.minimum(np.searchsorted(uk, q), len(uk) - 1)
                block += np.where(uk[j] == q, cnt[j], 0)
    return block[inv.reshape(-1)]


def density_filter(P: FloatArray, *, seed: int = 0) -> DensityFilter:
    """The points of ``P`` that lie in regions as dense as the scan's walls.

    Parameters
    ----------
    P : (n, 3) float64 the scan, any unit (the sizes are relative to its spacing).
    seed : seeds the subset the spacing is estimated on.

    Returns
    -------
    DensityFilter : the kept indices and the sizes used.
    """
    n = len(P)
    if n <= MIN_BLOCK:
        return DensityFilter(np.arange(n, dtype=np.int64), 0.0, 0.0, 0)
    rng = np.random.default_rng([seed, 31])
    spacing = _spacing(P, rng)
    if not spacing > 0:  # coincident points: nothing to judge by
        return DensityFilter(np.arange(n, dtype=np.int64), 0.0, spacing, 0)
    # k points in a disc of radius `spacing`: DISC_POINTS in a disc of radius h
    h = spacing * float(np.sqrt(DISC_POINTS / SPACING_RANK))
    block = _block_counts(P, h)
    thr = max(MIN_BLOCK, int(KEEP_FRACTION * np.median(block)))
    kept = np.flatnonzero(block >= thr).astype(np.int64)
    return DensityFilter(kept, h, spacing, thr)
