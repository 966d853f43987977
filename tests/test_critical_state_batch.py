"""The compiled all-tests stationarity computation of extract_critical_state equals the plain per-test
reference (window_critical_state with numpy's theil_sen_slope), flags and reasons exactly and values
within a bound on rounding, on a seeded synthetic programme with every kind of record, and on the
shipped DEM campaign.

The values are compared within a bound derived from the arithmetic, not to the bit.  A sum of n terms of
magnitude at most y_max, evaluated in any order, is within (n - 1) u n y_max of the exact sum (Higham
2002, *Accuracy and Stability of Numerical Algorithms*, eq. 4.4; u = 2**-53), so two correct means differ
by at most 2 n u y_max; the Theil-Sen slopes divide differences of bin means down to 1/200 of the window
apart, which amplifies that by at most the number of bins.  The bound does not depend on the order in
which a library happens to sum (numpy's changes with its version and the processor's vector width); a
wrong statistic misses it by many orders of magnitude."""

from __future__ import annotations

import numpy as np
import pytest

from triaxds import _window_stats as ws
from triaxds import critical_state as csm
from triaxds.parallel import threads

KEYS = (
    [f"{v}_cs" for v in ("q", "p", "e", "eta")]
    + [f"{v}_cs_std" for v in ("q", "p", "e", "eta")]
    + [f"delta_{v}" for v in ("q", "p", "e", "eta")]
    + [f"delta_{v}_stderr" for v in ("q", "p", "e", "eta")]
    + ["n_window", "eps_end"]
)


def _reference(eps, q, p, e, drained, floor, **kw):
    return [
        csm.window_critical_state(eps[i], q[i], p[i], e[i], drained=bool(drained[i]), p_floor=float(floor[i]), **kw)
        for i in range(eps.shape[0])
    ]


#: unit roundoff of float64
U = np.finfo(float).eps / 2
#: amplification of rounding by the Theil-Sen slopes: differences of bin means over spacings down to 1/200 of
#: the window (csm.theil_sen_slope), with the factor 2 of comparing two evaluations and 2 for the std
AMPLIFY = 2 * 2 * 200


def _rounding_bound(records, n_points):
    """Per test and variable, the bound on the difference of two correct evaluations (module docstring):
    AMPLIFY * n u y_max, with n the test's finite points and y_max its largest |value| of the variable."""
    out = {}
    for v, y in records.items():
        with np.errstate(all="ignore"):
            ymax = np.nanmax(np.where(np.isfinite(y), np.abs(y), np.nan), axis=1, initial=0.0)
        out[v] = AMPLIFY * n_points * U * np.nan_to_num(ymax)
    return out


def _records(q, p, e, floor):
    with np.errstate(all="ignore"):
        eta = np.where(p > floor[:, None], q / p, np.nan)
    return {"q": q, "p": p, "e": e, "eta": eta}


def _assert_close(got, want, bound, what):
    got, want = np.asarray(got, float), np.asarray(want, float)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{what}: NaN where NaN")
    both = ~np.isnan(want)
    excess = np.abs(got - want)[both] - np.broadcast_to(bound, want.shape)[both]
    assert np.all(excess <= 0), f"{what}: differs by more than rounding (worst excess {excess.max():.3g})"


def _assert_same(batch, ref, eps, records):
    n_points = np.isfinite(eps).sum(axis=1)
    bound = _rounding_bound(records, n_points)
    for k in KEYS:
        want = np.array([r[k] for r in ref], dtype=float)
        got = np.asarray(batch[k], dtype=float)
        if k in ("n_window", "eps_end"):  # a count and a recorded strain: no arithmetic, equal exactly
            np.testing.assert_array_equal(got, want, err_msg=k)
        else:
            _assert_close(got, want, bound[k.split("_")[1] if k.startswith("delta_") else k.split("_")[0]], k)
    assert list(batch["reason"]) == [r["reason"] for r in ref]
    assert list(batch["at_critical_state"]) == [r["at_critical_state"] for r in ref]
    assert list(batch["degenerate"]) == [r["degenerate"] for r in ref]


def _pairwise_error_bound(a):
    """Rounding bound of the kernel's pairwise summation of ``a``: a block of 128 adds 16 terms into each of
    8 accumulators, combines them in 3 levels and adds at most 7 more; blocks are then added in
    ceil(log2(n / 128)) levels.  Error <= depth u sum|a| (Higham 2002, eq. 4.4, to first order)."""
    n = a.size
    depth = 15 + 3 + 7 + (int(np.ceil(np.log2(n / 128))) if n > 128 else 0)
    return 1.01 * depth * U * float(np.sum(np.abs(a)))


def test_pairwise_sum_is_accurate():
    # against the correctly rounded sum (math.fsum), at every size around the block of 128 and beyond
    import math

    rng = np.random.default_rng(5)
    for n in list(range(0, 300)) + [511, 1000, 1001, 4099, 20000]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 4, n)
        assert abs(ws._pairwise_sum(a, 0, n) - math.fsum(a)) <= _pairwise_error_bound(a), n
        if n > 10:
            assert abs(ws._pairwise_sum(a, 3, n - 3) - math.fsum(a[3:])) <= _pairwise_error_bound(a[3:]), n
    # the bound is tight enough to catch a term dropped or counted twice
    a = np.ones(1000)
    assert abs(ws._pairwise_sum(a, 0, 999) - math.fsum(a)) > _pairwise_error_bound(a)


def _programme(seed=11, n=400, m=801):
    """Records of every kind: smooth and noisy, at critical state and not, dense sampling (windows of more
    than 200 points), NaN padding, NaN inside, missing e, undrained, liquefied (p' -> 0), short, empty."""
    rng = np.random.default_rng(seed)
    eps = np.full((n, m), np.nan)
    q, p, e = (np.full((n, m), np.nan) for _ in range(3))
    drained = rng.random(n) < 0.7
    conf = rng.choice([50.0, 100.0, 500.0], n)
    for i in range(n):
        end = rng.uniform(0.02, 0.45)
        k = int(rng.integers(3, m + 1))
        x = np.linspace(0.0, end, k)
        qcs = 0.8 * conf[i] * rng.uniform(0.8, 1.2)
        q_i = qcs * (1 - np.exp(-x / 0.01)) * (1 + rng.uniform(-0.5, 0.5) * x) + rng.normal(
            0, rng.choice([0.0, 0.01, 0.05]) * qcs, k
        )
        p_i = conf[i] + q_i / 3 if drained[i] else conf[i] * np.exp(-x / rng.uniform(0.005, 0.5))
        e_i = 0.7 + rng.uniform(-0.3, 0.3) * x + rng.normal(0, rng.choice([0.0, 1e-3]), k)
        kind = rng.integers(0, 8)
        if kind == 1:
            e_i[:] = np.nan  # volume change unknown
        elif kind == 2:
            q_i[rng.random(k) < 0.3] = np.nan  # holes in the stresses
        elif kind == 3:
            e_i[rng.random(k) < 0.5] = np.nan
        elif kind == 4:
            p_i[-k // 3 :] = 0.0  # p' = 0: no stress ratio there
        eps[i, :k], q[i, :k], p[i, :k], e[i, :k] = x, q_i, p_i, e_i
    eps[0] = np.nan  # no samples
    eps[1, 3:] = np.nan  # three samples only
    return eps, q, p, e, drained, 0.01 * conf


@pytest.mark.parametrize("n_threads", [1, 2])
def test_batch_equals_per_test_reference(n_threads):
    eps, q, p, e, drained, floor = _programme()
    kw = dict(window=csm.DEFAULT_WINDOW, min_points=csm.DEFAULT_MIN_POINTS)
    ref = _reference(eps, q, p, e, drained, floor, limits=csm.DEFAULT_MAX_CHANGE, **kw)
    with threads(n_threads):
        batch = csm._window_critical_states(
            eps, q, p, e, limits=csm.DEFAULT_MAX_CHANGE, drained=drained, p_floor=floor, **kw
        )
    _assert_same(batch, ref, eps, _records(q, p, e, floor))
    # the programme exercised every branch: degenerate kinds, > 200 points in a window, flags both ways
    codes = ws.window_stats(eps, q, p, e, kw["window"], kw["min_points"])["code"]
    assert set(codes.tolist()) >= {ws.OK, ws.NO_SAMPLES, ws.SHORT_RECORD, ws.TOO_FEW}
    assert (batch["n_window"] > ws.MAX_POINTS).any()
    assert batch["at_critical_state"].any() and (~batch["at_critical_state"] & ~batch["degenerate"]).any()
    assert any("volume change unknown" in r for r in batch["reason"])


def test_other_window_and_limits_also_identical():
    eps, q, p, e, drained, floor = _programme(seed=12, n=150)
    lim = {"q": 0.01, "p": 0.04, "eta": 0.01, "e": 0.002}
    kw = dict(window=0.08, min_points=12)
    ref = _reference(eps, q, p, e, drained, floor, limits=lim, **kw)
    batch = csm._window_critical_states(eps, q, p, e, limits=lim, drained=drained, p_floor=floor, **kw)
    _assert_same(batch, ref, eps, _records(q, p, e, floor))


def test_extract_critical_state_on_the_shipped_campaign_equals_the_reference():
    from triaxds.dem import load_campaign

    ds = load_campaign()
    cs = csm.extract_critical_state(ds)
    eps, q, p = (np.asarray(ds[v].values, float) for v in ("eps_a", "q", "p"))
    e = np.asarray(csm.void_ratio(ds)[0].values, float)
    conf = np.asarray(ds["confinement"].values, float)
    drained = np.array([str(d) != "undrained" for d in ds["drainage"].values])
    ref = _reference(
        eps,
        q,
        p,
        e,
        drained,
        0.01 * conf,
        window=csm.DEFAULT_WINDOW,
        limits=csm.DEFAULT_MAX_CHANGE,
        min_points=csm.DEFAULT_MIN_POINTS,
    )
    np.testing.assert_array_equal(cs["at_critical_state"].values, [r["at_critical_state"] for r in ref])
    bound = _rounding_bound(_records(q, p, e, 0.01 * conf), np.isfinite(eps).sum(axis=1))
    for k in ("q_cs", "p_cs", "e_cs", "delta_e", "delta_q"):
        _assert_close(cs[k].values, [r[k] for r in ref], bound[k.split("_")[1] if k.startswith("delta_") else k[0]], k)
    assert list(cs["reason"].values) == [r["reason"] for r in ref]


def test_median_of_pairwise_slopes_is_numpys_median():
    # sizes around the sampling threshold, ties in x (dx = 0 pairs dropped) and in y, heavy tails, exact
    # lines with outliers: the sampled bracket must never change the value, only the work
    rng = np.random.default_rng(8)
    for trial in range(1500):
        k = int(rng.integers(2, 201))
        x = np.sort(np.round(rng.random(k), 1) if trial % 5 == 0 else rng.random(k))
        kind = trial % 4
        if kind == 0:
            y = rng.standard_cauchy(k)
        elif kind == 1:
            y = 2.0 * x + np.where(rng.random(k) < 0.1, rng.normal(0, 5, k), 0.0)
        elif kind == 2:
            y = np.round(rng.normal(0, 1, k), 1)
        else:
            y = x**2 + 1e-3 * rng.standard_normal(k)
        i, j = np.triu_indices(k, 1)
        dx = x[j] - x[i]
        good = dx != 0
        want = np.median((y[j] - y[i])[good] / dx[good]) if good.any() else np.nan
        buf = np.empty(k * (k - 1) // 2 + ws._SAMPLE)
        got = ws._median_pairwise_slope(x, y, k, buf)
        assert (got == want) or (np.isnan(got) and np.isnan(want)), (trial, k, got, want)


def _csl_points(n, seed):
    rng = np.random.default_rng(seed)
    cu = rng.choice([1.2, 1.8, 2.5, 3.5, 5.0, 6.0], n)
    p = np.exp(rng.uniform(np.log(30.0), np.log(3000.0), n))
    e = csm.csl_joint_model(p, cu, 0.60, 0.35, 0.80, 0.02, 0.06, 0.60) + 0.003 * rng.standard_normal(n)
    return p, cu, e


@pytest.mark.parametrize("n,seed", [(12, 1), (60, 2), (700, 3), (5000, 4)])
def test_joint_start_equals_the_previous_search(n, seed):
    p, cu, e = _csl_points(n, seed)
    for xi in (0.9, 0.4):
        old = csm._joint_init_reference(p, cu, e, xi, csm.P_AT)
        new = csm._joint_init(p, cu, e, xi, csm.P_AT)
        assert (new["c_e"], new["c_lambda"]) == (old["c_e"], old["c_lambda"])  # the same grid point
        for k in ("a_e", "b_e", "a_lambda", "b_lambda"):
            assert new[k] == pytest.approx(old[k], rel=1e-7, abs=1e-10), k


def test_joint_fit_memory_does_not_grow_with_the_points():
    # the previous search held 25 kB per point (1.2 GB here); the fit now needs its data and O(1) more
    import tracemalloc

    p, cu, e = _csl_points(50000, 5)
    csm.fit_csl_joint_arrays(p[:100], cu[:100], e[:100])  # imports and first-call allocations
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    res = csm.fit_csl_joint_arrays(p, cu, e)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    data = 3 * p.nbytes
    assert peak < 12 * data + 16e6, peak  # lmfit's residual and Jacobian are O(n) of the data's size
    # and the fit recovers the parameters it was generated with (Eqs. 3 + 4)
    v = res.params.valuesdict()
    assert v["a_e"] == pytest.approx(0.60, abs=0.01) and v["c_e"] == pytest.approx(0.80, rel=0.1)
