"""Figures of data against Model-Cu and Model-Ig: the paper's Fig. 21 layout, and small multiples for large
programmes.

A *condition* is a (Cu, confinement, drainage, e0) of the tests; tests of different sources (data, models)
belong to one condition by :func:`triaxds.schema.key_matches` (Cu and confinement to 1e-6 relative, e0 within
0.005) -- the rule :func:`triaxds.compare.compare` pairs tests with, so a
panel shows the tests the metrics compare.  Every test of a condition is drawn (replicates, several
densities), each source in its own style.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from ..compare import E0_TOL, KEY_RTOL
from ..critical_state import void_ratio
from ..exceptions import SchemaError
from ..schema import TEST_DIM, combine, key_matches
from .base import (
    figure_inches,
    grid_figure,
    iter_test_blocks,
    label,
    log_stress_axis,
    padded_log_range,
    per_test,
    root_figure,
    style_axes,
    thin,
)

#: line style per source (others cycle through the default colours)
STYLES = {
    "experiment": {"color": "black", "ls": "none", "marker": "o", "ms": 3, "mfc": "none"},
    "DEM": {"color": "black", "ls": "none", "marker": "s", "ms": 3, "mfc": "none"},
    "Model-Cu": {"color": "tab:red", "ls": "-", "lw": 1.5},
    "Model-Ig": {"color": "tab:blue", "ls": "--", "lw": 1.5},
}
#: colours of the sources without a style above (another model, ...), given in order of appearance
OTHER_COLOURS = ("tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
#: markers per data curve at most (the curve keeps every sample; markers are thinned to stay readable)
MARKERS_PER_CURVE = 30


def source_style(source: str, others: list) -> dict:
    """Line style of ``source``: its entry of :data:`STYLES`, else the next of :data:`OTHER_COLOURS` (``others``
    lists the unstyled sources met so far, so that each keeps one colour in every panel)."""
    if source in STYLES:
        return dict(STYLES[source])
    if source not in others:
        others.append(source)
    return {"color": OTHER_COLOURS[others.index(source) % len(OTHER_COLOURS)], "ls": "-.", "lw": 1.5}


def combine_sources(*datasets: xr.Dataset) -> xr.Dataset:
    """Data, Model-Cu and Model-Ig tests in one dataset for the figures (:func:`triaxds.schema.combine`)."""
    return combine(datasets)


def _sources(datasets) -> list[str]:
    have = list(dict.fromkeys(str(s) for d in datasets for s in np.asarray(d["source"].values).astype(str)))
    first = [s for s in ("experiment", "DEM", "Model-Cu", "Model-Ig") if s in have]
    return first + [s for s in have if s not in first]


def _e0_groups(e0: np.ndarray, tol: float = E0_TOL) -> list[float]:
    """Representative e0 of each cluster of values closer than ``tol`` (NaN: one group)."""
    v = np.sort(e0[np.isfinite(e0)])
    groups: list[list[float]] = []
    for x in v:
        if groups and x - groups[-1][-1] <= tol:
            groups[-1].append(float(x))
        else:
            groups.append([float(x)])
    out = [float(np.mean(g)) for g in groups]
    return out + ([np.nan] if (~np.isfinite(e0)).any() else [])


def conditions(ds: xr.Dataset) -> list[tuple[float, float, str, float]]:
    """The distinct (Cu, confinement, drainage, e0) conditions of ``ds``, sorted; e0 values closer than
    :data:`~triaxds.compare.E0_TOL` are one condition."""
    c = per_test(ds)
    cu = np.asarray(c["Cu"].values, float)
    pc = np.asarray(c["confinement"].values, float)
    dr = np.asarray(c["drainage"].values).astype(str)
    e0 = np.asarray(c["e0"].values, float) if "e0" in c else np.full(cu.size, np.nan)

    def key(x):  # NaN (an unknown grading) is one value, not one per test
        return None if not np.isfinite(x) else round(float(x), 9)

    out: list[tuple[float, float, str, float]] = []
    keys: dict = {}
    for i in range(cu.size):
        keys.setdefault((key(cu[i]), key(pc[i]), str(dr[i])), []).append(i)
    order = sorted(keys, key=lambda k: (-np.inf if k[0] is None else k[0], -np.inf if k[1] is None else k[1], k[2]))
    for (a, b, d), idx in ((k, keys[k]) for k in order):
        for g in _e0_groups(e0[idx]):
            out.append((np.nan if a is None else a, np.nan if b is None else b, d, g))
    return out


def matching(ds: xr.Dataset, cond) -> np.ndarray:
    """Positions of the tests of ``ds`` in condition ``cond`` (the tolerances of :func:`triaxds.compare.compare`)."""
    c = per_test(ds)
    cu, pc, dr, e0 = cond
    m = key_matches(np.asarray(c["Cu"].values, float), cu, "Cu")
    m &= key_matches(np.asarray(c["confinement"].values, float), pc, "confinement")
    m &= key_matches(np.asarray(c["drainage"].values).astype(str), dr, "drainage")
    if e0 is not None and np.isfinite(e0) and "e0" in c:
        ev = np.asarray(c["e0"].values, float)
        m &= ~np.isfinite(ev) | key_matches(ev, e0, "e0")  # a test of unknown e0 belongs to every e0
    return np.flatnonzero(m)


def spread(conds: Sequence, limit: int) -> list:
    """At most ``limit`` conditions, evenly spread over the sorted list (all of them when fewer)."""
    if len(conds) <= limit:
        return list(conds)
    idx = np.unique(np.round(np.linspace(0, len(conds) - 1, limit)).astype(int))
    return [conds[i] for i in idx]


def _curves(ds: xr.Dataset, idx: np.ndarray, what: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(source, x, y) of the tests ``idx`` of ``ds``: q-eps_a [%, kPa] or e-p' [kPa, 1]."""
    if idx.size == 0:
        return []
    sub = ds.isel({TEST_DIM: idx})
    out = []
    for block in iter_test_blocks(sub, ("eps_a", "q", "p", "e", "eps_v")):
        src = np.asarray(block["source"].values).astype(str)
        if what == "q":
            x, y = 100 * np.asarray(block["eps_a"].values, float), np.asarray(block["q"].values, float)
        else:
            x, y = np.asarray(block["p"].values, float), np.asarray(void_ratio(block)[0].values, float)
        for i in range(src.size):
            xi, yi = x[i], y[i]
            if what == "e":
                keep = (xi > 0) & (yi > 0)  # a log axis; a void ratio <= 0 cannot be right
                xi, yi = xi[keep], yi[keep]
            xi, yi = thin(xi, yi)
            if xi.size:
                out.append((src[i], xi, yi))
    return out


def _draw(ax, curves, order, used: dict) -> None:
    others = [s for s in order if s not in STYLES]  # each unstyled source keeps its colour in every panel
    for src, x, y in curves:
        st = source_style(src, others)
        if st.get("marker"):
            st["markevery"] = max(1, x.size // MARKERS_PER_CURVE)
        (line,) = ax.plot(x, y, **st)
        used.setdefault(src, line)


def _as_list(datasets) -> list[xr.Dataset]:
    if isinstance(datasets, xr.Dataset):
        datasets = [datasets]
    datasets = [d for d in datasets if d is not None]
    for d in datasets:
        if not isinstance(d, xr.Dataset) or TEST_DIM not in d.dims or "source" not in d.variables:
            raise SchemaError("comparison figure: expected tests datasets with a 'source' coordinate")
    if not datasets:
        raise SchemaError("comparison figure: no tests given")
    return datasets


def _subset(ds: xr.Dataset, material, drainage) -> xr.Dataset:
    c = per_test(ds)
    m = np.ones(c.sizes[TEST_DIM], bool)
    if material is not None:
        m &= np.asarray(c["material"].values).astype(str) == str(material)
    if drainage is not None:
        m &= np.asarray(c["drainage"].values).astype(str) == str(drainage)
    return ds.isel({TEST_DIM: np.flatnonzero(m)})


def _one_material(sets: list[xr.Dataset], material: str | None, who: str) -> str:
    """``material``, or the only material of the tests."""
    if material is not None:
        return material
    mats = sorted({str(m) for d in sets for m in np.asarray(d["material"].values).astype(str)})
    if len(mats) != 1:
        raise SchemaError(f"{who}: several materials {mats}; choose one with material=")
    return mats[0]


def _near_any(values, x: float) -> bool:
    """Whether ``x`` equals one of ``values`` to :data:`KEY_RTOL`."""
    return bool(np.isclose(np.atleast_1d(values).astype(float), x, rtol=KEY_RTOL).any())


def _conditions_to_draw(sets: list[xr.Dataset], Cu, confinement) -> list:
    """The conditions of the tests, sorted by (Cu, p'0, e0), kept to the requested gradings and confinements
    (None: all), those whose e0 agree within :data:`E0_TOL` merged."""
    conds = sorted({c for s in sets for c in conditions(s)}, key=lambda c: (c[0], c[1], np.nan_to_num(c[3], nan=-1.0)))
    if Cu is not None:
        conds = [c for c in conds if _near_any(Cu, c[0])]
    if confinement is not None:
        conds = [c for c in conds if _near_any(confinement, c[1])]
    conds = _merge_e0(conds)
    if not conds:
        have = sorted({(c[0], c[1]) for s in sets for c in conditions(s)})
        raise SchemaError(
            f"plot_comparison: none of the requested gradings and confinements has data (have (Cu, p'0): {have})"
        )
    return conds


def _condition_title(material: str, cond) -> str:
    """``"hostun, Cu = 3, p'0 = 100 kPa, e0 = 0.800"``; an unknown grading or density is said, never NaN."""
    cu, pc, _, e0 = cond
    grading = f"Cu = {cu:g}, " if np.isfinite(cu) else "Cu unknown, "
    density = f", e0 = {e0:.3f}" if np.isfinite(e0) else ""
    return f"{material}, {grading}p'0 = {pc:g} kPa{density}"


def _draw_condition(axq, axe, sets: list[xr.Dataset], cond, order: list[str], used: dict, head: str) -> None:
    """One row: q-eps_a and e-log p' of every test of ``cond`` in every source, titled ``head``."""
    qc, ec = [], []
    for s in sets:
        idx = matching(s, cond)
        qc += _curves(s, idx, "q")
        ec += _curves(s, idx, "e")
    _draw(axq, qc, order, used)
    _draw(axe, ec, order, used)
    axq.set_title(head, fontsize=8.5)
    axe.set_title(f"{head}: e-log p'", fontsize=8.5)
    axq.set_xlabel(label("eps_a"), fontsize=9)
    axq.set_ylabel(label("q"), fontsize=9)
    axe.set_xlabel(label("p"), fontsize=9)
    axe.set_ylabel(label("e"), fontsize=9)
    if ec:
        log_stress_axis(axe, *padded_log_range(np.concatenate([c[1] for c in ec]), 1.1))
    else:
        axe.text(0.5, 0.5, "no void ratio recorded", transform=axe.transAxes, ha="center", fontsize=8, color="0.4")
    for ax in (axq, axe):
        style_axes(ax)


def plot_comparison(
    combined,
    *,
    material: str | None = None,
    drainage: str = "drained",
    Cu=None,
    confinement=None,
    path=None,
    title: str | None = None,
    fig=None,
):
    """Fig. 21-style panels: q-eps_a and e-log p' per condition, one curve per test, styled by source.

    One row per condition (Cu, p'0, e0) of the chosen material and drainage that has a test; every test of a
    condition is drawn (replicates and every density: nothing is dropped).

    Parameters
    ----------
    combined : tests dataset holding several sources (see :func:`combine_sources`), or a sequence of tests
        datasets (one per source)
    material : material to plot (default: the only one present)
    drainage : "drained" (default) or "undrained"
    Cu, confinement : values to plot (default: every value present)
    path : save the figure there (PNG, PDF ...) when given
    title : figure title
    fig : figure or SubFigure to draw on (default: a new one)

    Returns
    -------
    matplotlib.figure.Figure
    """
    sets = _as_list(combined)
    material = _one_material(sets, material, "plot_comparison")
    sets = [s for s in (_subset(d, material, drainage) for d in sets) if s.sizes[TEST_DIM]]
    if not sets:
        raise SchemaError(f"plot_comparison: no {drainage} tests of material {material!r}")
    conds = _conditions_to_draw(sets, Cu, confinement)
    order = _sources(sets)
    fig, axes = grid_figure(fig, nrows=len(conds), ncols=2, panel=(3.6, 2.1), top=0.75, right=0.3, hgap=0.85)
    used: dict = {}
    for r, cond in enumerate(conds):
        axq, axe = axes[r]
        _draw_condition(axq, axe, sets, cond, order, used, _condition_title(material, cond))
    root = root_figure(axes[0, 0])
    _top_legend(fig, used, title)
    if path is not None:
        root.savefig(path, dpi=110)
    return root


def _merge_e0(conds):
    """Conditions of several sources whose e0 agree within E0_TOL become one (the first)."""
    out: list = []
    for c in conds:
        if (
            out
            and out[-1][:3] == c[:3]
            and np.isfinite(c[3])
            and np.isfinite(out[-1][3])
            and abs(out[-1][3] - c[3]) <= E0_TOL
        ):
            continue
        out.append(c)
    return out


def plot_comparison_panels(
    datasets, *, what: str = "q", conds=None, max_panels: int = 12, fig=None, title: str | None = None
):
    """Small multiples for large programmes: one panel per condition, every test of it, styled by source.

    Parameters
    ----------
    datasets : tests dataset(s): the first gives the conditions (typically the measured tests), the others
        are drawn where they match
    what : ``"q"`` (q [kPa] against eps_a [%]) or ``"e"`` (e [-] against p' [kPa], logarithmic)
    conds : the conditions to draw (see :func:`conditions`); default: those of the first dataset, at most
        ``max_panels`` of them evenly spread (:func:`spread`)
    max_panels : largest number of panels
    fig : figure or SubFigure to draw on (default: a new one)
    title : figure title

    Returns
    -------
    matplotlib.figure.Figure
    """
    if what not in ("q", "e"):
        raise SchemaError(f"plot_comparison_panels: what must be 'q' or 'e', got {what!r}")
    sets = _as_list(datasets)
    conds = spread(conditions(sets[0]), max_panels) if conds is None else list(conds)
    if not conds:
        raise SchemaError("plot_comparison_panels: no condition to draw")
    n = len(conds)
    ncol = min(4, n)
    nrow = -(-n // ncol)
    fig, axes = grid_figure(
        fig, nrows=nrow, ncols=ncol, panel=(2.2, 1.7), left=0.9, bottom=0.75, top=0.75, wgap=0.55, hgap=0.6
    )
    order = _sources(sets)
    used: dict = {}
    for k, cond in enumerate(conds):
        ax = axes[k // ncol][k % ncol]
        curves = [c for s in sets for c in _curves(s, matching(s, cond), what)]
        _draw(ax, curves, order, used)
        cu, pc, dr, e0 = cond
        ttl = (f"Cu {cu:.3g}" if np.isfinite(cu) else "Cu unknown") + f", {pc:.4g} kPa, {dr}"
        if e0 is not None and np.isfinite(e0):
            ttl += f", e0 {e0:.3f}"
        ax.set_title(ttl, fontsize=7.5)
        if what == "e" and curves:
            log_stress_axis(ax, *padded_log_range(np.concatenate([c[1] for c in curves]), 1.1))
        style_axes(ax)
        ax.tick_params(labelsize=7)
    for k in range(n, nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    xl, yl = (label("eps_a"), label("q")) if what == "q" else (label("p"), label("e"))
    fig.supxlabel(xl, fontsize=9, y=0.12 / _height(fig))
    fig.supylabel(yl, fontsize=9, x=0.12 / _width(fig))
    _top_legend(fig, used, title)
    return root_figure(axes[0, 0])


def _height(fig) -> float:
    return figure_inches(fig)[1]


def _width(fig) -> float:
    return figure_inches(fig)[0]


def _top_legend(fig, used: dict, title) -> None:
    """The sources' legend (and the title) in the top margin of a grid figure."""
    h = _height(fig)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.08 / h, va="top")
    if used:
        fig.legend(
            list(used.values()),
            list(used.keys()),
            loc="upper center",
            ncols=len(used),
            fontsize=8,
            frameon=False,
            bbox_to_anchor=(0.5, 1 - (0.3 if title else 0.05) / h),
        )


__all__ = [
    "OTHER_COLOURS",
    "STYLES",
    "combine_sources",
    "conditions",
    "matching",
    "plot_comparison",
    "plot_comparison_panels",
    "source_style",
    "spread",
]
