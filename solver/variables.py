"""A named registry of the optimisation's variable blocks (no magic offsets).

The solver's unknowns are one flat float64 vector ``x``. Every block of it has
a name, a shape and a place, and each entry may be fixed (kept at its value,
removed from the linear systems). Terms refer to variables only through
:meth:`Variables.index` (global indices, shaped like the block) and read them
through :meth:`Variables.get` (a reshaped view of ``x``).

Blocks of a C-mesh problem (see :func:`solver.energies.Context`):

* ``"X"`` ``(n, 3)`` vertex positions, ``"N"`` ``(n, 3)`` vertex normals,
* ``"m"`` ``(k, 3)`` auxiliary unit vectors of zero-torsion edges (§4.2.3),
* ``"l"`` ``(c,)`` edge lengths per edge class (§4.2.2, §4.2.4),
* ``"kappa"`` ``(1,)`` ``kappa = 1 / 2R = cos gamma(l) / l`` (Eq. 1), so the angle
  target of an edge of length l is ``l cos gamma(l) = kappa l^2`` and straight
  collapse (R = infinity) is ``kappa = 0``.

Global scalars are added last, so their dense rows and columns in J^T J come
last in the natural order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import SolverError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Block:
    """One named block of the variable vector: ``x[start:start + size]`` reshaped to ``shape``."""

    name: str
    shape: tuple[int, ...]
    start: int

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def stop(self) -> int:
        return self.start + self.size


class Variables:
    """An ordered registry of variable blocks with initial values and fixed masks.

    Blocks are added with :meth:`add` and then :meth:`freeze` makes the layout
    final (no more blocks); after that, :attr:`x0`, :attr:`fixed`, :attr:`free`
    are available.
    """

    def __init__(self) -> None:
        self._blocks: dict[str, Block] = {}
        self._values: list[FloatArray] = []
        self._fixed: list[BoolArray] = []
        self._size = 0
        self._frozen = False

    # ------------------------------------------------------------------ build
    def add(self, name: str, value: ArrayLike, fixed: bool | ArrayLike = False) -> Block:
        """Register block ``name`` with initial ``value``; ``fixed`` is a bool or a mask.

        A mask may have the block's shape or, for ``(k, 3)`` blocks, shape ``(k,)``
        (a whole row fixed).
        """
        if self._frozen:
            raise SolverError(f"cannot add variable block {name!r}: the layout is frozen")
        if name in self._blocks:
            raise SolverError(f"variable block {name!r} is already registered")
        v = np.array(value, dtype=np.float64)
        if v.ndim == 0:
            v = v.reshape(1)
        if not np.all(np.isfinite(v)):
            raise SolverError(f"variable block {name!r} has a non-finite initial value")
        f = np.asarray(fixed, dtype=bool)
        if f.ndim == 0:
            f = np.full(v.shape, bool(f))
        elif f.shape != v.shape:
            if v.ndim == 2 and f.shape == (v.shape[0],):
                f = np.repeat(f[:, None], v.shape[1], axis=1)
            else:
                raise SolverError(
                    f"the fixed mask of {name!r} must have shape {v.shape} or ({v.shape[0]},), "
                    f"got {f.shape}"
                )
        blk = Block(name, tuple(int(s) for s in v.shape), self._size)
        self._blocks[name] = blk
        self._values.append(v.reshape(-1))
        self._fixed.append(f.reshape(-1))
        self._size += blk.size
        return blk

    def freeze(self) -> None:
        """Make the layout final and build :attr:`x0`, :attr:`fixed` and :attr:`free`."""
        self._frozen = True
        self.x0: FloatArray = (
            np.concatenate(self._values) if self._values else np.zeros(0, dtype=np.float64)
        )
        self.fixed: BoolArray = (
            np.concatenate(self._fixed) if self._fixed else np.zeros(0, dtype=bool)
        )
        self.free: IntArray = np.flatnonzero(~self.fixed).astype(np.int64)
        #: reduced (free-variable) index of each global index, -1 for fixed ones
        self.reduced: IntArray = np.full(self._size, -1, dtype=np.int64)
        self.reduced[self.free] = np.arange(len(self.free), dtype=np.int64)

    # ----------------------------------------------------------------- access
    @property
    def size(self) -> int:
        """Total number of variables (fixed ones included)."""
        return self._size

    @property
    def n_free(self) -> int:
        return int(len(self.free))

    @property
    def blocks(self) -> tuple[Block, ...]:
        return tuple(self._blocks.values())

    def __contains__(self, name: object) -> bool:
        return name in self._blocks

    def block(self, name: str) -> Block:
        try:
            return self._blocks[name]
        except KeyError:
            raise SolverError(
                f"no variable block {name!r}; blocks: {', '.join(self._blocks)}"
            ) from None

    def index(self, name: str) -> IntArray:
        """Global indices of block ``name``, shaped like the block."""
        b = self.block(name)
        return np.arange(b.start, b.stop, dtype=np.int64).reshape(b.shape)

    def get(self, x: FloatArray, name: str) -> FloatArray:
        """A view of block ``name`` in ``x``, shaped like the block."""
        b = self.block(name)
        return x[b.start : b.stop].reshape(b.shape)

    def fix(self, name: str, mask: bool | ArrayLike = True) -> None:
        """Fix (part of) a block before :meth:`freeze`."""
        if self._frozen:
            raise SolverError("cannot fix variables: the layout is frozen")
        b = self.block(name)
        i = list(self._blocks).index(name)
        f = np.asarray(mask, dtype=bool)
        if f.ndim == 0:
            f = np.full(b.shape, bool(f))
        elif len(b.shape) == 2 and f.shape == (b.shape[0],):
            f = np.repeat(f[:, None], b.shape[1], axis=1)
        if f.shape != b.shape:
            raise SolverError(f"the fixed mask of {name!r} must have shape {b.shape}")
        self._fixed[i] = self._fixed[i] | f.reshape(-1)

    def set(self, name: str, value: ArrayLike) -> None:
        """Replace the initial value of a block before :meth:`freeze`."""
        if self._frozen:
            raise SolverError("cannot set initial values: the layout is frozen")
        b = self.block(name)
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        if v.size != b.size:
            raise SolverError(f"block {name!r} has {b.size} values, got {v.size}")
        self._values[list(self._blocks).index(name)] = v.copy()

    def describe(self) -> dict[str, dict[str, int | list[int]]]:
        """``{name: {"shape", "start", "free"}}`` for logs and metadata."""
        out: dict[str, dict[str, int | list[int]]] = {}
        for b in self._blocks.values():
            free = int((~self.fixed[b.start : b.stop]).sum()) if self._frozen else -1
            out[b.name] = {"shape": list(b.shape), "start": b.start, "free": free}
        return out
