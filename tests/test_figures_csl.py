"""CSL figures (analogues of the paper's Figs. 7/11/12 and 8/13): they draw, save and show the data."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import xarray as xr

from triaxds.critical_state import fit_csl, fit_csl_joint, fit_grading_law, fit_M
from triaxds.equations import critical_void_ratio, grading_law
from triaxds.figures import csl as fig_csl

# Table 3, Hostun sand (Eq. 4) and M = 1.13 (Fig. 12)
HOSTUN = dict(a_e=0.590, b_e=0.181, c_e=0.123, a_lambda=4.62e-3, b_lambda=5.79e-3, c_lambda=0.139)
M = 1.13


@pytest.fixture(scope="module")
def hostun_fits():
    rng = np.random.default_rng(13)
    rows = []
    for cu in (1.1, 1.4, 2.5, 5.0, 10.0, 20.0):
        for s3 in (100.0, 200.0, 400.0):
            p = s3 / (1 - M / 3)
            e = critical_void_ratio(
                p,
                grading_law(cu, HOSTUN["a_e"], HOSTUN["b_e"], HOSTUN["c_e"]),
                grading_law(cu, HOSTUN["a_lambda"], HOSTUN["b_lambda"], HOSTUN["c_lambda"]),
            )
            rows.append((cu, s3, p, M * p * (1 + rng.normal(0, 0.01)), e + rng.normal(0, 0.002)))
    n = len(rows)
    cs = xr.Dataset(
        {
            "p_cs": ("test", [r[2] for r in rows]),
            "q_cs": ("test", [r[3] for r in rows]),
            "e_cs": ("test", [r[4] for r in rows]),
            "at_critical_state": ("test", np.arange(n) != 4),
        },  # one flagged test: open symbol
        coords={
            "material": ("test", ["hostun"] * n),
            "Cu": ("test", [r[0] for r in rows]),
            "confinement": ("test", [r[1] for r in rows]),
        },
    )
    csl = fit_csl(cs, sigma_e=0.002)
    return cs, fit_M(cs), csl, fit_grading_law(csl), fit_csl_joint(cs, sigma_e=0.002)


def _saved(fig, path, min_width=500):
    fig.savefig(path, dpi=110)
    assert path.stat().st_size > 10_000
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.shape[0] > 200 and img.shape[1] > min_width
    assert np.std(img[..., :3]) > 0.05  # not a blank canvas


def test_csl_figure(hostun_fits, tmp_path):
    cs, m, csl, _, _ = hostun_fits
    fig = fig_csl.plot_csl(cs, m, csl)
    a, b = fig.axes[:2]
    assert b.get_xscale() == "log"
    assert len(b.lines) == 6  # Eq. 3 once per Cu
    texts = [t.get_text() for t in b.get_legend().get_texts()]
    assert any(t.startswith("q = M p', M = 1.13") for t in texts)
    assert {"Cu = 1.1", "Cu = 20", "p'0 = 100 kPa", "p'0 = 400 kPa", "not at critical state (1)"} <= set(texts)
    # every critical state is drawn (the flagged one as an open symbol)
    assert sum(len(c.get_offsets()) for c in a.collections) == cs.sizes["test"]
    assert a.get_xlabel().endswith("[kPa]") and b.get_ylabel().endswith("[-]")
    # the fitted M line passes through the data: its end point matches M p'
    x, y = a.lines[0].get_data()
    assert y[-1] / x[-1] == pytest.approx(float(m.dataset.M[0]))
    _saved(fig, tmp_path / "csl.png")


def test_grading_law_figure_band(hostun_fits, tmp_path):
    _, _, csl, law, joint = hostun_fits
    fig = fig_csl.plot_grading_law(csl, law, joint=joint, truth=HOSTUN)
    _saved(fig, tmp_path / "grading.png")
    # the 1-sigma band: its half-width at the data compares with the stage-one errors (the law pools
    # six gradings, so it is narrower than one), and sampling the well-determined e_ref law agrees
    # with the linear propagation
    cu = np.array([1.1, 5.0, 20.0])
    mid, lo, hi = fig_csl.grading_band(law, "e_ref", cu, material="hostun")
    assert np.all(lo < mid) and np.all(mid < hi)
    half = (hi - lo) / 2
    se = csl.dataset["e_ref_stderr"].sel(material="hostun").values
    assert np.all(half < 1.2 * se.max()) and np.all(half > 0.2 * se.min())
    _, lo_s, hi_s = fig_csl.grading_band(law, "e_ref", cu, material="hostun", method="sample", n_samples=4000)
    np.testing.assert_allclose(hi_s - lo_s, hi - lo, rtol=0.2)
    # at Cu = 1.1 the band is the propagated error of the fitted curve: it holds the true e_ref
    true = grading_law(1.1, HOSTUN["a_e"], HOSTUN["b_e"], HOSTUN["c_e"])
    assert abs(mid[0] - true) < 3 * half[0]
    fig2 = fig_csl.plot_csl_surface(joint, material="hostun")
    _saved(fig2, tmp_path / "surface.png", min_width=300)
    assert len(fig2.axes[0].lines) == 5


def test_grading_law_band_is_never_the_root_of_a_negative_variance(hostun_fits):
    # a stored correlation that is not positive semi-definite (rounded, or a parameter at a bound): the band is
    # left out there instead of sqrt(negative) (which numpy turns into NaN with a RuntimeWarning)
    _, _, _, law, _ = hostun_fits
    ds = law.dataset.copy(deep=True)
    corr = ds["correlation"].values
    a, b, c = (list(ds["param"].values).index(k) for k in ("a_e", "b_e", "c_e"))
    corr[0, a, b] = corr[0, b, a] = -1.0  # with J = (1, e^-cCu, -b Cu e^-cCu): var < 0 where the
    corr[0, a, c] = corr[0, c, a] = 1.0  # three terms are of one size
    corr[0, b, c] = corr[0, c, b] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mid, lo, hi = fig_csl.grading_band(ds, "e_ref", np.linspace(1, 20, 50), material="hostun")
    assert np.isfinite(mid).all() and (~np.isfinite(lo)).any() and np.array_equal(np.isfinite(lo), np.isfinite(hi))


def test_stage_one_values_with_errors_larger_than_themselves_are_not_shown_as_results(hostun_fits):
    _, _, csl, law, _ = hostun_fits
    ds = csl.dataset.copy(deep=True)
    ds["lambda_stderr"][0, 2] = 10 * abs(float(ds["lambda"][0, 2]))
    fig = fig_csl.plot_grading_law(ds, law)
    b = fig.axes[1]
    texts = [t.get_text() for t in b.get_legend().get_texts()]
    assert "not determined (σ > |value|): 1" in texts
    bars = [c for c in b.containers]  # the error-bar container of the determined values
    assert len(bars[0].lines[0].get_xdata()) == ds.sizes["Cu"] - 1


def test_a_grading_law_not_determined_draws_no_curve_and_says_so(hostun_fits):
    # the report passes fits whose undetermined parameters are NaN: no line, and no legend entry naming one
    _, _, csl, law, joint = hostun_fits
    lw, jt = law.dataset.copy(deep=True), joint.dataset.copy(deep=True)
    for name in ("b_lambda", "c_lambda"):
        lw[name][:] = np.nan
        jt[name][:] = np.nan
    fig = fig_csl.plot_grading_law(csl, lw, joint=jt)
    a, b = fig.axes[:2]
    texts = [t.get_text() for t in b.get_legend().get_texts()]
    assert len(a.lines) >= 2
    assert "Eq. 4, two-stage (1σ band)" in texts and "Eqs. 3+4, joint" in texts  # e_ref is determined
    assert "Eq. 4 two-stage for λ: not determined, not drawn" in texts
    assert "Eqs. 3+4 joint for λ: not determined, not drawn" in texts
    assert all(np.isfinite(np.asarray(ln.get_ydata(), float)).any() for ln in b.lines)  # no all-NaN line


def test_figure_needs_material_when_several(hostun_fits):
    cs, *_ = hostun_fits
    two = xr.concat([cs, cs.assign_coords(material=("test", ["dem"] * cs.sizes["test"]))], dim="test")
    with pytest.raises(ValueError, match="several materials"):
        fig_csl.plot_csl(two)
    assert fig_csl.plot_csl(two, material="dem") is not None
