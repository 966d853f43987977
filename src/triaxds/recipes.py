"""The one-test calibration recipe of each model: which steps set which parameters.

:func:`triaxds.calibration.calibrate_paper_recipe` runs the same chain for every model: CSL from the
data's critical states, the strength parameters from the measured critical states (and, for NorSand, the
stress-dilatancy plots), elasticity, a fit of the remaining parameters on one drained test, and a
prediction of every test.  This module holds what differs between the models, as plain records:

=========  ==========================================  =====================================  ==================
model      CSL                                          strength (from the data)               fitted on one test
=========  ==========================================  =====================================  ==================
Model-Cu   Eq. 3 (one grading) or Eqs. 3-4 (>= 3)       phi_mu from the measured M (bounded)   G_p, D, phi_mu, G0
Model-Ig   Eq. 13 with Eq. 14 (fit_csl_ig)              M from the measured M (bounded)        a, A, k_R, M, G0
NorSand    Eq. 3 / Eqs. 3-4 as its curved CSL           M_tc, N from eta_max vs D_min (or M_tc  H0, the elastic
           (Cheng & Jefferies 2020, Eq. 3)              = measured M); chi_tc from D_min-psi    rigidity (Ir/G_ref)
=========  ==========================================  =====================================  ==================

References: Li et al. (the paper) for Model-Cu; Muir Wood, Maeda & Nukudani (2010) for Model-Ig;
Jefferies & Been (2016), *Soil Liquefaction*, 2nd ed., Ch. 2-3 and their NorTxl2 procedure for NorSand
(:mod:`triaxds.dilatancy`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from .critical_state import extract_critical_state, fit_M
from .dilatancy import fit_state_dilatancy, fit_stress_dilatancy, peak_dilatancy
from .equations import reference_volume_ig, specific_volume_csl_ig
from .exceptions import CalibrationError, FitError, ModelError, TriaxdsError
from .grading import grading_index
from .models.ig_fits import fit_csl_ig
from .models.norsand_eqs import bulk_to_shear_ratio, shear_modulus
from .models.protocol import with_params
from .results import FitResult

#: relative shortfall of a finished record's stress ratio from M that the recipe allows a model's M for
#: (2 standard errors are added): Model-Cu's hyperbolic hardening leaves eta 1.3 % below M at 30 % strain,
#: and a lab record ends about as short of it
M_APPROACH = 0.03


@dataclass(frozen=True)
class Recipe:
    """What the one-test recipe of a model sets, and how.

    ``vary``: the parameters fitted on the calibration test (the elastic one is added by ``elasticity``);
    ``csl``, ``strength``, ``elasticity``: the step functions (see :func:`triaxds.calibration.calibrate_paper_recipe`);
    ``elastic``: what the model's elasticity is called in the steps.
    """

    vary: tuple[str, ...]
    csl: Callable
    strength: Callable
    elasticity: Callable
    elastic: str


# ------------------------------------------------------------------------------------------------
# strength: the model's critical stress ratio agrees with the measured one
# ------------------------------------------------------------------------------------------------
def measured_M(data, critical_states, include_all) -> tuple[float, float, str]:
    """(M, its standard error, '') of the data's critical states, or (nan, nan, why not)."""
    try:
        cs = extract_critical_state(data) if critical_states is None else critical_states
        m_fit = fit_M(cs, include_all=include_all).dataset.isel(material=0)
    except TriaxdsError as exc:
        return np.nan, np.nan, f"M not measured: {exc}"
    why = str(m_fit["not_determined"].values)
    if why:
        return np.nan, np.nan, f"M not determined by these tests: {why}"
    return float(m_fit["M"]), float(m_fit["M_stderr"]), ""


def M_band(m: float, err: float) -> tuple[float, float]:
    """The range of a model's M that agrees with a measured M +- err: M (1 -+ :data:`M_APPROACH`) -+ 2 err."""
    return m * (1.0 - M_APPROACH) - 2.0 * err, m * (1.0 + M_APPROACH) + 2.0 * err


def strength_from_M(name: str):
    """The strength step of a model whose parameter ``name`` is its critical stress ratio M itself
    (Model-Ig ``M``): started at the measured M and fitted within :func:`M_band` unless the caller bounds it."""

    def step(model, data, critical_states, include_all, vary, kwargs):
        if name not in vary or name in (kwargs.get("bounds") or {}):
            return model, kwargs, [f"{name}: {'given bounds' if name in vary else 'kept'}"], None
        m, err, why = measured_M(data, critical_states, include_all)
        if why:
            return model, kwargs, [f"{name}: fitted freely ({why})"], None
        lo, hi = M_band(m, err)
        bounds = {**(kwargs.get("bounds") or {}), name: (lo, hi)}
        text = (
            f"{name}: started at the measured critical stress ratio M = {m:.4g} +- {err:.2g} and fitted within "
            f"{lo:.4g}-{hi:.4g} (within {100 * M_APPROACH:g} % and 2 standard errors; give bounds={{'{name}': (lo, hi)}} "
            "to free it)"
        )
        return with_params(model, {name: m}), {**kwargs, "bounds": bounds}, [text], None

    return step


# ------------------------------------------------------------------------------------------------
# NorSand: M_tc, N and chi_tc from the drained tests (Jefferies & Been 2016, Ch. 2-3)
# ------------------------------------------------------------------------------------------------
def norsand_moduli(model):
    """``p -> (G, K)`` [kPa] of NorSand's elasticity (Eq. 11 of :mod:`triaxds.models.norsand`)."""
    g_ref, m = model.params.elasticity(model.p_at)
    ratio = bulk_to_shear_ratio(float(model.params.nu))

    def moduli(p):
        g = shear_modulus(np.asarray(p, float), g_ref, m, model.p_at)
        return g, ratio * g

    return moduli


def norsand_dilatancy(model, data) -> xr.Dataset:
    """The peak states of the drained tests (:func:`triaxds.dilatancy.peak_dilatancy`, elastic strains
    removed with the model's moduli) with psi at D_min on the model's CSL."""
    peaks = peak_dilatancy(data, moduli=norsand_moduli(model))
    cu = np.nan_to_num(np.asarray(peaks["Cu"].values, float), nan=1.0)
    e_c = np.array([float(model.critical_void_ratio(p, c)) for p, c in zip(peaks["p_Dmin"].values, cu)])
    psi = np.asarray(peaks["e_Dmin"].values, float) - e_c
    return peaks.assign(psi_Dmin=(("test",), psi, {"units": "1", "long_name": "state parameter psi at D_min"}))


def strength_norsand(model, data, critical_states, include_all, vary, kwargs):
    """NorSand's strength step, after J&B (Ch. 3): M_tc and N from the stress-dilatancy plot,
    eta_max = M_tc - (1 - N) D_min (:func:`stress_dilatancy_step`), chi_tc from the state-dilatancy plot
    D_min = chi_tc psi over the dilating tests.  A value the tests do not determine is kept from the
    starting set, and the step says why.  Returns (model, kwargs, step texts, the peak states)."""
    m, err, why_m = measured_M(data, critical_states, include_all)
    peaks: xr.Dataset | None
    try:
        peaks = norsand_dilatancy(model, data)
    except FitError as exc:
        # no peak states: M_tc is the measured M where there is one, N and chi_tc stay the starting set's
        new = {} if why_m else {"M_tc": m}
        steps = [
            f"M_tc = {m:.4g} +- {err:.2g}: the measured critical stress ratio" if not why_m else f"M_tc kept ({why_m})"
        ]
        steps.append(f"N, chi_tc kept ({exc})")
        peaks = None
    else:
        new, steps = stress_dilatancy_step(model, peaks, m, err, why_m)
        chi_new, chi_steps = _state_dilatancy_step(model, peaks)
        new.update(chi_new)
        steps += chi_steps
    try:
        model = with_params(model, new) if new else model
    except (ModelError, CalibrationError) as exc:
        raise CalibrationError(f"NorSand's strength step gives an invalid set ({exc}); pass fixed= values") from None
    if "M_tc" in vary and not why_m and "M_tc" not in (kwargs.get("bounds") or {}):
        kwargs = {**kwargs, "bounds": {**(kwargs.get("bounds") or {}), "M_tc": M_band(m, err)}}
    steps.append(f"H_y = {model.params.H_y:g} kept (one test fixes H at one state; H_y needs tests at several psi)")
    return model, kwargs, steps, peaks


def _state_dilatancy_step(model, peaks: xr.Dataset) -> tuple[dict[str, float], list[str]]:
    """NorSand's chi_tc from the state-dilatancy plot D_min = chi_tc psi over the dilating tests (J&B Ch. 3),
    or kept from the starting set where the plot does not determine it; the fit's statistics go into the
    attributes of ``peaks``.  Returns (values, texts)."""
    chi = fit_state_dilatancy(peaks["D_min"].values, peaks["psi_Dmin"].values)
    peaks.attrs.update({f"chi_tc_{k}": v for k, v in chi.items()})
    if chi["not_determined"]:
        return {}, [
            f"chi_tc = {model.params.chi_tc:g} kept: D_min = chi_tc psi not determined ({chi['not_determined']})"
        ]
    return {"chi_tc": chi["chi_tc"]}, [
        f"chi_tc = {chi['chi_tc']:.3g} +- {chi['chi_tc_stderr']:.2g} from D_min = chi_tc psi "
        f"({chi['n_tests']} dilating test(s), psi on the recipe's CSL)"
    ]


def stress_dilatancy_step(model, peaks, m, err, why_m) -> tuple[dict, list[str]]:
    """M_tc and N of NorSand from the peak states: J&B's free line eta_max = M_tc - (1 - N) D_min when it
    is determined and its M_tc agrees with the measured critical stress ratio (within :func:`M_band`);
    otherwise M_tc is the measured M and N the slope of the line through it.  Returns (values, texts)."""
    eta, dmin = peaks["eta_max"].values, peaks["D_min"].values
    free = fit_stress_dilatancy(eta, dmin)
    line = f"eta_max = M_tc - (1 - N) D_min over {free['n_tests']} drained test(s)"
    agrees = not why_m and M_band(m, err)[0] <= free["M_tc"] <= M_band(m, err)[1]
    peaks.attrs.update({f"stress_dilatancy_{k}": v for k, v in free.items()})
    if not free["not_determined"] and (why_m or agrees):
        measured = f"measured critical stress ratio M = {m:.4g} +- {err:.2g}" if not why_m else why_m
        return {"M_tc": free["M_tc"], "N": free["N"]}, [
            f"M_tc = {free['M_tc']:.4g} +- {free['M_tc_stderr']:.2g}, N = {free['N']:.3g} +- {free['N_stderr']:.2g} "
            f"from {line} (J&B; {measured})"
        ]
    if why_m:
        return {}, [f"M_tc, N kept: {line} does not determine them ({free['not_determined']}), and {why_m}"]
    through = fit_stress_dilatancy(eta, dmin, M_tc=m)
    reason = (
        f"its free line gives M_tc = {free['M_tc']:.4g}, outside the measured M = {m:.4g} +- {err:.2g}"
        if not free["not_determined"]
        else f"the free line is not determined ({free['not_determined']})"
    )
    texts = [f"M_tc = {m:.4g} +- {err:.2g}: the measured critical stress ratio ({reason})"]
    if through["not_determined"]:
        texts.append(f"N = {model.params.N:g} kept: {line} does not determine it ({through['not_determined']})")
        return {"M_tc": m}, texts
    texts.append(f"N = {through['N']:.3g} +- {through['N_stderr']:.2g} from {line}, through M_tc")
    return {"M_tc": m, "N": through["N"]}, texts


# ------------------------------------------------------------------------------------------------
# Model-Ig's CSL: Eq. 13 with Eq. 14
# ------------------------------------------------------------------------------------------------
#: which parameters of Eq. 13 are held, in turn, when the critical states do not determine them all
_IG_HOLD_ORDER = ((), ("beta",), ("beta", "dv"), ("beta", "dv", "p_ref"))


def csl_model_ig(model, data, csl, critical_states, include_all, material):
    """Model-Ig's CSL step: Eq. 13 (p_ref, beta, dv and v_ref per grading) fitted to the critical states
    (:func:`triaxds.models.ig_fits.fit_csl_ig`), Eq. 14 through ``with_csl``.  Parameters the points do not
    determine are held at the starting set's values, beta first, then dv, then p_ref, and the step says
    which.  ``csl``: a fit dataset or FitResult of fit_csl_ig / fit_vref_ig, ``"start"``, or a mapping of
    Eq. 13-14 values."""
    if isinstance(csl, str):
        if csl != "start":
            raise CalibrationError(f"csl must be a mapping, a fit dataset or 'start', got {csl!r}")
        return model, "the starting parameters (kept on request, csl='start')", None, [f"CSL: kept: {_ig_text(model)}"]
    if isinstance(csl, (FitResult, xr.Dataset)):
        try:
            new = model.with_csl(csl, material=material)
        except ModelError as exc:
            raise CalibrationError(f"CSL: {exc}") from None
        return new, "given by the caller (a Model-Ig CSL fit)", None, [f"CSL: given: {_ig_text(new)}"]
    if isinstance(csl, dict):
        vals = {k: float(v) for k, v in csl.items() if k != "source"}
        unknown = sorted(set(vals) - {"p_ref", "beta", "dv", "v0", "v_g"})
        if unknown:
            raise CalibrationError(f"csl: {unknown} are not Model-Ig's CSL (Eqs. 13-14: p_ref, beta, dv, v0, v_g)")
        new = with_params(model, vals)
        return (
            new,
            f"given by the caller{' (' + csl['source'] + ')' if 'source' in csl else ''}",
            None,
            [f"CSL: given: {_ig_text(new)}"],
        )
    cs = extract_critical_state(data) if critical_states is None else critical_states
    cu = np.asarray(data["Cu"].values, float)
    if not np.isfinite(cu).all():
        raise CalibrationError(
            f"Model-Ig's CSL depends on the grading index I_g (Eq. 14): {int((~np.isfinite(cu)).sum())} test(s) of "
            f"material {material!r} have no Cu; give each test its Cu (Python: data.assign_coords(Cu=...); "
            "command line: triaxds import table --cu CU), or give the CSL of Eqs. 13-14 (p_ref, beta, dv, v0, v_g)"
        )
    start = model.params
    last = ""
    for held in _IG_HOLD_ORDER:
        try:
            held_values: dict[str, Any] = {k: float(getattr(start, k)) for k in held}
            fit = fit_csl_ig(cs, include_all=include_all, **held_values)
        except FitError as exc:
            last = str(exc)
            continue
        why = str(fit.dataset["not_determined"].values)
        if why:
            last = why
            continue
        new = model.with_csl(fit, material=material)
        how = "fitted" if not held else f"fitted with {', '.join(held)} held at the starting set's values"
        n = int(np.sum(fit.dataset["n_points"].values))
        src = f"Eq. 13 {how} to {n} critical state(s), Eq. 14 through the gradings' v_ref"
        extra = f" (fitted freely: {last})" if held and last else ""
        return new, src, fit, [f"CSL: {src}{extra}: {_ig_text(new)}"]
    raise CalibrationError(
        f"Model-Ig's CSL (Eq. 13) of material {material!r} is not determined by its critical states, even "
        f"with beta, dv and p_ref held ({last}); pass csl= (a fit_csl_ig result, or p_ref, beta, dv, v0, v_g)"
    )


def _ig_text(model) -> str:
    p = model.params
    return f"p_ref = {p.p_ref:.4g} kPa, beta = {p.beta:.4g}, dv = {p.dv:.4g}, v0 = {p.v0:.4g}, v_g = {p.v_g:.4g}"


# ------------------------------------------------------------------------------------------------
# elasticity
# ------------------------------------------------------------------------------------------------
def elasticity_norsand(model, isotropic, vary, given_vary, kwargs, n_increments):
    """NorSand's elasticity: the rigidity (Ir, or G_ref) fitted on the calibration test, or given
    (``fixed``), or held (a ``vary`` that leaves it out).  An isotropic test does not calibrate it
    (NorSand's isotropic path is elastic with a fixed Poisson's ratio; J&B take G from shear waves)."""
    name = "Ir" if model.params.Ir is not None else "G_ref"
    if isotropic is not None:
        raise CalibrationError(
            "NorSand's recipe takes its rigidity from the calibration test, not from an isotropic test "
            f"(give {name} with fixed= when it is measured, e.g. from shear-wave velocities)"
        )
    fixed = kwargs.get("fixed") or {}
    if name in fixed:
        return model, vary, {}, None, kwargs, f"elasticity: {name} = {float(fixed[name]):.4g} given by the caller"
    if given_vary and name not in vary:
        return (
            model,
            vary,
            {},
            None,
            kwargs,
            f"elasticity: {name} = {getattr(model.params, name):.4g} held (not in vary)",
        )
    vary = vary if name in vary else [*vary, name]
    return (
        model,
        vary,
        {},
        None,
        kwargs,
        f"elasticity: {name} fitted on the calibration test (nu = {model.params.nu:g} kept)",
    )


def critical_void_ratio(model, p, cu) -> np.ndarray:
    """e_c(p') [1] of a model's CSL at grading ``cu``: Model-Cu's and NorSand's Eq. 3 (or semi-log), or
    Model-Ig's Eqs. 13-14 (:func:`triaxds.equations.specific_volume_csl_ig` - 1)."""
    p = np.asarray(p, float)
    if hasattr(model, "critical_void_ratio"):
        return np.asarray(model.critical_void_ratio(p, cu), float) * np.ones_like(p)
    par = model.params
    v_ref = reference_volume_ig(grading_index(float(cu)), par.v0, par.v_g, par.dv)
    return specific_volume_csl_ig(p, v_ref, par.dv, par.p_ref, par.beta) - 1.0


def critical_stress_ratio(model) -> float:
    """The model's M [1]: Model-Cu's and NorSand's ``M`` property, Model-Ig's parameter ``M``."""
    m = getattr(model, "M", None)
    return float(m if m is not None and not callable(m) else model.params.M)


__all__ = [
    "M_APPROACH",
    "M_band",
    "Recipe",
    "critical_stress_ratio",
    "critical_void_ratio",
    "csl_model_ig",
    "elasticity_norsand",
    "measured_M",
    "norsand_dilatancy",
    "norsand_moduli",
    "strength_from_M",
    "strength_norsand",
    "stress_dilatancy_step",
]
