"""Benchmark of simulate's output checks, statuses and errors (issue 26): every goal beside its baseline,
measured in the same run.

Rows

* ``simulate``: :func:`triaxds.drivers.simulate` of Model-Cu programmes (DEM preset, 2,000 increments to
  30 % axial strain; drained at 500 kPa, Cu 1-6, e0 0.687; undrained at 100-1,000 kPa, Cu 1-6, e0 0.40-0.60,
  where most specimens liquefy) against the bare numba kernel on the same specimens, on one thread (CPU
  time) and on two (wall time), :func:`triaxds.parallel.threads`.  Goal: simulate within 1.1x of the kernel
  at 1,000 tests on one and on two threads.
* ``checks``: simulate's output checks on the simulated undrained dataset: the numpy pass over every array
  (:func:`triaxds.models._record_scan.scan_reference`, the way ``flag_out_of_range`` scanned) followed by the
  full :func:`triaxds.schema.validate` of the samples (what simulate did), against the one compiled scan
  (``scan_records``) and ``validate(ds, summary=scan)`` (what it does), one thread.
* ``import``: a fresh process's first ``to_archive``, with the write as it was (xarray and dask import
  dask.distributed to find the scheduler) against now (:func:`triaxds.io.archive._without_distributed`).
* ``errors``: the length of ``simulate(errors="raise")``'s error on the undrained programme against the list
  of the batch's test ids it held before (every test), and the size of the ``integration`` attribute
  against the per-test lists it held (``status``, ``messages``, ``tests``, ``n_plastic_steps`` per batch).

Times are the minimum of three repeats, both sides of a ratio measured in turn (``paired``).

    .venv/bin/python benchmarks/bench_simulate.py [--quick] [--rows simulate,checks,errors,import]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
from bench_pipeline import _kernel_call, _load, paired

from triaxds.drivers import simulate, test_programme
from triaxds.exceptions import ModelError
from triaxds.models import ModelCu
from triaxds.models._record_scan import scan_records, scan_reference
from triaxds.models.protocol import ARRAYS
from triaxds.parallel import threads
from triaxds.schema import validate

N_INC = 2000


def _programme(n: int, drainage: str, seed: int = 26) -> dict:
    """The specimens of a row (arrays) and their programme (a tests dataset without samples)."""
    rng = np.random.default_rng(seed)
    if drainage == "drained":
        spec = {"Cu": np.linspace(1.0, 6.0, n), "confinement": np.full(n, 500.0), "e0": np.full(n, 0.687)}
    else:
        spec = {
            "Cu": rng.uniform(1.0, 6.0, n),
            "confinement": rng.choice([100.0, 200.0, 500.0, 1000.0], n),
            "e0": rng.uniform(0.40, 0.60, n),
        }
    prog = test_programme(material="dem", drainage=drainage, eps_max=0.3, **spec)
    return {**spec, "prog": prog}


def _quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the liquefied specimens, flagged on purpose
        return fn(*args, **kw)


def row_simulate(sizes):
    model = ModelCu.from_preset("dem")
    print(f"\n## simulate against the bare kernel (Model-Cu, DEM preset, {N_INC} increments)")
    print(
        f"{'tests':>7} {'drainage':>9} {'flagged':>7} {'threads':>7} {'kernel s':>9} {'simulate s':>10} "
        f"{'ratio':>6}  goal <= 1.1 at 1,000 tests"
    )
    for n in sizes:
        rec = 1 if n <= 1000 else 10
        for drainage in ("drained", "undrained"):
            sp = _programme(n, drainage)
            _quiet(simulate, model, sp["prog"].isel(test=[0]), n_increments=10)  # compile / load the caches
            sim = _quiet(simulate, model, sp["prog"], n_increments=N_INC, record_every=rec)
            flagged = int((sim["status"].values != "ok").sum())
            for k in (1, 2):
                clock = time.process_time if k == 1 else time.perf_counter
                with threads(k):
                    tk, ts = paired(
                        lambda sp=sp: _kernel_call(
                            model, drainage, sp["Cu"], sp["confinement"], sp["e0"], 0.3, N_INC, rec, threaded=True
                        ),
                        lambda sp=sp: _quiet(simulate, model, sp["prog"], n_increments=N_INC, record_every=rec),
                        clock=clock,
                    )
                print(f"{n:7d} {drainage:>9} {flagged:7d} {k:7d} {tk:9.3f} {ts:10.3f} {ts / tk:6.2f}")


def row_checks(n):
    model = ModelCu.from_preset("dem")
    sim = _quiet(simulate, model, _programme(n, "undrained")["prog"], n_increments=N_INC)
    arrays = {k: sim[k].values for k in ARRAYS}
    print(f"\n## simulate's output checks on {n} simulated undrained tests ({sim.sizes['step']} samples a test)")
    print(f"{'numpy pass + full validate s':>28} {'one scan + validate(summary) s':>30} {'speed-up':>8}  same scan")

    def before():
        scan_reference(arrays)
        validate(sim)

    def after():
        scan = scan_records(arrays)
        validate(sim, summary=scan)

    with threads(1):
        after()
        tb, ta = paired(before, after)
    ref, new = scan_reference(arrays), scan_records(arrays)
    same = all(np.array_equal(ref[k], new[k]) for k in ("cut", "eps_ok", "has_value", "q_low"))
    print(f"{tb:28.3f} {ta:30.3f} {tb / ta:8.1f}  {same}")


def row_errors(n):
    model = ModelCu.from_preset("dem")
    sp = _programme(n, "undrained")
    ids = [str(t) for t in sp["prog"]["test_id"].values]
    try:
        simulate(model, sp["prog"], n_increments=200, errors="raise")
        message = ""
    except ModelError as exc:
        message = str(exc)
    sim = _quiet(simulate, model, sp["prog"], n_increments=200)
    attr = len(sim.attrs["integration"])
    per_test = {
        "tests": ids,
        "status": sim["status"].values.astype(str).tolist(),
        "messages": sim["status_message"].values.astype(str).tolist(),
        "n_plastic_steps": [0] * len(ids),
    }
    print(f"\n## errors and attributes of {n} undrained tests ({int((sim['status'].values != 'ok').sum())} flagged)")
    print(f"errors='raise': {len(message):,} characters (the list of every test id alone was {len(str(ids)):,})")
    print(f"integration attribute: {attr:,} characters (its per-test lists took {len(json.dumps(per_test)):,})")


_FRESH = """
import sys, tempfile, time, contextlib
from pathlib import Path
t0 = time.perf_counter()
import numpy as np
import triaxds
from triaxds.io import archive
if sys.argv[1] == "before":  # the write as it was: xarray and dask free to import dask.distributed
    archive._without_distributed = contextlib.nullcontext
eps = np.linspace(0.0, 0.1, 5)
ds = triaxds.build_tests([{"material": "m", "source": "lab", "Cu": 1.5, "confinement": 100.0, "drainage": "drained",
                           "e0": 0.7, "eps_a": eps, "q": 2000.0 * eps, "p": 100.0 + 2000.0 * eps / 3.0}])
t1 = time.perf_counter()
triaxds.to_archive(ds, Path(tempfile.mkdtemp()) / "a.nc")
print(time.perf_counter() - t1, time.perf_counter() - t0, "distributed" in sys.modules)
"""


def row_import(repeat=3):
    """Fresh processes: ``to_archive`` of one test with dask.distributed importable as before, and now."""
    import subprocess
    import sys

    def run(which):
        out = subprocess.run([sys.executable, "-c", _FRESH, which], capture_output=True, text=True, check=True)
        write, total, imported = out.stdout.split()
        return float(write), float(total), imported

    res = {"before": [], "after": []}
    for _ in range(repeat):  # in turn: the same load on both sides
        for which in res:
            res[which].append(run(which))
    print("\n## a fresh process's first to_archive (one test), best of", repeat)
    print(f"{'':>7} {'to_archive s':>12} {'whole process s':>15} {'distributed imported':>20}")
    for which, runs in res.items():
        print(f"{which:>7} {min(r[0] for r in runs):12.3f} {min(r[1] for r in runs):15.3f} {runs[0][2]:>20}")
    b, a = min(r[0] for r in res["before"]), min(r[0] for r in res["after"])
    print(f"to_archive: {b / a:.1f}x faster ({b - a:.2f} s less)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,000 tests only (else 1,000 and 10,000)")
    ap.add_argument("--rows", default="simulate,checks,errors,import")
    args = ap.parse_args(argv)
    sizes = [1000] if args.quick else [1000, 10000]
    rows = args.rows.split(",")
    print(f"# bench_simulate: {_load()}")
    if "simulate" in rows:
        row_simulate(sizes)
    if "checks" in rows:
        row_checks(1000)
    if "errors" in rows:
        row_errors(1000)
    if "import" in rows:
        row_import()
    print(f"\n# done: {_load()}")


if __name__ == "__main__":
    main()
