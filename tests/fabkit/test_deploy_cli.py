"""``fabkit deploy``: files, animation readers, the strain report and bad inputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import solver
from fabkit.cli import main
from fabkit.deployment import strain_report
from fabkit.errors import FabricationError
from fabkit.materials import PRESETS, Material, parse_material, torque
from solver import CMesh

FILES = [
    "collapsed.cmesh.json",
    "strips-deployed.ply",
    "strips-collapsed.ply",
    "deploy.mp4",
    "deploy.gif",
    "deploy.glb",
    "deploy.png",
    "deploy.json",
]


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def demo_file(tmp_path: Path, demo: CMesh) -> Path:
    return solver.write(demo, tmp_path / "demo.cmesh.json")


# --------------------------------------------------------------- strain report
def test_torsion_of_a_strip_of_known_twist() -> None:
    # Amsler K-net: the centre row and column are straight lines (no bending); the
    # normals turn by a = 0.1 rad over every edge of length l = 20 mm
    a, ell = 0.1, 20.0
    mesh = solver.knet(9, 9, length=ell, step=a, angle=90.0)
    P = solver.deployment_path(mesh, 8)
    mat = Material("test", 0.5, 2000.0, 800.0, 100.0)
    b = 10.0
    rep = strain_report(P, mat, b)
    lat = np.asarray(mesh.lattice)
    centre = [s for s in mesh.strips if len(set(lat[s.vertices, 1 - s.family].tolist())) == 1]
    centre = [s for s in centre if lat[s.vertices[0], 1 - s.family] == 4]
    assert len(centre) == 2
    # hand formula: T = G J theta' with J = b t^3 / 3, tau = 3 T / (b t^2)
    theta = a / ell
    T = 800.0 * (b * 0.5**3 / 3) * theta
    tau = 3 * T / (b * 0.5**2)
    assert torque(mat, b, theta) == pytest.approx(T, rel=1e-12)
    assert tau == pytest.approx(2.0, rel=1e-12)  # = G t theta'
    for s in centre:
        r = rep[s.id]
        assert r.max_twist_rate == pytest.approx(theta, rel=1e-12)
        assert r.max_torsion == pytest.approx(tau, rel=1e-12)
        assert r.max_bending == pytest.approx(0.0, abs=1e-9)
        assert r.max_stress == pytest.approx(math.sqrt(3) * tau, rel=1e-9)  # von Mises
        assert r.worst_frame == len(P.frames) - 1 and r.ok
        # Eq. (2) / l^2 = 2 sin(a/2) / l
        assert r.twist_per_length == pytest.approx(2 * math.sin(a / 2) / ell, rel=1e-12)


def test_materials() -> None:
    assert parse_material("paper") is PRESETS["paper"]
    assert parse_material("PP").thickness == 0.8
    assert parse_material("plywood").tau_allow == 5.5
    m = parse_material("0.5, 2000, 800, 30")
    assert (m.thickness, m.youngs_modulus, m.shear_modulus, m.allowable) == (0.5, 2000, 800, 30)
    assert m.tau_allow == pytest.approx(30 / math.sqrt(3))
    for bad in ("steel", "1,2,3", "0,1,1,1", "a,b,c,d"):
        with pytest.raises(FabricationError):
            parse_material(bad)


# --------------------------------------------------------------- the command
def test_deploy_writes_every_file(
    demo_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code, stdout, _ = run(
        ["deploy", str(demo_file), "--out", str(out), "--frames", "12", "--json",
         "--material", "paper"],
        capsys,
    )  # fmt: skip
    assert code == 0
    doc = json.loads(stdout)
    for key in ("units", "method", "collapse", "edge_length", "radius", "frames", "t",
                "max_violation", "twist", "hinges", "strips", "material"):  # fmt: skip
        assert key in doc
    assert doc["method"] == "exact" and doc["collapse"] == "circle" and doc["frames"] == 12
    assert doc["units"] == "mm" and doc["edge_length"] == pytest.approx(20.0)
    assert doc["max_violation"] < 1e-12 and set(doc["twist"]) >= {"deployed", "per_frame"}
    assert set(doc["hinges"][0]) >= {"node", "angle_collapsed_deg", "angle_deployed_deg",
                                     "range_deg"}  # fmt: skip
    assert set(doc["strips"][0]) >= {"id", "family", "twist_per_length", "max_stress", "ok"}
    assert doc["material"]["thickness"] == 0.3
    for name in FILES:
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        f"F{k:04d}.cmesh.json" for k in range(12)
    ]
    assert json.loads((out / "deploy.json").read_text()) == doc
    # the frames are C-meshes; the last one is the input
    last = solver.read(out / "frames" / "F0011.cmesh.json")
    assert np.abs(last.vertices - solver.read(demo_file).vertices).max() < 1e-9
    assert solver.read(out / "collapsed.cmesh.json").metadata["collapse"]["kind"] == "circle"


def test_animation_files_open_in_their_readers(
    demo_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2
    import pygltflib
    from PIL import Image

    out = tmp_path / "out"
    assert run(["deploy", str(demo_file), "-o", str(out), "--frames", "9"], capsys)[0] == 0
    cap = cv2.VideoCapture(str(out / "deploy.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 9
    with Image.open(out / "deploy.gif") as im:
        assert (
            getattr(im, "n_frames", 1) == 9 and im.info["duration"] == 50
        )  # ms per frame at 20 fps
    g = pygltflib.GLTF2().load(str(out / "deploy.glb"))
    prim = g.meshes[0].primitives[0]
    assert len(prim.targets) == 9 and len(g.meshes[0].weights) == 9
    anim = g.animations[0]
    assert anim.channels[0].target.path == "weights"
    assert g.accessors[anim.samplers[0].input].count == 9
    assert g.accessors[anim.samplers[0].output].count == 81
    nq = len(solver.read(demo_file).edges)
    assert g.accessors[prim.attributes.POSITION].count == 4 * nq
    # the last morph target moves the collapsed base onto the deployed strips
    blob = g.binary_blob()

    def arr(i: int) -> np.ndarray:
        acc = g.accessors[i]
        view = g.bufferViews[acc.bufferView]
        return np.frombuffer(blob, np.float32, 3 * acc.count, view.byteOffset).reshape(-1, 3)

    last = prim.targets[-1]  # a dict after loading
    pos_last = last["POSITION"] if isinstance(last, dict) else last.POSITION
    deployed = arr(prim.attributes.POSITION) + arr(pos_last)
    ply = (out / "strips-deployed.ply").read_text().splitlines()
    start = ply.index("end_header") + 1
    V = np.array([r.split()[:3] for r in ply[start : start + 4 * nq]], dtype=float)
    assert np.abs(deployed - V).max() < 1e-3


def test_material_failure_is_exit_1_with_files(
    demo_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code, stdout, _ = run(
        ["deploy", str(demo_file), "-o", str(out), "--frames", "4", "--material", "1,2000,800,1"],
        capsys,
    )
    assert code == 1 and "SOME STRIPS FAIL" in stdout
    assert (out / "deploy.json").is_file()


def _generalized(tmp_path: Path, n: int = 6) -> Path:
    """A cylinder over a polyline of varying turning (Thm 3.8): spheres of different radii."""
    from solver.constructions import grid_faces

    k = np.arange(-(n - 1), n)
    head = np.concatenate([[0.0], np.cumsum((0.05 + 0.03 * (k - k.min()))[:-1])])
    c = np.concatenate([[[0.0, 0.0]], np.cumsum(np.stack([np.cos(head), np.sin(head)], 1), 0)])
    d = np.diff(c, axis=0)
    tang = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    kk = (i - j).ravel() + (n - 1)
    V = np.column_stack([c[kk], 0.7 * (i + j).ravel()])
    N = np.column_stack([nrm[kk], np.zeros(n * n)])
    return solver.write(CMesh(V, grid_faces(n, n), N), tmp_path / "gen.cmesh.json")


@pytest.mark.parametrize(
    ("make", "extra", "message"),
    [
        ("perturbed", [], "not a C-mesh"),
        ("generalized", [], "Thm 3.8"),
        ("hex", [], "hex mesh that does not collapse"),
        ("annulus", [], "simply connected"),
        ("demo", ["--material", "unobtainium"], "unknown material"),
        ("demo", ["--frames", "1"], "frames"),
        ("demo", ["--width", "-2"], "width"),
    ],
)
def test_bad_inputs_exit_2_and_write_nothing(
    make: str,
    extra: list[str],
    message: str,
    demo: CMesh,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    if make == "perturbed":
        V = demo.vertices.copy()
        V[30] += 1.0
        mesh_file = solver.write(demo.with_vertices(V), tmp_path / "m.cmesh.json")
    elif make == "generalized":
        mesh_file = _generalized(tmp_path)
    elif make == "hex":
        h = solver.brickwall(demo)
        V = h.vertices + np.random.default_rng(3).normal(size=h.vertices.shape) * 0.5
        mesh_file = solver.write(h.with_vertices(V), tmp_path / "m.cmesh.json")
    elif make == "annulus":
        mesh_file = solver.write(
            CMesh(demo.vertices, np.delete(demo.faces, 100, axis=0), demo.normals),
            tmp_path / "m.cmesh.json",
        )
    else:
        mesh_file = solver.write(demo, tmp_path / "m.cmesh.json")
    out = tmp_path / "out"
    code, stdout, err = run(["deploy", str(mesh_file), "-o", str(out), *extra], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {mesh_file}") and message in lines[0]
    assert stdout == ""
    assert not out.exists()


def test_a_path_that_cannot_be_followed_is_exit_1_and_writes_nothing(
    demo_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    import solver.deploy_continuation as dc

    monkeypatch.setattr(dc, "MAX_ITER", 0)
    out = tmp_path / "out"
    code, _, err = run(
        ["deploy", str(demo_file), "-o", str(out), "--method", "continuation", "--frames", "5"],
        capsys,
    )
    assert code == 1 and "t = " in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_rerun_replaces_the_frames(
    demo_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert run(["deploy", str(demo_file), "-o", str(out), "--frames", "6"], capsys)[0] == 0
    assert run(["deploy", str(demo_file), "-o", str(out), "--frames", "3"], capsys)[0] == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        "F0000.cmesh.json", "F0001.cmesh.json", "F0002.cmesh.json"
    ]  # fmt: skip
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_demo_stage(tmp_path: Path, demo: CMesh) -> None:
    from fabkit.cli.stages.deploy import stage

    lines = stage(tmp_path, demo)
    assert any("exact method" in x for x in lines)
    for name in FILES:
        assert (tmp_path / "deploy" / name).is_file()


def test_stresses_do_not_depend_on_the_mesh_unit(demo: CMesh) -> None:
    mat = PRESETS["paper"]
    mm = strain_report(solver.deployment_path(demo, 6), mat, 10.0)
    metres = demo.to_units("m")
    m = strain_report(solver.deployment_path(metres, 6), mat, 0.01)
    for a, b in zip(mm, m, strict=True):
        assert b.max_stress == pytest.approx(a.max_stress, rel=1e-9)
        assert b.twist_per_length == pytest.approx(1000.0 * a.twist_per_length, rel=1e-9)


def test_an_out_that_is_a_file_is_refused_before_any_work(tmp_path: Path) -> None:
    import time

    from fabkit.cli import main

    mesh = tmp_path / "demo.cmesh.json"
    solver.write(solver.demo_mesh(), mesh)
    taken = tmp_path / "taken.txt"
    taken.write_text("keep me")
    t0 = time.perf_counter()
    assert main(["-q", "deploy", str(mesh), "--out", str(taken)]) == 2
    assert time.perf_counter() - t0 < 5  # refused at once, not after the path was computed
    assert taken.read_text() == "keep me"
    assert main(["-q", "deploy", str(mesh), "--out", str(mesh)]) == 2
    assert solver.read(mesh).n_vertices == 240


# ----------------------------------------------------- design output -> deploy (#12)
def test_a_design_output_deploys_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # fabkit generate surface canopy, fabkit design: an irregular boundary, no Cauchy cross
    surf, mesh = tmp_path / "canopy.obj", tmp_path / "canopy.cmesh.json"
    assert run(["generate", "surface", "canopy", "-o", str(surf)], capsys)[0] == 0
    assert run(["design", str(surf), "-o", str(mesh), "--length", "40"], capsys)[0] == 0
    m = solver.read(mesh)
    lat = np.asarray(m.lattice)
    assert m.n_vertices < int(np.prod(lat.max(axis=0) + 1))  # not a full rectangle
    out = tmp_path / "out"
    code, stdout, _ = run(["deploy", str(mesh), "-o", str(out), "--frames", "5", "--json"], capsys)
    assert code == 0
    doc = json.loads(stdout)
    assert doc["method"] == "continuation" and doc["route"] == "general"
    assert doc["max_violation"] < 1e-9 and doc["frames"] == 5
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        f"F{k:04d}.cmesh.json" for k in range(5)
    ]
    last = solver.read(out / "frames" / "F0004.cmesh.json")
    assert np.abs(last.vertices - m.vertices).max() < 1e-6 * doc["edge_length"]
    # every deployed frame a C-mesh with the input's l (fabkit check's figures); the
    # collapsed one (its stars on one circle, no sphere to fit) by its lengths and twist
    for k in range(1, 5):
        met = solver.check(solver.read(out / "frames" / f"F{k:04d}.cmesh.json"), tol=1e-9)
        assert met.is_cmesh
        assert met.edge_length.mean == pytest.approx(doc["edge_length"], rel=1e-9)
    c = solver.read(out / "frames" / "F0000.cmesh.json")
    L = np.linalg.norm(c.vertices[c.edges[:, 1]] - c.vertices[c.edges[:, 0]], axis=1)
    assert np.abs(L - doc["edge_length"]).max() < 1e-9 * doc["edge_length"]
    assert abs(doc["twist"]["per_frame"][0]) < 1e-9 * doc["edge_length"]
    assert (out / "deploy.png").stat().st_size > 0


def test_scale_bar_lengths() -> None:
    from fabkit.animation import scale_bar_length

    assert scale_bar_length(1000.0) == 200.0
    assert scale_bar_length(600.0) == 100.0
    assert scale_bar_length(30.0) == 5.0
    with pytest.raises(FabricationError):
        scale_bar_length(0.0)
