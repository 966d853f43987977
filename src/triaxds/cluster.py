"""Many calibrations as one dask.distributed job: :func:`calibrate_many`.

Each calibration (:func:`triaxds.calibration.calibrate`) is one task: many materials, or many tests
calibrated one by one (one job per test, ``tests=[test_id]``), run on the workers of a LocalCluster (by
default) or of the scheduler at an address, with a tqdm bar as they finish.  The client is made as a DEM
campaign makes it (:func:`triaxds.dem.campaign._connect`).  Every calibration is the serial one, run in
a worker: the results are those of ``[calibrate(**job) for job in jobs]`` (tests/test_blockwise.py checks
them on a LocalCluster of two workers).  Each distinct dataset is sent to the cluster once (scattered),
however many jobs use it.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

from tqdm.auto import tqdm

from ._optional import require
from .calibration import CalibrationResult, CalibrationWarning, calibrate
from .dem.campaign import _connect
from .exceptions import DEFAULT_ERRORS, CalibrationError, Errors, check_errors

#: the arguments every job must give (the others are :func:`triaxds.calibration.calibrate`'s defaults)
REQUIRED = ("model", "data", "vary")


def _calibrate_job(job: dict) -> CalibrationResult:
    return calibrate(**job)


def _check_jobs(jobs) -> tuple[list[str], list[dict]]:
    """(names, jobs): ``jobs`` as a list of argument dicts of :func:`calibrate`, each named (its ``name``,
    else its mapping key, else ``job <k>``); a job without ``model``, ``data`` or ``vary`` is refused."""
    items = list(jobs.items()) if isinstance(jobs, Mapping) else [(None, j) for j in jobs]
    if not items:
        raise CalibrationError("calibrate_many: no calibration jobs")
    names, out = [], []
    for k, (key, job) in enumerate(items):
        if not isinstance(job, Mapping):
            raise CalibrationError(f"calibrate_many: job {k} is a {type(job).__name__}, not a dict of calibrate()")
        missing = [a for a in REQUIRED if a not in job]
        if missing:
            raise CalibrationError(f"calibrate_many: job {key or k} lacks {missing}")
        job = dict(job)
        if key is not None:
            job.setdefault("name", str(key))
        names.append(str(job.get("name", f"job {k}")))
        out.append(job)
    return names, out


def _client(dd, client, workers: int):
    """(client, cluster to close, whether the client is ours): the given ``Client``, a client of the
    scheduler at the address ``client``, or of a new LocalCluster of ``workers`` processes (None)."""
    if isinstance(client, dd.Client):
        return client, None, False
    c, cluster = _connect(dd, client, workers, 1, error=CalibrationError)
    return c, cluster, True


def _scattered(client, jobs: list[dict]) -> list[dict]:
    """The jobs with each distinct dataset (``data``) replaced by its future on the cluster: sent once."""
    sent: dict[int, object] = {}
    out = []
    for job in jobs:
        key = id(job["data"])
        if key not in sent:
            sent[key] = client.scatter(job["data"], broadcast=False)
        out.append(job | {"data": sent[key]})
    return out


def calibrate_many(
    jobs: Sequence[Mapping] | Mapping[str, Mapping],
    client=None,
    *,
    workers: int = 2,
    progress: bool = True,
    errors: Errors = DEFAULT_ERRORS,
) -> list[CalibrationResult | None]:
    """Run many calibrations on dask.distributed, one task each; results in the order of ``jobs``.

    Parameters
    ----------
    jobs : the keyword arguments of :func:`triaxds.calibration.calibrate` of each calibration (``model``,
        ``data``, ``vary`` required; e.g. one job per material, or per test: ``tests=[test_id]``), as a
        list, or a mapping name -> arguments (the name is each result's ``name`` unless the job gives one)
    client : None (a new LocalCluster of ``workers`` one-thread processes, closed at the end), the address
        of a running dask scheduler (``"tcp://host:8786"``), or a ``distributed.Client``
    workers : LocalCluster workers (when no scheduler is given)
    progress : a tqdm bar over the finished calibrations
    errors : ``"flag"`` (default): a calibration that raised is None in the result, with a
        CalibrationWarning naming it and the error; ``"raise"``: CalibrationError naming every failed job,
        after all have finished.  An ill-posed calibration is not an error here: its result says so
        (``success=False``), as :func:`calibrate`'s.

    Returns
    -------
    list of CalibrationResult (None for a failed job under ``errors="flag"``), equal to
    ``[calibrate(**job) for job in jobs]``.

    Raises
    ------
    CalibrationError
        no jobs, a job without model, data or vary, a scheduler not reached, failed jobs with
        ``errors="raise"``.
    """
    errors = check_errors(errors, "calibrate_many", CalibrationError)
    dd = require("dask.distributed", "calibrate_many")
    names, jobs = _check_jobs(jobs)
    c, cluster, ours = _client(dd, client, workers)
    try:
        futures = [c.submit(_calibrate_job, job, pure=False) for job in _scattered(c, jobs)]
        position = {f.key: k for k, f in enumerate(futures)}
        results: list[CalibrationResult | None] = [None] * len(futures)
        failed: dict[str, str] = {}
        bar = tqdm(total=len(futures), desc="calibrations", unit="fit", disable=not progress)
        for f in dd.as_completed(futures):
            k = position[f.key]
            if f.status == "finished":
                results[k] = f.result()
            else:
                exc = f.exception()
                failed[names[k]] = f"{type(exc).__name__}: {exc}"
            bar.update(1)
        bar.close()
    finally:
        if ours:
            c.close()
        if cluster is not None:
            cluster.close()
    if failed and errors == "raise":
        raise CalibrationError("calibrate_many: failed jobs: " + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    for name, message in failed.items():
        warnings.warn(f"calibrate_many: {name} failed: {message}", CalibrationWarning, stacklevel=2)
    return results


__all__ = ["REQUIRED", "calibrate_many"]
