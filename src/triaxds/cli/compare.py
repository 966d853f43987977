"""The ``compare`` verb: simulated tests against the reference tests of an archive."""

from __future__ import annotations

import pandas as pd
import xarray as xr

from ..calibration import CALIBRATION_FIT
from ..compare import E0_TOL, ComparisonWarning, compare, ranked_table
from ..exceptions import TriaxdsError
from ..io.archive import read_group, to_archive
from ._args import add_verb, number, open_readable, warnings_printed


def register(subparsers) -> None:
    """Add ``compare ARCHIVE [--reference G] [--candidates G1,G2] [--step S] [--e0-tol T]``."""
    p = add_verb(
        subparsers,
        "compare",
        _cmd_compare,
        "compare simulated tests with the reference tests of an archive",
        "Pair the tests of the reference group with those of each candidate group, print a "
        "ranked table and store the comparison in the archive group /comparison.",
    )
    p.add_argument("archive", help="netCDF archive (triaxds)")
    p.add_argument("--reference", default="tests", help="reference tests group (default: tests)")
    p.add_argument(
        "--candidates",
        default=None,
        help="comma-separated candidate groups (default: every group under simulations/ but a calibration's "
        "own fit, simulations/calibration_*)",
    )
    p.add_argument(
        "--step",
        type=number(1e-6, 0.1, lo_open=True),
        default=0.001,
        help="strain step of the common axis (default 0.001)",
    )
    p.add_argument("--e0-tol", type=number(0.0, 1.0), default=E0_TOL, help=f"e0 matching tolerance (default {E0_TOL})")
    p.add_argument("--group", default="comparison", help="group to store the result in (default: comparison)")
    p.add_argument("--force", action="store_true", help="replace a group of another kind at --group")
    p.add_argument("--no-store", action="store_true", help="print only; do not write the archive")


def _cmd_compare(args) -> int:
    tree = open_readable(args.archive)
    ref = read_group(tree, args.reference, name=args.archive)
    groups = _candidate_groups(tree, args.candidates, args.archive)
    cands = _named_by_group(groups, [read_group(tree, g, name=args.archive) for g in groups])
    with warnings_printed(ComparisonWarning):
        comp = compare(ref, *cands, step=args.step, e0_tol=args.e0_tol)
    comp.attrs["reference_group"] = args.reference
    comp.attrs["candidate_groups"] = ",".join(groups)
    table = ranked_table(comp)
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.float_format", "{:.4g}".format):
        print(table.to_string(index=False))
    if not args.no_store:
        to_archive(comp, args.archive, group=args.group, mode="a", force=args.force)
        print(f"stored /{args.group.strip('/')} in {args.archive}")
    return 0


def _candidate_groups(tree, candidates: str | None, archive) -> list[str]:
    """The groups compared with the reference: ``--candidates``, else every group under ``/simulations``
    but a calibration's own fit of the tests it was fitted to (no prediction: named in a printed line)."""
    if candidates:
        groups = [g.strip() for g in candidates.split(",") if g.strip()]
    else:
        try:
            sims = tree["/simulations"]
        except KeyError:
            raise TriaxdsError(f"{archive}: no group 'simulations'; name the candidates with --candidates") from None
        fits: list[str] = []
        groups = []
        for k, node in sims.children.items():
            is_fit = node.attrs.get("triaxds_role") == CALIBRATION_FIT or k.startswith("calibration_")
            (fits if is_fit else groups).append(f"simulations/{k}")
        if fits:
            print(f"left out (a calibration's own fit, not a prediction; name it with --candidates): {', '.join(fits)}")
    if not groups:
        raise TriaxdsError(f"{archive}: no candidate groups")
    return groups


def _named_by_group(groups: list[str], cands: list[xr.Dataset]) -> list[xr.Dataset]:
    """The candidates, each source that stands in several of them (the same model in several groups)
    renamed ``"<source> (<group>)"`` so that the ranked table tells them apart."""
    seen: dict[str, int] = {}
    for c in cands:
        for src in dict.fromkeys(str(x) for x in c["source"].values):
            seen[src] = seen.get(src, 0) + 1
    out = []
    for g, c in zip(groups, cands):
        srcs = [str(x) for x in c["source"].values]
        if any(seen[x] > 1 for x in srcs):
            c = c.assign_coords(source=("test", [f"{x} ({g.strip('/')})" for x in srcs]))
        out.append(c)
    return out


__all__ = ["register"]
