"""The plates simulator (scans.simulate_plates): its truth against closed forms and
independent constructions, its scanner physics, and one end-to-end analysis."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import solver
from scans.simulate_plates import (
    crossing_angles,
    crossing_design,
    mismatch_cases,
    simulate_plates,
)


def _edge_std_rel(V: np.ndarray, E: np.ndarray) -> float:
    L = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    return float(np.std(L) / np.mean(L))


def _sphericity_std_rel(mesh: solver.CMesh, V: np.ndarray) -> float:
    """Star diameters along the neighbours' least-squares plane normal, over l (§6.2),
    written out vertex by vertex from the edge list (not with solver's helpers)."""
    E = mesh.edges
    nb: dict[int, set[int]] = {}
    for a, b in E.tolist():
        nb.setdefault(a, set()).add(b)
        nb.setdefault(b, set()).add(a)
    lbar = float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())
    d = []
    for v in mesh.interior_vertices.tolist():
        Q = V[sorted(nb[v])]
        n = np.linalg.svd(Q - Q.mean(axis=0))[2][-1]
        h = (Q - V[v]) @ n
        d.append(max(h.max(), 0.0) - min(h.min(), 0.0))
    return float(np.std(np.array(d) / lbar))


# ------------------------------------------------------------------ the truth
@pytest.mark.parametrize("kind", ["quad", "hex"])
def test_zero_perturbation_is_the_design(kind: str) -> None:
    m = solver.demo_mesh(8, 6)
    if kind == "hex":
        m = solver.brickwall(m)
    sim = simulate_plates(m, seed=3, points=5_000, edge_std=0, sphericity_std=0,
                          hinge_tilt_deg=0, outliers=0.0)  # fmt: skip
    t = sim.truth
    np.testing.assert_array_equal(t.nodes, m.vertices)
    np.testing.assert_array_equal(t.node_ids, np.arange(m.n_vertices))
    # an offset K-net (and its brick wall) is an exact C-mesh: constant l, equal stars
    assert t.edge_std_rel < 1e-12
    assert t.sphericity_std_rel < 1e-9


def test_truth_matches_targets_and_independent_formulas() -> None:
    m = solver.demo_mesh(10, 8)
    t = simulate_plates(m, seed=5, points=5_000, edge_std=0.009, sphericity_std=0.006).truth
    assert t.edge_std_rel == pytest.approx(0.009, rel=2e-3)
    assert t.sphericity_std_rel == pytest.approx(0.006, rel=2e-3)
    assert t.edge_std_rel == pytest.approx(_edge_std_rel(t.nodes, m.edges), rel=1e-12)
    assert t.sphericity_std_rel == pytest.approx(_sphericity_std_rel(m, t.nodes), rel=1e-9)
    # the offsets are across and along the hinge, both present
    N = np.asarray(m.normals)
    N = N / np.linalg.norm(N, axis=1)[:, None]
    d = t.nodes - m.vertices
    along = np.einsum("ij,ij->i", d, N)
    across = np.linalg.norm(d - along[:, None] * N, axis=1)
    assert np.sqrt(np.mean(along**2)) > 0.001 * t.l and np.sqrt(np.mean(across**2)) > 0.002 * t.l
    # the hinge directions are tilted by about the rms asked (0.5 deg)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", t.directions, N), -1, 1)))
    assert 0.3 < float(np.sqrt(np.mean(tilt**2))) < 0.7


def test_on_found_uses_the_reports_subsets() -> None:
    m = solver.demo_mesh(10, 8)
    t = simulate_plates(m, seed=2, points=2_000).truth
    every = t.on_found(np.ones(m.n_vertices, dtype=bool))
    assert every["edge_std_rel"] == pytest.approx(t.edge_std_rel, rel=1e-12)
    assert every["sphericity_std_rel"] == pytest.approx(t.sphericity_std_rel, rel=1e-12)
    f = np.ones(m.n_vertices, dtype=bool)
    f[m.interior_vertices[:5]] = False
    part = t.on_found(f)
    assert part["edge_std_rel"] != pytest.approx(t.edge_std_rel, rel=1e-6)


# ------------------------------------------------------------------ the scanner
def test_plate_thickness_gives_two_layers() -> None:
    m = solver.demo_mesh(6, 5)
    th = 0.02
    sim = simulate_plates(m, seed=1, points=60_000, noise=0.0, outliers=0.0, thickness=th,
                          bending=0.0, gap=0.0, edge_std=0, sphericity_std=0,
                          hinge_tilt_deg=0, motion=False)  # fmt: skip
    t = sim.truth
    np.testing.assert_array_equal(sim.points, t.clean)  # noise 0, no motion, mm
    V, N, E = t.nodes, t.directions, m.edges
    v, w = V[E[t.wall, 0]], V[E[t.wall, 1]]
    s = np.einsum("ij,ij->i", sim.points - v, w - v) / np.einsum("ij,ij->i", w - v, w - v)
    mid = np.abs(s - 0.5) < 0.02
    n = N[E[t.wall, 0]] + N[E[t.wall, 1]]
    n /= np.linalg.norm(n, axis=1)[:, None]
    mm = np.cross(w - v, n)
    mm /= np.linalg.norm(mm, axis=1)[:, None]
    d = np.einsum("ij,ij->i", sim.points - 0.5 * (v + w), mm)[mid]
    assert len(d) > 500
    half = th * t.l / 2
    assert np.mean(np.abs(np.abs(d) - half) < 0.1 * half) > 0.98
    assert 0.25 < np.mean(d > 0) < 0.75  # both faces are seen


def _wall_frame(t, E: np.ndarray, e: int):  # type: ignore[no-untyped-def]
    v, w = t.nodes[E[e, 0]], t.nodes[E[e, 1]]
    n = t.directions[E[e, 0]] + t.directions[E[e, 1]]
    n /= np.linalg.norm(n)
    m = np.cross(w - v, n)
    return v, w, n, m / np.linalg.norm(m)


def _in_shadow(P: np.ndarray, eye: np.ndarray, frame, delta: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Points whose ray from ``eye`` crosses the middle of the (planar) wall ``frame``."""
    v, w, n, m = frame
    c = 0.5 * (v + w)
    de, dp = (eye - c) @ m, (P - c) @ m
    behind = (np.sign(dp) != np.sign(de)) & (np.abs(dp) > 0.05 * delta)
    lam = de / (de - dp)  # where the segment eye -> p meets the wall's plane
    X = eye + lam[:, None] * (P - eye)
    L = np.linalg.norm(w - v)
    s = (X - c) @ ((w - v) / L) / L
    tau = (X - c) @ n
    return np.asarray(behind & (np.abs(s) < 0.3) & (np.abs(tau) < 0.7 * delta))


def test_occluded_points_are_hidden() -> None:
    m = solver.demo_mesh(8, 6)
    kw: dict[str, Any] = dict(points=40_000, noise=0.0, outliers=0.0, bending=0.0, gap=0.0,
                              motion=False, thickness=0.01, seed=4)  # fmt: skip
    base = simulate_plates(m, viewpoints=1, **kw).truth  # the as-built walls (seeded)
    E = m.edges
    e = int(np.flatnonzero(np.all(np.isin(E, m.interior_vertices), axis=1))[len(E) // 4])
    frame = _wall_frame(base, E, e)
    delta = 0.25 * base.l
    c = 0.5 * (frame[0] + frame[1])
    eye = c + 3.0 * base.l * frame[3]
    other = c - 3.0 * base.l * frame[3]
    one = simulate_plates(m, viewpoints=[eye], **kw)
    two = simulate_plates(m, viewpoints=[eye, other], **kw)
    P1 = one.points[one.truth.wall != e]
    P2 = two.points[two.truth.wall != e]
    # seen from the far side too, the wall's shadow holds points; from `eye` alone none
    assert _in_shadow(P2, eye, frame, delta).sum() > 50
    assert _in_shadow(P1, eye, frame, delta).sum() == 0
    # a plate hides its own back face: every point seen from `eye` faces it
    t = one.truth
    v, w = t.nodes[E[t.wall, 0]], t.nodes[E[t.wall, 1]]
    # solve p = c(s) + tau n(s) + o m(s) for s (n(s): the blend of the end hinges, m(s) =
    # (w - v) x n(s)); the sign of o is the face the point is on
    P, d = one.points, w - v
    s = np.einsum("ij,ij->i", P - v, d) / np.einsum("ij,ij->i", d, d)
    for _ in range(8):
        n = (1 - s)[:, None] * t.directions[E[t.wall, 0]] + s[:, None] * t.directions[E[t.wall, 1]]
        n /= np.linalg.norm(n, axis=1)[:, None]
        tau = np.einsum("ij,ij->i", P - v - s[:, None] * d, n)
        s = np.einsum("ij,ij->i", P - tau[:, None] * n - v, d) / np.einsum("ij,ij->i", d, d)
    side = np.sign(np.einsum("ij,ij->i", P - (v + s[:, None] * d), np.cross(d, n)))
    # the face's normal: d/ds x d/dtau of c(s) + tau n(s) (n(s) turns along the wall)
    h = 1e-6
    n1 = (1 - s - h)[:, None] * t.directions[E[t.wall, 0]] + (s + h)[:, None] * t.directions[
        E[t.wall, 1]
    ]
    dn = (n1 / np.linalg.norm(n1, axis=1)[:, None] - n) / h
    normal = np.cross(d + tau[:, None] * dn, n)
    faces_eye = side * np.einsum("ij,ij->i", eye - one.points, normal) > 0
    # (a back-face point closer to the plate's rim than the hit tolerance, thickness / 20,
    # may pass: about 0.1 % of them)
    assert faces_eye.mean() > 0.998


@pytest.mark.parametrize("fraction", [0.2, 0.3])
def test_outlier_fraction(fraction: float) -> None:
    sim = simulate_plates(solver.demo_mesh(6, 5), seed=9, points=20_000, outliers=fraction)
    t = sim.truth
    assert int((~t.outlier).sum()) == 20_000
    assert t.outlier.mean() == pytest.approx(fraction, abs=1 / len(t.outlier))
    assert np.isnan(t.clean[t.outlier]).all() and np.all(t.wall[t.outlier] == -1)


@pytest.mark.parametrize("units", ["m", "in"])
def test_pose_and_units(units: str) -> None:
    sim = simulate_plates(solver.demo_mesh(6, 5), seed=6, points=5_000, noise=0.0,
                          outliers=0.0, units=units)  # fmt: skip
    t = sim.truth
    to_mm = {"m": 1000.0, "in": 25.4}[units]
    assert t.to_mm == to_mm
    R = t.transform[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(sim.points * to_mm, t.clean @ R.T + t.transform[:3, 3],
                               atol=1e-9 * t.l)  # fmt: skip


def test_noise_grows_with_range() -> None:
    m = solver.demo_mesh(8, 6)
    sim = simulate_plates(m, seed=2, points=30_000, outliers=0.0, motion=False, noise=0.005)
    t = sim.truth
    err = np.linalg.norm(sim.points - t.clean, axis=1)
    assert float(np.sqrt(np.mean(err**2))) == pytest.approx(0.005 * t.l * math.sqrt(1.09), rel=0.5)
    # a single viewpoint: the far half of the points is noisier than the near half
    eye = (
        m.vertices.mean(axis=0)
        + 4 * t.l * np.array([0.0, 0.0, 1.0])
        + 12 * t.l * np.array([1.0, 0.0, 0.0])
    )
    one = simulate_plates(m, seed=2, points=20_000, outliers=0.0, motion=False, noise=0.005,
                          viewpoints=[eye])  # fmt: skip
    r = np.linalg.norm(one.truth.clean - eye, axis=1)
    e1 = np.linalg.norm(one.points - one.truth.clean, axis=1)
    near, far = r < np.median(r), r >= np.median(r)
    assert np.sqrt(np.mean(e1[far] ** 2)) > 1.1 * np.sqrt(np.mean(e1[near] ** 2))


def test_cut_removes_a_region() -> None:
    m = solver.demo_mesh(10, 8)
    t = simulate_plates(m, seed=1, points=30_000, outliers=0.0, motion=False, cut=0.3).truth
    from scipy.spatial import cKDTree

    d, _ = cKDTree(t.clean).query(t.nodes)
    bare = np.mean(d > 0.2 * t.l)
    assert 0.2 < bare < 0.45


def test_deterministic_by_seed() -> None:
    m = solver.demo_mesh(6, 5)
    a = simulate_plates(m, seed=7, points=8_000, outliers=0.1, cut=0.1, units="m")
    b = simulate_plates(m, seed=7, points=8_000, outliers=0.1, cut=0.1, units="m")
    c = simulate_plates(m, seed=8, points=8_000, outliers=0.1, cut=0.1, units="m")
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.truth.nodes, b.truth.nodes)
    assert not np.array_equal(a.truth.nodes, c.truth.nodes)


def test_bad_options_are_refused() -> None:
    m = solver.demo_mesh(6, 5)
    for kw in ({"outliers": 1.0}, {"points": 0}, {"cut": 0.95}, {"thickness": -1.0},
               {"viewpoints": 0}):  # fmt: skip
        with pytest.raises(ValueError):
            simulate_plates(m, points=kw.pop("points", 100), **kw)  # type: ignore[arg-type]


# ------------------------------------------------------------------ test designs
def test_crossing_angle_closed_form() -> None:
    # straight asymptotic lines (no turning): the centre's walls cross at exactly `angle`
    for angle in (10.0, 40.0, 75.0):
        k = solver.knet(5, 5, angle=angle)
        assert crossing_angles(k)[12] == pytest.approx(angle, abs=1e-9)
    assert crossing_angles(solver.knet(5, 5, angle=130.0))[12] == pytest.approx(50.0, abs=1e-9)


@pytest.mark.parametrize("kind", ["quad", "hex"])
def test_crossing_design(kind: str) -> None:
    m = crossing_design(kind, 10.0)
    c = crossing_angles(m)[m.interior_vertices]
    assert c.min() == pytest.approx(10.0, abs=0.2)
    assert 5 <= int(np.sum(c < 20)) and np.median(c) > 30  # a region, not the whole mesh
    met = solver.check(m)
    assert met.is_cmesh and met.edge_length.std_rel < 1e-12
    assert m.kind == kind


def test_mismatch_cases_share_geometry() -> None:
    from scipy.spatial import cKDTree

    cases = mismatch_cases()
    h, q = cases["hex_vs_quad"]
    assert (h.kind, q.kind) == ("hex", "quad")
    assert cases["quad_vs_hex"][0].kind == "quad" and cases["quad_vs_hex"][1].kind == "hex"
    d, _ = cKDTree(q.vertices).query(h.vertices)
    assert d.max() < 1e-9  # the brick wall keeps the quad mesh's nodes
    a, b = cases["12x12_vs_14x10"]
    # the two patches agree on 12 x 10 nodes up to one translation (the centring)
    A = a.vertices.reshape(12, 12, 3)[:, 1:11]
    B = b.vertices.reshape(14, 10, 3)[1:13]
    shift = (B - A).reshape(-1, 3)
    assert np.ptp(shift, axis=0).max() < 1e-9 * 20


# ------------------------------------------------------------------ end to end
def test_analyze_recovers_edge_std_of_a_plates_scan() -> None:
    from scans import analyze

    m = solver.demo_mesh(12, 10)
    sim = simulate_plates(m, seed=11, points=100_000, units="m", outliers=0.02, cut=0.0)
    rep = analyze(sim.points, m, seed=0, seeds=1).to_dict()
    t = sim.truth
    assert rep["scan_units"]["name"] == "m"
    assert rep["nodes"]["found"] >= 0.9 * m.n_vertices
    assert rep["edge_length"]["std_rel"] == pytest.approx(t.edge_std_rel, rel=0.15)
    assert rep["sphericity"]["std_rel"] == pytest.approx(t.sphericity_std_rel, rel=0.15)
