"""Accuracy and time-to-accuracy of the error-controlled integration against fixed increments, in one run.

For each model (Model-Cu, Model-Ig, NorSand) and loading (drained, undrained) a programme of specimens at
100, 500 and 2,500 kPa from dense to loose (state offsets -0.2 ... +0.06 from the CSL: strongly dilating
and liquefying specimens included) is integrated to 30 % axial strain:

* the converged reference: fixed increments, 2^k and 2^(k+1) x 30 of them, Richardson-extrapolated to the
  scheme's order (Model-Cu, NorSand: first; Model-Ig: second);
* the error-controlled default (``rtol`` = :data:`triaxds.models.protocol.DEFAULT_RTOL`), recorded at every
  1 % of strain;
* fixed increments, 30 x 2^j of them.

The error of a run is, specimen by specimen, the largest difference from the reference at 1, 5, 10, 20 and
30 % strain: of q over the specimen's own largest q, and of e over e.  The time-to-accuracy of fixed
increments is the CPU time of the smallest number of increments whose error is at most the error-controlled
run's (log-log interpolation between the doublings that bracket it).  Printed per programme: the error of
the default (goal: below 0.1 %), its time, the fixed-step time to the same accuracy and their ratio (goal:
at most 0.3).  One core (``NUMBA_NUM_THREADS=1``), CPU time, best of ``--repeat``.

    .venv/bin/python benchmarks/bench_accuracy.py [--repeat 3] [--copies 10]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from triaxds.models import ModelCu, ModelIg, NorSand
from triaxds.models.protocol import DEFAULT_RTOL

#: the recorded samples checked: 1, 5, 10, 20 and 30 % of axial strain (30 samples to 30 %)
CHECK = np.array([1, 5, 10, 20, 30])
MODELS = {
    "Model-Cu": (ModelCu, "glass_beads", 1),
    "Model-Ig": (ModelIg, "glass_beads_ig", 2),
    "NorSand": (NorSand, "nerlerk_270_1", 1),
}
#: state offsets from the CSL (dense, strongly dilating ... loose, liquefying undrained)
OFFSETS = (-0.2, -0.1, -0.03, 0.02, 0.06)
PRESSURES = (100.0, 500.0, 2500.0)
#: fixed increments tried: 30 x 2^j, j <= MAX_DOUBLINGS (245,760 increments)
MAX_DOUBLINGS = 13


def critical_void_ratio(model, p0):
    """e_c(p'0) of a model at Cu = 1."""
    if isinstance(model, NorSand):
        return model.critical_void_ratio(p0)
    if isinstance(model, ModelIg):
        return model.csl_specific_volume(p0, Cu=1.0) - 1.0
    return model.critical_void_ratio(p0, 1.0)


def programme(model, copies: int) -> dict:
    """The specimens, repeated ``copies`` times with a small jitter of e0 (so that timings are long enough)."""
    p0 = np.tile(np.repeat(PRESSURES, len(OFFSETS)), copies)
    rng = np.random.default_rng(7)
    jitter = np.r_[np.zeros(len(PRESSURES) * len(OFFSETS)), rng.uniform(-0.005, 0.005, p0.size - 15)]
    e0 = critical_void_ratio(model, p0) + np.tile(OFFSETS, len(PRESSURES) * copies) + jitter
    return dict(Cu=1.0, confinement=p0, e0=e0, eps_max=0.3)


def run(model, loading, kw, n_inc, record_every, repeat):
    """(result, best CPU time [s]) of one batch."""
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.process_time()
        out = model.integrate_batch(loading, n_increments=n_inc, record_every=record_every, **kw)
        best = min(best, time.process_time() - t)
    return out, best


def reference(cls, preset, order, loading, kw, k):
    """The converged reference: Richardson extrapolation of 30 x 2^k and 30 x 2^(k+1) fixed increments."""
    m = cls.from_preset(preset, rtol=None)
    a, _ = run(m, loading, kw, 30 * 2**k, 2**k, 1)
    b, _ = run(m, loading, kw, 30 * 2 ** (k + 1), 2 ** (k + 1), 1)
    w = 1.0 / (2.0**order - 1.0)
    return {v: b[v] + w * (b[v] - a[v]) for v in ("q", "e")}


def worst_error(out, ref) -> float:
    """The largest error over the specimens and checked samples (q over its specimen's largest q, e over e),
    where both runs have the sample (a liquefied specimen ends early)."""
    scale = np.nanmax(np.abs(ref["q"]), axis=1, keepdims=True)
    dq = np.abs(out["q"][:, CHECK] - ref["q"][:, CHECK]) / scale
    de = np.abs(out["e"][:, CHECK] - ref["e"][:, CHECK]) / ref["e"][:, CHECK]
    return float(np.nanmax(np.maximum(dq, de)))


def fixed_time_to(cls, preset, loading, kw, ref, target, repeat) -> tuple[float, int]:
    """(CPU time, increments, extrapolated) of fixed increments at an error of ``target`` against ``ref``,
    log-log interpolated between the two doublings of the increments that bracket it, or extrapolated along
    the last doubling when 30 x 2^MAX_DOUBLINGS increments do not reach it."""
    m = cls.from_preset(preset, rtol=None)
    last = None
    for j in range(0, MAX_DOUBLINGS + 1):
        n = 30 * 2**j
        out, t = run(m, loading, kw, n, 2**j, repeat)
        err = worst_error(out, ref)
        if err <= target and last is None:
            return t, n, False
        if err <= target or j == MAX_DOUBLINGS:  # the last: extrapolated along the last doubling's rate
            (t0, e0, n0) = last
            x = np.log(target / e0) / np.log(err / e0)  # where along the doubling the error hits target
            return float(np.exp(np.log(t0) + x * np.log(t / t0))), int(n0 * 2**x), err > target
        last = (t, err, n)
    raise AssertionError("unreachable")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--copies", type=int, default=10, help="copies of the 15-specimen programme per batch")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)  # liquefied specimens are flagged on purpose
    print(f"default rtol = {DEFAULT_RTOL:g}; {15 * args.copies} specimens per batch, one core, CPU time")
    print(f"{'model':9} {'loading':10} {'error':>8} {'adaptive':>10} {'fixed to same':>14} {'(incr.)':>8} {'ratio':>6}")
    for name, (cls, preset, order) in MODELS.items():
        kw = programme(cls.from_preset(preset), args.copies)
        for loading in ("drained", "undrained"):
            ref = reference(cls, preset, order, loading, kw, 12 if cls is not ModelIg else 9)
            m = cls.from_preset(preset)
            run(m, loading, kw, 30, 1, 1)  # compile
            out, t_a = run(m, loading, kw, 30, 1, args.repeat)
            err = worst_error(out, ref)
            t_f, n_f, extrapolated = fixed_time_to(cls, preset, loading, kw, ref, err, args.repeat)
            mark = "*" if extrapolated else " "
            print(
                f"{name:9} {loading:10} {err:8.1e} {t_a * 1e3:8.1f}ms {t_f * 1e3:12.1f}ms{mark}{n_f:8d} "
                f"{t_a / t_f:6.3f}"
            )
    print("goals: error < 1e-3 for every specimen; ratio <= 0.3")
    print("* fixed increments extrapolated beyond 245,760 increments along the last doubling's convergence")


if __name__ == "__main__":
    main()
