"""One task on a worker: make or read the design, run the stages, write the task folder.

:func:`run_task` is what the engine sends to a Dask worker (or calls itself in
the serial engine). It takes the task as plain data and the output folder as a
path, never arrays. Everything the stages write is staged in a hidden folder
inside ``OUT/tasks/ID`` (:class:`solver.io.OutputFolder`) and renamed into
place when the last stage has finished, ``task.json`` last: a task folder with
a ``task.json`` of status ``ok`` whose files are all there is complete: a
re-run of the batch skips it (:func:`completed_row`), and when Dask computes a
finished task again because its result died with a worker, the task reads its
row back instead of running twice. A task that fails leaves only its
``task.json`` (status ``failed``, the error), and its row says why.
Math libraries run single-threaded inside each stage (threadpoolctl): one
worker process per core, one thread each. Files are not flushed to disk one by
one inside a task (:func:`solver.io.durable`): the writes and renames stay
atomic, and after a power loss a file the disk did not get is shorter than
``task.json`` says, so the re-run redoes that task.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import socket
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import solver
from solver import FabkitError
from solver.io import OutputFolder, durable, write_json

from .context import Figure, TaskContext
from .errors import BatchError
from .registry import build_design, get_stage
from .spec import TaskSpec

log = logging.getLogger(__name__)

TASKS = "tasks"
TASK_FILE = "task.json"
TASK_FORMAT = "fabkit-batch-task"
ATTEMPTS = ".attempts"


def task_folder(out: str | os.PathLike[str], spec: TaskSpec) -> Path:
    """``OUT/tasks/ID``."""
    return Path(out) / TASKS / spec.id


def worker_name() -> str:
    """``host:pid`` of the process running a task."""
    return f"{socket.gethostname()}:{os.getpid()}"


def base_row(spec: TaskSpec) -> dict[str, Any]:
    """The columns every row has before its figures: name, inputs and parameters."""
    row: dict[str, Any] = {"task": spec.id, "label": spec.label}
    if spec.design is not None:
        row["design"] = spec.design
    if spec.scan is not None or spec.design is not None:
        row["scan"] = spec.scan
    row.update(spec.params)
    return row


def _figure(value: Any) -> Figure:
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    raise TypeError(f"a figure is a number, a string, true/false or null, got {value!r}")


def _figures(
    label: str, got: Mapping[str, Any] | None, params: Mapping[str, Any]
) -> dict[str, Figure]:
    """The stage's figures as columns ``label.name``; a name that is also a varied parameter's
    column (an option and a figure of one name) becomes ``label.name_result``."""
    if got is None:
        return {}
    if not isinstance(got, Mapping):
        raise TypeError(f"stage {label!r} returned {type(got).__name__}, not a mapping of figures")
    out: dict[str, Figure] = {}
    for k, v in got.items():
        col = f"{label}.{k}"
        if col in params:
            log.warning(
                "stage %s: the figure %r is also an option; column %s_result", label, k, col
            )
            col += "_result"
        out[col] = _figure(v)
    return out


def _prepare(folder: Path, run_id: str) -> int:
    """Empty the task folder of an earlier attempt; return this attempt's number in the run."""
    folder.mkdir(parents=True, exist_ok=True)
    counter = folder / ATTEMPTS
    doc = _counter(folder)
    attempts = _count(doc) + 1 if doc and doc.get("run") == run_id else 1
    for p in folder.iterdir():
        if p.name == ATTEMPTS:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    write_json(counter, {"run": run_id, "attempts": attempts})
    return attempts


def _counter(folder: Path) -> dict[str, Any] | None:
    """The task folder's attempt counter ``{"run": ..., "attempts": ...}``, or None."""
    try:
        doc = json.loads((folder / ATTEMPTS).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _done_in_this_run(
    spec: TaskSpec, out: str | os.PathLike[str], run_id: str
) -> dict[str, Any] | None:
    """The row of this task when an attempt of this very run has already completed it."""
    doc = _counter(task_folder(out, spec))
    if doc is None or doc.get("run") != run_id:
        return None
    return completed_row(spec, out)


def _count(doc: dict[str, Any] | None) -> int:
    """The attempts a counter holds (0 when none or unreadable)."""
    try:
        return int((doc or {})["attempts"])
    except (KeyError, TypeError, ValueError):
        return 0


def attempts_of(folder: Path) -> int:
    """How many attempts the task folder has seen in its last run (0 when none)."""
    return _count(_counter(folder))


def _design(spec: TaskSpec) -> tuple[solver.CMesh | None, Path | None]:
    if spec.mesh is None:
        return None, None
    if "file" in spec.mesh:
        path = Path(spec.mesh["file"])
        return solver.read(path), path
    return build_design(spec.mesh["generator"], spec.mesh["options"]), None


def _inventory(root: Path, names: list[str]) -> dict[str, int]:
    """Every staged file (``name`` or ``name/sub/file``) with its size in bytes."""
    files: dict[str, int] = {}
    for name in names:
        p = root / name
        if p.is_dir():
            for sub in sorted(q for q in p.rglob("*") if q.is_file()):
                files[sub.relative_to(root).as_posix()] = sub.stat().st_size
        elif p.is_file():
            files[name] = p.stat().st_size
    return files


def _drop_unkept(stage: OutputFolder, keep: tuple[str, ...] | None) -> list[str]:
    """Remove staged outputs whose stage is not in ``keep``; return the names kept."""
    kept = []
    for name in list(stage.names):
        p = stage.path(name)
        if keep is None or name.partition(".")[0] in keep:
            if p.exists():
                kept.append(name)
            continue
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    return kept


def _task_doc(spec: TaskSpec, row: dict[str, Any], **more: Any) -> dict[str, Any]:
    return {
        "format": TASK_FORMAT,
        "version": 1,
        "id": spec.id,
        "hash": spec.hash,
        "row": row,
        **more,
    }


def _run_stages(spec: TaskSpec, ctx: TaskContext, times: dict[str, float]) -> dict[str, Figure]:
    from threadpoolctl import threadpool_limits

    figures: dict[str, Figure] = {}
    ctx.stage = "mesh"
    with threadpool_limits(limits=1):
        ctx.mesh, ctx.design_file = _design(spec)
    if ctx.design_file is not None:
        ctx.inputs = (*ctx.inputs, ctx.design_file)
    for call in spec.stages:
        ctx.stage = call.label
        func = get_stage(call.name).func
        t = time.perf_counter()
        # pinned per stage: a library a stage loads (MKL) is pinned from the next one on
        with threadpool_limits(limits=1):
            got = func(ctx, **dict(call.options))
            figures.update(_figures(call.label, got, spec.params))
        times[call.label] = round(time.perf_counter() - t, 6)
    ctx.stage = "mesh"
    return figures


def run_task(spec: TaskSpec, out: str, run_id: str) -> dict[str, Any]:
    """Run one task into ``out/tasks/ID``; return its row (a failure is a row too).

    Parameters
    ----------
    spec : the task (plain data, see :class:`fabkit.batch.spec.TaskSpec`).
    out : the batch's output folder (a path every worker can reach).
    run_id : names this run of the batch (attempts are counted per run).
    """
    t0 = time.perf_counter()
    started_at = time.time()  # wall clock, comparable between the processes of one machine
    folder = task_folder(out, spec)
    done = _done_in_this_run(spec, out, run_id)
    if done is not None:  # Dask recomputes a result lost with its worker: read it back
        log.info("task %s: already complete in this run; its task.json is the result", spec.id)
        return done
    attempts = _prepare(folder, run_id)
    row = base_row(spec)
    times: dict[str, float] = {}
    inputs = tuple(Path(p) for p in (spec.scan,) if p)
    ctx_stage = ["mesh"]
    try:
        # no fsync per file inside a task (solver.io.output.durable): a re-run checks the
        # task's files against task.json, so a power loss costs the task, not the batch
        with durable(False), OutputFolder(folder, inputs=inputs, error=BatchError) as stage:
            scan = Path(spec.scan) if spec.scan else None
            ctx = TaskContext(
                spec.id, spec.index, spec.seed, dict(spec.params), stage, scan=scan, inputs=inputs
            )
            try:
                figures = _run_stages(spec, ctx, times)
            finally:
                ctx_stage[0] = ctx.stage
            if ctx.mesh is not None and (spec.keep is None or "mesh" in spec.keep):
                solver.write(ctx.mesh, ctx.output(".cmesh.json"), inputs=ctx.inputs)
            kept = _drop_unkept(stage, spec.keep)
            files = _inventory(stage.path(TASK_FILE).parent, kept)
            row.update(status="ok", error=None, failed_stage=None, attempts=attempts)
            row.update(time_s=round(time.perf_counter() - t0, 6), worker=worker_name())
            row.update(figures)
            doc = _task_doc(spec, row, files=files, stage_s=times, started_at=started_at)
            stage.write_json(TASK_FILE, doc)
    except Exception as exc:
        expected = isinstance(exc, (FabkitError, OSError))
        message = str(exc) if expected else f"{type(exc).__name__}: {exc}"
        if not expected:
            log.warning("task %s, stage %s: %s", spec.id, ctx_stage[0], message, exc_info=True)
        row = base_row(spec)
        row.update(status="failed", error=message or type(exc).__name__, failed_stage=ctx_stage[0])
        row.update(attempts=attempts, time_s=round(time.perf_counter() - t0, 6))
        row.update(worker=worker_name())
        folder.mkdir(parents=True, exist_ok=True)
        tb = None if expected else traceback.format_exc()
        write_json(folder / TASK_FILE, _task_doc(spec, row, traceback=tb, stage_s=times))
    return row


def failed_row(spec: TaskSpec, out: str | os.PathLike[str], message: str) -> dict[str, Any]:
    """Record a task that never returned (its worker died): ``task.json`` and the row."""
    folder = task_folder(out, spec)
    folder.mkdir(parents=True, exist_ok=True)
    for p in folder.iterdir():  # what a dead worker left in staging
        if p.name.startswith(".fabkit-out-") and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
    row = base_row(spec)
    row.update(status="failed", error=message, failed_stage=None)
    row.update(attempts=attempts_of(folder), time_s=None, worker=None)
    write_json(folder / TASK_FILE, _task_doc(spec, row))
    return row


def read_task(folder: Path) -> dict[str, Any] | None:
    """The ``task.json`` of a task folder, or None when there is none (or it is unreadable)."""
    try:
        doc = json.loads((folder / TASK_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == TASK_FORMAT else None


def completed_row(spec: TaskSpec, out: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The row of a complete earlier run of this very task (same hash, every file there)."""
    folder = task_folder(out, spec)
    doc = read_task(folder)
    if doc is None or doc.get("hash") != spec.hash or doc.get("row", {}).get("status") != "ok":
        return None
    for name, size in dict(doc.get("files", {})).items():
        p = folder / name
        if not p.is_file() or p.stat().st_size != size:
            return None
    row: dict[str, Any] = doc["row"]
    return row
