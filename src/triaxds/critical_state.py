"""Critical-state analysis: extraction of critical states, M, the CSL (Eq. 3) and its grading law (Eq. 4).

Paper: Li, Liu, Dano & Hicher, "Grading-Dependent Behavior of Granular Materials: From Discrete to
Continuous Modeling", J. Eng. Mech. 141(6) (2015), doi:10.1061/(ASCE)EM.1943-7889.0000866, sections "Grading
Dependency of CSL" and "Experimental Evidence"; see docs/science.md, "Critical state".

Extraction (:func:`extract_critical_state`)
    The paper averages the plateau over the final 5 % of axial strain ("Because the stress-strain curves
    were not smooth, the stress plateau was averaged over the final 5% axial strains").  The window is
    in strain units: ``eps_a`` in ``[eps_end - window, eps_end]`` with ``window = 0.05``.  On top of the
    averages a *stationarity test* judges whether the test really ended at critical state.  Its limits
    are changes over the window, in the units a laboratory engineer judges a record by: the robust
    (Theil-Sen) slope of each quantity against eps_a times the window width (on at most 64 bin means of
    the window: :mod:`triaxds._window_stats` for its precision, breakdown point and references),

    * ``delta_e`` = change of the void ratio e (the test of drained volume change),
    * ``delta_eta`` = change of the stress ratio q/p' (the test of the undrained stress path),
    * ``delta_q``, ``delta_p`` = change of q and of p', each divided by p'_cs,

    must all be within :data:`DEFAULT_MAX_CHANGE` (options ``max_delta_e`` ... of
    :func:`extract_critical_state` and of ``triaxds critical-state``).  Why these numbers:
    ``|delta_e| <= 0.005``: a void ratio measured in the laboratory (from the specimen's volume change and
    its final water content or dry mass) is known to a few thousandths, so a loose specimen whose e still
    moves by less than 0.005 over the final 5 % of strain is at critical state within the precision of the
    measurement; a dense specimen still dilating by more (the GrainLearning tests: e rises by 0.03-0.05
    over the window) is not.  ``|delta_eta|, |delta_q|, |delta_p| <= 0.025`` of p': stresses drifting by
    less than 2.5 % of p' over the window, about the reading accuracy of a load cell at large strain
    after area corrections, and loose enough that DEM stress noise of a few per cent (sampled every
    0.05 % strain) does not trigger it (about 1 degree of friction angle in eta); dense specimens still
    hardening fail it (Bio-Bio DR3 and DR4: q still rises by 4 and 8 % of p' over the final 5 %).
    The limits bound the change over the window, not the distance to the CSL, which no finished record
    can bound: a dense specimen still dilating just under the limit may end a few hundredths below its
    CSL (Model-Cu, glass beads at 100 kPa, e0 = 0.62, Cu = 1.1: e changes by 0.0048 over the final 5 %,
    0.028 below e_c); for dense specimens pass a smaller ``max_delta_e``.
    A test failing any criterion keeps its averages but gets ``at_critical_state = False`` and a
    ``reason`` such as ``"still dilating (e changes by +0.012 over the window, limit 0.005)"``; the fits
    skip it.

    Degenerate tests are *flagged* (values NaN, reason stated) rather than raised, so that one bad test
    does not stop the analysis of a programme; ``errors="raise"`` turns them into :class:`FitError`:
    a record shorter than the window, a window with no finite q/p', fewer than ``min_points`` samples
    in the window.  The void ratio comes from ``e``; else from ``e0`` and ``eps_v``
    (``e = e0 - (1 + e0) eps_v``); else, for an undrained test, ``e = e0`` (constant volume); else
    ``e_cs`` is NaN and a drained test is flagged (its volume change cannot be checked).

Fits (lmfit)
    :func:`fit_M` (q = M p' through the origin, per material), :func:`fit_csl` (Eq. 3 per material and
    grading), :func:`fit_grading_law` (Eq. 4 over the gradings, weighted by the stage-one standard
    errors), :func:`fit_csl_joint` (Eqs. 3+4 on all critical states of a material at once) and
    :func:`compare_csl_routes`.  Each fit returns a :class:`FitResult`: ``.dataset`` is an
    :class:`xarray.Dataset` (parameters and ``<name>_stderr`` as variables, fit statistics, a
    ``correlation`` variable, the lmfit fit reports as string attributes; storable in an archive) and
    ``.lmfit`` the lmfit ``ModelResult`` objects keyed by the fitted group.  Every function that
    takes a fit accepts a :class:`FitResult` or its dataset (e.g. read back from an archive).
    Only tests flagged ``at_critical_state`` are used unless ``include_all=True``.
    Ill-posed fits raise :class:`FitError` naming the material/grading and the problem.
    :func:`fit_csl_all` runs them all as ``triaxds fit-csl`` does: one grading (or an unknown Cu, NaN,
    which Eq. 3 treats as one grading of its own) gives M and Eq. 3, with why Eq. 4 is not determined.

Results a user can trust
    A fitted parameter is *not determined* (:func:`not_determined`) when its value is outside the
    physical range (:data:`PHYSICAL_MIN`: e_ref <= 0, lambda < 0, c_e <= 0, M <= 0 ...; an unphysical
    lambda takes its e_ref with it) or its standard error exceeds its magnitude.  Every fit dataset
    carries ``<name>_determined`` (1/0) and ``not_determined`` (the reasons); tables print "not
    determined" instead of the value.  Eq. 4's weights are the stage-one errors rescaled to the residual
    variance pooled over the gradings (:func:`pooled_stage_one_errors`): with 3-4 pressures per grading
    each grading's own scatter rests on 1-2 degrees of freedom and, used as absolute weights, understates
    the Eq. 4 errors (tests/test_csl_fits.py measures both by repeated synthetic fits).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import lmfit
import numpy as np
import xarray as xr
from scipy.stats import theilslopes  # the median of the slopes of every pair with distinct x

from . import _window_stats as ws
from . import blockwise, schema
from .equations import (
    GRADING_LAW_NAMES,
    GRADING_LAW_OF,
    P_AT,
    XI_PAPER,
    critical_void_ratio,
    friction_from_stress_ratio,
    grading_law,
    void_ratio_from_strain,
)
from .exceptions import DEFAULT_ERRORS, Errors, FitError, SchemaError, check_errors
from .fitting import FIT_STATISTICS as _STATS
from .fitting import (
    PHYSICAL_MIN,
    FitTable,
    format_value,
    not_determined,
    parameters_on_bounds,
)
from .fitting import add_determination as _determination
from .fitting import bound_reasons as _bound_reasons
from .fitting import check_covariance as _check_covar
from .fitting import correlation_coords as _corr_coords
from .fitting import fit_statistics as _stats
from .fitting import parameter_values as _param_values
from .fitting import report_key as _attr_key  # the fitting toolkit, under the names this module used
from .fitting import require as _require
from .fitting import xi_takes_the_line as _xi_takes_the_line
from .io import to_archive
from .results import FitResult, Result, as_dataset, estimate_rows

#: stationarity limits: largest change over the final window of e [1], q/p' [1], q/p'_cs and p'/p'_cs
#: [1] (Theil-Sen slope x window) of a test at critical state -- see the module docstring for why
DEFAULT_MAX_CHANGE = {"e": 0.005, "eta": 0.025, "q": 0.025, "p": 0.025}
#: the paper's window: the final 5 % of axial strain (absolute strain)
DEFAULT_WINDOW = 0.05
#: fewest finite samples in the window for a stationarity test
DEFAULT_MIN_POINTS = 5
#: :func:`theil_sen_slope` works on at most this many (bin-averaged) points, O(n^2) pairs: the estimator of
#: the extraction before issue 26, kept as the reference; the extraction bins to ``_window_stats.MAX_POINTS``
_THEIL_SEN_MAX_POINTS = 200
#: stresses are normalised by max(p_cs, this fraction of the confinement): a liquefied test (p' -> 0)
#: is not judged on noise divided by zero
_P_FLOOR_FRACTION = 0.01

GRADING_PARAMS = GRADING_LAW_NAMES  # the names of Eq. 4 (triaxds.equations.GRADING_LAW_NAMES)


# =============================================================================================
# stress ratio, void ratio, state parameter
# =============================================================================================
def stress_ratio(ds: xr.Dataset) -> xr.DataArray:
    r"""Stress ratio :math:`\eta = q / p'` [1] of every sample (NaN where p' <= 0)."""
    q, p = ds["q"], ds["p"]
    eta = (q / p.where(p > 0)).rename("eta")
    eta.attrs = {"units": "1", "long_name": "stress ratio q/p'"}
    return eta


def void_ratio(ds: xr.Dataset) -> tuple[xr.DataArray, list[str]]:
    """Void ratio of every sample and, per test, where it came from.

    Order of preference per test: the ``e`` variable; ``e0`` and ``eps_v``
    (:func:`triaxds.equations.void_ratio_from_strain`); ``e0`` for an undrained test (constant volume).  Returns the
    (test, step) DataArray (NaN where unknown) and a list of source labels per test
    (``"e"``, ``"e0+eps_v"``, ``"e0 (undrained)"`` or ``""``).
    """
    shape = ds["eps_a"].shape
    out = np.full(shape, np.nan)
    src = []
    e_var = np.asarray(ds["e"].values, float) if "e" in ds.variables else None
    ev = np.asarray(ds["eps_v"].values, float) if "eps_v" in ds.variables else None
    e0 = np.asarray(ds["e0"].values, float) if "e0" in ds.variables else np.full(shape[0], np.nan)
    drainage = [str(x) for x in ds["drainage"].values] if "drainage" in ds.variables else [""] * shape[0]
    eps = np.asarray(ds["eps_a"].values, float)
    for i in range(shape[0]):
        if e_var is not None and np.isfinite(e_var[i]).any():
            out[i] = e_var[i]
            src.append("e")
        elif ev is not None and np.isfinite(ev[i]).any() and np.isfinite(e0[i]):
            out[i] = void_ratio_from_strain(e0[i], ev[i])
            src.append("e0+eps_v")
        elif drainage[i] == "undrained" and np.isfinite(e0[i]):
            out[i] = np.where(np.isfinite(eps[i]), e0[i], np.nan)
            src.append("e0 (undrained)")
        else:
            src.append("")
    da = xr.DataArray(out, dims=ds["eps_a"].dims, name="e", attrs=schema.cf_attrs("e"))
    return da, src


def state_parameter(ds: xr.Dataset, e_ref, lam, xi=XI_PAPER, p_at=P_AT) -> xr.DataArray:
    r"""State parameter :math:`\psi = e - e_c(p')` [1] of every sample (Been & Jefferies 1985),
    with :math:`e_c` from Eq. 3 (:func:`triaxds.equations.critical_void_ratio`).

    ``e_ref``, ``lam``, ``xi`` may be scalars or DataArrays along ``test`` (e.g. Eq. 4 evaluated at
    each test's Cu).  The void ratio is taken as in :func:`void_ratio`.
    """
    e, _ = void_ratio(ds)
    ec = critical_void_ratio(ds["p"], e_ref, lam, xi, p_at)
    psi = (e - ec).rename("psi")
    psi.attrs = {"units": "1", "long_name": "state parameter e - e_c(p')"}
    return psi


# =============================================================================================
# robust slope (pure)
# =============================================================================================
def theil_sen_slope(x, y, max_points: int = _THEIL_SEN_MAX_POINTS) -> tuple[float, float]:
    """Theil-Sen slope (median of pairwise slopes; Theil 1950, Sen 1968) of y(x) and a robust standard error.

    Finite pairs only; more than ``max_points`` points (default 200) are first averaged into that many
    consecutive bins (the pairwise median is O(n^2)).  The standard error is 1.4826 MAD of the residuals
    about the Theil-Sen line over sqrt(sum (x - mean x)^2).  Returns (nan, nan) for fewer than 2 points.
    The extraction passes ``max_points=64`` (:data:`triaxds._window_stats.MAX_POINTS`, issue 26); the
    default is the estimator it used before, the reference its flags are checked against.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = x.size
    if n > max_points:
        g = np.arange(n) * max_points // n
        cnt = np.bincount(g)
        x = np.bincount(g, x) / cnt
        y = np.bincount(g, y) / cnt
        n = x.size
    if n < 2 or np.all(x == x[0]):
        return np.nan, np.nan
    slope = float(theilslopes(y, x).slope)
    resid = y - slope * x
    resid = resid - np.median(resid)
    sig = 1.4826 * np.median(np.abs(resid))
    sxx = float(np.sum((x - x.mean()) ** 2))
    se = float(sig / np.sqrt(sxx)) if sxx > 0 else np.nan
    return slope, se


# =============================================================================================
# extraction
# =============================================================================================
_WINDOW_VARS = ("q", "p", "e", "eta")
_DELTA_WORDS = {
    "q": ("q still rising", "q still falling"),
    "p": ("p' still rising", "p' still falling"),
    "eta": ("stress ratio still rising", "stress ratio still falling"),
    "e": ("still dilating", "still contracting"),
}
_DELTA_SYMBOL = {"q": "q changes by", "p": "p' changes by", "eta": "q/p' changes by", "e": "e changes by"}
_DELTA_UNIT = {"q": " p'_cs", "p": " p'_cs", "eta": "", "e": ""}


def window_critical_state(
    eps,
    q,
    p,
    e,
    *,
    window=DEFAULT_WINDOW,
    limits=None,
    min_points=DEFAULT_MIN_POINTS,
    drained=True,
    p_floor=0.0,
    theil_sen_points=None,
) -> dict:
    """Critical state of one test from its samples (pure numpy; see :func:`extract_critical_state`).

    ``limits``: largest ``|delta_*|`` (change over the window) per quantity, default
    :data:`DEFAULT_MAX_CHANGE`.  ``theil_sen_points``: the slopes work on at most this many bin means of
    the window (default ``_window_stats.MAX_POINTS``, the extraction's; 200: the estimator before
    issue 26, :func:`theil_sen_slope`'s default).  Returns a dict with ``q_cs, p_cs, e_cs, eta_cs`` (window means),
    ``*_std`` (window standard deviations), ``delta_*`` and ``delta_*_stderr`` (Theil-Sen slope x window,
    q and p divided by p'_cs), ``n_window``, ``eps_end``, ``degenerate`` (bool), ``at_critical_state``
    and ``reason``.
    """
    lim = dict(DEFAULT_MAX_CHANGE)
    lim.update(limits or {})
    eps = np.asarray(eps, float)
    q = np.asarray(q, float)
    p = np.asarray(p, float)
    e = np.asarray(e, float) if e is not None else np.full_like(eps, np.nan)
    out = _unjudged_window()
    sel, out["eps_end"], out["n_window"], out["reason"] = _final_window(eps, q, p, window, min_points)
    if sel is None:
        return out
    out["degenerate"] = False
    x = eps[sel]
    vals = {"q": q[sel], "p": p[sel], "e": e[sel]}
    vals["eta"] = np.where(vals["p"] > 0, vals["q"] / np.where(vals["p"] > 0, vals["p"], 1.0), np.nan)
    out.update(_window_means(vals))
    norm = max(out["p_cs"], p_floor) if np.isfinite(out["p_cs"]) else np.nan
    changes, reasons = _window_changes(x, vals, window, norm, lim, min_points, theil_sen_points)
    out.update(changes)
    if drained and not np.isfinite(vals["e"]).any():
        reasons.append("volume change unknown (no e, no eps_v with e0): the change of e cannot be checked")
    out["reason"] = "; ".join(reasons)
    out["at_critical_state"] = not reasons
    return out


def _unjudged_window() -> dict:
    """The result of :func:`window_critical_state` before any judgement: NaN statistics, a degenerate window."""
    out: dict = {}
    for fmt in ("{}_cs", "{}_cs_std", "delta_{}", "delta_{}_stderr"):
        out.update({fmt.format(v): np.nan for v in _WINDOW_VARS})
    out.update(n_window=0, eps_end=np.nan, degenerate=True, at_critical_state=False, reason="")
    return out


#: why a window is degenerate, by the outcome codes of :mod:`triaxds._window_stats` (format fields: ``span``,
#: ``end`` [1], ``n``, ``window`` [1], ``min_points``)
_DEGENERATE_REASONS = {
    ws.NO_SAMPLES: "no samples",
    ws.SHORT_RECORD: (
        "record shorter than the window: it spans {span:.4g} of axial strain (to eps_a = {end:.4g}), "
        "the window is {window:g}"
    ),
    ws.NO_FINITE_STRESS: "no finite q and p' in the window eps_a in [{start:.4g}, {end:.4g}]",
    ws.TOO_FEW: "only {n} sample(s) with finite q and p' in the window; at least {min_points} needed",
}


def _degenerate_reason(code: int, eps_start: float, eps_end: float, n: int, window: float, min_points: int) -> str:
    """The reason of a degenerate window of outcome ``code`` (strains [1], ``n`` samples in the window)."""
    return _DEGENERATE_REASONS[code].format(
        span=eps_end - eps_start, end=eps_end, start=eps_end - window, n=n, window=window, min_points=min_points
    )


def _final_window(eps, q, p, window: float, min_points: int) -> tuple[np.ndarray | None, float, int, str]:
    """The samples of the final ``window`` of axial strain [1] with finite q and p' [kPa].

    Returns (mask of those samples, or None for a degenerate window; the largest eps_a [1]; the number of
    samples in the window; why the window is degenerate, '' when it is not): no finite strain, a record
    shorter than the window, no finite stresses in it, or fewer than ``min_points`` samples.
    """
    fin = np.isfinite(eps)
    if not fin.any():
        return None, np.nan, 0, _degenerate_reason(ws.NO_SAMPLES, np.nan, np.nan, 0, window, min_points)
    eps_end = float(np.max(eps[fin]))
    eps_start = float(np.min(eps[fin]))
    if eps_end - eps_start < window * (1 - 1e-9):
        return None, eps_end, 0, _degenerate_reason(ws.SHORT_RECORD, eps_start, eps_end, 0, window, min_points)
    stress_ok = fin & (eps >= eps_end - window * (1 + 1e-9)) & np.isfinite(q) & np.isfinite(p)
    n = int(stress_ok.sum())
    if n == 0 or n < min_points:
        code = ws.NO_FINITE_STRESS if n == 0 else ws.TOO_FEW
        return None, eps_end, n, _degenerate_reason(code, eps_start, eps_end, n, window, min_points)
    return stress_ok, eps_end, n, ""


def _window_means(vals: dict) -> dict:
    """``<v>_cs`` (mean) and ``<v>_cs_std`` (standard deviation, ddof 1; NaN for one value) of the finite
    window values of q, p' [kPa], e and q/p' [1]; NaN for a quantity with no finite value."""
    out = {}
    for v in _WINDOW_VARS:
        y = vals[v]
        nfin = int(np.isfinite(y).sum())
        if nfin >= 1:
            out[f"{v}_cs"] = float(np.nanmean(y))
            out[f"{v}_cs_std"] = float(np.nanstd(y, ddof=1)) if nfin > 1 else np.nan
    return out


def _window_changes(
    x, vals: dict, window: float, norm: float, lim: dict, min_points: int, points: int | None = None
) -> tuple[dict, list[str]]:
    """The stationarity test: ``delta_<v>`` and ``delta_<v>_stderr``, the Theil-Sen change over the window
    (on at most ``points`` bin means, default ``_window_stats.MAX_POINTS``; q and p' divided by ``norm``,
    p'_cs or its floor [kPa]), of every quantity with ``min_points`` finite values, and the reasons of
    those that change by more than their limit ``lim[v]``."""
    points = ws.MAX_POINTS if points is None else int(points)
    out = {}
    reasons = []
    for v in ("e", "q", "p", "eta"):
        y = vals[v]
        if np.isfinite(y).sum() < min_points:
            continue
        s, se = theil_sen_slope(x, y, points)
        s, se = s * window, se * window
        if v in ("q", "p"):
            s, se = s / norm, se / norm
        out[f"delta_{v}"], out[f"delta_{v}_stderr"] = s, se
        if np.isfinite(s) and abs(s) > lim[v]:
            reasons.append(_change_reason(v, s, lim[v]))
    return out, reasons


def _change_reason(v: str, change: float, limit: float) -> str:
    """The reason a test is not at critical state: quantity ``v`` changes by ``change`` over the window."""
    word = _DELTA_WORDS[v][0 if change > 0 else 1]
    return f"{word} ({_DELTA_SYMBOL[v]} {change:+.3g}{_DELTA_UNIT[v]} over the window, limit {limit:g})"


def _window_critical_states(eps, q, p, e, *, window, limits, min_points, drained, p_floor) -> dict:
    """:func:`window_critical_state` of every row of the (test, step) arrays at once: the same keys, as
    arrays (n,), with the same values to the last bit.

    The window statistics and Theil-Sen slopes come from the compiled kernel of
    :mod:`triaxds._window_stats` (numpy's arithmetic, all tests on all cores); the judgement below
    follows :func:`window_critical_state` line by line (vectorised, reasons formatted only for the
    tests that have one).  ``drained`` and ``p_floor`` are arrays (n,).
    """
    st = ws.window_stats(eps, q, p, e, window, min_points)
    n = st["code"].size
    col = {v: k for k, v in enumerate(ws.VARIABLES)}
    out = {}
    for v in _WINDOW_VARS:
        out[f"{v}_cs"] = st["mean"][:, col[v]]
        out[f"{v}_cs_std"] = st["std"][:, col[v]]
    out["n_window"] = st["n_window"]
    out["eps_end"] = st["eps_end"]
    ok = st["code"] == ws.OK
    out["degenerate"] = ~ok
    reasons: list[list[str]] = [[] for _ in range(n)]
    for i in np.flatnonzero(~ok):
        reasons[i].append(
            _degenerate_reason(
                int(st["code"][i]),
                float(st["eps_start"][i]),
                float(st["eps_end"][i]),
                int(st["n_window"][i]),
                window,
                min_points,
            )
        )
    pcs = out["p_cs"]
    with np.errstate(invalid="ignore"):
        norm = np.where(np.isfinite(pcs), np.where(p_floor > pcs, p_floor, pcs), np.nan)
    judged = np.zeros(n, bool)
    for v in ("e", "q", "p", "eta"):
        k = col[v]
        s, se = st["slope"][:, k] * window, st["stderr"][:, k] * window
        if v in ("q", "p"):
            s, se = s / norm, se / norm
        skip = ~ok | (st["n_finite"][:, k] < min_points)
        s[skip], se[skip] = np.nan, np.nan
        out[f"delta_{v}"], out[f"delta_{v}_stderr"] = s, se
        with np.errstate(invalid="ignore"):
            over = np.isfinite(s) & (np.abs(s) > limits[v])
        judged |= over
        for i in np.flatnonzero(over):
            reasons[i].append(_change_reason(v, s[i], limits[v]))
    no_e = ok & np.asarray(drained, bool) & (st["n_finite"][:, col["e"]] == 0)
    for i in np.flatnonzero(no_e):
        reasons[i].append("volume change unknown (no e, no eps_v with e0): the change of e cannot be checked")
    out["reason"] = ["; ".join(r) for r in reasons]
    out["at_critical_state"] = ok & ~judged & ~no_e
    return out


def extract_critical_state(
    ds: xr.Dataset,
    window: float = DEFAULT_WINDOW,
    *,
    max_delta_e: float | None = None,
    max_delta_eta: float | None = None,
    max_delta_q: float | None = None,
    max_delta_p: float | None = None,
    min_points: int = DEFAULT_MIN_POINTS,
    errors: Errors = DEFAULT_ERRORS,
) -> xr.Dataset:
    """Critical state of every test: window averages, spreads and a stationarity test.

    Parameters
    ----------
    ds : tests dataset (schema triaxds-1.1); only its triaxial compression tests are analysed (the others
        are named in the attribute ``left_out``)
    window : float
        Width of the final window in axial strain [1] (0.05: the paper's "final 5 % of axial strain").
    max_delta_e : float, optional
        Largest change of the void ratio over the window [1] of a test at critical state (default 0.005).
    max_delta_eta : float, optional
        Largest change of the stress ratio q/p' over the window [1] (default 0.025).
    max_delta_q, max_delta_p : float, optional
        Largest change of q and of p' over the window, as fractions of p'_cs [1] (default 0.025 each).
        (Defaults :data:`DEFAULT_MAX_CHANGE`; module docstring for why.)
    min_points : int
        Fewest finite samples in the window (default 5).
    errors : {"flag", "raise"}
        Degenerate tests (record shorter than the window, NaN-only window, too few samples) are
        flagged with NaN values (default) or raise :class:`FitError`.

    Returns
    -------
    xarray.Dataset
        Indexed by ``test`` with every test coordinate; ``q_cs, p_cs, e_cs, eta_cs`` [window means],
        ``q_cs_std ...`` [window standard deviations], ``delta_e, delta_eta, delta_q, delta_p`` (and
        ``_stderr``; each with its ``limit`` attribute), ``n_window``, ``eps_a_end``, ``at_critical_state``
        (bool), ``reason`` (str, '' when at critical state) and ``e_source`` (str).  The window and the
        limits are in the attributes (``window``, ``max_delta_e`` ...).  Of a dataset in several dask
        chunks along ``test`` the result is lazy, computed chunk by chunk (:mod:`triaxds.blockwise`; one
        chunk: in memory, :func:`triaxds.blockwise.in_chunks`).
    """
    check_errors(errors, "extract_critical_state", FitError)
    if not isinstance(ds, xr.Dataset):
        raise SchemaError(f"expected a tests dataset, got {type(ds).__name__}")
    if schema.TEST_DIM not in ds.dims:  # e.g. an AGS4 group: values at failure per specimen, no records
        raise SchemaError(
            f"not a tests dataset: no '{schema.TEST_DIM}' dimension (it has {sorted(map(str, ds.dims))}); "
            "the critical state needs each test's record (eps_a, q, p over its steps)"
        )
    ds, left_out = _sheared_tests(ds)
    missing = [v for v in ("eps_a", "q", "p") if v not in ds.variables]
    if missing:
        raise SchemaError(f"tests dataset lacks variable(s) {missing} needed for the critical state")
    if not (np.isfinite(window) and window > 0):
        raise FitError(f"window must be a positive axial strain, got {window!r}")
    lim = _stationarity_limits(max_delta_e, max_delta_eta, max_delta_q, max_delta_p)
    if blockwise.in_chunks(ds):  # a lazy dataset in chunks: chunk by chunk, the result lazy too
        return _extract_blockwise(ds, left_out, window=window, lim=lim, min_points=min_points, errors=errors)
    ds = ds.transpose(schema.TEST_DIM, ...) if schema.STEP_DIM in ds.dims else ds
    rec, e_src = _extraction_records(ds)
    r = _window_critical_states(
        rec["eps"],
        rec["q"],
        rec["p"],
        rec["e"],
        window=window,
        limits=lim,
        min_points=min_points,
        drained=rec["drained"],
        p_floor=rec["p_floor"],
    )
    if errors == "raise" and r["degenerate"].any():
        i = int(np.flatnonzero(r["degenerate"])[0])
        tid = str(ds["test_id"].values[i]) if "test_id" in ds.variables else str(i)
        raise FitError(f"test {tid}: {r['reason'][i]}")
    dim = schema.TEST_DIM
    coords = {c: ds[c] for c in ds.coords if ds[c].dims == (dim,)}
    out = xr.Dataset(_critical_state_variables(r, lim, e_src), coords=coords)
    for c in coords:
        if c in schema.variables():
            out[c].attrs = schema.cf_attrs(c)
    out.attrs = _critical_state_attrs(ds, window, min_points, lim)
    if left_out:
        out.attrs["left_out"] = left_out
    return schema.apply_group_cf(out, "critical_state")


def _extract_blockwise(ds: xr.Dataset, left_out: str, *, window, lim: dict, min_points, errors) -> xr.Dataset:
    """:func:`extract_critical_state` of a dask-chunked ``ds`` (its compression tests), each chunk of tests
    by the in-memory path (:func:`triaxds.blockwise.map_tests`); the result is lazy.  With
    ``errors="raise"`` a degenerate test raises its FitError when its chunk is computed."""
    kwargs = {"window": window, "min_points": min_points, "errors": errors}
    kwargs |= {f"max_delta_{k}": v for k, v in lim.items()}
    out = blockwise.map_tests(extract_critical_state, ds, kwargs=kwargs)
    if left_out:
        out.attrs["left_out"] = left_out
    return out


def _extraction_records(ds: xr.Dataset) -> tuple[dict[str, np.ndarray], list[str]]:
    """The (test, step) arrays the window statistics read, and where each test's void ratio came from.

    Returns ({``eps`` [1], ``q``, ``p`` [kPa], ``e`` [1] (:func:`void_ratio`); per test ``drained`` (bool:
    every test not marked undrained) and ``p_floor`` [kPa] (:data:`_P_FLOOR_FRACTION` of the confinement,
    0 where unknown)}, the void ratio's source per test)."""
    e_da, e_src = void_ratio(ds)
    ntest = ds.sizes[schema.TEST_DIM]
    drainage = [str(x) for x in ds["drainage"].values] if "drainage" in ds.variables else ["drained"] * ntest
    conf = np.asarray(ds["confinement"].values, float) if "confinement" in ds.variables else np.zeros(ntest)
    rec = {
        "eps": np.asarray(ds["eps_a"].values, float),
        "q": np.asarray(ds["q"].values, float),
        "p": np.asarray(ds["p"].values, float),
        "e": np.asarray(e_da.values, float),
        "drained": np.array([d != "undrained" for d in drainage], dtype=bool),
        "p_floor": np.where(np.isfinite(conf), _P_FLOOR_FRACTION * conf, 0.0),
    }
    return rec, e_src


def _critical_state_attrs(ds: xr.Dataset, window: float, min_points: int, lim: dict) -> dict:
    """The global attributes of /critical_state: the method, the window [1] and the stationarity limits."""
    return {
        "title": "critical states extracted from triaxial tests",
        "method": (
            "mean over the final window of axial strain (Li et al. 2015, 'Grading Dependency of CSL': the "
            "final 5 %); stationarity: Theil-Sen change of e, q/p', q and p' over the window (on at most "
            f"{ws.MAX_POINTS} bin means of it)"
        ),
        "window": float(window),
        "window_units": "1 (axial strain)",
        "min_points": int(min_points),
        **{f"max_delta_{k}": float(v) for k, v in lim.items()},
        "schema": ds.attrs.get("schema", schema.SCHEMA_VERSION),
        "Conventions": schema.CONVENTIONS,
    }


def _sheared_tests(ds: xr.Dataset) -> tuple[xr.Dataset, str]:
    """The triaxial compression tests of ``ds`` and a note of the others left out ('' when none).

    Critical states (and M, Eq. 3) are of triaxial compression: other test types are left out, said so."""
    types = schema.test_types(ds) if schema.TEST_DIM in ds.dims else np.array([])
    other = types != "triaxial_compression"
    if not other.any():
        return ds, ""
    ids_out = np.asarray(ds["test_id"].values).astype(str)[other] if "test_id" in ds.variables else []
    kinds = sorted(set(types[other].tolist()))
    left_out = (
        f"{int(other.sum())} test(s) of type {', '.join(kinds)} left out (critical states here are of "
        f"triaxial compression): {', '.join(list(ids_out)[:10])}" + (" ..." if other.sum() > 10 else "")
    )
    if other.all():
        raise FitError(
            f"no triaxial compression test among the {types.size} given ({', '.join(kinds)}): "
            "critical states need sheared specimens"
        )
    return ds.isel({schema.TEST_DIM: np.flatnonzero(~other)}), left_out


def _stationarity_limits(max_delta_e, max_delta_eta, max_delta_q, max_delta_p) -> dict[str, float]:
    """The limits of the stationarity test: :data:`DEFAULT_MAX_CHANGE` with the caller's (positive) ones."""
    lim = dict(DEFAULT_MAX_CHANGE)
    for k, v in (("e", max_delta_e), ("eta", max_delta_eta), ("q", max_delta_q), ("p", max_delta_p)):
        if v is None:
            continue
        if not (np.isfinite(v) and v > 0):
            raise FitError(f"max_delta_{k} must be a positive change over the window, got {v!r}")
        lim[k] = float(v)
    return lim


def _critical_state_variables(r: dict, lim: dict, e_src) -> dict:
    """The per-test variables of /critical_state from the window statistics ``r``.  Units and long names
    come from the registry (data_schema/triaxds-1.1-groups.json, apply_group_cf)."""
    dim = schema.TEST_DIM
    data: dict = {}
    for v in _WINDOW_VARS:
        data[f"{v}_cs"] = ((dim,), r[f"{v}_cs"])
        data[f"{v}_cs_std"] = ((dim,), r[f"{v}_cs_std"])
    for v in ("q", "p", "e", "eta"):
        data[f"delta_{v}"] = ((dim,), r[f"delta_{v}"], {"limit": float(lim[v])})
        data[f"delta_{v}_stderr"] = ((dim,), r[f"delta_{v}_stderr"])
    data["n_window"] = ((dim,), np.asarray(r["n_window"], dtype=np.int64))
    data["eps_a_end"] = ((dim,), r["eps_end"])
    data["at_critical_state"] = ((dim,), np.asarray(r["at_critical_state"], dtype=bool))
    data["reason"] = ((dim,), np.array(r["reason"], dtype=str))
    data["e_source"] = ((dim,), np.array(e_src, dtype=str))
    return data


# =============================================================================================
# fit results
# =============================================================================================
def _as_dataset(obj) -> xr.Dataset:
    return as_dataset(obj)


def _select_cs(cs: xr.Dataset, include_all: bool, need: tuple[str, ...], what: str) -> xr.Dataset:
    """Tests of ``cs`` usable for a fit: at critical state (unless include_all), finite ``need``."""
    cs = _as_dataset(cs)
    for v in need + ("material",):
        if v not in cs.variables:
            raise FitError(f"{what}: critical-state dataset lacks '{v}' (use extract_critical_state)")
    mask = np.ones(cs.sizes[schema.TEST_DIM], bool)
    if not include_all and "at_critical_state" in cs.variables:
        mask &= np.asarray(cs["at_critical_state"].values).astype(bool)
    for v in need:
        mask &= np.isfinite(np.asarray(cs[v].values, float))
    if not mask.any():
        nflag = (
            int((~np.asarray(cs["at_critical_state"].values).astype(bool)).sum()) if "at_critical_state" in cs else 0
        )
        raise FitError(
            f"{what}: no usable critical state ({cs.sizes[schema.TEST_DIM]} test(s), {nflag} not at "
            f"critical state, others lacking finite {list(need)}); pass include_all=True to "
            "use the final-window averages of flagged tests"
        )
    return cs.isel({schema.TEST_DIM: np.flatnonzero(mask)})


def _materials(cs: xr.Dataset) -> list[str]:
    return sorted({str(m) for m in cs["material"].values})


# =============================================================================================
# M: q = M p' through the origin
# =============================================================================================
def _model_M():
    def line(p, M):
        return M * p

    return lmfit.Model(line, independent_vars=["p"])


def fit_M_arrays(p, q):
    """lmfit fit of q = M p' through the origin (unweighted, stderr from the residual scatter).

    Raises :class:`FitError` for no points, different lengths, NaN/inf values or p' <= 0 [kPa].
    """
    p = np.asarray(p, float).ravel()
    q = np.asarray(q, float).ravel()
    _require(p.size >= 1 and p.size == q.size, f"fit_M: {p.size} p' and {q.size} q values; need the same number, >= 1")
    _require(bool(np.isfinite(p).all() and np.isfinite(q).all()), "fit_M: NaN or inf in p' or q")
    _require(bool((p > 0).all()), f"fit_M: p' must be positive at critical state (min {p.min():g} kPa)")
    model = _model_M()
    params = model.make_params(M=float(np.sum(p * q) / np.sum(p * p)))
    return model.fit(q, params, p=p)


def _M_bound_only(cs: xr.Dataset) -> str:
    """Why the final-window averages of ``cs`` (one material) bound M instead of giving it, '' otherwise.

    By stress-dilatancy (Rowe 1962; Schofield & Wroth 1968), a drained test that still dilates carries
    q/p' above M and one that still contracts below it.  When no test of the fit is at critical state
    and every one still changes its void ratio the same way by more than the extraction's limit
    (``max_delta_e``), the fitted ratio is a bound on M, not M.
    """
    if "at_critical_state" not in cs or "delta_e" not in cs or "eta_cs" not in cs:
        return ""
    if np.asarray(cs["at_critical_state"].values, bool).any():
        return ""
    de = np.asarray(cs["delta_e"].values, float)
    eta = np.asarray(cs["eta_cs"].values, float)
    tol = float(cs.attrs.get("max_delta_e", DEFAULT_MAX_CHANGE["e"]))
    n = de.size
    if np.all(de > tol):
        return (
            f"M: none of the {n} tests is at critical state and all still dilate (e rises by "
            f"{de.min():.3g}-{de.max():.3g} over the final window): their q/p' exceeds M, so M < {np.nanmin(eta):.3g}"
        )
    if np.all(de < -tol):
        return (
            f"M: none of the {n} tests is at critical state and all still contract (e falls by "
            f"{-de.max():.3g}-{-de.min():.3g} over the final window): their q/p' is below M, so M > {np.nanmax(eta):.3g}"
        )
    return ""


def fit_M(cs, *, include_all: bool = False) -> FitResult:
    """Critical stress ratio M per material: q_cs = M p_cs through the origin (lmfit, least squares in q).

    ``phi_cs`` follows from M by :func:`triaxds.equations.friction_from_stress_ratio` (triaxial
    compression), its standard error by the delta method.  Needs at least two critical states per
    material (one would be matched exactly, without error estimate): :class:`FitError` otherwise.
    With ``include_all``, M of a material none of whose tests is at critical state, and all of whose
    tests still dilate (or all still contract), is flagged not determined: their final q/p' is a bound
    on M (the bound is in ``not_determined``).
    """
    cs = _select_cs(cs, include_all, ("q_cs", "p_cs"), "fit_M")
    mats = _materials(cs)
    res_all, rows = {}, []
    attrs = {}
    bounds: dict[str, str] = {}  # per material: why M is only bounded ('' when it is fitted)
    for m in mats:
        sub = cs.isel({schema.TEST_DIM: np.flatnonzero(cs["material"].values.astype(str) == m)})
        p = np.asarray(sub["p_cs"].values, float)
        q = np.asarray(sub["q_cs"].values, float)
        _require(
            p.size >= 2,
            f"fit_M, material '{m}': a single critical state; M needs at least two "
            "(one is matched exactly and has no error estimate)",
        )
        _require(bool(np.all(p > 0)), f"fit_M, material '{m}': non-positive p' at critical state")
        res = fit_M_arrays(p, q)
        bounds[m] = _M_bound_only(sub)
        res_all[(m,)] = res
        val, err, corr = _param_values(res, ["M"])
        Mv, Me = val[0], err[0]
        phi = float(friction_from_stress_ratio(Mv))
        h = 1e-6
        dphi = (friction_from_stress_ratio(Mv + h) - friction_from_stress_ratio(Mv - h)) / (2 * h)
        rows.append(dict(M=Mv, M_stderr=Me, phi_cs=phi, phi_cs_stderr=abs(dphi) * Me, corr=corr, **_stats(res)))
        attrs[_attr_key(m)] = res.fit_report()
    d = ("material",)
    data: dict = {
        "M": (d, [r["M"] for r in rows]),
        "M_stderr": (d, [r["M_stderr"] for r in rows]),
        "phi_cs": (d, [r["phi_cs"] for r in rows]),
        "phi_cs_stderr": (d, [r["phi_cs_stderr"] for r in rows]),
        "correlation": (d + ("param", "param_b"), np.array([r["corr"] for r in rows])),
    }
    for st in _STATS:
        dtype = np.int64 if st in ("n_points", "nfree") else float
        data[st] = (d, np.array([r[st] for r in rows], dtype=dtype))
    _determination(data, ["M"], d, {"M": [r["M"] for r in rows]}, {"M": [r["M_stderr"] for r in rows]})
    data["not_determined"] = (d, data["not_determined"][1].astype(object))
    for i, m in enumerate(mats):
        why = bounds[m]
        if why:
            data["M_determined"][1][i] = 0
            old = data["not_determined"][1][i]
            data["not_determined"][1][i] = f"{why}; {old}" if old else why
    data["not_determined"] = (d, data["not_determined"][1].astype(str))
    # phi_cs is M by another name: determined where M is
    data["phi_cs_determined"] = (d, data["M_determined"][1].copy())
    ds = xr.Dataset(data, coords={"material": ("material", mats), **_corr_coords(["M"])})
    ds.attrs = {
        "title": "critical stress ratio M per material",
        "model": "q = M p' (through the origin)",
        "method": "lmfit least squares on q, standard errors scaled by the residual scatter",
        "include_all": int(include_all),
        **attrs,
    }
    return FitResult(schema.apply_group_cf(ds, "fit_M"), res_all)


# =============================================================================================
# Eq. 3 per material and grading
# =============================================================================================
def _model_csl(p_at: float):
    def csl(p, e_ref, lam, xi):
        return critical_void_ratio(p, e_ref, lam, xi, p_at)

    return lmfit.Model(csl, independent_vars=["p"])


def _linear_csl(p, e, xi, p_at, w=None):
    """Weighted linear least squares of e = e_ref - lam x, x = (p/p_at)^xi; returns (e_ref, lam, ssr)."""
    x = (p / p_at) ** xi
    w = np.ones_like(p) if w is None else w
    A = np.column_stack([np.ones_like(x), -x]) * w[:, None]
    sol, *_ = np.linalg.lstsq(A, e * w, rcond=None)
    r = (e - (sol[0] - sol[1] * x)) * w
    return float(sol[0]), float(sol[1]), float(r @ r)


def xi_argument(xi, where: str = "", name: str = "xi"):
    """The exponent xi of Eq. 3 as the fits take it: a positive finite number (held), or ``None`` for
    fitted, which ``"fit"`` also spells (as ``--xi fit`` on the command line).  ``where`` and ``name``
    word the error (``"fit_csl"``, ``"xi"``; the command line: ``""``, ``"--xi"``)."""
    if xi is None or (isinstance(xi, str) and xi.strip().lower() == "fit"):
        return None
    at = f"{where}: " if where else ""
    try:
        value = float(xi)
    except (TypeError, ValueError):
        raise FitError(f"{at}{name} must be a number or 'fit', got {xi!r}") from None
    if not (np.isfinite(value) and 0 < value <= 5):
        raise FitError(f"{at}{name} must be in (0, 5] (the paper's 0.9), got {xi!r}")
    return value


def fit_csl_arrays(p, e, xi=XI_PAPER, *, sigma_e=None, p_at=P_AT, label="CSL"):
    """lmfit fit of Eq. 3, e_c = e_ref - lambda (p'/p_at)^xi, to critical states (p', e).

    ``xi`` a number: fixed; ``None``: fitted (started from a grid search).  ``sigma_e`` [1], the known
    standard deviation of e, makes the errors absolute (residuals / sigma_e, no rescaling by the
    scatter); without it the standard errors are scaled by the residual scatter (needs a spare point).
    Raises :class:`FitError` for too few points or too narrow a range of pressures.
    """

    p = np.asarray(p, float)
    e = np.asarray(e, float)
    xi = xi_argument(xi, label)
    fit_xi = xi is None
    npar = 3 if fit_xi else 2
    n = p.size
    _require(
        n >= 2,
        f"{label}: a single critical state; Eq. 3 needs at least {npar + (sigma_e is None)} at different pressures",
    )
    _require(bool(np.all(p > 0)), f"{label}: non-positive p' at critical state")
    npress = np.unique(np.round(np.log(p), 6)).size
    _require(
        npress >= 2,
        f"{label}: all {n} critical states at p' = {p[0]:.4g} kPa; Eq. 3 cannot be fitted without a range of pressures",
    )
    _require(
        npress >= npar, f"{label}: {npress} distinct pressures cannot determine {npar} parameters (e_ref, lambda, xi)"
    )
    need = npar + (0 if sigma_e is not None else 1)
    _require(
        n >= need,
        f"{label}: {n} critical states for {npar} parameters; at least {need} needed "
        + ("" if sigma_e is not None else "for an error estimate (or give sigma_e)"),
    )
    if fit_xi:
        grid = np.linspace(0.05, 2.0, 79)
        ssr = [_linear_csl(p, e, g, p_at)[2] for g in grid]
        xi0 = float(grid[int(np.argmin(ssr))])
    else:
        xi0 = float(xi)
    er0, lam0, _ = _linear_csl(p, e, xi0, p_at)
    model = _model_csl(p_at)
    params = model.make_params(e_ref=er0, lam=lam0, xi=xi0)
    params["xi"].vary = fit_xi
    if fit_xi:
        params["xi"].min = 1e-3
    res = model.fit(e, params, p=p, **known_error_options(sigma_e, p.shape, label))
    _check_covar(res, label)
    return res


def known_error_options(sigma_e, shape: tuple[int, ...], label: str, *, check: bool = True) -> dict:
    """lmfit ``Model.fit`` options of a fit of void ratios with a known standard deviation ``sigma_e`` [1]
    (a scalar or one per point): weights 1/sigma_e and absolute errors (``scale_covar=False``); none (errors
    scaled by the residual scatter) when ``sigma_e`` is None.  ``check``: raise :class:`FitError` unless every
    sigma_e is positive."""
    if sigma_e is None:
        return {}
    if check:
        _require(bool(np.all(np.asarray(sigma_e) > 0)), f"{label}: sigma_e must be positive")
    return dict(weights=np.broadcast_to(1.0 / np.asarray(sigma_e, float), shape), scale_covar=False)


def _same_cu(arr, cu) -> np.ndarray:
    """Tests of grading ``cu`` (an unknown grading, NaN, is one grading of its own)."""
    arr = np.asarray(arr, float)
    return (arr == cu) | (np.isnan(arr) & np.isnan(cu))


def _cu_label(cu) -> str:
    return f"Cu = {cu:g}" if np.isfinite(cu) else "Cu unknown"


def fit_csl(
    cs, xi=XI_PAPER, *, include_all: bool = False, sigma_e=None, p_at: float = P_AT, errors: Errors = DEFAULT_ERRORS
) -> FitResult:
    """Eq. 3, e_c = e_ref - lambda (p'/p_at)^xi, per material and grading (Cu), with lmfit.

    Parameters
    ----------
    cs : critical states (:func:`extract_critical_state`)
    xi : float, None or "fit"
        Fixed exponent (0.9 as in the paper) or ``None`` (also spelled ``"fit"``): fitted per grading.
    include_all : bool
        Use tests not flagged ``at_critical_state`` too.
    sigma_e : float, optional
        Known standard deviation of e_cs [1]: absolute errors (otherwise scaled by the scatter).
    p_at : float
        Reference pressure [kPa] (101.3).
    errors : {"raise", "flag"}
        A grading that cannot be fitted is flagged (default): left NaN with its message in the
        ``fit_message`` variable (``"skip"``: the deprecated spelling of ``"flag"``); or it raises
        :class:`FitError`.

    Returns
    -------
    FitResult
        Dataset on ``(material, Cu)`` (NaN where a material lacks that Cu): ``e_ref, lambda, xi`` and
        ``_stderr`` (xi_stderr NaN when fixed), ``p_min, p_max``, statistics, ``correlation``.
    """
    xi = xi_argument(xi, "fit_csl")
    errors = check_errors(errors, "fit_csl", FitError, old_skip=True)
    cs = _select_cs(cs, include_all, ("p_cs", "e_cs"), "fit_csl")
    mats = _materials(cs)
    cus = np.unique(np.round(np.asarray(cs["Cu"].values, float), 9), equal_nan=True)
    table = FitTable((len(mats), len(cus)), ("e_ref", "lambda", "xi"), ("p_min", "p_max"))
    res_all, attrs = {}, {}
    mat_arr = cs["material"].values.astype(str)
    cu_arr = np.round(np.asarray(cs["Cu"].values, float), 9)
    for i, m in enumerate(mats):
        for j, cu in enumerate(cus):
            sel = (mat_arr == m) & _same_cu(cu_arr, cu)
            if not sel.any():
                table.msg[i, j] = "no critical state"
                continue
            p = np.asarray(cs["p_cs"].values, float)[sel]
            e = np.asarray(cs["e_cs"].values, float)[sel]
            label = f"fit_csl, material '{m}', {_cu_label(cu)}"
            try:
                res = fit_csl_arrays(p, e, xi, sigma_e=sigma_e, p_at=p_at, label=label)
            except FitError as exc:
                if errors == "raise":
                    raise
                table.msg[i, j] = str(exc)
                table.N["n_points"][i, j] = p.size
                continue
            res_all[(m, float(cu))] = res
            table.record((i, j), res, p, ["e_ref", "lam", "xi"])
            attrs[_attr_key(m, "Cu", float(cu))] = res.fit_report()
    d = ("material", "Cu")
    V, bounded = table.V, table.bounded
    data = {**table.parameters(d, xi_fixed=xi is not None), **table.statistics(d)}
    flagged = ["e_ref", "lambda"] + (["xi"] if xi is None else [])
    _xi_takes_the_line(bounded, ("e_ref", "lambda"), " (e_ref and lambda trade off along a semi-log line)")
    _determination(
        data,
        flagged,
        d,
        {n: V[n] for n in flagged},
        {n: V[n + "_stderr"] for n in flagged},
        unfitted=~np.isfinite(V["e_ref"]),
        bounded=bounded,
    )
    # a CSL whose slope is unphysical is no CSL: its e_ref is not a result either
    reasons = data["not_determined"][1].astype(object)
    bad_slope = np.char.find(reasons.astype(str), "lambda = ") >= 0
    data["e_ref_determined"][1][bad_slope] = 0
    for idx in zip(*np.nonzero(bad_slope)):
        reasons[idx] = "e_ref: no CSL (its lambda is unphysical); " + reasons[idx]
    data["not_determined"] = (d, reasons.astype(str))
    ds = xr.Dataset(
        data, coords={"material": ("material", mats), "Cu": ("Cu", cus), **_corr_coords(["e_ref", "lambda", "xi"])}
    )
    ds.attrs = {
        "title": "critical state lines per material and grading (Eq. 3)",
        "model": "e_c = e_ref - lambda (p'/p_at)^xi  (Li & Wang 1998; paper Eq. 3)",
        "p_at": float(p_at),
        "p_at_units": "kPa",
        "xi_mode": "fitted" if xi is None else "fixed",
        "xi_fixed_value": float("nan") if xi is None else float(xi),
        "errors": ("absolute, from sigma_e" if sigma_e is not None else "scaled by the residual scatter"),
        "sigma_e": float("nan") if sigma_e is None else float(np.mean(sigma_e)),
        "include_all": int(include_all),
        **attrs,
    }
    return FitResult(schema.apply_group_cf(ds, "fit_csl"), res_all)


# =============================================================================================
# Eq. 4 over gradings
# =============================================================================================
def _model_grading():
    def law(cu, a, b, c):
        return grading_law(cu, a, b, c)

    return lmfit.Model(law, independent_vars=["cu"])


def _linear_ab(cu, y, c, w):
    """Weighted least squares of y = a + b exp(-c Cu) for each c of an array (normal equations, batched).

    Returns arrays a, b and the weighted sum of squared residuals, one entry per c.
    """
    c = np.atleast_1d(np.asarray(c, float))
    X = np.exp(-c[:, None] * cu[None, :]) * w[None, :]  # (nc, n)
    one = np.broadcast_to(w, X.shape)
    A = np.stack([one, X], axis=-1)  # (nc, n, 2)
    yw = y * w
    ata = np.einsum("knp,knq->kpq", A, A)
    aty = np.einsum("knp,n->kp", A, yw)
    sol = np.linalg.solve(ata + 1e-300 * np.eye(2), aty[..., None])[..., 0]
    r = yw[None, :] - np.einsum("knp,kp->kn", A, sol)
    return sol[:, 0], sol[:, 1], np.einsum("kn,kn->k", r, r)


def fit_grading_law_arrays(cu, y, sigma=None, *, absolute_sigma=True, label="Eq. 4"):
    """lmfit fit of Eq. 4, y = a + b exp(-c Cu), started from a grid search over c.

    ``sigma``: standard errors of y (the stage-one fits) used as weights 1/sigma; with
    ``absolute_sigma`` (default) they are taken as absolute (errors not rescaled by the scatter; the
    only error estimate at zero degrees of freedom).  Needs >= 3 distinct Cu; with exactly 3 the curve
    passes through the points (nfree = 0) and a :class:`UserWarning` says so.
    """
    cu = np.asarray(cu, float)
    y = np.asarray(y, float)
    ncu = np.unique(np.round(cu, 9)).size
    _require(
        bool(ncu >= 2),
        f"{label}: one grading only (Cu = {cu[0]:g}); Eq. 4 a + b exp(-c Cu) needs at least 3 distinct Cu",
    )
    _require(
        bool(ncu >= 3),
        f"{label}: {ncu} distinct Cu ({', '.join(f'{x:g}' for x in np.unique(cu))}); "
        "Eq. 4 a + b exp(-c Cu) has 3 parameters and needs at least 3 distinct Cu",
    )
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        _require(
            bool(np.all(np.isfinite(sigma) & (sigma > 0))),
            f"{label}: stage-one standard errors must be finite and positive to weight Eq. 4 "
            f"(got {sigma}); refit stage one with a spare point or sigma_e, or pass weighted=False",
        )
        w = 1.0 / sigma
    else:
        w = np.ones_like(y)
    if ncu == 3 and not (sigma is not None and absolute_sigma):
        raise FitError(
            f"{label}: exactly 3 distinct Cu for 3 parameters (zero degrees of freedom) and no "
            "absolute errors: the standard errors cannot be estimated"
        )
    grid = np.geomspace(1e-3, 20.0, 120)
    a0, b0, ssr = _linear_ab(cu, y, grid, w)
    k = int(np.nanargmin(ssr))
    model = _model_grading()
    params = model.make_params(a=a0[k], b=b0[k], c=grid[k])
    kw = dict(weights=w, scale_covar=not (sigma is not None and absolute_sigma))
    res = model.fit(y, params, cu=cu, **kw)
    try:
        _check_covar(res, label)
    except FitError as exc:
        raise FitError(
            f"{exc}; Eq. 4 is not determined by these points (best c = {res.params['c'].value:.3g}, "
            f"b = {res.params['b'].value:.3g}: the curve tends to a step through single points)"
        ) from None
    if res.nfree == 0:
        warnings.warn(
            f"{label}: zero degrees of freedom (3 gradings, 3 parameters): the curve passes through "
            "every point; standard errors come from the stage-one errors only and the goodness of "
            "fit cannot be judged",
            UserWarning,
            stacklevel=3,
        )
    return res


def pooled_stage_one_errors(stderr, redchi, chisqr, nfree):
    r"""Stage-one (Eq. 3) standard errors rescaled to the residual variance pooled over the gradings.

    Each grading's scatter-scaled error is :math:`s_k = u_k \sqrt{\chi^2_k/\nu_k}`, with :math:`u_k` the
    error at unit variance (fixed by the pressures tested) and :math:`\chi^2_k/\nu_k` that grading's
    residual variance.  With 3-4 pressures per grading :math:`\nu_k` = 1-2, so each variance is a
    chi-square variable of 1-2 degrees of freedom: taken as absolute weights of Eq. 4 they give the
    gradings that happened to scatter least a weight they do not deserve and understate the Eq. 4 errors
    (about 40 % with 4 pressures, tests/test_csl_fits.py).  The measurement error of e_cs is the same
    for every grading of one programme, so its variance is estimated once from all of them,
    :math:`\hat\sigma^2 = \sum_k \chi^2_k / \sum_k \nu_k`, and :math:`s_k = u_k \hat\sigma`.

    Parameters: stderr, redchi, chisqr [1, e^2], nfree (per grading; NaN / 0 where a grading was not
    fitted).  Returns (rescaled stderr, pooled sigma_e [1], pooled degrees of freedom).
    """
    stderr, redchi, chisqr = (np.asarray(a, float) for a in (stderr, redchi, chisqr))
    nfree = np.asarray(nfree, float)
    ok = np.isfinite(stderr) & np.isfinite(redchi) & (redchi > 0) & (nfree > 0) & np.isfinite(chisqr)
    dof = float(nfree[ok].sum())
    if not ok.any() or dof <= 0:
        return stderr, np.nan, 0
    s2 = float(chisqr[ok].sum() / dof)
    out = np.where(ok, stderr * np.sqrt(s2 / np.where(ok, redchi, 1.0)), stderr)
    return out, float(np.sqrt(s2)), int(dof)


def fit_grading_law(csl, *, weighted: bool = True, absolute_sigma: bool = True, pool: bool = True) -> FitResult:
    """Eq. 4 across gradings, per material: e_ref(Cu) = a_e + b_e exp(-c_e Cu) (4a) and
    lambda(Cu) = a_lambda + b_lambda exp(-c_lambda Cu) (4b) -- the paper's second stage.

    Parameters
    ----------
    csl : FitResult or Dataset of :func:`fit_csl`
    weighted : bool
        Weight each grading by 1/stderr of its stage-one value (default); ``False``: unweighted,
        standard errors from the scatter.
    absolute_sigma : bool
        Take the stage-one errors as absolute (default; the errors then propagate the stage-one
        uncertainty and exist even at zero degrees of freedom) or as relative weights only.
    pool : bool
        When the stage-one errors were scaled by each grading's own scatter (no ``sigma_e``), rescale
        them to the residual variance pooled over the material's gradings first
        (:func:`pooled_stage_one_errors`; default).  ``False`` keeps each grading's own (noisy) error.

    Returns
    -------
    FitResult
        Dataset on ``material``: ``a_e .. c_lambda`` and ``_stderr``, ``xi`` (the stage-one exponent,
        averaged over the gradings when it was fitted); statistics on ``(material, law)``;
        ``correlation`` on ``(material, law, param, param_b)`` with param = a, b, c; ``Cu_min, Cu_max``.
    """
    ds = _as_dataset(csl)
    for v in ("e_ref", "lambda", "e_ref_stderr", "lambda_stderr"):
        if v not in ds.variables:
            raise FitError(f"fit_grading_law: input lacks '{v}' (expected the result of fit_csl)")
    mats = [str(m) for m in ds["material"].values]
    laws = ["e_ref", "lambda"]
    table = _LawTable(len(mats))
    res_all, attrs = {}, {}
    scatter_scaled = str(ds.attrs.get("errors", "")).startswith("scaled")
    do_pool = weighted and absolute_sigma and pool and scatter_scaled and "chisqr" in ds and "nfree" in ds
    for i, m in enumerate(mats):
        sub = ds.sel(material=m)
        cu = _grading_cu(sub, m)
        for k, law in enumerate(laws):
            label = f"fit_grading_law, material '{m}', {law}(Cu)"
            y, s, ok = _stage_one_values(sub, law, label, table if do_pool else None, i)
            res = fit_grading_law_arrays(
                cu[ok], y[ok], s[ok] if weighted else None, absolute_sigma=absolute_sigma, label=label
            )
            res_all[(m, law)] = res
            table.record(i, k, law, res, cu[ok])
            attrs[_attr_key(m, law)] = res.fit_report()
        table.xi[i] = float(np.nanmean(np.asarray(sub["xi"].values, float)))
    data = table.variables(ds, mats, do_pool)
    all_names = [n for ps in GRADING_LAW_OF.values() for n in ps]
    ds_out = xr.Dataset(data, coords={"material": ("material", mats), "law": ("law", laws), **_corr_coords(all_names)})
    ds_out.attrs = {**_grading_law_attrs(ds, weighted, absolute_sigma, do_pool, scatter_scaled), **attrs}
    if (table.NI["nfree"] == 0).any():
        ds_out.attrs["warning"] = (
            "zero degrees of freedom for some grading law (exactly 3 gradings): the curve "
            "passes through the points; errors are the propagated stage-one errors"
        )
    return FitResult(schema.apply_group_cf(ds_out, "fit_grading_law"), res_all)


def _grading_cu(sub: xr.Dataset, m: str) -> np.ndarray:
    """The Cu [1] of the gradings of material ``m`` in a :func:`fit_csl` dataset; raises :class:`FitError`
    when a fitted grading's Cu is unknown (Eq. 4 relates the CSL to the grading)."""
    cu = np.asarray(sub["Cu"].values, float)
    fitted = np.isfinite(np.asarray(sub["e_ref"].values, float))
    if np.isnan(cu[fitted]).any():
        raise FitError(
            f"fit_grading_law, material '{m}': Cu unknown (NaN) for a fitted grading; Eq. 4 relates "
            "the CSL to the grading and needs each test's Cu"
        )
    return cu


def _stage_one_values(sub: xr.Dataset, law: str, label: str, pooled, i: int):
    """(values, standard errors, fitted mask) of the stage-one parameter ``law`` over the gradings of one
    material.  With ``pooled`` (the :class:`_LawTable`) the errors are rescaled to the pooled residual
    variance (:func:`pooled_stage_one_errors`; its sigma and degrees of freedom go to row ``i``).  Raises
    :class:`FitError` for fewer than 2 fitted gradings."""
    y = np.asarray(sub[law].values, float)
    s = np.asarray(sub[law + "_stderr"].values, float)
    if pooled is not None:
        s, pooled.sig_pool[i], pooled.dof_pool[i] = pooled_stage_one_errors(
            s, sub["redchi"].values, sub["chisqr"].values, sub["nfree"].values
        )
    ok = np.isfinite(y)
    _require(ok.sum() >= 1, f"{label}: no fitted grading")
    if ok.sum() == 1:
        cu = np.asarray(sub["Cu"].values, float)
        raise FitError(
            f"{label}: one grading only (Cu = {cu[ok][0]:g}); Eq. 4 a + b exp(-c Cu) needs at least 3 distinct Cu"
        )
    return y, s, ok


def _grading_law_attrs(ds: xr.Dataset, weighted: bool, absolute_sigma: bool, do_pool: bool, scatter_scaled: bool):
    """The global attributes of a :func:`fit_grading_law` dataset: model, weights, errors, p_at [kPa]."""
    if do_pool:
        stage_one = "rescaled to the residual variance pooled over the gradings"
    else:
        stage_one = "absolute, from sigma_e" if not scatter_scaled else "each grading's own scatter"
    return {
        "title": "grading laws of the CSL parameters (Eq. 4), two-stage route",
        "model": "e_ref = a_e + b_e exp(-c_e Cu) (4a); lambda = a_lambda + b_lambda exp(-c_lambda Cu) (4b)",
        "weights": ("1/stderr of the stage-one fits" if weighted else "none"),
        "errors": (
            "absolute (stage-one errors propagated)"
            if (weighted and absolute_sigma)
            else "scaled by the residual scatter"
        ),
        "stage_one_errors": stage_one,
        "p_at": float(ds.attrs.get("p_at", P_AT)),
        "p_at_units": "kPa",
        "xi_mode": str(ds.attrs.get("xi_mode", "fixed")),
    }


class _LawTable:
    """The arrays of :func:`fit_grading_law`'s output (one row per material), filled law by law."""

    def __init__(self, n: int):
        self.P = {name: np.full(n, np.nan) for ps in GRADING_LAW_OF.values() for name in ps}
        self.PE = {name: np.full(n, np.nan) for name in self.P}
        self.S = {k: np.full((n, 2), np.nan) for k in ("chisqr", "redchi", "aic", "bic")}
        self.NI = {k: np.zeros((n, 2), np.int64) for k in ("n_points", "nfree")}
        # one correlation layout for every fit: (material, param, param_b) over the parameters as named in
        # the dataset; the two laws are fitted separately, so their cross terms are NaN
        self.corr = np.full((n, 6, 6), np.nan)
        self.xi = np.full(n, np.nan)
        self.cu_min = np.full(n, np.nan)
        self.cu_max = np.full(n, np.nan)
        self.sig_pool = np.full(n, np.nan)
        self.dof_pool = np.zeros(n, np.int64)

    def record(self, i: int, k: int, law: str, res, cu: np.ndarray) -> None:
        """The law ``law`` (the k-th) of material i: its a, b, c, errors, correlations and statistics."""
        val, err, c = _param_values(res, ["a", "b", "c"])
        for n, v, e in zip(GRADING_LAW_OF[law], val, err):
            self.P[n][i], self.PE[n][i] = v, e
        self.corr[i, 3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = c
        st = _stats(res)
        for key in self.S:
            self.S[key][i, k] = st[key]
        self.NI["n_points"][i, k], self.NI["nfree"][i, k] = st["n_points"], st["nfree"]
        self.cu_min[i], self.cu_max[i] = np.nanmin(cu), np.nanmax(cu)

    def variables(self, ds: xr.Dataset, mats: list[str], do_pool: bool) -> dict:
        """The output's variables, with the determined / not-determined flags."""
        d = ("material",)
        data: dict = {}
        for n in self.P:
            data[n] = (d, self.P[n])
            data[n + "_stderr"] = (d, self.PE[n])
        data["xi"] = (d, self.xi)
        _determination(data, [n for ps in GRADING_LAW_OF.values() for n in ps], d, self.P, self.PE)
        if do_pool:
            data["sigma_e_pooled"] = (d, self.sig_pool)
            data["pooled_nfree"] = (d, self.dof_pool)
        data["Cu_min"] = (d, self.cu_min)
        data["Cu_max"] = (d, self.cu_max)
        for st in _STATS:
            data[st] = (d + ("law",), self.NI[st] if st in self.NI else self.S[st])
        data["correlation"] = (d + ("param", "param_b"), self.corr)
        for v in ("p_min", "p_max"):
            if v in ds.variables:
                fn = np.nanmin if v == "p_min" else np.nanmax
                data[v] = (d, np.array([fn(np.asarray(ds[v].sel(material=m).values, float)) for m in mats]))
        return data


# =============================================================================================
# joint fit: Eqs. 3 + 4 on all critical states of a material
# =============================================================================================
def csl_joint_model(p, cu, a_e, b_e, c_e, a_lambda, b_lambda, c_lambda, xi=XI_PAPER, p_at=P_AT):
    r"""Critical void ratio of Eq. 3 with e_ref and lambda from Eq. 4:

    .. math:: e_c = [a_e + b_e e^{-c_e C_u}] - [a_\lambda + b_\lambda e^{-c_\lambda C_u}] (p'/p_{at})^\xi
    """
    return critical_void_ratio(
        p, grading_law(cu, a_e, b_e, c_e), grading_law(cu, a_lambda, b_lambda, c_lambda), xi, p_at
    )


#: points per block of the starting-value search of the joint fit (its memory is O(block), not O(n))
_JOINT_BLOCK = 2048


def _joint_init(p, cu, e, xi, p_at):
    """Starting values of the joint fit: a grid over (c_e, c_lambda) with the four linear parameters by
    least squares.

    For grid point (c_e, c_lambda) = (g_i, g_j) the model is linear in (a_e, b_e, a_lambda, b_lambda) with
    design row [1, E_i, -x, -x E_j] (E_i = exp(-g_i Cu), x = (p'/p_at)^xi).  Its normal equations are
    assembled from sums over the points (sum of E_i, of x E_i E_j, ...), accumulated block by block,
    and the residual sum of squares of each grid point is summed block by block from the residuals
    themselves (not from the normal equations, which would lose it to cancellation): the memory is
    O(grid x block) whatever the number of points.
    """
    p, cu, e = (np.asarray(a, float).ravel() for a in (p, cu, e))
    grid = np.geomspace(1e-2, 10.0, 28)
    ng = grid.size
    n = p.size
    S = {k: np.zeros(ng) for k in ("E", "EE", "xE", "xxE", "xxEE", "Ee", "xEe")}
    xEE = np.zeros((ng, ng))
    s0 = float(n)
    sx = sxx = se_ = sxe = 0.0
    for a in range(0, n, _JOINT_BLOCK):
        sl = slice(a, min(n, a + _JOINT_BLOCK))
        x = (p[sl] / p_at) ** xi
        eb, cb = e[sl], cu[sl]
        E = np.exp(-grid[:, None] * cb[None, :])  # (ng, block)
        sx += x.sum()
        sxx += (x * x).sum()
        se_ += eb.sum()
        sxe += (x * eb).sum()
        S["E"] += E.sum(axis=1)
        S["EE"] += (E * E).sum(axis=1)
        S["xE"] += E @ x
        S["xxE"] += E @ (x * x)
        S["xxEE"] += (E * E) @ (x * x)
        S["Ee"] += E @ eb
        S["xEe"] += E @ (x * eb)
        xEE += (E * x[None, :]) @ E.T
    i, j = np.divmod(np.arange(ng * ng), ng)  # grid point k = (c_e = grid[i], c_lambda = grid[j])
    ata = np.empty((ng * ng, 4, 4))
    ata[:, 0, 0] = s0
    ata[:, 0, 1] = ata[:, 1, 0] = S["E"][i]
    ata[:, 0, 2] = ata[:, 2, 0] = -sx
    ata[:, 0, 3] = ata[:, 3, 0] = -S["xE"][j]
    ata[:, 1, 1] = S["EE"][i]
    ata[:, 1, 2] = ata[:, 2, 1] = -S["xE"][i]
    ata[:, 1, 3] = ata[:, 3, 1] = -xEE[i, j]
    ata[:, 2, 2] = sxx
    ata[:, 2, 3] = ata[:, 3, 2] = S["xxE"][j]
    ata[:, 3, 3] = S["xxEE"][j]
    aty = np.stack([np.full(ng * ng, se_), S["Ee"][i], np.full(ng * ng, -sxe), -S["xEe"][j]], axis=1)
    ridge = 1e-12 * np.trace(ata, axis1=1, axis2=2)[:, None, None] * np.eye(4)
    sol = np.linalg.solve(ata + ridge, aty[..., None])[..., 0]
    rss = np.zeros(ng * ng)
    for a in range(0, n, _JOINT_BLOCK // 8):
        sl = slice(a, min(n, a + _JOINT_BLOCK // 8))
        x = (p[sl] / p_at) ** xi
        E = np.exp(-grid[:, None] * cu[sl][None, :])
        r = e[sl][None, :] - (
            sol[:, 0:1] + sol[:, 1:2] * E[i] - sol[:, 2:3] * x[None, :] - sol[:, 3:4] * x[None, :] * E[j]
        )
        rss += np.einsum("kn,kn->k", r, r)
    k = int(np.argmin(rss))
    s = sol[k]
    return dict(a_e=s[0], b_e=s[1], c_e=grid[i[k]], a_lambda=s[2], b_lambda=s[3], c_lambda=grid[j[k]])


def _joint_init_reference(p, cu, e, xi, p_at):
    """Plain reference of :func:`_joint_init` (tests and benchmarks): the same grid search on the full
    (784, n, 4) design array, O(grid x points) in memory (the implementation before the block sums)."""
    p, cu, e = (np.asarray(a, float).ravel() for a in (p, cu, e))
    x = (p / p_at) ** xi
    grid = np.geomspace(1e-2, 10.0, 28)
    E = np.exp(-grid[:, None] * cu[None, :])
    ng, n = E.shape
    A = np.empty((ng, ng, n, 4))
    A[..., 0] = 1.0
    A[..., 1] = E[:, None, :]
    A[..., 2] = -x
    A[..., 3] = -x * E[None, :, :]
    A = A.reshape(ng * ng, n, 4)
    ata = np.einsum("knp,knq->kpq", A, A)
    aty = np.einsum("knp,n->kp", A, e)
    ridge = 1e-12 * np.trace(ata, axis1=1, axis2=2)[:, None, None] * np.eye(4)
    sol = np.linalg.solve(ata + ridge, aty[..., None])[..., 0]
    r = e[None, :] - np.einsum("knp,kp->kn", A, sol)
    k = int(np.argmin(np.einsum("kn,kn->k", r, r)))
    i, j = divmod(k, ng)
    s = sol[k]
    return dict(a_e=s[0], b_e=s[1], c_e=grid[i], a_lambda=s[2], b_lambda=s[3], c_lambda=grid[j])


#: the lambda law of the joint fit: Eq. 4b, or lambda independent of Cu (b_lambda = 0; c_lambda, which then
#: has no effect, held at 1)
LAMBDA_LAWS = ("eq4", "constant")


def fit_csl_joint_arrays(p, cu, e, xi=XI_PAPER, *, sigma_e=None, p_at=P_AT, label="joint CSL", lambda_law: str = "eq4"):
    """lmfit fit of :func:`csl_joint_model` (six parameters, seven with ``xi=None``; two fewer with
    ``lambda_law="constant"``) to (p', Cu, e)."""
    if lambda_law not in LAMBDA_LAWS:
        raise FitError(f"{label}: lambda_law must be one of {LAMBDA_LAWS}, got {lambda_law!r}")
    p, cu, e = (np.asarray(a, float) for a in (p, cu, e))
    xi = xi_argument(xi, label)
    fit_xi = xi is None
    npar = (7 if fit_xi else 6) - (2 if lambda_law == "constant" else 0)
    ncu = np.unique(np.round(cu, 9)).size
    _require(p.size >= 2, f"{label}: a single critical state; the joint fit needs more than {npar}")
    _require(bool(np.all(p > 0)), f"{label}: non-positive p' at critical state")
    _require(ncu >= 3, f"{label}: {ncu} distinct Cu; Eq. 4 needs at least 3 distinct Cu")
    _require(
        np.unique(np.round(np.log(p), 6)).size >= 2,
        f"{label}: all critical states at p' = {p[0]:.4g} kPa; Eq. 3 cannot be fitted",
    )
    need = npar + (0 if sigma_e is not None else 1)
    _require(p.size >= need, f"{label}: {p.size} critical states for {npar} parameters; at least {need} needed")
    if fit_xi:
        xis = np.linspace(0.1, 1.6, 16)
        xi0 = min(
            xis,
            key=lambda g: float(
                np.sum((e - csl_joint_model(p, cu, xi=g, p_at=p_at, **_joint_init(p, cu, e, g, p_at))) ** 2)
            ),
        )
    else:
        xi0 = float(xi)
    init = _joint_init(p, cu, e, xi0, p_at)

    def f(p, cu, a_e, b_e, c_e, a_lambda, b_lambda, c_lambda, xi):
        return csl_joint_model(p, cu, a_e, b_e, c_e, a_lambda, b_lambda, c_lambda, xi, p_at)

    model = lmfit.Model(f, independent_vars=["p", "cu"])
    params = model.make_params(**init, xi=xi0)
    params["xi"].vary = fit_xi
    if fit_xi:
        params["xi"].min = 1e-3
    if lambda_law == "constant":
        params["b_lambda"].set(value=0.0, vary=False)
        params["c_lambda"].set(value=1.0, vary=False)
    res = model.fit(e, params, p=p, cu=cu, **known_error_options(sigma_e, p.shape, label, check=False))
    _check_covar(res, label)
    return res


def fit_csl_joint(
    cs, xi=XI_PAPER, *, include_all: bool = False, sigma_e=None, p_at: float = P_AT, lambda_law: str = "eq4"
) -> FitResult:
    """Eqs. 3 and 4 fitted at once to all critical states of each material (six parameters
    ``a_e, b_e, c_e, a_lambda, b_lambda, c_lambda``; ``xi`` fixed, or fitted with ``xi=None``).

    ``lambda_law="constant"``: lambda independent of Cu (Eq. 4b with b_lambda = 0, so
    lambda = a_lambda; c_lambda held at 1, where it has no effect), the nested model for gradings
    that fix e_ref(Cu) but not the Cu dependence of the CSL's slope.  b_lambda and c_lambda are then
    held, with NaN standard errors (attribute ``lambda_law``).

    Needs at least 3 distinct Cu, a range of pressures and more points than parameters (or
    ``sigma_e``).  Returns a :class:`FitResult` whose dataset is on ``material`` (parameters and
    ``_stderr``, ``xi``, statistics, ``correlation`` on (material, param, param_b), the data range
    ``p_min, p_max, Cu_min, Cu_max``).
    """
    xi = xi_argument(xi, "fit_csl_joint")
    cs = _select_cs(cs, include_all, ("p_cs", "e_cs"), "fit_csl_joint")
    mats = _materials(cs)
    names = list(GRADING_PARAMS) + ["xi"]
    rows, res_all, attrs = [], {}, {}
    for m in mats:
        p, e, cu = _joint_points(cs, m)
        res = fit_csl_joint_arrays(
            p, cu, e, xi, sigma_e=sigma_e, p_at=p_at, label=f"fit_csl_joint, material '{m}'", lambda_law=lambda_law
        )
        res_all[(m,)] = res
        rows.append(_joint_row(res, names, p, cu))
        attrs[_attr_key(m)] = res.fit_report()
    d = ("material",)
    data = _joint_variables(rows, names, d)
    flagged = list(GRADING_PARAMS) + (["xi"] if xi is None else [])
    held = ("b_lambda", "c_lambda") if lambda_law == "constant" else ()
    bounded = {n: np.array([r["bounded"].get(n, "") for r in rows], dtype=object) for n in flagged}
    _xi_takes_the_line(
        bounded,
        [n for n in GRADING_PARAMS if n not in held],
        " (the e_ref and lambda laws trade off along semi-log lines)",
    )
    _determination(
        data,
        flagged,
        d,
        {n: data[n][1] for n in flagged},
        {n: data[n + "_stderr"][1] for n in flagged},
        fixed=held,
        bounded=bounded,
    )
    ds = xr.Dataset(data, coords={"material": ("material", mats), **_corr_coords(names)})
    ds.attrs = {**_joint_attrs(xi, sigma_e, p_at, include_all, lambda_law), **attrs}
    return FitResult(schema.apply_group_cf(ds, "fit_csl_joint"), res_all)


def _joint_points(cs: xr.Dataset, m: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p'_cs [kPa], e_cs [1], Cu [1]) of the critical states of material ``m``; raises :class:`FitError`
    when a Cu is unknown (Eq. 4 needs each test's grading)."""
    sel = cs["material"].values.astype(str) == m
    p = np.asarray(cs["p_cs"].values, float)[sel]
    e = np.asarray(cs["e_cs"].values, float)[sel]
    cu = np.asarray(cs["Cu"].values, float)[sel]
    if np.isnan(cu).any():
        raise FitError(
            f"fit_csl_joint, material '{m}': Cu unknown (NaN) for {int(np.isnan(cu).sum())} critical "
            "state(s); Eq. 4 relates the CSL to the grading and needs each test's Cu"
        )
    return p, e, cu


def _joint_row(res, names: list[str], p: np.ndarray, cu: np.ndarray) -> dict:
    """One material's row of the joint fit: values, errors, correlations, the data range (p' [kPa], Cu),
    the parameters on their bounds and the fit statistics."""
    val, err, c = _param_values(res, names)
    return dict(
        val=val,
        err=err,
        corr=c,
        rng=(p.min(), p.max(), cu.min(), cu.max()),
        bounded=_bound_reasons(res, names),
        **_stats(res),
    )


def _joint_variables(rows: list[dict], names: list[str], d: tuple[str, ...]) -> dict:
    """The variables of the joint fit's dataset on ``material`` from its rows (:func:`_joint_row`)."""
    data: dict = {}
    for k, n in enumerate(names):
        data[n] = (d, np.array([r["val"][k] for r in rows]))
        data[n + "_stderr"] = (d, np.array([r["err"][k] for r in rows]))
    for k, v in enumerate(("p_min", "p_max", "Cu_min", "Cu_max")):
        data[v] = (d, np.array([r["rng"][k] for r in rows]))
    for st in _STATS:
        dtype = np.int64 if st in ("n_points", "nfree") else float
        data[st] = (d, np.array([r[st] for r in rows], dtype=dtype))
    data["correlation"] = (d + ("param", "param_b"), np.array([r["corr"] for r in rows]))
    return data


def _joint_attrs(xi, sigma_e, p_at: float, include_all: bool, lambda_law: str) -> dict:
    """The global attributes of a :func:`fit_csl_joint` dataset: model, lambda law, p_at [kPa], errors."""
    constant = lambda_law == "constant"
    return {
        "title": "critical state lines with their grading law, joint fit (Eqs. 3 and 4)"
        + (", lambda independent of Cu" if constant else ""),
        "lambda_law": "Eq. 4b" if lambda_law == "eq4" else "constant: b_lambda = 0 (c_lambda held at 1, no effect)",
        "model": "e_c = [a_e + b_e exp(-c_e Cu)] - [a_lambda + b_lambda exp(-c_lambda Cu)] (p'/p_at)^xi",
        "p_at": float(p_at),
        "p_at_units": "kPa",
        "xi_mode": "fitted" if xi is None else "fixed",
        "errors": ("absolute, from sigma_e" if sigma_e is not None else "scaled by the residual scatter"),
        "include_all": int(include_all),
    }


def _joint_void_ratio(p, cu, law: np.ndarray, xi: float, p_at: float):
    """:func:`csl_joint_model` at p' [kPa] and Cu [1] with the six parameters of the grading law ``law``
    (in the order of :data:`GRADING_PARAMS`)."""
    a_e, b_e, c_e, a_lambda, b_lambda, c_lambda = (float(v) for v in law)
    return csl_joint_model(p, cu, a_e, b_e, c_e, a_lambda, b_lambda, c_lambda, xi=xi, p_at=p_at)


def compare_csl_routes(two_stage, joint, *, n_grid: int = 60) -> xr.Dataset:
    """Side-by-side parameters of the two-stage route (:func:`fit_grading_law`) and the joint fit
    (:func:`fit_csl_joint`), per material, and the difference in e_c over the data range.

    Returns a Dataset on ``(material, param)``: ``two_stage``, ``two_stage_stderr``, ``joint``,
    ``joint_stderr``, ``difference`` (joint - two-stage), ``difference_sigma`` (difference over the
    combined standard error); on ``material``: ``e_c_max_abs_difference`` and ``e_c_rms_difference``
    over p' in [p_min, p_max] (log-spaced) and Cu in [Cu_min, Cu_max] of the joint fit's data.
    """
    a, b = _as_dataset(two_stage), _as_dataset(joint)
    mats = [str(m) for m in b["material"].values if str(m) in set(map(str, a["material"].values))]
    _require(bool(mats), "compare_csl_routes: no material in both fits")
    names = list(GRADING_PARAMS)
    shape = (len(mats), len(names))
    A, AE, B, BE = (np.full(shape, np.nan) for _ in range(4))
    dmax = np.full(len(mats), np.nan)
    drms = np.full(len(mats), np.nan)
    p_at_a = float(a.attrs.get("p_at", P_AT))
    p_at_b = float(b.attrs.get("p_at", P_AT))
    for i, m in enumerate(mats):
        sa, sb = a.sel(material=m), b.sel(material=m)
        for k, n in enumerate(names):
            A[i, k], AE[i, k] = float(sa[n]), float(sa[n + "_stderr"])
            B[i, k], BE[i, k] = float(sb[n]), float(sb[n + "_stderr"])
        pp = np.geomspace(float(sb["p_min"]), float(sb["p_max"]), n_grid)
        cc = np.linspace(float(sb["Cu_min"]), float(sb["Cu_max"]), n_grid)
        P, C = np.meshgrid(pp, cc)
        xi_a = float(sa["xi"]) if "xi" in sa else XI_PAPER
        ea = _joint_void_ratio(P, C, A[i], xi_a, p_at_a)
        eb = _joint_void_ratio(P, C, B[i], float(sb["xi"]), p_at_b)
        dmax[i] = float(np.max(np.abs(eb - ea)))
        drms[i] = float(np.sqrt(np.mean((eb - ea) ** 2)))
    d2 = ("material", "param")
    out = xr.Dataset(
        {
            "two_stage": (d2, A),
            "two_stage_stderr": (d2, AE),
            "joint": (d2, B),
            "joint_stderr": (d2, BE),
            "difference": (d2, B - A),
            "difference_sigma": (d2, (B - A) / np.sqrt(AE**2 + BE**2)),
            "e_c_max_abs_difference": (("material",), dmax),
            "e_c_rms_difference": (("material",), drms),
        },
        coords={"material": ("material", mats), "param": ("param", names)},
    )
    out.attrs = {"title": "two-stage versus joint CSL fit"}
    return schema.apply_group_cf(out, "fit_csl_comparison")


# =============================================================================================
# all CSL fits of a programme (what `triaxds fit-csl` runs)
# =============================================================================================
@dataclass
class CSLFits(Result):
    """M, Eq. 3 per grading and, where the gradings determine it, Eq. 4 (:func:`fit_csl_all`).

    ``law``, ``joint`` and ``comparison`` are None when Eq. 4 could not be fitted; ``notes`` then says
    why (keys ``"csl"``, ``"grading_law"``, ``"csl_joint"``).  :meth:`groups` gives the archive groups, the notes
    recorded in the attributes of ``/fits/csl`` (``grading_law``, ``csl_joint``).  As a
    :class:`~triaxds.results.Result`: ``.dataset`` is the Eq. 3 fit with the notes, ``.lmfit`` every fit's
    lmfit results (keys prefixed ``"M"``, ``"csl"``, ``"grading_law"``, ``"csl_joint"``), :meth:`to_archive`
    writes every group.
    """

    M: FitResult
    csl: FitResult
    law: FitResult | None = None
    joint: FitResult | None = None
    comparison: xr.Dataset | None = None
    notes: dict = field(default_factory=dict)

    def groups(self) -> dict:
        """The archive groups of the fits (paths of :data:`CSL_FIT_GROUPS`; Eq. 4 and its comparison only
        where determined)."""
        csl = self.csl.dataset.copy()
        for k, v in self.notes.items():
            csl.attrs[k] = v
        out = {"fits/M": self.M.dataset, "fits/csl": csl}
        if self.law is not None:
            out["fits/grading_law"] = self.law.dataset
        if self.joint is not None:
            out["fits/csl_joint"] = self.joint.dataset
        if self.comparison is not None:
            out["fits/csl_comparison"] = self.comparison
        return out

    def table(self) -> str:
        """:func:`parameter_table` of the fits, with the notes where Eq. 4 is missing."""
        return parameter_table(self.M, self.csl, self.law, self.joint, notes=self.notes)

    @property
    def dataset(self) -> xr.Dataset:  # type: ignore[override]
        return self.groups()["fits/csl"]

    @property
    def lmfit(self) -> dict:  # type: ignore[override]
        out = {}
        for key, fit in (("M", self.M), ("csl", self.csl), ("grading_law", self.law), ("csl_joint", self.joint)):
            if fit is not None:
                out.update({(key, *k): v for k, v in fit.lmfit.items()})
        return out

    def to_archive(self, path, group: str | None = None, *, force: bool = False):
        """Write every group of :meth:`groups` (under ``group``, default the archive root; ``force``: replace
        groups of another kind, as :meth:`Result.to_archive`)."""
        base = (group or "").strip("/")
        return to_archive({(f"{base}/{k}" if base else k): v for k, v in self.groups().items()}, path, force=force)

    def _summary_rows(self):
        rows = []
        for fit in (self.M, self.csl, self.law, self.joint):
            if fit is not None:
                rows += estimate_rows(fit.dataset)
        return rows + [(f"note: {k}", v, "", "") for k, v in self.notes.items()]


#: the archive groups :meth:`CSLFits.groups` writes (``triaxds fit-csl`` replaces them all at once)
CSL_FIT_GROUPS = ("fits/M", "fits/csl", "fits/grading_law", "fits/csl_joint", "fits/csl_comparison")


def fit_csl_all(cs, xi=XI_PAPER, *, include_all: bool = False, sigma_e=None, p_at: float = P_AT) -> CSLFits:
    """Fit M and Eq. 3 per grading, and Eq. 4 (two-stage and joint) where the gradings determine it.

    A material with one grading (or two, or an unknown Cu) gets M and its CSL (Eq. 3); Eq. 4 is then
    *not determined* and ``notes`` says why -- not an error.  Gradings whose Eq. 3 cannot be fitted are
    left out with their message in ``fit_message`` (:func:`fit_csl` with ``errors="flag"``); when none can
    be (e.g. every critical state at one pressure), ``notes["csl"]`` says so.  A fit whose parameters the
    data do not determine (:func:`not_determined`) is kept, flagged, and named in ``notes``.  M that
    cannot be fitted (fewer than two critical states) raises :class:`FitError`.  ``xi``: the exponent of
    Eq. 3, a number (held; the paper's 0.9) or ``None`` / ``"fit"`` (fitted).
    """
    xi = xi_argument(xi, "fit_csl_all")
    m = fit_M(cs, include_all=include_all)
    csl = fit_csl(cs, xi=xi, include_all=include_all, sigma_e=sigma_e, p_at=p_at, errors="flag")
    c = csl.dataset
    out = CSLFits(M=m, csl=csl)
    bad = [str(x) for x in np.ravel(m.dataset["not_determined"].values) if str(x)]
    if bad:
        out.notes["M"] = "fitted, but not determined by these tests: " + "; ".join(bad)
    if not np.isfinite(c["e_ref"].values).any():
        msgs = sorted({str(x) for x in np.ravel(c["fit_message"].values) if str(x) not in ("", "no critical state")})
        out.notes["csl"] = "not determined: " + "; ".join(msgs)
        out.notes["grading_law"] = "not determined: no CSL per grading (Eq. 3)"
        out.notes["csl_joint"] = "not determined: no CSL per grading (Eq. 3)"
        return out
    bad = [str(x) for x in np.ravel(c["not_determined"].values) if str(x)]
    if bad:
        out.notes["csl"] = "fitted, but not determined by these critical states: " + "; ".join(bad)
    try:
        out.law = fit_grading_law(csl)
    except FitError as exc:
        out.notes["grading_law"] = f"not determined: {exc}"
    else:
        bad = [str(x) for x in np.ravel(out.law.dataset["not_determined"].values) if str(x)]
        if bad:
            out.notes["grading_law"] = "fitted, but not determined by these gradings: " + "; ".join(bad)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            out.joint = fit_csl_joint(cs, xi=xi, include_all=include_all, sigma_e=sigma_e, p_at=p_at)
    except FitError as exc:
        out.notes["csl_joint"] = f"not determined: {exc}"
    if out.law is not None and out.joint is not None:
        out.comparison = compare_csl_routes(out.law, out.joint)
    return out


# =============================================================================================
# tables and command line
# =============================================================================================
def critical_state_table(cs: xr.Dataset) -> str:
    """Plain-text table of a critical-state dataset (one line per test).

    Columns: ``test_id``, material, Cu [-], confinement [kPa], ``q_cs`` and ``p_cs`` [kPa], ``e_cs`` [-],
    ``eta_cs = q_cs / p_cs`` [-], at critical state (yes/no) and the reason.  Each column is read once as
    an array (a selection per row cost 6-7 s at 10,000 tests, the text from the arrays 0.07 s).
    """
    cs = _as_dataset(cs)
    head = f"{'test_id':<34} {'material':<12} {'Cu':>6} {'conf':>7} {'q_cs':>9} {'p_cs':>9} {'e_cs':>7} {'eta_cs':>6}  CS  reason"
    names = (
        "test_id",
        "material",
        "Cu",
        "confinement",
        "q_cs",
        "p_cs",
        "e_cs",
        "eta_cs",
        "at_critical_state",
        "reason",
    )
    columns = [np.asarray(cs[name].values).ravel().tolist() for name in names]
    lines = [head, "-" * len(head)]
    lines += [
        f"{str(tid)[:34]:<34} {str(mat)[:12]:<12} {float(cu):6.3g} {float(conf):7.4g} {float(q):9.4g} "
        f"{float(p):9.4g} {float(e):7.4f} {float(eta):6.3f}  {'yes' if bool(ok) else 'no ':<3} {reason!s}"
        for tid, mat, cu, conf, q, p, e, eta, ok, reason in zip(*columns)
    ]
    return "\n".join(lines)


def _why(ds: xr.Dataset, name: str, **isel) -> str:
    """The not-determined reason of parameter ``name`` in a fit dataset ('' when determined)."""
    if f"{name}_determined" not in ds:
        return ""
    if int(ds[f"{name}_determined"].isel(**isel).values):
        return ""
    reasons = str(ds["not_determined"].isel(**isel).values) if "not_determined" in ds else ""
    own = [r for r in reasons.split("; ") if r.startswith(name)]
    return own[0] if own else "not determined"


def parameter_table(m=None, csl=None, law=None, joint=None, notes: dict | None = None) -> str:
    """Plain-text table of the fitted parameters (any of the four fits may be omitted).

    A parameter that the data do not determine (:func:`not_determined`) is printed as
    ``not determined (why)``, never as a value; ``notes`` maps a fit name (``"grading_law"``) to the
    sentence printed instead of a fit that could not be made.
    """
    out = []
    if m is not None:
        out += _M_lines(_as_dataset(m))
    if csl is not None:
        out += _csl_lines(_as_dataset(csl))
    if notes and "csl" in notes:
        out.append(f"CSL per grading, Eq. 3: {notes['csl']}")
    for key, title, obj in (
        ("grading_law", "grading law, two-stage (Eq. 4)", law),
        ("csl_joint", "grading law, joint fit (Eqs. 3+4)", joint),
    ):
        if obj is not None:
            out += _grading_law_lines(_as_dataset(obj), title)
        elif notes and key in notes:
            out.append(f"{title}: {notes[key]}")
    return "\n".join(out)


def _include_all_note(fit: xr.Dataset) -> str:
    """The note of a table's title for a fit that used the tests not at critical state too ('' otherwise)."""
    if int(fit.attrs.get("include_all", 0)):
        return " -- from final-window averages, tests not at critical state included"
    return ""


def _M_lines(m: xr.Dataset) -> list[str]:
    """The lines of :func:`parameter_table` for M (and phi_cs [deg]) per material."""
    out = ["critical stress ratio (q = M p')" + _include_all_note(m)]
    for k, mat in enumerate(m["material"].values):
        s = m.isel(material=k)
        why = _why(m, "M", material=k)
        if why:
            out.append(f"  {mat!s:<14} M {format_value(0, 0, why)}   (n = {int(s.n_points)})")
        else:
            out.append(
                f"  {mat!s:<14} M = {float(s.M):.4f} +- {float(s.M_stderr):.4f}   phi_cs = "
                f"{float(s.phi_cs):.2f} +- {float(s.phi_cs_stderr):.2f} deg   (n = {int(s.n_points)})"
            )
    return out


def _csl_lines(c: xr.Dataset) -> list[str]:
    """The lines of :func:`parameter_table` for the CSL (Eq. 3) of each material and grading that was fitted."""
    out = [f"CSL per grading, Eq. 3 (xi {c.attrs.get('xi_mode', '')})" + _include_all_note(c)]
    for i, mat in enumerate(c["material"].values):
        for j, cu in enumerate(c["Cu"].values):
            s = c.isel(material=i, Cu=j)
            if not np.isfinite(float(s.e_ref)):
                continue
            parts = []
            for name, fmt in (("e_ref", ".4f"), ("lambda", ".5f"), ("xi", ".3f")):
                why = _why(c, name, material=i, Cu=j)
                txt = format_value(float(s[name]), float(s[name + "_stderr"]), why, fmt, fmt)
                parts.append(f"{name} {txt}" if why else f"{name} = {txt}")
            cu_txt = f"Cu = {float(cu):6.3g}" if np.isfinite(float(cu)) else "Cu unknown"
            out.append(f"  {mat!s:<14} {cu_txt}  " + "  ".join(parts) + f"  (n = {int(s.n_points)})")
    return out


def _grading_law_lines(g: xr.Dataset, title: str) -> list[str]:
    """The lines of :func:`parameter_table` for a grading law (Eq. 4, two-stage or joint) per material."""
    out = [title]
    for k, mat in enumerate(g["material"].values):
        s = g.isel(material=k)
        parts = []
        for n in GRADING_PARAMS:
            why = _why(g, n, material=k)
            parts.append(
                f"{n} {format_value(0, 0, why)}"
                if why
                else f"{n} = {format_value(float(s[n]), float(s[n + '_stderr']))}"
            )
        out.append(f"  {mat!s:<14} " + ", ".join(parts))
    return out


__all__ = [
    "CSL_FIT_GROUPS",
    "DEFAULT_MAX_CHANGE",
    "DEFAULT_MIN_POINTS",
    "DEFAULT_WINDOW",
    "GRADING_PARAMS",
    "LAMBDA_LAWS",
    "PHYSICAL_MIN",
    "CSLFits",
    "FitResult",
    "compare_csl_routes",
    "critical_state_table",
    "csl_joint_model",
    "extract_critical_state",
    "fit_M",
    "fit_M_arrays",
    "fit_csl",
    "fit_csl_all",
    "fit_csl_arrays",
    "fit_csl_joint",
    "fit_csl_joint_arrays",
    "fit_grading_law",
    "fit_grading_law_arrays",
    "format_value",
    "known_error_options",
    "not_determined",
    "parameter_table",
    "parameters_on_bounds",
    "pooled_stage_one_errors",
    "state_parameter",
    "stress_ratio",
    "theil_sen_slope",
    "void_ratio",
    "window_critical_state",
    "xi_argument",
]
