"""Schema 1.1: test types (triaxial extension, isotropic and oedometer compression), stages of a
specimen, sigma_a/sigma_r, and reading 1.0 archives by the 1.0 rules."""

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import schema


def _shear(**kw):
    eps = np.linspace(0, 0.2, 21)
    q = 200 * eps / (0.01 + eps)
    base = dict(
        material="m",
        source="experiment",
        Cu=1.5,
        confinement=100.0,
        drainage="drained",
        e0=0.7,
        eps_a=eps,
        q=q,
        p=100 + q / 3,
    )
    base.update(kw)
    return base


def _extension(**kw):
    eps = -np.linspace(0, 0.15, 16)  # compression positive: extension shortens radially, eps_a < 0
    q = -120 * (-eps) / (0.01 - eps)  # sigma_a' < sigma_r'
    return _shear(eps_a=eps, q=q, p=100 + q / 3, test_type="triaxial_extension", **kw)


def _oedometer(**kw):
    sig = np.geomspace(10, 1600, 12)
    e = 0.80 - 0.05 * np.log(sig / 10)
    base = dict(
        material="m",
        source="experiment",
        Cu=1.5,
        confinement=10.0,
        drainage="drained",
        e0=0.8,
        test_type="oedometer",
        sigma_a=sig,
        e=e,
        eps_a=(0.8 - e) / 1.8,
    )
    base.update(kw)
    return base


def test_extension_holds_negative_q_and_decreasing_strain_compression_does_not():
    ds = triaxds.build_tests([_shear(), _extension(test_id="E1")])
    assert list(schema.test_types(ds)) == ["triaxial_compression", "triaxial_extension"]
    assert float(ds.q.sel(test="E1").min()) < -100 and float(ds.eps_a.sel(test="E1").min()) < -0.1
    # the same record labelled compression: both its q < 0 and its decreasing strain are named
    with pytest.raises(triaxds.SchemaError) as err:
        triaxds.build_tests([dict(_extension(test_id="E1"), test_type="triaxial_compression")])
    text = str(err.value)
    assert (
        "q' of test E1 falls to" in text
        and "triaxial extension" in text
        and "eps_a' of test E1 is not monotonic" in text
    )
    # an extension test whose strain increases is refused too
    bad = _extension(test_id="E2")
    bad["eps_a"] = -bad["eps_a"]
    with pytest.raises(triaxds.SchemaError, match="E2 is not monotonic: increases"):
        triaxds.build_tests([bad])


def test_compression_q_may_dip_below_zero_by_load_cell_noise_only():
    """q >= -5 % of the confinement in compression: a zero offset of a few kPa passes, 10 % does not."""
    noisy = _shear(test_id="N")
    noisy["q"] = noisy["q"] - 3.0  # -3 kPa at the start (100 kPa cell): noise
    triaxds.build_tests([noisy])
    noisy["q"][0] = -10.0
    with pytest.raises(triaxds.SchemaError, match="'q' of test N falls to -10"):
        triaxds.build_tests([noisy])


def test_oedometer_needs_sigma_a_and_e_and_no_q_or_p():
    ds = triaxds.build_tests([_oedometer(test_id="O1")])
    assert "q" not in ds and "p" not in ds and ds.sigma_a.attrs["units"] == "kPa"
    with pytest.raises(triaxds.SchemaError, match=r"missing variable 'e' \(needed by oedometer tests\)"):
        triaxds.build_tests([{k: v for k, v in _oedometer().items() if k != "e"}])
    # in a dataset with triaxial tests, an oedometer's q and p are NaN (no lateral stress measured)
    both = triaxds.combine([ds, triaxds.build_tests([_shear(test_id="T1")])])
    assert np.isnan(both.q.sel(test="O1")).all() and np.isfinite(both.sigma_a.sel(test="O1")).sum() == 12
    # ... but a triaxial test without q is refused
    gone = both.copy(deep=True)
    gone["q"].loc[{"test": "T1"}] = np.nan
    with pytest.raises(triaxds.SchemaError, match="'q' of test T1 has no value; a triaxial_compression test needs it"):
        triaxds.validate(gone)


def test_oedometer_with_lateral_stress_obeys_q_and_p_of_the_principal_stresses():
    o = _oedometer(test_id="K0")
    k0 = 0.45
    o["sigma_r"] = k0 * o["sigma_a"]
    o["q"] = o["sigma_a"] - o["sigma_r"]
    o["p"] = (o["sigma_a"] + 2 * o["sigma_r"]) / 3
    ds = triaxds.build_tests([o])
    assert np.allclose(ds.q / ds.p, 3 * (1 - k0) / (1 + 2 * k0))
    o["p"] = o["p"] * 1.05  # a p that is not (sigma_a + 2 sigma_r)/3
    with pytest.raises(triaxds.SchemaError, match=r"'p' of test K0 differs from \(sigma_a \+ 2 sigma_r\)/3"):
        triaxds.build_tests([o])


def test_compression_tests_are_drained_first_loading_and_of_known_type():
    with pytest.raises(triaxds.SchemaError, match="a oedometer test is drained, not undrained"):
        triaxds.build_tests([_oedometer(drainage="undrained")])
    o = _oedometer(test_id="U")
    o["eps_a"] = o["eps_a"].copy()
    o["eps_a"][6:] = o["eps_a"][6:] - 0.05  # the specimen swells: an unloading stage
    with pytest.raises(triaxds.SchemaError, match="'eps_a' of test U is not monotonic"):
        triaxds.build_tests([o])
    with pytest.raises(triaxds.SchemaError, match="'test_type' has value"):
        triaxds.build_tests([_shear(test_type="cyclic")])


def _stages(e_end=0.70, q_end=0.0, k0=None):
    """An isotropic (or K0) consolidation to 100 kPa and the drained shearing that follows it."""
    p = np.geomspace(20, 100, 9)
    e = e_end + 0.03 * np.log(100 / p)
    cons = dict(
        material="m",
        source="experiment",
        Cu=1.5,
        confinement=20.0,
        drainage="drained",
        e0=float(e[0]),
        test_type="isotropic_compression",
        specimen="S1",
        stage="consolidation",
        test_id="S1/consolidation",
        eps_a=(e[0] - e) / (1 + e[0]) / 3,
        p=p,
        q=np.full(9, q_end),
        e=e,
    )
    shear = _shear(test_id="S1", specimen="S1", stage="shearing", e0=0.70)
    return cons, shear


def test_a_consolidation_stage_joins_the_shearing_that_follows_it():
    cons, shear = _stages()
    ds = triaxds.build_tests([cons, shear])
    assert list(ds.stage.values) == ["consolidation", "shearing"] and set(ds.specimen.values) == {"S1"}
    assert float(ds.e.sel(test="S1/consolidation").dropna("step")[-1]) == pytest.approx(float(ds.e0.sel(test="S1")))
    cons, shear = _stages(e_end=0.72)  # the shearing e0 is not where the consolidation ended
    with pytest.raises(triaxds.SchemaError, match="ends at e = 0.72, the shearing starts at e0 = 0.7"):
        triaxds.build_tests([cons, shear])
    cons, shear = _stages()
    cons["p"] = cons["p"] * 1.1  # ends at 110 kPa, shearing starts at 100 kPa
    with pytest.raises(triaxds.SchemaError, match="ends at p = 110 kPa, the shearing starts at p = 100 kPa"):
        triaxds.build_tests([cons, shear])
    cons, shear = _stages()
    with pytest.raises(triaxds.SchemaError, match="2 consolidation stages"):
        triaxds.build_tests([cons, dict(cons, test_id="again"), shear])
    with pytest.raises(triaxds.SchemaError, match="cannot be a 'consolidation' stage"):
        triaxds.build_tests([dict(shear, stage="consolidation")])


def test_a_1_0_archive_is_read_and_validated_by_the_1_0_rules(tmp_path):
    """A 1.0 archive (the DEM campaign as shipped before 1.1, tests/data) opens, its tests are triaxial
    compression tests, and a 1.0 dataset keeps the 1.0 rules (q < 0 is no error there) until it is
    combined with 1.1 data."""
    from pathlib import Path

    tree = triaxds.open_archive(Path(__file__).parent / "data" / "dem_campaign_schema_1_0.nc")
    ds = tree["tests"].to_dataset()
    assert tree.attrs["schema"] == "triaxds-1.0" and ds.attrs["schema"] == "triaxds-1.0"
    assert "test_type" not in ds and set(schema.test_types(ds)) == {"triaxial_compression"}
    old = ds.isel(test=[0]).copy(deep=True)
    old["q"][0, 1:4] = -0.5 * float(old.confinement[0])  # q < 0 in a 1.0 compression test: valid in 1.0
    triaxds.validate(old)
    path = tmp_path / "old.nc"
    triaxds.to_archive(old, path)
    back = triaxds.open_archive(path)["tests"].to_dataset()
    assert back.attrs["schema"] == "triaxds-1.0"  # written back, it keeps its version and its rules
    xr.testing.assert_identical(back, schema.index_tests(old))
    both = triaxds.combine([ds.isel(test=[1]), triaxds.build_tests([_extension(test_id="E1")])])
    assert both.attrs["schema"] == "triaxds-1.1" and list(both.test_type.values) == [
        "triaxial_compression",
        "triaxial_extension",
    ]
    with pytest.raises(triaxds.SchemaError, match="falls to"):
        triaxds.combine([old, triaxds.build_tests([_extension(test_id="E1")])])


def test_why_1_1_is_a_new_version_the_1_0_rules_refuse_an_extension_test():
    ds = triaxds.build_tests([_extension(test_id="E1")])
    as_old = ds.drop_vars(["test_type", "specimen", "stage"], errors="ignore").assign_attrs(schema="triaxds-1.0")
    with pytest.raises(triaxds.SchemaError, match="not monotonic"):
        triaxds.validate(as_old)


def test_lazy_validation_checks_the_test_type_rules_when_computed(tmp_path):
    import dask

    ds = triaxds.build_tests([_shear(test_id=f"T{i}") for i in range(3)] + [_extension(test_id="E1")])
    path = tmp_path / "a.nc"
    triaxds.to_archive(ds, path)
    import netCDF4

    with netCDF4.Dataset(path, "a") as nc:
        nc["tests"]["q"][1, 5] = -50.0  # T1 (compression) dips to -50 kPa
    lazy = triaxds.open_archive(path, chunks={})
    with dask.config.set(scheduler="synchronous"), pytest.raises(triaxds.SchemaError, match="q' of test T1 falls"):
        lazy["tests"]["q"].compute()
    lazy.close()
