"""Verbs of the critical-state analysis: ``critical-state`` and ``fit-csl``."""

from __future__ import annotations

from pathlib import Path

from .. import schema
from ..critical_state import DEFAULT_WINDOW
from ..equations import XI_PAPER
from ..exceptions import FitError


def _cmd_critical_state(args) -> int:
    import xarray as xr

    from ..critical_state import critical_state_table, extract_critical_state
    from ..figures.base import iter_test_blocks, open_for_blocks
    from ..io.archive import read_group, to_archive

    # the tests are read lazily and analysed block by block (each test's critical state is its own), so that
    # memory does not grow with the archive; each block is validated against the schema
    tree = open_for_blocks(args.archive, validate=False)
    try:
        ds = read_group(tree, args.group, name=args.archive)
        where = f"{args.archive}:/{args.group.strip('/')}"
        samples = [v for v in ds.data_vars if ds[v].dims == (schema.TEST_DIM, schema.STEP_DIM)]
        parts = []
        for block in iter_test_blocks(ds, samples):
            block = schema.validate(block.assign_attrs(ds.attrs), source=where)
            parts.append(extract_critical_state(block, window=args.window))
        if not parts:  # no tests: the analysis says what is missing
            parts.append(extract_critical_state(ds.load(), window=args.window))
    finally:
        tree.close()
    cs = parts[0] if len(parts) == 1 else xr.concat(parts, dim=schema.TEST_DIM, combine_attrs="override")
    cs.attrs["source_group"] = "/" + args.group.strip("/")
    to_archive(cs, args.archive, group="critical_state")
    print(critical_state_table(cs))
    n_ok = int(cs["at_critical_state"].sum())
    print(f"\n{n_ok} of {cs.sizes[schema.TEST_DIM]} test(s) at critical state; written to {args.archive}:/critical_state")
    return 0


def _parse_xi(text: str):
    if text.strip().lower() == "fit":
        return None
    try:
        v = float(text)
    except ValueError:
        raise FitError(f"--xi must be a number or 'fit', got {text!r}") from None
    if not v > 0:
        raise FitError(f"--xi must be positive, got {v}")
    return v


def _cmd_fit_csl(args) -> int:
    from ..critical_state import compare_csl_routes, fit_csl, fit_csl_joint, fit_grading_law, fit_M, parameter_table
    from ..io.archive import read_group, to_archive

    cs = read_group(args.archive, "critical_state", hint=" (run 'triaxds critical-state' first)")
    xi = _parse_xi(args.xi)
    m = fit_M(cs, include_all=args.include_all)
    csl = fit_csl(cs, xi=xi, include_all=args.include_all, errors="skip")
    law = fit_grading_law(csl)
    joint = fit_csl_joint(cs, xi=xi, include_all=args.include_all)
    cmp = compare_csl_routes(law, joint)
    to_archive({"fits/M": m.dataset, "fits/csl": csl.dataset, "fits/grading_law": law.dataset,
                "fits/csl_joint": joint.dataset, "fits/csl_comparison": cmp}, args.archive)
    print(parameter_table(m, csl, law, joint))
    for mat in cmp["material"].values:
        print(f"  {str(mat):<14} max |e_c joint - e_c two-stage| over the data = "
              f"{float(cmp['e_c_max_abs_difference'].sel(material=mat)):.4f}")
    print(f"\nwritten to {args.archive}: /fits/M, /fits/csl, /fits/grading_law, /fits/csl_joint, /fits/csl_comparison")
    return 0


def register(subparsers) -> None:
    """Add ``critical-state ARCHIVE`` and ``fit-csl ARCHIVE``."""
    p = subparsers.add_parser("critical-state", help="extract the critical state of every test into /critical_state",
                              description="Average the final window of axial strain of every test, test its "
                                          "stationarity, write the group /critical_state and print a table.")
    p.add_argument("archive", type=Path)
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW,
                   help="final window of axial strain (default 0.05, the paper's 5 %%)")
    p.add_argument("--group", default="tests", help="tests group to analyse (default tests)")
    p.set_defaults(func=_cmd_critical_state)
    p = subparsers.add_parser("fit-csl", help="fit M, Eq. 3 per grading, Eq. 4 and the joint fit to /critical_state",
                              description="Fit q = M p', Eq. 3 per material and grading, Eq. 4 (two-stage) and the "
                                          "joint Eq. 3+4 fit; write /fits/M, /fits/csl, /fits/grading_law, "
                                          "/fits/csl_joint and print the parameters.")
    p.add_argument("archive", type=Path)
    p.add_argument("--xi", default=str(XI_PAPER), help="CSL exponent: a number (default 0.9) or 'fit'")
    p.add_argument("--include-all", action="store_true", help="use tests not flagged at critical state too")
    p.set_defaults(func=_cmd_fit_csl)
