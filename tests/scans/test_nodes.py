"""Joint node heights from whole walls (scans.heights.refine_heights)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import solver
from scans.heights import _band_nll, refine_heights
from scans.model import strip_width
from scans.simulate import simulate

L = 20.0  # the demo model's edge length, mm


@pytest.fixture(scope="module")
def sim():
    # scan in the design frame (no motion), mm, with the acceptance noise, outliers and holes
    return simulate(solver.demo_mesh(), seed=31, units="mm", motion=False)


def _heights(sim, pos):
    N = sim.as_built.normals
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", pos - sim.as_built.vertices, N), N


def _neighbours(m):
    """Each node's set of neighbours."""
    nb = [set() for _ in range(m.n_vertices)]
    for a, b in m.edges:
        nb[a].add(b)
        nb[b].add(a)
    return nb


def test_band_nll_derivatives_match_finite_differences():
    x = np.linspace(-1.6, 1.6, 41)
    sig = np.full_like(x, 0.05)
    f, d1, d2 = _band_nll(x, 1.0, sig, 0.01, 3.0)
    h = 1e-5
    fp, d1p, _ = _band_nll(x + h, 1.0, sig, 0.01, 3.0)
    fm, d1m, _ = _band_nll(x - h, 1.0, sig, 0.01, 3.0)
    np.testing.assert_allclose(d1, (fp - fm) / (2 * h), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(d2, (d1p - d1m) / (2 * h), rtol=1e-4, atol=1e-3)
    # inside the band the likelihood is flat: uniform, 1 / (2 delta) up to the clutter
    assert f[20] == pytest.approx(-np.log(0.99 / 2 + 0.01 / 3), rel=1e-9)


def test_perturbed_heights_are_recovered_from_whole_walls(sim):
    m = solver.demo_mesh()
    rng = np.random.default_rng(0)
    V = sim.as_built.vertices
    _, N = _heights(sim, V)
    start = V + 0.003 * L * rng.standard_normal(len(V))[:, None] * N
    found = np.ones(len(V), dtype=bool)
    out, dh, _, _ = refine_heights(
        m, sim.points, start, N, found, delta=strip_width(m) / 2, length=L
    )
    h0, _ = _heights(sim, start)
    h1, _ = _heights(sim, out)
    rms0 = float(np.sqrt(np.mean(h0**2))) / L
    rms1 = float(np.sqrt(np.mean(h1**2))) / L
    assert rms0 > 0.0028
    # the information bound for 200 000 points and noise 0.0025 l is about 0.0013 l
    assert rms1 < 0.0017, rms1
    # only the heights move: the hinge lines are kept
    move = out - start
    np.testing.assert_allclose(move, dh[:, None] * N, atol=1e-9)


def test_missing_nodes_stay_missing_and_poorly_connected_nodes_keep_their_height(sim):
    m = solver.demo_mesh()
    V = sim.as_built.vertices
    _, N = _heights(sim, V)
    nb = _neighbours(m)
    v = 125  # an interior node
    missing = [v, *sorted(nb[v])[:2]]
    found = np.ones(len(V), dtype=bool)
    found[missing] = False
    pos = V.copy()
    pos[missing] = np.nan
    out, dh, _, _ = refine_heights(m, sim.points, pos, N, found, delta=strip_width(m) / 2, length=L)
    assert np.isnan(out[missing]).all() and (dh[missing] == 0).all()
    # a node with a wall towards a missing node is not refined (that wall has no model)
    fixed = [w for w in range(len(V)) if found[w] and nb[w] & set(missing)]
    assert fixed
    np.testing.assert_array_equal(out[fixed], V[fixed])
    assert np.isfinite(out[found]).all()


def test_a_hole_at_a_node_does_not_pull_its_height(sim):
    m = solver.demo_mesh()
    V = sim.as_built.vertices
    _, N = _heights(sim, V)
    v = 110
    P = sim.points
    P = P[np.linalg.norm(P - V[v], axis=1) > 0.25 * L]
    found = np.ones(len(V), dtype=bool)
    start = V + 0.002 * L * N
    out, _, _, _ = refine_heights(m, P, start, N, found, delta=strip_width(m) / 2, length=L)
    h, _ = _heights(sim, out)
    # the far parts of its walls still see the band: no pull, and a plausible height
    assert abs(h[v]) / L < 0.004, h[v] / L


def test_threads_give_the_same_heights_bit_for_bit(sim, monkeypatch):
    """The point assignment and the band likelihood run in blocks on threads; the blocks
    do not depend on the thread count, so the bands, heights and variances may not."""
    import scans.heights as heights

    m = solver.demo_mesh()
    V = sim.as_built.vertices
    _, N = _heights(sim, V)
    E = m.edges
    a, b = E[:, 0], E[:, 1]
    kw = {"delta": strip_width(m) / 2, "gap": 0.0, "plane_tol": 0.03 * L, "floor": 1e-4 * L}
    free = np.ones(len(V), dtype=bool)
    monkeypatch.setattr(heights, "_NLL_BLOCK", 4096)  # many blocks even on this small scan
    tree = cKDTree(sim.points)
    runs = []
    for threads in (1, 2):
        bands = heights.wall_bands(
            sim.points, tree, V[a], V[b], N[a], N[b], **kw, block=8, threads=threads
        )
        x, var, _ = heights.solve_heights(bands, a, b, free, delta=kw["delta"], threads=threads)
        runs.append((*(getattr(bands, f) for f in bands.__dataclass_fields__), x, var))
    assert len(runs[0][0]) > 20 * 4096  # many blocks of walls and of points
    for u, w in zip(*runs, strict=True):
        assert np.array_equal(u, w, equal_nan=True)
    assert np.isfinite(runs[0][-1]).all()  # the variances were computed


def test_each_point_goes_to_its_nearest_wall_first_of_equals():
    """scans.heights._nearest_wall against the plain formulation (sort by point, then by
    distance, the first of each point; back in wall order), with many exact ties."""
    from scans.heights import _nearest_wall

    rng = np.random.default_rng(4)
    pi = rng.integers(0, 3_000, 20_000)  # the pairs' points, in wall order
    dist = rng.integers(0, 5, 20_000).astype(np.float64)  # ties
    ref = np.lexsort((dist, pi))
    first = np.ones(len(ref), dtype=bool)
    first[1:] = pi[ref][1:] != pi[ref][:-1]
    ref = np.sort(ref[first])
    got = _nearest_wall(pi, dist)
    assert np.array_equal(got, ref)
    assert len(np.unique(pi[got])) == len(got) == len(np.unique(pi))
    assert len(_nearest_wall(pi[:0], dist[:0])) == 0


def test_a_wrong_kept_height_does_not_pull_its_refined_neighbours(sim):
    """A node kept at its local height (a wall towards a missing node) whose height is
    wrong by 0.02 l: only walls between refined nodes enter the joint fit, so its
    neighbours' heights come out as without the error (the wall to it would pull them
    the other way by a fraction of it)."""
    m = solver.demo_mesh()
    V = sim.as_built.vertices
    _, N = _heights(sim, V)
    nb = _neighbours(m)
    missing = 125  # an interior node; its neighbours are kept at their heights
    kept = sorted(nb[missing])
    found = np.ones(len(V), dtype=bool)
    found[missing] = False
    refined_nb = sorted({w for k in kept for w in nb[k]} - set(kept) - {missing})
    assert refined_nb
    outs = []
    for err in (0.0, 0.02 * L):
        pos = V.copy()
        pos[missing] = np.nan
        pos[kept] += err * N[kept]
        out, dh, _, _ = refine_heights(
            m, sim.points, pos, N, found, delta=strip_width(m) / 2, length=L
        )
        np.testing.assert_array_equal(dh[kept], 0.0)  # kept at their local heights
        outs.append(_heights(sim, out)[0])
    # the refined neighbours of the wrong nodes do not move with the error
    shift = np.abs(outs[1][refined_nb] - outs[0][refined_nb]) / L
    assert shift.max() < 1e-9, shift.max()
    # and they are refined at all (their height came out of the fit)
    assert np.isfinite(outs[0][refined_nb]).all()
