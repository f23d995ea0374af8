"""Reading and writing C-meshes: native ``.cmesh.json``, OBJ with ``vn`` normals, and PLY.

The format is chosen by extension (:func:`read`, :func:`write`). Every reader
reports a malformed file as :class:`FormatError` naming the file and the key,
line or index at fault; every writer writes a temporary file beside the target
and renames it, so a crash never leaves a half-written output.

``.cmesh.json`` (version 1)::

    {"format": "cmesh", "version": 1, "kind": "quad" | "hex", "units": "mm",
     "vertices": [[x, y, z], ...], "faces": [[i, j, k, l], ...],
     "normals": [[x, y, z], ...],   # optional
     "metadata": {...}}             # optional

Floats are written with ``repr`` (shortest round-trip form), so a float64
round trip is bit-exact. Unknown top-level keys are kept in ``CMesh.extra``
and written back unchanged.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from .errors import FormatError, MeshError
from .mesh import FACE_SIZE, CMesh

FORMAT_NAME = "cmesh"
FORMAT_VERSION = 1
_KNOWN_KEYS = {"format", "version", "kind", "units", "vertices", "faces", "normals", "metadata"}

#: Extensions understood by :func:`read` and :func:`write`.
EXTENSIONS = (".cmesh.json", ".json", ".obj", ".ply")


def mesh_format(path: str | os.PathLike[str]) -> str:
    """``"json"``, ``"obj"`` or ``"ply"`` from the file name; FormatError otherwise."""
    name = os.fspath(path).lower()
    if name.endswith(".json"):
        return "json"
    if name.endswith(".obj"):
        return "obj"
    if name.endswith(".ply"):
        return "ply"
    raise FormatError(path, "unknown mesh format (expected .cmesh.json, .obj or .ply by extension)")


# ---------------------------------------------------------------- atomic write
@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; rename it onto ``path`` on success.

    On any exception (including KeyboardInterrupt) the temporary file is
    removed and ``path`` is untouched.
    """
    target = Path(path)
    d = target.parent if str(target.parent) else Path(".")
    if not d.is_dir():
        raise FormatError(target, f"cannot write: directory {str(d)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=d)
    try:
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _check_not_input(path: Path, inputs: tuple[Path, ...]) -> None:
    for p in inputs:
        if p.exists() and path.exists() and os.path.samefile(p, path):
            raise FormatError(path, "refusing to overwrite the input file")


# ------------------------------------------------------------------ public API
def read(path: str | os.PathLike[str]) -> CMesh:
    """Read a C-mesh from ``.cmesh.json``, ``.obj`` or ``.ply`` (by extension).

    Raises
    ------
    FormatError
        The file is missing, empty, malformed, or describes an invalid mesh.
    """
    p = Path(path)
    fmt = mesh_format(p)
    if not p.exists():
        raise FormatError(p, "no such file")
    if p.is_dir():
        raise FormatError(p, "is a directory, not a mesh file")
    data = p.read_bytes()
    if not data.strip():
        raise FormatError(p, "the file is empty")
    if fmt == "json":
        return _read_json(p, data)
    if fmt == "obj":
        return _read_obj(p, data)
    return _read_ply(p, data)


def write(
    mesh: CMesh,
    path: str | os.PathLike[str],
    *,
    binary: bool = False,
    inputs: tuple[str | os.PathLike[str], ...] = (),
) -> Path:
    """Write ``mesh`` atomically; the format follows the extension.

    Parameters
    ----------
    binary : bool
        PLY only: binary little-endian instead of ASCII.
    inputs : paths that must not be overwritten (the CLI passes its inputs).
    """
    p = Path(path)
    fmt = mesh_format(p)
    _check_not_input(p, tuple(Path(i) for i in inputs))
    if fmt == "json":
        text = dumps(mesh)
        with atomic_write(p) as fh:
            fh.write(text)
    elif fmt == "obj":
        with atomic_write(p) as fh:
            _write_obj(mesh, fh)
    else:
        with atomic_write(p, "wb") as fh:
            _write_ply(mesh, fh, binary)
    return p


# ------------------------------------------------------------------------ JSON
def to_dict(mesh: CMesh) -> dict[str, Any]:
    """The ``.cmesh.json`` document of ``mesh`` as a dict."""
    doc: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "kind": mesh.kind,
        "units": mesh.units,
        "vertices": mesh.vertices.tolist(),
        "faces": mesh.faces.tolist(),
    }
    if mesh.normals is not None:
        doc["normals"] = mesh.normals.tolist()
    if mesh.metadata:
        doc["metadata"] = mesh.metadata
    for k, v in mesh.extra.items():
        if k not in doc:
            doc[k] = v
    return doc


def _rows(rows: list[list[Any]]) -> str:
    return "[\n" + ",\n".join("    " + json.dumps(r) for r in rows) + "\n  ]"


def dumps(mesh: CMesh) -> str:
    """``.cmesh.json`` text: one vertex / face per line, floats in round-trip form."""
    doc = to_dict(mesh)
    parts = []
    for k, v in doc.items():
        if k in ("vertices", "faces", "normals"):
            body = _rows(v) if v else "[]"
        else:
            body = json.dumps(v, indent=2, allow_nan=False).replace("\n", "\n  ")
        parts.append(f"  {json.dumps(k)}: {body}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name}")


def _array(path: Path, doc: dict[str, Any], key: str, width: int, integer: bool) -> np.ndarray:
    rows = doc[key]
    if not isinstance(rows, list):
        raise FormatError(path, f"key {key!r} must be a list of rows, got {type(rows).__name__}")
    for i, r in enumerate(rows):
        if not isinstance(r, list):
            raise FormatError(path, f"{key}[{i}] must be a list, got {type(r).__name__}")
        if width and len(r) != width:
            raise FormatError(path, f"{key}[{i}] has {len(r)} entries, expected {width}")
        for x in r:
            ok = (
                isinstance(x, int) and not isinstance(x, bool)
                if integer
                else isinstance(x, (int, float)) and not isinstance(x, bool)
            )
            if not ok:
                what = "integer vertex indices" if integer else "numbers"
                raise FormatError(path, f"{key}[{i}] must hold {what}, got {x!r}")
            if not integer and not math.isfinite(x):
                raise FormatError(path, f"{key}[{i}] has a non-finite value {x!r}")
    if not rows:
        return np.zeros((0, width or 3), dtype=np.int64 if integer else np.float64)
    if integer:
        return np.array(rows, dtype=np.int64)
    return np.array(rows, dtype=np.float64)


def _read_json(path: Path, data: bytes) -> CMesh:
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file (expected UTF-8 JSON)") from None
    except json.JSONDecodeError as exc:
        raise FormatError(
            path, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    except ValueError as exc:  # from _reject_constant
        raise FormatError(path, f"not valid JSON: {exc}") from None
    return from_dict(doc, path)


def from_dict(doc: Any, path: str | os.PathLike[str] = "<dict>") -> CMesh:
    """Build a mesh from a parsed ``.cmesh.json`` document, validating every key."""
    p = Path(path)
    if not isinstance(doc, dict):
        raise FormatError(p, f"the top level must be a JSON object, got {type(doc).__name__}")
    fmt = doc.get("format")
    if fmt != FORMAT_NAME:
        raise FormatError(p, f'key "format" must be "cmesh", got {fmt!r}')
    version = doc.get("version")
    if version != FORMAT_VERSION:
        raise FormatError(p, f'key "version" must be {FORMAT_VERSION}, got {version!r}')
    for key in ("kind", "vertices", "faces"):
        if key not in doc:
            raise FormatError(p, f"missing key {key!r}")
    kind = doc["kind"]
    if not isinstance(kind, str) or kind not in FACE_SIZE:
        raise FormatError(p, f'key "kind" must be "quad" or "hex", got {kind!r}')
    units = doc.get("units", "mm")
    if not isinstance(units, str) or not units:
        raise FormatError(p, f'key "units" must be a non-empty string, got {units!r}')
    V = _array(p, doc, "vertices", 3, integer=False)
    if len(V) == 0:
        raise FormatError(p, 'key "vertices" is empty')
    F = _array(p, doc, "faces", FACE_SIZE[kind], integer=True)
    if len(F) == 0:
        raise FormatError(p, 'key "faces" is empty')
    bad = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if len(bad):
        i = int(bad[0])
        raise FormatError(
            p, f"faces[{i}] = {F[i].tolist()} references a vertex outside 0..{len(V) - 1}"
        )
    N = None
    if doc.get("normals") is not None:
        N = _array(p, doc, "normals", 3, integer=False)
        if len(N) != len(V):
            raise FormatError(
                p, f'key "normals" has {len(N)} rows, expected one per vertex ({len(V)})'
            )
    meta = doc.get("metadata", {})
    if not isinstance(meta, dict):
        raise FormatError(p, f'key "metadata" must be an object, got {type(meta).__name__}')
    extra = {k: v for k, v in doc.items() if k not in _KNOWN_KEYS}
    try:
        return CMesh(
            V, F, N, units=units, kind="quad" if kind == "quad" else "hex", metadata=meta,
            extra=extra,
        )  # fmt: skip
    except MeshError as exc:
        raise FormatError(p, str(exc)) from None


# ------------------------------------------------------------------------- OBJ
_HEADER_RE = re.compile(r"#\s*fabkit cmesh\b(.*)")


def _write_obj(mesh: CMesh, fh: IO[str]) -> None:
    fh.write(f"# fabkit cmesh kind={mesh.kind} units={mesh.units}\n")
    fh.write(f"# {mesh.n_vertices} vertices, {mesh.n_faces} faces\n")
    fh.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in mesh.vertices.tolist()))
    if mesh.normals is not None:
        fh.write("".join(f"vn {x!r} {y!r} {z!r}\n" for x, y, z in mesh.normals.tolist()))
        fh.write(
            "".join(
                "f " + " ".join(f"{i + 1}//{i + 1}" for i in f) + "\n" for f in mesh.faces.tolist()
            )
        )
    else:
        fh.write(
            "".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in mesh.faces.tolist())
        )


def _obj_floats(path: Path, lineno: int, parts: list[str], what: str) -> list[float]:
    if len(parts) < 3:
        raise FormatError(path, f"line {lineno}: {what} needs 3 coordinates")
    try:
        xyz = [float(t) for t in parts[:3]]
    except ValueError:
        raise FormatError(path, f"line {lineno}: {what} has a non-numeric coordinate") from None
    if not all(math.isfinite(x) for x in xyz):
        raise FormatError(path, f"line {lineno}: {what} has a non-finite coordinate (NaN/inf)")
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


def _read_obj(path: Path, data: bytes) -> CMesh:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file (expected an ASCII OBJ)") from None
    V: list[list[float]] = []
    VN: list[list[float]] = []
    faces: list[list[int]] = []
    fnorm: list[list[int] | None] = []
    units, kind = "mm", None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            m = _HEADER_RE.match(line)
            if m:
                for kv in m.group(1).split():
                    k, _, v = kv.partition("=")
                    if k == "units" and v:
                        units = v
                    elif k == "kind" and v in FACE_SIZE:
                        kind = v
            continue
        parts = line.split()
        tag, rest = parts[0], parts[1:]
        if tag == "v":
            V.append(_obj_floats(path, lineno, rest, "vertex"))
        elif tag == "vn":
            VN.append(_obj_floats(path, lineno, rest, "normal"))
        elif tag == "f":
            if len(rest) < 3:
                raise FormatError(path, f"line {lineno}: a face needs at least 3 vertices")
            f, fn = [], []
            for tok in rest:
                sub = tok.split("/")
                f.append(_obj_index(path, lineno, sub[0], len(V), "vertex"))
                if len(sub) == 3 and sub[2]:
                    fn.append(_obj_index(path, lineno, sub[2], len(VN), "normal"))
            faces.append(f)
            fnorm.append(fn if len(fn) == len(f) else None)
        # vt, o, g, s, usemtl, mtllib, l, ... carry nothing a C-mesh needs
    if not V:
        raise FormatError(path, "no vertices ('v' lines) found")
    if not faces:
        raise FormatError(path, "no faces ('f' lines) found")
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
    if kind is not None and FACE_SIZE[kind] != k:
        kind = None  # header disagrees with the data; trust the data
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


# ------------------------------------------------------------------------- PLY
def _write_ply(mesh: CMesh, fh: IO[bytes], binary: bool) -> None:
    has_n = mesh.normals is not None
    k = mesh.faces.shape[1]
    fmt = "binary_little_endian" if binary else "ascii"
    head = [
        "ply",
        f"format {fmt} 1.0",
        f"comment fabkit cmesh kind={mesh.kind} units={mesh.units}",
        f"element vertex {mesh.n_vertices}",
        "property double x",
        "property double y",
        "property double z",
    ]
    if has_n:
        head += ["property double nx", "property double ny", "property double nz"]
    head += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header"]
    fh.write(("\n".join(head) + "\n").encode("ascii"))
    VN = mesh.vertices if not has_n else np.hstack([mesh.vertices, mesh.normals])  # type: ignore[list-item]
    if binary:
        fh.write(np.ascontiguousarray(VN, dtype="<f8").tobytes())
        rec = np.zeros(mesh.n_faces, dtype=[("k", "u1"), ("i", "<i4", (k,))])
        rec["k"] = k
        rec["i"] = mesh.faces
        fh.write(rec.tobytes())
    else:
        fh.write("".join(" ".join(repr(x) for x in row) + "\n" for row in VN.tolist()).encode())
        fh.write(
            "".join(f"{k} " + " ".join(map(str, f)) + "\n" for f in mesh.faces.tolist()).encode()
        )


PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


class PlyElement:
    """One ``element`` of a PLY header: name, row count and properties.

    ``props`` holds ``(name, type, list_count_type)``; the last is None for a scalar.
    """

    def __init__(self, name: str, count: int) -> None:
        self.name = name
        self.count = count
        self.props: list[tuple[str, str, str | None]] = []


def parse_ply_header(path: Path, data: bytes) -> tuple[str, list[PlyElement], dict[str, str], int]:
    """Parse the header at the start of ``data`` (the whole file or its first bytes).

    Returns ``(format, elements, fabkit_comments, body_offset)``; shared by the mesh
    reader here and the point-cloud reader of ``scans``.
    """
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FormatError(path, "not a PLY file (missing 'ply' magic or 'end_header')")
    nl = data.find(b"\n", end)
    body = nl + 1 if nl >= 0 else len(data)
    try:
        lines = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise FormatError(path, "PLY header is not ASCII") from None
    fmt = ""
    elements: list[PlyElement] = []
    comments: dict[str, str] = {}
    for lineno, line in enumerate(lines, 1):
        t = line.split()
        if not t or t[0] == "ply":
            continue
        if t[0] == "format":
            if len(t) < 2 or t[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise FormatError(path, f"header line {lineno}: unknown PLY format {line!r}")
            fmt = t[1]
        elif t[0] == "comment":
            m = _HEADER_RE.match("# " + " ".join(t[1:]))
            if m:
                for kv in m.group(1).split():
                    k, _, v = kv.partition("=")
                    comments[k] = v
        elif t[0] == "element":
            try:
                elements.append(PlyElement(t[1], int(t[2])))
            except (IndexError, ValueError):
                raise FormatError(path, f"header line {lineno}: bad element {line!r}") from None
        elif t[0] == "property":
            if not elements:
                raise FormatError(path, f"header line {lineno}: property before any element")
            if len(t) == 5 and t[1] == "list" and t[2] in PLY_TYPES and t[3] in PLY_TYPES:
                elements[-1].props.append((t[4], t[3], t[2]))
            elif len(t) == 3 and t[1] in PLY_TYPES:
                elements[-1].props.append((t[2], t[1], None))
            else:
                raise FormatError(path, f"header line {lineno}: bad property {line!r}")
    if not fmt:
        raise FormatError(path, "PLY header has no 'format' line")
    return fmt, elements, comments, body


def _read_ply(path: Path, data: bytes) -> CMesh:
    fmt, elements, comments, body = parse_ply_header(path, data)
    tables: dict[str, dict[str, Any]] = {}
    if fmt == "ascii":
        tokens = data[body:].split()
        pos = 0
        for el in elements:
            cols: dict[str, list[Any]] = {p[0]: [] for p in el.props}
            for r in range(el.count):
                for name, _typ, lst in el.props:
                    try:
                        if lst is None:
                            cols[name].append(float(tokens[pos]))
                            pos += 1
                        else:
                            c = int(tokens[pos])
                            cols[name].append([int(x) for x in tokens[pos + 1 : pos + 1 + c]])
                            if len(cols[name][-1]) != c:
                                raise IndexError
                            pos += 1 + c
                    except IndexError:
                        raise FormatError(
                            path, f"element {el.name!r} row {r}: the file ends too early"
                        ) from None
                    except ValueError:
                        raise FormatError(
                            path, f"element {el.name!r} row {r}: bad value for {name!r}"
                        ) from None
            tables[el.name] = cols
    else:
        bo = "<" if fmt == "binary_little_endian" else ">"
        pos = body
        for el in elements:
            if all(lst is None for _, _, lst in el.props):
                dt = np.dtype([(n, bo + PLY_TYPES[t]) for n, t, _ in el.props])
                need = dt.itemsize * el.count
                if pos + need > len(data):
                    raise FormatError(path, f"element {el.name!r}: the file ends too early")
                arr = np.frombuffer(data, dtype=dt, count=el.count, offset=pos)
                pos += need
                tables[el.name] = {n: arr[n].astype(np.float64) for n, _, _ in el.props}
                continue
            cols = {p[0]: [] for p in el.props}
            for r in range(el.count):
                for name, typ, lst in el.props:
                    try:
                        if lst is None:
                            size = np.dtype(PLY_TYPES[typ]).itemsize
                            (val,) = struct.unpack_from(bo + _struct(typ), data, pos)
                            cols[name].append(float(val))
                            pos += size
                        else:
                            (c,) = struct.unpack_from(bo + _struct(lst), data, pos)
                            pos += np.dtype(PLY_TYPES[lst]).itemsize
                            size = np.dtype(PLY_TYPES[typ]).itemsize
                            vals = struct.unpack_from(bo + _struct(typ) * c, data, pos)
                            pos += size * c
                            cols[name].append([int(v) for v in vals])
                    except struct.error:
                        raise FormatError(
                            path, f"element {el.name!r} row {r}: the file ends too early"
                        ) from None
            tables[el.name] = cols
    return _ply_mesh(path, tables, comments)


def _struct(typ: str) -> str:
    return {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}[
        PLY_TYPES[typ]
    ]


def _ply_mesh(path: Path, tables: dict[str, dict[str, Any]], comments: dict[str, str]) -> CMesh:
    vt = tables.get("vertex")
    if vt is None or not all(c in vt for c in "xyz"):
        raise FormatError(path, "no 'vertex' element with x, y, z")
    V = np.column_stack([np.asarray(vt[c], dtype=np.float64) for c in "xyz"])
    if len(V) == 0:
        raise FormatError(path, "the 'vertex' element is empty")
    bad = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if len(bad):
        raise FormatError(path, f"vertex {int(bad[0])} has a non-finite coordinate (NaN/inf)")
    N = None
    if all(c in vt for c in ("nx", "ny", "nz")):
        N = np.column_stack([np.asarray(vt[c], dtype=np.float64) for c in ("nx", "ny", "nz")])
        bad = np.flatnonzero(~np.isfinite(N).all(axis=1))
        if len(bad):
            raise FormatError(path, f"vertex {int(bad[0])} has a non-finite normal")
    ft = tables.get("face")
    key = (
        None
        if ft is None
        else next((k for k in ("vertex_indices", "vertex_index") if k in ft), None)
    )
    if ft is None or key is None:
        raise FormatError(path, "no 'face' element with vertex_indices")
    faces = ft[key]
    if len(faces) == 0:
        raise FormatError(path, "the 'face' element is empty")
    sizes = sorted({len(f) for f in faces})
    if len(sizes) > 1:
        raise FormatError(path, f"mixed face sizes {sizes}; a C-mesh is all quads or all hexagons")
    if sizes[0] not in (4, 6):
        raise FormatError(
            path, f"faces have {sizes[0]} vertices; a C-mesh needs quads (4) or hexagons (6)"
        )
    F = np.array(faces, dtype=np.int64)
    bad = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if len(bad):
        i = int(bad[0])
        raise FormatError(path, f"face {i} = {F[i].tolist()} references a missing vertex")
    units = comments.get("units") or "mm"
    try:
        return CMesh(V, F, N, units=units)
    except MeshError as exc:
        raise FormatError(path, str(exc)) from None
