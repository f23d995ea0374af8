"""Errors raised by the scan analysis (all :class:`solver.FabkitError`)."""

from __future__ import annotations

from typing import Any

from solver import FabkitError, FormatError

__all__ = ["FormatError", "RegistrationError", "ScanError"]


class ScanError(FabkitError, RuntimeError):
    """A scan cannot be analysed (no usable points, unknown units, ...)."""


class RegistrationError(ScanError):
    """The scan does not match the design: registration fitness below the threshold.

    ``registration`` holds the measured figures (fitness, rmse, ...) so that
    callers can show why; no deviation numbers are computed after this.
    """

    def __init__(self, message: str, registration: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.registration = dict(registration or {})
