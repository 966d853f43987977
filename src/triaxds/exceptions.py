"""Exceptions raised by triaxds.

Every error triaxds raises on purpose derives from :class:`TriaxdsError`, so that a caller (and the
CLI, which prints one line and exits 2) can tell bad input from a bug.  Messages name the file,
the field and the problem wherever those are known.
"""

from __future__ import annotations


class TriaxdsError(Exception):
    """Base class of every error triaxds raises on purpose."""


class SchemaError(TriaxdsError, ValueError):
    """A dataset does not follow the triaxds schema.

    ``violations`` lists every problem found (not only the first).
    """

    def __init__(self, violations, source=None):
        if isinstance(violations, str):
            violations = [violations]
        self.violations = list(violations)
        self.source = source
        where = f"{source}: " if source else ""
        if len(self.violations) == 1:
            msg = f"{where}{self.violations[0]}"
        else:
            msg = f"{where}{len(self.violations)} schema violations: " + "; ".join(self.violations)
        super().__init__(msg)


class ReadError(TriaxdsError, ValueError):
    """A file cannot be read into the schema (missing column, bad units, text in numbers, ...)."""

    def __init__(self, path, problem, field=None):
        self.path = str(path) if path is not None else None
        self.field = field
        self.problem = problem
        parts = [p for p in (self.path, f"field '{field}'" if field else None) if p]
        super().__init__(": ".join(parts + [problem]))


class ArchiveError(TriaxdsError, OSError):
    """A netCDF archive is missing, truncated, foreign or of another schema version."""


class FitError(TriaxdsError, ValueError):
    """A fit is ill-posed or failed (too few points, degenerate data, no convergence)."""


class ModelError(TriaxdsError, ValueError):
    """Invalid model parameters or a failed integration (NaN, yield-surface drift)."""


class CalibrationError(FitError):
    """A calibration is ill-posed (parameter without influence, bounds excluding the data)."""


class DEMError(TriaxdsError, RuntimeError):
    """The DEM engine is missing, crashed, timed out or a specimen never reached equilibrium."""


class MissingDependencyError(TriaxdsError, ImportError):
    """An optional dependency is not installed; the message names the extra that brings it
    (``pip install "triaxds[ags4]"``)."""
