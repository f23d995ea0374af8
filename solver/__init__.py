"""solver: C-meshes as data, their metrics and exact constructions (numpy/scipy only).

Notebook use mirrors the command line::

    import solver
    mesh = solver.read("design.cmesh.json")
    print(solver.check(mesh).table())
    solver.write(solver.offset(mesh, 5.0), "offset.obj")
"""

from .constructions import brickwall, demo_mesh, developable, knet, knet_from_normals, offset, pipe
from .errors import FabkitError, FormatError, MeshError, SolverError
from .io import read, write
from .mesh import CMesh, Strip
from .metrics import Metrics, check

__all__ = [
    "CMesh",
    "FabkitError",
    "FormatError",
    "MeshError",
    "Metrics",
    "SolverError",
    "Strip",
    "brickwall",
    "check",
    "demo_mesh",
    "developable",
    "knet",
    "knet_from_normals",
    "offset",
    "pipe",
    "read",
    "write",
]
