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
from matplotlib import colormaps
from matplotlib.lines import Line2D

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


def _note(text: str) -> tuple[Line2D, str]:
    """A legend entry of text only (an invisible handle)."""
    return Line2D([], [], ls="none"), text


def _eq3_per_grading(fit_csl, mat: str) -> list[tuple[float, float, float, float, float]] | None:
    """[(Cu, e_ref, lambda, xi, p_at)] of the finite Eq. 3 fits of ``mat`` per grading; None when the fit
    has no grading dimension for it (the law is drawn instead)."""
    one = fit_row(fit_csl, mat)
    if one is None or "Cu" not in one.dims:
        return None
    p_at = float(as_dataset(fit_csl).attrs.get("p_at", P_AT))
    out = []
    for c in np.asarray(one["Cu"].values, float):
        s = one.sel(Cu=c)
        er, la = float(s["e_ref"]), float(s["lambda"])
        xi = float(s["xi"]) if "xi" in s else XI_PAPER
        if np.isfinite([er, la, xi]).all():
            out.append((float(c), er, la, xi, p_at))
    return out


def _eq3_from_law(law, mat: str, cus) -> list[tuple[float, float, float, float, float]]:
    """[(Cu, e_ref, lambda, xi, p_at)] of Eq. 3 with the Eq. 4 parameters of ``mat`` at each of ``cus``."""
    one = fit_row(law, mat)
    if one is None:
        return []
    p_at = float(as_dataset(law).attrs.get("p_at", P_AT))
    xi = float(one["xi"]) if "xi" in one and np.isfinite(float(one["xi"])) else XI_PAPER
    er_of = [float(one[n]) for n in GRADING_LAW_OF["e_ref"]]
    la_of = [float(one[n]) for n in GRADING_LAW_OF["lambda"]]
    return [(float(c), float(grading_law(c, *er_of)), float(grading_law(c, *la_of)), xi, p_at) for c in cus]


def _eq3_of(fit_csl, law, mat, cus):
    """[(Cu, e_ref, lambda, xi, p_at)] of the lines to draw: Eq. 3 per grading, else Eq. 4 at each Cu."""
    per_grading = _eq3_per_grading(fit_csl, mat) if fit_csl is not None else None
    if per_grading is not None:
        return per_grading
    return _eq3_from_law(law, mat, cus) if law is not None else []


def _critical_states_of(cs, material: str | None, show_flagged: bool):
    """``(material, its critical states, at_critical_state flags)``; without ``show_flagged`` only the tests
    at critical state."""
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
    return mat, sub, ok


def _draw_critical_states(ax_q, ax_e, sub, enc: Encoding, ok: np.ndarray):
    """Scatter q_cs and e_cs against p_cs [kPa]; returns (p_cs, mask of e_cs <= 0 not drawn)."""
    p, q, e = (
        np.asarray(sub[v].values, float) if v in sub else np.full(ok.shape, np.nan) for v in ("p_cs", "q_cs", "e_cs")
    )
    colours, markers = enc.colours(sub), enc.styles(sub)
    _scatter(ax_q, p, q, colours, markers, ok)
    # a negative void ratio cannot be right: such a point is not drawn as a critical state
    bad_e = np.isfinite(e) & (e <= 0)
    _scatter(ax_e, p, np.where(bad_e, np.nan, e), colours, markers, ok)
    return p, bad_e


def _draw_m_line(ax, fit_m, mat: str, pmax: float) -> list:
    """q = M p' up to ``pmax`` [kPa]; its legend entry (none without a fit of ``mat``)."""
    fm = fit_row(fit_m, mat) if fit_m is not None else None
    if fm is None:
        return []
    m = float(fm["M"])
    se = float(fm["M_stderr"]) if "M_stderr" in fm else np.nan
    pp = np.array([0.0, pmax])
    ax.plot(pp, m * pp, "k-", lw=1.0)
    text = f"q = M p', M = {m:.3f}" + (f" ± {se:.2g}" if np.isfinite(se) else "")
    return [(Line2D([], [], color="black", lw=1.0), text)]


def _draw_eq3_lines(ax, lines, enc: Encoding, p_range: tuple[float, float], what: str) -> list:
    """Eq. 3, e_c(p'), of each ``(Cu, e_ref, lambda, xi, p_at)`` over ``p_range`` [kPa] (coloured by Cu when the
    encoding is); its legend entry ``what`` (none without lines)."""
    if not lines:
        return []
    pp = np.geomspace(*p_range, 100)
    by_cu = enc.color_by == "Cu"
    for c, er, la, xi, p_at in lines:
        ec = critical_void_ratio(pp, er, la, xi, p_at)
        ax.plot(pp, np.where(ec > 0, ec, np.nan), "-", lw=1.0, color=enc.colour_of_value(c) if by_cu else "0.3")
    return [(Line2D([], [], color="0.3", lw=1.0), what)]


def _state_notes(ok: np.ndarray, bad_e: np.ndarray) -> list:
    """Legend entries counting the tests not at critical state and the void ratios not drawn."""
    out = []
    if (~ok).any():
        handle = Line2D([], [], color="0.3", marker="o", mfc="none", ls="none", ms=5)
        out.append((handle, f"not at critical state ({int((~ok).sum())})"))
    if bad_e.any():
        out.append(_note(f"{int(bad_e.sum())} e_cs <= 0 not drawn"))
    return out


def _label_csl_axes(ax_q, ax_e, mat: str, pmax: float, p_range: tuple[float, float]) -> None:
    """Limits, labels and titles of the q-p' (linear, from 0 to ``pmax``) and e-log p' panels."""
    ax_q.set_xlim(0, pmax)
    ax_q.set_ylim(0, None)
    ax_q.set_xlabel(label("p"))
    ax_q.set_ylabel(label("q"))
    ax_q.set_title(f"(a) {_LABEL.get(mat, mat)}: q-p' at critical state", fontsize=9)
    log_stress_axis(ax_e, *p_range)
    ax_e.set_xlabel(label("p"))
    ax_e.set_ylabel(label("e"))
    ax_e.set_title("(b) e-log p' at critical state", fontsize=9)
    for ax in (ax_q, ax_e):
        style_axes(ax)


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
    mat, sub, ok = _critical_states_of(cs, material, show_flagged)
    enc = Encoding(sub, color_by, "confinement" if style_by == "auto" else style_by)
    fig, axes = new_figure(fig, nrows=1, ncols=2, figsize=(9.4, 3.5))
    ax_q, ax_e = axes[0]
    p, bad_e = _draw_critical_states(ax_q, ax_e, sub, enc, ok)
    pfin = p[np.isfinite(p) & (p > 0)]
    pmax = float(pfin.max()) * 1.1 if pfin.size else 1.0
    p_range = padded_log_range(pfin, 1.3)
    # the Eq. 3 lines at the gradings of the legend (or of the data when colour tells another key)
    cus = enc.color_values if enc.color_by == "Cu" else sorted(set(sub["Cu"].values))
    what = "Eq. 3 per Cu" if fit_csl is not None else "Eq. 3 with Eq. 4 at each Cu"
    extra = _draw_m_line(ax_q, fit_m, mat, pmax)
    extra += _draw_eq3_lines(ax_e, _eq3_of(fit_csl, law, mat, cus), enc, p_range, what)
    extra += _state_notes(ok, bad_e)
    _label_csl_axes(ax_q, ax_e, mat, pmax, p_range)
    enc.legend(ax_e, kind="marker", extra=extra)
    return root_figure(ax_q)


#: the two panels of the grading-law figure: (quantity, symbol, panel tag, y-axis name)
_GRADING_PANELS = (("e_ref", "e_ref", "(a)", "reference void ratio"), ("lambda", "λ", "(b)", "CSL slope"))


def _cu_axis(cm, cu_max: float | None) -> tuple[np.ndarray, float]:
    """The stage-one gradings of ``cm`` (a fit_csl row, or None) and the right end of the Cu axis
    (``cu_max``, else 20 or 5 % beyond the largest grading)."""
    cu_pts = np.asarray(cm["Cu"].values, float) if cm is not None and "Cu" in cm.dims else np.array([])
    top = cu_max or max(20.0, float(np.nanmax(cu_pts)) * 1.05 if cu_pts.size else 20.0)
    return cu_pts, top


def _draw_stage_one(ax, cm, cu_pts: np.ndarray, which: str) -> list:
    """Stage-one values of ``which`` with 1-sigma error bars; those whose standard error exceeds their value
    (not determined) as open grey symbols without bars.  Returns the legend entries."""
    if not cu_pts.size:
        return []
    y = np.asarray(cm[which].values, float)
    ye = np.asarray(cm[which + "_stderr"].values, float) if which + "_stderr" in cm else np.full_like(y, np.nan)
    fin = np.isfinite(y)
    undetermined = fin & np.isfinite(ye) & (np.abs(ye) > np.abs(y))
    good = fin & ~undetermined
    yerr = np.where(np.isfinite(ye[good]), ye[good], 0)
    ax.errorbar(cu_pts[good], y[good], yerr=yerr, fmt="o", ms=4, color="k", mfc="white", capsize=2, lw=0.8, zorder=4)
    handles = [(Line2D([], [], color="k", marker="o", mfc="white", ls="none"), "Eq. 3 per Cu (±1σ)")]
    if undetermined.any():
        ax.plot(cu_pts[undetermined], y[undetermined], "o", ms=4, color="0.6", mfc="none", zorder=4)
        handle = Line2D([], [], color="0.6", marker="o", mfc="none", ls="none")
        handles.append((handle, f"not determined (σ > |value|): {int(undetermined.sum())}"))
    return handles


def _draw_law_band(ax, cug: np.ndarray, band: tuple[np.ndarray, np.ndarray, np.ndarray], sym: str) -> list:
    """The two-stage Eq. 4 curve with its 1-sigma band ``(curve, lower, upper)``; a law whose parameters
    are not determined (NaN, e.g. the report's determined_only) has no curve and the legend says so."""
    mid, lo, hi = band
    if not np.isfinite(mid).any():
        return [_note(f"Eq. 4 two-stage for {sym}: not determined, not drawn")]
    ax.fill_between(cug, lo, hi, color="tab:blue", alpha=0.25, lw=0)
    ax.plot(cug, mid, color="tab:blue", lw=1.3)
    return [(Line2D([], [], color="tab:blue", lw=1.3), "Eq. 4, two-stage (1σ band)")]


def _draw_joint(ax, joint, mat: str, which: str, sym: str, cug: np.ndarray) -> list:
    """The joint fit's Eq. 4 (dashed); the legend says when it is not determined."""
    j = fit_row(joint, mat)
    if j is None:
        return []
    yj = grading_law(cug, *(float(j[n]) for n in GRADING_LAW_OF[which]))
    if not np.isfinite(yj).any():
        return [_note(f"Eqs. 3+4 joint for {sym}: not determined, not drawn")]
    ax.plot(cug, yj, "--", color="tab:red", lw=1.1)
    return [(Line2D([], [], color="tab:red", lw=1.1, ls="--"), "Eqs. 3+4, joint")]


def _draw_truth(ax, truth: dict, which: str, cug: np.ndarray) -> list:
    """Eq. 4 with the reference parameters (dotted)."""
    ax.plot(cug, grading_law(cug, *(truth[n] for n in GRADING_LAW_OF[which])), ":", color="0.3", lw=1.1)
    return [(Line2D([], [], color="0.3", lw=1.1, ls=":"), "reference")]


def _label_grading_axes(ax, panel: tuple[str, str, str, str], mat: str, top: float) -> None:
    """Labels, title and Cu range of one grading-law panel."""
    _, sym, tag, name = panel
    ax.set_xlabel(label("Cu"))
    ax.set_ylabel(f"{name} {sym} [-]")
    ax.set_title(f"{tag} {_LABEL.get(mat, mat)}: {sym}(Cu)", fontsize=9)
    ax.set_xlim(0, top)
    style_axes(ax)


def _legend_beside(ax, items: list) -> None:
    """One legend of ``(handle, text)`` items, each text once, outside the axes on the right."""
    unique: dict = {}
    for h, t in items:
        unique.setdefault(t, h)  # the first handle of a text, in the order drawn
    ax.legend(
        list(unique.values()),
        list(unique),
        fontsize=7,
        frameon=False,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0,
    )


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
    given = [d for d in (csl, law, joint) if d is not None]
    if not given and truth is None:
        raise SchemaError("plot_grading_law: nothing to draw (give csl, law, joint or truth)")
    mat = pick_material(as_dataset(given[0]), material, "plot_grading_law") if given else (material or "")
    cm = fit_row(csl, mat) if csl is not None else None
    cu_pts, top = _cu_axis(cm, cu_max)
    cug = np.linspace(1.0, top, 200)
    fig, axes = new_figure(fig, nrows=1, ncols=2, figsize=(9.0, 3.3))
    legend_items: list = []
    for ax, panel in zip(axes[0], _GRADING_PANELS):
        which, sym = panel[0], panel[1]
        legend_items += _draw_stage_one(ax, cm, cu_pts, which)
        if law is not None:
            bands = grading_band(law, which, cug, material=mat, method=band, n_samples=n_samples, seed=seed)
            legend_items += _draw_law_band(ax, cug, bands, sym)
        if joint is not None:
            legend_items += _draw_joint(ax, joint, mat, which, sym, cug)
        if truth is not None:
            legend_items += _draw_truth(ax, truth, which, cug)
        _label_grading_axes(ax, panel, mat, top)
    axes[0, 1].ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    _legend_beside(axes[0, 1], legend_items)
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
    jd = as_dataset(joint)
    p_at = float(jd.attrs.get("p_at", P_AT))
    j = fit_row(jd, material)
    if j is None:
        raise SchemaError(f"plot_csl_surface: material {material!r} not in the joint fit")
    p = np.geomspace(float(j["p_min"]), float(j["p_max"]), 100) if p is None else np.asarray(p, float)
    fig, ax = axes_for(ax, figsize=(4.6, 3.2))
    a_e, b_e, c_e, a_l, b_l, c_l = (float(j[n]) for n in GRADING_LAW_NAMES)
    cmap = colormaps["viridis"]
    for k, c in enumerate(cus):
        ec = csl_joint_model(p, c, a_e, b_e, c_e, a_l, b_l, c_l, xi=float(j["xi"]), p_at=p_at)
        ax.plot(p, np.where(ec > 0, ec, np.nan), color=cmap(0.88 * k / max(len(cus) - 1, 1)), label=f"Cu = {c:g}")
    log_stress_axis(ax, float(p.min()), float(p.max()))
    ax.set_xlabel(label("p"))
    ax.set_ylabel("critical void ratio e_c [-]")
    style_axes(ax)
    ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    return fig


__all__ = ["grading_band", "plot_csl", "plot_csl_surface", "plot_grading_law"]
