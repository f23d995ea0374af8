"""Pass/fail per edge, star and node (scans.tolerance), on as-built nodes with known deviations.

No scan is needed: the measure stage takes any recovered nodes, so the as-built
nodes are given exactly and the expected verdicts are computed here from first
principles (edge lengths by ``np.linalg.norm``, star diameters by
``solver.check`` of the as-built mesh).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import solver
from scans.asbuilt import measure
from scans.errors import ScanError
from scans.model import strip_model
from scans.nodes import NodeFit
from scans.report import dumps
from scans.tolerance import (
    DEFAULT_TOLERANCE,
    PAPER_QUAD_STD,
    SIGMAS,
    check_tolerance,
    evaluate,
    parse_tolerance,
)

L = 10.0


def _design() -> solver.CMesh:
    """A K-net: every edge exactly L, every star on a sphere of one radius (Def. 2.3)."""
    return solver.knet(10, 12, length=L)


def _fit(mesh: solver.CMesh, V: np.ndarray, found: np.ndarray | None = None) -> NodeFit:
    n = mesh.n_vertices
    ok = np.ones(n, dtype=bool) if found is None else found
    P = np.where(ok[:, None], V, np.nan)
    N = np.where(ok[:, None], np.asarray(mesh.normals), np.nan)
    return NodeFit(P, N, ok, ok.astype(float), np.full(n, 4), np.full(n, 100), np.zeros(n),
                   np.ones(n), ["" if f else "hole" for f in ok])  # fmt: skip


def _perturbed(mesh: solver.CMesh) -> tuple[np.ndarray, list[int], list[int]]:
    """Node positions with three nodes moved along the surface (edge lengths change) and two
    moved along their normal (sphericity changes); returns V and the moved nodes."""
    V = mesh.vertices.copy()
    N = np.asarray(mesh.normals)
    E = mesh.edges
    along = [9, 30, 44]
    for v in along:
        w = E[E[:, 0] == v, 1][0] if (E[:, 0] == v).any() else E[E[:, 1] == v, 0][0]
        V[v] += 0.1 * L * (V[w] - V[v]) / np.linalg.norm(V[w] - V[v])
    iv = mesh.interior_vertices
    normal = [int(iv[len(iv) // 3]), int(iv[2 * len(iv) // 3])]
    for v in normal:
        V[v] += 0.08 * L * N[v]
    return V, along, normal


def _expected(mesh: solver.CMesh, V: np.ndarray, tol: tuple[float, float]):
    """Failing edges and stars from first principles, with the margins they have."""
    E = mesh.edges
    lengths = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    lbar = lengths.mean()
    edge_dev = np.abs(lengths - lbar) / lbar
    m = solver.check(mesh.with_vertices(V))
    iv = mesh.interior_vertices
    sph = np.asarray(m.sphericity_rel)
    star_dev = np.abs(sph - sph.mean())
    return edge_dev, iv, star_dev


def test_a_knet_passes_even_a_tight_tolerance():
    mesh = _design()
    meas = measure(strip_model(mesh), _fit(mesh, mesh.vertices))
    t = evaluate(mesh, meas, (1e-9, 1e-9))
    assert t.status == "pass"
    assert len(t.failing_edges) == len(t.failing_nodes) == len(t.failing_stars) == 0
    assert len(t.edges) == len(mesh.edges) and len(t.nodes) == mesh.n_vertices
    assert len(t.stars) == len(mesh.interior_vertices)
    assert t.length == pytest.approx(L, rel=1e-12)
    assert np.abs(t.edge_dev_rel).max() < 1e-12 and np.abs(t.star_dev_rel).max() < 1e-12


def test_failing_items_are_exactly_those_perturbed_beyond_the_tolerance():
    mesh = _design()
    V, along, normal = _perturbed(mesh)
    tol = (0.05, 0.055)
    edge_dev, iv, star_dev = _expected(mesh, V, tol)
    # the construction leaves every item clearly on one side of its tolerance
    assert np.all((edge_dev > 1.2 * tol[0]) | (edge_dev < 0.8 * tol[0]))
    assert np.all((star_dev > 1.2 * tol[1]) | (star_dev < 0.8 * tol[1]))
    want_edges = np.flatnonzero(edge_dev > tol[0])
    want_stars = np.sort(iv[star_dev > tol[1]])
    # the moved nodes' edges fail, and only edges touching a moved node
    E = mesh.edges
    assert len(want_edges) >= len(along)
    assert np.isin(E[want_edges], along).any(axis=1).all()
    np.testing.assert_array_equal(want_stars, sorted(normal))  # their neighbours' stars pass
    t = evaluate(mesh, measure(strip_model(mesh), _fit(mesh, V)), tol)
    np.testing.assert_array_equal(t.failing_edges, want_edges)
    np.testing.assert_array_equal(t.failing_stars, want_stars)
    # a node fails exactly when its star or one of its edges fails
    want_nodes = np.union1d(E[want_edges].ravel(), want_stars)
    np.testing.assert_array_equal(t.failing_nodes, want_nodes)
    assert t.status == "fail"
    # the worst edge and star are listed first, with their values in mm and relative to l
    we, ws = t.worst_edges(), t.worst_stars()
    assert we[0]["dev_rel"] == pytest.approx(np.sign(we[0]["dev_rel"]) * edge_dev.max(), rel=1e-9)
    assert we[0]["dev"] == pytest.approx(we[0]["dev_rel"] * t.length, rel=1e-12)
    assert abs(ws[0]["dev_rel"]) == pytest.approx(star_dev.max(), rel=1e-9)
    assert len(we) == len(ws) == 20 and not we[0]["pass"]
    wn = t.worst_nodes()
    assert [r["ratio"] for r in wn] == sorted((r["ratio"] for r in wn), reverse=True)
    assert wn[0]["ratio"] == pytest.approx(
        max(edge_dev.max() / tol[0], star_dev.max() / tol[1]), rel=1e-9
    )


def test_missing_nodes_are_neither_passed_nor_failed():
    mesh = _design()
    V, along, _ = _perturbed(mesh)
    v = along[1]  # an interior node whose edges fail when it is seen
    nb = mesh.stars[v]
    assert v in mesh.interior_vertices and np.isin(nb, mesh.interior_vertices).all()
    found = np.ones(mesh.n_vertices, dtype=bool)
    found[v] = False
    t = evaluate(mesh, measure(strip_model(mesh), _fit(mesh, V, found)), (0.05, 0.055))
    d = t.to_dict()
    assert v not in d["failing"]["nodes"] and v not in t.nodes
    E = mesh.edges
    incident = np.flatnonzero((E == v).any(axis=1))
    assert not np.isin(incident, t.edges).any() and not np.isin(incident, t.failing_edges).any()
    # its 4 edges, its node, and the stars of it and of its 4 interior neighbours
    assert d["unchecked"] == {"edges": 4, "nodes": 1, "stars": 5}
    assert d["checked"]["edges"] == len(E) - 4


def test_report_key_layout_and_strict_json():
    mesh = _design()
    V, _, _ = _perturbed(mesh)
    t = evaluate(mesh, measure(strip_model(mesh), _fit(mesh, V)))
    # no NaN inside (a boundary node has no star: None), so two equal reports compare equal
    d = json.loads(json.dumps(t.to_dict(), allow_nan=False))
    assert d == json.loads(dumps(t.to_dict()))
    assert any(r["star_dev_rel"] is None for r in t.node_rows().values())
    assert {"edge_rel", "sphericity_rel", "status", "failing"} <= set(d)
    assert (d["edge_rel"], d["sphericity_rel"]) == DEFAULT_TOLERANCE
    assert d["status"] in ("pass", "fail") and set(d["failing"]) == {"edges", "nodes", "stars"}
    assert all(isinstance(i, int) for ids in d["failing"].values() for i in ids)
    assert d["edge_mm"] == pytest.approx(DEFAULT_TOLERANCE[0] * d["length"])
    assert "5 standard deviations" in d["source"]
    assert len(d["worst"]["edges"]) == 20 and set(d["worst"]["edges"][0]) == {
        "edge", "v0", "v1", "length", "dev", "dev_rel", "pass",
    }  # fmt: skip


def test_the_defaults_are_five_of_the_papers_quad_standard_deviations():
    # §6.2: edge length std 0.009 l, sphericity std 0.006 l (quad model)
    assert PAPER_QUAD_STD == (0.009, 0.006)
    assert DEFAULT_TOLERANCE == pytest.approx(tuple(SIGMAS * s for s in PAPER_QUAD_STD))


@pytest.mark.parametrize("text", ["", "0.1", "a,b", "0.1,0.2,0.3", "0,0.1", "-1,0.1", "nan,1",
                                  "inf,1", "0.1;0.2"])  # fmt: skip
def test_bad_tolerances_are_refused(text):
    with pytest.raises(ScanError, match="tolerance"):
        parse_tolerance(text)


def test_tolerance_values():
    assert parse_tolerance("0.02,0.015") == (0.02, 0.015)
    assert parse_tolerance(" 1e-2 , 3e-2 ") == (0.01, 0.03)
    with pytest.raises(ScanError, match="two numbers"):
        check_tolerance(0.1)


def test_analyze_checks_the_tolerance_before_reading_anything(tmp_path):
    from scans import analyze

    with pytest.raises(ScanError, match="edge_rel"):
        analyze(tmp_path / "no-such-scan.ply", tmp_path / "no-such-design.ply", tolerance=(0, 1))
