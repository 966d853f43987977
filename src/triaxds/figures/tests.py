"""The plots lab users draw of triaxial tests, one function each, and an overview that puts them together.

==================================  ==========================================  ===========
function                            plot                                        tests drawn
==================================  ==========================================  ===========
:func:`plot_deviator_stress`        q - eps_a                                   all
:func:`plot_volumetric_strain`      eps_v - eps_a                               drained
:func:`plot_pore_pressure`          excess pore pressure u - eps_a              undrained
:func:`plot_mean_stress`            p' - eps_a                                  undrained
:func:`plot_stress_ratio`           q/p' - eps_a (and M)                        all
:func:`plot_stress_path`            q - p' with the CSL q = M p'                all
:func:`plot_void_ratio`             e - log p' with the CSL (Eq. 3) and NCL     all
:func:`plot_tests`                  the above on one figure                     all
==================================  ==========================================  ===========

Every test of the dataset is drawn (curves thinned to at most :data:`~triaxds.figures.base.MAX_VERTICES`
vertices), coloured by grading (a legend, or a colour bar when there are many) with the confinement or the
drainage as line style; stresses in kPa, strains in %.  Each function takes ``ax=`` (the overview ``fig=``)
and returns the figure, which Jupyter shows inline.  A lazy dataset (``open_archive(path, chunks={})``) is
read block by block, so an archive larger than memory can be drawn.

Conventions: compression positive; q = sigma'_a - sigma'_r; the void ratio comes from ``e``, else from
``e0`` and ``eps_v`` (:func:`triaxds.critical_state.void_ratio`); the CSL in e - log p' is Eq. 3 of Li, Liu,
Dano & Hicher, J. Eng. Mech. (:func:`triaxds.equations.critical_void_ratio`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr
from matplotlib.cm import ScalarMappable
from matplotlib.lines import Line2D

from ..compare import KEY_RTOL
from ..critical_state import stress_ratio, void_ratio
from ..equations import P_AT, XI_PAPER, critical_void_ratio, grading_law
from ..exceptions import SchemaError
from ..results import as_dataset
from ..schema import TEST_DIM
from .base import (
    Encoding,
    add_curves,
    axes_for,
    figure_inches,
    fit_row,
    grid_figure,
    iter_test_blocks,
    label,
    line_width,
    log_stress_axis,
    padded_log_range,
    per_test,
    root_figure,
    scale,
    style_axes,
    thin_rows,
    vertices_per_curve,
)


@dataclass(frozen=True)
class Panel:
    """One kind of plot: y against x for the tests of one drainage (or all)."""

    x: str
    y: str
    needs: tuple[str, ...]
    drainage: str | None = None
    xlog: bool = False
    title: str = ""


PANELS = {
    "q-eps_a": Panel("eps_a", "q", ("eps_a", "q"), title="deviator stress"),
    "eps_v-eps_a": Panel("eps_a", "eps_v", ("eps_a", "eps_v"), "drained", title="volumetric strain (drained)"),
    "u-eps_a": Panel("eps_a", "u", ("eps_a", "u"), "undrained", title="excess pore pressure (undrained)"),
    "p-eps_a": Panel("eps_a", "p", ("eps_a", "p"), "undrained", title="mean effective stress (undrained)"),
    "eta-eps_a": Panel("eps_a", "eta", ("eps_a", "q", "p"), title="stress ratio"),
    "q-p": Panel("p", "q", ("p", "q"), title="stress paths"),
    "e-p": Panel("p", "e", ("eps_a", "p", "e", "eps_v"), xlog=True, title="void ratio"),
}


def _values(block: xr.Dataset, name: str) -> np.ndarray:
    if name == "eta":
        return np.asarray(stress_ratio(block).values, float)
    if name == "e":
        return np.asarray(void_ratio(block)[0].values, float)
    return np.asarray(block[name].values, float) * scale(name)


def _has(ds: xr.Dataset, panel: Panel) -> bool:
    if panel.y == "e":
        return (
            "e" in ds.variables
            or ("eps_v" in ds.variables and "e0" in ds.variables)
            or ("e0" in ds.variables and "drainage" in ds.variables)
        )
    return all(v in ds.variables for v in panel.needs)


def _mask(coords: xr.Dataset, panel: Panel) -> np.ndarray:
    if panel.drainage is None or "drainage" not in coords.variables:
        return np.ones(coords.sizes[TEST_DIM], bool)
    return np.asarray(coords["drainage"].values).astype(str) == panel.drainage


class _Drawn:
    """What was drawn on one panel (for the axes limits, the checks and the legend)."""

    def __init__(self):
        self.n = 0
        self.x_pos: list[float] = []


def _draw(ds: xr.Dataset, panels: dict, enc: Encoding, lw: float) -> dict:
    """Draw every test of ``ds`` on the axes of ``panels`` ({kind: ax}), reading ``ds`` block by block."""
    needs = sorted({v for k in panels for v in PANELS[k].needs} | {"eps_a"})
    drawn = {k: _Drawn() for k in panels}
    n_vertices = vertices_per_curve(enc.n)
    for block in iter_test_blocks(ds, needs):
        colours, styles = enc.colours(block), enc.styles(block)
        for kind, ax in panels.items():
            panel = PANELS[kind]
            use = np.flatnonzero(_mask(block, panel))
            if use.size == 0:
                continue
            x, y = _values(block, panel.x)[use], _values(block, panel.y)[use]
            if panel.xlog:  # a logarithmic axis shows positive stresses only
                x = np.where(x > 0, x, np.nan)
            curves = thin_rows(x, y, n_vertices)
            got = [(c, colours[i], styles[i]) for c, i in zip(curves, use) if c[0].size]
            if got:
                d = drawn[kind]
                d.n += add_curves(ax, [g[0] for g in got], [g[1] for g in got], [g[2] for g in got], lw=lw)
                if panel.xlog:
                    xs = np.concatenate([g[0][0] for g in got])
                    d.x_pos += [float(xs.min()), float(xs.max())]
    return drawn


def _finish(ax, kind: str, drawn: _Drawn, *, title: bool) -> None:
    panel = PANELS[kind]
    ax.set_xlabel(label(panel.x), fontsize=9)
    ax.set_ylabel(label(panel.y), fontsize=9)
    if panel.xlog and drawn.x_pos:
        log_stress_axis(ax, *padded_log_range(drawn.x_pos, 1.1))
    if not panel.xlog and drawn.n and ax.dataLim.x0 >= 0:
        ax.set_xlim(left=0)
    if panel.y in ("q", "p", "eta") and drawn.n and ax.dataLim.y0 >= 0:
        ax.set_ylim(bottom=0)
    if title:
        ax.set_title(panel.title, fontsize=9)
    style_axes(ax)


# ---------------------------------------------------------------------------------------------
# critical-state lines drawn over the tests
# ---------------------------------------------------------------------------------------------
def _m_values(fit_m, M, materials) -> dict:
    """{material: (M, stderr or nan)} from a fit_M result, a number, or a {material: M} mapping."""
    if M is not None:
        if isinstance(M, dict):
            return {str(k): (float(v), np.nan) for k, v in M.items() if str(k) in materials}
        return {m: (float(M), np.nan) for m in materials}
    if fit_m is None:
        return {}
    out = {}
    for m in materials:
        one = fit_row(fit_m, m)
        if one is not None:
            out[m] = (float(one["M"]), float(one["M_stderr"]) if "M_stderr" in one else np.nan)
    return out


def _m_text(m, se) -> str:
    return f"M = {m:.3f}" + (f" ± {se:.2g}" if np.isfinite(se) else "")


def _csl_q_p(ax, ms: dict) -> list:
    extra = []
    x0, x1 = ax.get_xlim()
    y1 = ax.get_ylim()[1]
    for k, (mat, (m, se)) in enumerate(ms.items()):
        pmax = max(x1, 1e-9)
        pp = np.array([0.0, pmax])
        ls = ("-", "--", ":")[k % 3]
        ax.plot(pp, m * pp, color="black", lw=1.1, ls=ls, zorder=4)
        name = f"CSL q = M p', {_m_text(m, se)}" + (f" ({mat})" if len(ms) > 1 else "")
        extra.append((Line2D([], [], color="black", lw=1.1, ls=ls), name))
    ax.set_xlim(x0, x1)
    ax.set_ylim(0, y1)
    return extra


def _m_lines(ax, ms: dict) -> list:
    extra = []
    for k, (mat, (m, se)) in enumerate(ms.items()):
        ls = ("-", "--", ":")[k % 3]
        ax.axhline(m, color="black", lw=1.0, ls=ls, zorder=4)
        extra.append(
            (
                Line2D([], [], color="black", lw=1.0, ls=ls),
                f"critical state {_m_text(m, se)}" + (f" ({mat})" if len(ms) > 1 else ""),
            )
        )
    return extra


def _eq3_sets(fit, coords: xr.Dataset) -> list[tuple[str, float, float, float, float, float]]:
    """(material, Cu, e_ref, lambda, xi, p_at) for every (material, Cu) of the tests that ``fit`` describes.

    ``fit`` is an Eq. 3 fit per grading (:func:`~triaxds.critical_state.fit_csl`: ``e_ref``, ``lambda`` on
    material x Cu), or a grading law (:func:`~triaxds.critical_state.fit_grading_law` or
    :func:`~triaxds.critical_state.fit_csl_joint`: Eq. 4 parameters per material), or a mapping of one
    ``e_ref``, ``lambda`` (and ``xi``) for every test.
    """
    pairs = list(
        dict.fromkeys(
            zip(np.asarray(coords["material"].values).astype(str), np.round(np.asarray(coords["Cu"].values, float), 9))
        )
    )
    if isinstance(fit, dict):
        return [
            (
                m,
                c,
                float(fit["e_ref"]),
                float(fit["lambda"]),
                float(fit.get("xi", XI_PAPER)),
                float(fit.get("p_at", P_AT)),
            )
            for m, c in pairs
        ]
    ds = as_dataset(fit)
    p_at = float(ds.attrs.get("p_at", P_AT))
    mats = [str(x) for x in np.atleast_1d(ds["material"].values)]
    out = []
    for m, c in pairs:
        if m not in mats:
            continue
        one = ds.isel(material=mats.index(m))
        if "e_ref" in one and "Cu" in one.dims:
            cus = np.asarray(one["Cu"].values, float)
            hit = np.flatnonzero(np.isclose(cus, c, rtol=KEY_RTOL, atol=0.0))
            if hit.size == 0:
                continue
            g = one.isel(Cu=int(hit[0]))
            xi = float(g["xi"]) if "xi" in g else XI_PAPER
            out.append((m, c, float(g["e_ref"]), float(g["lambda"]), xi, p_at))
        elif "a_e" in one:
            e_ref = float(grading_law(c, float(one["a_e"]), float(one["b_e"]), float(one["c_e"])))
            lam = float(grading_law(c, float(one["a_lambda"]), float(one["b_lambda"]), float(one["c_lambda"])))
            xi = float(one["xi"]) if "xi" in one and np.isfinite(float(one["xi"])) else XI_PAPER
            out.append((m, c, e_ref, lam, xi, p_at))
    return [s for s in out if all(np.isfinite(s[2:]))]


def _eq3_curves(ax, sets, enc: Encoding, coords, *, ls: str, name: str, callable_=None) -> list:
    """Draw Eq. 3 curves (positive void ratios only) over the p' range of the axes."""
    lo, hi = ax.get_xlim()
    pp = np.geomspace(max(lo, 1e-6), hi, 120)
    if callable_ is not None:
        e = np.asarray(callable_(pp), float)
        ax.plot(pp, np.where(e > 0, e, np.nan), color="black", lw=1.2, ls=ls, zorder=4)
        return [(Line2D([], [], color="black", lw=1.2, ls=ls), name)]
    if not sets:
        return []
    for _mat, cu, e_ref, lam, xi, p_at in sets:
        colour = enc.colour_of_value(cu) if enc.color_by == "Cu" else "black"
        e = critical_void_ratio(pp, e_ref, lam, xi, p_at)
        ax.plot(pp, np.where(e > 0, e, np.nan), color=colour, lw=1.2, ls=ls, zorder=4)
    suffix = " per Cu" if len({s[1] for s in sets}) > 1 else ""
    return [(Line2D([], [], color="black", lw=1.2, ls=ls), name + suffix)]


def _lines_e_p(ax, enc, coords, csl, law, ncl) -> list:
    extra = []
    if csl is not None or law is not None:
        sets = _eq3_sets(csl if csl is not None else law, coords)
        extra += _eq3_curves(ax, sets, enc, coords, ls="-", name="CSL, Eq. 3")
    if ncl is not None:
        if callable(ncl):
            extra += _eq3_curves(ax, [], enc, coords, ls="-.", name="NCL", callable_=ncl)
        else:
            extra += _eq3_curves(ax, _eq3_sets(ncl, coords), enc, coords, ls="-.", name="NCL")
    return extra


# ---------------------------------------------------------------------------------------------
# one plot each
# ---------------------------------------------------------------------------------------------
def _single(
    kind: str, ds, *, ax, color_by, style_by, legend, fit_m=None, M=None, csl=None, law=None, ncl=None, what: str
):
    ds = _as_tests(ds, what)
    panel = PANELS[kind]
    if not _has(ds, panel):
        missing = [v for v in panel.needs if v not in ds.variables]
        raise SchemaError(f"{what}: the tests have no {', '.join(repr(v) for v in missing)}")
    coords = per_test(ds)
    sub = coords.isel({TEST_DIM: np.flatnonzero(_mask(coords, panel))})
    if sub.sizes[TEST_DIM] == 0:
        raise SchemaError(f"{what}: no {panel.drainage} tests among the {coords.sizes[TEST_DIM]} given")
    fig, ax = axes_for(ax, figsize=(5.6, 3.6))
    enc = Encoding(sub, color_by, style_by)
    data = ds.isel({TEST_DIM: np.flatnonzero(_mask(coords, panel))})
    drawn = _draw(data, {kind: ax}, enc, line_width(sub.sizes[TEST_DIM]))[kind]
    _finish(ax, kind, drawn, title=False)
    extra = _extras(ax, kind, enc, sub, fit_m, M, csl, law, ncl)
    if legend:
        enc.legend(ax, extra=extra)
    return fig


def _extras(ax, kind, enc, coords, fit_m, M, csl, law, ncl) -> list:
    mats = list(dict.fromkeys(np.asarray(coords["material"].values).astype(str))) if "material" in coords else []
    if kind == "q-p":
        return _csl_q_p(ax, _m_values(fit_m, M, mats))
    if kind == "eta-eps_a":
        return _m_lines(ax, _m_values(fit_m, M, mats))
    if kind == "e-p":
        return _lines_e_p(ax, enc, coords, csl, law, ncl)
    return []


def _as_tests(ds, what: str) -> xr.Dataset:
    if not isinstance(ds, xr.Dataset) or TEST_DIM not in ds.dims or "eps_a" not in ds.variables:
        raise SchemaError(f"{what}: expected a tests dataset (test x step with eps_a), got {type(ds).__name__}")
    if ds.sizes[TEST_DIM] == 0:
        raise SchemaError(f"{what}: the dataset holds no tests")
    return ds


_COMMON_PARAMETERS = """
    ds : tests dataset (schema ``triaxds-1.0``; lazy datasets are read block by block)
    ax : matplotlib axes to draw on (default: a new figure)
    color_by : test key for the colour (default ``"auto"``: Cu, else confinement, else e0)
    style_by : test key for the line style (default ``"auto"``: drainage when mixed, else confinement)
    legend : draw the legend / colour bar beside the axes

    Returns
    -------
    matplotlib.figure.Figure
"""


def _doc(fn):
    """Append the parameters every single-plot function shares to its docstring."""
    fn.__doc__ = fn.__doc__.rstrip() + _COMMON_PARAMETERS
    return fn


_M_PARAMETERS = """
    fit_m : :func:`~triaxds.critical_state.fit_M` result (M per material), optional
    M : critical stress ratio [-] (a number or {material: M}), instead of ``fit_m``"""


def _curve_plot(kind: str, name: str, doc: str):
    """The single-plot function ``name`` of the curves of panel ``kind`` (:data:`PANELS`), documented ``doc``."""

    def plot(ds, *, ax=None, color_by="auto", style_by="auto", legend=True):
        return _single(kind, ds, ax=ax, color_by=color_by, style_by=style_by, legend=legend, what=name)

    plot.__name__ = plot.__qualname__ = name
    plot.__doc__ = doc + "\n\n    Parameters\n    ----------"
    return _doc(plot)


def _m_plot(kind: str, name: str, doc: str):
    """The single-plot function ``name`` of panel ``kind`` with the critical stress ratio M (from ``fit_m`` or
    ``M``), documented ``doc``."""

    def plot(ds, *, fit_m=None, M=None, ax=None, color_by="auto", style_by="auto", legend=True):
        return _single(
            kind, ds, ax=ax, color_by=color_by, style_by=style_by, legend=legend, fit_m=fit_m, M=M, what=name
        )

    plot.__name__ = plot.__qualname__ = name
    plot.__doc__ = doc + "\n\n    Parameters\n    ----------" + _M_PARAMETERS
    return _doc(plot)


plot_deviator_stress = _curve_plot(
    "q-eps_a", "plot_deviator_stress", "Deviator stress q [kPa] against axial strain eps_a [%] of every test."
)
plot_volumetric_strain = _curve_plot(
    "eps_v-eps_a",
    "plot_volumetric_strain",
    "Volumetric strain eps_v [%] (compression positive) against axial strain eps_a [%] of the drained tests.",
)
plot_pore_pressure = _curve_plot(
    "u-eps_a",
    "plot_pore_pressure",
    "Excess pore pressure u [kPa] against axial strain eps_a [%] of the undrained tests.",
)
plot_mean_stress = _curve_plot(
    "p-eps_a",
    "plot_mean_stress",
    "Mean effective stress p' [kPa] against axial strain eps_a [%] of the undrained tests.",
)
plot_stress_ratio = _m_plot(
    "eta-eps_a",
    "plot_stress_ratio",
    "Stress ratio eta = q/p' [-] against axial strain eps_a [%], with the critical stress ratio M.",
)
plot_stress_path = _m_plot(
    "q-p",
    "plot_stress_path",
    "Effective stress paths q [kPa] against p' [kPa], with the critical-state line q = M p'.\n\n"
    "    Drained paths with constant radial stress rise with slope 3; undrained paths bend towards the CSL.",
)


@_doc
def plot_void_ratio(ds, *, csl=None, law=None, ncl=None, ax=None, color_by="auto", style_by="auto", legend=True):
    r"""Void ratio e [-] against mean effective stress p' [kPa] (logarithmic), with the CSL and the NCL.

    The CSL is Eq. 3, :math:`e_c = e_{ref} - \lambda (p'/p_{at})^\xi`, drawn for every grading of the tests
    (in the grading's colour when the colour is Cu); only positive void ratios are drawn.

    Parameters
    ----------
    csl : :func:`~triaxds.critical_state.fit_csl` result (Eq. 3 per material and Cu), optional
    law : :func:`~triaxds.critical_state.fit_grading_law` or :func:`~triaxds.critical_state.fit_csl_joint`
        result (Eq. 4), used for the CSL when ``csl`` is not given
    ncl : normal compression line: a callable ``e(p')`` [kPa -> 1], a mapping ``{"e_ref", "lambda", "xi"}``
        of the power form of Eq. 3, or a fit dataset laid out like ``csl``; optional"""
    return _single(
        "e-p",
        ds,
        ax=ax,
        color_by=color_by,
        style_by=style_by,
        legend=legend,
        csl=csl,
        law=law,
        ncl=ncl,
        what="plot_void_ratio",
    )


# ---------------------------------------------------------------------------------------------
# the overview
# ---------------------------------------------------------------------------------------------
def overview_panels(ds: xr.Dataset) -> list[str]:
    """The plots :func:`plot_tests` draws for ``ds``: those its variables and drainage conditions allow."""
    coords = per_test(ds)
    drain = set(np.asarray(coords["drainage"].values).astype(str)) if "drainage" in coords else {"drained"}
    kinds = ["q-eps_a", "eps_v-eps_a", "u-eps_a", "p-eps_a", "eta-eps_a", "q-p", "e-p"]
    out = []
    for k in kinds:
        p = PANELS[k]
        if p.drainage is not None and p.drainage not in drain:
            continue
        if _has(ds, p):
            out.append(k)
    return out


def plot_tests(
    ds,
    *,
    fit_m=None,
    M=None,
    csl=None,
    law=None,
    ncl=None,
    fig=None,
    kinds=None,
    color_by="auto",
    style_by="auto",
    title: str | None = None,
):
    """Overview of a set of tests: every plot of this module that the data allow, one legend.

    Drained tests: q-eps_a, eps_v-eps_a, q/p'-eps_a, q-p' (CSL), e-log p' (CSL, NCL); undrained tests:
    q-eps_a, u-eps_a, p'-eps_a, q/p'-eps_a, q-p', e-log p'.  The data are read once, block by block.

    Parameters
    ----------
    ds : tests dataset
    fit_m, M : critical stress ratio for the CSL in q-p' and q/p' (see :func:`plot_stress_path`)
    csl, law, ncl : lines in e-log p' (see :func:`plot_void_ratio`)
    fig : figure (or SubFigure) to draw on (default: a new one)
    kinds : the plots to draw (keys of :data:`PANELS`; default :func:`overview_panels`)
    color_by, style_by : the encoding (see :class:`~triaxds.figures.base.Encoding`)
    title : figure title

    Returns
    -------
    matplotlib.figure.Figure
    """
    ds = _as_tests(ds, "plot_tests")
    kinds = list(kinds) if kinds is not None else overview_panels(ds)
    unknown = [k for k in kinds if k not in PANELS]
    if unknown:
        raise SchemaError(f"plot_tests: unknown plot(s) {unknown} (known: {list(PANELS)})")
    if not kinds:
        raise SchemaError("plot_tests: the tests have none of the variables of the plots (q, p, eps_v, e, u)")
    coords = per_test(ds)
    enc = Encoding(coords, color_by, style_by)
    ncols = 3 if len(kinds) <= 5 else 4
    nrows = -(-(len(kinds) + 1) // ncols)  # one slot for the legend
    fig, axes = grid_figure(fig, nrows=nrows, ncols=ncols, panel=(2.6, 2.0), top=0.55, hgap=0.75)
    flat = list(axes.ravel())
    panels = dict(zip(kinds, flat))
    drawn = _draw(ds, panels, enc, line_width(coords.sizes[TEST_DIM]))
    extra: list = []
    for kind, ax in panels.items():
        _finish(ax, kind, drawn[kind], title=True)
        sub = coords.isel({TEST_DIM: np.flatnonzero(_mask(coords, PANELS[kind]))})
        for h, lab in _extras(ax, kind, enc, sub, fit_m, M, csl, law, ncl):
            if lab not in [e[1] for e in extra]:
                extra.append((h, lab))
    spare = flat[len(kinds) :]
    for ax in spare:
        ax.set_axis_off()
    leg_ax = spare[0]
    hs, ls = enc.handles()
    hs += [e[0] for e in extra]
    ls += [e[1] for e in extra]
    if enc.continuous:
        fig.colorbar(
            ScalarMappable(norm=enc.norm, cmap=enc._trimmed_cmap()),
            ax=leg_ax,
            location="left",
            label=label(enc.color_by),
            fraction=0.12,
            pad=0.0,
        )
    if hs or enc.title():
        leg_ax.legend(hs, ls, loc="upper left", fontsize=7.5, title=enc.title(), title_fontsize=7.5, frameon=False)
    n = coords.sizes[TEST_DIM]
    fig.suptitle(title or f"{n} test{'s' if n != 1 else ''}", fontsize=10, y=1 - 0.12 / figure_inches(fig)[1])
    return root_figure(flat[0])


__all__ = [
    "PANELS",
    "overview_panels",
    "plot_deviator_stress",
    "plot_mean_stress",
    "plot_pore_pressure",
    "plot_stress_path",
    "plot_stress_ratio",
    "plot_tests",
    "plot_void_ratio",
    "plot_volumetric_strain",
]
