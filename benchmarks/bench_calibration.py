"""Benchmark: a 6-parameter Model-Cu calibration on three drained tests (target < 10 s on one core).

Data: three drained tests simulated with the Hostun-sand set of Table 3 (Cu = 1.5, 3, 6 at 100, 200,
400 kPa, e0 = 0.80, 0.85, 0.75, 25 % axial strain, 1,000 increments, every 10th sample kept) with noise
(q x (1 + 0.01 N(0,1)), eps_v + 2e-4 N(0,1)).  Calibration of G_p, D, phi_mu, G0, K0 and n from values
30 % off, 500 increments per test and evaluation, on the batch integrator (one integrate_batch call
for the three tests per residual evaluation).

Run:  NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_calibration.py
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from triaxds.calibration import calibrate, with_params
from triaxds.drivers import simulate, test_programme
from triaxds.models import ModelCu

SIX = ["G_p", "D", "phi_mu", "G0", "K0", "n"]
OFF = [1.3, 0.7, 1.3, 0.7, 1.3, 0.7]


def main(repeat: int = 3) -> None:
    true = ModelCu.from_preset("hostun")
    prog = test_programme(
        material="hostun", Cu=[1.5, 3.0, 6.0], confinement=[100, 200, 400], e0=[0.80, 0.85, 0.75], eps_max=0.25
    )
    t = time.perf_counter()
    data = simulate(true, prog, n_increments=1000)  # also compiles the numba kernel
    print(f"data simulated (incl. JIT compilation) in {time.perf_counter() - t:.2f} s")
    rng = np.random.default_rng(1)
    data = data.isel(step=slice(0, None, 10)).copy(deep=True)
    data["q"] = data.q * (1 + 0.01 * rng.standard_normal(data.q.shape))
    data["eps_v"] = data.eps_v + 2e-4 * rng.standard_normal(data.eps_v.shape)
    start = with_params(true, {k: getattr(true.params, k) * f for k, f in zip(SIX, OFF)})
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        res = calibrate(start, data, vary=SIX, simulate_result=False)
        times.append(time.perf_counter() - t)
    print(
        f"6-parameter calibration, 3 drained tests: best {min(times):.3f} s of {repeat} "
        f"(target < 10 s), {res.nfev} model evaluations (batch integrations of 3 tests, "
        f"{res.n_increments} increments each), {min(times) / res.nfev * 1e3:.2f} ms per evaluation"
    )
    print(f"cost {res.cost_initial:.4g} -> {res.cost:.4g}; success: {res.success}")
    for k in SIX:
        print(f"  {k:7s} true {getattr(true.params, k):10.5g}  fitted {res.values[k]:10.5g} +- {res.stderr[k]:.2g}")


if __name__ == "__main__":
    main()
