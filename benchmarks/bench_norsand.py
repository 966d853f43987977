"""Benchmark of the NorSand batch kernel against Model-Cu's, per specimen-increment, in one run (one core).

Both models integrate the same batch shape: drained (and undrained) triaxial compression, 2,000 specimens x
2,000 increments to 30 % axial strain, every increment plastic after the first few; the time is divided by
the specimen-increments actually integrated (a liquefied specimen stops early).  Model-Cu: DEM preset,
500 kPa, drained Cu 1-6 and e0 = 0.687 (as benchmarks/bench_model_cu.py), undrained Cu 1-2 and e0 = 0.60
(looser or wider-graded DEM specimens liquefy).  NorSand: Nerlerk 270/1 preset, 500 kPa,
state parameters psi0 from -0.15 to +0.06 (dense to loose; NorSand's work per increment depends on the state
only through the Newton iterations, which are counted).  The two are timed alternately, best of ``--repeat``
runs each, with CPU time (``time.process_time``), so that the ratio is measured on one machine state.

    .venv/bin/python benchmarks/bench_norsand.py [--quick] [--repeat 3]

Prints the rate of each model and the ratio NorSand / Model-Cu of the time per specimen-increment (the
target of issue 18 is a ratio below 2).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from triaxds.models import ModelCu, NorSand


def batches(n_spec):
    cu_model = ModelCu.from_preset("dem", rtol=None)  # fixed increments: per-increment rates
    ns_model = NorSand.from_preset("nerlerk_270_1", rtol=None)
    psi0 = np.linspace(-0.15, 0.06, n_spec)
    e0_ns = psi0 + ns_model.critical_void_ratio(500.0)
    return {
        "Model-Cu": (cu_model, dict(confinement=500.0)),
        "NorSand": (ns_model, dict(Cu=1.0, confinement=500.0, e0=e0_ns)),
    }


#: Model-Cu's programme per loading: (Cu range, e0); DEM specimens of Cu > 2 liquefy undrained at 500 kPa
CU_PROGRAMME = {"drained": ((1.0, 6.0), 0.687), "undrained": ((1.0, 2.0), 0.60)}


REC = 50


def timed(model, loading, kw, n_inc):
    """CPU time and result; the time is per integrated specimen-increment (a flagged specimen stops early)."""
    t = time.process_time()
    r = model.integrate_batch(loading, eps_max=0.3, n_increments=n_inc, record_every=REC, **kw)
    dt = time.process_time() - t
    done = int(np.isfinite(r["q"][:, 1:]).sum()) * REC
    return dt / done, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 specimens instead of 2,000")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    n_spec, n_inc = (200 if args.quick else 2000), 2000
    models = batches(n_spec)
    for name, (m, kw) in models.items():  # compile (or load the numba cache) outside the timing
        t = time.perf_counter()
        first = {"Cu": 1.0, "e0": 0.687, **{k: np.atleast_1d(v)[:1] for k, v in kw.items()}}
        m.integrate_batch("drained", eps_max=0.3, n_increments=10, **first)
        print(f"{name}: first call (numba compile or cache load) {time.perf_counter() - t:.2f} s")
    for loading in ("drained", "undrained"):
        best = {name: np.inf for name in models}
        info = {}
        for _ in range(args.repeat):
            for name, (m, kw) in models.items():
                if name == "Model-Cu":
                    (lo, hi), e0 = CU_PROGRAMME[loading]
                    kw = dict(kw, Cu=np.linspace(lo, hi, n_spec), e0=e0)
                dt, r = timed(m, loading, kw, n_inc)
                if dt < best[name]:
                    best[name], info[name] = dt, r
        for name in models:
            r = info[name]
            n_pl = max(int(np.sum(r["info"]["n_plastic_steps"])), 1)
            flagged = int(np.sum(r["status"] != "ok"))
            print(
                f"{loading:9s} {name:8s}: {1e-6 / best[name]:6.2f} M specimen-increments/s "
                f"({1e9 * best[name]:.0f} ns each; {r['info']['newton_iterations'] / n_pl:.2f} residual evaluations per plastic "
                f"step; max|f| {r['info']['max_abs_f']:.1e}; {flagged} specimen(s) flagged)"
            )
        print(f"{loading:9s} ratio NorSand / Model-Cu per specimen-increment: {best['NorSand'] / best['Model-Cu']:.2f}")


if __name__ == "__main__":
    import warnings

    warnings.simplefilter("ignore", RuntimeWarning)  # liquefied loose undrained specimens are flagged, not errors
    main()
