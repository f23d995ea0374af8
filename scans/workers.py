"""Forked worker processes for per-node work that is bound by Python, not by numpy.

The local node fits (:mod:`scans.nodes`) spend their time in small numpy calls
per node and wall: the interpreter, not the arithmetic, sets the pace, and the
GIL keeps threads from helping (tried: two threads were no faster). Nodes are
independent within a pass, so :class:`ForkPool` splits them into contiguous
ranges and fits the ranges in forked processes. The processes inherit the large
read-only inputs (the scan points and their k-d tree) from the parent at the
fork, so only the small per-pass arguments (the guessed nodes) and the results
travel between processes. The results are put together in range order: they
are the same arrays for any number of processes.

Processes are used only where they pay and are allowed: at least
:data:`MIN_ITEMS` items, a platform with ``fork``, and a process that may have
children (a daemonic worker of a process pool or a Dask nanny may not; a batch
of analyses is parallel across analyses already). A pool whose worker dies
falls back to the parent process (logged), so a run never fails for it.

The same rule lends threads (:func:`spare_threads`, :func:`open3d_threads`) to the
per-point library calls whose result does not depend on the thread count (Open3D's
normals, FPFH features and closest points; scipy's k-d tree queries).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")

#: worker processes of :class:`ForkPool` (both cores of the reference machine)
PROCESSES = min(2, os.cpu_count() or 1)
#: fewer items than this are done in the parent (forking costs more than it saves)
MIN_ITEMS = 300
#: ranges per process (several, so that the progress bar moves and the load evens out)
RANGES_PER_PROCESS = 4

# The state the forked workers inherit: set by the parent before the pool forks,
# read by the workers, cleared when the pool closes.
_STATE: dict[str, Any] = {}


def _call(fn: Callable[..., T], lo: int, hi: int, args: tuple[Any, ...]) -> T:
    """Worker side: ``fn(state, lo, hi, *args)`` with the inherited state."""
    return fn(_STATE["state"], lo, hi, *args)


def fork_allowed() -> bool:
    """Whether this process may fork workers (a platform with fork, not a daemon)."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return False
    return not multiprocessing.current_process().daemon


def spare_threads() -> int:
    """Threads for per-point work whose result does not depend on the thread count
    (Open3D's normals, FPFH features and closest-point queries): :data:`PROCESSES`,
    one in a daemonic process (a batch is parallel across analyses already)."""
    return 1 if multiprocessing.current_process().daemon else PROCESSES


@contextmanager
def open3d_threads(n: int) -> Iterator[None]:
    """Open3D's thread count set to ``n`` within the block, restored after it.

    The analysis keeps Open3D on the caller's ``threads`` (one by default: RANSAC
    draws depend on the thread count); the deterministic per-point parts it calls
    (:func:`spare_threads`) run on ``n`` threads: the same arrays, bit for bit (tested).
    """
    import open3d

    o3d: Any = open3d  # the bundled stubs are incomplete
    before = int(o3d.utility.get_max_threads())
    o3d.utility.set_max_threads(int(n))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


class ForkPool:
    """Fit ranges of items in forked processes that inherit ``state``.

    Use as a context manager; :meth:`imap_ranges` calls
    ``fn(state, lo, hi, *args)`` on contiguous ranges covering ``range(n)`` and
    yields the results in range order. ``fn`` must be a module-level function
    (it is pickled by name). With one process, or when forking is not allowed,
    everything runs in the parent.

    Parameters
    ----------
    state : the large read-only inputs, inherited by the workers at the fork.
    n : the number of items (decides whether processes pay, :data:`MIN_ITEMS`).
    processes : worker processes (default :data:`PROCESSES`).
    """

    def __init__(self, state: Any, n: int, processes: int | None = None) -> None:
        self.state = state
        self.n = n
        want = PROCESSES if processes is None else processes
        self.processes = want if (want > 1 and n >= MIN_ITEMS and fork_allowed()) else 1
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> ForkPool:
        if self.processes > 1:
            if _STATE:
                raise RuntimeError("a ForkPool is already open in this process")
            _STATE["state"] = self.state
            ctx = multiprocessing.get_context("fork")
            self._pool = ProcessPoolExecutor(max_workers=self.processes, mp_context=ctx)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            _STATE.clear()

    def ranges(self) -> list[tuple[int, int]]:
        """The contiguous ranges the items are split into (in order)."""
        k = min(self.n, self.processes * RANGES_PER_PROCESS)
        bounds = [round(i * self.n / k) for i in range(k + 1)] if k else [0]
        return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=False) if b > a]

    def imap_ranges(self, fn: Callable[..., T], args: tuple[Any, ...]) -> Iterator[T]:
        """``fn(state, lo, hi, *args)`` for every range of :meth:`ranges`, yielded in order."""
        spans = self.ranges()
        if self._pool is None:
            for lo, hi in spans:
                yield fn(self.state, lo, hi, *args)
            return
        results: list[T] = []
        try:
            futures = [self._pool.submit(_call, fn, lo, hi, args) for lo, hi in spans]
            for f in futures:
                results.append(f.result())
                yield results[-1]
        except BrokenProcessPool:
            log.warning("a worker process died; fitting in this process instead")
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            _STATE.clear()
            for lo, hi in spans[len(results) :]:
                yield fn(self.state, lo, hi, *args)
