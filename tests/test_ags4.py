"""AGS4 reader on the BGS files (tests/data/ags4_bgs, shipped under the Open Government Licence v3.0; from
BritishGeologicalSurvey/pyagsapi test/files/real) and on malformed copies."""

import re

import numpy as np
import pytest

import triaxds
from triaxds.io.ags4 import read_ags4

PORTADOWN = "19-0217_PortadownFAS1_AGS_20200717.ags"
HINDLEY = "hindley_mill_embankment_FRA01.ags"


@pytest.fixture(scope="module")
def portadown(test_data):
    return read_ags4(test_data / "ags4_bgs" / PORTADOWN)


def _raw_rows(path, group):
    """DATA rows of a group straight from the text (independent of python-ags4)."""
    rows, heads, cur = [], None, None
    for ln in path.read_text(encoding="utf-8", errors="replace").splitlines():
        f = [x.strip('"') for x in ln.split('","')]
        f[0] = f[0].lstrip('"')
        if f[0] == "GROUP":
            cur = f[1].rstrip('"')
        elif cur == group and f[0] == "HEADING":
            heads = [h.rstrip('"') for h in f]
        elif cur == group and f[0] == "DATA":
            rows.append(dict(zip(heads, [x.rstrip('"') for x in f])))
    return rows


def test_portadown_triaxial_groups(portadown, test_data):
    eff = portadown["triaxial_effective"].to_dataset()
    tot = portadown["triaxial_total"].to_dataset()
    raw = [r for r in _raw_rows(test_data / "ags4_bgs" / PORTADOWN, "TRET") if r.get("TRET_DEVF")]
    assert eff.sizes["specimen"] == len(raw) == 33
    np.testing.assert_array_equal(eff.q.values, [float(r["TRET_DEVF"]) for r in raw])
    assert eff.q.attrs["units"] == "kPa" and eff.eps_a.attrs["units"] == "1"
    np.testing.assert_allclose(eff.eps_a.values, [float(r["TRET_STRN"]) / 100 for r in raw])  # % -> fraction
    # effective stresses at failure: sigma3' = cell - u_f, p' = sigma3' + q/3
    np.testing.assert_allclose(eff.p.values, eff.cell_pressure - eff.pore_pressure + eff.q / 3)
    assert eff.phi.attrs["units"] == "degree" and eff.cohesion.attrs["units"] == "kPa"
    # friction angles joined from TREG are consistent with the stress ratios at failure of clays/tills
    assert 15 < float(eff.phi.min()) and float(eff.phi.max()) < 45
    eta = eff.eta.values[np.isfinite(eff.eta.values)]
    assert eta.size == 21 and np.all((eta > 0.5) & (eta < 3.0))  # 12 rows lack u_f
    assert "ags_heading" not in eff.eta.attrs
    # total-stress tests: placeholder rows without values are dropped; cu = q/2 at failure (1 kPa rounding)
    assert tot.sizes["specimen"] == 39
    ok = np.isfinite(tot.cu) & np.isfinite(tot.q)
    cu, half_q = tot.cu.values[ok], tot.q.values[ok] / 2
    tol = 0.5 * 10.0 ** (np.floor(np.log10(cu)) - 1) + 0.5  # TRIT_CU is 2SF, TRIT_DEVF 0DP
    assert ok.sum() > 30 and np.all(np.abs(cu - half_q) <= tol)
    assert "UUM" in set(tot.test_type.values)  # joined from TRIG by the specimen keys


def test_portadown_grading(portadown):
    g = portadown["grading"].to_dataset()
    assert g.sizes["specimen"] == 141 and g.passing.attrs["units"] == "1" and g.size.attrs["units"] == "mm"
    assert np.nanmax(g.passing) <= 1.0
    # our d60 (log-linear) against the laboratory's GRAG_D60 (3 decimals)
    ok = np.isfinite(g.d60) & np.isfinite(g.d60_reported)
    rel = np.abs(g.d60 - g.d60_reported)[ok] / g.d60_reported[ok]
    assert ok.sum() > 50 and float(np.median(rel)) < 0.02
    # Cu against GRAG_UC (1 significant figure): rounding ours to 1 s.f. gives theirs for most specimens
    ok = np.isfinite(g.Cu) & np.isfinite(g.Cu_reported)
    cu = g.Cu.values[ok]
    rounded = np.array([float(f"{x:.1g}") for x in cu])
    assert ok.sum() >= 10 and np.mean(rounded == g.Cu_reported.values[ok]) >= 0.7
    assert np.all(np.abs(np.log(cu / g.Cu_reported.values[ok])) < np.log(1.5))


def test_hindley_effective_only(test_data):
    tree = read_ags4(test_data / "ags4_bgs" / HINDLEY)
    assert "triaxial_total" not in tree.children
    eff = tree["triaxial_effective"].to_dataset()
    assert eff.sizes["specimen"] == 9 and set(eff.stage.values) == {"1", "2", "3"}
    assert np.all(np.isfinite(eff.q)) and np.all(eff.p > 0)


def test_ags4_archive_round_trip(portadown, tmp_path, test_data):
    import xarray as xr

    from triaxds.io.ags4 import ags4_to_archive

    out = tmp_path / "a.nc"
    groups = ags4_to_archive(test_data / "ags4_bgs" / PORTADOWN, out)
    tree = triaxds.open_archive(out)
    assert set(groups) <= set(tree.groups)
    xr.testing.assert_identical(tree[groups[0]].to_dataset(), portadown[groups[0].rsplit("/", 1)[1]].to_dataset())


def test_malformed_ags4(test_data, tmp_path):
    text = (test_data / "ags4_bgs" / HINDLEY).read_text(encoding="utf-8", errors="replace")
    bad_unit = tmp_path / "bad_unit.ags"
    bad_unit.write_text(
        text.replace(
            '"UNIT","","m","","","","","m","","mm","mm","%","%","Mg/m3","Mg/m3","","","kPa"',
            '"UNIT","","m","","","","","m","","mm","mm","%","%","Mg/m3","Mg/m3","","","furlong"',
            1,
        )
    )
    assert bad_unit.read_text() != text
    with pytest.raises(triaxds.ReadError, match="unit 'furlong'") as err:
        read_ags4(bad_unit)
    assert "bad_unit.ags" in str(err.value) and err.value.field == "TRET_CONP"
    no_groups = tmp_path / "none.ags"
    no_groups.write_text(
        '"GROUP","PROJ"\n"HEADING","PROJ_ID","PROJ_NAME"\n"UNIT","",""\n"TYPE","ID","X"\n"DATA","1","x"\n'
    )
    with pytest.raises(triaxds.ReadError, match="none of the groups"):
        read_ags4(no_groups)
    empty = tmp_path / "empty.ags"
    empty.write_text("")
    with pytest.raises(triaxds.ReadError, match="empty"):
        read_ags4(empty)
    # TREG without TRET: the results group is missing
    lines = text.splitlines()
    start = lines.index('"GROUP","TRET"')
    end = (
        next(i for i in range(start + 1, len(lines)) if lines[i].startswith('"GROUP"'))
        if any(ln.startswith('"GROUP"') for ln in lines[start + 1 :])
        else len(lines)
    )
    missing = tmp_path / "missing.ags"
    missing.write_text("\n".join(lines[:start] + lines[end:]) + "\n")
    with pytest.raises(triaxds.ReadError, match="TREG present without its results group TRET"):
        read_ags4(missing)


@pytest.mark.parametrize(
    "old, new, field, needle",
    [
        # issue 29: each was stored as it came (sigma3' = -112 kPa, eps_a = 1e298, a cell pressure of 0)
        ('"25","425","402"', '"25","300","402"', "TRET_PWPF", "pore pressure 412 kPa above the cell pressure 300 kPa"),
        ('"1.9","37"', '"1e300","37"', "TRET_STRN", "axial strain at failure cannot exceed 100 %"),
        ('"25","425","402"', '"25","0","402"', "TRET_CELL", "a total cell pressure must be positive"),
        # a repeated heading: python-ags4 renames the copy, and the pore pressure was silently dropped
        ('"TRET_STV"', '"TRET_PWPF"', "TRET", "heading TRET_PWPF appears more than once"),
    ],
)
def test_ags4_values_that_cannot_be_right_are_refused(test_data, tmp_path, old, new, field, needle):
    text = (test_data / "ags4_bgs" / HINDLEY).read_text(encoding="utf-8", errors="replace")
    assert old in text
    bad = tmp_path / "bad.ags"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(triaxds.ReadError, match=re.escape(needle)) as err:
        read_ags4(bad)
    assert err.value.field == field and "bad.ags" in str(err.value)


def test_the_critical_state_of_an_ags4_group_is_a_clear_error(portadown):
    """AGS4 triaxial groups hold the values at failure per specimen, not records: a SchemaError naming the
    dimension, not a KeyError."""
    from triaxds.critical_state import extract_critical_state
    from triaxds.exceptions import SchemaError

    with pytest.raises(SchemaError, match=r"no 'test' dimension \(it has \['specimen'\]\)"):
        extract_critical_state(portadown["triaxial_effective"].to_dataset())
