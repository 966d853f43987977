"""The ``reproduce`` verb: the paper end to end on the shipped data (what ``make demo`` runs)."""

from __future__ import annotations

from ._args import add_verb, number


def register(subparsers) -> None:
    """Add ``reproduce --out DIR``."""
    p = add_verb(
        subparsers,
        "reproduce",
        _cmd_reproduce,
        "the paper end to end on the shipped data (what `make demo` runs)",
        "Reproduce the paper's workflow on the data shipped with triaxds: DEM critical states "
        "and CSL fits, Model-Cu calibration and prediction, the glass-bead and Hostun programmes, "
        "Model-Ig vs Model-Cu; writes DIR/archive.nc, DIR/report.html, DIR/figures/.\n\n"
        "example: triaxds reproduce --out demo_output",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--run-dem", action="store_true", help="rerun the DEM campaign first (hours)")
    p.add_argument(
        "--workers", type=number(1, 4096, integer=True), default=None, help="dask workers of the DEM campaign"
    )
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="dask scheduler of the DEM campaign")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _cmd_reproduce(args) -> int:
    from .. import reproduce as workflow  # the figures and the report (matplotlib): loaded for this verb only

    out = workflow.reproduce(
        args.out, run_dem=args.run_dem, workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress
    )
    print(out.table())
    print("\nwritten: " + ", ".join(str(f) for f in out.files))
    return 0


__all__ = ["register"]
