r"""The critical-state line of one material, as one type.

The paper's CSL is Eq. 3, a power law in the mean effective stress,

.. math:: e_c = e_{ref} - \lambda (p'/p_{at})^{\xi},

fitted per grading (``fit_csl``: ``e_ref, lambda, xi`` on (material, Cu)), and Eq. 4, the grading law
that gives ``e_ref`` and ``lambda`` at any coefficient of uniformity,

.. math:: e_{ref} = a_e + b_e e^{-c_e C_u}, \quad \lambda = a_\lambda + b_\lambda e^{-c_\lambda C_u},

fitted across gradings (``fit_grading_law``, ``fit_csl_joint``: ``a_e ... c_lambda, xi`` on material).
:class:`CriticalStateLine` holds either form with its exponent, reference pressure and material; it is
read from any of those fit datasets (:meth:`CriticalStateLine.from_fit`, the one parser of fit datasets),
evaluates e_c(p', Cu) and writes itself back as a dataset.  The models' ``with_csl`` and the calibration
take their CSL from it.

Reference: Li, Liu, Dano & Hicher (2015), J. Eng. Mech. 141(6), 04014172,
doi:10.1061/(ASCE)EM.1943-7889.0000866, Eqs. 3-4.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import lmfit
import numpy as np
import xarray as xr

from . import schema
from .equations import GRADING_LAW_NAMES, GRADING_LAW_OF, P_AT, critical_void_ratio, grading_law
from .exceptions import ModelError, SchemaError, TriaxdsError
from .fitting import fit_entry, stored_covariance, uncertainty_band
from .results import as_dataset

#: the forms of a CSL: Eq. 3 of one grading, or Eq. 3 with the grading law (Eq. 4)
FORMS = ("power", "grading")
#: the names of each form's values (``lambda`` as the fits spell it; the models' parameter is ``lam``)
VALUE_NAMES = {"power": ("e_ref", "lambda"), "grading": GRADING_LAW_NAMES}


@dataclass(frozen=True)
class CriticalStateLine:
    """The CSL of one material: ``form`` ``"power"`` (Eq. 3, ``values`` ``e_ref, lambda``) or
    ``"grading"`` (Eq. 3 with Eq. 4, ``values`` ``a_e, b_e, c_e, a_lambda, b_lambda, c_lambda``), with
    the exponent ``xi`` [1], the reference pressure ``p_at`` [kPa] and the ``material`` (None: any)."""

    form: Literal["power", "grading"]
    values: Mapping[str, float]
    xi: float
    p_at: float = P_AT
    material: str | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self):
        if self.form not in FORMS:
            raise ModelError(f"CriticalStateLine: form must be one of {FORMS}, got {self.form!r}")
        names = VALUE_NAMES[self.form]
        if set(self.values) != set(names):
            raise ModelError(
                f"CriticalStateLine: a {self.form} CSL has the values {list(names)}, got {sorted(self.values)}"
            )
        vals = {n: float(self.values[n]) for n in names}
        if not all(np.isfinite([*vals.values(), self.xi, self.p_at])) or self.p_at <= 0:
            raise ModelError(f"the {self.form} CSL is not finite ({vals}, xi = {self.xi}, p_at = {self.p_at})")
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "xi", float(self.xi))
        object.__setattr__(self, "p_at", float(self.p_at))

    def e_ref_lambda(self, Cu=None) -> tuple[np.ndarray | np.float64, np.ndarray | np.float64]:
        """``(e_ref, lambda)`` [1] of Eq. 3: the values of a power CSL, or Eq. 4 at ``Cu`` [1] (needed)."""
        if self.form == "power":
            return np.float64(self.values["e_ref"]), np.float64(self.values["lambda"])
        if Cu is None:
            raise ModelError("a grading-law CSL (Eq. 4) needs the coefficient of uniformity Cu")
        cu = np.asarray(Cu, float)
        e_ref = grading_law(cu, *(self.values[n] for n in GRADING_LAW_OF["e_ref"]))
        lam = grading_law(cu, *(self.values[n] for n in GRADING_LAW_OF["lambda"]))
        return e_ref, lam

    def e_c(self, p, Cu=None) -> np.ndarray:
        r"""Critical void ratio :math:`e_c = e_{ref} - \lambda (p'/p_{at})^{\xi}` [1] at the mean effective
        stress ``p`` [kPa] (and ``Cu`` [1] for a grading-law CSL), broadcast (Eq. 3)."""
        e_ref, lam = self.e_ref_lambda(Cu)
        return critical_void_ratio(np.asarray(p, float), e_ref, lam, self.xi, self.p_at)

    @classmethod
    def from_fit(
        cls,
        fit,
        *,
        material: str | None = None,
        Cu: float | None = None,
        who: str = "with_csl",
        error: type[TriaxdsError] = ModelError,
    ) -> CriticalStateLine:
        """The CSL of a triaxds fit: a FitResult or the dataset of ``fit_csl`` (Eq. 3 per grading) or
        ``fit_grading_law`` / ``fit_csl_joint`` (Eq. 4), e.g. the group ``/fits/csl`` of an archive, or a
        dataset of :meth:`to_dataset`.  ``material`` and ``Cu`` pick the entry when the fit holds several.

        A value the data did not determine (``<name>_determined = 0``) or a non-finite one is an
        ``error`` (a ModelError unless told) naming it, its message starting with ``who``.
        """
        ds = getattr(fit, "dataset", fit)
        if not hasattr(ds, "data_vars"):
            raise error(f"{who}: expected a FitResult or an xarray.Dataset of a CSL fit, got {type(fit).__name__}")
        sub, material = _material_entry(ds, material, who, error)
        form: Literal["power", "grading"]
        if all(k in sub for k in GRADING_LAW_NAMES):
            form = "grading"
        elif all(k in sub for k in ("e_ref", "lambda", "xi")):
            form = "power"
            sub = _grading_entry(sub, Cu, who, error)
        else:
            raise error(
                f"{who}: the dataset holds neither e_ref, lambda, xi (fit_csl) nor a_e ... c_lambda, xi "
                f"(fit_grading_law, fit_csl_joint); variables: {sorted(map(str, ds.data_vars))}"
            )
        names = VALUE_NAMES[form]
        bad = [n for n in names if f"{n}_determined" in sub and not int(sub[f"{n}_determined"].values)]
        if bad:
            why = str(sub["not_determined"].values) if "not_determined" in sub else ""
            raise error(f"{who}: the fit does not determine {bad}" + (f" ({why})" if why else ""))
        vals = {n: float(sub[n].values) for n in names}
        xi = float(sub["xi"].values)
        if not all(np.isfinite([*vals.values(), xi])):
            raise error(f"{who}: the fit's {form} CSL is not finite ({vals}, xi = {xi}); was it fitted?")
        p_at = float(ds.attrs.get("p_at", P_AT))
        return cls(form, vals, xi, p_at, material, source=str(ds.attrs.get("title", "")))

    def to_dataset(self) -> xr.Dataset:
        """The CSL as a dataset of scalars with their CF attributes (those of the fit groups), which
        :meth:`from_fit` reads back."""
        spec = schema.group_variables("fit_csl" if self.form == "power" else "fit_grading_law")
        data = {
            n: ((), v, {k: spec[n][k] for k in ("units", "long_name") if spec.get(n, {}).get(k) is not None})
            for n, v in {**self.values, "xi": self.xi}.items()
        }
        attrs = {"title": self.source or f"critical-state line ({self.form})", "form": self.form, "p_at": self.p_at}
        if self.material is not None:
            attrs["material"] = self.material
        return xr.Dataset(data, attrs=attrs)

    def as_dict(self) -> dict:
        """``{"form", "values", "xi", "p_at", "material"}`` (the layout of ``protocol.csl_from_fit``)."""
        return {
            "form": self.form,
            "values": dict(self.values),
            "xi": self.xi,
            "p_at": self.p_at,
            "material": self.material,
        }


def _material_entry(ds: xr.Dataset, material, who: str, error) -> tuple[xr.Dataset, str | None]:
    """The fit's entry of ``material`` (the only one when None) and its name; a fit without a material
    dimension is its own entry."""
    if "material" not in ds.dims:
        return ds, material if material is not None else ds.attrs.get("material")
    mats = [str(m) for m in ds["material"].values]
    if material is None and len(mats) != 1:
        raise error(f"{who}: the fit holds materials {mats}; choose one with material=")
    key = mats[0] if material is None else str(material)
    if key not in mats:
        raise error(f"{who}: material {key!r} is not in the fit (materials {mats})")
    return ds.sel(material=key), key


def _grading_entry(sub: xr.Dataset, Cu, who: str, error) -> xr.Dataset:
    """The Eq. 3 fit of grading ``Cu`` (the only fitted one when None) of a fit per grading."""
    if "Cu" not in sub.dims:
        return sub
    cus = np.asarray(sub["Cu"].values, float)
    ok = np.isfinite(np.asarray(sub["e_ref"].values, float))
    if Cu is None and ok.sum() != 1:
        raise error(f"{who}: the fit holds gradings Cu = {cus[ok].tolist()}; choose one with Cu=")
    j = int(np.flatnonzero(ok)[0]) if Cu is None else int(np.argmin(np.abs(np.nan_to_num(cus, nan=np.inf) - float(Cu))))
    if Cu is not None and not np.isclose(cus[j], float(Cu), rtol=1e-6):
        raise error(f"{who}: no grading Cu = {Cu:g} in the fit (Cu = {cus.tolist()})")
    return sub.isel(Cu=j)


#: Eq. 4 as an lmfit model of the coefficient of uniformity ``cu`` (parameters ``a, b, c``)
GRADING_LAW_MODEL = lmfit.Model(grading_law, independent_vars=["cu"])
#: the ways :func:`grading_band` propagates the covariance
BAND_METHODS = ("delta", "sample")


def grading_band(law, which: str, cu, *, material: str, method: str = "delta", n_samples: int = 400, seed: int = 0):
    """Fitted curve and 1-sigma band of Eq. 4 for ``which`` in ``{"e_ref", "lambda"}``, from the
    covariance of (a, b, c) that the fit dataset stores (standard errors and correlation).

    ``method="delta"`` (default): y +- sqrt(J C J^T), the linear propagation consistent with the reported
    standard errors, by lmfit (:func:`triaxds.fitting.uncertainty_band`).  ``method="sample"``: the 15.9
    and 84.1 percentiles of curves from ``n_samples`` parameter draws N(p, C); it shows the nonlinearity,
    and is strongly skewed when c is poorly determined (draws with c < 0 grow without bound).

    Where the stored covariance is not positive semi-definite (rounded correlations, a parameter at a
    bound) the propagated variance can come out negative: the band is NaN there (not drawn), never the
    square root of a negative number.

    Parameters
    ----------
    law : :func:`~triaxds.critical_state.fit_grading_law` or :func:`~triaxds.critical_state.fit_csl_joint`
        result (or its dataset)
    which : ``"e_ref"`` or ``"lambda"``
    cu : coefficients of uniformity [1]
    material : which material of the fit
    method : ``"delta"`` or ``"sample"``
    n_samples, seed : for ``method="sample"``

    Returns
    -------
    (curve, lower, upper) : arrays like ``cu`` [1]
    """
    ds = fit_entry(as_dataset(law), material)
    if ds is None:
        raise SchemaError(f"grading_band: material {material!r} not in the grading-law fit")
    if method not in BAND_METHODS:
        raise ValueError(f"method must be 'delta' or 'sample', got {method!r}")
    names = GRADING_LAW_OF[which]
    mu = np.array([float(ds[n]) for n in names])
    cov = stored_covariance(ds, names)
    cu = np.asarray(cu, float)
    mid = grading_law(cu, *mu)
    if method == "delta":
        sd = uncertainty_band(GRADING_LAW_MODEL, dict(zip(("a", "b", "c"), mu)), cov, cu=cu)
        return mid, mid - sd, mid + sd
    lo, hi = _sampled_band(mu, cov, cu, n_samples, seed)
    return mid, lo, hi


def _sampled_band(mu: np.ndarray, cov: np.ndarray, cu: np.ndarray, n_samples: int, seed: int):
    """The 15.9 and 84.1 percentiles of Eq. 4 at ``cu`` over ``n_samples`` draws of (a, b, c) from N(mu, cov)."""
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(mu, cov, size=n_samples, check_valid="ignore")
    curves = grading_law(cu[None, :], draws[:, [0]], draws[:, [1]], draws[:, [2]])
    lo, hi = np.percentile(curves, [15.87, 84.13], axis=0)
    return lo, hi


__all__ = ["BAND_METHODS", "FORMS", "GRADING_LAW_MODEL", "VALUE_NAMES", "CriticalStateLine", "grading_band"]
