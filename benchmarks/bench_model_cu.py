"""Benchmark of the Model-Cu batch kernel: specimen-increments per second (one core).

Drained triaxial compression (DEM preset, Table 3), 5,000 increments to 30 % axial strain, for 1, 100 and
10,000 specimens (Cu spread over 1-6, e0 = 0.687, 500 kPa), against the plain-Python scalar reference
measured in the same run (on fewer increments and specimens, scaled per specimen-increment); the rates
are per core (one thread, :func:`triaxds.parallel.threads`), and a last line gives the wall-time speed-up
of the largest batch on every core (:func:`triaxds.parallel.default_threads`) against one thread.

    .venv/bin/python benchmarks/bench_model_cu.py [--quick]

Outputs of the 10,000-specimen batch are recorded every 50th increment (memory); the kernel integrates
every increment all the same.  Times are CPU times of the process (``time.process_time``), i.e. per core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from triaxds.models import ModelCu
from triaxds.parallel import default_threads, threads

N_INC = 5000


def rate_batch(model, n_spec, n_inc=N_INC, repeat=3):
    cu = np.linspace(1.0, 6.0, n_spec)
    rec = 50 if n_spec > 100 else 1
    best = np.inf
    for _ in range(repeat if n_spec < 10000 else 1):
        t = time.process_time()  # CPU time of this process: per core, robust to a busy machine
        r = model.integrate_batch(
            "drained", Cu=cu, confinement=500.0, e0=0.687, eps_max=0.3, n_increments=n_inc, record_every=rec
        )
        best = min(best, time.process_time() - t)
    assert r["info"]["max_abs_f"] < 1e-8
    return n_spec * n_inc / best, best, r["info"]


def rate_reference(model, n_spec=2, n_inc=500):
    cu = np.linspace(1.0, 6.0, n_spec)
    t = time.process_time()
    model.integrate_batch(
        "drained", Cu=cu, confinement=500.0, e0=0.687, eps_max=0.3, n_increments=n_inc, reference=True
    )
    dt = time.process_time() - t
    return n_spec * n_inc / dt, dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,000 instead of 10,000 specimens")
    ap.add_argument("--hardening", default="kp_equals_Gp")
    args = ap.parse_args(argv)
    model = ModelCu.from_preset("dem", hardening=args.hardening, rtol=None)  # fixed increments: per-increment rate
    t = time.perf_counter()
    model.integrate_batch("drained", Cu=1.0, confinement=500.0, e0=0.687, eps_max=0.3, n_increments=10)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t:.2f} s")
    ref, dt_ref = rate_reference(model)
    print(f"scalar reference: {ref:,.0f} specimen-increments/s ({dt_ref:.2f} s for 2 x 500)")
    for n in (1, 100, 1000 if args.quick else 10000):
        with threads(1):
            rate, dt, info = rate_batch(model, n)
        print(
            f"batch {n:6d} x {N_INC} increments: {rate / 1e6:6.2f} M specimen-increments/s "
            f"({dt:.3f} s, {info['newton_iterations'] / max(int(info['n_plastic_steps'].sum()), 1):.2f} Newton evaluations "
            f"per plastic step, max|f| {info['max_abs_f']:.1e}), {rate / ref:,.0f} x reference"
        )
    nt = default_threads()
    cu = np.linspace(1.0, 6.0, n)
    kw = dict(Cu=cu, confinement=500.0, e0=0.687, eps_max=0.3, n_increments=N_INC, record_every=50)
    wall = {}
    for _ in range(3):
        for k in (1, nt):
            with threads(k):
                t = time.perf_counter()
                r = model.integrate_batch("drained", **kw)
                wall[k] = min(wall.get(k, np.inf), time.perf_counter() - t)
            wall[(k, "q")] = r["q"]
    same = np.array_equal(wall[(1, "q")], wall[(nt, "q")], equal_nan=True)
    print(
        f"batch {n:6d} on {nt} threads: {wall[1] / wall[nt]:.2f} x one thread (wall, best of 3; bit-identical: {same})"
    )


if __name__ == "__main__":
    main()
