"""DEM campaigns on dask.distributed with a resumable cache, and the shipped campaign.

``campaign(specs)`` prepares each distinct specimen once (tests that differ only in confinement or
shearing share it, as in the paper), runs the tests on a dask cluster (a LocalCluster by default, or
an existing scheduler address), shows a tqdm progress bar, keeps every finished run in
``cache_dir/runs/<cache_key>.nc`` (an interrupted campaign resumes from there) and reports failed runs
without losing the others.  The result is one schema dataset.
"""

from __future__ import annotations

import json
import os
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr

from ..exceptions import DEMError
from ..io.atomic import atomic_path
from ..schema import combine as schema_combine
from .runner import finish, prepare, run
from .spec import TestSpec

DEFAULT_CACHE = Path(os.environ.get("TRIAXDS_DEM_CACHE", str(Path.home() / ".cache" / "triaxds" / "dem")))


# ------------------------------------------------------------------------------ worker functions
def _prep_task(spec_dict: dict, cache_dir: str) -> dict:
    spec = TestSpec.from_dict(spec_dict)
    return prepare(spec, cache_dir, timeout_s=spec.timeout_s)


def _run_task(spec_dict: dict, cache_dir: str, _prep=None) -> str:
    """Run one test (or take it from the cache); return the path of its cached netCDF file."""
    spec = TestSpec.from_dict(spec_dict)
    out = Path(cache_dir) / "runs" / f"{spec.cache_key()}.nc"
    if out.exists():
        return str(out)
    ds = run(spec, cache_dir=cache_dir)
    with atomic_path(out) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")
    return str(out)


def _read_run(path) -> xr.Dataset:
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def combine(datasets, attrs=None) -> xr.Dataset:
    """One schema dataset from several runs (:func:`triaxds.schema.combine`), with the campaign attributes."""
    ds = schema_combine(datasets)
    ds.attrs = {"schema": ds.attrs.get("schema"), "Conventions": ds.attrs.get("Conventions"), **dict(attrs or {})}
    return finish(ds)


def _spec_order(spec: TestSpec) -> float:
    # the longest runs first (low confinement, wide gradings, many spheres): shortest makespan
    return spec.n_particles * (1.0 + spec.Cu) / np.sqrt(spec.confinement)


def campaign(specs, workers: int = 2, scheduler: str | None = None, cache_dir=None, *,
             progress: bool = True, attrs=None, raise_on_failure: bool = False, order: str = "given"):
    """Run many TestSpecs on dask.distributed; return one combined schema dataset.

    Failed runs are reported (stderr, and ``ds.attrs["failures"]``: JSON test_id -> error message, see
    :func:`failures`) without losing the others; ``raise_on_failure=True`` raises DEMError instead.
    ``order="given"`` runs the specs in the given priority order (as :func:`campaign_specs` returns
    them); ``"cost"`` runs the longest first.  Finished runs are cached under ``cache_dir`` (default
    ``$TRIAXDS_DEM_CACHE`` or ``~/.cache/triaxds/dem``) by :meth:`TestSpec.cache_key`.
    """
    from tqdm.auto import tqdm

    from .._optional import require

    dd = require("dask.distributed", "a DEM campaign")
    Client, LocalCluster, as_completed = dd.Client, dd.LocalCluster, dd.as_completed

    specs = list(specs)
    if not specs:
        raise DEMError("campaign: no test specifications")
    cache = Path(cache_dir or DEFAULT_CACHE)
    cache.mkdir(parents=True, exist_ok=True)
    ids = [s.test_id() for s in specs]
    if len(set(ids)) != len(ids):
        raise DEMError("campaign: two specifications give the same test_id (Cu, confinement, seed)")
    t0 = time.time()
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster)
    failed: dict[str, str] = {}
    paths: dict[str, str] = {}
    try:
        todo = []
        ordered = specs if order == "given" else sorted(specs, key=_spec_order, reverse=True)
        for s in ordered:
            p = cache / "runs" / f"{s.cache_key()}.nc"
            if p.exists():
                paths[s.test_id()] = str(p)
            else:
                todo.append(s)
        preps = {}
        futs = {}
        for k, s in enumerate(todo):
            pk = s.preparation_key()
            if pk not in preps:
                preps[pk] = client.submit(_prep_task, s.to_dict(), str(cache), key=f"prep-{pk}",
                                          priority=2 * (len(todo) - k) + 1, pure=False)
            f = client.submit(_run_task, s.to_dict(), str(cache), preps[pk], key=f"run-{s.cache_key()}",
                              priority=2 * (len(todo) - k), pure=False)
            futs[f.key] = (f, s)
        bar = tqdm(total=len(specs), initial=len(paths), desc="DEM campaign", unit="run", disable=not progress)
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
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if raise_on_failure and failed:
        raise DEMError("campaign: failed runs: " + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    done = [paths[s.test_id()] for s in specs if s.test_id() in paths]
    if not done:
        raise DEMError("campaign: every run failed: " + "; ".join(f"{k}: {v[:300]}" for k, v in failed.items()))
    dsets = [_read_run(p) for p in done]
    info = dict(attrs or {})
    info.update({
        "title": "triaxds DEM campaign (YADE): drained triaxial tests on Talbot-graded spheres",
        "source_detail": "triaxds.dem.campaign",
        "engine_version": dsets[0].attrs.get("engine_version", "YADE"),
        "n_runs": len(dsets), "n_failed": len(failed), "failures": json.dumps(failed),
        "campaign_wall_time_s": time.time() - t0,
        "runs": json.dumps([{k: d.attrs.get(k) for k in ("wall_time_s", "wall_time_test_s", "wall_time_preparation_s",
                                                          "iterations_test", "iterations_preparation", "strain_rate",
                                                          "inertial_number_max_recorded", "e0_achieved", "mu_ini")}
                            | {"test_id": str(d["test_id"].values[0])} for d in dsets], default=float),
    })
    return combine(dsets, attrs=info)


def failures(ds: xr.Dataset) -> dict:
    """The failed runs of a campaign dataset: test_id -> error message."""
    return json.loads(ds.attrs.get("failures", "{}"))


# ------------------------------------------------------------------------------ shipped data
def campaign_spec_path() -> Path:
    return Path(str(resources.files("triaxds") / "data" / "dem_campaign.toml"))


def load_campaign() -> xr.Dataset:
    """The shipped reduced DEM campaign (``triaxds/data/dem_campaign.nc``), a schema dataset."""
    p = Path(str(resources.files("triaxds") / "data" / "dem_campaign.nc"))
    if not p.exists():
        raise DEMError(f"{p}: the shipped DEM campaign is missing (regenerate it with "
                       f"`triaxds dem campaign {campaign_spec_path()} -o {p}`)")
    from ..io.archive import open_tests

    return open_tests(p)


__all__ = ["campaign", "combine", "failures", "load_campaign", "campaign_spec_path"]
