"""Stress test of archive writes from the command line (the attack of issue 13, rerun).

1. Concurrent appends: two ``triaxds simulate ... -o X.nc --group simulations/<a|b>`` started together
   on one archive, ``--trials`` times; a trial is kept when both groups are in the archive (or a
   writer failed with one line and exit 2).
2. Kills: a ``triaxds simulate`` appending a large group is killed with SIGKILL at a random moment of
   its write, ``--kills`` times; a kill is survived when the archive reads back with its previous
   groups intact.  Orphans: hidden ``.NAME.*.tmp`` files left once the next write (and
   ``validate_archive``) has run.

    .venv/bin/python benchmarks/stress_archive.py [--trials 20] [--kills 34]

Prints k/n for each and the number of orphan files; not a timed benchmark.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIM = ["simulate", "--model", "model-cu", "--preset", "hostun", "--drained", "--e0", "0.7"]


def _cmd(*args):
    exe = Path(sys.executable).with_name("triaxds")
    return [str(exe) if exe.exists() else "triaxds", *args]


def concurrent_appends(tmp: Path, trials: int) -> tuple[int, int, list[str]]:
    kept, failures = 0, []
    for k in range(trials):
        out = tmp / f"c{k}.nc"
        subprocess.run(
            _cmd(*SIM, "--cu", "1.5", "--confinement", "100", "-o", str(out), "--group", "tests"),
            check=True,
            capture_output=True,
        )
        procs = [
            subprocess.Popen(
                _cmd(
                    *SIM,
                    "--cu",
                    cu,
                    "--confinement",
                    "100,400",
                    "--increments",
                    "300",
                    "-o",
                    str(out),
                    "--group",
                    f"simulations/{g}",
                ),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for g, cu in (("a", "1.2,2.5"), ("b", "3.0,4.5"))
        ]
        res = [p.communicate() + (p.returncode,) for p in procs]
        import triaxds

        groups = set(triaxds.open_archive(out).groups)
        both = {"/simulations/a", "/simulations/b"} <= groups
        one_line = all(rc == 0 or (rc == 2 and len(err.strip().splitlines()) == 1) for _, err, rc in res)
        if (both or one_line) and all(rc in (0, 2) for *_, rc in res) and (both or any(rc == 2 for *_, rc in res)):
            kept += 1
        else:
            failures.append(f"trial {k}: groups {sorted(groups)}, exits {[r[2] for r in res]}")
    return kept, trials, failures


def kills(tmp: Path, n: int, seed: int = 13) -> tuple[int, int, int, int]:
    import triaxds

    rng = random.Random(seed)
    out = tmp / "k.nc"
    subprocess.run(
        _cmd(*SIM, "--cu", "1.5", "--confinement", "100", "-o", str(out), "--group", "tests"),
        check=True,
        capture_output=True,
    )
    before = out.read_bytes()
    survived, killed_mid_write = 0, 0
    for k in range(n):
        p = subprocess.Popen(
            _cmd(
                *SIM,
                "--cu",
                ",".join(f"{1 + i / 100:.2f}" for i in range(500)),
                "--confinement",
                ",".join(("100", "400") * 250),
                "--increments",
                "2000",
                "-o",
                str(out),
                "--group",
                f"simulations/big{k}",
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 120
        while not list(tmp.glob(f".k.nc.*-{p.pid}.*.tmp")) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(rng.uniform(0.0, 0.3))  # somewhere inside the write (or just after it)
        if p.poll() is None:
            killed_mid_write += 1
        p.send_signal(signal.SIGKILL)
        p.wait()
        try:
            tree = triaxds.open_archive(out)
            ok = "/tests" in tree.groups
            if out.read_bytes() != before:  # the rename came before the kill: the new group is complete
                ok = ok and f"/simulations/big{k}" in tree.groups and tree[f"simulations/big{k}"].sizes["test"] == 500
            survived += ok
        except triaxds.TriaxdsError:
            pass
        before = out.read_bytes()
    left_after_kills = len(list(tmp.glob(".k.nc.*.tmp")))
    subprocess.run(
        _cmd(*SIM, "--cu", "2.0", "--confinement", "100", "-o", str(out), "--group", "simulations/last"),
        check=True,
        capture_output=True,
    )
    from triaxds.io.archive import validate_archive

    validate_archive(out)
    orphans = len(list(tmp.glob(".k.nc.*.tmp")))
    return survived, n, killed_mid_write, left_after_kills, orphans


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--kills", type=int, default=34)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="stress_archive_") as tmp:
        tmp = Path(tmp)
        kept, n, fails = concurrent_appends(tmp, args.trials)
        print(f"concurrent appends: both groups kept (or one clean refusal) in {kept}/{n} trials")
        for f in fails:
            print("  ", f)
        s, n, mid, left, orphans = kills(tmp, args.kills)
        print(
            f"kills: archive intact after {s}/{n} SIGKILLs ({mid} during the write); temporaries present "
            f"after the last kill: {left}; orphan files after the next write and validate: {orphans}"
        )
        modes = {oct(f.stat().st_mode & 0o777) for f in tmp.glob("*.nc")}
        umask = os.umask(0)
        os.umask(umask)
        print(f"archive modes under umask {umask:04o}: {sorted(modes)}")


if __name__ == "__main__":
    main()
