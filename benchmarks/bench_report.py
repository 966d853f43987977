"""Benchmark of ``triaxds report`` and ``triaxds critical-state``: wall time and peak memory against archive size.

Archives of 1,000 / 5,000 / 20,000 Model-Cu tests of 501 samples (500 increments; two materials, five
gradings, drained and undrained, confinements 50-800 kPa, a spread of e0) are simulated once and cached
(``--cache``, default ``$TMPDIR/triaxds-bench-report``).  Each verb runs in a fresh process on its own copy
of the archive; the peak resident memory is the child's own high-water mark (``VmHWM`` of
``/proc/self/status`` read at its exit: ``ru_maxrss`` would report the parent's memory when the parent,
which simulated the archive, is the larger of the two, because Linux carries it over the exec), the raw data size is
that of the per-sample variables in memory (float64).  ``critical-state`` writes ``/critical_state``
into the copy, which the report then shows.

With ``--baseline REV`` the same verbs also run the triaxds source of git revision REV (exported with
``git archive`` and put first on ``PYTHONPATH``) in the same run, and the table shows the ratios.

    .venv/bin/python benchmarks/bench_report.py [--sizes 1000,5000,20000] [--baseline c650cb6]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MATERIALS = ("hostun", "glass_beads")
CUS = (1.2, 2.0, 3.5, 6.0, 10.0)
N_INCREMENTS = 500


def make_archive(n: int, path: Path) -> Path:
    """An archive of ``n`` simulated tests (``/tests``): materials x Cu x drainage x confinement x e0."""
    import warnings

    import triaxds
    from triaxds.models import ModelCu

    per = n // (len(MATERIALS) * len(CUS) * 2)  # (confinement, e0) pairs per material, grading and drainage
    n_conf = max(1, round(np.sqrt(per * 1.6)))
    while per % n_conf:
        n_conf -= 1
    n_e0 = per // n_conf
    conf = np.round(np.geomspace(50.0, 800.0, n_conf), 3)
    e0 = np.round(np.linspace(0.62, 0.80, n_e0), 5)
    parts = []
    for mat in MATERIALS:
        c, p, e, d = np.meshgrid(CUS, conf, e0, ["drained", "undrained"], indexing="ij")
        prog = triaxds.test_programme(
            material=mat, Cu=c.ravel(), confinement=p.ravel(), e0=e.ravel(), drainage=d.ravel()
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loose undrained specimens liquefy: flagged, the test ends early
            parts.append(triaxds.simulate(ModelCu.from_preset(mat), prog, n_increments=N_INCREMENTS))
    ds = triaxds.combine(parts)
    triaxds.to_archive(ds, path, mode="w")
    return path


def raw_mb(path: Path) -> float:
    import netCDF4

    with netCDF4.Dataset(path) as nc:
        g = nc.groups["tests"]
        return sum(v.size * 8 for v in g.variables.values() if v.dimensions == ("test", "step")) / 2**20


def export_revision(rev: str, dest: Path) -> Path:
    """The ``src`` and ``data_schema`` trees of git revision ``rev`` in ``dest`` (for PYTHONPATH)."""
    tar = dest / "src.tar"
    with open(tar, "wb") as fh:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src", "data_schema"], stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest, filter="data")
    return dest / "src"


def run(args: list[str], pythonpath: Path | None) -> tuple[float, float, float, int]:
    """(wall seconds, CPU seconds, peak RSS in MB, exit status) of ``python -m triaxds.cli ARGS`` in a fresh
    process.  CPU time (user + system of the child) is what a busy shared machine distorts least."""
    env = dict(os.environ, MPLBACKEND="Agg")
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    t = time.perf_counter()
    fd, hwm_file = tempfile.mkstemp(suffix=".hwm")
    os.close(fd)
    child = (
        "import atexit, runpy, sys\n"
        "def _hwm():\n"
        "    with open('/proc/self/status') as f:\n"
        "        kb = next(line.split()[1] for line in f if line.startswith('VmHWM:'))\n"
        f"    open({hwm_file!r}, 'w').write(kb)\n"
        "atexit.register(_hwm)\n"
        "sys.argv = ['triaxds', *sys.argv[1:]]\n"
        "runpy.run_module('triaxds.cli', run_name='__main__')\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", child, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    _, status, usage = os.wait4(proc.pid, 0)
    try:
        peak_mb = int(Path(hwm_file).read_text()) / 1024
    except (OSError, ValueError):
        peak_mb = float("nan")
    finally:
        os.unlink(hwm_file)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace").strip()
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        print(f"  {' '.join(args[:1])} exited {code}: {err.splitlines()[-1] if err else ''}")
    return wall, usage.ru_utime + usage.ru_stime, peak_mb, code


def measure(src: Path, work: Path, label: str, pythonpath: Path | None) -> dict:
    arch = work / f"{label}.nc"
    shutil.copy(src, arch)
    cs_t, cs_c, cs_m, cs_rc = run(["critical-state", str(arch)], pythonpath)
    rep_t, rep_c, rep_m, rep_rc = run(["report", str(arch), "-o", str(work / f"{label}.html")], pythonpath)
    html = work / f"{label}.html"
    size = html.stat().st_size / 2**20 if html.exists() else float("nan")
    arch.unlink()
    return dict(
        cs_t=cs_t, cs_c=cs_c, cs_m=cs_m, rep_t=rep_t, rep_c=rep_c, rep_m=rep_m, ok=cs_rc == 0 and rep_rc == 0, html=size
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,5000,20000", help="numbers of tests (comma-separated)")
    ap.add_argument("--baseline", default=None, help="git revision to measure in the same run (e.g. c650cb6)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "triaxds-bench-report")
    ap.add_argument("--keep", action="store_true", help="keep the reports (in the cache folder)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    args.cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = export_revision(args.baseline, tmp) if args.baseline else None
        rows = []
        for n in sizes:
            src = args.cache / f"tests_{n}.nc"
            if not src.exists():
                t = time.perf_counter()
                make_archive(n, src)
                print(f"archive of {n} tests simulated and written in {time.perf_counter() - t:.1f} s")
            work = args.cache if args.keep else tmp
            new = measure(src, work, f"new_{n}", None)
            base = measure(src, work, f"base_{n}", old) if old else None
            rows.append((n, raw_mb(src), src.stat().st_size / 2**20, new, base))
            _print(rows, args.baseline)
    return 0


def _print(rows, baseline) -> None:
    head = (
        f"{'tests':>6} {'raw MB':>7} {'file MB':>7} | {'report wall s':>13} {'CPU s':>6} {'peak MB':>8} "
        f"{'HTML MB':>7} | {'crit.-state wall s':>18} {'CPU s':>6} {'peak MB':>8}"
    )
    print(head)
    for n, raw, size, new, base in rows:
        for tag, r in (("", new), (f"  baseline {baseline}", base)):
            if r is None:
                continue
            line = (
                f"{n:>6} {raw:>7.0f} {size:>7.0f} | {r['rep_t']:>13.1f} {r['rep_c']:>6.1f} {r['rep_m']:>8.0f} "
                f"{r['html']:>7.1f} | {r['cs_t']:>18.1f} {r['cs_c']:>6.1f} {r['cs_m']:>8.0f}{tag}"
            )
            if not r["ok"]:
                line += "  (a verb failed: see above)"
            print(line)
        if base:
            print(
                f"{'':>6} ratios baseline/new: report wall {base['rep_t'] / new['rep_t']:.1f}x, CPU "
                f"{base['rep_c'] / new['rep_c']:.1f}x, peak memory {base['rep_m'] / new['rep_m']:.1f}x; "
                f"critical-state peak memory {base['cs_m'] / new['cs_m']:.1f}x"
            )
    if len(rows) > 1:
        (n0, r0, _, a, _), (n1, r1, _, b, _) = rows[0], rows[-1]
        print(
            f"growth {n0} -> {n1} tests: raw data +{r1 - r0:.0f} MB; report peak +{b['rep_m'] - a['rep_m']:.0f} MB, "
            f"critical-state peak +{b['cs_m'] - a['cs_m']:.0f} MB"
        )
    sys.stdout.flush()


if __name__ == "__main__":
    raise SystemExit(main())
