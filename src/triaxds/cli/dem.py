"""The ``dem`` verbs: one DEM test (``dem run``) and a campaign (``dem campaign``) in YADE.

The engine is chosen here (``--yade``) or by ``$TRIAXDS_YADE``, never by the specification file.
"""

from __future__ import annotations

from pathlib import Path

from ..dem import TestSpec, campaign, campaign_specs, failures, run
from ..dem.campaign import DEFAULT_CACHE, archive_groups, estimate_cost, format_cost
from ..dem.spec import ENGINE_ENV
from ..exceptions import DEMError
from ..io.archive import to_archive
from ._args import _add_output, add_verb, number


def _write(ds, path) -> None:
    to_archive(archive_groups(ds), path, mode="w")


def _positive(value: int, name: str) -> int:
    if value < 1:
        raise DEMError(f"--{name}: must be at least 1, got {value}")
    return value


def _cmd_run(args) -> int:
    spec = TestSpec.from_toml(args.spec)
    ds = run(spec, cache_dir=args.cache, yade=args.yade, threads=_positive(args.threads, "threads"))
    _write(ds, args.output)
    qs = "quasi-static" if bool(ds["quasi_static"].item()) else "NOT quasi-static"
    print(
        f"{spec.test_id()}: e0 = {ds.attrs['e0_achieved']:.4f}, mu_ini = {ds.attrs['mu_ini']:.4g}, {qs}, "
        f"{ds.attrs['wall_time_s']:.0f} s -> {args.output}"
    )
    return 0


def _cmd_campaign(args) -> int:
    specs = campaign_specs(args.spec)
    cache = args.cache or DEFAULT_CACHE
    cores = _positive(args.cores_per_worker, "cores-per-worker")
    if args.dry_run:
        print(
            format_cost(
                estimate_cost(
                    specs, workers=_positive(args.workers, "workers"), cores_per_worker=cores, cache_dir=cache
                )
            )
        )
        return 0
    if not args.output:
        raise DEMError("dem campaign: -o/--output is required (or --dry-run)")
    text = Path(args.spec).read_text()
    ds = campaign(
        specs,
        workers=_positive(args.workers, "workers"),
        scheduler=args.scheduler,
        cache_dir=cache,
        attrs={"campaign_spec": text},
        yade=args.yade,
        cores_per_worker=cores,
    )
    _write(ds, args.output)
    failed = failures(ds)
    flagged = int((~ds["quasi_static"].values.astype(bool)).sum()) if "quasi_static" in ds else 0
    print(f"{ds.sizes['test']} runs -> {args.output}; {len(failed)} failed; {flagged} not quasi-static")
    for k, v in failed.items():
        print(f"  {k}: {v.splitlines()[0]}")
    return 1 if failed else 0


def register(subparsers) -> None:
    """Add ``dem run SPEC`` and ``dem campaign SPEC``."""
    p = add_verb(subparsers, "dem", None, "DEM triaxial tests in YADE (single runs and campaigns)")
    sub = p.add_subparsers(dest="dem_command", metavar="VERB")
    yade_help = f"DEM engine to run (default ${ENGINE_ENV}, else yade on the PATH; never taken from the TOML)"
    r = add_verb(sub, "run", _cmd_run, "run one DEM test from a TestSpec TOML")
    r.add_argument("spec", help="TOML file with a [test] table of TestSpec fields (at least Cu, n_particles)")
    _add_output(r, "output archive (.nc)")
    r.add_argument("--cache", default=None, help="folder keeping the prepared specimen")
    r.add_argument("--yade", default=None, metavar="PROGRAM", help=yade_help)
    r.add_argument("--threads", type=int, default=1, help="YADE threads (yade -jN, default 1)")
    c = add_verb(sub, "campaign", _cmd_campaign, "run a campaign TOML on dask.distributed (resumable)")
    c.add_argument("spec", help="campaign TOML ([defaults], [[grading]], [[extra]])")
    _add_output(c, "output archive (.nc); not needed with --dry-run", required=False)
    c.add_argument("--dry-run", action="store_true", help="print the cost estimate (core-hours, wall time) and stop")
    c.add_argument("--workers", type=number(1, 4096, integer=True), default=2, help="LocalCluster workers (default 2)")
    c.add_argument(
        "--cores-per-worker",
        type=int,
        default=1,
        help="cores of each worker (dask resource 'cores'); specimens of 10,000 spheres or more run "
        "with that many YADE threads (default 1)",
    )
    c.add_argument(
        "--scheduler",
        default=None,
        help="address of an existing dask scheduler (start its workers with --nthreads 1 --resources cores=N)",
    )
    c.add_argument(
        "--cache", default=None, help=f"run cache folder, may be on a shared filesystem (default {DEFAULT_CACHE})"
    )
    c.add_argument("--yade", default=None, metavar="PROGRAM", help=yade_help)


__all__ = ["register"]
