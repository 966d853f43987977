"""Named steps of the AGS4 reader and writer (one heading table, units by pint, attributes from the registry),
of the long-table reader and of the archive's encoding (issue 25)."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import schema
from triaxds.io import _ags4_headings as heads
from triaxds.io import archive, export
from triaxds.io.ags4 import _check_possible, _key_coords, _numeric, read_ags4

HINDLEY = "hindley_mill_embankment_FRA01.ags"
TREG_UNIT_ROW = '"UNIT","","m","","","","","m","","","","","kPa","deg","","","","","","",""'


@pytest.mark.parametrize("unit", ["deg", "degree", "degrees", "°"])
def test_an_angle_unit_is_parsed_by_pint(unit):
    vals, out = _numeric("f.ags", "TREG", "TREG_PHI", np.array(["30.5", ""]), unit, "angle")
    assert out == "degree"
    np.testing.assert_array_equal(vals, [30.5, np.nan])


def test_an_angle_in_radians_is_converted_and_an_unknown_unit_is_refused():
    vals, _ = _numeric("f.ags", "TREG", "TREG_PHI", np.array([str(np.pi / 6)]), "rad", "angle")
    np.testing.assert_allclose(vals, [30.0])
    with pytest.raises(triaxds.ReadError, match="unknown unit 'degreeree'"):
        _numeric("f.ags", "TREG", "TREG_PHI", np.array(["30"]), "degreeree", "angle")


@pytest.mark.parametrize("unit", ["deg", "degree", "°"])
def test_a_file_gives_the_same_friction_angles_whatever_it_calls_a_degree(test_data, tmp_path, unit):
    text = (test_data / "ags4_bgs" / HINDLEY).read_text(encoding="utf-8", errors="replace")
    assert TREG_UNIT_ROW in text
    f = tmp_path / "angles.ags"
    f.write_text(text.replace(TREG_UNIT_ROW, TREG_UNIT_ROW.replace('"deg"', f'"{unit}"'), 1), encoding="utf-8")
    phi = read_ags4(f)["triaxial_effective"]["phi"]
    ref = read_ags4(test_data / "ags4_bgs" / HINDLEY)["triaxial_effective"]["phi"]
    assert phi.attrs["units"] == "degree"
    np.testing.assert_array_equal(phi.values, ref.values)


def test_stress_units_are_converted_and_checked():
    vals, out = _numeric("f.ags", "TRET", "TRET_DEVF", np.array(["0.25"]), "MPa", "stress")
    assert out == "kPa" and vals[0] == pytest.approx(250.0)
    with pytest.raises(triaxds.ReadError, match="unit 'mm' is not a stress unit"):
        _numeric("f.ags", "TRET", "TRET_DEVF", np.array(["1"]), "mm", "stress")
    vals, out = _numeric("f.ags", "TRET", "TRET_STRN", np.array(["2.5"]), "%", "strain")
    assert out == "1" and vals[0] == pytest.approx(0.025)
    with pytest.raises(triaxds.ReadError, match="text 'abc'"):
        _numeric("f.ags", "TRET", "TRET_DEVF", np.array(["abc"]), "kPa", "stress")


def test_impossible_values_name_the_row():
    with pytest.raises(triaxds.ReadError, match=r"data row 2: cell_pressure = 0 kPa.*\(and 1 more row"):
        _check_possible("f.ags", "TRET", "TRET_CELL", "cell_pressure", np.array([100.0, 0.0, -1.0]), "kPa")
    _check_possible("f.ags", "TRET", "TRET_CONP", "consolidation_stress", np.array([0.0, np.nan]), "kPa")


def test_one_heading_table_serves_reader_and_writer():
    # every heading the writer sets a unit for is in the table, with the kind that fixes its resolution
    assert set(export._SET_UNITS) <= set(heads.NUMERIC)
    assert {h: e.failure for h, e in heads.FAILURE.items()}["TRET_DEVF"] == "q"
    options = heads.unit_options()
    assert set(options) == {"q", "eps_a", "eps_v", "u", "p", "sigma_a"}
    assert set(options["u"]) == {"TRET_PWPF", "TRET_PWPI", "TRET_BACK", "TRET_CELL", "TRIT_CELL"}
    assert heads.TEXT["TREG_FCR"] == "failure_criterion" and heads.TEXT["SPEC_DESC"] == "description"
    assert len({h.heading for h in heads.HEADINGS}) == len(heads.HEADINGS)  # no heading twice


def test_every_variable_the_reader_writes_has_the_registry_attributes(test_data):
    tree = read_ags4(
        test_data / "ags4_bgs" / "19-0217_PortadownFAS1_AGS_20200717.ags", oedometer=True, on_reversal="truncate"
    )
    reg = schema.load_group_registry()["ags4"]
    for node in ("triaxial_total", "triaxial_effective", "grading"):
        ds = tree[node].to_dataset()
        spec = {**reg["keys"], **reg["nodes"][node]["variables"]}
        assert set(map(str, ds.variables)) <= set(spec), node
        for name, var in ds.variables.items():
            s = spec[str(name)]
            assert var.attrs["long_name"] == s["long_name"], (node, name)
            if s.get("units") is not None:
                assert var.attrs["units"] == s["units"], (node, name)
    oed = tree["oedometer"].to_dataset()
    for name in reg["nodes"]["oedometer"]["variables"]:
        assert oed[name].attrs == heads.ags4_attrs("oedometer", name)


def test_key_coordinates_hold_depths_in_metres():
    coords = _key_coords([("BH1", "1.50", "1", "U", "S1", "A", ""), ("BH2", "", "", "", "", "", "2.25")])
    assert coords["loca_id"][1].tolist() == ["BH1", "BH2"]
    np.testing.assert_array_equal(coords["samp_top"][1], [1.5, np.nan])
    np.testing.assert_array_equal(coords["spec_dpth"][1], [np.nan, 2.25])
    assert coords["samp_top"][2] == {"long_name": "AGS4 key SAMP_TOP", "units": "m"}


def test_long_table_steps():
    assert export._is_empty("") and export._is_empty(" nan ") and export._is_empty(None)
    assert not export._is_empty("0")
    assert export._key_value("t", "confinement", "0.1", "MPa", "f.csv") == pytest.approx(100.0)
    assert export._key_value("t", "material", "'=x", export.TEXT_UNIT, "f.csv") == "=x"
    with pytest.raises(triaxds.ReadError, match="confinement = 'abc' is not a number"):
        export._key_value("t", "confinement", "abc", "kPa", "f.csv")
    vals = export._sample_values("t", "eps_a", np.array(["1", "", "2.5"]), "%", "f.csv")
    np.testing.assert_allclose(vals, [0.01, np.nan, 0.025])
    with pytest.raises(triaxds.ReadError, match="text 'x' in the numeric column"):
        export._sample_values("t", "eps_a", np.array(["1", "x"], dtype=object), "1", "f.csv")


def test_encoding_steps():
    ds = xr.Dataset({"v": (("material",), np.arange(2.0))}, coords={"material": ("material", np.array(["a", "b"]))})
    labelled = archive._label_string_dims(ds, "w")
    assert "material_label" in labelled.dims and labelled.attrs[archive.STRDIM_ATTR] == ["material"]
    assert archive._label_string_dims(labelled, "w") is labelled  # nothing left to label
    with pytest.raises(triaxds.ArchiveError, match="is reserved"):
        archive._label_string_dims(ds.assign_attrs({archive.STRDIM_ATTR: "x"}), "w")
    with pytest.raises(triaxds.ArchiveError, match="complex"):
        archive._check_storable(xr.Dataset({"z": ("x", np.ones(2, dtype=complex))}), "w")
    enc = archive._compression_encoding(xr.Dataset({"v": ("x", np.ones(3))}, coords={"x": np.arange(3)}))
    assert enc["v"]["zlib"] and enc["x"]["_FillValue"] is None


def test_open_tests_steps(tmp_path):
    files = [tmp_path / "a.nc", tmp_path / "b" / "a.nc", tmp_path / "c.nc"]
    out = xr.Dataset(coords={"test_id": ("test", np.array(["T1", "T1", "T2"]), {"long_name": "id"})})
    ids = archive._unique_test_ids(out, files, [1, 1, 1])["test_id"].values.tolist()
    assert ids == ["a[0]:T1", "a[1]:T1", "c:T2"]
    same = xr.Dataset(coords={"test_id": ("test", np.array(["T1", "T2"]))})
    assert archive._unique_test_ids(same, files[:1], [2]) is same
    short = xr.Dataset({"q": (("test", "step"), np.ones((1, 2)))})
    long = xr.Dataset({"q": (("test", "step"), np.ones((1, 4)))})
    assert [p.sizes["step"] for p in archive._padded_to_longest([short, long])] == [4, 4]


def test_unused_names_ignore_case_and_keep_room_for_the_suffix():
    used: set[str] = set()
    assert [export._safe_name(t, used) for t in ("T 1", "t_1", "../x")] == ["T_1", "t_1_2", "x"]
    sheets = {"about"}
    long = "g" * 28
    assert [export._unused(long, sheets, keep=26) for _ in range(2)] == [long, "g" * 26 + "_2"]
    assert export._unused("About", sheets) == "About_2"
