"""The pieces that make registration fast (issue #17 item 6): brute-force feature matching,
point-to-plane ICP on k-d trees built once, bounded subsets, and reproducibility.

Known truth: exact nearest neighbours from a k-d tree; a rigid motion applied to points
on exact planes (a box), which ICP must undo; the simulator's own motion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import scans.register as register_mod
import solver
from scans import stages
from scans.register import _feature_matches, _icp, _rigid_step, _Target, rotation_angle_deg
from scans.simulate import simulate


def _mutual_pairs(Fs: np.ndarray, Ft: np.ndarray) -> np.ndarray:
    """Mutual nearest neighbours by exact k-d tree queries (float64)."""
    _, to_t = cKDTree(Ft).query(Fs)
    _, to_s = cKDTree(Fs).query(Ft)
    src = np.flatnonzero(to_s[to_t] == np.arange(len(Fs)))
    return np.column_stack([src, to_t[src]])


def test_feature_matches_are_the_mutual_nearest_neighbours():
    rng = np.random.default_rng(0)
    # FPFH-like: 33 bins, three sub-histograms each summing to 100
    Ft = rng.dirichlet(np.ones(11), size=(900, 3)).reshape(900, 33) * 100
    Fs = Ft[rng.choice(900, 400, replace=False)] + rng.normal(0, 12.0, (400, 33))
    got = _feature_matches(Fs, Ft)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, _mutual_pairs(Fs, Ft))
    assert 50 < len(got) < 400  # a real filter: some but not all pairs are mutual
    everything = _feature_matches(Fs, Ft, mutual=False)
    np.testing.assert_array_equal(everything[:, 0], np.arange(400))
    np.testing.assert_array_equal(everything[:, 1], cKDTree(Ft).query(Fs)[1])


def test_feature_matches_fall_back_to_all_pairs_when_few_are_mutual():
    """Open3D's rule: fewer than 9 mutual pairs, RANSAC gets every source's nearest."""
    Ft = np.zeros((5, 33))
    Ft[:, 0] = np.arange(5)
    Fs = np.zeros((20, 33))
    Fs[:, 0] = np.linspace(0, 4, 20)  # at most 5 mutual pairs
    got = _feature_matches(Fs, Ft)
    assert len(got) == 20
    np.testing.assert_array_equal(got[:, 1], np.rint(np.linspace(0, 4, 20)).astype(int))


def _box(n: int, rng: np.random.Generator, *, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on the faces of the box [0, 100] x [0, 60] x [0, 30] (mm), at least ``margin``
    from its edges, and the faces' exact normals."""
    size = np.array([100.0, 60.0, 30.0])
    P, N = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            Q = margin + rng.random((n, 3)) * (size - 2 * margin)
            Q[:, axis] = side * size[axis]
            nrm = np.zeros((n, 3))
            nrm[:, axis] = 1.0 if side else -1.0
            P.append(Q)
            N.append(nrm)
    return np.concatenate(P), np.concatenate(N)


def _motion(angle_deg: float, axis: np.ndarray, shift: np.ndarray) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    x = np.concatenate([math.radians(angle_deg) * a, shift])
    return _rigid_step(x, np.array([50.0, 30.0, 15.0]))


def test_icp_undoes_a_known_motion_on_exact_planes():
    """On exact planes every residual vanishes at the true pose: ICP must find it to
    rounding, far below its stopping step (0.01 of the Tukey width, 0.0033 mm here)."""
    rng = np.random.default_rng(1)
    D, Dn = _box(40_000, rng, margin=0.0)  # the target: dense samples, exact normals
    S, _ = _box(3_000, rng, margin=2.0)  # the scan: other points, away from the box's edges
    M = _motion(3.0, np.array([1.0, 2.0, 0.5]), np.array([1.5, -1.0, 0.8]))
    scan = S @ M[:3, :3].T + M[:3, 3]
    T = _icp(scan, _Target.of(D, Dn), np.eye(4), [6.0, 2.0, 1.0], 0.1, 50)
    E = T @ M  # identity when T undoes M
    assert rotation_angle_deg(E[:3, :3]) < 1e-6
    moved = np.linalg.norm(S @ E[:3, :3].T + E[:3, 3] - S, axis=1)
    assert moved.max() < 1e-9  # mm, on a 100 mm box moved by 3 degrees and 2 mm


def test_icp_on_one_plane_leaves_the_free_directions_alone():
    """On a flat sheet two translations and the turn about the normal are free: the step
    is the least-squares one (no move along them, no NaN), and the height is fixed."""
    rng = np.random.default_rng(2)
    D = np.column_stack([rng.random((20_000, 2)) * 100, np.zeros(20_000)])
    Dn = np.tile([0.0, 0.0, 1.0], (20_000, 1))
    S = np.column_stack([10 + rng.random((2_000, 2)) * 80, np.full(2_000, 0.4)])
    T0 = np.eye(4)
    T0[:2, 3] = [3.0, -2.0]  # an in-plane offset ICP cannot see
    T = _icp(S, _Target.of(D, Dn), T0, [2.0, 1.0], 0.2, 30)
    assert np.isfinite(T).all()
    np.testing.assert_allclose(T[:2, 3], T0[:2, 3], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)
    assert T[2, 3] == pytest.approx(-0.4, abs=1e-9)


def _pose_error(reg, sim) -> float:
    M = reg.transform @ sim.transform
    V = sim.as_built.vertices
    return float(np.linalg.norm(V @ M[:3, :3].T + M[:3, 3] - V, axis=1).mean())


def test_registration_with_small_subsets_is_right_and_reproducible(monkeypatch):
    """The bounded subsets (which only large scans reach with the defaults) forced small on
    a cluttered 12 x 10 scan: the pose is still right, and the same seed gives the same
    bytes."""
    for name, value in (("RANSAC_POINTS", 800), ("LOCAL_POINTS", 600), ("QUICK_POINTS", 200),
                        ("MEDIUM_POINTS", 3_000), ("JUDGE_POINTS", 1_000)):  # fmt: skip
        monkeypatch.setattr(register_mod, name, value)
    m = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(m, seed=5, points=25_000, outliers=0.2)
    loaded = stages.load(sim.points, m, units=sim.units, seed=5)
    regs = [stages.register(loaded, seed=5, seeds=1) for _ in range(2)]
    assert regs[0].fitness >= 0.9
    assert _pose_error(regs[0], sim) <= 0.05 * loaded.model.length
    assert np.array_equal(regs[0].transform, regs[1].transform)
    assert regs[0].candidates == regs[1].candidates
