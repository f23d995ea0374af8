"""Scan units: mm, m or inch, given or detected from the scan's size against the design's."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ScanError

#: Millimetres per unit.
UNIT_TO_MM: dict[str, float] = {"mm": 1.0, "m": 1000.0, "in": 25.4}
_ALIASES = {"inch": "in", "mm": "mm", "m": "m", "in": "in", "millimetre": "mm", "meter": "m"}


@dataclass(frozen=True)
class UnitsChoice:
    """The scan's unit and how it was chosen.

    ``size_ratio`` is the scan's robust size (in mm after conversion) over the
    design's; near 1 when the choice is right.
    """

    name: str
    to_mm: float
    mode: str  # "auto" or "given"
    size_ratio: float

    def to_dict(self) -> dict[str, object]:
        return {
            "name": self.name,
            "to_mm": self.to_mm,
            "mode": self.mode,
            "size_ratio": self.size_ratio,
        }


def robust_size(P: NDArray[np.float64]) -> float:
    """The diagonal of the 1..99 % quantile box (outliers do not move it)."""
    lo = np.quantile(P, 0.01, axis=0)
    hi = np.quantile(P, 0.99, axis=0)
    return float(np.linalg.norm(hi - lo))


def choose_units(P: NDArray[np.float64], design_size_mm: float, units: str = "auto") -> UnitsChoice:
    """Pick the unit of the scan ``P`` (raw coordinates).

    With ``units="auto"`` the unit whose conversion makes the scan's size
    closest (in log scale) to ``design_size_mm`` wins; sizes that differ by
    more than a factor 3 from every candidate raise :class:`ScanError`.
    """
    size = robust_size(P)
    if not size > 0:
        raise ScanError("the scan has no extent (all points coincide)")
    if units != "auto":
        name = _ALIASES.get(units)
        if name is None:
            raise ScanError(f"`units` must be auto, mm, m or in, got {units!r}")
        return UnitsChoice(
            name, UNIT_TO_MM[name], "given", size * UNIT_TO_MM[name] / design_size_mm
        )
    best = min(UNIT_TO_MM, key=lambda u: abs(math.log(size * UNIT_TO_MM[u] / design_size_mm)))
    ratio = size * UNIT_TO_MM[best] / design_size_mm
    if abs(math.log(ratio)) > math.log(3.0):
        raise ScanError(
            f"cannot tell the scan's units: its size {size:.4g} matches the design's "
            f"{design_size_mm:.4g} mm in none of mm, m, in (closest: {best}, ratio {ratio:.3g}); "
            "pass --units"
        )
    return UnitsChoice(best, UNIT_TO_MM[best], "auto", ratio)
