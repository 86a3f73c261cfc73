"""The one exception root of the estimator."""

from __future__ import annotations

from collections.abc import Iterable


class EstimatorError(ValueError):
    """Raised for every problem the estimator reports: bad names, shapes, values or files."""


def unknown_name(kind: str, name: object, valid: Iterable[str]) -> EstimatorError:
    """Build the error for a name that is not one of ``valid``, listing the valid names."""
    choices = sorted(str(v) for v in valid)
    shown = ", ".join(choices[:60]) + (" ..." if len(choices) > 60 else "")
    return EstimatorError(f"unknown {kind} {name!r}; valid choices: {shown}")
