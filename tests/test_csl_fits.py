"""Fits of M, Eq. 3 (CSL) and Eq. 4 (grading law): recovery of the paper's Table 3, coverage of the
standard errors, an independent published CSL, degenerate inputs, archive and CLI.

Synthetic programmes (stated here, used throughout):
- DEM: Cu = 1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0 (paper, Table 1); confinements 100, 200, 500, 1000, 1500,
  2000, 2500 kPa (the paper: "100 to 2,500 kPa").
- glass beads and Hostun sand: Cu = 1.1, 1.4, 2.5, 5, 10, 20 (the text names 1.1, 5 and 20; Fig. 10 spans
  ~1-20); drained tests at 100, 200 and 400 kPa (paper: "confining pressures of 100, 200, and 400 kPa").
- Drained triaxial compression ends at q = M p' with p' = sigma_3 / (1 - M/3); e_cs from Eqs. 3-4 with
  Table 3 and xi = 0.9, plus Gaussian noise of sd 0.002 on e (a typical accuracy of a measured e_cs).
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import critical_state as csm
from triaxds.equations import critical_void_ratio, friction_from_stress_ratio, grading_law
from triaxds.exceptions import FitError

# Table 3 of the paper (Eq. 4 parameters) and the measured M (Figs. 7, 11, 12)
TABLE3 = {
    "dem": dict(a_e=0.354, b_e=0.624, c_e=0.356, a_lambda=5.61e-4, b_lambda=4.39e-3, c_lambda=1.85, M=0.737),
    "glass_beads": dict(a_e=0.338, b_e=0.42, c_e=0.201, a_lambda=4.82e-4, b_lambda=2.04e-3, c_lambda=0.265, M=0.81),
    "hostun": dict(a_e=0.590, b_e=0.181, c_e=0.123, a_lambda=4.62e-3, b_lambda=5.79e-3, c_lambda=0.139, M=1.13),
}
CU = {
    "dem": [1.0, 1.2, 1.4, 1.6, 1.8, 3.6, 6.0],
    "glass_beads": [1.1, 1.4, 2.5, 5.0, 10.0, 20.0],
    "hostun": [1.1, 1.4, 2.5, 5.0, 10.0, 20.0],
}
CONF = {
    "dem": [100.0, 200.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0],
    "glass_beads": [100.0, 200.0, 400.0],
    "hostun": [100.0, 200.0, 400.0],
}
SD_E = 0.002
LAW_NAMES = {"e_ref": ("a_e", "b_e", "c_e"), "lambda": ("a_lambda", "b_lambda", "c_lambda")}


def true_curves(mat, cu):
    t = TABLE3[mat]
    return (grading_law(cu, t["a_e"], t["b_e"], t["c_e"]), grading_law(cu, t["a_lambda"], t["b_lambda"], t["c_lambda"]))


def programme(mat):
    cus = np.array(CU[mat])
    p = np.array(CONF[mat]) / (1.0 - TABLE3[mat]["M"] / 3.0)
    return cus, p


def synthetic_cs(mats, rng, sd=SD_E, q_noise=0.0):
    """A critical-state dataset (as extract_critical_state returns) for the programmes above."""
    rows = []
    for mat in mats:
        cus, p = programme(mat)
        er, la = true_curves(mat, cus)
        for k, cu in enumerate(cus):
            for j, s3 in enumerate(CONF[mat]):
                e = critical_void_ratio(p[j], er[k], la[k]) + rng.normal(0.0, sd)
                q = TABLE3[mat]["M"] * p[j] * (1 + rng.normal(0.0, q_noise)) if q_noise else TABLE3[mat]["M"] * p[j]
                rows.append((mat, cu, s3, p[j], q, e))
    n = len(rows)
    return xr.Dataset(
        {
            "p_cs": ("test", [r[3] for r in rows], {"units": "kPa", "long_name": "p"}),
            "q_cs": ("test", [r[4] for r in rows], {"units": "kPa", "long_name": "q"}),
            "e_cs": ("test", [r[5] for r in rows], {"units": "1", "long_name": "e"}),
            "at_critical_state": ("test", np.ones(n, bool)),
        },
        coords={
            "test_id": ("test", [f"t{i}" for i in range(n)]),
            "material": ("test", [r[0] for r in rows]),
            "Cu": ("test", [r[1] for r in rows]),
            "confinement": ("test", [r[2] for r in rows]),
            "drainage": ("test", ["drained"] * n),
            "source": ("test", ["synthetic"] * n),
            "e0": ("test", np.full(n, np.nan)),
        },
    )


# ---------------------------------------------------------------------------------------------
# recovery through the public API
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mat", ["dem", "glass_beads", "hostun"])
def test_recovery_of_table3_grading_laws(mat):
    cs = synthetic_cs([mat], np.random.default_rng(7))
    # DEM: 7 pressures per grading, errors from the scatter; lab: 3 pressures (1 dof), errors from sigma_e
    sigma = None if mat == "dem" else SD_E
    csl = triaxds.fit_csl(cs, xi=0.9, sigma_e=sigma)
    law = triaxds.fit_grading_law(csl)
    joint = triaxds.fit_csl_joint(cs, xi=0.9, sigma_e=sigma)
    cug = np.linspace(1.0, 20.0, 191)
    er_true, _ = true_curves(mat, cug)
    for fit in (law.dataset, joint.dataset):
        s = fit.sel(material=mat)
        er = grading_law(cug, float(s.a_e), float(s.b_e), float(s.c_e))
        assert np.max(np.abs(er - er_true)) < 0.01
    # the per-grading CSLs recover e_ref(Cu) at the data's Cu
    cus, _ = programme(mat)
    er_cu, _ = true_curves(mat, cus)
    got = csl.dataset["e_ref"].sel(material=mat).values
    assert np.all(np.abs(got - er_cu) < 4 * csl.dataset["e_ref_stderr"].sel(material=mat).values)
    # both routes agree within their errors and give nearly the same CSL over the data range
    cmp = csm.compare_csl_routes(law, joint)
    assert float(cmp["e_c_max_abs_difference"].sel(material=mat)) < 0.005
    assert np.all(np.abs(cmp["difference_sigma"].values) < 3)
    # the lmfit objects are there, one per fitted group
    assert set(csl.lmfit) == {(mat, float(c)) for c in cus}
    assert set(law.lmfit) == {(mat, "e_ref"), (mat, "lambda")}
    assert "[[Variables]]" in csl.dataset.attrs[next(k for k in csl.dataset.attrs if k.startswith("fit_report_"))]


def _one_repetition(mat, rng, sigma_e):
    """Stage one, stage two and the joint fit on one noisy programme; returns hits |est - true| <= stderr."""
    cus, p = programme(mat)
    er_t, la_t = true_curves(mat, cus)
    E = critical_void_ratio(p[None, :], er_t[:, None], la_t[:, None]) + rng.normal(0.0, SD_E, (cus.size, p.size))
    hits, est = {"e_ref": [], "lambda": []}, {"e_ref": [], "lambda": []}
    errs = {"e_ref": [], "lambda": []}
    for k in range(cus.size):
        r = csm.fit_csl_arrays(p, E[k], 0.9, sigma_e=sigma_e)
        for name, pn, t in (("e_ref", "e_ref", er_t[k]), ("lambda", "lam", la_t[k])):
            est[name].append(r.params[pn].value)
            errs[name].append(r.params[pn].stderr)
            hits[name].append(abs(r.params[pn].value - t) <= r.params[pn].stderr)
    out = {k: float(np.mean(v)) for k, v in hits.items()}
    cug = np.linspace(1.0, 20.0, 96)
    for law, names in LAW_NAMES.items():
        r = csm.fit_grading_law_arrays(cus, np.array(est[law]), np.array(errs[law]))
        for n, pn in zip(names, "abc"):
            out[n] = abs(r.params[pn].value - TABLE3[mat][n]) <= r.params[pn].stderr
        if law == "e_ref":
            out["max_de_ref"] = float(
                np.max(np.abs(grading_law(cug, *(r.params[x].value for x in "abc")) - true_curves(mat, cug)[0]))
            )
    r = csm.fit_csl_joint_arrays(np.tile(p, cus.size), np.repeat(cus, p.size), E.ravel(), 0.9, sigma_e=sigma_e)
    for n in csm.GRADING_PARAMS:
        out["joint_" + n] = abs(r.params[n].value - TABLE3[mat][n]) <= r.params[n].stderr
    return out


@pytest.mark.parametrize("mat,sigma_e,nrep", [("dem", None, 100), ("hostun", SD_E, 100), ("glass_beads", SD_E, 80)])
def test_coverage_of_one_sigma_errors(mat, sigma_e, nrep):
    """Over seeded repetitions the 1-sigma intervals hold the true value ~68 % of the time.

    DEM errors come from the scatter (5 dof per grading: expected coverage of stage one 63.7 %, t_5);
    the lab programmes have 3 pressures per grading (1 dof), so the stated measurement error sigma_e
    is used.  Lab lambda is weakly constrained (glass beads: lambda changes e by only ~0.006 over
    137-548 kPa, 3 sigma), Eq. 4b is barely identified and its linearised errors are conservative
    (measured coverage 0.8-0.96, asserted 0.5-0.97); a rare repetition where Eq. 4b degenerates into
    a step raises FitError (counted, at most 3 %).
    """
    rng = np.random.default_rng(2024)
    res, failed = [], 0
    for _ in range(nrep):
        try:
            res.append(_one_repetition(mat, rng, sigma_e))
        except FitError:
            failed += 1
    assert failed <= 0.03 * nrep
    cov = {k: float(np.mean([r[k] for r in res])) for k in res[0] if k != "max_de_ref"}
    print(mat, "coverage", {k: round(v, 3) for k, v in cov.items()}, "failed", failed)
    # e_ref(Cu) within 0.01 over Cu in [1, 20] in (nearly) every repetition
    de = np.array([r["max_de_ref"] for r in res])
    print(mat, "max |de_ref| over [1, 20]: median", np.median(de), "95 %", np.quantile(de, 0.95))
    assert np.quantile(de, 0.95) < 0.01
    conservative = {"a_lambda", "b_lambda", "c_lambda", "joint_a_lambda", "joint_b_lambda", "joint_c_lambda"}
    for k, v in cov.items():
        if mat != "dem" and k in conservative:
            assert 0.5 <= v <= 0.97, (k, v)
        else:
            assert 0.5 <= v <= 0.85, (k, v)


def test_two_stage_errors_unreliable_with_one_dof_but_joint_fit_pools():
    """Three pressures per grading leave stage one with 1 dof: scatter-scaled errors then cover the true
    e_ref only ~50 % of the time (t_1: P(|t| < 1) = 0.5), while the joint fit (18 points, 6 parameters)
    keeps ~68 %.  A statement about the method, measured."""
    rng = np.random.default_rng(11)
    res = [_one_repetition("hostun", rng, None) for _ in range(60)]
    stage1 = np.mean([r["e_ref"] for r in res])
    joint = np.mean([np.mean([r["joint_" + n] for n in csm.GRADING_PARAMS]) for r in res])
    assert 0.35 < stage1 < 0.62
    assert 0.55 < joint < 0.85
    assert joint > stage1 + 0.05


def test_xi_fitted_recovers_paper_value():
    cs = synthetic_cs(["dem"], np.random.default_rng(3), sd=0.0005)
    csl = triaxds.fit_csl(cs, xi=None).dataset
    xi = csl["xi"].sel(material="dem").values
    err = csl["xi_stderr"].sel(material="dem").values
    assert csl.attrs["xi_mode"] == "fitted"
    assert np.all(np.isfinite(err)) and np.all(err > 0)
    # lambda small at large Cu: xi is loosely determined there; check the pooled estimate and the z-scores
    w = 1 / err**2
    assert abs(np.sum(w * xi) / np.sum(w) - 0.9) < 0.05
    assert np.mean(np.abs(xi - 0.9) < 2 * err) >= 5 / 7
    joint = triaxds.fit_csl_joint(cs, xi=None).dataset.sel(material="dem")
    assert abs(float(joint.xi) - 0.9) < 3 * float(joint.xi_stderr)


def test_li_wang_1998_toyoura_csl():
    """Independent check of Eq. 3: Li & Wang (1998) fitted Verdugo & Ishihara's (1996) Toyoura sand with
    e_ref = 0.934, lambda = 0.019, xi = 0.7, p_at = 101 kPa.  Points from that CSL over 10-3000 kPa with
    sd 0.002 are fitted back with xi free."""
    rng = np.random.default_rng(1998)
    p = np.geomspace(10.0, 3000.0, 14)
    e = critical_void_ratio(p, 0.934, 0.019, 0.7, 101.0) + rng.normal(0, 0.002, p.size)
    r = csm.fit_csl_arrays(p, e, None, p_at=101.0)
    for name, true in (("e_ref", 0.934), ("lam", 0.019), ("xi", 0.7)):
        assert abs(r.params[name].value - true) < 2.5 * r.params[name].stderr, name
    assert abs(r.params["xi"].value - 0.7) < 0.08
    # the published line itself: e_c(100 kPa) = 0.934 - 0.019 (100/101)^0.7 = 0.9152
    assert critical_void_ratio(100.0, 0.934, 0.019, 0.7, 101.0) == pytest.approx(0.9152, abs=1e-4)


def test_fit_M_and_friction_angle():
    assert friction_from_stress_ratio(0.737) == pytest.approx(19.2, abs=0.05)  # paper: M = 0.737 <-> 19.2 deg
    cs = synthetic_cs(["dem", "hostun"], np.random.default_rng(5), q_noise=0.02)
    fm = triaxds.fit_M(cs)
    ds = fm.dataset
    for mat in ("dem", "hostun"):
        s = ds.sel(material=mat)
        assert abs(float(s.M) - TABLE3[mat]["M"]) < 3 * float(s.M_stderr)
        assert 0 < float(s.M_stderr) < 0.01
        assert float(s.phi_cs) == pytest.approx(friction_from_stress_ratio(float(s.M)))
        assert float(s.phi_cs_stderr) > 0
    # the fit is q on p through the origin: a dataset with M = 1.13 exactly gives back 1.13, 28.4 deg
    exact = triaxds.fit_M(synthetic_cs(["hostun"], np.random.default_rng(0))).dataset.sel(material="hostun")
    assert float(exact.M) == pytest.approx(1.13, rel=1e-9)
    assert float(exact.phi_cs) == pytest.approx(28.4, abs=0.05)  # Table 3: phi_mu = 28.4 for Hostun


def test_flagged_tests_are_skipped_unless_include_all():
    cs = synthetic_cs(["dem"], np.random.default_rng(9))
    bad = cs.copy(deep=True)
    k = int(np.argmax(bad["p_cs"].values))
    bad["q_cs"][k] = 1.5 * bad["q_cs"][k]
    bad["at_critical_state"][k] = False
    m_clean = float(triaxds.fit_M(bad).dataset.M[0])
    m_all = float(triaxds.fit_M(bad, include_all=True).dataset.M[0])
    assert m_clean == pytest.approx(0.737, rel=1e-9)
    assert m_all > 0.74


# ---------------------------------------------------------------------------------------------
# degenerate inputs
# ---------------------------------------------------------------------------------------------
def test_single_critical_state_is_an_error():
    cs = synthetic_cs(["dem"], np.random.default_rng(1)).isel(test=[0])
    with pytest.raises(FitError, match="single critical state"):
        triaxds.fit_M(cs)
    with pytest.raises(FitError, match="single critical state"):
        triaxds.fit_csl(cs, errors="raise")


def test_all_points_at_one_pressure_is_an_error():
    cs = synthetic_cs(["dem"], np.random.default_rng(1))
    one_p = cs.isel(test=np.flatnonzero(cs.confinement.values == 500.0))
    # three repeat tests per grading, all at 500 kPa (p' = 500 / (1 - 0.737/3) = 662.8 kPa)
    rep = xr.concat([one_p.assign(e_cs=one_p.e_cs + 0.001 * i) for i in range(3)], dim="test")
    with pytest.raises(FitError, match=r"all 3 critical states at p' = 662.8 kPa; Eq. 3 cannot be fitted"):
        triaxds.fit_csl(rep, errors="raise")
    with pytest.raises(FitError, match="single critical state"):
        triaxds.fit_csl(one_p, errors="raise")
    # same pressure repeated within one grading
    p = np.full(5, 300.0)
    with pytest.raises(FitError, match="Eq. 3 cannot be fitted"):
        csm.fit_csl_arrays(p, 0.7 + 0.001 * np.arange(5))
    with pytest.raises(FitError, match="Eq. 3 cannot be fitted"):
        csm.fit_csl_joint_arrays(p, np.array([1.0, 2, 3, 4, 5]), 0.7 + 0.001 * np.arange(5))


def test_grading_law_needs_three_gradings():
    rng = np.random.default_rng(2)
    cs = synthetic_cs(["dem"], rng)
    one = cs.where(cs.Cu == 1.0, drop=True)
    one["at_critical_state"] = one["at_critical_state"].astype(bool)
    csl_one = triaxds.fit_csl(one)
    with pytest.raises(FitError, match="one grading only"):
        triaxds.fit_grading_law(csl_one)
    with pytest.raises(FitError, match="Eq. 4 needs at least 3 distinct Cu"):
        triaxds.fit_csl_joint(one)
    two = triaxds.fit_csl(
        cs.where(cs.Cu.isin([1.0, 6.0]), drop=True).assign(at_critical_state=lambda d: d.at_critical_state.astype(bool))
    )
    with pytest.raises(FitError, match="2 distinct Cu"):
        triaxds.fit_grading_law(two)
    three = triaxds.fit_csl(
        cs.where(cs.Cu.isin([1.0, 1.6, 6.0]), drop=True).assign(
            at_critical_state=lambda d: d.at_critical_state.astype(bool)
        )
    )
    with pytest.warns(UserWarning, match="zero degrees of freedom"):
        law3 = triaxds.fit_grading_law(three).dataset
    assert np.all(law3["nfree"].values == 0)
    assert "zero degrees of freedom" in law3.attrs["warning"]
    assert np.all(np.isnan(law3["redchi"].values))
    assert np.all(np.isfinite(law3["a_e_stderr"].values))  # propagated stage-one errors
    # without absolute errors there is nothing to estimate the errors from
    with pytest.raises(FitError, match="zero degrees of freedom"):
        triaxds.fit_grading_law(three, absolute_sigma=False)


def test_nothing_at_critical_state_is_an_error():
    cs = synthetic_cs(["dem"], np.random.default_rng(1))
    cs["at_critical_state"][:] = False
    with pytest.raises(FitError, match="no usable critical state"):
        triaxds.fit_csl(cs)
    cs2 = synthetic_cs(["dem"], np.random.default_rng(1))
    cs2["e_cs"][:] = np.nan  # e.g. NaN-only windows: values NaN
    with pytest.raises(FitError, match="no usable critical state"):
        triaxds.fit_csl_joint(cs2)


def test_errors_skip_records_the_message():
    cs = synthetic_cs(["dem"], np.random.default_rng(1))
    keep = ~((cs.Cu == 6.0) & (cs.confinement != 500.0))
    cs = cs.isel(test=np.flatnonzero(keep.values))
    with pytest.raises(FitError, match="Cu = 6"):
        triaxds.fit_csl(cs, errors="raise")
    ds = triaxds.fit_csl(cs, errors="flag").dataset
    assert "single critical state" in str(ds["fit_message"].sel(material="dem", Cu=6.0).values)
    assert np.isnan(float(ds["e_ref"].sel(material="dem", Cu=6.0)))
    assert str(ds["fit_message"].sel(material="dem", Cu=1.0).values) == ""


# ---------------------------------------------------------------------------------------------
# storage: archive round trip and CLI
# ---------------------------------------------------------------------------------------------
def _check_storable(ds):
    for name, v in ds.variables.items():
        assert v.dtype.kind != "O", name
        if v.dtype.kind in "fiu" and name not in ds.dims:
            assert "units" in v.attrs and "long_name" in v.attrs, name
    for k, v in ds.attrs.items():
        assert not isinstance(v, dict), k


def test_fit_datasets_round_trip_through_archive(tmp_path):
    from triaxds.io.archive import open_archive, to_archive

    cs = synthetic_cs(["dem", "hostun"], np.random.default_rng(4), q_noise=0.01)
    m = triaxds.fit_M(cs)
    csl = triaxds.fit_csl(cs, sigma_e=SD_E)
    law = triaxds.fit_grading_law(csl)
    joint = triaxds.fit_csl_joint(cs, sigma_e=SD_E)
    cmp = csm.compare_csl_routes(law, joint)
    groups = {
        "fits/M": m.dataset,
        "fits/csl": csl.dataset,
        "fits/grading_law": law.dataset,
        "fits/csl_joint": joint.dataset,
        "fits/csl_comparison": cmp,
    }
    for g in groups.values():
        _check_storable(g)
    path = tmp_path / "fits.nc"
    to_archive(groups, path, mode="w")
    tree = open_archive(path)
    for g, ds in groups.items():
        back = tree["/" + g].to_dataset(inherit=False)
        xr.testing.assert_allclose(back, ds)
    # a fit read back from the archive feeds the next stage and the comparison
    back_csl = tree["/fits/csl"].to_dataset(inherit=False)
    law2 = triaxds.fit_grading_law(back_csl)
    xr.testing.assert_allclose(law2.dataset[list(csm.GRADING_PARAMS)], law.dataset[list(csm.GRADING_PARAMS)])
    assert "correlation" in joint.dataset and joint.dataset["correlation"].dims == ("material", "param", "param_b")


def test_cli_critical_state_and_fit_csl(tmp_path, capsys):
    from triaxds.cli import main
    from triaxds.io.archive import open_archive, to_archive

    rng = np.random.default_rng(8)
    tests = []
    for mat in ("dem",):
        cus, _p_end = programme(mat)
        _er, _la = true_curves(mat, cus)
        for _k, cu in enumerate(cus[[0, 2, 4, 6]]):
            for s3 in (100.0, 500.0, 1000.0, 2500.0):
                eps = np.linspace(0, 0.4, 401)
                pc = s3 / (1 - 0.737 / 3)
                qc = 0.737 * pc
                q = qc * (1 - np.exp(-eps / 0.02)) + rng.normal(0, 0.01 * qc, eps.size) * (eps > 0)
                ec = critical_void_ratio(pc, *true_curves(mat, cu)) + rng.normal(0, SD_E)
                e = ec + 0.02 * np.exp(-eps / 0.05)
                tests.append(
                    dict(
                        material=mat,
                        source="DEM",
                        Cu=float(cu),
                        confinement=s3,
                        drainage="drained",
                        e0=float(e[0]),
                        eps_a=eps,
                        q=q,
                        p=s3 + q / 3,
                        e=e,
                    )
                )
    ds = triaxds.build_tests(tests)
    path = tmp_path / "a.nc"
    to_archive(ds, path, mode="w")
    assert main(["critical-state", str(path), "--window", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "16 of 16 test(s) at critical state" in out
    assert main(["fit-csl", str(path)]) == 0
    out = capsys.readouterr().out
    assert "M = 0.73" in out and "a_e" in out
    tree = open_archive(path)
    for g in ("/critical_state", "/fits/M", "/fits/csl", "/fits/grading_law", "/fits/csl_joint"):
        assert g in [n.path for n in tree.subtree]
    assert tree["/critical_state"].to_dataset()["at_critical_state"].dtype == bool
    assert main(["fit-csl", str(path), "--xi", "fit"]) == 0
    assert "fitted" in open_archive(path)["/fits/csl"].to_dataset().attrs["xi_mode"]
    capsys.readouterr()
    assert main(["fit-csl", str(path), "--xi", "abc"]) == 2
    assert "--xi must be a number or 'fit'" in capsys.readouterr().err
    empty = tmp_path / "b.nc"
    to_archive(ds, empty, mode="w")
    assert main(["fit-csl", str(empty)]) == 2
    assert "critical-state" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# honest errors of the two-stage route, "not determined", one grading
# ---------------------------------------------------------------------------------------------
def _hostun_four_pressures(rng, cus=(1.1, 1.4, 2.5, 5.0, 10.0, 20.0), conf=(50.0, 100.0, 200.0, 400.0)):
    """Hostun (Table 3) critical states at four pressures per grading, e noise sd SD_E."""
    t = TABLE3["hostun"]
    cus, p = np.array(cus), np.array(conf) / (1 - t["M"] / 3)
    er, la = true_curves("hostun", cus)
    E = critical_void_ratio(p[None, :], er[:, None], la[:, None]) + rng.normal(0.0, SD_E, (cus.size, p.size))
    rows = [(c, pp, e) for k, c in enumerate(cus) for pp, e in zip(p, E[k])]
    n = len(rows)
    return xr.Dataset(
        {
            "p_cs": ("test", [r[1] for r in rows], {"units": "kPa", "long_name": "p"}),
            "q_cs": ("test", [t["M"] * r[1] for r in rows], {"units": "kPa", "long_name": "q"}),
            "e_cs": ("test", [r[2] for r in rows], {"units": "1", "long_name": "e"}),
            "at_critical_state": ("test", np.ones(n, bool)),
        },
        coords={
            "test_id": ("test", [f"t{i}" for i in range(n)]),
            "material": ("test", ["hostun"] * n),
            "Cu": ("test", [r[0] for r in rows]),
        },
    )


def test_two_stage_errors_pooled_over_gradings_have_nominal_coverage():
    """Four pressures per grading leave each Eq. 3 fit 2 degrees of freedom: its scatter-scaled error is
    a chi-square(2) estimate, and as absolute weights of Eq. 4 it understates the Eq. 4 errors (measured
    here: reported/empirical ~0.7, 1-sigma coverage ~0.5).  Pooling the residual variance over the six
    gradings (12 dof) gives errors that match the scatter of repeated fits and ~68 % coverage."""
    rng = np.random.default_rng(77)
    est = {True: [], False: []}
    for _ in range(100):
        csl = triaxds.fit_csl(_hostun_four_pressures(rng))
        for pool in (True, False):
            law = triaxds.fit_grading_law(csl, pool=pool).dataset
            est[pool].append({k: (float(law[k][0]), float(law[k + "_stderr"][0])) for k in ("a_e", "b_e", "c_e")})
    ratio, cover = {}, {}
    for pool, rows in est.items():
        for k in ("a_e", "b_e", "c_e"):
            v = np.array([r[k][0] for r in rows])
            e = np.array([r[k][1] for r in rows])
            ratio[pool, k] = float(np.median(e) / np.std(v))
            cover[pool, k] = float(np.mean(np.abs(v - TABLE3["hostun"][k]) <= e))
    print({f"{'pooled' if p else 'own'} {k}": (round(ratio[p, k], 2), round(cover[p, k], 2)) for p, k in ratio})
    for k in ("a_e", "b_e", "c_e"):
        assert 0.8 < ratio[True, k] < 1.25 and 0.55 <= cover[True, k] <= 0.82, k
        assert ratio[False, k] < 0.8 and cover[False, k] < cover[True, k] - 0.07, k
    law = triaxds.fit_grading_law(triaxds.fit_csl(_hostun_four_pressures(rng))).dataset
    assert law.attrs["stage_one_errors"].startswith("rescaled to the residual variance pooled")
    assert int(law["pooled_nfree"][0]) == 12 and 0.001 < float(law["sigma_e_pooled"][0]) < 0.004


def test_not_determined_parameters_are_flagged_never_results():
    assert csm.not_determined("e_ref", 0.9, 0.01) == ""
    assert "outside the physical range" in csm.not_determined("e_ref", -0.2, 0.01)
    assert "outside the physical range" in csm.not_determined("lambda", -0.001, 0.0001)
    assert csm.not_determined("lambda", 0.0, 0.0) == ""  # lambda = 0: a flat CSL, allowed
    assert "outside the physical range" in csm.not_determined("c_e", 0.0, 0.1)
    assert "outside the physical range" in csm.not_determined("M", -1.0, 0.1)
    assert "outside the physical range" in csm.not_determined("a_e", -1.29e4, 2.4e8)  # the old demo's a_e
    assert "exceeds its magnitude" in csm.not_determined("b_e", 466.0, 800.0)
    assert "no standard error" in csm.not_determined("b_e", 0.2, np.nan)
    assert csm.not_determined("xi", 0.9, np.nan, fixed=True) == ""
    # a CSL per grading whose lambda the pressures do not fix: flagged in the dataset and in the table
    rng = np.random.default_rng(3)
    p = np.array([100.0, 110.0, 120.0, 130.0])
    e = 0.8 - 0.002 * (p / 101.3) ** 0.9 + rng.normal(0, 0.002, p.size)
    n = p.size
    cs = xr.Dataset(
        {
            "p_cs": ("test", p),
            "q_cs": ("test", 1.2 * p),
            "e_cs": ("test", e),
            "at_critical_state": ("test", np.ones(n, bool)),
        },
        coords={
            "material": ("test", ["m"] * n),
            "Cu": ("test", [2.0] * n),
            "test_id": ("test", [f"t{i}" for i in range(n)]),
        },
    )
    csl = triaxds.fit_csl(cs).dataset
    assert int(csl["lambda_determined"].item()) == 0 and int(csl["e_ref_determined"].item()) == 1
    assert "lambda" in str(csl["not_determined"].item())
    table = csm.parameter_table(csl=csl)
    assert "lambda not determined" in table and "e_ref = " in table
    # the stored lambda is the fit's, flagged: archives keep it, a reader sees the flag
    assert np.isfinite(float(csl["lambda"].item()))


def test_one_grading_gives_M_and_eq3_and_records_eq4_not_determined(tmp_path):
    rng = np.random.default_rng(12)
    cs = _hostun_four_pressures(rng, cus=(2.5,))
    fits = csm.fit_csl_all(cs, sigma_e=SD_E)
    er, _la = true_curves("hostun", np.array([2.5]))
    c = fits.csl.dataset
    assert abs(float(c.e_ref.squeeze()) - er[0]) < 3 * float(c.e_ref_stderr.squeeze())
    assert fits.law is None and fits.joint is None
    assert "not determined" in fits.notes["grading_law"] and "one grading only" in fits.notes["grading_law"]
    assert "3 distinct Cu" in fits.notes["csl_joint"]
    groups = fits.groups()
    assert set(groups) == {"fits/M", "fits/csl"}
    assert groups["fits/csl"].attrs["grading_law"].startswith("not determined")
    assert "grading law, two-stage (Eq. 4): not determined" in fits.table()
    # an unknown grading (Cu = NaN) is one grading of its own for Eq. 3; Eq. 4 refuses naming Cu
    nan_cu = cs.assign_coords(Cu=("test", np.full(cs.sizes["test"], np.nan)))
    f2 = csm.fit_csl_all(nan_cu, sigma_e=SD_E)
    assert float(f2.csl.dataset.e_ref.squeeze()) == pytest.approx(float(c.e_ref.squeeze()))
    assert "Cu unknown" in f2.notes["grading_law"] and "Cu unknown" in f2.table()
    with pytest.raises(FitError, match=r"Cu unknown \(NaN\).*needs each test's Cu"):
        triaxds.fit_csl_joint(nan_cu)


def test_fit_csl_errors_flag_and_the_old_skip():
    """errors="flag" leaves an unfittable grading NaN with its reason; "skip" is its deprecated spelling."""
    import xarray as xr

    cs = xr.Dataset(
        {
            "p_cs": ("test", [100.0, 100.0, 50.0, 100.0, 200.0]),
            "e_cs": ("test", [0.8, 0.81, 0.9, 0.85, 0.8]),
            "q_cs": ("test", [80.0, 81, 40, 80, 160]),
        },
        coords={"material": ("test", ["s"] * 5), "Cu": ("test", [1.0, 1.0, 2.0, 2.0, 2.0])},
    )
    flagged = triaxds.fit_csl(cs, errors="flag").dataset
    assert "all 2 critical states at p' = 100 kPa" in str(flagged["fit_message"].sel(material="s", Cu=1.0).values)
    assert np.isnan(float(flagged["e_ref"].sel(material="s", Cu=1.0)))
    with pytest.warns(DeprecationWarning, match="errors='flag'"):
        old = triaxds.fit_csl(cs, errors="skip").dataset
    xr.testing.assert_identical(old, flagged)
    with pytest.raises(triaxds.FitError, match="errors must be 'flag' or 'raise'"):
        triaxds.fit_csl(cs, errors="ignore")


def test_joint_fit_with_lambda_independent_of_cu():
    """The nested law lambda = a_lambda (b_lambda = 0), for gradings that fix e_ref(Cu) but not how the CSL's
    slope varies with Cu.  On critical states made with a constant lambda it recovers Eq. 4a and lambda
    within their errors, holds b_lambda and c_lambda, and its two fewer parameters fit as well as Eq. 4b;
    on Table 3's DEM law (lambda from 5.6e-4 at Cu = 6 to 2.7e-3 at Cu = 1) it is rejected by its misfit."""
    rng = np.random.default_rng(41)
    t = TABLE3["dem"]
    cus, p = programme("dem")
    lam = 1.5e-3
    rows = [
        (c, pj, critical_void_ratio(pj, grading_law(c, t["a_e"], t["b_e"], t["c_e"]), lam)) for c in cus for pj in p
    ]
    cu_, p_, e_ = (np.array(x) for x in zip(*rows))
    e_ = e_ + rng.normal(0.0, 5e-4, e_.size)
    cs = synthetic_cs(["dem"], rng).isel(test=slice(0, e_.size))
    cs = cs.assign(e_cs=("test", e_, cs.e_cs.attrs), p_cs=("test", p_, cs.p_cs.attrs)).assign_coords(Cu=("test", cu_))
    fit = csm.fit_csl_joint(cs, lambda_law="constant").dataset.sel(material="dem")
    assert "constant" in fit.attrs["lambda_law"]
    assert float(fit.b_lambda) == 0.0 and np.isnan(float(fit.b_lambda_stderr))
    assert int(fit.b_lambda_determined) == 1 and int(fit.c_lambda_determined) == 1 and fit.not_determined.item() == ""
    assert abs(float(fit.a_lambda) - lam) < 3 * float(fit.a_lambda_stderr)
    for k in ("a_e", "b_e", "c_e"):
        assert abs(float(fit[k]) - t[k]) < 3 * float(fit[k + "_stderr"]), k
    assert int(fit.nfree) == e_.size - 4
    # Table 3's own law, whose lambda varies fivefold with Cu: the constant law leaves a misfit far above
    # the noise, where Eq. 4b does not
    varying = synthetic_cs(["dem"], np.random.default_rng(42), sd=5e-4)
    chi_const = float(csm.fit_csl_joint(varying, lambda_law="constant").dataset.redchi.sel(material="dem"))
    chi_eq4 = float(csm.fit_csl_joint(varying).dataset.redchi.sel(material="dem"))
    assert chi_eq4 < 2 * 5e-4**2 < 10 * chi_eq4 < chi_const
    with pytest.raises(FitError, match="lambda_law must be one of"):
        csm.fit_csl_joint(cs, lambda_law="linear")


def _semi_log_cs(cus=(1.0,)):
    """Critical states exactly on semi-log lines e = 0.9 - lambda_Cu ln(p'/100): the power form of Eq. 3
    fitted with xi free drives xi to its floor (0.001), where lmfit's bound transform gives no covariance."""
    p = np.geomspace(50.0, 3000.0, 6)
    rows = [(cu, pp, 0.9 - 0.05 * (1 + 0.1 * cu) * np.log(pp / 100.0)) for cu in cus for pp in p]
    n = len(rows)
    return xr.Dataset(
        {
            "p_cs": ("test", [r[1] for r in rows], {"units": "kPa"}),
            "q_cs": ("test", [0.8 * r[1] for r in rows], {"units": "kPa"}),
            "e_cs": ("test", [r[2] for r in rows], {"units": "1"}),
            "at_critical_state": ("test", np.ones(n, bool)),
        },
        coords={
            "test_id": ("test", [f"t{i}" for i in range(n)]),
            "material": ("test", ["m"] * n),
            "Cu": ("test", [r[0] for r in rows]),
            "confinement": ("test", [r[1] for r in rows]),
            "drainage": ("test", ["drained"] * n),
            "source": ("test", ["synthetic"] * n),
            "e0": ("test", np.full(n, np.nan)),
        },
    )


def test_xi_on_its_floor_is_flagged_not_determined_instead_of_failing():
    # whether the optimiser stops on the bound (no covariance) or just inside it must not decide between a
    # FitError and a flag: the bound is judged first, and xi takes e_ref and lambda with it
    cs = _semi_log_cs()
    res = csm.fit_csl_arrays(cs.p_cs.values, cs.e_cs.values, None)
    assert csm.parameters_on_bounds(res.params) == {"xi": "lower bound 0.001"}
    ds = triaxds.fit_csl(cs, xi=None).dataset
    why = str(ds.not_determined.values.ravel()[0])
    assert "xi: ends on its lower bound 0.001" in why
    for n in ("e_ref", "lambda", "xi"):
        assert int(ds[f"{n}_determined"].values.ravel()[0]) == 0, n
    joint = triaxds.fit_csl_joint(_semi_log_cs((1.0, 2.0, 4.0)), xi=None).dataset
    assert "xi: ends on its lower bound" in str(joint.not_determined.values[0])
    assert all(int(joint[f"{n}_determined"].values[0]) == 0 for n in ("a_e", "c_e", "a_lambda", "xi"))
    # the same points with the paper's fixed xi = 0.9 are an ordinary, determined fit
    fixed = triaxds.fit_csl(cs).dataset
    assert int(fixed["lambda_determined"].values.ravel()[0]) == 1


def test_xi_fit_is_spelled_as_documented_and_absurd_exponents_are_refused():
    cs = synthetic_cs(["dem"], np.random.default_rng(3), sd=0.0005)
    by_word = triaxds.fit_csl_all(cs, xi="fit")
    by_none = triaxds.fit_csl_all(cs, xi=None)
    assert by_word.csl.dataset.attrs["xi_mode"] == "fitted"
    np.testing.assert_array_equal(by_word.csl.dataset["xi"].values, by_none.csl.dataset["xi"].values)
    assert triaxds.fit_csl(cs, xi="FIT").dataset.attrs["xi_mode"] == "fitted"
    for bad in (float("inf"), 1e9, 0.0, -0.5, "abc"):
        with pytest.raises(FitError, match="xi must be"):
            triaxds.fit_csl(cs, xi=bad)
