"""Benchmark of the triaxds DEM runner (YADE).

1. Wrapper overhead: iterations per second of the shearing stage run by ``triaxds.dem.run`` (YADE
   script with the recording PyRunner and its stress measures, JSON/CSV I/O) against a plain YADE script
   that loads the same
   prepared specimen, consolidates it the same way and runs the same number of shearing iterations with
   the same engines and nothing else.  Best of ``--repeat`` alternating runs (the machine is shared).
2. Wall time against particle count: preparation + test for several specimen sizes.

    .venv/bin/python benchmarks/bench_dem.py [--sizes 250,500,1000] [--eps 0.02] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import textwrap
import time
from pathlib import Path

from triaxds.dem import TestSpec, run
from triaxds.dem.runner import engine, engine_job

PLAIN = textwrap.dedent("""
    import json, sys, time, math
    from yade import utils
    from yade.wrapper import *
    job = json.load(open(sys.argv[1]))
    spec = job["spec"]
    O.load(job["state"])
    triax = [e for e in O.engines if isinstance(e, TriaxialStressController)][0]
    s3 = spec["confinement"] * 1e3
    triax.stressMask = 7
    triax.goal1 = triax.goal2 = triax.goal3 = -s3
    while True:
        O.run(200, True)
        if utils.unbalancedForce() < spec["unbalanced_tol"] and abs(-triax.meanStress / s3 - 1) < spec["stress_tol"]:
            break
    triax.stressMask = 5
    triax.goal2 = -job["rate"]
    triax.strainDamping = 0.0
    t = time.time()
    O.run(job["iterations"], True)
    dt = time.time() - t
    open(job["out"], "w").write(json.dumps({"iterations": job["iterations"], "seconds": dt}))
    import os; os._exit(0)
""")


def plain_yade(spec: TestSpec, state: str, rate: float, iterations: int, work: Path) -> float:
    script = work / "plain.py"
    script.write_text(PLAIN)
    out = work / "plain.json"
    job = {"spec": engine_job(spec), "state": state, "rate": rate, "iterations": int(iterations), "out": str(out)}
    (work / "plain_job.json").write_text(json.dumps(job))
    subprocess.run(
        [engine(), "-n", "-j1", "-x", str(script), str(work / "plain_job.json")],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    r = json.loads(out.read_text())
    return r["iterations"] / r["seconds"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="250,500,1000")
    ap.add_argument("--eps", type=float, default=0.02, help="final axial strain of the benchmark tests")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--Cu", type=float, default=1.4)
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_dem_") as tmp:
        tmp = Path(tmp)
        last = None
        for n in sizes:
            # absolute damping: the plain script's engines (the fluctuation mode adds a periodic cell)
            spec = TestSpec(
                Cu=args.Cu,
                n_particles=n,
                e0=None,
                eps_max=args.eps,
                confinement=500.0,
                strain_rate=None,
                inertial_number_max=2.5e-3,
                damping_mode="absolute",
                timeout_s=1800.0,
            )
            t0 = time.time()
            ds = run(spec, cache_dir=tmp / f"n{n}")
            wall = time.time() - t0
            info = json.loads(ds["dem_run"].item())
            rows.append(
                {
                    "n": n,
                    "wall_s": wall,
                    "prep_s": ds.attrs["wall_time_preparation_s"],
                    "test_s": ds.attrs["wall_time_test_s"],
                    "its_per_s": info["iterations_shear"] / info["wall_time_shear_s"],
                }
            )
            last = (spec, ds, info, tmp / f"n{n}")
        print(f"wall time against particle count (Cu = {args.Cu:.1f}, 500 kPa, eps_a to {100 * args.eps:.1f} %)")
        print(f"{'spheres':>8} {'total s':>8} {'prep s':>8} {'test s':>8} {'shear it/s':>11} {'it/s x spheres':>15}")
        for r in rows:
            print(
                f"{r['n']:8d} {r['wall_s']:8.1f} {r['prep_s']:8.1f} {r['test_s']:8.1f} {r['its_per_s']:11.0f} "
                f"{r['its_per_s'] * r['n']:15.3g}"
            )
        # wrapper overhead on the largest specimen: alternate triaxds and plain runs, best of each
        spec, ds, info, cache = last
        state = json.loads(ds["dem_run"].item())["preparation"]["state"]
        ours, plain = [info["iterations_shear"] / info["wall_time_shear_s"]], []
        for k in range(args.repeat):
            plain.append(plain_yade(spec, state, info["strain_rate"], info["iterations_shear"], tmp))
            if k < args.repeat - 1:
                d2 = run(spec, cache_dir=cache)
                i2 = json.loads(d2["dem_run"].item())
                ours.append(i2["iterations_shear"] / i2["wall_time_shear_s"])
        best_ours, best_plain = max(ours), max(plain)
        print(
            f"\nwrapper overhead ({spec.n_particles} spheres, {info['iterations_shear']} shearing iterations, "
            f"best of {args.repeat}):"
        )
        print(f"  triaxds runner : {best_ours:9.0f} it/s   (runs: {', '.join(f'{x:.0f}' for x in ours)})")
        print(f"  plain YADE     : {best_plain:9.0f} it/s   (runs: {', '.join(f'{x:.0f}' for x in plain)})")
        print(
            f"  ratio triaxds/plain = {best_ours / best_plain:.3f}  (overhead {100 * (1 - best_ours / best_plain):+.1f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
