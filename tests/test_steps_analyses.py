"""The named steps of schema, critical_state and _window_stats (issue 25), each tested alone."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import xarray as xr
from scipy.stats import theilslopes

from triaxds import _window_stats as ws
from triaxds import critical_state, schema
from triaxds.exceptions import SchemaError


# ------------------------------------------------------------------------------------------------
# the compiled Theil-Sen of _window_stats against scipy's (the plain reference)
# ------------------------------------------------------------------------------------------------
def _documented_stderr(x, y, slope):
    """The robust standard error the module docstrings define: 1.4826 MAD of the residuals about the
    Theil-Sen line over sqrt(sum (x - mean x)^2)."""
    resid = y - slope * x
    resid = resid - np.median(resid)
    return 1.4826 * np.median(np.abs(resid)) / np.sqrt(np.sum((x - x.mean()) ** 2))


@pytest.mark.parametrize("n_window", [12, 150, 600])
def test_compiled_theil_sen_agrees_with_scipy(n_window):
    rng = np.random.default_rng(n_window)
    ntest, m = 6, n_window + 40
    eps = np.tile(np.linspace(0.0, 0.3, m), (ntest, 1))
    eps[:, -n_window + 2] = eps[:, -n_window + 1]  # tied strains in the window
    q = 200 + 40 * eps + rng.standard_normal((ntest, m))
    p = 100 + rng.standard_normal((ntest, m))
    e = 0.7 - 0.02 * eps + 1e-3 * rng.standard_normal((ntest, m))
    q[:, 3] = np.nan
    window = float(np.min(eps[:, -1] - eps[:, -n_window]))
    st = ws.window_stats(eps, q, p, e, window, 5)
    assert (st["code"] == ws.OK).all()
    for i in range(ntest):
        sel = (eps[i] >= eps[i].max() - window * (1 + 1e-9)) & np.isfinite(q[i]) & np.isfinite(p[i])
        for k, y in enumerate((q[i], p[i], e[i])):
            x, yy = eps[i][sel], y[sel]
            if x.size > ws.MAX_POINTS:  # the documented binning first, then the same estimator
                g = np.arange(x.size) * ws.MAX_POINTS // x.size
                x, yy = np.bincount(g, x) / np.bincount(g), np.bincount(g, yy) / np.bincount(g)
            want = theilslopes(yy, x).slope
            assert st["slope"][i, k] == pytest.approx(want, rel=1e-12, abs=0)
            assert st["stderr"][i, k] == pytest.approx(_documented_stderr(x, yy, want), rel=1e-9)
            ref = critical_state.theil_sen_slope(eps[i][sel], y[sel], ws.MAX_POINTS)
            assert st["slope"][i, k] == pytest.approx(ref[0], rel=1e-12, abs=0)
            assert st["stderr"][i, k] == pytest.approx(ref[1], rel=1e-9)


def test_reference_theil_sen_is_scipys_with_the_documented_stderr():
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0, 1, 80))
    y = 2.0 * x + rng.standard_normal(80)
    s, se = critical_state.theil_sen_slope(x, y)
    assert s == theilslopes(y, x).slope
    assert se == pytest.approx(_documented_stderr(x, y, s), rel=1e-12)


def test_median_steps_of_the_pairwise_slopes():
    rng = np.random.default_rng(5)
    k = 60
    xs, ys = np.sort(rng.uniform(0, 1, k)), rng.standard_normal(k)
    xs[5:8] = xs[5]
    buf = np.empty(k * (k - 1) // 2 + 255)
    nb = ws._all_slopes(xs, ys, k, buf)
    i, j = np.triu_indices(k, 1)
    dx = xs[j] - xs[i]
    every = (ys[j] - ys[i])[dx != 0] / dx[dx != 0]
    assert nb == every.size and np.array_equal(np.sort(buf[:nb]), np.sort(every))
    lo, hi = np.quantile(every, [0.4, 0.6])
    m, below, kept = ws._slopes_in_bracket(xs, ys, k, lo, hi, buf)
    assert (m, below, kept) == (every.size, int((every < lo).sum()), int(((every >= lo) & (every <= hi)).sum()))
    r2 = m // 2
    r1 = r2 if m % 2 else r2 - 1
    assert ws._middle_of_kept(buf, kept, r1 - below, r2 - below) == np.median(every)
    lo_s, hi_s = ws._sample_bracket(xs, ys, k, np.empty(255))
    assert lo_s <= np.median(every) <= hi_s


def test_gather_window_keeps_finite_stresses_at_large_strain():
    eps = np.array([[0.0, 0.1, 0.2, 0.3, np.nan]])
    q = np.array([[1.0, 2.0, np.nan, 4.0, 5.0]])
    p = np.array([[1.0, -1.0, 1.0, 2.0, 1.0]])
    e = np.zeros_like(q)
    xw, yw = np.empty(5), np.empty((4, 5))
    n = ws._gather_window(eps, q, p, e, 0, 0.05, xw, yw)
    assert n == 2 and list(xw[:n]) == [0.1, 0.3]
    assert np.isnan(yw[3, 0]) and yw[3, 1] == 2.0  # q/p' is NaN where p' <= 0
    assert ws._strain_range(eps, 0) == (True, 0.0, 0.3)


# ------------------------------------------------------------------------------------------------
# critical_state steps
# ------------------------------------------------------------------------------------------------
def test_final_window_reasons():
    eps = np.linspace(0, 0.2, 21)
    q = np.full(21, 100.0)
    p = np.full(21, 50.0)
    sel, end, n, why = critical_state._final_window(eps, q, p, 0.05, 5)
    assert why == "" and end == pytest.approx(0.2) and n == 6 and sel.sum() == 6
    assert critical_state._final_window(eps, q, p, 0.5, 5)[3].startswith("record shorter than the window")
    assert critical_state._final_window(np.full(3, np.nan), q[:3], p[:3], 0.05, 5)[3] == "no samples"
    assert "at least 7 needed" in critical_state._final_window(eps, q, p, 0.05, 7)[3]
    assert critical_state._final_window(eps, q * np.nan, p, 0.05, 5)[3].startswith("no finite q and p'")


def test_change_reason_and_window_changes():
    assert critical_state._change_reason("e", 0.012, 0.005).startswith("still dilating (e changes by +0.012")
    x = np.linspace(0.25, 0.3, 30)
    vals = {"e": 0.7 + 0.4 * x, "q": np.full(30, 100.0), "p": np.full(30, 50.0), "eta": np.full(30, 2.0)}
    out, reasons = critical_state._window_changes(x, vals, 0.05, 50.0, critical_state.DEFAULT_MAX_CHANGE, 5)
    assert out["delta_e"] == pytest.approx(0.02) and out["delta_q"] == 0.0
    assert len(reasons) == 1 and reasons[0].startswith("still dilating")


# ------------------------------------------------------------------------------------------------
# schema steps
# ------------------------------------------------------------------------------------------------
def test_per_test_values_defaults_and_types():
    t = {"material": "sand", "source": "lab", "Cu": 2.0, "confinement": 100.0, "drainage": "drained"}
    assert schema._per_test_value(t, "e0", 0) != schema._per_test_value(t, "e0", 0)  # NaN
    assert schema._per_test_value(t, "stage", 0) == ""
    assert np.isnan(schema._per_test_value(t, "eps_max", 0))
    assert schema._per_test_value(t, "test_id", 3).endswith("-3")
    with pytest.raises(SchemaError, match="missing per-test key 'material'"):
        schema._per_test_value({}, "material", 1)
    assert schema._coord_array(["a", 1], None).dtype.kind == "U"
    assert schema._coord_array([1, 2.5], None).dtype == float
    assert schema._coord_array([1, 2], {"dtype": "str"}).tolist() == ["1", "2"]
    samples, extra = schema._test_key_kinds([{**t, "q": [1.0], "eps_max": 0.2}, {**t, "p": [1.0, 2.0]}])
    assert samples == ["q", "p"] and extra == ["eps_max"]
    pad = schema._padded_samples([{"q": [1.0]}, {"q": [1.0, 2.0]}], ["q"])["q"]
    assert pad.shape == (2, 2) and np.isnan(pad[0, 1])


def test_stress_identities_and_units_steps():
    sa = np.array([[300.0, 310.0]])
    sr = np.array([[100.0, 100.0]])
    rec = {"sigma_a": sa, "sigma_r": sr, "q": sa - sr, "p": (sa + 2 * sr) / 3 + np.array([[0.0, 5.0]])}
    msgs = schema._stress_identity_violations(rec, 1e-3, np.array(["T1"]))
    assert msgs == ["'p' of test T1 differs from (sigma_a + 2 sigma_r)/3 by up to 5 kPa"]
    assert schema._stress_identity_violations({**rec, "sigma_r": None}, 1e-3, ["T1"]) == []
    da = xr.DataArray([1.0], dims=("test",), attrs={"units": "Pa"})
    assert schema._units_violations("p", {"units": "kPa"}, da) == ["'p' has units 'Pa', expected 'kPa'"]
    assert schema._units_violations("p", {"units": None}, da) == []
    assert schema._allowed_violations("drainage", {"allowed": ["drained"]}, xr.DataArray(["x"])) != []
    assert schema._blank_coordinate("test_type", "U", 2).tolist() == [schema.DEFAULT_TEST_TYPE] * 2
    assert np.isnan(schema._blank_coordinate("Cu", "f", 1)).all()


def test_resample_is_one_function():
    compare = importlib.import_module("triaxds.compare")  # triaxds.compare is the function
    assert compare.resample is schema.resample
    axis = np.array([0.0, 0.5, 1.0, 2.0])
    out = schema.resample([0.0, np.nan, 1.0], [0.0, 5.0, 2.0], axis)
    assert out[:3].tolist() == [0.0, 1.0, 2.0] and np.isnan(out[3])
    assert np.isnan(schema.resample([0.0], [1.0], axis)).all()
    # the calibration's rule: the first value before the record, its end within a tolerance
    x, y = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0])
    at = np.array([0.0, 0.25, 0.3 + 5e-13, 0.31])
    want = np.interp(at, x, y)
    want[at > x[-1] + 1e-12] = np.nan
    assert np.array_equal(schema.resample(x, y, at, left=None, end_tol=1e-12), want, equal_nan=True)
    assert np.array_equal(schema.resample(x, y, at), np.interp(at, x, y, left=np.nan, right=np.nan), equal_nan=True)
