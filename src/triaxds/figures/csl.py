r"""Figures of the critical state: the CSL in q-p' and e-log p' (the paper's Figs. 7, 11, 12) and the
grading laws e_ref(Cu), lambda(Cu) with their 1-sigma bands (Figs. 8, 13).

Every function takes the datasets (or :class:`triaxds.critical_state.FitResult` objects) of
:mod:`triaxds.critical_state`, so it works on fits read back from an archive, takes ``fig=`` (or ``ax=``),
and returns the :class:`matplotlib.figure.Figure`, which Jupyter shows inline.  Equations come from
:mod:`triaxds.equations`: Eq. 3, :math:`e_c = e_{ref} - \lambda (p'/p_{at})^\xi`, and Eq. 4,
:math:`y(C_u) = a + b \exp(-c\, C_u)` (Li, Liu, Dano & Hicher, J. Eng. Mech.).
"""

from __future__ import annotations

import numpy as np

from ..critical_state import csl_joint_model
from ..csl import grading_band
from ..equations import GRADING_LAW_NAMES, GRADING_LAW_OF, P_AT, XI_PAPER, critical_void_ratio, grading_law
from ..exceptions import SchemaError
from ..results import as_dataset
from ..schema import TEST_DIM
from .base import (
    MARKERS,
    Encoding,
    axes_for,
    fit_row,
    label,
    log_stress_axis,
    new_figure,
    padded_log_range,
    pick_material,
    root_figure,
    select,
    style_axes,
)

_LABEL = {"dem": "DEM spheres", "glass_beads": "glass beads", "hostun": "Hostun sand"}


def _scatter(ax, x, y, colours, markers, filled):
    for mk in sorted(set(markers)):
        for fill in (True, False):
            idx = [
                i
                for i in range(len(x))
                if markers[i] == mk and filled[i] == fill and np.isfinite(x[i]) and np.isfinite(y[i])
            ]
            if not idx:
                continue
            c = [colours[i] for i in idx]
            ax.scatter(
                np.asarray(x)[idx],
                np.asarray(y)[idx],
                marker=MARKERS[mk % len(MARKERS)],
                s=22,
                edgecolors=c,
                facecolors=c if fill else "none",
                linewidths=0.9,
                zorder=3,
            )


def _eq3_of(fit_csl, law, mat, cus):
    """[(Cu, e_ref, lambda, xi, p_at)] of the lines to draw: Eq. 3 per grading, else Eq. 4 at each Cu."""
    out = []
    if fit_csl is not None:
        one = fit_row(fit_csl, mat)
        if one is not None and "Cu" in one.dims:
            p_at = float(as_dataset(fit_csl).attrs.get("p_at", P_AT))
            for c in np.asarray(one["Cu"].values, float):
                s = one.sel(Cu=c)
                er, la = float(s["e_ref"]), float(s["lambda"])
                xi = float(s["xi"]) if "xi" in s else XI_PAPER
                if np.isfinite(er) and np.isfinite(la) and np.isfinite(xi):
                    out.append((float(c), er, la, xi, p_at))
            return out
    if law is not None:
        one = fit_row(law, mat)
        if one is not None:
            p_at = float(as_dataset(law).attrs.get("p_at", P_AT))
            xi = float(one["xi"]) if "xi" in one and np.isfinite(float(one["xi"])) else XI_PAPER
            for c in cus:
                er = float(grading_law(c, *(float(one[n]) for n in GRADING_LAW_OF["e_ref"])))
                la = float(grading_law(c, *(float(one[n]) for n in GRADING_LAW_OF["lambda"])))
                out.append((float(c), er, la, xi, p_at))
    return out


def plot_csl(
    cs,
    fit_m=None,
    fit_csl=None,
    *,
    law=None,
    material: str | None = None,
    show_flagged: bool = True,
    fig=None,
    color_by: str = "Cu",
    style_by: str | None = "auto",
):
    """Critical states of one material in the q-p' plane (a) and the e-log p' plane (b).

    Colour: Cu (a legend, or a colour bar for many gradings); marker: confinement (up to eight values);
    open symbols: tests not at critical state.  Every critical state of the material is drawn.

    Parameters
    ----------
    cs : critical states (:func:`triaxds.critical_state.extract_critical_state`)
    fit_m : result of :func:`~triaxds.critical_state.fit_M` (draws q = M p'), optional
    fit_csl : result of :func:`~triaxds.critical_state.fit_csl` (draws Eq. 3 per Cu), optional
    law : result of :func:`~triaxds.critical_state.fit_grading_law` or
        :func:`~triaxds.critical_state.fit_csl_joint`: Eq. 3 with the Eq. 4 parameters at each Cu, drawn
        when ``fit_csl`` is not given; optional
    material : which material (needed when ``cs`` holds several)
    show_flagged : draw tests not at critical state as open symbols
    fig : figure or SubFigure to draw on (default: a new one)
    color_by, style_by : the encoding (:class:`~triaxds.figures.base.Encoding`); ``style_by`` picks the marker

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D

    cs = as_dataset(cs)
    if TEST_DIM not in cs.dims or "p_cs" not in cs.variables:
        raise SchemaError("plot_csl: expected critical states (p_cs, q_cs, e_cs on test)")
    mat = pick_material(cs, material, "plot_csl")
    sub = select(cs, material=mat)
    ok = (
        np.asarray(sub["at_critical_state"].values).astype(bool)
        if "at_critical_state" in sub
        else np.ones(sub.sizes[TEST_DIM], bool)
    )
    if not show_flagged:
        sub, ok = sub.isel({TEST_DIM: np.flatnonzero(ok)}), ok[ok]
    style_by = "confinement" if style_by == "auto" else style_by
    enc = Encoding(sub, color_by, style_by)
    fig, axes = new_figure(fig, nrows=1, ncols=2, figsize=(9.4, 3.5))
    ax1, ax2 = axes[0]
    p, q, e = (
        np.asarray(sub[v].values, float) if v in sub else np.full(ok.shape, np.nan) for v in ("p_cs", "q_cs", "e_cs")
    )
    colours, markers = enc.colours(sub), enc.styles(sub)
    _scatter(ax1, p, q, colours, markers, ok)
    # a negative void ratio cannot be right: such a point is not drawn as a critical state
    bad_e = np.isfinite(e) & (e <= 0)
    _scatter(ax2, p, np.where(bad_e, np.nan, e), colours, markers, ok)
    pfin = p[np.isfinite(p) & (p > 0)]
    pmax = float(pfin.max()) * 1.1 if pfin.size else 1.0
    extra = []
    if fit_m is not None:
        fm = fit_row(fit_m, mat)
        if fm is not None:
            m = float(fm["M"])
            se = float(fm["M_stderr"]) if "M_stderr" in fm else np.nan
            pp = np.array([0.0, pmax])
            ax1.plot(pp, m * pp, "k-", lw=1.0)
            extra.append(
                (
                    Line2D([], [], color="black", lw=1.0),
                    f"q = M p', M = {m:.3f}" + (f" ± {se:.2g}" if np.isfinite(se) else ""),
                )
            )
    lo, hi = padded_log_range(pfin, 1.3)
    lines = _eq3_of(fit_csl, law, mat, enc.color_values if enc.color_by == "Cu" else sorted(set(sub["Cu"].values)))
    if lines:
        pp = np.geomspace(lo, hi, 100)
        for c, er, la, xi, p_at in lines:
            ec = critical_void_ratio(pp, er, la, xi, p_at)
            ax2.plot(
                pp,
                np.where(ec > 0, ec, np.nan),
                "-",
                lw=1.0,
                color=enc.colour_of_value(c) if enc.color_by == "Cu" else "0.3",
            )
        extra.append(
            (
                Line2D([], [], color="0.3", lw=1.0),
                "Eq. 3 per Cu" if fit_csl is not None else "Eq. 3 with Eq. 4 at each Cu",
            )
        )
    if (~ok).any():
        extra.append(
            (
                Line2D([], [], color="0.3", marker="o", mfc="none", ls="none", ms=5),
                f"not at critical state ({int((~ok).sum())})",
            )
        )
    if bad_e.any():
        extra.append((Line2D([], [], ls="none"), f"{int(bad_e.sum())} e_cs <= 0 not drawn"))
    ax1.set_xlim(0, pmax)
    ax1.set_ylim(0, None)
    ax1.set_xlabel(label("p"))
    ax1.set_ylabel(label("q"))
    ax1.set_title(f"(a) {_LABEL.get(mat, mat)}: q-p' at critical state", fontsize=9)
    log_stress_axis(ax2, lo, hi)
    ax2.set_xlabel(label("p"))
    ax2.set_ylabel(label("e"))
    ax2.set_title("(b) e-log p' at critical state", fontsize=9)
    for ax in (ax1, ax2):
        style_axes(ax)
    enc.legend(ax2, kind="marker", extra=extra)
    return root_figure(ax1)


def plot_grading_law(
    csl=None,
    law=None,
    *,
    material: str | None = None,
    joint=None,
    truth: dict | None = None,
    cu_max: float | None = None,
    band: str = "delta",
    n_samples: int = 400,
    seed: int = 0,
    fig=None,
):
    """e_ref (a) and lambda (b) against Cu: stage-one values (Eq. 3 per grading) with 1-sigma error bars,
    the fitted Eq. 4 with its 1-sigma band, the joint fit (dashed) and reference parameters (dotted).

    Stage-one values whose standard error exceeds their value are not determined by the data: they are
    drawn as open grey symbols without error bars and named in the legend, not as results.

    Parameters
    ----------
    csl : :func:`~triaxds.critical_state.fit_csl` result (stage one), optional
    law : :func:`~triaxds.critical_state.fit_grading_law` result (two-stage Eq. 4), optional
    material : which material (needed when the fits hold several)
    joint : :func:`~triaxds.critical_state.fit_csl_joint` result, optional
    truth : reference parameters ``a_e .. c_lambda`` (e.g. Table 3), optional
    cu_max : right end of the Cu axis (default: 20 or the largest grading)
    band : ``"delta"`` or ``"sample"`` (see :func:`grading_band`)
    n_samples, seed : for ``band="sample"``
    fig : figure or SubFigure to draw on (default: a new one)

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D

    given = [d for d in (csl, law, joint) if d is not None]
    if not given and truth is None:
        raise SchemaError("plot_grading_law: nothing to draw (give csl, law, joint or truth)")
    mat = pick_material(as_dataset(given[0]), material, "plot_grading_law") if given else (material or "")
    cm = fit_row(csl, mat) if csl is not None else None
    cu_pts = np.asarray(cm["Cu"].values, float) if cm is not None and "Cu" in cm.dims else np.array([])
    top = cu_max or max(20.0, float(np.nanmax(cu_pts)) * 1.05 if cu_pts.size else 20.0)
    cug = np.linspace(1.0, top, 200)
    fig, axes = new_figure(fig, nrows=1, ncols=2, figsize=(9.0, 3.3))
    legend_items: list = []
    for ax, which, sym, tag in ((axes[0, 0], "e_ref", "e_ref", "(a)"), (axes[0, 1], "lambda", "λ", "(b)")):
        handles = []
        if cu_pts.size:
            y = np.asarray(cm[which].values, float)
            ye = np.asarray(cm[which + "_stderr"].values, float) if which + "_stderr" in cm else np.full_like(y, np.nan)
            fin = np.isfinite(y)
            undetermined = fin & np.isfinite(ye) & (np.abs(ye) > np.abs(y))
            good = fin & ~undetermined
            ax.errorbar(
                cu_pts[good],
                y[good],
                yerr=np.where(np.isfinite(ye[good]), ye[good], 0),
                fmt="o",
                ms=4,
                color="k",
                mfc="white",
                capsize=2,
                lw=0.8,
                zorder=4,
            )
            handles.append((Line2D([], [], color="k", marker="o", mfc="white", ls="none"), "Eq. 3 per Cu (±1σ)"))
            if undetermined.any():
                ax.plot(cu_pts[undetermined], y[undetermined], "o", ms=4, color="0.6", mfc="none", zorder=4)
                handles.append(
                    (
                        Line2D([], [], color="0.6", marker="o", mfc="none", ls="none"),
                        f"not determined (σ > |value|): {int(undetermined.sum())}",
                    )
                )
        # a law whose parameters are not determined (NaN, e.g. the report's determined_only) has no curve:
        # the legend says so instead of naming a line that is not there
        if law is not None:
            mid, lo, hi = grading_band(law, which, cug, material=mat, method=band, n_samples=n_samples, seed=seed)
            if np.isfinite(mid).any():
                ax.fill_between(cug, lo, hi, color="tab:blue", alpha=0.25, lw=0)
                ax.plot(cug, mid, color="tab:blue", lw=1.3)
                handles.append((Line2D([], [], color="tab:blue", lw=1.3), "Eq. 4, two-stage (1σ band)"))
            else:
                handles.append((Line2D([], [], ls="none"), f"Eq. 4 two-stage for {sym}: not determined, not drawn"))
        if joint is not None:
            j = fit_row(joint, mat)
            if j is not None:
                yj = grading_law(cug, *(float(j[n]) for n in GRADING_LAW_OF[which]))
                if np.isfinite(yj).any():
                    ax.plot(cug, yj, "--", color="tab:red", lw=1.1)
                    handles.append((Line2D([], [], color="tab:red", lw=1.1, ls="--"), "Eqs. 3+4, joint"))
                else:
                    handles.append((Line2D([], [], ls="none"), f"Eqs. 3+4 joint for {sym}: not determined, not drawn"))
        if truth is not None:
            ax.plot(cug, grading_law(cug, *(truth[n] for n in GRADING_LAW_OF[which])), ":", color="0.3", lw=1.1)
            handles.append((Line2D([], [], color="0.3", lw=1.1, ls=":"), "reference"))
        ax.set_xlabel(label("Cu"))
        ax.set_ylabel(f"{'reference void ratio' if which == 'e_ref' else 'CSL slope'} {sym} [-]")
        ax.set_title(f"{tag} {_LABEL.get(mat, mat)}: {sym}(Cu)", fontsize=9)
        ax.set_xlim(0, top)
        style_axes(ax)
        for h, t in handles:
            if t not in [x[1] for x in legend_items]:
                legend_items.append((h, t))
    axes[0, 1].ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[0, 1].legend(
        [h for h, _ in legend_items],
        [t for _, t in legend_items],
        fontsize=7,
        frameon=False,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0,
    )
    return root_figure(axes[0, 0])


def plot_csl_surface(joint, *, material: str, p=None, cus=(1.0, 2.0, 5.0, 10.0, 20.0), ax=None):
    """e_c(p') of the joint fit (Eqs. 3+4) for a few Cu, on a logarithmic p' axis.

    Parameters
    ----------
    joint : :func:`~triaxds.critical_state.fit_csl_joint` result
    material : which material
    p : mean effective stresses [kPa] (default: the range of the fitted data)
    cus : gradings to draw [1]
    ax : matplotlib axes (default: a new figure)

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colormaps

    jd = as_dataset(joint)
    p_at = float(jd.attrs.get("p_at", P_AT))
    j = fit_row(jd, material)
    if j is None:
        raise SchemaError(f"plot_csl_surface: material {material!r} not in the joint fit")
    p = np.geomspace(float(j["p_min"]), float(j["p_max"]), 100) if p is None else np.asarray(p, float)
    fig, ax = axes_for(ax, figsize=(4.6, 3.2))
    params = [float(j[n]) for n in GRADING_LAW_NAMES]
    cmap = colormaps["viridis"]
    for k, c in enumerate(cus):
        ec = csl_joint_model(p, c, *params, xi=float(j["xi"]), p_at=p_at)
        ax.plot(p, np.where(ec > 0, ec, np.nan), color=cmap(0.88 * k / max(len(cus) - 1, 1)), label=f"Cu = {c:g}")
    log_stress_axis(ax, float(p.min()), float(p.max()))
    ax.set_xlabel(label("p"))
    ax.set_ylabel("critical void ratio e_c [-]")
    style_axes(ax)
    ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    return fig


__all__ = ["grading_band", "plot_csl", "plot_csl_surface", "plot_grading_law"]
