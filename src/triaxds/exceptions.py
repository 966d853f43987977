"""Exceptions raised by triaxds.

Every error triaxds raises on purpose derives from :class:`TriaxdsError`, so that a caller (and the
CLI, which prints one line and exits 2) can tell bad input from a bug.  Messages name the file,
the field and the problem wherever those are known.
"""

from __future__ import annotations

import re
import warnings
from typing import Literal

__all__ = [
    "CLI_SPELLINGS",
    "DEFAULT_ERRORS",
    "ERRORS",
    "ArchiveError",
    "CalibrationError",
    "DEMError",
    "Errors",
    "FitError",
    "MissingDependencyError",
    "ModelError",
    "ReadError",
    "SchemaError",
    "TriaxdsError",
    "check_errors",
    "spelled_for",
]

#: the remedies messages name, as a Python caller spells them, and as the command line does (regular
#: expression -> replacement); :meth:`TriaxdsError.for_interface` applies them for the command line
CLI_SPELLINGS: tuple[tuple[str, str], ...] = (
    (r"units=\{'([^']+)': '([^']*)'\}", r"--units \1=\2"),
    (r"columns=\{file name: schema name\}", "--columns NAME=schema_name,..."),
    (r"columns=\{'([^']+)': '([^']*)'\}", r"--columns '\1=\2'"),
    (r"fixed=\{'([^']+)': ([^}]+)\}", r"--fixed \1=\2"),
    (r"include_all=True", "--include-all"),
    (r"header=\{'([^']+)': '([^']*)'\}", r"--header '\1=\2'"),
    (r"sheet=<name>", "--sheet NAME"),
    (r"drained_u_tolerance = ([\d.eE+-]+)", r"--drained-u-tolerance \1"),
    (r"stage_number=([\d.eE+-]+)", r"--stage-number \1"),
    (r"on_reversal='(\w+)'", r"--on-reversal \1"),
    (r"extension_positive=True", "--extension-positive"),
    (r"test_type='(\w+)'", r"--test-type \1"),
    (r"check_strain_units=False", "--no-check-strain-units"),
    (r"e0=<value>", "--e0 VALUE"),
    (r"e0=nan", "--e0 nan"),
    (r"back_pressure=(?![\w'\"])", "--back-pressure"),
    (r"back_pressure=", "--back-pressure "),
    (
        r"csl= \(e_ref and lambda, or the grading law, e\.g\. a published CSL, or a fit dataset such as fits/csl\)",
        "--csl e_ref=...,lambda=... (e.g. a published CSL) or --csl-from GROUP (a fit group such as fits/csl)",
    ),
    (r"critical_states=<dataset>", "--csl-tests TEST_ID,..."),
    (r"\bcsl=<values>", "--csl e_ref=...,lambda=..."),
    (r"\bcsl=\{'(\w+)': ([^}]+)\}", r"--csl \1=\2"),
    (r"bounds=\{'(\w+)': \((\w+), (\w+)\)\}", r"--bounds \1=\2:\3"),
    (r"\bcsl=", "--csl "),
)


def spelled_for(message: str, interface: str = "python") -> str:
    """``message`` with its remedies spelled for ``interface``: ``"python"`` (as written) or ``"cli"`` (as
    options, :data:`CLI_SPELLINGS`); for errors and for the lines the command line prints (a recipe's steps)."""
    if interface == "cli":
        for pattern, repl in CLI_SPELLINGS:
            message = re.sub(pattern, repl, message)
    return message


class TriaxdsError(Exception):
    """Base class of every error triaxds raises on purpose.

    Messages name their remedies as a Python caller spells them (``units={'e': '1'}``);
    :meth:`for_interface` gives the message of the command line (``--units e=1``).
    """

    def for_interface(self, interface: str = "python") -> str:
        """The message for ``interface``: ``"python"`` (as raised) or ``"cli"`` (the remedies spelled as
        options, :data:`CLI_SPELLINGS`)."""
        return spelled_for(str(self), interface)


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


#: what a function that can fail item by item (a specimen, a test, a line of a fit) does with a failure:
#: ``"flag"`` it (NaN, its status and reason recorded) and go on, or ``"raise"`` the error
Errors = Literal["flag", "raise"]
ERRORS: tuple[str, ...] = ("flag", "raise")
#: the one default of every such function: flag, so that a batch keeps its good items; a flagged item is
#: never silent: its status and reason are in the result (a model's ``status``, a fit's ``fit_message`` and
#: ``not_determined``), and the models and the calibration also warn
DEFAULT_ERRORS: Errors = "flag"


def check_errors(errors, owner: str, exc: type[TriaxdsError] = TriaxdsError, *, old_skip: bool = False) -> Errors:
    """``errors`` of ``owner`` (a function's name, for the message) validated, raising ``exc`` otherwise.

    ``old_skip``: the function once spelled ``"flag"`` as ``"skip"``, which is accepted with a
    ``DeprecationWarning``.
    """
    if old_skip and errors == "skip":
        warnings.warn(f"{owner}(errors='skip') is deprecated: use errors='flag'", DeprecationWarning, stacklevel=3)
        return "flag"
    if errors not in ERRORS:
        raise exc(f"{owner}: errors must be 'flag' or 'raise', got {errors!r}")
    return errors
