"""Every notebook in ``notebooks/`` runs headless, top to bottom, and its checks hold.

The notebooks are jupytext percent-format ``.py`` files (diffable; the ``.ipynb`` is
made here, never committed with outputs). Each is executed by nbclient in a kernel of
this interpreter (the ``.venv``), in a temporary working folder; a failing cell, an
assertion cell that does not hold, a timeout or a dead kernel fails the test.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))  # mkdocs_hooks: where the executed copies go
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9]*.py"))
#: seconds a notebook may take in all on this 2-core machine
BUDGET = 60.0
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def execute(path: Path, workdir: Path, timeout: float = 120.0) -> object:
    """Execute the notebook ``path``; returns the executed notebook (nbformat node)."""
    import jupytext
    from jupyter_client.kernelspec import NATIVE_KERNEL_NAME
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

    nb = jupytext.read(path)
    # the native kernel runs this very interpreter, so a clean machine needs no kernelspec
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name=NATIVE_KERNEL_NAME,
        resources={"metadata": {"path": str(workdir)}},
    )
    try:
        client.execute()
    except CellExecutionError as exc:
        pytest.fail(f"{path.name}: a cell failed:\n{ANSI.sub('', str(exc))[-2000:]}")
    except CellTimeoutError:
        pytest.fail(f"{path.name}: a cell ran longer than {timeout:g} s")
    except DeadKernelError as exc:
        pytest.fail(f"{path.name}: the kernel died: {exc}")
    return nb


def keep_executed(path: Path, nb: object) -> Path:
    """Write the executed notebook to ``build/notebooks/`` for the docs build, marked with its
    source's SHA-256 (tools/mkdocs_hooks.py renders it instead of executing it again)."""
    import os
    import tempfile

    import mkdocs_hooks
    import nbformat

    nb.metadata[mkdocs_hooks.SOURCE_KEY] = mkdocs_hooks.source_sha256(path)  # type: ignore[attr-defined]
    executed = mkdocs_hooks.EXECUTED
    executed.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=executed)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        nbformat.write(nb, fh)
    target = executed / f"{path.stem}.ipynb"
    os.replace(tmp, target)
    return target


def test_there_are_notebooks() -> None:
    assert [p.name for p in NOTEBOOKS][:1] == ["01_cmesh_basics.py"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a notebook writes into tempfile.mkdtemp() for its reader to look at; the kernel inherits
    # TMPDIR, so here that lands in pytest's tmp_path (pruned) instead of piling up in /tmp
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    t0 = time.perf_counter()
    nb = execute(path, tmp_path)
    dt = time.perf_counter() - t0
    # the last code cell holds the notebook's assertions: it must have run
    code = [c for c in nb.cells if c.cell_type == "code"]  # type: ignore[attr-defined]
    assert code and "assert" in code[-1].source and code[-1].get("execution_count")
    assert dt < 2 * BUDGET, f"{path.name} took {dt:.0f} s"
    print(f"{path.name}: {dt:.1f} s ({sys.executable})")
    keep_executed(path, nb)  # checked: the docs build may render it


def test_an_executed_copy_is_used_only_for_its_own_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The docs build renders the test run's copy of a notebook only while its source is
    unchanged; an edited notebook is executed again."""
    import mkdocs_hooks  # tools/, on sys.path through keep_executed's import below

    monkeypatch.setattr(mkdocs_hooks, "EXECUTED", tmp_path / "executed")
    src = tmp_path / "09_x.py"
    src.write_text("# %%\nx = 1\n")
    assert mkdocs_hooks.executed_copy(src) is None
    nb = execute(src, tmp_path)
    copy = keep_executed(src, nb)
    assert copy.parent == tmp_path / "executed"
    assert mkdocs_hooks.executed_copy(src) == copy
    src.write_text("# %%\nx = 2\n")
    assert mkdocs_hooks.executed_copy(src) is None


def test_a_failing_cell_fails(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("# %%\nx = 1\n# %%\nassert x == 2, 'the check does not hold'\n")
    with pytest.raises(pytest.fail.Exception, match="the check does not hold"):
        execute(bad, tmp_path)
