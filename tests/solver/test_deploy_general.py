"""The general continuation (§2.1 energies, no pins) against closed forms and the exact path."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver import CMesh
from solver.deploy import DeploymentError, deployment_path
from solver.deploy_continuation import TwistTarget
from solver.deploy_exact import kabsch
from solver.deploy_general import LinkTarget, TwistFree, link_distances2
from solver.energies import link_pairs
from solver.geometry import edge_lengths
from solver.kinematics import hinge_angles, strip_neighbours
from solver.lm import build_problem


def _fd_check(prob: object, seed: int = 1) -> None:
    """Analytic Jacobian of every residual block against central differences."""
    rng = np.random.default_rng(seed)
    x = prob.vars.x0 + rng.normal(size=prob.vars.size) * 1e-2  # type: ignore[attr-defined]
    n = prob.vars.size  # type: ignore[attr-defined]
    for res in prob.residuals:  # type: ignore[attr-defined]
        _, J = res.sparse(x, n)
        Jd = J.toarray()
        cols = np.unique(res.cols[res.cols >= 0])
        for c in cols:
            xp, xm = x.copy(), x.copy()
            xp[c] += 1e-6
            xm[c] -= 1e-6
            fd = (res.evaluate(xp)[0] - res.evaluate(xm)[0]) / 2e-6
            np.testing.assert_allclose(Jd[:, c], fd, rtol=1e-6, atol=1e-7, err_msg=res.name)
        assert not np.any(Jd[:, np.setdiff1d(np.arange(n), cols)])


def _cut_corner(m: CMesh, k: int = 2) -> CMesh:
    """``m`` without the faces within ``k`` lattice steps of one corner (an irregular boundary)."""
    lat = np.asarray(m.lattice)
    corner = (lat.sum(axis=1) < k).nonzero()[0]
    keep = ~np.isin(m.faces, corner).any(axis=1)
    used = np.unique(m.faces[keep])
    remap = np.full(m.n_vertices, -1)
    remap[used] = np.arange(len(used))
    return CMesh(m.vertices[used], remap[m.faces[keep]], np.asarray(m.normals)[used], m.units)


def _gap(a: CMesh, b: CMesh) -> float:
    Rm, c = kabsch(a.vertices, b.vertices)
    return float(np.max(np.linalg.norm(a.vertices @ Rm.T + c - b.vertices, axis=1)))


@pytest.fixture(scope="module")
def solved_offset() -> CMesh:
    """A perturbed K-net offset with one corner cut off, solved back by LM (not exact)."""
    m = _cut_corner(solver.demo_mesh(7, 6), 3)
    rng = np.random.default_rng(3)
    ell = float(edge_lengths(m.vertices, m.edges).mean())
    V = m.vertices + rng.normal(size=m.vertices.shape) * 1e-3 * ell
    res = solver.solve(m.with_vertices(V), fix_length=ell)
    assert res.success
    return res.mesh


def test_jacobians_of_the_deployment_terms() -> None:
    rng = np.random.default_rng(0)
    m = solver.demo_mesh(5, 4)
    m = m.with_vertices(m.vertices + rng.normal(size=m.vertices.shape))
    m = m.with_normals(np.asarray(m.normals) + 0.05 * rng.normal(size=m.vertices.shape))
    targets = link_distances2(m) * (1 + 0.1 * rng.random(len(link_pairs(m))))
    terms = [TwistFree(), TwistTarget(values=0.01), LinkTarget(1.0, values=targets)]
    _fd_check(build_problem(m, terms))


def test_twist_free_is_eq_2_as_a_vector() -> None:
    # |(n(v) - n(w)) x (v - w)| is the twist of Eq. (2): zero on the collapsed state
    m = solver.demo_mesh(5, 4)
    c = solver.collapsed_state(m)
    prob = build_problem(c, [TwistFree()])
    r, _ = prob.residuals[0].evaluate(prob.vars.x0)
    assert np.abs(r).max() < 1e-12
    prob = build_problem(m, [TwistFree()])
    r, _ = prob.residuals[0].evaluate(prob.vars.x0)
    tw = np.linalg.norm(r.reshape(-1, 3), axis=1) * prob.scale  # positions back in mm
    assert tw == pytest.approx(
        solver.geometry.twist(m.vertices, np.asarray(m.normals), m.edges), rel=1e-12
    )


def test_general_path_of_an_irregular_solver_made_offset(solved_offset: CMesh) -> None:
    m = solved_offset
    P = deployment_path(m, 9)  # auto: not exact, no Cauchy cross -> general
    assert P.method == "continuation" and P.route == "general" and P.collapse == "circle"
    assert P.max_violation < 1e-9
    ell = P.edge_length
    assert np.abs(P.frames[-1].vertices - m.vertices).max() < 1e-6 * ell
    # twist uniform per frame (Prop. 3.2) and t times the deployed value on the way down
    tw = P.twist
    assert np.ptp(tw, axis=1).max() < 1e-9 * ell
    u = np.clip((P.t - 0.5) / 0.5, 0.0, 1.0)
    assert tw.mean(axis=1) == pytest.approx(u * tw[-1].mean(), abs=1e-9 * ell)
    # twist-free frame of an offset: every vertex on one sphere of radius R, normals radial
    flat = P.frames[4]
    assert P.t[4] == 0.5
    V, N = flat.vertices, np.asarray(flat.normals)
    assert P.radius is not None
    centres = np.vstack([V + P.radius * N, V - P.radius * N])
    spread = min(np.ptp(centres[: len(V)], axis=0).max(), np.ptp(centres[len(V) :], axis=0).max())
    assert spread < 1e-8 * ell
    # the last folded frame approaches M' (linear in the fold parameter)
    assert P.fold_gap is not None and P.fold_gap < 3.0


def test_general_path_of_a_knet_against_the_exact_family() -> None:
    m = solver.knet(8, 7, length=20.0, step=0.1, angle=80.0, turning_u=3.0, turning_v=-2.0)
    E = deployment_path(m, 9, "exact")
    G = deployment_path(m, 9, "general")
    assert G.route == "general" and G.max_violation < 1e-9
    # the same end states: the input and the collapsed state of Fig. 5 (straight, lattice)
    assert np.abs(G.frames[-1].vertices - m.vertices).max() < 1e-9 * 20.0
    assert _gap(E.frames[0], G.frames[0]) < 1e-9 * 20.0
    # the twist-free frame is a flat rhombic grid (Fig. 4 left): one normal, a plane
    flat = G.frames[4]
    N = np.asarray(flat.normals)
    assert np.abs(N - N[0]).max() < 1e-9
    assert np.abs((flat.vertices - flat.vertices[0]) @ N[0]).max() < 1e-8 * 20.0
    # on the way, the fold gap shrinks linearly in the fold parameter (frame 1 at s = 1/4)
    g2 = _gap(E.frames[0], G.frames[2]) / 20.0
    assert G.fold_gap is not None and G.fold_gap == pytest.approx(g2 / 2, rel=0.2)


def test_hinges_never_pass_the_flat_position(solved_offset: CMesh) -> None:
    P = deployment_path(solved_offset, 9, "general")
    nb = strip_neighbours(solved_offset)
    H = np.stack([hinge_angles(f.vertices, np.asarray(f.normals), nb) for f in P.frames[1:]])
    H = H[:, np.isfinite(H).all(axis=0)]
    assert np.all(np.sign(np.sin(H)) == np.sign(np.sin(H[-1])))


def test_hex_deploys_onto_its_circle() -> None:
    # Fig. 14: a hex C-mesh (from an offset K-net) collapses onto a circular strip
    h = solver.brickwall(solver.demo_mesh(8, 7))
    P = deployment_path(h, 6)
    assert P.route == "general" and P.collapse == "circle" and P.max_violation < 1e-9
    assert P.radius is not None
    V = P.frames[0].vertices
    centre = V.mean(axis=0)  # the nodes fill an arc: fit its circle in the plane
    normal = np.linalg.svd(V - centre)[2][2]
    assert np.abs((V - centre) @ normal).max() < 1e-9 * P.edge_length
    assert np.abs(np.linalg.norm(V - V.mean(axis=0), axis=1)).max() < 2 * P.radius
    assert np.abs(P.frames[-1].vertices - h.vertices).max() < 1e-6 * P.edge_length


def test_the_demo_hex_deploys() -> None:
    # brickwall(demo) stopped just above zero twist (t = 0.55 at 12 frames) while E_stiff to
    # the previous frame acted in each untwisting solve; without it the path reaches M'
    h = solver.brickwall(solver.demo_mesh())
    P = deployment_path(h, 12, "general")
    assert P.route == "general" and P.collapse == "circle" and P.max_violation < 1e-9
    assert np.abs(P.frames[-1].vertices - h.vertices).max() < 1e-6 * P.edge_length
    tw = np.asarray(P.twist)
    assert np.abs(tw[6]).max() < 1e-9 * P.edge_length  # the twist-free frame (t = 6/11)


def test_the_demo_hex_untwists_with_small_steps_and_names_the_closing_hinge() -> None:
    # with 30 frames the untwisting succeeds too (it stopped at t = 0.62 with E_stiff); the
    # fold then closes boundary node 1 to 180 deg before t = 0, and the error says so
    import solver.deploy_general as dg

    h = solver.brickwall(solver.demo_mesh())
    with pytest.raises(DeploymentError) as err:
        deployment_path(h, 30, "general")
    msg = str(err.value)
    t = float(msg.split("t = ")[1].split()[0])
    assert t < dg.T_FLAT  # in the fold, after the twist-free frame
    assert "node 1 would fold flat" in msg and "before the collapsed state" in msg


def test_a_frame_that_cannot_be_solved_names_t_and_why(
    solved_offset: CMesh, monkeypatch: pytest.MonkeyPatch
) -> None:
    import solver.deploy_general as dg

    monkeypatch.setattr(dg, "MAX_ITER", 1)
    with pytest.raises(DeploymentError, match=r"t = 0\.\d{4}.*last: the maximum number"):
        deployment_path(solved_offset, 5, "general")
