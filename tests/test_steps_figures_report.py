"""Steps of the figures, the report and the CSL band (issue 25): each one alone."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from triaxds.csl import grading_band
from triaxds.equations import grading_law
from triaxds.fitting import fit_entry, stored_covariance

NAMES = ("a_e", "b_e", "c_e")


def _law(values, stderr, corr, material="m"):
    """A one-material grading-law fit dataset with the given (a_e, b_e, c_e), standard errors and correlation."""
    data = {n: ("material", [v]) for n, v in zip(NAMES, values)}
    data |= {n + "_stderr": ("material", [s]) for n, s in zip(NAMES, stderr)}
    data["correlation"] = (("material", "param", "param_b"), np.asarray(corr, float)[None])
    coords = {"material": [material], "param": list(NAMES), "param_b": list(NAMES)}
    return xr.Dataset(data, coords=coords)


CORR = [[1.0, -0.6, 0.3], [-0.6, 1.0, 0.5], [0.3, 0.5, 1.0]]


def test_stored_covariance_is_the_correlation_scaled_by_the_standard_errors():
    ds = fit_entry(_law((0.6, 0.2, 0.1), (0.01, 0.02, 0.03), CORR), "m")
    cov = stored_covariance(ds, NAMES[::-1])  # in the order asked, not the stored order
    se = np.array([0.03, 0.02, 0.01])
    np.testing.assert_allclose(cov, np.asarray(CORR)[::-1, ::-1] * np.outer(se, se), rtol=1e-14)
    assert fit_entry(_law((0.6, 0.2, 0.1), (0.01, 0.02, 0.03), CORR), "other") is None


def test_grading_band_is_the_propagated_covariance_by_monte_carlo():
    # small errors (linear regime): the standard deviation of Eq. 4 over many draws N(p, C) of the stored
    # covariance is the half-width of the band; a band off by a factor, or missing a correlation, fails
    mu, se = (0.6, 0.2, 0.12), np.array([2e-4, 3e-4, 5e-4])
    law = _law(mu, se, CORR)
    cu = np.array([1.0, 2.0, 5.0, 10.0, 20.0])
    mid, lo, hi = grading_band(law, "e_ref", cu, material="m")
    np.testing.assert_allclose(mid, grading_law(cu, *mu), rtol=1e-14)
    np.testing.assert_allclose(hi - mid, mid - lo, rtol=1e-9)
    rng = np.random.default_rng(3)
    cov = np.asarray(CORR) * np.outer(se, se)
    draws = rng.multivariate_normal(mu, cov, size=200_000)
    sd_mc = grading_law(cu[None, :], draws[:, [0]], draws[:, [1]], draws[:, [2]]).std(axis=0)
    np.testing.assert_allclose(hi - mid, sd_mc, rtol=0.01)
    # and the closed form of the linear propagation (the band drawn before lmfit did it), to numerical noise
    ex = np.exp(-mu[2] * cu)
    jac = np.stack([np.ones_like(cu), ex, -mu[1] * cu * ex], axis=-1)
    sd = np.sqrt(np.einsum("ni,ij,nj->n", jac, cov, jac))
    np.testing.assert_allclose(hi - mid, sd, rtol=1e-7)
    # uncorrelated: a different band, which the test would see
    _, _, hi0 = grading_band(_law(mu, se, np.eye(3)), "e_ref", cu, material="m")
    assert np.max(np.abs((hi0 - mid) / sd - 1)) > 0.05


def test_grading_band_with_large_errors_matches_the_closed_form():
    # a poorly determined c (large standard error): lmfit's differences follow the curvature of exp(-c Cu)
    mu, se = (0.6, 0.2, 0.12), np.array([0.01, 0.02, 0.08])
    cu = np.linspace(1.0, 20.0, 9)
    _, lo, hi = grading_band(_law(mu, se, CORR), "e_ref", cu, material="m")
    cov = np.asarray(CORR) * np.outer(se, se)
    ex = np.exp(-mu[2] * cu)
    jac = np.stack([np.ones_like(cu), ex, -mu[1] * cu * ex], axis=-1)
    np.testing.assert_allclose((hi - lo) / 2, np.sqrt(np.einsum("ni,ij,nj->n", jac, cov, jac)), rtol=1e-6)


def test_grading_band_refuses_an_unknown_method_and_material():
    law = _law((0.6, 0.2, 0.1), (0.01, 0.02, 0.03), CORR)
    with pytest.raises(ValueError, match="method"):
        grading_band(law, "e_ref", [1.0], material="m", method="bootstrap")
    with pytest.raises(ValueError, match="not in the grading-law fit"):
        grading_band(law, "e_ref", [1.0], material="x")


def test_group_kind_from_path_follows_the_group_registry():
    from triaxds import schema
    from triaxds.report.discover import GROUP_KINDS, KIND_PATHS, _kind_from_path

    registry = schema.load_group_registry()["groups"]
    for kind in GROUP_KINDS:
        path = KIND_PATHS[kind].replace("<name>", "run_1")
        assert _kind_from_path(path) == kind
        assert _kind_from_path(path.upper()) == kind  # archives written by hand: any case
        if kind in registry:
            assert KIND_PATHS[kind] == registry[kind]["path"]
    for other in ("/", "/tests/extra", "/calibration", "/fits/unknown", "/simulations"):
        assert _kind_from_path(other) is None


def test_encoding_keys_follow_their_rules():
    from triaxds.figures.base import LINE_STYLES, MARKERS, _auto_style_key, _colour_key, _style_key

    keys = ["Cu", "confinement", "drainage", "e0"]
    distinct = {"Cu": [2.0], "confinement": [100.0, 200.0], "drainage": ["drained"], "e0": [0.7, 0.8]}
    assert _colour_key("auto", keys, distinct) == "confinement"  # Cu does not vary
    assert _colour_key("auto", keys, distinct | {"Cu": [1.0, 3.0]}) == "Cu"
    assert _colour_key("Cu", keys, distinct | {"Cu": []}) == "confinement"  # all unknown: the next with values
    with pytest.raises(ValueError, match="colour key"):
        _colour_key("source", keys, distinct)
    assert _auto_style_key("Cu", keys, distinct | {"drainage": ["drained", "undrained"]}) == "drainage"
    assert _auto_style_key("Cu", keys, distinct) == "confinement"
    many = distinct | {"confinement": [float(k) for k in range(len(LINE_STYLES) + 1)]}
    assert _auto_style_key("Cu", keys, many) is None
    assert _style_key("e0", "Cu", keys, distinct) == "e0"
    too_many = distinct | {"e0": [float(k) for k in range(len(MARKERS) + 1)]}
    assert _style_key("e0", "Cu", keys, too_many) is None  # named in the legend title instead
    with pytest.raises(ValueError, match="style key"):
        _style_key("source", "Cu", keys, distinct)


def test_comparison_title_never_says_nan():
    from triaxds.figures.compare import _condition_title

    assert _condition_title("hostun", (3.0, 100.0, "drained", 0.8)) == "hostun, Cu = 3, p'0 = 100 kPa, e0 = 0.800"
    assert _condition_title("x", (np.nan, 50.0, "drained", np.nan)) == "x, Cu unknown, p'0 = 50 kPa"


def test_grading_law_legend_names_each_entry_once_in_the_order_drawn():
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from triaxds.figures.csl import _legend_beside

    ax = Figure().subplots()
    red, green, blue = (Line2D([], [], color=c) for c in ("red", "green", "blue"))
    _legend_beside(ax, [(red, "a"), (green, "b"), (blue, "a")])
    leg = ax.get_legend()
    assert [t.get_text() for t in leg.get_texts()] == ["a", "b"]
    assert [h.get_color() for h in leg.legend_handles] == ["red", "green"]  # the first handle of a text


def test_routes_rows_are_the_joint_minus_the_two_stage_values():
    from triaxds.report.sections import _routes_rows

    def fit(values):
        data = {n: ("material", [v]) for n, v in values.items()}
        data |= {f"{n}_stderr": ("material", [0.01]) for n in values}
        return xr.Dataset(data, coords={"material": ["m"]})

    rows = _routes_rows(fit({"a_e": 0.6, "b_e": 0.2}), fit({"a_e": 0.65, "b_e": 0.1}))
    assert [(r[0], r[1]) for r in rows] == [("m", "a_e"), ("m", "b_e")]
    np.testing.assert_allclose([r[4] for r in rows], [0.05, -0.1])
