"""Issue 15 section 5: the ``test`` dimension is indexed by ``test_id`` on every dataset triaxds returns.

``ds.sel(test=ID)`` must give the same test as selecting by position, on the output of each public
function that returns tests-indexed data, and archives keep round-tripping identically and CF-clean.
"""

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import drivers, schema
from triaxds.io import archive
from triaxds.models import ModelCu, ModelIg


def _check_sel(ds, k=-1):
    """``sel(test=id)`` picks the test whose ``test_id`` is ``id``, as ``isel`` does."""
    assert "test" in ds.indexes  # an index, not just a dimension
    ids = [str(x) for x in ds["test_id"].values]
    assert list(ds.indexes["test"]) == ids
    picked = ds.sel(test=ids[k])
    xr.testing.assert_identical(picked, ds.isel(test=k))
    xr.testing.assert_identical(ds.sel(test=[ids[0], ids[k]]), ds.isel(test=[0, k]))
    return picked


def _tests():
    eps = np.linspace(0, 0.25, 11)
    return triaxds.build_tests(
        [
            dict(
                test_id=f"TMD_DR{i}",
                material="hostun",
                source="experiment",
                Cu=1.5 + i,
                confinement=100.0 * (i + 1),
                drainage="drained",
                e0=0.7,
                eps_a=eps,
                q=300 * eps / (0.02 + eps) * (1 + i / 10),
                p=100 * (i + 1) + 100 * eps / (0.02 + eps),
            )
            for i in range(3)
        ]
    )


@pytest.fixture(scope="module")
def programme():
    return drivers.test_programme(
        material="hostun",
        Cu=[1.1, 2.5, 2.5],
        confinement=[100, 400, 400],
        e0=[0.75, 0.66, 0.66],
        drainage=["drained", "drained", "undrained"],
        eps_max=0.3,
    )


@pytest.fixture(scope="module")
def simulated(programme):
    return triaxds.simulate(ModelCu.from_preset("hostun"), programme, n_increments=400)


def test_schema_functions(tmp_path):
    ds = _tests()
    one = _check_sel(ds)
    assert float(one.confinement) == 300.0 and str(one.test_id.values) == "TMD_DR2"
    _check_sel(triaxds.validate(ds))
    _check_sel(ds.triax.sel_tests(material="hostun"))
    both = _check_sel(triaxds.combine([ds.isel(test=[0]), ds.isel(test=[1, 2])]), k=1)
    assert str(both.test_id.values) == "TMD_DR1"
    # changing test_id: archives and combine follow it; validate names a stale index
    renamed = ds.assign_coords(test_id=("test", ["a", "b", "c"], ds.test_id.attrs))
    with pytest.raises(triaxds.SchemaError, match="index differs from test_id"):
        triaxds.validate(renamed)
    assert list(schema.index_tests(renamed).indexes["test"]) == ["a", "b", "c"]


def test_archives_round_trip_the_index(tmp_path):
    ds = _tests()
    path = tmp_path / "a.nc"
    triaxds.to_archive(ds, path)
    triaxds.to_archive(ds.isel(test=[0]), path, group="simulations/one")
    tree = triaxds.open_archive(path)
    xr.testing.assert_identical(tree["tests"].to_dataset(), ds)
    _check_sel(tree["tests"].to_dataset())
    _check_sel(archive.read_group(path, "tests"))
    lazy = triaxds.open_archive(path, chunks={})
    _check_sel(lazy["tests"].to_dataset().compute())
    xr.testing.assert_identical(lazy["tests"].to_dataset().compute(), ds)
    # the file keeps the plain layout: no string coordinate variable 'test' (CF), test_id stored once
    import netCDF4

    with netCDF4.Dataset(path) as nc:
        assert "test" not in nc["tests"].variables and "test_id" in nc["tests"].variables
        assert nc["tests"].getncattr(archive.TEST_INDEX_ATTR) == "test_id"
    # many archives: ids repeated across files are prefixed, and the index follows
    b = tmp_path / "b.nc"
    triaxds.to_archive(ds.assign_coords(Cu=ds.Cu.copy(data=ds.Cu.values + 10)), b)
    many = triaxds.open_tests([path, b])
    assert many.indexes["test"][3] == "b:TMD_DR0"
    _check_sel(many.compute())
    # a renamed dataset written as is gets its index from test_id
    renamed = ds.assign_coords(test_id=("test", ["a", "b", "c"], ds.test_id.attrs))
    triaxds.to_archive(renamed, path, group="simulations/renamed")
    assert list(triaxds.open_archive(path)["simulations/renamed"].indexes["test"]) == ["a", "b", "c"]


def test_importers(tmp_path):
    f = tmp_path / "t.csv"
    eps = np.linspace(0, 20, 21)
    q = 300 * eps / (2 + eps)
    f.write_text("eps,q,epsv\n" + "\n".join(f"{a},{b},{-0.1 * a}" for a, b in zip(eps, q)) + "\n")
    ds = triaxds.read_table(
        f,
        columns={"eps": "eps_a", "q": "q", "epsv": "eps_v"},
        units={"eps_a": "%", "q": "kPa", "eps_v": "%"},
        material="m",
        Cu=1.5,
        confinement=100,
        drainage="drained",
        e0=0.7,
        test_id="T1",
    )
    assert float(ds.sel(test="T1").q.max()) == pytest.approx(q.max())
    from test_gdslab import KW, _write

    gds = triaxds.read_gdslab(_write(tmp_path), drainage="drained", test_id="G1", **KW)
    assert float(gds.sel(test="G1").confinement) == pytest.approx(400.0)


def test_models_drivers_and_critical_states(programme, simulated):
    _check_sel(programme)
    sim = _check_sel(simulated, k=1)
    assert float(sim.confinement) == 400.0 and str(sim.drainage.values) == "drained"
    drained = programme.isel(test=[0, 1]).assign_coords(material=("test", ["glass_beads"] * 2))
    ig = triaxds.simulate(ModelIg.from_preset("glass_beads_ig"), drained, n_increments=400)
    _check_sel(ig)
    cs = triaxds.extract_critical_state(simulated)
    one = _check_sel(cs, k=1)
    # the selected critical state is the one of the selected test (final-window mean of q)
    q_end = simulated.sel(test=str(one.test_id.values)).q.values
    assert float(one.q_cs) == pytest.approx(np.nanmean(q_end[-20:]), rel=0.05)


def test_compare_and_calibration(simulated):
    data = simulated.assign_coords(source=("test", ["experiment"] * 3))
    data = schema.index_tests(data.assign_coords(test_id=("test", ["E1", "E2", "E3"], data.test_id.attrs)))
    from triaxds.compare import compare  # triaxds.compare is the module once it is imported (issue 15)

    cmp = compare(data, simulated)
    row = cmp.sel(test="E2")
    assert float(row.nrmse_q.squeeze()) == pytest.approx(0.0, abs=1e-9)  # identical curves
    xr.testing.assert_identical(row, cmp.isel(test=1))
    res = triaxds.calibrate(ModelCu.from_preset("hostun"), data.isel(test=[0]), vary=["G_p"], n_increments=200)
    _check_sel(res.simulated, k=0)
