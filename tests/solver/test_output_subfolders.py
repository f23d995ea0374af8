"""OutputFolder with files in a subfolder: one staging folder, put in place together."""

from __future__ import annotations

from pathlib import Path

import pytest

from solver.io import OutputFolder


def test_subfolder_files_appear_only_at_the_commit(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with OutputFolder(out, owned=r"(top\.txt|sub/F\d\.txt)$") as st:
        st.write_text("top.txt", "top")
        for k in range(3):
            st.write_text(f"sub/F{k}.txt", str(k))
        assert not (out / "sub").exists() and not (out / "top.txt").exists()
    assert (out / "top.txt").read_text() == "top"
    assert sorted(p.name for p in (out / "sub").iterdir()) == ["F0.txt", "F1.txt", "F2.txt"]
    # a rerun with fewer files removes the owned ones it did not write again
    (out / "sub" / "mine.txt").write_text("not owned")
    with OutputFolder(out, owned=r"(top\.txt|sub/F\d\.txt)$") as st:
        st.write_text("sub/F0.txt", "new")
    assert sorted(p.name for p in (out / "sub").iterdir()) == ["F0.txt", "mine.txt"]
    assert (out / "sub" / "F0.txt").read_text() == "new"
    assert not (out / "top.txt").exists()


def test_a_failed_run_leaves_no_subfolder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), OutputFolder(out) as st:
        st.write_text("sub/F0.txt", "0")
        raise RuntimeError("boom")
    assert not out.exists()
