"""The ``report`` verb: an HTML or Markdown report of an archive."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

from ._args import _add_output, add_verb


def _cmd_report(args) -> int:
    # the report draws its figures: matplotlib is loaded only for this verb, not at every command's start
    from ..report import FigureWarning, build_report

    fmt_ = args.format
    out = args.output
    if fmt_ is None:
        fmt_ = "md" if out is not None and Path(out).suffix.lower() in (".md", ".markdown") else "html"
    if out is None:
        out = Path(args.archive).with_suffix(".html" if fmt_ == "html" else ".md")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FigureWarning)
        written = build_report(args.archive, out, format=fmt_, title=args.title, inputs=args.input or None)
    for w in caught:  # a figure that failed is named in the report; here one line each
        if issubclass(w.category, FigureWarning):
            print(f"triaxds: warning: {w.message}".splitlines()[0], file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    print(written)
    return 0


def register(subparsers) -> None:
    """Add ``report ARCHIVE -o report.html [--format html|md] [--title ...] [--input FILE ...]``."""
    p = add_verb(
        subparsers,
        "report",
        _cmd_report,
        "write an HTML (or Markdown) report of an archive",
        "Write a report of a triaxds archive: test inventory, critical states, "
        "fits (M, Eq. 3, Eq. 4), calibrated parameters, data vs models, provenance. "
        "HTML is one self-contained file; Markdown puts its figures in <name>_files/.",
    )
    p.add_argument("archive", help="triaxds archive (netCDF)")
    _add_output(p, "output file (default: ARCHIVE with .html/.md)", required=False)
    p.add_argument("--format", choices=("html", "md"), default=None, help="html (default, or from the -o suffix) or md")
    p.add_argument("--title", default=None, help="report title")
    p.add_argument(
        "--input",
        action="append",
        metavar="FILE",
        help="input file to list with its SHA-256 in the provenance (repeatable)",
    )


__all__ = ["register"]
