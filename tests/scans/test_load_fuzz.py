"""Fuzzing the scan readers (``scans.load.load_points``): a clean error or valid points.

Every format the loader reads (PLY ascii and binary, PCD ascii and binary, XYZ,
CSV with a header, STL ascii and binary, OBJ points and OBJ meshes) gets three
kinds of input: random mutations of a valid file (byte flips, insertions,
deletions, tokens replaced by extreme or wrong values, duplicated runs,
truncation), truncations, and random bytes behind a format's magic. The answer
must be a :class:`solver.FabkitError` (``FormatError``/``ScanError``) naming the
file, or points that are a finite (k, 3) float64 array; never another
exception. The examples are bounded (a few seconds) and derandomized (the
project's hypothesis profile in ``tests/conftest.py``).
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scans.load import load_points
from scans.simulate import write_ply_points
from solver import FabkitError

FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

#: what a mutation puts in place of a token: extreme numbers, wrong types, syntax
TOKENS = [
    b"1e300", b"-1e308", b"1e400", b"nan", b"inf", b"-inf", b"-0", b"0", b"-1", b"3", b"255",
    b"4294967295", b"18446744073709551616", b"9" * 40, b"1.5", b"x", b"y", b"z", b",", b";",
    b"v", b"f", b"f 1 2 3", b"f 1 2 99", b"element", b"element vertex -1",
    b"element vertex 99999999999", b"property float x", b"property list uchar int x",
    b"end_header", b"format binary_big_endian 1.0", b"DATA binary", b"DATA binary_compressed",
    b"DATA ascii", b"POINTS 1000000000", b"SIZE 8 8 8", b"TYPE U U U", b"COUNT 2 1 1",
    b"FIELDS x y", b"FIELDS rgb", b"facet normal", b"vertex", b"endloop", b"endsolid",
    b"solid", b"\x00", b"\xff\xfe", b"\n", b"#",
]  # fmt: skip

RNG = np.random.default_rng(5)
P = np.round(RNG.normal(size=(12, 3)) * 20, 3)


def _ply_ascii() -> bytes:
    head = ["ply", "format ascii 1.0", f"element vertex {len(P)}", "property float x",
            "property float y", "property float z", "property uchar red", "property uchar green",
            "property uchar blue", "end_header"]  # fmt: skip
    rows = [f"{x} {y} {z} 10 200 30" for x, y, z in P.tolist()]
    return ("\n".join(head + rows) + "\n").encode()


def _ply_binary(tmp: Path) -> bytes:
    f = tmp / "seed.ply"
    write_ply_points(f, P, np.full((len(P), 3), 0.5))
    return f.read_bytes()


def _pcd(binary: bool) -> bytes:
    head = ["# .PCD v0.7", "VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F",
            "COUNT 1 1 1", f"WIDTH {len(P)}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0",
            f"POINTS {len(P)}", f"DATA {'binary' if binary else 'ascii'}"]  # fmt: skip
    text = ("\n".join(head) + "\n").encode()
    if binary:
        return text + P.astype("<f4").tobytes()
    return text + ("\n".join(" ".join(map(str, r)) for r in P.tolist()) + "\n").encode()


def _stl_binary() -> bytes:
    tris = P.reshape(-1, 3, 3)
    out = bytearray(b"fabkit fuzz".ljust(80, b" ") + struct.pack("<I", len(tris)))
    for t in tris:
        out += struct.pack("<3f", 0, 0, 1) + t.astype("<f4").tobytes() + b"\0\0"
    return bytes(out)


def _stl_ascii() -> bytes:
    s = io.StringIO()
    s.write("solid fuzz\n")
    for t in P.reshape(-1, 3, 3).tolist():
        s.write(" facet normal 0 0 1\n  outer loop\n")
        for v in t:
            s.write(f"   vertex {v[0]} {v[1]} {v[2]}\n")
        s.write("  endloop\n endfacet\n")
    s.write("endsolid fuzz\n")
    return s.getvalue().encode()


def _obj(faces: bool) -> bytes:
    rows = ["# fuzz"] + [f"v {x} {y} {z}" for x, y, z in P.tolist()]
    if faces:
        rows += ["f 1 2 3", "f 4 5 6", "f 7 8 9 10", "f 10 11 12"]
    return ("\n".join(rows) + "\n").encode()


def _seeds(tmp: Path) -> dict[str, tuple[str, bytes]]:
    """(extension, valid bytes) per format."""
    xyz = "\n".join(" ".join(map(str, r)) for r in P.tolist()) + "\n"
    csv = "x,y,z\n" + "\n".join(",".join(map(str, r)) for r in P.tolist()) + "\n"
    return {
        "ply_ascii": (".ply", _ply_ascii()),
        "ply_binary": (".ply", _ply_binary(tmp)),
        "pcd_ascii": (".pcd", _pcd(False)),
        "pcd_binary": (".pcd", _pcd(True)),
        "xyz": (".xyz", xyz.encode()),
        "csv": (".csv", csv.encode()),
        "stl_ascii": (".stl", _stl_ascii()),
        "stl_binary": (".stl", _stl_binary()),
        "obj_points": (".obj", _obj(False)),
        "obj_mesh": (".obj", _obj(True)),
    }


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, bytes]]:
    return _seeds(tmp_path_factory.mktemp("seeds"))


FORMATS = ["ply_ascii", "ply_binary", "pcd_ascii", "pcd_binary", "xyz", "csv", "stl_ascii",
           "stl_binary", "obj_points", "obj_mesh"]  # fmt: skip


@st.composite
def mutations(draw: st.DrawFn, seed: bytes) -> bytes:
    """A valid file with 1-4 random edits: flip, insert, delete, token, duplicate, truncate."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "token", "dup", "truncate"]))
        end = max(len(data) - 1, 0)
        # half of the edits hit the first 300 bytes: the header and the first rows
        pos = draw(st.one_of(st.integers(0, min(300, end)), st.integers(0, end)))
        if op == "flip" and data:
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del data[pos : pos + draw(st.integers(1, 16))]
        elif op == "token":
            stop = pos
            while stop < len(data) and data[stop] not in b" \n\t,;":
                stop += 1
            data[pos:stop] = draw(st.sampled_from(TOKENS))
        elif op == "dup":
            n = draw(st.integers(1, 64))
            data[pos:pos] = data[pos : pos + n]
        else:
            del data[pos:]
    return bytes(data)


def _read_clean(tmp_path: Path, ext: str, data: bytes) -> None:
    """Read ``data`` as a scan file: a FabkitError naming the file, or valid points."""
    p = tmp_path / f"fuzz{ext}"
    p.write_bytes(data)
    try:
        d = load_points(p, max_points=10_000)
    except FabkitError as exc:
        assert p.name in str(exc), str(exc)
        assert "\n" not in str(exc).strip()
        return
    assert d.points.dtype == np.float64 and d.points.ndim == 2 and d.points.shape[1] == 3
    assert len(d.points) > 0 and np.isfinite(d.points).all()
    assert d.total >= len(d.points) or d.mesh
    if d.colors is not None:
        assert d.colors.shape == d.points.shape
        assert np.all((d.colors >= 0) & (d.colors <= 1))


@pytest.mark.parametrize("fmt", FORMATS)
def test_seed_files_are_read(tmp_path: Path, seeds: dict[str, tuple[str, bytes]], fmt: str) -> None:
    ext, data = seeds[fmt]
    p = tmp_path / f"seed{ext}"
    p.write_bytes(data)
    d = load_points(p)
    if fmt == "obj_mesh" or fmt.startswith("stl"):
        assert d.mesh and len(d.points) > 0  # sampled from the surface
    else:
        np.testing.assert_allclose(d.points, P, atol=1e-4)


@FUZZ
@given(data=st.data())
@pytest.mark.parametrize("fmt", FORMATS)
def test_mutated_scan_files(
    tmp_path: Path, seeds: dict[str, tuple[str, bytes]], fmt: str, data: st.DataObject
) -> None:
    ext, seed = seeds[fmt]
    _read_clean(tmp_path, ext, data.draw(mutations(seed)))


@settings(FUZZ, max_examples=30)
@given(data=st.data())
@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_scan_files(
    tmp_path: Path, seeds: dict[str, tuple[str, bytes]], fmt: str, data: st.DataObject
) -> None:
    ext, seed = seeds[fmt]
    _read_clean(tmp_path, ext, seed[: data.draw(st.integers(0, len(seed)))])


@settings(FUZZ, max_examples=100)
@given(
    data=st.one_of(
        st.binary(max_size=400),
        st.binary(max_size=200).map(lambda b: b"ply\nformat ascii 1.0\n" + b),
        st.binary(max_size=200).map(lambda b: b"ply\nformat binary_little_endian 1.0\n" + b),
        st.binary(max_size=200).map(lambda b: b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n" + b),
        st.binary(max_size=200).map(lambda b: b"solid x\n facet normal 0 0 1\n" + b),
        st.binary(min_size=84, max_size=300),  # binary STL's size rule decides
        st.text(alphabet="0123456789.-e ,;\n\tnaif", max_size=300).map(str.encode),
    ),
    ext=st.sampled_from([".ply", ".pcd", ".xyz", ".csv", ".stl", ".obj", ".bin"]),
)
def test_random_bytes(tmp_path: Path, data: bytes, ext: str) -> None:
    _read_clean(tmp_path, ext, data)


def test_out_of_range_colours_are_clipped(tmp_path: Path) -> None:
    """Found by the fuzzing above: an ASCII PLY whose uchar colours read -5 or 300 (or
    nan) gave colours outside [0, 1], which made the report's picture raise ValueError."""
    head = ["ply", "format ascii 1.0", "element vertex 3", "property float x", "property float y",
            "property float z", "property uchar red", "property uchar green",
            "property uchar blue", "end_header"]  # fmt: skip
    rows = ["0 0 0 -5 300 10", "1 0 0 255 0 nan", "0 1 0 0 0 0"]
    p = tmp_path / "c.ply"
    p.write_text("\n".join(head + rows) + "\n")
    d = load_points(p)
    assert d.colors is not None
    np.testing.assert_allclose(d.colors[0], [0.0, 1.0, 10 / 255])
    np.testing.assert_allclose(d.colors[1], [1.0, 0.0, 0.0])
