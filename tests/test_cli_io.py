"""CLI verbs of the I/O layer: import table / ags4 / gdslab, validate, info; bad input exits 2."""

import netCDF4
import pytest

import triaxds
from triaxds.cli import main


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_import_table_info_validate(biobio_data, tmp_path, capsys):
    out = tmp_path / "biobio.nc"
    files = [biobio_data / f"TMD_DR{i}.dat" for i in range(1, 5)]
    rc, o, e = _run(
        capsys,
        "import",
        "table",
        *files,
        "--columns",
        "eps1=eps_a,q=q,epsv=eps_v",
        "--units",
        "eps_a=%,q=kPa,eps_v=%",
        "--material",
        "biobio",
        "--cu",
        "1.5",
        "--drainage",
        "drained",
        "--confinement",
        "100",
        "--e0",
        "0.890,0.738",
        "--e0",
        "0.688,0.644",
        "-o",
        out,
    )
    assert rc == 0, e
    assert "4 test(s)" in o
    rc, o, e = _run(capsys, "info", out)
    assert rc == 0 and "/tests: 4 tests" in o and "materials: biobio" in o and "Cu: 1.5" in o
    assert "e0: 0.644, 0.688, 0.738, 0.89" in o and f"schema {triaxds.SCHEMA_VERSION}" in o
    rc, o, e = _run(capsys, "validate", out)
    assert rc == 0 and "OK (4 tests)" in o
    # a second import appends to /tests; the same test again is refused (duplicate test_id), archive untouched
    before = out.read_bytes()
    rc, o, e = _run(
        capsys,
        "import",
        "table",
        files[0],
        "--columns",
        "eps1=eps_a,q=q,epsv=eps_v",
        "--units",
        "eps_a=%,q=kPa,eps_v=%",
        "--material",
        "biobio",
        "--cu",
        "1.5",
        "--drainage",
        "drained",
        "--confinement",
        "100",
        "--e0",
        "0.890",
        "-o",
        out,
    )
    assert rc == 2 and "duplicate test_id" in e and len(e.strip().splitlines()) == 1
    assert out.read_bytes() == before
    # a violation written into the file is reported by validate (exit 2)
    with netCDF4.Dataset(out, "a") as nc:
        nc["tests"]["q"].setncattr("units", "MPa")
    rc, o, e = _run(capsys, "validate", out)
    assert rc == 2 and "'q' has units 'MPa'" in o


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--columns", "eps_1=eps_a,q=q", "--units", "eps_a=%,q=kPa"], "'eps_1' not found; available columns"),
        (["--columns", "eps1=eps_a,q=q", "--units", "eps_a=%,q=kPaa"], "unknown units 'kPaa'"),
        (["--columns", "eps1=eps_a,q=q", "--units", "eps_a=%"], "no units given for 'q'"),
    ],
)
def test_import_table_bad_input_one_line_no_file(biobio_data, tmp_path, capsys, args, msg):
    out = tmp_path / "never.nc"
    rc, _o, e = _run(
        capsys,
        "import",
        "table",
        biobio_data / "TMU_TMU1.dat",
        *args,
        "--material",
        "b",
        "--cu",
        "1.5",
        "--drainage",
        "undrained",
        "--confinement",
        "100",
        "-o",
        out,
    )
    assert rc == 2 and msg in e and "TMU_TMU1.dat" in e
    assert len(e.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_import_ags4_and_bad_files(test_data, tmp_path, capsys):
    out = tmp_path / "ags.nc"
    rc, o, e = _run(capsys, "import", "ags4", test_data / "ags4_bgs" / "hindley_mill_embankment_FRA01.ags", "-o", out)
    assert rc == 0, e
    assert "/ags4/hindley_mill_embankment_FRA01/triaxial_effective" in o
    rc, o, e = _run(capsys, "info", out)
    assert rc == 0 and "ags4/hindley_mill_embankment_FRA01/grading" in o
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    rc, o, e = _run(capsys, "validate", bad)
    assert rc == 2 and "not a netCDF file" in e and str(bad) in e
    rc, o, e = _run(capsys, "import", "ags4", bad, "-o", tmp_path / "x.nc")
    assert rc == 2 and not (tmp_path / "x.nc").exists()


def test_import_gdslab(tmp_path, capsys):
    from test_gdslab import _write

    f = _write(tmp_path)
    out = tmp_path / "gds.nc"
    rc, o, e = _run(
        capsys,
        "import",
        "gdslab",
        f,
        "--height-mm",
        "140",
        "--diameter-mm",
        "70",
        "--material",
        "s",
        "--cu",
        "2",
        "--drainage",
        "drained",
        "--e0",
        "0.7",
        "-o",
        out,
    )
    assert rc == 0, e
    rc, o, e = _run(capsys, "info", out)
    assert "confinements [kPa]: 400" in o and "1 tests, 80 steps" in o
    rc, o, e = _run(
        capsys,
        "import",
        "gdslab",
        f,
        "--height-mm",
        "-1",
        "--diameter-mm",
        "70",
        "--material",
        "s",
        "--cu",
        "2",
        "--drainage",
        "drained",
        "-o",
        tmp_path / "no.nc",
    )
    assert rc == 2 and "dimensions must be positive" in e and not (tmp_path / "no.nc").exists()
