"""Writing outputs: one file atomically (:func:`atomic_write`), or a folder of outputs at
once (:class:`OutputFolder`), never over an input.

Every command renders first and writes last. What holds, and how:

* **One file** (:func:`atomic_write`) is written to a temporary file
  ``.NAME.<random>.tmp`` beside it, flushed to disk, and renamed onto ``NAME``
  (a rename within one file system is atomic). Any exception (a full disk,
  Ctrl-C, SIGTERM once the command line turns it into an exception) removes
  the temporary file; ``NAME`` is either the old file or the new one, never a
  part of it.
* **A folder of outputs** (:class:`OutputFolder`) is written into a staging folder
  ``.fabkit-<what>-<random>/`` inside the output directory; only when every file
  is complete and flushed to disk (so a full disk shows before any rename) are
  they renamed into place, one rename per file, and then the
  files of an earlier run that this run did not write again are removed. A
  failure before that point (disk full, an exporter's error, Ctrl-C, SIGTERM)
  removes the staging folder: the directory is as it was. SIGINT and SIGTERM
  that arrive during the renames are held back until the last rename is done
  (from the main thread; they are then delivered), so an interrupted second
  run leaves the first run's files or the second run's, never a mix. (Two runs
  *at the same time* into one folder are not serialised.)
* What a **kill -9 or a power loss** can leave: a staging folder or a
  temporary file (removed by the next run into the same folder, or the next
  write of the same file; a live run's are recognised by a lock and kept), and,
  only if it strikes during the final renames (microseconds per file), a folder
  in which some files are already new.
* Flushing to disk (``fsync`` of every file and of the folder) can be turned
  off for a block of code with :func:`durable` (``with durable(False): ...``):
  the batch engine does so inside a task, whose folder a re-run checks file by
  file (a power loss then costs the task, not the batch), because one fsync per
  file is a tenth of a small task's time and serialises parallel workers on the
  disk. Atomicity (temporary file, staging folder, renames) is kept.
* An output whose path is one of the command's inputs is refused before
  anything is written. Errors name the output the user asked for, never a
  staging or temporary path.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import math
import os
import re
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any

from ..errors import FabkitError, FormatError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux/macOS: no liveness locks
    fcntl = None  # type: ignore[assignment]

PathLike = str | os.PathLike[str]

#: whether writes are flushed to disk before their rename (see :func:`durable`)
_FSYNC: contextvars.ContextVar[bool] = contextvars.ContextVar("fabkit_fsync", default=True)


@contextlib.contextmanager
def durable(enabled: bool = True) -> Iterator[None]:
    """Within the block, flush every output to disk before its rename (``True``, the
    default everywhere) or not (``False``: atomic against a killed process, not against
    a power loss; the batch engine's tasks, which a re-run checks, use it)."""
    token = _FSYNC.set(enabled)
    try:
        yield
    finally:
        _FSYNC.reset(token)


#: names of the staging folders of :class:`OutputFolder` (prefix ``.fabkit-<what>-``)
#: and of the temporary files of :func:`atomic_write`; ``tempfile`` adds 8 characters.
STAGE_RE = re.compile(r"^\.fabkit-[A-Za-z0-9]+(?:-[A-Za-z0-9]+)*-[a-z0-9_]{8}$")
TEMP_RE = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


class OutputError(FabkitError, ValueError):
    """An output cannot be written where it was asked for (an input, a file for a folder)."""


# ------------------------------------------------------------------ locks
def _flock(fd: int) -> bool:
    """Take the exclusive lock of ``fd`` without waiting (flock); False when another
    open file holds it or the file system has no locks."""
    if fcntl is None:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # BlockingIOError: held elsewhere; others: no locks on this file system
        return False
    return True


def _open(p: str | Path) -> int:
    return os.open(p, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if os.path.isdir(p) else 0))


def _claim(p: str, fd: int) -> bool:
    """Lock a just-created temporary file or staging folder as alive; False when a
    cleaner of another run removed it between its creation and the lock."""
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # a cleaner holds it: it is about to be removed
            return False
        except OSError:  # no locks on this file system: no cleaner can take it either
            pass
    try:
        return os.stat(p).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def _is_stale(p: Path) -> bool:
    """True when no live process holds the lock of ``p`` (a killed run's leftover)."""
    try:
        fd = _open(p)
    except OSError:
        return False
    try:
        return _flock(fd)
    finally:
        os.close(fd)


def _temp_target(name: str) -> str | None:
    """The file a temporary file of :func:`atomic_write` stands for (None for others)."""
    if TEMP_RE.match(name) is None:
        return None
    return name[1:-13]  # ".NAME.<8 random>.tmp"


def remove_stale(
    d: PathLike, *, target: str | None = None, owned: re.Pattern[str] | None = None
) -> list[Path]:
    """Remove what killed runs left in ``d``; returns what was removed.

    Without ``target``: staging folders (:data:`STAGE_RE`), and temporary files
    (:data:`TEMP_RE`) of the files that ``owned`` matches; with ``target``: only
    the temporary files of that one file. An entry is removed only when no live
    process holds its lock (a live run locks its own with flock for its lifetime),
    so a run beside this one, or another program's files, are left alone.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(d))
    except OSError:
        return removed
    for e in entries:
        of = _temp_target(e.name)
        if target is not None or of is not None:
            if of is None or not e.is_file(follow_symlinks=False):
                continue
            mine = of == target if target is not None else bool(owned and owned.match(of))
            if not mine:
                continue
        elif STAGE_RE.match(e.name) is None or not e.is_dir(follow_symlinks=False):
            continue
        if not _is_stale(Path(e.path)):
            continue
        if of is None:
            shutil.rmtree(e.path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(e.path)
        removed.append(Path(e.path))
    return removed


# ------------------------------------------------------------------ signals
@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the duration of the block, then deliver them.

    Only the main thread can install signal handlers; elsewhere the block runs
    unprotected. A signal that arrived is raised again after the old handlers
    are back, so Ctrl-C still ends the program, right after the block.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        caught.append(signum)

    # a handler installed from C (getsignal: None) could not be put back: left alone
    sigs = [s for s in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(s) is not None]
    old = {s: signal.signal(s, hold) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for sig in dict.fromkeys(caught):
            signal.raise_signal(sig)


# ------------------------------------------------------------------ one file
def _name_target(exc: OSError, target: Path, tmp: str | None) -> None:
    """Let an OSError of the temporary file (or of none) name ``target`` instead."""
    fn = exc.filename
    internal = fn is None or (tmp is not None and os.fspath(fn) == tmp)
    if not internal and isinstance(fn, str):
        q = Path(fn)
        internal = q.parent == target.parent and q.name.startswith(f".{target.name}.")
    if internal:
        exc.filename = str(target)


@contextlib.contextmanager
def atomic_write(path: PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; rename it onto ``path`` on success.

    On any exception (including KeyboardInterrupt) the temporary file is
    removed and ``path`` is untouched; an OSError (a full disk) names ``path``.
    Temporary files of ``path`` that a killed run left are removed first.
    """
    target = Path(path)
    d = target.parent if str(target.parent) else Path(".")
    if not d.is_dir():
        raise FormatError(target, f"cannot write: directory {str(d)!r} does not exist")
    tmp: str | None = None
    try:
        remove_stale(d, target=target.name)
        for attempt in range(8):  # a concurrent run's cleaner may take it before the lock
            fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=d)
            tmp = name
            if _claim(name, fd) or attempt == 7:  # locked until closed: alive
                break
            os.close(fd)
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            if _FSYNC.get():
                os.fsync(fh.fileno())
        os.chmod(name, 0o644)
        os.replace(name, target)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(exc, OSError):
            _name_target(exc, target, tmp)
        raise


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when both paths exist and name one file."""
    pa, pb = Path(a), Path(b)
    return pa.exists() and pb.exists() and os.path.samefile(pa, pb)


def output_error(error: type[FabkitError], path: PathLike, what: str) -> FabkitError:
    """``error`` for the output ``path``: "PATH: what", whatever the class's signature
    (:class:`FormatError` takes the path apart)."""
    if issubclass(error, FormatError):
        return error(path, what)
    return error(f"{path}: {what}")


def refuse_inputs(
    targets: Iterable[PathLike],
    inputs: Iterable[PathLike],
    error: type[FabkitError] = OutputError,
) -> None:
    """Raise ``error`` when any of ``targets`` is one of ``inputs``."""
    ins = [Path(i) for i in inputs]
    for t in targets:
        for i in ins:
            if same_file(t, i):
                raise output_error(error, t, "refusing to overwrite the input file")


def strict(doc: Any) -> Any:
    """``doc`` with every non-finite float (NaN, infinity) replaced by None, numpy
    scalars and arrays by Python values: what strict JSON can hold (``null`` for an
    undefined value)."""
    if isinstance(doc, float):
        return doc if math.isfinite(doc) else None
    if isinstance(doc, dict):
        return {k: strict(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [strict(v) for v in doc]
    if hasattr(doc, "tolist") and hasattr(doc, "dtype"):  # numpy scalar or array
        return strict(doc.tolist())
    return doc


def dumps_strict(doc: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``doc`` (:func:`strict`: NaN and infinity become ``null``)."""
    return json.dumps(strict(doc), indent=indent, allow_nan=False)


def write_json(path: PathLike, doc: Any, indent: int | None = 2) -> Path:
    """``doc`` as strict JSON with a final newline, atomically (:func:`dumps_strict`:
    an undefined value, NaN or infinity, is written as ``null``)."""
    text = dumps_strict(doc, indent)
    with atomic_write(path) as fh:
        fh.write(text)
        fh.write("\n")
    return Path(path)


# ------------------------------------------------------------------ a folder
def _relabel(exc: BaseException, stage: Path, out: Path) -> None:
    """Let ``exc`` name the output paths instead of their staging paths (in place); an
    OSError that names no file (a full disk met by an exporter) names ``out``."""
    s, o = str(stage), str(out)
    if isinstance(exc, OSError):
        if exc.filename is None:
            exc.filename = o
        for attr in ("filename", "filename2"):
            v = getattr(exc, attr, None)
            if isinstance(v, str) and v.startswith(s):
                setattr(exc, attr, o + v[len(s) :])
        return
    if any(isinstance(a, str) and s in a for a in exc.args):
        exc.args = tuple(a.replace(s, o) if isinstance(a, str) else a for a in exc.args)
    p = getattr(exc, "path", None)
    if isinstance(p, str) and s in p:
        with contextlib.suppress(AttributeError):
            exc.path = p.replace(s, o)  # type: ignore[attr-defined]


class OutputFolder:
    """Stage the output files of one command, then put them into ``out_dir`` together.

    Use as a context manager; write each output to :meth:`path` (or with
    :meth:`write_text`, :meth:`write_bytes`, :meth:`write_json`). On a clean exit
    the files are renamed into ``out_dir``, and files of an earlier run that this
    writer owns (names matching ``owned``) but did not write again are removed; on
    an exception the staging folder is removed and ``out_dir`` is as it was (and
    removed again, with the parents this writer created, if it was missing).
    Staging folders of an earlier, killed run (and its temporary files of owned
    names) are removed on entry. What holds when things go wrong is listed in
    :mod:`solver.io.output`.

    Parameters
    ----------
    out_dir : the output directory (created when missing).
    inputs : files that must not be overwritten (the command's inputs).
    owned : regular expression of the file names this writer owns in ``out_dir``.
    error : the exception raised for a refused output (callers keep their own class).
    prefix : name prefix of the staging folder, ``.fabkit-<what>-``.
    """

    def __init__(
        self,
        out_dir: PathLike,
        *,
        inputs: Iterable[PathLike] = (),
        owned: str | None = None,
        error: type[FabkitError] = OutputError,
        prefix: str = ".fabkit-out-",
    ) -> None:
        if STAGE_RE.match(prefix + "abcdefgh") is None:
            raise ValueError(f"`prefix` must look like '.fabkit-<what>-', got {prefix!r}")
        self.out = Path(out_dir)
        self.inputs = tuple(Path(i) for i in inputs)
        self.owned = re.compile(owned) if owned else None
        self.error = error
        self.prefix = prefix
        self.names: list[str] = []
        self.files: list[Path] = []
        self.stale: list[Path] = []
        self._stage: Path | None = None
        self._stage_fd: int | None = None
        self._created: Path | None = None

    # ------------------------------------------------------------- staging
    def check_target(self) -> None:
        """Raise when ``out_dir`` exists and is not a directory."""
        if self.out.exists() and not self.out.is_dir():
            raise output_error(self.error, self.out, "exists and is not a directory")

    def __enter__(self) -> OutputFolder:
        self.check_target()
        missing = [p for p in (self.out, *self.out.parents) if not p.exists()]
        self._created = missing[-1] if missing else None
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.stale = remove_stale(self.out, owned=self.owned)
            for attempt in range(8):  # a concurrent run's cleaner may take it before the lock
                self._stage = Path(tempfile.mkdtemp(prefix=self.prefix, dir=self.out))
                self._stage_fd = _open(self._stage)
                if _claim(str(self._stage), self._stage_fd) or attempt == 7:  # held: alive
                    break
                self._release()
        except BaseException:
            self._abort()
            raise
        return self

    def path(self, name: str) -> Path:
        """The staging path of the output ``name`` (refused when it would replace an input)."""
        if self._stage is None:
            raise RuntimeError("OutputFolder.path() outside its `with` block")
        refuse_inputs([self.out / name], self.inputs, self.error)
        if name not in self.names:
            self.names.append(name)
        if "/" in name:  # a file in a subfolder ("frames/F0000.json"): staged there too
            (self._stage / name).parent.mkdir(parents=True, exist_ok=True)
        return self._stage / name

    def write_text(self, name: str, text: str) -> Path:
        with atomic_write(self.path(name)) as fh:
            fh.write(text)
        return self.out / name

    def write_bytes(self, name: str, data: bytes) -> Path:
        with atomic_write(self.path(name), "wb") as fh:
            fh.write(data)
        return self.out / name

    def write_json(self, name: str, doc: Any, indent: int | None = 2) -> Path:
        write_json(self.path(name), doc, indent)
        return self.out / name

    # ------------------------------------------------------------- commit
    def _release(self) -> None:
        if self._stage_fd is not None:
            os.close(self._stage_fd)
            self._stage_fd = None

    def _abort(self) -> None:
        with deferred_signals():  # a second Ctrl-C must not cut the clean-up short
            self._release()
            if self._stage is not None:
                shutil.rmtree(self._stage, ignore_errors=True)
                self._stage = None
            if self._created is not None:
                for d in (self.out, *self.out.parents):
                    with contextlib.suppress(OSError):
                        d.rmdir()
                    if d == self._created:
                        break

    def _drop_stale(self, keep: set[str], subdirs: list[str]) -> None:
        """Remove the owned files of an earlier run that this run did not write again
        (files in a subfolder match as ``sub/name``)."""
        assert self.owned is not None
        for d in (".", *subdirs):
            for old in sorted((self.out / d).iterdir()):
                rel = old.name if d == "." else f"{d}/{old.name}"
                if self.owned.match(rel) and rel not in keep and old.is_file():
                    old.unlink()

    def _commit(self) -> None:
        """Rename the staged files into place and drop the stale owned ones: the only
        step that changes ``out_dir``, with SIGINT and SIGTERM held back."""
        assert self._stage is not None
        written = [n for n in self.names if (self._stage / n).exists()]
        refuse_inputs([self.out / n for n in written], self.inputs, self.error)
        for n in written:  # the one rename that could fail half-way: refused before any
            if (self.out / n).is_dir() and not (self.out / n).is_symlink():
                raise output_error(
                    self.error, self.out / n, "is a directory, cannot write a file there"
                )
        sync = _FSYNC.get()
        for n in written if sync else ():  # files exporters wrote: a full disk shows here
            _fsync_file(self._stage / n)
        subdirs = sorted({str(Path(n).parent) for n in written} - {"."})
        with deferred_signals():
            for d in subdirs:
                (self.out / d).mkdir(parents=True, exist_ok=True)
            for name in written:
                os.replace(self._stage / name, self.out / name)
            if self.owned is not None:
                self._drop_stale(set(written), subdirs)
            self._release()
            shutil.rmtree(self._stage, ignore_errors=True)
            self._stage = None
            self._created = None
            self.files = [self.out / n for n in written]
        if sync:
            _fsync_dir(self.out)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        stage = self._stage
        try:
            if exc is not None:
                self._abort()
                return
            try:
                self._commit()
            except BaseException as err:
                if self._stage is not None:  # failed before the renames were done
                    self._abort()
                if stage is not None:
                    _relabel(err, stage, self.out)
                raise
        finally:
            if exc is not None and stage is not None:
                _relabel(exc, stage, self.out)


def _fsync_file(p: Path) -> None:
    """Flush ``p`` to disk; an OSError (ENOSPC, EIO) names ``p``."""
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:
        exc.filename = str(p)
        raise
    finally:
        os.close(fd)


def _fsync_dir(d: Path) -> None:
    """Make the renames in ``d`` durable (best effort: not every file system allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
