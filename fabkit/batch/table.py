"""The results of a batch: one table (Parquet and CSV), a summary picture and ``batch.json``.

Columns, in order: ``task`` and ``label``; ``design`` and ``scan`` (campaigns);
the varied parameters (``mesh.step``, ``offset.distance`` ...); ``status``
("ok" or "failed"), ``error``, ``failed_stage``, ``attempts``, ``time_s`` and
``worker``; then the figures of the stages, ``<stage>.<figure>``, in pipeline
order (``check.is_cmesh``, ``solve.iterations``, ``strips.sheet_count`` ...).
A figure a task did not reach is empty (null). The four files are written
together through :class:`solver.io.OutputFolder`.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from solver.io import OutputFolder

from .errors import BatchError
from .registry import generator_unit, stage_unit
from .spec import Plan

log = logging.getLogger(__name__)

RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"
SUMMARY_PNG = "summary.png"
BATCH_JSON = "batch.json"

#: the columns that describe the run of a task rather than its design
RUN_COLUMNS = ("status", "error", "failed_stage", "attempts", "time_s", "worker")


def columns(plan: Plan, rows: Sequence[dict[str, Any]]) -> list[str]:
    """The table's column order (see the module docstring)."""
    head = ["task", "label"]
    if plan.kind == "campaign":
        head += ["design", "scan"]
    head += [*plan.params, *RUN_COLUMNS]
    rest: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k not in head:
                rest.setdefault(k, None)
    labels = [s.label for s in plan.stages]
    order = {label: i for i, label in enumerate(labels)}
    figures = sorted(rest, key=lambda k: order.get(k.partition(".")[0], len(labels)))
    return head + figures


def _arrow_column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if not present:
        return pa.array(values, type=pa.string())
    if all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def to_table(plan: Plan, rows: Sequence[dict[str, Any]]) -> Any:
    """The rows as a :class:`pyarrow.Table` with typed columns."""
    import pyarrow as pa

    names = columns(plan, rows)
    return pa.table({n: _arrow_column([r.get(n) for r in rows]) for n in names})


def _parquet_bytes(table: Any) -> bytes:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def _csv_bytes(table: Any) -> bytes:
    import pyarrow.csv as pcsv

    buf = io.BytesIO()
    pcsv.write_csv(table, buf)
    return buf.getvalue()


def _numeric(rows: Sequence[dict[str, Any]], col: str) -> bool:
    vals = [r.get(col) for r in rows if r.get(col) is not None]
    return bool(vals) and all(isinstance(v, (int, float)) for v in vals)


def _color_column(plan: Plan, rows: Sequence[dict[str, Any]], names: list[str]) -> str | None:
    want = plan.plot.get("color")
    if want is not None:
        if want in names and _numeric(rows, want):
            return want
        log.warning("plot: no numeric column %r; the picture shows another figure", want)
    fixed = {"task", "label", "design", "scan", *plan.params, *RUN_COLUMNS}
    for n in names:
        if n not in fixed and _numeric(rows, n) and not isinstance(rows[0].get(n), bool):
            return n
    return "time_s" if _numeric(rows, "time_s") else None


#: the units of figure columns, by the end of their name (``radius_mm``, ``time_s`` ...)
SUFFIX_UNITS = (
    ("_mm", "mm"),
    ("_percent", "%"),
    ("_deg", "deg"),
    ("_mpa", "MPa"),
    ("_rel", "relative to l"),
    ("_s", "s"),
)


def column_unit(plan: Plan, col: str) -> str | None:
    """The unit of column ``col``: a figure's from its name, a varied parameter's from the
    generator's or the stage's options (``mesh.length`` mm, ``offset.distance`` mm)."""
    for suffix, unit in SUFFIX_UNITS:
        if col.endswith(suffix):
            return unit
    if col not in plan.params:
        return None
    head, _, option = col.partition(".")
    if head == "mesh":
        gens = {t.mesh.get("generator") for t in plan.tasks if t.mesh}
        gen = next(iter(gens)) if len(gens) == 1 else None
        return None if not isinstance(gen, str) else generator_unit(gen, option)
    stage = {c.label: c.name for c in plan.stages}.get(head)
    return None if stage is None else stage_unit(stage, option)


def axis_label(plan: Plan, col: str) -> str:
    """``col`` with its unit, for the picture's axes (``offset.distance (mm)``,
    ``check.radius (mm)`` for ``check.radius_mm``)."""
    for suffix, unit in SUFFIX_UNITS:
        if col.endswith(suffix) and len(col) > len(suffix):
            return f"{col[: -len(suffix)]} ({unit})"
    found = column_unit(plan, col)
    return f"{col} ({found})" if found else col


def summary_png(plan: Plan, rows: Sequence[dict[str, Any]], names: list[str]) -> bytes:
    """The summary picture: a figure over two parameters (a scatter coloured by it), over
    one (a line), or per task (bars); failed tasks are red crosses."""
    from matplotlib.figure import Figure

    x = plan.plot.get("x") or (plan.params[0] if plan.params else None)
    y = plan.plot.get("y") or (plan.params[1] if len(plan.params) > 1 and x != plan.params[1]
                               else None)  # fmt: skip
    color = _color_column(plan, rows, names)
    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    ax = fig.add_subplot()
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] != "ok"]
    n_ok = len(ok)
    title = f"{plan.name}: {n_ok} ok, {len(bad)} failed of {len(rows)}"
    if x is not None and y is not None and _numeric(rows, x) and _numeric(rows, y):
        vals = [r.get(color) for r in ok] if color else []
        good = [r for r, v in zip(ok, vals, strict=True) if v is not None] if color else ok
        sc = ax.scatter(
            [r[x] for r in good],
            [r[y] for r in good],
            c=[r[color] for r in good] if color else None,
            s=120,
            cmap="viridis",
            edgecolors="k",
        )
        if color and good:
            fig.colorbar(sc, ax=ax, label=axis_label(plan, color))
        if bad:
            ax.scatter([r[x] for r in bad], [r[y] for r in bad], marker="x", c="red", s=90,
                       label="failed")  # fmt: skip
            ax.legend(loc="best")
        ax.set_xlabel(axis_label(plan, x))
        ax.set_ylabel(axis_label(plan, y))
    elif color is not None:
        labels = [str(r["task"]) for r in rows]
        heights = [float(r.get(color) or 0.0) if r["status"] == "ok" else 0.0 for r in rows]
        colours = ["tab:blue" if r["status"] == "ok" else "tab:red" for r in rows]
        ax.bar(labels, heights, color=colours)
        ax.set_xlabel("task" + (" (red: failed)" if bad else ""))
        ax.set_ylabel(axis_label(plan, color))
        if len(labels) > 12:
            ax.tick_params(axis="x", labelrotation=90)
    else:
        ax.text(0.5, 0.5, "no numeric figure to show", ha="center", va="center")
    ax.set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def write_results(
    plan: Plan, rows: Sequence[dict[str, Any]], out: Path, meta: dict[str, Any]
) -> dict[str, Path]:
    """Write results.parquet, results.csv, summary.png and batch.json into ``out`` together."""
    table = to_table(plan, rows)
    names = list(table.column_names)
    n_failed = sum(r["status"] != "ok" for r in rows)
    times = [r["time_s"] for r in rows if isinstance(r.get("time_s"), (int, float))]
    doc = dict(meta)
    doc.update(
        ok=len(rows) - n_failed,
        failed=n_failed,
        task_time_s=round(sum(times), 3),
        columns=names,
        failures=[
            {"task": r["task"], "stage": r.get("failed_stage"), "error": r.get("error")}
            for r in rows
            if r["status"] != "ok"
        ],
    )
    inputs = [*plan.inputs, *([plan.source] if plan.source else [])]
    with OutputFolder(out, inputs=inputs, error=BatchError, prefix=".fabkit-batch-") as stage:
        stage.write_bytes(RESULTS_PARQUET, _parquet_bytes(table))
        stage.write_bytes(RESULTS_CSV, _csv_bytes(table))
        stage.write_bytes(SUMMARY_PNG, summary_png(plan, rows, names))
        stage.write_json(BATCH_JSON, doc)
    return {
        "parquet": out / RESULTS_PARQUET,
        "csv": out / RESULTS_CSV,
        "png": out / SUMMARY_PNG,
        "json": out / BATCH_JSON,
    }
