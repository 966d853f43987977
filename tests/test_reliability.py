"""Reliability of archives under concurrency, kills and hostile files (issue 13 #1, #3, #4, #5).

Each test here failed on the code before the fix: concurrent appends lost groups, a malformed
attribute crashed the reader with a raw exception, files were written 0600, and a killed writer left
its temporary file behind for ever.
"""

import hashlib
import inspect
import os
import signal
import stat
import subprocess
import sys
import textwrap
import threading
import time

import netCDF4
import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds.io import archive, atomic


def _tests(n=3, nstep=6, material="hostun"):
    eps = np.linspace(0, 0.25, nstep)
    return triaxds.build_tests(
        [
            dict(
                material=material,
                source="experiment",
                Cu=1.5 + i,
                confinement=100.0,
                drainage="drained",
                e0=0.7,
                eps_a=eps,
                q=300 * eps / (0.02 + eps),
                p=100 + 100 * eps / (0.02 + eps),
            )
            for i in range(n)
        ]
    )


def _small(name):
    return xr.Dataset({"x": ("n", [1.0, 2.0], {"units": "1", "long_name": name})})


def _python(code, **env):
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
    )


# ---------------------------------------------------------------------------------------------
# 1. lost update
# ---------------------------------------------------------------------------------------------
def _start_together(tmp_path, body: str, tags) -> list:
    """Run ``body`` (Python lines indented by 8 spaces; ``tag`` is the process's tag) in one process per
    tag, all released at once when all are ready; asserts they exit 0 and returns their (stdout, stderr)."""
    go = tmp_path / "go"
    code = f"""
        import pathlib, sys, time
        tag = sys.argv[1]
        go = pathlib.Path({str(go)!r})
        pathlib.Path({str(tmp_path)!r}, "ready_" + tag).touch()
        while not go.exists():
            time.sleep(0.002)
{body}
        print("done", tag)
    """
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(code), tag],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for tag in tags
    ]
    deadline = time.monotonic() + 120
    while not all((tmp_path / f"ready_{t}").exists() for t in tags):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        time.sleep(0.01)
    go.touch()
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * len(tags), outs
    return outs


def test_concurrent_appends_from_two_processes_keep_every_group(tmp_path):
    """Two processes append 12 groups each to one archive at the same time: all 24 survive.

    Without the lock each append reads the archive, adds its group and renames its copy over the
    file, so the other process's group written in between is lost (on the old code most rounds lose
    one).  With it, each append waits for the other (``.a.nc.lock``).
    """
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    rounds = 12
    body = f"""
        import xarray as xr
        import triaxds
        for k in range({rounds}):
            ds = xr.Dataset({{"x": ("n", [float(k), 1.0], {{"units": "1", "long_name": tag}})}})
            triaxds.to_archive(ds, {str(path)!r}, group=f"analysis/{{tag}}{{k}}")"""
    _start_together(tmp_path, body, ("a", "b"))
    tree = triaxds.open_archive(path)
    want = {f"/analysis/{t}{k}" for t in "ab" for k in range(rounds)}
    assert want <= set(tree.groups), sorted(want - set(tree.groups))
    xr.testing.assert_identical(tree["tests"].to_dataset(), _tests())
    # every write left one history line: 1 + 2 x rounds
    assert len(tree.attrs["history"].splitlines()) == 1 + 2 * rounds
    assert not list(tmp_path.glob(".a.nc.*.tmp"))


def test_a_held_lock_times_out_with_a_clear_error(tmp_path, monkeypatch):
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    monkeypatch.setattr(atomic, "LOCK_TIMEOUT", 0.3)
    holding, release = threading.Event(), threading.Event()

    def hold():
        with atomic.locked(path):
            holding.set()
            release.wait(10)

    t = threading.Thread(target=hold)
    t.start()
    try:
        holding.wait(10)
        with pytest.raises(triaxds.ArchiveError, match=r"a\.nc: another process is writing it") as err:
            triaxds.to_archive(_small("x"), path, group="analysis")
        assert len(str(err.value).splitlines()) == 1 and ".a.nc.lock" in str(err.value)
    finally:
        release.set()
        t.join()
    triaxds.to_archive(_small("x"), path, group="analysis")  # the lock is free again
    assert "/analysis" in triaxds.open_archive(path).groups


def test_lock_is_reentrant_and_released_by_a_killed_holder(tmp_path):
    path = tmp_path / "a.nc"
    with atomic.locked(path), atomic.locked(path):  # the same thread may nest (append = read + write)
        triaxds.to_archive(_tests(), path)
    p = _python(f"""
        import time
        from triaxds.io import atomic
        with atomic.locked({str(path)!r}):
            print("held", flush=True)
            time.sleep(60)
    """)
    assert p.stdout.readline().strip() == "held"
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=30)  # waits and closes the pipes (no ResourceWarning)
    with atomic.locked(path, timeout=5):  # the kernel dropped the dead holder's lock
        pass


# ---------------------------------------------------------------------------------------------
# 3. decoding hostile attributes
# ---------------------------------------------------------------------------------------------
def _poison(path, group, name, value, variable=None):
    with netCDF4.Dataset(path, "a") as nc:
        obj = nc[group] if variable is None else nc[group][variable]
        obj.setncattr_string(name, value) if isinstance(value, str) else obj.setncattr(name, value)


@pytest.mark.parametrize(
    "variable,name,value,message",
    [
        (None, "params", archive.JSON_MARKER + "{'M': 1", "attribute 'params': malformed JSON"),
        (
            "q",
            "fit",
            archive.JSON_MARKER + "[" * 200_000 + "]" * 200_000,
            "variable 'q' attribute 'fit'.*nested deeper",
        ),
        (None, "seed", archive.JSON_MARKER + "9" * 5000, "attribute 'seed'.*5000 digits"),
        (
            None,
            "big",
            archive.JSON_MARKER + '"' + "x" * (getattr(archive, "MAX_JSON_CHARS", 64 * 2**20) + 10) + '"',
            "attribute 'big'.*characters",
        ),
    ],
)
def test_hostile_json_attributes_raise_archive_error_naming_them(tmp_path, variable, name, value, message):
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    triaxds.to_archive(_small("c"), path, group="analysis")
    _poison(path, "tests", name, value, variable)
    with pytest.raises(triaxds.ArchiveError, match=message) as err:
        triaxds.open_archive(path)
    assert "a.nc:/tests" in str(err.value) and len(str(err.value)) < 400
    # the rest of the archive stays readable: another group, and the tests group of open_tests
    np.testing.assert_array_equal(archive.read_group(path, "analysis")["x"].values, [1.0, 2.0])
    with pytest.raises(triaxds.ArchiveError, match=name):
        triaxds.open_tests(path)


@pytest.mark.parametrize(
    "name,value",
    [
        (archive.STRDIM_ATTR, archive.JSON_MARKER + '"material"'),
        (archive.STRDIM_ATTR, archive.JSON_MARKER + '["nope"]'),
        (archive.STRDIM_ATTR, archive.JSON_MARKER + '[["material"]]'),
        (archive.MULTIINDEX_ATTR, archive.JSON_MARKER + '{"test": ["nope", "Cu"]}'),
        (archive.MULTIINDEX_ATTR, archive.JSON_MARKER + '{"test": "Cu"}'),
        (archive.MULTIINDEX_ATTR, archive.JSON_MARKER + "[1, 2]"),
        (archive.MULTIINDEX_ATTR, "material"),
    ],
)
def test_bad_structure_attributes_raise_archive_error(tmp_path, name, value):
    path = tmp_path / "a.nc"
    grid = _tests().triax.to_grid(step=0.05)
    triaxds.to_archive({"tests": _tests(), "fits/grid": grid}, path)
    group = "tests" if name == archive.MULTIINDEX_ATTR else "fits/grid"
    with netCDF4.Dataset(path, "a") as nc:
        if name in nc[group].ncattrs():
            nc[group].delncattr(name)
        nc[group].setncattr_string(name, value)
    with pytest.raises(triaxds.ArchiveError, match=f"attribute '{name}' is malformed"):
        triaxds.open_archive(path)
    other = "tests" if group != "tests" else "fits/grid"
    assert archive.read_group(path, other).sizes


# ---------------------------------------------------------------------------------------------
# 4. modes follow the umask
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_and_folders_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        path = tmp_path / "a.nc"
        triaxds.to_archive(_tests(), path)
        triaxds.to_archive(_small("c"), path, group="analysis")  # an append rewrites the file
        flat = archive.write_netcdf(_tests(), tmp_path / "flat.nc")
        text = atomic.write_text(tmp_path / "summary.txt", "ok\n")
        folder = atomic.make_temp_dir(tmp_path / "figs")
        plain_file = tmp_path / "plain"
        plain_file.write_text("x")
        plain_dir = tmp_path / "plain_dir"
        plain_dir.mkdir()
    finally:
        os.umask(old)
    fmode = plain_file.stat().st_mode & 0o777
    dmode = plain_dir.stat().st_mode & 0o777
    assert fmode == 0o666 & ~umask and dmode == 0o777 & ~umask
    for f in (path, flat, text):
        assert f.stat().st_mode & 0o777 == fmode, (f, oct(f.stat().st_mode))
    assert folder.stat().st_mode & 0o777 == dmode


def test_report_files_folder_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = tmp_path / "a.nc"
        triaxds.to_archive(_tests(), path)
        from triaxds.report import build_report

        out = build_report(path, tmp_path / "r.md", format="md")
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o644
    files = tmp_path / "r_files"
    assert files.is_dir() and files.stat().st_mode & 0o777 == 0o755
    assert all(f.stat().st_mode & 0o777 == 0o644 for f in files.iterdir())


def test_replacing_a_file_keeps_its_mode(tmp_path):
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    os.chmod(path, 0o640)
    triaxds.to_archive(_small("c"), path, group="analysis")
    assert path.stat().st_mode & 0o777 == 0o640


# ---------------------------------------------------------------------------------------------
# 5. nothing left behind after a kill
# ---------------------------------------------------------------------------------------------
def _kill_while_writing(path, tmp_path):
    """Start a process that appends a large group to ``path``; SIGKILL it while its temporary exists."""
    p = _python(f"""
        import numpy as np, triaxds
        eps = np.linspace(0, 0.3, 2000)
        ds = triaxds.build_tests([dict(material="m", source="Model-Cu", Cu=1 + i / 100, confinement=100.0,
                                       drainage="drained", e0=0.7, eps_a=eps, q=np.sin(eps * i) + 300 * eps,
                                       p=100 + 100 * eps) for i in range(800)])
        print("built", flush=True)
        triaxds.to_archive(ds, {str(path)!r}, group="simulations/big")
    """)
    assert p.stdout.readline().strip() == "built", p.stderr.read()
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(f".{path.name}.*-{p.pid}.*.tmp")):
        assert p.poll() is None, "the writer finished before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.002)
    time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=30)  # waits and closes the pipes
    return p.returncode


def test_sigkill_during_a_write_keeps_the_archive_and_the_next_write_cleans_up(tmp_path):
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    before = path.read_bytes()
    kills = 3
    seen = set()
    for _ in range(kills):
        assert _kill_while_writing(path, tmp_path) == -signal.SIGKILL
        assert path.read_bytes() == before  # never lost nor half-written
        # each killed writer removed its killed predecessor's temporary before writing its own
        stale = list(tmp_path.glob(".a.nc.*.tmp"))
        assert len(stale) == 1 and stale[0].name not in seen and str(os.getpid()) not in stale[0].name
        seen.add(stale[0].name)
    # a live writer's temporary (ours), a foreign file and another archive's are not touched
    mine = tmp_path / f".a.nc.{atomic._host()}-{os.getpid()}.0123abcd.tmp"
    mine.write_bytes(b"live")
    foreign = tmp_path / ".a.nc.notours.tmp"
    foreign.write_bytes(b"x")
    triaxds.to_archive(_small("c"), path, group="analysis")
    assert sorted(p.name for p in tmp_path.glob(".a.nc.*.tmp")) == sorted([mine.name, foreign.name])
    tree = triaxds.open_archive(path)
    xr.testing.assert_identical(tree["tests"].to_dataset(), _tests())


def test_validate_cleans_stale_temporaries(tmp_path):
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    assert _kill_while_writing(path, tmp_path) == -signal.SIGKILL
    assert len(list(tmp_path.glob(".a.nc.*.tmp"))) == 1
    report = archive.validate_archive(path)
    assert report.removed and not list(tmp_path.glob(".a.nc.*.tmp"))
    assert report.ok and report.groups == {"/tests": []}


def test_write_is_fsynced_before_and_after_the_rename(tmp_path, monkeypatch):
    calls = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd))[1])
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    tmp_synced = [c for c in calls if ".a.nc." in c and c.endswith(".tmp")]
    assert tmp_synced and calls.index(tmp_synced[-1]) < calls.index(str(tmp_path))


# ---------------------------------------------------------------------------------------------
# 5b. appends add their groups to a copy of the archive's bytes (issue 26)
# ---------------------------------------------------------------------------------------------
def _appended(k):
    """The k-th group the appenders below write (each value depends on k: a mix-up shows)."""
    import numpy as np
    import xarray as xr

    x = np.sin(np.arange(20_000.0) * (k + 1) / 7).reshape(100, 200) + k
    return xr.Dataset({"x": (("row", "col"), x, {"units": "kPa", "long_name": f"appended group {k}"})})


def _appender(path, first, count, **env):
    """A process that appends groups ``analysis/g<first> ...`` one after the other, printing each k written
    and the SHA-256 of the archive it left."""
    return _python(
        inspect.getsource(_appended)
        + f"""
import hashlib, pathlib
import triaxds
print("ready", flush=True)
for k in range({first}, {first + count}):
    triaxds.to_archive(_appended(k), {str(path)!r}, group=f"analysis/g{{k}}")
    print(k, hashlib.sha256(pathlib.Path({str(path)!r}).read_bytes()).hexdigest(), flush=True)
""",
        **env,
    )


def _appended_groups(tree) -> dict[int, xr.Dataset]:
    return {int(g.rsplit("/g", 1)[1]): tree[g].to_dataset() for g in tree.groups if g.startswith("/analysis/g")}


def test_an_append_writes_the_new_group_without_decoding_the_archive(tmp_path, monkeypatch):
    # issue 26: an append decoded and re-encoded every group of the archive (6-7 s beside 10,000 tests); now
    # the archive's bytes are copied and the group is added to the copy with netCDF4.  The result is the
    # archive one write of both would give
    whole, appended = tmp_path / "whole.nc", tmp_path / "appended.nc"
    triaxds.to_archive({"tests": _tests(), "fits/x": _appended(1)}, whole)
    triaxds.to_archive(_tests(), appended)

    def no_decoding(*args, **kwargs):
        raise AssertionError("the archive was decoded to append a group")

    monkeypatch.setattr(archive, "open_archive", no_decoding)
    triaxds.to_archive(_appended(1), appended, group="fits/x")
    monkeypatch.undo()
    a, b = triaxds.open_archive(whole), triaxds.open_archive(appended)
    assert len(b.attrs.pop("history").splitlines()) == 2 and len(a.attrs.pop("history").splitlines()) == 1
    xr.testing.assert_identical(a, b)
    assert not list(tmp_path.glob(".*.tmp"))
    # replacing a group rewrites the archive (netCDF cannot delete a group): the old one is gone
    triaxds.to_archive(_appended(2), appended, group="fits/x")
    xr.testing.assert_identical(triaxds.open_archive(appended)["fits/x"].to_dataset(), _appended(2))


def test_copy_bytes_gives_the_same_bytes_into_an_emptied_file(tmp_path):
    src, dst = tmp_path / "src.bin", tmp_path / "dst.bin"
    src.write_bytes(np.random.default_rng(26).bytes(3 * 2**20 + 17))  # not a whole number of blocks
    dst.write_bytes(b"x" * (5 * 2**20))  # longer than the source: nothing of it may stay
    assert atomic.copy_bytes(src, dst) in ("reflink", "copy")
    assert dst.read_bytes() == src.read_bytes()


def test_sigkill_at_random_moments_of_appends_leaves_the_old_or_the_new_archive(tmp_path):
    # issue 26: a process appending groups one after the other is killed at a random moment (while it copies
    # the archive, writes the group, fsyncs or renames).  The archive is then byte for byte the one the last
    # finished append left, or the one the append in flight would have left (it renamed before it could
    # say so): whole, readable, every earlier group kept.  Writing the group into the archive itself fails
    # here: a killed HDF5 write leaves the file changed, with or without the group
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    rng = np.random.default_rng(26)
    written: set[int] = set()
    for trial in range(5):
        before = hashlib.sha256(path.read_bytes()).hexdigest()
        first = 100 * trial
        p = _appender(path, first, 100)
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        line = p.stdout.readline()  # one append done: the first calls' costs are behind, appends follow
        time.sleep(rng.uniform(0.0, 0.5))
        p.send_signal(signal.SIGKILL)
        out, _ = p.communicate(timeout=30)
        assert p.returncode == -signal.SIGKILL, "the appender finished before it could be killed"
        done = [row.split() for row in (line + out).splitlines()]
        tree = triaxds.open_archive(path)
        have = _appended_groups(tree)
        now = set(have) - written
        assert written <= set(have), sorted(written - set(have))  # earlier trials' groups are kept
        finished = {int(k) for k, _ in done}
        assert finished <= now <= finished | {first + len(done)}, (sorted(finished), sorted(now))
        if now == finished:  # the append in flight left nothing: the archive is the last one written
            assert hashlib.sha256(path.read_bytes()).hexdigest() == (done[-1][1] if done else before)
        for k, ds in have.items():
            xr.testing.assert_identical(ds, _appended(k))
        xr.testing.assert_identical(tree["tests"].to_dataset(), _tests())
        written |= now
    triaxds.to_archive(_small("c"), path, group="analysis/last")  # cleans the killed writers' temporaries
    assert not list(tmp_path.glob(".a.nc.*.tmp"))
    assert archive.validate_archive(path).ok


def test_concurrent_appenders_both_keep_their_groups_or_one_is_told_the_archive_is_busy(tmp_path):
    # issue 26: two processes append in place at the same time; one waits for the lock up to 60 s (both
    # groups kept), the other not at all: each of its appends either lands or is refused in one line
    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    patient = _appender(path, 0, 15)
    impatient = _python(
        inspect.getsource(_appended)
        + f"""
import triaxds
for k in range(100, 115):
    try:
        triaxds.to_archive(_appended(k), {str(path)!r}, group=f"analysis/g{{k}}")
        print("wrote", k, flush=True)
    except triaxds.ArchiveError as exc:
        print("busy", k, len(str(exc).splitlines()), "another process is writing it" in str(exc), flush=True)
""",
        TRIAXDS_LOCK_TIMEOUT="0",
    )
    out_p, err_p = patient.communicate(timeout=300)
    out_i, err_i = impatient.communicate(timeout=300)
    assert patient.returncode == 0 and impatient.returncode == 0, (err_p, err_i)
    assert [line.split()[0] for line in out_p.splitlines()] == ["ready", *map(str, range(15))]  # it waited
    rows = [line.split() for line in out_i.splitlines()]
    wrote = {int(r[1]) for r in rows if r[0] == "wrote"}
    assert all(r[2:] == ["1", "True"] for r in rows if r[0] == "busy")
    assert len(rows) == 15
    have = _appended_groups(triaxds.open_archive(path))
    assert set(have) == set(range(15)) | wrote
    for k, ds in have.items():
        xr.testing.assert_identical(ds, _appended(k))


# ---------------------------------------------------------------------------------------------
# 6. non-finite and impossible values in AGS4 files
# ---------------------------------------------------------------------------------------------
_AGS_HEAD = """"GROUP","PROJ"
"HEADING","PROJ_ID","PROJ_NAME"
"UNIT","",""
"TYPE","ID","X"
"DATA","P1","synthetic"

"GROUP","TRET"
"HEADING","LOCA_ID","SAMP_TOP","SAMP_REF","SAMP_TYPE","SAMP_ID","SPEC_REF","SPEC_DPTH","TRET_TESN","TRET_CELL","TRET_PWPF","TRET_DEVF","TRET_STRN"
"UNIT","","m","","","","","m","","kPa","kPa","kPa","%"
"TYPE","ID","2DP","X","PA","ID","X","2DP","X","0DP","0DP","0DP","1DP"
"""


def _ags(tmp_path, rows, name="t.ags", grading=None):
    text = _AGS_HEAD + "".join(
        f'"DATA","BH1","{k + 1:.2f}","","","S{k}","1","{k + 1:.2f}","1","{cell}","{u}","{q}","{eps}"\n'
        for k, (cell, u, q, eps) in enumerate(rows)
    )
    if grading is not None:
        text += (
            '\n"GROUP","GRAT"\n"HEADING","LOCA_ID","SAMP_TOP","SAMP_REF","SAMP_TYPE","SAMP_ID","SPEC_REF",'
            '"SPEC_DPTH","GRAT_SIZE","GRAT_PERP"\n"UNIT","","m","","","","","m","mm","%"\n'
            '"TYPE","ID","2DP","X","PA","ID","X","2DP","2SCI","0DP"\n'
            + "".join(f'"DATA","BH1","1.00","","","G1","1","1.00","{s}","{pp}"\n' for s, pp in grading)
        )
    f = tmp_path / name
    f.write_text(text)
    return f


def test_ags4_non_finite_and_impossible_values_are_errors_naming_row_and_field(tmp_path):
    from triaxds.io.ags4 import read_ags4

    good = [(500, 400, 219, 20.0), (425, 402, 37, 1.9)]
    eff = read_ags4(_ags(tmp_path, good))["triaxial_effective"].to_dataset()
    np.testing.assert_allclose(eff.p.values, [100 + 219 / 3, 23 + 37 / 3])  # p' = cell - u + q/3
    for rows, field, msg in (
        ([good[0], (500, 400, "inf", 20.0)], "TRET_DEVF", "data row 2: non-finite value 'inf'"),
        ([good[0], (500, "-inf", 219, 20.0)], "TRET_PWPF", "non-finite value '-inf'"),
        ([good[0], (500, 400, 219, "nan")], "TRET_STRN", "non-finite value 'nan'"),
        (
            [(-500, 400, 219, 20.0)],
            "TRET_CELL",
            "data row 1: cell_pressure = -500 kPa: a total cell pressure must be positive",
        ),
    ):
        with pytest.raises(triaxds.ReadError, match=msg) as err:
            read_ags4(_ags(tmp_path, rows))
        assert err.value.field == field and "t.ags" in str(err.value)
    with pytest.raises(triaxds.ReadError, match="GRAT_SIZE.*size = 0 mm: a sieve size must be positive"):
        read_ags4(_ags(tmp_path, good, grading=[(0.0, 10), (2.0, 100)]))


def test_ags4_empty_groups_are_named_in_a_warning_and_the_history(tmp_path):
    from triaxds.io.ags4 import ags4_to_archive, read_ags4

    f = _ags(tmp_path, [("", "", "", "")] * 2, grading=[(0.063, 10), (0.2, 35), (2.0, 100)])
    with pytest.warns(UserWarning, match="t.ags: AGS4 group TRET left out: none of its rows holds a value"):
        tree = read_ags4(f)
    assert "triaxial_effective" not in tree.children and "grading" in tree.children
    out = tmp_path / "a.nc"
    with pytest.warns(UserWarning, match="group TRET left out"):
        groups = ags4_to_archive(f, out)
    assert groups == ["/ags4/t/grading"]
    history = triaxds.open_archive(out).attrs["history"]
    assert "AGS4 group TRET left out" in history and len(history.splitlines()) == 1
    # a file whose only groups are empty is refused, naming them
    only = _ags(tmp_path, [("", "", "", "")], name="only.ags")
    with pytest.raises(triaxds.ReadError, match="TRET left out"), pytest.warns(UserWarning):
        read_ags4(only)


# ---------------------------------------------------------------------------------------------
# 8. fit_M_arrays on degenerate input
# ---------------------------------------------------------------------------------------------
def test_fit_M_arrays_raises_fit_error_on_bad_input():
    from triaxds.critical_state import fit_M_arrays

    p = np.array([100.0, 200.0, 400.0])
    res = fit_M_arrays(p, 1.2 * p)
    assert res.params["M"].value == pytest.approx(1.2)  # q = M p' exactly
    for pp, qq, msg in (
        ([], [], "same number"),
        (p, 1.2 * p[:2], "same number"),
        ([100.0, np.nan], [120.0, 240.0], "NaN or inf"),
        ([100.0, 200.0], [120.0, np.inf], "NaN or inf"),
        ([-100.0, -200.0], [120.0, 240.0], "p' must be positive"),
    ):
        with pytest.raises(triaxds.FitError, match=msg):
            fit_M_arrays(pp, qq)


def test_info_escapes_terminal_sequences_in_names(tmp_path):
    """Issue 13 #8: a material name with an escape sequence is shown escaped, not sent to the terminal."""
    evil = "m\x1b[2J\x1b]0;pwned\x07\u202e"
    ds = _tests(material=evil)
    path = tmp_path / "a.nc"
    triaxds.to_archive(ds, path)
    text = "\n".join(archive.info_lines(triaxds.open_archive(path), str(path)))
    assert "\x1b" not in text and "\x07" not in text and "\u202e" not in text
    assert "materials: m\\x1b[2J\\x1b]0;pwned\\x07\\u202e" in text
    assert archive.printable("Bío-Bío") == "Bío-Bío"


# ---------------------------------------------------------------------------------------------
# 7. (library part) full disk, read-only folder, a folder as output: one line naming the cause
# ---------------------------------------------------------------------------------------------
def test_full_disk_is_named_and_the_old_archive_kept(tmp_path, monkeypatch):
    import errno

    path = tmp_path / "a.nc"
    triaxds.to_archive(_tests(), path)
    before = path.read_bytes()

    def hdf_error(self, filepath, **kw):
        with open(filepath, "wb") as fh:
            fh.write(b"\x89HDF\r\n\x1a\npartial")
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.DataTree, "to_netcdf", hdf_error)
    monkeypatch.setattr(atomic, "disk_full", lambda folder, need=2**20: True)
    monkeypatch.setattr(archive, "disk_full", lambda folder, need=2**20: True)
    with pytest.raises(triaxds.ArchiveError, match=r"a\.nc: writing failed: no space left on the device") as err:
        triaxds.to_archive(_small("c"), path, group="analysis")
    assert len(str(err.value).splitlines()) == 1 and path.read_bytes() == before
    assert not list(tmp_path.glob(".a.nc.*.tmp"))
    # a plain write (a report, a summary) that hits ENOSPC
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(triaxds.ArchiveError, match=r"r\.html: writing failed: no space left on the device"):
        atomic.write_text(tmp_path / "r.html", "<html/>")
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert not (tmp_path / "r.html").exists()
    # netCDF-C cannot create its file on a full disk and says "Permission denied" (EACCES): in a
    # writable folder with no space left, that is the full disk (measured on a full tmpfs)

    def refused(self, filepath, **kw):
        raise PermissionError(errno.EACCES, "Permission denied", str(filepath))

    monkeypatch.setattr(xr.DataTree, "to_netcdf", refused)
    with pytest.raises(triaxds.ArchiveError, match=r"a\.nc: writing failed: no space left on the device"):
        triaxds.to_archive(_small("c"), path, group="analysis")
    assert path.read_bytes() == before
    monkeypatch.setattr(atomic, "disk_full", lambda folder, need=2**20: False)  # space left: it is permissions
    with pytest.raises(triaxds.ArchiveError, match=r"a\.nc: writing failed: permission denied"):
        triaxds.to_archive(_small("c"), path, group="analysis")


def test_read_only_folder_and_folder_as_output_are_one_line_errors(tmp_path, monkeypatch):
    import errno

    out = tmp_path / "ro"
    out.mkdir()
    real_open = os.open

    def ro(p, flags, mode=0o777, **kw):
        if str(p).startswith(str(out)) and flags & os.O_CREAT:
            raise OSError(errno.EROFS, "Read-only file system", str(p))
        return real_open(p, flags, mode, **kw)

    monkeypatch.setattr(os, "open", ro)
    with pytest.raises(triaxds.ArchiveError, match=r"ro/a\.nc: cannot write in .*ro .*read-only file system"):
        triaxds.to_archive(_tests(), out / "a.nc")
    with pytest.raises(triaxds.ArchiveError, match=r"report\.html: cannot write in .*read-only file system"):
        atomic.write_text(out / "report.html", "x")
    monkeypatch.setattr(os, "open", real_open)
    for writer in (lambda p: triaxds.to_archive(_tests(), p), lambda p: atomic.write_text(p, "x")):
        with pytest.raises(triaxds.ArchiveError, match="is a folder; give the name of a file"):
            writer(out)


def test_concurrent_imports_into_one_tests_group_keep_every_test(tmp_path):
    """Four processes import tests into the one /tests group of an archive at the same time, through the
    command line's ``import table`` (``cli.main``, which appends with append_tests): every test survives.
    The old importer read and merged the group before taking the lock, so most of the writes were lost
    (60 of 80 in a rerun)."""
    path = tmp_path / "a.nc"
    rounds = 3
    src = tmp_path / "t.txt"
    src.write_text("eps  q  ev\n[%]  [kPa]  [%]\n\n0 0 0\n1 50 0.1\n2 80 0.15\n3 90 0.1\n")
    body = f"""
        from triaxds.cli import main
        for k in range({rounds}):
            rc = main(["import", "table", {str(src)!r}, "--columns", "eps=eps_a,q=q,ev=eps_v", "--material", "m",
                       "--drainage", "drained", "--confinement", "100", "--e0", "0.7", "--test-id", f"{{tag}}{{k}}",
                       "-o", {str(path)!r}])
            assert rc == 0"""
    tags = ("a", "b", "c", "d")
    _start_together(tmp_path, body, tags)
    ids = sorted(str(x) for x in triaxds.open_tests(path)["test_id"].values)
    assert ids == sorted(f"{t}{k}" for t in tags for k in range(rounds))


@pytest.mark.parametrize("value", ["abc", "nan"])
def test_a_bad_lock_timeout_is_a_clear_error_at_the_write_not_a_traceback_at_import(tmp_path, monkeypatch, value):
    """$TRIAXDS_LOCK_TIMEOUT = abc (or empty) gave a traceback at import in every verb, and nan waited for
    ever (issue 29): the variable is read at each write and a value that is no number of seconds >= 0 is
    a one-line error naming it (in a fresh process: the import itself must pass)."""
    for other in ("", "-1", "inf"):  # the same rule, in this process
        monkeypatch.setenv("TRIAXDS_LOCK_TIMEOUT", other)
        with pytest.raises(triaxds.ArchiveError, match="TRIAXDS_LOCK_TIMEOUT"):
            atomic.lock_timeout()
    env = dict(os.environ, TRIAXDS_LOCK_TIMEOUT=value)
    prog = tmp_path / "p.nc"
    r = subprocess.run(
        [sys.executable, "-m", "triaxds.cli", "simulate", "--model", "model-cu", "--preset", "hostun", "--cu", "2",
         "--confinement", "100", "--e0", "0.8", "--drained", "--increments", "50", "-o", str(prog)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "TRIAXDS_LOCK_TIMEOUT" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not prog.exists()


def test_writes_go_through_a_link_and_refuse_what_is_not_a_file(tmp_path):
    # issue 29 #7: the rename replaced a symbolic link (the real archive left as it was) and turned a
    # device into a regular file; a planted lock link was followed
    from triaxds.exceptions import ArchiveError

    real = tmp_path / "data" / "real.nc"
    real.parent.mkdir()
    link = tmp_path / "a.nc"
    link.symlink_to(real)
    archive.to_archive(_tests(2), link)
    archive.to_archive(_tests(3, material="glass_beads"), link, group="simulations/other")
    assert link.is_symlink()  # written through the link: the link is kept, its target holds both writes
    tree = triaxds.open_archive(real)
    assert {"/tests", "/simulations/other"} <= set(tree.groups)
    tree.close()
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ArchiveError, match="not a regular file"):
        atomic.write_text(fifo, "x")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # still a pipe, not a file put in its place
    target = tmp_path / "elsewhere"
    atomic.lock_path(tmp_path / "b.nc").symlink_to(target)
    with pytest.raises(ArchiveError, match="symbolic link"):
        archive.to_archive(_tests(2), tmp_path / "b.nc")
    assert not target.exists() and not (tmp_path / "b.nc").exists()


def test_validate_reads_a_read_only_folder_and_writes_nothing(tmp_path):
    # issue 29 #8: validate took the write lock: it failed on read-only folders and left .NAME.lock files
    # (as root the folder stays writable; what is checked is that nothing is written)
    folder = tmp_path / "ro"
    folder.mkdir()
    arch = folder / "a.nc"
    archive.to_archive(_tests(2), arch)
    atomic.lock_path(arch).unlink()
    before = sorted(p.name for p in folder.iterdir())
    folder.chmod(0o555)
    try:
        report = archive.validate_archive(arch)
        assert report.ok
    finally:
        folder.chmod(0o755)
    assert sorted(p.name for p in folder.iterdir()) == before  # no lock file, nothing else


def test_the_json_attributes_of_an_archive_are_bounded_in_all(tmp_path, monkeypatch):
    # issue 29 #10: a 60 MB JSON attribute (under the per-attribute bound) made `info` take 43 s and 3.3 GB;
    # the archive's JSON attributes together are bounded too, checked before anything is decoded
    path = tmp_path / "a.nc"
    archive.to_archive(_tests(2), path)
    for k in range(3):
        archive.to_archive(_tests(1).assign_attrs(notes={"x": "y" * 600}), path, group=f"simulations/s{k}")
    triaxds.open_archive(path).close()  # within the bound
    monkeypatch.setattr(archive, "MAX_ARCHIVE_JSON_CHARS", 1500)
    with pytest.raises(
        triaxds.exceptions.ArchiveError, match=r"JSON attributes hold 1,8\d\d characters.*largest is /simulations/s"
    ):
        triaxds.open_archive(path)
