"""Reading and writing C-meshes: native ``.cmesh.json``, OBJ with ``vn`` normals, and PLY;
and the one way outputs are written (:mod:`solver.io.output`).

The format is chosen by extension (:func:`read`, :func:`write`). Every reader
reports a malformed file as :class:`FormatError` naming the file and the key,
line or index at fault; every writer writes a temporary file beside the target
and renames it, so a crash never leaves a half-written output.

Modules: :mod:`~solver.io.cmesh_json` (the native format), :mod:`~solver.io.obj`,
:mod:`~solver.io.ply` (also the PLY header parser ``scans`` shares),
:mod:`~solver.io.limits` (what every reader refuses: coordinates beyond
1e15, JSON nested deeper than 64) and :mod:`~solver.io.output`
(:func:`atomic_write`, :class:`OutputFolder`, :func:`dumps_strict`: what holds
when things go wrong).
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import FormatError
from ..mesh import CMesh
from .cmesh_json import FORMAT_NAME, FORMAT_VERSION, dumps, from_dict, read_json, to_dict
from .obj import read_obj, write_obj
from .output import (
    OutputError,
    OutputFolder,
    atomic_write,
    dumps_strict,
    durable,
    refuse_inputs,
    same_file,
    strict,
    write_json,
)
from .ply import PLY_TYPES, PlyElement, parse_ply_header, read_ply, write_ply

__all__ = [
    "EXTENSIONS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PLY_TYPES",
    "OutputError",
    "OutputFolder",
    "PlyElement",
    "atomic_write",
    "dumps",
    "dumps_strict",
    "durable",
    "from_dict",
    "mesh_format",
    "parse_ply_header",
    "read",
    "refuse_inputs",
    "same_file",
    "strict",
    "to_dict",
    "write",
    "write_json",
]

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
        return read_json(p, data)
    if fmt == "obj":
        return read_obj(p, data)
    return read_ply(p, data)


def write(
    mesh: CMesh,
    path: str | os.PathLike[str],
    *,
    binary: bool = False,
    triangulate: bool = False,
    inputs: tuple[str | os.PathLike[str], ...] = (),
) -> Path:
    """Write ``mesh`` atomically; the format follows the extension.

    Parameters
    ----------
    binary : bool
        PLY only: binary little-endian instead of ASCII.
    triangulate : bool
        OBJ only: each face as a fan of triangles (for Open3D and other triangle-only
        readers); :func:`read` joins them back (see :func:`solver.io.obj.write_obj`).
    inputs : paths that must not be overwritten (the CLI passes its inputs).
    """
    p = Path(path)
    fmt = mesh_format(p)
    refuse_inputs([p], inputs, FormatError)
    if fmt == "json":
        text = dumps(mesh)
        with atomic_write(p) as fh:
            fh.write(text)
    elif fmt == "obj":
        with atomic_write(p) as fh:
            write_obj(mesh, fh, triangulate)
    else:
        with atomic_write(p, "wb") as fh:
            write_ply(mesh, fh, binary)
    return p
