"""The named steps of triaxds.calibration and of the command line's shared helpers, each alone."""

from __future__ import annotations

import argparse
import types
import warnings

import numpy as np
import pytest
import xarray as xr

from triaxds import schema
from triaxds.calibration import (
    _curve_and_test_weights,
    _curves_per_drainage,
    _ill_posed_after,
    _nrmse_lines,
    _on_data_strains,
    _registry_cf,
)
from triaxds.cli._args import add_verb, warnings_printed
from triaxds.exceptions import CalibrationError


def _old_interpolation(x, y, eps):
    """What calibration did by hand before it used triaxds.compare.resample (the reference)."""
    good = np.isfinite(x) & np.isfinite(y)
    if good.sum() < 2:
        return np.full(eps.size, np.nan)
    v = np.interp(eps, x[good], y[good])
    v[eps > x[good][-1] + 1e-12] = np.nan
    return v


@pytest.mark.parametrize("seed", range(40))
def test_resampling_on_the_data_strains_is_the_old_interpolation(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    x = np.sort(rng.uniform(0.0, 0.3, n))
    x[0] = 0.0
    y = rng.normal(100.0, 30.0, n)
    if seed % 3 == 0:  # a simulation that failed partway: NaN samples at the end
        y[n // 2 :] = np.nan
    if seed % 5 == 0:
        x[int(rng.integers(0, n))] = np.nan
    last = x[np.isfinite(x) & np.isfinite(y)][-1] if (np.isfinite(x) & np.isfinite(y)).sum() else 0.0
    eps = np.concatenate(
        [
            rng.uniform(-0.01, 0.35, 50),  # below the first strain, inside, beyond the last
            [last, last + 5e-13, last + 2e-12, -1e-3, 0.0],  # the edges and the end tolerance
        ]
    )
    np.testing.assert_array_equal(_on_data_strains(x, y, eps), _old_interpolation(x, y, eps))


def test_resampling_with_fewer_than_two_finite_samples_is_nan():
    eps = np.linspace(0.0, 0.1, 5)
    assert np.isnan(_on_data_strains([0.0, 0.1], [1.0, np.nan], eps)).all()
    assert _on_data_strains([0.0, 0.1], [1.0, 2.0], eps)[-1] == 2.0


def test_curves_per_drainage():
    assert _curves_per_drainage(None) == {"drained": ("q", "eps_v"), "undrained": ("q", "u")}
    assert _curves_per_drainage("q") == {"drained": ("q",), "undrained": ("q",)}
    assert _curves_per_drainage({"drained": "e"}) == {"drained": ("e",), "undrained": ("q", "u")}
    with pytest.raises(CalibrationError, match="unknown drainage"):
        _curves_per_drainage({"partly": ["q"]})


def test_curve_and_test_weights():
    assert _curve_and_test_weights({"q": 2, "T1": 0.5}, ["T1", "T2"]) == ({"q": 2.0}, {"T1": 0.5})
    with pytest.raises(CalibrationError, match="neither a curve"):
        _curve_and_test_weights({"T9": 1.0}, ["T1"])
    with pytest.raises(CalibrationError, match="must be positive"):
        _curve_and_test_weights({"q": -1.0}, ["T1"])


def _mres(params: dict):
    """A stand-in lmfit result: {name: (value, stderr, correl)}."""
    return types.SimpleNamespace(
        params={k: types.SimpleNamespace(value=v, stderr=s, correl=c) for k, (v, s, c) in params.items()}
    )


def test_ill_posed_after_lists_the_problems_in_order():
    J = np.array([[1.0, 0.0, 1.0], [0.0, 0.0, 2.0]])  # b has no influence
    scales = {"a": 1.0, "b": 1.0, "c": 1.0}
    mres = _mres(
        {
            "a": (1.0, 2.0, {"b": 0.0, "c": 0.99999}),  # not determined; not separable from c
            "b": (5.0, None, {}),  # undefined standard error
            "c": (10.0, 0.1, {"a": 0.99999}),  # on its upper bound
        }
    )
    bounds = {"a": (0.0, 100.0), "b": (0.0, 100.0), "c": (0.0, 10.0)}
    got = _ill_posed_after(mres, J, scales, ["a", "b", "c"], bounds)
    assert got == [
        "parameter 'b' has no influence on the fitted curves at the optimum",
        "standard error of 'b' is undefined (singular or non-positive covariance)",
        "parameters 'a' and 'c' are not separately identifiable (correlation 0.999990)",
        "parameter 'a' is not determined: standard error 2 exceeds its value 1",
        "parameter 'c' ended on its upper bound 10: the bounds exclude the best fit",
    ]
    well = _mres({"a": (1.0, 0.1, {})})
    assert _ill_posed_after(well, np.array([[1.0]]), {"a": 1.0}, ["a"], {"a": (0.0, 5.0)}) == []


def test_long_names_come_from_the_group_registry():
    spec = schema.group_variables("calibration")
    assert _registry_cf("nrmse") == {"units": "1", "long_name": spec["nrmse"]["long_name"]}
    assert _registry_cf("test_id") == {"long_name": "test identifier"}  # no units: none written
    reg = schema.load_group_registry()["groups"]["calibration"]
    assert (
        _registry_cf("status", "recipe_metrics")["long_name"]
        == reg["recipe_metrics"]["variables"]["status"]["long_name"]
    )
    assert _registry_cf("chisqr", "isotropic_fit")["units"] == "1"


def test_nrmse_lines():
    m = xr.Dataset(
        {"nrmse": ("fit", [0.1]), "nrmse_start": ("fit", [0.3])},
        coords={"test_id": ("fit", ["T1"]), "curve": ("fit", ["q"]), "role": ("fit", ["prediction"])},
    )
    assert _nrmse_lines(m, "nrmse_start", "start ") == [
        f"  {'T1':>20s} {'q':>6s} (prediction): NRMSE start 0.3000 -> 0.1000"
    ]
    assert _nrmse_lines(m.drop_vars("role"), "nrmse_start", "") == [f"  {'T1':>20s} {'q':>6s}: NRMSE 0.3000 -> 0.1000"]


def test_add_verb_runs_its_command_or_prints_the_family_help(capsys):
    parser = argparse.ArgumentParser(prog="t")
    sub = parser.add_subparsers()
    add_verb(sub, "go", lambda args: 7, "run it")
    family = add_verb(sub, "family", None, "a family of verbs")
    family.add_subparsers()
    args = parser.parse_args(["go"])
    assert args.func(args) == 7
    args = parser.parse_args(["family"])
    assert args.func(args) == 2
    assert "usage: t family" in capsys.readouterr().out


def test_warnings_printed_one_line_each(capsys):
    with warnings_printed(UserWarning):
        warnings.warn("first", UserWarning, stacklevel=1)
        warnings.warn("first", UserWarning, stacklevel=1)
    assert capsys.readouterr().out == "warning: first\nwarning: first\n"
