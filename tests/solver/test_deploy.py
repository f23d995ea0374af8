"""Collapsed states and deployment paths against closed forms (Def. 2.2, Thm 3.1, Prop. 3.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import solver
from solver import CMesh
from solver.collapse import DeployError, require_deployable
from solver.constructions import offset_knet_radius
from solver.deploy import DeploymentError, deployment_path, frame_check
from solver.geometry import edge_cosines, edge_lengths, twist

L = 20.0


def _lattice_k(mesh: CMesh, parallel: bool) -> np.ndarray:
    lat = np.asarray(mesh.lattice)
    return lat[:, 0] + (1 if parallel else -1) * lat[:, 1]


def _offset(step: float = 0.2, d_rel: float = -0.4) -> tuple[CMesh, float, float]:
    """An offset K-net with its closed-form l and R (Thm 3.1)."""
    base = solver.knet(9, 8, length=10.0, step=step, angle=70.0, turning_u=2.0)
    s = 10.0 / math.sin(step)
    d = d_rel * s
    ell = math.sqrt(s**2 * math.sin(step) ** 2 + 4 * d**2 * math.sin(step / 2) ** 2)
    return solver.offset(base, d), ell, offset_knet_radius(s, step, d)


# ------------------------------------------------------------------ collapsed states
def test_collapsed_knet_lies_on_a_line_with_the_lattice_spacing(knet_mesh: CMesh) -> None:
    c = solver.collapsed_state(knet_mesh)
    V, N = c.vertices, np.asarray(c.normals)
    assert np.abs(V[:, 1:]).max() < 1e-12  # on the x axis
    # Fig. 5: node (i, j) at l (i +- j) along the line
    for parallel in (True, False):
        k = _lattice_k(knet_mesh, parallel)
        x = V[:, 0] - V[:, 0].min()
        if np.allclose(x, L * (k - k.min()), atol=1e-9) or np.allclose(
            x, L * (k.max() - k), atol=1e-9
        ):
            break
    else:
        pytest.fail("collapsed nodes are not at l (i + j) or l (i - j)")
    # hinges orthogonal to the line, in the plane; l and gamma = 90 deg kept
    assert np.abs(N - [0.0, 1.0, 0.0]).max() < 1e-15
    assert np.abs(edge_lengths(V, c.edges) - L).max() < 1e-12
    assert np.abs(np.concatenate(edge_cosines(V, N, c.edges))).max() < 1e-15
    assert np.abs(twist(V, N, c.edges)).max() < 1e-12


def test_collapsed_offset_lies_on_a_circle_of_radius_r_with_chord_l() -> None:
    mesh, ell, R = _offset()
    c = solver.collapsed_state(mesh)
    V, N = c.vertices, np.asarray(c.normals)
    assert np.abs(V[:, 2]).max() < 1e-12 and np.abs(N[:, 2]).max() < 1e-15
    assert np.abs(np.linalg.norm(V, axis=1) - R).max() < 1e-9 * R
    assert np.abs(edge_lengths(V, c.edges) - ell).max() < 1e-10 * ell
    # hinges radial: n parallel to v; same gamma as the input (Eq. 1)
    assert np.abs(np.cross(N, V / R)).max() < 1e-12
    cin = np.concatenate(edge_cosines(mesh.vertices, np.asarray(mesh.normals), mesh.edges))
    cout = np.concatenate(edge_cosines(V, N, c.edges))
    assert np.abs(cout - cin.mean()).max() < 1e-12
    assert abs(abs(cin.mean()) - ell / (2 * R)) < 1e-12
    assert np.abs(twist(V, N, c.edges)).max() < 1e-9


def test_collapsed_hex_brickwall_keeps_lengths_and_angles(demo: CMesh) -> None:
    hexm = solver.brickwall(demo)
    dep = require_deployable(hexm)
    c = solver.collapsed_state(hexm)
    assert np.abs(c.vertices[:, 2]).max() < 1e-12
    R = dep.radius
    assert R is not None
    assert np.abs(np.linalg.norm(c.vertices, axis=1) - R).max() < 1e-9 * R
    assert frame_check(c, dep).violation < 1e-12


# ------------------------------------------------------------------ exact paths
def test_knet_path_twist_is_2l_sin_half_a_and_uniform(knet_mesh: CMesh) -> None:
    P = deployment_path(knet_mesh, 24)
    assert P.method == "exact" and P.collapse == "straight"
    assert P.max_violation < 1e-12
    E = knet_mesh.edges
    for f, tw in zip(P.frames, P.twist, strict=True):
        Nf = np.asarray(f.normals)
        a = np.arctan2(
            np.linalg.norm(np.cross(Nf[E[:, 0]], Nf[E[:, 1]]), axis=1),
            np.einsum("ij,ij->i", Nf[E[:, 0]], Nf[E[:, 1]]),
        )
        assert np.abs(tw - 2 * L * np.sin(a / 2)).max() < 1e-12 * L  # Prop. 3.2
        assert (tw.max() - tw.min()) < 1e-12 * L
    # from no twist (collapsed and flat) up to the input's spherical step a = 0.1
    assert P.twist[0].max() < 1e-12
    assert abs(P.twist[-1].mean() - 2 * L * math.sin(0.05)) < 1e-12 * L
    assert np.abs(P.frames[-1].vertices - knet_mesh.vertices).max() < 1e-9 * L


def test_offset_path_keeps_r_and_l() -> None:
    mesh, ell, R = _offset()
    P = deployment_path(mesh, 20)
    assert P.method == "exact" and P.collapse == "circle"
    assert P.radius == pytest.approx(R, rel=1e-12)
    for f in P.frames:
        Lf = edge_lengths(f.vertices, f.edges)
        assert np.abs(Lf - ell).max() < 1e-11 * ell
        c = np.concatenate(edge_cosines(f.vertices, np.asarray(f.normals), f.edges))
        assert np.abs(np.abs(c) - ell / (2 * R)).max() < 1e-11  # R = l / (2 cos gamma)
        assert (np.ptp(twist(f.vertices, np.asarray(f.normals), f.edges))) < 1e-11 * ell
    # the collapsed frame is congruent to the closed-form collapsed state
    flat = solver.collapsed_state(mesh)
    from scipy.spatial.distance import pdist

    assert np.abs(pdist(P.frames[0].vertices) - pdist(flat.vertices)).max() < 1e-9 * ell
    assert np.abs(P.frames[-1].vertices - mesh.vertices).max() < 1e-9 * ell


def test_demo_path_with_turning_angles_and_negative_offset(demo: CMesh) -> None:
    P = deployment_path(demo, 30)
    assert P.method == "exact" and P.max_violation < 1e-12
    H = np.degrees(P.hinge_angles)
    # no hinge folds flat on the way; the collapsed hinges are 0 or 180 degrees
    ok = np.isfinite(H).all(axis=0)
    assert np.all(np.sin(np.radians(H[1:, ok])) * np.sign(np.sin(np.radians(H[-1, ok]))) > 0)
    assert np.abs(np.abs(H[0, ok] - 90.0) - 90.0).max() < 1e-9
    # a hinge may overshoot (the twist-free state has one crossing angle), never undershoot
    for r in P.hinge_table():
        assert r["range_deg"] >= abs(r["angle_deployed_deg"] - r["angle_collapsed_deg"]) - 1e-9


@pytest.mark.parametrize("d", [None, -20.0])
def test_hinge_ranges_are_the_difference_of_the_end_states(d: float | None) -> None:
    m = solver.knet(3, 3, length=10.0, step=0.2, angle=100.0)
    m = m if d is None else solver.offset(m, d)
    P = deployment_path(m, 25)
    for row in P.hinge_table():
        diff = abs(row["angle_deployed_deg"] - row["angle_collapsed_deg"])
        assert row["range_deg"] == pytest.approx(diff, abs=1e-9)


# ------------------------------------------------------------------ continuation
def test_continuation_reproduces_the_exact_offset_path(demo: CMesh) -> None:
    exact = deployment_path(demo, 16, "exact")
    cont = deployment_path(demo, 16, "continuation")
    assert cont.method == "continuation"
    assert cont.max_violation < 1e-9
    for a, b in zip(exact.frames, cont.frames, strict=True):
        assert np.abs(a.vertices - b.vertices).max() < 1e-6 * L
        assert np.abs(np.asarray(a.normals) - np.asarray(b.normals)).max() < 1e-6
    assert np.abs(cont.frames[-1].vertices - demo.vertices).max() < 1e-9 * L
    assert np.all(cont.solve_time_s[1:] > 0)


def test_auto_uses_continuation_for_a_mesh_that_is_not_exact() -> None:
    # a C-mesh within 1e-6 but not to 1e-9 (as measured or exported meshes are)
    rng = np.random.default_rng(7)
    m, ell, _ = _offset(step=0.15)
    noisy = m.with_vertices(m.vertices + rng.normal(size=m.vertices.shape) * 2e-8 * ell)
    with pytest.raises(DeployError, match="not an exact"):
        deployment_path(noisy, 8, "exact")
    P = deployment_path(noisy, 8)
    assert P.method == "continuation"
    assert P.max_violation < 1e-9
    assert np.abs(P.frames[-1].vertices - noisy.vertices).max() < 1e-6 * ell


# ------------------------------------------------------------------ bad inputs
def _generalized_cmesh(n: int = 6) -> CMesh:
    """A cylinder over a planar polyline of varying turning (Thm 3.8, Fig. 10 right)."""
    k = np.arange(-(n - 1), n)
    turn = 0.05 + 0.03 * (k - k.min())
    head = np.concatenate([[0.0], np.cumsum(turn[:-1])])
    c = np.concatenate([[[0.0, 0.0]], np.cumsum(np.stack([np.cos(head), np.sin(head)], 1), 0)])
    # normals: bisectors of the polyline (in its plane), the same angle with all four edges
    d_in = np.diff(c, axis=0)
    tang = np.vstack([d_in[:1], d_in[:-1] + d_in[1:], d_in[-1:]])
    nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    kk = (i - j).ravel() + (n - 1)
    h = 0.7
    V = np.column_stack([c[kk], h * (i + j).ravel()])
    N = np.column_stack([nrm[kk], np.zeros(n * n)])
    from solver.constructions import grid_faces

    return CMesh(V, grid_faces(n, n), N)


def test_generalized_collapse_is_refused_with_thm_3_8() -> None:
    with pytest.raises(DeployError, match="Thm 3.8"):
        solver.collapsed_state(_generalized_cmesh())


def test_not_a_cmesh(knet_mesh: CMesh) -> None:
    V = knet_mesh.vertices.copy()
    V[17] += 0.5
    with pytest.raises(DeployError, match="not a C-mesh"):
        deployment_path(knet_mesh.with_vertices(V))


def test_hex_that_does_not_collapse(demo: CMesh) -> None:
    hexm = solver.brickwall(demo)
    V = hexm.vertices + np.random.default_rng(1).normal(size=hexm.vertices.shape) * 0.3
    with pytest.raises(DeployError, match="hex mesh that does not collapse"):
        solver.collapsed_state(hexm.with_vertices(V))


def test_hex_has_no_exact_family(demo: CMesh) -> None:
    with pytest.raises(DeployError, match="exact families are quad meshes"):
        deployment_path(solver.brickwall(demo), method="exact")


def test_not_simply_connected(knet_mesh: CMesh) -> None:
    F = np.delete(knet_mesh.faces, 40, axis=0)
    with pytest.raises(DeployError, match="not simply connected.*cutting"):
        solver.collapsed_state(CMesh(knet_mesh.vertices, F, knet_mesh.normals))


def test_combinatorial_singularity() -> None:
    # five quads around one vertex (valence 5)
    ang = np.linspace(0, 2 * np.pi, 11)[:-1]
    ring = (
        np.column_stack([np.cos(ang), np.sin(ang), np.zeros(10)])
        * np.where(np.arange(10) % 2, 1.0, 0.8)[:, None]
    )
    V = np.vstack([[0.0, 0.0, 0.0], ring])
    F = [[0, 1 + 2 * q, 1 + (2 * q + 1) % 10, 1 + (2 * q + 2) % 10] for q in range(5)]
    with pytest.raises(DeployError, match="combinatorial singularity.*cutting"):
        solver.collapsed_state(CMesh(V, F, np.tile([0, 0, 1.0], (11, 1))))


def test_several_components(knet_mesh: CMesh) -> None:
    n = knet_mesh.n_vertices
    V = np.vstack([knet_mesh.vertices, knet_mesh.vertices + 1000.0])
    F = np.vstack([knet_mesh.faces, knet_mesh.faces + n])
    N = np.vstack([np.asarray(knet_mesh.normals)] * 2)
    with pytest.raises(DeployError, match="2 separate components"):
        solver.collapsed_state(CMesh(V, F, N))


def test_exact_method_refuses_a_non_rectangular_patch(knet_mesh: CMesh) -> None:
    lat = np.asarray(knet_mesh.lattice)
    corner = int(np.flatnonzero((lat == 0).all(axis=1))[0])
    keep = ~np.isin(knet_mesh.faces, corner).any(axis=1)
    used = np.unique(knet_mesh.faces[keep])
    remap = np.full(knet_mesh.n_vertices, -1)
    remap[used] = np.arange(len(used))
    N = np.asarray(knet_mesh.normals)
    m = CMesh(knet_mesh.vertices[used], remap[knet_mesh.faces[keep]], N[used])
    with pytest.raises(DeployError, match="rectangular"):
        deployment_path(m, method="exact")
    # the continuation takes the general route there (no Cauchy cross to pin)
    P = deployment_path(m, 5, method="continuation")
    assert P.route == "general" and P.max_violation < 1e-9


def test_bad_arguments(knet_mesh: CMesh) -> None:
    with pytest.raises(DeployError, match="frames"):
        deployment_path(knet_mesh, frames=1)
    with pytest.raises(DeployError, match="method"):
        deployment_path(knet_mesh, method="magic")  # type: ignore[arg-type]


def test_continuation_on_a_rectangular_patch_pins_the_cauchy_cross(demo: CMesh) -> None:
    assert deployment_path(demo, 3, "continuation").route == "cauchy"
    assert deployment_path(demo, 4, "exact").route == "family"


def test_a_failing_frame_names_t(demo: CMesh, monkeypatch: pytest.MonkeyPatch) -> None:
    import solver.deploy_continuation as dc

    monkeypatch.setattr(dc, "MAX_ITER", 0)
    with pytest.raises(DeploymentError, match=r"t = 0\.\d{4}"):
        deployment_path(demo, 6, "continuation")
