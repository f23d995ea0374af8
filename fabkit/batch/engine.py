"""Running a batch: the serial engine, a Dask ``LocalCluster``, or an existing scheduler.

One task per design or scan (:func:`fabkit.batch.task.run_task`), submitted with
``client.submit`` and collected with ``as_completed`` as they finish; each
result is a row, whatever happened. The scheduler re-runs a task whose worker
died once; the second death makes it a failed row (``distributed.scheduler.
allowed-failures`` is 1 on the clusters fabkit starts; an existing scheduler
keeps its own setting, which is logged). Tasks whose folders hold a complete
result of the same inputs are skipped, so a re-run of an interrupted batch does
only the rest. Progress (done, failed, running, ETA) goes to stderr.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from solver.io import refuse_inputs, write_json
from solver.progress import enabled as progress_enabled

from .errors import BatchError
from .registry import get_stage
from .spec import FORMAT, VERSION, Plan, TaskSpec, load
from .table import BATCH_JSON, RESULTS_CSV, RESULTS_PARQUET, SUMMARY_PNG, write_results
from .task import completed_row, failed_row, run_task

log = logging.getLogger(__name__)

#: settings of the clusters fabkit starts: a task may lose one worker and is re-run once;
#: each worker holds one task at a time (no queue to lose with it); worker processes start
#: with one math-library thread, and without Dask's MALLOC_TRIM_THRESHOLD_, whose constant
#: threshold slows the many small allocations of a strip export (glibc's is adaptive)
#: and without the background work that serves only a dashboard (none is started): the
#: statistical profiler sampling the task's stack every 10 ms, the event-loop tick every
#: 20 ms, the system monitor every 0.5 s. Idle, these took 8-10 % of one core on 2 workers
#: (scheduler and nannies 3.9 %, each worker 3.0-3.3 %); with the settings below 1.6 %
#: (0.8 %, 0.4 % each), which a task gets back.
CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.scheduler.allowed-failures": 1,
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "500ms",
    "distributed.nanny.pre-spawn-environ": {
        "OMP_NUM_THREADS": 1,
        "MKL_NUM_THREADS": 1,
        "OPENBLAS_NUM_THREADS": 1,
    },
}

Row = dict[str, Any]


@dataclass(frozen=True)
class BatchResult:
    """What :func:`run` did: the rows (task order) and the run's totals.

    Attributes
    ----------
    out : the output folder.
    rows : one dict per task, the columns of ``results.parquet``.
    engine : "serial", "local" or "client" (a scheduler address or a given client).
    workers : worker threads the run had (1 for serial).
    wall_s : the run's wall time, s; ``cluster_start_s`` the LocalCluster start-up (or None).
    skipped : tasks complete from an earlier run, not run again.
    """

    out: Path
    rows: tuple[Row, ...]
    engine: str
    workers: int
    wall_s: float
    skipped: int
    cluster_start_s: float | None = None
    scheduler: str | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def n_ok(self) -> int:
        return sum(r["status"] == "ok" for r in self.rows)

    @property
    def failed(self) -> list[Row]:
        """The rows of the tasks that failed."""
        return [r for r in self.rows if r["status"] != "ok"]

    @property
    def ok(self) -> bool:
        """True when every task succeeded."""
        return not self.failed

    def table(self) -> Any:
        """The results as a :class:`pyarrow.Table` (``.to_pandas()`` where pandas is installed)."""
        import pyarrow.parquet as pq

        return pq.read_table(self.files["parquet"])

    def __repr__(self) -> str:
        return (
            f"BatchResult({len(self.rows)} tasks: {self.n_ok} ok, {len(self.failed)} failed, "
            f"{self.skipped} skipped; {self.engine}, {self.workers} workers, {self.wall_s:.1f} s; "
            f"out={str(self.out)!r})"
        )


# ------------------------------------------------------------------ engines
def _check_scheduler(scheduler: str) -> None:
    if scheduler in ("local", "serial"):
        return
    if "://" not in scheduler and ":" not in scheduler:
        raise BatchError(
            f"--scheduler must be local, serial or a scheduler address such as "
            f"tcp://host:8786, got {scheduler!r}"
        )


@contextlib.contextmanager
def _local_client(
    workers: int | None, modules: tuple[str, ...] = ()
) -> Iterator[tuple[Any, float]]:
    """A LocalCluster of single-threaded worker processes and its client; yields (client, s).

    Every worker imports ``modules`` (:func:`warm`) before the clock of the batch starts.
    """
    import dask
    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    t = time.perf_counter()
    with dask.config.set(CLUSTER_CONFIG):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )
    try:
        client = Client(cluster, set_as_default=False)
        try:
            # the workers import the stages' modules now, so start-up is not billed to a task
            client.run(warm, modules)
            yield client, time.perf_counter() - t
        finally:
            client.close()
    finally:
        cluster.close()


def warm(modules: tuple[str, ...] = ()) -> float:
    """Import the task module and ``modules`` in this process; the seconds it took.

    Run on every worker of a LocalCluster as part of its start-up, and in this
    process before a serial batch, so that neither engine bills the imports of
    its first task (about 1 s for a strip export: matplotlib, ezdxf, shapely) to
    the batch's wall time. A module that fails to import is left to the task,
    which reports the error in its row.
    """
    t = time.perf_counter()
    import fabkit.batch.task  # noqa: F401

    if any(m == "matplotlib" or m.startswith("matplotlib.") for m in modules):
        import matplotlib

        matplotlib.use("Agg")  # every picture of fabkit is rendered off-screen
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception as exc:  # the task that needs it says why, in its row
            log.debug("warm-up: %s did not import (%s)", name, exc)
    return time.perf_counter() - t


def stage_modules(plan: Plan) -> tuple[str, ...]:
    """The modules the plan's stages use: each stage function's module and its
    ``batch_imports`` (the heavy libraries it imports when it runs), in order."""
    found: dict[str, None] = {}
    for call in plan.stages:
        info = get_stage(call.name)
        found.setdefault(info.func.__module__, None)
        for name in getattr(info.func, "batch_imports", ()):
            found.setdefault(str(name), None)
    return tuple(found)


def _connect(address: str, timeout: float) -> Any:
    """A client of the scheduler at ``address``; :class:`BatchError` when it cannot be reached."""
    from distributed import Client

    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise BatchError(
            f"cannot reach the Dask scheduler at {address} within {timeout:g} s: "
            f"{type(exc).__name__}: {exc}"
        ) from None


def _threads(client: Any) -> int:
    return int(sum(client.nthreads().values())) or 1


def _allowed_failures(client: Any) -> int | None:
    try:
        return int(client.run_on_scheduler(_scheduler_allowed_failures))
    except Exception as exc:  # a scheduler that refuses run_on_scheduler still runs tasks
        log.debug("could not read the scheduler's allowed-failures: %s", exc)
        return None


def _scheduler_allowed_failures(dask_scheduler: Any = None) -> int:
    return int(dask_scheduler.allowed_failures)


# ------------------------------------------------------------------ progress
class _Progress:
    """Done / failed / running and an ETA: a tqdm bar on a terminal, log lines otherwise."""

    def __init__(self, total: int, workers: int, name: str) -> None:
        self.total, self.workers = total, workers
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self.bar: Any = None
        if progress_enabled() and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=name, unit="task", leave=False)

    def eta(self) -> str:
        if not self.done:
            return "?"
        left = (time.perf_counter() - self.t0) / self.done * (self.total - self.done)
        return f"{left:.0f} s"

    def update(self, row: Row) -> None:
        self.done += 1
        self.failed += row["status"] != "ok"
        running = min(self.workers, self.total - self.done)
        if self.bar is not None:
            self.bar.set_postfix(failed=self.failed, running=running, refresh=False)
            self.bar.update(1)
            return
        how = row["status"] if row["status"] == "ok" else f"FAILED ({row.get('error')})"
        t = row.get("time_s")
        log.info(
            "[%d/%d] task %s %s%s; %d failed, %d running, ETA %s",
            self.done, self.total, row["task"], how,
            f" in {t:.1f} s" if isinstance(t, float) else "", self.failed, running, self.eta(),
        )  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _serial(todo: list[TaskSpec], out: str, run_id: str, done: Callable[[Row], None]) -> None:
    for spec in todo:
        done(run_task(spec, out, run_id))


def _distributed(
    client: Any, todo: list[TaskSpec], out: str, run_id: str, done: Callable[[Row], None]
) -> None:
    from distributed import as_completed

    futures = {
        client.submit(run_task, spec, out, run_id, key=f"fabkit-task-{spec.id}-{run_id}"): spec
        for spec in todo
    }
    for fut in as_completed(list(futures), loop=client.loop):
        spec = futures.pop(fut)
        result: Row | None = None
        if fut.status == "finished":
            with contextlib.suppress(Exception):  # lost between the status and the fetch
                result = fut.result()
        if result is not None:
            done(result)
            continue
        # a task writes its task.json before it returns: a result lost with its worker
        # after the task had finished (Dask would compute it again) is read back from disk
        row = completed_row(spec, out)
        if row is not None:
            log.info("task %s: result lost with its worker; read back from task.json", spec.id)
            done(row)
            fut.release()
            continue
        exc = fut.exception() if fut.status == "error" else None
        why = type(exc).__name__ if exc is not None else fut.status
        log.warning("task %s: its worker died (%s)", spec.id, why)
        done(failed_row(spec, out, f"the worker died running this task ({why}: {exc})"))
        fut.release()


# ------------------------------------------------------------------ run
def run(
    spec: str | os.PathLike[str] | Mapping[str, Any] | Plan,
    out: str | os.PathLike[str],
    client: Any = None,
    *,
    scheduler: str = "local",
    workers: int | None = None,
    connect_timeout: float = 10.0,
) -> BatchResult:
    """Run a batch into ``out``; return the rows (also in ``results.parquet`` and ``.csv``).

    Parameters
    ----------
    spec : a batch file (YAML or JSON), its parsed mapping, or a :class:`Plan`.
    out : the output folder: ``tasks/ID/`` per task, ``results.parquet``,
        ``results.csv``, ``summary.png`` and ``batch.json``.
    client : an existing :class:`distributed.Client` (a notebook's); ``scheduler``
        is then ignored and the client is left open.
    scheduler : "local" (a LocalCluster of ``workers`` single-threaded processes,
        default one per core), "serial" (no Dask, in this process) or the address
        of a running scheduler (``tcp://host:8786``; workers must see ``out``).
    workers : the LocalCluster's worker count.
    connect_timeout : seconds to wait for a scheduler address.

    Raises
    ------
    BatchFileError : the batch file is malformed (nothing is written).
    BatchError : ``out`` is a file, or the scheduler cannot be reached (nothing started).
    """
    plan = spec if isinstance(spec, Plan) else load(spec)
    out_dir = Path(out).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise BatchError(f"{out_dir}: --out exists and is not a directory")
    if workers is not None and workers < 1:
        raise BatchError(f"--workers must be at least 1, got {workers}")
    refuse_inputs(
        [out_dir / n for n in (BATCH_JSON, RESULTS_PARQUET, RESULTS_CSV, SUMMARY_PNG)],
        [*plan.inputs, *([plan.source] if plan.source else [])],
        BatchError,
    )
    if client is not None:
        return _execute(plan, out_dir, client, "client", str(client.scheduler.address), None)
    _check_scheduler(scheduler)
    modules = stage_modules(plan)
    if scheduler == "serial":
        log.info("imports of the stages: %.2f s", warm(modules))
        return _execute(plan, out_dir, None, "serial", None, None)
    if scheduler == "local":
        with _local_client(workers, modules) as (local, start):
            log.info("LocalCluster: %d workers up in %.2f s", _threads(local), start)
            return _execute(plan, out_dir, local, "local", None, start)
    remote = _connect(scheduler, connect_timeout)
    try:
        return _execute(plan, out_dir, remote, "client", scheduler, None)
    finally:
        remote.close()


def _execute(
    plan: Plan,
    out: Path,
    client: Any,
    engine: str,
    address: str | None,
    start_s: float | None,
) -> BatchResult:
    t0 = time.perf_counter()
    threads = 1 if client is None else _threads(client)
    allowed = None if client is None else _allowed_failures(client)
    if engine == "client" and allowed is not None and allowed != 1:
        log.info("the scheduler re-runs a task up to %d times when its worker dies", allowed)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, Row] = {}
    todo: list[TaskSpec] = []
    for spec in plan.tasks:
        earlier = completed_row(spec, out)
        if earlier is not None:
            rows[spec.id] = earlier
        else:
            todo.append(spec)
    skipped = len(rows)
    if skipped:
        log.info(
            "%d of %d tasks are complete from an earlier run: skipped", skipped, len(plan.tasks)
        )
    run_id = uuid.uuid4().hex[:12]
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "status": "running",
        "run": run_id,
        "engine": engine,
        "scheduler": address,
        "workers": threads,
        "threads_per_worker": 1,
        "allowed_failures": allowed,
        "cluster_start_s": None if start_s is None else round(start_s, 3),
        "tasks": len(plan.tasks),
        "skipped": skipped,
        "plan": plan.to_dict(),
        "task_ids": [t.id for t in plan.tasks],
    }
    write_json(out / BATCH_JSON, meta)
    log.info(
        "batch %s: %d tasks (%d to run) on %s with %d worker(s) -> %s",
        plan.name, len(plan.tasks), len(todo), engine, threads, out,
    )  # fmt: skip
    progress = _Progress(len(todo), threads, plan.name)

    def done(row: Row) -> None:
        rows[row["task"]] = row
        progress.update(row)

    try:
        if client is None:
            _serial(todo, str(out), run_id, done)
        else:
            _distributed(client, todo, str(out), run_id, done)
    finally:
        progress.close()
    ordered = tuple(rows[t.id] for t in plan.tasks)
    wall = time.perf_counter() - t0
    meta.update(status="finished", wall_s=round(wall, 3))
    files = write_results(plan, ordered, out, meta)
    result = BatchResult(out, ordered, engine, threads, wall, skipped, start_s, address, files)
    log.debug("%r", result)
    return result
