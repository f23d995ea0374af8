"""Quick start: build an exact C-mesh, measure it, offset it, save it.

Run as ``python examples/quickstart.py [OUT_DIR]``; the test suite runs it too.
"""

from __future__ import annotations

import sys
from pathlib import Path

import solver


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    # a K-net (straight collapse) with 20 mm edges from the Moutard recurrence
    k = solver.knet(16, 10, length=20.0, step=0.1, angle=80.0, turning_u=2.0, turning_v=-2.0)
    print(solver.check(k).table())
    # its offset along the normals has circular collapse (Thm 3.1)
    s = k.metadata["construction"]["scale"]
    o = solver.offset(k, -0.3 * s)
    m = solver.check(o)
    print(f"offset: R = {m.radius:.3f} {o.units}, collapse {m.collapse}")
    solver.write(o, out / "offset.cmesh.json")
    solver.write(o, out / "offset.obj")
    print(f"strips: {len(o.strips)}, diagonal mesh faces: {o.diagonal_mesh(0).n_faces}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "quickstart-out"))
