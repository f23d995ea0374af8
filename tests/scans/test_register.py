"""Robust registration (issue #17 item 4, #14 failure path 7): clutter, small models, coverage.

Known truth: :func:`scans.simulate.simulate` gives the rigid motion it applied,
so the registered as-built nodes must land on themselves; its clutter points
carry random colours while wall points are all one colour, which tells the
outliers apart for the filter's tests.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import solver
from scans import stages
from scans.analysis import analyze
from scans.model import sample_walls, strip_model
from scans.outliers import density_filter
from scans.register import _coverage
from scans.simulate import simulate

WALL_COLOR = np.array([0.92, 0.92, 0.88])


def _is_clutter(sim) -> np.ndarray:
    return np.abs(sim.colors - WALL_COLOR).sum(axis=1) > 1e-9


def _pose_error(reg, sim) -> float:
    """Mean distance (mm) of the as-built nodes carried scan-ward by the truth and back by
    the registration, from where they started."""
    M = reg.transform @ sim.transform
    V = sim.as_built.vertices
    return float(np.linalg.norm(V @ M[:3, :3].T + M[:3, 3] - V, axis=1).mean())


def _register(mesh: solver.CMesh, *, seed: int, **kw):
    sim = simulate(mesh, seed=seed, **kw)
    loaded = stages.load(sim.points, mesh, units=sim.units, seed=seed)
    return sim, loaded, stages.register(loaded, seed=seed, seeds=1)


def test_the_density_filter_keeps_the_walls_and_drops_the_clutter():
    sim = simulate(solver.demo_mesh(rows=12, cols=10), seed=3, points=60_000, outliers=0.3)
    clutter = _is_clutter(sim)
    f = density_filter(sim.points)
    keep = np.zeros(len(sim.points), dtype=bool)
    keep[f.kept] = True
    assert keep[~clutter].mean() >= 0.999
    assert keep[clutter].mean() <= 0.1


def test_the_density_filter_adapts_to_the_scan_density():
    """Four times the points on the same walls: the spacing and voxel halve (2D density)."""
    m = solver.demo_mesh(rows=12, cols=10)
    sizes = []
    for n in (30_000, 120_000):
        sim = simulate(m, seed=4, points=n, outliers=0.2, motion=False)
        sizes.append(density_filter(sim.points).voxel)
    assert sizes[0] / sizes[1] == pytest.approx(2.0, rel=0.15)


@pytest.mark.parametrize(("outliers", "kind", "seed"), [(0.2, "quad", 0), (0.3, "hex", 1)])
def test_clutter_does_not_refuse_a_correct_scan(outliers, kind, seed):
    """Registered, on the true pose, and not taken for another design (quad and brick wall)."""
    m = solver.demo_mesh(rows=12, cols=10)
    if kind == "hex":
        m = solver.brickwall(m)
    sim, loaded, reg = _register(m, seed=seed, points=40_000, outliers=outliers)
    assert reg.fitness >= 0.9
    assert _pose_error(reg, sim) <= 0.05 * loaded.model.length
    assert reg.mismatch is not None and not reg.mismatch.warned


@pytest.mark.parametrize(
    ("rows", "cols", "seed"), [(6, 5, 0), pytest.param(8, 6, 0, marks=pytest.mark.slow)]
)
def test_small_models_register(rows, cols, seed):
    m = solver.demo_mesh(rows=rows, cols=cols)
    sim, loaded, reg = _register(m, seed=seed, points=50_000)
    assert reg.fitness >= 0.9
    assert _pose_error(reg, sim) <= 0.05 * loaded.model.length


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_a_small_knet_registers_on_its_own_simulated_scan(seed):
    """#14 failure path 7: a 4 x 4 K-net's own scan (the simulator's defaults) said
    'does not match ... fitness 0.000'."""
    k = solver.knet(4, 4)
    sim, loaded, reg = _register(k, seed=seed)
    assert reg.fitness >= 0.9
    assert reg.mismatch is not None and not reg.mismatch.mismatched
    # symmetric: a flipped pose fits as well, so judge the pose by the walls, not the labels
    T = reg.transform @ sim.transform
    model = loaded.model
    P, _, _ = sample_walls(sim.as_built, 5_000, np.random.default_rng(0), delta=model.delta)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(loaded.wall_points).query(P @ T[:3, :3].T + T[:3, 3])
    assert np.median(d) <= 0.05 * model.length


def test_scan_analyze_of_a_small_knet_exits_0(tmp_path, capsys):
    """#14 failure path 7 as the user met it: `fabkit scan simulate` of a 4 x 4 K-net, then
    `fabkit scan analyze` (no holes: with a hole at a boundary node no closed star may be
    left to measure, which is the measure stage's limit, not the registration's)."""
    fabkit_cli = pytest.importorskip("fabkit.cli")
    design = tmp_path / "knet.cmesh.json"
    solver.write(solver.knet(4, 4), design)
    scan = tmp_path / "scan.ply"
    assert fabkit_cli.main(["-q", "scan", "simulate", str(design), "-o", str(scan),
                            "--holes", "0", "--points", "60000"]) == 0  # fmt: skip
    out = tmp_path / "out"
    assert fabkit_cli.main(["-q", "scan", "analyze", str(scan), str(design), "--out",
                            str(out)]) == 0  # fmt: skip
    capsys.readouterr()
    r = json.loads((out / "report.json").read_text())
    assert r["status"] in ("ok", "ambiguous")  # the 4 x 4 K-net is symmetric
    assert r["registration"]["fitness"] >= 0.9
    assert r["nodes"]["found"] == 16


def test_the_coverage_of_a_sparse_scan_of_a_large_model():
    """A fully scanned 40 x 30 model with 100 000 points (the fine ICP's cap) is covered:
    the fixed radius 0.05 l counted about half of it."""
    m = solver.demo_mesh(rows=40, cols=30)
    model = strip_model(m)
    L = model.length
    rng = np.random.default_rng(0)
    Q, _, _ = sample_walls(m, 100_000, rng, delta=model.delta, normals=model.normals)
    D, _, _ = sample_walls(m, 200_000, rng, delta=model.delta, normals=model.normals)
    cov, r = _coverage(Q, D, 0.05 * L, L)
    assert cov >= 0.95 and 0.05 * L < r <= 0.15 * L
    # half of the walls scanned: half covered
    half = Q[Q[:, 0] < np.median(D[:, 0])]
    assert _coverage(half, D, 0.05 * L, L)[0] == pytest.approx(0.5, abs=0.06)


def test_a_brick_wall_scan_against_its_quad_design_is_a_mismatch(tmp_path):
    """The report is written (the user sees why) and says status 'mismatch'."""
    q = solver.demo_mesh(rows=12, cols=10)
    sim = simulate(solver.brickwall(q), seed=2, points=40_000, edge_std=0.035,
                   sphericity_std=0.005)  # fmt: skip
    rep = analyze(sim.points, q, units=sim.units, seeds=1)
    r = rep.to_dict()
    assert r["status"] == "mismatch"
    mm = r["registration"]["mismatch"]
    assert mm["design_unsupported"] > mm["limit"][0]
    assert any("differ" in w for w in r["warnings"])
    rep.write(tmp_path / "out")
    assert json.loads((tmp_path / "out" / "report.json").read_text())["status"] == "mismatch"


@pytest.mark.slow
@pytest.mark.parametrize("outliers", [0.2, 0.3])
def test_clutter_sweep_ten_seeds(outliers):
    m = solver.demo_mesh(rows=12, cols=10)
    for seed in range(10):
        sim, loaded, reg = _register(m, seed=seed, points=100_000, outliers=outliers)
        assert reg.fitness >= 0.9, seed
        assert _pose_error(reg, sim) <= 0.05 * loaded.model.length, seed


@pytest.mark.slow
def test_the_demo_model_at_100k_points_seed_11_registers():
    m = solver.demo_mesh()
    sim, loaded, reg = _register(m, seed=11, points=100_000)
    assert reg.fitness >= 0.9
    assert _pose_error(reg, sim) <= 0.05 * loaded.model.length
