"""The scripted attack campaign of issue 29 (reliability): counts what a hostile user can break.

Concurrent same-group imports kept k/n, kills survived, tracebacks, user files lost or changed.  Run from
an empty folder, as root for the full-disk part (it mounts nothing: make a 200 KiB tmpfs at /mnt/full
first, else that part is skipped): python /path/to/checkout/tools/attack_campaign.py /path/to/checkout
"""

import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(sys.argv[1]).resolve()
TRIAXDS = str(REPO / ".venv/bin/triaxds")
PY = str(REPO / ".venv/bin/python")
FIX = REPO / "tests/data/fixtures"
WORK = Path.cwd()
LOG = open(WORK / "attack.log", "w")
counts = {"calls": 0, "tracebacks": 0, "lost": 0}
tracebacks = []


def run(args, env=None, timeout=300, expect=None):
    counts["calls"] += 1
    e = dict(os.environ)
    e.update(env or {})
    t0 = time.time()
    try:
        p = subprocess.run([TRIAXDS, *args], capture_output=True, text=True, errors="replace", env=e, timeout=timeout)
    except subprocess.TimeoutExpired:
        LOG.write(f"TIMEOUT {args}\n")
        return None
    dt = time.time() - t0
    out = p.stdout + p.stderr
    if "Traceback" in out or "Exception ignored" in out:
        counts["tracebacks"] += 1
        tracebacks.append((args, out[-1500:]))
    LOG.write(f"rc={p.returncode} {dt:.1f}s {args!r}\n  {p.stderr.strip()[-300:]}\n")
    if expect is not None and (p.returncode == 0) != expect:
        LOG.write(f"  UNEXPECTED rc (expected ok={expect})\n")
    return p


def digest(path):
    path = Path(path)
    if path.is_dir():
        return tuple(sorted((str(f.relative_to(path)), digest(f)) for f in path.rglob("*") if f.is_file()))
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def guarded(paths, args, **kw):
    before = {p: digest(p) for p in paths}
    p = run(args, **kw)
    for q, d in before.items():
        if digest(q) != d:
            counts["lost"] += 1
            LOG.write(f"  LOST/CHANGED {q} by {args}\n")
    return p


def n_tests(path):
    code = (
        "import sys, xarray as xr\n"
        "try:\n ds = xr.open_dataset(sys.argv[1], group='tests'); print(ds.sizes.get('test', 0))\n"
        "except Exception as e: print('ERR', e)\n"
    )
    p = subprocess.run([PY, "-c", code, str(path)], capture_output=True, text=True)
    return p.stdout.strip()


IMPORT = [
    "--columns",
    "Axial strain=eps_a,Volumetric strain=eps_v,Deviator stress=q,Mean effective stress=p,Void ratio=e,eta = q/p=ignore",
    "--material",
    "gl",
    "--drainage",
    "drained",
]
SRC = FIX / "gl_0.2_aligned_units_row.txt"


def base_archive(name="base.nc"):
    path = WORK / name
    if path.exists():
        path.unlink()
    for i in range(3):
        run(["import", "table", str(SRC), *IMPORT, "--test-id", f"T{i}", "--cu", str(1.2 + i), "-o", str(path)])
    return path


def concurrent_imports(rounds=20, k=4):
    kept = 0
    for r in range(rounds):
        out = WORK / f"conc_{r}.nc"
        procs = [
            subprocess.Popen(
                [TRIAXDS, "import", "table", str(SRC), *IMPORT, "--test-id", f"R{r}_{j}", "-o", str(out)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for j in range(k)
        ]
        for p in procs:
            o, e = p.communicate()
            counts["calls"] += 1
            if "Traceback" in o + e:
                counts["tracebacks"] += 1
                tracebacks.append((["concurrent import"], (o + e)[-1500:]))
        n = n_tests(out)
        kept += int(n) if n.isdigit() else 0
        LOG.write(f"concurrent round {r}: {n}\n")
    return kept, rounds * k


def kills(n=30):
    survived = 0
    path = base_archive("kill.nc")
    for i in range(n):
        before = n_tests(path)
        verb = i % 3
        if verb == 0:
            args = ["import", "table", str(SRC), *IMPORT, "--test-id", f"K{i}", "-o", str(path)]
        elif verb == 1:
            args = ["critical-state", str(path)]
        else:
            args = ["export", str(path), "--format", "xlsx", "-o", str(WORK / "kill.xlsx")]
        p = subprocess.Popen([TRIAXDS, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(random.uniform(1.0, 4.0))
        p.send_signal(signal.SIGKILL)
        p.wait()
        counts["calls"] += 1
        after = n_tests(path)
        v = run(["validate", str(path)])
        ok = after.isdigit() and int(after) >= int(before) and v is not None and v.returncode == 0
        survived += ok
        LOG.write(f"kill {i} {args[0]}: tests {before}->{after} validate rc={v.returncode if v else None} ok={ok}\n")
    return survived, n


def wrong_options(base):
    md = WORK / "rep.md"
    files = WORK / "rep_files"
    files.mkdir(exist_ok=True)
    (files / "mine.txt").write_text("user notes")
    keep = [base, files / "mine.txt"]
    guarded(keep, ["report", str(base), "-o", str(base)], expect=False)
    guarded(keep, ["export", str(base), "--format", "xlsx", "-o", str(base)], expect=False)
    guarded(keep, ["export", str(base), "--format", "csv", "--layout", "long", "-o", str(base)], expect=False)
    guarded(keep, ["calibrate", str(base), "--model", "model-cu", "--preset", "hostun", "-o", str(base)], expect=False)
    guarded([files / "mine.txt"], ["report", str(base), "-o", str(md)])
    link = WORK / "link.nc"
    if link.exists() or link.is_symlink():
        link.unlink()
    link.symlink_to(base)
    run(["validate", str(link)], expect=True)
    ro = WORK / "ro"
    ro.mkdir(exist_ok=True)
    shutil.copy(base, ro / "a.nc")
    os.chmod(ro, 0o555)
    before = set(os.listdir(ro))
    run(["validate", str(ro / "a.nc")])
    if set(os.listdir(ro)) != before:
        LOG.write("  validate wrote into a read-only folder\n")
        counts["lost"] += 1
    os.chmod(ro, 0o755)


def bad_inputs(base):
    b = str(base)
    params = WORK / "p"
    params.mkdir(exist_ok=True)
    bad_params = {
        "int.toml": "parameters = 5\n",
        "str.toml": 'parameters = "abc"\n',
        "list.toml": "parameters = [1,2]\n",
        "opts.toml": 'model = "model_cu"\nmodel_options = "x"\n[parameters]\nG0 = 1\n',
        "big.toml": "[parameters]\nG0 = " + "9" * 400 + "\n",
        "deep.json": "[" * 3000 + "]" * 3000,
        "null.json": '{"parameters": null}',
    }
    for name, text in bad_params.items():
        (params / name).write_text(text)
        run(["simulate", "--like", b, "--params", str(params / name), "-o", str(WORK / "sim.nc")], expect=False)
    for g in ["../x", "/", "", "comparison/../tests"]:
        run(["compare", b, "--group", g], expect=False)
        run(["critical-state", b, "--group", g], expect=False)
        run(
            ["calibrate", b, "--model", "model-cu", "--preset", "hostun", "--name", g, "-o", str(WORK / "c.toml")],
            expect=False,
        )
    run(["calibrate", b, "--model", "model-cu", "--material", "nosuch", "-o", str(WORK / "c.toml")], expect=False)
    run(
        [
            "simulate",
            "--model",
            "model-cu",
            "--preset",
            "hostun",
            "--like",
            b,
            "--increments",
            "1e11",
            "-o",
            str(WORK / "s.nc"),
        ],
        expect=False,
    )
    run(["compare", b, "--step", "1e-12"], expect=False)
    run(["compare", b, "--step", "inf"], expect=False)
    run(["compare", b, "--e0-tol", "nan"], expect=False)
    run(["fit-csl", b, "--xi", "inf"], expect=False)
    run(["import", "table", "/dev/zero", *IMPORT, "-o", str(WORK / "z.nc")], expect=False)
    run(
        [
            "import",
            "gdslab",
            str(SRC),
            "--diameter-mm",
            "1e308",
            "--material",
            "x",
            "--cu",
            "1.5",
            "-o",
            str(WORK / "g.nc"),
        ],
        expect=False,
    )
    run(["info", b], env={"TRIAXDS_LOCK_TIMEOUT": "abc"})
    run(
        ["import", "table", str(SRC), *IMPORT, "--test-id", "L", "-o", str(WORK / "lt.nc")],
        env={"TRIAXDS_LOCK_TIMEOUT": "nan"},
        expect=False,
    )
    run(
        ["import", "table", str(SRC), *IMPORT, "--test-id", "L", "-o", str(WORK / "lt.nc")],
        env={"TRIAXDS_LOCK_TIMEOUT": ""},
    )
    weird = WORK / os.fsdecode(b"caf\xe9.nc")
    shutil.copy(base, weird)
    for verb in (["info"], ["validate"], ["critical-state"], ["report", "-o", str(WORK / "w.html")]):
        run([verb[0], str(weird), *verb[1:]])
    # names a spreadsheet would run: control characters and formulae
    for name in ['=HYPERLINK("http://x")', "bad\x07bell", "line\nbreak"]:
        out = WORK / f"name_{abs(hash(name))}.nc"
        run(
            [
                "import",
                "table",
                str(SRC),
                *IMPORT[:-4],
                "--material",
                name,
                "--drainage",
                "drained",
                "--test-id",
                "N",
                "-o",
                str(out),
            ]
        )
        run(["export", str(out), "--format", "xlsx", "-o", str(WORK / "n.xlsx")])
    # options of the workbook reader, without and then with a column mapping
    wb = str(REPO / "tests/data/workbooks/TRIAX10m.xls.xlsx")
    plain = ["--material", "x", "--drainage", "drained"]
    for opt in (["--sheet", "nosuch"], ["--sheet", "99"], ["--header", "garbage"], ["--drained-u-tolerance", "nan"]):
        run(["import", "table", wb, *opt, *plain, "-o", str(WORK / "wb.nc")], expect=False)
    cols = [
        "--columns",
        "Stage Number=stage_number,Time since start of test=time,Axial Strain=eps_a,Deviator Stress=q,"
        "Radial Pressure=cell_pressure,Pore Pressure=pore_pressure",
        "--units",
        "time=s,eps_a=%,q=kPa,cell_pressure=kPa,pore_pressure=kPa",
        "--e0",
        "nan",
        "--material",
        "x",
        "--drainage",
        "drained",
    ]
    for opt in (
        ["--drained-u-tolerance", "nan"],
        ["--drained-u-tolerance", "-1"],
        ["--stage-number", "-3"],
        ["--stage-number", "1e308"],
        ["--header", "e0=nosuch"],
        ["--header", "=e0"],
        ["--sheet", ""],
    ):
        run(["import", "table", wb, *cols, *opt, "-o", str(WORK / "wb2.nc")], expect=False)
    fake = WORK / "fake.xlsx"
    fake.write_bytes(b"PK\x03\x04not a zip at all")
    run(
        ["import", "table", str(fake), "--material", "x", "--drainage", "drained", "-o", str(WORK / "wb.nc")],
        expect=False,
    )
    fake2 = WORK / "text.xls"
    fake2.write_text("a,b\n1,2\n")
    run(
        ["import", "table", str(fake2), "--material", "x", "--drainage", "drained", "-o", str(WORK / "wb.nc")],
        expect=False,
    )
    (WORK / "empty.ods").write_bytes(b"")
    run(
        [
            "import",
            "table",
            str(WORK / "empty.ods"),
            "--material",
            "x",
            "--drainage",
            "drained",
            "-o",
            str(WORK / "wb.nc"),
        ],
        expect=False,
    )


def full_disk(base):
    full = Path("/mnt/full")
    if not os.path.ismount(full):
        LOG.write("no /mnt/full tmpfs: full-disk attacks skipped\n")
        return
    for f in full.iterdir():
        f.unlink() if f.is_file() else shutil.rmtree(f)
    (full / "keep.xlsx").write_bytes(b"old contents")
    with open(full / "filler", "wb", buffering=0) as fh:  # fill the disk to the last block
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError:
            pass
    guarded(
        [full / "keep.xlsx"], ["export", str(base), "--format", "xlsx", "-o", str(full / "keep.xlsx")], expect=False
    )
    guarded(
        [full / "keep.xlsx"],
        ["export", str(base), "--format", "csv", "--layout", "long", "-o", str(full / "l.csv")],
        expect=False,
    )
    guarded([full / "keep.xlsx"], ["report", str(base), "-o", str(full / "r.html")], expect=False)
    shutil.copy(SRC, WORK / "src.txt")
    guarded(
        [full / "keep.xlsx"],
        ["import", "table", str(SRC), *IMPORT, "--test-id", "F", "-o", str(full / "a.nc")],
        expect=False,
    )


def main():
    t0 = time.time()
    base = base_archive()
    run(["critical-state", str(base)])
    results = {}
    results["concurrent"] = concurrent_imports()
    results["kills"] = kills()
    wrong_options(base)
    bad_inputs(base)
    full_disk(base)
    kept, n = results["concurrent"]
    survived, kills_n = results["kills"]
    print(f"concurrent same-group imports kept {kept}/{n}")
    print(f"kills survived {survived}/{kills_n}")
    print(f"calls {counts['calls']}, tracebacks {counts['tracebacks']}, user files lost/changed {counts['lost']}")
    print(f"time {time.time() - t0:.0f} s")
    for args, out in tracebacks:
        print("=" * 60, args, out, sep="\n")


if __name__ == "__main__":
    main()
