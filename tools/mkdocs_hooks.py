"""mkdocs hooks: the README is the site's front page (``index.md``), with its links to
``docs/X.md`` made relative to the docs folder, so the guide is written once; and the
notebooks that the test run executed are rendered from that run.

``tests/test_notebooks.py`` writes every notebook it executed and checked to
``build/notebooks/NAME.ipynb``, with the SHA-256 of its ``.py`` source in the
metadata. When that copy is of the current source, the site renders it (the
plugin's ``execute_ignore`` skips ``*.ipynb``) instead of executing the notebook a
second time; otherwise (``./run docs`` alone, an edited notebook) mkdocs-jupyter
executes the ``.py`` as before."""

from __future__ import annotations

import hashlib
import json
import logging
import re
from pathlib import Path
from typing import Any

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.fabkit")
ROOT = Path(__file__).resolve().parent.parent
#: where tests/test_notebooks.py leaves the notebooks it executed
EXECUTED = ROOT / "build" / "notebooks"
#: the metadata key of the executed copy that names its source's SHA-256
SOURCE_KEY = "fabkit_source_sha256"


def source_sha256(path: Path) -> str:
    """The SHA-256 of a notebook's ``.py`` source."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def executed_copy(source: Path) -> Path | None:
    """The executed ``.ipynb`` of ``source`` from the test run, if it is of this source."""
    copy = EXECUTED / f"{source.stem}.ipynb"
    try:
        meta = json.loads(copy.read_text(encoding="utf-8")).get("metadata", {})
    except (OSError, ValueError):
        return None
    return copy if meta.get(SOURCE_KEY) == source_sha256(source) else None


def readme_as_index() -> str:
    """README.md with links into docs/ rewritten for the site."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.sub(r"\]\(docs/", "](", text)


def on_files(files: Files, config: Any) -> Files:
    files.append(File.generated(config, "index.md", content=readme_as_index()))
    return files


@event_priority(100)  # before mkdocs-jupyter decides whether to execute the page
def on_pre_page(page: Any, config: Any, files: Files) -> Any:
    f = page.file
    if f.src_uri.startswith("notebooks/") and f.src_uri.endswith(".py") and f.abs_src_path:
        copy = executed_copy(Path(f.abs_src_path))
        if copy is not None:
            f.abs_src_path = str(copy)  # the page keeps its name and place in the nav
            log.info("%s: rendered from the test run's %s", f.src_uri, copy.name)
    return page
