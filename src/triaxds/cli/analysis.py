"""Verbs of the critical-state analysis: ``critical-state`` and ``fit-csl``."""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from .. import blocks, schema
from ..critical_state import (
    CSL_FIT_GROUPS,
    DEFAULT_MAX_CHANGE,
    DEFAULT_WINDOW,
    critical_state_table,
    extract_critical_state,
    fit_csl_all,
    xi_argument,
)
from ..equations import XI_PAPER
from ..io.archive import printable, read_group, to_archive
from ..provenance import derived_from
from ._args import add_verb, number, open_readable

#: the stationarity limits of ``critical-state``: (key of DEFAULT_MAX_CHANGE, metavar, what changes by it)
MAX_DELTA_OPTIONS = (
    ("e", "DE", "largest change of the void ratio over the window"),
    ("eta", "DETA", "largest change of q/p' over the window"),
    ("q", "DQ", "largest change of q over the window, as a fraction of p'_cs"),
    ("p", "DP", "largest change of p' over the window, as a fraction of p'_cs"),
)


def _cmd_critical_state(args) -> int:
    limits = {"window": args.window}
    limits.update({f"max_delta_{k}": getattr(args, f"max_delta_{k}") for k, _, _ in MAX_DELTA_OPTIONS})
    # the tests are read lazily and analysed block by block (each test's critical state is its own), so that
    # memory does not grow with the archive; open_archive validates each block as it is read
    tree = open_readable(args.archive, chunks={})
    try:
        ds = read_group(tree, args.group, name=args.archive)
        samples = [str(v) for v in ds.data_vars if ds[v].dims == (schema.TEST_DIM, schema.STEP_DIM)]
        parts = [extract_critical_state(block, **limits) for block in blocks.iter_test_blocks(ds, samples)]
        if not parts:  # no tests: the analysis says what is missing
            parts.append(extract_critical_state(ds.load(), **limits))
        cs = parts[0] if len(parts) == 1 else xr.concat(parts, dim=schema.TEST_DIM, combine_attrs="override")
        cs = derived_from(cs, args.group, ds)
    finally:
        tree.close()
    cs.attrs["source_group"] = "/" + args.group.strip("/")
    to_archive(cs, args.archive, group="critical_state")
    # names come from files: a control character in one is shown escaped, never sent to the terminal
    print("\n".join(printable(line) for line in critical_state_table(cs).splitlines()))
    n_ok = int(cs["at_critical_state"].sum())
    print(
        f"\nlimits over the final {cs.attrs['window']:g} of axial strain: e changes by <= {cs.attrs['max_delta_e']:g}, "
        f"q/p' by <= {cs.attrs['max_delta_eta']:g}, q and p' by <= {cs.attrs['max_delta_q']:g} and "
        f"{cs.attrs['max_delta_p']:g} of p'"
    )
    print(f"{n_ok} of {cs.sizes[schema.TEST_DIM]} test(s) at critical state; written to {args.archive}:/critical_state")
    return 0


def _cmd_fit_csl(args) -> int:
    xi = xi_argument(args.xi, name="--xi")  # checked before any file is read
    cs = read_group(args.archive, "critical_state", hint=" (run 'triaxds critical-state' first)")
    fits = fit_csl_all(cs, xi=xi, include_all=args.include_all)
    groups = {g: derived_from(ds, "critical_state", cs) for g, ds in fits.groups().items()}
    # the whole family is replaced: a fit these critical states no longer give does not stay beside the new
    to_archive(groups, args.archive, drop=[g for g in CSL_FIT_GROUPS if g not in groups])
    print(fits.table())
    if fits.comparison is not None:
        cmp = fits.comparison
        for mat in cmp["material"].values:
            print(
                f"  {mat!s:<14} max |e_c joint - e_c two-stage| over the data = "
                f"{float(cmp['e_c_max_abs_difference'].sel(material=mat)):.4f}"
            )
    written = ", ".join("/" + g for g in groups)
    recorded = [
        k for k in ("grading_law", "csl_joint") if k in fits.notes and k not in {g.split("/")[-1] for g in groups}
    ]
    print(
        f"\nwritten to {args.archive}: {written}"
        + (f" (Eq. 4 not determined: recorded in /fits/csl attributes {', '.join(recorded)})" if recorded else "")
    )
    return 0


def register(subparsers) -> None:
    """Add ``critical-state ARCHIVE`` and ``fit-csl ARCHIVE``."""
    p = add_verb(
        subparsers,
        "critical-state",
        _cmd_critical_state,
        "extract the critical state of every test into /critical_state",
        "Average the final window of axial strain of every test, test its "
        "stationarity, write the group /critical_state and print a table.",
    )
    p.add_argument("archive", type=Path)
    p.add_argument(
        "--window",
        type=number(0.0, 1.0, lo_open=True),
        default=DEFAULT_WINDOW,
        help="final window of axial strain (default 0.05, the paper's 5 %%)",
    )
    p.add_argument("--group", default="tests", help="tests group to analyse (default tests)")
    for key, metavar, what in MAX_DELTA_OPTIONS:
        p.add_argument(
            f"--max-delta-{key}",
            type=number(0.0, 10.0),
            metavar=metavar,
            help=f"{what} (default {DEFAULT_MAX_CHANGE[key]:g})",
        )
    p = add_verb(
        subparsers,
        "fit-csl",
        _cmd_fit_csl,
        "fit M, Eq. 3 per grading, Eq. 4 and the joint fit to /critical_state",
        "Fit q = M p', Eq. 3 per material and grading, and, where the gradings "
        "determine it, Eq. 4 (two-stage) and the joint Eq. 3+4 fit; write /fits/M, "
        "/fits/csl (with why Eq. 4 is not determined, for one grading), "
        "/fits/grading_law, /fits/csl_joint and print the parameters; a parameter "
        "the data do not determine is printed as such.",
    )
    p.add_argument("archive", type=Path)
    p.add_argument("--xi", default=str(XI_PAPER), help="CSL exponent: a number (default 0.9) or 'fit'")
    p.add_argument("--include-all", action="store_true", help="use tests not flagged at critical state too")


__all__ = ["MAX_DELTA_OPTIONS", "register"]
