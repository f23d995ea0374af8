"""Progress bars for long operations: shown on a terminal, silent in tests and with --quiet.

Library code calls :func:`progress` around long loops; whether a bar appears is
decided here (stderr is a TTY, not quiet, tqdm importable), never by the caller.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_quiet = False


def set_quiet(quiet: bool) -> None:
    """Turn progress bars off (``--quiet``) or back on."""
    global _quiet
    _quiet = bool(quiet)


def enabled() -> bool:
    """True when a progress bar would be shown."""
    return not _quiet and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str = "") -> Iterator[T]:
    """Iterate over ``iterable``, drawing a tqdm bar on stderr when :func:`enabled`."""
    if not enabled():
        yield from iterable
        return
    from tqdm import tqdm

    yield from tqdm(iterable, total=total, desc=desc, file=sys.stderr, leave=False)
