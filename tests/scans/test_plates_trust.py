"""Plate thickness and model misfit in the node uncertainty (issue #17): closed forms,
synthetic walls with a known bias, and the plates simulator's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

import solver
from scans import stages
from scans.asbuilt import measure
from scans.nodes import MIN_FACE_SHARE, _fit_node, _Window, misfit_factor, two_faces
from scans.register import Registration
from scans.simulate_plates import simulate_plates
from scans.uncertainty import node_sigmas

L = 20.0
DELTA = 0.25 * L
SIGMA = 0.0025 * L
HALF = 0.005 * L  # a plate of thickness 0.01 l


def _design_matrix(rng, n):
    u = rng.uniform(0.03 * L, 0.3 * L, n)
    t = rng.uniform(-DELTA, DELTA, n)
    return np.column_stack([np.ones(n), u, t]), u


def test_two_faces_finds_the_mid_surface_of_faces_seen_unevenly():
    # the mid-surface z = 0.1 + 0.02 u; face +half seen only far from the hinge, face
    # -half everywhere: a plain fit is shifted and tilted, the two-face fit is not
    rng = np.random.default_rng(3)
    A, u = _design_matrix(rng, 600)
    x_true = np.array([0.1, 0.02, 0.0])
    face = np.where((u > 0.15 * L) & (rng.random(600) < 0.7), 1.0, -1.0)
    z = A @ x_true + HALF * face + 0.3 * HALF * rng.standard_normal(600)
    Ainv = np.linalg.inv(A.T @ A)
    plain = Ainv @ (A.T @ z)
    assert abs(plain[0] - x_true[0]) > 0.4 * HALF  # biased by the uneven faces
    f = two_faces(A, Ainv, z, plain, HALF, floor=1e-4 * L)
    assert f.params[0] == pytest.approx(x_true[0], abs=0.1 * HALF)
    assert f.params[1] == pytest.approx(x_true[1], abs=0.003)
    assert MIN_FACE_SHARE < f.share < 1 - MIN_FACE_SHARE
    # faces 6.7 sigma apart: the points' faces are nearly certain and add a few per cent
    assert 0.0 < f.bias_var < 0.1 * f.sigma**2 * Ainv[0, 0]
    assert f.sigma == pytest.approx(0.3 * HALF, rel=0.15)  # the noise within a face


def test_one_face_stays_on_the_face_with_the_unknown_side_in_its_variance():
    rng = np.random.default_rng(4)
    A, _ = _design_matrix(rng, 300)
    z = 0.2 + HALF + 0.3 * HALF * rng.standard_normal(300)  # only the face at +half
    Ainv = np.linalg.inv(A.T @ A)
    plain = Ainv @ (A.T @ z)
    f = two_faces(A, Ainv, z, plain, HALF)
    np.testing.assert_allclose(f.params, plain)
    assert f.bias_var == pytest.approx(HALF**2)  # the mid-surface is half a thickness away
    assert f.share in (0.0, 1.0)


def test_misfit_factor_is_the_chi_squared_per_degree_of_freedom():
    var = np.array([1.0, 4.0, 1.0, 0.25])
    r = np.array([1.0, 2.0, 3.0, 0.5])  # chi2 = 1 + 1 + 9 + 1 = 12 on 2 dof
    assert misfit_factor(r, var) == pytest.approx(6.0)
    assert misfit_factor(r[:2], var[:2]) == 1.0  # two walls: nothing to check
    assert misfit_factor(0.1 * r, var) == 1.0  # never below 1


def _node(rng, shift=0.0, half=0.0, one_face=()):
    """Four walls of two strips crossing at 60 degrees (the true node is the origin): wall
    0's points offset by ``shift``; plates of thickness ``2 half`` seen on both faces, but
    the walls ``one_face`` only on the face at ``+half``."""
    a = math.radians(60.0)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [math.cos(a), math.sin(a), 0],
                     [-math.cos(a), -math.sin(a), 0]], dtype=float)  # fmt: skip
    z = np.array([0.0, 0.0, 1.0])
    pts = []
    for k, U in enumerate(dirs):
        u = rng.uniform(0.03 * L, 0.3 * L, 250)
        t = rng.uniform(-DELTA, DELTA, 250)
        face = np.ones(250) if k in one_face else np.where(rng.random(250) < 0.5, 1.0, -1.0)
        off = half * face + (shift if k == 0 else 0.0)
        P = u[:, None] * U + t[:, None] * z + off[:, None] * np.cross(z, U)
        pts.append(P + SIGMA * rng.standard_normal(P.shape))
    win = _Window.make(DELTA, L, "walls", 0.3, 15, 8.0, True, thickness=2 * half)
    node = _fit_node(np.concatenate(pts), np.zeros(3), z, (L * dirs, np.tile(z, (4, 1))),
                     0.03 * L, win)  # fmt: skip
    assert not isinstance(node, str), node
    return node


def test_a_wall_off_its_node_makes_the_node_as_uncertain_as_it_is_off():
    # a wall 0.01 l off (points of a neighbouring wall, a bent plate) moves the node across
    # its hinge; the walls no longer agree, and the covariance grows to cover the error
    d = np.array([[0.0, 0.0, 1.0]])
    out = {}
    for shift in (0.0, 0.01 * L):
        err, pred = [], []
        for seed in range(20):
            node = _node(np.random.default_rng(seed), shift)
            s = node_sigmas(node.covariance[None], d)[0]
            err.append(float(np.linalg.norm(node.position[:2])))
            pred.append(float(np.hypot(s[0], s[1])))
        out[shift] = (np.sqrt(np.mean(np.square(err))), np.sqrt(np.mean(np.square(pred))))
    (e0, p0), (e1, p1) = out[0.0], out[0.01 * L]
    assert e1 > 5 * e0  # the bias is real
    assert e1 / p1 == pytest.approx(1.0, abs=0.3)  # and the sigma says so
    # noise alone: the sigma stays at the noise (the factor is never below 1, so at most a
    # little above it)
    assert 0.5 < e0 / p0 < 1.2


# ------------------------------------------------------------ the plates simulator
def _perfect_plates(thickness_mm):
    design = solver.demo_mesh(rows=12, cols=10)
    sim = simulate_plates(design, seed=5, points=100_000, edge_std=0.0, sphericity_std=0.0,
                          units="mm")  # fmt: skip
    loaded = stages.load(sim.points, design)
    T = np.linalg.inv(sim.truth.transform)
    reg = Registration(T, 1.0, 1.0, 0.0, 1.0, 0.0, 0.05 * L, L / 4)
    rec = stages.recover(loaded, reg, thickness=thickness_mm)
    return sim, rec, measure(loaded.model, rec.fit, seed=0)


@pytest.fixture(scope="module")
def plates_runs():
    thick = 0.01 * L  # the simulator's default plate thickness, 0.01 l
    return {"without": _perfect_plates(0.0), "with": _perfect_plates(thick)}


def test_a_perfect_plates_build_reads_no_edge_deviation_with_the_thickness(plates_runs):
    sim, rec, me = plates_runs["with"]
    assert sim.truth.edge_std_rel < 1e-12  # a perfect build
    assert rec.thickness == pytest.approx(0.2)
    el = me.edge_length
    assert el["std_rel"] <= 0.0005
    # what is left is noise, and the propagated noise says how much
    assert el["noise_rel"] == pytest.approx(el["std_rel_raw"], rel=0.3)
    # without the thickness the walls' faces, seen unevenly, put the nodes off across
    # their hinges: the raw spread is three times larger
    _, _, me0 = plates_runs["without"]
    assert me0.edge_length["std_rel_raw"] > 2 * el["std_rel_raw"]


def test_plates_node_errors_across_the_hinge_fall_with_the_thickness(plates_runs):
    rms = {}
    for key, (sim, rec, _) in plates_runs.items():
        f = rec.fit
        M = rec.transform @ sim.truth.transform
        truth = sim.truth.nodes @ M[:3, :3].T + M[:3, 3]
        e = f.positions - truth
        eh = np.einsum("ij,ij->i", e, f.directions)
        across = np.linalg.norm(e - eh[:, None] * f.directions, axis=1)[f.certain]
        rms[key] = float(np.sqrt(np.mean(across**2))) / L
    assert rms["with"] < 0.7 * rms["without"]


def _plate_node(rng, one_face=(0,)):
    """:func:`_node` of plates of thickness ``2 HALF``, the walls ``one_face`` seen on one face."""
    return _node(rng, half=HALF, one_face=one_face)


def test_a_wall_seen_on_one_face_does_not_pull_the_node_nor_inflate_its_sigma():
    # a wall seen on one face lies half a thickness to an unknown side of its mid-surface
    # (variance HALF²); the three walls seen on both faces fix the node to the noise. With
    # the walls weighted by their points, that wall pulled the node about HALF / 4 off and
    # the other walls' disagreement with it raised the misfit factor (the node flagged
    # uncertain, sigma up to 30 times its error): the plates simulator's good nodes.
    d = np.array([[0.0, 0.0, 1.0]])
    err, pred = [], []
    for seed in range(20):
        node = _plate_node(np.random.default_rng(seed))
        s = node_sigmas(node.covariance[None], d)[0]
        err.append(float(np.linalg.norm(node.position[:2])))
        pred.append(float(np.hypot(s[0], s[1])))
    e, p = np.sqrt(np.mean(np.square(err))), np.sqrt(np.mean(np.square(pred)))
    # the noise of walls of 250 points (sigma 0.0025 l) leaves about 0.0007 l; before: 0.0028 l
    assert e < 0.0012 * L, e / L
    assert 0.6 < e / p < 1.5, (e / L, p / L)
    assert max(pred) < 0.002 * L  # far from the 0.01 l threshold


def _small_crossing_node(rng, guess_off):
    """Two strips crossing at 10 degrees (four walls, points down to the hinge), the node
    at the origin, guessed ``guess_off * L`` off along the walls' bisector."""
    a = math.radians(10.0)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [math.cos(a), math.sin(a), 0],
                     [-math.cos(a), -math.sin(a), 0]])  # fmt: skip
    z = np.array([0.0, 0.0, 1.0])
    pts = []
    for U in dirs:
        u = rng.uniform(0.0, 0.32 * L, 250)
        t = rng.uniform(-DELTA, DELTA, 250)
        pts.append(u[:, None] * U + t[:, None] * z + SIGMA * rng.standard_normal((250, 3)))
    win = _Window.make(DELTA, L, "walls", 0.3, 15, 8.0, True)
    c0 = guess_off * L * np.array([math.cos(a / 2), math.sin(a / 2), 0.0])
    node = _fit_node(np.concatenate(pts), c0, z, (L * dirs, np.tile(z, (4, 1))), 0.03 * L, win)
    assert not isinstance(node, str), node
    return node


def test_points_near_the_hinge_of_walls_at_a_small_angle_do_not_pin_a_wall():
    # near the hinge of walls crossing at 10 degrees a point is as close to the
    # neighbouring wall's plane as the noise blurs; assigned to the wrong wall, such points
    # (the nearest to the hinge, the strongest lever on the offset there) pulled the
    # walls towards each other: errors 2.6 times the predicted sigma. Left out of both
    # walls (by radius), the error halves and the sigma covers it.
    d = np.array([[0.0, 0.0, 1.0]])
    err, pred = [], []
    for seed in range(20):
        node = _small_crossing_node(np.random.default_rng(seed), 0.03)
        s = node_sigmas(node.covariance[None], d)[0]
        err.append(float(np.linalg.norm(node.position[:2])))
        pred.append(float(np.hypot(s[0], s[1])))
    e, p = np.sqrt(np.mean(np.square(err))), np.sqrt(np.mean(np.square(pred)))
    assert e / p < 1.3, (e / L, p / L)  # 2.6 before
    assert e < 0.005 * L, e / L  # 0.0070 l before
