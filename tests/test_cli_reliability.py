"""Issue 13 #7 and #8 on the command line: one line and exit 2 where a traceback (or exit 0) was.

Each call below raised a traceback or exited 0 on the code before the fix.
"""

import errno
import itertools
import os
import signal
import subprocess
import sys
import textwrap
import time

import netCDF4
import numpy as np
import pytest

import triaxds
from triaxds.cli import main

SIM = ["simulate", "--model", "model-cu", "--preset", "hostun", "--cu", "2", "--confinement", "100", "--drained"]


def _run(capsys, *argv):
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(rc, err, *needles):
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)


@pytest.fixture
def archive(tmp_path, capsys):
    out = tmp_path / "a.nc"
    assert _run(capsys, *SIM, "--e0", "0.7", "-o", out)[0] == 0
    return out


def test_bad_numbers_and_names_are_refused(tmp_path, capsys):
    out = tmp_path / "x.nc"
    base = ["simulate", "--model", "model-cu", "--preset", "hostun", "--drained", "-o", out]
    for cu, conf, e0, needle in (
        ("inf", "100", "0.7", "'Cu' has 1 non-finite value(s) (inf)"),
        ("2", "100", "inf", "'e0' has 1 non-finite value(s) (inf)"),
        ("2", "-inf", "0.7", "'confinement' has 1 non-finite value(s) (-inf)"),
    ):
        _one_line(*_run(capsys, *base, "--cu", cu, f"--confinement={conf}", "--e0", e0)[::2], needle)
    _one_line(*_run(capsys, *SIM, "--e0", "0.7", "--material", "", "-o", out)[::2], "--material: must not be empty")
    assert not out.exists()
    f = tmp_path / "t.csv"
    f.write_text("eps,q\n0,0\n1,10\n2,15\n")
    table = [
        "import",
        "table",
        f,
        "--columns",
        "eps=eps_a,q=q",
        "--units",
        "eps_a=%,q=kPa",
        "--cu",
        "1.5",
        "--drainage",
        "drained",
        "--confinement",
        "100",
        "--e0",
        "0.7",
        "-o",
        out,
    ]
    _one_line(*_run(capsys, *table, "--material", "  ")[::2], "--material: must not be empty")
    _one_line(*_run(capsys, *table, "--material", "m", "--delimiter", "")[::2], "--delimiter: must not be empty")
    g = tmp_path / "g.csv"
    g.write_text("Stage Number,Axial Displacement (mm)\n1,0\n")
    gds = [
        "import",
        "gdslab",
        g,
        "--diameter-mm",
        "50",
        "--material",
        "m",
        "--cu",
        "2",
        "--drainage",
        "drained",
        "--e0",
        "0.7",
        "-o",
        out,
    ]
    _one_line(*_run(capsys, *gds, "--height-mm", "inf")[::2], "dimensions must be positive and finite: height_mm = inf")


def test_binary_parameter_file(tmp_path, capsys):
    binary = tmp_path / "p.toml"
    binary.write_bytes(bytes(range(256)) * 3)
    _one_line(
        *_run(capsys, *SIM, "--e0", "0.7", "--params", binary, "-o", tmp_path / "x.nc")[::2],
        "p.toml: not a UTF-8 text file",
    )


def test_info_on_a_foreign_netcdf_and_escaped_names(tmp_path, capsys, archive):
    foreign = tmp_path / "foreign.nc"
    with netCDF4.Dataset(foreign, "w") as nc:
        nc.createDimension("x", 2)
        nc.createVariable("v", "f8", ("x",))[:] = [1.0, 2.0]
    _one_line(*_run(capsys, "info", foreign)[::2], "not a triaxds archive")
    eps = np.linspace(0, 0.2, 5)
    evil = triaxds.build_tests(
        [
            dict(
                material="sand\x1b]0;owned\x07\x1b[2J",
                source="experiment",
                Cu=1.5,
                confinement=100.0,
                drainage="drained",
                e0=0.7,
                eps_a=eps,
                q=100 * eps,
                p=100 + 30 * eps,
            )
        ]
    )
    path = tmp_path / "evil.nc"
    triaxds.to_archive(evil, path)
    for verb in ("info", "validate"):
        rc, out, _err = _run(capsys, verb, path)
        assert rc == 0 and "\x1b" not in out and "\x07" not in out, out
    assert "materials: sand\\x1b]0;owned\\x07\\x1b[2J" in _run(capsys, "info", path)[1]


def test_report_to_a_folder_a_read_only_folder_and_a_full_disk(tmp_path, capsys, archive, monkeypatch):
    folder = tmp_path / "out"
    folder.mkdir()
    _one_line(*_run(capsys, "report", archive, "-o", folder)[::2], "is a folder")
    real_open = os.open

    def read_only(p, flags, mode=0o777, **kw):
        if str(p).startswith(str(folder)) and flags & os.O_CREAT:
            raise OSError(errno.EROFS, "Read-only file system", str(p))
        return real_open(p, flags, mode, **kw)

    monkeypatch.setattr(os, "open", read_only)
    _one_line(*_run(capsys, "report", archive, "-o", folder / "r.html")[::2], "read-only file system")
    monkeypatch.setattr(os, "open", real_open)

    def reproduce_read_only(*a, **k):  # reproduce makes its folder first: a plain OSError of the file system
        raise PermissionError(errno.EACCES, "Permission denied", str(folder / "demo"))

    import triaxds.reproduce as rep

    monkeypatch.setattr(rep, "reproduce", reproduce_read_only)
    _one_line(*_run(capsys, "reproduce", "--out", folder / "demo")[::2], "demo: permission denied")
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    _one_line(*_run(capsys, "report", archive, "-o", tmp_path / "r.html")[::2], "no space left on the device")
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert not (tmp_path / "r.html").exists()


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="POSIX file-size limit")
@pytest.mark.parametrize("fmt", ["xlsx", "csv"])
def test_export_on_a_full_disk_says_one_line_and_keeps_the_old_file(tmp_path, archive, fmt):
    # a file-size limit is a full disk for the process: writes past it fail with EFBIG, as with ENOSPC;
    # openpyxl saved straight to the file left its zip open, and "Exception ignored ... Traceback" followed
    target = tmp_path / f"keep.{fmt}"
    target.write_bytes(b"the user's previous export")
    script = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))
        from triaxds.cli import main
        sys.exit(main(["export", {str(archive)!r}, "--format", "{fmt}", "--layout", "long", "-o", {str(target)!r}]))
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr
    assert target.read_bytes() == b"the user's previous export"
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]


def test_validate_cleans_up_after_a_killed_writer(tmp_path, capsys, archive):
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
        import numpy as np, triaxds
        eps = np.linspace(0, 0.3, 2000)
        ds = triaxds.build_tests([dict(material="m", source="Model-Cu", Cu=1 + i / 100, confinement=100.0,
                                       drainage="drained", e0=0.7, eps_a=eps, q=300 * eps + i, p=100 + 100 * eps)
                                  for i in range(800)])
        triaxds.to_archive(ds, {str(archive)!r}, group="simulations/big")
    """),
        ]
    )
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(f".a.nc.*-{p.pid}.*.tmp")):
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.002)
    p.send_signal(signal.SIGKILL)
    p.wait()
    rc, out, _err = _run(capsys, "validate", archive)
    assert rc == 0 and "removed .a.nc." in out and "(left by a killed writer)" in out and "OK (1 tests)" in out
    assert not list(tmp_path.glob(".a.nc.*.tmp"))


def test_closed_pipe_is_not_an_error():
    """``triaxds info X | head -1``: the reader closes the pipe; triaxds stops quietly, no error line."""
    import subprocess
    import sys
    from importlib import resources

    archive = resources.files("triaxds") / "data" / "dem_campaign.nc"
    proc = subprocess.Popen(
        [sys.executable, "-m", "triaxds.cli", "info", str(archive)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before triaxds writes
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert proc.wait(timeout=120) == 0
    assert "Broken pipe" not in err and "Traceback" not in err


def test_a_report_or_export_over_its_own_archive_is_refused(tmp_path, capsys):
    """``report a.nc -o a.nc`` and ``export a.nc --format xlsx -o a.nc`` replaced the archive and exited 0
    (issue 29 item 3): refused in one line, the archive the same bytes, through a link too."""
    import hashlib

    import triaxds
    from triaxds.cli import main

    arch = tmp_path / "a.nc"
    triaxds.to_archive(triaxds.test_programme(material="m", Cu=1.5, confinement=100.0, e0=0.7, eps_max=0.1), arch)
    link = tmp_path / "link.nc"
    link.symlink_to(arch)
    before = hashlib.sha256(arch.read_bytes()).hexdigest()
    for args in (
        ["report", arch, "-o", arch],
        ["export", arch, "--format", "xlsx", "-o", arch],
        ["export", arch, "--format", "csv", "--layout", "long", "-o", link],
    ):
        assert main([str(a) for a in args]) == 2, args
        err = capsys.readouterr().err
        assert "is the input" in err and len(err.strip().splitlines()) == 1, err
    assert hashlib.sha256(arch.read_bytes()).hexdigest() == before and link.is_symlink()


@pytest.mark.parametrize(
    "args",
    [
        ["compare", "x.nc", "--step", "inf"],
        ["compare", "x.nc", "--step", "1e-12"],
        ["compare", "x.nc", "--e0-tol", "nan"],
        ["compare", "x.nc", "--e0-tol", "-1"],
        ["critical-state", "x.nc", "--window", "1e308"],
        ["critical-state", "x.nc", "--max-delta-e", "1e308"],
        ["fit-csl", "x.nc", "--xi", "inf"],
        ["fit-csl", "x.nc", "--xi", "1e9"],
        ["import", "gdslab", "f.txt", "--height-mm", "1e308", "--diameter-mm", "50", "--material", "m", "-o", "a.nc"],
        ["import", "gdslab", "f.txt", "--height-mm", "100", "--diameter-mm", "1e308", "--material", "m", "-o", "a.nc"],
        ["reproduce", "--out", "d", "--run-dem", "--workers", "0"],
        ["simulate", "--model", "model-cu", "--cu", "2", "--confinement", "100", "--e0", "0.8", "--drained",
         "--increments", "1e11", "-o", "s.nc"],
    ],
)  # fmt: skip
def test_absurd_or_non_finite_options_are_refused_in_one_line(args, tmp_path, monkeypatch, capsys):
    """Options that wrote an all-NaN comparison with status ok, waited, ran out of memory or silently became
    another value (issue 29): each is one line and exit 2, and nothing is written."""
    from triaxds.cli import main

    monkeypatch.chdir(tmp_path)
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse's error exit
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    bad = next(
        a
        for a, v in itertools.pairwise(args)
        if a.startswith("--") and v in ("inf", "nan", "-1", "0", "1e308", "1e9", "1e11", "1e-12")
    )
    assert bad in err or bad.lstrip("-").replace("-", "_") in err, (bad, err)  # the option, not the missing file
    assert not list(tmp_path.iterdir())


def test_a_group_of_another_kind_is_replaced_only_when_forced(archive, capsys):
    # issue 29 #3: compare/calibrate --group <a group of another kind> replaced it and validate said OK
    assert _run(capsys, "critical-state", archive, "--group", "simulations/model_cu")[0] == 0
    cmp = ["compare", archive, "--reference", "simulations/model_cu", "--candidates", "simulations/model_cu"]
    for target, held in (("simulations/model_cu", "tests"), ("critical_state", "critical_state")):
        rc, out, err = _run(capsys, *cmp, "--group", target)
        _one_line(rc, err, f"/{target} holds a {held} group", "writing a comparison group there", "--force")
    tree = triaxds.open_archive(archive)
    assert tree["/simulations/model_cu"].to_dataset().sizes["test"] == 1  # both kept as they were
    assert "p_cs" in tree["/critical_state"].to_dataset()
    tree.close()
    # replaced on purpose: then validate names the group that is not what its path says
    assert _run(capsys, *cmp, "--group", "critical_state", "--force")[0] == 0
    rc, out, err = _run(capsys, "validate", archive)
    assert (
        rc != 0
        and "/critical_state" in out + err
        and "holds a comparison group at the path of a critical_state group" in out + err
    )


@pytest.mark.parametrize("bad", ["../x", "/", "", "comparison/../tests"])
def test_names_that_are_no_group_are_refused_in_one_line(archive, capsys, bad):
    # issue 29: these gave KeyError tracebacks, or wrote to the default group without a word
    needle = "'/' is the archive's root" if bad in ("/", "") else "plain names"
    for argv in (
        ["compare", archive, "--reference", bad, "--candidates", "simulations/model_cu"],
        ["critical-state", archive, "--group", bad],
        [*SIM, "--e0", "0.7", "-o", archive, "--group", bad],
    ):
        _one_line(*_run(capsys, *argv)[::2], needle)
    cal = ["calibrate", archive, "--model", "model-cu", "--preset", "hostun", "--vary", "D", "--name", bad]
    rc, _, err = _run(capsys, *cal, "--tests", "x", "-o", archive.with_suffix(".toml"))
    _one_line(rc, err, "calibration name")
    tree = triaxds.open_archive(archive)
    assert sorted(tree.groups) == ["/", "/simulations", "/simulations/model_cu"]  # nothing written anywhere
    tree.close()


@pytest.mark.parametrize(
    "body, needle",
    [
        ('model = "Model-Cu"\nparameters = 5\n', "'parameters' must be a table"),
        ('model = "Model-Cu"\nparameters = "abc"\n', "'parameters' must be a table"),
        ('model = "Model-Cu"\nparameters = [1, 2]\n', "'parameters' must be a table"),
        ('model = "Model-Cu"\nmodel_options = "x"\n[parameters]\nphi_mu = 30\n', "'model_options' must be a table"),
        ("model = 5\n[parameters]\nphi_mu = 30\n", "'model' must be a name"),
        ('model = "Model-Cu"\nx = ' + "[" * 3000 + "]" * 3000 + "\n[parameters]\nphi_mu = 30\n", "nested too deeply"),
    ],
)
def test_malformed_parameter_files_are_one_line_errors(tmp_path, capsys, body, needle):
    # issue 29: each of these raised TypeError, ValueError or RecursionError
    params = tmp_path / "p.toml"
    params.write_text(body)
    argv = ["simulate", "--params", params, "--cu", "2", "--confinement", "100", "--e0", "0.7", "--drained"]
    _one_line(*_run(capsys, *argv, "-o", tmp_path / "s.nc")[::2], needle, str(params))
    assert not (tmp_path / "s.nc").exists()


def test_a_parameter_of_hundreds_of_digits_is_refused_by_name():
    from triaxds.exceptions import ModelError
    from triaxds.models import CuParameters

    good = CuParameters.from_dict(triaxds.PRESETS["hostun"]["parameters"]).to_dict()
    with pytest.raises(ModelError, match="'phi_mu' is too large \\(400 digits\\)"):
        CuParameters.from_dict({**good, "phi_mu": int("9" * 400)})


def test_a_device_given_as_a_table_is_refused_at_once(tmp_path, capsys):
    # issue 29: `import table /dev/zero` read for ever and ended in MemoryError
    out = tmp_path / "z.nc"
    argv = ["import", "table", "/dev/zero", "--columns", "a=eps_a", "--drainage", "drained", "-o", out]
    _one_line(*_run(capsys, *argv)[::2], "/dev/zero: is not a regular file")
    assert not out.exists()


def test_fits_of_earlier_critical_states_are_stale_and_replaced_as_a_family(tmp_path, capsys):
    # issue 29 #4: re-running critical-state with other thresholds left the old fits, shown as current
    arch = tmp_path / "pv.nc"
    sim = ["simulate", "--model", "model-cu", "--preset", "hostun", "--cu", "2", "--drained"]
    assert _run(capsys, *sim, "--confinement", "100,200,400", "--e0", "0.85", "-o", arch)[0] == 0
    assert _run(capsys, "critical-state", arch, "--group", "simulations/model_cu")[0] == 0
    assert _run(capsys, "fit-csl", arch, "--include-all")[0] == 0
    rc, out, _ = _run(capsys, "validate", arch)
    assert rc == 0 and "STALE" not in out  # the tests' digest survives the rewrite of the archive
    # a fit of another family member from an earlier run (here planted) is removed by the next fit-csl
    tree = triaxds.open_archive(arch)
    planted = tree["/fits/M"].to_dataset()
    tree.close()
    triaxds.to_archive(planted, arch, group="fits/grading_law", force=True)
    assert _run(capsys, "critical-state", arch, "--group", "simulations/model_cu", "--window", "0.1")[0] == 0
    rc, out, _ = _run(capsys, "validate", arch)
    assert "/fits/M: STALE: /critical_state has changed" in out and "/fits/csl: STALE" in out
    report = tmp_path / "r.html"
    assert _run(capsys, "report", arch, "-o", report)[0] == 0
    assert "STALE: /fits/csl" in report.read_text()
    assert _run(capsys, "fit-csl", arch, "--include-all")[0] == 0
    rc, out, _ = _run(capsys, "validate", arch)
    assert "STALE" not in out
    tree = triaxds.open_archive(arch)
    assert "/fits/grading_law" not in tree.groups  # not given by these critical states: not kept
    tree.close()


def test_names_numbers_and_file_names_that_gave_tracebacks(archive, tmp_path, capsys):
    # issue 29: a non-UTF-8 archive name (UnicodeEncodeError in every verb), a numeric schema attribute,
    # calibrate --material of no test (TypeError)
    odd = tmp_path / os.fsdecode(b"n\xff.nc")
    odd.write_bytes(archive.read_bytes())
    for verb in (["info"], ["validate"], ["critical-state"], ["export", "--format", "csv", "-o", tmp_path / "ex"]):
        argv = [verb[0], odd, *verb[1:]]
        _one_line(*_run(capsys, *argv)[::2], "the file name is not valid UTF-8")
    tree = triaxds.open_archive(archive)
    sim = tree["/simulations/model_cu"].to_dataset()
    tree.close()
    triaxds.to_archive(sim, archive, group="tests")
    cal = ["calibrate", archive, "--model", "model-cu", "--preset", "hostun", "--vary", "D"]
    _one_line(*_run(capsys, *cal, "--material", "nosuch", "-o", tmp_path / "p.toml")[::2], "--material 'nosuch'")
    with netCDF4.Dataset(archive, "a") as nc:
        nc.setncattr("schema", 5)
    _one_line(*_run(capsys, "info", archive)[::2], "'schema' attribute is int64 5, not a schema name")
    assert "NaN" not in _run(capsys, "import", "gdslab", "--help")[1].split("--cu")[1].split("--")[0]


def test_one_unreadable_group_does_not_block_the_rest(archive, tmp_path, capsys):
    # issue 29 #9: a malformed attribute in /critical_state made info, validate, export, report and compare
    # refuse the whole archive; now the rest is read, the bad group named, and remove-group repairs it
    from triaxds.io.archive import JSON_MARKER

    assert _run(capsys, "critical-state", archive, "--group", "simulations/model_cu")[0] == 0
    with netCDF4.Dataset(archive, "a") as nc:
        nc["critical_state"].setncattr("notes", JSON_MARKER + "{broken")
    rc, out, _ = _run(capsys, "info", archive)
    assert rc == 0 and "warning:" in out and "/critical_state left out" in out and "remove-group" in out
    assert "/simulations/model_cu: 1 tests" in out
    rc, out, _ = _run(capsys, "validate", archive)
    assert rc == 2 and "/critical_state: 1 violation" in out and "/simulations/model_cu: OK" in out
    rc, out, _ = _run(capsys, "export", archive, "--format", "csv", "-o", tmp_path / "ex")
    assert rc == 0 and "/critical_state left out" in out
    rc, out, _ = _run(capsys, "report", archive, "-o", tmp_path / "r.html")
    assert rc == 0 and "Left out: /critical_state cannot be read" in (tmp_path / "r.html").read_text()
    # a write elsewhere that would rewrite the archive would lose the bad group: refused, naming the repair;
    # nothing changes.  A new group is added beside it (issue 26: appends copy the bytes): the bad one is kept
    before = archive.read_bytes()
    _one_line(*_run(capsys, *SIM, "--e0", "0.6", "-o", archive, "--group", "simulations/model_cu")[::2], "remove-group")
    assert archive.read_bytes() == before
    assert _run(capsys, *SIM, "--e0", "0.6", "-o", archive, "--group", "simulations/two")[0] == 0
    rc, out, _ = _run(capsys, "info", archive)
    assert rc == 0 and "/critical_state left out" in out and "/simulations/two: 1 tests" in out
    rc, out, _ = _run(capsys, "remove-group", archive, "critical_state")
    assert rc == 0 and "removed /critical_state" in out
    rc, out, _ = _run(capsys, "validate", archive)
    assert rc == 0 and "critical_state" not in out
    _one_line(*_run(capsys, "remove-group", archive, "critical_state")[::2], "no group /critical_state")


def test_critical_state_shows_control_characters_of_names_escaped(tmp_path, capsys):
    # issue 29: an escape sequence in a material name cleared the terminal when critical-state printed it
    f = tmp_path / "t.csv"
    rows = "\n".join(f"{e},{150 * e / (0.01 + e):.3f},{0.5 * e:.5f}" for e in np.linspace(0, 0.3, 61))
    f.write_text("eps_a,q,eps_v\n1,kPa,1\n" + rows + "\n")
    arch = tmp_path / "a.nc"
    imp = ["import", "table", f, "--material", "m\x1b[2J", "--cu", "1.5", "--drainage", "drained"]
    assert _run(capsys, *imp, "--confinement", "100", "--e0", "0.7", "-o", arch)[0] == 0
    rc, out, _ = _run(capsys, "critical-state", arch)
    assert rc == 0 and "\x1b" not in out and "m\\x1b[2J" in out
