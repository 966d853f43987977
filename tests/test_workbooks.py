"""Spreadsheet workbooks (issue 30): the shapes of ``workbook_shapes.py``, each built from a Model-Cu test
whose stresses, strains and void ratios are the answer, read through ``read_table`` and ``triaxds import
table``; the real GDSLAB workbook of highjoule/triaxphases (Apache-2.0, tests/data/workbooks/NOTICE)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from workbook_shapes import BACK, CELL, lab_workbook, one_cell_pairs_workbook, simulated, staged_workbook

import triaxds
from triaxds.cli import main
from triaxds.io.tables import read_table
from triaxds.io.workbooks import choose_sheet, header_block, read_sheets, records_block, stage_table

DATA = Path(__file__).parent / "data" / "workbooks"
LAB_COLUMNS = {
    "Date and time": "time",
    "s ax": "axial_stress",
    "u": "pore_pressure",
    "s rad": "cell_pressure",
    "e ax": "eps_a",
    "e vol": "eps_v",
}


def _cli(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def drained():
    return simulated("drained")


def test_lab_workbook_reads_its_data_sheet_under_the_header_block_with_total_stresses(tmp_path, drained):
    f = lab_workbook(tmp_path / "T1.xlsx", drained)
    ds = read_table(f, columns=LAB_COLUMNS, material="hostun", Cu=2.5, drainage="drained")
    t = ds.isel(test=0)
    # the 'Data' sheet, though 'Consolidation' holds the same names (a sheet named after an earlier stage)
    assert ds.sheet.item() == "Data" and ds.source_file.item() == "T1.xlsx[Data]"
    # q = sigma_1 - sigma_3 from the total stresses; p' = sigma_3' + q/3 with sigma_3' = cell - pore
    np.testing.assert_allclose(t.q.values, drained["q"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t.p.values, drained["p"], rtol=1e-9)
    np.testing.assert_allclose(t.eps_a.values, drained["eps_a"], atol=1e-12)
    assert ds.confinement.item() == pytest.approx(CELL - BACK)
    # the date-time column is the elapsed time, 30 s a row, kept with its units
    np.testing.assert_allclose(t.time.values, 30.0 * np.arange(len(drained["eps_a"])))
    assert t.time.attrs["units"] == "s"
    # e0 at the start of shearing: the header's initial 0.80 carried by the stage table's volumes
    e_shear = (1 + 0.80) * 80971.0 / 86875.0 - 1
    assert ds.e0.item() == pytest.approx(e_shear, rel=1e-12)
    np.testing.assert_allclose(t.e.values, e_shear - (1 + e_shear) * drained["eps_v"], atol=1e-12)
    used = ds.header_used.item()
    assert "e0 [-] = 0.8 (B9)" in used and "V0 = 86875 (initial) -> V = 80971 (end of consolidation)" in used
    # the specimen keys of the header, in their units (w0 in % -> a fraction)
    assert ds.initial_height.item() == 76.2 and ds.initial_diameter.item() == 38.1 and ds.Gs.item() == 2.65
    assert ds.water_content.item() == pytest.approx(0.295)
    assert ds.initial_height.attrs["units"] == "mm" and ds.water_content.attrs["units"] == "1"
    # a drained test: the pore pressure's drift during shearing is recorded
    assert ds.u_drift.item() == pytest.approx(0.0, abs=1e-9)


def test_a_workbook_import_parses_the_file_once(tmp_path, drained, monkeypatch):
    """Parsing a workbook is the slow part of its import (0.8 s for the 1 MB GDSLAB workbook): the check for
    a triaxds export and the import share one parse."""
    import triaxds.io.workbooks as workbooks

    f = lab_workbook(tmp_path / "T1.xlsx", drained)
    calls = []
    parse = workbooks.read_sheets
    monkeypatch.setattr(workbooks, "read_sheets", lambda path: calls.append(path) or parse(path))
    monkeypatch.setattr("triaxds.io.tables.read_sheets", workbooks.read_sheets, raising=False)
    ds = read_table(f, columns=LAB_COLUMNS, material="hostun", Cu=2.5, drainage="drained")
    assert ds.sheet.item() == "Data" and len(calls) == 1


def test_the_steps_of_a_sheet(tmp_path, drained):
    f = lab_workbook(tmp_path / "T1.xlsx", drained)
    sheets = read_sheets(f)
    assert list(sheets) == ["1st page", "Consolidation", "Data"]
    rows = sheets["Data"]
    first, stop = records_block(rows)
    assert rows[first - 2][1] == "[kPa]" and not any(rows[first - 1]) and stop - first == len(drained["eps_a"])
    head = header_block(rows, first - 3)
    assert head["ho"].value == 76.2 and head["ho"].unit == "mm" and head["ho"].cell == "B5"
    assert head["wl"].value == 31.6 and head["wl"].cell == "E5"  # the pair side by side
    stages = stage_table(rows, first - 3)
    assert stages[("v", "endcons.")] == (80971.0, "mm3") and stages[("h", "endsat.")] == (75.9, "mm")
    assert choose_sheet(f, sheets, wanted=["s ax"])[0] == "Data"
    assert choose_sheet(f, sheets, sheet="Consolidation")[0] == "Consolidation"
    assert choose_sheet(f, sheets, sheet=1)[0] == "Consolidation"
    with pytest.raises(
        triaxds.ReadError, match=r"no sheet 'Shear' \(sheets: \['1st page', 'Consolidation', 'Data'\]\)"
    ):
        choose_sheet(f, sheets, sheet="Shear")


def test_a_blank_e0_says_what_is_missing_and_how_to_give_it(tmp_path, drained, capsys):
    f = lab_workbook(tmp_path / "T2.xlsx", drained, e0_initial=None)
    kw = dict(material="hostun", Cu=2.5, drainage="drained")
    with pytest.raises(triaxds.ReadError) as exc:
        read_table(f, columns=LAB_COLUMNS, **kw)
    assert "T2.xlsx[Data]" in str(exc.value) and "cell A9" in str(exc.value) and "e0=<value>" in str(exc.value)
    # given by the caller, it is the void ratio at the start of shearing (no stage table carries it)
    ds = read_table(f, columns=LAB_COLUMNS, e0=0.70, **kw)
    assert ds.e0.item() == 0.70
    cols = ",".join(f"{k}={v}" for k, v in LAB_COLUMNS.items())
    rc, _, err = _cli(
        capsys,
        "import",
        "table",
        f,
        "--columns",
        cols,
        "--material",
        "hostun",
        "--drainage",
        "drained",
        "-o",
        tmp_path / "a.nc",
    )
    assert rc == 2 and "--e0 VALUE" in err and "e0=" not in err and len(err.strip().splitlines()) == 1


def test_one_cell_header_pairs_units_in_the_names_and_the_sheet_asked(tmp_path, drained):
    f = one_cell_pairs_workbook(tmp_path / "lab_y.xlsx", drained)
    cols = {"Axial strain": "eps_a", "q": "q", "p'": "p", "Volumetric strain": "eps_v"}
    ds = read_table(f, columns=cols, material="hostun", Cu=2.5, drainage="drained", sheet="Shear")
    t = ds.isel(test=0)
    np.testing.assert_allclose(t.p.values, drained["p"], rtol=1e-12)
    assert ds.e0.item() == 0.70 and ds.initial_height.item() == 100 and ds.Gs.item() == 2.65
    assert ds.test_id.item() == "lab_y-Shear"  # a sheet asked for names the test: one specimen a sheet
    # a header key named by the caller; one the block lacks is named with the keys it has
    g = one_cell_pairs_workbook(tmp_path / "lab_z.xlsx", drained, e0_cell="void ratio [-]: 0.70")
    ds = read_table(g, columns=cols, material="hostun", Cu=2.5, drainage="drained", header={"void ratio": "e0"})
    assert ds.e0.item() == 0.70 and "e0 from void ratio [-] = 0.7 (A3)" in ds.header_used.item()
    with pytest.raises(
        triaxds.ReadError, match=r"header key 'e_zero' not found in the header block \(keys: \['Ho', 'Do'"
    ):
        read_table(g, columns=cols, material="hostun", Cu=2.5, drainage="drained", header={"e_zero": "e0"})


def test_a_record_of_several_stages_reads_the_last_referred_to_its_start(tmp_path, drained):
    f = staged_workbook(tmp_path / "gds.xlsx", drained)
    cols = {
        "Stage Number": "stage_number",
        "Time since start of test": "time",
        "Axial Strain": "eps_a",
        "Volumetric Strain": "eps_v",
        "Deviator Stress": "q",
        "Eff. Cambridge p'": "p",
    }
    units = {"time": "s", "eps_a": "%", "eps_v": "%", "q": "kPa", "p": "kPa"}
    ds = read_table(f, columns=cols, units=units, material="hostun", Cu=2.5, drainage="drained")
    t = ds.isel(test=0)
    assert ds.stage_number.item() == 2
    np.testing.assert_allclose(t.eps_a.values, drained["eps_a"], atol=1e-12)
    np.testing.assert_allclose(t.eps_v.values, drained["eps_v"], atol=1e-12)
    # the initial e0 carried through the consolidation: e = (1 + e0)(1 - eps_v0) - 1
    assert ds.e0.item() == pytest.approx(1.80 * 0.97 - 1, rel=1e-12)
    assert "eps_v0 = 0.03" in ds.header_used.item()
    one = read_table(
        f, columns=cols, units=units, material="hostun", Cu=2.5, drainage="drained", stage_number=1, e0=0.8
    )
    assert one.stage_number.item() == 1 and one.sizes["step"] == 5
    with pytest.raises(triaxds.ReadError, match=r"no records of stage 3 \(stages: \['1', '2'\]\)"):
        read_table(f, columns=cols, units=units, material="hostun", Cu=2.5, drainage="drained", stage_number=3)


def test_undrained_back_pressure_and_a_drained_test_that_was_not(tmp_path, drained):
    und = simulated("undrained", e0=0.62)
    f = lab_workbook(tmp_path / "U1.xlsx", und)
    ds = read_table(f, columns={**LAB_COLUMNS, "e vol": "ignore"}, material="hostun", Cu=2.5, drainage="undrained")
    t = ds.isel(test=0)
    np.testing.assert_allclose(t.u.values, und["u"], atol=1e-9)  # pore pressure minus its start (the back pressure)
    np.testing.assert_allclose(t.p.values, und["p"], rtol=1e-9)
    # the same pore pressures on a test called drained: refused, naming the tolerance
    with pytest.raises(
        triaxds.ReadError, match=r"drained test whose pore pressure changes by .*drained_u_tolerance = 0.05"
    ):
        read_table(f, columns={**LAB_COLUMNS, "e vol": "ignore"}, material="hostun", Cu=2.5, drainage="drained")
    # a tolerance that is no fraction is refused, not read as "no check" (NaN compares False)
    for bad in (float("nan"), -1.0):
        with pytest.raises(triaxds.ReadError, match="drained_u_tolerance must be a fraction"):
            read_table(
                f,
                columns={**LAB_COLUMNS, "e vol": "ignore"},
                material="hostun",
                Cu=2.5,
                drainage="drained",
                drained_u_tolerance=bad,
            )


def test_export_xlsx_reads_back_through_import_table(tmp_path, drained, capsys):
    f = lab_workbook(tmp_path / "T1.xlsx", drained)
    ds = read_table(f, columns=LAB_COLUMNS, material="hostun", Cu=2.5, drainage="drained")
    arch = tmp_path / "a.nc"
    triaxds.to_archive(ds, arch)
    rc, _, err = _cli(capsys, "export", arch, "--format", "xlsx", "-o", tmp_path / "x.xlsx")
    assert rc == 0, err
    rc, _, err = _cli(capsys, "import", "table", tmp_path / "x.xlsx", "-o", tmp_path / "b.nc")
    assert rc == 0, err
    back = triaxds.open_archive(tmp_path / "b.nc")["/tests"].to_dataset()
    for v in ("eps_a", "q", "p", "eps_v", "e", "time"):  # to the last bit or two of a double
        np.testing.assert_allclose(back[v].values, ds[v].values, rtol=5e-16, atol=0, err_msg=v)
    for c in ("e0", "confinement", "initial_height", "header_used", "sheet"):
        assert back[c].values[0] == ds[c].values[0], c
    xr.testing.assert_allclose(back.reset_coords(drop=True), ds.reset_coords(drop=True))
    # its own names and units: a mapping given with it is refused
    with pytest.raises(triaxds.ReadError, match="states its columns, units and test keys"):
        read_table(tmp_path / "x.xlsx", columns={"eps_a": "eps_a"})


def test_a_workbook_that_is_not_one_and_a_missing_engine_are_named(tmp_path):
    bad = tmp_path / "bad.xlsx"
    bad.write_text("eps q\n1 2\n")
    with pytest.raises(triaxds.ReadError, match=r"bad.xlsx: not a readable .xlsx workbook"):
        read_table(bad, material="m", drainage="drained", e0=0.7)
    with pytest.raises(triaxds.ReadError, match="sheet= and header= are for workbooks"):
        read_table(tmp_path / "x.txt", sheet="Data", material="m")


def test_the_gdslab_workbook_of_triaxphases(tmp_path, capsys):
    """highjoule/triaxphases sample_test/TRIAX10m.xls.xlsx (Apache-2.0): a K0-consolidated undrained test
    on soft clay, records of three stages (saturation, consolidation, shearing) in one sheet, no units row
    (GDSLAB's units: s, kPa, %), a key / value header (height and diameter only)."""
    f = DATA / "TRIAX10m.xls.xlsx"
    cols = "Stage Number=stage_number,Time since start of test=time,Axial Strain=eps_a,Deviator Stress=q,Radial Pressure=cell_pressure,Pore Pressure=pore_pressure"
    arch = tmp_path / "t.nc"
    rc, _, err = _cli(
        capsys, "import", "table", f, "--columns", cols, "--units", "time=s,eps_a=%,q=kPa,cell_pressure=kPa,pore_pressure=kPa",
        "--material", "soft_clay", "--drainage", "undrained", "--e0", "nan", "-o", arch,
    )  # fmt: skip
    assert rc == 0, err
    ds = triaxds.open_archive(arch)["/tests"].to_dataset()
    t = ds.isel(test=0)
    assert ds.stage_number.item() == 3 and int(np.isfinite(t.eps_a).sum()) == 648
    # sigma_3' = radial - pore at the start of shearing, from the file's own first shearing record
    assert ds.confinement.item() == pytest.approx(46.04, abs=0.01)
    # K0-consolidated: shearing starts at q0 = 25.2 kPa (the file's deviator), eta0 = q0/p'0 about 0.46
    assert float(t.q[0]) == pytest.approx(25.2008, abs=1e-4) and float(t.q[0] / t.p[0]) == pytest.approx(0.46, abs=0.01)
    assert ds.initial_height.item() == 100 and ds.initial_diameter.item() == 50
