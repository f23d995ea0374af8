"""Batch engine benchmark: a design sweep serially and on a Dask LocalCluster, in one run.

A sweep of ``--designs`` offset K-nets (Fig. 8: spherical step x offset distance),
each perturbed, solved back into a C-mesh (§2.1), checked and cut into strips
(§2.2): tasks of about a second. The same batch runs serially and on a
LocalCluster of ``--workers`` single-threaded processes; the benchmark reports

* the LocalCluster start-up time (the cluster is started by ``fabkit.batch.run``; it
  includes the workers' imports of the stages' modules, which the serial engine does in
  its own process before its clock starts: both engines are timed warm),
* the speed-up of the cluster run over the serial one (start-up excluded, and included),
* whether both give identical rows (every column but time, worker, attempts) and
  identical output bytes (every task file but ``task.json``, which records times),
* the engine overhead per task: the time a worker spends between two of its tasks
  while it has work (from the start times in ``task.json``), relative to the mean task
  time; the idle time per task (the cluster's wall time times its workers, less the
  tasks' own time: overhead plus the idle tail while the last tasks finish); and the
  round trip of an empty task through ``client.submit`` / ``as_completed``,
* what the machine could give at the time: the speed-up of pure-Python tasks on the same
  number of workers (on a shared machine the batch cannot beat it).

Run by hand (not by pytest)::

    .venv/bin/python benchmarks/bench_batch.py [--designs 40] [--workers 2] [--repeat 1]
                                               [--out DIR]

The figures depend on what else the machine runs: report the load with them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fabkit.batch import run

RUN_COLUMNS = ("time_s", "worker", "attempts")


def sweep(designs: int, rows: int, cols: int) -> dict[str, Any]:
    """The batch: ``designs`` = steps x 4 offset distances (a multiple of 4)."""
    n_steps = max(1, designs // 4)
    steps = [round(float(s), 4) for s in np.linspace(0.05, 0.13, n_steps)]
    return {
        "name": f"bench-{n_steps * 4}",
        "seed": 0,
        "mesh": {
            "generator": "knet",
            "rows": rows,
            "cols": cols,
            "length": 20.0,
            "angle": 80.0,
            "turning_u": 3.0,
            "turning_v": -3.0,
        },
        "vary": {"grid": {"mesh.step": steps, "offset.distance": [-40.0, -60.0, -80.0, -100.0]}},
        "stages": [
            {"offset": {"distance": -80.0}},
            {"perturb": {"sigma": 0.002}},
            {"solve": {"max_iter": 50}},
            "check",
            {"strips": {"width": 10.0}},
        ],
        "plot": {"x": "mesh.step", "y": "offset.distance", "color": "strips.sheet_usage_percent"},
    }


def task_bytes(out: Path) -> dict[str, bytes]:
    found = {}
    for p in sorted((out / "tasks").rglob("*")):
        if p.is_file() and p.name not in ("task.json", ".attempts"):
            found[p.relative_to(out).as_posix()] = p.read_bytes()
    return found


def design_rows(rows: tuple[dict[str, Any], ...]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in RUN_COLUMNS} for r in rows]


def dispatch_overhead(out: Path) -> tuple[float, float]:
    """From the tasks' ``task.json`` (start on the wall clock, ``time_s``, worker): the time
    per task a worker spent between its tasks while it had work (the engine's dispatch and
    result round trip, plus the task's own final renames), and the idle tail at the end
    (the last worker's finish minus the mean finish of all workers)."""
    spans: dict[str, list[tuple[float, float]]] = {}
    for f in sorted((out / "tasks").glob("*/task.json")):
        doc = json.loads(f.read_text())
        row = doc["row"]
        t0 = float(doc["started_at"])
        spans.setdefault(row["worker"], []).append((t0, t0 + float(row["time_s"])))
    gaps, ends, n = 0.0, [], 0
    for s in spans.values():
        s.sort()
        gaps += sum(b[0] - a[1] for a, b in zip(s, s[1:], strict=False))
        ends.append(s[-1][1])
        n += len(s)
    return gaps / max(1, n - len(spans)), max(ends) - float(np.mean(ends))


def _nothing(i: int) -> int:
    return i


def _burn(i: int) -> int:
    x = 0
    for k in range(3_000_000):
        x += k * k
    return x + i


@contextlib.contextmanager
def _client(workers: int) -> Iterator[Any]:
    """A Client of a fresh LocalCluster of ``workers`` single-threaded processes, with the
    settings of the clusters ``fabkit.batch`` starts (no profiler, a slow tick)."""
    import dask
    from distributed import Client, LocalCluster

    from fabkit.batch.engine import CLUSTER_CONFIG

    with (
        dask.config.set(CLUSTER_CONFIG),
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            dashboard_address=None,
            silence_logs=logging.WARNING,
        ) as c,
        Client(c, set_as_default=False) as client,
    ):
        yield client


def machine_speedup(workers: int, n: int = 16) -> float:
    """What the machine gives right now: pure-Python tasks, serial time / LocalCluster time
    (near ``workers`` on free cores, near 1 when other jobs hold them)."""
    t = time.perf_counter()
    for i in range(n):
        _burn(i)
    serial = time.perf_counter() - t
    with _client(workers) as client:
        client.submit(_burn, -1).result()
        t = time.perf_counter()
        client.gather(client.map(_burn, range(n)))
        return serial / (time.perf_counter() - t)


def empty_task_round_trip(workers: int, n: int = 400) -> float:
    """Seconds per empty task through submit + as_completed on a fresh LocalCluster."""
    from distributed import as_completed

    with _client(workers) as client:
        client.submit(_nothing, -1).result()
        t = time.perf_counter()
        futures = [client.submit(_nothing, i, pure=False) for i in range(n)]
        for f in as_completed(futures, loop=client.loop):
            f.result()
        return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", type=int, default=40, help="tasks (a multiple of 4), 40")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster workers, 2")
    ap.add_argument("--rows", type=int, default=34, help="K-net rows (task size), 34")
    ap.add_argument("--cols", type=int, default=20, help="K-net columns, 20")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each engine (best kept), 1")
    ap.add_argument("--out", help="keep the batch folders here (default: a temp folder)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    spec = sweep(args.designs, args.rows, args.cols)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-batch-"))
    base.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    print(f"{len(spec['vary']['grid']['mesh.step']) * 4} designs, K-net {args.rows} x "
          f"{args.cols}; load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"on {os.cpu_count()} cores")  # fmt: skip

    runs: list[tuple[Any, float, Any, float]] = []
    for k in range(args.repeat):  # alternate the engines; keep the best of each
        t = time.perf_counter()
        s_res = run(spec, base / f"serial-{k}", scheduler="serial")
        s_wall = time.perf_counter() - t
        t = time.perf_counter()
        l_res = run(spec, base / f"local-{k}", scheduler="local", workers=args.workers)
        runs.append((s_res, s_wall, l_res, time.perf_counter() - t))
        print(f"  run {k + 1}: serial {s_res.wall_s:.1f} s, LocalCluster {l_res.wall_s:.1f} s")
    serial, serial_wall = min(((r[0], r[1]) for r in runs), key=lambda x: x[0].wall_s)
    local, local_total = min(((r[2], r[3]) for r in runs), key=lambda x: x[0].wall_s)
    assert serial.ok and local.ok, (serial.failed, local.failed)

    n = len(serial.rows)
    task_s = np.array([r["time_s"] for r in serial.rows])
    local_task_s = float(sum(r["time_s"] for r in local.rows))
    same_rows = design_rows(serial.rows) == design_rows(local.rows)
    a, b = task_bytes(serial.out), task_bytes(local.out)
    same_bytes = a == b
    overhead = (local.wall_s * local.workers - local_task_s) / n
    dispatch, tail = dispatch_overhead(local.out)
    floor = empty_task_round_trip(args.workers)
    capacity = machine_speedup(args.workers)
    start = float(local.cluster_start_s or 0.0)
    report = {
        "designs": n,
        "repeat": args.repeat,
        "workers": local.workers,
        "task_s": {"mean": float(task_s.mean()), "min": float(task_s.min()),
                   "max": float(task_s.max())},
        "serial_s": serial.wall_s,
        "local_s": local.wall_s,
        "local_with_start_s": local_total,
        "cluster_start_s": start,
        "speedup": serial.wall_s / local.wall_s,
        "speedup_with_start": serial_wall / local_total,
        "identical_rows": same_rows,
        "identical_bytes": same_bytes,
        "files_compared": len(a),
        "overhead_per_task_s": overhead,
        "overhead_rel": overhead / float(task_s.mean()),
        "dispatch_per_task_s": dispatch,
        "dispatch_rel": dispatch / float(task_s.mean()),
        "tail_s": tail,
        "empty_task_round_trip_s": floor,
        "machine_speedup": capacity,
        "load_before": load,
        "load_after": os.getloadavg(),
    }  # fmt: skip
    print(f"tasks: mean {task_s.mean():.2f} s (min {task_s.min():.2f}, max {task_s.max():.2f})")
    print(f"serial: {serial.wall_s:.1f} s; LocalCluster ({local.workers} workers): "
          f"{local.wall_s:.1f} s, start-up {start:.2f} s")  # fmt: skip
    print(f"speed-up {report['speedup']:.2f}x ({report['speedup_with_start']:.2f}x with start-up)")
    print(f"identical rows: {same_rows}; identical output bytes: {same_bytes} ({len(a)} files)")
    print(f"idle per task (wall x workers - task time): {overhead * 1000:.0f} ms = "
          f"{report['overhead_rel']:.1%} of a task; idle tail {tail:.2f} s")  # fmt: skip
    print(f"engine overhead per task (a worker's gap between its tasks): {dispatch * 1000:.1f} "
          f"ms = {report['dispatch_rel']:.2%} of a task; empty task round trip "
          f"{floor * 1000:.1f} ms")  # fmt: skip
    print(f"what the machine gave meanwhile (pure-Python tasks): {capacity:.2f}x; load average "
          f"after: {report['load_after'][0]:.2f}")  # fmt: skip
    (base / "bench_batch.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {base / 'bench_batch.json'}")


if __name__ == "__main__":
    main()
