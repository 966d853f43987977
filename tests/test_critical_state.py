"""Extraction of critical states: window averages (the paper's final 5 % of axial strain), the
stationarity test, noise, derived void ratios, undrained paths, degenerate records and the real
Bío-Bío drained tests."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats

import triaxds
from triaxds import critical_state as csm
from triaxds.equations import critical_void_ratio
from triaxds.exceptions import FitError, SchemaError

EPS = np.round(np.arange(0.0, 0.4 + 1e-12, 0.0005), 10)  # 0.05 % strain steps to 40 % (DEM-like output)
S3 = 500.0
M = 0.737
P_CS = S3 / (1 - M / 3)
Q_CS = M * P_CS
E_CS = 0.72


def drained_curve(kind="cs", rng=None, q_noise=0.0, e_noise=0.0):
    """Drained compression reaching q = M p' with a peak; e approaches E_CS ('cs'), or keeps dilating
    (de/deps_a = +0.2: e rises by 0.01 over the final 5 %) or contracting (-0.16: falls by 0.008) to the end."""
    x = EPS
    q = Q_CS * (1 - np.exp(-x / 0.01)) + 0.3 * Q_CS * (x / 0.03) * np.exp(1 - x / 0.03)
    if kind == "cs":
        e = E_CS - 0.03 * np.exp(-x / 0.04)
    elif kind == "dilating":
        e = E_CS - 0.08 + 0.2 * x
    else:
        e = E_CS + 0.064 - 0.16 * x
    if rng is not None:
        q = q + rng.normal(0, q_noise * Q_CS, x.size) * (x > 0)
        e = e + rng.normal(0, e_noise, x.size)
    return dict(eps_a=x.copy(), q=q, p=S3 + q / 3, e=e)


def make_ds(curves, **common):
    tests = []
    for i, c in enumerate(curves):
        t = dict(material="dem", source="DEM", Cu=1.0 + i, confinement=S3, drainage="drained", e0=np.nan)
        t.update(common)
        t.update(c)
        tests.append(t)
    return triaxds.build_tests(tests)


def test_stress_ratio_and_accessor():
    ds = make_ds([drained_curve()])
    eta = ds.triax.eta
    assert eta.attrs["units"] == "1" and "stress ratio" in eta.attrs["long_name"]
    np.testing.assert_allclose(eta.values, ds.q.values / ds.p.values)
    cs = ds.triax.critical_state(window=0.05)
    xr_cs = csm.extract_critical_state(ds, window=0.05)
    assert cs.identical(xr_cs)


def test_window_is_the_final_five_percent_of_axial_strain():
    # a linear ramp of q: the window mean is the value at the middle of [eps_end - 0.05, eps_end]
    c = drained_curve()
    c["q"] = 100.0 + 1000.0 * c["eps_a"]
    c["p"] = S3 + c["q"] / 3
    short = drained_curve()
    for k in short:
        short[k] = short[k][:501]  # ends at 25 % strain: NaN-padded in ds
    ds = make_ds([c, short])
    cs = csm.extract_critical_state(ds, window=0.05)
    assert float(cs.q_cs[0]) == pytest.approx(100.0 + 1000.0 * 0.375, rel=1e-9)
    assert int(cs.n_window[0]) == 101 and float(cs.eps_a_end[0]) == pytest.approx(0.4)
    # delta_q = (dq/deps_a) window / p_cs = 1000 * 0.05 / p_cs: above the limit, flagged as still rising
    assert float(cs.delta_q[0]) == pytest.approx(50.0 / float(cs.p_cs[0]), rel=1e-6)
    assert not bool(cs.at_critical_state[0]) and "q still rising" in str(cs.reason.values[0])
    w = short["eps_a"] >= 0.25 - 0.05 - 1e-12
    assert float(cs.e_cs[1]) == pytest.approx(short["e"][w].mean(), rel=1e-12)
    assert float(cs.e_cs_std[1]) == pytest.approx(short["e"][w].std(ddof=1), rel=1e-9)
    # every test coordinate is carried over
    for c_ in triaxds.schema.TEST_COORDS:
        assert c_ in cs.coords
    for v in cs.data_vars:
        if cs[v].dtype.kind in "fiub":
            assert "units" in cs[v].attrs and "long_name" in cs[v].attrs, v


def test_noisy_dem_curves_give_stable_values_and_flags():
    """DEM stresses are not smooth (paper): q noise sd 3 % of q_cs, e noise sd 5e-4, 0.05 % sampling."""
    vals, flags = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        ds = make_ds(
            [
                drained_curve("cs", rng, 0.03, 5e-4),
                drained_curve("dilating", rng, 0.03, 5e-4),
                drained_curve("contracting", rng, 0.03, 5e-4),
            ]
        )
        cs = csm.extract_critical_state(ds)
        vals.append([float(cs.q_cs[0]), float(cs.p_cs[0]), float(cs.e_cs[0]), float(cs.eta_cs[0])])
        flags.append([bool(x) for x in cs.at_critical_state.values])
        r = [str(x) for x in cs.reason.values]
        assert r[0] == ""
        assert r[1].startswith("still dilating") and "q still" not in r[1]
        assert r[2].startswith("still contracting")
    vals = np.array(vals)
    assert np.all(np.array(flags) == [True, False, False])
    # window means: the noise averages out (sd of the mean ~ 0.03 Q_CS / sqrt(101) ~ 0.3 %)
    assert np.all(np.abs(vals[:, 0] / Q_CS - 1) < 0.01)
    assert np.all(np.abs(vals[:, 1] / P_CS - 1) < 0.004)
    assert np.all(np.abs(vals[:, 2] - E_CS) < 1e-3)  # e(0.375) - E_CS = -3e-4 with e noise
    assert np.all(np.abs(vals[:, 3] - M) < 0.01)
    assert np.std(vals[:, 0]) / Q_CS < 0.005


def test_smooth_curve_still_softening_is_flagged():
    c = drained_curve()
    c2 = drained_curve()
    # softening that has not ended: q falls by 0.8 Q_CS per unit strain to the end (4 % of q over the window)
    c2["q"] = Q_CS * (1 + 0.8 * (0.4 - c2["eps_a"])) * (1 - np.exp(-c2["eps_a"] / 0.01))
    c2["p"] = S3 + c2["q"] / 3
    cs = csm.extract_critical_state(make_ds([c, c2]))
    assert list(cs.at_critical_state.values) == [True, False]
    assert "q still falling" in str(cs.reason.values[1])
    # relaxing the limits (documented options) lets it pass
    loose = csm.extract_critical_state(make_ds([c, c2]), max_delta_q=0.25, max_delta_p=0.25, max_delta_eta=0.25)
    assert bool(loose.at_critical_state[1]) and loose.attrs["max_delta_q"] == 0.25


def test_void_ratio_from_e0_and_eps_v_and_missing():
    c = drained_curve()
    e0 = float(c["e"][0])
    eps_v = (e0 - c["e"]) / (1 + e0)  # e = e0 - (1 + e0) eps_v
    with_e = make_ds([c])
    derived = make_ds([dict(eps_a=c["eps_a"], q=c["q"], p=c["p"], eps_v=eps_v)], e0=e0)
    none = make_ds([dict(eps_a=c["eps_a"], q=c["q"], p=c["p"])])
    a = csm.extract_critical_state(with_e)
    b = csm.extract_critical_state(derived)
    n = csm.extract_critical_state(none)
    assert float(b.e_cs[0]) == pytest.approx(float(a.e_cs[0]), abs=1e-12)
    assert str(a.e_source.values[0]) == "e" and str(b.e_source.values[0]) == "e0+eps_v"
    assert bool(b.at_critical_state[0])
    assert np.isnan(float(n.e_cs[0])) and str(n.e_source.values[0]) == ""
    assert not bool(n.at_critical_state[0])
    assert "volume change unknown" in str(n.reason.values[0])
    assert np.isfinite(float(n.q_cs[0]))  # the stresses are still reported


def test_undrained_tests_judged_on_the_stress_path():
    x = EPS
    e0 = 0.80
    # undrained: p' falls then stabilises at 300 kPa with q = M p' (critical state) ...
    p_ok = 300.0 + 200.0 * np.exp(-x / 0.03)
    q_ok = M * 300.0 * (1 - np.exp(-x / 0.02))
    # ... or keeps falling (pore pressure still rising) at the end
    p_bad = 500.0 - 600.0 * x
    q_bad = M * p_bad * (1 - np.exp(-x / 0.02))
    tests = [
        dict(
            material="hostun",
            source="experiment",
            Cu=c,
            confinement=500.0,
            drainage="undrained",
            e0=e0,
            eps_a=x,
            q=q,
            p=p,
        )
        for c, q, p in ((1.1, q_ok, p_ok), (2.5, q_bad, p_bad))
    ]
    cs = csm.extract_critical_state(triaxds.build_tests(tests))
    assert list(cs.at_critical_state.values) == [True, False]
    assert str(cs.e_source.values[0]) == "e0 (undrained)" and float(cs.e_cs[0]) == pytest.approx(e0)
    assert "p' still falling" in str(cs.reason.values[1]) and "q still falling" in str(cs.reason.values[1])
    assert float(cs.delta_e[0]) == 0.0


def test_degenerate_records_are_flagged_or_raise():
    good = drained_curve()
    short = {k: v[:61] for k, v in drained_curve().items()}  # 0 .. 3 % strain < the 5 % window
    nan_win = drained_curve()
    nan_win["q"][-150:] = np.nan  # the final 7.5 % of q missing
    nan_win["p"][-150:] = np.nan
    sparse = {k: v[::200] for k, v in drained_curve().items()}  # 10 % steps: 1 sample in the window
    ds = make_ds([good, short, nan_win, sparse])
    cs = csm.extract_critical_state(ds)
    assert list(cs.at_critical_state.values) == [True, False, False, False]
    r = [str(x) for x in cs.reason.values]
    assert "record shorter than the window" in r[1] and "0.03" in r[1]
    assert "no finite q and p' in the window" in r[2]
    assert "only 1 sample(s)" in r[3] and "at least 5" in r[3]
    for i in (1, 2, 3):
        assert np.isnan(float(cs.q_cs[i])) and np.isnan(float(cs.e_cs[i]))
    with pytest.raises(FitError, match="record shorter than the window"):
        csm.extract_critical_state(ds.isel(test=[0, 1]), errors="raise")
    with pytest.raises(FitError, match="no finite q and p'"):
        csm.extract_critical_state(ds.isel(test=[2]), errors="raise")
    with pytest.raises(FitError, match="window must be a positive"):
        csm.extract_critical_state(ds, window=0.0)
    with pytest.raises(FitError, match="max_delta_e must be a positive change"):
        csm.extract_critical_state(ds, max_delta_e=-1.0)
    with pytest.raises(SchemaError, match="lacks variable"):
        csm.extract_critical_state(ds.drop_vars("q"))


def test_theil_sen_matches_scipy_and_resists_outliers():
    rng = np.random.default_rng(0)
    x = np.linspace(0.35, 0.4, 101)
    y = 2.0 + 0.3 * x + rng.normal(0, 0.01, x.size)
    s, se = csm.theil_sen_slope(x, y)
    assert s == pytest.approx(scipy.stats.theilslopes(y, x).slope, rel=1e-12)
    assert 0 < se < 0.2
    y[::10] += 5.0  # 10 % wild outliers
    s2, _ = csm.theil_sen_slope(x, y)
    assert abs(s2 - 0.3) < 0.3
    # long windows are bin-averaged to 200 points; the slope of a line is unchanged
    xl = np.linspace(0, 1, 5001)
    assert csm.theil_sen_slope(xl, 3 * xl + 1)[0] == pytest.approx(3.0)
    assert np.isnan(csm.theil_sen_slope([1.0], [2.0])[0])


def test_state_parameter():
    c = drained_curve()
    ds = make_ds([c])
    psi = csm.state_parameter(ds, e_ref=0.9, lam=0.02, xi=0.9)
    ec = critical_void_ratio(c["p"], 0.9, 0.02, 0.9)
    np.testing.assert_allclose(psi.values[0], c["e"] - ec)
    assert psi.attrs["units"] == "1"


# ---------------------------------------------------------------------------------------------
# real data: Bío-Bío sand, drained triaxial compression (shared/data/biobio, kokerozas/
# AdvanceHypoplasticModel2026 @ 6d9427f, measured data attributed to a thesis by Cuitiño)
# ---------------------------------------------------------------------------------------------
def biobio_drained(biobio_data):
    from triaxds import combine, read_table

    meta = pd.read_csv(biobio_data / "TMD_tmd_biobio_cuitino.txt", sep=";", header=None, names=["eps_max", "p0", "e0"])
    tests = []
    for i, row in enumerate(meta.itertuples(), start=1):
        path = biobio_data / f"TMD_DR{i}.dat"
        # the file's "p" is s' = (sigma1 + sigma3)/2 at constant sigma3 = p0 (p = p0 + q/2), not the
        # schema's p' = (sigma1 + 2 sigma3)/3: it is not read, read_table derives p' = p0 + q/3
        d = pd.read_csv(path, sep="\t")
        np.testing.assert_allclose(d["p"], row.p0 + d["q"] / 2, atol=1e-6)
        ds = read_table(
            path,
            columns={"eps1": "eps_a", "q": "q", "epsv": "eps_v"},
            units={"eps_a": "%", "q": "kPa", "eps_v": "%"},
            delimiter="\t",
            material="biobio",
            Cu=1.0,
            confinement=float(row.p0),
            drainage="drained",
            e0=float(row.e0),
            test_id=f"DR{i}",
        )
        np.testing.assert_allclose(ds["p"].values[0, : len(d)], row.p0 + d["q"].values / 3)
        tests.append(ds)
    return combine(tests)


def test_biobio_drained_tests(biobio_data):
    """Four densities of one sand at 100 kPa: the default limits accept the loose specimens and reject
    the dense ones still hardening."""
    ds = biobio_drained(biobio_data)
    cs = csm.extract_critical_state(ds)
    reason = [str(r) for r in cs.reason.values]
    print(csm.critical_state_table(cs))
    # DR1 (e0 0.890) and DR2 (0.738): e changes by < 0.005 and the stresses by < 2.5 % of p' over the final
    # 5 %: at critical state within a lab's precision; DR3 (0.688) and DR4 (0.644) still harden
    assert list(cs.at_critical_state.values) == [True, True, False, False]
    assert np.all(np.abs(cs.delta_e.values) < 0.005) and np.all(cs.delta_e.values > 0)  # all still dilate a bit
    assert "q still rising" in reason[2] and "q still rising" in reason[3]
    assert np.all(cs.delta_q.values[2:] > 0.025) and np.all(np.abs(cs.delta_q.values[:2]) < 0.01)
    # the loosest specimen is the closest to stationary
    assert np.argmin(np.abs(cs.delta_e.values)) == 0
    # stress ratio at the end of the tests: phi ~ 36-40 degrees, a sand
    phi = triaxds.equations.friction_from_stress_ratio(cs.eta_cs.values)
    assert np.all((phi > 35) & (phi < 41))
    # the limits are options: the issue's lab engineer who asks for e within 0.001 accepts DR1 only ...
    strict = csm.extract_critical_state(ds, max_delta_e=0.002)
    assert list(strict.at_critical_state.values) == [True, False, False, False]
    # ... and at nearly the same p' (197-205 kPa) DR1 and DR2 end 0.076 apart in e: with one pressure there
    # is no CSL to fit (Eq. 3 is not determined), M is
    fits = csm.fit_csl_all(cs)
    assert "not determined" in fits.notes["csl"] and "grading_law" in fits.notes
    assert 1.45 < fits.M.dataset.M.item() < 1.55 and fits.M.dataset.M_determined.item() == 1
    assert "Eq. 3: not determined" in fits.table()


def test_grainlearning_dense_tests_rejected():
    """GrainLearning's digitised drained tests (Toyoura sand, e0 = 0.68, 0.2-1.0 MPa) end at 8-14 % strain
    still dilating strongly: none is at critical state."""
    from triaxds.reproduce import grainlearning_tests

    cs = csm.extract_critical_state(grainlearning_tests())
    assert not cs.at_critical_state.values.any()
    # their final-window averages (include_all) fit a ratio above M, since they all still dilate
    # (stress-dilatancy): M is flagged with its bound, and phi_cs with it, never reported as a result
    fm = csm.fit_M(cs, include_all=True).dataset
    assert fm.M_determined.item() == 0 and fm.phi_cs_determined.item() == 0
    bound = float(cs.eta_cs.min())
    assert f"M < {bound:.3g}" in str(fm.not_determined.item()) and "still dilate" in str(fm.not_determined.item())
    assert fm.M.item() >= bound  # the fitted ratio of dilating tests is no smaller than their smallest q/p'
    assert "M" in csm.fit_csl_all(cs, include_all=True).notes
    # a test at critical state among them makes M a fit again
    cs2 = cs.copy()
    cs2["at_critical_state"] = cs2.at_critical_state.copy(data=[True, False, False])
    assert csm.fit_M(cs2, include_all=True).dataset.M_determined.item() == 1
    assert all(str(r).startswith("still dilating") for r in cs.reason.values)
    assert np.all(cs.delta_e.values > 0.03)  # e rises by 0.03-0.05 over the final 5 % of strain


def test_model_cu_loose_accepted_dense_rejected():
    """Model-Cu (Hostun, Table 3) drained to 30 % strain: specimens starting loose of the CSL reach it
    within the lab limits, dense ones are still dilating or softening at the end."""
    from triaxds.drivers import simulate, test_programme
    from triaxds.models import ModelCu

    m = ModelCu.from_preset("hostun")
    p0 = np.array([100.0, 200.0, 400.0])
    ec = m.critical_void_ratio(p0, 2.5)
    prog = test_programme(
        material="hostun",
        Cu=2.5,
        confinement=np.r_[p0, p0],
        e0=np.r_[ec + 0.03, ec - 0.08],
        drainage="drained",
        eps_max=0.3,
    )
    cs = csm.extract_critical_state(simulate(m, prog, n_increments=1500))
    assert list(cs.at_critical_state.values) == [True] * 3 + [False] * 3
    loose = cs.isel(test=slice(0, 3))
    # the accepted critical states lie on the model's CSL within the lab precision of e
    np.testing.assert_allclose(loose.e_cs.values, m.critical_void_ratio(loose.p_cs.values, 2.5), atol=0.005)
    M_hostun = 6 * np.sin(np.radians(28.4)) / (3 - np.sin(np.radians(28.4)))  # Table 3: phi_mu = 28.4 deg
    np.testing.assert_allclose(loose.eta_cs.values, M_hostun, atol=0.03)


def _table_row_by_row(cs) -> str:
    """The table as it was built before issue 26: one selection (isel) per test, the reference."""
    head = f"{'test_id':<34} {'material':<12} {'Cu':>6} {'conf':>7} {'q_cs':>9} {'p_cs':>9} {'e_cs':>7} {'eta_cs':>6}  CS  reason"
    lines = [head, "-" * len(head)]
    for i in range(cs.sizes["test"]):
        r = cs.isel(test=i)
        lines.append(
            f"{str(r['test_id'].values)[:34]:<34} {str(r['material'].values)[:12]:<12} {float(r['Cu']):6.3g} "
            f"{float(r['confinement']):7.4g} {float(r['q_cs']):9.4g} {float(r['p_cs']):9.4g} "
            f"{float(r['e_cs']):7.4f} {float(r['eta_cs']):6.3f}  {'yes' if bool(r['at_critical_state']) else 'no ':<3} "
            f"{r['reason'].values!s}"
        )
    return "\n".join(lines)


def test_critical_state_table_has_each_tests_values_in_its_row():
    # issue 26: the table is built from whole columns; each row still holds its own test's values
    ds = make_ds([drained_curve("cs"), drained_curve("dilating"), drained_curve("contracting")], e0=0.8)
    cs = csm.extract_critical_state(ds)
    text = csm.critical_state_table(cs)
    assert text == _table_row_by_row(cs)
    rows = text.splitlines()[2:]
    assert len(rows) == 3
    for row, i in zip(rows, range(3)):
        f = row.split()
        assert f[0] == str(cs.test_id.values[i]) and f[1] == "dem"
        np.testing.assert_allclose(
            [float(x) for x in f[2:8]],
            [float(cs[v][i]) for v in ("Cu", "confinement", "q_cs", "p_cs", "e_cs", "eta_cs")],
            rtol=2e-3,
            atol=6e-4,
        )
        assert f[8] == ("yes" if bool(cs.at_critical_state[i]) else "no")
        assert row.endswith(str(cs.reason.values[i]))
    assert [r.split()[8] for r in rows] == ["yes", "no", "no"]  # only the stationary test
