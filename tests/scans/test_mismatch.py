"""scans.mismatch: the two-way comparison of design and scan, at the simulator's true pose.

The scan points are put into the design frame by the simulator's own motion
(known truth), so these tests judge the comparison alone, not the registration.
The expected walls come from an independent construction: the edges of the
quad design whose midpoints are not edge midpoints of its brick wall.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import solver
from scans.mismatch import LIMIT, WARN, Mismatch, mismatch
from scans.model import grid_walls, strip_model
from scans.simulate import simulate


def _quad() -> solver.CMesh:
    return solver.demo_mesh(rows=12, cols=10)


def _in_design_frame(sim, keep=None) -> np.ndarray:
    """The simulated scan in mm, carried back into the design frame by the true motion."""
    P = sim.points
    if keep is not None:
        P = P[keep]
    T = np.linalg.inv(sim.transform)
    return np.asarray(P @ T[:3, :3].T + T[:3, 3])


def _compare(scanned: solver.CMesh, design: solver.CMesh, *, seed: int, **kw) -> Mismatch:
    sim = simulate(scanned, seed=seed, points=kw.pop("points", 50_000), outliers=0.0, **kw)
    model = strip_model(design)
    D, _, _ = grid_walls(design, model.length / 25, delta=model.delta, normals=model.normals)
    return mismatch(model, _in_design_frame(sim), tau=0.05 * model.length, design_points=D)


def _midpoints(m: solver.CMesh) -> np.ndarray:
    return np.asarray(m.vertices[m.edges].mean(axis=1))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_scan_of_the_design_is_not_flagged(seed):
    mm = _compare(_quad(), _quad(), seed=seed)
    assert mm.design_unsupported <= WARN[0] and mm.scan_off_design <= WARN[1]
    assert not mm.mismatched


def test_a_hex_scan_of_its_own_design_is_not_flagged():
    q = _quad()
    h = solver.brickwall(q)
    mm = _compare(h, h, seed=3, edge_std=0.035, sphericity_std=0.005)
    assert not mm.warned, mm.message()


def test_a_brick_wall_scan_against_its_quad_design_is_flagged_on_the_missing_walls():
    q = _quad()
    h = solver.brickwall(q)
    mm = _compare(h, q, seed=4, edge_std=0.0, sphericity_std=0.0)
    assert mm.mismatched and mm.design_unsupported > LIMIT[0]
    # independent truth: quad walls whose midpoints are not brick-wall wall midpoints
    d, _ = cKDTree(_midpoints(h)).query(_midpoints(q))
    absent = set(np.flatnonzero(d > 1e-6).tolist())
    found = set(mm.walls_unsupported.tolist())
    assert found <= absent  # every wall reported missing is missing
    interior = [e for e in absent if (q.edge_faces[e] >= 0).all()]
    assert len(found & set(interior)) >= 0.9 * len(interior)


def test_a_quad_scan_against_its_brick_wall_design_is_flagged_off_design():
    q = _quad()
    mm = _compare(q, solver.brickwall(q), seed=5)
    assert mm.mismatched and mm.scan_off_design > LIMIT[1]
    assert mm.design_unsupported <= WARN[0]  # every hex wall is in the quad scan


def test_a_larger_scan_sharing_a_patch_with_the_design_is_flagged():
    """A 12 x 12 model scanned, a 14 x 10 design that shares its central 12 x 10 patch."""
    mm = _compare(solver.demo_mesh(rows=12, cols=12), solver.demo_mesh(rows=14, cols=10), seed=6)
    assert mm.mismatched and mm.scan_off_design > LIMIT[1]
    # the design's rows beyond the scan are outside the scanned region: not counted
    assert mm.design_unsupported <= WARN[0]


def test_holes_and_partial_scans_do_not_count_as_missing_walls():
    q = _quad()
    model = strip_model(q)
    D, _, _ = grid_walls(q, model.length / 25, delta=model.delta, normals=model.normals)
    # large holes (radius 1.5 l): whole regions unseen
    sim = simulate(q, seed=7, points=50_000, outliers=0.0, holes=4, hole_radius=1.5)
    mm = mismatch(model, _in_design_frame(sim), tau=0.05 * model.length, design_points=D)
    assert not mm.warned, mm.message()
    assert mm.walls_covered < len(q.edges)  # the holes' walls are outside the scanned region
    # half of the model scanned
    sim = simulate(q, seed=8, points=50_000, outliers=0.0, holes=0)
    P = _in_design_frame(sim)
    half = P[:, 0] < np.median(P[:, 0])
    mm = mismatch(model, P[half], tau=0.05 * model.length, design_points=D)
    assert not mm.warned, mm.message()
    assert mm.walls_covered < 0.7 * len(q.edges)


def test_the_report_dict_holds_the_contract_keys():
    mm = _compare(_quad(), _quad(), seed=9)
    d = mm.to_dict()
    assert {"design_unsupported", "scan_off_design", "warn", "limit"} <= set(d)
    assert d["warn"] == list(WARN) and d["limit"] == list(LIMIT)
    assert all(w < lim for w, lim in zip(WARN, LIMIT, strict=True))


def test_clutter_off_the_walls_is_not_another_design():
    """30 % clutter (2/3 uniform in the padded box, 1/3 in blobs of other objects) lies
    off the design but on no surface: it does not count (a correct scan stays unflagged),
    while the same number of raw off-design points would be far above the limit."""
    from scans.mismatch import OFF_DISTANCE

    q = _quad()
    model = strip_model(q)
    D, _, _ = grid_walls(q, model.length / 25, delta=model.delta, normals=model.normals)
    P = _in_design_frame(simulate(q, seed=11, points=35_000, outliers=0.0))
    rng = np.random.default_rng(11)
    lo, hi = P.min(axis=0), P.max(axis=0)
    pad = 0.15 * (hi - lo)
    uniform = rng.uniform(lo - pad, hi + pad, size=(10_000, 3))
    centres = rng.uniform(lo - pad, hi + pad, size=(5, 3))
    blobs = centres[:, None, :] + rng.normal(scale=0.3 * model.length, size=(5, 1000, 3))
    Q = np.concatenate([P, uniform, blobs.reshape(-1, 3)])
    raw = cKDTree(D).query(Q, distance_upper_bound=OFF_DISTANCE * model.length)[0]
    assert np.mean(~np.isfinite(raw)) > 2 * LIMIT[1]  # the old count flagged it
    mm = mismatch(model, Q, tau=0.05 * model.length, design_points=D)
    assert not mm.mismatched and mm.scan_off_design <= WARN[1], mm.message()
