"""The strip pipeline, run one way, and its one exporter (``fabkit export strips|hinges``).

Stages (``docs/strips.md``, "Pipeline"); each takes the previous one's result
and never calls back:

1. the mesh in mm (:meth:`solver.CMesh.to_units`) and its check (:func:`solver.check`);
2. flattening (:func:`fabkit.strips.flatten`): the :class:`~fabkit.strips.Layout`;
3. parts (:func:`fabkit.features.check_options`, :func:`fabkit.parts.make_parts`):
   cut geometry with hinge features, labels, kerf and the split decision;
4. nesting (:func:`fabkit.nesting.place`, or :func:`fabkit.nesting.place_each`
   per strip): placements only;
5. the hinge table (:func:`fabkit.hinges.hinge_table`) and the assembly data
   (:func:`fabkit.assembly_data.summary`).

:func:`prepare` runs them all and returns a :class:`StripJob`, with nothing
written; ``fabkit export hinges`` writes its table, and :func:`export_strips`
writes

* ``sheet-NNN.dxf`` (+ ``.svg``, ``.png`` previews): nested strips per sheet, or
  with ``per_strip`` one ``strip-NNNN.dxf`` (+ ``.svg``) per strip;
* ``strips3d.png`` (with the previews): the strips in 3D along the normals, hinges
  marked, coloured by family (:func:`write_picture`);
* ``hinges.json``: the hinge layout (:mod:`fabkit.hinges`);
* ``assembly.json`` and ``assembly.md``: counts, cut length, sheet usage,
  hinges by type, split joints and the strip schedule (bill of materials).

Everything is computed and checked before the first file is written; the files
go through :class:`solver.io.OutputFolder` (staged inside the output directory,
moved into place when all are complete, never over the input), so a failure
leaves the directory as it was.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import solver
from solver import CMesh
from solver.io import OutputFolder
from solver.progress import progress

from . import dxf, hinges
from .assembly_data import markdown, summary
from .errors import FabricationError
from .features import check_options
from .nesting import EXPORT_TIME, Nesting, Sheet, place, place_each
from .parts import make_parts
from .strips import Layout, Options, flatten

log = logging.getLogger(__name__)

#: files this exporter owns in its output directory (stale ones are removed)
OWNED = r"^(sheet-\d+\.(dxf|svg|png)|strip-\d+(\.\d+)?\.(dxf|svg)|strips3d\.png)$"


@dataclass(frozen=True)
class StripJob:
    """Everything a strip export writes, computed and checked, nothing written yet."""

    layout: Layout
    nesting: Nesting
    hinge_table: dict[str, Any] = field(repr=False)
    assembly: dict[str, Any] = field(repr=False)
    per_strip: bool = False


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_strips` made: the layout, the nesting, the files it wrote, the
    assembly data and the hinge table."""

    layout: Layout
    nesting: Nesting
    files: list[Path]
    assembly: dict[str, Any]
    hinge_table: dict[str, Any] = field(repr=False)


def prepare(
    mesh: CMesh,
    options: Options | None = None,
    *,
    sheet: tuple[float, float] = (600.0, 400.0),
    spacing: float = 5.0,
    per_strip: bool = False,
    split: bool = True,
    force: bool = False,
    tol: float = 1e-6,
    nest_engine: str = "auto",
    nest_time: float = EXPORT_TIME,
    seed: int = 0,
) -> StripJob:
    """Run the strip pipeline on ``mesh``: mm, check, layout, parts, nesting, tables.

    ``nest_engine``, ``nest_time`` (seconds) and ``seed`` choose the nester
    (:func:`fabkit.nesting.place`); ``assembly.json`` says which one's result was kept.

    Raises
    ------
    FabricationError
        Not a C-mesh (without ``force``), impossible options, or a strip that does
        not fit a sheet (with ``split=False``).
    UnitError
        The mesh's unit is not one :mod:`solver.units` knows.
    """
    mesh = mesh.to_units("mm")
    metrics = solver.check(mesh, tol=tol)
    layout = flatten(mesh, metrics, options, force=force)
    check_options(layout)
    if layout.forced:
        log.warning("not a C-mesh within tolerance: cutting polyline bands (--force)")
    if per_strip:
        nesting = place_each(make_parts(layout, None, 0.0))
    else:
        parts = make_parts(layout, sheet, spacing, split=split)
        nesting = place(parts, sheet, spacing, engine=nest_engine, time_limit=nest_time, seed=seed)
    table = hinges.hinge_table(layout, nesting)
    return StripJob(layout, nesting, table, summary(layout, nesting, per_strip), per_strip)


def _name(prefix: str, i: int, n: int) -> str:
    return f"{prefix}-{i:0{max(3, len(str(n)))}d}"


def sheet_files(job: StripJob) -> list[tuple[str, Sheet]]:
    """The base file name of every sheet: ``sheet-NNN``, or per strip ``strip-NNNN``
    (``strip-NNNN.P`` for piece P of a split strip)."""
    out = []
    n = len(job.nesting.sheets)
    for sh in job.nesting.sheets:
        if job.per_strip:
            first = sh.parts[0][0]
            base = _name("strip", first.strip, len(job.layout.strips))
            if first.n_pieces > 1:
                base += f".{first.piece}"
        else:
            base = _name("sheet", sh.index, n)
        out.append((base, sh))
    return out


def _write_sheet(
    folder: OutputFolder,
    base: str,
    sh: Sheet,
    colors: dict[str, tuple[int, int]] | None,
    previews: bool,
    png: bool,
) -> None:
    """One sheet's DXF and, with ``previews``, its SVG (and PNG) into the staging folder."""
    placed = dxf.place(sh.parts)
    box = (0.0, 0.0, sh.width, sh.height)
    dxf.write_dxf(folder.path(f"{base}.dxf"), placed, colors, box)
    if not previews:
        return
    label = f"{base}: {len(sh.parts)} parts, {sh.width:g} x {sh.height:g} mm"
    dxf.write_svg(folder.path(f"{base}.svg"), placed, sh.width, sh.height, colors, label)
    if png:
        dxf.write_png(folder.path(f"{base}.png"), placed, sh.width, sh.height, colors, label)


def write_picture(job: StripJob, path: str | os.PathLike[str], title: str = "mesh") -> Path:
    """``strips3d.png``: the strips standing along the normals as built (Def. 2.1), coloured
    by family, hinges in black (:func:`fabkit.strip_model.plot_strips`)."""
    from .strip_model import plot_strips, strip_model

    lay = job.layout
    model = strip_model(lay.mesh, lay.width)
    label = f"{title}: {len(lay.strips)} strips, {lay.mesh.n_vertices} hinges"
    return plot_strips([(model, label)], path)


def write_strips(
    job: StripJob,
    out_dir: str | os.PathLike[str],
    *,
    colors: dict[str, tuple[int, int]] | None = None,
    previews: bool = True,
    source: str | os.PathLike[str] | None = None,
) -> list[Path]:
    """Write the files of ``job`` into ``out_dir`` together (:class:`solver.io.OutputFolder`);
    returns them in the order written. Stale sheet and strip files are removed."""
    out = Path(out_dir)
    title = Path(source).name if source is not None else "mesh"
    md = markdown(job.assembly, title)
    jobs = sheet_files(job)
    inputs = [] if source is None else [source]
    owned = re.compile(OWNED)
    before = [p for p in sorted(out.iterdir()) if owned.match(p.name)] if out.is_dir() else []
    with OutputFolder(
        out, inputs=inputs, owned=OWNED, error=FabricationError, prefix=".fabkit-strips-"
    ) as folder:
        for base, sh in progress(jobs, total=len(jobs), desc="sheets"):
            _write_sheet(folder, base, sh, colors, previews, not job.per_strip)
        if previews:
            write_picture(job, folder.path("strips3d.png"), title)
        hinges.write_json(folder.path("hinges.json"), job.hinge_table)
        folder.write_json("assembly.json", job.assembly, indent=1)
        folder.write_text("assembly.md", md)
    for old in before:
        if not old.exists():
            log.info("removed stale %s", old)
    return folder.files


def export_strips(
    mesh: CMesh,
    out_dir: str | os.PathLike[str],
    options: Options | None = None,
    *,
    sheet: tuple[float, float] = (600.0, 400.0),
    spacing: float = 5.0,
    per_strip: bool = False,
    split: bool = True,
    force: bool = False,
    tol: float = 1e-6,
    nest_engine: str = "auto",
    nest_time: float = EXPORT_TIME,
    seed: int = 0,
    colors: dict[str, tuple[int, int]] | None = None,
    previews: bool = True,
    source: str | os.PathLike[str] | None = None,
) -> ExportResult:
    """Write strip DXFs, previews, ``hinges.json``, ``assembly.json`` and ``assembly.md``.

    Raises
    ------
    FabricationError
        Not a C-mesh (without ``force``), impossible options, a strip that does
        not fit a sheet (with ``split=False``), or an output that would replace
        ``source``.
    """
    job = prepare(
        mesh,
        options,
        sheet=sheet,
        spacing=spacing,
        per_strip=per_strip,
        split=split,
        force=force,
        tol=tol,
        nest_engine=nest_engine,
        nest_time=nest_time,
        seed=seed,
    )
    files = write_strips(job, out_dir, colors=colors, previews=previews, source=source)
    a = job.assembly
    log.info(
        "%d strips, %d pieces on %d %s; %d hinges; cut length %.3f m -> %s",
        a["strips"],
        a["pieces"],
        a["sheet_count"],
        "files" if per_strip else "sheets",
        a["hinges"],
        a["total_cut_length"] / 1000,
        Path(out_dir),
    )
    return ExportResult(job.layout, job.nesting, files, a, job.hinge_table)
