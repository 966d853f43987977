"""The sections of a report, one function each, from the archive's groups (:mod:`triaxds.report.discover`) to
content blocks (:mod:`triaxds.report.blocks`).

======================  ==========================================  ==========================================
section                 archive groups                              shows
======================  ==========================================  ==========================================
test inventory          ``/tests``, ``/simulations/<name>``         per material: sources, Cu, confinements,
                                                                    drainage, e0, number of tests; every test
                                                                    in the plots lab users draw
                                                                    (:func:`triaxds.figures.plot_tests`)
critical states         ``/critical_state``                         per-test q_cs, p_cs, e_cs, eta_cs and flags;
                                                                    CSL and Mohr-Coulomb figures
fits                    ``/fits/M``, ``/fits/csl``,                 parameters with standard errors, fit
                        ``/fits/grading_law``, ``/fits/csl_joint``  statistics, correlations, lmfit reports,
                                                                    grading-law figures (Eqs. 3-4)
calibration             ``/calibration/<name>``                     calibrated parameter sets
comparison              ``/comparison`` and the simulations         data vs Model-Cu vs Model-Ig figures and
                                                                    the per-test metrics
provenance              root attributes, ``inputs``                 triaxds version, input files with SHA-256,
                                                                    creation time, settings, history
======================  ==========================================  ==========================================

Every figure is drawn by :mod:`triaxds.figures` through :class:`~triaxds.report.blocks.Figures`: a figure that
fails is named in the report with its error, never replaced.  Tests are read block by block (the per-test
summaries of :func:`~triaxds.report.discover.summarise_tests`, and the figures' own block reading).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib
import itertools
import json
import platform
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from .._version import __version__
from ..compare import ranked_table
from ..equations import GRADING_LAW_NAMES
from ..exceptions import TriaxdsError
from ..figures.base import Encoding
from ..figures.compare import conditions, plot_comparison, plot_comparison_panels, spread
from ..figures.csl import plot_csl, plot_grading_law
from ..figures.mohr import plot_mohr_coulomb
from ..figures.tests import plot_tests
from ..schema import SHEAR_TYPES, TEST_DIM, status_counts, test_types
from .blocks import (
    OPEN_ROWS,
    Cell,
    Figures,
    as_bool,
    attr_text,
    fmt,
    fmt_list,
    fmt_range,
    heading,
    is_missing,
    para,
    pre,
    slug,
    table,
    value_cell,
)
from .discover import GROUP_KINDS, KIND_TITLES, TestSummary

_KEY_NAMES = {"Cu": "Cu", "confinement": "confinement p′0", "e0": "e0"}

#: names of fit statistics (shown in the statistics table, not as parameters)
FIT_STATISTICS = (
    "ndata",
    "n_data",
    "n_points",
    "npoints",
    "n_tests",
    "nvarys",
    "n_varys",
    "nfree",
    "nfev",
    "chisqr",
    "chi_square",
    "redchi",
    "reduced_chi_square",
    "aic",
    "bic",
    "rsquared",
    "r_squared",
    "r2",
    "rmse",
    "residual_std",
    "success",
    "method",
    "message",
    "converged",
    "status",
    "n_materials",
    "n_gradings",
    "ier",
    "p_min",
    "p_max",
    "cu_min",
    "cu_max",
    "fit_message",
)
#: quantities that cannot be zero or negative: such a value is shown as impossible, not as a result
POSITIVE = {"e_ref", "e_cs", "e_c", "e0", "a_e", "M", "lambda", "p_cs", "G0", "K0", "G_p", "phi_mu", "phi_cs", "D"}
#: largest number of panels in one small-multiples figure
MAX_PANELS = 12
#: conditions the comparison draws in full, MAX_PANELS a figure; above, MAX_PANELS evenly spread (and said)
MAX_CONDITIONS = 48
#: up to this many conditions per drainage the comparison uses the paper's Fig. 21 layout
FIG21_MAX_ROWS = 6


# ---------------------------------------------------------------------------------------------
# data helpers
# ---------------------------------------------------------------------------------------------
def _str(ds, name, n=None) -> np.ndarray:
    if name in ds.variables:
        return np.asarray(ds[name].values).astype(str)
    return np.array(["—"] * (n if n is not None else ds.sizes.get(TEST_DIM, 0)))


def _num(ds, name) -> np.ndarray:
    if name in ds.variables:
        return np.asarray(ds[name].values, float)
    return np.full(ds.sizes.get(TEST_DIM, 0), np.nan)


def materials(ds) -> list[str]:
    """The materials of a dataset, in order of appearance ([""] without a material coordinate)."""
    if "material" in ds.variables:
        return list(dict.fromkeys(str(m) for m in np.atleast_1d(ds["material"].values)))
    return [""]


def sel_material(ds, material: str):
    """The part of ``ds`` of one material, by position (a lazy dataset stays lazy)."""
    if "material" not in ds.variables or material == "":
        return ds
    m = ds["material"]
    if m.ndim == 0:
        return ds if str(m.values) == material else ds.isel({d: slice(0, 0) for d in ds.dims})
    idx = np.flatnonzero(np.asarray(m.values).astype(str) == material)
    return ds.isel({m.dims[0]: idx})


def _fit_rows(fit: xr.Dataset | None, material: str):
    if fit is None:
        return None
    sub = sel_material(fit, material)
    if any(sub.sizes.get(d, 1) == 0 for d in sub.dims):
        return None
    return sub


def _scalar(ds, name):
    if ds is None or name not in ds.variables:
        return None
    v = np.asarray(ds[name].values, float).ravel()
    v = v[np.isfinite(v)]
    return float(v[0]) if v.size else None


def _first(groups, kind):
    return groups[kind][0][1] if groups[kind] else None


def determined_only(fit: xr.Dataset | None) -> xr.Dataset | None:
    """A fit with the values of parameters flagged not determined (``<name>_determined == 0``) set NaN, so that
    no figure draws a line the data do not determine."""
    if fit is None:
        return None
    out = fit.copy()
    for name in list(fit.data_vars):
        flag = f"{name}_determined"
        if flag in fit and fit[name].dtype.kind == "f":
            out[name] = fit[name].where(fit[flag] != 0)
    return out


# ---------------------------------------------------------------------------------------------
# test inventory
# ---------------------------------------------------------------------------------------------
def inventory_section(
    groups, summaries: dict[str, TestSummary], figures: Figures, absent_lines: list[str], stale: dict | None = None
) -> dict:
    """Archive groups (and those whose source changed since they were derived, ``stale``:
    :func:`triaxds.provenance.stale_groups`), tests per material and source, every test listed, and the
    test figures per material."""
    blocks = _groups_blocks(groups, stale or {}, absent_lines)
    test_sets = [(p, ds) for p, ds in groups["tests"] + groups["simulation"] if TEST_DIM in ds.dims]
    if not test_sets:
        blocks.append(para("The archive holds no tests (no /tests or /simulations group).", cls="absent"))
        return dict(id="inventory", title="Test inventory", blocks=blocks)
    mats = list(dict.fromkeys(m for p, _ in test_sets for m in materials(summaries[p].coords)))
    blocks.append(_tests_per_source_table(mats, test_sets, summaries))
    fits = (
        _first(groups, "fit_M"),
        determined_only(_first(groups, "fit_csl")),
        determined_only(_first(groups, "fit_grading_law")),
    )
    tests_paths = [p for p, _ in groups["tests"]]
    for mat in mats:
        blocks.append(heading(f"Material {mat}" if mat else "Tests", anchor=f"inv-{slug(mat)}"))
        detail, found = _material_tests_table(mat, test_sets, summaries)
        blocks.append(detail)
        # the figures show the measured tests of the material, else its first simulated set
        ref = next((f for f in found if f[0] in tests_paths), found[0] if found else None)
        if ref is not None and ref[1].sizes.get("step", 0) > 0:
            blocks += _material_test_figures(mat, ref, figures, fits)
    return dict(id="inventory", title="Test inventory", blocks=blocks)


def _groups_blocks(groups, stale: dict, absent_lines: list[str]) -> list[dict]:
    """The table of the archive's groups, the stale ones and the parts of the report left out."""
    blocks: list[dict] = []
    rows = []
    for kind in GROUP_KINDS:
        for path, ds in groups[kind]:
            dims = ", ".join(f"{d}: {n}" for d, n in ds.sizes.items()) or "—"
            rows.append([path, KIND_TITLES[kind], dims, len(ds.data_vars)])
    if rows:
        blocks.append(table(["group", "kind", "dimensions", "variables"], rows, "Archive groups", collapsed=False))
    for path, why in stale.items():
        blocks.append(para(f"STALE: {path} ({why}); what the report shows of it is out of date.", cls="absent"))
    for line in absent_lines:
        blocks.append(para(line, cls="absent"))
    return blocks


def _tests_per_source_table(mats: list, test_sets, summaries) -> dict:
    """One row per material, source and group: its gradings, confinements, drainage, e0 and count."""
    summary = []
    for mat in mats:
        for path, _ in test_sets:
            c = sel_material(summaries[path].coords, mat)
            if c.sizes.get(TEST_DIM, 0) == 0:
                continue
            srcs = _str(c, "source")
            for src in dict.fromkeys(srcs):
                t = c.isel({TEST_DIM: np.flatnonzero(srcs == src)})
                summary.append(
                    [
                        mat,
                        src,
                        path,
                        fmt_list(_num(t, "Cu")),
                        fmt_list(_num(t, "confinement")),
                        fmt_list(_str(t, "drainage")),
                        fmt_range(_num(t, "e0")),
                        int(t.sizes[TEST_DIM]),
                        status_counts(t),
                    ]
                )
    return table(
        ["material", "source", "group", "Cu", "confinement [kPa]", "drainage", "e0", "tests", "status"],
        summary,
        "Tests per material and source",
        collapsed=len(summary) > 3 * OPEN_ROWS,
    )


def _material_tests_table(mat, test_sets, summaries) -> tuple[dict, list]:
    """(the table of every test of ``mat``, [(group, its tests of mat, their coordinates)])."""
    detail: list = []
    found: list = []
    for path, ds in test_sets:
        s = summaries[path]
        pos = np.flatnonzero(_str(s.coords, "material") == mat) if mat else np.arange(s.coords.sizes[TEST_DIM])
        if pos.size == 0:
            continue
        found.append((path, ds.isel({TEST_DIM: pos}), s.coords.isel({TEST_DIM: pos})))
        c = s.coords.isel({TEST_DIM: pos})
        cols = [
            _str(c, "test_id"),
            _str(c, "source"),
            _num(c, "Cu").tolist(),
            _num(c, "confinement").tolist(),
            _str(c, "drainage"),
            _num(c, "e0").tolist(),
            (100 * s.max_eps_a[pos]).tolist(),
            s.n_samples[pos].tolist(),
            _str(c, "status"),
        ]
        detail.extend(zip(*cols))
    block = table(
        ["test", "source", "Cu", "confinement [kPa]", "drainage", "e0", "max ε_a [%]", "samples", "status"],
        detail,
        f"All tests of {mat}" if mat else "All tests",
        collapsed=True,
    )
    return block, found


def _material_test_figures(mat, ref, figures: Figures, fits) -> list[dict]:
    """The test figures of one material: e-log p' of each compression test type, then the shearing
    panels of each drainage with the fitted q = M p' and CSL."""
    fit_m, fit_csl, law = fits
    path, sub, sub_coords = ref
    src = fmt_list(_str(sub_coords, "source"))
    blocks = []
    # shearing panels for triaxial tests; compression tests (isotropic, oedometer) have no q to draw
    types = test_types(sub)
    shear = np.isin(types, SHEAR_TYPES)
    for tt in dict.fromkeys(types[~shear].tolist()):
        part = sub.isel({TEST_DIM: np.flatnonzero(types == tt)})
        n, what = part.sizes[TEST_DIM], tt.replace("_", " ")
        if "p" not in part.variables or not bool(np.isfinite(part["p"]).any()):
            continue  # an oedometer record without p' has no e-log p' curve
        blocks.append(
            figures.draw(
                f"tests-{tt}",
                mat,
                f"{mat} ({src}, {path}): all {n} {what} test(s) — e–log p′",
                plot_tests,
                part,
                kinds=["e-p"],
                title=f"{mat}: {n} {what} test{'s' if n != 1 else ''}",
            )
        )
    for dr in dict.fromkeys(_str(sub, "drainage")):
        rows = np.flatnonzero((_str(sub, "drainage") == dr) & shear)
        if rows.size == 0:
            continue
        part = sub.isel({TEST_DIM: rows})
        n = part.sizes[TEST_DIM]
        # the caption names the colour the figure picks (Cu, else confinement, else e0)
        colour = _KEY_NAMES.get(k := Encoding(sub_coords.isel({TEST_DIM: rows})).color_by, k)
        lines = [
            x
            for x, f in (("q = M p′", fit_m), ("CSL (Eq. 3)", fit_csl if fit_csl is not None else law))
            if f is not None and _fit_rows(f, mat) is not None
        ]
        blocks.append(
            figures.draw(
                f"tests-{dr}",
                mat,
                f"{mat} ({src}, {path}): all {n} {dr} test(s) — q–ε_a, "
                + ("ε_v–ε_a, " if dr == "drained" else "u–ε_a, p′–ε_a, ")
                + "q/p′–ε_a, stress paths q–p′ and e–log p′"
                + (f" with {' and '.join(lines)} from the fits" if lines else "")
                + f"; colour = {colour}",
                plot_tests,
                part,
                fit_m=fit_m,
                csl=fit_csl,
                law=law if fit_csl is None else None,
                title=f"{mat}: {n} {dr} test{'s' if n != 1 else ''}",
            )
        )
    return blocks


# ---------------------------------------------------------------------------------------------
# critical states
# ---------------------------------------------------------------------------------------------
def _peaks_for(cs: xr.Dataset, summaries: dict[str, TestSummary], groups):
    """Peak states of the tests the critical states came from (their ``source_group``, else /tests)."""
    src = cs.attrs.get("source_group")
    order = ([src] if src else []) + [p for p, _ in groups["tests"]] + [p for p, _ in groups["simulation"]]
    for p in order:
        if p in summaries and summaries[p].peaks is not None:
            return p, summaries[p].peaks
    return None, None


def critical_state_section(groups, summaries, figures: Figures) -> dict | None:
    """Critical states per material (flags and reasons), the CSL figure and the Mohr-Coulomb envelopes."""
    if not groups["critical_state"]:
        return None
    path, cs = groups["critical_state"][0]
    fits = (
        _first(groups, "fit_M"),
        determined_only(_first(groups, "fit_csl")),
        determined_only(_first(groups, "fit_grading_law")),
    )
    n = cs.sizes.get(TEST_DIM, 0)
    ok_all = _at_critical_state(cs)
    blocks = [
        para(
            f"{n} test(s) in {path}; {int(ok_all.sum())} at critical state, {int((~ok_all).sum())} flagged. "
            "Flagged tests ended while still dilating, contracting or changing stress; the reason is given "
            "per test."
        ),
        _critical_states_summary(cs),
    ]
    peaks = _peaks_for(cs, summaries, groups)
    for mat in materials(cs):
        sub = sel_material(cs, mat)
        blocks.append(heading(f"Material {mat}" if mat else "Critical states", anchor=f"cs-{slug(mat)}"))
        blocks.append(_critical_states_table(cs, sub, mat))
        if "p_cs" in sub and sub.sizes[TEST_DIM] > 0:
            blocks += _critical_state_figures(cs, mat, figures, fits, peaks)
    return dict(id="critical-states", title="Critical states", blocks=blocks)


def _at_critical_state(cs: xr.Dataset) -> np.ndarray:
    """The at_critical_state flags as booleans (all True when the group has none)."""
    if "at_critical_state" in cs:
        return np.array([as_bool(x) for x in cs["at_critical_state"].values], dtype=bool)
    return np.ones(cs.sizes.get(TEST_DIM, 0), bool)


def _critical_states_summary(cs: xr.Dataset) -> dict:
    """One row per material: tests, at critical state, flagged, mean and spread of eta_cs of the flag-free."""
    summ = []
    for mat in materials(cs):
        okm = _at_critical_state(sel_material(cs, mat))
        sub = sel_material(cs, mat)
        eta = _num(sub, "eta_cs")[okm] if okm.any() else np.array([np.nan])
        summ.append(
            [
                mat,
                int(okm.size),
                Cell(int(okm.sum()), "num ok"),
                Cell(int((~okm).sum()), "num bad" if (~okm).any() else "num"),
                float(np.nanmean(eta)) if np.isfinite(eta).any() else float("nan"),
                float(np.nanstd(eta)) if np.isfinite(eta).sum() > 1 else float("nan"),
            ]
        )
    return table(
        ["material", "tests", "at critical state", "flagged", "mean η_cs (flag-free)", "std η_cs"],
        summ,
        "Critical states per material",
        collapsed=False,
    )


def _critical_states_table(cs: xr.Dataset, sub: xr.Dataset, mat) -> dict:
    """Every critical state of one material with its spread over the window, flag and reason."""
    cols = [c for c in ("q_cs", "p_cs", "e_cs", "eta_cs") if c in cs]
    spread_of = {c: next((s for s in (f"{c}_std", f"{c}_spread", f"{c}_sd") if s in cs), None) for c in cols}
    names = {"q_cs": "q_cs [kPa]", "p_cs": "p′_cs [kPa]", "e_cs": "e_cs", "eta_cs": "η_cs"}
    m = sub.sizes[TEST_DIM]
    flags = _at_critical_state(sub).tolist()
    reasons = _str(sub, "reason", m)
    values = {c: _num(sub, c) for c in cols}
    spreads: dict[str, np.ndarray | None] = {c: _num(sub, s) if (s := spread_of[c]) else None for c in cols}
    rows = []
    keys = zip(
        _str(sub, "test_id", m), _num(sub, "Cu"), _num(sub, "confinement"), _str(sub, "drainage", m), _num(sub, "e0")
    )
    for i, (tid, cu, pc, dr, e0) in enumerate(keys):
        row = [tid, cu, pc, dr, e0]
        for c in cols:
            spread = spreads[c]
            se = spread[i] if spread is not None else None
            row.append(_spread_cell(values[c][i], se, positive=c in POSITIVE))
        row.append(flags[i])
        row.append(reasons[i] if not flags[i] and "reason" in sub.variables else "")
        rows.append(row)
    return table(
        ["test", "Cu", "confinement [kPa]", "drainage", "e0"]
        + [names[c] for c in cols]
        + ["at critical state", "reason"],
        rows,
        f"Critical states of {mat}".strip(),
    )


def _critical_state_figures(cs, mat, figures: Figures, fits, peaks) -> list[dict]:
    """The CSL figure of one material and its Mohr-Coulomb envelopes (or why there are none)."""
    fit_m, fit_csl, law = fits
    peaks_path, peak_states = peaks
    lines = "the fitted M line" if _fit_rows(fit_m, mat) is not None else ""
    if _fit_rows(fit_csl, mat) is not None or _fit_rows(law, mat) is not None:
        lines += (" and " if lines else "") + "the CSLs (Eq. 3)"
    blocks = [
        figures.draw(
            "critical states",
            mat,
            f"{mat}: critical states in q–p′ and e–log p′"
            + (f" with {lines}" if lines else "")
            + "; colour = Cu, marker = confinement",
            plot_csl,
            cs,
            fit_m,
            fit_csl,
            law=law if fit_csl is None else None,
            material=mat,
        )
    ]
    pm = sel_material(peak_states, mat) if peak_states is not None else None
    if pm is not None and pm.sizes[TEST_DIM]:
        blocks.append(
            figures.draw(
                "Mohr-Coulomb",
                mat,
                f"{mat}: Mohr circles at the peak stress ratio ({peaks_path}) and at critical "
                "state, Mohr-Coulomb envelopes (c′ = 0) with the friction angles at peak and at critical state",
                plot_mohr_coulomb,
                pm,
                cs,
                fit_m=_fit_rows(fit_m, mat),
                material=mat,
            )
        )
    else:
        blocks.append(
            para(
                f"No Mohr-Coulomb figure for {mat}: the peak states need the tests' samples "
                "(no tests group of this material).",
                cls="absent",
            )
        )
    return blocks


def _spread_cell(v, se, *, positive: bool) -> Cell:
    """A critical-state value with the spread of its final window (not a fit error: never "not determined")."""
    if is_missing(v):
        return Cell("—", "num")
    if positive and float(v) <= 0:
        return Cell(f"impossible ({fmt(float(v))} ≤ 0)", "num bad")
    if se is None or is_missing(se):
        return Cell(fmt(float(v)), "num")
    return Cell(f"{fmt(float(v))} ± {fmt(float(se), 2)}", "num")


# ---------------------------------------------------------------------------------------------
# fits
# ---------------------------------------------------------------------------------------------
def _index_dims(ds: xr.Dataset, names: Sequence[str]) -> tuple[str, ...]:
    dims: list[str] = []
    for n in names:
        for d in ds[n].dims:
            if str(d) not in dims:
                dims.append(str(d))
    return tuple(dims)


def param_names(ds: xr.Dataset) -> tuple[list[str], list[str], list[str]]:
    """(parameters, statistics, other) data variables of a fit dataset."""
    params: list[str] = []
    stats: list[str] = []
    other: list[str] = []
    for name in map(str, ds.data_vars):
        if name.endswith("_stderr") or name.endswith("_init") or name.endswith("_vary"):
            continue
        if name.endswith("_determined"):  # the flags show as "not determined" in the parameter cells
            continue
        if "corr" in name.lower():
            if ds[name].ndim >= 2 and not any(d in ("material", "Cu", "test") for d in ds[name].dims[-2:]):
                other.append(name)  # a matrix over two parameter dimensions
            else:
                stats.append(name)  # one correlation coefficient per fit
        elif f"{name}_stderr" in ds.data_vars:
            params.append(name)
        elif name.lower() in FIT_STATISTICS or ds[name].dtype.kind in "USOb" or name.lower().startswith("n_"):
            stats.append(name)
        else:
            params.append(name)
    return params, stats, other


def _iter_index(ds: xr.Dataset, dims: Sequence[str]):
    """Yield (labels dict, selection dict) over the product of ``dims``."""
    for combo in itertools.product(*[range(ds.sizes[d]) for d in dims]):
        sel = dict(zip(dims, combo))
        yield {d: (ds[d].values[i] if d in ds.coords else i) for d, i in sel.items()}, sel


def _is_report_attr(key: str, value) -> bool:
    return isinstance(value, str) and ("report" in key.lower() or "correl" in key.lower()) and bool(value.strip())


def _reasons_text(ds: xr.Dataset) -> str:
    """`` Why: ...`` from a fit's ``not_determined`` reasons (each distinct reason once), '' without."""
    if "not_determined" not in ds:
        return ""
    seen: list[str] = []
    for r in np.ravel(ds["not_determined"].values):
        for part in str(r).split("; "):
            if part and part not in seen:
                seen.append(part)
    return f" Why: {'; '.join(seen)}." if seen else ""


def fit_blocks(title: str, path: str, ds: xr.Dataset, anchor: str, *, skip_attrs=()) -> list[dict]:
    """Parameters (value ± standard error), statistics, correlations, settings and lmfit reports of a fit."""
    blocks = [heading(title, anchor=anchor)]
    params, stats, other = param_names(ds)
    desc = ds.attrs.get("description") or ds.attrs.get("title") or ds.attrs.get("long_name")
    if desc:
        blocks.append(para(str(desc)))
    if ds.attrs.get("warning"):
        blocks.append(para(f"Warning: {attr_text(ds.attrs['warning'])}", cls="warn"))
    if not params and not stats:
        blocks.append(para(f"{path} holds no parameters.", cls="absent"))
        return blocks
    blocks.append(_parameter_table(path, ds, params, stats))
    if stats:
        blocks.append(_statistics_table(ds, stats))
    for name in other:  # correlation matrices: rows = (fit index..., parameter), columns = parameters
        block = _correlation_table(ds, name)
        if block is not None:
            blocks.append(block)
    settings = [
        [k, attr_text(v)]
        for k, v in ds.attrs.items()
        if k not in ("title", "description", "long_name", "triaxds_kind", "warning", *skip_attrs)
        and not _is_report_attr(k, v)
    ]
    if settings:
        blocks.append(table(["setting", "value"], settings, "Fit settings", collapsed=len(settings) > 6))
    reports = [(k, v) for k, v in ds.attrs.items() if _is_report_attr(k, v)]
    if reports:
        text = "\n\n".join(f"[{k.removeprefix('fit_report_') or k}]\n{v.strip()}" for k, v in reports)
        blocks.append(pre(text, caption=f"lmfit report{'s' if len(reports) > 1 else ''} ({len(reports)})"))
    return blocks


def _at(ds: xr.Dataset, name: str, sel: dict) -> xr.DataArray:
    """``ds[name]`` at the fit index ``sel`` (over the dimensions it has)."""
    return ds[name].isel({d: i for d, i in sel.items() if d in ds[name].dims})


def _parameter_cell(ds: xr.Dataset, p: str, sel: dict):
    """(cell, value is given, not determined) of one parameter of one fit: never the value of a
    parameter the data do not fix."""
    da = _at(ds, p, sel)
    if da.ndim:
        return "…", False, False
    if da.dtype.kind not in "fiub":
        return da.values.item(), False, False
    v = float(da.values)
    se = None
    if f"{p}_stderr" in ds:
        sda = _at(ds, f"{p}_stderr", sel)
        se = float(sda.values) if sda.ndim == 0 else None
    fixed = f"{p}_vary" in ds and not as_bool(_at(ds, f"{p}_vary", sel).values)
    flag = _at(ds, f"{p}_determined", sel) if f"{p}_determined" in ds else None
    if (flag is not None and flag.ndim == 0 and int(flag.values) == 0) or ds[p].attrs.get("determined") == 0:
        return Cell("not determined", "num bad"), not is_missing(v), True
    c = value_cell(v, se, fixed=fixed, positive=p in POSITIVE)
    return c, not is_missing(v), "bad" in c.cls


def _parameter_table(path: str, ds: xr.Dataset, params: list, stats: list) -> dict:
    """The parameters of every fit, value ± standard error; the undetermined ones in red, not as results."""
    dims = _index_dims(ds, params) if params else _index_dims(ds, stats)
    rows, undetermined = [], 0
    for labels, sel in _iter_index(ds, dims):
        row = [fmt(v) for v in labels.values()]
        anyval = False
        for p in params:
            cell, given, bad = _parameter_cell(ds, p, sel)
            row.append(cell)
            anyval |= given
            undetermined += bad
        if anyval:
            rows.append(row)
    units = {p: ds[p].attrs.get("units") for p in params}
    cols = list(dims) + [f"{p} [{units[p]}]" if units[p] not in (None, "", "1") else p for p in params]
    return table(
        cols,
        rows,
        f"Parameters ({path}): value ± standard error",
        note=""
        if not undetermined
        else f"{undetermined} value(s) not determined by the data "
        "(standard error larger than the value) or impossible (≤ 0 where it must be positive): "
        "shown in red, not as results." + _reasons_text(ds),
    )


def _statistics_table(ds: xr.Dataset, stats: list) -> dict:
    """The fit statistics of every fit."""
    sdims = _index_dims(ds, stats)
    srows = []
    for labels, sel in _iter_index(ds, sdims):
        row = [fmt(v) for v in labels.values()]
        for s in stats:
            da = _at(ds, s, sel)
            row.append(da.values.item() if da.ndim == 0 else "…")
        srows.append(row)
    return table(list(sdims) + stats, srows, "Fit statistics")


def _correlation_table(ds: xr.Dataset, name: str) -> dict | None:
    """A correlation matrix as a table (|r| > 0.9 highlighted); None for a one-parameter fit or no values."""
    da = ds[name]
    d1, d2 = da.dims[-2:]
    if da.sizes[d1] < 2:  # a one-parameter fit has no correlations worth a table
        return None
    lead = [str(d) for d in da.dims[:-2]]
    pn1 = [str(x) for x in (da[d1].values if d1 in da.coords else range(da.sizes[d1]))]
    pn2 = [str(x) for x in (da[d2].values if d2 in da.coords else range(da.sizes[d2]))]
    crow: list[list] = []
    for labels, sel in _iter_index(ds[[name]], lead):
        vals = np.asarray(da.isel(sel).values, float)
        if not np.isfinite(vals).any():
            continue
        for i, pname in enumerate(pn1):
            if not np.isfinite(vals[i]).any():
                continue  # a fixed parameter has no correlations
            r: list = [fmt(v) for v in labels.values()] + [pname]
            for j in range(len(pn2)):
                v = vals[i, j]
                r.append(Cell(fmt(v, 3), "num" + (" strong" if np.isfinite(v) and i != j and abs(v) > 0.9 else "")))
            crow.append(r)
    if not crow:
        return None
    return table(lead + [""] + pn2, crow, f"Correlations of the parameters ({name}; |r| > 0.9 highlighted)")


def _routes_blocks(path: str, cmp: xr.Dataset) -> list[dict]:
    """The two-stage vs joint comparison stored by ``triaxds fit-csl`` (``/fits/csl_comparison``)."""
    blocks = [heading("Two-stage vs joint fit of Eq. 4", anchor="fit-compare")]
    if "param" in cmp.dims:
        rows = []
        for mat in materials(cmp):
            sub = sel_material(cmp, mat)
            for k, par in enumerate(str(x) for x in sub["param"].values):
                g = sub.isel(param=k)
                d, ds_ = _scalar(g, "difference"), _scalar(g, "difference_sigma")
                rows.append(
                    [
                        mat,
                        par,
                        value_cell(_scalar(g, "two_stage"), _scalar(g, "two_stage_stderr")),
                        value_cell(_scalar(g, "joint"), _scalar(g, "joint_stderr")),
                        d if d is not None else float("nan"),
                        ds_ if ds_ is not None else float("nan"),
                    ]
                )
        blocks.append(
            table(
                ["material", "parameter", "two-stage", "joint", "joint − two-stage", "difference / σ"],
                rows,
                f"Eq. 4 parameters by both routes ({path})",
            )
        )
    diffs = [v for v in ("e_c_max_abs_difference", "e_c_rms_difference") if v in cmp]
    if diffs:
        rows = [[mat] + [_scalar(sel_material(cmp, mat), v) for v in diffs] for mat in materials(cmp)]
        blocks.append(
            table(
                ["material"] + ["max |Δe_c|" if "max" in v else "rms Δe_c" for v in diffs],
                rows,
                "Difference of the critical void ratio over the data range (joint − two-stage)",
                collapsed=False,
            )
        )
    return blocks


#: the fit groups of the fits section, in order, with the title of their tables
FIT_KINDS = (
    ("fit_M", "Critical stress ratio M (q = M p′)"),
    ("fit_csl", "Critical-state lines, Eq. 3: e_c = e_ref − λ (p′/p_at)^ξ"),
    ("fit_grading_law", "Grading law, Eq. 4 (two-stage): e_ref, λ = a + b exp(−c Cu)"),
    ("fit_csl_joint", "Grading law, Eq. 4 (joint fit of all critical states)"),
)


def _difference(va: float | None, vb: float | None) -> float:
    """``vb - va``, NaN when either is missing."""
    return (vb - va) if va is not None and vb is not None else float("nan")


def _routes_rows(law: xr.Dataset, joint: xr.Dataset) -> list[list]:
    """Rows (material, parameter, two-stage, joint, difference) of the Eq. 4 parameters both fits hold."""
    names = [n for n in GRADING_LAW_NAMES if n in law and n in joint]
    rows = []
    for mat in dict.fromkeys(materials(law) + materials(joint)):
        a, b = _fit_rows(law, mat), _fit_rows(joint, mat)
        if a is None or b is None:
            continue
        for n in names:
            va, vb = _scalar(a, n), _scalar(b, n)
            rows.append(
                [
                    mat,
                    n,
                    value_cell(va, _scalar(a, f"{n}_stderr")),
                    value_cell(vb, _scalar(b, f"{n}_stderr")),
                    _difference(va, vb),
                ]
            )
    return rows


def _routes_side_by_side(law: xr.Dataset, joint: xr.Dataset) -> list[dict]:
    """Both routes of Eq. 4 in one table (when no stored comparison says it)."""
    rows = _routes_rows(law, joint)
    if not rows:
        return []
    return [
        heading("Two-stage vs joint fit of Eq. 4", anchor="fit-compare"),
        table(
            ["material", "parameter", "two-stage", "joint", "joint − two-stage"],
            rows,
            "Eq. 4 parameters by both routes",
        ),
    ]


def _has_gradings(fit_csl: xr.Dataset | None, mat: str) -> bool:
    """Whether the Eq. 3 fit of ``mat`` has a finite grading to put on a Cu axis."""
    one = _fit_rows(fit_csl, mat)
    return (
        one is not None
        and "Cu" in one.dims
        and one.sizes.get("Cu", 0) > 0
        and np.isfinite(np.asarray(one["Cu"].values, float)).any()
    )


def _grading_law_figure(figures: Figures, mat: str, fits: dict, shown: dict) -> list[dict]:
    """The grading-law figure of ``mat`` (its heading and figure), from the determined values ``shown`` of
    the fits that hold ``mat``; nothing when no fit does."""
    has_cu = _has_gradings(fits["csl"], mat)
    law = shown["law"] if _fit_rows(fits["law"], mat) is not None else None
    joint = shown["joint"] if _fit_rows(fits["joint"], mat) is not None else None
    if not has_cu and law is None and joint is None:
        return []
    caption = (
        f"{mat}: e_ref and λ against Cu, Eq. 3 per grading (error bars: 1 standard error) and the Eq. 4 curves".strip()
    )
    return [
        heading(f"Material {mat}" if mat else "Grading law", anchor=f"fitfig-{slug(mat)}"),
        figures.draw(
            "grading law",
            mat,
            caption,
            plot_grading_law,
            shown["csl"] if has_cu else None,
            law,
            material=mat,
            joint=joint,
        ),
    ]


def fits_section(groups, figures: Figures) -> dict | None:
    """Fits of M, Eq. 3 and Eq. 4 (tables), both routes of Eq. 4 side by side, the grading-law figures."""
    if not any(groups[k] for k, _ in FIT_KINDS) and not groups["fit_csl_comparison"]:
        return None
    blocks = []
    for kind, title in FIT_KINDS:
        for path, ds in groups[kind]:
            blocks.extend(fit_blocks(title, path, ds, anchor=f"fit-{slug(path)}"))
    for path, ds in groups["fit_csl_comparison"]:
        blocks.extend(_routes_blocks(path, ds))
    fits = {
        "csl": _first(groups, "fit_csl"),
        "law": _first(groups, "fit_grading_law"),
        "joint": _first(groups, "fit_csl_joint"),
    }
    if fits["law"] is not None and fits["joint"] is not None and not groups["fit_csl_comparison"]:
        blocks.extend(_routes_side_by_side(fits["law"], fits["joint"]))
    # the figures draw only what the data determine
    shown = {k: determined_only(d) for k, d in fits.items()}
    present = [d for d in fits.values() if d is not None]
    for mat in dict.fromkeys(m for d in present for m in materials(d)):
        blocks.extend(_grading_law_figure(figures, mat, fits, shown))
    return dict(id="fits", title="Fits: M, Eq. 3 and Eq. 4", blocks=blocks)


# ---------------------------------------------------------------------------------------------
# calibration
# ---------------------------------------------------------------------------------------------
#: parameters of a model's critical-state line: Eq. 3 (e_ref, lambda, xi), Eq. 4 (a_e ... c_lambda),
#: NorSand's semi-log (Gamma, lambda), Model-Ig's Eqs. 13-14 (p_ref, beta, dv, v0, v_g)
CSL_PARAMETERS = (
    "e_ref", "lam", "xi", "Gamma", "a_e", "b_e", "c_e", "a_lambda", "b_lambda", "c_lambda",
    "p_ref", "beta", "dv", "v0", "v_g",
)  # fmt: skip


def csl_rows(ds: xr.Dataset) -> list[list]:
    """Rows of the CSL a calibrated set uses: where it came from (the recipe's ``csl_source``), then each
    of its parameters with units (``lam`` shown as lambda), and the model's xi and p_at when they are
    options (Model-Cu)."""
    names = [k for k in CSL_PARAMETERS if k in ds.data_vars and ds[k].ndim == 0]
    if not names:
        return []
    rows = [["from", attr_text(ds.attrs.get("csl_source", "the starting parameters (no CSL step)"))]]
    for k in names:
        unit = str(ds[k].attrs.get("units", ""))
        rows.append(
            [
                "lambda" if k == "lam" else k,
                f"{float(ds[k].values):.5g}" + (f" {unit}" if unit not in ("", "1") else ""),
            ]
        )
    try:
        options = json.loads(ds.attrs.get("model", "{}"))
    except (TypeError, ValueError):
        options = {}
    for k in ("xi", "p_at"):
        if k not in names and isinstance(options, dict) and isinstance(options.get(k), (int, float)):
            rows.append([k, f"{options[k]:g}" + (" kPa" if k == "p_at" else "")])
    return rows


def calibration_section(groups) -> dict | None:
    """The calibrated parameter sets, one table each."""
    if not groups["calibration"]:
        return None
    blocks, summary = [], []
    for path, ds in groups["calibration"]:
        name = path.rstrip("/").split("/")[-1]
        blocks.append(heading(f"Parameter set {name}", anchor=f"cal-{slug(path)}"))
        info = [
            (k, ds.attrs[k])
            for k in (
                "model",
                "source",
                "material",
                "method",
                "tests",
                "vary",
                "fixed",
                "success",
                "message",
                "created",
            )
            if k in ds.attrs
        ]
        if info:
            blocks.append(table(["", ""], [[k, attr_text(v)] for k, v in info], "Calibration", collapsed=False))
        csl = csl_rows(ds)
        if csl:
            blocks.append(table(["", "value"], csl, "The CSL these parameters use", collapsed=False))
        params, stats, _ = param_names(ds)
        if params or stats:
            blocks.extend(
                fit_blocks("Parameters", path, ds, anchor=f"calp-{slug(path)}", skip_attrs=[k for k, _ in info])[1:]
            )
        else:  # parameters only as attributes (e.g. a model's to_dict)
            skip = {"triaxds_kind", "history", "schema", "Conventions"} | {k for k, _ in info}
            rows = [
                [k, attr_text(v)]
                for k, v in ds.attrs.items()
                if k not in skip and (not isinstance(v, str) or len(v) < 200)
            ]
            blocks.append(table(["parameter", "value"], rows, "Parameters"))
        for key, val in ds.attrs.items():
            if isinstance(val, str) and len(val) >= 200 and key != "history":
                blocks.append(pre(val, caption=key))
        summary.append(
            [
                path,
                attr_text(ds.attrs.get("model", ds.attrs.get("source", "—"))),
                attr_text(ds.attrs.get("material", "—")),
                len(params),
            ]
        )
    blocks.insert(
        0, table(["group", "model", "material", "parameters"], summary, "Calibrated parameter sets", collapsed=False)
    )
    return dict(id="calibration", title="Calibrated parameter sets", blocks=blocks)


# ---------------------------------------------------------------------------------------------
# comparison
# ---------------------------------------------------------------------------------------------
def condition_pages(conds: list) -> list[tuple[list, str]]:
    """The comparison's figures of ``conds``: every condition, :data:`MAX_PANELS` a figure, each with
    its caption note ("conditions 13-18 of 18"); above :data:`MAX_CONDITIONS`, one figure of
    :data:`MAX_PANELS` evenly spread conditions, and the note says how many are shown."""
    n = len(conds)
    if n > MAX_CONDITIONS:
        shown = spread(conds, MAX_PANELS)
        return [(shown, f" (showing {len(shown)} of {n} conditions, evenly spread)")]
    if n <= MAX_PANELS:
        return [(list(conds), "")]
    return [
        (list(conds[i : i + MAX_PANELS]), f" (conditions {i + 1}-{min(i + MAX_PANELS, n)} of {n})")
        for i in range(0, n, MAX_PANELS)
    ]


def _ranked(cmp: xr.Dataset):
    """Ranked candidates (:func:`triaxds.compare.ranked_table`) as a DataFrame, or None for a foreign layout."""
    try:
        return ranked_table(cmp)
    except (TriaxdsError, KeyError, ValueError):  # a foreign comparison layout: the generic tables still show it
        return None


#: attributes of a comparison that name tests it could not pair, with their labels in the report
_UNMATCHED_LABELS = {
    "unmatched_reference_tests": "Reference tests without a match",
    "unmatched_candidate_tests": "Simulated tests matching no reference test",
    "ambiguous_matches": "Ambiguous matches (the closest e0 was used)",
    "unmatched": "Unmatched tests",
}


def comparison_table_blocks(path: str, cmp: xr.Dataset) -> list[dict]:
    """Comparison metrics: candidates ranked (overall and per material) and the per-test table (folded)."""
    num = [v for v in cmp.data_vars if cmp[v].dtype.kind in "fiu" and cmp[v].ndim >= 1]
    if "candidate" in cmp.dims and "test" in cmp.dims:
        blocks = _ranking_blocks(cmp) + [_per_test_candidate_table(path, cmp, num)]
    elif num:
        blocks = _flat_metric_blocks(path, cmp, num)
    else:
        blocks = [para(f"{path} holds no numeric metrics.", cls="absent")]
    return blocks + _comparison_notes(cmp)


def _ranking_blocks(cmp: xr.Dataset) -> list[dict]:
    """The ranked candidates, overall and per material (none where a material cannot be ranked)."""
    mats = materials(cmp)
    frames = []
    for mat in [""] if len(mats) == 1 else [""] + mats:
        r = _ranked(cmp if mat == "" else sel_material(cmp, mat))
        if r is None:
            return []
        r.insert(0, "material", mat or ("all" if len(mats) > 1 else mats[0]))
        frames.append(r)
    df = pd.concat(frames, ignore_index=True)
    df = df[[c for c in df.columns if not df[c].isna().all()]]
    return [
        para(
            "Score = mean over every reference test of the mean of the normalised RMSE of q and "
            "of the volumetric variable (e, else ε_v; u for undrained tests), a test the candidate "
            "failed or did not predict scoring 1; rank 1 is the best score. score_complete: the same "
            "over the completed tests only. Errors are candidate minus reference."
        ),
        table(list(df.columns), df.itertuples(index=False), "Ranked candidates", collapsed=len(df) > 3 * OPEN_ROWS),
    ]


def _per_test_candidate_table(path: str, cmp: xr.Dataset, num: list) -> dict:
    """One row per reference test and candidate: the test's keys and every metric with a finite value."""
    keys = [c for c in ("test_id", "material", "Cu", "confinement", "drainage", "e0") if c in cmp.variables]
    metrics = [v for v in num if set(cmp[v].dims) == {"test", "candidate"}]
    metrics = [v for v in metrics if np.isfinite(np.asarray(cmp[v].values, float)).any()]
    cands = [str(c) for c in cmp["candidate"].values]
    kv = [np.asarray(cmp[k].values) for k in keys]
    mv = [np.asarray(cmp[v].transpose("test", "candidate").values) for v in metrics]
    rows = []
    for i in range(cmp.sizes["test"]):
        for c, cand in enumerate(cands):
            row = [k[i] for k in kv] + [cand] + [m[i, c] for m in mv]
            rows.append([x.item() if isinstance(x, np.generic) else x for x in row])
    return table(keys + ["candidate"] + metrics, rows, f"Per-test metrics ({path})", collapsed=True)


def _flat_metric_blocks(path: str, cmp: xr.Dataset, num: list) -> list[dict]:
    """A comparison without candidates: mean metrics per group (material, candidate, ...) and the rows."""
    blocks = []
    df = cmp[num].to_dataframe().reset_index().dropna(subset=num, how="all")
    group_cols = [c for c in ("material", "candidate", "source", "model", "variable") if c in df.columns]
    if group_cols:
        g = df.groupby(group_cols, dropna=False)[num].mean(numeric_only=True).reset_index()
        blocks.append(
            table(
                group_cols + [f"mean {n}" for n in num],
                g[group_cols + num].itertuples(index=False),
                "Mean metrics",
                collapsed=False,
            )
        )
    order = [c for c in df.columns if c not in num] + num
    blocks.append(table(order, df[order].itertuples(index=False), f"Per-test metrics ({path})", collapsed=True))
    return blocks


def _comparison_notes(cmp: xr.Dataset) -> list[dict]:
    """The tests a comparison could not pair, and its other settings (folded)."""
    blocks = []
    for key, label in _UNMATCHED_LABELS.items():
        val = cmp.attrs.get(key)
        if val is not None and str(attr_text(val)).strip():
            blocks.append(para(f"{label}: {attr_text(val)}", cls="absent"))
    settings = [
        [k, attr_text(v)] for k, v in cmp.attrs.items() if k not in ("title", "triaxds_kind", *_UNMATCHED_LABELS)
    ]
    if settings:
        blocks.append(table(["setting", "value"], settings, "Comparison settings", collapsed=True))
    return blocks


def _with_samples(sets) -> list[tuple[str, xr.Dataset]]:
    """The (path, dataset) of the tests groups that hold samples (test x step)."""
    return [(p, ds) for p, ds in sets if TEST_DIM in ds.dims and ds.sizes.get("step", 0)]


def _tests_of(sets, mat: str) -> list[xr.Dataset]:
    """The tests of ``mat`` in each of the groups ``sets`` that has any."""
    return [d for d in (sel_material(ds, mat) for _, ds in sets) if d.sizes[TEST_DIM]]


def _sorted_conditions(sets: list[xr.Dataset]) -> list:
    """The conditions (Cu, p'0, drainage, e0) of the tests, sorted (an unknown e0 first)."""
    return sorted(
        {c for d in sets for c in conditions(d)}, key=lambda c: (c[0], c[1], c[2], np.nan_to_num(c[3], nan=-1.0))
    )


def _fig21_figures(figures: Figures, mat: str, tests: list[xr.Dataset], drains: list[str], srcs: str) -> list[dict]:
    """The paper's Fig. 21 layout per drainage: every test of each condition."""
    return [
        figures.draw(
            f"data vs models, {dr}",
            mat,
            f"{mat}, {dr}: q–ε_a and e–log p′ per grading, confinement and e0; every test of {srcs}",
            plot_comparison,
            tests,
            material=mat,
            drainage=dr,
        )
        for dr in drains
    ]


def _small_multiples(figures: Figures, mat: str, tests: list[xr.Dataset], conds: list, srcs: str) -> list[dict]:
    """Pages of one panel per condition, of q–ε_a and (when a void ratio or ε_v is recorded) e–log p′."""
    has_volume = any(v in d.variables for d in tests for v in ("e", "eps_v"))
    whats = [("q", "q–ε_a")] + ([("e", "e–log p′")] if has_volume else [])
    return [
        figures.draw(
            f"data vs models, {label}",
            mat,
            f"{mat}: {label}, every test of each condition shown, {srcs}{note}",
            plot_comparison_panels,
            tests,
            what=what,
            conds=shown,
        )
        for what, label in whats
        for shown, note in condition_pages(conds)
    ]


def _material_comparison(figures: Figures, mat: str, refs, sim_sets) -> list[dict]:
    """The data-vs-models figures of one material (none without a simulation of it): the Fig. 21 layout
    when every drainage has few conditions, else small multiples."""
    ref_m, sim_m = _tests_of(refs, mat), _tests_of(sim_sets, mat)
    if not sim_m:
        return []
    # the conditions of the data, or of the simulations when there are no data
    conds = _sorted_conditions(ref_m or sim_m)
    tests = ref_m + sim_m
    srcs = fmt_list(str(s) for d in tests for s in _str(d, "source"))
    blocks = [heading(f"Material {mat}" if mat else "Data vs models", anchor=f"cmp-{slug(mat)}")]
    drains = list(dict.fromkeys(c[2] for c in conds))
    if all(sum(c[2] == dr for c in conds) <= FIG21_MAX_ROWS for dr in drains):
        return blocks + _fig21_figures(figures, mat, tests, drains, srcs)
    return blocks + _small_multiples(figures, mat, tests, conds, srcs)


def comparison_section(groups, summaries, figures: Figures) -> dict | None:
    """Data vs models per material: the Fig. 21 layout for small programmes, small multiples for large ones."""
    if not groups["comparison"] and not groups["simulation"]:
        return None
    blocks = []
    refs, sim_sets = _with_samples(groups["tests"]), _with_samples(groups["simulation"])
    if sim_sets:
        mats = dict.fromkeys(m for p, _ in refs + sim_sets for m in materials(summaries[p].coords))
        for mat in mats:
            blocks.extend(_material_comparison(figures, mat, refs, sim_sets))
    for path, cmp in groups["comparison"]:
        blocks.append(heading("Comparison metrics", anchor=f"cmpt-{slug(path)}"))
        blocks.extend(comparison_table_blocks(path, cmp))
    if not blocks:
        return None
    models = sorted({str(s) for _, ds in sim_sets for s in _str(ds, "source")})
    return dict(id="comparison", title="Data vs " + (", ".join(models) if models else "models"), blocks=blocks)


# ---------------------------------------------------------------------------------------------
# provenance
# ---------------------------------------------------------------------------------------------
def sha256(path: Path) -> str:
    """SHA-256 of a file, read in 1 MiB pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for piece in iter(lambda: fh.read(1 << 20), b""):
            h.update(piece)
    return h.hexdigest()


def provenance_section(tree, archive_path, inputs, settings) -> dict:
    """Versions, settings, input files with checksums, the archive's attributes and history."""
    blocks = []
    rows = [
        ["triaxds version", __version__],
        ["report created (UTC)", _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()],
        ["Python", platform.python_version()],
    ]
    for mod in ("numpy", "xarray", "lmfit", "matplotlib", "jinja2"):
        m = sys.modules.get(mod)
        if m is None:
            try:
                m = importlib.import_module(mod)
            except ImportError:
                continue
        rows.append([mod, getattr(m, "__version__", "?")])
    for k, v in settings.items():
        rows.append([f"setting: {k}", attr_text(v)])
    blocks.append(table(["", ""], rows, "Report", collapsed=False))
    files = []
    if archive_path is not None:
        files.append(["archive", archive_path.name, archive_path.stat().st_size, Cell(sha256(archive_path), "hash")])
    for f in inputs:
        files.append(["input", f.name, f.stat().st_size, Cell(sha256(f), "hash")])
    if files:
        blocks.append(table(["role", "file", "size [bytes]", "SHA-256"], files, "Input files", collapsed=False))
    attrs = dict(tree.attrs)
    if attrs:
        hist = attrs.pop("history", None)
        arows = [[k, attr_text(v)] for k, v in attrs.items()]
        if arows:
            blocks.append(table(["attribute", "value"], arows, "Archive attributes"))
        if hist:
            blocks.append(
                pre(attr_text(hist) if not isinstance(hist, str) else hist, caption="Archive history", collapsed=False)
            )
    grows = []
    for node in tree.subtree:
        if node.path == "/":
            continue
        for k in (
            "history",
            "created",
            "date_created",
            "triaxds_version",
            "settings",
            "source_file",
            "input_files",
            "sha256",
        ):
            if k in node.attrs:
                grows.append([node.path, k, attr_text(node.attrs[k])])
    if grows:
        blocks.append(table(["group", "attribute", "value"], grows, "Group provenance"))
    return dict(id="provenance", title="Provenance", blocks=blocks)


__all__ = [
    "FIT_STATISTICS",
    "POSITIVE",
    "calibration_section",
    "comparison_section",
    "comparison_table_blocks",
    "critical_state_section",
    "determined_only",
    "fit_blocks",
    "fits_section",
    "inventory_section",
    "materials",
    "param_names",
    "provenance_section",
    "sel_material",
    "sha256",
]
