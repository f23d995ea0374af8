"""The scan stages of ``fabkit batch``: simulate and analyse scans in a campaign (§6.2).

``fabkit`` never imports ``scans``: pyproject.toml declares ``scan =
"scans.batch:stages"`` in the entry point group ``fabkit.batch_stages``, and the
batch engine calls :func:`stages` to learn the names. A stage is
``stage(ctx, **options) -> figures``; ``ctx`` is the engine's task context, used
here only through the attributes of :class:`BatchContext`.

``simulate``
    a scan of an as-built model of the task's design with known deviations
    (:func:`scans.simulate`), written to ``simulate/scan.ply`` and
    ``simulate/truth.json``; later stages analyse it.
``analyze``
    registers the task's scan (the campaign entry's ``scan``, or the simulated
    one) to its design and measures it (:func:`scans.analyze`); writes the
    report files into ``analyze/``. A scan that does not match (registration
    below ``min_fitness``) fails the task with the reason.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

from solver import CMesh

from .errors import ScanError


class BatchContext(Protocol):
    """The part of the batch engine's task context the scan stages use."""

    seed: int
    mesh: CMesh | None
    scan: Path | None
    inputs: tuple[Path, ...]
    data: dict[str, Any]
    stage: str

    def output(self, suffix: str = "") -> Path: ...

    def require_mesh(self) -> CMesh: ...


def _num(x: Any) -> float | None:
    return None if x is None else float(x)


def simulate_stage(
    ctx: BatchContext,
    *,
    seed: int | None = None,
    points: int = 200_000,
    noise: float = 0.0025,
    outliers: float = 0.01,
    holes: int = 3,
    units: str = "mm",
    surface: Literal["walls", "top"] = "walls",
    width: float | None = None,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
) -> dict[str, Any]:
    """Simulate a scan of the design (known edge and sphericity deviations, §6.2).

    The seed defaults to the task's seed. Figures: the truth the analysis
    should find (``edge_std_rel``, ``sphericity_std_rel``) and the points written
    (after holes, with outliers).
    """
    from .simulate import simulate, write_scan

    design = ctx.require_mesh()
    sim = simulate(
        design,
        seed=ctx.seed if seed is None else int(seed),
        points=int(points),
        noise=noise,
        outliers=outliers,
        holes=int(holes),
        units=units,
        surface=surface,
        width=width,
        edge_std=edge_std,
        sphericity_std=sphericity_std,
    )
    folder = ctx.output()
    folder.mkdir()
    scan, _ = write_scan(sim, folder / "scan.ply", folder / "truth.json")
    ctx.data["scan"] = scan
    t = sim.truth["metrics"]
    return {
        "points_written": int(len(sim.points)),
        "edge_std_rel": _num(t["edge_length"]["std_rel"]),
        "sphericity_std_rel": _num(t["sphericity"]["std_rel"]),
    }


def analyze_stage(
    ctx: BatchContext,
    *,
    units: str = "auto",
    surface: Literal["walls", "top"] = "walls",
    width: float | None = None,
    seed: int | None = None,
    min_fitness: float = 0.5,
    estimate_scale: bool = False,
    max_points: int = 2_000_000,
) -> dict[str, Any]:
    """Register the task's scan to its design and measure the as-built model (§6.2).

    The scan is the one a ``simulate`` stage wrote, else the campaign entry's.
    Figures: registration fitness and rmse, nodes found, edge-length and
    sphericity statistics relative to l, the status of the report.
    """
    from .analysis import analyze

    scan = ctx.data.get("scan") or ctx.scan
    if scan is None:
        raise ScanError("`analyze` needs a scan: give the campaign entry a `scan`, or simulate one")
    rep = analyze(
        scan,
        ctx.require_mesh(),
        units=units,
        surface=surface,
        width=width,
        seed=ctx.seed if seed is None else int(seed),
        min_fitness=min_fitness,
        estimate_scale=estimate_scale,
        max_points=int(max_points),
    )
    rep.write(ctx.output(), inputs=ctx.inputs)
    r = rep.to_dict()
    el, sp, reg = r["edge_length"], r["sphericity"], r["registration"]
    return {
        "status": r["status"],
        "fitness": _num(reg.get("fitness")),
        "rmse_mm": _num(reg.get("rmse")),
        "nodes_found": int(r["nodes"]["found"]),
        "nodes_total": int(r["nodes"]["total"]),
        "edge_std_rel": _num(el.get("std_rel")),
        "edge_max_dev_rel": _num(el.get("max_dev_rel")),
        "sphericity_std_rel": _num(sp.get("std_rel")),
        "warnings": len(r.get("warnings", [])),
    }


# what each stage imports when it runs; fabkit's batch engine imports these on every worker
# at start-up so that no task pays them (open3d alone takes about 1 s)
simulate_stage.batch_imports = ("scans.simulate",)  # type: ignore[attr-defined]
analyze_stage.batch_imports = ("scans.analysis", "open3d")  # type: ignore[attr-defined]


def stages() -> Mapping[str, Callable[..., Mapping[str, Any]]]:
    """The stages ``scans`` adds to ``fabkit batch`` (entry point ``fabkit.batch_stages``)."""
    return {"simulate": simulate_stage, "analyze": analyze_stage}
