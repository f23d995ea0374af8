"""The one output writer when things go wrong: full disk, signals, killed runs, stale debris."""

from __future__ import annotations

import errno
import json
import math
import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from solver.errors import FormatError
from solver.io import OutputError, OutputFolder, atomic_write, write_json
from solver.io import output as output_mod
from solver.io.output import deferred_signals, dumps_strict, remove_stale, strict


def _tree(d: Path) -> dict[str, bytes]:
    """Every file under ``d`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _first_run(out: Path) -> dict[str, bytes]:
    with OutputFolder(out, owned=r"^(a|b|c)\.txt$") as st:
        st.write_text("a.txt", "run 1 a")
        st.write_text("b.txt", "run 1 b")
        st.write_json("c.txt", {"run": 1})
    return _tree(out)


def _enospc(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device")


# ------------------------------------------------------------------ full disk
def test_atomic_write_full_disk_names_the_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "out.ply"
    target.write_bytes(b"old")
    monkeypatch.setattr(output_mod.os, "fsync", _enospc)  # the data does not fit on flush
    with pytest.raises(OSError) as err, atomic_write(target, "wb") as fh:
        fh.write(b"new data")
    assert err.value.errno == errno.ENOSPC
    assert err.value.filename == str(target)  # the user's file, not the temporary one
    assert _tree(tmp_path) == {"out.ply": b"old"}


def test_output_folder_full_disk_leaves_the_folder_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    before = _first_run(out)
    calls = {"n": 0}
    real_fsync = os.fsync

    def fsync_fails_second(fd: int) -> None:
        calls["n"] += 1
        if calls["n"] == 2:
            _enospc()
        real_fsync(fd)

    monkeypatch.setattr(output_mod.os, "fsync", fsync_fails_second)
    with pytest.raises(OSError) as err, OutputFolder(out, owned=r"^(a|b|c)\.txt$") as st:
        st.write_text("a.txt", "run 2 a")
        st.write_text("b.txt", "run 2 b")  # disk full here
        st.write_text("c.txt", "run 2 c")
    assert err.value.filename == str(out / "b.txt")  # not the staging path
    assert _tree(out) == before


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 64 KiB tmpfs under tmp_path (root only)."""
    d = tmp_path / "tiny"
    d.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], check=False)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=True)


def test_real_full_disk(tiny_disk: Path) -> None:
    out = tiny_disk / "out"
    before = _first_run(out)
    with pytest.raises(OSError) as err, OutputFolder(out, owned=r"^(a|b|c)\.txt$") as st:
        st.write_text("a.txt", "x" * 20_000)
        st.write_bytes("b.txt", b"y" * 200_000)  # more than the disk holds
    assert err.value.errno == errno.ENOSPC
    assert err.value.filename == str(out / "b.txt")
    assert _tree(out) == before
    # an exporter that writes its own file (no atomic_write, no file name in the error)
    with pytest.raises(OSError) as err, OutputFolder(out) as st:
        with open(st.path("c.step"), "wb") as fh:  # noqa: PTH123
            fh.write(b"s" * 200_000)
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(out)
    assert _tree(out) == before
    target = tiny_disk / "single.bin"
    with pytest.raises(OSError) as err, atomic_write(target, "wb") as fh:
        fh.write(b"z" * 200_000)
    assert err.value.filename == str(target)
    assert sorted(p.name for p in tiny_disk.iterdir()) == ["out"]


# ------------------------------------------------------------------ signals
def test_signal_during_the_renames_is_held_until_all_are_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    _first_run(out)
    real_replace = os.replace

    def replace_then_ctrl_c(a: str, b: str) -> None:
        real_replace(a, b)
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C after the first rename

    with pytest.raises(KeyboardInterrupt), OutputFolder(out, owned=r"^(a|b|c)\.txt$") as st:
        st.write_text("a.txt", "run 2 a")
        st.write_text("b.txt", "run 2 b")
        st.write_text("c.txt", "run 2 c")
        monkeypatch.setattr(output_mod.os, "replace", replace_then_ctrl_c)
    monkeypatch.undo()
    # the whole second run, not a mix; no staging folder left
    assert _tree(out) == {"a.txt": b"run 2 a", "b.txt": b"run 2 b", "c.txt": b"run 2 c"}


def test_deferred_signals_are_delivered_after_the_block() -> None:
    got: list[int] = []
    old = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    try:
        with deferred_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            assert got == []
        assert got == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, old)


def test_interrupt_while_staging_keeps_the_first_run(tmp_path: Path) -> None:
    out = tmp_path / "out"
    before = _first_run(out)
    with pytest.raises(KeyboardInterrupt), OutputFolder(out, owned=r"^(a|b|c)\.txt$") as st:
        st.write_text("a.txt", "run 2 a")
        raise KeyboardInterrupt
    assert _tree(out) == before


# ------------------------------------------------------------------ killed runs
KILLED = """
import os, sys
from solver.io import OutputFolder, atomic_write
out = sys.argv[1]
st = OutputFolder(out).__enter__()
st.write_text("a.txt", "half of a run")
w = atomic_write(os.path.join(out, "single.txt"))
w.__enter__().write("half")
print("ready", flush=True)
if sys.argv[2] == "kill":
    os.kill(os.getpid(), 9)
sys.stdin.read()  # alive until the test closes stdin
"""


def _killed_run(out: Path, how: str) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-c", KILLED, str(out), how],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert p.stdout is not None and p.stdout.readline() == "ready\n"
    return p


def test_stale_staging_and_temp_files_of_a_killed_run_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "out"
    before = _first_run(out)
    p = _killed_run(out, "kill")
    assert p.wait(timeout=30) == -9
    debris = sorted(n for n in os.listdir(out) if n.startswith("."))
    assert len(debris) == 2  # .fabkit-out-<rand>/ and .single.txt.<rand>.tmp
    with OutputFolder(out, owned=r"^(a|b|c|single)\.txt$") as st:
        st.write_text("a.txt", "run 3")
    assert sorted(p.name for p in st.stale) == debris
    assert _tree(out) == {"a.txt": b"run 3"}
    assert before.keys() == {"a.txt", "b.txt", "c.txt"}


def test_live_runs_are_not_taken_for_stale(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    p = _killed_run(out, "live")
    try:
        debris = sorted(n for n in os.listdir(out) if n.startswith("."))
        assert len(debris) == 2
        assert remove_stale(out, owned=re.compile(".*")) == []
        assert remove_stale(out, target="single.txt") == []
        with atomic_write(out / "single.txt") as fh:  # same target: its temp file is kept
            fh.write("mine")
        assert sorted(n for n in os.listdir(out) if n.startswith(".")) == debris
    finally:
        assert p.stdin is not None
        p.stdin.close()
        p.wait(timeout=30)


def test_atomic_write_removes_the_stale_temp_of_its_target(tmp_path: Path) -> None:
    stale = tmp_path / ".out.txt.abcd1234.tmp"  # what a killed writer leaves (no lock)
    stale.write_text("half")
    other = tmp_path / ".other.txt.abcd1234.tmp"
    other.write_text("half")
    with atomic_write(tmp_path / "out.txt") as fh:
        fh.write("new")
    assert sorted(os.listdir(tmp_path)) == [".other.txt.abcd1234.tmp", "out.txt"]


def test_output_folder_leaves_other_programs_files(tmp_path: Path) -> None:
    keep = [".notes.txt.abcd1234.tmp", ".fabkit-settings", ".cache"]
    for name in keep:
        (tmp_path / name).write_text("not ours")
    (tmp_path / ".a.txt.abcd1234.tmp").write_text("half")  # an owned name: ours
    with OutputFolder(tmp_path, owned=r"^a\.txt$") as st:
        st.write_text("a.txt", "new")
    assert sorted(os.listdir(tmp_path)) == sorted([*keep, "a.txt"])


def test_legacy_staging_folder_is_removed(tmp_path: Path) -> None:
    (tmp_path / ".fabkit-strips-k2j4_x9q").mkdir()
    (tmp_path / ".fabkit-strips-k2j4_x9q" / "sheet-001.dxf").write_text("half")
    (tmp_path / ".hidden-user-folder").mkdir()
    with OutputFolder(tmp_path) as st:
        st.write_text("a.txt", "new")
    assert sorted(os.listdir(tmp_path)) == [".hidden-user-folder", "a.txt"]


# ------------------------------------------------------------------ errors and details
def test_errors_name_the_output_not_the_staging_path(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(ValueError) as err, OutputFolder(out) as st:
        raise ValueError(f"exporter failed on {st.path('p.step')}")
    assert str(err.value) == f"exporter failed on {out / 'p.step'}"
    assert not out.exists()  # created by the writer, removed again


def test_created_parents_are_removed_on_failure(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), OutputFolder(tmp_path / "a" / "b" / "c") as st:
        st.write_text("x.txt", "x")
        raise RuntimeError("boom")
    assert os.listdir(tmp_path) == []


def test_a_folder_in_place_of_an_output_is_refused_before_any_rename(tmp_path: Path) -> None:
    out = tmp_path / "out"
    before = _first_run(out)
    (out / "d.txt").mkdir()
    with pytest.raises(OutputError, match="d.txt: is a directory"), OutputFolder(out) as st:
        st.write_text("a.txt", "run 2")
        st.write_text("d.txt", "run 2")
    assert _tree(out) == before


def test_out_dir_that_is_a_file_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("keep")
    with pytest.raises(OutputError, match="not a directory"), OutputFolder(f):
        pass
    assert f.read_text() == "keep"


def test_strict_json() -> None:
    import numpy as np

    doc = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float64("nan"), "d": 2}
    assert strict(doc) == {"a": None, "b": [None, None, 1.5], "c": None, "d": 2}
    assert json.loads(dumps_strict({"x": np.array([1.0, np.inf])})) == {"x": [1.0, None]}


def test_write_json_writes_null_for_undefined(tmp_path: Path) -> None:
    p = write_json(tmp_path / "r.json", {"radius": math.inf, "cost": math.nan})
    text = p.read_text()
    assert "Infinity" not in text and "NaN" not in text
    assert json.loads(text) == {"radius": None, "cost": None}


def test_prefix_must_be_recognisable_as_staging(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="prefix"):
        OutputFolder(tmp_path, prefix="tmp-")


def test_a_caller_s_format_error_names_the_output(tmp_path: Path) -> None:
    f = tmp_path / "out"
    f.write_text("a file, not a folder")
    with pytest.raises(FormatError, match=r"out: exists and is not a directory"):
        with OutputFolder(f, error=FormatError, prefix=".fabkit-t-"):
            pass


def test_durable_false_skips_the_flushes_but_not_the_atomicity(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from solver.io import durable

    calls: list[int] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(fd), real(fd))[1])

    def write_both(name: str) -> None:
        with atomic_write(tmp_path / f"{name}.txt") as fh:
            fh.write("one")
        with OutputFolder(tmp_path / name) as out:
            out.write_json("a.json", {"x": 1})
            out.path("b.txt").write_text("b")

    write_both("synced")
    synced = len(calls)
    assert synced >= 4  # the file, a.json in atomic_write, both files at commit, the folder
    calls.clear()
    with durable(False):
        write_both("relaxed")
        with durable(True):  # nested: the inner block decides
            with atomic_write(tmp_path / "inner.txt") as fh:
                fh.write("x")
    assert len(calls) == 1
    assert (tmp_path / "relaxed.txt").read_text() == "one"
    assert json.loads((tmp_path / "relaxed" / "a.json").read_text()) == {"x": 1}
    assert sorted(p.name for p in (tmp_path / "relaxed").iterdir()) == ["a.json", "b.txt"]
    calls.clear()
    write_both("again")  # the default is back after the block
    assert len(calls) == synced
