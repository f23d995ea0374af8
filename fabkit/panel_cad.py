"""The panel export: ``P0001.step`` ..., ``panels.step``, ``.stl``, ``.json``, ``.png`` (§6.1).

Per-panel STEP files carry the panel's name as their product (XCAF), in the
assembly frame and/or the panel's local frame (:func:`local_frames`);
``panels.stl`` holds one closed body per solid (:func:`body_stl`); with supports
the flat plates are nested onto ``plates-NNN.dxf`` sheets (:mod:`fabkit.plates`,
:mod:`fabkit.nesting`, :mod:`fabkit.dxf`) beside the connector table.

:func:`export_panels` builds and checks every solid first (:mod:`fabkit.panel_solids`,
CadQuery imported when called, so ``import fabkit`` stays light), then writes all
files through one :class:`solver.io.OutputFolder`: each file is staged in a hidden
folder inside the output directory and the files are renamed into place together
when all are complete, so a failure leaves the directory as it was. An output that
would replace one of the inputs is refused (:class:`PanelError`) before anything
is built. Lengths are millimetres (the geometry is converted to mm, §6.1).
"""

from __future__ import annotations

import logging
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from solver.io import OutputFolder
from solver.progress import progress

from .errors import PanelError
from .panel_math import FloatArray
from .panel_model import PanelGeometry
from .panel_report import (
    PanelSummary,
    SupportSummary,
    panel_names,
    panel_summary,
    panels_document,
    plot_kinks,
)
from .panel_solids import panel_solid, plate_solid, support_solid
from .plates import PlateSet, flat_plates

if TYPE_CHECKING:  # pragma: no cover
    import cadquery as cq

__all__ = [
    "ExportResult",
    "PlateOptions",
    "export_panels",
    "local_frames",
    "panel_solid",
    "plate_solid",
    "support_solid",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_panels` wrote and how long it took.

    Attributes
    ----------
    out_dir : Path
    files : list of str
        The names written into ``out_dir``, in the order they were made.
    n_panels, n_supports : int
    seconds, seconds_solids, seconds_step : float
        Wall-clock time of everything, of building the solids, of the STEP files.
    document : dict
        The ``panels.json`` document.
    summary : PanelSummary
        Its ``summary``, typed.
    """

    out_dir: Path
    files: list[str]
    n_panels: int
    n_supports: int
    seconds: float
    seconds_solids: float
    seconds_step: float
    document: dict[str, Any]
    summary: PanelSummary

    def to_dict(self) -> dict[str, Any]:
        """The result as JSON-ready data (the summary as in ``panels.json``)."""
        return {
            "out_dir": str(self.out_dir),
            "files": list(self.files),
            "n_panels": self.n_panels,
            "n_supports": self.n_supports,
            "seconds": self.seconds,
            "seconds_solids": self.seconds_solids,
            "seconds_step": self.seconds_step,
            "summary": self.summary.to_dict(),
        }


#: Timestamp written into every STEP header, so that the same input gives the same bytes
#: (OCCT writes the current time; ``SOURCE_DATE_EPOCH`` overrides, as for reproducible builds).
#: The per-panel files are named through XCAF, without OCCT's per-process product counter,
#: so they are byte-identical between exports, also within one process; the assembly's
#: colour styles come out in an order that varies between runs.
_STEP_TIME_RE = re.compile(rb"(FILE_NAME\('[^']*',')[0-9T:\-]+(')")


def _step_time() -> bytes:
    epoch = int(os.environ.get("SOURCE_DATE_EPOCH", "0"))
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(epoch)).encode()


def _fix_step_header(path: Path) -> None:
    """Replace OCCT's wall-clock timestamp in ``FILE_NAME`` by :func:`_step_time`."""
    data = path.read_bytes()
    fixed = _STEP_TIME_RE.sub(lambda m: m.group(1) + _step_time() + m.group(2), data, count=1)
    path.write_bytes(fixed)


def _colour(value: float, hi: float) -> tuple[float, float, float]:
    import matplotlib

    rgba = matplotlib.colormaps["viridis"](value / hi if hi > 0 else 0.0)
    return (float(rgba[0]), float(rgba[1]), float(rgba[2]))


def _plate_width(geo: PanelGeometry, supports: float | None, support_width: float | None) -> float:
    """The plate thickness (default the panel thickness); bad support options refused."""
    if supports is not None and not (math.isfinite(supports) and supports > 0):
        raise PanelError(f"`supports` (depth) must be a positive length, got {supports!r}")
    width = geo.thickness if support_width is None else float(support_width)
    if not (math.isfinite(width) and width > 0):
        raise PanelError(f"`support_width` must be a positive length, got {support_width!r}")
    return width


def build_panel_solids(geo: PanelGeometry) -> list[cq.Solid]:
    """Every panel solid, checked (:func:`~fabkit.panel_solids.panel_solid`); slivers logged."""
    loose: list[str] = []
    solids = [
        panel_solid(geo, f, loose)
        for f in progress(range(geo.n_panels), total=geo.n_panels, desc="panels")
    ]
    if loose:
        log.warning(
            "%d panels (%s) are slivers: their side planes meet within the panel, so their solids "
            "have fewer than 6 faces",
            len(loose), ", ".join(loose[:5]) + (" ..." if len(loose) > 5 else ""),
        )  # fmt: skip
    return solids


def build_support_solids(plates: PlateSet) -> list[cq.Solid]:
    """One solid per flat support plate (:func:`~fabkit.panel_solids.plate_solid`)."""
    return [plate_solid(p) for p in progress(plates.plates, desc="supports")]


def panel_assembly(
    geo: PanelGeometry, solids: list[cq.Solid], plates: list[cq.Solid]
) -> cq.Assembly:
    """The assembly ``panels``: panels coloured by their largest kink, plates grey."""
    import cadquery as cq

    names = panel_names(geo.n_panels)
    pmax = np.nan_to_num(np.where(np.isfinite(geo.kinks_deg), geo.kinks_deg, 0.0)).max(axis=1)
    hi = float(pmax.max(initial=0.0))
    assy = cq.Assembly(name="panels")
    for f, s in enumerate(solids):
        assy.add(s, name=names[f], color=cq.Color(*_colour(float(pmax[f]), hi)))
    for e, s in enumerate(plates):
        assy.add(
            s, name=f"S{e + 1:0{max(4, len(str(len(plates))))}d}", color=cq.Color(0.6, 0.6, 0.62)
        )
    return assy


#: the files this exporter owns in its output folder: panel files of an earlier, larger
#: export and its previews are removed when the new files are in place, so a folder never
#: holds the panels of two runs
OWNED = (
    r"^(P\d{4,}(\.local)?\.step|panels\.(step|stl|json|png)|panels-strips\.png"
    r"|plates-\d{3,}\.(dxf|svg)|connectors\.(csv|md))$"
)

#: the frames ``export_panels`` writes the per-panel STEP files in
Frame = Literal["assembly", "local", "both"]


@dataclass(frozen=True)
class PlateOptions:
    """How the support plates are cut and nested (mm): slot clearance, fixing holes, sheets."""

    clearance: float = 0.2
    hole_diameter: float = 3.0
    sheet: tuple[float, float] = (600.0, 400.0)
    spacing: float = 5.0
    colors: dict[str, tuple[int, int]] | None = None


def local_frames(geo: PanelGeometry) -> FloatArray:
    """The local frame of every panel, ``(m, 4, 4)``: ``X_assembly = T @ [X_local, 1]``.

    Origin: the mean of the panel's outer corners (panel centred); z: the panel's
    outward axis; x: from corner 0 towards corner 1, orthogonal to z; y = z x x.
    """
    o = geo.corners.mean(axis=1)
    z = geo.axis / np.linalg.norm(geo.axis, axis=1, keepdims=True)
    x = geo.corners[:, 1] - geo.corners[:, 0]
    x = x - np.einsum("ij,ij->i", x, z)[:, None] * z
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    T = np.zeros((geo.n_panels, 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, o
    T[:, 3, 3] = 1.0
    return T


def transformed(shape: cq.Shape, T: FloatArray) -> cq.Shape:
    """``shape`` moved by the rigid 4 x 4 matrix ``T`` (a copy)."""
    import cadquery as cq
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Trsf

    tr = gp_Trsf()
    tr.SetValues(*(float(v) for v in np.asarray(T)[:3].reshape(-1)))
    return cq.Shape.cast(BRepBuilderAPI_Transform(shape.wrapped, tr, True).Shape())


def write_named_step(shape: cq.Shape, path: Path, name: str) -> None:
    """A STEP file whose product is ``name`` (XCAF label name), timestamp fixed."""
    from OCP.STEPCAFControl import STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    label = tool.AddShape(shape.wrapped, False)
    TDataStd_Name.Set_s(label, TCollection_ExtendedString(name))
    writer = STEPCAFControl_Writer()
    writer.SetNameMode(True)
    writer.Transfer(doc, STEPControl_AsIs)
    if int(writer.Write(str(path))) != 1:  # IFSelect_RetDone
        raise PanelError(f"{path}: the STEP writer failed")
    _fix_step_header(path)


def body_stl(
    bodies: Sequence[tuple[str, cq.Shape]], tolerance: float = 0.05, angular: float = 0.5
) -> str:
    """ASCII STL with one named ``solid`` per body, each meshed and written on its own.

    Each body is meshed by ``BRepMesh_IncrementalMesh`` (chord error ``tolerance``
    mm, ``angular`` rad: 0.05 mm on the panels' spheres, fixing holes as 13-gons; a
    preview, not a cut file) and written by OCCT's STL writer, so its triangles
    share the nodes of its own face boundaries: a closed body per solid.
    """
    import tempfile

    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.StlAPI import StlAPI_Writer

    out: list[str] = []
    writer = StlAPI_Writer()
    writer.ASCIIMode = True
    with tempfile.TemporaryDirectory(prefix="fabkit-stl-") as tmp:
        f = Path(tmp) / "body.stl"
        for name, shape in bodies:
            BRepMesh_IncrementalMesh(shape.wrapped, tolerance, False, angular, False)
            if not writer.Write(shape.wrapped, str(f)):
                raise PanelError(f"panels.stl: OCCT could not write the body {name}")
            text = f.read_text()
            # the facets between OCCT's "solid" and "endsolid" lines, renamed
            body = text[text.index("\n") + 1 : text.rindex("endsolid")]
            out.append(f"solid {name}\n{body}endsolid {name}\n")
    return "".join(out)


def _outputs(
    geo: PanelGeometry, frame: Frame, stl: bool, png: bool, supports: bool
) -> tuple[list[str], list[str], list[str]]:
    """File names: assembly-frame panels, local-frame panels, the rest (fixed plate sheets
    are added when nested)."""
    names = panel_names(geo.n_panels)
    asm = [f"{n}.step" for n in names] if frame != "local" else []
    loc = [f"{n}.local.step" for n in names] if frame != "assembly" else []
    extra = ["panels.step", *["panels.stl"] * stl, "panels.json", *["panels.png"] * png]
    extra += ["panels-strips.png"] * png
    if supports:
        extra += ["connectors.csv", "connectors.md"]
    return asm, loc, extra


def _write_plate_sheets(stage: OutputFolder, plates: PlateSet, opt: PlateOptions) -> list[str]:
    """The plates nested onto sheets: ``plates-NNN.dxf`` and ``.svg`` (the strips' DXF rules)."""
    from . import dxf
    from .nesting import place
    from .plates import plate_parts

    nesting = place(plate_parts(plates), opt.sheet, opt.spacing)
    n = len(nesting.sheets)
    files = []
    for sh in nesting.sheets:
        base = f"plates-{sh.index:0{max(3, len(str(n)))}d}"
        placed = dxf.place(sh.parts)
        dxf.write_dxf(
            stage.path(f"{base}.dxf"), placed, opt.colors, (0.0, 0.0, sh.width, sh.height)
        )
        label = f"{base}: {len(sh.parts)} support plates, {sh.width:g} x {sh.height:g} mm"
        dxf.write_svg(stage.path(f"{base}.svg"), placed, sh.width, sh.height, opt.colors, label)
        files += [f"{base}.dxf", f"{base}.svg"]
    return files


def export_panels(
    geo: PanelGeometry,
    out_dir: str | os.PathLike[str],
    *,
    supports: float | None = None,
    support_width: float | None = None,
    stl: bool = True,
    png: bool = True,
    frame: Frame = "assembly",
    plate_options: PlateOptions | None = None,
    protect: tuple[str | os.PathLike[str], ...] = (),
) -> ExportResult:
    """Write the panel files into ``out_dir``: STEP per panel, the assembly, STL, JSON, PNG.

    Parameters
    ----------
    geo : PanelGeometry
        From :func:`fabkit.panels.panel_geometry` (mm).
    out_dir : directory (created if missing).
    supports : float, optional
        Depth of the support plates (mm); None = no supports. With supports the
        plates are also written flat: ``plates-NNN.dxf`` (+ ``.svg``) nested on
        sheets, and the connector table ``connectors.csv`` / ``.md``.
    support_width : float, optional
        Plate thickness, default the panel thickness.
    stl, png : bool
        Also write ``panels.stl`` (one closed body per panel and plate) and the
        pictures ``panels.png`` and ``panels-strips.png``.
    frame : "assembly", "local" or "both"
        Per-panel STEP files in assembly coordinates (``P0001.step``), in the
        panel's local frame (``P0001.local.step``, :func:`local_frames`; the
        matrix is in ``panels.json``), or both.
    plate_options : PlateOptions, optional
        Slot clearance, fixing holes, sheet size and spacing of the plates.
    protect : paths that must not be overwritten (the CLI passes its input mesh).

    All solids are built and checked before the first file is written; the files
    go through one :class:`solver.io.OutputFolder` (staged, then renamed together);
    panel files of an earlier, larger export in ``out_dir`` are removed then.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    width = _plate_width(geo, supports, support_width)
    if frame not in ("assembly", "local", "both"):
        raise PanelError(f"`frame` must be 'assembly', 'local' or 'both', got {frame!r}")
    opt = plate_options or PlateOptions()
    asm, loc, extra = _outputs(geo, frame, stl, png, supports is not None)
    with OutputFolder(out, inputs=protect, owned=OWNED, error=PanelError) as stage:
        # every target first: an input among them is refused before anything is built
        paths = {name: stage.path(name) for name in [*asm, *loc, *extra]}
        solids = build_panel_solids(geo)
        plates = None
        plate_solids: list[cq.Solid] = []
        if supports is not None:
            plates = flat_plates(
                geo, supports, width, clearance=opt.clearance, hole_diameter=opt.hole_diameter
            )
            plate_solids = build_support_solids(plates)
        t1 = time.perf_counter()
        T = local_frames(geo)
        _write_steps(geo, solids, plate_solids, paths, (asm, loc), T)
        t2 = time.perf_counter()
        sheets = _write_previews_and_plates(stage, geo, solids, plates, plate_solids, opt, stl)
        sup = None if supports is None else SupportSummary(len(plate_solids), supports, width)
        summary = panel_summary(geo, sup)
        doc = panels_document(geo, asm or loc, summary)
        _add_frames(doc, T, loc)
        if plates is not None:
            doc["plates"] = plates_document(plates, sheets)
        stage.write_json("panels.json", doc)
        if png:
            plot_kinks(geo, paths["panels.png"], plates=plates)
            plot_strip_model(geo, paths["panels-strips.png"])
    t3 = time.perf_counter()
    log.info(
        "%d panels, %d supports: solids %.2f s, STEP %.2f s, total %.2f s",
        len(solids), len(plate_solids), t1 - t0, t2 - t1, t3 - t0,
    )  # fmt: skip
    return ExportResult(
        out_dir=out,
        files=[*asm, *loc, *extra, *sheets],
        n_panels=len(solids),
        n_supports=len(plate_solids),
        seconds=t3 - t0,
        seconds_solids=t1 - t0,
        seconds_step=t2 - t1,
        document=doc,
        summary=summary,
    )


def _write_steps(
    geo: PanelGeometry,
    solids: list[cq.Solid],
    plate_solids: list[cq.Solid],
    paths: dict[str, Path],
    files: tuple[list[str], list[str]],
    T: FloatArray,
) -> None:
    """Per-panel STEP files (named P0001 ...; assembly and/or local frame) and panels.step."""
    names = panel_names(geo.n_panels)
    asm, loc = files
    for f, s in enumerate(solids):
        if asm:
            write_named_step(s, paths[asm[f]], names[f])
        if loc:
            write_named_step(transformed(s, np.linalg.inv(T[f])), paths[loc[f]], names[f])
    panel_assembly(geo, solids, plate_solids).export(str(paths["panels.step"]), exportType="STEP")
    _fix_step_header(paths["panels.step"])


def _write_previews_and_plates(
    stage: OutputFolder,
    geo: PanelGeometry,
    solids: list[cq.Solid],
    plates: PlateSet | None,
    plate_solids: list[cq.Solid],
    opt: PlateOptions,
    stl: bool,
) -> list[str]:
    """panels.stl (one body per solid), the plate sheets and the connector table."""
    names = panel_names(geo.n_panels)
    if stl:
        bodies = [*zip(names, solids, strict=True)]
        if plates is not None:
            bodies += [(p.name, s) for p, s in zip(plates.plates, plate_solids, strict=True)]
        stage.write_text("panels.stl", body_stl(bodies))
    if plates is None:
        return []
    sheets = _write_plate_sheets(stage, plates, opt)
    _write_connectors(stage, geo, plates)
    return sheets


def _add_frames(doc: dict[str, Any], T: FloatArray, local_files: list[str]) -> None:
    """Every panel's local frame (4 x 4, local -> assembly) and its local STEP file."""
    for f, p in enumerate(doc["panels"]):
        p["local_frame"] = T[f].tolist()
        p["local_file"] = local_files[f] if local_files else None


def plates_document(plates: PlateSet, sheets: list[str]) -> dict[str, Any]:
    """``panels.json``'s ``plates``: options, sheet files and every plate with its frame."""
    return {
        "depth": plates.depth,
        "thickness": plates.thickness,
        "clearance": plates.clearance,
        "slot_width": plates.thickness + plates.clearance,
        "hole_diameter": plates.hole_diameter,
        "sheets": [s for s in sheets if s.endswith(".dxf")],
        "plates": [p.to_dict() for p in plates.plates],
    }


def _write_connectors(stage: OutputFolder, geo: PanelGeometry, plates: PlateSet) -> None:
    from .plates import connector_rows, connectors_csv, connectors_markdown

    rows = connector_rows(geo, plates)
    stage.write_text("connectors.csv", connectors_csv(rows))
    stage.write_text("connectors.md", connectors_markdown(rows))


def plot_strip_model(geo: PanelGeometry, path: Path) -> Path:
    """``panels-strips.png``: the strips of the mesh standing along the normals, with the hinges."""
    from .strip_model import plot_strips, strip_model

    model = strip_model(geo.mesh)
    return plot_strips([(model, f"strips along the normals ({geo.mesh.n_vertices} nodes)")], path)
