"""Grading: Talbot Eqs. 1-2, characteristic sizes from sieve data, Talbot fit, I_g, sampling."""

import numpy as np
import pytest
from scipy.integrate import trapezoid

import triaxds
from triaxds import grading as g


@pytest.mark.parametrize("alpha", [0.4, 1.0, 2.5, 9.83])
def test_cu_cc_closed_forms(alpha):
    d_max = 2.0
    d10, d30, d60 = (g.talbot_size(f, d_max, alpha) for f in (0.1, 0.3, 0.6))
    # Eq. 2 from the definitions d60/d10 and d30^2/(d10 d60), independent of d_M
    assert d60 / d10 == pytest.approx(6 ** (1 / alpha), rel=1e-12) == pytest.approx(g.cu_from_alpha(alpha))
    assert d30**2 / (d10 * d60) == pytest.approx(g.cc_from_alpha(alpha), rel=1e-12)
    assert g.cc_from_alpha(alpha) == pytest.approx(1.5 ** (1 / alpha))
    assert g.alpha_from_cu(g.cu_from_alpha(alpha)) == pytest.approx(alpha)
    np.testing.assert_allclose(g.talbot_passing([d10, d60, 5.0], d_max, alpha), [0.1, 0.6, 1.0])


def test_paper_fractal_value():
    # fractal dimension 2.6 -> alpha = 0.4 -> Cu = 6^2.5 = 88.18 ("approximately 88" in the paper)
    assert g.cu_from_alpha(0.4) == pytest.approx(88.18, abs=0.01)
    assert g.alpha_from_cu(1.0) == np.inf and g.grading_index(cu=1.0) == 0.0


def test_sieve_characteristic_sizes_recover_cu():
    alpha, d_max = g.alpha_from_cu(3.6), 1.0
    sizes = d_max * np.logspace(-3, 0, 25)
    passing = g.talbot_passing(sizes, d_max, alpha)
    cu, cc = g.cu_cc(sizes, passing)
    # log-linear interpolation of a power law: the error is second order in the sieve spacing
    assert cu == pytest.approx(3.6, rel=2e-3) and cc == pytest.approx(g.cc_from_alpha(alpha), rel=3e-2)
    dense = d_max * np.logspace(-3, 0, 400)
    cu_dense, cc_dense = g.cu_cc(dense, g.talbot_passing(dense, d_max, alpha))
    assert abs(cu_dense - 3.6) < abs(cu - 3.6) / 50  # converges
    assert abs(cc_dense - g.cc_from_alpha(alpha)) < abs(cc - g.cc_from_alpha(alpha)) / 50
    # exact on sieve sizes; NaN outside the data; fractions only
    exact = g.talbot_size(0.6, d_max, alpha)
    with_sieve = np.sort(np.append(sizes, exact))
    assert g.d60(with_sieve, g.talbot_passing(with_sieve, d_max, alpha)) == pytest.approx(exact, rel=1e-12)
    assert g.d60(sizes, passing) == pytest.approx(exact, rel=2e-2)
    assert np.isnan(g.d10(sizes[19:], passing[19:])) and passing[19] > 0.1
    with pytest.raises(triaxds.FitError, match="fraction"):
        g.d50(sizes, passing * 100)
    with pytest.raises(triaxds.FitError, match="decrease"):
        g.d50(sizes, passing[::-1])


def test_fit_talbot_recovers_parameters():
    rng = np.random.default_rng(1)
    sizes = np.logspace(-2, 0.5, 15)
    passing = g.talbot_passing(sizes, 2.0, 0.8)
    fit = g.fit_talbot(sizes, passing)
    assert fit["alpha"] == pytest.approx(0.8, rel=1e-10) and fit["d_max"] == pytest.approx(2.0, rel=1e-10)
    noisy = np.maximum.accumulate(np.clip(passing * np.exp(rng.normal(0, 0.02, passing.size)), 0, 1))
    fit = g.fit_talbot(sizes, noisy)
    assert abs(fit["alpha"] - 0.8) < 4 * fit["alpha_err"] and abs(fit["d_max"] - 2.0) < 4 * fit["d_max_err"]
    assert 0 < fit["alpha_err"] < 0.05
    with pytest.raises(triaxds.FitError, match="at least 3"):
        g.fit_talbot([1.0, 2.0], [0.5, 1.0])


@pytest.mark.parametrize("cu", [1.1, 3.6, 20.0, 88.18])
def test_grading_index_closed_form_equals_numeric_area_ratio(cu):
    alpha = g.alpha_from_cu(cu)
    assert g.grading_index(cu=cu) == pytest.approx(0.4 / alpha)
    r = 1e-4
    sizes = np.logspace(np.log10(r), 0, 2000)
    numeric = g.grading_index(sizes=sizes, passing=g.talbot_passing(sizes, 1.0, alpha))
    closed = g.grading_index(cu=cu, size_ratio=r)
    h = np.log(sizes[1] / sizes[0])
    assert numeric == pytest.approx(closed, rel=(alpha * h) ** 2 / 12 + 1e-9)  # trapezoid error bound
    # independent check of the numerator by quadrature of the closed form
    x = np.linspace(np.log(r), 0, 200001)
    area = trapezoid(np.exp(alpha * x), x) / trapezoid(np.exp(0.4 * x), x)
    assert closed == pytest.approx(area, rel=1e-6)
    # the finite range tends to alpha_lim/alpha as r -> 0
    assert g.grading_index(cu=cu, size_ratio=1e-30) == pytest.approx(0.4 / alpha, rel=1e-6)


def test_grading_index_reference_values():
    # docs/science.md, "Grading index I_g": Cu = 1.1 gives about 0.02 on a log axis (the paper prints 0.0043)
    assert g.grading_index(cu=1.1) == pytest.approx(0.4 * np.log(1.1) / np.log(6), rel=1e-12)
    assert 0.019 < g.grading_index(cu=1.1) < 0.022
    assert g.grading_index(cu=88.18) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("cu", [1.6, 6.0])
def test_sampled_diameters_follow_the_mass_distribution(cu):
    alpha = g.alpha_from_cu(cu)
    d_max, d_min = 1.0, 0.05
    d = g.talbot_sizes(cu, d_max, d_min, 40000, seed=3)
    assert d.min() >= d_min and d.max() <= d_max
    sizes = np.logspace(np.log10(d_min), 0, 60)
    target = g.truncated_talbot_passing(sizes, d_max, d_min, alpha)
    got = g.mass_passing(d, sizes)
    # KS distance of the mass-weighted sample; the effective sample size of mass weights is smaller than n
    w = d**3
    n_eff = w.sum() ** 2 / (w**2).sum()
    assert np.max(np.abs(got - target)) < 1.63 / np.sqrt(n_eff)  # 1 % KS critical value
    # Cu of the sample matches the truncated grading (and the untruncated one when d10 > d_min)
    cu_trunc = g.truncated_talbot_size(0.6, d_max, d_min, alpha) / g.truncated_talbot_size(0.1, d_max, d_min, alpha)
    cu_s, _ = g.cu_cc(sizes, got)
    assert cu_s == pytest.approx(cu_trunc, rel=0.03)
    if cu < 2:
        assert cu_trunc == pytest.approx(cu, rel=1e-3)
    # same seed, same specimen; Cu = 1 is monodisperse
    np.testing.assert_array_equal(d[:10], g.talbot_sizes(cu, d_max, d_min, 40000, seed=3)[:10])
    assert np.all(g.talbot_sizes(1.0, d_max, d_min, 5) == d_max)
