"""Loading scans: PLY, PCD, XYZ/CSV, STL and OBJ point clouds or meshes.

The format is recognised by the file's content (magic bytes, header, the
shape of the first data lines), with the extension as a hint. Every failure is
a one-line :class:`solver.FormatError` naming the file: missing, empty, an
unknown format, a truncated body, a non-finite coordinate.

Memory stays bounded: binary PLY and PCD bodies are memory-mapped and text
bodies parsed in chunks; when a cloud has more than ``max_points`` points a
seeded random subset of about ``max_points`` is kept while reading, so the
full cloud never sits in memory. Meshes (faces present) are turned into points
by area-uniform sampling of their triangles (STL's duplicated vertices do not
matter then).
"""

from __future__ import annotations

import io
import logging
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import FormatError
from solver.io import PLY_TYPES, parse_ply_header

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Default bound on the number of points kept in memory.
MAX_POINTS = 2_000_000
#: Rows parsed at a time from text bodies.
CHUNK_ROWS = 500_000

_EXT = {
    ".ply": "ply",
    ".pcd": "pcd",
    ".xyz": "xyz",
    ".csv": "xyz",
    ".txt": "xyz",
    ".pts": "xyz",
    ".asc": "xyz",
    ".stl": "stl",
    ".obj": "obj",
}


@dataclass(frozen=True)
class PointData:
    """Points read from a scan file.

    Attributes
    ----------
    points : (k, 3) float64, in the file's (unknown) units.
    colors : (k, 3) float64 in [0, 1], or None.
    normals : (k, 3) float64, or None.
    format : "ply", "pcd", "xyz", "stl" or "obj".
    total : number of points in the file (before subsampling), or of
        samples drawn from a mesh.
    mesh : True when the file held a surface mesh that was sampled.
    """

    points: FloatArray
    colors: FloatArray | None
    normals: FloatArray | None
    format: str
    total: int
    mesh: bool = False


# ------------------------------------------------------------------ detection
def detect_format(path: Path, head: bytes, size: int) -> str:
    """The format of a file from its first bytes and size (extension as a hint)."""
    ext = _EXT.get(path.suffix.lower())
    found = _binary_format(head, size)
    if found is not None:
        return found
    text = head[:4096]
    lines = [ln.strip() for ln in text.splitlines()[:-1] or text.splitlines()]
    if _is_pcd(lines):
        return "pcd"
    if b"\x00" in text:
        raise FormatError(path, "unknown format: binary content that is not PLY, PCD or STL")
    found = _text_format([ln for ln in lines if ln and not ln.startswith((b"#", b"//"))], ext)
    if found is not None:
        return found
    hint = f" (the extension says {ext.upper()})" if ext else ""
    raise FormatError(path, f"unknown format{hint}: expected PLY, PCD, XYZ/CSV, STL or OBJ content")


def _binary_format(head: bytes, size: int) -> str | None:
    """PLY by its magic, STL by its size (binary) or its ``solid ... facet`` (ascii)."""
    if head.startswith(b"ply"):
        return "ply"
    if len(head) >= 84:
        n = int.from_bytes(head[80:84], "little")
        if n > 0 and size == 84 + 50 * n:
            return "stl"
    text = head[:4096]
    if text.lstrip().startswith(b"solid") and b"facet" in text:
        return "stl"
    return None


def _is_pcd(lines: list[bytes]) -> bool:
    """A PCD header: ``# .PCD`` first, or VERSION and FIELDS before DATA."""
    pcd_head = lines[: next((i for i, ln in enumerate(lines) if ln.startswith(b"DATA")), 12)]
    return any(ln.startswith(b"# .PCD") for ln in pcd_head[:2]) or (
        any(ln.startswith(b"VERSION") for ln in pcd_head[:3])
        and any(ln.startswith(b"FIELDS") for ln in pcd_head)
    )


def _numeric_row(line: bytes) -> bool:
    parts = [p for p in re.split(rb"[,;\s]+", line) if p]
    return len(parts) >= 3 and all(_is_number(p) for p in parts[:3])


def _text_format(data: list[bytes], ext: str | None) -> str | None:
    """OBJ by its keywords, XYZ/CSV by rows of numbers (after a header row when named so)."""
    if any(re.match(rb"^(v|vn|vt|f|o|g|usemtl|mtllib|s)\s", ln) for ln in data[:50]) and any(
        ln.startswith(b"v ") for ln in data
    ):
        return "obj"
    if any(_numeric_row(ln) for ln in data[:5]):
        return "xyz"
    if ext == "xyz" and len(data) > 1 and _numeric_row(data[1]):
        # a header line naming the columns, then numbers
        return "xyz"
    return None


def _is_number(tok: bytes) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def load_points(
    path: str | os.PathLike[str], *, max_points: int = MAX_POINTS, seed: int = 0
) -> PointData:
    """Read a scan file as points (see the module docstring).

    Raises
    ------
    FormatError
        The file is missing, empty, of unknown format, malformed, or has a
        non-finite coordinate.
    """
    p = Path(path)
    head, size = _file_head(p)
    fmt = detect_format(p, head, size)
    ext = _EXT.get(p.suffix.lower())
    if ext is not None and ext != fmt:
        log.warning("%s: the content is %s, not %s as the extension says", p, fmt, ext)
    out = _read_format(p, fmt, head, max_points, np.random.default_rng(seed))
    if len(out.points) == 0:
        raise FormatError(p, "the file holds no points")
    bad = np.flatnonzero(~np.isfinite(out.points).all(axis=1))
    if len(bad):
        raise FormatError(p, f"point {int(bad[0])} has a non-finite coordinate (NaN or inf)")
    if out.total > len(out.points):
        log.info("%s: kept %d of %d points (max_points)", p, len(out.points), out.total)
    return out


def _file_head(p: Path) -> tuple[bytes, int]:
    """The first 64 KiB of the file and its size; FormatError when there is no content."""
    if not p.exists():
        raise FormatError(p, "no such file")
    if p.is_dir():
        raise FormatError(p, "is a directory, not a scan file")
    size = p.stat().st_size
    if size == 0:
        raise FormatError(p, "the file is empty")
    with open(p, "rb") as fh:
        head = fh.read(65536)
    if not head.strip():
        raise FormatError(p, "the file is empty")
    return head, size


def _read_format(
    p: Path, fmt: str, head: bytes, max_points: int, rng: np.random.Generator
) -> PointData:
    if fmt == "ply":
        return _read_ply(p, head, max_points, rng)
    if fmt == "pcd":
        return _read_pcd(p, head, max_points, rng)
    if fmt == "xyz":
        return _read_xyz(p, head, max_points, rng)
    if fmt == "obj":
        return _read_obj(p, max_points, rng)
    return _read_mesh(p, "stl", max_points, rng)


# --------------------------------------------------------------- subsampling
def _keep_mask(n: int, p_keep: float, rng: np.random.Generator) -> NDArray[np.bool_] | None:
    if p_keep >= 1.0:
        return None
    return rng.random(n) < p_keep


def _colors_from(cols: dict[str, FloatArray]) -> FloatArray | None:
    names = next(
        (c for c in (("red", "green", "blue"), ("r", "g", "b")) if all(k in cols for k in c)),
        None,
    )
    if names is None:
        return None
    C = np.column_stack([cols[k] for k in names]).astype(np.float64)
    return np.clip(np.nan_to_num(C / 255.0 if np.nanmax(C, initial=0.0) > 1.0 else C), 0, 1)


def _normals_from(cols: dict[str, FloatArray]) -> FloatArray | None:
    for names in (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z")):
        if all(k in cols for k in names):
            return np.column_stack([cols[k] for k in names]).astype(np.float64)
    return None


def _finish(
    path: Path, cols: dict[str, FloatArray], fmt: str, total: int, mesh: bool = False
) -> PointData:
    if not all(k in cols for k in "xyz"):
        raise FormatError(path, "no x, y, z coordinates")
    P = np.column_stack([cols["x"], cols["y"], cols["z"]]).astype(np.float64)
    return PointData(P, _colors_from(cols), _normals_from(cols), fmt, total, mesh)


# ------------------------------------------------------------------------ PLY
def _read_ply(path: Path, head: bytes, max_points: int, rng: np.random.Generator) -> PointData:
    if head.find(b"end_header") < 0:
        raise FormatError(path, "PLY header has no 'end_header' (within 64 KiB)")
    fmt, els, _, body = parse_ply_header(path, head)
    elements = [(e.name, e.count, [(n, t, lst is not None) for n, t, lst in e.props]) for e in els]
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise FormatError(path, "PLY has no 'vertex' element")
    faces = next((e for e in elements if e[0] == "face"), None)
    if faces is not None and faces[1] > 0:
        return _read_mesh(path, "ply", max_points, rng)
    if names[0] != "vertex":
        raise FormatError(path, "PLY point clouds must store the 'vertex' element first")
    _, n, props = elements[0]
    if n == 0:
        raise FormatError(path, "the 'vertex' element is empty")
    if any(lst for _, _, lst in props):
        raise FormatError(path, "list properties in the 'vertex' element are not supported")
    p_keep = min(1.0, max_points / n)
    if fmt == "ascii":
        cols = _read_text_rows(path, body, n, [pn for pn, _, _ in props], None, p_keep, rng)
        return _finish(path, cols, "ply", n)
    bo = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(pn, bo + PLY_TYPES[pt]) for pn, pt, _ in props])
    need = body + dt.itemsize * n
    if os.path.getsize(path) < need:
        raise FormatError(path, f"the file ends too early: {n} vertices announced")
    mm = np.memmap(path, dtype=dt, mode="r", offset=body, shape=(n,))
    return _finish(path, _gather(mm, [pn for pn, _, _ in props], p_keep, rng), "ply", n)


def _gather(
    mm: np.ndarray, names: list[str], p_keep: float, rng: np.random.Generator
) -> dict[str, FloatArray]:
    """Columns of a memory-mapped record array, subsampled chunk by chunk."""
    parts: dict[str, list[FloatArray]] = {k: [] for k in names}
    n = len(mm)
    for a in range(0, n, CHUNK_ROWS):
        block = mm[a : a + CHUNK_ROWS]
        keep = _keep_mask(len(block), p_keep, rng)
        for k in names:
            col = np.asarray(block[k], dtype=np.float64)
            parts[k].append(col if keep is None else col[keep])
    return {k: np.concatenate(v) for k, v in parts.items()}


def _read_text_rows(
    path: Path,
    offset: int,
    n: int | None,
    names: list[str],
    delimiter: str | None,
    p_keep: float,
    rng: np.random.Generator,
    skip_header: int = 0,
) -> dict[str, FloatArray]:
    """Parse numeric rows (``n`` of them, or to the end) from byte ``offset`` in chunks."""
    parts: list[FloatArray] = []
    width = len(names)
    done = 0
    with open(path, "rb") as fh:
        fh.seek(offset)
        for _ in range(skip_header):
            fh.readline()
        while n is None or done < n:
            want = CHUNK_ROWS if n is None else min(CHUNK_ROWS, n - done)
            lines = []
            for _ in range(want):
                ln = fh.readline()
                if not ln:
                    break
                if ln.strip() and not ln.lstrip().startswith((b"#", b"//")):
                    lines.append(ln)
            if not lines:
                break
            try:
                arr = np.loadtxt(
                    io.BytesIO(b"".join(lines)),
                    delimiter=delimiter,
                    ndmin=2,
                    usecols=range(width),
                    dtype=np.float64,
                )
            except ValueError as exc:
                msg = str(exc).splitlines()[0] if str(exc) else "bad number"
                raise FormatError(path, f"rows {done + 1}..: {msg}") from None
            keep = _keep_mask(len(arr), p_keep, rng)
            parts.append(arr if keep is None else arr[keep])
            done += len(lines)
    if n is not None and done < n:
        raise FormatError(path, f"the file ends too early: {n} points announced, {done} found")
    A = np.concatenate(parts) if parts else np.zeros((0, width))
    return {k: A[:, i] for i, k in enumerate(names)}


# ------------------------------------------------------------------------ PCD
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4",
              ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4"}  # fmt: skip


@dataclass(frozen=True)
class _PcdHeader:
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    n: int
    data: str
    body: int  # byte offset of the data


def _pcd_header(path: Path, head: bytes) -> _PcdHeader:
    """The PCD header lines up to DATA (FormatError when one is malformed or missing)."""
    h: dict[str, Any] = {"FIELDS": [], "SIZE": [], "TYPE": [], "COUNT": [], "POINTS": -1}
    h["DATA"] = ""
    pos = 0
    for raw in head.splitlines(keepends=True):
        pos += len(raw)
        t = raw.decode("ascii", "replace").split()
        if not t or t[0].startswith("#"):
            continue
        key = t[0].upper()
        if key in h:
            try:
                h[key] = _pcd_value(key, t[1:])
            except (ValueError, IndexError):
                raise FormatError(path, f"bad PCD header line {raw.strip()!r}") from None
        if key == "DATA":
            break
    if not h["DATA"] or h["POINTS"] < 0 or not h["FIELDS"]:
        raise FormatError(path, "PCD header lacks FIELDS, POINTS or DATA")
    counts = h["COUNT"] or [1] * len(h["FIELDS"])
    return _PcdHeader(h["FIELDS"], h["SIZE"], h["TYPE"], counts, h["POINTS"], h["DATA"], pos)


def _pcd_value(key: str, vals: list[str]) -> Any:
    if key in ("SIZE", "COUNT"):
        return [int(v) for v in vals]
    if key == "POINTS":
        return int(vals[0])
    if key == "DATA":
        return vals[0].lower()
    return vals


def _pcd_binary(
    path: Path, h: _PcdHeader, p_keep: float, rng: np.random.Generator
) -> dict[str, FloatArray]:
    """The scalar fields of a binary PCD body (memory-mapped, subsampled)."""
    if not (len(h.sizes) == len(h.types) == len(h.fields)):
        raise FormatError(path, "PCD header: FIELDS, SIZE and TYPE disagree")
    dt_fields: list[Any] = []
    for f, s, ty, c in zip(h.fields, h.sizes, h.types, h.counts, strict=True):
        code = _PCD_TYPES.get((ty.upper(), s))
        if code is None:
            raise FormatError(path, f"PCD field {f!r}: unsupported type {ty}{s}")
        dt_fields.append((f, "<" + code) if c == 1 else (f, "<" + code, (c,)))
    dt = np.dtype(dt_fields)
    if os.path.getsize(path) < h.body + dt.itemsize * h.n:
        raise FormatError(path, f"the file ends too early: {h.n} points announced")
    mm = np.memmap(path, dtype=dt, mode="r", offset=h.body, shape=(h.n,))
    scal = [f for f, c in zip(h.fields, h.counts, strict=True) if c == 1]
    return _gather(mm, scal, p_keep, rng)


def _unpack_rgb(cols: dict[str, FloatArray]) -> None:
    """PCD's packed ``rgb``/``rgba`` float into red, green, blue columns (in place)."""
    if "rgb" in cols or "rgba" in cols:
        packed = cols.pop("rgb") if "rgb" in cols else cols.pop("rgba")
        u = packed.astype(np.float32).view(np.uint32)
        cols["red"] = ((u >> 16) & 255).astype(np.float64)
        cols["green"] = ((u >> 8) & 255).astype(np.float64)
        cols["blue"] = (u & 255).astype(np.float64)


def _read_pcd(path: Path, head: bytes, max_points: int, rng: np.random.Generator) -> PointData:
    h = _pcd_header(path, head)
    if h.n == 0:
        raise FormatError(path, "the PCD file holds no points")
    if h.data == "binary_compressed":
        return _read_o3d_cloud(path, "pcd", max_points, rng)
    p_keep = min(1.0, max_points / h.n)
    names: list[str] = []
    for f, c in zip(h.fields, h.counts, strict=False):
        names += [f] if c == 1 else [f"{f}_{i}" for i in range(c)]
    if h.data == "ascii":
        cols = _read_text_rows(path, h.body, h.n, names, None, p_keep, rng)
    elif h.data == "binary":
        cols = _pcd_binary(path, h, p_keep, rng)
    else:
        raise FormatError(path, f"unknown PCD DATA kind {h.data!r}")
    _unpack_rgb(cols)
    return _finish(path, cols, "pcd", h.n)


# -------------------------------------------------------------------- XYZ/CSV
def _read_xyz(path: Path, head: bytes, max_points: int, rng: np.random.Generator) -> PointData:
    lines = [ln.strip() for ln in head.splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith((b"#", b"//"))]
    first = lines[0]
    delim = "," if b"," in first else ";" if b";" in first else None
    toks = [t for t in re.split(rb"[,;\s]+", first) if t]
    header = not all(_is_number(t) for t in toks[:3])
    if header:
        names = [t.decode("ascii", "replace").strip().strip('"').lower() for t in toks]
        if not all(k in names for k in "xyz"):
            raise FormatError(
                path, f"the CSV header {first.decode(errors='replace')!r} has no x, y, z"
            )
        sample = lines[1] if len(lines) > 1 else b""
    else:
        sample = first
    width = len([t for t in re.split(rb"[,;\s]+", sample) if t])
    if width < 3:
        raise FormatError(path, "rows need at least 3 numbers (x y z)")
    if header:
        names = names[:width]
    else:
        # x y z [r g b] or x y z [nx ny nz] [r g b]
        names = ["x", "y", "z"]
        extra = width - 3
        if extra >= 6:
            names += ["nx", "ny", "nz", "red", "green", "blue"]
        elif extra >= 3:
            names += ["red", "green", "blue"]
    total = _count_rows(path)
    p_keep = min(1.0, max_points / max(total, 1))
    cols = _read_text_rows(
        path, 0, None, names, delim, p_keep, rng, skip_header=_header_rows(path) if header else 0
    )
    rgb = [k for k in ("red", "green", "blue") if k in cols]
    if rgb and max(float(cols[k].max(initial=0.0)) for k in rgb) > 255:
        for k in rgb:
            cols.pop(k)
    return _finish(path, cols, "xyz", total)


def _header_rows(path: Path) -> int:
    """Comment lines plus the one header line before the data."""
    k = 0
    with open(path, "rb") as fh:
        for ln in fh:
            k += 1
            s = ln.strip()
            if s and not s.startswith((b"#", b"//")):
                return k
    return k


def _count_rows(path: Path) -> int:
    n = 0
    with open(path, "rb") as fh:
        while block := fh.read(1 << 24):
            n += block.count(b"\n")
    return n + 1


# ------------------------------------------------------------------ OBJ, STL
def _obj_has_faces(path: Path) -> bool:
    with open(path, "rb") as fh:
        return any(ln.startswith(b"f ") for ln in fh)


def _obj_vertex_blocks(path: Path) -> Iterator[list[bytes]]:
    """The coordinates of the ``v`` lines, :data:`CHUNK_ROWS` lines at a time."""
    rows: list[bytes] = []
    with open(path, "rb") as fh:
        for ln in fh:
            if ln.startswith(b"v "):
                rows.append(ln[2:])
                if len(rows) >= CHUNK_ROWS:
                    yield rows
                    rows = []
    if rows:
        yield rows


def _read_obj(path: Path, max_points: int, rng: np.random.Generator) -> PointData:
    if _obj_has_faces(path):
        return _read_mesh(path, "obj", max_points, rng)
    # a point cloud: the 'v' lines, optionally with r g b
    parts: list[FloatArray] = []
    total = 0
    width = None
    p_keep = min(1.0, max_points / max(1, os.path.getsize(path) // 30))
    for rows in _obj_vertex_blocks(path):
        total += len(rows)
        try:
            A = np.loadtxt(io.BytesIO(b"".join(rows)), ndmin=2, dtype=np.float64)
        except ValueError as exc:
            raise FormatError(path, f"bad 'v' line: {str(exc).splitlines()[0]}") from None
        width = A.shape[1] if width is None else min(width, A.shape[1])
        keep = _keep_mask(len(A), p_keep, rng)
        parts.append(A if keep is None else A[keep])
    if not parts:
        raise FormatError(path, "the OBJ file has no 'v' lines")
    w = width or 3
    A = np.concatenate([a[:, :w] for a in parts])
    cols = {"x": A[:, 0], "y": A[:, 1], "z": A[:, 2]}
    if w >= 6:
        cols.update({"red": A[:, 3], "green": A[:, 4], "blue": A[:, 5]})
    return _finish(path, cols, "obj", total)


def _read_o3d_cloud(path: Path, fmt: str, max_points: int, rng: np.random.Generator) -> PointData:
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    pc = o3d.io.read_point_cloud(str(path), format=fmt)
    P = np.asarray(pc.points, dtype=np.float64)
    total = len(P)
    keep = _keep_mask(total, min(1.0, max_points / max(total, 1)), rng)
    sel = slice(None) if keep is None else keep
    C = np.asarray(pc.colors, dtype=np.float64)[sel] if pc.has_colors() else None
    N = np.asarray(pc.normals, dtype=np.float64)[sel] if pc.has_normals() else None
    return PointData(P[sel], C, N, fmt, total)


def _read_mesh(path: Path, fmt: str, max_points: int, rng: np.random.Generator) -> PointData:
    """A surface mesh, sampled area-uniformly (as many samples as vertices, 200k at least)."""
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete

    m = o3d.io.read_triangle_mesh(str(path))
    V = np.asarray(m.vertices, dtype=np.float64)
    T = np.asarray(m.triangles, dtype=np.int64)
    if len(V) == 0 or len(T) == 0:
        raise FormatError(path, f"the {fmt.upper()} mesh has no triangles")
    if not np.isfinite(V).all():
        bad = int(np.flatnonzero(~np.isfinite(V).all(axis=1))[0])
        raise FormatError(path, f"vertex {bad} has a non-finite coordinate (NaN or inf)")
    A = V[T]
    area = 0.5 * np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1)
    if not area.sum() > 0:
        raise FormatError(path, f"the {fmt.upper()} mesh has zero area")
    k = int(min(max_points, max(200_000, len(V))))
    tri = rng.choice(len(T), size=k, p=area / area.sum())
    r1 = np.sqrt(rng.random(k))[:, None]
    r2 = rng.random(k)[:, None]
    P = (1 - r1) * A[tri, 0] + r1 * (1 - r2) * A[tri, 1] + r1 * r2 * A[tri, 2]
    C = None
    if m.has_vertex_colors():
        VC = np.asarray(m.vertex_colors, dtype=np.float64)
        C = VC[T[tri]].mean(axis=1)
    return PointData(P, C, None, fmt, k, mesh=True)
