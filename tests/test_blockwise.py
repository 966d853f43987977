"""Analyses of dask-chunked tests chunk by chunk (issue 26): critical states, simulations and comparisons of a
dataset chunked along ``test`` are lazy and equal to the in-memory path; calibrations on dask.distributed
equal the serial loop."""

from __future__ import annotations

import json
import warnings

import dask.array as da
import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds.compare import ComparisonWarning, compare
from triaxds.critical_state import extract_critical_state
from triaxds.drivers import simulate, test_programme
from triaxds.exceptions import CalibrationError, FitError
from triaxds.models import ModelCu

CHUNK = 7  # tests per chunk: the 21 simulated tests give chunks of 7


def _lazy(ds: xr.Dataset) -> bool:
    return all(isinstance(ds[v].data, da.Array) for v in ds.data_vars)


def _open_chunked(path) -> xr.Dataset:
    """The tests of the archive ``path``, lazily, in chunks of :data:`CHUNK` tests (storage chunks kept)."""
    return triaxds.open_archive(path, chunks={})["tests"].to_dataset().chunk({"test": CHUNK})


def _programme():
    """22 tests: drained and undrained, dense and loose (loose undrained ones liquefy and are flagged), one
    isotropic compression (its own variables sigma_a, sigma_r: only in its chunk) and, in the last chunk,
    a repeat of the first specimen from another source (simulated once, in memory as chunk by chunk)."""
    rng = np.random.default_rng(26)
    n = 20
    cu = np.r_[rng.uniform(1.0, 6.0, n), 2.0, 2.0]
    conf = np.r_[rng.choice([100.0, 500.0], n), 200.0, 200.0]
    e0 = np.r_[rng.uniform(0.60, 0.95, n), 0.7, 0.7]
    drn = np.concatenate([np.where(rng.random(n) < 0.4, "undrained", "drained"), ["drained", "drained"]])
    kind = ["triaxial_compression"] * (n + 2)
    kind[10] = "isotropic_compression"
    src = ["programme"] * (n + 2)
    src[-1] = "again"
    cu[-1], conf[-1], e0[-1], drn[-1] = cu[0], conf[0], e0[0], drn[0]
    stress = np.where(np.array(kind) == "isotropic_compression", 800.0, np.nan)
    ids = [f"T{i:02d}" for i in range(n + 2)]
    return test_programme(
        material="dem",
        Cu=cu,
        confinement=conf,
        e0=e0,
        drainage=drn,
        test_type=kind,
        stress_max=stress,
        source=src,
        test_id=ids,
        eps_max=0.3,
    )


@pytest.fixture(scope="module")
def tests_data():
    """Simulated tests with failed specimens: liquefied ones, one without samples, one of three samples
    (both degenerate for the critical state), one whose record stops early."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ds = simulate(ModelCu.from_preset("dem"), _programme(), n_increments=120)
    ds = ds.copy(deep=True)
    for v in ("eps_a", "eps_v", "q", "p", "e", "u"):
        ds[v][8, :] = np.nan  # no samples
        ds[v][15, 3:] = np.nan  # three samples: shorter than the window
        ds[v][17, 60:] = np.nan  # stopped at half its strain
    return ds


def test_critical_state_of_chunked_tests_is_lazy_and_equal_to_in_memory(tests_data):
    chunked = tests_data.chunk({"test": CHUNK})
    lazy = extract_critical_state(chunked)
    assert _lazy(lazy)
    assert lazy.chunks["test"] == (7, 7, 6)  # chunk by chunk: 21 tests, the compression one left out
    want = extract_critical_state(tests_data)
    xr.testing.assert_identical(lazy.compute(), want)
    # the degenerate tests flagged in their chunk, the compression test left out and named
    assert "isotropic_compression" in want.attrs["left_out"] and lazy.attrs["left_out"] == want.attrs["left_out"]
    reasons = [str(r) for r in want["reason"].values]
    assert any(r.startswith("record shorter than the window") for r in reasons)
    # texts of later chunks longer than any of the first chunk are kept whole
    assert max(len(r) for r in reasons[CHUNK:]) > len(reasons[0])


def test_critical_state_of_chunked_tests_written_to_an_archive(tests_data, tmp_path):
    path = tmp_path / "a.nc"
    triaxds.to_archive(tests_data.drop_isel(test=8), path, mode="w")  # an archive refuses a test without samples
    tests = _open_chunked(path)
    lazy = extract_critical_state(tests, window=0.08, max_delta_e=0.01)
    assert _lazy(lazy)
    triaxds.to_archive(lazy, path, group="critical_state")
    back = triaxds.open_archive(path)["critical_state"].to_dataset()
    xr.testing.assert_identical(back, extract_critical_state(tests.compute(), window=0.08, max_delta_e=0.01))


def test_critical_state_raise_of_a_chunked_dataset_raises_when_computed(tests_data):
    lazy = extract_critical_state(tests_data.chunk({"test": CHUNK}), errors="raise")
    with pytest.raises(FitError, match="T08"):
        lazy.compute()


def test_simulate_of_a_chunked_programme_is_lazy_and_equal_to_in_memory():
    prog = _programme()
    model = ModelCu.from_preset("dem")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = simulate(model, prog, n_increments=120)
        lazy = simulate(model, prog.chunk({"test": CHUNK}), n_increments=120)
        assert _lazy(lazy) and "sigma_a" in lazy
        got = lazy.compute()
    assert want.sizes["test"] == prog.sizes["test"] - 1  # the repeated specimen simulated once
    xr.testing.assert_identical(got.drop_attrs(deep=False), want.drop_attrs(deep=False))
    assert {k: v for k, v in got.attrs.items() if k != "integration"} == {
        k: v for k, v in want.attrs.items() if k != "integration"
    }
    info = json.loads(got.attrs["integration"])
    assert sum(b["n_tests"] for b in info["batches"]) == want.sizes["test"]
    # the per-test coordinates are in memory: selecting a test reads no other chunk
    assert not isinstance(lazy["test_id"].data, da.Array)


def test_simulate_like_a_chunked_archive_with_samples(tests_data, tmp_path):
    path = tmp_path / "a.nc"
    triaxds.to_archive(tests_data.drop_isel(test=8), path, mode="w")  # with the compression test (to its p')
    tests = _open_chunked(path)
    model = ModelCu.from_preset("dem")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = simulate(model, tests.compute(), n_increments=60)
        got = simulate(model, tests, n_increments=60)
        assert _lazy(got)
        got = got.compute()
    # each test simulated to its own recorded strain (test 17 stopped at half of it), the compression test to
    # its largest p'
    xr.testing.assert_identical(got.drop_attrs(deep=False), want.drop_attrs(deep=False))


def test_compare_of_chunked_tests_is_lazy_and_equal_to_in_memory(tests_data):
    ref = tests_data.isel(test=np.r_[0:10, 11:21])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # test 8 of the reference (no samples) has no partner, nor have the last three
        cand = simulate(ModelCu.from_preset("dem"), ref.isel(test=np.r_[0:8, 9:17]), n_increments=60)
    cand = cand.assign_coords(source=("test", ["coarse"] * cand.sizes["test"]))
    with pytest.warns(ComparisonWarning):
        want = compare(ref, cand)
    with pytest.warns(ComparisonWarning):
        lazy = compare(ref.chunk({"test": CHUNK}), cand.chunk({"test": 5}))
    assert _lazy(lazy)
    xr.testing.assert_identical(lazy.compute(), want)
    # 20 reference tests: T08 without samples and the last three have no partner (16 matched; with 60
    # fixed increments T11 also liquefied at its first increment, which error control does not)
    assert want["matched"].sum() == 16 and "T08" in want.attrs["unmatched_reference_tests"]


def test_one_chunk_is_analysed_in_memory_and_a_lazy_result_combines_with_tests_in_memory(tests_data):
    # a small archive opened lazily is one chunk: its simulation is in memory, with every test's status
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        one = simulate(ModelCu.from_preset("dem"), tests_data.chunk({"test": -1}), n_increments=60)
        lazy = simulate(ModelCu.from_preset("dem"), tests_data.chunk({"test": CHUNK}), n_increments=60)
    assert not _lazy(one) and "status" in one.coords and _lazy(lazy)
    # data beside a lazy simulation (a figure's panel): per-test text of both is concatenated in memory
    both = triaxds.schema.combine([tests_data.isel(test=[0, 1]), lazy.isel(test=[0, 1])])
    assert both.sizes["test"] == 4
    np.testing.assert_array_equal(both["q"].values[2:, :61], one["q"].values[:2])  # NaN-padded to 121 steps


# ------------------------------------------------------------------------------------------------
# calibrations on dask.distributed
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def calibration_jobs():
    from triaxds.models.protocol import with_params

    true = ModelCu.from_preset("hostun")
    prog = test_programme(
        material="hostun", Cu=[1.5, 3.0, 6.0], confinement=[100, 200, 400], e0=[0.80, 0.85, 0.75], eps_max=0.25
    )
    data = simulate(true, prog, n_increments=200)
    start = with_params(true, {"D": 0.8 * 0.8, "phi_mu": 28.4 * 1.1})
    return [
        {"model": start, "data": data, "vary": ["D", "phi_mu"], "tests": [t], "n_increments": 200, "name": f"c{k}"}
        for k, t in enumerate(data["test_id"].values.tolist())
    ]


@pytest.fixture(scope="module")
def cluster():
    dd = pytest.importorskip("dask.distributed")
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


def test_calibrate_many_equals_the_serial_loop(calibration_jobs, cluster):
    from dask.distributed import Client

    from triaxds.calibration import calibrate
    from triaxds.cluster import calibrate_many

    serial = [calibrate(**job) for job in calibration_jobs]
    by_address = calibrate_many(calibration_jobs, cluster.scheduler_address, progress=False)
    with Client(cluster) as client:
        by_client = calibrate_many({j["name"]: j for j in calibration_jobs}, client, progress=False)
        assert client.status == "running"  # a client given is not closed
    for a, b, c in zip(serial, by_address, by_client):
        assert a.name == b.name == c.name
        assert a.values == b.values == c.values and a.cost == b.cost == c.cost and a.nfev == b.nfev
        assert a.success == b.success
        xr.testing.assert_identical(a.metrics, b.metrics)
    assert {r.values["D"] != serial[0].initial_params.D for r in by_address} == {True}  # they did fit


def test_calibrate_many_failed_jobs(calibration_jobs, cluster):
    from triaxds.calibration import CalibrationWarning
    from triaxds.cluster import calibrate_many

    jobs = [calibration_jobs[0], calibration_jobs[1] | {"tests": ["nowhere"], "name": "bad"}]
    with pytest.warns(CalibrationWarning, match="bad failed: CalibrationError: test 'nowhere'"):
        res = calibrate_many(jobs, cluster.scheduler_address, progress=False)
    assert res[1] is None and res[0].name == "c0"
    with pytest.raises(CalibrationError, match="bad"):
        calibrate_many(jobs, cluster.scheduler_address, progress=False, errors="raise")
    with pytest.raises(CalibrationError, match="lacks"):
        calibrate_many([{"model": 1}], cluster.scheduler_address)
    with pytest.raises(CalibrationError, match="no dask scheduler reached"):
        calibrate_many(calibration_jobs[:1], "not a scheduler address")
