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
from scans.mismatch import LIMIT, WARN, Mismatch, middle_samples, mismatch, neighbour_support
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


# ---------------------------------------------------------------- clearance and blind walls
def _rhombi(n: int, angle_deg: float, length: float = 20.0) -> solver.CMesh:
    """A flat grid of rhombi with side ``length`` and angle ``angle_deg``, hinges vertical:
    every wall is a vertical plane strip, a closed form for the clearance."""
    a = np.radians(angle_deg)
    u = np.array([length, 0.0, 0.0])
    v = np.array([length * np.cos(a), length * np.sin(a), 0.0])
    V = np.array([i * u + j * v for j in range(n + 1) for i in range(n + 1)])
    k = n + 1
    F = np.array(
        [[j * k + i, j * k + i + 1, (j + 1) * k + i + 1, (j + 1) * k + i] for j in range(n)
         for i in range(n)]
    )  # fmt: skip
    return solver.CMesh(V, F, np.tile([0.0, 0.0, 1.0], (len(V), 1)))


@pytest.mark.parametrize("angle", [60.0, 20.0, 10.0])
def test_the_clearance_of_a_wall_is_its_distance_to_the_walls_crossing_it(angle):
    """On rhombi of angle a, the middle of a wall at s lies min(s, 1 - s) l sin(a) from the
    wall crossing it at the nearer node (the opposite wall is l sin(a) away)."""
    from scans.mismatch import ACROSS, CLEARANCE_SHARE, MIDDLE_S, SUPPORT_MAX, clearance

    m = _rhombi(6, angle)
    model = strip_model(m)
    M, edge = middle_samples(model)
    c = clearance(model, M, edge)
    s = np.tile(np.repeat(np.asarray(MIDDLE_S), ACROSS), len(m.edges))
    want = np.minimum(s, 1 - s) * model.length * np.sin(np.radians(angle))
    reach = SUPPORT_MAX * model.length / CLEARANCE_SHARE
    inner = (m.edge_faces >= 0).all(axis=1)[edge]
    near = inner & (want < 0.95 * reach)
    assert near.any()
    assert np.allclose(c[near], want[near], atol=0.01 * model.length)
    assert np.all(~np.isfinite(c[inner & (want > 1.05 * reach)]))


def _scan_of_walls(m: solver.CMesh, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free points on the walls ``keep`` of ``m`` only (a scan of a design with the
    other walls absent), about l/40 apart, and the design's walls every l/25."""
    model = strip_model(m)
    P, _, e = grid_walls(m, model.length / 40, delta=model.delta, normals=model.normals)
    D, _, _ = grid_walls(m, model.length / 25, delta=model.delta, normals=model.normals)
    return np.asarray(P[keep[e]]), D


@pytest.mark.parametrize("angle", [60.0, 10.0])
def test_missing_walls_are_found_where_the_test_can_see_and_unjudged_where_it_is_blind(angle):
    """Interior walls of one family removed (every third) from the scan. At 60 deg
    they are exactly the unsupported walls; at 10 deg their middles lie within half the
    scan's radius of the crossing walls, whose points would support them present or not:
    every wall is left out as unjudged instead of being called present."""
    m = _rhombi(8, angle)
    model = strip_model(m)
    E = m.edges
    d = m.vertices[E[:, 1]] - m.vertices[E[:, 0]]
    family = np.abs(d[:, 1]) > 1e-9  # the slanted family
    inner = (m.edge_faces >= 0).all(axis=1)
    removed = np.flatnonzero(family & inner)[::3]
    keep = np.ones(len(E), dtype=bool)
    keep[removed] = False
    P, D = _scan_of_walls(m, keep)
    mm = mismatch(model, P, tau=0.05 * model.length, design_points=D)
    assert mm.scan_off_design == 0.0
    if angle == 60.0:
        assert mm.walls_unjudged == 0
        assert set(mm.walls_unsupported.tolist()) == set(removed.tolist())
        assert mm.mismatched
    else:
        assert mm.walls_covered == 0 and mm.walls_unjudged == len(E)
        assert len(mm.walls_unsupported) == 0 and not mm.mismatched
        assert mm.to_dict()["walls_unjudged"] == len(E)


def _plates_hex() -> solver.CMesh:
    q = solver.demo_mesh()
    return solver.brickwall(q.with_vertices(q.vertices * 0.7))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_plates_hex_built_off_its_design_is_not_flagged(seed):
    """The plates simulator's hex (edge std 0.035 l, thin bent plates, six viewpoints,
    10 % cut away), at the true pose: its walls' middles lie up to about 0.1 l off the
    design, beyond the scan's own radius 0.05 l, where 8-11 % of the walls read
    unsupported (seed 0 above the limit); with each wall's radius grown to half its
    clearance they are supported, and the check stays within its warning level."""
    from scans.simulate_plates import simulate_plates

    h = _plates_hex()
    p = simulate_plates(h, seed=seed, points=60_000, outliers=0.0, edge_std=0.035,
                        sphericity_std=0.005, cut=0.1, motion=False)  # fmt: skip
    model = strip_model(h)
    T = np.linalg.inv(p.truth.transform)
    P = p.points @ T[:3, :3].T + T[:3, 3]
    D, _, _ = grid_walls(h, model.length / 25, delta=model.delta, normals=model.normals)
    mm = mismatch(model, P, tau=0.05 * model.length, design_points=D)
    assert not mm.warned, mm.message()
    assert mm.support_radius_max == pytest.approx(0.15 * model.length)
    # the scan's own radius alone (the rule before): many walls read unsupported
    M, edge = middle_samples(model)
    d, _ = cKDTree(P).query(M, distance_upper_bound=mm.support_radius)
    hit = np.bincount(edge, weights=np.isfinite(d)) >= 0.5 * np.bincount(edge)
    assert np.mean(~hit[hit | (neighbour_support(model, hit) >= 0.75)]) > WARN[0]


def test_a_plates_brick_wall_scan_against_its_quad_design_is_still_flagged():
    from scans.simulate_plates import mismatch_cases, simulate_plates

    built, design = mismatch_cases()["hex_vs_quad"]
    p = simulate_plates(built, seed=2, points=60_000, outliers=0.0, cut=0.1, motion=False)
    model = strip_model(design)
    T = np.linalg.inv(p.truth.transform)
    mm = mismatch(model, p.points @ T[:3, :3].T + T[:3, 3], tau=0.05 * model.length)
    assert mm.mismatched and mm.design_unsupported > 2 * LIMIT[0], mm.message()
    assert mm.walls_unjudged == 0
