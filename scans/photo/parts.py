"""The designed parts of an ``export strips`` folder, read back for inspection.

``hinges.json`` gives every piece's strip, kind (``arc``, ``straight``,
``polyline``), radius, stations and placement on its sheet; ``assembly.json``
the export options (width, kerf K, hinge style); the sheets' DXF files
(``sheet-NNN.dxf``, R2010, mm) the cut contours (CUT: closed LWPOLYLINEs with
bulges, CIRCLE pin holes), score lines (SCORE) and engraved labels (ENGRAVE).
A piece is the CUT contour nearest to its placement point (the centre of its
start cap); features belong to the contour that contains them.

Stations are along the strip's centre line (docs/strips.md); the cut contour
is the nominal band grown by K/2 (holes shrunk by K/2).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import FormatError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DesignPart:
    """One cut piece as designed (sheet coordinates, mm, y up as in the DXF)."""

    name: str
    strip: int
    sheet: int
    kind: str
    radius: float | None
    width: float
    kerf: float
    start: float
    end: float
    nodes: tuple[int, ...]  # the hinges of the piece, in the order of ``stations``
    stations: FloatArray
    hinge: str
    hole_diameter: float | None
    outline: FloatArray
    holes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    scores: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    engrave: tuple[FloatArray, ...] = ()

    @property
    def length(self) -> float:
        """Nominal length (centre line, between the caps), mm."""
        return float(self.end - self.start)

    @property
    def cut_length(self) -> float:
        """Length of the cut contour along the centre line: each cap lies K/2 out (a line
        parallel to the hinge at the end station, offset along the tangent)."""
        k = self.kerf / 2
        if self.kind == "arc" and self.radius:
            return self.length + 2 * self.radius * math.asin(min(1.0, k / self.radius))
        return self.length + 2 * k

    @property
    def cut_width(self) -> float:
        return self.width + self.kerf

    def centred_stations(self) -> FloatArray:
        """Hinge stations relative to the middle of the piece (kerf-independent), mm."""
        return np.asarray(self.stations, dtype=np.float64) - 0.5 * (self.start + self.end)


#: the DXF layers of the score lines fabkit writes (fabkit.dxf: folds by direction)
SCORE_LAYERS = ("SCORE", "MOUNTAIN", "VALLEY")


def _read_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(p, "missing: is this an `export strips` output folder?") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(p, f"unreadable ({exc})") from None


def _flatten(entity: Any, tol: float = 0.002, step: float | None = None) -> FloatArray:
    """The entity's outline as points (arcs within ``tol``), straight runs cut every ``step``."""
    from ezdxf import path as dxfpath

    pts = np.array([(v.x, v.y) for v in dxfpath.make_path(entity).flattening(distance=tol)])
    if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    if step is None or len(pts) < 2:
        return pts
    nxt = np.roll(pts, -1, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(nxt - pts, axis=1) / step).astype(int))
    f = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(pts)), n)
    return pts[i] + f[:, None] * (nxt[i] - pts[i])


def _read_sheet(p: Path) -> dict[str, Any]:
    import ezdxf

    try:
        doc = ezdxf.readfile(str(p))
    except FileNotFoundError:
        raise FormatError(p, "missing sheet (listed in hinges.json)") from None
    except (OSError, ezdxf.DXFStructureError) as exc:
        raise FormatError(p, f"not a readable DXF file ({exc})") from None
    out: dict[str, Any] = {"outlines": [], "holes": [], "scores": [], "engrave": []}
    # score lines: the hinge folds are on MOUNTAIN / VALLEY (their fold direction), strip
    # ends and straight runs on SCORE
    for e in doc.modelspace():
        layer = str(e.dxf.layer).upper()
        t = e.dxftype()
        if layer == "CUT" and t == "LWPOLYLINE" and getattr(e, "closed", False):
            out["outlines"].append(_flatten(e, step=0.1))
        elif layer == "CUT" and t == "CIRCLE":
            out["holes"].append((e.dxf.center.x, e.dxf.center.y, e.dxf.radius))
        elif layer in SCORE_LAYERS and t == "LINE":
            out["scores"].append([(e.dxf.start.x, e.dxf.start.y), (e.dxf.end.x, e.dxf.end.y)])
        elif layer == "ENGRAVE" and t == "LWPOLYLINE":
            out["engrave"].append(_flatten(e, 0.01))
    return out


def _seg_distance(P: FloatArray, q: FloatArray) -> float:
    """Distance of point q to the closed polygon P."""
    A, B = P, np.roll(P, -1, axis=0)
    d = B - A
    t = np.clip(
        np.einsum("ij,ij->i", q - A, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-18), 0, 1
    )
    return float(np.min(np.linalg.norm(A + t[:, None] * d - q, axis=1)))


def _features(sh: dict[str, Any], j: int) -> tuple[FloatArray, FloatArray, tuple[FloatArray, ...]]:
    """Holes, score lines and engraved loops inside outline ``j`` of a sheet (cached per sheet:
    one vectorised containment test per outline)."""
    from matplotlib.path import Path as MPath

    cache = sh.setdefault("_features", {})
    if j not in cache:
        mp = MPath(sh["outlines"][j][::5])
        H = np.asarray(sh["holes"], dtype=np.float64).reshape(-1, 3)
        S = np.asarray(sh["scores"], dtype=np.float64).reshape(-1, 2, 2)
        E = sh["engrave"]
        ec = np.array([e.mean(axis=0) if len(e) else (np.nan, np.nan) for e in E]).reshape(-1, 2)
        h_in = mp.contains_points(H[:, :2]) if len(H) else np.zeros(0, bool)
        s_in = mp.contains_points(S.mean(axis=1)) if len(S) else np.zeros(0, bool)
        e_in = mp.contains_points(np.nan_to_num(ec, nan=1e18)) if len(E) else np.zeros(0, bool)
        cache[j] = (H[h_in], S[s_in], tuple(e for e, k in zip(E, e_in, strict=True) if k))
    out: tuple[FloatArray, FloatArray, tuple[FloatArray, ...]] = cache[j]
    return out


def read_parts(strips_dir: str | os.PathLike[str]) -> list[DesignPart]:
    """Every piece of an ``export strips`` folder (see the module docstring)."""
    d = Path(strips_dir)
    if not d.is_dir():
        raise FormatError(d, "not a folder (give the output folder of `fabkit export strips`)")
    hj = _read_json(d / "hinges.json")
    aj = _read_json(d / "assembly.json")
    try:
        opt = aj["options"]
        kerf = float(opt.get("kerf", 0.0))
        hinge = str(opt.get("hinge", hj.get("hinge", "score")))
        hd = opt.get("hole_diameter")
        width = float(hj["width"])
        strips = hj["strips"]
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(d / "hinges.json", f"missing key {exc}") from None
    sheets: dict[int, dict[str, Any]] = {}
    parts: list[DesignPart] = []
    for s in strips:
        for pc in s.get("pieces", []):
            pl = pc.get("placement") or {}
            k = int(pl.get("sheet", pc.get("sheet", 1)))
            if k not in sheets:
                sheets[k] = _read_sheet(d / f"sheet-{k:03d}.dxf")
            sh = sheets[k]
            if not sh["outlines"]:
                raise FormatError(d / f"sheet-{k:03d}.dxf", "has no CUT contour")
            q = np.array([float(pl.get("x", 0.0)), float(pl.get("y", 0.0))])
            j = int(np.argmin([_seg_distance(o[::10], q) for o in sh["outlines"]]))
            outline = sh["outlines"][j]
            holes, scores, eng = _features(sh, j)
            start, end = float(pc["start"]), float(pc["end"])
            inside = [i for i, x in enumerate(s["stations"]) if start < x < end]
            st = np.array([s["stations"][i] for i in inside], dtype=np.float64)
            nodes = tuple(int(s["nodes"][i]) for i in inside)
            parts.append(
                DesignPart(
                    name=str(pc["name"]),
                    strip=int(s["id"]),
                    sheet=k,
                    kind=str(s.get("kind", "")),
                    radius=float(s["radius"]) if s.get("radius") else None,
                    width=width,
                    kerf=kerf,
                    start=start,
                    end=end,
                    nodes=nodes,
                    stations=st,
                    hinge=hinge,
                    hole_diameter=float(hd) if hd else None,
                    outline=outline,
                    holes=holes,
                    scores=scores,
                    engrave=eng,
                )
            )
    if not parts:
        raise FormatError(d / "hinges.json", "lists no strip pieces")
    return parts
