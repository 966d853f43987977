r"""Normal compression lines (NCL) of isotropic and one-dimensional (oedometer) compression tests.

A compression test of the schema (``test_type`` ``isotropic_compression`` or ``oedometer``, first
loading only) records the void ratio e against the effective stress it is loaded by: p' in isotropic
compression, sigma_a' (the vertical effective stress) in an oedometer, or p' there too where the
lateral stress was measured.  Two forms of the normal compression line are fitted with lmfit:

``"log"`` (the semi-logarithmic line of critical-state soil mechanics)
    :math:`e = e_N - \lambda \ln(s / p_{ref})`, :math:`p_{ref}` = 1 kPa, so that e_N is the void ratio
    on the NCL at 1 kPa (Schofield & Wroth 1968, *Critical State Soil Mechanics*, ch. 6; Atkinson &
    Bransby 1978).  The compression index of an oedometer test is
    :math:`C_c = -\mathrm{d}e / \mathrm{d}\log_{10}\sigma'_v = \lambda \ln 10` (Terzaghi & Peck 1948).
    With a constant ratio K0 = sigma_r'/sigma_a' on one-dimensional first loading, p' = sigma_a'(1 + 2 K0)/3
    is proportional to sigma_a', so lambda is the same in e-ln p' and in e-ln sigma_a'; only e_N differs.
``"power"`` (the form of the critical-state line, Eq. 3 of the paper)
    :math:`e = e_{ref} - \lambda (s/p_{at})^{\xi}` (Li & Wang 1998; Li, Liu, Dano & Hicher 2015, Eq. 3),
    with xi fixed or fitted; it follows the curvature of sand NCLs, which flatten at low stress and
    steepen where grains crush.

The paper's Model-Cu has no yield surface in compression (no cap): isotropic loading is elastic in it
and it has no normal compression line of its own (:mod:`triaxds.drivers`).  The NCL is therefore a
property of the data, fitted here, and not a model parameter.

Fits run per test (``by="test"``, the default: sands have no unique NCL at the pressures of a lab,
loose and dense specimens of one sand follow separate lines until grains crush; Pestana & Whittle
1995) or pooled per material and grading (``by="grading"``, e.g. clays, or the consolidation stages of
one density).  ``stress_min`` leaves out the start of a record (seating, or the recompression of an
overconsolidated specimen) so that the line is fitted on the normally consolidated part.  Every fit
has standard errors (scaled by the residual scatter, or absolute given ``sigma_e``) and the
"not determined" flags of :func:`triaxds.critical_state.not_determined` (a standard error above its
value, e_N or e_ref <= 0, lambda < 0).  The result is a :class:`NCLFit`: a
:class:`~triaxds.results.FitResult` whose dataset can be stored in an archive, and whose
:meth:`NCLFit.curve` gives e(s) for a test or grading, e.g. for the e-log p' figure.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import lmfit
import numpy as np
import xarray as xr

from . import schema
from .critical_state import _cu_label, _same_cu, fit_csl_arrays, known_error_options
from .equations import P_AT, critical_void_ratio
from .exceptions import DEFAULT_ERRORS, Errors, FitError, SchemaError, check_errors
from .fitting import (
    FitTable,
    add_determination,
    check_covariance,
    correlation_coords,
    format_value,
    report_key,
    require,
    xi_takes_the_line,
)
from .results import FitResult

#: forms of the normal compression line (module docstring)
NCL_FORMS = ("log", "power")
#: reference stress of the semi-logarithmic NCL [kPa]: e_N is the void ratio at 1 kPa
P_REF = 1.0
#: how the tests are grouped for a fit
GROUPINGS = ("test", "grading")
_LN10 = float(np.log(10.0))


# ---------------------------------------------------------------------------------------------
# equations
# ---------------------------------------------------------------------------------------------
def ncl_void_ratio(s, e_N, lam, p_ref=P_REF):
    r"""Void ratio on the semi-logarithmic normal compression line, :math:`e = e_N - \lambda \ln(s/p_{ref})`.

    Parameters
    ----------
    s : effective stress p' or sigma_a' [kPa]
    e_N : void ratio on the NCL at ``p_ref`` [1]
    lam : slope lambda = -de/d(ln s) [1]
    p_ref : reference stress [kPa] (1 kPa)

    Returns
    -------
    e [1]

    References: Schofield & Wroth (1968), Critical State Soil Mechanics, ch. 6.
    """
    return e_N - lam * np.log(np.asarray(s, dtype=float) / p_ref)


def compression_index(lam):
    r"""Compression index :math:`C_c = -\mathrm{d}e/\mathrm{d}\log_{10} s = \lambda \ln 10` [1] of the slope
    lambda = -de/d(ln s) [1] (Terzaghi & Peck 1948)."""
    return np.asarray(lam, dtype=float) * _LN10


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------
def loading_stress(ds: xr.Dataset, stress: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """The effective stress each compression test is loaded by, and its name, per test.

    ``stress``: ``"auto"`` (p' for isotropic compression, sigma_a' for an oedometer), ``"p"`` or
    ``"sigma_a"``.  Returns ``(values (test, step) [kPa], names (test,))``; NaN where the test does not
    have the variable.
    """
    if stress not in ("auto", "p", "sigma_a"):
        raise FitError(f"stress must be 'auto', 'p' or 'sigma_a', got {stress!r}")
    types = schema.test_types(ds)
    n, m = ds.sizes[schema.TEST_DIM], ds.sizes.get(schema.STEP_DIM, 0)

    def arr(name):
        if name in ds.variables:
            return np.asarray(ds[name].transpose(schema.TEST_DIM, schema.STEP_DIM).values, float)
        return np.full((n, m), np.nan)

    names = np.array([stress if stress != "auto" else ("sigma_a" if t == "oedometer" else "p") for t in types])
    p, sa = arr("p"), arr("sigma_a")
    return np.where((names == "sigma_a")[:, None], sa, p), names


def _compression_tests(ds: xr.Dataset) -> xr.Dataset:
    if not isinstance(ds, xr.Dataset) or schema.TEST_DIM not in ds.dims:
        raise SchemaError(f"expected a tests dataset, got {type(ds).__name__}")
    sub = schema.select_test_types(ds, schema.COMPRESSION_TYPES)
    if sub.sizes[schema.TEST_DIM] == 0:
        have = sorted(set(schema.test_types(ds).tolist()))
        raise FitError(
            f"fit_ncl: no isotropic or oedometer compression test among the {ds.sizes[schema.TEST_DIM]} "
            f"given (test types: {have})"
        )
    return sub


# ---------------------------------------------------------------------------------------------
# fits
# ---------------------------------------------------------------------------------------------
def _model_log(p_ref: float):
    def ncl(s, e_N, lam):
        return ncl_void_ratio(s, e_N, lam, p_ref)

    return lmfit.Model(ncl, independent_vars=["s"])


def fit_ncl_arrays(
    s, e, form: str = "log", *, xi=None, sigma_e=None, p_ref: float = P_REF, p_at: float = P_AT, label: str = "NCL"
):
    """lmfit fit of a normal compression line to points (s [kPa], e [1]) of first loading.

    ``form="log"``: e = e_N - lambda ln(s/p_ref) (parameters ``e_N, lam``); ``"power"``: Eq. 3's form
    e = e_ref - lambda (s/p_at)^xi (``e_ref, lam, xi``; ``xi`` None: fitted, a number: fixed).
    ``sigma_e`` [1], the known standard deviation of e, makes the errors absolute; without it they are
    scaled by the residual scatter, which needs a point more than there are parameters.

    Raises
    ------
    FitError
        unknown form, NaN or non-positive stresses, fewer points than the errors need, a single stress.
    """
    if form not in NCL_FORMS:
        raise FitError(f"{label}: form must be one of {list(NCL_FORMS)}, got {form!r}")
    s = np.asarray(s, float).ravel()
    e = np.asarray(e, float).ravel()
    require(s.size == e.size, f"{label}: {s.size} stresses and {e.size} void ratios")
    require(bool(np.isfinite(s).all() and np.isfinite(e).all()), f"{label}: NaN or inf among the points")
    require(bool((s > 0).all()), f"{label}: the stresses must be positive (min {s.min():g} kPa)")
    if form == "power":
        return fit_csl_arrays(s, e, xi, sigma_e=sigma_e, p_at=p_at, label=label)
    n = s.size
    need = 2 + (0 if sigma_e is not None else 1)
    require(
        n >= need,
        f"{label}: {n} point(s) for 2 parameters (e_N, lambda); at least {need} needed"
        + ("" if sigma_e is not None else " for an error estimate (or give sigma_e)"),
    )
    require(
        np.unique(np.round(np.log(s), 9)).size >= 2,
        f"{label}: all points at s = {s[0]:.4g} kPa; an NCL needs a range of stresses",
    )
    x = np.log(s / p_ref)
    slope, intercept = np.polyfit(x, e, 1)
    model = _model_log(p_ref)
    params = model.make_params(e_N=float(intercept), lam=float(-slope))
    res = model.fit(e, params, s=s, **known_error_options(sigma_e, s.shape, label))
    check_covariance(res, label)
    return res


def _names(form: str) -> tuple[list[str], list[str]]:
    """(lmfit parameter names, dataset names) of a form."""
    if form == "log":
        return ["e_N", "lam"], ["e_N", "lambda"]
    return ["e_ref", "lam", "xi"], ["e_ref", "lambda", "xi"]


@dataclass(frozen=True)
class NCLFit(FitResult):
    """Normal compression lines fitted by :func:`fit_ncl` (a :class:`~triaxds.results.FitResult`).

    ``dataset`` is on ``test`` (``by="test"``) or on ``material, Cu`` (``by="grading"``, laid out like
    :func:`~triaxds.critical_state.fit_csl`); ``lmfit`` holds the lmfit results by test id or by
    ``(material, Cu)``.
    """

    def curve(self, key=None):
        """e(s) [1] of the NCL of a test id (``by="test"``) or of ``(material, Cu)`` (``by="grading"``).

        Without ``key``: the only line of the fit.  A line whose parameters are not determined raises
        :class:`FitError` (its numbers are no result).
        """
        ds = self.dataset
        form = ds.attrs["form"]
        if ds.attrs["by"] == "test":
            ids = [str(x) for x in ds["test_id"].values]
            if key is None:
                require(len(ids) == 1, f"NCLFit.curve: {len(ids)} lines; name a test ({ids[:5]}...)")
                key = ids[0]
            require(str(key) in ids, f"NCLFit.curve: no NCL of test {key!r} (tests: {ids[:10]})")
            one = ds.isel({schema.TEST_DIM: ids.index(str(key))})
        else:
            mats = [str(x) for x in ds["material"].values]
            cus = np.asarray(ds["Cu"].values, float)
            if key is None:
                require(len(mats) == 1 and cus.size == 1, "NCLFit.curve: several lines; give (material, Cu)")
                key = (mats[0], float(cus[0]))
            mat, cu = key
            require(mat in mats, f"NCLFit.curve: no NCL of material {mat!r}")
            hit = np.flatnonzero(_same_cu(np.round(cus, 9), round(float(cu), 9)) if np.isfinite(cu) else np.isnan(cus))
            require(hit.size == 1, f"NCLFit.curve: no NCL of material {mat!r}, {_cu_label(float(cu))}")
            one = ds.isel(material=mats.index(mat), Cu=int(hit[0]))
        why = str(one["not_determined"].values)
        require(
            not why and np.isfinite(float(one["lambda"])),
            f"NCLFit.curve: the NCL of {key!r} is not determined ({why or 'not fitted'})",
        )
        lam = float(one["lambda"])
        if form == "log":
            e_n, p_ref = float(one["e_N"]), float(ds.attrs["p_ref"])
            return lambda s: ncl_void_ratio(s, e_n, lam, p_ref)
        e_ref, xi, p_at = float(one["e_ref"]), float(one["xi"]), float(ds.attrs["p_at"])
        return lambda s: critical_void_ratio(np.asarray(s, float), e_ref, lam, xi, p_at)

    def table(self) -> str:
        """One line per NCL: the parameters with their standard errors (or why not determined)."""
        ds = self.dataset
        form = ds.attrs["form"]
        names = ["e_N", "lambda", "Cc"] if form == "log" else ["e_ref", "lambda", "xi"]
        rows = []
        for idx in np.ndindex(ds["lambda"].shape):
            sel = dict(zip(ds["lambda"].dims, idx))
            one = ds.isel(sel)
            if not np.isfinite(float(one["lambda"])):
                continue
            why = str(one["not_determined"].values)
            label = (
                str(one["test_id"].values)
                if ds.attrs["by"] == "test"
                else f"{one['material'].values}, {_cu_label(float(one['Cu']))}"
            )
            cells = []
            for n in names:
                err = float(one[f"{n}_stderr"]) if f"{n}_stderr" in one else np.nan
                reason = "; ".join(
                    r
                    for r in why.split("; ")
                    if r.startswith(n.replace("Cc", "lambda") + ":") or r.startswith(f"{n.replace('Cc', 'lambda')} =")
                )
                cells.append(f"{n} = {format_value(float(one[n]), err, reason)}")
            rows.append(
                f"{label}: " + ", ".join(cells) + f" ({int(one['n_points'])} points, "
                f"{float(one['s_min']):.4g}-{float(one['s_max']):.4g} kPa in {one['stress'].values})"
            )
        return "\n".join(rows)


def _flag_degenerate(data: dict, dims, V: dict, names) -> None:
    """Mark as not determined what the generic rules let through: a zero standard error (points exactly on
    the line, e.g. rounded data: no error estimate)."""
    reasons = data["not_determined"][1].astype(object)
    for idx in np.ndindex(V["lambda"].shape):
        if not np.isfinite(V["lambda"][idx]):
            continue
        extra = [
            f"{n}: zero standard error (the points lie exactly on the line: no error estimate)"
            for n in names
            if V[n + "_stderr"][idx] == 0.0
        ]
        for why in extra:
            name = why.split(":", 1)[0]
            data[f"{name}_determined"][1][idx] = 0
            reasons[idx] = f"{reasons[idx]}; {why}" if reasons[idx] else why
    data["not_determined"] = (dims, reasons.astype(str))


def fit_ncl(
    ds: xr.Dataset,
    form: str = "log",
    *,
    by: str = "test",
    xi=None,
    stress: str = "auto",
    stress_min: float | None = None,
    sigma_e=None,
    p_ref: float = P_REF,
    p_at: float = P_AT,
    errors: Errors = DEFAULT_ERRORS,
) -> NCLFit:
    r"""Fit the normal compression line of compression tests (isotropic, oedometer) with lmfit.

    Parameters
    ----------
    ds : tests dataset; its ``isotropic_compression`` and ``oedometer`` tests are fitted, the others left out
    form : ``"log"`` or ``"power"`` (module docstring)
        ``"log"``: :math:`e = e_N - \lambda \ln(s/p_{ref})`; ``"power"``: :math:`e = e_{ref} - \lambda (s/p_{at})^\xi`
        (Eq. 3's form)
    by : ``"test"`` (one line per test) or ``"grading"`` (one line per material and Cu, pooling its tests)
    xi : power form only: None (fitted) or a fixed exponent [1]
    stress : ``"auto"`` (p' for isotropic compression, sigma_a' for oedometers), ``"p"`` or ``"sigma_a"``
    stress_min : fit only the points at s >= stress_min [kPa] (the normally consolidated part); default all
    sigma_e : known standard deviation of e [1]: absolute errors (otherwise scaled by the scatter)
    p_ref : reference stress of the log form [kPa] (1);  p_at : reference stress of the power form [kPa] (101.3)
    errors : ``"flag"`` (default: a line that cannot be fitted is left NaN, its reason in ``fit_message``;
        ``"skip"`` is its deprecated spelling) or ``"raise"`` (it raises :class:`FitError`)

    Returns
    -------
    NCLFit
        Dataset with ``e_N, lambda, Cc`` (log form) or ``e_ref, lambda, xi`` (power form), each with
        ``_stderr``; ``s_min, s_max`` [kPa] of the points fitted, ``stress`` (the stress named), fit
        statistics, ``correlation``, ``<name>_determined`` and ``not_determined``.  Attributes: form,
        equation, p_ref or p_at, how the errors were scaled, stress_min.
    """
    errors = check_errors(errors, "fit_ncl", FitError, old_skip=True)
    _check_ncl_options(form, by, xi, stress_min)
    sub = _compression_tests(ds)
    if "e" not in sub.variables:
        raise FitError("fit_ncl: the compression tests have no void ratio 'e'")
    svals, snames = loading_stress(sub, stress)
    evals = np.asarray(sub["e"].transpose(schema.TEST_DIM, schema.STEP_DIM).values, float)
    ids = np.asarray(sub["test_id"].values).astype(str)
    mats = np.asarray(sub["material"].values).astype(str)
    cu = np.round(np.asarray(sub["Cu"].values, float), 9)
    lo = float(stress_min) if stress_min is not None else 0.0
    groups, shape, dims = _ncl_lines(ids, mats, cu, by)
    pnames, dnames = _names(form)
    table = FitTable(shape, dnames, ("s_min", "s_max"))
    stress_of = np.full(shape, "", dtype=object)  # the stress each line was fitted against
    results, reports = {}, {}
    for key, rows, idx in groups:
        used = sorted({str(snames[i]) for i in rows})
        stress_of[idx] = ",".join(used)
        label = f"fit_ncl, test {key[0]!r}" if by == "test" else f"fit_ncl, material {key[0]!r}, {_cu_label(key[1])}"
        if len(used) > 1:
            table.msg[idx] = f"{label}: tests loaded by different stresses ({used}); pass stress='p' or 'sigma_a'"
            if errors == "raise":
                raise FitError(table.msg[idx])
            continue
        s = np.concatenate([svals[i] for i in rows])
        e = np.concatenate([evals[i] for i in rows])
        ok = np.isfinite(s) & np.isfinite(e) & (s > 0) & (s >= lo)
        s, e = s[ok], e[ok]
        try:
            require(s.size > 0, f"{label}: no point with a finite {used[0]} >= {lo:g} kPa and a void ratio")
            res = fit_ncl_arrays(s, e, form, xi=xi, sigma_e=sigma_e, p_ref=p_ref, p_at=p_at, label=label)
        except FitError as exc:
            if errors == "raise":
                raise
            table.msg[idx] = str(exc)
            table.N["n_points"][idx] = s.size
            continue
        results[key if by == "grading" else key[0]] = res
        table.record(idx, res, s, pnames)
        reports[report_key(*key)] = res.fit_report()
    data = _ncl_variables(table, stress_of, form, dnames, dims, xi)
    coords: dict[Hashable, Any]
    if by == "test":
        coords = {c: sub[c] for c in sub.coords if sub[c].dims == (schema.TEST_DIM,)}
    else:
        coords = {
            "material": ("material", sorted(set(mats.tolist())), {"long_name": "material name"}),
            "Cu": ("Cu", np.unique(cu, equal_nan=True), schema.cf_attrs("Cu")),
        }
    out = xr.Dataset(data, coords={**coords, **correlation_coords(dnames)})
    out.attrs = {**_ncl_attrs(form, by, p_ref, p_at, xi, lo, sigma_e), **reports}
    return NCLFit(schema.apply_group_cf(out, "fit_ncl" if by == "test" else "fit_ncl_grading"), results)


def _check_ncl_options(form: str, by: str, xi, stress_min) -> None:
    """The options of :func:`fit_ncl`, before any work."""
    if form not in NCL_FORMS:
        raise FitError(f"fit_ncl: form must be one of {list(NCL_FORMS)}, got {form!r}")
    if by not in GROUPINGS:
        raise FitError(f"fit_ncl: by must be one of {list(GROUPINGS)}, got {by!r}")
    if form == "log" and xi is not None:
        raise FitError("fit_ncl: xi is a parameter of the power form only (form='power')")
    if stress_min is not None and not (np.isfinite(stress_min) and stress_min > 0):
        raise FitError(f"fit_ncl: stress_min must be a positive stress in kPa, got {stress_min!r}")


def _ncl_lines(ids: np.ndarray, mats: np.ndarray, cu: np.ndarray, by: str):
    """([(key, rows of the tests pooled, index of the line in the output)], shape, dims).

    An unknown grading (Cu NaN) is one grading of its own, so the index travels with the key (NaN
    never equals itself as a dict key)."""
    if by == "test":
        return [((str(ids[i]),), [i], (i,)) for i in range(ids.size)], (ids.size,), (schema.TEST_DIM,)
    umats = sorted(set(mats.tolist()))
    ucus = np.unique(cu, equal_nan=True)
    groups = []
    for a, m in enumerate(umats):
        for b, c in enumerate(ucus):
            rows = [i for i in range(ids.size) if mats[i] == m and _same_cu(np.array([cu[i]]), c)[0]]
            if rows:
                groups.append(((m, float(c)), rows, (a, b)))
    return groups, (len(umats), ucus.size), ("material", "Cu")


def _ncl_variables(table: FitTable, stress_of: np.ndarray, form: str, dnames: list[str], dims: tuple, xi) -> dict:
    """The output's variables, with the determined / not-determined flags.  Units and long names come
    from the registry (data_schema/triaxds-1.1-groups.json, apply_group_cf)."""
    V = table.V
    data = table.parameters(dims, xi_fixed=xi is not None)
    if form == "log":
        data["Cc"] = (dims, compression_index(V["lambda"]))
        data["Cc_stderr"] = (dims, compression_index(V["lambda_stderr"]))
    stats = table.statistics(dims)
    data["s_min"], data["s_max"] = stats.pop("s_min"), stats.pop("s_max")
    data["stress"] = (dims, stress_of.astype(str))
    data.update(stats)
    flagged = [n for n in dnames if not (n == "xi" and xi is not None)]
    # a fitted xi on its floor: the points follow the log form, along which e_ref and lambda trade off
    xi_takes_the_line(table.bounded, flagged, " (the points follow the log form, use form='log')")
    add_determination(
        data,
        flagged,
        dims,
        {n: V[n] for n in flagged},
        {n: V[n + "_stderr"] for n in flagged},
        unfitted=~np.isfinite(V["lambda"]),
        bounded=table.bounded,
    )
    _flag_degenerate(data, dims, V, flagged)
    return data


def _ncl_attrs(form: str, by: str, p_ref, p_at, xi, lo: float, sigma_e) -> dict:
    """The attributes of :func:`fit_ncl`'s output: the form and its equation, the reference stresses
    and how the errors were scaled."""
    equation = "e = e_N - lambda ln(s/p_ref)" if form == "log" else "e = e_ref - lambda (s/p_at)^xi (Eq. 3's form)"
    return {
        "title": "normal compression lines of compression tests (first loading)",
        "form": form,
        "by": by,
        "model": equation,
        "p_ref": float(p_ref),
        "p_at": float(p_at),
        "stress_units": "kPa",
        "xi_mode": ("fitted" if xi is None else "fixed") if form == "power" else "none",
        "xi_fixed_value": float(xi) if xi is not None else float("nan"),
        "stress_min": float(lo),
        "errors": "absolute, from sigma_e" if sigma_e is not None else "scaled by the residual scatter",
        "references": (
            "Schofield & Wroth 1968 (log form); Li & Wang 1998 and Li, Liu, Dano & Hicher 2015, "
            "J. Eng. Mech., Eq. 3 (power form)"
        ),
    }


__all__ = [
    "GROUPINGS",
    "NCL_FORMS",
    "P_REF",
    "NCLFit",
    "compression_index",
    "fit_ncl",
    "fit_ncl_arrays",
    "loading_stress",
    "ncl_void_ratio",
]
