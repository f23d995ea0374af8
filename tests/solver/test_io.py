"""Readers and writers: exact round trips, clear errors, hypothesis-driven fuzzing."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import solver
from solver import CMesh, FormatError
from solver.constructions import grid_faces
from solver.io import atomic_write, dumps, from_dict

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def _same(a: CMesh, b: CMesh, atol: float = 0.0) -> None:
    assert a.kind == b.kind and a.units == b.units
    assert np.array_equal(a.faces, b.faces)
    if atol == 0:
        assert np.array_equal(a.vertices, b.vertices)
    else:
        assert np.max(np.abs(a.vertices - b.vertices)) <= atol
    assert (a.normals is None) == (b.normals is None)
    if a.normals is not None and b.normals is not None:
        assert np.max(np.abs(a.normals - b.normals)) <= atol


def test_json_round_trip_is_bit_exact(tmp_path: Path, demo: CMesh) -> None:
    m = demo.with_metadata(note={"a": [1, 2.5]})
    p = solver.write(m, tmp_path / "m.cmesh.json")
    back = solver.read(p)
    _same(m, back)
    assert back.vertices.tobytes() == m.vertices.tobytes()
    assert back.normals is not None and back.normals.tobytes() == m.normals.tobytes()  # type: ignore[union-attr]
    assert back.metadata["note"] == {"a": [1, 2.5]}


def test_json_keeps_unknown_keys(tmp_path: Path) -> None:
    doc = json.loads(dumps(solver.knet(3, 3)))
    doc["x-lab"] = {"operator": "A", "run": 3}
    p = tmp_path / "in.cmesh.json"
    p.write_text(json.dumps(doc))
    m = solver.read(p)
    assert m.extra == {"x-lab": {"operator": "A", "run": 3}}
    q = solver.write(m, tmp_path / "out.cmesh.json")
    assert json.loads(q.read_text())["x-lab"] == {"operator": "A", "run": 3}


@pytest.mark.parametrize(("ext", "binary"), [(".obj", False), (".ply", False), (".ply", True)])
def test_obj_ply_round_trip(tmp_path: Path, demo: CMesh, ext: str, binary: bool) -> None:
    p = solver.write(demo, tmp_path / f"m{ext}", binary=binary)
    back = solver.read(p)
    _same(demo, back, atol=1e-12)


def test_hex_round_trips(tmp_path: Path) -> None:
    h = solver.brickwall(solver.knet(8, 9))
    for name in ("h.cmesh.json", "h.obj", "h.ply"):
        back = solver.read(solver.write(h, tmp_path / name))
        assert back.kind == "hex"
        _same(h, back, atol=1e-12)


@pytest.mark.parametrize("kind", ["quad", "hex"])
def test_triangulated_obj_opens_in_open3d_and_reads_back_whole(tmp_path: Path, kind: str) -> None:
    """Open3D's reader skips quads and hexagons (an empty mesh); --triangulate fans them."""
    import open3d as o3d

    m = solver.knet(5, 6) if kind == "quad" else solver.brickwall(solver.knet(6, 7))
    plain = solver.write(m, tmp_path / "plain.obj")
    tri = solver.write(m, tmp_path / "tri.obj", triangulate=True)
    assert len(o3d.io.read_triangle_mesh(str(plain)).triangles) == 0  # the defect
    t = o3d.io.read_triangle_mesh(str(tri))
    k = m.faces.shape[1]
    assert len(t.triangles) == m.n_faces * (k - 2)
    # Open3D reorders the vertices and keeps float32: compare what the triangles cover,
    # the area of every face as the sum of its fan (an independent formula per face)
    V, T = np.asarray(t.vertices), np.asarray(t.triangles)
    area_o3d = (
        0.5
        * np.linalg.norm(np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1).sum()
    )
    P = m.vertices[m.faces]
    area = sum(
        0.5 * np.linalg.norm(np.cross(P[:, j] - P[:, 0], P[:, j + 1] - P[:, 0]), axis=1).sum()
        for j in range(1, k - 1)
    )
    assert area_o3d == pytest.approx(area, rel=1e-6)
    back = solver.read(tri)
    assert back.kind == kind
    _same(m, back, atol=1e-12)
    without = m.with_normals(None) if hasattr(m, "with_normals") else m
    back2 = solver.read(solver.write(without, tmp_path / "tri2.obj", triangulate=True))
    np.testing.assert_array_equal(back2.faces, m.faces)


def test_triangulated_obj_with_a_broken_fan_is_refused(tmp_path: Path) -> None:
    m = solver.knet(3, 3)
    p = solver.write(m, tmp_path / "tri.obj", triangulate=True)
    lines = p.read_text().splitlines()
    fl = [i for i, s in enumerate(lines) if s.startswith("f ")]
    lines[fl[1]] = lines[fl[2]]  # the second triangle of face 1 replaced by another face's
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match="tri.obj.*does not continue the fan of face 1"):
        solver.read(p)


def test_obj_without_normals_and_variants(tmp_path: Path) -> None:
    p = tmp_path / "plain.obj"
    p.write_text(
        "# exported from elsewhere\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
        "g patch\nf 1/1/1 2/1/1 3/1/1 -1/1/1\n"
    )
    m = solver.read(p)
    assert m.kind == "quad" and m.faces.tolist() == [[0, 1, 2, 3]]
    assert m.normals is not None and np.allclose(m.normals, [0, 0, 1])
    q = tmp_path / "nonormals.obj"
    q.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1/1 2/2 3/3 4/4\n")
    assert solver.read(q).normals is None


def test_ply_big_endian_and_float_vertices(tmp_path: Path) -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=">f4")
    head = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 1\n"
        b"property list uchar uint vertex_indices\nend_header\n"
    )
    face = np.array([4], ">u1").tobytes() + np.array([0, 1, 2, 3], ">u4").tobytes()
    p = tmp_path / "be.ply"
    p.write_bytes(head + V.tobytes() + face)
    m = solver.read(p)
    assert np.array_equal(m.vertices, V.astype(np.float64))
    assert m.faces.tolist() == [[0, 1, 2, 3]]


# ------------------------------------------------------------------ bad input
BAD_JSON = {
    "empty": ("", "empty"),
    "not json": ("{not json", "not valid JSON"),
    "wrong format": ('{"format": "mesh", "version": 1}', '"format" must be "cmesh"'),
    "missing faces": (
        '{"format": "cmesh", "version": 1, "kind": "quad", "vertices": [[0,0,0]]}',
        "missing key 'faces'",
    ),
    "bad index": (
        '{"format":"cmesh","version":1,"kind":"quad","vertices":[[0,0,0],[1,0,0],[1,1,0],'
        '[0,1,0]],"faces":[[0,1,2,7]]}',
        "faces[0]",
    ),
    "triangle in quad": (
        '{"format":"cmesh","version":1,"kind":"quad","vertices":[[0,0,0],[1,0,0],[1,1,0],'
        '[0,1,0]],"faces":[[0,1,2]]}',
        "faces[0] has 3 entries, expected 4",
    ),
    "nan": (
        '{"format":"cmesh","version":1,"kind":"quad","vertices":[[NaN,0,0],[1,0,0],[1,1,0],'
        '[0,1,0]],"faces":[[0,1,2,3]]}',
        "NaN",
    ),
    "string coordinate": (
        '{"format":"cmesh","version":1,"kind":"quad","vertices":[["0",0,0],[1,0,0],[1,1,0],'
        '[0,1,0]],"faces":[[0,1,2,3]]}',
        "vertices[0]",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_bad_json_names_the_fault(tmp_path: Path, case: str) -> None:
    text, needle = BAD_JSON[case]
    p = tmp_path / "bad.cmesh.json"
    p.write_text(text)
    with pytest.raises(FormatError) as err:
        solver.read(p)
    msg = str(err.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def _nonmanifold_obj() -> str:
    # three quads sharing the edge 1-2
    return (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nv 1 0 1\nv 1 1 1\n"
        "f 1 2 3 4\nf 2 5 6 3\nf 2 7 8 3\n"
    )


BAD_OBJ = {
    "empty": ("   \n", "empty"),
    "no faces": ("v 0 0 0\n", "no faces"),
    "missing vertex": ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3 4\n", "line 4"),
    "mixed triangles": (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nf 1 2 3 4\nf 2 5 3\n",
        "mixed face sizes",
    ),
    "nan": ("v nan 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", "non-finite"),
    "non-manifold": (_nonmanifold_obj(), "non-manifold"),
}


@pytest.mark.parametrize("case", sorted(BAD_OBJ))
def test_bad_obj_names_the_fault(tmp_path: Path, case: str) -> None:
    text, needle = BAD_OBJ[case]
    p = tmp_path / "bad.obj"
    p.write_text(text)
    with pytest.raises(FormatError) as err:
        solver.read(p)
    assert str(p) in str(err.value) and needle in str(err.value)


def test_missing_file_and_unknown_extension(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no such file"):
        solver.read(tmp_path / "nope.obj")
    with pytest.raises(FormatError, match="unknown mesh format"):
        solver.read(tmp_path / "x.stl")


def test_truncated_binary_ply(tmp_path: Path, demo: CMesh) -> None:
    p = solver.write(demo, tmp_path / "m.ply", binary=True)
    data = p.read_bytes()
    q = tmp_path / "cut.ply"
    q.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="ends too early"):
        solver.read(q)


def test_atomic_write_leaves_nothing_on_error(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write("new, half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_write_refuses_to_overwrite_input(tmp_path: Path, demo: CMesh) -> None:
    p = solver.write(demo, tmp_path / "m.obj")
    before = p.read_bytes()
    with pytest.raises(FormatError, match="overwrite the input"):
        solver.write(demo, p, inputs=(p,))
    assert p.read_bytes() == before


# ------------------------------------------------------------------ hypothesis
finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e12, max_value=1e12)


@st.composite
def grid_meshes(draw: st.DrawFn) -> CMesh:
    r = draw(st.integers(2, 5))
    c = draw(st.integers(2, 5))
    V = np.array(draw(st.lists(st.tuples(finite, finite, finite), min_size=r * c, max_size=r * c)))
    with_n = draw(st.booleans())
    N = None
    if with_n:
        N = np.array(
            draw(st.lists(st.tuples(*(st.floats(0.1, 1.0),) * 3), min_size=r * c, max_size=r * c))
        )
    units = draw(st.sampled_from(["mm", "m", "in"]))
    return CMesh(V, grid_faces(r, c), N, units=units)


@SETTINGS
@given(m=grid_meshes())
def test_round_trip_any_mesh(tmp_path: Path, m: CMesh) -> None:
    back = solver.read(solver.write(m, tmp_path / "h.cmesh.json"))
    _same(m, back)
    for name, binary in (("h.obj", False), ("h.ply", False), ("hb.ply", True)):
        b2 = solver.read(solver.write(m, tmp_path / name, binary=binary))
        # text formats use repr, binary PLY stores doubles: all exact
        _same(m, b2)


@SETTINGS
@given(data=st.binary(max_size=400), ext=st.sampled_from([".cmesh.json", ".obj", ".ply"]))
def test_readers_never_crash_on_garbage(tmp_path: Path, data: bytes, ext: str) -> None:
    p = tmp_path / f"g{ext}"
    p.write_bytes(data)
    try:
        m = solver.read(p)
    except FormatError as exc:
        assert str(p) in str(exc)
    else:
        assert isinstance(m, CMesh)


@SETTINGS
@given(
    doc=st.dictionaries(
        st.sampled_from(["format", "version", "kind", "units", "vertices", "faces", "normals"]),
        st.one_of(
            st.none(),
            st.integers(-3, 5),
            st.text(max_size=5),
            st.lists(st.lists(st.one_of(st.integers(-2, 6), finite), max_size=7), max_size=6),
        ),
    )
)
def test_from_dict_never_crashes(doc: dict[str, object]) -> None:
    doc = {"format": "cmesh", "version": 1, **doc}
    try:
        m = from_dict(doc)
    except FormatError:
        pass
    else:
        assert m.n_vertices == len(doc["vertices"])  # type: ignore[arg-type]


@SETTINGS
@given(
    lines=st.lists(
        st.one_of(
            st.tuples(st.just("v"), finite, finite, finite).map(
                lambda t: f"v {t[1]} {t[2]} {t[3]}"
            ),
            st.lists(st.integers(-6, 8), min_size=1, max_size=7).map(
                lambda f: "f " + " ".join(map(str, f))
            ),
            st.just("vn 0 0 1"),
            st.just("# comment"),
        ),
        max_size=20,
    )
)
def test_obj_reader_fuzz(tmp_path: Path, lines: list[str]) -> None:
    p = tmp_path / "f.obj"
    p.write_text("\n".join(lines) + "\n")
    try:
        solver.read(p)
    except FormatError as exc:
        assert str(p) in str(exc)


def test_kind_of_wrong_type_is_a_format_error() -> None:
    # found by hypothesis: an unhashable "kind" raised TypeError
    with pytest.raises(FormatError, match='"kind"'):
        from_dict({"format": "cmesh", "version": 1, "kind": [], "vertices": [], "faces": []})


# ------------------------------------------------------------------ extreme input
QUAD = "v {x} 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
QUAD_JSON = (
    '{{"format":"cmesh","version":1,"kind":"quad","vertices":[[{x},0,0],[1,0,0],[1,1,0],'
    '[0,1,0]],"faces":[[0,1,2,3]]{extra}}}'
)
PLY_HEAD = (
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
    "property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
)


def _quad_file(tmp_path: Path, ext: str, x: str) -> Path:
    p = tmp_path / f"q{ext}"
    if ext == ".obj":
        p.write_text(QUAD.format(x=x))
    elif ext == ".ply":
        p.write_text(PLY_HEAD + f"{x} 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    else:
        p.write_text(QUAD_JSON.format(x=x, extra=""))
    return p


@pytest.mark.parametrize("ext", [".obj", ".ply", ".cmesh.json"])
@pytest.mark.parametrize("x", ["1e300", "-1.7976931348623157e308", "1.0000001e15", "9" * 400])
def test_huge_coordinates_refused_at_the_reader(tmp_path: Path, ext: str, x: str) -> None:
    # finite, but edge lengths overflow (1e300) or an integer literal beyond float64
    p = _quad_file(tmp_path, ext, x)
    with pytest.raises(FormatError, match="beyond the limit 1e\\+15|beyond float64") as err:
        solver.read(p)
    assert str(err.value).startswith(f"{p}: ") and "\n" not in str(err.value)


@pytest.mark.parametrize("ext", [".obj", ".ply", ".cmesh.json"])
def test_coordinate_at_the_limit_is_read(tmp_path: Path, ext: str) -> None:
    m = solver.read(_quad_file(tmp_path, ext, "1e15"))
    assert m.vertices[0, 0] == 1e15


def test_binary_ply_huge_coordinate(tmp_path: Path) -> None:
    m = solver.knet(3, 3)
    V = m.vertices.copy()
    V[4, 2] = 1e300
    p = solver.write(CMesh(V, m.faces, m.normals), tmp_path / "b.ply", binary=True)
    with pytest.raises(FormatError, match="vertex 4 has a coordinate of magnitude 1e\\+300"):
        solver.read(p)


def test_deep_json_is_a_format_error(tmp_path: Path) -> None:
    p = tmp_path / "deep.cmesh.json"
    p.write_text("[" * 5000 + "]" * 5000)
    with pytest.raises(FormatError, match="nested too deeply"):
        solver.read(p)
    # deep but parseable: metadata that could not be written back
    p.write_text(QUAD_JSON.format(x=0, extra=',"metadata":{"a":' + "[" * 200 + "]" * 200 + "}"))
    with pytest.raises(FormatError, match="nested too deeply"):
        solver.read(p)


def test_json_index_beyond_int64(tmp_path: Path) -> None:
    p = tmp_path / "i.cmesh.json"
    p.write_text(QUAD_JSON.format(x=0, extra="").replace("[0,1,2,3]", f"[0,1,2,{10**30}]"))
    with pytest.raises(FormatError, match="faces\\[0\\] has an index out of range"):
        solver.read(p)


BAD_PLY = {
    "negative count": (PLY_HEAD.replace("vertex 4", "vertex -1"), "negative element count"),
    "float list count": (PLY_HEAD.replace("list uchar", "list float"), "list count of type"),
    "duplicate property": (PLY_HEAD.replace("double y", "double x"), "given twice"),
    "coordinate is a list": (
        PLY_HEAD.replace("property double x", "property list uchar double x"),
        "is a list",
    ),
    "indices not a list": (
        PLY_HEAD.replace("property list uchar int vertex_indices", "property int vertex_indices"),
        "must be a list",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PLY))
def test_bad_ply_header_names_the_fault(tmp_path: Path, case: str) -> None:
    head, needle = BAD_PLY[case]
    body = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"
    if "list uchar double x" in head:
        body = "1 0 0 0\n1 1 0 0\n1 1 1 0\n1 0 1 0\n4 0 1 2 3\n"
    if "int vertex_indices" in head and "list" not in head.split("face 1")[1]:
        body = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n3\n"
    p = tmp_path / "bad.ply"
    p.write_text(head + body)
    with pytest.raises(FormatError, match=needle) as err:
        solver.read(p)
    assert str(p) in str(err.value)


def test_binary_ply_list_count_beyond_the_file(tmp_path: Path) -> None:
    # a uint count of 4e9 indices must be refused from the file size, not allocated
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty double x\n"
        b"property double y\nproperty double z\nelement face 1\n"
        b"property list uint int vertex_indices\nend_header\n"
    )
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "<f8").tobytes()
    p = tmp_path / "count.ply"
    p.write_bytes(head + V + np.array([4_000_000_000], "<u4").tobytes() + bytes(16))
    with pytest.raises(FormatError, match="ends too early"):
        solver.read(p)


def test_ascii_ply_index_beyond_int64(tmp_path: Path) -> None:
    p = tmp_path / "big.ply"
    p.write_text(PLY_HEAD + f"0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 {10**30}\n")
    with pytest.raises(FormatError, match="out of range"):
        solver.read(p)


def test_ply_element_without_properties_is_skipped(tmp_path: Path) -> None:
    # a huge count of empty rows takes no bytes and no time
    p = tmp_path / "empty_el.ply"
    head = PLY_HEAD.replace("end_header", "element nothing 100000000\nend_header")
    p.write_text(head + "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    t0 = time.perf_counter()
    assert solver.read(p).n_faces == 1
    assert time.perf_counter() - t0 < 1.0  # a row loop over 1e8 empty rows takes seconds
