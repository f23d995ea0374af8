"""Wavefront OBJ: ``v``, ``vn`` and ``f a//a ...``; the first line carries kind and units."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import IO, NamedTuple

import numpy as np

from ..errors import FormatError, MeshError
from ..mesh import CMesh
from .limits import MAX_COORDINATE, too_large

#: The comment line fabkit writes first in OBJ and PLY files (``kind=... units=...``).
HEADER_RE = re.compile(r"#\s*fabkit cmesh\b(.*)")


def write_obj(mesh: CMesh, fh: IO[str], triangulate: bool = False) -> None:
    """Write ``mesh`` as OBJ: ``v``, ``vn`` (if it has normals) and one ``f`` line a face.

    With ``triangulate`` every face is written as a fan of triangles from its first corner
    (2 a quad, 4 a hexagon) and the header says ``faces=triangulated``, so that readers
    that take triangles only (Open3D's ``read_triangle_mesh`` reads a quad OBJ as an empty
    mesh) see the surface, while :func:`read_obj` joins each fan back into its face.
    """
    tri = " faces=triangulated" if triangulate else ""
    fh.write(f"# fabkit cmesh kind={mesh.kind} units={mesh.units}{tri}\n")
    fh.write(f"# {mesh.n_vertices} vertices, {mesh.n_faces} faces\n")
    fh.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in mesh.vertices.tolist()))
    faces = mesh.faces.tolist()
    if triangulate:
        faces = [[f[0], f[j], f[j + 1]] for f in faces for j in range(1, len(f) - 1)]
    if mesh.normals is not None:
        fh.write("".join(f"vn {x!r} {y!r} {z!r}\n" for x, y, z in mesh.normals.tolist()))
        fh.write("".join("f " + " ".join(f"{i + 1}//{i + 1}" for i in f) + "\n" for f in faces))
    else:
        fh.write("".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces))


def join_fans(path: Path, faces: list[list[int]], kind: str) -> list[list[int]]:
    """The faces of a ``faces=triangulated`` file: each run of ``k - 2`` triangles (a fan
    from one corner, as :func:`write_obj` writes it) joined back into its ``k``-gon."""
    k = {"quad": 4, "hex": 6}.get(kind)
    if k is None:
        raise FormatError(path, f"faces=triangulated needs kind=quad or kind=hex, not {kind!r}")
    m = k - 2
    if len(faces) % m or any(len(f) != 3 for f in faces):
        raise FormatError(path, f"faces=triangulated: expected runs of {m} triangles a face")
    out = []
    for i in range(0, len(faces), m):
        run = faces[i : i + m]
        poly = [run[0][0], run[0][1], run[0][2]]
        for j, t in enumerate(run[1:], 1):
            if t[0] != poly[0] or t[1] != poly[-1]:
                raise FormatError(
                    path,
                    f"faces=triangulated: triangle {i + j + 1} does not continue the fan of "
                    f"face {i // m + 1}",
                )
            poly.append(t[2])
        out.append(poly)
    return out


def _obj_floats(path: Path, lineno: int, parts: list[str], what: str) -> list[float]:
    if len(parts) < 3:
        raise FormatError(path, f"line {lineno}: {what} needs 3 coordinates")
    try:
        xyz = [float(t) for t in parts[:3]]
    except ValueError:
        raise FormatError(path, f"line {lineno}: {what} has a non-numeric coordinate") from None
    if not all(abs(x) <= MAX_COORDINATE for x in xyz):
        if not all(math.isfinite(x) for x in xyz):
            raise FormatError(
                path,
                f"line {lineno}: {what} has a non-finite coordinate (NaN, inf or beyond float64)",
            )
        raise too_large(path, f"line {lineno}: {what}", f"{max(abs(x) for x in xyz):.3g}")
    return xyz


def _obj_index(path: Path, lineno: int, tok: str, count: int, what: str) -> int:
    try:
        i = int(tok)
    except ValueError:
        raise FormatError(path, f"line {lineno}: bad {what} index {tok!r}") from None
    if i == 0:
        raise FormatError(path, f"line {lineno}: {what} index 0 (OBJ indices start at 1)")
    j = i - 1 if i > 0 else count + i
    if not 0 <= j < count:
        raise FormatError(
            path, f"line {lineno}: {what} index {i} refers to a missing {what} (have {count})"
        )
    return j


def header_fields(line: str) -> dict[str, str]:
    """``key=value`` pairs of a ``# fabkit cmesh kind=... units=...`` line ({} for others)."""
    m = HEADER_RE.match(line)
    if not m:
        return {}
    return dict(kv.partition("=")[::2] for kv in m.group(1).split())


def _obj_face(
    path: Path, lineno: int, rest: list[str], nv: int, nvn: int
) -> tuple[list[int], list[int] | None]:
    """The vertex indices of an ``f`` line and its ``vn`` indices (None unless every corner
    has one)."""
    if len(rest) < 3:
        raise FormatError(path, f"line {lineno}: a face needs at least 3 vertices")
    f, fn = [], []
    for tok in rest:
        sub = tok.split("/")
        f.append(_obj_index(path, lineno, sub[0], nv, "vertex"))
        if len(sub) == 3 and sub[2]:
            fn.append(_obj_index(path, lineno, sub[2], nvn, "normal"))
    return f, (fn if len(fn) == len(f) else None)


def face_size(path: Path, faces: list[list[int]]) -> int:
    """The one face size of a C-mesh file (4 or 6); FormatError for mixed or other sizes."""
    sizes = sorted({len(f) for f in faces})
    if len(sizes) > 1:
        first = {s: next(i for i, f in enumerate(faces) if len(f) == s) for s in sizes}
        desc = ", ".join(f"{s}-gons (first: face {first[s] + 1})" for s in sizes)
        raise FormatError(path, f"mixed face sizes: {desc}; a C-mesh is all quads or all hexagons")
    k = sizes[0]
    if k not in (4, 6):
        raise FormatError(
            path, f"faces have {k} vertices; a C-mesh needs quads (4) or hexagons (6)"
        )
    return k


def _fan_normals(
    faces: list[list[int]], tris: list[list[int]], tnorm: list[list[int] | None]
) -> list[list[int] | None]:
    """The ``vn`` indices of the joined faces' corners, from their triangles' corners."""
    m = len(faces[0]) - 2
    out: list[list[int] | None] = []
    for i, f in enumerate(faces):
        corner: dict[int, int] = {}
        for t, tn in zip(tris[i * m : (i + 1) * m], tnorm[i * m : (i + 1) * m], strict=True):
            if tn is None:
                break
            corner.update(zip(t, tn, strict=True))
        out.append([corner[v] for v in f] if len(corner) == len(f) else None)
    return out


class _ObjData(NamedTuple):
    V: list[list[float]]
    VN: list[list[float]]
    faces: list[list[int]]
    fnorm: list[list[int] | None]
    header: dict[str, str]
    units: str


def _parse_obj(path: Path, text: str) -> _ObjData:
    """The ``v``, ``vn`` and ``f`` lines of an OBJ, the first fabkit header and the units."""
    d = _ObjData([], [], [], [], {}, "mm")
    units = "mm"
    header: dict[str, str] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line.startswith("#"):
            fields = header_fields(line)
            header = header or fields
            units = fields.get("units") or units
            continue
        parts = line.split()
        tag, rest = (parts[0], parts[1:]) if parts else ("", [])
        if tag == "v":
            d.V.append(_obj_floats(path, lineno, rest, "vertex"))
        elif tag == "vn":
            d.VN.append(_obj_floats(path, lineno, rest, "normal"))
        elif tag == "f":
            f, fn = _obj_face(path, lineno, rest, len(d.V), len(d.VN))
            d.faces.append(f)
            d.fnorm.append(fn)
        # vt, o, g, s, usemtl, mtllib, l, ... carry nothing a C-mesh needs
    return d._replace(header=header, units=units)


def read_obj(path: Path, data: bytes) -> CMesh:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file (expected an ASCII OBJ)") from None
    V, VN, faces, fnorm, header, units = _parse_obj(path, text)
    if not V:
        raise FormatError(path, "no vertices ('v' lines) found")
    if not faces:
        raise FormatError(path, "no faces ('f' lines) found")
    if header.get("faces") == "triangulated":
        tris, tnorm = faces, fnorm
        faces = join_fans(path, tris, header.get("kind", ""))
        fnorm = _fan_normals(faces, tris, tnorm)
    face_size(path, faces)
    N = _obj_vertex_normals(path, len(V), faces, fnorm, VN)
    try:
        return CMesh(np.array(V), np.array(faces, dtype=np.int64), N, units=units)
    except MeshError as exc:
        raise FormatError(path, str(exc)) from None


def _obj_vertex_normals(
    path: Path,
    n: int,
    faces: list[list[int]],
    fnorm: list[list[int] | None],
    VN: list[list[float]],
) -> np.ndarray | None:
    """One normal per vertex from the face corners' ``vn`` references, if all agree."""
    if not VN or any(fn is None for fn in fnorm):
        return None
    idx = np.full(n, -1, dtype=np.int64)
    F = np.array(faces, dtype=np.int64).reshape(-1)
    FN = np.array(fnorm, dtype=np.int64).reshape(-1)
    idx[F] = FN
    VNa = np.array(VN)
    if (idx < 0).any():
        return None  # an isolated vertex has no normal: estimate them all instead
    # corners of one vertex may reference different vn rows; they must agree
    if not np.allclose(VNa[FN], VNa[idx[F]], rtol=0, atol=1e-12):
        raise FormatError(path, "a vertex has different 'vn' normals in different faces")
    return VNa[idx]
