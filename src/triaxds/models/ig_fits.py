"""Fits of Model-Ig's critical state line (Eq. 13) and of its grading relation (Eq. 14), as in Fig. 19.

* :func:`fit_csl_ig` -- Eq. 13, ``v_cs = (v_ref - dv) + dv exp[-(p'/p_ref)^beta]``, to critical states of
  several gradings at once: ``p_ref`` (the paper's p_cs, Model-Ig's reference stress), ``beta``, ``dv``
  shared by all gradings, one ``v_ref`` per grading (Fig. 19a).  Any of ``p_ref, beta, dv`` can be held at
  a given value.
* :func:`fit_vref_ig` -- Eq. 14, ``v_ref = v0 - v_g I_g + dv``, a straight line through the fitted
  ``v_ref`` against the grading index (Fig. 19b).

Both return a :class:`triaxds.results.FitResult`: ``.dataset`` holds each estimate as a variable with
``units`` and ``long_name`` (from the registry's groups ``fit_csl_ig`` and ``fit_vref_ig``,
``data_schema/triaxds-1.1-groups.json``), its standard error as ``<name>_stderr`` (NaN for a held value or where the fit
has no degrees of freedom), and the goodness of fit in the attributes; ``.lmfit`` the lmfit result.
Least squares in specific volume v = 1 + e, by lmfit.
"""

from __future__ import annotations

import lmfit
import numpy as np
import xarray as xr

from .. import schema
from ..critical_state import not_determined, parameters_on_bounds
from ..equations import specific_volume_csl_ig
from ..exceptions import FitError
from ..grading import grading_index
from ..results import FitResult, as_dataset

# critical states of triaxds.critical_state.extract_critical_state are p_cs, e_cs (+ at_critical_state)
_P_NAMES = ("p_cs", "p", "p_crit", "p_c")
_E_NAMES = ("e_cs", "e", "e_crit", "e_c")

#: the registry's kinds of the two fits' datasets (their variables' units and long_name come from there)
CSL_KIND = "fit_csl_ig"
VREF_KIND = "fit_vref_ig"
#: the grading coordinate of the registered layout
_GRADING = "Cu"


def _registry_cf(ds: xr.Dataset, kind: str, grading: str, grading_attrs: dict | None = None) -> xr.Dataset:
    """``ds`` with the ``units`` and ``long_name`` of its variables from the registry group ``kind``
    (:func:`triaxds.schema.apply_group_cf`).  The registry holds the layout on the grading coordinate ``Cu``;
    on another grading coordinate the dataset keeps the variables and their attributes but not the kind
    (it is not that group), its coordinate getting ``grading_attrs``."""
    ds = schema.apply_group_cf(ds, kind)
    if grading != _GRADING:
        del ds.attrs[schema.KIND_ATTR]
        ds[grading].attrs = dict(grading_attrs or {})
    return ds


def _pick(ds, names, given, what):
    if given is not None:
        if given not in ds.variables:
            raise FitError(f"critical states have no variable '{given}' ({what})")
        return given
    for n in names:
        if n in ds.variables:
            return n
    raise FitError(f"critical states have no '{names[0]}' variable ({what}; looked for {list(names)})")


def _as_points(cs, grading, p_name, e_name, include_all=False):
    if isinstance(cs, xr.Dataset):
        if "material" in cs.variables and np.unique(cs["material"].values.astype(str)).size > 1:
            raise FitError(
                f"critical states of several materials {sorted(set(cs['material'].values.astype(str)))}: "
                "fit one material at a time"
            )
        if not include_all and "at_critical_state" in cs.variables:
            flag = np.asarray(cs["at_critical_state"].values).astype(bool)
            if not flag.any():
                raise FitError("no test is flagged at_critical_state (pass include_all=True to use them anyway)")
            cs = cs.isel({cs["at_critical_state"].dims[0]: np.flatnonzero(flag)})
        pn = _pick(cs, _P_NAMES, p_name, "mean effective stress at critical state")
        en = _pick(cs, _E_NAMES, e_name, "void ratio at critical state")
        if grading not in cs.variables:
            raise FitError(f"critical states have no '{grading}' coordinate (the grading of each test)")
        p, e, g = xr.broadcast(cs[pn], cs[en], cs[grading])
        p, e, g = (np.asarray(a.values, dtype=float).ravel() for a in (p, e, g))
    elif isinstance(cs, dict) or hasattr(cs, "columns"):
        try:
            p = np.asarray(cs[p_name or "p"], dtype=float).ravel()
            e = np.asarray(cs[e_name or "e"], dtype=float).ravel()
            g = np.asarray(cs[grading], dtype=float).ravel()
        except KeyError as exc:
            raise FitError(f"critical states have no column {exc}") from None
    else:
        raise FitError(f"critical states must be an xarray Dataset, a DataFrame or a dict, got {type(cs).__name__}")
    ok = np.isfinite(p) & np.isfinite(e) & np.isfinite(g)
    p, e, g = p[ok], e[ok], g[ok]
    if np.any(p <= 0):
        raise FitError("critical-state mean effective stress must be positive")
    return p, e, g


def csl_ig_residual(v, p, v_ref, dv, p_cs, beta):
    """Residual v - v_cs(p') of Eq. 13 [1]."""
    return v - specific_volume_csl_ig(p, v_ref, dv, p_cs, beta)


#: a fitted p_ref further than this factor outside the critical states' pressures is not determined by them
P_REF_REACH = 100.0


def _flag_not_determined(out: dict, res, grading: str, p) -> None:
    """``<name>_determined`` (1/0) and ``not_determined`` (the reasons) of an Eq. 13 fit, in place in ``out``:
    the rules of :func:`triaxds.critical_state.not_determined` (no standard error, one larger than the
    value), a parameter on its bound, and p_ref far outside the pressures of the critical states (below
    them by more than :data:`P_REF_REACH`, or above them by more: the CSL is then the start of Eq. 13's
    curve, along which dv and p_ref trade off, dv (p'/p_ref)^beta held)."""
    on = parameters_on_bounds(res.params)
    reasons = []
    for name in ("p_ref", "beta", "dv"):
        par = res.params[name]
        why = (
            f"{name}: ends on its {on[name]}"
            if name in on
            else not_determined(name, par.value, out[f"{name}_stderr"][1], fixed=not par.vary)
        )
        if name == "p_ref" and not why and par.vary:
            lo, hi = float(np.min(p)), float(np.max(p))
            if par.value > P_REF_REACH * hi or par.value < lo / P_REF_REACH:
                why = (
                    f"p_ref = {par.value:.3g} kPa is far outside the critical states' {lo:.3g}-{hi:.3g} kPa: "
                    "dv and p_ref trade off there (the data follow the start of Eq. 13's curve)"
                )
        out[f"{name}_determined"] = ((), np.int8(not why))
        reasons += [why] if why else []
    if reasons:  # the three set the CSL's shape together: one not determined leaves the others free
        for name in ("p_ref", "beta", "dv"):
            out[f"{name}_determined"] = ((), np.int8(0))
    out["not_determined"] = ((), "; ".join(reasons))


def fit_csl_ig(
    cs,
    *,
    grading: str = "Cu",
    p_ref: float | None = None,
    beta: float | None = None,
    dv: float | None = None,
    p_name: str | None = None,
    e_name: str | None = None,
    include_all: bool = False,
) -> FitResult:
    r"""Fit Eq. 13 to critical states of one material, several gradings (Fig. 19a).

    .. math:: v_{cs} = (v_{ref,g} - \Delta v) + \Delta v \exp[-(p'/p_{ref})^{\beta}]

    Parameters
    ----------
    cs : xarray.Dataset (or DataFrame / dict of arrays) of critical states of one material with the
        mean effective stress (``p_cs`` as :func:`triaxds.critical_state.extract_critical_state` names
        it, or ``p``) [kPa], the void ratio (``e_cs`` or ``e``) [1] and the grading coordinate
        ``grading`` (default ``"Cu"``) of each point.  Tests not flagged ``at_critical_state`` are
        left out unless ``include_all``.
    grading : name of the coordinate that distinguishes gradings; one v_ref is fitted per value.
    p_ref, beta, dv : hold that parameter at the given value instead of fitting it (p_ref [kPa]: the
        paper's p_cs).
    p_name, e_name : names of the stress and void-ratio variables (default: found by name).

    Returns
    -------
    FitResult
        ``.dataset``: ``p_ref, beta, dv`` (scalars), ``v_ref`` (dimension ``grading``), each with ``<name>_stderr``;
        ``p_ref_determined, beta_determined, dv_determined`` and ``not_determined`` (why not: no standard
        error, one above the value, a bound, or p_ref far outside the data's pressures);
        ``n_points`` per grading; attrs ``equation``, ``method``, ``chisqr``, ``redchi``, ``rmse``,
        ``nfev``, ``success``, ``held``; ``.lmfit``: ``{("Eq. 13",): MinimizerResult}``.

    Raises
    ------
    FitError
        missing variables, fewer points than free parameters, or a failed fit.
    """
    p, e, g = _as_points(cs, grading, p_name, e_name, include_all)
    v = 1.0 + e
    keys = np.unique(np.round(g, 9))
    idx = np.searchsorted(keys, np.round(g, 9))
    held = {k: val for k, val in (("p_ref", p_ref), ("beta", beta), ("dv", dv)) if val is not None}
    _check_eq13_points(p, keys.size, held)

    def residual(pars):
        vals = pars.valuesdict()
        vr = np.array([vals[f"v_ref_{k}"] for k in range(keys.size)])[idx]
        return csl_ig_residual(v, p, vr, vals["dv"], vals["p_ref"], vals["beta"])

    best = _best_of_starts(residual, v, p, idx, keys.size, held)
    out = _eq13_variables(best, keys.size, idx, grading)
    _flag_not_determined(out, best, grading, p)
    resid = residual(best.params)
    attrs = {
        "title": "Model-Ig critical state line (Eq. 13) fit",
        "equation": "v_cs = (v_ref - dv) + dv exp[-(p/p_ref)^beta]  (paper Eq. 13, where p_ref is written p_cs; "
        "Muir Wood et al. 2010)",
        "method": "lmfit leastsq on specific volume v = 1 + e, best of 9 starts",
        "chisqr": float(best.chisqr),
        "redchi": float(best.redchi) if np.isfinite(best.redchi) else np.nan,
        "rmse": float(np.sqrt(np.mean(resid**2))),
        "nfev": int(best.nfev),
        "success": int(bool(best.success)),
        "n_points": int(p.size),
        "held": ",".join(sorted(held)),
    }
    ds = xr.Dataset(out, coords={grading: (grading, keys)}, attrs=attrs)
    return FitResult(_registry_cf(ds, CSL_KIND, grading, {"units": "1", "long_name": grading}), {("Eq. 13",): best})


def _check_eq13_points(p: np.ndarray, n_gradings: int, held: dict) -> None:
    """More points than free parameters (one v_ref per grading and the shape's free ones), at three
    pressures or more unless the shape is held."""
    n_free = n_gradings + 3 - len(held)
    if p.size <= n_free:
        raise FitError(
            f"Eq. 13 fit: {p.size} critical-state points for {n_free} free parameters "
            f"({n_gradings} gradings); need more points"
        )
    if len(held) < 3 and np.unique(np.round(p, 6)).size < 3:
        raise FitError("Eq. 13 fit: critical states at fewer than three pressures cannot fix the CSL's shape")


def _best_of_starts(residual, v, p, idx, n_gradings: int, held: dict):
    """The lmfit result of least chi-square from 9 starts (beta 0.15, 0.4, 1; p_ref 0.3, 1, 3 times the
    geometric mean pressure); each v_ref starts on the CSL through its grading's lowest-stress point."""
    gm = float(np.exp(np.mean(np.log(p))))
    best = None
    for b0, pc0 in [(b0, f * gm) for b0 in (0.15, 0.4, 1.0) for f in (0.3, 1.0, 3.0)]:
        pars = lmfit.Parameters()
        pars.add("p_ref", value=held.get("p_ref", pc0), min=1e-6, vary="p_ref" not in held)
        pars.add("beta", value=held.get("beta", b0), min=1e-4, max=10.0, vary="beta" not in held)
        dv0 = held.get("dv", 0.3)
        pars.add("dv", value=dv0, min=1e-6, max=10.0, vary="dv" not in held)
        for k in range(n_gradings):
            vk = v[idx == k]
            pk = p[idx == k]
            guess = vk[np.argmin(pk)] + dv0 * (1 - np.exp(-((pk.min() / pars["p_ref"].value) ** pars["beta"].value)))
            pars.add(f"v_ref_{k}", value=float(guess))
        try:
            res = lmfit.minimize(residual, pars, method="leastsq")
        except (ValueError, FloatingPointError):
            continue
        if np.isfinite(res.chisqr) and (best is None or res.chisqr < best.chisqr):
            best = res
    if best is None or not np.isfinite(best.chisqr):
        raise FitError("Eq. 13 fit did not converge from any starting point")
    return best


def _eq13_variables(best, n_gradings: int, idx: np.ndarray, grading: str) -> dict:
    """The fit dataset's variables: p_ref, beta, dv and v_ref (per grading) with standard errors, and
    the number of points per grading, as (dims, values) (their attributes: the registry's)."""
    out: dict[str, tuple] = {}
    for name in ("p_ref", "beta", "dv"):
        par = best.params[name]
        out[name] = ((), float(par.value))
        out[f"{name}_stderr"] = ((), _stderr(par, held=not par.vary))
    vr = [best.params[f"v_ref_{k}"] for k in range(n_gradings)]
    out["v_ref"] = ((grading,), np.array([x.value for x in vr], float))
    out["v_ref_stderr"] = ((grading,), np.array([_stderr(x) for x in vr], float))
    out["n_points"] = ((grading,), np.bincount(idx, minlength=n_gradings).astype(np.int64))
    return out


def _stderr(par, *, held: bool = False) -> float:
    """The standard error of an lmfit parameter, NaN for a held one or where lmfit gives none."""
    return np.nan if held or par.stderr is None else float(par.stderr)


def _grading_index(cu) -> np.ndarray:
    """I_g of Talbot gradings, element-wise (:func:`triaxds.grading.grading_index`); a Cu that is not a
    grading's (NaN, below 1) is a :class:`FitError`."""
    cu = np.atleast_1d(np.asarray(cu, float))
    if not (np.isfinite(cu).all() and (cu >= 1.0).all()):
        raise FitError(f"Eq. 14 needs each grading's Cu (finite, >= 1), got {cu.tolist()}")
    return np.array([grading_index(cu=float(c)) for c in cu])


def fit_vref_ig(
    fit=None, *, v_ref=None, I_g=None, Cu=None, dv: float | None = None, v_ref_stderr=None, weighted: bool = False
) -> FitResult:
    r"""Fit the linear grading relation of Eq. 14 to v_ref against I_g (Fig. 19b).

    .. math:: v_{ref} = v_0 - v_g I_g + \Delta v

    Parameters
    ----------
    fit : result of :func:`fit_csl_ig` or its dataset (gives v_ref per Cu, its standard error, and dv); or give
    v_ref, I_g (or Cu, converted by :func:`triaxds.models.model_ig.grading_index`) and dv directly.
    v_ref_stderr : standard errors of v_ref (used as weights when ``weighted``).
    weighted : weight the points by 1/stderr (default False: the paper's plain line).

    Returns
    -------
    FitResult
        ``.dataset``: ``v0, v_g`` and their ``_stderr``; per grading ``I_g``, ``v_ref``, ``v_ref_line``
        (the fitted line) and ``residual``; attrs as :func:`fit_csl_ig`; ``.lmfit``:
        ``{("Eq. 14",): MinimizerResult}``.

    Raises
    ------
    FitError
        fewer than two gradings, or no dv.
    """
    grading_dim, vr, err, cu, ig, dv = _vref_points(fit, v_ref, I_g, Cu, dv, v_ref_stderr)
    if vr.shape != ig.shape:
        raise FitError(f"fit_vref_ig: {vr.size} v_ref values for {ig.size} grading indices")
    if np.unique(np.round(ig, 12)).size < 2:
        raise FitError("fit_vref_ig: the v_ref - I_g line needs at least two gradings")
    w = np.ones_like(vr)
    if weighted:
        if not np.all(np.isfinite(err) & (err > 0)):
            raise FitError("fit_vref_ig: weighted fit needs a positive standard error for every v_ref")
        w = 1.0 / err

    def residual(pars):
        return w * (vr - (pars["v0"].value - pars["v_g"].value * ig + dv))

    pars = lmfit.Parameters()
    slope, icpt = np.polyfit(ig, vr - dv, 1)
    pars.add("v0", value=float(icpt))
    pars.add("v_g", value=float(-slope))
    res = lmfit.minimize(residual, pars, method="leastsq")
    line = res.params["v0"].value - res.params["v_g"].value * ig + dv
    out: dict[str, tuple] = {}
    for name in ("v0", "v_g"):
        out[name] = ((), float(res.params[name].value))
        out[f"{name}_stderr"] = ((), _stderr(res.params[name]))
    out["dv"] = ((), float(dv))
    out["I_g"] = ((grading_dim,), ig)
    out["v_ref"] = ((grading_dim,), vr)
    out["v_ref_line"] = ((grading_dim,), line)
    out["residual"] = ((grading_dim,), vr - line)
    attrs = {
        "title": "Model-Ig grading relation (Eq. 14) fit",
        "equation": "v_ref = v0 - v_g I_g + dv  (paper Eq. 14)",
        "method": "lmfit leastsq" + (", weights 1/stderr(v_ref)" if weighted else ", unweighted"),
        "chisqr": float(res.chisqr),
        "rmse": float(np.sqrt(np.mean((vr - line) ** 2))),
        "nfev": int(res.nfev),
        "success": int(bool(res.success)),
        "n_points": int(vr.size),
    }
    ds = xr.Dataset(out, coords={grading_dim: (grading_dim, cu)}, attrs=attrs)
    # the coordinate holds each grading's Cu, whatever its name
    cu_attrs = {k: schema.group_variables(VREF_KIND)[_GRADING][k] for k in ("units", "long_name")}
    return FitResult(_registry_cf(ds, VREF_KIND, grading_dim, cu_attrs), {("Eq. 14",): res})


def _vref_points(
    fit, v_ref, I_g, Cu, dv, v_ref_stderr
) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The points of an Eq. 14 fit: (grading dimension, v_ref, its standard errors, Cu, I_g [all 1], dv [1]), from
    a :func:`fit_csl_ig` result (on its grading dimension; ``I_g``, ``dv`` given override its own) or from
    the arrays given (on ``grading``); a FitError when the points or dv are missing."""
    if fit is not None:
        fit = as_dataset(fit)
        if "v_ref" not in fit:
            raise FitError("fit_vref_ig: the fit has no 'v_ref' (pass the result of fit_csl_ig)")
        grading_dim = str(fit["v_ref"].dims[0])
        vr = np.asarray(fit["v_ref"].values, float)
        err = np.asarray(fit["v_ref_stderr"].values, float) if "v_ref_stderr" in fit else np.full(vr.size, np.nan)
        cu = np.asarray(fit[grading_dim].values, float)
        ig = _grading_index(cu) if I_g is None else np.asarray(I_g, float)
        return grading_dim, vr, err, cu, ig, float(fit["dv"]) if dv is None else float(dv)
    if v_ref is None or (I_g is None and Cu is None):
        raise FitError("fit_vref_ig: give a fit_csl_ig result, or v_ref with I_g (or Cu)")
    vr = np.atleast_1d(np.asarray(v_ref, float))
    ig = np.atleast_1d(np.asarray(I_g, float)) if I_g is not None else _grading_index(Cu)
    cu = np.atleast_1d(np.asarray(Cu, float)) if Cu is not None else np.full(vr.size, np.nan)
    err = np.full(vr.size, np.nan) if v_ref_stderr is None else np.atleast_1d(np.asarray(v_ref_stderr, float))
    if dv is None:
        raise FitError("fit_vref_ig: dv (Delta v of Eq. 13) is needed")
    return "grading", vr, err, cu, ig, float(dv)


__all__ = ["CSL_KIND", "P_REF_REACH", "VREF_KIND", "csl_ig_residual", "fit_csl_ig", "fit_vref_ig"]
