"""Forked worker processes of the node fits (scans.workers.ForkPool)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import scans.workers as workers
import solver
from scans.model import strip_width
from scans.nodes import recover_nodes
from scans.simulate import simulate


def _span(state: dict[str, int], lo: int, hi: int, scale: int) -> list[int]:
    """A range's items times ``scale``, and the pid that computed them."""
    return [scale * i for i in range(lo, hi)] + [os.getpid()]


def _die_in_worker(state: dict[str, int], lo: int, hi: int) -> list[int]:
    """Kills the worker process it runs in (not the parent)."""
    if os.getpid() != state["parent"]:
        os._exit(3)
    return list(range(lo, hi))


def test_ranges_cover_the_items_in_order_and_run_in_children():
    with workers.ForkPool({"parent": os.getpid()}, 1000, processes=2) as pool:
        spans = pool.ranges()
        parts = list(pool.imap_ranges(_span, (10,)))
    assert spans[0][0] == 0 and spans[-1][1] == 1000
    assert all(a[1] == b[0] for a, b in zip(spans[:-1], spans[1:], strict=True))
    assert [x for p in parts for x in p[:-1]] == [10 * i for i in range(1000)]
    if workers.fork_allowed():
        assert pool.processes == 2
        assert {p[-1] for p in parts} - {os.getpid()}  # computed in the workers


def test_small_jobs_and_forbidden_forks_stay_in_the_parent(monkeypatch):
    with workers.ForkPool({}, workers.MIN_ITEMS - 1, processes=2) as pool:
        assert pool.processes == 1
        parts = list(pool.imap_ranges(_span, (1,)))
    assert {p[-1] for p in parts} == {os.getpid()}
    monkeypatch.setattr(workers, "fork_allowed", lambda: False)
    with workers.ForkPool({}, 10_000, processes=2) as pool:
        assert pool.processes == 1


@pytest.mark.skipif(not workers.fork_allowed(), reason="needs fork")
def test_a_dead_worker_falls_back_to_the_parent(caplog):
    with workers.ForkPool({"parent": os.getpid()}, 1000, processes=2) as pool:
        parts = list(pool.imap_ranges(_die_in_worker, ()))
    assert [x for p in parts for x in p] == list(range(1000))
    assert "worker process died" in caplog.text
    assert not workers._STATE  # the inherited state is released


@pytest.mark.skipif(not workers.fork_allowed(), reason="needs fork")
def test_node_fits_are_the_same_in_worker_processes(monkeypatch):
    """The nodes are independent within a pass: any number of processes gives the same
    fits, bit for bit (every array of the NodeFit, the reasons of the missing nodes)."""
    mesh = solver.demo_mesh()
    sim = simulate(mesh, seed=5, points=40_000, units="mm", motion=False)
    monkeypatch.setattr(workers, "MIN_ITEMS", 1)
    kw = {"delta": strip_width(mesh) / 2, "length": 20.0}
    one = recover_nodes(mesh, mesh.normals, sim.points, processes=1, **kw)
    two = recover_nodes(mesh, mesh.normals, sim.points, processes=2, **kw)
    assert one.found.sum() > 0.9 * mesh.n_vertices
    assert one.reason == two.reason
    for name in ("positions", "directions", "found", "confidence", "walls", "points",
                 "residual", "extent", "covariance"):  # fmt: skip
        assert np.array_equal(getattr(one, name), getattr(two, name), equal_nan=True), name


def test_open3d_threads_give_the_same_features_and_distances_and_restore_the_count(monkeypatch):
    """FPFH features, normals and closest-point distances do not depend on the thread
    count the analysis lends them (scans.workers.spare_threads, open3d_threads)."""
    import open3d as o3d

    import scans.model
    import scans.register
    from scans.model import mesh_normals, signed_distances
    from scans.register import _cloud, _fpfh

    mesh = solver.demo_mesh(6, 5).to_units("mm")
    sc = simulate(mesh, seed=3, points=20_000)
    before = o3d.utility.get_max_threads()
    out = []
    for n in (1, 2):
        monkeypatch.setattr(scans.model, "spare_threads", lambda n=n: n)
        monkeypatch.setattr(scans.register, "spare_threads", lambda n=n: n)
        with workers.open3d_threads(n):
            assert o3d.utility.get_max_threads() == n
        assert o3d.utility.get_max_threads() == before
        pc = _cloud(sc.points)
        f = _fpfh(pc, 2.0, np.arange(0, len(sc.points), 3))
        d = signed_distances(mesh, mesh_normals(mesh), 5.0, "walls", sc.points)
        assert o3d.utility.get_max_threads() == before
        out.append((np.asarray(f.data).copy(), np.asarray(pc.normals).copy(), d))
    for a, b in zip(out[0], out[1], strict=True):
        assert np.array_equal(a, b)
    assert np.isfinite(out[0][2]).all() and np.abs(out[0][2]).max() > 0
