"""DEM campaigns on dask.distributed with a resumable cache, cost estimates, and the shipped campaigns.

``campaign(specs)`` prepares each distinct specimen once (tests that differ only in confinement or
shearing share it, as in the paper), runs the tests on a dask cluster (a LocalCluster by default, or
an existing scheduler address), shows a tqdm progress bar, keeps every finished run in
``cache_dir/runs/<cache_key>.nc`` and reports failed runs without losing the others.  The result is one
schema dataset.

At scale (the paper's programme, tens of core-hours): the cache folder may sit on a filesystem shared by
the workers of several machines (preparations and runs appear there by atomic renames, paths are
resolved against the folder, temporary folders carry host and pid); a run of ``threads`` YADE threads
(``yade -jN``, :func:`threads_for`) asks its worker for ``threads`` units of the dask resource
``cores`` (start workers with ``dask worker SCHEDULER --nthreads 1 --resources cores=N``); a worker that
is lost takes its engine with it (parent-death signal) and dask runs its tasks on another worker; a
campaign that is stopped resumes from the cache.  :func:`estimate_cost` gives the cost before anything
runs.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from .._optional import require
from ..exceptions import DEFAULT_ERRORS, DEMError, Errors, check_errors
from ..io.archive import file_groups, open_tests
from ..io.atomic import atomic_path
from ..schema import combine as schema_combine
from . import quasistatic
from .runner import engine, finish, prepare, run
from .spec import TestSpec

DEFAULT_CACHE = Path(os.environ.get("TRIAXDS_DEM_CACHE", str(Path.home() / ".cache" / "triaxds" / "dem")))
#: seconds to reach a given dask scheduler before the campaign gives up with a DEMError
SCHEDULER_TIMEOUT_S = 30
#: specimens from this many spheres on run with several YADE threads (below it one thread per run is
#: the better use of a core: the collider and the Python recorder do not scale)
PARALLEL_MIN_SPHERES = 10_000
#: engine throughput of the cost estimate [sphere-iterations per CPU-second of one engine thread]:
#: YADE 2023.02a on the 2-core build machine, medians of the engine CPU times of the quasi-static
#: campaign's runs and preparations (docs/dem.md, section 6).  The cost of an iteration follows the
#: contacts, not the spheres: Table 1's specimens (d_max/d_min up to 3.7) carry about two contacts per
#: sphere, the d_max/6 truncated wide gradings a majority of contact-free fines, so a sphere-iteration of
#: a narrow grading costs about four times one of a wide grading
THROUGHPUT = {"narrow": {"test": 3.3e5, "preparation": 5.7e5}, "wide": {"test": 1.3e6, "preparation": 2.1e6}}
#: d_max/d_min above which a grading counts as wide for :data:`THROUGHPUT` (between the measured 2.5 of
#: Cu 1.6 and 6 of the truncated Cu 3.6 and 6.0)
WIDE_RATIO = 4.0
#: iterations of one mu_ini trial of the preparation (15-27 k in the quasi-static campaign, median 18 k),
#: of the generation before the trials (about 4 k), the trials a calibrated e0 takes (1-4, median 3), and
#: of a consolidation to the confinement (0.6-15 k, mean 3 k)
PREP_TRIAL_ITERATIONS = 18_000
GENERATION_ITERATIONS = 4_000
CALIBRATION_TRIALS = 3
CONSOLIDATION_ITERATIONS = 3_000
#: time step of an 8 mm sphere of density 2,630 kg/m^3 with the Table 2 contact stiffness and a safety
#: coefficient of 0.8 (GlobalStiffnessTimeStepper, shipped campaigns); dt scales as sqrt(lightest mass)
DT_8MM = 1.1e-6


# ------------------------------------------------------------------------------ worker functions
def _prep_task(spec_dict: dict, cache_dir: str, yade: str, threads: int = 1) -> dict:
    spec = TestSpec.from_dict(spec_dict)
    return prepare(spec, cache_dir, timeout_s=spec.timeout_s, yade=yade, threads=threads)


def run_cached(spec: TestSpec, cache_dir, *, yade: str | None = None, threads: int = 1) -> Path:
    """Run one test, or take it from ``cache_dir/runs/<cache_key>.nc``; return the path of the run file."""
    out = Path(cache_dir) / "runs" / f"{spec.cache_key()}.nc"
    if out.exists():
        return out
    ds = run(spec, cache_dir=cache_dir, yade=yade, threads=threads)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")
    return out


def _run_task(spec_dict: dict, cache_dir: str, yade: str, threads: int = 1, _prep=None) -> str:
    return str(run_cached(TestSpec.from_dict(spec_dict), cache_dir, yade=yade, threads=threads))


def read_run(path) -> xr.Dataset:
    """One cached run file, loaded into memory."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def combine(datasets, attrs=None) -> xr.Dataset:
    """One schema dataset from several runs (:func:`triaxds.schema.combine`), with the campaign attributes;
    the quasi-static flags are evaluated again from the records with the current criteria
    (:func:`triaxds.dem.quasistatic.flag_tests`)."""
    ds = schema_combine(datasets)
    ds.attrs = {"schema": ds.attrs.get("schema"), "Conventions": ds.attrs.get("Conventions"), **dict(attrs or {})}
    if "sigma_contact_axial" in ds:
        ds = quasistatic.flag_tests(ds)
    return finish(ds)


def _spec_order(spec: TestSpec) -> float:
    # the longest runs first (low confinement, wide gradings, many spheres): shortest makespan
    return estimate(spec)["core_s_test"]


def threads_for(spec: TestSpec, cores: int) -> int:
    """YADE threads of a run on a worker with ``cores`` cores: 1 below :data:`PARALLEL_MIN_SPHERES`."""
    return 1 if spec.n_particles < PARALLEL_MIN_SPHERES else max(1, int(cores))


# ------------------------------------------------------------------------------ cost
def throughput(spec: TestSpec, phase: str = "test") -> float:
    """Engine throughput [sphere-iterations per CPU-second] of ``spec``'s ``phase`` ("test" or
    "preparation"): :data:`THROUGHPUT` of its grading's width class (:data:`WIDE_RATIO`)."""
    g = spec.grading_summary()
    width = "wide" if g["d_max"] / g["d_min"] > WIDE_RATIO else "narrow"
    return THROUGHPUT[width][phase]


def estimate(spec: TestSpec) -> dict:
    """Estimated engine iterations and cost of one test (its preparation counted separately).

    Shearing: eps_max / (rate dt), with rate = min(strain_rate, I_max sqrt(p / rho) / d50) and
    dt = DT_8MM sqrt(m_light / m_8mm) (m_light: the lightest, possibly mass-scaled, sphere; Table 2
    stiffness); consolidation, generation and each mu_ini trial from the quasi-static campaign.  Cost =
    iterations x spheres / :func:`throughput`.  On the machine that measured THROUGHPUT it is within a
    factor of three of every shipped run's and preparation's engine CPU time, and within 40 % in the
    median (a test): within a class the throughput still varies (wide gradings at 2,500 kPa run at half
    the speed of their 500 and 1,000 kPa runs), and so does the number of mu_ini trials (1-4).  On
    another machine scale it by the ratio of the two machines' single-core speeds.

    Returns
    -------
    dict
        ``dt`` [s], ``strain_rate`` [1/s], ``iterations_shear``, ``iterations_test``,
        ``iterations_preparation``, ``core_s_test``, ``core_s_preparation`` [core-seconds].
    """
    g = spec.grading_summary()
    d_light = max(g["d_min"], spec.mass_scaling_d)  # a mass-scaled fine weighs as a mass_scaling_d sphere
    m_ratio = spec.density * d_light**3 / (2630.0 * 0.008**3)
    dt = DT_8MM * math.sqrt(m_ratio * 1.5e8 / spec.kn) * (spec.timestep_safety / 0.8)
    cap = spec.inertial_number_max * math.sqrt(spec.confinement * 1e3 / g["rho_eff"]) / g["d50"]
    rate = cap if spec.strain_rate is None else min(spec.strain_rate, cap)
    shear = spec.eps_max / (rate * dt)
    test_its = shear + CONSOLIDATION_ITERATIONS
    trials = 1 if spec.e0 is None else min(spec.max_calibration_trials, CALIBRATION_TRIALS)
    prep_its = GENERATION_ITERATIONS + trials * PREP_TRIAL_ITERATIONS
    n = spec.n_particles
    return {
        "dt": dt,
        "strain_rate": rate,
        "iterations_shear": shear,
        "iterations_test": test_its,
        "iterations_preparation": prep_its,
        "core_s_test": test_its * n / throughput(spec, "test"),
        "core_s_preparation": prep_its * n / throughput(spec, "preparation"),
    }


def estimate_cost(specs, *, workers: int = 2, cores_per_worker: int = 1, cache_dir=None) -> dict:
    """Cost of a campaign before it runs: core-hours and wall time on ``workers`` workers.

    Preparations are counted once per preparation key; runs already in ``cache_dir`` cost nothing.
    The wall time is the larger of (total core-seconds / cores) and the longest single run.

    Returns
    -------
    dict
        ``rows`` (one per test: test_id, spheres, threads, iterations, core_s, cached), ``core_hours``,
        ``core_hours_done`` (in the cache), ``wall_hours``, ``cores``.
    """
    rows, seen = [], set()
    total = done = longest = 0.0
    cache = Path(cache_dir) if cache_dir else None
    for s in specs:
        est = estimate(s)
        cost = est["core_s_test"]
        pk = s.preparation_key()
        if pk not in seen:
            seen.add(pk)
            cost += est["core_s_preparation"]
        cached = bool(cache and (cache / "runs" / f"{s.cache_key()}.nc").exists())
        threads = threads_for(s, cores_per_worker)
        rows.append(
            {
                "test_id": s.test_id(),
                "n_particles": s.n_particles,
                "threads": threads,
                "iterations": est["iterations_test"],
                "core_s": cost,
                "cached": cached,
            }
        )
        if cached:
            done += cost
        else:
            total += cost
            longest = max(longest, cost / threads)
    cores = max(1, workers * cores_per_worker)
    return {
        "rows": rows,
        "core_hours": total / 3600.0,
        "core_hours_done": done / 3600.0,
        "wall_hours": max(total / cores, longest) / 3600.0,
        "cores": cores,
    }


def format_cost(cost: dict) -> str:
    """The cost estimate as a text table (what ``triaxds dem campaign --dry-run`` prints)."""
    lines = [f"{'test':<28} {'spheres':>8} {'threads':>7} {'iterations':>11} {'core-h':>7}  cached"]
    for r in cost["rows"]:
        lines.append(
            f"{r['test_id']:<28} {r['n_particles']:>8d} {r['threads']:>7d} {r['iterations']:>11.3g} "
            f"{r['core_s'] / 3600.0:>7.2f}  {'yes' if r['cached'] else ''}"
        )
    lines.append(
        f"total to run: {cost['core_hours']:.1f} core-hours (+{cost['core_hours_done']:.1f} in the cache); "
        f"about {cost['wall_hours']:.1f} h on {cost['cores']} idle cores (engine throughput of the "
        f"build machine: {THROUGHPUT['narrow']['test']:.2g} sphere-iterations per core-second for narrow "
        f"gradings, {THROUGHPUT['wide']['test']:.2g} for wide ones; within a factor of 3 per run)"
    )
    return "\n".join(lines)


# ------------------------------------------------------------------------------ campaign
#: attributes of every run kept in the campaign's ``runs`` attribute (timings, iterations, what the
#: preparation reached)
RUN_ATTRS = (
    "wall_time_s",
    "wall_time_test_s",
    "wall_time_preparation_s",
    "cpu_time_test_s",
    "cpu_time_preparation_s",
    "iterations_test",
    "iterations_preparation",
    "strain_rate",
    "inertial_number_max_recorded",
    "e0_achieved",
    "mu_ini",
)


def campaign(
    specs,
    workers: int = 2,
    scheduler: str | None = None,
    cache_dir=None,
    *,
    progress: bool = True,
    attrs=None,
    raise_on_failure: bool | None = None,
    order: str = "given",
    yade: str | None = None,
    cores_per_worker: int = 1,
    errors: Errors = DEFAULT_ERRORS,
):
    """Run many TestSpecs on dask.distributed; return one combined schema dataset.

    Parameters
    ----------
    specs : TestSpecs (e.g. :func:`campaign_specs`)
    workers : LocalCluster workers (when no ``scheduler`` is given)
    scheduler : address of an existing dask scheduler (its workers need the cache folder and YADE)
    cache_dir : run cache (default ``$TRIAXDS_DEM_CACHE`` or ``~/.cache/triaxds/dem``), keyed by
        :meth:`TestSpec.cache_key`; a campaign resumes from it
    yade : the DEM engine (default ``$TRIAXDS_YADE``, else ``yade`` on the PATH); resolved here and
        passed to every task, so every worker runs the engine the caller chose
    cores_per_worker : cores of each LocalCluster worker (dask resource ``cores``); runs of large
        specimens use them as YADE threads (:func:`threads_for`)
    order : "given" runs the specs in the given priority order (as :func:`campaign_specs` returns
        them); "cost" runs the longest first
    errors : "flag" (default): failed runs are reported (stderr, and ``ds.attrs["failures"]``: JSON
        test_id -> error message, see :func:`failures`) without losing the others; "raise": a failed run
        raises DEMError (after every run has finished, so the cache keeps the others)
    raise_on_failure : deprecated spelling of ``errors`` (True: "raise", False: "flag"), with a
        DeprecationWarning

    A campaign in which every run failed raises DEMError whatever ``errors`` says: there is no dataset.
    """
    errors = _errors_of(errors, raise_on_failure)
    dd = require("dask.distributed", "a DEM campaign")
    specs = list(specs)
    if not specs:
        raise DEMError("campaign: no test specifications")
    exe = engine(yade)
    cache = Path(cache_dir or DEFAULT_CACHE)
    cache.mkdir(parents=True, exist_ok=True)
    ids = [s.test_id() for s in specs]
    if len(set(ids)) != len(ids):
        raise DEMError("campaign: two specifications give the same test_id (Cu, confinement, seed)")
    t0 = time.time()
    ordered = specs if order == "given" else sorted(specs, key=_spec_order, reverse=True)
    paths, todo = _cached_runs(ordered, cache)
    client, cluster = _connect(dd, scheduler, workers, cores_per_worker)
    try:
        futs = _submit_runs(client, todo, cache, exe)
        failed = _gather_runs(dd.as_completed, futs, paths, total=len(specs), progress=progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if errors == "raise" and failed:
        raise DEMError("campaign: failed runs: " + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    done = [paths[s.test_id()] for s in specs if s.test_id() in paths]
    if not done:
        raise DEMError("campaign: every run failed: " + "; ".join(f"{k}: {v[:300]}" for k, v in failed.items()))
    dsets = [read_run(p) for p in done]
    return combine(dsets, attrs=_campaign_attrs(dsets, failed, attrs, time.time() - t0))


def _errors_of(errors, raise_on_failure: bool | None) -> Errors:
    """``errors`` of :func:`campaign` validated; the deprecated ``raise_on_failure`` (when given) sets it."""
    if raise_on_failure is not None:
        warnings.warn(
            "campaign(raise_on_failure=...) is deprecated: use errors='raise' or errors='flag'",
            DeprecationWarning,
            stacklevel=3,
        )
        return "raise" if raise_on_failure else "flag"
    return check_errors(errors, "campaign", DEMError)


def _connect(dd, scheduler: str | None, workers: int, cores_per_worker: int, error: type[Exception] = DEMError):
    """``(client, cluster)``: a client of the scheduler at ``scheduler``, or of a new LocalCluster of
    ``workers`` one-thread processes each declaring ``cores_per_worker`` units of the resource ``cores``
    (cluster None when the scheduler was given); a scheduler not reached raises ``error``."""
    if scheduler:
        try:
            return dd.Client(scheduler, timeout=SCHEDULER_TIMEOUT_S), None
        except (ValueError, OSError, TimeoutError) as exc:  # a malformed address, or no scheduler there
            raise error(f"--scheduler {scheduler!r}: no dask scheduler reached ({exc})") from None
    cluster = dd.LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        resources={"cores": max(1, int(cores_per_worker))},
    )
    return dd.Client(cluster), cluster


def _worker_cores(client) -> tuple[bool, int]:
    """``(use_resources, cores)``: whether every worker declares the resource ``cores`` and the fewest it
    declares (1 when not all do)."""
    # resource restrictions only where every worker declares its cores (a task asking for a resource no
    # worker has would wait for ever)
    have = [w.get("resources", {}).get("cores", 0) for w in client.scheduler_info().get("workers", {}).values()]
    use_resources = bool(have) and all(h > 0 for h in have)
    return use_resources, int(min(have)) if use_resources else 1


def _cached_runs(specs: list[TestSpec], cache: Path) -> tuple[dict[str, str], list[TestSpec]]:
    """``(paths, todo)``: the run files already in the cache by test_id, and the specs still to run (in
    their order)."""
    paths: dict[str, str] = {}
    todo = []
    for s in specs:
        p = cache / "runs" / f"{s.cache_key()}.nc"
        if p.exists():
            paths[s.test_id()] = str(p)
        else:
            todo.append(s)
    return paths, todo


def _submit_runs(client, todo: list[TestSpec], cache: Path, exe: str) -> dict:
    """Submit one preparation per preparation key and every run after its preparation; returns
    ``{future key: (future, spec)}`` of the runs.  Earlier specs get the higher priority, a preparation
    just above its first run."""
    use_resources, cores = _worker_cores(client)
    preps: dict = {}
    futs = {}
    for k, s in enumerate(todo):
        pk = s.preparation_key()
        th = threads_for(s, cores)
        res = {"resources": {"cores": th}} if use_resources else {}
        if pk not in preps:
            preps[pk] = client.submit(
                _prep_task,
                s.to_dict(),
                str(cache),
                exe,
                th,
                key=f"prep-{pk}",
                priority=2 * (len(todo) - k) + 1,
                pure=False,
                **res,
            )
        f = client.submit(
            _run_task,
            s.to_dict(),
            str(cache),
            exe,
            th,
            preps[pk],
            key=f"run-{s.cache_key()}",
            priority=2 * (len(todo) - k),
            pure=False,
            **res,
        )
        futs[f.key] = (f, s)
    return futs


def _gather_runs(as_completed, futs: dict, paths: dict[str, str], *, total: int, progress: bool) -> dict[str, str]:
    """Wait for the runs as they complete, adding each finished run file to ``paths`` (by test_id) and
    returning the failed ones (test_id -> ``"Error: message"``, each also written to stderr)."""
    failed: dict[str, str] = {}
    bar = tqdm(total=total, initial=len(paths), desc="DEM campaign", unit="run", disable=not progress)
    for f in as_completed([f for f, _ in futs.values()]):
        s = futs[f.key][1]
        if f.status == "finished":
            paths[s.test_id()] = f.result()
        else:
            exc = f.exception()
            failed[s.test_id()] = f"{type(exc).__name__}: {exc}"
            tqdm.write(f"DEM run {s.test_id()} failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        bar.update(1)
    bar.close()
    return failed


def _campaign_attrs(dsets: list[xr.Dataset], failed: dict[str, str], attrs, wall_time_s: float) -> dict:
    """The attributes of a campaign dataset: the caller's ``attrs``, then the engine, counts, failures and
    each run's :data:`RUN_ATTRS` (JSON), and the campaign's wall time [s]."""
    info = dict(attrs or {})
    info.update(
        {
            "title": "triaxds DEM campaign (YADE): drained triaxial tests on Talbot-graded spheres",
            "source_detail": "triaxds.dem.campaign",
            "engine_version": dsets[0].attrs.get("engine_version", "YADE"),
            "n_runs": len(dsets),
            "n_failed": len(failed),
            "failures": json.dumps(failed),
            "campaign_wall_time_s": wall_time_s,
            "runs": json.dumps(
                [{k: d.attrs.get(k) for k in RUN_ATTRS} | {"test_id": str(d["test_id"].values[0])} for d in dsets],
                default=float,
            ),
        }
    )
    return info


def failures(ds: xr.Dataset) -> dict:
    """The failed runs of a campaign dataset: test_id -> error message."""
    return json.loads(ds.attrs.get("failures", "{}"))


# ------------------------------------------------------------------------------ shipped data
def campaign_spec_path() -> Path:
    return Path(str(resources.files("triaxds") / "data" / "dem_campaign.toml"))


#: archive group of the periodic-cell tests of a campaign that also has wall-bounded ones (their void
#: ratios are not comparable: no wall layers)
PERIODIC_GROUP = "tests_periodic"


def archive_groups(ds: xr.Dataset) -> dict:
    """Archive groups of a campaign: wall-bounded tests in ``tests``, periodic-cell tests in
    ``tests_periodic`` (:data:`PERIODIC_GROUP`); a campaign of one boundary only goes to ``tests``."""
    if "boundary" not in ds.coords:
        return {"tests": ds}
    b = np.asarray(ds["boundary"].values, str)
    if np.unique(b).size < 2:
        return {"tests": ds}
    return {
        "tests": ds.isel(test=np.flatnonzero(b != "periodic")),
        PERIODIC_GROUP: ds.isel(test=np.flatnonzero(b == "periodic")),
    }


def load_campaign(boundary: str = "walls") -> xr.Dataset:
    """The shipped DEM campaign (``triaxds/data/dem_campaign.nc``), a schema dataset.

    ``boundary="walls"`` (default): the paper's wall-bounded tests (group ``tests``); ``"periodic"``: the
    periodic-cell check (group ``tests_periodic``).
    """
    p = Path(str(resources.files("triaxds") / "data" / "dem_campaign.nc"))
    if not p.exists():
        raise DEMError(
            f"{p}: the shipped DEM campaign is missing (regenerate it with "
            f"`triaxds dem campaign {campaign_spec_path()} -o {p}`)"
        )
    if boundary not in ("walls", "periodic"):
        raise DEMError(f"load_campaign: boundary is 'walls' or 'periodic', not {boundary!r}")
    group = "tests" if boundary == "walls" else PERIODIC_GROUP
    if group not in [g.strip("/") for g in file_groups(p)]:
        raise DEMError(
            f"{p}: the shipped DEM campaign has no {boundary} tests (group '{group}'; its spec "
            f"{campaign_spec_path().name} names none)"
        )
    return open_tests(p, group=group)


def full_campaign_spec_path() -> Path:
    """The whole quasi-static regeneration campaign (7 gradings x 4 confinements and the checks, about 4
    core-hours) of which the shipped campaign (:func:`campaign_spec_path`) is the part that was run."""
    return Path(str(resources.files("triaxds") / "data" / "dem_campaign_full.toml"))


def paper_programme_path() -> Path:
    """The paper's whole DEM programme as a campaign TOML (Table 1 specimens; tens of core-hours)."""
    return Path(str(resources.files("triaxds") / "data" / "dem_paper_programme.toml"))


__all__ = [
    "PERIODIC_GROUP",
    "archive_groups",
    "campaign",
    "campaign_spec_path",
    "combine",
    "estimate",
    "estimate_cost",
    "failures",
    "format_cost",
    "full_campaign_spec_path",
    "load_campaign",
    "paper_programme_path",
    "read_run",
    "run_cached",
    "threads_for",
    "throughput",
]
