"""The fitting toolkit: lmfit results as fit datasets, with what the data determine.

Pure helpers shared by every fit of triaxds (:mod:`triaxds.critical_state`, :mod:`triaxds.compression`):
a fit's statistics, values, standard errors and correlations; the parameters that ended on a bound; and
the rule by which a fitted value is *not determined* (no value, outside the physical range, no standard
error, or one larger than the value), recorded as ``<name>_determined`` and ``not_determined`` so that
an undetermined value is never reported as a result.  :class:`FitTable` collects the fits of a grid of
lines (per test, or per material and grading) into the arrays of a fit dataset.
"""

from __future__ import annotations

import re

import lmfit
import numpy as np
import xarray as xr
from scipy import stats

from .exceptions import FitError


def report_key(*parts) -> str:
    s = "_".join(f"{p:g}" if isinstance(p, float) else str(p) for p in parts)
    return "fit_report_" + re.sub(r"[^A-Za-z0-9_]", "_", s.replace(".", "p"))


def fit_statistics(res) -> dict:
    """Fit statistics of an lmfit result (NaN where undefined, e.g. zero degrees of freedom)."""
    nfree = int(res.nfree)
    out = {"chisqr": float(res.chisqr), "n_points": int(res.ndata), "nfree": nfree}
    out["redchi"] = float(res.chisqr / nfree) if nfree > 0 else np.nan
    aic, bic = float(getattr(res, "aic", np.nan)), float(getattr(res, "bic", np.nan))
    out["aic"] = aic if np.isfinite(aic) else np.nan
    out["bic"] = bic if np.isfinite(bic) else np.nan
    return out


#: fit statistics of every fit dataset (units and long names: the registry)
FIT_STATISTICS = ("chisqr", "redchi", "aic", "bic", "n_points", "nfree")


def parameter_values(res, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values, standard errors and the correlation matrix of ``names`` (fixed ones: stderr and corr NaN)."""
    k = len(names)
    val = np.array([res.params[n].value for n in names], float)
    err = np.array([res.params[n].stderr if res.params[n].stderr is not None else np.nan for n in names], float)
    for i, n in enumerate(names):
        if not res.params[n].vary:
            err[i] = np.nan
    corr = np.full((k, k), np.nan)
    for i, a in enumerate(names):
        if not res.params[a].vary:
            continue
        corr[i, i] = 1.0
        for j, b in enumerate(names):
            c = (res.params[a].correl or {}).get(b)
            if c is not None:
                corr[i, j] = c
    return val, err, corr


def require(cond: bool, msg: str):
    if not cond:
        raise FitError(msg)


def correlation_coords(names, dim_a="param", dim_b="param_b"):
    return {dim_a: (dim_a, list(names)), dim_b: (dim_b, list(names))}


#: physical lower limits of fitted parameters, (limit, limit excluded): a value beyond one is not a result
PHYSICAL_MIN = {
    "M": (0.0, True),
    "e_ref": (0.0, True),
    "e_N": (0.0, True),
    "lambda": (0.0, False),
    "xi": (0.0, True),
    "a_e": (0.0, True),
    "c_e": (0.0, True),
    "a_lambda": (0.0, False),
    "c_lambda": (0.0, True),
}


def not_determined(name: str, value: float, stderr: float, *, fixed: bool = False) -> str:
    """Why a fitted parameter is *not determined* by the data, '' when it is.

    A parameter is not determined when it has no finite value, when its value is outside the physical
    range (:data:`PHYSICAL_MIN`: e_ref <= 0, lambda < 0, xi <= 0, c_e <= 0, M <= 0 ...), when a varied
    parameter has no finite standard error, or when its standard error exceeds its magnitude (the data
    do not even fix its sign).  Such a value is never reported as a result.  ``fixed``: a parameter
    held at a given value (no standard error expected).
    """
    value = float(value)
    if not np.isfinite(value):
        return f"{name}: no value"
    lim = PHYSICAL_MIN.get(name)
    if lim is not None and (value < lim[0] or (lim[1] and value == lim[0])):
        return f"{name} = {value:.4g} is outside the physical range ({name} {'>' if lim[1] else '>='} {lim[0]:g})"
    if fixed:
        return ""
    stderr = float(stderr) if stderr is not None else np.nan
    if not np.isfinite(stderr):
        return f"{name}: no standard error"
    if stderr > abs(value):
        return f"{name}: standard error {stderr:.2g} exceeds its magnitude {abs(value):.2g}"
    return ""


def add_determination(
    data: dict, names, dims, values: dict, errors: dict, fixed=(), unfitted=None, bounded=None
) -> None:
    """Add ``<name>_determined`` (1/0) and ``not_determined`` (the reasons, '' when all determined) to
    the ``data`` of a fit dataset; ``unfitted``: boolean array of entries not fitted at all; ``bounded``:
    ``{name: array of reasons}`` of parameters that ended on a bound (:func:`bound_reasons`), which
    are not determined for that reason."""
    shape = np.shape(values[names[0]])
    reasons = np.full(shape, "", dtype=object)
    bounded = bounded or {}
    for n in names:
        v, e = np.asarray(values[n], float), np.asarray(errors[n], float)
        flag = np.zeros(shape, np.int8)
        for idx in np.ndindex(shape):
            if unfitted is not None and unfitted[idx]:
                continue
            why = (str(bounded[n][idx]) if n in bounded else "") or not_determined(
                n, float(v[idx]), float(e[idx]), fixed=n in fixed
            )
            flag[idx] = int(not why)
            if why:
                reasons[idx] = f"{reasons[idx]}; {why}" if reasons[idx] else why
        data[f"{n}_determined"] = (dims, flag)
    data["not_determined"] = (dims, reasons.astype(str))


def format_value(value, stderr, why: str = "", fmt: str = ".4g", efmt: str = ".2g") -> str:
    """``value +- stderr`` for a determined parameter, ``not determined (...)`` otherwise."""
    if why:
        return f"not determined ({why.split(': ', 1)[-1] if ': ' in why else why})"
    if not np.isfinite(stderr):
        return f"{value:{fmt}}"
    return f"{value:{fmt}} +- {stderr:{efmt}}"


#: a varied parameter within this fraction of a bound's magnitude (or 1e-12 of a bound at 0) ended on it
BOUND_RTOL = 1e-2


def parameters_on_bounds(params, rtol: float = BOUND_RTOL) -> dict[str, str]:
    """Varied lmfit parameters that ended on a bound: ``{name: "lower bound 0.001"}``.

    lmfit maps a bounded parameter through a transform whose slope is zero on the bound, so a fit that
    ends there has no covariance; what the data say is then that the bound excludes the best fit, not
    that the fit failed.
    """
    out = {}
    for name, par in params.items():
        if not par.vary:
            continue
        for bound, side in ((par.min, "lower"), (par.max, "upper")):
            if bound is not None and np.isfinite(bound) and abs(par.value - bound) <= rtol * max(abs(bound), 1e-10):
                out[name] = f"{side} bound {bound:g}"
    return out


def check_covariance(res, label):
    """Raise :class:`FitError` for a fit that did not converge, or that has no covariance although no
    parameter ended on a bound (bounded parameters are judged first: see :func:`parameters_on_bounds`;
    the callers flag them not determined through :func:`bound_reasons`)."""
    if not res.success:
        raise FitError(f"{label}: the fit did not converge ({res.message})")
    if parameters_on_bounds(res.params):
        return
    if res.covar is None or any(res.params[n].stderr is None for n in res.var_names):
        raise FitError(f"{label}: no covariance (the parameters are not determined by these points)")


def bound_reasons(res, names, out_names=None) -> dict[str, str]:
    """``{dataset name: "xi: ends on its lower bound 0.001"}`` for the lmfit ``names`` of ``res`` that ended
    on a bound (``out_names``: their names in the dataset, e.g. ``lam`` -> ``lambda``)."""
    on = parameters_on_bounds(res.params)
    out_names = list(out_names or names)
    return {d: f"{d}: ends on its {on[n]}" for n, d in zip(names, out_names) if n in on}


def xi_takes_the_line(bounded: dict, names, hint: str = "") -> None:
    """A fitted xi on its lower bound means the points follow a semi-log line, along which Eq. 3's e_ref and
    lambda (and every law of them over Cu) trade off without limit: mark each of ``names`` not determined
    for that reason in ``bounded`` (``{name: array of reasons}``, changed in place)."""
    xi = bounded.get("xi")
    if xi is None:
        return
    for idx in np.ndindex(np.shape(xi)):
        if not xi[idx]:
            continue
        why = "xi " + str(xi[idx]).split(": ", 1)[-1] + hint
        for n in names:
            if n != "xi" and not bounded[n][idx]:
                bounded[n][idx] = f"{n}: {why}"


def fit_entry(ds: xr.Dataset, material: str) -> xr.Dataset | None:
    """The entry of ``material`` in a fit dataset (on ``material``, or of one material), or None.

    Parameters
    ----------
    ds : a fit dataset
    material : the material's name

    Returns
    -------
    xarray.Dataset or None
        the dataset itself when it names no material, its row of ``material``, or None when the fit does
        not hold that material
    """
    if "material" not in ds.variables:
        return ds
    mats = [str(x) for x in np.atleast_1d(ds["material"].values)]
    if str(material) not in mats:
        return None
    return ds.isel(material=mats.index(str(material))) if "material" in ds.dims else ds


def stored_covariance(ds: xr.Dataset, names) -> np.ndarray:
    """Covariance matrix of the fitted parameters ``names`` as a fit dataset stores it.

    A fit dataset keeps each parameter's standard error (``<name>_stderr``) and the correlation matrix on
    ``(param, param_b)``; the covariance is ``corr * outer(stderr, stderr)``.  A NaN correlation (a fixed
    parameter, or a pair lmfit did not report) counts as uncorrelated, and the diagonal is 1.

    Parameters
    ----------
    ds : one entry of a fit dataset (no ``material`` dimension left)
    names : the parameters, in the order of the rows of the result

    Returns
    -------
    numpy.ndarray
        ``(len(names), len(names))`` covariance, in the squared units of the parameters
    """
    se = np.array([float(ds[n + "_stderr"]) for n in names])
    stored = list(map(str, ds["param"].values))
    idx = [stored.index(n) for n in names]
    corr = np.asarray(ds["correlation"].values, float)[np.ix_(idx, idx)]
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return corr * np.outer(se, se)


def uncertainty_band(
    model: lmfit.Model, values: dict, covar: np.ndarray, *, n_sigma: float = 1.0, dscale: float = 1e-4, **independent
) -> np.ndarray:
    """Half-width of the ``n_sigma`` band of an lmfit model from stored parameter values and covariance.

    The parameters and their covariance are put into an :class:`lmfit.model.ModelResult` (as a fit
    read back from an archive has no live result) and :meth:`~lmfit.model.ModelResult.eval_uncertainty`
    propagates them: ``sqrt(J C J^T)`` with the Jacobian ``J`` by lmfit's central differences.  The stored
    standard errors already carry the fit's scaling (absolute errors, or rescaled by the reduced
    chi-square), so the band is ``n_sigma`` standard errors, not a Student-t interval.  Where the stored
    covariance is not positive semi-definite the propagated variance can be negative: the band is NaN there.

    Parameters
    ----------
    model : the lmfit model whose parameters are ``values``' keys, in the order of ``covar``
    values : ``{parameter: best value}``
    covar : their covariance (:func:`stored_covariance`)
    n_sigma : how many standard errors wide
    dscale : step of the central differences, as a fraction of each standard error (lmfit's default
        0.01 leaves a relative error of ~1e-4 where the model bends over a standard error)
    **independent : the model's independent variables (e.g. ``cu=``)

    Returns
    -------
    numpy.ndarray
        half-width of the band at each point, in the model's units (NaN where it is not defined)
    """
    names = list(values)
    params = model.make_params(**{n: float(v) for n, v in values.items()})
    for k, n in enumerate(names):
        params[n].stderr = float(np.sqrt(covar[k, k])) if covar[k, k] >= 0 else np.nan
    result = lmfit.model.ModelResult(model, params)
    # the state a fit leaves and eval_uncertainty reads; one degree of freedom and the probability whose
    # Student-t quantile is n_sigma make its scale exactly n_sigma
    result.covar, result.var_names, result.nvarys = np.asarray(covar, float), names, len(names)
    result.ndata, result.redchi, result.userkws = len(names) + 1, np.nan, {}
    prob = 2.0 * float(stats.t.cdf(n_sigma, 1)) - 1.0
    with np.errstate(invalid="ignore"):  # a negative variance: NaN, by design
        return np.asarray(result.eval_uncertainty(sigma=prob, dscale=dscale, **independent), float)


class FitTable:
    """The arrays of a fit dataset on a grid of lines (``shape``), filled line by line.

    ``dnames``: the fitted parameters as the dataset names them; ``range_names``: the variables of the
    range of the abscissa fitted (e.g. ``("p_min", "p_max")``).
    """

    def __init__(self, shape: tuple, dnames, range_names=("s_min", "s_max")):
        self.dnames = list(dnames)
        self.range_names = tuple(range_names)
        names = (
            self.dnames + [n + "_stderr" for n in self.dnames] + list(range_names) + ["chisqr", "redchi", "aic", "bic"]
        )
        self.V = {k: np.full(shape, np.nan) for k in names}
        self.N = {k: np.zeros(shape, np.int64) for k in ("n_points", "nfree")}
        self.corr = np.full(shape + (len(self.dnames), len(self.dnames)), np.nan)
        self.msg = np.full(shape, "", dtype=object)
        self.bounded = {n: np.full(shape, "", dtype=object) for n in self.dnames}

    def record(self, idx, res, x: np.ndarray, pnames) -> None:
        """One fitted line at ``idx``: values, errors, correlation, bounds, the range of ``x`` and statistics
        (``pnames``: the lmfit names of ``dnames``, e.g. ``lam`` for ``lambda``)."""
        for name, why in bound_reasons(res, pnames, self.dnames).items():
            self.bounded[name][idx] = why
        val, err, c = parameter_values(res, pnames)
        for k, name in enumerate(self.dnames):
            self.V[name][idx], self.V[name + "_stderr"][idx] = val[k], err[k]
        self.corr[idx] = c
        lo, hi = self.range_names
        self.V[lo][idx], self.V[hi][idx] = x.min(), x.max()
        st = fit_statistics(res)
        for stat in ("chisqr", "redchi", "aic", "bic"):
            self.V[stat][idx] = st[stat]
        self.N["n_points"][idx], self.N["nfree"][idx] = st["n_points"], st["nfree"]

    def parameters(self, dims: tuple, xi_fixed: bool) -> dict:
        """The fitted parameters and their standard errors as dataset variables."""
        data: dict = {}
        for name in self.dnames:
            data[name] = (dims, self.V[name])
            data[name + "_stderr"] = (
                dims,
                self.V[name + "_stderr"],
                {"comment": "NaN: xi fixed"} if name == "xi" and xi_fixed else {},
            )
        return data

    def statistics(self, dims: tuple) -> dict:
        """The range fitted, the fit statistics, the correlations and the messages as dataset variables."""
        data: dict = {n: (dims, self.V[n]) for n in self.range_names}
        for st in FIT_STATISTICS:
            data[st] = (dims, self.N[st] if st in self.N else self.V[st])
        data["correlation"] = (dims + ("param", "param_b"), self.corr)
        data["fit_message"] = (dims, self.msg.astype(str))
        return data


__all__ = [
    "BOUND_RTOL",
    "FIT_STATISTICS",
    "PHYSICAL_MIN",
    "FitTable",
    "add_determination",
    "bound_reasons",
    "check_covariance",
    "correlation_coords",
    "fit_entry",
    "fit_statistics",
    "format_value",
    "not_determined",
    "parameter_values",
    "parameters_on_bounds",
    "report_key",
    "require",
    "stored_covariance",
    "uncertainty_band",
    "xi_takes_the_line",
]
