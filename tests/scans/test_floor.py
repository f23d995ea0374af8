"""The perfect-build floor on plates (issue #17): the two-face fit checked against Monte Carlo
draws with a known mid-surface."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scans.nodes import Faces, two_faces

L = 20.0
DELTA = 0.25 * L
HALF = 0.005 * L  # a plate of thickness 0.01 l


def _wall(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Design matrix (1, u, t) of n points on a wall; u away from the hinge, t along it."""
    u = rng.uniform(0.03 * L, 0.3 * L, n)
    t = rng.uniform(-DELTA, DELTA, n)
    return np.column_stack([np.ones(n), u, t]), u, t


def _fit(A: np.ndarray, z: np.ndarray) -> tuple[Faces, float]:
    Ainv = np.linalg.inv(A.T @ A)
    f = two_faces(A, Ainv, z, Ainv @ (A.T @ z), HALF, floor=1e-4 * L)
    return f, f.sigma**2 * float(Ainv[0, 0])


def test_offset_variance_of_overlapping_faces_matches_monte_carlo() -> None:
    # noise 0.45 half: the faces overlap, so which face a point is on is partly unknown;
    # the mixture's observed information says how much that costs, the plain one does not
    err, pred, plain = [], [], []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        A, _, _ = _wall(rng, 150)
        face = np.where(rng.random(150) < 0.3, -1.0, 1.0)
        z = HALF * face + 0.45 * HALF * rng.standard_normal(150)  # mid-surface z = 0
        f, complete = _fit(A, z)
        assert f.bias_var < HALF**2  # two faces seen
        err.append(f.params[0])
        pred.append(complete + f.bias_var)
        plain.append(complete)
    mc = math.sqrt(np.mean(np.square(err)))
    assert math.sqrt(np.mean(pred)) == pytest.approx(mc, rel=0.15)
    assert math.sqrt(np.mean(plain)) < 0.9 * mc  # without the unknown faces: too small


def test_a_face_seen_only_at_a_band_edge_is_not_taken_for_a_split_of_the_other() -> None:
    # one face everywhere, the other on 15 % of the points, all near one band edge (as the
    # plates simulator's viewpoints show a boundary wall): from the plain fit alone the EM
    # split the main face in two on 10 of these 50 walls, half a thickness off
    z_scores = []
    for seed in range(50):
        rng = np.random.default_rng(seed)
        A, _, t = _wall(rng, 90)
        edge = t < -0.6 * DELTA
        minor = edge & (rng.random(90) < 0.15 / edge.mean())
        z = HALF * np.where(minor, -1.0, 1.0) + 0.3 * HALF * rng.standard_normal(90)
        f, complete = _fit(A, z)
        z_scores.append(f.params[0] / math.sqrt(complete + f.bias_var))
        if f.bias_var < HALF**2:  # taken as two faces: then the mid-surface is found
            assert abs(f.params[0]) < 0.5 * HALF
    assert np.sum(np.abs(z_scores) > 3) <= 2
