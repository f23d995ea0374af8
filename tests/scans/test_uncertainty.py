"""Node covariances and noise-corrected statistics (scans.uncertainty), against closed forms,
Monte Carlo draws and the simulator's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

import solver
from scans import stages
from scans.asbuilt import measure
from scans.nodes import _fit_node, _Window
from scans.register import Registration
from scans.sections import metrics_sections, node_table, nodes_section
from scans.simulate import simulate
from scans.uncertainty import (
    confidence,
    corrected_std,
    edge_noise_variance,
    node_sigmas,
    noise_corrected,
    star_noise_variance,
)
from solver.geometry import sphericity

L = 20.0
DELTA = 0.25 * L
SIGMA = 0.0025 * L


def _node_points(rng, dirs, n_per_wall=250, u_range=(0.03, 0.3)):
    """Points on flat walls from the hinge (the z axis through 0) along ``dirs``, with noise."""
    pts = []
    for U in dirs:
        u = rng.uniform(u_range[0] * L, u_range[1] * L, n_per_wall)
        t = rng.uniform(-DELTA, DELTA, n_per_wall)
        P = u[:, None] * U + t[:, None] * np.array([0.0, 0.0, 1.0])
        pts.append(P + SIGMA * rng.standard_normal(P.shape))
    return np.concatenate(pts)


def _crossing(theta_deg):
    """Two strips crossing at ``theta_deg`` at the node: four walls."""
    a = math.radians(theta_deg)
    A = np.array([1.0, 0.0, 0.0])
    B = np.array([math.cos(a), math.sin(a), 0.0])
    return np.array([A, -A, B, -B])


def _fits(theta_deg, trials, **kw):
    dirs = _crossing(theta_deg)
    win = _Window.make(DELTA, L, "walls", 0.3, 15, 8.0, True)
    d = np.array([0.0, 0.0, 1.0])
    ends = (L * dirs, np.tile(d, (len(dirs), 1)))
    errs, covs = [], []
    for seed in range(trials):
        X = _node_points(np.random.default_rng(seed), dirs, **kw)
        node = _fit_node(X, np.zeros(3), d, ends, 0.03 * L, win)
        assert not isinstance(node, str), node
        errs.append(node.position)
        covs.append(node.covariance)
    return np.array(errs), np.array(covs)


def test_walls_crossing_at_10_degrees_are_uncertain_along_them_as_predicted():
    err10, cov10 = _fits(10.0, 60)
    err90, cov90 = _fits(90.0, 60)
    d = np.tile([0.0, 0.0, 1.0], (60, 1))
    s10 = node_sigmas(cov10, d)
    s90 = node_sigmas(cov90, d)
    # closed form for two strips of equal weight crossing at theta: the intersection's
    # principal standard deviations across the hinge are in the ratio cot(theta / 2)
    ratio = s10[:, 0] / s10[:, 1]
    assert np.median(ratio) == pytest.approx(1 / math.tan(math.radians(5.0)), rel=0.15)
    assert np.median(s90[:, 0] / s90[:, 1]) == pytest.approx(1.0, rel=0.15)
    # the major axis lies along the walls (near their bisector, the x axis here)
    lam, vec = np.linalg.eigh(np.mean(cov10, axis=0))
    assert abs(vec[0, 2]) > 0.99
    # the predicted sigma along the walls matches the actual errors (Monte Carlo, 60 draws)
    along = err10 @ vec[:, 2]
    actual = float(np.sqrt(np.mean(along**2)))
    assert actual == pytest.approx(float(np.sqrt(np.mean(s10[:, 0] ** 2))), rel=0.3)
    across90 = float(np.sqrt(np.mean(np.sum(err90[:, :2] ** 2, axis=1))))
    pred90 = float(np.sqrt(np.mean(s90[:, 0] ** 2 + s90[:, 1] ** 2)))
    assert across90 == pytest.approx(pred90, rel=0.3)
    assert np.median(s10[:, 0]) > 5 * np.median(s90[:, 0])
    # the confidence falls with it
    assert np.median(confidence(s10[:, 0], L)) < np.median(confidence(s90[:, 0], L))


def test_a_partly_visible_node_gets_its_uncertainty_from_the_points_it_has():
    full_err, full_cov = _fits(30.0, 50)
    far_err, far_cov = _fits(30.0, 50, n_per_wall=60, u_range=(0.2, 0.3))
    d = np.tile([0.0, 0.0, 1.0], (50, 1))
    s_full, s_far = node_sigmas(full_cov, d), node_sigmas(far_cov, d)
    # fewer points, seen only far from the hinge: the extrapolation to it is uncertain
    assert np.median(s_far[:, 0]) > 3 * np.median(s_full[:, 0])
    actual = float(np.sqrt(np.mean(np.sum(far_err[:, :2] ** 2, axis=1))))
    pred = float(np.sqrt(np.mean(s_far[:, 0] ** 2 + s_far[:, 1] ** 2)))
    assert actual == pytest.approx(pred, rel=0.3)


def test_nodes_next_to_missing_ones_keep_unbiased_heights_when_the_design_sits_off():
    """A registration that leaves the design off along the hinges (walls pin it there only
    by their band edges; 0.048 l on a sparse plates scan) must not tilt the walls towards
    the nodes that are not found, which biased their neighbours' heights."""
    from scipy.spatial import cKDTree

    from scans import nodes
    from scans.model import strip_width

    m = solver.demo_mesh()
    sim = simulate(m, seed=31, units="mm", motion=False)
    V = sim.as_built.vertices
    N = sim.as_built.normals / np.linalg.norm(sim.as_built.normals, axis=1, keepdims=True)
    N0 = m.normals / np.linalg.norm(m.normals, axis=1, keepdims=True)
    nb = [set() for _ in range(m.n_vertices)]
    for a, b in m.edges:
        nb[a].add(b)
        nb[b].add(a)
    missing = {v for v in range(m.n_vertices) if len(nb[v]) == 4 and v % 7 == 0}
    d, _ = cKDTree(V[sorted(missing)]).query(sim.points)
    P = sim.points[d > 0.45 * L]  # no points near them: they are not found
    up = N0.mean(axis=0) / np.linalg.norm(N0.mean(axis=0))
    guess = m.with_vertices(m.vertices + 0.05 * L * up)  # the design 0.05 l off the hinges
    near = np.array([bool(nb[v] & missing) for v in range(m.n_vertices)])

    def mean_z(far_ends=None):
        kept = nodes._far_ends
        if far_ends is not None:
            nodes._far_ends = far_ends
        try:
            fit = nodes.recover_nodes(guess, N0, P, delta=strip_width(m) / 2, length=L, processes=1)
        finally:
            nodes._far_ends = kept
        h = np.einsum("ij,ij->i", fit.positions - V, N)
        s = np.sqrt(np.einsum("ij,ijk,ik->i", N, np.nan_to_num(fit.covariance), N))
        assert not (fit.found & np.isin(np.arange(m.n_vertices), list(missing))).any()
        z = h / s
        return float(np.mean(z[fit.found & near])), float(np.mean(z[fit.found & ~near]))

    z_near, z_far = mean_z()
    # about 100 nodes next to a missing one: their mean error is within 0.3 of their sigma,
    # as for the others
    assert abs(z_near) < 0.3 and abs(z_far) < 0.3, (z_near, z_far)
    # walls aimed at the design nodes themselves (the rule before): 1.2 sigmas low
    z_old, _ = mean_z(lambda v, other, guess_pos, known, V0: guess_pos[other].copy())
    assert z_old < -0.8, z_old


def test_noise_correction_of_gaussian_node_errors_with_known_covariance():
    # a grid whose true edge lengths spread by a known std; nodes measured with
    # Gaussian errors of a known anisotropic covariance
    rng = np.random.default_rng(3)
    n_side = 40
    x, y = np.meshgrid(np.arange(n_side) * L, np.arange(n_side) * L)
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n_side**2)])
    idx = np.arange(n_side**2).reshape(n_side, n_side)
    E = np.concatenate(
        [
            np.column_stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()]),
            np.column_stack([idx[:-1, :].ravel(), idx[1:, :].ravel()]),
        ]
    )
    true = V + 0.004 * L * rng.standard_normal(V.shape) * [1, 1, 0]
    C1 = np.diag([0.003, 0.001, 0.002]) ** 2 * L**2
    cov = np.tile(C1, (len(V), 1, 1))
    meas = true + rng.standard_normal(V.shape) @ np.sqrt(C1)
    ev = edge_noise_variance(meas, cov, E)
    # closed form: an x edge sees 2 * var_x, a y edge 2 * var_y (to first order)
    horiz = np.arange(len(E)) < n_side * (n_side - 1)
    assert np.allclose(ev[horiz], 2 * C1[0, 0], rtol=0.01)
    assert np.allclose(ev[~horiz], 2 * C1[1, 1], rtol=0.01)
    Lt = np.linalg.norm(true[E[:, 1]] - true[E[:, 0]], axis=1)
    Lm = np.linalg.norm(meas[E[:, 1]] - meas[E[:, 0]], axis=1)
    raw, noise, corr = corrected_std(Lm, ev)
    assert noise[0] == pytest.approx(math.sqrt(C1[0, 0] + C1[1, 1]), rel=0.01)
    assert raw[0] > 1.1 * np.std(Lt)  # the noise inflates the raw spread
    assert corr[0] == pytest.approx(np.std(Lt), rel=0.05)
    res = noise_corrected(Lm, ev, E, len(V), L, seed=0)
    assert res.std_rel == pytest.approx(corr[0] / L)
    lo, hi = res.std_rel_ci95
    assert lo < np.std(Lt) / L < hi and hi - lo < 0.3 * res.std_rel
    assert noise_corrected(Lm, ev, E, len(V), L, seed=0) == res  # deterministic


def test_star_noise_matches_monte_carlo_draws():
    rng = np.random.default_rng(5)
    k = 200
    # quad stars with distinct heights (spread well above the noise): linear regime
    ang = np.arange(4) * np.pi / 2
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(4)]) * L
    V = np.concatenate([np.vstack([np.zeros(3), ring]) + 0.1 * L * rng.standard_normal((5, 3))
                        for _ in range(k)])  # fmt: skip
    stars = np.full((len(V), 4), -1, dtype=np.int64)
    centres = 5 * np.arange(k)
    stars[centres] = centres[:, None] + np.arange(1, 5)
    orient = np.tile([0.0, 0.0, 1.0], (k, 1))
    C1 = np.diag([0.002, 0.001, 0.003]) ** 2 * L**2
    cov = np.tile(C1, (len(V), 1, 1))
    pred = star_noise_variance(V, cov, stars, centres, orient)
    d0, _ = sphericity(V, stars, centres, orient=orient)
    draws = []
    for _ in range(400):
        Vn = V + rng.standard_normal(V.shape) @ np.sqrt(C1)
        draws.append(sphericity(Vn, stars, centres, orient=orient)[0] - d0)
    mc = np.var(np.array(draws), axis=0)
    assert np.median(mc / pred) == pytest.approx(1.0, abs=0.1)
    assert np.sqrt(pred).mean() < 0.01 * L


# ------------------------------------------------------------ with the simulator
def _recover(sim, design):
    """Stages load, recover, measure at the true pose (registration is tested elsewhere)."""
    loaded = stages.load(sim.points, design)
    reg = Registration(np.linalg.inv(sim.transform), 1.0, 1.0, 0.0, 1.0, 0.0, 0.05 * L, L / 4)
    rec = stages.recover(loaded, reg)
    return rec, measure(loaded.model, rec.fit, seed=0)


@pytest.fixture(scope="module")
def perfect():
    design = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(design, seed=11, points=100_000, edge_std=0.0, sphericity_std=0.0,
                   normal_std_deg=0.0, units="mm")  # fmt: skip
    return design, sim, *_recover(sim, design)


@pytest.fixture(scope="module")
def built():
    design = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(design, seed=11, points=100_000, edge_std=0.009, sphericity_std=0.006,
                   units="mm")  # fmt: skip
    return design, sim, *_recover(sim, design)


def test_a_perfect_build_reads_its_noise_floor_raw_and_near_zero_corrected(perfect):
    design, sim, rec, me = perfect
    sec = metrics_sections(me)
    el, sp = sec["edge_length"], sec["sphericity"]
    assert sim.truth["metrics"]["edge_length"]["std_rel"] < 1e-12
    # raw: the measurement noise; corrected: <= 0.0005 l
    assert el["std_rel_raw"] > 0.0008 and sp["std_rel_raw"] > 0.0008
    assert el["std_rel"] <= 0.0005 and sp["std_rel"] <= 0.0005
    # the propagated noise explains most of the raw spread
    assert el["noise_rel"] == pytest.approx(el["std_rel_raw"], rel=0.25)
    assert sp["noise_rel"] == pytest.approx(sp["std_rel_raw"], rel=0.25)
    assert el["std_rel_ci95"][0] < 0.0002 and el["std_rel_ci95"][1] < 0.001


def test_a_build_with_known_std_is_read_within_15_percent_with_an_interval(built):
    design, sim, rec, me = built
    sec = metrics_sections(me)
    t = sim.truth["metrics"]
    for key in ("edge_length", "sphericity"):
        got, truth = sec[key], t[key]["std_rel"]
        assert got["std_rel"] == pytest.approx(truth, rel=0.15), key
        assert got["std_rel"] <= got["std_rel_raw"]
        lo, hi = got["std_rel_ci95"]
        assert lo <= got["std_rel"] <= hi
    # edges.measured counts exactly the edges the statistics use
    E = design.edges
    use = rec.fit.certain
    n_used = int(use[E].all(axis=1).sum())
    assert sec["edges"]["measured"] == n_used == int(me.measured.sum())
    L_used = me.lengths[me.measured]
    assert sec["edge_length"]["std"] == pytest.approx(float(np.std(L_used)))
    assert sec["edge_length"]["mean"] == pytest.approx(float(np.mean(L_used)))


def test_node_sigmas_predict_the_node_errors_and_rank_them(built):
    design, sim, rec, me = built
    fit = rec.fit
    rows = node_table(fit, me)
    ok = fit.certain
    assert {"sigma_along", "sigma_across", "sigma_hinge", "uncertain"} <= set(rows[0])
    sig = np.array([[r["sigma_along"], r["sigma_across"], r["sigma_hinge"]] for r in rows])
    # true nodes in the report frame
    Tp = rec.transform @ sim.transform
    truth = sim.as_built.vertices @ Tp[:3, :3].T + Tp[:3, 3]
    err = fit.positions - truth
    D = fit.directions
    eh = np.einsum("ij,ij->i", err, D)
    ep = err - eh[:, None] * D
    assert np.sqrt(np.mean(eh[ok] ** 2)) == pytest.approx(
        np.sqrt(np.mean(sig[ok, 2] ** 2)), rel=0.3
    )
    assert np.sqrt(np.mean(np.sum(ep[ok] ** 2, axis=1))) == pytest.approx(
        np.sqrt(np.mean(sig[ok, 0] ** 2 + sig[ok, 1] ** 2)), rel=0.3
    )
    ns = nodes_section(rec, me)
    unc = np.array([r["uncertain"] for r in rows], dtype=bool)
    assert ns["uncertain"] == int(unc.sum()) and ns["max_sigma_rel"] == rec.max_sigma_rel
    conf = np.array([r["confidence"] for r in rows])
    assert (conf[unc] < 0.5).all() and (conf[ok] >= 0.5).all()
