"""Schema construction, CF attributes, validation and the gridded view."""

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import schema


def _test(**kw):
    base = dict(material="m", source="experiment", Cu=1.5, confinement=100.0, drainage="drained", e0=0.7,
                eps_a=np.linspace(0, 0.2, 5), q=np.linspace(0, 80, 5), p=100 + np.linspace(0, 80, 5) / 3)
    base.update(kw)
    return base


def test_build_pads_and_adds_cf_attributes():
    ds = triaxds.build_tests([_test(), _test(Cu=2.5, eps_a=np.linspace(0, 0.3, 7), q=np.ones(7), p=np.ones(7))])
    assert ds.sizes == {"test": 2, "step": 7}
    assert np.isnan(ds.q.values[0, 5:]).all() and np.isfinite(ds.q.values[1]).all()
    for name in ("eps_a", "q", "p", "Cu", "confinement", "e0"):
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
    assert ds.q.attrs["units"] == "kPa" and ds.eps_a.attrs["units"] == "1"
    assert ds.attrs["schema"] == triaxds.SCHEMA_VERSION


def test_registry_drives_attributes():
    reg = schema.variables()
    for name, spec in reg.items():
        assert spec["role"] in ("test", "sample") and spec["long_name"]
    assert schema.cf_attrs("confinement")["units"] == "kPa"


def test_validate_lists_every_violation():
    ds = triaxds.build_tests([_test(), _test(Cu=2.5)])
    bad = ds.copy(deep=True)
    bad["q"].attrs["units"] = "MPa"
    bad["p"].values[0, 2] = -5.0
    bad["eps_a"].values[1, 3] = 0.0
    bad = bad.drop_vars("e0")
    with pytest.raises(triaxds.SchemaError) as err:
        triaxds.validate(bad)
    text = str(err.value)
    assert len(err.value.violations) == 4
    assert "'q' has units 'MPa'" in text and "'p' has 1 value(s) below 0" in text
    assert "not monotonic" in text and "missing coordinate 'e0'" in text


def test_validate_rejects_duplicates_other_version_and_bad_drainage():
    ds = triaxds.build_tests([_test(), _test(Cu=2.5)], validate_result=False)
    dup = ds.assign_coords(Cu=("test", [1.5, 1.5]))
    with pytest.raises(triaxds.SchemaError, match="same keys"):
        triaxds.validate(dup)
    with pytest.raises(triaxds.SchemaError, match="drainage"):
        triaxds.validate(ds.assign_coords(drainage=("test", ["drained", "cyclic"])))
    other = ds.copy()
    other.attrs["schema"] = "triaxds-0.9"
    with pytest.raises(triaxds.SchemaError, match="schema version"):
        triaxds.validate(other)


def test_interior_nan_in_strain_is_a_violation():
    ds = triaxds.build_tests([_test()])
    ds["eps_a"].values[0, 2] = np.nan
    with pytest.raises(triaxds.SchemaError, match="NaN inside"):
        triaxds.validate(ds)


def test_sel_tests_and_grid():
    ds = triaxds.build_tests([_test(), _test(Cu=2.5, eps_a=np.linspace(0, 0.3, 7), q=np.linspace(0, 60, 7),
                                             p=np.full(7, 100.0))])
    one = ds.triax.sel_tests(Cu=2.5)
    assert one.sizes["test"] == 1 and float(one.Cu[0]) == 2.5
    assert ds.triax.sel_tests(Cu=[1.5, 2.5], material="m").sizes["test"] == 2
    with pytest.raises(triaxds.SchemaError, match="unknown test key"):
        ds.triax.sel_tests(colour="red")
    g = ds.triax.to_grid(step=0.05)
    sel = g.sel(material="m", Cu=2.5, confinement=100.0, drainage="drained", source="experiment")
    # linear q(eps) interpolates exactly: q = 200 eps
    np.testing.assert_allclose(sel.q.values, 200 * g.eps_a.values, atol=1e-9)
    # the shorter test is NaN beyond its last strain, exact before
    first = g.q.sel(Cu=1.5).squeeze()
    assert np.isnan(first.sel(eps_a=0.3)) and float(first.sel(eps_a=0.1)) == pytest.approx(40.0)


def test_grid_adds_e0_when_keys_collide():
    ds = triaxds.build_tests([_test(e0=0.7), _test(e0=0.8)])
    g = ds.triax.to_grid(step=0.05)
    assert "e0" in g.dims and g.sizes["e0"] == 2
